"""A schema-1 journal is migrated to schema 2 when opened, and reads exactly as before."""

from __future__ import annotations

import importlib.util
import itertools
import math
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from loom import Blob, ValueType
from loom._journal_encoding import identical
from loom.journal import ChangeEntry, Journal, JournalError, ModelStamp, ValueChangeEntry

HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location("journal_v1_fixture", HERE / "journal_v1_fixture.py")
assert _spec and _spec.loader
v1 = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(v1)

R, I, C, T, A = ValueType.REAL, ValueType.INTEGER, ValueType.CHOICE, ValueType.TEXT, ValueType.ARRAY
STL_A = Blob("model/stl", b"\x00" * 80 + (2).to_bytes(4, "little") + bytes(range(100)) * 1)
STL_B = Blob("model/stl", b"\x01" * 80 + (2).to_bytes(4, "little") + bytes(range(100, 200)))
STEP = Blob("model/step", b"".join(b"#%d = CARTESIAN_POINT('',(%.6f,0.,0.));\n" % (i, i / 3) for i in range(400)))
LATTICE = np.arange(60, dtype=float).reshape(5, 2, 2, 3) / 7
AT = [f"2026-12-0{n}T10:00:00.123456+00:00" for n in range(1, 5)]

#: (changes, change set, timings, versions, author, message), revision by revision
HISTORY = [
    ([("form.scale", None, 1.0, "", R), ("form.lattice", None, np.zeros((5, 2, 2, 3)), "m", A),
      ("form.material", None, "steel", "", C), ("form.count", None, 3, "", I), ("glass.fits", None, True, "", None),
      ("glass.reason", None, "fits", "", T), ("form.mesh", None, STL_A, "", None), ("form.step", None, STEP, "", None),
      ("form.point", None, np.array(4.5), "m", A), ("form.empty", None, np.zeros((0, 3)), "m", A),
      ("glass.zero", None, -0.0, "mm", R)],
     [], {"form": (0.25, 1), "glass": (0.5, 2)}, {"form": "2", "glass": "1"}, "loom", "initial solve"),
    ([("form.scale", 1.0, 1.4, "", R), ("form.lattice", np.zeros((5, 2, 2, 3)), LATTICE, "m", A),
      ("form.mesh", STL_A, STL_B, "", None), ("glass.fits", True, False, "", None),
      ("glass.reason", "fits", "too tall: the pane does not drop", "", T)],
     [("form.scale", 1.4, "", R)], {"form": (0.125, 1), "glass": (0.0625, 3)}, {"form": "2", "glass": "1"},
     "alice", "taller B-pillar"),
    ([("form.material", "steel", "glass", "", C), ("glass.copy", None, Blob("model/stl", digest=STL_A.sha256,
                                                                            size=len(STL_A.data)), "", None),
      ("form.scale", 7.0, 1.0, "", R)],  # an old value that is not the previous new one
     [("form.mesh", STL_A, "", None), ("form.material", "glass", "", C)], {"form": (0.5, 1)}, {"form": "3"},
     "bob", "back, in glass"),
    ([("form.count", 3, 4, "", I), ("glass.nan", None, math.nan, "", R)], [], {}, {}, "", ""),
]


def write_v1(path: Path) -> None:
    conn = v1.create(path)
    for n, (changes, change_set, timings, versions, author, message) in enumerate(HISTORY, start=1):
        v1.commit(conn, n, changes, change_set=change_set, timings=timings, versions=versions, author=author,
                  message=message, at=AT[n - 1])
    conn.close()


def write_v2(path: Path) -> Journal:
    journal = Journal(path)
    for changes, change_set, timings, versions, author, message in HISTORY:
        journal.commit(changes=[ValueChangeEntry(p, old, new, unit, t) for p, old, new, unit, t in changes],
                       change_set=[ChangeEntry(*c) for c in change_set], timings=timings, model_versions=versions,
                       author=author, message=message)
    return journal


def same(a, b) -> bool:
    return (a is None and b is None) or identical(a, b)


def assert_same_changes(got, want) -> None:
    assert [(c.path, c.unit, c.type) for c in got] == [(c.path, c.unit, c.type) for c in want]
    for g, w in zip(got, want):
        if isinstance(g, ValueChangeEntry):
            assert same(g.old, w.old) and same(g.new, w.new), g.path
        else:
            assert same(g.value, w.value), g.path


def raw(path: Path, sql: str) -> list[tuple]:
    conn = sqlite3.connect(path)
    try:
        return conn.execute(sql).fetchall()
    finally:
        conn.close()


