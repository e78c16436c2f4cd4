"""The solver engine in-process: models behind LocalModelClient, a real journal, no network."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from loom import ConflictError, ConvergenceError, ModelError, NotFoundError, ValidationError
from loom.evaluation import LocalModelClient
from loom.journal import Journal
from loom.models.pump import operating_point
from loom.models.sellar import SOLUTION
from loom.project import bind, load_project
from loom.services.model_host import instantiate
from loom.solver import Engine
from loom.events import Change, Committed, Event, Failed, LoopIteration, ModelStarted

ROOT = Path(__file__).resolve().parents[2]


def engine(project_file: Path, tmp_path: Path, **settings) -> Engine:
    project = load_project(project_file)
    if settings:
        project = dataclasses.replace(project, settings=dataclasses.replace(project.settings, **settings))
    models = {name: instantiate(decl.run, decl.options) for name, decl in project.models.items()}
    bound = bind(project, {name: m.interface for name, m in models.items()})
    e = Engine(bound, {n: LocalModelClient(m, name=n) for n, m in models.items()}, Journal(tmp_path / "j.sqlite3"))
    e.initial_solve()
    return e


def change(path: str, value, unit: str = "") -> Change:  # noqa: ANN001
    return Change(path, value, unit)


@pytest.fixture
def pump(tmp_path: Path) -> Engine:
    return engine(ROOT / "examples" / "pump" / "project.yaml", tmp_path)


def test_the_initial_solve_records_every_parameter_as_revision_one(pump: Engine):
    assert pump.head == 1
    recorded = pump.journal.state(1)
    assert set(recorded) == {p for p, _ in pump._specs()}
    assert recorded["pump.head"] == pytest.approx(operating_point()[0], rel=1e-9)


def test_a_change_with_a_unit_is_converted_and_propagated(pump: Engine):
    outcome = pump.propagate([change("pipe.static_head", 20.0, "ft")])
    assert pump.state["pipe.static_head"] == pytest.approx(6.096)
    assert pump.state["pump.head"] == pytest.approx(operating_point(static_head=6.096)[0], rel=1e-9)
    assert outcome.revision == 2 and pump.journal.head() == 2


def test_every_bad_entry_is_named_and_nothing_is_applied(pump: Engine):
    before = dict(pump.state)
    with pytest.raises(ValidationError) as err:
        pump.propagate([change("pump.shutoff_head", -1.0), change("pump.curve", "steep"),
                        change("pipe.static_head", 2.0, "kg"), change("pump.head", 3.0),
                        change("pipe.head", 3.0), change("pump.curve", 1.0)])
    assert err.value.problems == [
        "pump.shutoff_head: -1 m is below the minimum 0 m",
        "pump.curve: expected real, got text",
        "pipe.static_head: cannot convert kg ([mass]) to m ([length])",
        "pump.head: is an output of pump; only free inputs can be set",
        "pipe.head: is driven by the connection from pump.head (line 9); set a free input instead",
        "pump.curve: set twice in one change set",
    ]
    assert pump.state == before and pump.head == 1


def test_unknown_paths_are_not_found_with_the_other_problems(pump: Engine):
    with pytest.raises(NotFoundError) as err:
        pump.propagate([change("valve.x", 1.0), change("pump.hed", 1.0), change("pump.curve", -1.0)])
    assert err.value.message == ("valve.x: no model named 'valve' (the project has pipe, pump); "
                                 "pump.hed: model pump has no parameter 'hed'; "
                                 "pump.curve: -1 m * min ** 2 / l ** 2 is below the minimum 0 m * min ** 2 / l ** 2")


def test_a_change_that_changes_nothing_commits_nothing(pump: Engine):
    outcome = pump.propagate([change("pump.shutoff_head", 40.0)])
    assert outcome.changes == [] and outcome.revision == 1 and pump.journal.head() == 1


def test_a_stale_base_revision_is_a_conflict(pump: Engine):
    with pytest.raises(ConflictError, match="base revision 3 is stale: the head is revision 1"):
        pump.propagate([change("pump.shutoff_head", 41.0)], base_revision=3)


def test_a_dry_run_changes_nothing(pump: Engine):
    before = dict(pump.state)
    outcome = pump.propagate([change("pump.shutoff_head", 50.0)], dry_run=True)
    assert outcome.dry_run and {c.path: c.new for c in outcome.changes}["pump.head"] > before["pump.head"]
    assert pump.state == before and pump.journal.head() == 1


def test_events_stream_in_order_and_end_with_committed(pump: Engine):
    events: list[Event] = []
    pump.propagate([change("pump.shutoff_head", 45.0)], emit=events.append)
    assert isinstance(events[0], ModelStarted) and isinstance(events[-1], Committed)
    iterations = [e for e in events if isinstance(e, LoopIteration)]
    assert iterations
    assert [i.iteration for i in iterations] == list(range(1, len(iterations) + 1))
    assert iterations[-1].residual < 1e-10


@pytest.mark.parametrize("aitken", [False, True])
def test_sellar_converges_to_the_published_solution_with_and_without_aitken(tmp_path: Path, aitken: bool):
    e = engine(ROOT / "examples" / "sellar" / "project.yaml", tmp_path, aitken=aitken)
    assert e.state["d1.y1"] == pytest.approx(SOLUTION["y1"], rel=1e-9)
    assert e.state["d2.y2"] == pytest.approx(SOLUTION["y2"], rel=1e-9)


def test_aitken_needs_fewer_sweeps_on_the_pump_loop(tmp_path: Path):
    counts = {}
    for aitken in (False, True):
        e = engine(ROOT / "examples" / "pump" / "project.yaml", tmp_path / str(aitken), aitken=aitken)
        events: list[Event] = []
        e.propagate([change("pump.shutoff_head", 45.0)], emit=events.append)
        counts[aitken] = sum(isinstance(ev, LoopIteration) for ev in events)
        assert e.state["pump.head"] == pytest.approx(operating_point(shutoff_head=45.0)[0], rel=1e-9)
    assert counts[True] < counts[False]


def test_a_loop_that_hits_its_limit_fails_and_commits_nothing(tmp_path: Path):
    e = engine(ROOT / "examples" / "pump" / "project.yaml", tmp_path)
    e.settings = dataclasses.replace(e.settings, aitken=False, max_iterations=5)
    before = dict(e.state)
    with pytest.raises(ConvergenceError, match=r"^loop pump -> pipe: did not converge in 5 iterations"):
        e.propagate([change("pump.shutoff_head", 45.0)])
    assert e.state == before and e.journal.head() == 1


def test_a_model_that_cannot_compute_fails_by_name(pump: Engine):
    before = dict(pump.state)
    with pytest.raises(ModelError, match=r"^pump: flow [\d.]+ L/min is beyond the pump curve") as err:
        pump.propagate([change("pump.curve", 0.01)])
    assert err.value.model == "pump" and err.value.reason == "ANALYSIS_FAILED"
    assert pump.state == before and pump.journal.head() == 1


def test_values_at_a_past_revision_and_revision_zero(pump: Engine):
    pump.propagate([change("pump.shutoff_head", 45.0)])
    assert pump.values(["pump.shutoff_head"], revision=1) == (1, {"pump.shutoff_head": 40.0})
    assert pump.values(["pump"])[1]["pump.shutoff_head"] == 45.0
    with pytest.raises(NotFoundError, match="revision 9: no such revision"):
        pump.values([], revision=9)


def test_array_values_round_trip_through_the_journal(tmp_path: Path):
    from loom.function import func_model

    def norm(v=np.zeros(3)):  # noqa: ANN001, B008
        return float(np.linalg.norm(v))

    Norm = func_model(norm, name="Norm").input("v", shape=[3]).output("n").build()
    project_file = tmp_path / "p.yaml"
    project_file.write_text("name: arrays\nmodels:\n  n: {run: 'x:Norm'}\n")
    project = load_project(project_file)
    bound = bind(project, {"n": Norm().interface})
    e = Engine(bound, {"n": LocalModelClient(Norm(), name="n")}, Journal(tmp_path / "j.sqlite3"))
    e.initial_solve()
    e.propagate([Change("n.v", np.array([3.0, 4.0, 0.0]))])
    assert e.state["n.n"] == 5.0
    with pytest.raises(ValidationError, match=r"n.v: shape 2 does not match 3"):
        e.propagate([Change("n.v", np.array([3.0, 4.0]))])
    np.testing.assert_array_equal(e.journal.state()["n.v"], [3.0, 4.0, 0.0])


def test_a_dry_run_for_some_outputs_computes_only_what_they_need(tmp_path: Path):
    e = engine(ROOT / "examples" / "sellar" / "project.yaml", tmp_path)
    some = e.propagate([change("design.z1", 4.0)], dry_run=True, outputs=["d1.y1"])
    assert "obj" not in some.evaluated and {"design", "d1", "d2"} <= set(some.evaluated)
    assert not any(c.path.startswith("obj.") for c in some.changes)
    full = e.propagate([change("design.z1", 4.0)], dry_run=True)
    assert "obj" in full.evaluated
    assert {c.path: c.new for c in some.changes}["d1.y1"] == {c.path: c.new for c in full.changes}["d1.y1"]


def test_outputs_are_named_for_dry_runs_only_and_must_be_outputs(pump: Engine):
    with pytest.raises(ValidationError, match="outputs: a commit computes every output"):
        pump.propagate([change("pump.shutoff_head", 41.0)], outputs=["pump.head"])
    with pytest.raises(NotFoundError) as err:
        pump.propagate([change("pump.shutoff_head", 41.0)], dry_run=True, outputs=["pump.curve", "pump.hed"])
    assert err.value.message == "pump.curve: is an input, not an output; pump.hed: model pump has no parameter 'hed'"
    assert pump.head == 1


def _bound_pair(tmp_path: Path, *, seconds: float = 0.0) -> Engine:
    """source.y drives sink.z (bounded 0..10); the sink sleeps ``seconds`` (an option) on every call."""
    import time

    from loom.function import func_model

    def source(x: float = 1.0) -> float:
        return x

    def sink(z: float = 1.0, pause: float = 0.0) -> float:
        time.sleep(pause)
        return 2 * z

    Source = func_model(source, name="Source").input("x").output("y").build()
    Sink = func_model(sink, name="Sink").input("z", minimum=0, maximum=10).output("w").build()
    project_file = tmp_path / "pair.yaml"
    project_file.write_text("name: pair\nmodels:\n  source: {run: 'x:Source'}\n  sink: {run: 'x:Sink'}\n"
                            "connections:\n  - sink.z <- source.y\n")
    models = {"source": Source(), "sink": Sink(pause=seconds)}
    bound = bind(load_project(project_file), {n: m.interface for n, m in models.items()})
    e = Engine(bound, {n: LocalModelClient(m, name=n) for n, m in models.items()}, Journal(tmp_path / "j.sqlite3"))
    e.initial_solve()
    return e


def test_a_driven_input_out_of_bounds_fails_naming_the_connection(tmp_path: Path):
    from loom import DrivenValueError

    e = _bound_pair(tmp_path)
    events: list[Event] = []
    with pytest.raises(DrivenValueError) as err:
        e.propagate([change("source.x", 20.0)], emit=events.append)
    assert err.value.message == "sink.z: 20 is above the maximum 10 (driven by source.y on line 6)"
    assert isinstance(events[-1], Failed) and events[-1].error is err.value
    assert e.head == 1 and e.state["sink.z"] == 1.0


def test_a_dry_run_does_not_wait_for_a_commit_in_progress(tmp_path: Path):
    import threading

    e = _bound_pair(tmp_path, seconds=0.0)
    sink = e.clients["sink"].model
    slow = threading.Event()
    release = threading.Event()
    original = sink.evaluate

    def held(inputs):  # noqa: ANN001
        if inputs["z"] == 5.0:  # only the commit's evaluation waits
            slow.set()
            release.wait(10)
        return original(inputs)

    sink.evaluate = held
    committing = threading.Thread(target=lambda: e.propagate([change("source.x", 5.0)]))
    committing.start()
    assert slow.wait(10)  # the commit is inside the sink now, holding the commit lock
    dry = e.propagate([change("source.x", 3.0)], dry_run=True)
    assert dry.revision == 1 and {c.path: c.new for c in dry.changes}["sink.w"] == 6.0
    release.set()
    committing.join(10)
    assert e.head == 2 and e.state["sink.w"] == 10.0


def test_a_journal_that_cannot_record_fails_the_propagation_and_changes_nothing(tmp_path: Path):
    import sqlite3

    from loom import JournalError

    e = _bound_pair(tmp_path)

    def full(**_kw):  # noqa: ANN003
        raise sqlite3.OperationalError("database or disk is full")

    e.journal.commit = full
    events: list[Event] = []
    with pytest.raises(JournalError, match="the journal could not record the revision: OperationalError: database or "
                                           "disk is full"):
        e.propagate([change("source.x", 2.0)], emit=events.append)
    assert isinstance(events[-1], Failed) and events[-1].error.reason == "JOURNAL_FAILED"
    assert e.head == 1 and e.state["sink.w"] == 2.0


def test_infinite_values_are_refused(pump: Engine):
    with pytest.raises(ValidationError, match=r"pipe.static_head: inf is not a finite number"):
        pump.propagate([change("pipe.static_head", float("inf"))])


def test_diff_from_revision_zero_is_against_the_defaults(pump: Engine):
    pump.propagate([change("pump.shutoff_head", 45.0)])
    diff = {c.path: (c.old, c.new) for c in pump.diff(0, 2)}
    assert diff["pump.shutoff_head"] == (40.0, 45.0)  # the default, not "no value"
    assert "pipe.static_head" not in diff  # at its default in both
    assert diff["pump.head"][0] is None  # outputs have no value before the initial solve


class _Liar(LocalModelClient):
    """A model client whose host, after the initial solve, replies with ``reply(outputs)``: a host that breaks the rules."""

    def __init__(self, model, reply, **kw) -> None:  # noqa: ANN001
        super().__init__(model, **kw)
        self.reply = reply
        self.lying = False

    def evaluate(self, inputs, *, timeout=None, outputs=()):  # noqa: ANN001
        honest = super().evaluate(inputs, timeout=timeout, outputs=outputs)
        return self.reply(dict(honest)) if self.lying else honest


@pytest.mark.parametrize(("reply", "problem"), [
    (lambda out: {}, "source.y: missing from the reply"),
    (lambda out: {"y": "2"}, "source.y: expected real, got text"),
    (lambda out: {"y": float("nan")}, "source.y: nan is not a finite number"),
    (lambda out: {"y": 2e6}, "source.y: 2e+06 m is above the maximum 1e+06 m"),
    (lambda out: {**out, "bogus": 1.0}, "source.bogus: no such output"),
    (lambda out: {**out, "x": 1.0}, "source.x: no such output"),
    (lambda out: {"y": np.array([1.0, 2.0])}, "source.y: expected real, got array"),
])
def test_every_reply_is_checked_against_the_bound_interface_and_a_bad_one_commits_nothing(tmp_path: Path, reply,
                                                                                            problem: str):
    from loom import InvalidReply
    from loom.function import func_model

    Source = func_model(lambda x=1.0: x, name="Source").input("x").output("y", unit="m", maximum=1e6).build()
    Sink = func_model(lambda z=1.0: 2 * z, name="Sink").input("z", unit="m").output("w").build()
    project_file = tmp_path / "pair.yaml"
    project_file.write_text("name: pair\nmodels:\n  source: {run: 'x:Source'}\n  sink: {run: 'x:Sink'}\n"
                            "connections:\n  - sink.z <- source.y\n")
    models = {"source": Source(), "sink": Sink()}
    liar = _Liar(models["source"], reply, name="source")
    bound = bind(load_project(project_file), {n: m.interface for n, m in models.items()})
    e = Engine(bound, {"source": liar, "sink": LocalModelClient(models["sink"], name="sink")},
               Journal(tmp_path / "j.sqlite3"))
    e.initial_solve()
    before, liar.lying = dict(e.state), True
    events: list[Event] = []
    with pytest.raises(InvalidReply) as err:
        e.propagate([change("source.x", 3.0)], emit=events.append)
    assert err.value.message == f"source: invalid reply: {problem}"
    assert err.value.model == "source" and err.value.metadata["output"] == problem.partition(":")[0]
    assert isinstance(events[-1], Failed) and events[-1].error is err.value
    assert e.state == before and e.head == 1 and e.journal.head() == 1


def test_what_changed_between_two_interfaces_is_said_in_a_few_words():
    from loom.function import func_model
    from loom.solver import interface_changes

    old = func_model(lambda x=1.0: x, name="M").input("x", unit="mm").output("y").build()().interface
    bumped = dataclasses.replace(old, version="2")
    renamed = func_model(lambda x=1.0: x, name="M").input("x", unit="m").output("z").build()().interface
    assert interface_changes(old, bumped) == "1 → 2"
    assert interface_changes(old, dataclasses.replace(renamed, version="3")) == (
        "1 → 3: removed output y; added output z; x in mm → m")
    assert interface_changes(old, renamed) == "removed output y; added output z; x in mm → m"
    assert interface_changes(old, old) == "interface changed"


def test_the_journal_keeps_a_change_as_its_author_typed_it(pump: Engine):
    pump.propagate([change("pipe.static_head", 20.0, "ft"), change("pump.shutoff_head", "45 m"),
                    change("pump.curve", 4e-5)])
    entries = {c.path: c for c in pump.journal.revision(2).change_set}
    assert entries["pipe.static_head"].value == pytest.approx(6.096) and entries["pipe.static_head"].unit == "m"
    assert entries["pipe.static_head"].typed == "20 ft"
    assert entries["pump.shutoff_head"].typed == "" and entries["pump.curve"].typed == ""
