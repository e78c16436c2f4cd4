"""Scenario files: every mistake named with its line; every comparison judged right."""

from __future__ import annotations

from pathlib import Path

import pytest

from loom import LoomError, ProjectError
from loom import Causality, ParameterSpec, ValueType
from loom.scenario import Expectation, check, export, load_scenario

ROOT = Path(__file__).resolve().parents[2]
LENGTH = ParameterSpec("height", ValueType.REAL, Causality.OUTPUT, unit="m")
FLAG = ParameterSpec("fits", ValueType.BOOLEAN, Causality.OUTPUT)


def scenario(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "s.yaml"
    path.write_text(text)
    return path


def test_the_b_pillar_scenario_loads():
    s = load_scenario(ROOT / "scenarios" / "b_pillar.yaml")
    assert [step.name for step in s.steps] == ["baseline door", "B-pillar scaled by 1.4"]
    assert s.steps[1].changes == {"form.b_pillar_scale": 1.4}
    assert {e.path: e.op for e in s.steps[1].expectations}["glass.fits_in_door"] == "equals"


@pytest.mark.parametrize(("text", "message"), [
    ("steps: 3\n", ":1: 'steps' must be a list of steps"),
    ("steps:\n  - name: a\n    sett: {}\n", ":3: step 1: unknown key 'sett' (expected name, set, expect)"),
    ("steps:\n  - set: {glass: 3}\n", ":2: 'glass' is not a model.parameter path"),
    ("steps:\n  - expect:\n      a.b: {gt: 1, lt: 2}\n", ":3: a.b: give exactly one comparison, got 2"),
    ("steps:\n  - expect:\n      a.b: {between: [1]}\n", ":3: a.b: 'between' takes a list of two bounds"),
    ("steps:\n  - expect:\n      a.b: {gt: 1, tol: 1%}\n", ":3: a.b: 'tol' goes with 'approx' only"),
    ("steps:\n  - expect:\n      a.b: {increased: 1}\n", ":3: a.b: write 'increased: true'"),
    ("steps:\n  - name: [\n", ":3: not valid YAML"),
    ("stepz: []\n", ":1: unknown key 'stepz' (expected project, steps, description)"),
    ("steps:\n  - set:\n      a.b: 1\n      a.b: 2\n", ":4: step 1: a.b is set twice (first at line 3)"),
    ("steps:\n  - expect:\n      a.b: 1\n      a.b: 2\n", ":4: step 1: a.b is expected twice (first at line 3)"),
])
def test_a_bad_scenario_names_file_and_line(tmp_path: Path, text: str, message: str):
    path = scenario(tmp_path, text)
    with pytest.raises(ProjectError) as err:
        load_scenario(path)
    assert err.value.message.startswith(f"{path}{message}"), err.value.message


def test_a_missing_scenario_file_is_named(tmp_path: Path):
    with pytest.raises(ProjectError, match=r"nope.yaml: cannot read the scenario"):
        load_scenario(tmp_path / "nope.yaml")


@pytest.mark.parametrize(("op", "operand", "tol", "value", "before", "holds"), [
    ("approx", "630 mm", "3%", 0.64, None, True),
    ("approx", "630 mm", "1 mm", 0.64, None, False),
    ("approx", 0.63, None, 0.63 * (1 + 1e-12), None, True),
    ("gt", "100 mm", None, 0.2, None, True),
    ("le", "0.2 m", None, 0.2, None, True),
    ("lt", "0.2 m", None, 0.2, None, False),
    ("between", ["10 cm", "30 cm"], None, 0.2, None, True),
    ("between", ["10 cm", "30 cm"], None, 0.4, None, False),
    ("increased", True, None, 0.3, 0.2, True),
    ("decreased", True, None, 0.3, 0.2, False),
    ("unchanged", True, None, 0.2, 0.2, True),
    ("equals", 0.2, None, 0.2, None, True),
])
def test_comparisons_convert_units_and_judge(op, operand, tol, value, before, holds):  # noqa: ANN001
    problem = check(Expectation("glass.height", op, operand, tol, 7), LENGTH, value, before)
    assert (problem == "") is holds, problem


def test_a_failed_comparison_says_what_was_found():
    assert check(Expectation("glass.height", "gt", "1 m", None, 3), LENGTH, 0.5, None) == \
        "glass.height: expected > 1 m vs got 0.5 m"
    assert check(Expectation("glass.fits", "equals", True, None, 3), FLAG, False, None) == \
        "glass.fits: expected true vs got false"
    with pytest.raises(LoomError) as err:  # a scenario that compares a length with a mass is wrong itself
        check(Expectation("glass.height", "gt", "1 kg", None, 3), LENGTH, 0.5, None)
    assert err.value.message == "glass.height (line 3): cannot convert kg ([mass]) to m ([length])"


def test_an_exported_journal_is_a_scenario_that_loads(tmp_path: Path):
    from loom.client import Revision, ValueChange
    from datetime import datetime

    revisions = [Revision(2, datetime(2026, 12, 12), "alice", "taller", {"form.scale": 1.4},
                          [ValueChange("form.scale", 1.0, 1.4), ValueChange("glass.height", 0.45, 0.63, "m"),
                           ValueChange("glass.fits", True, False)], {}, 3)]
    specs = {"form.scale": ParameterSpec("scale", ValueType.REAL, Causality.INPUT, default=1.0),
             "glass.height": LENGTH, "glass.fits": FLAG}
    path = scenario(tmp_path, export(revisions, specs))
    step = load_scenario(path).steps[0]
    assert step.changes == {"form.scale": 1.4}
    assert {e.path: (e.op, e.operand) for e in step.expectations} == {
        "glass.height": ("approx", "0.63 m"), "glass.fits": ("equals", False)}


# -- what a failed expectation says: "expected X vs got Y", in the unit X was written in ---------------------------
FLOW = ParameterSpec("flow", ValueType.REAL, Causality.OUTPUT, unit="m**3/h")
COUNT = ParameterSpec("count", ValueType.INTEGER, Causality.OUTPUT)
KIND = ParameterSpec("kind", ValueType.CHOICE, Causality.OUTPUT, choices=("single-rail cable", "dual-rail"))
POINTS = ParameterSpec("points", ValueType.ARRAY, Causality.OUTPUT, unit="m", shape=(-1, 2))
MESH = ParameterSpec("mesh", ValueType.BLOB, Causality.OUTPUT, media_type="model/stl")


@pytest.mark.parametrize(("spec", "op", "operand", "tol", "value", "before", "message"), [
    (LENGTH, "approx", "630 mm", "3%", 0.7, None, "glass.x: expected 630 mm ± 3% vs got 700 mm"),
    (LENGTH, "approx", 0.63, None, 0.7, None, "glass.x: expected 0.63 m ± 1e-07% vs got 0.7 m"),
    (LENGTH, "approx", "24.4408 m", "1 mm", 24.5, None, "glass.x: expected 24.4408 m ± 1 mm vs got 24.5 m"),
    (LENGTH, "equals", 0.2, None, 0.3, None, "glass.x: expected 0.2 m vs got 0.3 m"),
    (FLOW, "lt", "1 m**3/h", None, 32.5915, None, "glass.x: expected < 1 m**3/h vs got 32.5915 m**3/h"),
    (FLOW, "gt", "650 L/min", None, 38.0, None, "glass.x: expected > 650 L/min vs got 633.333 L/min"),
    (LENGTH, "ge", "1 m", None, 0.5, None, "glass.x: expected ≥ 1 m vs got 0.5 m"),
    (LENGTH, "between", ["10 cm", "30 cm"], None, 0.4, None, "glass.x: expected between 10 cm and 30 cm vs got 40 cm"),
    (LENGTH, "increased", True, None, 19.3735, 27.7053, "glass.x: expected increased from 27.7053 m vs got 19.3735 m"),
    (LENGTH, "decreased", True, None, 0.3, 0.2, "glass.x: expected decreased from 0.2 m vs got 0.3 m"),
    (LENGTH, "unchanged", True, None, 0.3, 0.2, "glass.x: expected unchanged at 0.2 m vs got 0.3 m"),
    (COUNT, "equals", 3, None, 4, None, "glass.x: expected 3 vs got 4"),
    (KIND, "equals", "dual-rail", None, "single-rail cable", None,
     "glass.x: expected 'dual-rail' vs got 'single-rail cable'"),
])
def test_a_failure_reads_expected_vs_got(spec, op, operand, tol, value, before, message):  # noqa: ANN001
    assert check(Expectation("glass.x", op, operand, tol, 7), spec, value, before) == message


def test_arrays_compare_element_by_element_within_a_tolerance_of_their_largest_magnitude():
    import numpy as np

    want = [[0.0, 1.0], [2.0, 4.0]]
    near = Expectation("glass.points", "approx", want, "1%", 7)
    assert check(near, POINTS, np.array([[0.03, 1.0], [2.0, 4.0]]), None) == ""  # 0.03 is within 1 % of 4
    assert check(near, POINTS, np.array([[0.0, 1.0], [2.0, 4.1]]), None) == (
        "glass.points: expected [0, 1, 2, 4] m ± 1% vs got [0, 1, 2, 4.1] m (element [1, 1] is 4.1 m, expected 4 m)")
    assert check(near, POINTS, np.zeros((3, 2)), None) == "glass.points: expected [0, 1, 2, 4] m ± 1% vs got an array 3x2"
    exact = Expectation("glass.points", "equals", want, None, 7)
    assert check(exact, POINTS, np.array(want), None) == ""
    assert check(exact, POINTS, np.array(want) + 1e-12, None).startswith("glass.points: expected [0, 1, 2, 4] m vs got")


def test_blobs_compare_by_their_sha256():
    from loom import Blob

    mesh = Blob("model/stl", b"solid pane")
    assert check(Expectation("glass.mesh", "sha256", mesh.sha256, None, 7), MESH, mesh, None) == ""
    other = Blob("model/stl", b"solid door")
    assert check(Expectation("glass.mesh", "sha256", mesh.sha256, None, 7), MESH, other, None) == (
        f"glass.mesh: expected sha256 {mesh.sha256[:12]}… vs got sha256 {other.sha256[:12]}…")
    assert check(Expectation("glass.mesh", "unchanged", True, None, 7), MESH, mesh, Blob("model/stl", b"solid pane")) == ""


# -- a scenario is checked whole against the project before anything commits ---------------------------------------
PUMP = ROOT / "examples" / "pump" / "project.yaml"


@pytest.fixture
def pump(tmp_path: Path):  # noqa: ANN201
    from engine_client import EngineClient  # beside this file (tests/unit is on sys.path)

    client = EngineClient(PUMP, tmp_path / "journal.sqlite3")
    yield client
    client.close()


BAD = """\
steps:
  - name: a weaker pump
    set:
      pump.shutoff_head: 30 kg
      pump.head: 3 m
      pump.flow: 100
      pipe.static_head: 3 mmm
      pipe.resistance: a lot
      pump.curve: -1
      pump.shutof_head: 30 m
      valve.x: 1
    expect:
      pump.head: {increased: true}
      pipe.flow: {lt: 1 kg}
      pipe.head: {between: [1 m, 2 s]}
      pipe.static_head: true
      pump.curve: {sha256: abc}
      pipe.flw: {gt: 1}
"""


def test_a_scenario_that_does_not_fit_the_project_names_every_line_and_commits_nothing(tmp_path: Path, pump):
    from loom.scenario import ScenarioError, run

    path = scenario(tmp_path, BAD)
    with pytest.raises(ScenarioError) as err:
        run(load_scenario(path), pump, start="defaults")
    assert err.value.problems == [
        f"{path}:4: pump.shutoff_head: cannot convert kg ([mass]) to m ([length])",
        f"{path}:5: pump.head: is an output of pump; only free inputs can be set",
        f"{path}:6: pump.flow: is driven by the connection from pipe.flow (line 10 of the project); "
        "set a free input instead",
        f"{path}:7: pipe.static_head: unknown unit 'mmm'",
        f"{path}:8: pipe.resistance: expected real, got text 'a lot'",
        f"{path}:9: pump.curve: -1 m * min ** 2 / l ** 2 is below the minimum 0 m * min ** 2 / l ** 2",
        f"{path}:10: pump.shutof_head: model pump has no parameter 'shutof_head' (did you mean shutoff_head?)",
        f"{path}:11: valve.x: no model named 'valve' (the project has pipe, pump)",
        f"{path}:14: pipe.flow: cannot convert kg ([mass]) to m**3/h ([length] ** 3 / [time])",
        f"{path}:15: pipe.head: cannot convert s ([time]) to ft ([length])",
        f"{path}:16: pipe.static_head: compares a real with True",
        f"{path}:17: pump.curve: 'sha256' compares blobs; this is a real",
        f"{path}:18: pipe.flw: model pipe has no parameter 'flw' (did you mean flow?)",
    ]
    assert err.value.message == "; ".join(err.value.problems) and err.value.reason == "PROJECT_INVALID"
    assert pump.head() == 1  # not even the revert to the defaults was committed


def test_a_run_from_the_defaults_reverts_first_as_one_revision_and_repeats(tmp_path: Path, pump):
    from loom.scenario import Runner, run

    ok = load_scenario(ROOT / "tests" / "integration" / "scenarios" / "pump_ok.yaml")
    pump.propagate({"pump.shutoff_head": "45 m"})
    assert pump.head() == 2
    runner = Runner(ok, pump, start="defaults")
    runner.prepare()
    assert runner.reverted == 3 and runner.started_at == 3  # one revision: every free input at its default
    assert pump.engine.journal.revision(3).message == "revert to revision 0"
    first = [runner.step(i) for i in (1, 2)]
    assert [r.passed for r in first] == [True, True], [r.failures for r in first]
    again = run(ok, pump, start="defaults")  # the same scenario again: the same start, the same outcome
    assert [(r.passed, r.failures) for r in again] == [(True, []), (True, [])]
    from_head = run(ok, pump)  # from the head as it is (after "a stronger pump"): the baseline no longer holds
    assert not from_head[0].passed


def test_a_run_from_a_revision_that_already_holds_commits_no_revert(tmp_path: Path, pump):
    from loom.scenario import Runner

    ok = load_scenario(ROOT / "tests" / "integration" / "scenarios" / "pump_ok.yaml")
    runner = Runner(ok, pump, start=1)
    runner.prepare()
    assert runner.reverted is None and runner.started_at == 1 == pump.head()
    assert runner.step(2).passed and pump.head() == 2  # asking for step 2 ran step 1 first
    assert len(runner.results) == 2


@pytest.mark.parametrize("start", ["tail", "-1", "1.5"])
def test_a_start_is_head_defaults_or_a_revision(start: str):
    from loom.scenario import start_revision

    with pytest.raises(LoomError, match="a scenario starts from head, defaults or a revision number|is 0 .* or more"):
        start_revision(start)


# -- export: arrays with a tolerance, blobs by their hash ------------------------------------------------------------
def test_an_export_compares_arrays_within_a_tolerance_and_blobs_by_hash(tmp_path: Path):
    import numpy as np
    from datetime import datetime

    from loom import Blob
    from loom.client import Revision, ValueChange

    points, mesh = np.array([[0.1, 0.2], [0.3, 1e-3]]), Blob("model/stl", b"solid pane")
    revisions = [Revision(2, datetime(2026, 12, 12), "alice", "wider", {"form.scale": 1.4},
                          [ValueChange("form.scale", 1.0, 1.4), ValueChange("glass.points", None, points, "m"),
                           ValueChange("glass.mesh", None, mesh)], {}, 3)]
    specs = {"form.scale": ParameterSpec("scale", ValueType.REAL, Causality.INPUT, default=1.0),
             "glass.points": POINTS, "glass.mesh": MESH}
    text = export(revisions, specs)
    assert "not compared" not in text
    step = load_scenario(scenario(tmp_path, text)).steps[0]
    assert step.name == "revision 2: wider (alice)"
    exp = {e.path: e for e in step.expectations}
    assert (exp["glass.points"].op, exp["glass.points"].tol) == ("approx", "1e-7%")
    assert exp["glass.mesh"].op == "sha256" and exp["glass.mesh"].operand == mesh.sha256
    assert check(exp["glass.points"], POINTS, points.copy(), None) == ""
    assert check(exp["glass.points"], POINTS, points * (1 + 1e-12), None) == ""
    assert check(exp["glass.points"], POINTS, points + np.array([[0, 0], [0, 1e-6]]), None).startswith(
        "glass.points: expected [0.1, 0.2, 0.3, 0.001] m ± 1e-7% vs got")
    assert check(exp["glass.mesh"], MESH, Blob("model/stl", b"solid pane"), None) == ""
    assert check(exp["glass.mesh"], MESH, Blob("model/stl", b"solid door"), None) != ""


# -- JUnit XML, read back by xml.etree --------------------------------------------------------------------------------
def test_junit_xml_has_a_case_per_step_with_failures_and_errors(tmp_path: Path):
    import xml.etree.ElementTree as ET

    from loom import ModelError
    from loom.scenario import ScenarioError, StepResult, junit_xml

    s = load_scenario(ROOT / "tests" / "integration" / "scenarios" / "pump_fail.yaml")
    boom = ModelError("pump", "evaluate() raised ValueError: \x1b[31mbad\x07 curve")
    results = [StepResult(s.steps[0], 2, ["pump.head: expected increased from 2 m vs got 1 m",
                                          "pipe.flow: expected < 1 m**3/h vs got 3 m**3/h"], checked=2, seconds=0.25),
               StepResult(s.steps[1], 2, error=boom.message, exception=boom, seconds=0.5)]
    out = tmp_path / "junit.xml"
    out.write_text(junit_xml(s, results), encoding="utf-8")
    root = ET.parse(out).getroot()
    assert root.tag == "testsuites" and (root.get("tests"), root.get("failures"), root.get("errors")) == ("2", "1", "1")
    suite = root.find("testsuite")
    assert suite.get("name") == "pump_fail" and suite.get("time") == "0.750"
    cases = suite.findall("testcase")
    assert [c.get("name") for c in cases] == ["step 1: a weaker pump", "step 2: back to normal"]
    assert [c.get("line") for c in cases] == ["2", "8"] and cases[0].get("classname") == "pump_fail"
    failure = cases[0].find("failure")
    assert failure.get("message") == "pump.head: expected increased from 2 m vs got 1 m"
    assert failure.text.splitlines() == results[0].failures
    error = cases[1].find("error")
    assert error.get("type") == "MODEL_FAILED"
    assert error.get("message") == "pump: evaluate() raised ValueError: \ufffd[31mbad\ufffd curve"  # no control chars
    bad = ScenarioError(s.path, [(4, "pump.head: is an output of pump; only free inputs can be set")])
    root = ET.fromstring(junit_xml(s, [], error=bad).encode())
    (case,) = root.iter("testcase")
    assert case.get("name") == "scenario check" and root.get("errors") == "1"
    assert case.find("error").get("message") == bad.message and case.find("error").get("type") == "PROJECT_INVALID"


def test_an_exported_step_sets_a_value_as_its_author_typed_it(tmp_path: Path):
    from datetime import datetime

    from loom.client import Revision, ValueChange

    revisions = [Revision(2, datetime(2026, 12, 12), "alice", "", {"glass.height": 0.6096, "form.scale": 1.4},
                          [ValueChange("glass.height", 0.45, 0.6096, "m")], {}, 1, typed={"glass.height": "2 ft"})]
    specs = {"form.scale": ParameterSpec("scale", ValueType.REAL, Causality.INPUT, default=1.0),
             "glass.height": ParameterSpec("height", ValueType.REAL, Causality.INPUT, unit="m", default=0.45)}
    step = load_scenario(scenario(tmp_path, export(revisions, specs))).steps[0]
    assert step.changes == {"glass.height": "2 ft", "form.scale": 1.4}
