"""Journal benchmarks: every figure a ratio against a floor measured in the same run.

    .venv/bin/python benchmarks/bench_journal.py            # full, about 30 s on 2 cores
    .venv/bin/python benchmarks/bench_journal.py --quick    # smoke run, about 10 s

1. door  — bytes per door revision (goal <= 0.25 MB).  The door project's four models
           (form, glass with CadQuery, cost, ergonomics) run in this process
           (LocalModelClient), an Engine commits to a Journal in a temp folder: the initial
           solve, then one revision per new design (form.b_pillar_scale and form.lattice
           changed, seeded).  After each revision the WAL is checkpointed and the file's
           used bytes ((page_count - freelist_count) x page_size) are read; the growth is
           the revision's cost on disk.  Floor: the revision's raw payload, the bytes of the
           blobs it brought that the journal did not hold yet plus 8 bytes per number
           (float64) of its new values.
2. codecs — the door's real blobs (GLB, STEP and STL of every revision above) through
           the stdlib's zlib and lzma and Zstandard at several levels, plain and with the
           journal's record shuffle: bytes per door revision, ratio per media type, and
           the time to compress and decompress against a floor of hashing the same bytes
           with SHA-256 (which the journal does anyway).
3. commit — the journal commit of a door revision whose blobs are new (compressed),
           against the same revision into a journal that holds its blobs already (floor),
           and into one that stores blobs raw, as schema 1 did.
4. prune  — prune_blobs(keep_revisions=2, vacuum=True) on the door journal: bytes in use
           before and after.

No figure is asserted: the benchmark prints figures and the goals beside them.
See benchmarks/README.md for what each figure includes.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import lzma
import platform
import sqlite3
import sys
import tempfile
import time
import zlib
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import zstandard

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C  # noqa: E402
from loom import Blob, _blobstore  # noqa: E402
from loom.evaluation import LocalModelClient  # noqa: E402
from loom.journal import Journal, ValueChangeEntry  # noqa: E402
from loom.project import bind, load_project  # noqa: E402
from loom.services.model_host import instantiate  # noqa: E402
from loom.solver import Engine  # noqa: E402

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


def bench_door(quick: bool, tmp: Path) -> tuple[Path, list]:
    """The door journal; returns its path and its revisions after the initial solve (with blob data)."""
    count = 3 if quick else 8
    engine = door_engine(tmp / "door")
    path = engine.journal.path
    t0 = time.perf_counter()
    engine.initial_solve()
    print(f"door: initial solve in {time.perf_counter() - t0:.1f} s", flush=True)
    held: set[str] = set()
    payload(engine.journal.revision(engine.head, blob_data=False), held)
    first = engine.head
    before = used_bytes(path)
    initial = before
    growth, floors, seconds = [], [], []
    media: dict[str, list[int]] = {}
    lattice_shape = engine.project.interfaces["form"]["lattice"].shape[:-1]
    for scale, lattice in designs(count, lattice_shape):
        t0 = time.perf_counter()
        out = engine.propagate({"form.b_pillar_scale": scale, "form.lattice": lattice})
        seconds.append(time.perf_counter() - t0)
        record = engine.journal.revision(out.revision, blob_data=False)
        raw, by_media = payload(record, held)
        after = used_bytes(path)
        growth.append(after - before)
        floors.append(raw)
        for m, b in by_media.items():
            media.setdefault(m, []).append(b)
        before = after
    records = [engine.journal.revision(n) for n in range(first + 1, engine.head + 1)]
    stats = engine.journal.stats() if hasattr(engine.journal, "stats") else None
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
    if stats is not None:
        for m, b in stats.blobs.items():
            row("door", f"  stored {m}: uncompressed / stored bytes", b.ratio, unit="",
                note=f"{b.count} blobs, {b.held_bytes / 1e6:.2f} MB in {b.stored_bytes / 1e6:.2f} MB")
        row("door", "  values (all revisions, encoded)", stats.value_bytes / stats.revisions, unit="kB",
            note="per revision, initial solve included")
    return path, records


# -- the codecs -------------------------------------------------------------------------------------------------
def _zstd(level: int):
    return (lambda d: zstandard.ZstdCompressor(level=level).compress(d),
            lambda d: zstandard.ZstdDecompressor().decompress(d))


CODECS = {
    "zlib-6": (lambda d: zlib.compress(d, 6), zlib.decompress),
    "zlib-9": (lambda d: zlib.compress(d, 9), zlib.decompress),
    "lzma-0": (lambda d: lzma.compress(d, preset=0), lzma.decompress),
    "lzma-6": (lambda d: lzma.compress(d, preset=6), lzma.decompress),
    "zstd-3": _zstd(3),
    "zstd-9": _zstd(9),
    "zstd-19": _zstd(19),
}
SHORT = {"model/gltf-binary": "GLB", "model/step": "STEP", "model/stl": "STL"}


def bench_codecs(records: list, quick: bool) -> list[dict]:
    """Every codec over the new blobs of the door revisions; the floor is SHA-256 of the same bytes."""
    seen: set[str] = set()
    blobs: list[Blob] = []
    for record in records:
        for change in record.changes:
            if isinstance(change.new, Blob) and change.new.sha256 not in seen:
                seen.add(change.new.sha256)
                blobs.append(change.new)
    revisions = len(records)
    clock = time.perf_counter
    t0 = clock()
    for b in blobs:
        hashlib.sha256(b.data).digest()
    floor = clock() - t0
    out = []
    for name, (compress, decompress) in CODECS.items():
        for shuffled in (False, True):
            stored = 0
            ct = dt = 0.0
            by_media: dict[str, list[int]] = {}
            for b in blobs:
                t0 = clock()
                best = compress(b.data)
                forms = [(best, None)]
                for head, stride in _blobstore.SHUFFLES.get(b.media_type, ()) if shuffled else ():
                    forms.append((compress(_blobstore.shuffle(b.data, head, stride)), (head, stride)))
                packed, how = min(forms, key=lambda f: len(f[0]))
                ct += clock() - t0
                t0 = clock()
                back = decompress(packed)
                if how:
                    back = _blobstore.unshuffle(back, *how)
                dt += clock() - t0
                assert back == b.data
                stored += len(packed)
                sizes = by_media.setdefault(b.media_type, [0, 0])
                sizes[0] += len(b.data)
                sizes[1] += len(packed)
            raw = sum(len(b.data) for b in blobs)
            out.append({"codec": name + (" + shuffle" if shuffled else ""), "per_revision": stored / revisions,
                        "ratio": raw / stored, "compress": ct / revisions, "compress_x": ct / floor,
                        "decompress": dt / revisions, "decompress_x": dt / floor,
                        "by_media": {m: s[0] / s[1] for m, s in by_media.items()}})
    t0 = clock()
    packed_all = [_blobstore.pack(b.media_type, b.data) for b in blobs]
    ct = clock() - t0
    t0 = clock()
    for codec, data in packed_all:
        _blobstore.unpack(codec, data)
    dt = clock() - t0
    stored = sum(len(d) for _, d in packed_all)
    by_media = {}
    for b, (_, d) in zip(blobs, packed_all):
        sizes = by_media.setdefault(b.media_type, [0, 0])
        sizes[0] += len(b.data)
        sizes[1] += len(d)
    out.append({"codec": "the journal: _blobstore.pack", "per_revision": stored / revisions,
                "ratio": sum(len(b.data) for b in blobs) / stored, "compress": ct / revisions, "compress_x": ct / floor,
                "decompress": dt / revisions, "decompress_x": dt / floor,
                "by_media": {m: s[0] / s[1] for m, s in by_media.items()}})
    print(f"\ncodecs: {len(blobs)} blobs of {revisions} door revisions, "
          f"{sum(len(b.data) for b in blobs) / revisions / 1e3:.0f} kB per revision; "
          f"FLOOR: SHA-256 of them, {floor / revisions * 1e3:.2f} ms per revision")
    head = (f"{'codec':<30} {'kB/revision':>11} {'ratio':>6} {'compress ms/rev':>16} {'× floor':>8} "
            f"{'decompress ms/rev':>18} {'× floor':>8}  " + "  ".join(f"{s:>5}" for s in SHORT.values()))
    print(head)
    print("-" * len(head))
    for r in out:
        print(f"{r['codec']:<30} {r['per_revision'] / 1e3:>11.1f} {r['ratio']:>6.2f} {r['compress'] * 1e3:>16.2f} "
              f"{r['compress_x']:>8.1f} {r['decompress'] * 1e3:>18.2f} {r['decompress_x']:>8.1f}  "
              + "  ".join(f"{r['by_media'].get(m, 0):>5.2f}" for m in SHORT))
    return out


# -- the commit ---------------------------------------------------------------------------------------------------
def bench_commit(records: list, tmp: Path, quick: bool) -> None:
    """A door revision's commit with new blobs, against the same with its blobs held, and with blobs raw."""
    rounds = 2 if quick else 5
    fresh_times, held_times, raw_times = [], [], []

    def changes_of(record, tag: str):
        return [ValueChangeEntry(f"{tag}{c.path}", None, c.new, c.unit, c.type) for c in record.changes]

    pack = _blobstore.pack
    for i in range(rounds):
        with Journal(tmp / f"commit-fresh-{i}.sqlite3") as fresh, Journal(tmp / f"commit-held-{i}.sqlite3") as held, \
                Journal(tmp / f"commit-raw-{i}.sqlite3") as stored_raw:
            for record in records:  # the held journal holds every blob already
                held.commit(changes=changes_of(record, "before."))
            for record in records:
                for journal, times, raw_blobs in ((fresh, fresh_times, False), (held, held_times, False),
                                                  (stored_raw, raw_times, True)):
                    _blobstore.pack = (lambda media, data: ("raw", data)) if raw_blobs else pack
                    try:
                        t0 = time.perf_counter()
                        journal.commit(changes=changes_of(record, f"r{record.revision}."))
                        times.append(time.perf_counter() - t0)
                    finally:
                        _blobstore.pack = pack
    row("commit", "FLOOR: a door revision's commit, its blobs already held", held_times, unit="ms",
        note=f"{len(records[0].changes)} values; synchronous=FULL")
    row("commit", "the same, its 5 blobs new: compressed and stored", fresh_times, unit="ms",
        ratio=[a / b for a, b in zip(fresh_times, held_times)])
    row("commit", "the same, its 5 blobs new and stored raw (as schema 1 did)", raw_times, unit="ms",
        ratio=[a / b for a, b in zip(raw_times, held_times)])


