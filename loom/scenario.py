"""Scenarios: recorded change sets with expectations, run against a project.

A scenario file (YAML)::

    project: ../examples/door/project.yaml      # for people; `loom run` uses the running project
    steps:
      - name: B-pillar scaled by 1.4
        set:
          form.b_pillar_scale: 1.4                  # in the parameter's unit, or "4.5 mm"
        expect:
          form.b_pillar_height: {approx: 0.63 m, tol: 3%}
          glass.pane_mass: {increased: true}        # against the value before this step
          cost.unit_cost: {gt: 100 EUR}
          glass.fits_in_door: false                 # a bare value means equals

Comparisons: ``equals``, ``approx`` (with ``tol``: "3%" relative, or a quantity
absolute; default 1e-9 relative), ``gt``, ``ge``, ``lt``, ``le``,
``between: [a, b]``, ``increased``, ``decreased``, ``unchanged``.  Quantities may
carry any unit compatible with the parameter's.  Every error in the file names
its line.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ._exceptions import LoomError, ProjectError
from ._yaml import line as _line
from .types import Blob, ParameterSpec, ValueType
from .units import UnitError, conversion, parse_quantity
from .values import describe, same

OPERATORS = ("equals", "approx", "gt", "ge", "lt", "le", "between", "increased", "decreased", "unchanged")
#: Relative tolerance of ``approx`` when the scenario gives none, and of exported expectations.
DEFAULT_REL_TOL = 1e-9


@dataclass(frozen=True)
class Expectation:
    path: str
    op: str
    operand: Any = None  # raw from YAML; read against the parameter's spec when checked
    tol: Any = None
    line: int = 0

    def text(self) -> str:
        if self.op in ("increased", "decreased", "unchanged"):
            return f"{self.path} {self.op}"
        if self.op == "approx":
            return f"{self.path} ≈ {self.operand} ± {self.tol or DEFAULT_REL_TOL}"
        return f"{self.path} {self.op} {self.operand}"


@dataclass(frozen=True)
class Step:
    name: str
    changes: dict[str, Any]
    expectations: list[Expectation]
    line: int = 0


@dataclass(frozen=True)
class Scenario:
    path: str
    steps: list[Step]
    project: str = ""


@dataclass
class StepResult:
    step: Step
    revision: int = 0
    failures: list[str] = field(default_factory=list)
    error: str = ""
    checked: int = 0

    @property
    def passed(self) -> bool:
        return not self.failures and not self.error


def _plain(node: yaml.Node) -> Any:
    return yaml.safe_load(yaml.serialize(node))


def load_scenario(path: str | Path) -> Scenario:
    """Read and check a scenario file; ProjectError naming the file and line on any problem."""
    file = str(path)
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ProjectError(file, None, f"cannot read the scenario ({exc.strerror})") from exc
    try:
        root = yaml.compose(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        raise ProjectError(file, mark.line + 1 if mark else None, f"not valid YAML: {getattr(exc, 'problem', exc)}")
    if not isinstance(root, yaml.MappingNode):
        raise ProjectError(file, _line(root) if root else None, "a scenario is a mapping with 'steps'")
    top = {k.value: v for k, v in root.value}
    unknown = sorted(set(top) - {"project", "steps", "description"})
    if unknown:
        raise ProjectError(file, _line(root), f"unknown key {unknown[0]!r} (expected project, steps, description)")
    steps_node = top.get("steps")
    if not isinstance(steps_node, yaml.SequenceNode):
        raise ProjectError(file, _line(steps_node or root), "'steps' must be a list of steps")
    steps = [_step(file, i, node) for i, node in enumerate(steps_node.value, 1)]
    project = top["project"].value if "project" in top else ""
    return Scenario(file, steps, project)


def _step(file: str, index: int, node: yaml.Node) -> Step:
    if not isinstance(node, yaml.MappingNode):
        raise ProjectError(file, _line(node), f"step {index}: a step is a mapping with name, set, expect")
    fields = {k.value: (k, v) for k, v in node.value}
    unknown = sorted(set(fields) - {"name", "set", "expect"})
    if unknown:
        raise ProjectError(file, _line(fields[unknown[0]][0]),
                           f"step {index}: unknown key {unknown[0]!r} (expected name, set, expect)")
    name = str(_plain(fields["name"][1])) if "name" in fields else f"step {index}"
    changes: dict[str, Any] = {}
    if "set" in fields:
        set_node = fields["set"][1]
        if not isinstance(set_node, yaml.MappingNode):
            raise ProjectError(file, _line(set_node), f"step {index}: 'set' maps model.parameter to a value")
        for k, v in set_node.value:
            _check_path(file, k)
            changes[k.value] = _plain(v)
    expectations: list[Expectation] = []
    if "expect" in fields:
        exp_node = fields["expect"][1]
        if not isinstance(exp_node, yaml.MappingNode):
            raise ProjectError(file, _line(exp_node), f"step {index}: 'expect' maps model.parameter to a check")
        for k, v in exp_node.value:
            _check_path(file, k)
            expectations.append(_expectation(file, k.value, v))
    return Step(name, changes, expectations, _line(node))


def _check_path(file: str, node: yaml.Node) -> None:
    model, dot, param = str(node.value).partition(".")
    if not dot or not model.isidentifier() or not param.isidentifier():
        raise ProjectError(file, _line(node), f"{node.value!r} is not a model.parameter path")


def _expectation(file: str, path: str, node: yaml.Node) -> Expectation:
    line = _line(node)
    if not isinstance(node, yaml.MappingNode):
        return Expectation(path, "equals", _plain(node), line=line)
    spec = _plain(node)
    ops = [k for k in spec if k in OPERATORS]
    extra = sorted(set(spec) - set(OPERATORS) - {"tol"})
    if extra:
        raise ProjectError(file, line, f"{path}: unknown comparison {extra[0]!r} (expected one of "
                                       f"{', '.join(OPERATORS)})")
    if len(ops) != 1:
        raise ProjectError(file, line, f"{path}: give exactly one comparison, got {len(ops)}")
    op = ops[0]
    if "tol" in spec and op != "approx":
        raise ProjectError(file, line, f"{path}: 'tol' goes with 'approx' only")
    if op == "between" and not (isinstance(spec[op], list) and len(spec[op]) == 2):
        raise ProjectError(file, line, f"{path}: 'between' takes a list of two bounds")
    if op in ("increased", "decreased", "unchanged") and spec[op] is not True:
        raise ProjectError(file, line, f"{path}: write '{op}: true'")
    return Expectation(path, op, spec[op], spec.get("tol"), line)


# -- checking ---------------------------------------------------------------------
def _magnitude(raw: Any, spec: ParameterSpec, where: str) -> float:
    """A number in the parameter's unit from a scenario operand (a number or "0.63 m")."""
    if isinstance(raw, bool):
        raise LoomError(f"{where}: {raw!r} is not a number")
    if isinstance(raw, (int, float)):
        return float(raw)
    try:
        value, unit = parse_quantity(str(raw))
        return float(conversion(unit, spec.unit).apply(value)) if unit else value
    except UnitError as exc:
        raise LoomError(f"{where}: {exc.message}") from exc


