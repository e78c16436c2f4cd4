"""The door project as containers (deploy/compose.yaml), driven from the host: `make test-deploy` runs these.

The stack is a copy of deploy/compose.yaml and deploy/door.yaml in a temporary folder, with certificates and a
token of its own and ports of its own, under a compose project name of its own, so that it never meets a stack
someone else runs here. Every wait is on an event: a health service's Watch stream, or podman's events.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from loom._exceptions import LoomError, PermissionDenied, Unauthenticated
from loom.client import SolverClient
from loom.credentials import Credentials
from loom.events import ModelStarted

pytestmark = pytest.mark.skipif(os.environ.get("LOOM_TEST_DEPLOY") != "1",
                                reason="the container tests run under `make test-deploy` (LOOM_TEST_DEPLOY=1)")

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
IMAGE = os.environ.get("LOOM_IMAGE", "localhost/loom:dev")
CONF = os.environ.get("CONTAINERS_CONF", str(ROOT / "deploy/container/containers.conf"))
UP_TIMEOUT = 300.0  # the first start of six containers on two cores, CadQuery's import among them


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(*argv: str, env: dict | None = None, check: bool = True) -> subprocess.CompletedProcess:
    done = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=ROOT)
    if check and done.returncode:
        raise AssertionError(f"{' '.join(argv)}: exit {done.returncode}\n{done.stdout}\n{done.stderr}")
    return done


def wait_serving(address: str, timeout: float) -> None:
    """Until the health service at ``address`` (plaintext) says SERVING: its Watch stream, which waits to connect."""
    with grpc.insecure_channel(address) as channel:
        stream = health_pb2_grpc.HealthStub(channel).Watch(health_pb2.HealthCheckRequest(), timeout=timeout,
                                                           wait_for_ready=True)
        for reply in stream:
            if reply.status == health_pb2.HealthCheckResponse.SERVING:
                stream.cancel()
                return
    raise AssertionError(f"{address}: the health stream ended before SERVING")


class Stack:
    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.name = f"loomtest{os.getpid()}"
        self.ports = {"LOOM_SOLVER_PORT": _free_port(), "LOOM_SOLVER_TLS_PORT": _free_port(),
                      "LOOM_SOLVER_HEALTH_PORT": _free_port()}
        self.env = {**os.environ, "CONTAINERS_CONF": CONF, "LOOM_IMAGE": IMAGE,
                    **{k: str(v) for k, v in self.ports.items()}}
        self.solver = f"127.0.0.1:{self.ports['LOOM_SOLVER_PORT']}"
        self.health = f"127.0.0.1:{self.ports['LOOM_SOLVER_HEALTH_PORT']}"
        self.ca = folder / "secrets/ca.crt"
        self.token = ""

    def compose(self, *args: str, check: bool = True) -> subprocess.CompletedProcess:
        return _run(str(BIN / "podman-compose"), "-p", self.name, "-f", str(self.folder / "compose.yaml"), *args,
                    env=self.env, check=check)

    def podman(self, *args: str, check: bool = True) -> subprocess.CompletedProcess:
        return _run("podman", *args, env=self.env, check=check)

    def container(self, service: str, replica: int = 1) -> str:
        return f"{self.name}_{service}_{replica}"

    def pid(self, container: str) -> int:
        return int(self.podman("inspect", "--format", "{{.State.Pid}}", container).stdout)

    @staticmethod
    def since() -> str:
        """Now, for ``podman events --since`` (RFC 3339, to the microsecond)."""
        return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")

    def wait_started(self, container: str, since: str, timeout: float = 120.0) -> None:
        """Until podman reports ``container`` started (again) since ``since``: its event stream, not a poll."""
        events = subprocess.Popen(["podman", "events", "--since", since, "--filter", f"container={container}",
                                   "--filter", "event=start", "--format", "{{.Name}}"],
                                  stdout=subprocess.PIPE, text=True, env=self.env)
        try:
            line = _first_line(events, timeout)
            assert line.strip() == container, f"no start event of {container} within {timeout:g} s"
        finally:
            events.kill()
            events.wait()
            events.stdout.close()

    def wait_model_serving(self, container: str, timeout: float = 120.0) -> None:
        """Until the model host in ``container`` serves health (its plaintext port, inside the container)."""
        self.podman("exec", container, "python", "-c",
                    "import sys, grpc; from grpc_health.v1 import health_pb2 as h, health_pb2_grpc as g\n"
                    "c = grpc.insecure_channel('127.0.0.1:8081')\n"
                    f"s = g.HealthStub(c).Watch(h.HealthCheckRequest(), timeout={timeout}, wait_for_ready=True)\n"
                    "sys.exit(0 if any(r.status == h.HealthCheckResponse.SERVING for r in s) else 1)")

    def create_token(self, name: str, role: str) -> str:
        return _run(str(BIN / "loom"), "token", "create", name, "--role", role, "--project",
                    str(self.folder / "door.yaml")).stdout.strip()

    def client(self, token: str = "") -> SolverClient:
        return SolverClient(self.solver, credentials=Credentials(ca=str(self.ca), token=token or self.token))

    def cli(self, *args: str) -> subprocess.CompletedProcess:
        env = {**os.environ, "LOOM_SOLVER": self.solver, "LOOM_TLS_CA": str(self.ca), "LOOM_TOKEN": self.token}
        return _run(str(BIN / "loom"), *args, env=env, check=False)


def _first_line(process: subprocess.Popen, timeout: float) -> str:
    """The first line ``process`` writes, or "" after ``timeout`` seconds."""
    import selectors

    with selectors.DefaultSelector() as sel:
        sel.register(process.stdout, selectors.EVENT_READ)
        return process.stdout.readline() if sel.select(timeout) else ""


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    if _run("podman", "image", "exists", IMAGE, env={**os.environ, "CONTAINERS_CONF": CONF}, check=False).returncode:
        pytest.fail(f"no image {IMAGE}: build it with deploy/build-image.sh (make test-deploy does)")
    folder = tmp_path_factory.mktemp("compose")
    for name in ("compose.yaml", "door.yaml"):
        shutil.copy(ROOT / "deploy" / name, folder / name)
    s = Stack(folder)
    env = {**os.environ, "LOOM_DEPLOY_DIR": str(folder)}
    _run(str(ROOT / "deploy/certs.sh"), env=env)
    s.token = s.create_token("ci", "admin")  # after certs.sh, as deploy/README.md says: the file keeps its owner
    try:
        s.compose("up", "-d")
        wait_serving(s.health, UP_TIMEOUT)
        yield s
    finally:
        logs = s.compose("logs", check=False)
        out = ROOT / "out/deploy"
        out.mkdir(parents=True, exist_ok=True)
        (out / "compose-test.log").write_text(logs.stdout + logs.stderr)
        s.compose("down", "-v", check=False)


def test_b_pillar_scenario_from_the_host(stack):
    done = stack.cli("run", str(ROOT / "scenarios/b_pillar.yaml"))
    assert done.returncode == 0, done.stdout + done.stderr
    assert "2 passed, 0 failed" in done.stdout


def test_a_token_created_or_revoked_while_the_stack_runs_counts_at_once(stack):
    """The token store's folder is mounted as it is: no restart between `loom token create` and the first call."""
    token = stack.create_token("late", "viewer")
    client = stack.client(token)
    try:
        head = client.head()  # accepted: the solver read the store again when the file changed
        assert head >= 1
        with pytest.raises(PermissionDenied, match="may not write form.b_pillar_scale"):  # a viewer reads only
            client.propagate({"form.b_pillar_scale": 1.1})
        _run(str(BIN / "loom"), "token", "revoke", "late", "--project", str(stack.folder / "door.yaml"))
        with pytest.raises(Unauthenticated):
            client.head()
    finally:
        client.close()


