"""A launcher that dies: its children go with it, what is left over is found and stopped, and the journal has
one writer whatever happens."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from loom import LoomError
from loom.events import ModelStarted
from loom.journal import Journal, JournalLocked, holder
from loom.client import GrpcModelClient
from loom.services import _server, launcher, supervisor

from .conftest import EXAMPLES, HERE, PROJECTS, Running, loom

pytestmark = pytest.mark.integration

PUMP = EXAMPLES / "pump" / "project.yaml"


def _gone(pid: int) -> bool:
    """Exited: no such process, or a zombie waiting for whoever adopted it to reap it."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return True
    return stat.rpartition(")")[2].split()[0] in ("Z", "X")


def _wait(what: str, done: Callable[[], bool], timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not done():
        assert time.monotonic() < deadline, f"{what}: not within {timeout:g} s"
        # a condition of other processes (a pid gone that is not our child, a run file rewritten by the
        # launcher): nothing notifies this process of it, so it is checked again after a short pause
        time.sleep(0.05)


def _state(pid: int) -> str:
    """The kernel's view of ``pid``: its state and parent, for a message."""
    try:
        lines = Path(f"/proc/{pid}/status").read_text().splitlines()
    except OSError:
        return "gone"
    return ", ".join(line.replace("\t", " ") for line in lines if line.startswith(("State:", "PPid:")))


def _wait_gone(run: Running, name: str, pid: int, timeout: float = 30.0) -> None:
    """``name`` (pid ``pid``) exits within ``timeout`` s; if not, the failure shows its state, stacks and log."""
    try:
        _wait(f"{name} (pid {pid}) after its launcher died", lambda: _gone(pid), timeout=timeout)
    except AssertionError as exc:
        log = run.run_dir / "logs" / f"{name}.log"
        os.kill(pid, signal.SIGUSR1)  # a Loom server writes every thread's stack to its log
        try:
            _wait("its stacks", lambda: "most recent call first" in log.read_text(errors="replace"), timeout=10)
        except AssertionError:
            pass
        raise AssertionError(f"{exc}\n{_state(pid)}\n--- {log}\n{log.read_text(errors='replace')[-6000:]}") from None


def _run_file(run: Running) -> dict:
    return json.loads((run.run_dir / "up.json").read_text())


def _children(run: Running) -> dict[str, int]:
    return {c["name"]: c["pid"] for c in _run_file(run)["children"]}


def _kill_launcher(run: Running) -> None:
    pid = _run_file(run)["launcher_pid"]
    os.kill(pid, signal.SIGKILL)
    _wait(f"the launcher (pid {pid})", lambda: _gone(pid))


def test_a_killed_launcher_takes_its_children_along_and_the_next_up_is_the_journals_only_writer(up):
    first = up(PUMP)
    first.client.propagate({"pump.shutoff_head": 41.0})
    head = first.client.head()
    children = _children(first)
    assert set(children) == {"pump", "pipe", "solver"}
    first.client.close()
    _kill_launcher(first)
    for name, pid in children.items():  # the kernel's parent-death signal stops each
        _wait_gone(first, name, pid)
    for name in children:  # each stopped cleanly, the solver too while its models went away under it
        assert "Traceback" not in (first.run_dir / "logs" / f"{name}.log").read_text()

    status = json.loads(first.loom("status", "--json").stdout)
    assert status["running"] is False and status["leftovers"] == []
    assert first.loom("down").stdout.strip() == f"nothing is running in {first.run_dir}/"

    second = up(PUMP)  # the same run and state folders
    now = _children(second)
    assert not set(now.values()) & set(children.values())
    found = holder(second.state_dir / "journal.sqlite3")
    assert found is not None and (found.pid, found.address) == (now["solver"], second.solver)
    assert second.client.head() == head  # the journal carried over, and it takes writes
    assert second.client.propagate({"pump.shutoff_head": 42.0}).revision == head + 1
    assert second.client.get(["pump.shutoff_head"])["pump.shutoff_head"] == 42.0

    with pytest.raises(JournalLocked) as caught:  # a second writer opened on it directly
        Journal(second.state_dir / "journal.sqlite3", exclusive=True)
    assert f"held for writing by another solver: pid {now['solver']} on host {socket.gethostname()}" \
        in caught.value.message
    assert f"serving {second.solver}" in caught.value.message

    # and a second solver process, given the running models, refuses to start, in one line naming the holder
    models = [f"--model={name}={second.address(name)}" for name in ("pump", "pipe")]
    proc = subprocess.run([sys.executable, "-m", "loom.services.solver", str(PUMP), *models, "--state-dir",
                           str(second.state_dir), "--port", "0"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("loom-solver: journal: ") and "Traceback" not in proc.stderr
    assert f"pid {now['solver']} on host {socket.gethostname()}" in last and f"serving {second.solver}" in last


def test_up_refuses_a_journal_another_solver_writes_naming_it(up, tmp_path: Path):
    other = up(PUMP, name="other")
    solver_pid = _children(other)["solver"]
    run_dir = tmp_path / "second" / ".loom"
    run_dir.parent.mkdir()
    proc = loom(run_dir, "up", str(PUMP), "--state-dir", str(other.state_dir))
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"loom up: journal: {other.state_dir / 'journal.sqlite3'} is "
                                                   f"held for writing by another solver: pid {solver_pid} ")
    assert f"serving {other.solver}" in lines[0]
    assert not (run_dir / "up.json").exists() and not (run_dir / launcher.PIDS).exists()  # nothing was started


def test_what_outlives_its_launcher_is_shown_by_status_refused_by_up_and_stopped_by_down(up):
    """A model stopped mid-evaluation (``kill -STOP``, a debugger) does not act on the SIGTERM its launcher's
    death sends: it outlives the launcher.  ``loom down`` sends SIGCONT after its SIGTERM."""
    run = up(PROJECTS / "concurrent.yaml")
    started = threading.Event()
    failed: list[BaseException] = []

    def propagate() -> None:
        try:
            run.client.propagate({"c.seconds": 600.0},
                                 on_event=lambda e: started.set() if isinstance(e, ModelStarted) and e.model == "c"
                                 else None)
        except LoomError as exc:
            failed.append(exc)

    worker = threading.Thread(target=propagate)
    worker.start()
    assert started.wait(30)
    children = _children(run)
    stuck = children.pop("c")
    os.kill(stuck, signal.SIGSTOP)
    _kill_launcher(run)
    for name, pid in children.items():
        _wait_gone(run, name, pid)
    worker.join(60)
    assert failed  # the solver went away under it
    assert not _gone(stuck)
    address = run.address("c")

    status = json.loads(run.loom("status", "--json").stdout)
    assert status["running"] is False
    assert status["leftovers"] == [{"name": "c", "pid": stuck, "address": address}]
    text = run.loom("status")
    assert text.returncode == 1
    said = " ".join(text.stdout.split())  # as one line, however the console wrapped it
    assert (f"1 process of an earlier run in {run.run_dir}/ is still alive without a launcher: c (pid {stuck}, "
            f"{address}); `loom down` stops them") in said

    again = run.loom("up", str(PROJECTS / "concurrent.yaml"), "--state-dir", str(run.state_dir))
    assert again.returncode == 1 and again.stderr.strip() == (
        f"loom up: 1 process of an earlier run in {run.run_dir}/ is still alive without a launcher: c (pid {stuck}, "
        f"{address}); `loom down` stops them")

    down = json.loads(run.loom("down", "--json", check=True).stdout)
    assert down["stopped"] is True and down["leftovers"] == [{"name": "c", "pid": stuck, "address": address}]
    assert _gone(stuck)
    assert not (run.run_dir / launcher.PIDS / "c.pid").exists()
    assert json.loads(run.loom("status", "--json").stdout)["leftovers"] == []


def test_a_reused_pid_in_a_pid_file_is_never_taken_for_a_leftover(tmp_path: Path):
    run_dir = tmp_path / ".loom"
    (run_dir / launcher.PIDS).mkdir(parents=True)
    with subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"], stdin=subprocess.PIPE) as other:
        (run_dir / launcher.PIDS / "solver.pid").write_text(f"{other.pid}\n")  # alive, but not a Loom service
        try:
            assert launcher.leftovers(run_dir) == []
        finally:
            other.kill()


def _bind_when_free(port: int, timeout: float = 30.0) -> socket.socket:
    """A listening socket on 127.0.0.1:port, once the kernel has let go of the dead server's."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return socket.create_server(("127.0.0.1", port))
        except OSError:
            assert time.monotonic() < deadline, f"port {port} still taken after {timeout:g} s"
            time.sleep(0.05)  # a port freed by another process notifies nobody: try the bind again


def test_a_child_that_keeps_dying_is_given_up_and_status_says_so_with_its_log(up):
    run = up(PUMP)
    pid, port = run.pid("pipe"), int(run.address("pipe").rpartition(":")[2])
    launcher_pid = _run_file(run)["launcher_pid"]
    os.kill(launcher_pid, signal.SIGSTOP)  # so that the port is taken before the launcher restarts pipe on it
    try:
        os.kill(pid, signal.SIGKILL)
        _wait("pipe", lambda: _gone(pid))
        taken = _bind_when_free(port)
    finally:
        os.kill(launcher_pid, signal.SIGCONT)
    with taken:
        log = run.run_dir / "logs" / "pipe.log"
        expected = f"gave up after {launcher.MAX_RESTARTS} restarts in {launcher.RESTART_WINDOW:g} s: see {log}"

        def state() -> str:
            return next(c["state"] for c in _run_file(run)["children"] if c["name"] == "pipe")

        _wait("the launcher giving up on pipe", lambda: state() == expected, timeout=120)
        # every restart found the port taken, and said so in the log
        assert log.read_text().count(f"cannot bind 127.0.0.1:{port}: the address is in use") == launcher.MAX_RESTARTS

        status = json.loads(run.loom("status", "--json").stdout)
        pipe = next(s for s in status["services"] if s["name"] == "pipe")
        assert (pipe["state"], pipe["process"], pipe["restarts"]) == (expected, "exited", launcher.MAX_RESTARTS)
        text = run.loom("status")
        assert text.returncode == 1
        assert f"pipe: {expected}" in " ".join(text.stdout.split())


def test_a_second_server_on_a_port_already_bound_fails_to_start_naming_the_address(tmp_path: Path):
    env = {**os.environ, "PYTHONPATH": str(HERE)}

    def start(name: str, port: int) -> supervisor.Process:
        return supervisor.start(name, [sys.executable, "-m", "loom.services.model_host", "--model", "testmodels:Echo",
                                       "--name", "echo"], port=port, port_file=tmp_path / f"{name}.port",
                                log=tmp_path / f"{name}.log", env=env)

    first = start("first", 0)
    try:
        port = first.wait_serving(60)
        second = start("second", port)
        with pytest.raises(LoomError) as caught:
            second.wait_serving(60)
        assert caught.value.message.startswith(f"second exited with code 2 while starting; see {second.log}: ")
        assert caught.value.message.endswith(f"loom-model-host: cannot bind 127.0.0.1:{port}: the address is in use "
                                             "or not this machine's")
        assert first.proc.poll() is None  # the first serves on
    finally:
        first.stop()


def test_a_server_whose_stop_hangs_exits_after_grace_and_margin_writing_every_threads_stack(tmp_path: Path):
    """An evaluation that never returns would keep its host alive at exit (Python joins its worker threads):
    the host exits STOP_MARGIN s after its grace period, and writes where each thread was to its log."""
    grace = 1.0
    host = supervisor.start("stuck", [sys.executable, "-m", "loom.services.model_host", "--model", "testmodels:Stuck",
                                      "--name", "stuck", "--grace", f"{grace:g}"],
                            port_file=tmp_path / "stuck.port", log=tmp_path / "stuck.log",
                            env={**os.environ, "PYTHONPATH": str(HERE)})
    client = GrpcModelClient(f"127.0.0.1:{host.wait_serving(60)}", name="stuck")
    failed: list[LoomError] = []

    def evaluate() -> None:
        try:
            client.evaluate({"x": 1.0})
        except LoomError as exc:
            failed.append(exc)

    worker = threading.Thread(target=evaluate)
    worker.start()
    try:
        _wait("the evaluation", lambda: "stuck: evaluating" in host.log.read_text())
        os.kill(host.pid, signal.SIGUSR1)  # the stacks, without stopping
        _wait("the stacks", lambda: "most recent call first" in host.log.read_text())
        assert host.proc.poll() is None and " in stuck\n" in host.log.read_text()

        host.proc.send_signal(signal.SIGTERM)
        assert host.proc.wait(timeout=grace + _server.STOP_MARGIN + 60) == 1
    finally:
        if host.proc.poll() is None:
            host.proc.kill()
        client.close()
    worker.join(60)
    assert failed and not worker.is_alive()
    log = host.log.read_text()
    said = log.index(f"received SIGTERM, stopping within {grace:.1f} s "
                     f"(exiting at {grace + _server.STOP_MARGIN:.1f} s whatever still runs)")
    timeout = int(grace + _server.STOP_MARGIN)
    dump = log.index(f"Timeout (0:{timeout // 60:02d}:{timeout % 60:02d})!", said)
    assert "loom.server INFO stopped" in log[said:dump]  # the server stopped in its grace; the exit hung
    assert " in stuck\n" in log[dump:]  # on the evaluation's thread, which the dump names


def _tgkill(pid: int, tid: int, signum: int) -> None:
    """``signum`` to the one thread ``tid`` of process ``pid`` (tgkill(2): what the kernel may do of a signal
    to the process, such as the launcher's parent-death SIGTERM, when the main thread does not take it)."""
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    if libc.syscall(234, pid, tid, signum) != 0:  # SYS_tgkill on x86-64
        raise OSError(ctypes.get_errno(), f"tgkill({pid}, {tid}, {signum})")


@pytest.mark.skipif(not (sys.platform.startswith("linux") and os.uname().machine == "x86_64"),
                    reason="tgkill's syscall number is x86-64 Linux's")
@pytest.mark.parametrize("thread", ["event_engine", "python"])
def test_a_sigterm_that_lands_on_any_thread_of_a_server_stops_it(tmp_path: Path, thread: str):
    """The CI failure of test_a_killed_launcher…: the kernel gave the solver's SIGTERM to one of its other
    threads, and the main thread, blocked in Event.wait(), never ran the handler (_server.wait_for_signals)."""
    host = supervisor.start("echo", [sys.executable, "-m", "loom.services.model_host", "--model", "testmodels:Echo",
                                     "--name", "echo"], port_file=tmp_path / "echo.port", log=tmp_path / "echo.log",
                            env={**os.environ, "PYTHONPATH": str(HERE)})
    try:
        host.wait_serving(60)
        tasks = Path(f"/proc/{host.pid}/task")
        others = [int(t.name) for t in tasks.iterdir()
                  if int(t.name) != host.pid and (t / "comm").read_text().strip().startswith(thread)]
        assert others, f"no {thread} thread in {sorted((t / 'comm').read_text().strip() for t in tasks.iterdir())}"
        blocked = int(next(line for line in (tasks / str(others[0]) / "status").read_text().splitlines()
                           if line.startswith("SigBlk:")).split()[1], 16)
        assert not blocked & (1 << (signal.SIGTERM - 1))  # that thread takes SIGTERM, as the kernel may give it
        _tgkill(host.pid, others[0], signal.SIGTERM)
        assert host.proc.wait(timeout=60) == 0
    finally:
        if host.proc.poll() is None:
            host.proc.kill()
            host.proc.wait()
    assert "received SIGTERM, stopping within" in host.log.read_text()