def _tolerance(tol: Any, target: float, spec: ParameterSpec, where: str) -> float:
    if tol is None:
        return abs(target) * DEFAULT_REL_TOL
    if isinstance(tol, str) and tol.strip().endswith("%"):
        return abs(target) * float(tol.strip()[:-1]) / 100.0
    return abs(_magnitude(tol, spec, where))


def check(exp: Expectation, spec: ParameterSpec, value: Any, before: Any) -> str:
    """"" if the expectation holds, else one line saying what was found."""
    where = f"{exp.path} (line {exp.line})"
    shown = describe(value, spec.unit)
    if exp.op in ("increased", "decreased", "unchanged"):
        if exp.op == "unchanged":
            return "" if same(value, before) else f"{exp.path}: expected unchanged, went {describe(before, spec.unit)} -> {shown}"
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            return f"{exp.path}: '{exp.op}' needs a number, got {shown}"
        ok = value > before if exp.op == "increased" else value < before
        return "" if ok else f"{exp.path}: expected {exp.op}, went {describe(before, spec.unit)} -> {shown}"
    if spec.type is ValueType.BOOLEAN or isinstance(exp.operand, bool):
        if spec.type is not ValueType.BOOLEAN or not isinstance(exp.operand, bool):
            raise LoomError(f"{where}: compares a {spec.type.name.lower()} with {exp.operand!r}")
        want = exp.operand
        return "" if value is want else f"{exp.path}: expected {str(want).lower()}, got {shown}"
    if spec.type in (ValueType.TEXT, ValueType.CHOICE):
        return "" if value == exp.operand else f"{exp.path}: expected {exp.operand!r}, got {value!r}"
    if isinstance(value, (Blob, np.ndarray)):
        if exp.op != "equals":
            return f"{exp.path}: only 'equals' applies to a {spec.type.name.lower()}"
        want = np.asarray(exp.operand, dtype=float) if isinstance(value, np.ndarray) else exp.operand
        return "" if same(value, want) else f"{exp.path}: expected {exp.operand!r}, got {shown}"
    x = float(value)
    if exp.op == "between":
        lo, hi = (_magnitude(b, spec, where) for b in exp.operand)
        return "" if lo <= x <= hi else f"{exp.path}: expected between {exp.operand[0]} and {exp.operand[1]}, got {shown}"
    target = _magnitude(exp.operand, spec, where)
    if exp.op in ("equals", "approx"):
        tol = _tolerance(exp.tol, target, spec, where) if exp.op == "approx" else 0.0
        ok = abs(x - target) <= tol or (tol == 0.0 and math.isclose(x, target, rel_tol=1e-12))
        return "" if ok else f"{exp.path}: expected {exp.text().split(' ', 1)[1]}, got {shown}"
    ok = {"gt": x > target, "ge": x >= target, "lt": x < target, "le": x <= target}[exp.op]
    sign = {"gt": ">", "ge": "≥", "lt": "<", "le": "≤"}[exp.op]
    return "" if ok else f"{exp.path}: expected {sign} {exp.operand}, got {shown}"


