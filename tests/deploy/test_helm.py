"""The Helm chart (deploy/helm/loom): it lints, its manifests are valid Kubernetes (kubeconform -strict against
the schemas kubernetes-validate ships, offline), they follow the project file they were rendered from, and the
commands they hold run: the model hosts and the solver of a rendered project, started with the very command
lines, files and ports of the manifests, serve their probes and commit a propagation.

Needs helm and kubeconform (`make helm-tools`: .tools/bin) and kubernetes-validate; skips without them.
"""

from __future__ import annotations

import base64
import importlib.util
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
import yaml
from grpc_health.v1 import health_pb2, health_pb2_grpc

from loom import project as loom_project
from loom.access import TokenStore
from loom.client import SolverClient
from loom.credentials import Credentials

ROOT = Path(__file__).resolve().parents[2]
CHART = ROOT / "deploy" / "helm" / "loom"
TOOLS = ROOT / "deploy" / "helm" / "tools"
DOOR = ROOT / "examples" / "door" / "project.yaml"
PUMP = ROOT / "examples" / "pump" / "project.yaml"
SECURE_PUMP = ROOT / "tests" / "integration" / "projects" / "secure_pump.yaml"
SCHEMA_LOCATION = "{{ .NormalizedKubernetesVersion }}-local{{ .StrictSuffix }}/{{ .ResourceKind }}{{ .KindSuffix }}.json"
#: The oldest Kubernetes the chart supports (Chart.yaml kubeVersion: native gRPC probes are GA from 1.27).
OLDEST = "1.27.0"


def _tool(name: str) -> str:
    path = ROOT / ".tools" / "bin" / name
    found = str(path) if path.exists() else shutil.which(name)
    if found is None:
        pytest.skip(f"{name} is not installed (make helm-tools)")
    return found


def _module(name: str, path: Path):  # noqa: ANN202
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def helm() -> str:
    return _tool("helm")


@pytest.fixture(scope="module")
def kubeconform() -> str:
    return _tool("kubeconform")


@pytest.fixture(scope="module")
def schemas(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[str]]:
    """Kubernetes' strict schemas, read offline: the oldest supported version and the newest shipped."""
    pytest.importorskip("kubernetes_validate", reason="kubernetes-validate is not installed (make helm-tools)")
    kube_schemas = _module("kube_schemas", TOOLS / "kube_schemas.py")
    cached = ROOT / ".tools" / "kubernetes-json-schema"
    out = cached if cached.parent.is_dir() else tmp_path_factory.mktemp("kubernetes-json-schema")
    versions = [OLDEST, kube_schemas.versions()[-1]]
    for version in versions:
        kube_schemas.convert(out, version)
    return out, versions


