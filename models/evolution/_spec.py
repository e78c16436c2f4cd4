"""The gene spec: which parameters of a project evolve, by how much, within which bounds.

A gene is one real parameter (``form.b_pillar_scale``) or one element of a real
array parameter (``form.lattice[3,1,0,2]``) of a model in the project.  Each has
a scale (``V_scale``, in the parameter's unit), tolerance bounds (also in the
parameter's unit) and optionally a group.  Genes of a group draw one random
number together, each multiplied by its ``sign``; a *mirrored* group keeps its
members mirror images: equal scales, bounds mirrored by the sign, and a start
state in which every member equals its sign times the first member.

Verdicts name outputs of the network to read from each variant's dry run, and
constraints (``cost.unit_cost <= 55 EUR``) say which verdicts a variant must
satisfy.  The YAML form is described in docs/evolution.md; ``examples/door/genes.yaml``
is the door's.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from loom._exceptions import ValidationError
from loom._yaml import LimitExceeded, safe_load
from loom import Interface, ValueType
from loom.paths import split_path
from loom.units import UnitError, conversion, parse_quantity

#: What a generation does with a variant that breaks a constraint.
ON_VIOLATION = ("mark", "resample")
#: Defaults of a spec.
DEFAULT_MAX_RESAMPLES = 4
#: The most resamples of a variant that breaks a constraint (each is a dry run of the whole network).
MAX_RESAMPLES = 100
#: The most genes, constraints or verdicts of one spec.
MAX_GENES = 10_000
#: The longest name, path or constraint of a spec, in characters.
MAX_NAME_LENGTH = 200
#: The longest gene spec read as YAML text, in characters (a spec of 1000 genes is about 70 kB).
MAX_SPEC_CHARS = 256_000
#: Members of a mirrored group must agree to this (absolute, parameter unit).
MIRROR_TOLERANCE = 1e-9

_PATH = re.compile(r"^\s*([A-Za-z_]\w*)\.([A-Za-z_]\w*)\s*(?:\[\s*([0-9,\s]+?)\s*\])?\s*$")
_PATTERN = re.compile(r"^\s*([A-Za-z_]\w*)\.([A-Za-z_]\w*)\s*(?:\[\s*([0-9*,\s]+?)\s*\])?\s*$")
_HANDLE = re.compile(r"^[A-Za-z_][\w-]*$")
#: The most elements the styling handles of one spec move, all together.
MAX_MOVES = 10_000
#: The most fixed patterns of one spec (each gene's elements are matched against every one).
MAX_FIXED = 64
_CONSTRAINT = re.compile(r"^\s*([A-Za-z_]\w*\.[A-Za-z_]\w*)\s*(<=|>=|==|!=|<|>)\s*(.+?)\s*$")
COMPARISONS = ("<", "<=", ">", ">=", "==", "!=")


@functools.lru_cache(maxsize=4096)
def parse_gene_path(path: str) -> tuple[str, str, tuple[int, ...]]:
    """("form", "lattice", (3, 1, 0, 2)) for ``"form.lattice[3,1,0,2]"``; ValueError if malformed."""
    m = _PATH.match(path)
    if not m:
        raise ValueError(f"{path!r} is not model.parameter or model.parameter[i,j,...]")
    index = tuple(int(x) for x in m.group(3).split(",") if x.strip()) if m.group(3) else ()
    return m.group(1), m.group(2), index


@functools.lru_cache(maxsize=4096)
def parse_pattern(pattern: str) -> tuple[str, str, tuple[int | None, ...] | None]:
    """("form", "lattice", (0, None, None, None)) for ``"form.lattice[0,*,*,*]"`` (None: any index);
    the index tuple is None for a pattern without brackets (the whole parameter).  ValueError if malformed."""
    m = _PATTERN.match(pattern)
    if not m:
        raise ValueError(f"{pattern!r} is not model.parameter or model.parameter[i,*,...] (* for any index)")
    if m.group(3) is None:
        return m.group(1), m.group(2), None
    return m.group(1), m.group(2), tuple(None if x.strip() == "*" else int(x) for x in m.group(3).split(","))


def matches(pattern: str, path: str) -> bool:
    """Whether the element ``path`` ("model.parameter[i,...]" or "model.parameter") falls under ``pattern``."""
    pm, pp, pidx = parse_pattern(pattern)
    m, p, idx = parse_gene_path(path)
    if (pm, pp) != (m, p):
        return False
    return pidx is None or (len(pidx) == len(idx) and all(a is None or a == b for a, b in zip(pidx, idx)))


@dataclass(frozen=True)
class Gene:
    """One evolving number: a parameter, an element of an array parameter, or a styling handle.

    A **styling handle** has ``moves``: (element path, weight) pairs.  Its path is its
    name (no dot); its value h adds ``weight * h`` to each element it moves, on top of
    the element's own gene if it has one, so handles are offsets that start at 0.
    """

    path: str
    scale: float
    minimum: float
    maximum: float
    group: str = ""
    sign: float = 1.0
    name: str = ""
    moves: tuple[tuple[str, float], ...] = ()

    @property
    def is_handle(self) -> bool:
        return bool(self.moves)

    @property
    def parameter(self) -> str:
        """The parameter path without the index, "model.parameter" (a handle: its first move's)."""
        model, param, _ = parse_gene_path(self.moves[0][0] if self.moves else self.path)
        return f"{model}.{param}"

    @property
    def index(self) -> tuple[int, ...]:
        """The element's index in an array parameter; () for a scalar or a handle."""
        return () if self.moves else parse_gene_path(self.path)[2]

    @property
    def targets(self) -> tuple[str, ...]:
        """The element paths the gene writes: its own path, or a handle's moves."""
        return tuple(p for p, _ in self.moves) if self.moves else (self.path,)

    @property
    def label(self) -> str:
        return self.name or self.path


@dataclass(frozen=True)
class Constraint:
    """``path op value [unit]``: a verdict a variant must satisfy."""

    text: str
    path: str
    op: str
    value: float | bool
    unit: str = ""

    @classmethod
    def parse(cls, text: str, *, who: str = "gene spec") -> Constraint:
        m = _CONSTRAINT.match(text)
        if not m:
            raise ValueError(f"{who}: constraint {text!r} is not 'model.parameter OP value [unit]' "
                             f"with OP one of {' '.join(COMPARISONS)}")
        path, op, rhs = m.groups()
        if rhs.lower() in ("true", "false"):
            if op not in ("==", "!="):
                raise ValueError(f"{who}: constraint {text!r}: a truth value compares only with == or !=")
            return cls(text.strip(), path, op, rhs.lower() == "true")
        try:
            value, unit = parse_quantity(rhs)
        except UnitError as exc:
            raise ValueError(f"{who}: constraint {text!r}: {exc}") from exc
        return cls(text.strip(), path, op, value, unit)

    def holds(self, actual: Any, unit: str = "") -> bool:
        """Whether ``actual`` (in ``unit``, the parameter's) satisfies the constraint."""
        if isinstance(self.value, bool) or isinstance(actual, (bool, np.bool_)):
            same = bool(actual) == bool(self.value)
            return same if self.op == "==" else (not same if self.op == "!=" else False)
        expected = float(self.value)
        if self.unit and unit:
            expected = float(conversion(self.unit, unit).apply(expected))
        a = float(actual)
        return {"<": a < expected, "<=": a <= expected, ">": a > expected, ">=": a >= expected,
                "==": a == expected, "!=": a != expected}[self.op]


@dataclass(frozen=True)
class GeneSpec:
    """The genes of a session, their groups, the verdicts to read and the constraints to hold."""

    genes: tuple[Gene, ...]
    name: str = ""
    #: Group name -> whether it is mirrored.
    groups: Mapping[str, bool] = field(default_factory=dict)
    verdicts: tuple[str, ...] = ()
    constraints: tuple[Constraint, ...] = ()
    on_violation: str = "mark"
    max_resamples: int = DEFAULT_MAX_RESAMPLES
    #: The model whose in-process form expresses the phenotype ("" for none).
    phenotype: str = ""
    #: Patterns of elements no gene or handle may move ("form.lattice[0,*,*,*]": the hinge face's nodes).
    fixed: tuple[str, ...] = ()
    #: Values every variant has whatever the project's head ({"form.shape": "archetype"}), in parameter units.
    set_values: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        problems = self._problems()
        if problems:
            raise ValidationError(problems)

    # -- derived arrays, the operators' inputs ------------------------------------
    @property
    def size(self) -> int:
        return len(self.genes)

    @property
    def scale(self) -> np.ndarray:
        return np.array([g.scale for g in self.genes], dtype=float)

    @property
    def lower(self) -> np.ndarray:
        return np.array([g.minimum for g in self.genes], dtype=float)

    @property
    def upper(self) -> np.ndarray:
        return np.array([g.maximum for g in self.genes], dtype=float)

    @property
    def sign(self) -> np.ndarray:
        return np.array([g.sign for g in self.genes], dtype=float)

    @property
    def group_index(self) -> np.ndarray:
        """For each gene, the index of the unit it draws with: its group's, or its own."""
        units: dict[str, int] = {}
        out = []
        for k, g in enumerate(self.genes):
            key = f"group:{g.group}" if g.group else f"gene:{k}"
            out.append(units.setdefault(key, len(units)))
        return np.array(out, dtype=np.int64)

    @functools.cached_property
    def layout(self) -> dict[str, tuple[np.ndarray, tuple[np.ndarray, ...]]]:
        """For each parameter the genes touch: (the genes' positions in the vector, their element indices).

        Scalars have an empty index tuple.  A gene vector writes into the
        parameters' values with one fancy assignment each.
        """
        out: dict[str, tuple[list[int], list[tuple[int, ...]]]] = {}
        for k, g in enumerate(self.genes):
            if g.is_handle:
                continue
            model, param, index = parse_gene_path(g.path)
            pos, idx = out.setdefault(f"{model}.{param}", ([], []))
            pos.append(k)
            idx.append(index)
        return {p: (np.array(pos, dtype=np.int64), tuple(np.array(a, dtype=np.int64) for a in zip(*idx)))
                for p, (pos, idx) in out.items()}

    @functools.cached_property
    def handle_layout(self) -> dict[str, tuple[np.ndarray, tuple[np.ndarray, ...], np.ndarray]]:
        """For each parameter the handles move: (the handles' positions in the vector, one per move, the
        moved elements' indices, the weights).  ``np.add.at(value, index, genes[pos] * weights)`` applies them."""
        out: dict[str, tuple[list[int], list[tuple[int, ...]], list[float]]] = {}
        for k, g in enumerate(self.genes):
            for path, weight in g.moves:
                model, param, index = parse_gene_path(path)
                pos, idx, w = out.setdefault(f"{model}.{param}", ([], [], []))
                pos.append(k)
                idx.append(index)
                w.append(float(weight))
        return {p: (np.array(pos, dtype=np.int64), tuple(np.array(a, dtype=np.int64) for a in zip(*idx)),
                    np.array(w, dtype=float)) for p, (pos, idx, w) in out.items()}

    def members(self, group: str) -> list[int]:
        return [k for k, g in enumerate(self.genes) if g.group == group]

    def resolve(self, names: Sequence[str]) -> list[int]:
        """The genes named: each name a gene's name or path, or a group (all its genes); ValidationError
        naming every name that is none of them."""
        who = self.name or "gene spec"
        index: dict[str, list[int]] = {}
        for k, g in enumerate(self.genes):
            for key in dict.fromkeys((g.path, g.name)):
                if key:
                    index.setdefault(key, []).append(k)
        groups: dict[str, list[int]] = {}
        for k, g in enumerate(self.genes):
            if g.group:
                groups.setdefault(g.group, []).append(k)
        out: list[int] = []
        unknown = []
        for name in names:
            hits = index.get(name) or groups.get(name)
            if not hits:
                unknown.append(name)
                continue
            out.extend(hits)
        if unknown:
            raise ValidationError([f"{who}: no gene or group named {n[:80]!r}" for n in unknown])
        return sorted(set(out))

    @property
    def parameters(self) -> list[str]:
        """The parameters the genes touch (handles too) and the spec sets, "model.parameter", in order."""
        out = [g.parameter for g in self.genes if not g.is_handle]
        out += [f"{m}.{p}" for g in self.genes for m, p, _ in (parse_gene_path(t) for t in g.targets)]
        return list(dict.fromkeys([*out, *self.set_values]))

    # -- checks --------------------------------------------------------------------
    def _problems(self) -> list[str]:
        who = self.name or "gene spec"
        problems: list[str] = []
        if not self.genes:
            problems.append(f"{who}: no genes")
        seen: set[str] = set()
        for k, g in enumerate(self.genes):
            at = f"{who}: genes[{k}] {g.path}"
            for target in g.targets[:MAX_MOVES]:
                try:
                    parse_gene_path(target)
                except ValueError as exc:
                    problems.append(f"{at}: {exc}")
                    continue
                hit = next((f for f in self.fixed[:MAX_FIXED] if _safe_match(f, target)), None)
                if hit is not None:
                    problems.append(f"{at}: {'moves ' if g.is_handle else ''}{target}, which is fixed "
                                    f"(fixed: {hit}); take it out of fixed to let it evolve")
            if g.is_handle and not _HANDLE.match(g.path):
                problems.append(f"{at}: a styling handle's name is a word (letters, digits, _ and -), not a path")
            if g.path in seen:
                problems.append(f"{at}: the same gene twice")
            seen.add(g.path)
            if g.is_handle:
                if not g.minimum <= 0.0 <= g.maximum:
                    problems.append(f"{at}: a styling handle starts at 0, so its bounds [{g.minimum:g}, "
                                    f"{g.maximum:g}] must contain 0")
                if len(g.moves) > MAX_MOVES:
                    problems.append(f"{at}: moves {len(g.moves)} elements, more than {MAX_MOVES}")
                for path, weight in g.moves[:MAX_MOVES]:
                    if not np.isfinite(weight):
                        problems.append(f"{at}: moves {path} by the weight {weight}, not a finite number")
            if not (np.isfinite(g.scale) and g.scale >= 0):
                problems.append(f"{at}: scale {g.scale} is not a finite number >= 0")
            if not (np.isfinite(g.minimum) and np.isfinite(g.maximum) and g.minimum <= g.maximum):
                problems.append(f"{at}: bounds [{g.minimum}, {g.maximum}] are not finite with minimum <= maximum")
            if g.sign not in (1.0, -1.0):
                problems.append(f"{at}: sign {g.sign} is neither 1 nor -1")
        for name, mirrored in self.groups.items():
            idx = self.members(name)
            if not idx:
                problems.append(f"{who}: group {name} has no genes")
            if not mirrored or not idx:
                continue
            first = self.genes[idx[0]]
            for k in idx[1:]:
                g = self.genes[k]
                rel = g.sign * first.sign
                lo, hi = (first.minimum, first.maximum) if rel > 0 else (-first.maximum, -first.minimum)
                if g.scale != first.scale or abs(g.minimum - lo) > MIRROR_TOLERANCE or abs(g.maximum - hi) > MIRROR_TOLERANCE:
                    problems.append(f"{who}: mirrored group {name}: {g.path} must have the scale {first.scale:g} "
                                    f"and bounds [{lo:g}, {hi:g}] of {first.path} mirrored by its sign")
        for f in self.fixed:
            try:
                parse_pattern(f)
            except ValueError as exc:
                problems.append(f"{who}: fixed: {exc}")
        moved_parameters = set()
        for g in self.genes:
            for t in g.targets[:MAX_MOVES]:
                try:
                    moved_parameters.add(parse_gene_path(t)[:2])
                except ValueError:
                    pass
        for path in self.set_values:
            try:
                _, _, index = parse_gene_path(path)
            except ValueError as exc:
                problems.append(f"{who}: set: {exc}")
                continue
            if index:
                problems.append(f"{who}: set: {path}: sets whole parameters, not elements")
            if parse_gene_path(path)[:2] in moved_parameters:
                problems.append(f"{who}: set: {path} is also evolved by a gene")
        if self.on_violation not in ON_VIOLATION:
            problems.append(f"{who}: on_violation {self.on_violation!r} is not one of {', '.join(ON_VIOLATION)}")
        if not 0 <= self.max_resamples <= MAX_RESAMPLES:
            problems.append(f"{who}: max_resamples {self.max_resamples} is not from 0 to {MAX_RESAMPLES}")
        long = [t for t in (self.name, self.phenotype, *(g.path for g in self.genes), *(g.name for g in self.genes),
                            *(g.group for g in self.genes), *self.groups, *self.verdicts, *self.fixed,
                            *(p for g in self.genes for p, _ in g.moves[:MAX_MOVES]), *self.set_values)
                if len(t) > MAX_NAME_LENGTH]
        if long:
            problems.append(f"{who}: {len(long)} names or paths longer than {MAX_NAME_LENGTH} characters, "
                            f"the first {long[0][:40]!r}...")
        if len(self.genes) > MAX_GENES:
            problems.append(f"{who}: {len(self.genes)} genes, more than {MAX_GENES}")
        if len(self.fixed) > MAX_FIXED:
            problems.append(f"{who}: {len(self.fixed)} fixed patterns, more than {MAX_FIXED}")
        if len(self.set_values) > MAX_GENES:
            problems.append(f"{who}: more than {MAX_GENES} set values")
        total_moves = sum(len(g.moves) for g in self.genes)
        if total_moves > MAX_MOVES:
            problems.append(f"{who}: the styling handles move {total_moves} elements, more than {MAX_MOVES}")
        return problems

    def check_mirrored(self, genes: np.ndarray) -> list[str]:
        """Problems of a gene vector whose mirrored groups are not mirror images."""
        out = []
        for name, mirrored in self.groups.items():
            idx = self.members(name)
            if not mirrored or len(idx) < 2:
                continue
            first = idx[0]
            for k in idx[1:]:
                want = self.genes[k].sign * self.genes[first].sign * genes[first]
                if abs(genes[k] - want) > MIRROR_TOLERANCE:
                    out.append(f"{self.genes[k].path}: {genes[k]:g} is not the mirror image {want:g} of "
                               f"{self.genes[first].path} (mirrored group {name})")
        return out

    def check_against(self, interfaces: Mapping[str, Interface], free_inputs: Sequence[str]) -> None:
        """ValidationError listing every gene, verdict or constraint the project cannot honour."""
        who = self.name or "gene spec"
        problems: list[str] = []
        free = set(free_inputs)
        for k, g, target in ((k, g, t) for k, g in enumerate(self.genes) for t in g.targets):
            model, param, index = parse_gene_path(target)
            at = f"{who}: genes[{k}] {g.path}" + (f" moves {target}" if g.is_handle else "")
            if model not in interfaces:
                problems.append(f"{at}: no model {model} in the project")
                continue
            try:
                spec = interfaces[model][param]
            except KeyError:
                problems.append(f"{at}: model {model} has no parameter {param}")
                continue
            if f"{model}.{param}" not in free:
                problems.append(f"{at}: {model}.{param} is not a free input (an output, or driven by a connection)")
            if spec.type is ValueType.ARRAY:
                if len(index) != len(spec.shape) or any(s >= 0 and not 0 <= i < s for i, s in zip(index, spec.shape)):
                    problems.append(f"{at}: index {list(index)} does not address an element of shape "
                                    f"{list(spec.shape)}")
            elif spec.type is ValueType.REAL:
                if index:
                    problems.append(f"{at}: {model}.{param} is a scalar; it takes no index")
            else:
                problems.append(f"{at}: {model}.{param} is {spec.type.name.lower()}; genes are real numbers")
            if g.is_handle:
                continue  # a handle is an offset: the moved element's own range is checked when a variant runs
            if spec.minimum is not None and g.minimum < spec.minimum:
                problems.append(f"{at}: minimum {g.minimum:g} is below the parameter's {spec.minimum:g}")
            if spec.maximum is not None and g.maximum > spec.maximum:
                problems.append(f"{at}: maximum {g.maximum:g} is above the parameter's {spec.maximum:g}")
        for path, value in self.set_values.items():
            model, param, _ = parse_gene_path(path)
            at = f"{who}: set: {path}"
            if model not in interfaces or param not in {p.name for p in interfaces[model].parameters}:
                problems.append(f"{at}: no such parameter in the project")
                continue
            spec = interfaces[model][param]
            if path not in free:
                problems.append(f"{at}: not a free input (an output, or driven by a connection)")
            elif spec.type is ValueType.CHOICE:
                if str(value) not in spec.choices:
                    problems.append(f"{at}: {value!r} is not one of {', '.join(spec.choices)}")
            elif spec.type is ValueType.REAL:
                if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
                    problems.append(f"{at}: {value!r} is not a finite number")
                elif (spec.minimum is not None and value < spec.minimum) or (
                        spec.maximum is not None and value > spec.maximum):
                    problems.append(f"{at}: {value:g} is outside the parameter's bounds")
            elif spec.type is not ValueType.BOOLEAN and spec.type is not ValueType.INTEGER \
                    and spec.type is not ValueType.STRING:
                problems.append(f"{at}: {spec.type.name.lower()} parameters cannot be set by a gene spec")
        for path in (*self.verdicts, *(c.path for c in self.constraints)):
            model, param = split_path(path)
            if model not in interfaces or param not in {p.name for p in interfaces[model].parameters}:
                problems.append(f"{who}: verdict {path}: no such parameter in the project")
        for c in self.constraints:
            model, param = split_path(c.path)
            if model in interfaces and param in {p.name for p in interfaces[model].parameters} and c.unit:
                try:
                    conversion(c.unit, interfaces[model][param].unit)
                except UnitError as exc:
                    problems.append(f"{who}: constraint {c.text!r}: {exc}")
        if self.phenotype and self.phenotype not in interfaces:
            problems.append(f"{who}: phenotype model {self.phenotype} is not in the project")
        if problems:
            raise ValidationError(problems)

    # -- serialization -------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The plain form load_spec reads back (every gene explicit)."""
        return {"name": self.name, "phenotype": self.phenotype,
                "groups": {k: {"mirrored": v} for k, v in self.groups.items()},
                "genes": [{"path": g.path, "scale": g.scale, "bounds": [g.minimum, g.maximum],
                           **({"group": g.group} if g.group else {}), **({"sign": g.sign} if g.sign != 1 else {}),
                           **({"name": g.name} if g.name else {}),
                           **({"moves": {p: w for p, w in g.moves}} if g.moves else {})} for g in self.genes],
                "verdicts": list(self.verdicts), "constraints": [c.text for c in self.constraints],
                "on_violation": self.on_violation, "max_resamples": self.max_resamples,
                **({"fixed": list(self.fixed)} if self.fixed else {}),
                **({"set": dict(self.set_values)} if self.set_values else {})}


def _safe_match(pattern: str, path: str) -> bool:
    try:
        return matches(pattern, path)
    except ValueError:
        return False


def spec_from_dict(data: Mapping[str, Any], *, who: str = "gene spec") -> GeneSpec:
    """A GeneSpec from the YAML's mapping; ValidationError listing every problem."""
    if not isinstance(data, Mapping):
        raise ValidationError([f"{who}: expected a mapping with genes:, not {type(data).__name__}"])
    problems: list[str] = []
    unknown = set(map(str, data)) - {"name", "phenotype", "defaults", "groups", "genes", "verdicts", "constraints",
                                     "on_violation", "max_resamples", "fixed", "set"}
    if unknown:
        problems.append(f"{who}: unknown keys {', '.join(sorted(unknown))}")

    def text(key: str, default: str = "") -> str:
        value = data.get(key)
        if value is None:
            return default
        if not isinstance(value, (str, int, float)) or isinstance(value, bool):
            problems.append(f"{who}: {key} must be text, not {type(value).__name__}")
            return default
        if len(str(value)) > MAX_NAME_LENGTH:
            problems.append(f"{who}: {key} is {len(str(value))} characters long, more than {MAX_NAME_LENGTH}")
            return default
        return str(value)

    def listed(key: str) -> list[Any]:
        value = data.get(key) or []
        if not isinstance(value, list):
            problems.append(f"{who}: {key} must be a list, not {type(value).__name__}")
            return []
        if len(value) > MAX_GENES:
            problems.append(f"{who}: {key} has {len(value)} entries, more than {MAX_GENES}")
            return []
        return value

    defaults = data.get("defaults") or {}
    if not isinstance(defaults, Mapping):
        problems.append(f"{who}: defaults must be a mapping, not {type(defaults).__name__}")
        defaults = {}
    groups_raw = data.get("groups") or {}
    groups: dict[str, bool] = {}
    if not isinstance(groups_raw, Mapping):
        problems.append(f"{who}: groups must map a group name to {{mirrored: true|false}}")
        groups_raw = {}
    for name, g in groups_raw.items():
        groups[str(name)] = bool((g or {}).get("mirrored", False)) if isinstance(g, Mapping) else bool(g)
    genes: list[Gene] = []
    for k, raw in enumerate(listed("genes")):
        if isinstance(raw, str):
            raw = {"path": raw}
        moves_raw = raw.get("moves") if isinstance(raw, Mapping) else None
        if isinstance(raw, Mapping) and moves_raw is not None and "path" not in raw and raw.get("name"):
            raw = {**raw, "path": raw["name"]}  # a styling handle is named by its name
        if not isinstance(raw, Mapping) or "path" not in raw:
            problems.append(f"{who}: genes[{k}]: expected a mapping with path: (or a styling handle: name: and "
                            "moves:)")
            continue
        moves: tuple[tuple[str, float], ...] = ()
        if moves_raw is not None:
            if not isinstance(moves_raw, Mapping) or not moves_raw or len(moves_raw) > MAX_MOVES:
                problems.append(f"{who}: genes[{k}] {str(raw['path'])[:80]}: moves must map 1 to {MAX_MOVES} "
                                "element paths to weights")
                continue
            try:
                moves = tuple((str(p)[:MAX_NAME_LENGTH + 1], float(w)) for p, w in moves_raw.items())
            except (TypeError, ValueError):
                problems.append(f"{who}: genes[{k}] {str(raw['path'])[:80]}: the weights of moves must be numbers")
                continue
        entry = {**defaults, **raw}
        bounds = entry.get("bounds")
        try:
            lo, hi = (float(b) for b in bounds) if bounds is not None else (float("nan"), float("nan"))
            gene = Gene(path=str(entry["path"])[:MAX_NAME_LENGTH + 1], scale=float(entry.get("scale", float("nan"))),
                        minimum=lo, maximum=hi, group=str(entry.get("group") or "")[:MAX_NAME_LENGTH + 1],
                        sign=float(entry.get("sign", 1.0)), name=str(entry.get("name") or "")[:MAX_NAME_LENGTH + 1],
                        moves=moves)
        except (TypeError, ValueError, OverflowError):
            problems.append(f"{who}: genes[{k}] {str(entry.get('path'))[:80]}: scale, bounds [min, max] and sign "
                            "must be numbers")
            continue
        if bounds is None:
            problems.append(f"{who}: genes[{k}] {gene.path}: no bounds (give bounds: [min, max] or defaults.bounds)")
        if gene.group and gene.group not in groups:
            groups[gene.group] = False
        genes.append(gene)
    constraints: list[Constraint] = []
    for raw_text in listed("constraints"):
        try:
            constraints.append(Constraint.parse(str(raw_text)[:MAX_NAME_LENGTH + 1], who=who))
        except ValueError as exc:
            problems.append(str(exc))
    verdicts = listed("verdicts")
    if any(not isinstance(v, str) for v in verdicts):
        problems.append(f"{who}: verdicts must be paths model.parameter")
        verdicts = []
    resamples = data.get("max_resamples", DEFAULT_MAX_RESAMPLES)
    if isinstance(resamples, bool) or not isinstance(resamples, int) or not 0 <= resamples <= MAX_RESAMPLES:
        problems.append(f"{who}: max_resamples must be an integer from 0 to {MAX_RESAMPLES}, got {str(resamples)[:40]}")
        resamples = DEFAULT_MAX_RESAMPLES
    fixed = listed("fixed")
    if any(not isinstance(f, str) for f in fixed):
        problems.append(f"{who}: fixed must list patterns model.parameter[i,*,...]")
        fixed = []
    set_raw = data.get("set") or {}
    if not isinstance(set_raw, Mapping) or len(set_raw) > MAX_GENES:
        problems.append(f"{who}: set must map at most {MAX_GENES} paths model.parameter to values")
        set_raw = {}
    set_values = {}
    for path, value in set_raw.items():
        if not isinstance(value, (str, int, float, bool)) or (isinstance(value, str) and len(value) > MAX_NAME_LENGTH):
            problems.append(f"{who}: set: {str(path)[:80]}: a value is a number, a truth value or a short text")
            continue
        set_values[str(path)[:MAX_NAME_LENGTH + 1]] = value
    name, phenotype, on_violation = text("name"), text("phenotype"), text("on_violation", "mark")
    if problems:
        raise ValidationError(problems)
    return GeneSpec(genes=tuple(genes), name=name, groups=groups, verdicts=tuple(verdicts),
                    constraints=tuple(constraints), on_violation=on_violation, max_resamples=resamples,
                    phenotype=phenotype, fixed=tuple(str(f) for f in fixed), set_values=set_values)


def load_spec(source: str | Path, *, text: str | None = None) -> GeneSpec:
    """A GeneSpec from a YAML file, or from ``text`` (``source`` then only names it in messages)."""
    who = Path(source).name if source else "gene spec"
    if text is None:
        try:
            text = Path(source).read_text()
        except OSError as exc:
            raise ValidationError([f"{who}: cannot read ({exc.strerror})"]) from exc
    try:
        data = safe_load(text, max_chars=MAX_SPEC_CHARS)
    except LimitExceeded as exc:
        at = f" (line {exc.line})" if exc.line else ""
        raise ValidationError([f"{who}: too large{at}: {exc.what}"]) from None
    except yaml.YAMLError as exc:
        raise ValidationError([f"{who}: does not parse as YAML ({exc})"]) from exc
    return spec_from_dict(data or {}, who=who)
