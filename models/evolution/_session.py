"""A session: the state of one interactive evolution, as plain data and pure steps.

A session holds its gene spec, its seed, the project values it started from and
a tree of generations.  Each operation (start, mutate, steer, select, mate) makes
one new generation, numbered in the order they were made, whose parent is the
head at the time; undo moves the head to any earlier generation without
forgetting anything.  Generation ``n`` draws its random numbers from
``numpy.random.default_rng([seed, n])``, so the same seed and the same
operations (undos included) give the same variants.

A variant is named ``"G.N"``: generation G, number N (0 is the generation's
origin, 1..count its variants).  Every variant keeps its parents, its operator
and the operation's settings.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from loom._exceptions import ConvergenceError, NotFoundError, ValidationError

from . import _operators as ops
from ._spec import GeneSpec, spec_from_dict

#: Defaults of the operations.
DEFAULT_RATE = 1.0
DEFAULT_COUNT = 8
MAX_COUNT = 24
DEFAULT_MOMENTUM = 0.5
#: Halvings of the steering step tried before the steered origin is left at the head's (constraints set).
MAX_BACKOFFS = 6
#: The operators a variant can come from.
OPERATORS = ("start", "mutate", "steer", "select", "mate-random", "mate-average")

#: The version of a generation's document (to_dict): 2 writes None, not 0, for a variant never committed and
#: for a failed dry run's revision.
FORMAT = 2

#: Checks a batch of gene vectors against the network: one Verdict each.
Checker = Callable[[Sequence[np.ndarray]], list["Verdict"]]


class ResamplesExhausted(ConvergenceError):
    """``on_violation: resample``: some variants still break a constraint after ``max_resamples`` redraws."""

    reason = "RESAMPLES_EXHAUSTED"


@dataclass
class Verdict:
    """What the network says of a variant: the verdict values of its dry run and the constraints it breaks."""

    #: The head the dry run was computed against; None when it failed before reaching it.
    revision: int | None
    values: dict[str, Any] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)
    #: The dry run failed: its one-line message (a folded lattice, a model that cannot compute).
    error: str = ""
    #: The texts of the constraints the variant breaks.
    broken: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return not self.error and not self.broken

    def to_dict(self) -> dict[str, Any]:
        return {"revision": self.revision, "values": self.values, "units": self.units, "error": self.error,
                "broken": list(self.broken)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, legacy: bool = False) -> Verdict:
        revision = None if d["revision"] is None else int(d["revision"])
        if legacy and d["error"] and revision == 0:
            revision = None  # documents before FORMAT 2 wrote 0 for a dry run that never reached the head
        return cls(revision, dict(d["values"]), dict(d["units"]), str(d["error"]), tuple(d["broken"]))


def judge(spec: GeneSpec, revision: int | None, values: Mapping[str, Any], units: Mapping[str, str],
          error: str = "") -> Verdict:
    """The Verdict of one dry run: its verdict values and the spec's constraints it breaks."""
    wanted = list(dict.fromkeys([*spec.verdicts, *(c.path for c in spec.constraints)]))
    kept = {p: _plain(values[p]) for p in wanted if p in values}
    if error:
        return Verdict(revision, kept, {p: units.get(p, "") for p in kept}, error, ())
    broken = tuple(c.text for c in spec.constraints if c.path not in values or not c.holds(values[c.path],
                                                                                            units.get(c.path, "")))
    return Verdict(revision, kept, {p: units.get(p, "") for p in kept}, "", broken)


