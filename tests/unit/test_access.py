"""Roles, grants, tokens and certificates without a network (loom.access, loom.pki)."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec

from loom import PermissionDenied, pki
from loom.access import Identity, TokenStore, parse_security
from loom.project import load_project

BASE = Path("/project")


def security(data: dict):  # noqa: ANN201
    return parse_security(data, BASE)


def test_roles_grant_reading_by_default_and_writing_by_pattern() -> None:
    sec = security({"roles": {"fitter": {"write": ["pipe.*", "pump.curve"]}}, "grants": {"modbus": "fitter"}})
    alice = Identity("alice", "token", ("fitter",))
    sec.require(alice, "read", "read the project")
    sec.require_write(alice, ["pipe.static_head", "pump.curve"])
    with pytest.raises(PermissionDenied) as denied:
        sec.require_write(alice, ["pump.shutoff_head", "pipe.resistance", "pump.flow"])
    assert denied.value.message == "token 'alice' (roles: fitter) may not write pump.shutoff_head, pump.flow"
    assert denied.value.metadata == {"identity": "alice", "action": "write", "paths": "pump.shutoff_head,pump.flow"}
    with pytest.raises(PermissionDenied, match=r"^token 'alice' \(roles: fitter\) may not revert to revision 3$"):
        sec.require(alice, "revert", "revert to revision 3")
    # a grant by name gives a certificate identity the same role
    sec.require_write(Identity("modbus", "certificate"), ["pipe.static_head"])


def test_an_identity_without_roles_may_do_nothing() -> None:
    sec = security({})
    nobody = Identity("pump", "certificate")
    with pytest.raises(PermissionDenied, match=r"^certificate 'pump' \(roles: none\) may not read the project$"):
        sec.require(nobody, "read", "read the project")


def test_builtin_roles_and_inline_grants() -> None:
    sec = security({"grants": {"ci": "admin", "bridge": {"write": ["pump.*"], "read": False}}})
    assert set(sec.roles) >= {"viewer", "writer", "admin"}
    admin = Identity("ci", "certificate")
    for action in ("read", "revert", "resolve", "evolve"):
        sec.require(admin, action, action)
    sec.require_write(admin, ["anything.at_all"])
    bridge = Identity("bridge", "certificate")
    sec.require_write(bridge, ["pump.curve"])
    with pytest.raises(PermissionDenied):
        sec.require(bridge, "read", "read the project")


@pytest.mark.parametrize(("data", "message"), [
    ([], "security: a mapping with dir, roles, grants"),
    ({"rolez": {}}, "security: unknown key 'rolez' (dir, roles, grants, solver)"),
    ({"roles": {"r": {"writ": []}}}, "security.roles.r: unknown key 'writ' (a role has write, read, revert, resolve, "
                                     "evolve)"),
    ({"roles": {"r": {"write": [3]}}}, "security.roles.r.write: a list of patterns such as 'glass.*' or "
                                       "'form.b_pillar_scale'"),
    ({"roles": {"r": {"revert": "yes"}}}, "security.roles.r.revert: true or false, got 'yes'"),
    ({"grants": {"bob": "emperor"}}, "security.grants.bob: no role 'emperor' (roles: admin, viewer, writer)"),
    ({"grants": {"bob": 7}}, "security.grants.bob: a role name, a list of them, or a role inline"),
])
def test_a_bad_security_section_names_the_key(data: object, message: str) -> None:
    with pytest.raises(ValueError) as bad:
        security(data)  # type: ignore[arg-type]
    assert str(bad.value) == message


def test_the_project_file_reports_a_bad_security_section_with_its_line(tmp_path: Path) -> None:
    project = tmp_path / "p.yaml"
    project.write_text("name: p\nmodels:\n  pump: {run: 'loom.models.pump:Pump'}\nsecurity:\n  rolez: {}\n")
    from loom import ProjectError

    with pytest.raises(ProjectError) as bad:
        load_project(project)
    assert bad.value.message == f"{project}:5: security: unknown key 'rolez' (dir, roles, grants, solver)"
    project.write_text("name: p\nmodels:\n  pump: {run: 'loom.models.pump:Pump'}\nsolver: {state: st}\nsecurity: {}\n")
    assert load_project(project).security_dir == tmp_path / "st" / "security"


def test_tokens_are_stored_hashed_shown_once_and_revoked_at_once(tmp_path: Path) -> None:
    store = TokenStore(tmp_path / "tokens.json")
    token = store.create("alice", "designer")
    text = (tmp_path / "tokens.json").read_text()
    assert token not in text and json.loads(text)["tokens"][0]["name"] == "alice"
    assert stat.S_IMODE((tmp_path / "tokens.json").stat().st_mode) == 0o600
    assert store.identify(token) == Identity("alice", "token", ("designer",))
    assert store.identify(token + "x") is None
    other = TokenStore(tmp_path / "tokens.json")  # another process's view of the same file
    with pytest.raises(Exception, match="a token named 'alice' exists already"):
        other.create("alice", "viewer")
    assert other.revoke("alice") and not other.revoke("alice")
    assert store.identify(token) is None  # the first store sees the file change


def test_a_token_store_behind_a_link_is_changed_where_it_lives_keeping_its_owner(tmp_path: Path) -> None:
    """deploy/certs.sh's arrangement: tokens.json links into a folder that containers mount, whose user owns it."""
    folder = tmp_path / "tokens"
    folder.mkdir()
    (folder / "tokens.json").write_text('{"version": 1, "tokens": []}')
    (tmp_path / "tokens.json").symlink_to("tokens/tokens.json")
    if os.geteuid() == 0:  # as root, hand the file to another user, as certs.sh does (uid 10001)
        os.chown(folder / "tokens.json", 10001, 10001)
    store = TokenStore(tmp_path / "tokens.json")
    token = store.create("ci", "admin")
    assert (tmp_path / "tokens.json").is_symlink()  # the link stays; the file it names changed
    assert json.loads((folder / "tokens.json").read_text())["tokens"][0]["name"] == "ci"
    assert sorted(p.name for p in folder.iterdir()) == ["tokens.json"]  # no temporary file left behind
    mounted = TokenStore(folder / "tokens.json")  # what a container reads
    assert mounted.identify(token) == Identity("ci", "token", ("admin",))
    st = (folder / "tokens.json").stat()
    assert stat.S_IMODE(st.st_mode) == 0o600
    if os.geteuid() == 0:
        assert (st.st_uid, st.st_gid) == (10001, 10001)
    assert store.revoke("ci") and mounted.identify(token) is None


def test_certificates_carry_their_identity_and_keys_are_private(tmp_path: Path) -> None:
    ca_path = pki.init_ca(tmp_path, project="door")
    issued = pki.issue(tmp_path, "glass", dns=["glass.lab"], ips=["10.0.0.5"])
    cert = x509.load_pem_x509_certificate(issued.cert.read_bytes())
    ca = x509.load_pem_x509_certificate(ca_path.read_bytes())
    assert cert.issuer == ca.subject
    ca_key = ca.public_key()
    assert isinstance(ca_key, ec.EllipticCurvePublicKey)
    cert.verify_directly_issued_by(ca)  # signed by the project CA
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.DNSName) == ["glass", "localhost", "glass.lab"]
    assert [str(i) for i in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1", "::1", "10.0.0.5"]
    for key in (issued.key, tmp_path / pki.CA_KEY):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600
    assert [c.name for c in pki.listing(tmp_path)] == ["glass"]
    with pytest.raises(pki.PkiError, match="--ip 'ten' is not an IP address"):
        pki.issue(tmp_path, "cost", ips=["ten"])
