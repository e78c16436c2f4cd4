"""Who may do what: identities, roles, the project file's ``security:`` section, and bearer tokens.

An :class:`Identity` is what a call proved about its caller — a certificate of
the project CA (services, and people who hold one) or a bearer token (people and
CI).  The project file grants roles to identities; a token carries the role it
was created with.  A role says what its holders may do::

    security:
      dir: ../../.loom/door/security     # CA, certificates and tokens (loom certs init, loom token create)
      roles:
        viewer:   {}                                 # read: describe, get, log, diff, watch, dry runs
        designer: {write: [form.*], evolve: true}    # commit changes of form's free inputs, evolution commits
        engineer: {write: ["*"], revert: true, resolve: true}
      grants:                                        # identity: role or [roles]
        evolution: designer                          # the evolution service commits as itself
        modbus: {write: [pump.*]}                    # or a role of its own, inline

Every role reads unless it says ``read: false``.  Write patterns are
shell-style (``glass.*``, ``form.b_pillar_scale``, ``*``) over the free inputs
a change set names.  A replay is authorized as the writes it makes.  With no
``security:`` section nothing is checked and a service serves loopback only.
"""

from __future__ import annotations

import fnmatch
import hashlib
import json
import os
import secrets
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ._exceptions import LoomError, PermissionDenied
from .pki import write_private

#: The default name of the solver's identity: the only one a model host serves.
SOLVER = "solver"
TOKENS = "tokens.json"
#: What a role may be granted besides reading and writing.
ACTIONS = ("read", "revert", "resolve", "evolve")
#: Roles every secured project has unless it defines its own of the same name.
BUILTIN_ROLES: dict[str, dict] = {
    "viewer": {},
    "writer": {"write": ["*"]},
    "admin": {"write": ["*"], "revert": True, "resolve": True, "evolve": True},
}


@dataclass(frozen=True)
class Identity:
    """The authenticated caller: a certificate's common name, or a token's name."""

    name: str
    #: "certificate" or "token"
    kind: str
    #: Roles the credential itself carries (a token's); the project's grants add to them.
    roles: tuple[str, ...] = ()

    def __str__(self) -> str:
        return f"{self.kind} {self.name!r}"


@dataclass(frozen=True)
class Role:
    name: str
    read: bool = True
    write: tuple[str, ...] = ()
    revert: bool = False
    resolve: bool = False
    evolve: bool = False

    def may_write(self, path: str) -> bool:
        return any(fnmatch.fnmatchcase(path, pattern) for pattern in self.write)

    @classmethod
    def parse(cls, name: str, data: Mapping, where: str) -> Role:
        if not isinstance(data, Mapping):
            raise ValueError(f"{where}: a role is a mapping of write, read, revert, resolve, evolve")
        unknown = sorted(set(data) - {"write", *ACTIONS})
        if unknown:
            raise ValueError(f"{where}: unknown key {unknown[0]!r} (a role has write, read, revert, resolve, evolve)")
        write = data.get("write", [])
        if isinstance(write, str):
            write = [write]
        if not isinstance(write, list) or not all(isinstance(p, str) and p for p in write):
            raise ValueError(f"{where}.write: a list of patterns such as 'glass.*' or 'form.b_pillar_scale'")
        flags = {}
        for action in ACTIONS:
            value = data.get(action, action == "read")
            if not isinstance(value, bool):
                raise ValueError(f"{where}.{action}: true or false, got {value!r}")
            flags[action] = value
        return cls(name, write=tuple(write), **flags)


@dataclass(frozen=True)
class Security:
    """The project file's ``security:`` section, resolved."""

    #: The folder with the CA (ca.crt), certificates (certs/) and tokens (tokens.json); None: the project's
    #: state folder's ``security/`` (:meth:`loom.project.Project.security_dir`).
    dir: Path | None
    roles: dict[str, Role] = field(default_factory=dict)
    #: identity name -> role names
    grants: dict[str, tuple[str, ...]] = field(default_factory=dict)
    #: The identity the solver's certificate carries; model hosts serve only it.
    solver: str = SOLVER

    def roles_of(self, identity: Identity) -> list[Role]:
        names = dict.fromkeys([*identity.roles, *self.grants.get(identity.name, ())])
        return [self.roles[n] for n in names if n in self.roles]

    def describe(self, identity: Identity) -> str:
        roles = [r.name for r in self.roles_of(identity)]
        return f"{identity} (roles: {', '.join(roles) or 'none'})"

    def require(self, identity: Identity, action: str, what: str) -> None:
        """PermissionDenied unless a role of ``identity`` allows ``action`` (read, revert, resolve, evolve)."""
        if not any(getattr(role, action) for role in self.roles_of(identity)):
            raise PermissionDenied(f"{self.describe(identity)} may not {what}",
                                   metadata={"identity": identity.name, "action": action})

    def require_write(self, identity: Identity, paths: Iterable[str]) -> None:
        """PermissionDenied naming every path of ``paths`` that no role of ``identity`` may write."""
        roles = self.roles_of(identity)
        denied = [p for p in paths if not any(role.may_write(p) for role in roles)]
        if denied:
            shown = ", ".join(denied[:10]) + (f" and {len(denied) - 10} more" if len(denied) > 10 else "")
            raise PermissionDenied(f"{self.describe(identity)} may not write {shown}",
                                   metadata={"identity": identity.name, "action": "write",
                                             "paths": ",".join(denied[:10])})


