"""``loom certs init|issue|list`` and ``loom token create|list|revoke``: a secured project's identities.

The security folder is the project file's ``security.dir`` (``--project``), the
one of the project `loom up` runs here, or ``--dir``.  Keys and tokens are never
printed except a new token, once, on standard output.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from loom._exceptions import LoomError


def register(subparsers: Any) -> None:
    """Add ``certs`` and ``token`` to the subparsers of the ``loom`` command."""

    def where(p: argparse.ArgumentParser) -> None:
        p.add_argument("--project", default="", help="a project file with a security: section (default: the running "
                                                     "project's)")
        p.add_argument("--dir", default="", help="the security folder itself, instead of a project's")
        p.add_argument("--json", action="store_true", help="machine-readable output")

    c = subparsers.add_parser("certs", help="the project's certificate authority and certificates (init, issue, list)",
                              description="Create the project CA, issue certificates for services and people, "
                                          "list them (docs/security.md).")
    sub = c.add_subparsers(dest="certs_command", required=True, metavar="ACTION")
    p = sub.add_parser("init", help="create the project CA")
    p.set_defaults(func=cmd_certs_init)
    p.add_argument("--force", action="store_true", help="replace an existing CA (every certificate it issued stops "
                                                        "working)")
    where(p)
    p = sub.add_parser("issue", help="a certificate and key for NAME (a service, or a person)")
    p.set_defaults(func=cmd_certs_issue)
    p.add_argument("name", help="the identity: a model's name, solver, evolution, modbus, or a person's")
    p.add_argument("--dns", action="append", default=[], help="another DNS name the service is reached by (repeatable)")
    p.add_argument("--ip", action="append", default=[], help="an IP address it is reached at (repeatable)")
    where(p)
    p = sub.add_parser("list", help="the certificates issued, with their names and expiry")
    p.set_defaults(func=cmd_certs_list)
    where(p)

    t = subparsers.add_parser("token", help="bearer tokens for people and CI (create, list, revoke)",
                              description="Tokens name who calls: the CLI sends LOOM_TOKEN; the journal's author "
                                          "is the token's name. Stored hashed; shown once.")
    sub = t.add_subparsers(dest="token_command", required=True, metavar="ACTION")
    p = sub.add_parser("create", help="a new token for NAME with ROLE; printed once")
    p.set_defaults(func=cmd_token_create)
    p.add_argument("name")
    p.add_argument("--role", required=True, help="one of the project's roles (security.roles, or viewer, writer, "
                                                 "admin)")
    p.add_argument("--replace", action="store_true", help="replace NAME's token (the old one stops working)")
    where(p)
    p = sub.add_parser("list", help="the tokens: names, roles, when created (never the tokens)")
    p.set_defaults(func=cmd_token_list)
    where(p)
    p = sub.add_parser("revoke", help="NAME's token stops working at once")
    p.set_defaults(func=cmd_token_revoke)
    p.add_argument("name")
    where(p)


def _security(args: argparse.Namespace):  # noqa: ANN202
    """(security folder, the project's Security or None)."""
    from loom.project import load_project

    if args.dir:
        return Path(args.dir), None
    running: dict = {}
    if not args.project:
        from ._up import read_run_file, run_dir

        running = read_run_file(run_dir(args)) or {}
    project_file = args.project or running.get("project", "")
    if not project_file:
        raise LoomError("which project? pass --project FILE (with a security: section) or --dir FOLDER")
    project = load_project(project_file)
    if project.security is None or project.security_dir is None:
        raise LoomError(f"{project.file}: no security: section (add one to secure the project: docs/security.md)")
    # the running project's folder: `loom up --state-dir` moves it with the journal
    directory = Path(running["security"]["dir"]) if running.get("security") else project.security_dir
    return directory, project.security


def cmd_certs_init(args: argparse.Namespace) -> int:
    from loom import pki

    from . import _show

    directory, security = _security(args)
    ca = pki.init_ca(directory, project=Path(args.project).stem if args.project else directory.name, force=args.force)
    if args.json:
        _show.print_json({"ca": str(ca), "dir": str(directory)})
    else:
        _show.console.print(f"created the project CA: {ca} (its key beside it, readable by you only)")
    return 0


def cmd_certs_issue(args: argparse.Namespace) -> int:
    from loom import pki

    from . import _show

    directory, _ = _security(args)
    issued = pki.issue(directory, args.name, dns=args.dns, ips=args.ip)
    if args.json:
        _show.print_json({"name": issued.name, "cert": str(issued.cert), "key": str(issued.key), "ca": str(issued.ca)})
    else:
        _show.console.print(f"{issued.name}: {issued.cert} and {issued.key} (0600), CA {issued.ca}")
    return 0


def cmd_certs_list(args: argparse.Namespace) -> int:
    from loom import pki

    from . import _show

    directory, _ = _security(args)
    certs = pki.listing(directory)
    if args.json:
        _show.print_json([{"name": c.name, "not_after": c.not_after.isoformat(), "dns": list(c.dns),
                           "ips": list(c.ips), "cert": str(c.path)} for c in certs])
        return 0
    _show.table(f"certificates of {directory}", ["name", "valid until (UTC)", "DNS names", "addresses"],
                [[c.name, c.not_after.strftime("%Y-%m-%d"), ", ".join(c.dns), ", ".join(c.ips)] for c in certs])
    return 0


def cmd_token_create(args: argparse.Namespace) -> int:
    from loom.access import TOKENS, TokenStore

    from . import _show

    directory, security = _security(args)
    if security is not None and args.role not in security.roles:
        raise LoomError(f"--role {args.role!r}: no such role in {args.project or 'the project'} (roles: "
                        f"{', '.join(sorted(r for r in security.roles if ':' not in r))})")
    token = TokenStore(Path(directory) / TOKENS).create(args.name, args.role, replace=args.replace)
    if args.json:
        _show.print_json({"name": args.name, "role": args.role, "token": token})
    else:
        print(token)
        _show.err_console.print(f"the token of {args.name} ({args.role}); shown only now: export LOOM_TOKEN=... "
                                "to call as them")
    return 0


def cmd_token_list(args: argparse.Namespace) -> int:
    from loom.access import TOKENS, TokenStore

    from . import _show

    directory, _ = _security(args)
    tokens = TokenStore(Path(directory) / TOKENS).list()
    if args.json:
        _show.print_json(tokens)
        return 0
    _show.table("tokens", ["name", "role", "created (UTC)"], [[t["name"], t["role"], t.get("created", "")]
                                                                for t in tokens])
    return 0


def cmd_token_revoke(args: argparse.Namespace) -> int:
    from loom.access import TOKENS, TokenStore

    from . import _show

    directory, _ = _security(args)
    if not TokenStore(Path(directory) / TOKENS).revoke(args.name):
        raise LoomError(f"no token named {args.name!r}")
    if args.json:
        _show.print_json({"revoked": args.name})
    else:
        _show.console.print(f"revoked the token of {args.name}")
    return 0
