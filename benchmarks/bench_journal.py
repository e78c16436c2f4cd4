"""Journal benchmarks: every figure a ratio against a floor measured in the same run.

    .venv/bin/python benchmarks/bench_journal.py            # full, about 1 minute on 2 cores
    .venv/bin/python benchmarks/bench_journal.py --quick    # smoke run, about 20 s

1. door  — bytes per door revision (goal <= 0.25 MB).  The door project's four models
           (form, glass with CadQuery, cost, ergonomics) run in this process
           (LocalModelClient), an Engine commits to a Journal in a temp folder: the initial
           solve, then one revision per new design (form.b_pillar_scale and form.lattice
           changed, seeded).  After each revision the WAL is checkpointed and the file's
           used bytes ((page_count - freelist_count) x page_size) are read; the growth is
           the revision's cost on disk.  Floor: the revision's raw payload, the bytes of the
           blobs it brought that the journal did not hold yet plus 8 bytes per number
           (float64) of its new values.

No figure is asserted: the benchmark prints figures and the goals beside them.
See benchmarks/README.md for what each figure includes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sqlite3
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C  # noqa: E402
from loom import Blob  # noqa: E402
from loom.client import LocalModelClient  # noqa: E402
from loom.journal import Journal  # noqa: E402
from loom.project import bind, load_project  # noqa: E402
from loom.services.model_host import instantiate  # noqa: E402
from loom.solver import Engine  # noqa: E402
from loom.v1 import solver_pb2 as spb  # noqa: E402
from loom.codec import to_proto  # noqa: E402

DOOR = C.ROOT / "examples" / "door" / "project.yaml"
BYTES_GOAL_MB = 0.25
ROWS: list[dict] = []


def row(bench: str, figure: str, values: list[float] | float, *, unit: str, ratio: list[float] | None = None,
        goal: str = "", note: str = "") -> None:
    vals = values if isinstance(values, list) else [values]
    r = {"bench": bench, "figure": figure, "unit": unit, "median": C.median(vals), "min": min(vals),
         "max": max(vals), "goal": goal, "note": note}
    if ratio is not None:
        r.update(ratio=C.median(ratio), ratio_min=min(ratio), ratio_max=max(ratio))
    ROWS.append(r)


def fmt(value: float, unit: str) -> str:
    if unit == "MB":
        return f"{value / 1e6:.3f} MB"
    if unit == "kB":
        return f"{value / 1e3:.1f} kB"
    if unit == "ms":
        return f"{value * 1e3:.2f} ms"
    return f"{value:.4g}"


def print_table() -> None:
    print()
    head = f"{'bench':<6} {'figure':<62} {'median':>11} {'spread (min–max)':>21} {'ratio':>7} {'ratio spread':>13} {'goal':>9}"
    print(head)
    print("-" * len(head))
    for r in ROWS:
        u = r["unit"]
        med = fmt(r["median"], u)
        spr = f"{fmt(r['min'], u).split()[0]}–{fmt(r['max'], u)}" if r["min"] != r["max"] else ""
        ratio = f"{r['ratio']:.2f}x" if "ratio" in r else ""
        rs = f"{r['ratio_min']:.2f}–{r['ratio_max']:.2f}" if "ratio" in r and r["ratio_min"] != r["ratio_max"] else ""
        print(f"{r['bench']:<6} {r['figure']:<62} {med:>11} {spr:>21} {ratio:>7} {rs:>13} {r['goal']:>9}")
        if r["note"]:
            print(f"{'':<6}   {r['note']}")


# -- the door journal ---------------------------------------------------------------------------------------------
def door_engine(state_dir: Path) -> Engine:
    project = load_project(DOOR)
    project = dataclasses.replace(project, state_dir=state_dir)
    models = {n: instantiate(d.run, dict(d.options)) for n, d in project.models.items()}
    bound = bind(project, {n: m.interface for n, m in models.items()})
    clients = {n: LocalModelClient(m, name=n) for n, m in models.items()}
    return Engine(bound, clients, Journal(project.state_dir / "journal.sqlite3"))


def used_bytes(path: Path) -> int:
    """The bytes the journal's pages hold, after moving the WAL into the file."""
    conn = sqlite3.connect(path)
    try:
        conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        pages, free, size = (conn.execute(f"PRAGMA {p}").fetchone()[0]
                             for p in ("page_count", "freelist_count", "page_size"))
        return (pages - free) * size
    finally:
        conn.close()


