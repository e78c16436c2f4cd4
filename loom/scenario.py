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
          form.lattice: {approx: [[0.1, 0.2], [0.3, 0.4]], tol: 1e-7%}   # an array, in the parameter's unit
          glass.glass_step: {sha256: 9f86d081884c7d65...}                # a blob, by the hash of its bytes

Comparisons: ``equals``, ``approx`` (with ``tol``: "3%" relative, or a quantity
absolute; default 1e-9 relative), ``gt``, ``ge``, ``lt``, ``le``,
``between: [a, b]``, ``increased``, ``decreased``, ``unchanged``, and ``sha256``
for blobs.  Quantities may carry any unit compatible with the parameter's.  An
array is compared element by element (``equals`` exactly; ``approx`` within
``tol``, where a relative tolerance is relative to the largest magnitude of the
expected array, so that elements near zero are not held to exact equality).

A scenario is checked whole against the project before its first step commits
(:func:`check_against`): every path exists, every set-value is a free input of
a type and unit that fit, every expectation's operands convert to its
parameter's unit and its comparison applies to its type.  Every error names the
file and line.  A failed expectation reads "path: expected X vs got Y", in the
unit the scenario wrote X in.
"""

from __future__ import annotations

import math
import re
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ._exceptions import LoomError, ProjectError
from ._yaml import LimitExceeded, check_limits
from ._yaml import hint as _hint
from ._yaml import line as _line
from .paths import is_path, split_path
from .types import Blob, ParameterSpec, ValueType
from .units import UnitError, conversion, format_unit, parse_quantity
from .values import accepts, check_value, describe, kind_word, normalize, same, type_of

OPERATORS = ("equals", "approx", "gt", "ge", "lt", "le", "between", "increased", "decreased", "unchanged", "sha256")
#: Relative tolerance of ``approx`` when the scenario gives none.
DEFAULT_REL_TOL = 1e-9
#: The tolerance of exported expectations (reals and arrays): 1e-9 relative.
EXPORT_TOL = "1e-7%"
#: Where a run starts: the head as it is, or every free input as at the defaults (revision 0) or a revision.
STARTS = ("head", "defaults")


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
    #: The line of each set-value, by path.
    set_lines: dict[str, int] = field(default_factory=dict)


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
    #: The error that stopped the step (its propagation failed), for callers that explain errors.
    exception: LoomError | None = None
    seconds: float = 0.0

    @property
    def passed(self) -> bool:
        return not self.failures and not self.error


class ScenarioError(ProjectError):
    """A scenario that does not fit the project it is run against: every problem, each with its line."""

    def __init__(self, file: str, problems: Sequence[tuple[int, str]]) -> None:
        problems = sorted(problems, key=lambda p: p[0])
        lines = [f"{file}:{line}: {what}" for line, what in problems]
        LoomError.__init__(self, "; ".join(lines), metadata={
            "file": file, "line": str(problems[0][0]), **{f"problem_{i}": p for i, p in enumerate(lines)}})
        self.file, self.line, self.what = file, problems[0][0], problems[0][1]
        self.problems = lines


def _plain(node: yaml.Node) -> Any:
    """The plain Python value of a node (safe tags only; yaml.YAMLError for others)."""
    return yaml.constructor.SafeConstructor().construct_object(node, deep=True)


def load_scenario(path: str | Path) -> Scenario:
    """Read and check a scenario file; ProjectError naming the file and line on any problem."""
    file = str(path)
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ProjectError(file, None, f"cannot read the scenario ({exc.strerror})") from exc
    try:
        check_limits(text)
        root = yaml.compose(text)
    except LimitExceeded as exc:
        raise ProjectError(file, exc.line, f"the scenario is too large: {exc.what}") from None
    except RecursionError:
        raise ProjectError(file, None, "the scenario is too large: nested too deeply") from None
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
    try:
        steps = [_step(file, i, node) for i, node in enumerate(steps_node.value, 1)]
    except yaml.YAMLError as exc:  # a value of a tag no safe loader constructs (!!python/object ...)
        mark = getattr(exc, "problem_mark", None)
        raise ProjectError(file, mark.line + 1 if mark else None,
                           f"not valid YAML: {getattr(exc, 'problem', None) or exc}") from None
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
    set_lines: dict[str, int] = {}
    if "set" in fields:
        set_node = fields["set"][1]
        if not isinstance(set_node, yaml.MappingNode):
            raise ProjectError(file, _line(set_node), f"step {index}: 'set' maps model.parameter to a value")
        for k, v in set_node.value:
            _check_path(file, k)
            if k.value in changes:
                raise ProjectError(file, _line(k), f"step {index}: {k.value} is set twice (first at line "
                                                   f"{set_lines[k.value]})")
            changes[k.value] = _plain(v)
            set_lines[k.value] = _line(k)
    expectations: list[Expectation] = []
    if "expect" in fields:
        exp_node = fields["expect"][1]
        if not isinstance(exp_node, yaml.MappingNode):
            raise ProjectError(file, _line(exp_node), f"step {index}: 'expect' maps model.parameter to a check")
        for k, v in exp_node.value:
            _check_path(file, k)
            first = next((e.line for e in expectations if e.path == k.value), None)
            if first is not None:
                raise ProjectError(file, _line(k), f"step {index}: {k.value} is expected twice (first at line {first})")
            expectations.append(_expectation(file, k.value, v))
    return Step(name, changes, expectations, _line(node), set_lines)


def _check_path(file: str, node: yaml.Node) -> None:
    if not is_path(str(node.value)):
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


# -- reading operands against a spec ----------------------------------------------
class _Unfit(Exception):
    """What is wrong with a scenario entry against its parameter's spec (the message has no path)."""


