"""Starting Loom's processes and watching them: the one place that spawns a service and waits for it.

Every Loom server takes ``--port-file F`` and writes the port it bound to ``F``
(atomically, by rename) once it serves; :func:`start` spawns a service with its
log file and :meth:`Process.wait_serving` waits for that file, failing with the
log's last lines if the process exits first or does not serve in time.  The
launcher behind ``loom up``, ``loom evolve serve``, the integration tests and
the benchmarks all start services this way.

A service started with ``die_with_parent=True`` gets SIGTERM from the kernel when
the thread that started it exits (Linux ``prctl(PR_SET_PDEATHSIG)``, set in the
child between fork and exec), so a launcher that is SIGKILLed leaves no orphans.
:func:`is_service` tells whether a pid is still a Loom service of a given run (its
command line names the run's port file), so that nothing else is ever killed for one.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from loom._exceptions import LoomError

#: Seconds a service gets to come up (write its port file).
START_TIMEOUT = 120.0
#: Seconds a service gets to stop after SIGTERM before it is killed.
STOP_TIMEOUT = 10.0
#: Seconds between looks at a process or file being waited for.
POLL = 0.02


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
            (stopping or threading.Event()).wait(POLL)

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
          new_session: bool = False, die_with_parent: bool = False) -> Process:
    """Spawn a Loom service ``argv`` told to bind ``port`` (0: any) and announce it in ``port_file``.

    Its output goes to ``log`` (appended).  ``new_session`` detaches it from the
    caller's terminal and process group (a launcher that must outlive ``loom up``).
    ``die_with_parent`` has the kernel SIGTERM it when the calling thread exits,
    however that happens (Linux only; elsewhere it is ignored): call from a thread
    that lives as long as the service should, such as the launcher's main thread.
    """
    port_file.parent.mkdir(parents=True, exist_ok=True)
    log.parent.mkdir(parents=True, exist_ok=True)
    port_file.unlink(missing_ok=True)
    full = [*argv, "--port", str(port), "--port-file", str(port_file)]
    with open(log, "ab") as out:
        proc = subprocess.Popen(full, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env={**(env if env is not None else os.environ), "PYTHONUNBUFFERED": "1"},
                                cwd=cwd, start_new_session=new_session,
                                preexec_fn=_parent_death_signal() if die_with_parent else None)
    return Process(name, proc, port_file, log)


#: prctl(2) option: the signal the calling process gets when its parent (thread) dies.
_PR_SET_PDEATHSIG = 1


def _parent_death_signal(signum: int = signal.SIGTERM) -> Callable[[], None] | None:
    """A ``preexec_fn`` that asks the kernel to send ``signum`` to the child when its parent dies; None off Linux.

    The signal survives exec.  prctl is looked up here, in the parent: the child,
    between fork and exec, only calls it.  A parent that died before the call
    (the child has been re-parented already) is caught by comparing the parent pid.
    """
    if not sys.platform.startswith("linux"):
        return None
    prctl = ctypes.CDLL(None, use_errno=True).prctl
    prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    prctl.restype = ctypes.c_int
    parent = os.getpid()

    def set_signal() -> None:
        if prctl(_PR_SET_PDEATHSIG, signum, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
        if os.getppid() != parent:
            os.kill(os.getpid(), signum)

    return set_signal


def is_service(pid: int, flag: str, path: str | Path) -> bool:
    """Whether ``pid`` runs ``python -m loom.services.…`` with ``flag path`` naming ``path`` (the same file).

    Read from ``/proc/PID/cmdline`` and ``/proc/PID/cwd``, so that a pid the system
    gave to another process since is never taken for a Loom service: ``flag`` is
    ``--port-file`` with the port file of a run's child, ``--run-dir`` with a run
    folder for its launcher.  Without /proc (not Linux) it is :func:`alive`.
    """
    if not alive(pid):
        return False
    if not os.path.isdir("/proc/self"):
        return True
    try:
        args = [a.decode(errors="replace") for a in Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")]
        cwd = os.readlink(f"/proc/{pid}/cwd")
    except OSError:  # gone meanwhile, or another user's
        return False
    if not any(a.startswith("loom.services.") for a in args) or flag not in args[:-1]:
        return False
    named = args[args.index(flag) + 1]
    return os.path.realpath(os.path.join(cwd, named)) == os.path.realpath(path)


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
    """SIGTERM a process that is not our child, and wait until it is gone (or ``done()``); SIGKILL its group late.

    SIGCONT follows the SIGTERM, so that a process someone stopped (a debugger,
    ``kill -STOP``) acts on it instead of sleeping through the grace period.
    """
    try:
        os.kill(pid, signal.SIGTERM)
        os.kill(pid, signal.SIGCONT)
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
        time.sleep(POLL)
