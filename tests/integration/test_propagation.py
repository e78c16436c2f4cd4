"""Propagation through real processes started by `loom up`, over real gRPC."""

from __future__ import annotations


import time

import grpc
import pytest

from loom.events import Committed, LoopIteration, ModelFinished, ModelStarted

from loom import ConflictError, ConvergenceError, ModelError, ModelTimeout, NotFoundError, ValidationError
from loom._status import error_info
from loom.models.pump import operating_point
from loom.models.sellar import SOLUTION
from loom.v1 import solver_pb2, solver_pb2_grpc

from .conftest import EXAMPLES, PROJECTS

pytestmark = pytest.mark.integration


def test_sellar_converges_to_the_published_solution(up):
    run = up(EXAMPLES / "sellar" / "project.yaml")
    values = run.client.get(["d1.y1", "d2.y2"])
    assert values["d1.y1"] == pytest.approx(SOLUTION["y1"], rel=1e-9)
    assert values["d2.y2"] == pytest.approx(SOLUTION["y2"], rel=1e-9)


def test_pump_loop_meets_the_closed_form_through_unit_conversions(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    events = []
    result = run.client.propagate({"pump.shutoff_head": "45 m", "pipe.static_head": "20 ft"}, on_event=events.append)
    assert result.events == events
    head, flow = operating_point(shutoff_head=45.0, static_head=20 * 0.3048)
    values = run.client.get(["pump.head", "pipe.flow", "pipe.head", "pump.flow"])
    assert values["pump.head"] == pytest.approx(head, rel=1e-9)
    assert values["pipe.flow"] == pytest.approx(flow, rel=1e-9)
    assert values["pipe.head"] == pytest.approx(head / 0.3048, rel=1e-9)  # m -> ft on the connection
    assert values["pump.flow"] == pytest.approx(flow * 0.98 * 1000 / 60, rel=1e-9)  # the expression, m³/h -> L/min
    loops = [e for e in result.events if isinstance(e, LoopIteration)]
    assert loops and loops[-1].residual < 1e-10
    assert result.revision == 2


def test_without_a_listener_only_the_result_is_streamed(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    result = run.client.propagate({"pump.shutoff_head": 41.0})
    assert [type(e) for e in result.events] == [Committed] and result.revision == 2


def test_only_the_downstream_closure_is_evaluated(up):
    run = up(PROJECTS / "concurrent.yaml")
    touched_e = run.client.propagate({"e.x": 3.0})
    assert touched_e.evaluated_models == ["e"]
    touched_a = run.client.propagate({"a.x": 2.0})
    assert sorted(touched_a.evaluated_models) == ["a", "b", "c", "d"]  # e is not downstream of a
    touched_b = run.client.propagate({"b.seconds": 0.01})
    assert touched_b.evaluated_models == ["b"]  # b.y did not change, so d's inputs did not: d is not called


def test_independent_models_run_concurrently(up):
    run = up(PROJECTS / "concurrent.yaml")
    run.client.propagate({"b.seconds": 0.4, "c.seconds": 0.4})
    result = run.client.propagate({"a.x": 2.0}, on_event=lambda event: None)
    kinds = [("model_started" if isinstance(e, ModelStarted) else "model_finished", e.model) for e in result.events
             if isinstance(e, (ModelStarted, ModelFinished))]
    b_start, c_start = kinds.index(("model_started", "b")), kinds.index(("model_started", "c"))
    first_finish = min(kinds.index(("model_finished", "b")), kinds.index(("model_finished", "c")))
    assert max(b_start, c_start) < first_finish  # both started before either finished


def test_a_bad_change_set_is_rejected_whole_naming_every_entry(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    before = run.client.get()
    with pytest.raises(ValidationError) as err:
        run.client.propagate({"pump.shutoff_head": -3.0, "pipe.static_head": "3 kg", "pump.curve": 1e-5,
                              "pipe.resistance": "abc"})
    assert sorted(err.value.problems) == [
        "pipe.resistance: expected real, got text",
        "pipe.static_head: cannot convert kg ([mass]) to m ([length])",
        "pump.shutoff_head: -3 m is below the minimum 0 m",
    ]
    assert run.client.get() == before and run.client.head() == 1  # nothing applied, not even pump.curve


def test_unknown_parameters_are_not_found(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    with pytest.raises(NotFoundError, match=r"pump.hed: model pump has no parameter 'hed'"):
        run.client.propagate({"pump.hed": 3.0})
    with pytest.raises(NotFoundError, match="no model named 'valve'"):
        run.client.get(["valve.opening"])


def test_outputs_and_driven_inputs_cannot_be_set(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    with pytest.raises(ValidationError, match="pump.head: is an output of pump; only free inputs can be set"):
        run.client.propagate({"pump.head": 3.0})
    with pytest.raises(ValidationError, match=r"pipe.head: is driven by the connection from pump.head \(line \d+\)"):
        run.client.propagate({"pipe.head": 3.0})


def test_grpc_errors_carry_canonical_codes_and_error_info(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    stub = solver_pb2_grpc.SolverServiceStub(grpc.insecure_channel(run.solver))
    request = solver_pb2.PropagateRequest(changes=[
        solver_pb2.Change(path="pump.shutoff_head", value={"real": -1.0}),
        solver_pb2.Change(path="pump.curve", value={"text": "steep"})])
    with pytest.raises(grpc.RpcError) as err:
        list(stub.Propagate(request))
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    info = error_info(err.value)
    assert info.reason == "INVALID_VALUES"
    assert sorted(info.metadata.values()) == ["pump.curve: expected real, got text",
                                              "pump.shutoff_head: -1 m is below the minimum 0 m"]
    stale = solver_pb2.PropagateRequest(changes=[solver_pb2.Change(path="pump.curve", value={"real": 1e-5})],
                                        base_revision=7)
    with pytest.raises(grpc.RpcError) as err:
        list(stub.Propagate(stale))
    assert err.value.code() == grpc.StatusCode.ABORTED
    assert err.value.details() == "base revision 7 is stale: the head is revision 1"


def test_a_stale_base_revision_is_aborted_and_a_fresh_one_commits(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    with pytest.raises(ConflictError):
        run.client.propagate({"pump.curve": 4e-5}, base_revision=0)
    assert run.client.propagate({"pump.curve": 4e-5}, base_revision=1).revision == 2


def test_a_dry_run_reports_and_commits_nothing(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    before = run.client.get()
    result = run.client.propagate({"pump.shutoff_head": 50.0}, dry_run=True)
    assert result.dry_run and result.revision == 1
    assert result.value("pump.head") > before["pump.head"]
    assert run.client.get() == before and run.client.head() == 1


def test_a_loop_that_does_not_converge_fails_and_commits_nothing(up):
    run = up(PROJECTS / "diverging.yaml")
    assert run.client.get(["grow.y"])["grow.y"] == pytest.approx(2.0, rel=1e-8)  # x = 0.5 x + 1
    before = run.client.get()
    with pytest.raises(ConvergenceError, match=r"^loop grow -> echo: did not converge in 60 iterations "
                                               r"\(residual [\d.e+]+, tolerance 1e-09\); raise solver.max_iterations "
                                               r"or set solver.aitken: true in the project file$") as err:
        run.client.propagate({"grow.gain": 2.0})
    assert err.value.reason == "LOOP_NOT_CONVERGED"
    assert run.client.get() == before and run.client.head() == 1


def test_a_model_that_raises_fails_the_propagation_by_name(up):
    run = up(PROJECTS / "concurrent.yaml")
    before = run.client.get()
    with pytest.raises(ModelError, match=r"^d: x = 480 is beyond what this model can compute") as err:
        run.client.propagate({"a.x": 60.0})
    assert err.value.model == "d" and err.value.reason == "ANALYSIS_FAILED"
    with pytest.raises(ModelError, match=r"^d: evaluate\(\) raised ZeroDivisionError: negative x"):
        run.client.propagate({"a.x": -1.0})
    assert run.client.get() == before and run.client.head() == 1


def test_a_slow_model_times_out(up):
    run = up(PROJECTS / "timeout.yaml")
    with pytest.raises(ModelTimeout, match="^slow: "):
        run.client.propagate({"slow.seconds": 2.0})
    assert run.client.head() == 1


def test_revisions_are_logged_diffed_reverted_and_watched(up):
    import threading

    run = up(EXAMPLES / "pump" / "project.yaml")
    seen = []
    watching = threading.Event()

    def watch() -> None:  # the stream is open before the commit; after the head, so nothing is missed
        stream = run.client.watch(after_revision=run.client.head())
        watching.set()
        seen.append(next(stream))
        stream.close()

    watcher = threading.Thread(target=watch)
    watcher.start()
    assert watching.wait(10)
    time.sleep(0.3)  # the stream reaches the solver first: the revision arrives live
    run.client.propagate({"pump.shutoff_head": 45.0}, author="alice", message="stronger pump")
    watcher.join(30)
    first = seen[0]
    assert (first.revision, first.author, first.message) == (2, "alice", "stronger pump")
    assert {c.path for c in first.changes} >= {"pump.shutoff_head", "pump.head"}
    run.client.propagate({"pipe.static_head": 7.0})
    log = run.client.log()
    assert [r.revision for r in log] == [3, 2, 1]
    diff = {c.path: (c.old, c.new) for c in run.client.diff(1, 3)}
    assert diff["pump.shutoff_head"] == (40.0, 45.0) and diff["pipe.static_head"] == (5.0, 7.0)
    reverted = run.client.revert(1, author="bob")
    assert reverted.revision == 4
    assert run.client.get(["pump.head"])["pump.head"] == pytest.approx(operating_point()[0], rel=1e-9)
    assert run.client.get(["pump.shutoff_head"], revision=2)["pump.shutoff_head"] == 45.0


def test_the_journal_is_listed_a_page_at_a_time_and_a_bad_token_is_named(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    for head in (41.0, 42.0, 43.0, 44.0):
        run.client.propagate({"pump.shutoff_head": head})
    assert run.client.head() == 5
    with grpc.insecure_channel(run.solver) as channel:
        stub = solver_pb2_grpc.SolverServiceStub(channel)
        pages, token = [], ""
        while True:
            page = stub.ListRevisions(solver_pb2.ListRevisionsRequest(page_size=2, page_token=token))
            pages.append([r.revision for r in page.revisions])
            token = page.next_page_token
            if not token:
                break
        assert pages == [[5, 4], [3, 2], [1]]
        with pytest.raises(grpc.RpcError) as bad:
            stub.ListRevisions(solver_pb2.ListRevisionsRequest(page_token="not-a-token"))
        assert bad.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert bad.value.details() == ("page_token: 'not-a-token' is not a page token of this list; pass the "
                                       "next_page_token of the previous page, or none for the first")
        with pytest.raises(grpc.RpcError) as negative:
            stub.ListRevisions(solver_pb2.ListRevisionsRequest(page_size=-1))
        assert negative.value.details() == "page_size: -1 is below the minimum 0"
    assert [r.revision for r in run.client.log()] == [5, 4, 3, 2, 1]
    assert [r.revision for r in run.client.log(limit=3)] == [5, 4, 3]
