"""The launcher behind ``loom up``: one supervisor process per running project.

It starts every hosted model of the project in its own process on loopback
(``loom.services.model_host``), then the solver (``loom.services.solver``) with
the models' addresses, writes a run file describing what runs where, restarts
any child that dies (on the same port, so addresses stay valid), and on SIGTERM
stops every child gracefully — SIGTERM, a grace period, then SIGKILL.

Its children die with it, however it dies: each is started with a parent-death
signal (SIGTERM from the kernel when the launcher's main thread exits).  Each
child's pid is in ``pids/NAME.pid`` in the run folder from the moment it is
spawned, so that :func:`leftovers` finds any that outlived the launcher all the
same (a child stuck in a model's evaluate), and :func:`stop_leftovers` stops them
— each pid checked to be that run's service first.  A child that keeps dying is
given up after MAX_RESTARTS in RESTART_WINDOW; its ``state`` in the run file says so.

    python -m loom.services.launcher PROJECT --run-dir .loom --solver-port 50051
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from collections.abc import Sequence

from loom._exceptions import LoomError
from loom import pki
from loom.project import load_project

from . import supervisor

START_TIMEOUT = supervisor.START_TIMEOUT
#: Seconds between checks of the children.
POLL_SECONDS = 0.2
#: Restarts of one child within RESTART_WINDOW before the launcher gives up on it.
MAX_RESTARTS = 5
RESTART_WINDOW = 60.0
GRACE = 5.0
#: What runs where, for `loom status` and every other command: in the run folder.
RUN_FILE = "up.json"
#: The folder of the run folder holding each child's pid file, NAME.pid, written as it is spawned.
PIDS = "pids"
#: A child's ``state`` while it serves.
RUNNING = "running"


@dataclass
class Child:
    name: str
    kind: str  # "model" or "solver"
    argv: list[str]
    port: int = 0
    pid: int = 0
    restarts: list[float] = field(default_factory=list)
    log: str = ""
    run: str = ""
    #: The project's model this process serves ("" for the solver); replicas share it.
    model: str = ""
    #: A secured project's: the plaintext health-only port, and the solver's token port (0: none).
    health_port: int = 0
    token_port: int = 0
    #: RUNNING, "restarting", or why the launcher gave up on it (for `loom status`).
    state: str = RUNNING

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"


class Launcher:
    def __init__(self, project_file: Path, run_dir: Path, *, solver_port: int = 0, host: str = "127.0.0.1",
                 state_dir: str = "") -> None:
        self.project = load_project(project_file)
        self.state_dir = str(Path(state_dir).resolve()) if state_dir else str(self.project.state_dir)
        self.run_dir = run_dir
        self.host = host
        self.solver_port = solver_port
        self.security = self.project.security
        if state_dir:
            self.project = dataclasses.replace(self.project, state_dir=Path(self.state_dir))
        #: The CA, certificates and tokens of a secured project.
        self.security_dir = self.project.security_dir
        self.children: dict[str, Child] = {}
        self.procs: dict[str, subprocess.Popen] = {}
        self.stopping = threading.Event()
        (run_dir / "logs").mkdir(parents=True, exist_ok=True)
        (run_dir / "ports").mkdir(parents=True, exist_ok=True)
        (run_dir / PIDS).mkdir(parents=True, exist_ok=True)

    def _spawn(self, child: Child) -> supervisor.Process:
        """Start ``child`` on its port (0 the first time: any); it serves once its port file appears.

        It dies with this launcher (``die_with_parent``: spawn from the main thread only), and its pid
        is on disk at once, for :func:`leftovers`.
        """
        argv = list(child.argv)
        if self.security is not None:  # the same ports again after a restart, as the main port
            argv += ["--health-port", str(child.health_port)]
            if child.kind == "solver":
                argv += ["--token-port", str(child.token_port)]
        process = supervisor.start(child.name, argv, port=child.port,
                                   port_file=self.run_dir / "ports" / f"{child.name}.port",
                                   log=self.run_dir / "logs" / f"{child.name}.log", die_with_parent=True)
        _write_atomically(self.run_dir / PIDS / f"{child.name}.pid", f"{process.pid}\n")
        child.log = str(process.log)
        child.pid = process.pid
        self.procs[child.name] = process.proc
        return process

    def _await(self, started: list[tuple[Child, supervisor.Process]]) -> None:
        """Wait until every child serves; LoomError naming the first that exits or hangs."""
        for child, process in started:
            child.port = process.wait_serving(START_TIMEOUT, stopping=self.stopping)
            if self.security is not None:  # written before the port file
                child.health_port = supervisor.read_port(Path(f"{process.port_file}.health")) or 0
                if child.kind == "solver":
                    child.token_port = supervisor.read_port(Path(f"{process.port_file}.token")) or 0

    def _secure(self) -> None:
        """A secured project: its CA (made if missing) and a certificate for the solver and every hosted model."""
        sec, directory = self.security, self.security_dir
        assert sec is not None and directory is not None
        if not pki.has_ca(directory):
            pki.init_ca(directory, project=self.project.name)
            print(f"launcher: created the project CA in {directory}/", flush=True)
        names = [sec.solver] + [n for n, d in self.project.models.items() if d.run]
        for name in names:
            if not pki.paths(directory, name).cert.exists():
                pki.issue(directory, name)

    def _tls_flags(self, name: str) -> list[str]:
        if self.security is None:
            return []
        files = pki.paths(self.security_dir, name)
        return ["--tls-cert", str(files.cert), "--tls-key", str(files.key), "--tls-ca", str(files.ca)]

    def start(self) -> None:
        py = sys.executable
        if self.security is not None:
            self._secure()
        for name, decl in self.project.models.items():
            if not decl.run:
                continue
            allow = ["--allow", self.security.solver] if self.security is not None else []
            for k in range(decl.replicas):  # replicas are named glass, glass~2, glass~3, ...
                child = Child(name if k == 0 else f"{name}~{k + 1}", "model",
                              [py, "-m", "loom.services.model_host", "--model", decl.run, "--name", name,
                               "--options", json.dumps(decl.options or {}), "--host", self.host,
                               *self._tls_flags(name), *allow], run=decl.run)
                child.model = name
                self.children[child.name] = child
        self._await([(c, self._spawn(c)) for c in self.children.values()])  # models start side by side
        self.write_run_file()
        addresses = ",".join(f"{c.model}={c.address}" for c in self.children.values())
        solver = Child("solver", "solver", [py, "-m", "loom.services.solver", str(self.project.path),
                                            "--model", addresses, "--host", self.host, "--state-dir", self.state_dir],
                       port=self.solver_port)
        self.children["solver"] = solver
        self._await([(solver, self._spawn(solver))])
        self.write_run_file()

    def write_run_file(self) -> None:
        data = {
            "project": str(self.project.path), "name": self.project.name, "launcher_pid": os.getpid(),
            "solver": self.children["solver"].address if "solver" in self.children else "",
            "state_dir": self.state_dir,
            "children": [asdict(c) | {"address": c.address} for c in self.children.values()],
            "remote": {n: d.address for n, d in self.project.models.items() if d.address},
        }
        if self.security is not None:
            solver = self.children.get("solver")
            data["security"] = {
                "ca": str(pki.paths(self.security_dir, "ca").ca), "dir": str(self.security_dir),
                "solver_name": self.security.solver,
                "solver_token": f"127.0.0.1:{solver.token_port}" if solver and solver.token_port else "",
            }
        _write_atomically(self.run_dir / RUN_FILE, json.dumps(data, indent=2))

    def supervise(self) -> None:
        while not self.stopping.wait(POLL_SECONDS):
            for name, proc in list(self.procs.items()):
                if proc.poll() is None or self.stopping.is_set():
                    continue
                child = self.children[name]
                now = time.monotonic()
                child.restarts = [t for t in child.restarts if now - t < RESTART_WINDOW] + [now]
                if len(child.restarts) > MAX_RESTARTS:
                    child.restarts.pop()  # this death is not restarted
                    child.state = (f"gave up after {MAX_RESTARTS} restarts in {RESTART_WINDOW:g} s: "
                                   f"see {child.log}")
                    print(f"launcher: {name} exited with code {proc.returncode}; {child.state}", flush=True)
                    del self.procs[name]
                    self.write_run_file()
                    continue
                print(f"launcher: {name} exited with code {proc.returncode}; restarting on port {child.port}",
                      flush=True)
                child.state = "restarting"
                try:
                    self._await([(child, self._spawn(child))])
                    child.state = RUNNING
                except LoomError as exc:
                    print(f"launcher: {exc}", flush=True)
                self.write_run_file()

    def stop(self) -> None:
        """The solver first, so that what it is still propagating can finish against live models; then the models."""
        self.stopping.set()
        self._terminate([p for n, p in self.procs.items() if n == "solver"])
        self._terminate([p for n, p in self.procs.items() if n != "solver"])
        for name in self.children:
            (self.run_dir / PIDS / f"{name}.pid").unlink(missing_ok=True)
        (self.run_dir / RUN_FILE).unlink(missing_ok=True)

    @staticmethod
    def _terminate(procs: list[subprocess.Popen]) -> None:
        supervisor.stop_processes(procs, GRACE + 2)


def _write_atomically(path: Path, text: str) -> None:
    tmp = path.with_name(f"{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


# -- what an earlier launcher left behind -----------------------------------------
@dataclass(frozen=True)
class Leftover:
    """A service of an earlier launcher in a run folder, still alive: its name in the run, pid, and address."""

    name: str
    pid: int
    address: str

    def describe(self) -> str:
        return f"{self.name} (pid {self.pid}{', ' + self.address if self.address else ''})"


def leftovers(run_dir: Path) -> list[Leftover]:
    """The children of a launcher in ``run_dir`` still alive, from their pid files; [] if none.

    Each pid is checked to be a Loom service announcing its port in this run
    folder's ``ports/NAME.port`` (:func:`supervisor.is_service`).  Call it when no
    launcher runs there: a running launcher's children are not left over.
    """
    found = []
    for pid_file in sorted((run_dir / PIDS).glob("*.pid")):
        name = pid_file.stem
        try:
            pid = int(pid_file.read_text().strip())
        except (OSError, ValueError):
            continue
        port_file = run_dir / "ports" / f"{name}.port"
        if supervisor.is_service(pid, "--port-file", port_file):
            port = supervisor.read_port(port_file)
            found.append(Leftover(name, pid, f"127.0.0.1:{port}" if port else ""))
    return found


def stop_leftovers(run_dir: Path, found: Sequence[Leftover], timeout: float = GRACE + 2) -> list[Leftover]:
    """SIGTERM every leftover, wait up to ``timeout`` for all, SIGKILL the rest; the ones that would not die at all.

    Each is checked again before every signal (its pid may have been reused once
    it exited).  SIGCONT follows the SIGTERM, so that a stopped process (``kill
    -STOP``, a debugger) acts on it.  The pid files of the ones gone are removed.
    """
    def still(item: Leftover) -> bool:
        return supervisor.is_service(item.pid, "--port-file", run_dir / "ports" / f"{item.name}.port")

    for signums, wait in (((signal.SIGTERM, signal.SIGCONT), timeout), ((signal.SIGKILL,), timeout)):
        for item in found:
            if still(item):
                try:
                    for signum in signums:
                        os.kill(item.pid, signum)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + wait
        while any(still(item) for item in found) and time.monotonic() < deadline:
            time.sleep(supervisor.POLL)
    remaining = [item for item in found if still(item)]
    for item in found:
        if item not in remaining:
            (run_dir / PIDS / f"{item.name}.pid").unlink(missing_ok=True)
    return remaining


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="loom-launcher", description=__doc__.split("\n\n")[0])
    parser.add_argument("project")
    parser.add_argument("--run-dir", default=".loom")
    parser.add_argument("--solver-port", type=int, default=0)
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--state-dir", default="")
    args = parser.parse_args(argv)
    launcher = Launcher(Path(args.project), Path(args.run_dir), solver_port=args.solver_port, host=args.host,
                        state_dir=args.state_dir)
    signal.signal(signal.SIGTERM, lambda *_: launcher.stopping.set())
    signal.signal(signal.SIGINT, lambda *_: launcher.stopping.set())
    try:
        launcher.start()
    except LoomError as exc:
        print(f"launcher: {exc}", flush=True)
        (Path(args.run_dir) / "failed").write_text(exc.message)
        launcher.stop()
        return 2
    (Path(args.run_dir) / "ready").write_text("ok")
    launcher.supervise()
    launcher.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
