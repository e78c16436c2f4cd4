"""How the CLI shows things: rich tables and live event lines, or JSON."""

from __future__ import annotations

import json
import sys
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from loom.events import Committed, Event, Failed, LoopIteration, ModelFinished, ModelStarted
from loom.paths import split_path
from loom.types import Blob
from loom.units import format_unit
from loom.values import describe

#: Width of tables when stdout is not a terminal (logs, CI, pipes): wide enough not to cut values.
PIPE_WIDTH = 160
console = Console(highlight=False, width=None if sys.stdout.isatty() else PIPE_WIDTH)
err_console = Console(stderr=True, highlight=False, width=None if sys.stderr.isatty() else PIPE_WIDTH)


def jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Blob):
        return {"media_type": value.media_type, "sha256": value.sha256, "size_bytes": value.size_bytes}
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    return value


def print_json(data: Any) -> None:
    sys.stdout.write(json.dumps(jsonable(data), indent=2, default=str) + "\n")


def table(title: str, columns: list[str], rows: list[list[Any]], *, justify: dict[str, str] | None = None) -> None:
    t = Table(title=title, title_justify="left", header_style="bold")
    for c in columns:
        t.add_column(c, justify=(justify or {}).get(c, "left"))  # type: ignore[arg-type]
    for r in rows:
        t.add_row(*[str(x) for x in r])
    console.print(t)


def changes_table(changes, title: str = "what changed") -> None:  # noqa: ANN001
    rows = [[c.path, describe(c.old, c.unit) if c.old is not None else "—", describe(c.new, c.unit),
             format_unit(c.unit)] for c in changes]
    if rows:
        table(title, ["parameter", "before", "after", "unit"], rows)
    else:
        console.print("nothing changed")


def event_line(event: Event) -> str:
    """One line for a live event; "" for one not worth a line."""
    if isinstance(event, ModelStarted):
        it = f" (iteration {event.iteration})" if event.iteration else ""
        return f"  ▶ {event.model}{it}"
    if isinstance(event, ModelFinished):
        names = ", ".join(split_path(p).name for p, _, _ in event.changed[:6])
        more = f" +{len(event.changed) - 6}" if len(event.changed) > 6 else ""
        return f"  ✓ {event.model} {event.seconds * 1000:.1f} ms, {len(event.changed)} changed" + (
            f": {names}{more}" if names else "")
    if isinstance(event, LoopIteration):
        return (f"  ↻ loop {' ⇄ '.join(event.models)} iteration {event.iteration}: residual {event.residual:.3e}"
                f" (relaxation {event.relaxation:.3f})")
    if isinstance(event, Committed):
        if not event.changes and not event.dry_run:
            return ""  # nothing was committed: the engine answers a change set that changes nothing with the head
        what = "dry run against revision" if event.dry_run else "committed revision"
        return f"  ● {what} {event.revision} in {event.seconds * 1000:.1f} ms, {len(event.changes)} values changed"
    if isinstance(event, Failed):
        return f"  ✗ failed: {event.error.message}"
    return f"  ? {type(event).__name__}"
