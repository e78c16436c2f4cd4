"""`loom trace REV`: the waterfall of a revision's propagation, from what the solver recorded in the journal.

No collector is needed: the journal keeps, for every model a revision evaluated, its wall time (summed over
loop sweeps), how many times it ran, and the offset from the propagation's start to its first evaluation.
A model's bar runs from that offset for its summed time, so in a loop, where a model's evaluations
interleave with its partners', the bar is a model's share, not one unbroken interval.  Revisions committed
before start offsets were recorded show their durations without a waterfall.
"""

from __future__ import annotations

from typing import Any

#: Characters of the widest bar.
BAR = 40


def waterfall(revision: Any) -> list[dict[str, Any]]:
    """One row a model, in the order the models first ran: model, start (s or None), seconds, evaluations."""
    rows = [{"model": m, "start": revision.starts.get(m), "seconds": s, "evaluations": revision.evaluations.get(m, 1)}
            for m, s in revision.timings.items()]
    rows.sort(key=lambda r: (r["start"] is None, r["start"] or 0.0))
    return rows


def bar(start: float | None, seconds: float, span: float) -> str:
    if start is None or span <= 0:
        return ""
    lead = int(round(start / span * BAR))
    width = max(1, int(round(seconds / span * BAR)))
    return " " * min(lead, BAR - 1) + "█" * min(width, BAR - min(lead, BAR - 1))


def cmd_trace(args) -> int:  # noqa: ANN001
    from loom._exceptions import NotFoundError

    from . import _show
    from ._up import solver_client

    with solver_client(args) as client:
        head = client.head()
        rev = head if args.revision is None else args.revision
        if rev < 1 or rev > head:
            raise NotFoundError(f"revision {rev}: no such revision (the head is {head})")
        revision = next((r for r in client.log(limit=head - rev + 1) if r.revision == rev), None)
    if revision is None:
        raise NotFoundError(f"revision {rev}: not in the journal")
    rows = waterfall(revision)
    if args.json:
        _show.print_json({"revision": revision.revision, "message": revision.message, "models": rows})
        return 0
    if not rows:
        _show.console.print(f"revision {revision.revision} evaluated no model ({revision.message or 'no message'})")
        return 0
    span = max(((r["start"] or 0.0) + r["seconds"] for r in rows), default=0.0)
    _show.table(f"revision {revision.revision}: {revision.message or 'propagation'} "
                f"({span * 1000:.1f} ms from the first evaluation's start to the last one's end)",
                ["model", "start", "duration", "iterations", "waterfall"],
                [[r["model"], "" if r["start"] is None else f"{r['start'] * 1000:.1f} ms", f"{r['seconds'] * 1000:.1f} ms",
                  r["evaluations"], bar(r["start"], r["seconds"], span)] for r in rows],
                justify={"start": "right", "duration": "right", "iterations": "right"})
    if any(r["start"] is None for r in rows):
        _show.console.print("this revision was recorded without start offsets: durations only")
    return 0