def test_glass_replicas_answer_behind_one_name(stack):
    """Both replicas serve; one killed mid-propagation, the other answers it (round_robin and the retries)."""
    for replica in (1, 2):
        stack.wait_model_serving(stack.container("glass", replica))
    client = stack.client()
    try:
        head = client.head()
        since = stack.since()
        killed = []

        def kill_one(event) -> None:  # noqa: ANN001
            if isinstance(event, ModelStarted) and event.model == "glass" and not killed:
                killed.append(stack.container("glass", 1))
                os.kill(stack.pid(killed[0]), signal.SIGKILL)

        result = client.propagate({"form.b_pillar_scale": 1.2}, on_event=kill_one)
        assert killed and result.revision == head + 1
        stack.wait_started(killed[0], since)
        stack.wait_model_serving(killed[0])
    finally:
        client.close()


def test_model_killed_mid_propagation_fails_cleanly_and_comes_back(stack):
    """Every container of glass killed as glass starts: the propagation fails naming glass and commits nothing;
    the restart policy brings the containers back, and the next propagation commits."""
    glass = [stack.container("glass", 1), stack.container("glass", 2)]
    for name in glass:
        stack.wait_model_serving(name)
    client = stack.client()
    try:
        head = client.head()
        before = client.get(["glass.pane_height", "cost.unit_cost"])
        since = stack.since()
        killed = []

        def kill_glass(event) -> None:  # noqa: ANN001
            if isinstance(event, ModelStarted) and event.model == "glass" and not killed:
                for name in glass:
                    os.kill(stack.pid(name), signal.SIGKILL)
                    killed.append(name)

        with pytest.raises(LoomError) as failure:
            client.propagate({"form.b_pillar_scale": 1.3}, on_event=kill_glass)
        assert killed == glass
        assert "glass" in str(failure.value), failure.value
        assert client.head() == head  # nothing committed
        assert client.get(["glass.pane_height", "cost.unit_cost"]) == before
        for name in glass:
            stack.wait_started(name, since)
            stack.wait_model_serving(name)
        result = client.propagate({"form.b_pillar_scale": 1.3})
        assert result.revision == head + 1
    finally:
        client.close()


def test_solver_restarted_keeps_every_revision(stack):
    client = stack.client()
    try:
        revisions = [(r.revision, r.message) for r in client.log()]
        assert len(revisions) >= 3
    finally:
        client.close()
    solver = stack.container("solver")
    stack.podman("stop", solver)
    stack.podman("start", solver)
    wait_serving(stack.health, UP_TIMEOUT)
    client = stack.client()
    try:
        assert [(r.revision, r.message) for r in client.log()] == revisions
        done = stack.cli("get", "form.b_pillar_scale", "--json")
        assert done.returncode == 0 and "1.3" in done.stdout, done.stdout + done.stderr
    finally:
        client.close()
