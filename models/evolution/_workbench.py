"""The workbench: sessions driven through two ports, the network and the store.

:class:`Workbench` is what the evolution service hosts.  It starts sessions over
a gene spec, runs the operators, expresses phenotypes in-process, asks the
network for verdicts by dry runs, commits a chosen variant as one real
propagation, and saves every step to the store so that a restarted service
carries on where it stopped.  It knows neither gRPC nor SQLite: the ports below
are implemented by ``loom.services.evolution`` (a SolverClient and an SQLite
file) and by fakes in tests.
"""

from __future__ import annotations

import collections
import os
import secrets
import tempfile
import threading
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from loom._exceptions import ValidationError
from loom import Blob, Interface

from ._phenotype import FormPhenotype, ModelPhenotype, contact_sheet, lineage_png, load_model
from ._session import DEFAULT_RATE, Checker, Generation, Session, Variant, Verdict, judge
from ._spec import GeneSpec

#: The most sessions the workbench keeps in memory (the store keeps every one).
MAX_CACHED = 64
#: The most genes or groups one lock call names.
MAX_LOCK_NAMES = 10_000


@dataclass(frozen=True)
class DryRun:
    """The outcome of one dry run: the values asked for (changed or not) or the failure's message.

    ``revision`` is the head the dry run was computed against; None when it failed before reaching it.
    """

    revision: int | None
    values: dict[str, Any]
    units: dict[str, str]
    error: str = ""


class Network(Protocol):
    """The project, as the workbench needs it."""

    def interfaces(self) -> tuple[dict[str, Interface], list[str], dict[str, str]]:
        """(interfaces by model, free inputs, model classes "package.module:Class" by model)."""

    def read(self, paths: Sequence[str]) -> tuple[int, dict[str, Any]]:
        """(head revision, {path: value}) of the given parameters."""

    def dry_run(self, change_sets: Sequence[Mapping[str, Any]], paths: Sequence[str]) -> list[DryRun]:
        """One dry run per change set, reporting ``paths``; a failed one carries its error."""

    def commit(self, changes: Mapping[str, Any], *, author: str, message: str) -> int:
        """Propagate and commit; the new revision (the head if nothing changed)."""


class SessionStore(Protocol):
    """Where sessions persist."""

    def save_header(self, session: Session) -> None:
        """Create or replace the session's header (everything but the generations)."""

    def save_generation(self, session_id: str, generation: Generation) -> None:
        """Create or replace one generation."""

    def set_head(self, session_id: str, head: int) -> None:
        """Record the head generation."""

    def log(self, session_id: str, operation: str, settings: Mapping[str, Any]) -> None:
        """Append an operation (with its settings) to the session's log."""

    def record(self, session_id: str, generation: Generation | None, head: int | None, operation: str,
               settings: Mapping[str, Any]) -> None:
        """One operation as one transaction: the generation it made or changed (if any), the new head
        (if it moved) and its log entry — all of them or, after a crash, none."""

    def load(self, session_id: str) -> Session:
        """The whole session; NotFoundError if there is none by that id."""

    def sessions(self, *, offset: int = 0, limit: int | None = None) -> list[dict[str, Any]]:
        """Summaries of the sessions, oldest first, from ``offset``, at most ``limit`` (None: all):
        id, seed, name, created_at, head, generations."""

    def operations(self, session_id: str, *, offset: int = 0, limit: int | None = None) -> list[dict[str, Any]]:
        """The session's log, oldest first, from ``offset``, at most ``limit``: index, operation, settings, at."""


@dataclass(frozen=True)
class Phenotype:
    """A variant's expression: its parameter values and the artifacts asked for (e.g. its mesh as GLB)."""

    variant: Variant
    values: dict[str, Any]
    artifacts: tuple[Blob, ...] = ()