_NUMBER = re.compile(r"\s*[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?\s*")


@dataclass(frozen=True)
class _Quantity:
    value: float  # in the parameter's unit
    unit: str     # the unit to show results in: as the scenario wrote it, else the parameter's
    text: str     # the operand as the scenario wrote it (with the parameter's unit if it had none)


def _fmt(x: float, unit: str) -> str:
    return f"{x:g} {unit}".strip()


def _quantity(raw: Any, spec: ParameterSpec) -> _Quantity:
    """A scenario operand (a number in the parameter's unit, or text such as "630 mm") read against ``spec``."""
    own = format_unit(spec.unit)
    if isinstance(raw, bool) or not isinstance(raw, (int, float, str)):
        raise _Unfit(f"{raw!r} is not a number")
    if not isinstance(raw, str):
        return _Quantity(float(raw), own, _fmt(float(raw), own))
    text = raw.strip()
    try:
        value, unit = parse_quantity(text)
        if unit:
            value = float(conversion(unit, spec.unit).apply(value))
    except UnitError as exc:
        raise _Unfit(exc.message) from exc
    if not unit:
        return _Quantity(value, own, _fmt(value, own))
    number = _NUMBER.match(text)
    typed = text[number.end():].strip() if number else unit
    return _Quantity(value, typed or unit, text)


def _tolerance(tol: Any, scale: float, spec: ParameterSpec) -> tuple[float, str]:
    """(the absolute tolerance in the parameter's unit, as written) for a target of magnitude ``scale``."""
    if tol is None:
        return abs(scale) * DEFAULT_REL_TOL, f"{DEFAULT_REL_TOL * 100:g}%"
    if isinstance(tol, str) and tol.strip().endswith("%"):
        try:
            percent = float(tol.strip()[:-1])
        except ValueError:
            raise _Unfit(f"tolerance {tol!r} is not a percentage") from None
        if percent < 0:
            raise _Unfit(f"tolerance {tol!r} is negative")
        return abs(scale) * percent / 100.0, tol.strip()
    if isinstance(tol, bool) or not isinstance(tol, (int, float, str)):
        raise _Unfit(f"tolerance {tol!r} is not a number, a quantity or a percentage")
    if isinstance(tol, str):
        try:  # a difference: only the scale of the conversion applies (1 degC of tolerance is 1 K)
            value, unit = parse_quantity(tol)
            width = abs(value * (conversion(unit, spec.unit).scale if unit else 1.0))
        except UnitError as exc:
            raise _Unfit(f"tolerance: {exc.message}") from exc
        return width, tol.strip()
    return abs(float(tol)), _fmt(float(tol), format_unit(spec.unit))