def test_a_schema_1_journal_reads_exactly_as_before_once_migrated(tmp_path):
    old = tmp_path / "v1.sqlite3"
    write_v1(old)
    assert raw(old, "PRAGMA user_version") == [(1,)]
    with Journal(old) as migrated, write_v2(tmp_path / "v2.sqlite3") as fresh:
        head = len(HISTORY)
        assert migrated.head() == fresh.head() == head
        for n in range(head + 1):
            got, want = migrated.state(n), fresh.state(n)
            assert list(got) == list(want) and all(identical(got[p], want[p]) for p in want), n
            assert migrated.models(n) == fresh.models(n), n
        got_records = migrated.revisions(include_changes=True, blob_data=True)
        want_records = fresh.revisions(include_changes=True, blob_data=True)
        for g, w in zip(got_records, want_records, strict=True):
            assert (g.revision, g.author, g.message, g.change_count, g.timings, g.model_versions, g.models) == (
                w.revision, w.author, w.message, w.change_count, w.timings, w.model_versions, w.models)
            assert g.committed_at.isoformat() == AT[g.revision - 1]
            assert_same_changes(g.changes, w.changes)
            assert_same_changes(g.change_set, w.change_set)
        for a, b in itertools.product(range(head + 1), repeat=2):
            assert_same_changes(migrated.diff(a, b, blob_data=True), fresh.diff(a, b, blob_data=True))
        # and what it says, independently of the fresh journal
        assert migrated.state(1)["form.mesh"].data == STL_A.data and migrated.state()["glass.copy"].data == STL_A.data
        assert migrated.revision(3).changes[1] == ValueChangeEntry("form.scale", 7.0, 1.0)
        assert migrated.revision(2).changes[0].old.shape == (5, 2, 2, 3)
        assert math.isnan(migrated.state()["glass.nan"]) and str(migrated.state()["glass.zero"]) == "-0.0"
        assert migrated.models() == {"form": ModelStamp("3", "", 3), "glass": ModelStamp("1", "", 2)}
        assert migrated.revision(2).models == {"form": ModelStamp("2", "", 2), "glass": ModelStamp("1", "", 2)}
    # the file is schema 2 through and through
    assert raw(old, "PRAGMA user_version") == [(2,)]
    assert raw(old, "PRAGMA integrity_check") == [("ok",)] and raw(old, "PRAGMA foreign_key_check") == []
    assert sorted(name for (name,) in raw(old, "SELECT name FROM sqlite_master WHERE type = 'table'")) == sorted(
        name for (name,) in raw(tmp_path / "v2.sqlite3", "SELECT name FROM sqlite_master WHERE type = 'table'"))
    assert raw(old, "SELECT sql FROM sqlite_master ORDER BY name") == raw(
        tmp_path / "v2.sqlite3", "SELECT sql FROM sqlite_master ORDER BY name")
    assert dict(raw(old, "SELECT sha256, codec FROM blob_bytes"))[STEP.sha256] == "zstd"
    repeats = "SELECT count(*) FROM value_changes WHERE old_value = x''"  # old values that repeat the previous new
    assert raw(old, repeats) == raw(tmp_path / "v2.sqlite3", repeats) == [(7,)]
    conn = sqlite3.connect(old)
    try:
        with pytest.raises(sqlite3.IntegrityError, match=r"^journal: value_changes are append-only$"):
            conn.execute("DELETE FROM value_changes")
    finally:
        conn.close()
    with Journal(old) as again:  # opened again: nothing left to migrate, and it takes new revisions
        assert again.commit(changes=[("form.count", 4, 5)], models={"form": ModelStamp("3", "ab")}).revision == 5


def test_a_schema_1_journal_that_cannot_be_migrated_is_left_unchanged(tmp_path):
    path = tmp_path / "v1.sqlite3"
    write_v1(path)
    conn = sqlite3.connect(path)
    conn.execute("DROP TRIGGER value_changes_no_update")
    conn.execute("UPDATE value_changes SET new_value = x'ffff' WHERE revision = 2 AND path_id = 1")
    conn.commit()
    conn.close()
    before = raw(path, "SELECT type, name, sql FROM sqlite_master ORDER BY name")
    for _ in range(2):
        with pytest.raises(JournalError) as exc:
            Journal(path)
        assert exc.value.message.startswith(
            f"journal: {path} has schema version 1 and cannot be migrated to version 2: revision 2, path 1: "
            f"a stored value is not a loom.v1.Value message: ")
        assert exc.value.message.endswith("; the file is unchanged")
        assert raw(path, "PRAGMA user_version") == [(1,)]
        assert raw(path, "SELECT type, name, sql FROM sqlite_master ORDER BY name") == before
        assert raw(path, "SELECT count(*) FROM value_changes") == [(sum(len(h[0]) for h in HISTORY),)]
