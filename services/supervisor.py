"""Starting Loom's processes and watching them: the one place that spawns a service and waits for it.

Every Loom server takes ``--port-file F`` and writes the port it bound to ``F``
(atomically, by rename) once it serves; :func:`start` spawns a service with its
log file and :meth:`Process.wait_serving` waits for that file, failing with the
log's last lines if the process exits first or does not serve in time.  The
launcher behind ``loom up``, ``loom evolve serve``, the integration tests and
the benchmarks all start services this way.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from loom._exceptions import LoomError

#: Seconds a service gets to come up (write its port file).
START_TIMEOUT = 120.0
#: Seconds a service gets to stop after SIGTERM before it is killed.
STOP_TIMEOUT = 10.0
_POLL = 0.02


def alive(pid: int) -> bool:
    """Whether a process with ``pid`` exists (ours or another user's)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def tail(path: str | Path, lines: int = 3) -> str:
    """The last ``lines`` lines of a log, joined by " | "; "" if it cannot be read."""
    try:
        text = Path(path).read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return " | ".join(text[-lines:])


@dataclass
class Process:
    """A started service: its process, the file it announces its port in, its log."""

    name: str
    proc: subprocess.Popen
    port_file: Path
    log: Path

    @property
    def pid(self) -> int:
        return self.proc.pid

    def wait_serving(self, timeout: float = START_TIMEOUT, *, stopping: threading.Event | None = None) -> int:
        """The port, once the service serves; LoomError naming it (and its log) if it exits or hangs."""
        deadline = time.monotonic() + timeout
        while True:
            port = read_port(self.port_file)
            if port is not None:
                return port
            if stopping is not None and stopping.is_set():
                raise LoomError(f"{self.name}: stopped while starting")
            if self.proc.poll() is not None:
                raise LoomError(f"{self.name} exited with code {self.proc.returncode} while starting; "
                                f"see {self.log}: {tail(self.log)}")
            if time.monotonic() > deadline:
                self.proc.kill()
                raise LoomError(f"{self.name} did not start within {timeout:g} s; see {self.log}")
            (stopping or threading.Event()).wait(_POLL)

    def stop(self, timeout: float = STOP_TIMEOUT) -> int:
        """SIGTERM, wait up to ``timeout``, then SIGKILL; the exit code."""
        return stop_processes([self.proc], timeout)[0]


def read_port(port_file: Path) -> int | None:
    """The port a service announced in ``port_file``; None if it has not (yet)."""
    try:
        text = port_file.read_text().strip()
    except OSError:
        return None
    return int(text.splitlines()[0]) if text else None


def start(name: str, argv: Sequence[str], *, port_file: Path, log: Path, port: int = 0,
          env: Mapping[str, str] | None = None, cwd: str | Path | None = None,
          new_session: bool = False) -> Process:
    """Spawn a Loom service ``argv`` told to bind ``port`` (0: any) and announce it in ``port_file``.

    Its output goes to ``log`` (appended).  ``new_session`` detaches it from the
    caller's terminal and process group (a launcher that must outlive ``loom up``).
    """
    port_file.parent.mkdir(parents=True, exist_ok=True)
    log.parent.mkdir(parents=True, exist_ok=True)
    port_file.unlink(missing_ok=True)
    full = [*argv, "--port", str(port), "--port-file", str(port_file)]
    with open(log, "ab") as out:
        proc = subprocess.Popen(full, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env={**(env if env is not None else os.environ), "PYTHONUNBUFFERED": "1"},
                                cwd=cwd, start_new_session=new_session)
    return Process(name, proc, port_file, log)


def stop_processes(procs: Sequence[subprocess.Popen], timeout: float = STOP_TIMEOUT) -> list[int]:
    """SIGTERM every process, wait for all up to ``timeout`` seconds, SIGKILL the rest; their exit codes."""
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + timeout
    codes = []
    for proc in procs:
        try:
            codes.append(proc.wait(timeout=max(0.1, deadline - time.monotonic())))
        except subprocess.TimeoutExpired:
            proc.kill()
            codes.append(proc.wait())
    return codes


def terminate(pid: int, timeout: float = STOP_TIMEOUT, *, done=lambda: False) -> None:  # noqa: ANN001
    """SIGTERM a process that is not our child, and wait until it is gone (or ``done()``); SIGKILL its group late."""
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + timeout
    while alive(pid) and not done():
        try:  # reap it if it is our child after all (tests start it in-process)
            os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            pass
        if time.monotonic() > deadline:
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGKILL)
            break
        time.sleep(_POLL)
