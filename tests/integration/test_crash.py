"""Processes that die: a model during a propagation, the solver while changes stream in."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from loom import LoomError, ModelUnavailable
from loom.cli._up import health
from loom.events import ModelStarted

from .conftest import EXAMPLES, PROJECTS

pytestmark = pytest.mark.integration


def _wait_serving(address: str, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while health(address) != "SERVING":
        assert time.monotonic() < deadline, f"{address} did not come back"
        time.sleep(0.1)


def test_a_model_killed_during_a_propagation_fails_it_by_name_and_commits_nothing(up):
    run = up(PROJECTS / "concurrent.yaml")
    run.client.propagate({"c.seconds": 3.0})
    before, head = run.client.get(), run.client.head()
    started = threading.Event()
    outcome: list[BaseException] = []

    def on_event(event):  # noqa: ANN001
        if isinstance(event, ModelStarted) and event.model == "c":
            started.set()

    def propagate() -> None:
        try:
            run.client.propagate({"a.x": 5.0}, on_event=on_event)
        except LoomError as exc:
            outcome.append(exc)

    worker = threading.Thread(target=propagate)
    worker.start()
    assert started.wait(30)
    os.kill(run.pid("c"), signal.SIGKILL)
    worker.join(60)
    assert len(outcome) == 1 and isinstance(outcome[0], ModelUnavailable)
    assert outcome[0].model == "c" and outcome[0].message.startswith("c: unreachable")
    assert run.client.get() == before and run.client.head() == head
    _wait_serving(run.address("c"))  # the launcher restarts it on the same port
    run.client.propagate({"c.seconds": 0.0})
    assert run.client.propagate({"a.x": 5.0}).revision == head + 2


def test_the_solver_killed_mid_stream_restarts_with_every_acknowledged_revision(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    acked: list[tuple[int, float]] = []
    unacked: list[float] = []  # sent, no answer: a kill or a deadline cut the reply, perhaps after the commit
    stop = threading.Event()

    def stream() -> None:
        value = 30.0
        while not stop.is_set():
            value += 0.25
            try:
                acked.append((run.client.propagate({"pump.shutoff_head": value}).revision, value))
            except LoomError:
                unacked.append(value)
                time.sleep(0.05)  # the solver is down: keep trying, as a client would

    worker = threading.Thread(target=stream)
    worker.start()
    for kill in range(3):
        time.sleep(0.6 + 0.3 * kill)
        os.kill(run.pid("solver"), signal.SIGKILL)
        time.sleep(0.2)
        _wait_serving(run.solver)
    time.sleep(0.5)
    stop.set()
    worker.join(60)
    run.client.wait_ready(timeout=30)  # the client's channel reconnects to the restarted solver
    assert len(acked) > 10
    log = {r.revision: r for r in run.client.log()}
    assert sorted(log) == list(range(1, max(log) + 1))  # no gaps, nothing half-written
    assert max(log) >= max(r for r, _ in acked)
    for revision, value in acked:
        assert log[revision].change_set == {"pump.shutoff_head": value}
        assert run.client.get(["pump.shutoff_head"], revision=revision)["pump.shutoff_head"] == value
    # The head is the last acknowledged value, or one sent after it whose answer was lost (committed before
    # the reply could leave): then it is a whole revision of its own, after every acknowledged one.
    head_values = run.client.get()
    head = head_values["pump.shutoff_head"]
    assert head == acked[-1][1] or head in [v for v in unacked if v > acked[-1][1]], (head, acked[-1], unacked)
    if head != acked[-1][1]:
        assert max(log) > acked[-1][0] and log[max(log)].change_set == {"pump.shutoff_head": head}


def test_a_host_back_on_its_port_is_reached_by_the_very_next_call(tmp_path):
    """A call that found the host down leaves its channel in reconnection backoff; the next call must not wait it out."""
    import sys

    from loom.client import GrpcModelClient
    from loom.services import supervisor

    from .conftest import HERE

    def start(port: int) -> tuple[supervisor.Process, int]:
        process = supervisor.start("echo", [sys.executable, "-m", "loom.services.model_host", "--model",
                                            "testmodels:Echo", "--name", "echo"], port=port,
                                   port_file=tmp_path / "echo.port", log=tmp_path / "echo.log",
                                   env={**os.environ, "PYTHONPATH": str(HERE)})
        return process, process.wait_serving(60)

    first, port = start(0)
    client = GrpcModelClient(f"127.0.0.1:{port}", name="echo")
    try:
        assert client.evaluate({"x": 1.0}) == {"y": 1.0}
        os.kill(first.pid, signal.SIGKILL)
        first.proc.wait()
        with pytest.raises(ModelUnavailable, match=r"^echo: unreachable"):
            client.evaluate({"x": 2.0})
        second, _ = start(port)
        try:
            assert client.evaluate({"x": 3.0}) == {"y": 3.0}
        finally:
            second.stop()
    finally:
        client.close()
