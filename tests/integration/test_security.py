"""A secured project, over real TLS: certificates, tokens, roles, refused callers, the journal's author.

The project is tests/integration/projects/secure_pump.yaml, started with `loom up`
(which makes its CA and every child's certificate).  Each refusal is checked twice:
the status the caller gets, and that the journal did not move.
"""

from __future__ import annotations

import json
import os
import socket
import ssl
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from prometheus_client.parser import text_string_to_metric_families

from loom import pki
from loom._exceptions import PermissionDenied, Unauthenticated
from loom.client import SolverClient
from loom.credentials import Credentials
from loom.v1 import model_pb2, model_pb2_grpc, solver_pb2, solver_pb2_grpc

from .conftest import EXAMPLES, PROJECTS, cli_env, loom, tool

PROJECT = PROJECTS / "secure_pump.yaml"


@dataclass
class Secured:
    run_dir: Path
    data: dict
    security_dir: Path

    def loom(self, *args: str, **kw) -> subprocess.CompletedProcess[str]:  # noqa: ANN003
        return loom(self.run_dir, *args, **kw)


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Secured]:
    """One secured project for the module: every test leaves it as it found it, or checks relative to now."""
    base = tmp_path_factory.mktemp("secured")
    run_dir = base / ".loom"
    proc = loom(run_dir, "up", str(PROJECT), "--state-dir", str(base / "state"))
    assert proc.returncode == 0, proc.stderr
    data = json.loads((run_dir / "up.json").read_text())
    yield Secured(run_dir, data, Path(data["security"]["dir"]))
    loom(run_dir, "down")


def _token(running, name: str, role: str) -> str:  # noqa: ANN001
    proc = running.loom("token", "create", name, "--role", role, check=True)
    token = proc.stdout.strip()
    assert token.startswith("loom_") and token not in proc.stderr
    return token


def _as(running, token: str) -> SolverClient:  # noqa: ANN001
    return SolverClient(running.data["security"]["solver_token"],
                        credentials=Credentials(ca=running.data["security"]["ca"], token=token), timeout=30)


def _head(running, token: str) -> tuple[int, float]:  # noqa: ANN001
    """(head revision, pump.shutoff_head) as the solver reports them."""
    with _as(running, token) as client:
        revision, values = client.get_values(["pump.shutoff_head"])
    return revision, values["pump.shutoff_head"][0]


def test_loom_up_issues_every_child_a_certificate_with_a_private_key(secured) -> None:  # noqa: ANN001
    names = {c.name for c in pki.listing(secured.security_dir)} - {"evolution", "modbus"}  # other tests issue those
    assert names == {"solver", "pump", "pipe"}
    for name in names:
        key = pki.paths(secured.security_dir, name).key
        assert key.stat().st_mode & 0o777 == 0o600, name
    ca_key = secured.security_dir / pki.CA_KEY
    assert ca_key.stat().st_mode & 0o777 == 0o600
    # no key material in any log or in the journal's folder outside the security folder
    secrets = [pki.paths(secured.security_dir, n).key.read_bytes().splitlines()[1] for n in names]
    for log in secured.run_dir.glob("logs/*.log"):
        text = log.read_bytes()
        assert not any(s in text for s in secrets), log


def test_a_token_without_the_write_role_is_denied_and_nothing_changes(secured) -> None:  # noqa: ANN001
    fitter = _token(secured, "alice", "pipe_fitter")  # may write pipe.* only
    before = _head(secured, fitter)
    with _as(secured, fitter) as client, pytest.raises(PermissionDenied) as denied:
        client.propagate({"pump.shutoff_head": 45.0})
    assert denied.value.message == "token 'alice' (roles: pipe_fitter) may not write pump.shutoff_head"
    assert _head(secured, fitter) == before
    # the CLI says the same, exit 1, and reports the code in JSON
    env = {"LOOM_TOKEN": fitter}
    proc = _cli(secured, env, "set", "pump.shutoff_head=45", "--json")
    assert proc.returncode == 1
    error = json.loads(proc.stderr)["error"]
    assert (error["code"], error["reason"]) == ("PERMISSION_DENIED", "PERMISSION_DENIED")
    assert "alice" in error["message"] and "pump.shutoff_head" in error["message"]
    assert _head(secured, fitter) == before