def parse_security(data: object, base: Path) -> Security:
    """The ``security:`` mapping (plain YAML data), paths relative to ``base``; ValueError naming the key."""
    if not isinstance(data, Mapping):
        raise ValueError("security: a mapping with dir, roles, grants")
    unknown = sorted(set(data) - {"dir", "roles", "grants", "solver"})
    if unknown:
        raise ValueError(f"security: unknown key {unknown[0]!r} (dir, roles, grants, solver)")
    directory = (base / data["dir"]).resolve() if data.get("dir") else None
    roles = {name: Role.parse(name, spec, f"security.roles.{name}") for name, spec in BUILTIN_ROLES.items()}
    given = data.get("roles") or {}
    if not isinstance(given, Mapping):
        raise ValueError("security.roles: a mapping of role name to {write, read, revert, resolve, evolve}")
    for name, spec in given.items():
        roles[str(name)] = Role.parse(str(name), spec if spec is not None else {}, f"security.roles.{name}")
    grants: dict[str, tuple[str, ...]] = {}
    for who, what in (data.get("grants") or {}).items():
        where = f"security.grants.{who}"
        if isinstance(what, Mapping):  # a role of its own, inline
            roles[f"{who}:own"] = Role.parse(f"{who}:own", what, where)
            what = [f"{who}:own"]
        elif isinstance(what, str):
            what = [what]
        if not isinstance(what, list) or not all(isinstance(r, str) for r in what):
            raise ValueError(f"{where}: a role name, a list of them, or a role inline")
        missing = [r for r in what if r not in roles]
        if missing:
            raise ValueError(f"{where}: no role {missing[0]!r} (roles: {', '.join(sorted(roles))})")
        grants[str(who)] = tuple(what)
    solver = data.get("solver", SOLVER)
    if not isinstance(solver, str) or not solver:
        raise ValueError("security.solver: the name of the solver's identity")
    return Security(directory, roles, grants, solver)


# -- tokens ------------------------------------------------------------------------------------------------------------
#: Bytes of randomness in a token.
TOKEN_BYTES = 32
TOKEN_PREFIX = "loom_"


def _digest(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


class TokenStore:
    """Bearer tokens in a JSON file, each stored as the SHA-256 of the token, with its name and role.

    A token is 32 random bytes, so a plain hash is as good as a slow one: nothing
    short of the token itself finds its hash.  The store is read again whenever
    the file changes, so a token created or revoked takes effect at once in
    every running service.  A change is written through a symbolic link to the
    file it names, keeping that file's owner.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._stamp: tuple[int, int] | None = None
        self._by_digest: dict[str, dict] = {}

    def _records(self) -> list[dict]:
        try:
            data = json.loads(self.path.read_text())
        except FileNotFoundError:
            return []
        except (OSError, ValueError) as exc:
            raise LoomError(f"{self.path}: not a token store: {exc}") from None
        return list(data.get("tokens", []))

    def _write(self, records: Sequence[dict]) -> None:
        # through a symbolic link to the file it names, whose owner it keeps: a folder of its own, mounted
        # into containers, then sees every change (deploy/certs.sh links tokens.json into secrets/tokens/)
        target = self.path.resolve()
        target.parent.mkdir(parents=True, exist_ok=True)
        write_private(target, json.dumps({"version": 1, "tokens": list(records)}, indent=2).encode(),
                      keep_owner=True)

    def create(self, name: str, role: str, *, replace: bool = False) -> str:
        """A new token for ``name`` with ``role``; the token itself is returned once and stored only hashed."""
        records = self._records()
        if any(r["name"] == name for r in records):
            if not replace:
                raise LoomError(f"a token named {name!r} exists already (revoke it, or pass --replace)")
            records = [r for r in records if r["name"] != name]
        token = TOKEN_PREFIX + secrets.token_urlsafe(TOKEN_BYTES)
        records.append({"name": name, "role": role, "sha256": _digest(token),
                        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
        self._write(records)
        return token

    def revoke(self, name: str) -> bool:
        records = self._records()
        kept = [r for r in records if r["name"] != name]
        if len(kept) != len(records):
            self._write(kept)
        return len(kept) != len(records)

    def list(self) -> list[dict]:
        return [{k: r[k] for k in ("name", "role", "created") if k in r} for r in self._records()]

    def identify(self, token: str) -> Identity | None:
        """The identity ``token`` belongs to, or None."""
        try:
            st = os.stat(self.path)
            stamp = (st.st_mtime_ns, st.st_size)
        except FileNotFoundError:
            stamp = None
        with self._lock:
            if stamp != self._stamp:
                self._by_digest = {r["sha256"]: r for r in (self._records() if stamp else [])}
                self._stamp = stamp
            record = self._by_digest.get(_digest(token))
        if record is None:
            return None
        return Identity(record["name"], "token", (record["role"],))
