"""Replay: re-apply a recorded journal to a running project and list what differs.

The project replayed into must start where the journal started: every free input as
at the journal's first revision (a freshly started project, or one reverted to it);
otherwise every later comparison would be against a different state, and replay says so.
Each recorded revision's change set is propagated again, in order; afterwards every
value the revision recorded is compared with the value the project now holds.
Reals compare within a relative 1e-9; everything else exactly.  A value that
differs is reported with both sides — a model that changed its behaviour, a
changed connection, a different version of a library.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ._exceptions import LoomError, NotFoundError
from .journal import Journal
from .values import describe, same

REL_TOL = 1e-9


def _close(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return math.isclose(a, b, rel_tol=REL_TOL, abs_tol=1e-300)
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
        return a.shape == b.shape and bool(np.allclose(a, b, rtol=REL_TOL, atol=0.0))
    return same(a, b)


def _check_start(path: Path, start: dict[str, Any], client, info) -> None:  # noqa: ANN001
    """LoomError unless every free input of the project is where the journal started (its revision 1)."""
    now = client.get(info.free_inputs)
    differ = [p for p in info.free_inputs if p in start and not _close(start[p], now[p])]
    if differ:
        unit = {p: info.spec(p).unit for p in differ}
        shown = "; ".join(f"{p} is {describe(now[p], unit[p])}, the journal began at {describe(start[p], unit[p])}"
                          for p in differ[:3])
        more = f" (and {len(differ) - 3} more)" if len(differ) > 3 else ""
        raise LoomError(f"{path}: replay starts where the journal started, but the project is elsewhere: "
                        f"{shown}{more}; replay into a freshly started project (`loom up PROJECT --state-dir "
                        f"NEW_FOLDER`) or `loom revert 1` first")


def replay_journal(path: Path, client, *, author: str = "replay", progress: bool = False) -> dict[str, Any]:  # noqa: ANN001
    """Propagate every change set of the journal at ``path`` through ``client`` (a SolverClient)."""
    if not path.exists():
        raise NotFoundError(f"{path}: no such journal")
    journal = Journal(path)
    try:
        records = list(reversed(journal.revisions(include_changes=True)))
        journal_start = journal.state(1) if records else {}
    finally:
        journal.close()
    info = client.describe(refresh=True)
    _check_start(path, journal_start, client, info)
    differences: list[dict[str, Any]] = []
    replayed = 0
    iterator = records
    bar = None
    if progress:
        from rich.progress import Progress

        bar = Progress(transient=True)
        bar.start()
        task = bar.add_task("replaying", total=len(records))
    try:
        for record in iterator:
            change_set = {c.path: (c.value, c.unit) if c.unit else c.value for c in record.change_set}
            if change_set:
                client.propagate(change_set, author=author, message=f"replay of revision {record.revision}")
            replayed += 1
            paths = [c.path for c in record.changes if info.find(c.path) is not None]
            now = client.get(paths, blob_data=False) if paths else {}
            for c in record.changes:
                if info.find(c.path) is None:
                    differences.append({"revision": record.revision, "path": c.path,
                                        "recorded": describe(c.new), "now": "(no such parameter now)"})
                elif not _close(c.new, now[c.path]):
                    differences.append({"revision": record.revision, "path": c.path, "recorded": describe(c.new),
                                        "now": describe(now[c.path])})
            if bar is not None:
                bar.advance(task)
    finally:
        if bar is not None:
            bar.stop()
    return {"journal": str(path), "replayed": replayed, "differences": differences}