def test_with_the_role_the_change_commits_and_the_author_is_the_tokens_name(secured) -> None:  # noqa: ANN001
    operator = _token(secured, "bob", "operator")
    revision, _ = _head(secured, operator)
    proc = _cli(secured, {"LOOM_TOKEN": operator}, "set", "pump.shutoff_head=45", "--author", "mallory")
    assert proc.returncode == 0, proc.stderr
    with _as(secured, operator) as client:
        head, values = client.get_values(["pump.shutoff_head"])
        assert (head, values["pump.shutoff_head"][0]) == (revision + 1, 45.0)
        record = client.log()[0]
    assert record.author == "bob"  # the authenticated identity, never the self-declared "mallory"


def test_callers_without_an_identity_are_refused(secured) -> None:  # noqa: ANN001
    ca = secured.data["security"]["ca"]
    token_port = secured.data["security"]["solver_token"]
    # no token on the token port
    with SolverClient(token_port, credentials=Credentials(ca=ca), timeout=10) as client, \
            pytest.raises(Unauthenticated, match="no identity"):
        client.get(["pump.shutoff_head"])
    # a made-up token
    with SolverClient(token_port, credentials=Credentials(ca=ca, token="loom_forged"), timeout=10) as client, \
            pytest.raises(Unauthenticated, match="not valid"):
        client.get(["pump.shutoff_head"])
    # a revoked one
    token = _token(secured, "carol", "viewer")
    secured.loom("token", "revoke", "carol", check=True)
    with _as(secured, token) as client, pytest.raises(Unauthenticated):
        client.get(["pump.shutoff_head"])


def _rpc_code(address: str, credentials: grpc.ChannelCredentials | None, **options) -> grpc.StatusCode:  # noqa: ANN003
    opts = list(options.items())
    channel = grpc.secure_channel(address, credentials, options=opts) if credentials else \
        grpc.insecure_channel(address)
    with channel:
        try:
            solver_pb2_grpc.SolverServiceStub(channel).DescribeProject(solver_pb2.DescribeProjectRequest(), timeout=5)
        except grpc.RpcError as exc:
            return exc.code()
    return grpc.StatusCode.OK


def test_a_plaintext_client_and_a_wrong_certificate_are_refused(secured, tmp_path: Path) -> None:  # noqa: ANN001
    solver = secured.data["solver"]
    assert _rpc_code(solver, None) == grpc.StatusCode.UNAVAILABLE
    assert _rpc_code(secured.data["security"]["solver_token"], None) == grpc.StatusCode.UNAVAILABLE
    # a certificate of another CA, named as the solver itself
    pki.init_ca(tmp_path / "rogue")
    rogue = pki.issue(tmp_path / "rogue", "solver")
    ca = Path(secured.data["security"]["ca"]).read_bytes()
    creds = grpc.ssl_channel_credentials(ca, rogue.key.read_bytes(), rogue.cert.read_bytes())
    assert _rpc_code(solver, creds, **{"grpc.ssl_target_name_override": "solver"}) == grpc.StatusCode.UNAVAILABLE
    # a certificate of the project gets in (mutual TLS works), and then its roles decide: the pump's has none
    pump = pki.paths(secured.security_dir, "pump")
    creds = grpc.ssl_channel_credentials(ca, pump.key.read_bytes(), pump.cert.read_bytes())
    assert _rpc_code(solver, creds, **{"grpc.ssl_target_name_override": "solver"}) == grpc.StatusCode.PERMISSION_DENIED
    # the project grants `evolution` the viewer role
    secured.loom("certs", "issue", "evolution", check=True)
    evolution = pki.paths(secured.security_dir, "evolution")
    creds = grpc.ssl_channel_credentials(ca, evolution.key.read_bytes(), evolution.cert.read_bytes())
    assert _rpc_code(solver, creds, **{"grpc.ssl_target_name_override": "solver"}) == grpc.StatusCode.OK