@dataclass
class Variant:
    """One gene vector of a generation, with where it came from."""

    generation: int
    number: int
    genes: np.ndarray
    operator: str
    parents: tuple[str, ...] = ()
    settings: dict[str, Any] = field(default_factory=dict)
    verdict: Verdict | None = None
    #: How many times it was redrawn because it broke a constraint.
    resamples: int = 0
    #: The revision its last commit made (the head then, if nothing changed); None if never committed.
    committed_revision: int | None = None

    @property
    def id(self) -> str:
        return f"{self.generation}.{self.number}"

    def to_dict(self) -> dict[str, Any]:
        return {"generation": self.generation, "number": self.number, "genes": self.genes.tolist(),
                "operator": self.operator, "parents": list(self.parents), "settings": self.settings,
                "verdict": self.verdict.to_dict() if self.verdict else None, "resamples": self.resamples,
                "committed_revision": self.committed_revision}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, legacy: bool = False) -> Variant:
        committed = d.get("committed_revision")
        if committed is not None:
            committed = int(committed)
            if legacy and committed == 0:
                committed = None  # documents before FORMAT 2 wrote 0 for never committed
        return cls(int(d["generation"]), int(d["number"]), np.array(d["genes"], dtype=float), str(d["operator"]),
                   tuple(d["parents"]), dict(d["settings"]),
                   Verdict.from_dict(d["verdict"], legacy=legacy) if d.get("verdict") else None, int(d["resamples"]),
                   committed)


@dataclass
class Generation:
    """The product of one operation: an origin (shown at the centre) and its variants."""

    number: int
    parent: int
    operator: str
    settings: dict[str, Any]
    origin: Variant
    variants: list[Variant]
    #: V_dir after this operation.
    direction: np.ndarray
    #: The mutation rate in force after this operation.
    rate: float
    created_at: float = field(default_factory=time.time)
    #: After mating: every parent (the first is the origin), shown together at the centre; empty otherwise.
    parents: list[Variant] = field(default_factory=list)

    @property
    def members(self) -> list[Variant]:
        """The origin, then the variants."""
        return [self.origin, *self.variants]

    @property
    def centre(self) -> list[Variant]:
        """What the sheet shows at its centre: the origin, or after mating every parent."""
        return list(self.parents) or [self.origin]

    def to_dict(self) -> dict[str, Any]:
        return {"number": self.number, "parent": self.parent, "operator": self.operator, "settings": self.settings,
                "origin": self.origin.to_dict(), "variants": [v.to_dict() for v in self.variants],
                "direction": self.direction.tolist(), "rate": self.rate, "created_at": self.created_at,
                "format": FORMAT, **({"parents": [v.to_dict() for v in self.parents]} if self.parents else {})}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Generation:
        legacy = int(d.get("format", 1)) < 2
        return cls(int(d["number"]), int(d["parent"]), str(d["operator"]), dict(d["settings"]),
                   Variant.from_dict(d["origin"], legacy=legacy),
                   [Variant.from_dict(v, legacy=legacy) for v in d["variants"]],
                   np.array(d["direction"], dtype=float), float(d["rate"]), float(d["created_at"]),
                   [Variant.from_dict(v, legacy=legacy) for v in d.get("parents", [])])