def _shown(x: Any, spec: ParameterSpec, unit: str) -> str:
    """A value of the parameter (in its unit) shown in ``unit``, the unit an expectation was written in."""
    if x is None:
        return "no value"
    if not isinstance(x, (int, float)) or isinstance(x, bool) or not unit or unit == format_unit(spec.unit):
        return describe(x, spec.unit)
    try:
        return _fmt(float(conversion(spec.unit, unit).apply(float(x))), unit)
    except UnitError:
        return describe(x, spec.unit)


def _shape_text(shape: Sequence[int]) -> str:
    return "x".join("any" if s == -1 else str(s) for s in shape) or "scalar"


Judge = Callable[[Any, Any], str]


def _prepare(exp: Expectation, spec: ParameterSpec) -> Judge:
    """The judge of ``exp``: (value, value before the step) -> "" if it holds, else "path: expected X vs got Y".

    Raises _Unfit if the expectation cannot apply to the parameter at all.
    """
    p, op, raw, t = exp.path, exp.op, exp.operand, spec.type
    unit = spec.unit
    kind = kind_word(t)
    if op == "sha256":
        if t is not ValueType.BLOB:
            raise _Unfit(f"'sha256' compares blobs; this is a {kind}")
        want = str(raw).strip().lower()
        if not re.fullmatch(r"[0-9a-f]{64}", want):
            raise _Unfit(f"'sha256' takes the 64 hex digits of a SHA-256, got {raw!r}")
        return lambda v, b: "" if isinstance(v, Blob) and v.sha256 == want else (
            f"{p}: expected sha256 {want[:12]}… vs got "
            + (f"sha256 {v.sha256[:12]}…" if isinstance(v, Blob) else describe(v, unit)))
    if op == "unchanged":
        return lambda v, b: "" if same(v, b) else (
            f"{p}: expected unchanged at {describe(b, unit)} vs got {describe(v, unit)}")
    if t is ValueType.BLOB:
        raise _Unfit("a blob is compared by the hash of its bytes: write '{sha256: HEX}'")
    if op in ("increased", "decreased"):
        if t not in (ValueType.REAL, ValueType.INTEGER):
            raise _Unfit(f"'{op}' compares numbers; this is a {kind}")

        def moved(v: Any, b: Any) -> str:
            ok = v is not None and b is not None and (v > b if op == "increased" else v < b)
            return "" if ok else f"{p}: expected {op} from {describe(b, unit)} vs got {describe(v, unit)}"
        return moved
    if t is ValueType.BOOLEAN or isinstance(raw, bool):
        if t is not ValueType.BOOLEAN or not isinstance(raw, bool):
            raise _Unfit(f"compares a {kind} with {raw!r}")
        if op != "equals":
            raise _Unfit(f"'{op}' does not apply to a boolean; write true or false")
        word = str(raw).lower()
        return lambda v, b: "" if v is raw else f"{p}: expected {word} vs got {describe(v, unit)}"
    if t in (ValueType.TEXT, ValueType.CHOICE):
        if op != "equals":
            raise _Unfit(f"'{op}' does not apply to a {kind}; give the {kind} itself")
        want = str(raw)
        if t is ValueType.CHOICE and want not in spec.choices:
            raise _Unfit(f"{want!r} is not one of {', '.join(spec.choices)}")
        return lambda v, b: "" if v == want else f"{p}: expected {want!r} vs got {v!r}"
    if t is ValueType.ARRAY:
        return _prepare_array(exp, spec)
    if op == "between":
        lo, hi = (_quantity(b, spec) for b in raw)
        if lo.value > hi.value:
            raise _Unfit(f"'between' takes the lower bound first, got {lo.text} > {hi.text}")
        return lambda v, b: "" if v is not None and lo.value <= v <= hi.value else (
            f"{p}: expected between {lo.text} and {hi.text} vs got {_shown(v, spec, lo.unit)}")
    q = _quantity(raw, spec)
    if op in ("equals", "approx"):
        tol, tol_text = _tolerance(exp.tol, q.value, spec) if op == "approx" else (0.0, "")
        want = q.text + (f" ± {tol_text}" if op == "approx" else "")

        def near(v: Any, b: Any) -> str:
            ok = v is not None and (abs(v - q.value) <= tol or (tol == 0.0 and math.isclose(v, q.value, rel_tol=1e-12)))
            return "" if ok else f"{p}: expected {want} vs got {_shown(v, spec, q.unit)}"
        return near
    sign = {"gt": ">", "ge": "≥", "lt": "<", "le": "≤"}[op]
    compare = {"gt": float.__gt__, "ge": float.__ge__, "lt": float.__lt__, "le": float.__le__}[op]
    return lambda v, b: "" if v is not None and compare(float(v), q.value) else (
        f"{p}: expected {sign} {q.text} vs got {_shown(v, spec, q.unit)}")