class Workbench:
    """Sessions of interactive evolution over a project reached through ``network``, saved in ``store``."""

    def __init__(self, network: Network, store: SessionStore, *, scratch_dir: str | os.PathLike[str] | None = None,
                 model_loader: Any = load_model):
        self.network = network
        self.store = store
        self.scratch_dir = scratch_dir
        #: Builds an in-process instance of a model class "package.module:Class" (the phenotype model).
        self.model_loader = model_loader
        self._sessions: collections.OrderedDict[str, Session] = collections.OrderedDict()  # most recent last
        self._locks: dict[str, threading.Lock] = {}
        self._guard = threading.Lock()
        self._phenotypes: dict[tuple[str, str, tuple[int, ...]], FormPhenotype | ModelPhenotype] = {}
        self._interfaces: dict[str, Interface] | None = None
        self._runs: dict[str, str] = {}

    # -- sessions --------------------------------------------------------------------
    def _lock(self, session_id: str) -> threading.Lock:
        with self._guard:
            return self._locks.setdefault(session_id, threading.Lock())

    def session(self, session_id: str) -> Session:
        """The session (from memory, else from the store); NotFoundError if unknown.

        Memory holds the MAX_CACHED sessions used last; the store holds them all.
        """
        with self._guard:
            s = self._sessions.get(session_id)
            if s is not None:
                self._sessions.move_to_end(session_id)
                return s
        s = self.store.load(session_id)
        with self._guard:
            s = self._remember(s)
        return s

    def _remember(self, session: Session) -> Session:
        """Keep ``session`` in memory (the one already there if any), forgetting the least recently used
        beyond MAX_CACHED and their locks when nobody holds them.  Called with ``_guard`` held."""
        s = self._sessions.setdefault(session.id, session)
        self._sessions.move_to_end(session.id)
        while len(self._sessions) > MAX_CACHED:
            old, _ = self._sessions.popitem(last=False)
            lock = self._locks.get(old)
            if lock is not None and not lock.locked():
                del self._locks[old]
        return s

    def sessions(self, *, offset: int = 0, limit: int | None = None) -> list[dict[str, Any]]:
        """Summaries of the sessions, oldest first (see :meth:`SessionStore.sessions`)."""
        return self.store.sessions(offset=offset, limit=limit)

    def interfaces(self) -> dict[str, Interface]:
        """The project's interfaces by model (read once, again at every start)."""
        with self._guard:
            cached = self._interfaces
        if cached is None:
            cached, _, runs = self.network.interfaces()
            with self._guard:
                self._interfaces, self._runs = cached, dict(runs)
        return cached

    def start(self, spec: GeneSpec, *, seed: int | None = None, rate: float = DEFAULT_RATE, count: int | None = None,
              check: bool = False, author: str = "", momentum: float | None = None,
              seed_surface: Blob | None = None) -> Session:
        """A new session over ``spec``, starting from the project's head values; its generation 0 made.

        With ``seed_surface`` (a STEP file's bytes: one B-spline face) the phenotype model's base is that
        surface and its lattice and bone start undeformed (see :func:`._seed.seed_values`)."""
        interfaces, free, runs = self.network.interfaces()
        with self._guard:
            self._interfaces, self._runs = interfaces, dict(runs)
        spec.check_against(interfaces, free)
        paths = list(spec.parameters)
        if spec.phenotype:
            expresser = self._expresser(spec.phenotype, spec.name or "gene spec")
            paths += [p for p in expresser.input_paths() if p not in paths]
        revision, base = self.network.read(paths)
        pinned: dict[str, Any] = {}
        if seed_surface is not None:
            from ._seed import seed_values

            base, pinned = seed_values(spec, interfaces, base, seed_surface, free)
        if seed is None:
            seed = secrets.randbits(63)
        session = Session(id=uuid.uuid4().hex[:12], seed=int(seed), spec=spec, base=base, base_revision=revision,
                          author=author, check=check, pinned=pinned,
                          **({} if momentum is None else {"momentum": float(momentum)}))
        checks = check or spec.on_violation == "resample"  # resample makes generations only of passing variants
        gen = session.start(rate=rate, count=count, check=self._checker(session) if checks else None)
        self.store.save_header(session)
        self._record(session, gen, "start", gen.settings)
        with self._guard:
            self._remember(session)
        return session

    def _record(self, session: Session, gen: Generation | None, operation: str, settings: Mapping[str, Any]) -> None:
        saved = gen if gen is not None and gen.number == len(session.generations) - 1 else None
        self.store.record(session.id, saved, session.head, operation, settings)

    def _operate(self, session_id: str, operation: str, settings: Mapping[str, Any], call) -> Generation:  # noqa: ANN001
        self.session(session_id)  # NotFoundError before a lock is made for an unknown id
        with self._lock(session_id):
            s = self.session(session_id)  # under the lock: as the last operation left it
            # resample makes generations only of passing variants, so it checks whether or not the session does
            check = self._checker(s) if s.check or s.spec.on_violation == "resample" else None
            gen = call(s, check)
            self._record(s, gen, operation, settings)
            return gen

    def lock(self, session_id: str, names: Sequence[str] = (), *, unlock: Sequence[str] = ()) -> Session:
        """Lock genes or groups (by gene name, gene path or group name) and unlock others, from now on: every
        operator leaves locked genes at the head origin's values.  ValidationError naming every unknown name,
        and nothing changed."""
        if len(names) + len(unlock) > MAX_LOCK_NAMES:
            raise ValidationError([f"session {session_id}: {len(names) + len(unlock)} names to lock or unlock, "
                                   f"more than {MAX_LOCK_NAMES}"])
        if not names and not unlock:
            raise ValidationError([f"session {session_id}: name at least one gene or group to lock or unlock"])
        self.session(session_id)
        with self._lock(session_id):
            s = self.session(session_id)
            before = s.locked
            try:
                s.lock(names, unlock=unlock)
            except ValidationError as exc:
                s.locked = before
                raise ValidationError([f"session {s.id}: {p}" for p in exc.problems]) from exc
            self.store.save_header(s)
            self.store.log(s.id, "lock", {"lock": list(names), "unlock": list(unlock), "locked": s.locked_names})
            return s

    def mutate(self, session_id: str, *, rate: float | None = None, count: int | None = None) -> Generation:
        return self._operate(session_id, "mutate", {"rate": rate, "count": count},
                             lambda s, c: s.mutate(rate=rate, count=count, check=c))

    def steer(self, session_id: str, ranks: Sequence[tuple[int, float]], *, momentum: float | None = None,
              rate: float | None = None, count: int | None = None) -> Generation:
        return self._operate(session_id, "steer", {"ranks": [list(r) for r in ranks], "momentum": momentum,
                                                   "rate": rate, "count": count},
                             lambda s, c: s.steer(ranks, momentum=momentum, rate=rate, count=count, check=c,
                                                  guard=self._checker(s) if s.spec.constraints else None))

    def select(self, session_id: str, ref: str, *, rate: float | None = None, count: int | None = None) -> Generation:
        return self._operate(session_id, "select", {"variant": ref, "rate": rate, "count": count},
                             lambda s, c: s.select(ref, rate=rate, count=count, check=c))

    def mate(self, session_id: str, refs: Sequence[str], *, mode: str = "random", weights: Sequence[float] = (),
             by_gene: bool = False, count: int | None = None) -> Generation:
        return self._operate(session_id, "mate", {"parents": list(refs), "mode": mode, "weights": list(weights),
                                                  "by_gene": by_gene, "count": count},
                             lambda s, c: s.mate(refs, mode=mode, weights=weights, by_gene=by_gene, count=count,
                                                 check=c))

    def undo(self, session_id: str, to: int | None = None) -> Generation:
        return self._operate(session_id, "undo", {"to": to}, lambda s, c: s.undo(to))

    # -- verdicts --------------------------------------------------------------------
    def _checker(self, session: Session) -> Checker:
        spec = session.spec
        paths = list(dict.fromkeys([*spec.verdicts, *(c.path for c in spec.constraints)]))

        def check(genes: Sequence[np.ndarray]) -> list[Verdict]:
            runs = self.network.dry_run([session.values(g) for g in genes], paths)
            return [judge(spec, r.revision, r.values, r.units, r.error) for r in runs]

        return check

    def check(self, session_id: str, generation: int | None = None, *, again: bool = False) -> Generation:
        """The generation with every member's verdict (dry runs for those not yet checked, or all with ``again``)."""
        self.session(session_id)
        with self._lock(session_id):
            s = self.session(session_id)
            gen = s.generation(generation)
            todo = [v for v in gen.members if again or v.verdict is None]
            if todo:
                for v, verdict in zip(todo, self._checker(s)([v.genes for v in todo])):
                    v.verdict = verdict
                self.store.save_generation(s.id, gen)
            return gen

    # -- phenotypes ------------------------------------------------------------------
    def _expresser(self, model: str, who: str) -> FormPhenotype | ModelPhenotype:
        """The in-process expression of the project's model ``model``: the DoorForm fast path for a DoorForm
        (or a subclass), else any model that publishes a phenotype (BLOB outputs); ValidationError otherwise."""
        from loom.models.form import DoorForm

        interfaces = self.interfaces()
        with self._guard:
            run = self._runs.get(model, "")
        if not run:
            raise ValidationError([f"{who}: phenotype model {model} runs remotely (no model class the evolution "
                                   f"service can load in its own process)"])
        lattice = interfaces[model]["lattice"] if model in interfaces and any(
            p.name == "lattice" for p in interfaces[model].inputs) else None
        shape = tuple(int(n) for n in lattice.shape[:3]) if lattice is not None else ()
        key = (model, run, shape)
        with self._guard:
            p = self._phenotypes.get(key)
        if p is not None:
            return p
        try:
            instance = self.model_loader(run)
        except ValidationError as exc:
            raise ValidationError([f"{who}: phenotype model {model}: {q}" for q in exc.problems]) from exc
        except Exception as exc:  # noqa: BLE001 - a class that cannot be built here is the spec's problem
            raise ValidationError([f"{who}: phenotype model {model} ({run}) cannot be built in the evolution "
                                   f"service's process: {exc}"]) from exc
        if isinstance(instance, DoorForm):  # the project's lattice shape (an option of the form) from its interface
            p = FormPhenotype(model, lattice_shape=shape or instance.lattice_shape)
        else:
            p = ModelPhenotype(model, instance)
        with self._guard:
            return self._phenotypes.setdefault(key, p)

    def phenotype(self, session: Session) -> FormPhenotype | ModelPhenotype:
        if not session.spec.phenotype:
            raise ValidationError([f"session {session.id}: the gene spec names no phenotype model"])
        return self._expresser(session.spec.phenotype, f"session {session.id}")

    def artifact_media_types(self, session_id: str) -> tuple[str, ...]:
        """The media types of the artifacts the session's phenotype model makes; none without one."""
        s = self.session(session_id)
        return self.phenotype(s).media_types if s.spec.phenotype else ()

    def express(self, session_id: str, generation: int | None = None, *,
                media_types: Sequence[str] = ()) -> tuple[Generation, list[Phenotype]]:
        """A generation and its members' phenotypes (origin first): values, and artifacts of ``media_types``.

        ValidationError for a media type the phenotype model does not make (see :meth:`artifact_media_types`).
        """
        s = self.session(session_id)
        gen = s.generation(generation)
        members = gen.members
        wanted = list(dict.fromkeys(media_types))
        makes = self.artifact_media_types(session_id)
        unknown = [m for m in wanted if m not in makes]
        if unknown:
            what = (f"the phenotype model {s.spec.phenotype} makes {', '.join(makes)}" if makes
                    else "the gene spec names no phenotype model, so no artifacts")
            raise ValidationError([f"session {s.id}: no artifact of media type {m} ({what})" for m in unknown])
        artifacts: list[tuple[Blob, ...]] = [() for _ in members]
        if wanted:
            artifacts = self.phenotype(s).artifacts(s, members, wanted)
        return gen, [Phenotype(v, s.values(v.genes), a) for v, a in zip(members, artifacts)]

    def samples(self, session_id: str, generation: int | None = None) -> np.ndarray:
        """The sampled surfaces (B, R, R, 3) of a generation's members, origin first (a form model's)."""
        s = self.session(session_id)
        p = self.phenotype(s)
        if not isinstance(p, FormPhenotype):
            raise ValidationError([f"session {s.id}: phenotype model {p.model} has no sampled surfaces"])
        return p.samples(s, s.generation(generation).members)

    def contact_sheet(self, session_id: str, generation: int | None = None, *, check: bool = False) -> bytes:
        """The PNG of a generation's 3 x 3 contact sheet; with ``check``, verdicts first."""
        if check:
            self.check(session_id, generation)
        s = self.session(session_id)
        gen = s.generation(generation)
        fd, path = tempfile.mkstemp(suffix=".png", dir=self.scratch_dir)
        os.close(fd)
        try:
            contact_sheet(self.phenotype(s), s, gen, path)
            with open(path, "rb") as f:
                return f.read()
        finally:
            os.unlink(path)

    def lineage_png(self, session_id: str) -> bytes:
        return lineage_png(self.session(session_id))

    # -- committing ------------------------------------------------------------------
    def commit(self, session_id: str, ref: str, *, author: str = "", message: str = "") -> tuple[int, Variant]:
        """Propagate a variant's values for real: one propagation, one revision, recorded on the variant."""
        self.session(session_id)
        with self._lock(session_id):
            s = self.session(session_id)
            v = s.variant(ref)
            revision = self.network.commit(s.values(v.genes), author=author or s.author or "evolution",
                                           message=message or f"evolution session {s.id}: variant {v.id}")
            v.committed_revision = revision
            self.store.record(s.id, s.generation(v.generation), None, "commit",
                              {"variant": v.id, "revision": revision})
            return revision, v

    def operations(self, session_id: str, *, offset: int = 0, limit: int | None = None) -> list[dict[str, Any]]:
        """The session's log, oldest first (see :meth:`SessionStore.operations`); NotFoundError if unknown."""
        self.session(session_id)
        return self.store.operations(session_id, offset=offset, limit=limit)

    # -- exporting (issue 12, item 6) ----------------------------------------------------
    def export(self, session_id: str, ref: str, *, format: str, printable: bool = False,  # noqa: A002
               scale: float | None = None, thickness_mm: float | None = None,
               resolution: int | None = None) -> tuple[Variant, Blob]:
        """A variant's form as a file, nothing committed (see :func:`loom.models.form.export_form`).

        A phenotype model other than the form exports the artifact it publishes in that format (its own
        file, as it writes it; no printable solid, which is made of the form's surface).
        NotFoundError for an unknown session or variant; ValidationError for a spec without a phenotype
        model or settings that do not fit the format; AnalysisError for a form the lattice folds.
        """
        from loom.models.form import export_form
        from loom.models.form._printable import DEFAULT_PRINT_RESOLUTION, DEFAULT_WALL_MM, FORMATS

        s = self.session(session_id)
        v = s.variant(ref)
        p = self.phenotype(s)
        if isinstance(p, ModelPhenotype):
            problems = []
            if format not in FORMATS:
                problems.append(f"format: {format!r} is not one of {', '.join(FORMATS)}")
            if printable or scale is not None:
                problems.append(f"printable: a printable solid is made of the form model's surface; the phenotype "
                                f"model {p.model} is not a DoorForm, export its own files without printable or scale")
            if problems:
                raise ValidationError(problems)
            return v, p.artifact(s, v, FORMATS[format])
        blob = export_form(p.form, p.inputs(s, v.genes), format=format, printable=printable, scale=scale,
                           thickness_mm=DEFAULT_WALL_MM if thickness_mm is None else thickness_mm,
                           resolution=DEFAULT_PRINT_RESOLUTION if resolution is None else resolution,
                           name=f"variant-{v.id}")
        return v, blob
