"""``loom up``, ``loom down``, ``loom status``: run a project on this machine."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

from loom import journal
from loom._exceptions import LoomError, ModelError, ModelTimeout
from loom.credentials import Credentials
from loom.project import load_project
from loom.services import launcher
from loom.services.launcher import RUN_FILE
from loom.services.supervisor import alive, is_service, terminate

if TYPE_CHECKING:
    from loom.client import SolverClient

#: Seconds `loom up` waits for the whole project to come up.
UP_TIMEOUT = 300.0
DOWN_TIMEOUT = 30.0


class NotRunning(LoomError):
    """No project is running in the run folder, and no solver address was given."""

    reason = "PROJECT_NOT_RUNNING"


class AlreadyRunning(LoomError):
    """A project is already running in the run folder (or what an earlier one left behind still is)."""

    reason = "PROJECT_ALREADY_RUNNING"


def run_dir(args) -> Path:  # noqa: ANN001
    return Path(args.run_dir or os.environ.get("LOOM_RUN_DIR", ".loom"))


def read_run_file(directory: Path) -> dict[str, Any] | None:
    try:
        return json.loads((directory / RUN_FILE).read_text())
    except (OSError, json.JSONDecodeError):
        return None


def launcher_running(directory: Path, data: dict[str, Any] | None) -> bool:
    """Whether the run file's launcher is alive and is really the launcher of ``directory`` (not a reused pid)."""
    return data is not None and is_service(int(data.get("launcher_pid", 0)), "--run-dir", directory)


def _left_behind(directory: Path, found: list[launcher.Leftover]) -> str:
    return (f"{len(found)} {'process' if len(found) == 1 else 'processes'} of an earlier run in {directory}/ "
            f"{'is' if len(found) == 1 else 'are'} still alive without a launcher: "
            f"{', '.join(f.describe() for f in found)}")


def credentials(args) -> Credentials | None:  # noqa: ANN001
    """The CLI's credentials: --tls-ca/--tls-cert/--tls-key/--token-file, else LOOM_TLS_*/LOOM_TOKEN, and the CA
    of a secured project `loom up` runs here; None for a plaintext one."""
    token = ""
    if getattr(args, "token_file", ""):
        try:
            token = Path(args.token_file).read_text().strip()
        except OSError as exc:
            raise LoomError(f"--token-file {args.token_file}: {exc.strerror}") from None
    given = Credentials.from_env(ca=getattr(args, "tls_ca", ""), cert=getattr(args, "tls_cert", ""),
                                 key=getattr(args, "tls_key", ""), token=token)
    if not given.ca:
        data = read_run_file(run_dir(args)) or {}
        if data.get("security"):
            given = dataclasses.replace(given, ca=data["security"]["ca"])
    return given if given.tls else None


def solver_address(args, creds: Credentials | None = None) -> str:  # noqa: ANN001
    """--solver, else LOOM_SOLVER, else the run file of `loom up` in the run folder.

    Of a secured project's solver, the run file has two ports: mutual TLS for callers with a certificate,
    and the token port for those with a token only.
    """
    if getattr(args, "solver", None):
        return args.solver
    if os.environ.get("LOOM_SOLVER"):
        return os.environ["LOOM_SOLVER"]
    data = read_run_file(run_dir(args))
    if data is None or not data.get("solver") or not launcher_running(run_dir(args), data):
        raise NotRunning(f"no project is running in {run_dir(args)}/ (start one with `loom up PROJECT`, or pass "
                         f"--solver host:port)")
    security = data.get("security")
    if security and security.get("solver_token") and not (creds is not None and creds.cert):
        return security["solver_token"]
    return data["solver"]


def service_client(args, identity: str, **kw: Any) -> SolverClient:  # noqa: ANN001
    """A client of the solver for a service the CLI runs (the Modbus bridge): in a secured project `loom up` runs,
    with a certificate of its own (``identity``, issued if missing) on the solver's mutual-TLS port."""
    data = read_run_file(run_dir(args)) or {}
    security = data.get("security")
    if not security or getattr(args, "solver", None) or os.environ.get("LOOM_SOLVER") or \
            getattr(args, "tls_cert", "") or os.environ.get("LOOM_TLS_CERT"):
        return solver_client(args, **kw)
    from loom import pki
    from loom.client import SolverClient

    folder = Path(security["dir"])
    files = pki.paths(folder, identity)
    if not files.cert.exists():
        pki.issue(folder, identity)
    creds = Credentials(ca=str(files.ca), cert=str(files.cert), key=str(files.key))
    return SolverClient(solver_address(args, creds), credentials=creds, server_name=security["solver_name"], **kw)