def _prepare_array(exp: Expectation, spec: ParameterSpec) -> Judge:
    p, op, unit = exp.path, exp.op, spec.unit
    if op not in ("equals", "approx"):
        raise _Unfit(f"'{op}' does not apply to an array; use equals or approx")
    try:
        want = np.asarray(exp.operand, dtype=float)
    except (TypeError, ValueError):
        raise _Unfit("an array is expected as a list of numbers in the parameter's unit") from None
    if want.ndim == 0:
        raise _Unfit("an array is expected as a list of numbers in the parameter's unit")
    if spec.shape and (want.ndim != len(spec.shape) or any(
            s != -1 and s != g for s, g in zip(spec.shape, want.shape))):
        raise _Unfit(f"the expected array is {_shape_text(want.shape)}; the parameter's shape is "
                     f"{_shape_text(spec.shape)}")
    scale = float(np.max(np.abs(want))) if want.size else 0.0
    tol, tol_text = _tolerance(exp.tol, scale, spec) if op == "approx" else (0.0, "")
    shown = describe(want, unit) + (f" ± {tol_text}" if op == "approx" else "")

    def near(v: Any, b: Any) -> str:
        if not isinstance(v, np.ndarray):
            return f"{p}: expected {shown} vs got {describe(v, unit)}"
        if v.shape != want.shape:
            return f"{p}: expected {shown} vs got an array {_shape_text(v.shape)}"
        if not want.size:
            return ""
        gap = np.abs(v - want)
        ok = bool(np.array_equal(v, want)) if op == "equals" else bool(np.all(gap <= tol))
        if ok:
            return ""
        worst = np.unravel_index(int(np.argmax(gap)), gap.shape)
        at = ", ".join(str(int(i)) for i in worst)
        return (f"{p}: expected {shown} vs got {describe(v, unit)} (element [{at}] is {_fmt(float(v[worst]), format_unit(unit))}, "
                f"expected {_fmt(float(want[worst]), format_unit(unit))})")
    return near


def check(exp: Expectation, spec: ParameterSpec, value: Any, before: Any) -> str:
    """"" if the expectation holds, else one line saying what was expected and what was found.

    LoomError naming the path and line if the expectation cannot apply to ``spec`` at all.
    """
    try:
        judge = _prepare(exp, spec)
    except _Unfit as exc:
        raise LoomError(f"{exp.path} (line {exp.line}): {exc}") from None
    return judge(value, before)