def test_a_model_host_serves_only_the_solver_and_health_to_anyone(secured) -> None:  # noqa: ANN001
    ca = Path(secured.data["security"]["ca"]).read_bytes()
    pump = next(c for c in secured.data["children"] if c["name"] == "pump")
    pipe = pki.paths(secured.security_dir, "pipe")  # a valid certificate of the project, but not the solver's
    creds = grpc.ssl_channel_credentials(ca, pipe.key.read_bytes(), pipe.cert.read_bytes())
    with grpc.secure_channel(pump["address"], creds, options=[("grpc.ssl_target_name_override", "pump")]) as ch:
        with pytest.raises(grpc.RpcError) as denied:
            model_pb2_grpc.ModelServiceStub(ch).DescribeModel(model_pb2.DescribeModelRequest(), timeout=5)
        assert denied.value.code() == grpc.StatusCode.PERMISSION_DENIED
        assert "certificate 'pipe' may not call /loom.v1.ModelService/DescribeModel" in denied.value.details()
        # health, over the same mutual TLS, answers whoever asks
        status = health_pb2_grpc.HealthStub(ch).Check(health_pb2.HealthCheckRequest(), timeout=5)
        assert status.status == health_pb2.HealthCheckResponse.SERVING
    # the plaintext health port answers health and nothing else
    with grpc.insecure_channel(f"127.0.0.1:{pump['health_port']}") as ch:
        assert health_pb2_grpc.HealthStub(ch).Check(health_pb2.HealthCheckRequest(), timeout=5).status == \
            health_pb2.HealthCheckResponse.SERVING
        with pytest.raises(grpc.RpcError) as refused:
            model_pb2_grpc.ModelServiceStub(ch).DescribeModel(model_pb2.DescribeModelRequest(), timeout=5)
        assert refused.value.code() == grpc.StatusCode.UNAUTHENTICATED
    probe = tool("grpc-health-probe")
    ok = subprocess.run([probe, "-addr", f"127.0.0.1:{pump['health_port']}"], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr


def test_loom_status_reads_health_of_a_secured_project(secured) -> None:  # noqa: ANN001
    proc = secured.loom("status", "--json", check=True)
    services = json.loads(proc.stdout)["services"]
    assert {s["name"]: s["health"] for s in services} == {"pump": "SERVING", "pipe": "SERVING", "solver": "SERVING"}


def test_certificates_rotate_without_a_restart(secured) -> None:  # noqa: ANN001
    """Issue the solver a new certificate: new connections get it, the old one stays valid until it expires."""
    from cryptography import x509

    solver_files = pki.paths(secured.security_dir, "solver")
    old_serial = x509.load_pem_x509_certificate(solver_files.cert.read_bytes()).serial_number
    secured.loom("certs", "issue", "solver", "--dns", "solver.example", check=True)
    new = x509.load_pem_x509_certificate(solver_files.cert.read_bytes())
    assert new.serial_number != old_serial
    served = _served_certificate(secured.data["solver"].split(":")[1], secured.data["security"]["ca"])
    assert served.serial_number == new.serial_number
    assert "solver.example" in served.extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value.get_values_for_type(x509.DNSName)
    token = _token(secured, "dave", "viewer")
    assert _head(secured, token)[0] >= 1  # the token port too, on its own reloaded configuration


def _served_certificate(port: str, ca: str):  # noqa: ANN202
    """The certificate the server presents now, read with Python's ssl module (a TLS client other than gRPC's).

    The solver's port is mutual TLS, so this client shows a certificate of the project (the pump's).
    """
    from cryptography import x509

    context = ssl.create_default_context(cafile=ca)
    files = pki.paths(Path(ca).parent, "pump")
    context.load_cert_chain(files.cert, files.key)
    with socket.create_connection(("127.0.0.1", int(port)), timeout=5) as sock, \
            context.wrap_socket(sock, server_hostname="solver") as tls:
        der = tls.getpeercert(binary_form=True)
    return x509.load_der_x509_certificate(der)


def _cli(running, env: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:  # noqa: ANN001
    return subprocess.run([sys.executable, "-m", "loom", *args], capture_output=True, text=True,
                          env={**cli_env(running.run_dir), **env}, timeout=120, cwd=running.run_dir.parent)


def test_a_server_refuses_plaintext_off_loopback_in_one_line(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "loom.services.model_host", "--model", "loom.models.pump:Pump",
                           "--host", "0.0.0.0", "--port", "0"], capture_output=True, text=True, timeout=60,
                          env={**os.environ})
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines == ["loom-model-host: refusing to serve on 0.0.0.0 without TLS: give --tls-cert, --tls-key and "
                     "--tls-ca (`loom certs issue NAME`), or --insecure to serve plaintext to anyone who reaches it"]


def test_certs_and_tokens_name_what_is_wrong(tmp_path: Path) -> None:
    run_dir = tmp_path / ".loom"
    proc = loom(run_dir, "certs", "issue", "glass", "--dir", str(tmp_path / "none"))
    assert proc.returncode == 1 and f"no project CA in {tmp_path / 'none'}/" in proc.stderr
    assert loom(run_dir, "certs", "init", "--dir", str(tmp_path / "pki")).returncode == 0
    again = loom(run_dir, "certs", "init", "--dir", str(tmp_path / "pki"))
    assert again.returncode == 1 and "exists already" in again.stderr
    bad = loom(run_dir, "certs", "issue", "no such name", "--dir", str(tmp_path / "pki"))
    assert bad.returncode == 1 and "identity 'no such name'" in bad.stderr
    role = loom(run_dir, "token", "create", "eve", "--role", "emperor", "--project", str(PROJECT))
    assert role.returncode == 1 and "--role 'emperor': no such role" in role.stderr


def test_evolution_commits_as_its_own_identity_for_a_caller_with_evolve(up, tmp_path: Path) -> None:  # noqa: ANN001
    """The door project, secured: a designer's token may commit an evolved form, a viewer's may not."""
    door = EXAMPLES / "door"
    text = (door / "project.yaml").read_text()
    project = tmp_path / "door.yaml"
    project.write_text(text.replace("solver:\n", "security:\n"
                                    "  roles:\n"
                                    "    designer: {write: [form.*], evolve: true}\n"
                                    "  grants:\n"
                                    "    evolution: {write: [form.*]}\n"
                                    "solver:\n", 1))
    run = up(project)
    designer = run.loom("token", "create", "alice", "--role", "designer", check=True).stdout.strip()
    viewer = run.loom("token", "create", "vic", "--role", "viewer", check=True).stdout.strip()
    try:
        run.loom("evolve", "serve", check=True)
        genes = str(door / "genes.yaml")
        anonymous = run.loom("evolve", "start", genes, "--seed", "5")
        assert anonymous.returncode == 1 and "no identity" in anonymous.stderr
        as_alice, as_vic = _evolve_as(run, designer), _evolve_as(run, viewer)
        proc = as_vic("start", genes, "--seed", "5", "--rate", "0.1", "--json")  # reading and breeding: any role
        assert proc.returncode == 0, proc.stderr
        started = json.loads(proc.stdout)
        head = json.loads(run.loom("log", "--json", env={"LOOM_TOKEN": viewer}, check=True).stdout)[0]["revision"]
        denied = as_vic("--session", started["session"], "commit", "2")
        assert denied.returncode == 1
        assert "token 'vic' (roles: viewer) may not commit an evolved variant" in denied.stderr
        proc = as_alice("--session", started["session"], "commit", "2", "--json")
        assert proc.returncode == 0, proc.stderr
        committed = json.loads(proc.stdout)
        assert committed["revision"] == head + 1
        record = json.loads(run.loom("log", "--json", env={"LOOM_TOKEN": viewer}, check=True).stdout)[0]
        assert record["revision"] == head + 1 and record["author"] == "evolution"
        assert record["message"].endswith("for alice")
    finally:
        run.loom("evolve", "stop")


def _evolve_as(run, token: str):  # noqa: ANN001, ANN202
    def call(*args: str) -> subprocess.CompletedProcess[str]:
        return run.loom("evolve", *args, env={"LOOM_TOKEN": token})
    return call


def test_the_modbus_bridge_writes_as_its_own_identity_within_its_grant(secured) -> None:  # noqa: ANN001
    from pymodbus.client import ModbusTcpClient

    from .test_modbus import Process, f32

    viewer = _token(secured, "erin", "viewer")
    bridge = Process([sys.executable, "-m", "loom", "modbus", "serve", str(EXAMPLES / "pump" / "modbus.yaml"),
                      "--port", "0"], env=cli_env(secured.run_dir))
    try:
        port = int(bridge.wait_for(r"serving Modbus TCP on 127\.0\.0\.1:(\d+)").group(1))
        with ModbusTcpClient("127.0.0.1", port=port) as modbus:
            head, _ = _head(secured, viewer)
            assert not modbus.write_registers(0, f32(41.0), device_id=1).isError()  # pump.shutoff_head: granted
            assert _head(secured, viewer) == (head + 1, 41.0)
            with _as(secured, viewer) as client:
                record = client.log(limit=1)[0]
            assert record.author == "modbus" and record.message.startswith("written over Modbus TCP by 127.0.0.1:")
            # pipe.static_head is in the map but not in the bridge's grant: refused, as a Modbus exception
            refused = modbus.write_register(4, 550, device_id=1)
            assert refused.isError()
            assert _head(secured, viewer) == (head + 1, 41.0)
        bridge.wait_for(r"may not write pipe\.static_head")
    finally:
        assert bridge.stop() == 0, bridge.output
    assert pki.paths(secured.security_dir, "modbus").cert.exists()


def _scrape(port: int, context: ssl.SSLContext, server: str) -> str:
    """GET /metrics over TLS from 127.0.0.1:``port``, the server proving it is ``server``; the body."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as raw, \
            context.wrap_socket(raw, server_hostname=server) as tls:
        tls.sendall(f"GET /metrics HTTP/1.0\r\nHost: {server}\r\n\r\n".encode())
        reply = b""
        while chunk := tls.recv(65536):
            reply += chunk
    head, _, body = reply.partition(b"\r\n\r\n")
    assert head.split(b" ")[1] == b"200", head
    return body.decode()


def test_the_metrics_of_a_secured_project_are_served_over_mutual_tls_only(tmp_path: Path) -> None:
    """Off loopback every caller has an identity: a scraper too, with a certificate of the project CA."""
    run_dir = tmp_path / ".loom"
    up = loom(run_dir, "up", str(PROJECT), "--state-dir", str(tmp_path / "state"), env={"LOOM_METRICS_PORT": "0"})
    assert up.returncode == 0, up.stderr
    try:
        data = json.loads((run_dir / "up.json").read_text())
        ca = data["security"]["ca"]
        loom(run_dir, "certs", "issue", "prometheus", check=True)
        scraper = pki.paths(data["security"]["dir"], "prometheus")
        trusted = ssl.create_default_context(cafile=ca)
        trusted.load_cert_chain(scraper.cert, scraper.key)
        for name, server in (("solver", data["security"]["solver_name"]), ("pump", "pump")):
            port = int((run_dir / "ports" / f"{name}.port.metrics").read_text())
            families = {f.name for f in text_string_to_metric_families(_scrape(port, trusted, server))}
            assert "loom_model_evaluation_seconds" in families, (name, families)
            anonymous = ssl.create_default_context(cafile=ca)  # no certificate of its own
            with pytest.raises((ssl.SSLError, ConnectionResetError, BrokenPipeError)):
                _scrape(port, anonymous, server)
            with socket.create_connection(("127.0.0.1", port), timeout=10) as plain:  # plain HTTP: no answer
                plain.sendall(b"GET /metrics HTTP/1.0\r\n\r\n")
                try:
                    answer = plain.recv(65536)
                except ConnectionResetError:
                    answer = b""
                assert not answer.startswith(b"HTTP/"), answer[:80]
        assert "(mutual TLS: a certificate of the project CA)" in (run_dir / "logs" / "solver.log").read_text()
    finally:
        loom(run_dir, "down")
