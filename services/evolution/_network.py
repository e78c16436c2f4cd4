"""The Network port on the solver: dry runs and commits through the client SDK.

Dry runs of a generation go concurrently (the solver runs dry runs without its
commit lock); a value a dry run did not change is read once per revision from
the solver's head.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from loom._exceptions import LoomError
from loom.client import SolverClient
from loom import Interface
from loom.models.evolution import DryRun

#: Dry runs in flight at once.
DRY_RUN_WORKERS = 8
#: Who the journal and the logs name for the service's propagations.
AUTHOR = "evolution"


class SolverNetwork:
    """A running project's solver, reached with :class:`loom.client.SolverClient`."""

    def __init__(self, client: SolverClient, *, workers: int = DRY_RUN_WORKERS) -> None:
        self.client = client
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="dry-run")
        self._head_values: dict[tuple[int, tuple[str, ...]], dict[str, Any]] = {}
        self._lock = threading.Lock()

    def close(self) -> None:
        self._pool.shutdown(wait=True)
        self.client.close()

    def interfaces(self) -> tuple[dict[str, Interface], list[str], dict[str, str]]:
        info = self.client.describe(refresh=True)
        return dict(info.models), list(info.free_inputs), dict(info.runs)

    def read(self, paths: Sequence[str]) -> tuple[int, dict[str, Any]]:
        revision, values = self.client.get_values(list(paths))
        return revision, {p: v for p, (v, _) in values.items()}

    def _units(self, paths: Sequence[str]) -> dict[str, str]:
        info = self.client.describe()
        return {p: info.spec(p).unit for p in paths}

    def _at(self, revision: int, paths: tuple[str, ...]) -> dict[str, Any]:
        key = (revision, paths)
        with self._lock:
            got = self._head_values.get(key)
        if got is None:
            got = self.client.get(list(paths), revision=revision)
            with self._lock:
                if len(self._head_values) > 64:
                    self._head_values.clear()
                self._head_values[key] = got
        return got

    def _one(self, changes: Mapping[str, Any], paths: tuple[str, ...], units: dict[str, str]) -> DryRun:
        info = self.client.describe()
        outputs = [p for p in paths if not info.spec(p).is_input]  # the models compute only what these need
        try:
            result = self.client.propagate(changes, dry_run=True, author=AUTHOR, outputs=outputs)
        except LoomError as exc:
            return DryRun(None, {}, units, exc.message)
        changed = {c.path: c.new for c in result.changes}
        missing = tuple(p for p in paths if p not in changed)
        values = dict(self._at(result.revision, missing)) if missing else {}
        values.update({p: changed[p] for p in paths if p in changed})
        return DryRun(result.revision, values, units)

    def dry_run(self, change_sets: Sequence[Mapping[str, Any]], paths: Sequence[str]) -> list[DryRun]:
        key = tuple(paths)
        units = self._units(key)
        return list(self._pool.map(lambda cs: self._one(cs, key, units), change_sets))

    def commit(self, changes: Mapping[str, Any], *, author: str, message: str) -> int:
        return self.client.propagate(changes, author=author, message=message).revision