# -- checking a scenario against a project ----------------------------------------
def _set_problems(spec: ParameterSpec, raw: Any) -> list[str]:
    """What is wrong with a set-value for ``spec`` (as the client and the engine will read it); [] if nothing."""
    t = spec.type
    if raw is None:
        return ["no value given"]
    value, unit = raw, ""
    if isinstance(raw, str) and t in (ValueType.REAL, ValueType.INTEGER):
        try:
            value, unit = parse_quantity(raw)
        except UnitError as exc:
            return [exc.message if exc.message.startswith("unknown unit") else f"expected {kind_word(t)}, got text "
                    f"{raw!r}"]
        if t is ValueType.INTEGER and not unit and float(value).is_integer():
            value = int(value)
    elif isinstance(raw, str) and t is ValueType.BOOLEAN and raw.lower() in ("true", "false"):
        value = raw.lower() == "true"
    given = type_of(value)
    if not accepts(spec, given):
        return [f"expected {kind_word(t)}, got {kind_word(given) if given is not None else type(value).__name__}"]
    if unit:
        try:
            value = float(conversion(unit, spec.unit).apply(float(value)))
        except UnitError as exc:
            return [exc.message]
        if t is ValueType.INTEGER and abs(value - round(value)) < 1e-9:
            value = round(value)
    try:
        value = normalize(spec, value)
    except (TypeError, ValueError) as exc:
        return [str(exc)]
    return [p.split(": ", 1)[1] for p in check_value(spec, value, path="x")]


def _unknown(project: Any, path: str) -> str:
    model, param = split_path(path)
    if model not in project.models:
        return f"{path}: no model named {model!r} (the project has {', '.join(sorted(project.models))})"
    names = [s.name for s in project.models[model].parameters]
    return f"{path}: model {model} has no parameter {param!r}{_hint(param, names)}"


def check_against(scenario: Scenario, project: Any) -> dict[tuple[int, str], Judge]:
    """Every set-value and expectation of ``scenario`` read against ``project`` (a client's ProjectInfo).

    Returns the judge of each expectation by (step index, path); raises ScenarioError
    listing every problem with its line.  Nothing is sent to the solver.
    """
    problems: list[tuple[int, str]] = []
    judges: dict[tuple[int, str], Judge] = {}
    free = set(project.free_inputs)
    for index, step in enumerate(scenario.steps, 1):
        for path, raw in step.changes.items():
            line = step.set_lines.get(path, step.line)
            spec = project.find(path)
            if spec is None:
                problems.append((line, _unknown(project, path)))
            elif not spec.is_input:
                problems.append((line, f"{path}: is an output of {split_path(path).model}; only free inputs can "
                                       "be set"))
            elif path not in free:
                conn = next((c for c in project.connections if c.target == path), None)
                source = f" from {', '.join(conn.sources)} (line {conn.line} of the project)" if conn else ""
                problems.append((line, f"{path}: is driven by the connection{source}; set a free input instead"))
            else:
                problems.extend((line, f"{path}: {what}") for what in _set_problems(spec, raw))
        for exp in step.expectations:
            spec = project.find(exp.path)
            if spec is None:
                problems.append((exp.line, _unknown(project, exp.path)))
                continue
            try:
                judges[(index, exp.path)] = _prepare(exp, spec)
            except _Unfit as exc:
                problems.append((exp.line, f"{exp.path}: {exc}"))
    if problems:
        raise ScenarioError(scenario.path, problems)
    return judges


# -- running ----------------------------------------------------------------------
def start_revision(start: str | int) -> int | None:
    """The revision ``start`` ("head", "defaults" or a number) reverts to first; None for the head."""
    if start == "head":
        return None
    if start == "defaults":
        return 0
    try:
        revision = int(start)
    except (TypeError, ValueError):
        raise LoomError(f"{start!r}: a scenario starts from head, defaults or a revision number") from None
    if revision < 0:
        raise LoomError(f"{start!r}: a revision number is 0 (the defaults) or more")
    return revision