def bench_prune(path: Path) -> None:
    with Journal(path) as journal:
        before = journal.stats()
        t0 = time.perf_counter()
        report = journal.prune_blobs(keep_revisions=2, vacuum=True)
        seconds = time.perf_counter() - t0
        after = journal.stats()
    row("prune", "FLOOR: bytes in use before the prune", before.used_bytes, unit="MB",
        note=f"{before.revisions} revisions, {before.bytes_per_revision / 1e6:.3f} MB per revision")
    row("prune", "after prune_blobs(keep_revisions=2, vacuum=True)", after.used_bytes, unit="MB",
        ratio=[after.used_bytes / before.used_bytes],
        note=f"dropped {report.blob_count} blobs ({report.stored_bytes / 1e6:.2f} MB stored), kept {report.held}; "
             f"{after.bytes_per_revision / 1e6:.3f} MB per revision; took {seconds:.2f} s with the VACUUM")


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
    path, records = bench_door(args.quick, tmp)
    codecs = bench_codecs(records, args.quick)
    bench_commit(records, tmp, args.quick)
    bench_prune(path)
    print_table()
    print(f"\n(MB are 10^6 bytes; medians over the revisions, spread = min–max)\n"
          f"total {time.perf_counter() - started:.1f} s")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": ROWS, "codecs": codecs}, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
