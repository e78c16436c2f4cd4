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
        "glass.height: expected > 1 m, got 0.5 m"
    assert check(Expectation("glass.fits", "equals", True, None, 3), FLAG, False, None) == \
        "glass.fits: expected true, got false"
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
