"""``loom resolve`` and ``loom journal stats|prune``: the journal and what produced it."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from loom._exceptions import LoomError, NotFoundError


def register(subparsers: Any) -> None:
    """Add ``resolve`` and ``journal stats|prune`` to the subparsers of the ``loom`` command."""
    r = subparsers.add_parser("resolve", help="evaluate every model again from the head's inputs, as a new revision",
                              description="Evaluate every model again from the head's free inputs and commit "
                                          "the result as a new revision (what the solver does by itself when a "
                                          "model's version changed).")
    r.set_defaults(func=cmd_resolve)
    r.add_argument("--author", default="cli")
    r.add_argument("-m", "--message", default="", help="why (default: re-solve)")
    r.add_argument("--json", action="store_true", help="machine-readable output")
    p = subparsers.add_parser("journal", help="the journal's size, and dropping old blobs (stats, prune)",
                              description="Inspect a journal, or drop the bytes of its old blobs (every value "
                                          "is kept).")
    sub = p.add_subparsers(dest="journal_command", required=True, metavar="ACTION")
    s = sub.add_parser("stats", help="revisions, bytes in use and per revision, blobs per media type")
    s.set_defaults(func=cmd_stats)
    s.add_argument("journal", nargs="?", default="", help="a journal file (default: the running project's)")
    s.add_argument("--json", action="store_true", help="machine-readable output")
    q = sub.add_parser("prune", help="drop the bytes of blobs that neither the head nor the last N revisions use")
    q.set_defaults(func=cmd_prune)
    q.add_argument("journal", nargs="?", default="", help="a journal file (default: the running project's)")
    q.add_argument("--keep-revisions", type=int, required=True, metavar="N",
                   help="keep the blobs of the head state and of the last N revisions")
    q.add_argument("--vacuum", action="store_true", help="give the freed pages back to the file system")
    q.add_argument("--json", action="store_true", help="machine-readable output")


def cmd_resolve(args: argparse.Namespace) -> int:
    from . import _client, _show

    with _client(args) as client:
        revision = client.resolve(author=args.author, message=args.message)
    if args.json:
        _show.print_json({"revision": revision.revision if revision else None,
                          "changes": [{"path": c.path, "old": c.old, "new": c.new, "unit": c.unit}
                                      for c in (revision.changes if revision else [])]})
        return 0
    if revision is None:
        _show.console.print("nothing to record: the head is what every model computes now")
        return 0
    _show.changes_table(revision.changes, title=f"revision {revision.revision}: {revision.message}")
    return 0


def _journal_path(args: argparse.Namespace) -> Path:
    if args.journal:
        path = Path(args.journal)
    else:
        from ._up import read_run_file, run_dir

        data = read_run_file(run_dir(args))
        if data is None or not data.get("state_dir"):
            raise LoomError(f"no project is running in {run_dir(args)}/; name the journal file")
        path = Path(data["state_dir"]) / "journal.sqlite3"
    if not path.is_file():
        raise NotFoundError(f"{path}: no such journal")
    return path


def cmd_stats(args: argparse.Namespace) -> int:
    from loom.journal import Journal

    from . import _show

    with Journal(_journal_path(args)) as journal:
        figures = journal.stats()
    if args.json:
        _show.print_json({"revisions": figures.revisions, "used_bytes": figures.used_bytes,
                          "file_bytes": figures.file_bytes, "bytes_per_revision": figures.bytes_per_revision,
                          "value_bytes": figures.value_bytes, "prunes": figures.prunes,
                          "blobs": {m: {**vars(b), "ratio": b.ratio} for m, b in figures.blobs.items()}})
        return 0
    _show.console.print(f"{figures.revisions} revisions, {figures.used_bytes / 1e6:.2f} MB in use "
                        f"({figures.bytes_per_revision / 1e6:.3f} MB per revision), values "
                        f"{figures.value_bytes / 1e6:.2f} MB, {figures.prunes} prunes")
    _show.table("blobs", ["media type", "blobs", "size", "held", "stored", "ratio"],
                [[m, b.count, f"{b.size_bytes / 1e6:.2f} MB", b.held, f"{b.stored_bytes / 1e6:.2f} MB",
                  f"{b.ratio:.1f}x"] for m, b in figures.blobs.items()])
    return 0


def cmd_prune(args: argparse.Namespace) -> int:
    from loom.journal import Journal

    from . import _show

    with Journal(_journal_path(args)) as journal:
        report = journal.prune_blobs(args.keep_revisions, vacuum=args.vacuum)
    first = max(report.head_revision - report.keep_revisions + 1, 1)
    if args.json:
        _show.print_json({"dropped": report.blob_count, "stored_bytes": report.stored_bytes, "kept": report.held,
                          "kept_revisions": [first, report.head_revision]})
        return 0
    _show.console.print(f"dropped the bytes of {report.blob_count} blobs ({report.stored_bytes / 1e6:.2f} MB "
                        f"stored); {report.held} blobs kept (the head state's and those of revisions "
                        f"{first}..{report.head_revision}); every value is kept")
    return 0
