"""The solver engine: validate a change set, propagate it, commit one revision.

The engine owns the project's state (the value of every parameter) and its
journal.  A propagation

1. validates the change set whole — every path a free input, each value of the
   right type, converted from its unit, inside bounds, choices and shape — and
   rejects it whole, naming every bad entry;
2. evaluates only the downstream closure of the change, pruned by the models'
   declared dependencies, stage by stage in dependency order; independent models
   of a stage run concurrently, and a model whose inputs did not change is not
   called;
3. iterates each coupled loop (a strongly connected part of the model graph) by
   nonlinear Gauss–Seidel, optionally with Aitken's dynamic relaxation, to the
   project's tolerance within its iteration limit;
4. commits every changed value as one revision, or — if any model failed or any
   loop did not converge — commits nothing and leaves the state exactly as it was.

Work happens on an overlay of the state; the state itself changes only after the
journal has durably recorded the revision.  Commits are serialized; dry runs read
a snapshot and never take the commit lock.

Residuals are measured per coupled value as ``|x_k - x_{k-1}| / max(|x_k|, 1)``:
relative for values above one, absolute below, so a value converging to zero does
not stall a loop.  The residual of a sweep is the largest of them.
"""

from __future__ import annotations

import logging
import threading
import time
import types
from collections import ChainMap
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from . import _telemetry
from ._exceptions import (ConflictError, ConvergenceError, DrivenValueError, IncompatibleModel, JournalError,
                          LoomError, ModelError, NotFoundError, ValidationError)
from .evaluation import ModelClient, check_reply
from .events import (Change, Committed, Event, Failed, LoopIteration, ModelFinished, ModelStarted, Outcome,
                     ValueChange)
from .journal import ChangeEntry, Journal, ModelStamp, ValueChangeEntry
from .paths import split_path as _split
from .project import BoundProject, bind
from .types import Interface, ParameterSpec, ValueType
from .units import UnitError, conversion, parse_quantity
from .values import accepts, check_value, kind_word, normalize, same, type_of

log = logging.getLogger("loom.solver")

#: Smallest Aitken relaxation factor used (the largest is the project's max_relaxation).
MIN_RELAXATION = 0.05
Emit = Callable[[Event], None]


def _noop(_event: Event) -> None:
    return None