class Runner:
    """One run of a scenario against a project (``client``, a SolverClient).

    :meth:`prepare` checks the scenario whole against the project and then, if
    ``start`` asks for it, reverts every free input to the defaults or a revision
    as one revision; nothing is committed if the check fails.  :meth:`step` runs
    the steps in order (asking for step 3 runs 1 and 2 first if they have not run).
    """

    def __init__(self, scenario: Scenario, client, *, author: str = "scenario",  # noqa: ANN001
                 start: str | int = "head", on_event: Callable | None = None) -> None:
        self.scenario = scenario
        self.client = client
        self.author = author
        self.start = start
        self.on_event = on_event
        #: The revision the revert of :meth:`prepare` committed; None if it committed nothing (or was not asked).
        self.reverted: int | None = None
        #: The head when the first step began.
        self.started_at = 0
        self.results: list[StepResult] = []
        self._judges: dict[tuple[int, str], Judge] | None = None

    def prepare(self) -> None:
        target = start_revision(self.start)
        project = self.client.describe(refresh=True)
        self._judges = check_against(self.scenario, project)
        if target is not None:
            revision = self.client.revert(target, author=self.author)
            self.reverted = revision.revision if revision is not None else None
        self.started_at = self.client.head()

    def step(self, index: int) -> StepResult:
        """The result of step ``index`` (from 1), running it and the steps before it if they have not run."""
        if self._judges is None:
            self.prepare()
        while len(self.results) < index:
            self.results.append(self._run(len(self.results) + 1))
        return self.results[index - 1]

    def _run(self, index: int) -> StepResult:
        assert self._judges is not None
        step = self.scenario.steps[index - 1]
        result = StepResult(step)
        started = time.perf_counter()
        client = self.client
        try:
            paths = sorted({e.path for e in step.expectations})
            # Before and after are read at the revisions around this step, and the step applies only on top
            # of the revision it read: another writer (a panel, a designer) cannot slip its values in.
            base, before_values = client.get_values(paths) if paths else (client.head(), {})
            before = {p: v for p, (v, _) in before_values.items()}
            result.revision = base
            if step.changes:
                outcome = client.propagate(step.changes, author=self.author, message=f"{Path(self.scenario.path).name}"
                                           f": {step.name}", on_event=self.on_event, base_revision=base)
                result.revision = outcome.revision
            after = client.get(paths, revision=result.revision) if paths else {}
            for exp in step.expectations:
                result.checked += 1
                problem = self._judges[(index, exp.path)](after.get(exp.path), before.get(exp.path))
                if problem:
                    result.failures.append(problem)
        except LoomError as exc:
            result.error = exc.message
            result.exception = exc
        result.seconds = time.perf_counter() - started
        return result


def run(scenario: Scenario, client, *, author: str = "scenario", start: str | int = "head",  # noqa: ANN001
        on_step: Callable[[int, StepResult], None] | None = None,
        on_event: Callable | None = None) -> list[StepResult]:
    """Check ``scenario`` against the project, start it where ``start`` says, and run every step.

    A scenario that does not fit the project raises ScenarioError and commits
    nothing; a failing step does not stop the rest.
    """
    runner = Runner(scenario, client, author=author, start=start, on_event=on_event)
    runner.prepare()
    for index in range(1, len(scenario.steps) + 1):
        result = runner.step(index)
        if on_step is not None:
            on_step(index, result)
    return runner.results