@dataclass
class Session:
    """One evolution: spec, seed, starting values and the tree of generations."""

    id: str
    seed: int
    spec: GeneSpec
    #: Values of the parameters the genes touch (and of the phenotype's inputs) when the session started.
    base: dict[str, Any]
    base_revision: int
    author: str = ""
    check: bool = False
    momentum: float = DEFAULT_MOMENTUM
    created_at: float = field(default_factory=time.time)
    generations: list[Generation] = field(default_factory=list)
    head: int = -1
    #: Positions of the locked genes: every operator leaves them at the head origin's values.
    locked: tuple[int, ...] = ()
    #: Values the session sets besides the genes, in every change set, after the spec's ``set:`` values (a seeded
    #: session's phenotype shape and seed surface, issue 12 item 7); empty for a session over the project's values.
    pinned: dict[str, Any] = field(default_factory=dict)

    @property
    def locked_mask(self) -> np.ndarray:
        mask = np.zeros(self.spec.size, dtype=bool)
        mask[list(self.locked)] = True
        return mask

    def lock(self, names: Sequence[str], *, unlock: Sequence[str] = ()) -> tuple[int, ...]:
        """Lock the genes or groups ``names`` and unlock those of ``unlock``; the locked positions after."""
        add, remove = self.spec.resolve(list(names)), self.spec.resolve(list(unlock))
        self.locked = tuple(sorted((set(self.locked) | set(add)) - set(remove)))
        return self.locked

    @property
    def locked_names(self) -> list[str]:
        return [self.spec.genes[k].path for k in self.locked]

    def _hold(self, genes: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """``genes`` (G,) or (n, G) with the locked genes set to ``reference``'s."""
        if not self.locked:
            return genes
        out = np.array(genes, dtype=float, copy=True)
        idx = list(self.locked)
        out[..., idx] = np.asarray(reference, dtype=float)[idx]
        return out

    # -- reading -------------------------------------------------------------------
    @property
    def current(self) -> Generation:
        if self.head < 0:
            raise NotFoundError(f"session {self.id}: no generation yet")
        return self.generations[self.head]

    def generation(self, number: int | None = None) -> Generation:
        """Generation ``number``; the head when None."""
        if number is None:
            return self.current
        if not 0 <= number < len(self.generations):
            raise NotFoundError(f"session {self.id}: no generation {number} (there are {len(self.generations)})")
        return self.generations[number]

    def variant(self, ref: str | int) -> Variant:
        """The variant named ``"G.N"``, or number N of the head generation."""
        text = str(ref).strip()
        g, sep, n = text.partition(".")
        try:
            gen = self.generation(int(g)) if sep else self.current
            number = int(n if sep else g)
        except ValueError as exc:
            raise ValidationError([f"session {self.id}: variant {text!r} is not N or G.N"]) from exc
        members = gen.members
        if not 0 <= number < len(members):
            raise NotFoundError(f"session {self.id}: generation {gen.number} has no variant {number} "
                                f"(0 is its origin, 1..{len(members) - 1} its variants)")
        return members[number]

    def rng(self, number: int) -> np.random.Generator:
        """The generator of generation ``number``: seeded by the session's seed and the number."""
        return np.random.default_rng([self.seed, number])

    def values(self, genes: np.ndarray) -> dict[str, Any]:
        """The parameter values a gene vector stands for: {"model.parameter": value}, arrays whole.

        Plain genes are written into their elements, then each styling handle adds its
        weights times its value to the elements it moves; the spec's ``set`` values come last.
        """
        g = np.asarray(genes, dtype=float)
        out: dict[str, Any] = {}
        for path, (pos, index) in self.spec.layout.items():
            if index:
                arr = np.array(self.base[path], dtype=float)
                arr[index] = g[pos]
                out[path] = arr
            else:
                out[path] = float(g[pos[-1]])
        for path, (pos, index, weights) in self.spec.handle_layout.items():
            if path not in out:
                out[path] = np.array(self.base[path], dtype=float) if index else float(self.base[path])
            if index:
                np.add.at(out[path], index, g[pos] * weights)
            else:
                out[path] = float(out[path] + np.sum(g[pos] * weights))
        out.update(self.spec.set_values)
        out.update(self.pinned)  # a seed's shape and surface, after the spec's set: values
        return out

    def start_genes(self) -> np.ndarray:
        """The gene vector of the starting values (a styling handle starts at 0)."""
        out = []
        for g in self.spec.genes:
            if g.is_handle:
                out.append(0.0)
                continue
            v = self.base[g.parameter]
            out.append(float(np.asarray(v, dtype=float)[g.index]) if g.index else float(v))
        return np.array(out, dtype=float)

    # -- operations ----------------------------------------------------------------
    def _count(self, count: int | None) -> int:
        n = DEFAULT_COUNT if count is None else int(count)
        if not 1 <= n <= MAX_COUNT:
            raise ValidationError([f"session {self.id}: variant count {n} is not between 1 and {MAX_COUNT}"])
        return n

    def _rate(self, rate: float | None) -> float:
        r = self.current.rate if rate is None else float(rate)
        if not (np.isfinite(r) and r >= 0):
            raise ValidationError([f"session {self.id}: rate {r} is not a finite number >= 0"])
        return r

    def _mutants(self, number: int, centre: np.ndarray, rate: float, count: int, parent: str,
                 check: Checker | None) -> tuple[list[Variant], np.random.Generator]:
        spec = self.spec
        rng = self.rng(number)
        settings = {"rate": rate, "count": count}

        locked = self.locked_mask

        def draw(n: int) -> np.ndarray:
            return ops.mutate(centre, spec.scale, spec.lower, spec.upper, rate=rate, rng=rng, count=n,
                              units=spec.group_index, sign=spec.sign, locked=locked)

        genes = draw(count)
        variants = [Variant(number, k + 1, genes[k], "mutate", (parent,), settings) for k in range(count)]
        self._verdicts(variants, check, lambda: draw(1)[0])
        return variants, rng

    def _verdicts(self, variants: list[Variant], check: Checker | None,
                  redraw: Callable[[], np.ndarray] | None) -> None:
        """Check variants; with ``resample``, redraw those that fail (up to max_resamples each, a batch of dry
        runs a round); ResamplesExhausted, and no generation, if any still fails then."""
        if check is None:
            return
        for v, verdict in zip(variants, check([v.genes for v in variants])):
            v.verdict = verdict
        if redraw is None or self.spec.on_violation != "resample":
            return
        for _ in range(self.spec.max_resamples):
            bad = [v for v in variants if v.verdict is not None and not v.verdict.ok]
            if not bad:
                return
            for v in bad:
                v.genes = redraw()
                v.resamples += 1
            for v, verdict in zip(bad, check([v.genes for v in bad])):
                v.verdict = verdict
        bad = [v for v in variants if v.verdict is not None and not v.verdict.ok]
        if bad:
            why = "; ".join(f"{v.id}: {v.verdict.error[:80] or ', '.join(v.verdict.broken)}"
                            for v in bad[:4] if v.verdict is not None)
            raise ResamplesExhausted(
                f"session {self.id}: {len(bad)} of {len(variants)} variants still fail after "
                f"{self.spec.max_resamples} resamples each (on_violation: resample), so no generation was made: "
                f"{why}{' ...' if len(bad) > 4 else ''}; lower the rate, relax the constraints or raise "
                f"max_resamples", metadata={"failing": str(len(bad)), "variants": str(len(variants))})

    def _add(self, gen: Generation, check: Checker | None) -> Generation:
        if check is not None and gen.origin.verdict is None:
            gen.origin.verdict = check([gen.origin.genes])[0]
        self.generations.append(gen)
        self.head = gen.number
        return gen

    def start(self, *, rate: float = DEFAULT_RATE, count: int | None = None,
              check: Checker | None = None) -> Generation:
        """Generation 0: the starting values at the origin and ``count`` mutants around them."""
        if self.generations:
            raise ValidationError([f"session {self.id}: already started"])
        problems = self.spec.check_mirrored(self.start_genes())
        if problems:
            raise ValidationError([f"session {self.id}: the starting values are not mirrored: {p}" for p in problems])
        if not (np.isfinite(rate) and rate >= 0):
            raise ValidationError([f"session {self.id}: rate {rate} is not a finite number >= 0"])
        n = self._count(count)
        centre = np.clip(self.start_genes(), self.spec.lower, self.spec.upper)
        origin = Variant(0, 0, centre, "start", (), {"rate": rate, "count": n})
        variants, _ = self._mutants(0, centre, rate, n, origin.id, check)
        return self._add(Generation(0, -1, "start", {"rate": rate, "count": n}, origin, variants,
                                    np.zeros(self.spec.size), rate), check)

    def mutate(self, *, rate: float | None = None, count: int | None = None,
               check: Checker | None = None) -> Generation:
        """A new generation of mutants around the head's origin, at ``rate`` (kept for later generations)."""
        head = self.current
        r, n = self._rate(rate), self._count(count)
        number = len(self.generations)
        settings = {"rate": r, "count": n}
        origin = Variant(number, 0, head.origin.genes.copy(), "mutate", (head.origin.id,), settings,
                         verdict=head.origin.verdict)
        variants, _ = self._mutants(number, origin.genes, r, n, origin.id, check)
        return self._add(Generation(number, head.number, "mutate", settings, origin, variants,
                                    head.direction.copy(), r), check)

    def steer(self, ranks: Sequence[tuple[int, float]], *, momentum: float | None = None, rate: float | None = None,
              count: int | None = None, check: Checker | None = None,
              guard: Checker | None = None) -> Generation:
        """Rank the head generation and move on: V_dir = B V_dir + sum A_i (V_mut_i - V_state).

        ``ranks`` pairs a variant number of the head generation with its A_i
        (> 0 liked, < 0 disliked).  The next generation is centred on
        clip(V_state + V_dir), with ``count`` mutants around it.  Locked genes take
        no step (their V_dir is 0).

        With ``guard`` (the workbench passes it when the spec has constraints) the
        steered origin is checked by a dry run and, while it fails, backs off along
        the direction: clip(V_state + f V_dir) for f = 1, 1/2, 1/4, ... (MAX_BACKOFFS
        halvings); V_dir becomes f V_dir.  If none passes the origin stays at V_state
        and the settings say so (``backoff`` 0, ``backoff_passed`` false).
        """
        head = self.current
        if not ranks:
            raise ValidationError([f"session {self.id}: rank at least one variant"])
        problems = []
        for number, weight in ranks:
            if not 1 <= number <= len(head.variants):
                problems.append(f"session {self.id}: generation {head.number} has no variant {number} to rank "
                                f"(1..{len(head.variants)})")
            if not np.isfinite(weight) or weight == 0:
                problems.append(f"session {self.id}: variant {number}: weight {weight} is not a finite non-zero number")
        if len({n for n, _ in ranks}) != len(ranks):
            problems.append(f"session {self.id}: a variant is ranked twice")
        b = self.momentum if momentum is None else float(momentum)
        if not np.isfinite(b) or b < 0:
            problems.append(f"session {self.id}: momentum {b} is not a finite number >= 0")
        if problems:
            raise ValidationError(problems)
        r, n = self._rate(rate), self._count(count)
        number = len(self.generations)
        ranked = np.array([head.variants[k - 1].genes for k, _ in ranks])
        direction, centre = ops.steer(head.origin.genes, head.direction, ranked, [w for _, w in ranks], momentum=b,
                                      lower=self.spec.lower, upper=self.spec.upper)
        if self.locked:
            direction = direction.copy()
            direction[list(self.locked)] = 0.0
            centre = self._hold(centre, head.origin.genes)
        settings: dict[str, Any] = {"rate": r, "count": n, "momentum": b,
                                    "ranks": [{"variant": head.variants[k - 1].id, "weight": float(w)}
                                              for k, w in ranks]}
        verdict = None
        if guard is not None and self.spec.constraints:
            direction, centre, verdict, factor = self._back_off(head.origin.genes, direction, guard)
            settings["backoff"] = factor
            settings["backoff_passed"] = verdict.ok
        parents = (head.origin.id, *(head.variants[k - 1].id for k, _ in ranks))
        origin = Variant(number, 0, centre, "steer", parents, settings, verdict=verdict)
        variants, _ = self._mutants(number, centre, r, n, origin.id, check)
        return self._add(Generation(number, head.number, "steer", settings, origin, variants, direction, r), check)

    def _back_off(self, state: np.ndarray, direction: np.ndarray,
                  guard: Checker) -> tuple[np.ndarray, np.ndarray, Verdict, float]:
        """(V_dir, centre, its verdict, f) of the first f in 1, 1/2, ... whose centre passes the dry run; with
        none, f = 0 and the centre V_state.  The trial centres go in batches of dry runs: first f = 1 alone
        (it passes most often), then every halving at once."""
        lo, hi = self.spec.lower, self.spec.upper
        factors = [0.5 ** k for k in range(MAX_BACKOFFS + 1)]
        centres = [np.clip(state + f * direction, lo, hi) for f in factors]
        first = guard(centres[:1])[0]
        if first.ok:
            return direction, centres[0], first, 1.0
        for f, c, v in zip(factors[1:], centres[1:], guard(centres[1:])):
            if v.ok:
                return f * direction, c, v, f
        return np.zeros_like(direction), np.asarray(state, dtype=float).copy(), guard([state])[0], 0.0

    def select(self, ref: str | int, *, rate: float | None = None, count: int | None = None,
               check: Checker | None = None) -> Generation:
        """Make a variant (of any generation) the origin, with mutants around it; the direction starts anew."""
        head = self.current
        chosen = self.variant(ref)
        r, n = self._rate(rate), self._count(count)
        number = len(self.generations)
        settings = {"rate": r, "count": n, "variant": chosen.id}
        genes = self._hold(chosen.genes, head.origin.genes)
        same = np.array_equal(genes, chosen.genes)
        origin = Variant(number, 0, genes, "select", (chosen.id,), settings, verdict=chosen.verdict if same else None)
        variants, _ = self._mutants(number, origin.genes, r, n, origin.id, check)
        return self._add(Generation(number, head.number, "select", settings, origin, variants,
                                    np.zeros(self.spec.size), r), check)

    def mate(self, refs: Sequence[str | int], *, mode: str = "random", weights: Sequence[float] = (),
             by_gene: bool = False, count: int | None = None, check: Checker | None = None) -> Generation:
        """Children of two or more parents (any generations' variants), the first parent at the origin.

        ``mode`` "random": ``count`` children, each gene group (each gene with
        ``by_gene``; mirrored groups always whole) from one random parent.
        ``mode`` "average": one child, the average weighted by ``weights``
        (default equal).  The direction starts anew.
        """
        head = self.current
        parents = [self.variant(ref) for ref in refs]
        if len(parents) < 2:
            raise ValidationError([f"session {self.id}: mating needs two or more parents, not {len(parents)}"])
        number = len(self.generations)
        genes = np.array([p.genes for p in parents])
        ids = tuple(p.id for p in parents)
        if mode == "random":
            n = self._count(count)
            units = self._selection_units(by_gene)
            rng = self.rng(number)
            settings = {"mode": mode, "count": n, "by_gene": bool(by_gene), "parents": list(ids)}
            children = self._hold(ops.mate_select(genes, rng=rng, count=n, units=units), head.origin.genes)
            variants = [Variant(number, k + 1, children[k], "mate-random", ids, settings) for k in range(n)]
            self._verdicts(variants, check, lambda: self._hold(
                ops.mate_select(genes, rng=rng, count=1, units=units)[0], head.origin.genes))
        elif mode == "average":
            w = list(weights) if weights else [1.0] * len(parents)
            try:
                child = self._hold(ops.mate_average(genes, w), head.origin.genes)
            except ValueError as exc:
                raise ValidationError([f"session {self.id}: {str(exc).removeprefix('evolution: ')}"]) from exc
            settings = {"mode": mode, "weights": [float(x) for x in w], "parents": list(ids)}
            variants = [Variant(number, 1, child, "mate-average", ids, settings)]
            self._verdicts(variants, check, None)
        else:
            raise ValidationError([f"session {self.id}: mating mode {mode!r} is neither random nor average"])
        first = self._hold(parents[0].genes, head.origin.genes)
        origin = Variant(number, 0, first, f"mate-{mode}", (parents[0].id,), settings,
                         verdict=parents[0].verdict if np.array_equal(first, parents[0].genes) else None)
        shown = [origin, *parents[1:]]  # the other parents as they are
        return self._add(Generation(number, head.number, f"mate-{mode}", settings, origin, variants,
                                    np.zeros(self.spec.size), head.rate, parents=shown), check)

    def _selection_units(self, by_gene: bool) -> np.ndarray:
        if not by_gene:
            return self.spec.group_index
        out, units = [], {}
        for k, g in enumerate(self.spec.genes):
            key = f"group:{g.group}" if g.group and self.spec.groups.get(g.group) else f"gene:{k}"
            out.append(units.setdefault(key, len(units)))
        return np.array(out, dtype=np.int64)

    def undo(self, to: int | None = None) -> Generation:
        """Move the head back: to its parent, or to generation ``to``; nothing is forgotten."""
        head = self.current
        target = head.parent if to is None else int(to)
        if to is None and target < 0:
            raise ValidationError([f"session {self.id}: generation {head.number} is the start; nothing to undo"])
        gen = self.generation(target)
        self.head = gen.number
        return gen

    # -- serialization -------------------------------------------------------------
    def header(self) -> dict[str, Any]:
        """Everything but the generations, as plain data."""
        return {"id": self.id, "seed": self.seed, "spec": self.spec.to_dict(), "base": _jsonable(self.base),
                "base_revision": self.base_revision, "author": self.author, "check": self.check,
                "momentum": self.momentum, "created_at": self.created_at, "locked": self.locked_names,
                **({"pinned": _pinned_to_json(self.pinned)} if self.pinned else {})}

    @classmethod
    def from_header(cls, d: Mapping[str, Any], generations: Sequence[Mapping[str, Any]], head: int) -> Session:
        spec = spec_from_dict(d["spec"])
        base = {k: np.array(v["array"], dtype=float) if isinstance(v, dict) and "array" in v else v
                for k, v in d["base"].items()}
        session = cls(str(d["id"]), int(d["seed"]), spec, base, int(d["base_revision"]), str(d["author"]),
                      bool(d["check"]), float(d["momentum"]), float(d["created_at"]),
                      [Generation.from_dict(g) for g in generations], int(head),
                      pinned=_pinned_from_json(d.get("pinned", {})))
        session.locked = tuple(session.spec.resolve(list(d.get("locked", [])))) if d.get("locked") else ()
        return session


def _plain(value: Any) -> Any:
    """A verdict value as JSON can hold it: numbers, truth values, text, lists."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, (bool, int, float, str)):
        return value
    return str(value)


def _jsonable(values: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in values.items():
        if isinstance(v, np.ndarray):
            out[k] = {"array": v.tolist()}
        elif isinstance(v, (np.floating, np.integer, np.bool_)):
            out[k] = v.item()
        else:
            out[k] = v
    return out


def _pinned_to_json(values: Mapping[str, Any]) -> dict[str, Any]:
    """Pinned values as JSON: blobs as their media type and base64 bytes, the rest as :func:`_jsonable`."""
    import base64

    from loom import Blob

    out = {}
    for k, v in values.items():
        if isinstance(v, Blob):
            out[k] = {"blob": v.media_type, "base64": base64.b64encode(v.data).decode("ascii")}
        else:
            out.update(_jsonable({k: v}))
    return out


def _pinned_from_json(data: Mapping[str, Any]) -> dict[str, Any]:
    import base64

    from loom import Blob

    out: dict[str, Any] = {}
    for k, v in data.items():
        if isinstance(v, dict) and "blob" in v:
            out[k] = Blob(str(v["blob"]), base64.b64decode(v["base64"]))
        elif isinstance(v, dict) and "array" in v:
            out[k] = np.array(v["array"], dtype=float)
        else:
            out[k] = v
    return out