class Engine:
    """The state and the propagation of one bound project."""

    def __init__(self, project: BoundProject, clients: Mapping[str, ModelClient], journal: Journal,
                 *, workers: int = 8) -> None:
        self.clients = dict(clients)
        self.journal = journal
        self._commit_lock = threading.Lock()
        self._changed = threading.Condition()
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="loom-eval")
        #: Why the engine refuses to propagate (a model came back with an interface the project cannot bind).
        self.refusal: LoomError | None = None
        self._bind(project)
        #: The committed (head, state), published as one pair: readers and dry runs take it without a lock,
        #: and a commit replaces it whole, after the journal has the revision.  The dict is never changed.
        self._current: tuple[int, Mapping[str, Any]] = (journal.head(), {})
        self._load_state()

    def _bind(self, project: BoundProject) -> None:
        """Everything derived from the bound project, computed once: it is on the path of every propagation."""
        self.project = project
        self.settings = project.project.settings
        self._free = set(project.free_inputs)
        self._driven = {c.target for c in project.connections}
        self._conns_from: dict[str, list] = {}
        for conn in project.connections:
            for model in {_split(s)[0] for s in conn.sources}:
                self._conns_from.setdefault(model, []).append(conn)
        self._loops = [tuple(lp) for lp in project.graph.loops()]
        #: (model, loop) -> an evaluation span's name and the attributes shared by all of them (tracing on).
        self._evaluate_spans: dict[tuple[str, str], tuple[str, Mapping[str, Any]]] = {}
        #: model -> input -> whether some output depends on it: decides whether a changed input dirties a model.
        self._needs = {m: {s.name: bool(i.outputs_affected_by([s.name])) for s in i.inputs}
                       for m, i in project.interfaces.items()}
        self._outputs = {f"{m}.{o.name}" for m, i in project.interfaces.items() for o in i.outputs}
        #: Memos of the downstream closure and the schedule, keyed by what they were asked for.
        self._plans: dict[frozenset[str], list[list[tuple[str, ...]]]] = {}
        self._plans_lock = threading.Lock()

    # -- which models produced the state ---------------------------------------------
    def stamps(self) -> dict[str, ModelStamp]:
        """Each model's version and interface fingerprint as the project is bound now."""
        return {m: ModelStamp(i.version, i.fingerprint) for m, i in self.project.interfaces.items()}

    def drift(self) -> list[str]:
        """How the bound models differ from those the journal says produced its values, e.g. "cost 1 → 2"."""
        recorded = self.journal.models() if self.head else {}
        out = []
        for model, interface in self.project.interfaces.items():
            stamp = recorded.get(model)
            if stamp is None:
                continue  # never evaluated yet: the initial solve covers it
            if stamp.version != interface.version:
                out.append(f"{model} {stamp.version} → {interface.version}")
            elif stamp.fingerprint and stamp.fingerprint != interface.fingerprint:
                out.append(f"{model} interface changed")
        return out

    def rebind(self, project: BoundProject) -> None:
        """Take a project bound to new interfaces (a model restarted as a new version); the state keeps every
        value whose parameter still exists.  Clears a refusal."""
        with self._commit_lock:
            self._bind(project)
            self.refusal = None
            self._load_state()

    def model_changed(self, name: str, interface: Interface) -> Outcome | None:
        """Model ``name`` came back (its host restarted) describing ``interface``.

        The same interface: nothing to do.  One the project still binds: re-bind, then
        re-solve from the head's free inputs as a new revision ("re-solve: cost 1 → 2").
        One it cannot bind: :class:`IncompatibleModel` naming the model, its address and
        what changed, and every propagation fails with it until the model comes back right.
        """
        bound = self.project.interfaces[name]
        if interface.fingerprint == bound.fingerprint and self.refusal is None:
            return None
        what = interface_changes(bound, interface)
        try:
            project = bind(self.project.project, {**self.project.interfaces, name: interface})
        except LoomError as exc:
            error = IncompatibleModel.of(name, self._address(name), what, exc.message)
            self.refuse(error)
            raise error from exc
        self.rebind(project)
        if interface.fingerprint == bound.fingerprint:
            return None  # it came back as it was bound before the refusal
        return self.resolve(message=f"re-solve: {name} {what}")

    def _address(self, name: str) -> str:
        return getattr(self.clients.get(name), "address", "in-process")

    def catch_up(self) -> list[Outcome]:
        """Bring the journal up to the models, at start: solve what has no value yet (a new journal, a new
        model), then re-solve if a model's version or interface differs from what produced the journal."""
        done = []
        if self.needs_initial_solve():
            done.append(self.initial_solve())
        drift = self.drift()
        if drift:
            done.append(self.resolve(message=f"re-solve: {', '.join(drift)}"))
        return done

    def refuse(self, error: LoomError) -> None:
        """Fail every propagation with ``error`` until :meth:`rebind` (a model the project cannot bind)."""
        self.refusal = error

    @property
    def head(self) -> int:
        """The newest committed revision."""
        return self._current[0]

    @property
    def loops(self) -> list[tuple[str, ...]]:
        """The coupled loops, each in the order a sweep evaluates its models."""
        return list(self._loops)

    @property
    def state(self) -> Mapping[str, Any]:
        """Every parameter's committed value (read-only; replaced whole by each commit)."""
        return self._current[1]

    # -- state -------------------------------------------------------------------
    def _specs(self) -> Iterable[tuple[str, ParameterSpec]]:
        for model, interface in self.project.interfaces.items():
            for spec in interface.parameters:
                yield f"{model}.{spec.name}", spec

    def _load_state(self) -> None:
        recorded = self.journal.state() if self.head else {}
        #: Inputs at their defaults that no revision has recorded yet; the next commit records them,
        #: so that every revision's state is complete.
        self._unrecorded: set[str] = set()
        state: dict[str, Any] = {}
        for path, spec in self._specs():
            if path in recorded:
                state[path] = recorded[path]
            elif spec.is_input:
                state[path] = spec.default
                self._unrecorded.add(path)
        self._current = (self.head, state)

    def state_at(self, revision: int, *, paths: Iterable[str] | None = None, blob_data: bool = True) -> dict[str, Any]:
        """Every parameter's value at ``revision`` (or those of ``paths``); 0 is every input at its default.

        Without ``blob_data`` blobs carry their hash and size only: what comparing needs, and
        all a journal keeps of blobs it pruned.
        """
        head, state = self._current
        if revision < 0 or revision > head:
            raise NotFoundError(f"revision {revision}: no such revision (the head is {head})")
        wanted = None if paths is None else set(paths)
        if revision == head:
            return {p: v for p, v in state.items() if wanted is None or p in wanted}
        at = {p: s.default for p, s in self._specs() if s.is_input and (wanted is None or p in wanted)}
        if revision:
            at.update(self.journal.state(revision, paths=wanted, blob_data=blob_data))
        return at

    def needs_initial_solve(self) -> bool:
        """Whether some output has no value yet (a new journal, or a model added to the project)."""
        return any(path not in self.state for path, spec in self._specs() if not spec.is_input)

    def initial_solve(self, emit: Emit = _noop) -> Outcome:
        """Evaluate every model whose outputs are missing, and what follows; commit it as a revision."""
        missing = {_split(p)[0] for p, s in self._specs() if not s.is_input and p not in self.state}
        seeds = [f"{m}.{s.name}" for m in missing for s in self.project.interfaces[m].inputs]
        return self._run({}, seeds=seeds, force=missing, dry_run=False, base_revision=None,
                         author="loom", message="initial solve", emit=emit)

    def resolve(self, *, author: str = "loom", message: str = "re-solve", base_revision: int | None = None,
                emit: Emit = _noop) -> Outcome:
        """Evaluate every model again from the head's free inputs; commit what differs as a new revision.

        For a model whose formula changed under the same journal (a new version, an
        interface that still binds): the journal's values were computed by the old one.
        """
        everything = set(self.project.interfaces)
        seeds = [f"{m}.{s.name}" for m in everything for s in self.project.interfaces[m].inputs]
        return self._run({}, seeds=seeds, force=everything, dry_run=False, base_revision=base_revision,
                         author=author, message=message, emit=emit, record_models=True)

    def values(self, paths: Iterable[str] = (), *, revision: int | None = None) -> tuple[int, dict[str, Any]]:
        """(revision, {path: value}) for ``paths`` (a bare model name means all its parameters).

        At the head when ``revision`` is None; revision 0 is every input's default.
        """
        wanted = self._resolve_paths(paths)
        head, state = self._current  # one pair: the values and the revision they belong to
        if revision is not None and revision != head:
            state = self.state_at(revision, paths=wanted)
        else:
            revision = head
        return revision, {p: state[p] for p in wanted if p in state}

    def diff(self, a: int, b: int) -> list[ValueChange]:
        """Every value that differs between revisions ``a`` and ``b``, sorted by path; 0 is the defaults."""
        old, new = self.state_at(a, blob_data=False), self.state_at(b, blob_data=False)
        return [ValueChange(p, old.get(p), new[p], self._unit(p)) for p in sorted(new)
                if p not in old or not same(old[p], new[p])]

    def _resolve_paths(self, paths: Iterable[str]) -> list[str]:
        paths = list(paths)
        all_paths = [p for p, _ in self._specs()]
        if not paths:
            return sorted(all_paths)
        known = set(all_paths)
        out: list[str] = []
        problems: list[str] = []
        for p in paths:
            if p in known:
                out.append(p)
            elif p in self.project.interfaces:
                out.extend(f"{p}.{s.name}" for s in self.project.interfaces[p].parameters)
            else:
                problems.append(self._unknown(p))
        if problems:
            raise NotFoundError("; ".join(problems))
        return sorted(set(out))

    def _unknown(self, path: str) -> str:
        model, param = _split(path)
        if model not in self.project.interfaces:
            return f"{path}: no model named {model!r} (the project has {', '.join(sorted(self.project.interfaces))})"
        return f"{path}: model {model} has no parameter {param!r}"

    # -- validation --------------------------------------------------------------
    def validate(self, changes: Iterable[Change] | Mapping[str, Any]) -> dict[str, Any]:
        """The change set as {path: value in the parameter's unit}; raises naming every bad entry.

        A mapping is {path: value in the parameter's own unit}.
        """
        return self._validate(changes)[0]

    def _validate(self, changes: Iterable[Change] | Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, str]]:
        """:meth:`validate`'s values, and each scalar entry given in another unit than its parameter's as its
        author wrote it ("45 ft"), for the journal."""
        if isinstance(changes, Mapping):
            changes = [Change(p, v) for p, v in changes.items()]
        unknown: list[str] = []
        problems: list[str] = []
        result: dict[str, Any] = {}
        typed: dict[str, str] = {}
        seen: set[str] = set()
        for change in changes:
            path = change.path
            if path in seen:
                problems.append(f"{path}: set twice in one change set")
                continue
            seen.add(path)
            model, param = _split(path)
            interface = self.project.interfaces.get(model)
            if interface is None or param not in interface:
                unknown.append(self._unknown(path))
                continue
            spec = interface[param]
            if not spec.is_input:
                problems.append(f"{path}: is an output of {model}; only free inputs can be set")
                continue
            if path in self._driven:
                src = next(c for c in self.project.connections if c.target == path)
                problems.append(f"{path}: is driven by the connection from {', '.join(src.sources)} "
                                f"(line {src.line}); set a free input instead")
                continue
            problem, value, as_typed = self._convert(path, spec, change)
            if problem:
                problems.append(problem)
                continue
            bad = check_value(spec, value, path=path)
            if bad:
                problems.extend(bad)
                continue
            result[path] = value
            if as_typed:
                typed[path] = as_typed
        if unknown:
            raise NotFoundError("; ".join(unknown + problems), metadata={
                f"problem_{i}": p for i, p in enumerate(unknown + problems)})
        if problems:
            raise ValidationError(problems)
        return result, typed

    @staticmethod
    def _convert(path: str, spec: ParameterSpec, change: Change) -> tuple[str, Any, str]:
        """(problem, value in the parameter's unit, the entry as typed if in another unit); problem "" if none."""
        if change.value is None:
            return f"{path}: no value given", None, ""
        kind = type_of(change.value)
        if kind is ValueType.TEXT and spec.type in (ValueType.REAL, ValueType.INTEGER) and not change.unit:
            try:  # "4.5 mm" sent as text: a number with its unit
                magnitude, unit = parse_quantity(change.value)
                change, kind = Change(path, magnitude, unit), ValueType.REAL
            except UnitError as exc:
                if not exc.message.startswith("cannot read"):  # "3 mmm", "3 m**99": a number, but the unit is wrong
                    return f"{path}: {exc.message}", None, ""
        if not accepts(spec, kind):
            got = kind_word(kind) if kind is not None else type(change.value).__name__
            return f"{path}: expected {kind_word(spec.type)}, got {got}", None, ""
        numeric = {ValueType.REAL, ValueType.INTEGER}
        raw = change.value
        as_typed = ""
        if change.unit and (spec.type in numeric or spec.type is ValueType.ARRAY):
            try:
                raw = conversion(change.unit, spec.unit).apply(np.asarray(raw, dtype=float))
            except UnitError as exc:
                return f"{path}: {exc.message}", None, ""
            if spec.type is not ValueType.ARRAY:
                if change.unit != spec.unit:
                    as_typed = f"{change.value:g} {change.unit}"
                raw = float(raw)
                if spec.type is ValueType.INTEGER and abs(raw - round(raw)) < 1e-9:
                    raw = round(raw)
        elif change.unit:
            return f"{path}: a {spec.type.name.lower()} takes no unit, got {change.unit!r}", None, ""
        try:
            return "", normalize(spec, raw), as_typed
        except (TypeError, ValueError) as exc:
            return f"{path}: {exc}", None, ""

    # -- propagation -------------------------------------------------------------
    def propagate(self, changes: Iterable[Change] | Mapping[str, Any], *, dry_run: bool = False, base_revision: int | None = None,
                  author: str = "", message: str = "", emit: Emit = _noop, outputs: Iterable[str] = ()) -> Outcome:
        """Validate and propagate a change set; see the module docstring.

        ``outputs`` (dry runs only) restricts the work to what those outputs need.
        """
        values, typed = self._validate(changes)
        wanted = self.needed(outputs, dry_run=dry_run)
        return self._run(values, seeds=list(values), force=set(), dry_run=dry_run, base_revision=base_revision,
                         author=author, message=message, emit=emit, wanted=wanted, typed=typed)

    def apply(self, values: Mapping[str, Any], *, dry_run: bool = False, base_revision: int | None = None,
              author: str = "", message: str = "", emit: Emit = _noop) -> Outcome:
        """Propagate already validated values ({free input path: value in its unit})."""
        return self._run(dict(values), seeds=list(values), force=set(), dry_run=dry_run,
                         base_revision=base_revision, author=author, message=message, emit=emit)

    def revert(self, revision: int, *, author: str = "", base_revision: int | None = None,
               emit: Emit = _noop) -> Outcome:
        """Set every free input back to its value at ``revision`` (0: the defaults) by one propagation.

        The models may have tightened their specs since: a past value they refuse
        now fails the revert whole (ValidationError naming each), and nothing changes.
        """
        past = self.state_at(revision, paths=self.project.free_inputs)
        target = {p: past[p] for p in self.project.free_inputs if p in past}
        problems = [problem for p, v in target.items() for problem in check_value(self.spec(p), v, path=p)]
        if problems:
            raise ValidationError([f"cannot revert to revision {revision}: {p}" for p in problems])
        return self.apply(target, author=author, message=f"revert to revision {revision}",
                          base_revision=base_revision, emit=emit)

    def needed(self, outputs: Iterable[str], *, dry_run: bool) -> dict[str, frozenset[str] | None] | None:
        """{model: the outputs it must compute (None: all)} for ``outputs``; None when every output is needed.

        Walks back from each asked-for output through the inputs it depends on and the
        connections that drive them.  A model absent from the map is not needed.
        Members of a coupled loop compute everything when any of them is needed.
        """
        asked = list(outputs)
        if not asked:
            return None
        if not dry_run:
            raise ValidationError(["outputs: a commit computes every output; name outputs for dry runs only"])
        problems = [self._unknown(p) if _split(p)[0] not in self.project.interfaces
                    or _split(p)[1] not in self.project.interfaces[_split(p)[0]] else f"{p}: is an input, not an output"
                    for p in asked if p not in self._outputs]
        if problems:
            raise NotFoundError("; ".join(problems))
        driven = {c.target: c for c in self.project.connections}
        seen: set[str] = set()
        stack = asked
        while stack:
            path = stack.pop()
            if path in seen:
                continue
            seen.add(path)
            model, param = _split(path)
            for name in self.project.interfaces[model].depends_on(param):
                conn = driven.get(f"{model}.{name}")
                if conn is not None:
                    stack.extend(conn.sources)
        wanted: dict[str, frozenset[str] | None] = {}
        for path in seen:
            model, param = _split(path)
            wanted[model] = frozenset((wanted.get(model) or frozenset()) | {param})
        for loop in self._loops:
            if any(m in wanted for m in loop):
                wanted.update({m: None for m in loop})
        return wanted

    def _run(self, values: dict[str, Any], *, seeds: list[str], force: set[str], dry_run: bool,
             base_revision: int | None, author: str, message: str, emit: Emit,
             wanted: dict[str, frozenset[str] | None] | None = None, record_models: bool = False,
             typed: Mapping[str, str] | None = None) -> Outcome:
        if self.refusal is not None:
            emit(Failed(self.refusal))
            raise self.refusal
        if dry_run:  # against the committed pair of the moment; never waits for a commit in progress
            head, state = self._current
            self._check_base(base_revision, head)
            return self._propagate(state, head, values, seeds, force, True, author, message, emit, wanted)
        with self._commit_lock:
            head, state = self._current
            self._check_base(base_revision, head)
            return self._propagate(state, head, values, seeds, force, False, author, message, emit,
                                   record_models=record_models, typed=typed)

    @staticmethod
    def _check_base(base_revision: int | None, head: int) -> None:
        if base_revision is not None and base_revision != head:
            raise ConflictError(f"base revision {base_revision} is stale: the head is revision {head}",
                                metadata={"base_revision": str(base_revision), "head_revision": str(head)})

    def _propagate(self, state: Mapping[str, Any], head: int, values: dict[str, Any], seeds: list[str],
                   force: set[str], dry_run: bool, author: str, message: str, emit: Emit,
                   wanted: dict[str, frozenset[str] | None] | None = None, record_models: bool = False,
                   typed: Mapping[str, str] | None = None) -> Outcome:
        tracer = _telemetry.TRACER
        if tracer is None:  # tracing off: not one span call on the way
            return self._propagate_run(state, head, values, seeds, force, dry_run, author, message, emit, wanted,
                                       record_models, typed, None)
        with tracer.start_span("loom.propagate", attributes={
                "loom.base_revision": head, "loom.dry_run": dry_run, "loom.changes": len(values),
                "loom.inputs": sorted(values)[:32], "loom.message": message}) as span:
            outcome = self._propagate_run(state, head, values, seeds, force, dry_run, author, message, emit, wanted,
                                          record_models, typed, span)
            span.set_attribute("loom.revision", outcome.revision)
            span.set_attribute("loom.evaluated", outcome.evaluated)
            span.set_attribute("loom.changed_values", len(outcome.changes))
            return outcome

    def _propagate_run(self, state: Mapping[str, Any], head: int, values: dict[str, Any], seeds: list[str],
                       force: set[str], dry_run: bool, author: str, message: str, emit: Emit,
                       wanted: dict[str, frozenset[str] | None] | None, record_models: bool,
                       typed: Mapping[str, str] | None, span: Any) -> Outcome:
        started = time.perf_counter()
        run = _Run(self, state, emit, wanted, started=started, span=span)
        for path, value in values.items():
            run.set(path, value)
        run.dirty.update(force)
        try:
            for stage in self._plan(seeds, force):
                units = [u for u in stage if any(m in run.dirty for m in u)]
                if len(units) > 1:
                    futures = [self._pool.submit(run.unit, u) for u in units]
                    errors = [f.exception() for f in futures]
                    first = next((e for e in errors if e is not None), None)
                    if first is not None:
                        raise first
                else:
                    for u in units:
                        run.unit(u)
        except LoomError as exc:
            if span is not None:
                span.set_attribute("loom.failure", exc.reason)
            emit(_failed(exc))
            raise
        except Exception as exc:  # a bug in the engine or a client: never half-apply, say what broke
            log.exception("propagation failed")
            err = LoomError(f"propagation failed: {type(exc).__name__}: {exc}")
            emit(_failed(err))
            raise err from exc
        changes = sorted(((p, state.get(p), v) for p, v in run.overlay.items()
                          if (p not in state or not same(state[p], v)) and run.reports(p)), key=lambda c: c[0])
        revision = head
        # A re-solve is recorded even when every value came out the same: the models that produced them changed.
        if (changes or record_models) and not dry_run:
            pending = sorted(self._unrecorded - {p for p, _, _ in changes})
            changes = sorted(changes + [(p, None, state[p]) for p in pending], key=lambda c: c[0])
            try:
                record = self.journal.commit(
                    changes=[ValueChangeEntry(p, old, new, self._unit(p), self._type(p)) for p, old, new in changes],
                    change_set=[ChangeEntry(p, v, self._unit(p), self._type(p), (typed or {}).get(p, ""))
                                for p, v in values.items()],
                    author=author, message=message, timings=dict(run.timings), starts=dict(run.starts),
                    base_revision=head,
                    models={m: ModelStamp(self.project.interfaces[m].version, self.project.interfaces[m].fingerprint)
                            for m in (self.project.interfaces if record_models else run.timings)})
            except LoomError as exc:
                emit(_failed(exc))
                raise
            except Exception as exc:  # the disk, not the change set: nothing was committed
                log.exception("journal commit failed")
                err = JournalError(f"the journal could not record the revision: {type(exc).__name__}: {exc}")
                emit(_failed(err))
                raise err from exc
            revision = record.revision
            self._unrecorded.clear()
            with self._changed:
                self._current = (revision, {**state, **run.overlay})
                self._changed.notify_all()
        seconds = time.perf_counter() - started
        result = [ValueChange(p, old, new, self._unit(p)) for p, old, new in changes]
        emit(Committed(revision=revision, dry_run=dry_run, changes=tuple(result), seconds=seconds,
                       evaluated_models=tuple(run.evaluated)))
        return Outcome(revision, dry_run, result, seconds, list(run.evaluated), dict(run.timings), message)

    #: How many distinct plans are remembered; change sets usually touch the same few inputs.
    PLAN_MEMO = 256

    def _plan(self, seeds: list[str], force: set[str]) -> list[list[tuple[str, ...]]]:
        """The stages to run for changed ``seeds`` (and ``force``d models), remembered per key."""
        key = frozenset(seeds) | frozenset(f"\0{m}" for m in force)
        plan = self._plans.get(key)
        if plan is None:
            plan = self.project.graph.schedule(self.project.graph.downstream(seeds) | force)
            with self._plans_lock:
                if len(self._plans) >= self.PLAN_MEMO:
                    self._plans.clear()
                self._plans[key] = plan
        return plan

    def driven_value(self, conn, value: Any) -> Any:  # noqa: ANN001
        """``value`` as the target's type, or DrivenValueError naming the connection if its spec refuses it."""
        target = self.project.spec(conn.target)
        source = f"driven by {', '.join(conn.sources)} on line {conn.line}"
        try:
            value = normalize(target, value)
        except (TypeError, ValueError) as exc:
            raise DrivenValueError(f"{conn.target}: {exc} ({source})",
                                   metadata={"target": conn.target, "line": str(conn.line)}) from exc
        problems = check_value(target, value, path=conn.target)
        if problems:
            raise DrivenValueError(f"{'; '.join(problems)} ({source})",
                                   metadata={"target": conn.target, "line": str(conn.line)})
        return value

    def _unit(self, path: str) -> str:
        model, param = _split(path)
        return self.project.interfaces[model][param].unit

    def _type(self, path: str) -> ValueType:
        model, param = _split(path)
        return self.project.interfaces[model][param].type

    def spec(self, path: str) -> ParameterSpec:
        """The spec of a "model.parameter" path; NotFoundError if the project has none."""
        return self.project.spec(path)

    # -- watching ----------------------------------------------------------------
    def wait_for_revision(self, after: int, timeout: float) -> int:
        """Block until the head passes ``after`` or ``timeout`` seconds pass; the head."""
        with self._changed:
            self._changed.wait_for(lambda: self.head > after, timeout=timeout)
            return self.head

    def close(self) -> None:
        """Finish what runs, then release the models' channels and the journal."""
        with self._commit_lock:
            self._pool.shutdown(wait=True, cancel_futures=True)
            for client in self.clients.values():
                client.close()
            self.journal.close()