def solver_client(args, **kw: Any) -> SolverClient:  # noqa: ANN001
    """A client of the solver the command line means, with its credentials."""
    from loom.client import SolverClient

    creds = credentials(args)
    data = read_run_file(run_dir(args)) or {}
    name = (data.get("security") or {}).get("solver_name", "solver")
    return SolverClient(solver_address(args, creds), credentials=creds, server_name=name, **kw)


def up(args) -> dict[str, Any]:  # noqa: ANN001
    directory = run_dir(args)
    existing = read_run_file(directory)
    if existing and launcher_running(directory, existing):
        raise AlreadyRunning(f"a project is already running in {directory}/ ({existing['project']}); "
                             f"`loom down` first")
    found = _wait_for_leftovers(directory)
    if found:
        raise AlreadyRunning(f"{_left_behind(directory, found)}; `loom down` stops them")
    project = load_project(args.project)  # every check of the file, before any process starts
    state_dir = Path(args.state_dir).resolve() if args.state_dir else project.state_dir
    # a solver started elsewhere (another run folder, by hand) that writes this journal
    journal.check_unheld(state_dir / "journal.sqlite3")
    directory.mkdir(parents=True, exist_ok=True)
    for marker in ("ready", "failed"):
        (directory / marker).unlink(missing_ok=True)
    cmd = [sys.executable, "-m", "loom.services.launcher", str(project.path), "--run-dir", str(directory),
           "--solver-port", str(args.port)] + (["--state-dir", args.state_dir] if args.state_dir else [])
    with open(directory / "launcher.log", "ab") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True)
    deadline = time.monotonic() + UP_TIMEOUT
    while not (directory / "ready").exists():
        if (directory / "failed").exists() or proc.poll() is not None:
            proc.wait(timeout=DOWN_TIMEOUT)
            reason = (directory / "failed").read_text() if (directory / "failed").exists() else \
                f"the launcher exited with code {proc.returncode}; see {directory}/launcher.log"
            raise LoomError(f"loom up failed: {reason}")
        if time.monotonic() > deadline:
            os.killpg(proc.pid, signal.SIGTERM)
            raise LoomError(f"loom up: the project did not come up within {UP_TIMEOUT:g} s; see {directory}/logs/")
        time.sleep(0.05)
    return status(args)


def _wait_for_leftovers(directory: Path) -> list[launcher.Leftover]:
    """What an earlier launcher left alive, after giving it the time to stop that its children get: [] if nothing.

    A launcher that died signalled its children as it went (they stop within its
    grace); what is still there after that will not go by itself.
    """
    deadline = time.monotonic() + launcher.GRACE + 2
    while (found := launcher.leftovers(directory)) and time.monotonic() < deadline:
        time.sleep(0.05)
    return found


def down(args) -> dict[str, Any]:  # noqa: ANN001
    directory = run_dir(args)
    evolution = directory / "evolution.json"  # an evolution service `loom evolve serve` started for this project
    try:
        evo_pid = int(json.loads(evolution.read_text()).get("pid", 0))
    except (OSError, ValueError):
        evo_pid = 0
    if evo_pid and alive(evo_pid):
        terminate(evo_pid)
    evolution.unlink(missing_ok=True)
    data = read_run_file(directory)
    if not launcher_running(directory, data):
        (directory / RUN_FILE).unlink(missing_ok=True)
        found = launcher.leftovers(directory)
        if not found:
            return {"stopped": False, "message": f"nothing is running in {directory}/"}
        stuck = launcher.stop_leftovers(directory, found)
        if stuck:
            raise LoomError(f"loom down: {', '.join(f.describe() for f in stuck)} would not stop, not even on "
                            f"SIGKILL")
        return {"stopped": True, "leftovers": [vars(f) for f in found],
                "message": f"stopped what an earlier run in {directory}/ left behind: "
                           f"{', '.join(f.describe() for f in found)}"}
    # the launcher removes its run file as its last act
    terminate(int(data["launcher_pid"]), done=lambda: not (directory / RUN_FILE).exists())
    return {"stopped": True, "project": data["project"], "message": f"stopped {data['name']}"}


def health(address: str, service: str = "", timeout: float = 2.0) -> str:
    """SERVING, NOT_SERVING or UNREACHABLE, from the standard health service."""
    with grpc.insecure_channel(address) as channel:
        try:
            resp = health_pb2_grpc.HealthStub(channel).Check(
                health_pb2.HealthCheckRequest(service=service), timeout=timeout)
        except grpc.RpcError:
            return "UNREACHABLE"
    return health_pb2.HealthCheckResponse.ServingStatus.Name(resp.status)