def designs(n: int, lattice_shape: tuple[int, ...], seed: int = 20261212) -> list[tuple[float, np.ndarray]]:
    """``n`` door designs: a B-pillar scale and a small lattice displacement each (outward, y)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        scale = float(np.round(1.0 + 0.04 * (i + 1) * (-1) ** i, 6))
        lattice = np.zeros((*lattice_shape, 3))
        lattice[..., 1] = np.round(rng.uniform(-0.01, 0.01, lattice_shape), 6)
        out.append((scale, lattice))
    return out


def payload(record, held: set[str]) -> tuple[int, dict[str, int]]:
    """The raw bytes a revision brings: blobs new to the journal, and 8 bytes per number of its values."""
    total = 0
    by_media: dict[str, int] = {}
    for change in record.changes:
        value = change.new
        if isinstance(value, Blob):
            if value.sha256 not in held:
                held.add(value.sha256)
                total += value.size_bytes
                by_media[value.media_type] = by_media.get(value.media_type, 0) + value.size_bytes
        elif isinstance(value, np.ndarray):
            total += 8 * value.size
        else:
            total += 8
    return total, by_media


def bench_door(quick: bool, tmp: Path) -> None:
    count = 3 if quick else 8
    engine = door_engine(tmp / "door")
    path = engine.journal.path
    t0 = time.perf_counter()
    engine.initial_solve()
    print(f"door: initial solve in {time.perf_counter() - t0:.1f} s", flush=True)
    held: set[str] = set()
    payload(engine.journal.revision(engine.head, blob_data=False), held)
    before = used_bytes(path)
    initial = before
    growth, floors, seconds = [], [], []
    media: dict[str, list[int]] = {}
    lattice_shape = engine.project.interfaces["form"]["lattice"].shape[:-1]
    for scale, lattice in designs(count, lattice_shape):
        t0 = time.perf_counter()
        out = engine.propagate([spb.Change(path="form.b_pillar_scale", value=to_proto(scale)),
                                spb.Change(path="form.lattice", value=to_proto(lattice))])
        seconds.append(time.perf_counter() - t0)
        record = engine.journal.revision(out.revision, blob_data=False)
        raw, by_media = payload(record, held)
        after = used_bytes(path)
        growth.append(after - before)
        floors.append(raw)
        for m, b in by_media.items():
            media.setdefault(m, []).append(b)
        before = after
    engine.close()
    engine.journal.close()
    row("door", "FLOOR: raw payload of a door revision (new blobs + 8 B/number)", floors, unit="MB",
        note=f"{count} revisions, each a new design (b_pillar_scale and lattice changed)")
    for m, b in sorted(media.items()):
        row("door", f"  of which new {m} blobs", b, unit="kB")
    row("door", "file growth per door revision", growth, unit="MB",
        ratio=[g / f for g, f in zip(growth, floors)], goal=f"<={BYTES_GOAL_MB} MB",
        note=f"used bytes after the initial solve {initial / 1e6:.2f} MB; a propagation took "
             f"{C.median(seconds):.2f} s (the models' work)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer revisions and rounds: a smoke run")
    parser.add_argument("--json", help="also write the figures to this file")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    print(f"bench_journal {'--quick ' if args.quick else ''}on {platform.node()} "
          f"({platform.processor() or platform.machine()}), {__import__('os').cpu_count()} cores, "
          f"Python {platform.python_version()}, SQLite {sqlite3.sqlite_version}, "
          f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC", flush=True)
    tmp = Path(tempfile.mkdtemp(prefix="loom-bench-journal-"))
    bench_door(args.quick, tmp)
    print_table()
    print(f"\n(MB are 10^6 bytes; medians over the revisions, spread = min–max)\n"
          f"total {time.perf_counter() - started:.1f} s")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": ROWS}, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
