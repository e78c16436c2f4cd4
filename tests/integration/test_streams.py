"""Watch streams against a real solver: many idle watchers cost it nothing, a watcher that never reads is cut off.

The watchers here are raw gRPC calls that are never read from.  A stream is live
once its headers arrive (the solver sends them as soon as the watcher is
subscribed), so the tests wait on those, never on time.
"""

from __future__ import annotations

import threading

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from loom.events import ModelStarted
from loom.v1 import solver_pb2, solver_pb2_grpc

from .conftest import EXAMPLES, PROJECTS

pytestmark = pytest.mark.integration

#: Seconds a watch call may stay open; only an old solver that starves would get near it.
WATCH_DEADLINE = 120.0
#: The solver's per-watcher buffer in the slow-watcher test (LOOM_WATCH_BUFFER).
BUFFER = 4
#: A client that takes in at most about this many bytes of a stream it does not read (no window growth).
SMALL_WINDOW = [("grpc.http2.bdp_probe", 0), ("grpc.http2.lookahead_bytes", 1024)]


def _watch(stub: solver_pb2_grpc.SolverServiceStub, after: int | None = None) -> grpc.Call:
    """A WatchRevisions call, live (subscribed) when this returns; nothing of it is read."""
    request = solver_pb2.WatchRevisionsRequest()
    if after is not None:
        request.after_revision = after
    call = stub.WatchRevisions(request, timeout=WATCH_DEADLINE)
    call.initial_metadata()  # blocks until the solver has subscribed this watcher
    return call


def _health(address: str) -> int:
    with grpc.insecure_channel(address) as channel:
        stub = health_pb2_grpc.HealthStub(channel)
        return stub.Check(health_pb2.HealthCheckRequest(service="loom.v1.SolverService"), timeout=10).status


def test_200_idle_watchers_do_not_lock_out_the_solver(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    head = run.client.head()
    channels = [grpc.insecure_channel(run.solver) for _ in range(4)]
    try:
        stubs = [solver_pb2_grpc.SolverServiceStub(c) for c in channels]
        watchers = [_watch(stubs[i % len(stubs)]) for i in range(200)]  # the old solver had 64 threads for all
        assert _health(run.solver) == health_pb2.HealthCheckResponse.SERVING
        result = run.client.propagate({"pump.shutoff_head": 41.0})  # within the client's normal timeout
        assert result.revision == head + 1
        assert run.client.get(["pump.shutoff_head"])["pump.shutoff_head"] == pytest.approx(41.0)
        assert _health(run.solver) == health_pb2.HealthCheckResponse.SERVING
        # and every one of them was sent the revision, waiting to be read
        assert {next(w).revision.revision for w in watchers} == {head + 1}
        for w in watchers:
            w.cancel()
    finally:
        for c in channels:
            c.close()
    assert _health(run.solver) == health_pb2.HealthCheckResponse.SERVING


def test_health_and_reads_answer_during_a_long_propagation_with_watchers(up):
    run = up(PROJECTS / "concurrent.yaml")
    with grpc.insecure_channel(run.solver) as channel:
        stub = solver_pb2_grpc.SolverServiceStub(channel)
        watchers = [_watch(stub) for _ in range(100)]
        during: list[tuple[int, float]] = []

        def on_event(event) -> None:  # noqa: ANN001 - while e sleeps in its model, the solver must still answer
            if isinstance(event, ModelStarted) and event.model == "e" and not during:
                during.append((_health(run.solver), run.client.get(["a.x"])["a.x"]))

        result = run.client.propagate({"e.x": 2.0, "e.seconds": 2.0}, on_event=on_event)
        assert during == [(health_pb2.HealthCheckResponse.SERVING, pytest.approx(1.0))]
        assert {next(w).revision.revision for w in watchers} == {result.revision}
        for w in watchers:
            w.cancel()


def test_a_watcher_that_never_reads_is_cut_off(up, monkeypatch):
    monkeypatch.setenv("LOOM_WATCH_BUFFER", str(BUFFER))
    run = up(EXAMPLES / "pump" / "project.yaml")
    head = run.client.head()
    commits = 40  # far more than the buffer and what the small window lets through
    with grpc.insecure_channel(run.solver, options=SMALL_WINDOW) as slow_channel, \
            grpc.insecure_channel(run.solver) as channel:
        slow = _watch(solver_pb2_grpc.SolverServiceStub(slow_channel))
        # a watcher that reads keeps up with every revision, whatever the slow one does
        reader = _watch(solver_pb2_grpc.SolverServiceStub(channel))
        seen: list[int] = []
        progress = threading.Condition()

        def read() -> None:
            for r in reader:
                with progress:
                    seen.append(r.revision.revision)
                    progress.notify_all()
                if len(seen) == commits:
                    return

        thread = threading.Thread(target=read, daemon=True)
        thread.start()
        for i in range(commits):
            # A reader keeps up when it reads what comes: it is never let fall more than two revisions behind
            # (the buffer holds four), however busy the machine keeps this process's threads.
            with progress:
                assert progress.wait_for(lambda: len(seen) >= i - 1 or not thread.is_alive(), WATCH_DEADLINE)
            run.client.propagate({"pump.shutoff_head": 40.0 + 0.1 * (i + 1)})
        thread.join(timeout=WATCH_DEADLINE)
        assert seen == list(range(head + 1, head + commits + 1))
        reader.cancel()
        # the slow watcher: what was in flight when it fell behind, then the end of its stream
        got: list[int] = []
        with pytest.raises(grpc.RpcError) as err:
            for r in slow:
                got.append(r.revision.revision)
        assert err.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
        assert "watcher too slow" in err.value.details()
        assert got == list(range(head + 1, head + 1 + len(got))) and len(got) < commits
        # a new watcher resumes where it left off, from the journal
        again = _watch(solver_pb2_grpc.SolverServiceStub(channel), after=got[-1] if got else head)
        assert next(again).revision.revision == (got[-1] if got else head) + 1
        again.cancel()
    assert run.client.propagate({"pump.shutoff_head": 45.0}).revision == head + commits + 1
    assert _health(run.solver) == health_pb2.HealthCheckResponse.SERVING