# -- JUnit XML --------------------------------------------------------------------
_NOT_XML = re.compile("[^\t\n\r\u0020-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def _xml_text(text: str) -> str:
    """``text`` with what XML 1.0 cannot hold (control characters) replaced."""
    return _NOT_XML.sub("\ufffd", text)


def junit_xml(scenario: Scenario | str, results: Sequence[StepResult], *, error: LoomError | None = None,
              explain: Callable[[StepResult], str] | None = None, timestamp: datetime | None = None) -> str:
    """The JUnit XML report of one scenario run: a test case per step, as CI systems read it.

    A step whose expectations failed is a ``<failure>`` (one line per expectation);
    a step whose propagation failed is an ``<error>`` of the error's reason.
    ``error`` is a scenario that could not run at all (it did not fit the project):
    one test case "scenario check" in error.  ``explain`` gives a step's error text.
    """
    path = scenario.path if isinstance(scenario, Scenario) else str(scenario)
    suite_name = Path(path).stem
    stamp = (timestamp or datetime.now(timezone.utc)).strftime("%Y-%m-%dT%H:%M:%S")
    cases: list[ET.Element] = []
    failures = errors = 0
    for index, r in enumerate(results, 1):
        case = ET.Element("testcase", name=_xml_text(f"step {index}: {r.step.name}"), classname=suite_name,
                          file=path, line=str(r.step.line), time=f"{r.seconds:.3f}")
        if r.error:
            errors += 1
            text = explain(r) if explain is not None else r.error
            kind = r.exception.reason if r.exception is not None else "LOOM_ERROR"
            ET.SubElement(case, "error", message=_xml_text(text), type=kind).text = _xml_text(text)
        elif r.failures:
            failures += 1
            ET.SubElement(case, "failure", message=_xml_text(r.failures[0]), type="expectation").text = \
                _xml_text("\n".join(r.failures))
        ET.SubElement(case, "system-out").text = f"revision {r.revision}; {r.checked} expectations checked"
        cases.append(case)
    if error is not None:
        errors += 1
        case = ET.Element("testcase", name="scenario check", classname=suite_name, file=path, time="0.000")
        ET.SubElement(case, "error", message=_xml_text(error.message), type=error.reason).text = \
            _xml_text(error.message)
        cases.append(case)
    seconds = f"{sum(r.seconds for r in results):.3f}"
    root = ET.Element("testsuites", name="loom run", tests=str(len(cases)), failures=str(failures),
                      errors=str(errors), time=seconds)
    suite = ET.SubElement(root, "testsuite", name=suite_name, tests=str(len(cases)), failures=str(failures),
                          errors=str(errors), skipped="0", time=seconds, timestamp=stamp, file=path)
    suite.extend(cases)
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


# -- export -----------------------------------------------------------------------
class _Flow(list):
    """An array's numbers, written on as few lines as fit (YAML flow style)."""


class _Dumper(yaml.SafeDumper):
    pass


_Dumper.add_representer(_Flow, lambda dumper, data: dumper.represent_sequence(
    "tag:yaml.org,2002:seq", data, flow_style=True))


def _yaml_value(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return _Flow(value.tolist())
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


def export(revisions: Sequence, specs: Mapping[str, ParameterSpec], *, project: str = "") -> str:
    """A scenario (YAML text) that replays ``revisions`` (oldest first) and expects what they recorded.

    Reals are expected ``approx`` within 1e-9 relative, with their unit; arrays
    ``approx`` within 1e-9 of their largest element, in the parameter's unit;
    blobs by the SHA-256 of their bytes; integers, booleans, texts and choices exactly.
    """
    steps = []
    for r in revisions:
        expect: dict[str, Any] = {}
        for c in r.changes:
            spec = specs.get(c.path)
            if spec is None or c.path in r.change_set:
                continue
            if spec.type is ValueType.BLOB:
                expect[c.path] = {"sha256": c.new.sha256}
            elif spec.type is ValueType.ARRAY:
                expect[c.path] = {"approx": _yaml_value(np.asarray(c.new, dtype=float)), "tol": EXPORT_TOL}
            elif spec.type is ValueType.REAL:
                expect[c.path] = {"approx": f"{float(c.new)!r} {spec.unit}".strip(), "tol": EXPORT_TOL}
            else:
                expect[c.path] = _yaml_value(c.new)
        step: dict[str, Any] = {"name": f"revision {r.revision}: {r.message or 'change'} ({r.author})"}
        if r.change_set:
            typed = getattr(r, "typed", None) or {}  # as its author typed it, when that was in another unit
            step["set"] = {p: typed.get(p) or _yaml_value(v) for p, v in r.change_set.items()}
        if expect:
            step["expect"] = expect
        steps.append(step)
    doc = {"project": project, "steps": steps} if project else {"steps": steps}
    return yaml.dump(doc, Dumper=_Dumper, sort_keys=False, allow_unicode=True, width=120)