def explain_unbindable(journal: Journal, interfaces: Mapping[str, Interface], addresses: Mapping[str, str],
                       error: LoomError) -> LoomError:
    """``error`` (the project does not bind) as :class:`IncompatibleModel` when a model changed since the journal
    recorded it: naming the model, its address and what changed.  ``error`` itself when none did."""
    recorded = journal.models() if journal.head() else {}
    paths = set(journal.state(blob_data=False)) if recorded else set()  # the names only: no blob bytes
    for model, interface in interfaces.items():
        stamp = recorded.get(model)
        if stamp is None or (stamp.fingerprint == interface.fingerprint and stamp.version == interface.version):
            continue
        before = {_split(p).name for p in paths if _split(p).model == model}
        after = {p.name for p in interface.parameters}
        parts = [f"removed {name}" for name in sorted(before - after)] + \
                [f"added {name}" for name in sorted(after - before)]
        version = f"{stamp.version} → {interface.version}" if stamp.version != interface.version else ""
        what = ": ".join(filter(None, [version, "; ".join(parts)])) or "interface changed"
        return IncompatibleModel.of(model, addresses.get(model, "?"), f"{what} since revision {stamp.revision}",
                                    error.message)
    return error


def interface_changes(old: Interface, new: Interface) -> str:
    """What differs between two interfaces of one model, in a few words: "1 → 2", "1 → 2: removed output mass"."""
    parts = []
    before, after = {p.name: p for p in old.parameters}, {p.name: p for p in new.parameters}
    for name in sorted(set(before) - set(after)):
        parts.append(f"removed {before[name].causality.name.lower()} {name}")
    for name in sorted(set(after) - set(before)):
        parts.append(f"added {after[name].causality.name.lower()} {name}")
    for name in sorted(set(before) & set(after)):
        a, b = before[name], after[name]
        if a.causality != b.causality:
            parts.append(f"{name} is now an {b.causality.name.lower()}")
        if a.type != b.type:
            parts.append(f"{name} {kind_word(a.type)} → {kind_word(b.type)}")
        if a.unit != b.unit:
            parts.append(f"{name} in {a.unit or 'no unit'} → {b.unit or 'no unit'}")
        if (a.minimum, a.maximum, a.shape, a.choices) != (b.minimum, b.maximum, b.shape, b.choices):
            parts.append(f"{name} bounds changed")
    detail = "; ".join(parts)
    if old.version != new.version:
        return f"{old.version} → {new.version}" + (f": {detail}" if detail else "")
    return detail or "interface changed"


