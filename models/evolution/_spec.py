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


@dataclass(frozen=True)
class Gene:
    """One evolving number: a parameter or an element of an array parameter."""

    path: str
    scale: float
    minimum: float
    maximum: float
    group: str = ""
    sign: float = 1.0
    name: str = ""

    @property
    def parameter(self) -> str:
        """The parameter path without the index, "model.parameter"."""
        model, param, _ = parse_gene_path(self.path)
        return f"{model}.{param}"

    @property
    def index(self) -> tuple[int, ...]:
        """The element's index in an array parameter; () for a scalar."""
        return parse_gene_path(self.path)[2]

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
            model, param, index = parse_gene_path(g.path)
            pos, idx = out.setdefault(f"{model}.{param}", ([], []))
            pos.append(k)
            idx.append(index)
        return {p: (np.array(pos, dtype=np.int64), tuple(np.array(a, dtype=np.int64) for a in zip(*idx)))
                for p, (pos, idx) in out.items()}

    def members(self, group: str) -> list[int]:
        return [k for k, g in enumerate(self.genes) if g.group == group]

    @property
    def parameters(self) -> list[str]:
        """The parameters the genes touch, "model.parameter", in first-gene order."""
        return list(dict.fromkeys(g.parameter for g in self.genes))

    # -- checks --------------------------------------------------------------------
    def _problems(self) -> list[str]:
        who = self.name or "gene spec"
        problems: list[str] = []
        if not self.genes:
            problems.append(f"{who}: no genes")
        seen: set[str] = set()
        for k, g in enumerate(self.genes):
            at = f"{who}: genes[{k}] {g.path}"
            try:
                parse_gene_path(g.path)
            except ValueError as exc:
                problems.append(f"{at}: {exc}")
            if g.path in seen:
                problems.append(f"{at}: the same gene twice")
            seen.add(g.path)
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
        if self.on_violation not in ON_VIOLATION:
            problems.append(f"{who}: on_violation {self.on_violation!r} is not one of {', '.join(ON_VIOLATION)}")
        if not 0 <= self.max_resamples <= MAX_RESAMPLES:
            problems.append(f"{who}: max_resamples {self.max_resamples} is not from 0 to {MAX_RESAMPLES}")
        long = [t for t in (self.name, self.phenotype, *(g.path for g in self.genes), *(g.name for g in self.genes),
                            *(g.group for g in self.genes), *self.groups, *self.verdicts) if len(t) > MAX_NAME_LENGTH]
        if long:
            problems.append(f"{who}: {len(long)} names or paths longer than {MAX_NAME_LENGTH} characters, "
                            f"the first {long[0][:40]!r}...")
        if len(self.genes) > MAX_GENES:
            problems.append(f"{who}: {len(self.genes)} genes, more than {MAX_GENES}")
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
        for k, g in enumerate(self.genes):
            model, param, index = parse_gene_path(g.path)
            at = f"{who}: genes[{k}] {g.path}"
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
            if spec.minimum is not None and g.minimum < spec.minimum:
                problems.append(f"{at}: minimum {g.minimum:g} is below the parameter's {spec.minimum:g}")
            if spec.maximum is not None and g.maximum > spec.maximum:
                problems.append(f"{at}: maximum {g.maximum:g} is above the parameter's {spec.maximum:g}")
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
                           **({"name": g.name} if g.name else {})} for g in self.genes],
                "verdicts": list(self.verdicts), "constraints": [c.text for c in self.constraints],
                "on_violation": self.on_violation, "max_resamples": self.max_resamples}


def spec_from_dict(data: Mapping[str, Any], *, who: str = "gene spec") -> GeneSpec:
    """A GeneSpec from the YAML's mapping; ValidationError listing every problem."""
    if not isinstance(data, Mapping):
        raise ValidationError([f"{who}: expected a mapping with genes:, not {type(data).__name__}"])
    problems: list[str] = []
    unknown = set(map(str, data)) - {"name", "phenotype", "defaults", "groups", "genes", "verdicts", "constraints",
                                     "on_violation", "max_resamples"}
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
        if not isinstance(raw, Mapping) or "path" not in raw:
            problems.append(f"{who}: genes[{k}]: expected a mapping with path:")
            continue
        entry = {**defaults, **raw}
        bounds = entry.get("bounds")
        try:
            lo, hi = (float(b) for b in bounds) if bounds is not None else (float("nan"), float("nan"))
            gene = Gene(path=str(entry["path"])[:MAX_NAME_LENGTH + 1], scale=float(entry.get("scale", float("nan"))),
                        minimum=lo, maximum=hi, group=str(entry.get("group") or "")[:MAX_NAME_LENGTH + 1],
                        sign=float(entry.get("sign", 1.0)), name=str(entry.get("name") or "")[:MAX_NAME_LENGTH + 1])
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
    name, phenotype, on_violation = text("name"), text("phenotype"), text("on_violation", "mark")
    if problems:
        raise ValidationError(problems)
    return GeneSpec(genes=tuple(genes), name=name, groups=groups, verdicts=tuple(verdicts),
                    constraints=tuple(constraints), on_violation=on_violation, max_resamples=resamples,
                    phenotype=phenotype)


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