@pytest.fixture(scope="module")
def secure_values(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The chart's tls values for secure_pump, made by tools/tls-values.py (a new CA, certificates, a token)."""
    folder = tmp_path_factory.mktemp("security")
    tls_values = _module("tls_values", TOOLS / "tls-values.py")
    tls_values.values(str(SECURE_PUMP), str(folder))  # the CA and every certificate, as the script makes them
    token = TokenStore(folder / "tokens.json").create("carol", "operator")
    (folder / "carol.token").write_text(token)
    out = folder / "tls.yaml"
    assert tls_values.main([str(SECURE_PUMP), "--dir", str(folder), "-o", str(out)]) == 0
    assert out.stat().st_mode & 0o777 == 0o600
    return out, folder


def _render_text(helm: str, project: Path, *args: str, release: str = "demo") -> subprocess.CompletedProcess[str]:
    return subprocess.run([helm, "template", release, str(CHART), "--namespace", "eng", "--set-file",
                           f"project={project}", *args], capture_output=True, text=True, timeout=120)


def _render(helm: str, project: Path, *args: str) -> list[dict]:
    done = _render_text(helm, project, *args)
    assert done.returncode == 0, done.stderr
    return [doc for doc in yaml.safe_load_all(done.stdout) if doc]


def _args(project: Path, secure_values: tuple[Path, Path] | None) -> list[str]:
    if project == SECURE_PUMP:
        assert secure_values is not None
        return ["-f", str(secure_values[0])]
    return ["--set", "insecure=true"]


def _kind(docs: list[dict], kind: str) -> dict[str, dict]:
    return {d["metadata"]["name"]: d for d in docs if d["kind"] == kind}


def _hosted(project: Path) -> dict[str, int]:
    """{model: replicas} of the models the project file hosts (run:)."""
    loaded = loom_project.load_project(project)
    return {name: m.replicas for name, m in loaded.models.items() if m.run}


def _flag(command: list[str], flag: str) -> str:
    return command[command.index(flag) + 1]


PROJECTS = [pytest.param(DOOR, id="door"), pytest.param(PUMP, id="pump"),
            pytest.param(SECURE_PUMP, id="secure_pump")]


@pytest.mark.parametrize("project", PROJECTS)
def test_lint(helm: str, project: Path, secure_values: tuple[Path, Path]) -> None:
    done = subprocess.run([helm, "lint", "--strict", str(CHART), "--set-file", f"project={project}",
                           *_args(project, secure_values)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "1 chart(s) linted, 0 chart(s) failed" in done.stdout


@pytest.mark.parametrize("project", PROJECTS)
def test_kubeconform_strict(helm: str, kubeconform: str, schemas: tuple[Path, list[str]], project: Path,
                            secure_values: tuple[Path, Path]) -> None:
    rendered = _render_text(helm, project, *_args(project, secure_values))
    assert rendered.returncode == 0, rendered.stderr
    folder, versions = schemas
    for version in versions:
        done = subprocess.run([kubeconform, "-strict", "-summary", "-output", "json", "-kubernetes-version", version,
                               "-schema-location", f"{folder}/{SCHEMA_LOCATION}", "-"],
                              input=rendered.stdout, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, f"Kubernetes {version}:\n{done.stdout}{done.stderr}"
        summary = json.loads(done.stdout)["summary"]
        kinds = len([d for d in yaml.safe_load_all(rendered.stdout) if d])
        assert summary == {"valid": kinds, "invalid": 0, "errors": 0, "skipped": 0}, (version, summary)


def test_kubeconform_catches_a_bad_manifest(helm: str, kubeconform: str, schemas: tuple[Path, list[str]]) -> None:
    """The schemas are really read, strictly: an unknown field and a wrong type are refused."""
    rendered = _render_text(helm, PUMP, "--set", "insecure=true").stdout
    bad = rendered.replace("  replicas: 1\n", "  replicas: 1\n  replicaz: 1\n", 1)
    assert bad != rendered
    folder, versions = schemas
    done = subprocess.run([kubeconform, "-strict", "-summary", "-kubernetes-version", versions[-1],
                           "-schema-location", f"{folder}/{SCHEMA_LOCATION}", "-"],
                          input=bad, capture_output=True, text=True, timeout=120)
    assert done.returncode != 0 and "replicaz" in done.stdout, done.stdout


@pytest.mark.parametrize("project", PROJECTS)
def test_objects_follow_the_project(helm: str, project: Path, secure_values: tuple[Path, Path]) -> None:
    docs = _render(helm, project, *_args(project, secure_values))
    hosted = _hosted(project)
    secured = project == SECURE_PUMP
    deployments = _kind(docs, "Deployment")
    services = _kind(docs, "Service")
    # one Deployment, Service and PodDisruptionBudget per hosted model, its replicas the project's
    assert sorted(deployments) == sorted(f"demo-loom-{name}" for name in hosted)
    assert sorted(_kind(docs, "PodDisruptionBudget")) == sorted(deployments)
    for name, replicas in hosted.items():
        d = deployments[f"demo-loom-{name}"]
        assert d["spec"]["replicas"] == replicas
        pod = d["spec"]["template"]["spec"]
        (c,) = pod["containers"]
        command = c["command"]
        assert command[0].startswith("/") and command[1:3] == ["-m", "loom.services.model_host"]
        assert _flag(command, "--name") == name and _flag(command, "--host") == "0.0.0.0"
        health = int(_flag(command, "--health-port"))
        for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
            assert c[probe]["grpc"] == {"port": health}, probe  # plaintext health port: no TLS for the kubelet
        assert c["resources"]["requests"] and c["resources"]["limits"]
        assert c["securityContext"]["readOnlyRootFilesystem"] is True
        assert pod["securityContext"]["runAsNonRoot"] is True
        if secured:
            assert "--insecure" not in command and _flag(command, "--allow") == "solver"
            mount = next(m for m in c["volumeMounts"] if m["name"] == "tls")
            assert _flag(command, "--tls-cert") == f"{mount['mountPath']}/tls.crt"
            secret = next(v for v in pod["volumes"] if v["name"] == "tls")["secret"]["secretName"]
            assert secret == f"demo-loom-tls-{name}"
        else:
            assert "--insecure" in command and "--tls-cert" not in command
        svc = services[f"demo-loom-{name}"]
        assert svc["spec"]["selector"] == d["spec"]["selector"]["matchLabels"]
        assert svc["spec"].get("clusterIP") == ("None" if replicas > 1 else None)  # headless for round_robin
    # the solver: one StatefulSet replica (one writer), its journal on the claim, the project from the ConfigMap
    (solver,) = _kind(docs, "StatefulSet").values()
    assert solver["spec"]["replicas"] == 1
    (claim,) = solver["spec"]["volumeClaimTemplates"]
    pod = solver["spec"]["template"]["spec"]
    (c,) = pod["containers"]
    command = c["command"]
    assert command[1:3] == ["-m", "loom.services.solver"]
    journal = next(m for m in c["volumeMounts"] if m["name"] == claim["metadata"]["name"])
    assert _flag(command, "--state-dir") == journal["mountPath"]
    health = int(_flag(command, "--health-port"))
    assert c["readinessProbe"]["grpc"] == {"port": health} and c["startupProbe"]["grpc"] == {"port": health}
    assert c["livenessProbe"]["tcpSocket"] == {"port": "health"}
    assert {p["name"]: p["containerPort"] for p in c["ports"]}["health"] == health
    assert ("--token-port" in command) == secured and ("--insecure" in command) == (not secured)
    # the project file the solver reads: every hosted model at its Service, nothing else changed
    (config,) = _kind(docs, "ConfigMap").values()
    assert next(v for v in pod["volumes"] if v["name"] == "project")["configMap"]["name"] == config["metadata"]["name"]
    rewritten = yaml.safe_load(config["data"]["project.yaml"])
    original = yaml.safe_load(project.read_text())
    for name, replicas in hosted.items():
        host = f"demo-loom-{name}.eng.svc.cluster.local:50061"
        assert rewritten["models"][name] == {"address": f"dns:///{host}" if replicas > 1 else host}
    assert rewritten["connections"] == original["connections"] and rewritten["name"] == original["name"]
    assert "state" not in rewritten.get("solver", {})
    # the NetworkPolicy: the model pods admit the solver's pods, on the model port, and nobody else
    (policy,) = _kind(docs, "NetworkPolicy").values()
    model_labels = policy["spec"]["podSelector"]["matchLabels"]
    for d in deployments.values():
        assert model_labels.items() <= d["spec"]["template"]["metadata"]["labels"].items()
    assert not model_labels.items() <= solver["spec"]["template"]["metadata"]["labels"].items()
    (rule,) = policy["spec"]["ingress"]
    (peer,) = rule["from"]
    assert peer["podSelector"]["matchLabels"].items() <= solver["spec"]["template"]["metadata"]["labels"].items()
    assert rule["ports"] == [{"port": 50061, "protocol": "TCP"}]
    # certificates as Secrets: one per identity, each with its key, certificate and the CA
    secrets = _kind(docs, "Secret")
    if secured:
        assert sorted(secrets) == sorted(["demo-loom-tokens", "demo-loom-tls-solver",
                                          *(f"demo-loom-tls-{n}" for n in hosted)])
        for name, s in secrets.items():
            if name != "demo-loom-tokens":
                assert s["type"] == "kubernetes.io/tls" and set(s["data"]) == {"tls.crt", "tls.key", "ca.crt"}
    else:
        assert secrets == {}


def test_the_rewritten_project_loads(helm: str, tmp_path: Path) -> None:
    """The solver's project file is one Loom reads, with the models at their Services' addresses."""
    for project in (DOOR, PUMP):
        (config,) = _kind(_render(helm, project, "--set", "insecure=true"), "ConfigMap").values()
        text = config["data"]["project.yaml"]
        if not hasattr(loom_project, "DNS_SCHEME"):  # this checkout's loader predates dns:/// addresses
            text = text.replace("dns:///", "")
        (tmp_path / "p.yaml").write_text(text)
        loaded = loom_project.load_project(tmp_path / "p.yaml")
        assert all(m.address and not m.run for m in loaded.models.values())
        assert loaded.settings == loom_project.load_project(project).settings


def test_external_models_get_nothing(helm: str, tmp_path: Path) -> None:
    project = tmp_path / "mixed.yaml"
    project.write_text(PUMP.read_text().replace('pipe: {run: "loom.models.pump:Pipe"}',
                                                "pipe: {address: pipes.example.com:7000}"))
    docs = _render(helm, project, "--set", "insecure=true")
    assert list(_kind(docs, "Deployment")) == ["demo-loom-pump"]
    (config,) = _kind(docs, "ConfigMap").values()
    assert yaml.safe_load(config["data"]["project.yaml"])["models"]["pipe"] == {"address": "pipes.example.com:7000"}


@pytest.mark.parametrize(("project", "args", "message"), [
    (None, [], "no project file: pass one with --set-file project=PATH"),
    (PUMP, [], "has no security: section"),
    (SECURE_PUMP, [], "the chart needs tls.ca and a certificate"),
    (SECURE_PUMP, ["--set", "insecure=true"], "has a security: section"),
    (PUMP, ["--set", "insecure=true", "--set", "modelOverrides.pipes.workers=2"], "no hosted model (run:) of that name"),
])
def test_refusals_say_what_to_do(helm: str, project: Path | None, args: list[str], message: str) -> None:
    cmd = [helm, "template", "demo", str(CHART), *(["--set-file", f"project={project}"] if project else []), *args]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode != 0 and message in done.stderr, done.stderr


# -- the rendered commands, run ------------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _healthy(port: int, deadline: float) -> bool:
    """Whether the health service on ``port`` says SERVING before ``deadline``: its Watch stream, which waits for
    the server to listen (wait_for_ready) and then reports each change, so nothing is polled."""
    with grpc.insecure_channel(f"127.0.0.1:{port}") as channel:
        try:
            for reply in health_pb2_grpc.HealthStub(channel).Watch(
                    health_pb2.HealthCheckRequest(service=""), timeout=max(deadline - time.monotonic(), 0.1),
                    wait_for_ready=True):
                if reply.status == health_pb2.HealthCheckResponse.SERVING:
                    return True
        except grpc.RpcError:
            return False
    return False


class _Pods:
    """Containers of rendered manifests run as local processes: their command lines, with each mounted volume a
    folder holding what the ConfigMap or Secret puts there, and each port a free one on loopback."""

    def __init__(self, docs: list[dict], root: Path) -> None:
        self.docs, self.root, self.procs = docs, root, []
        self.config = {d["metadata"]["name"]: d for d in docs if d["kind"] in ("ConfigMap", "Secret")}

    def _volume(self, volume: dict, name: str) -> Path:
        folder = self.root / name / volume["name"]
        folder.mkdir(parents=True, exist_ok=True)
        if "configMap" in volume:
            for key, text in self.config[volume["configMap"]["name"]]["data"].items():
                (folder / key).write_text(text)
        elif "secret" in volume:
            for key, data in self.config[volume["secret"]["secretName"]]["data"].items():
                (folder / key).write_bytes(base64.b64decode(data))
        return folder

    def start(self, workload: dict, ports: dict[str, int]) -> subprocess.Popen:
        pod = workload["spec"]["template"]["spec"]
        (c,) = pod["containers"]
        name = workload["metadata"]["name"]
        mounts = {v["name"]: self._volume(v, name) for v in pod["volumes"]}
        for claim in workload["spec"].get("volumeClaimTemplates", []):
            mounts[claim["metadata"]["name"]] = self._volume({"name": claim["metadata"]["name"]}, name)
        paths = {m["mountPath"]: str(mounts[m["name"]]) for m in c["volumeMounts"]}
        by_number = {str(p["containerPort"]): str(ports[p["name"]]) for p in c["ports"]}
        command = [sys.executable, *c["command"][1:]]
        for i, arg in enumerate(command):
            if i == 0:  # this Python, wherever it is (a checkout under /tmp must not be taken for the pod's /tmp)
                continue
            for mount, folder in paths.items():
                if arg == mount or arg.startswith(mount + "/"):
                    command[i] = folder + arg[len(mount):]
            if command[i - 1] in ("--port", "--health-port", "--token-port"):
                command[i] = by_number[arg]
            if arg == "0.0.0.0":
                command[i] = "127.0.0.1"
        env = {**os.environ, **{e["name"]: e["value"] for e in c["env"]}, "HOME": str(mounts["tmp"])}
        with (self.root / f"{name}.log").open("w") as log:
            proc = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        self.procs.append(proc)
        return proc

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}" for p in sorted(self.root.glob("*.log")))

    def stop(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self.procs:
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()


@pytest.fixture
def pods(tmp_path: Path) -> Iterator[list[_Pods]]:
    started: list[_Pods] = []
    yield started
    for p in started:
        p.stop()


@pytest.mark.parametrize("project", [pytest.param(PUMP, id="pump"), pytest.param(SECURE_PUMP, id="secure_pump")])
def test_rendered_commands_run(helm: str, project: Path, secure_values: tuple[Path, Path], tmp_path: Path,
                               pods: list[_Pods]) -> None:
    """The Deployments' and the StatefulSet's containers, run as they are written (only the ports are moved to
    free ones and the mounts to folders): models and solver start, probes' health ports answer SERVING, the
    solver reaches the models at the addresses of the ConfigMap's project file, and a change commits."""
    models = {name: {"grpc": _free_port(), "health": _free_port()} for name in _hosted(project)}
    addresses = [f"--set=addresses.{name}=127.0.0.1:{p['grpc']}" for name, p in models.items()]
    docs = _render(helm, project, *_args(project, secure_values), *addresses)
    running = _Pods(docs, tmp_path)
    pods.append(running)
    deployments = _kind(docs, "Deployment")
    for name, ports in models.items():
        running.start(deployments[f"demo-loom-{name}"], ports)
    deadline = time.monotonic() + 60
    for name, ports in models.items():
        assert _healthy(ports["health"], deadline), running.logs()
    (solver,) = _kind(docs, "StatefulSet").values()
    solver_ports = {"grpc": _free_port(), "grpc-token": _free_port(), "health": _free_port()}
    proc = running.start(solver, solver_ports)
    assert _healthy(solver_ports["health"], time.monotonic() + 60), running.logs()
    assert proc.poll() is None
    if project == SECURE_PUMP:
        folder = secure_values[1]
        credentials = Credentials(ca=str(folder / "ca.crt"), token=(folder / "carol.token").read_text())
        address = f"127.0.0.1:{solver_ports['grpc-token']}"  # a person, with the token the chart's Secret holds
    else:
        credentials, address = None, f"127.0.0.1:{solver_ports['grpc']}"
    with SolverClient(address, credentials=credentials, timeout=60) as client:
        result = client.propagate({"pump.shutoff_head": 45.0})
        assert result.revision >= 1
        (value,) = client.get(["pump.shutoff_head"]).values()
        assert value == pytest.approx(45.0)
    # the journal is in the claim's folder, where --state-dir put it
    assert list((tmp_path / solver["metadata"]["name"]).glob("journal/journal.sqlite3*")), running.logs()


# -- podman kube play of the rendered door ----------------------------------------------------------------------
#: The Loom image (deploy/build-image.sh builds localhost/loom:dev); LOOM_IMAGE names another.
IMAGE = os.environ.get("LOOM_IMAGE", "localhost/loom:dev")
CONTAINERS_CONF = ROOT / "deploy" / "container" / "containers.conf"
LOOM = str(Path(sys.executable).parent / "loom")


def test_kube_play_runs_the_b_pillar_scenario(helm: str, tmp_path: Path) -> None:
    """The door's manifests under `podman kube play` (tools/kube-play.py: the StatefulSet as a Deployment and its
    claim), then `loom run scenarios/b_pillar.yaml` from the host against the solver's published port.

    podman emulates no Service: the solver reaches each model by its pod's name, and glass — two replicas — by
    a name both glass pods answer to (a network alias: the headless Service's stand-in) at `dns:///`, when the
    image's Loom takes such addresses; each replica then holds a connection from the solver (round_robin).
    """
    podman = shutil.which("podman")
    if podman is None:
        pytest.skip("podman is not installed (../shared/notes/containers.md)")
    conf = CONTAINERS_CONF
    if not conf.exists():  # the settings podman needs on this kind of machine (../shared/notes/containers.md)
        conf = tmp_path / "containers.conf"
        conf.write_text('[containers]\ndefault_ulimits = []\n[engine]\nruntime = "runc"\n')
    env = {**os.environ, "CONTAINERS_CONF": str(conf)}

    def pod_man(*args: str, check: bool = True, timeout: float = 120) -> subprocess.CompletedProcess[str]:
        done = subprocess.run([podman, *args], env=env, capture_output=True, text=True, timeout=timeout)
        assert done.returncode == 0 or not check, f"podman {' '.join(args)}: {done.stdout}{done.stderr}"
        return done

    if pod_man("image", "exists", IMAGE, check=False).returncode != 0:
        pytest.skip(f"no image {IMAGE} (deploy/build-image.sh builds it)")
    python = "/opt/loom/bin/python"
    dns = pod_man("run", "--rm", IMAGE, python, "-c", "import loom.project as p; print(hasattr(p, 'DNS_SCHEME'))",
                  check=False).stdout.strip().endswith("True")
    repository, _, tag = IMAGE.rpartition(":")
    release = f"kp{os.getpid() % 100000}"
    port = _free_port()
    glass = f"{release}-glass"  # the alias of both glass pods
    addresses = [f"--set=addresses.{name}={release}-loom-{name}-pod-0:50061" for name in _hosted(DOOR)
                 if not (dns and name == "glass")]
    if dns:
        addresses.append(f"--set=addresses.glass=dns:///{glass}:50061")
    rendered = _render_text(helm, DOOR, "--set", "insecure=true", "--set", f"image.repository={repository}",
                            "--set", f"image.tag={tag}", "--set", "image.pullPolicy=Never", "--set",
                            f"image.python={python}", *addresses, release=release)
    assert rendered.returncode == 0, rendered.stderr
    kube_play = _module("kube_play", TOOLS / "kube-play.py")
    docs = kube_play.convert([d for d in yaml.safe_load_all(rendered.stdout) if d], publish={"grpc": port})
    is_model = [d["kind"] == "Deployment" and d["metadata"]["labels"]["app.kubernetes.io/component"] == "model"
                for d in docs]
    models, solver = tmp_path / "models.yaml", tmp_path / "solver.yaml"  # the solver's file: with what it mounts
    models.write_text(yaml.safe_dump_all([d for d, m in zip(docs, is_model) if m], sort_keys=False))
    solver.write_text(yaml.safe_dump_all([d for d, m in zip(docs, is_model) if not m], sort_keys=False))
    network = f"{release}-net"
    pod_man("network", "create", network)
    try:
        pod_man("kube", "play", "--network", network, str(models), timeout=600)
        if dns:  # both glass pods answer to one name, as a headless Service's do
            for i in (0, 1):
                infra = pod_man("pod", "inspect", f"{release}-loom-glass-pod-{i}", "--format",
                                "{{.InfraContainerID}}").stdout.strip()
                pod_man("network", "disconnect", network, infra)
                pod_man("network", "connect", "--alias", glass, network, infra)
        pod_man("kube", "play", "--network", network, str(solver), timeout=600)
        cli_env = {**env, "LOOM_SOLVER": f"127.0.0.1:{port}"}
        # the solver serves once every model answered and the initial solve is committed
        _healthy(port, time.monotonic() + 300)
        status = subprocess.run([LOOM, "get", "form.b_pillar_scale"], env=cli_env,
                                capture_output=True, text=True, timeout=60, cwd=tmp_path)
        logs = pod_man("logs", f"{release}-loom-solver-pod-0-solver", check=False)
        assert status.returncode == 0, status.stderr + logs.stdout + logs.stderr
        run = subprocess.run([LOOM, "run", str(ROOT / "scenarios" / "b_pillar.yaml")],
                             env=cli_env, capture_output=True, text=True, timeout=600, cwd=tmp_path)
        assert run.returncode == 0 and "2 passed, 0 failed" in run.stdout, run.stdout + run.stderr
        if dns:  # round_robin: a connection to every replica, not only to the first address (pick_first)
            count = ("import sys; print(sum(1 for f in open('/proc/net/tcp6').read().splitlines()[1:] + "
                     "open('/proc/net/tcp').read().splitlines()[1:] if f.split()[1].endswith(':C38D') and "
                     "f.split()[3] == '01'))")
            for i in (0, 1):
                seen = pod_man("exec", f"{release}-loom-glass-pod-{i}-model", python, "-c", count).stdout
                assert int(seen.strip().splitlines()[-1]) >= 1, f"glass replica {i} has no connection from the solver"
    finally:
        for file in (solver, models):
            pod_man("kube", "down", str(file), check=False, timeout=300)
        pod_man("volume", "rm", "-f", f"journal-{release}-loom-solver-0", check=False)
        pod_man("network", "rm", "-f", network, check=False)


def test_notes_say_where_the_models_are(helm: str, tmp_path: Path) -> None:
    """NOTES.txt (which `helm template` leaves out), rendered as a template of a copy of the chart."""
    chart = tmp_path / "loom"
    shutil.copytree(CHART, chart)
    (chart / "templates" / "NOTES.txt").rename(chart / "templates" / "notes.yaml")
    done = subprocess.run([helm, "template", "door", str(chart), "--set-file", f"project={DOOR}", "--set",
                           "insecure=true", "--show-only", "templates/notes.yaml"], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert "model glass: Deployment door-loom-glass, 2 replica(s), reached at " \
           "dns:///door-loom-glass.default.svc.cluster.local:50061" in done.stdout
    assert "LOOM_SOLVER=127.0.0.1:50051 loom log" in done.stdout