def _failed(exc: LoomError) -> Failed:
    return Failed(exc)


class _Run:
    """One propagation's working state: an overlay over the engine's state."""

    def __init__(self, engine: Engine, state: dict[str, Any], emit: Emit,
                 wanted: dict[str, frozenset[str] | None] | None = None, *, started: float = 0.0,
                 span: Any = None) -> None:
        self.engine = engine
        #: When the propagation started (perf_counter), and model -> seconds from then to its first evaluation.
        self.started = started or time.perf_counter()
        self.starts: dict[str, float] = {}
        #: The propagation's span when tracing is on (None: off): the parent of every evaluation's span, on
        #: whichever thread of the pool it runs.
        self.span = span
        self.loop_of: dict[str, str] = {}
        #: {model: outputs to compute (None: all)}, or None for everything; see Engine.needed.
        self.wanted = wanted
        self.overlay: dict[str, Any] = {}
        self.view = ChainMap(self.overlay, state)
        self.emit = emit
        self.dirty: set[str] = set()
        self.evaluated: list[str] = []
        self.timings: dict[str, tuple[float, int]] = {}
        self._lock = threading.Lock()
        self._needs = engine._needs

    def set(self, path: str, value: Any) -> bool:
        """Write ``value`` if it differs; mark the model dirty if an output depends on it."""
        old = self.view.get(path)
        if old is not None and same(old, value):
            return False
        self.overlay[path] = value
        model, param = _split(path)
        if self._needs.get(model, {}).get(param):
            self.dirty.add(model)
        return True

    def reports(self, path: str) -> bool:
        """Whether a changed ``path`` belongs in the result: always, unless only some outputs were asked for."""
        if self.wanted is None:
            return True
        model, param = _split(path)
        if model not in self.wanted:
            return path in self.engine._free
        outs = self.wanted[model]
        return outs is None or param in outs or self.engine.project.interfaces[model][param].is_input

    def unit(self, models: tuple[str, ...]) -> None:
        if not self.engine.project.graph.is_loop(models):
            if models[0] in self.dirty and (self.wanted is None or models[0] in self.wanted):
                self.evaluate(models[0], 0)
            return
        if self.span is not None:
            self.loop_of.update({m: " -> ".join(models) for m in models})
        if self.wanted is None or any(m in self.wanted for m in models):
            self.loop(models)

    def evaluate(self, model: str, iteration: int) -> None:
        engine = self.engine
        interface = engine.project.interfaces[model]
        inputs = {s.name: self.view[f"{model}.{s.name}"] for s in interface.inputs}
        with self._lock:
            self.dirty.discard(model)
        self.emit(ModelStarted(model, iteration))
        t0 = time.perf_counter()
        asked = self.wanted.get(model) if self.wanted is not None else None
        if self.span is None:
            reply = self._call(model, inputs, asked)
        else:
            key = (model, self.loop_of.get(model, ""))
            named = engine._evaluate_spans.get(key)
            if named is None:
                named = engine._evaluate_spans[key] = (f"loom.evaluate {model}", types.MappingProxyType(
                    {"loom.model": model, "loom.loop": key[1], "loom.cache_hit": False,
                     "loom.address": engine._address(model)}))
            with _telemetry.TRACER.start_span(named[0], parent=self.span, kind="client",
                                              attributes={"loom.iteration": iteration}, fixed=named[1]):
                reply = self._call(model, inputs, asked)
        # Whoever wrote the host, its reply is checked against the interface the project bound.
        outputs = check_reply(interface, reply, who=model, wanted=asked or ())
        seconds = time.perf_counter() - t0
        changed: list[str] = []
        with self._lock:
            for name, value in outputs.items():
                if self.set(f"{model}.{name}", value):
                    changed.append(name)
            for conn in engine._conns_from.get(model, ()):
                if any(s not in self.view for s in conn.sources):
                    continue  # computed when its last source's model has run
                try:
                    value = conn.compute(self.view)
                except (ArithmeticError, ValueError, TypeError) as exc:
                    raise ModelError(model, f"connection to {conn.target} (line {conn.line}) failed: {exc}") from exc
                self.set(conn.target, self.engine.driven_value(conn, value))
            spent, count = self.timings.get(model, (0.0, 0))
            self.timings[model] = (spent + seconds, count + 1)
            self.starts.setdefault(model, t0 - self.started)
            self.evaluated.append(model)
        self.emit(ModelFinished(model, seconds, iteration,
                                tuple((f"{model}.{n}", outputs[n], interface[n].unit) for n in changed)))

    def _call(self, model: str, inputs: dict[str, Any], asked: frozenset[str] | None) -> Mapping[str, Any]:
        engine = self.engine
        try:
            return engine.clients[model].evaluate(inputs, timeout=engine.settings.model_timeout,
                                                  outputs=sorted(asked) if asked else ())
        except ModelError:
            raise
        except LoomError as exc:  # e.g. the host rejected inputs: still this model's failure
            raise ModelError(model, exc.message, metadata=exc.metadata) from exc

    def _coupled(self, models: tuple[str, ...]) -> list[str]:
        members = set(models)
        return sorted(c.target for c in self.engine.project.connections
                      if _split(c.target)[0] in members and any(_split(s)[0] in members for s in c.sources))

    def _numeric(self, paths: list[str]) -> tuple[list[str], list[str]]:
        """Coupled paths split into relaxable numbers (floats, arrays) and the rest."""
        nums = [p for p in paths if isinstance(self.view.get(p), (float, np.ndarray))]
        return nums, [p for p in paths if p not in nums]

    def _vector(self, paths: list[str]) -> np.ndarray:
        parts = [np.ravel(np.asarray(self.view[p], dtype=float)) for p in paths]
        return np.concatenate(parts) if parts else np.zeros(0)

    def _write_vector(self, paths: list[str], vector: np.ndarray) -> None:
        with self._lock:  # the same lock as evaluate's writes: other units of the stage may be writing too
            self._write_vector_locked(paths, vector)

    def _write_vector_locked(self, paths: list[str], vector: np.ndarray) -> None:
        at = 0
        for p in paths:
            value = self.view[p]
            if isinstance(value, np.ndarray):
                self.set(p, vector[at:at + value.size].reshape(value.shape).copy())
                at += value.size
            else:
                self.set(p, float(vector[at]))
                at += 1

    def loop(self, models: tuple[str, ...]) -> None:
        """Nonlinear Gauss–Seidel over ``models`` with optional Aitken relaxation."""
        settings = self.engine.settings
        numbers, others = self._numeric(self._coupled(models))
        x_prev = self._vector(numbers)
        o_prev = {p: self.view.get(p) for p in others}
        omega, r_prev = 1.0, None
        residual = float("inf")
        for iteration in range(1, settings.max_iterations + 1):
            for m in models:
                if m in self.dirty:
                    self.evaluate(m, iteration)
            x_new = self._vector(numbers)
            r = x_new - x_prev
            residual = float(np.max(np.abs(r) / np.maximum(np.abs(x_new), 1.0))) if r.size else 0.0
            if any(not same(o_prev[p], self.view.get(p)) for p in others):
                residual = max(residual, 1.0)
                o_prev = {p: self.view.get(p) for p in others}
            if settings.aitken and r.size:
                if r_prev is not None:
                    dr = r - r_prev
                    denom = float(dr @ dr)
                    if denom > 0.0:
                        omega = float(np.clip(-omega * float(r_prev @ dr) / denom, MIN_RELAXATION,
                                              settings.max_relaxation))
                r_prev = r
                if omega != 1.0 and residual >= settings.tolerance:
                    x_new = x_prev + omega * r
                    self._write_vector(numbers, x_new)
            self.emit(LoopIteration(tuple(models), iteration, residual, omega))
            if residual < settings.tolerance or not any(m in self.dirty for m in models):
                return
            x_prev = x_new
        raise ConvergenceError(
            f"loop {' -> '.join(models)}: did not converge in {settings.max_iterations} iterations "
            f"(residual {residual:.3g}, tolerance {settings.tolerance:g}); raise solver.max_iterations"
            + ("" if settings.aitken else " or set solver.aitken: true") + " in the project file",
            metadata={"models": ",".join(models), "iterations": str(settings.max_iterations),
                      "residual": f"{residual:.6g}", "tolerance": f"{settings.tolerance:g}"})