def _health_address(child: dict[str, Any]) -> str:
    """Where to ask a child of `loom up` for its health: a secured one's plaintext health port, else its port."""
    port = child.get("health_port")
    return f"127.0.0.1:{port}" if port else child["address"]


def status(args) -> dict[str, Any]:  # noqa: ANN001
    directory = run_dir(args)
    data = read_run_file(directory)
    if not launcher_running(directory, data):
        found = launcher.leftovers(directory)
        return {"running": False, "run_dir": str(directory), "services": [],
                "leftovers": [vars(f) for f in found],
                **({"message": f"{_left_behind(directory, found)}; `loom down` stops them"} if found else {})}
    services = []
    for child in data["children"]:
        services.append({"name": child["name"], "kind": child["kind"], "address": child["address"],
                         "pid": child["pid"], "run": child.get("run", ""),
                         "process": "running" if alive(int(child["pid"])) else "exited",
                         "state": child.get("state", launcher.RUNNING),
                         "health": health(_health_address(child)), "restarts": len(child.get("restarts", []))})
    try:  # an evolution service `loom evolve serve` started for this project
        evo = json.loads((directory / "evolution.json").read_text())
    except (OSError, ValueError):
        evo = None
    if evo and alive(int(evo.get("pid", 0))):
        services.append({"name": "evolution", "kind": "evolution", "address": evo["address"], "pid": evo["pid"],
                         "run": "", "process": "running", "health": health(_health_address(evo)), "restarts": 0})
    for name, address in data.get("remote", {}).items():
        services.append({"name": name, "kind": "remote model", "address": address, "pid": 0, "run": "",
                         "process": "remote", "health": health(address), "restarts": 0})
    return {"running": True, "run_dir": str(directory), "project": data["project"], "name": data["name"],
            "solver": data["solver"], "launcher_pid": data["launcher_pid"], "services": services}


# -- what to do about an error ----------------------------------------------------
#: How much of the end of a model's log is searched for the error it logged with its traceback.
LOG_TAIL_BYTES = 1 << 20


def explain(exc: LoomError, args) -> tuple[str, dict[str, str]]:  # noqa: ANN001
    """What to do about ``exc``: (a clause for the end of its message, metadata saying the same); ("", {}) if none.

    A model that timed out: the setting to raise, and its value now.  A model that
    raised (reason MODEL_FAILED) in a process `loom up` runs: the log with its traceback.
    ``args`` has ``run_dir`` and ``solver`` as the command line gives them.
    """
    model = exc.metadata.get("model", "")
    # "service" is what a deadline of the caller's own is blamed on (no model named it): not the solver's setting.
    if exc.reason == ModelTimeout.reason and model and model != "service":
        seconds = model_timeout(args)
        now = f" (now {seconds:g} s)" if seconds is not None else ""
        return (f"raise solver.model_timeout in the project file{now}",
                {"setting": "solver.model_timeout", **({"model_timeout": f"{seconds:g} s"} if seconds is not None
                                                       else {})})
    if exc.reason == ModelError.reason and model:
        log = traceback_log(run_dir(args), model, exc.message)
        if log:
            return f"traceback in {log}", {"log": log}
    return "", {}


def model_timeout(args) -> float | None:  # noqa: ANN001
    """Seconds the running solver gives a model evaluation (its settings, else the project file); None if unknown."""
    from loom.codec import seconds

    try:
        with solver_client(args, timeout=5.0) as client:
            return seconds(client.describe().settings.model_timeout)
    except LoomError:
        pass
    data = read_run_file(run_dir(args))
    try:
        return load_project(data["project"]).settings.model_timeout if data else None
    except (LoomError, KeyError):
        return None


def traceback_log(directory: Path, model: str, message: str) -> str:
    """The log of the process of ``model`` (one of its replicas: glass, glass~2...) that logged ``message``; "".

    Only a log that holds the error is named: a model that failed elsewhere (a
    connection of its outputs, a host `loom up` does not run) has no traceback here.
    """
    data = read_run_file(directory)
    if not data:
        return ""
    needle = message.removeprefix(f"{model}: ").encode()
    found: list[tuple[float, str]] = []
    for child in data.get("children", []):
        if child.get("model") != model or not child.get("log"):
            continue
        log = Path(child["log"])
        if not log.exists():  # written relative to where `loom up` ran: try the run folder as this command sees it
            log = directory / "logs" / log.name
        try:
            with open(log, "rb") as f:
                f.seek(max(0, log.stat().st_size - LOG_TAIL_BYTES))
                if needle in f.read():
                    found.append((log.stat().st_mtime, str(log)))
        except OSError:
            continue
    return max(found)[1] if found else ""