def run(scenario: Scenario, client, *, author: str = "scenario",  # noqa: ANN001
        on_step: Callable[[int, StepResult], None] | None = None,
        on_event: Callable | None = None) -> list[StepResult]:
    """Run every step against ``client`` (a SolverClient); a failing step does not stop the rest."""
    project = client.describe(refresh=True)
    results: list[StepResult] = []
    for index, step in enumerate(scenario.steps, 1):
        result = StepResult(step)
        try:
            paths = sorted({e.path for e in step.expectations})
            unknown = [p for p in paths if project.find(p) is None]
            if unknown:
                raise LoomError(f"{', '.join(unknown)}: no such parameter in the project")
            # Before and after are read at the revisions around this step, and the step applies only on top
            # of the revision it read: another writer (a panel, a designer) cannot slip its values in.
            base, before_values = client.get_values(paths) if paths else (client.head(), {})
            before = {p: v for p, (v, _) in before_values.items()}
            result.revision = base
            if step.changes:
                outcome = client.propagate(step.changes, author=author, message=f"{Path(scenario.path).name}: "
                                           f"{step.name}", on_event=on_event, base_revision=base)
                result.revision = outcome.revision
            after = client.get(paths, revision=result.revision) if paths else {}
            for exp in step.expectations:
                result.checked += 1
                spec = project.spec(exp.path)
                try:
                    problem = check(exp, spec, after[exp.path], before.get(exp.path))
                except LoomError as exc:
                    problem = exc.message
                if problem:
                    result.failures.append(problem)
        except LoomError as exc:
            result.error = exc.message
        results.append(result)
        if on_step is not None:
            on_step(index, result)
    return results


# -- export -----------------------------------------------------------------------
def _yaml_value(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


def export(revisions: Sequence, specs: Mapping[str, ParameterSpec], *, project: str = "") -> str:
    """A scenario (YAML text) that replays ``revisions`` (oldest first) and expects what they recorded.

    Reals are expected ``approx`` within 1e-9 relative; integers, booleans and
    texts exactly; arrays and blobs are not compared (their counts are noted).
    """
    steps = []
    for r in revisions:
        expect: dict[str, Any] = {}
        skipped = 0
        for c in r.changes:
            spec = specs.get(c.path)
            if spec is None or c.path in r.change_set:
                continue
            if spec.type in (ValueType.ARRAY, ValueType.BLOB):
                skipped += 1
            elif spec.type is ValueType.REAL:
                expect[c.path] = {"approx": f"{float(c.new)!r} {spec.unit}".strip(), "tol": "1e-7%"}
            else:
                expect[c.path] = _yaml_value(c.new)
        step: dict[str, Any] = {"name": f"revision {r.revision}: {r.message or 'change'} ({r.author})"}
        if r.change_set:
            step["set"] = {p: _yaml_value(v) for p, v in r.change_set.items()}
        if expect:
            step["expect"] = expect
        if skipped:
            step["name"] += f"; {skipped} array/blob values not compared"
        steps.append(step)
    doc = {"project": project, "steps": steps} if project else {"steps": steps}
    return yaml.safe_dump(doc, sort_keys=False, allow_unicode=True)
