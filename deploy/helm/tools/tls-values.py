#!/usr/bin/env python3
"""Values for the Loom chart's certificates, from a secured project's security folder.

    python deploy/helm/tools/tls-values.py tests/integration/projects/secure_pump.yaml -o tls.yaml
    helm install NAME deploy/helm/loom --set-file project=tests/integration/projects/secure_pump.yaml -f tls.yaml

The project file must have a ``security:`` section. The security folder is the project's (``security.dir``,
else ``security/`` in its state folder) or ``--dir``. What is missing is made as ``loom certs init`` and
``loom certs issue NAME`` make it: the project CA, and a certificate for the solver (``security.solver``) and
for every hosted model (``run:``); certificates already there are kept. The values hold ``tls.ca``,
``tls.identities.NAME.{crt,key}`` and ``tls.tokens`` (the folder's ``tokens.json``: ``loom token create``).
They hold private keys: the file is written with mode 0600; keep it out of version control.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from loom import pki
from loom import LoomError
from loom.project import load_project


class _Literal(str):
    """A PEM, written as a YAML block."""


def _literal(dumper: yaml.SafeDumper, data: _Literal) -> yaml.Node:
    return dumper.represent_scalar("tag:yaml.org,2002:str", str(data), style="|")


class _Dumper(yaml.SafeDumper):
    pass


_Dumper.add_representer(_Literal, _literal)


def values(project_file: str, directory: str = "") -> dict:
    project = load_project(project_file)
    if project.security is None:
        raise LoomError(f"{project_file}: no security: section; the chart runs it with --set insecure=true")
    folder = Path(directory) if directory else project.security_dir
    if not pki.has_ca(folder):
        pki.init_ca(folder, project=project.name)
        print(f"made the project CA in {folder}/", file=sys.stderr)
    identities = {}
    for name in [project.security.solver, *(n for n, m in project.models.items() if m.run)]:
        files = pki.paths(folder, name)
        if not (files.cert.exists() and files.key.exists()):
            files = pki.issue(folder, name)
            print(f"issued {files.cert}", file=sys.stderr)
        identities[name] = {"crt": _Literal(files.cert.read_text()), "key": _Literal(files.key.read_text())}
    tokens = folder / "tokens.json"
    tls = {"create": True, "ca": _Literal((folder / "ca.crt").read_text()), "identities": identities}
    if tokens.exists():
        tls["tokens"] = tokens.read_text()
    return {"tls": tls}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("project", help="the project file (with a security: section)")
    parser.add_argument("--dir", default="", help="the security folder, instead of the project's")
    parser.add_argument("-o", "--output", default="", help="write the values here (mode 0600) instead of stdout")
    args = parser.parse_args(argv)
    try:
        data = values(args.project, args.dir)
    except (LoomError, OSError) as exc:
        print(f"tls-values: {exc}", file=sys.stderr)
        return 1
    text = "# Certificates and keys for the Loom chart: private keys, keep this file secret.\n" + \
        yaml.dump(data, Dumper=_Dumper, sort_keys=False)
    if args.output:
        pki.write_private(Path(args.output), text.encode())
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
