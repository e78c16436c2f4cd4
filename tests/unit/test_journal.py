"""The journal: revisions, values with their kinds, blobs, compare-and-set, durability."""

from __future__ import annotations

import hashlib
import importlib.util
import os
import random
import signal
import sqlite3
import struct
import subprocess
import sys
import threading
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pytest

from loom import Blob, ConflictError, NotFoundError, ValidationError, ValueType
from loom import _journal_encoding as encoding
from loom import journal as journal_module
from loom.journal import (
    ChangeEntry,
    Journal,
    JournalError,
    ModelStamp,
    PrunedBlobError,
    RevisionRecord,
    TimingEntry,
    ValueChangeEntry,
)
from loom.values import same

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
WRITER = HERE / "journal_writer.py"
_spec = importlib.util.spec_from_file_location("journal_writer", WRITER)
assert _spec and _spec.loader
writer = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(writer)

MESH = Blob("model/stl", b"solid pane\nendsolid pane\n")


@pytest.fixture
def journal(tmp_path: Path):
    with Journal(tmp_path / "journal.sqlite3") as j:
        yield j


def set_values(journal: Journal, values: dict, **kwargs) -> RevisionRecord:
    """Commit ``values`` as new values, each with its value at the head as the old one."""
    before = journal.state(paths=list(values))
    return journal.commit(changes=[ValueChangeEntry(p, before.get(p), v) for p, v in values.items()], **kwargs)


def raw(path: Path, sql: str, *params) -> list[tuple]:
    conn = sqlite3.connect(path)
    try:
        return conn.execute(sql, params).fetchall()
    finally:
        conn.close()


# -- revisions -----------------------------------------------------------------------
def test_an_empty_journal_has_head_zero_and_no_state(journal):
    assert journal.head() == 0
    assert journal.state() == {}
    assert journal.state(0) == {}
    assert journal.revisions() == []


def test_revisions_are_numbered_from_one_without_gaps(journal):
    numbers = [set_values(journal, {"a.x": float(i)}).revision for i in range(5)]
    assert numbers == [1, 2, 3, 4, 5]
    assert journal.head() == 5
    assert [r.revision for r in journal.revisions()] == [5, 4, 3, 2, 1]


def test_a_revision_keeps_author_message_change_set_timings_and_versions(journal):
    before = datetime.now(timezone.utc)
    record = journal.commit(
        changes=[ValueChangeEntry("form.scale", 1.0, 1.4), ValueChangeEntry("glass.mass", 4.0, 4.5, unit="kg")],
        change_set=[ChangeEntry("form.scale", 1.4, "")],
        author="alice", message="taller B-pillar",
        timings=[TimingEntry("form", 0.25, 1), TimingEntry("glass", 0.0625, 3)],
        model_versions={"form": "2", "glass": "1.3"},
    )
    read = journal.revision(1)
    for r in (record, read):
        assert r.revision == 1
        assert r.author == "alice"
        assert r.message == "taller B-pillar"
        assert r.change_set == (ChangeEntry("form.scale", 1.4),)
        assert r.changes == (ValueChangeEntry("form.scale", 1.0, 1.4), ValueChangeEntry("glass.mass", 4.0, 4.5, "kg"))
        assert r.timings == (TimingEntry("form", 0.25, 1), TimingEntry("glass", 0.0625, 3))
        assert r.model_versions == {"form": "2", "glass": "1.3"}
        assert r.change_count == 2
    assert read.committed_at == record.committed_at
    assert read.committed_at.tzinfo == timezone.utc
    assert before <= read.committed_at <= datetime.now(timezone.utc) + timedelta(seconds=1)


def test_entries_may_be_plain_tuples_and_timings_a_mapping(journal):
    record = journal.commit(changes=[("glass.mass", 4.0, 4.5, "kg"), ("form.material", None, "steel", "",
                                                                      ValueType.CHOICE)],
                            change_set=[("form.scale", 1.4)], timings={"glass": (0.5, 2), "form": 0.25})
    assert journal.revision(record.revision).changes == (
        ValueChangeEntry("form.material", None, "steel"), ValueChangeEntry("glass.mass", 4.0, 4.5, "kg"))
    assert journal.revision(1).changes[0].type is ValueType.CHOICE
    assert record.change_set == (ChangeEntry("form.scale", 1.4),)
    assert journal.revision(1).timings == (TimingEntry("glass", 0.5, 2), TimingEntry("form", 0.25, 1))


def test_commit_returns_changes_sorted_by_path_like_revision(journal):
    record = set_values(journal, {"b.y": 1.0, "a.x": 2.0, "a.w": 3.0})
    assert [c.path for c in record.changes] == ["a.w", "a.x", "b.y"]
    assert journal.revision(1).changes == record.changes


def test_an_unknown_revision_is_not_found(journal):
    set_values(journal, {"a.x": 1.0})
    with pytest.raises(NotFoundError) as exc:
        journal.revision(2)
    assert exc.value.message == "journal: no revision 2; the head is revision 1"
    assert exc.value.metadata == {"revision": "2", "head_revision": "1"}
    with pytest.raises(NotFoundError, match=r"^journal: no revision 0; the head is revision 1$"):
        journal.revision(0)
    with pytest.raises(NotFoundError, match=r"^journal: no revision -1; the head is revision 1$"):
        journal.state(-1)
    with pytest.raises(NotFoundError, match=r"^journal: no revision 3; the head is revision 1$"):
        journal.diff(0, 3)


def test_revisions_lists_newest_first_and_honours_limit(journal):
    for i in range(4):
        set_values(journal, {"a.x": float(i), f"a.y{i}": 1.0}, message=f"m{i}")
    listed = journal.revisions(limit=2)
    assert [(r.revision, r.message, r.change_count, r.changes) for r in listed] == [(4, "m3", 2, ()), (3, "m2", 2, ())]
    full = journal.revisions(include_changes=True)
    assert [r.revision for r in full] == [4, 3, 2, 1]
    assert full[-1].changes == (ValueChangeEntry("a.x", None, 0.0), ValueChangeEntry("a.y0", None, 1.0))


# -- values --------------------------------------------------------------------------
def test_values_come_back_with_the_kind_they_were_stored_with(journal):
    lattice = np.arange(60, dtype=float).reshape(5, 2, 2, 3)
    journal.commit(changes=[
        ValueChangeEntry("m.real", None, 2.5),
        ValueChangeEntry("m.real_from_int", None, 3, type=ValueType.REAL),
        ValueChangeEntry("m.count", None, 7),
        ValueChangeEntry("m.flag", None, True),
        ValueChangeEntry("m.label", None, "left door"),
        ValueChangeEntry("m.material", None, "steel", type=ValueType.CHOICE),
        ValueChangeEntry("m.lattice", None, lattice),
        ValueChangeEntry("m.mesh", None, MESH),
    ])
    state = journal.state()
    assert state["m.real"] == 2.5 and type(state["m.real"]) is float
    assert state["m.real_from_int"] == 3.0 and type(state["m.real_from_int"]) is float
    assert state["m.count"] == 7 and type(state["m.count"]) is int
    assert state["m.flag"] is True
    assert state["m.label"] == "left door"
    assert state["m.material"] == "steel"
    assert state["m.lattice"].shape == (5, 2, 2, 3) and np.array_equal(state["m.lattice"], lattice)
    assert state["m.mesh"] == MESH and state["m.mesh"].data == MESH.data
    kinds = {c.path: c.type for c in journal.revision(1).changes}
    assert kinds == {
        "m.count": ValueType.INTEGER, "m.flag": ValueType.BOOLEAN, "m.label": ValueType.TEXT,
        "m.lattice": ValueType.ARRAY, "m.material": ValueType.CHOICE, "m.mesh": ValueType.BLOB,
        "m.real": ValueType.REAL, "m.real_from_int": ValueType.REAL,
    }


def test_values_are_stored_in_the_journals_own_encoding_not_as_wire_messages(journal, tmp_path):
    journal.commit(changes=[ValueChangeEntry("m.material", None, "glass", type=ValueType.CHOICE),
                            ValueChangeEntry("m.real", None, 1.5), ValueChangeEntry("m.v", None, np.array([1.0, 2.0]))])
    stored = dict(raw(tmp_path / "journal.sqlite3", "SELECT p.path, v.new_value FROM value_changes AS v "
                                                   "JOIN paths AS p ON p.id = v.path_id"))
    assert stored["m.material"] == b"\x05glass"  # the kind (ValueType.CHOICE = 5), then UTF-8
    assert stored["m.real"] == b"\x01" + struct.pack("<d", 1.5)
    assert stored["m.v"] == b"\x06\x01" + struct.pack("<Q", 2) + struct.pack("<2d", 1.0, 2.0)


def test_state_is_the_latest_value_of_every_path_at_or_before_a_revision(journal):
    set_values(journal, {"a.x": 1.0, "a.y": 10.0})
    set_values(journal, {"a.x": 2.0})
    set_values(journal, {"a.z": "new"})
    set_values(journal, {"a.x": 4.0})
    assert journal.state(1) == {"a.x": 1.0, "a.y": 10.0}
    assert journal.state(2) == {"a.x": 2.0, "a.y": 10.0}
    assert journal.state(3) == {"a.x": 2.0, "a.y": 10.0, "a.z": "new"}
    assert journal.state() == journal.state(4) == {"a.x": 4.0, "a.y": 10.0, "a.z": "new"}
    assert list(journal.state()) == ["a.x", "a.y", "a.z"]


def test_state_can_be_restricted_to_some_paths(journal):
    set_values(journal, {"a.x": 1.0, "a.y": 10.0, "b.z": 3.0})
    assert journal.state(paths=["b.z", "a.x", "never.written"]) == {"a.x": 1.0, "b.z": 3.0}
    assert journal.state(paths=[]) == {}


def test_state_is_one_indexed_query_not_a_replay(journal):
    plan = [row[3] for row in journal._writer.execute(
        "EXPLAIN QUERY PLAN " + journal_module._STATE_SQL.format(where=""),
        {"n": 1, "blob_data": True})]
    assert any("SEARCH w USING COVERING INDEX" in step for step in plan), plan
    assert any("SEARCH v USING INDEX" in step for step in plan), plan


# -- blobs ---------------------------------------------------------------------------
def test_blobs_are_stored_once_by_hash_and_value_rows_keep_only_the_hash(journal, tmp_path):
    other = Blob("model/step", b"ISO-10303-21;")
    journal.commit(changes=[ValueChangeEntry("glass.mesh", None, MESH), ValueChangeEntry("glass.step", None, other)],
                   change_set=[ChangeEntry("glass.mesh", MESH)])
    set_values(journal, {"glass.mesh": other})
    set_values(journal, {"glass.mesh": MESH})
    db = tmp_path / "journal.sqlite3"
    assert sorted(raw(db, "SELECT sha256, size_bytes FROM blobs")) == sorted(
        [(MESH.sha256, len(MESH.data)), (other.sha256, len(other.data))])
    for (stored,) in raw(db, "SELECT new_value FROM value_changes UNION ALL SELECT value FROM change_sets"):
        value, kind = encoding.decode(stored)
        assert kind is ValueType.BLOB and value.data == b"" and value.sha256 in (MESH.sha256, other.sha256)
    assert journal.revision(1).change_set[0].value.data == MESH.data
    assert journal.revision(3).changes[0].old.data == other.data


def test_blob_data_is_left_out_when_asked(journal):
    set_values(journal, {"glass.mesh": MESH})
    light = journal.state(blob_data=False)["glass.mesh"]
    assert (light.data, light.sha256, light.size_bytes, light.media_type) == (
        b"", MESH.sha256, len(MESH.data), "model/stl")
    assert light == MESH
    assert journal.revision(1, blob_data=False).changes[0].new.data == b""
    assert journal.revision(1).changes[0].new.data == MESH.data


def test_a_blob_is_read_by_its_hash(journal):
    set_values(journal, {"glass.mesh": MESH})
    blob = journal.blob(MESH.sha256)
    assert (blob.media_type, blob.data) == ("model/stl", MESH.data)
    with pytest.raises(NotFoundError) as exc:
        journal.blob("0" * 64)
    assert exc.value.message == f"journal: no blob with sha256 {'0' * 64}"


def test_a_blob_given_by_hash_only_must_already_be_in_the_journal(journal):
    by_hash = Blob("model/stl", digest=MESH.sha256, size=len(MESH.data))
    with pytest.raises(ValidationError) as exc:
        journal.commit(changes=[ValueChangeEntry("glass.mesh", None, by_hash)])
    assert exc.value.problems == [
        f"glass.mesh: blob {MESH.sha256} was given by hash only, and the journal does not hold it"]
    assert journal.head() == 0
    set_values(journal, {"glass.mesh": MESH})
    journal.commit(changes=[ValueChangeEntry("glass.copy", None, by_hash)])
    assert journal.state()["glass.copy"].data == MESH.data


def test_a_blob_whose_data_does_not_match_its_hash_is_refused(journal):
    forged = Blob("model/stl", b"other bytes", digest=MESH.sha256)
    with pytest.raises(ValidationError) as exc:
        journal.commit(changes=[ValueChangeEntry("glass.mesh", None, forged)])
    actual = hashlib.sha256(b"other bytes").hexdigest()
    assert exc.value.problems == [
        f"glass.mesh: new value blob claims sha256 {MESH.sha256[:12]}, but its data hashes to {actual[:12]}"]


def test_an_empty_blob_is_a_value_like_any_other(journal):
    empty = Blob("text/plain", b"")
    set_values(journal, {"m.note": empty})
    assert journal.state()["m.note"] == empty
    assert journal.blob(empty.sha256).data == b""


# -- refusals ------------------------------------------------------------------------
def test_a_stale_base_revision_is_a_conflict_naming_both_revisions(journal):
    set_values(journal, {"a.x": 1.0})
    set_values(journal, {"a.x": 2.0})
    with pytest.raises(ConflictError) as exc:
        journal.commit(changes=[ValueChangeEntry("a.x", 2.0, 3.0)], base_revision=1)
    assert exc.value.message == "journal: base revision 1 is not the head; the head is revision 2"
    assert exc.value.metadata == {"base_revision": "1", "head_revision": "2"}
    assert exc.value.reason == "STALE_BASE_REVISION"
    assert journal.head() == 2 and journal.state() == {"a.x": 2.0}
    assert journal.commit(changes=[ValueChangeEntry("a.x", 2.0, 3.0)], base_revision=2).revision == 3


class Unstorable:
    def __repr__(self) -> str:
        return "<unstorable>"


def test_bad_entries_are_all_listed_and_nothing_is_written(journal):
    with pytest.raises(ValidationError) as exc:
        journal.commit(
            changes=[ValueChangeEntry("a.x", None, 1.0), ValueChangeEntry("a.x", None, 2.0),
                     ValueChangeEntry("a.y", 1.0, None), ValueChangeEntry("", None, 1.0),
                     ValueChangeEntry("a.z", None, Unstorable())],
            change_set=[ChangeEntry("a.w", None)],
        )
    assert exc.value.problems == [
        "a.x: changes twice in one revision",
        "a.y: the new value is missing",
        "journal: a changed value has no path",
        "a.z: new value <unstorable> cannot be stored: "
        "float() argument must be a string or a real number, not 'Unstorable'",
        "a.w: the requested value is missing",
    ]
    assert journal.head() == 0 and journal.state() == {}


def test_committed_revisions_cannot_be_changed_or_deleted(journal, tmp_path):
    set_values(journal, {"a.x": 1.0, "a.mesh": MESH}, model_versions={"a": "1"})
    set_values(journal, {"a.mesh": Blob("model/stl", b"another mesh")})
    assert journal.prune_blobs(0).blob_count == 1  # a prune on record, and one blob's bytes held
    conn = sqlite3.connect(tmp_path / "journal.sqlite3")
    try:
        for sql, table in [("UPDATE revisions SET author = 'mallory'", "revisions"),
                           ("DELETE FROM value_changes", "value_changes"),
                           ("DELETE FROM blobs", "blobs"),
                           ("UPDATE paths SET path = 'a.y'", "paths"),
                           ("DELETE FROM model_versions", "model_versions"),
                           ("DELETE FROM prunes", "prunes"),
                           ("DELETE FROM pruned_blobs", "pruned_blobs")]:
            with pytest.raises(sqlite3.IntegrityError, match=rf"^journal: {table} are append-only$"):
                conn.execute(sql)
        with pytest.raises(sqlite3.IntegrityError, match=r"^journal: blob_bytes are never changed, only pruned$"):
            conn.execute("UPDATE blob_bytes SET data = x'00'")
        with pytest.raises(sqlite3.IntegrityError,
                           match=r"^journal: blob_bytes are deleted only by pruning, which records them first$"):
            conn.execute("DELETE FROM blob_bytes")
        with pytest.raises(sqlite3.IntegrityError,
                           match=r"^journal: revision numbers must follow each other without gaps$"):
            conn.execute("INSERT INTO revisions VALUES (5, '2026-01-01T00:00:00+00:00', '', '', 0)")
    finally:
        conn.close()


# -- compression and old values -----------------------------------------------------
STEP_TEXT = b"".join(b"#%d = CARTESIAN_POINT('',(%.9f,%.9f,0.));\n" % (i, i / 7, i / 11) for i in range(2000))


def test_blobs_are_stored_compressed_under_the_hash_of_their_uncompressed_bytes(journal, tmp_path):
    step = Blob("model/step", STEP_TEXT)
    set_values(journal, {"form.step": step, "glass.mesh": MESH})
    db = tmp_path / "journal.sqlite3"
    assert sorted(raw(db, "SELECT sha256, media_type, size_bytes FROM blobs")) == sorted(
        [(hashlib.sha256(STEP_TEXT).hexdigest(), "model/step", len(STEP_TEXT)),
         (MESH.sha256, "model/stl", len(MESH.data))])
    stored = dict(raw(db, "SELECT sha256, codec || ' ' || length(data) FROM blob_bytes"))
    codec, size = stored[step.sha256].split()
    assert codec == "zstd" and int(size) * 5 < len(STEP_TEXT)
    assert stored[MESH.sha256] == f"raw {len(MESH.data)}"  # too small to gain from compression
    assert journal.state()["form.step"].data == STEP_TEXT
    assert journal.blob(step.sha256).data == STEP_TEXT
    assert journal.revision(1).changes[0].new.data == STEP_TEXT


def test_damaged_blob_bytes_are_refused_when_read(journal, tmp_path):
    step = Blob("model/step", STEP_TEXT)
    set_values(journal, {"form.step": step})
    conn = sqlite3.connect(tmp_path / "journal.sqlite3")
    try:  # a bit flip inside the compressed frame, past the triggers that refuse it
        conn.execute("DROP TRIGGER blob_bytes_no_update")
        conn.execute("UPDATE blob_bytes SET data = ?", (journal_module._blobstore.pack("model/step", b"x" * 500)[1],))
        conn.commit()
    finally:
        conn.close()
    with pytest.raises(JournalError) as exc:
        journal.blob(step.sha256)
    assert exc.value.message == (f"journal: blob {step.sha256} reads back as bytes with sha256 "
                                 f"{hashlib.sha256(b'x' * 500).hexdigest()}; the file is damaged")


def test_an_old_value_that_repeats_the_previous_new_value_is_not_stored_again(journal, tmp_path):
    v = np.arange(300.0)
    set_values(journal, {"a.v": v, "a.m": MESH})
    set_values(journal, {"a.v": v + 1, "a.m": Blob("model/stl", b"other")})  # old = the previous new ones
    journal.commit(changes=[ValueChangeEntry("a.v", v * 7, v + 2)])  # an old value that is not: stored as given
    rows = raw(tmp_path / "journal.sqlite3", "SELECT v.revision, p.path, length(v.old_value), v.old_blob "
                                              "FROM value_changes AS v JOIN paths AS p ON p.id = v.path_id "
                                              "ORDER BY 1, 2")
    assert rows == [(1, "a.m", None, None), (1, "a.v", None, None), (2, "a.m", 0, MESH.sha256), (2, "a.v", 0, None),
                    (3, "a.v", 1 + 1 + 8 + 8 * 300, None)]
    olds = {(r.revision, c.path): c.old for r in journal.revisions(include_changes=True, blob_data=True)
            for c in r.changes}
    assert olds[(1, "a.v")] is None
    assert np.array_equal(olds[(2, "a.v")], v) and np.array_equal(olds[(3, "a.v")], v * 7)
    assert olds[(2, "a.m")].data == MESH.data
    assert journal.revision(2).changes == (ValueChangeEntry("a.m", MESH, Blob("model/stl", b"other")),
                                           ValueChangeEntry("a.v", v, v + 1))


# -- pruning -------------------------------------------------------------------------
def meshes(n: int) -> list[Blob]:
    return [Blob("model/stl", (f"mesh {i} ".encode() * 400)) for i in range(n)]


def test_pruning_drops_old_blob_bytes_and_keeps_every_value(journal, tmp_path):
    ms = meshes(5)
    for i, m in enumerate(ms):  # mesh i is new at revision i + 1, and old at revision i + 2
        set_values(journal, {"glass.mesh": m, "glass.x": float(i)}, change_set=[ChangeEntry("glass.x", float(i))])
    stored = dict(raw(tmp_path / "journal.sqlite3", "SELECT sha256, length(data) FROM blob_bytes"))
    report = journal.prune_blobs(keep_revisions=2)  # keeps the head state's and revisions 4 and 5's: meshes 2-4
    assert (report.prune, report.head_revision, report.keep_revisions, report.blob_count, report.held) == (1, 5, 2, 2, 3)
    assert report.stored_bytes == stored[ms[0].sha256] + stored[ms[1].sha256]
    assert sorted(raw(tmp_path / "journal.sqlite3", "SELECT sha256 FROM blob_bytes")) == sorted(
        (m.sha256,) for m in ms[2:])
    assert raw(tmp_path / "journal.sqlite3", "SELECT prune, sha256 FROM pruned_blobs ORDER BY 2") == sorted(
        (1, m.sha256) for m in ms[:2])
    # every value is still there, by hash
    assert [journal.state(n, blob_data=False)["glass.mesh"] for n in range(1, 6)] == ms
    assert [journal.state(n, paths=["glass.x"])["glass.x"] for n in range(1, 6)] == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert journal.diff(1, 5) == [ValueChangeEntry("glass.mesh", ms[0], ms[4]), ValueChangeEntry("glass.x", 0.0, 4.0)]
    assert len(journal.revisions(include_changes=True)) == 5
    assert journal.state()["glass.mesh"].data == ms[4].data
    assert journal.revision(4).changes[0].old.data == ms[2].data
    # the bytes of a pruned blob are not
    with pytest.raises(PrunedBlobError) as exc:
        journal.state(1)
    assert exc.value.message == (f"journal: blob {ms[0].sha256} of glass.mesh at revision 1 was pruned; "
                                 f"the journal keeps its hash, media type and size, not its bytes")
    assert exc.value.metadata == {"sha256": ms[0].sha256, "path": "glass.mesh", "revision": "1"}
    assert isinstance(exc.value, NotFoundError) and exc.value.reason == "BLOB_PRUNED"
    with pytest.raises(PrunedBlobError, match=rf"^journal: blob {ms[1].sha256} of glass.mesh at revision 2 was"):
        journal.revision(2)
    with pytest.raises(PrunedBlobError, match=rf"^journal: blob {ms[1].sha256} of glass.mesh at revision 3 was"):
        journal.revision(3)  # the old value of revision 3
    with pytest.raises(PrunedBlobError) as exc:
        journal.blob(ms[1].sha256)
    assert exc.value.message == (f"journal: blob {ms[1].sha256} of glass.mesh at revision 3 was pruned; "
                                 f"the journal keeps its hash, media type and size, not its bytes")
    assert journal.revision(2, blob_data=False).changes[0].new == ms[1]


def test_pruning_keeps_the_head_states_blobs_however_old(journal):
    ms = meshes(2)
    set_values(journal, {"form.step": Blob("model/step", STEP_TEXT), "glass.mesh": ms[0]})
    for i in range(4):
        set_values(journal, {"glass.mesh": ms[(i + 1) % 2], "glass.x": float(i)})
    report = journal.prune_blobs(keep_revisions=0)
    assert (report.blob_count, report.held) == (1, 2)  # ms[0]: neither in the head state nor kept
    assert journal.state()["form.step"].data == STEP_TEXT  # written in revision 1, still in force
    assert journal.prune_blobs(keep_revisions=0) == journal_module.PruneReport(0, 5, 0, 0, 0, 2)  # nothing more


def test_a_pruned_blob_committed_again_is_stored_again_but_not_by_hash_alone(journal):
    ms = meshes(2)
    set_values(journal, {"glass.mesh": ms[0]})
    set_values(journal, {"glass.mesh": ms[1]})
    journal.prune_blobs(keep_revisions=0)
    with pytest.raises(ValidationError) as exc:
        journal.commit(changes=[ValueChangeEntry("glass.copy", None, Blob("model/stl", digest=ms[0].sha256))])
    assert exc.value.problems == [
        f"glass.copy: blob {ms[0].sha256} was given by hash only, and its bytes were pruned from the journal"]
    set_values(journal, {"glass.mesh": ms[0]})
    assert journal.state(1)["glass.mesh"].data == ms[0].data  # the bytes are back for every revision using them
    assert journal.blob(ms[0].sha256).data == ms[0].data


def test_prune_refuses_a_bad_count(journal):
    for bad in (-1, 1.5, True, "2"):
        with pytest.raises(ValidationError) as exc:
            journal.prune_blobs(bad)
        assert exc.value.problems == [f"journal: keep_revisions must be a whole number >= 0, not {bad!r}"]


def test_prune_with_vacuum_gives_the_space_back(journal):
    rng = np.random.default_rng(3)
    for i in range(6):  # incompressible blobs of 100 kB
        set_values(journal, {"glass.mesh": Blob("model/stl", rng.bytes(100_000))})
    before = journal.stats()
    journal.prune_blobs(keep_revisions=1, vacuum=True)
    after = journal.stats()
    assert after.blobs["model/stl"].held == 2  # the head's, and revision 6's old value
    assert before.file_bytes > 600_000 and after.file_bytes < before.file_bytes - 390_000
    assert after.used_bytes == after.file_bytes and journal.state()["glass.mesh"].size_bytes == 100_000


def test_stats_give_bytes_per_revision_and_blobs_per_media_type(journal):
    assert journal.stats() == journal_module.JournalStats(0, journal.stats().used_bytes, journal.stats().file_bytes,
                                                          0, {}, 0)
    assert journal.stats().bytes_per_revision == 0.0
    ms = meshes(3)
    for m in ms:
        set_values(journal, {"glass.mesh": m, "form.step": Blob("model/step", STEP_TEXT + m.data)})
    journal.prune_blobs(keep_revisions=1)
    stats = journal.stats()
    assert stats.revisions == 3 and stats.prunes == 1
    assert stats.bytes_per_revision == stats.used_bytes / 3 and stats.used_bytes <= stats.file_bytes
    stl, step = stats.blobs["model/stl"], stats.blobs["model/step"]
    assert (stl.count, stl.size_bytes, stl.held, stl.held_bytes) == (3, 3 * len(ms[0].data), 2, 2 * len(ms[0].data))
    assert (step.count, step.held) == (3, 2) and step.ratio > 5 and stl.ratio > 20
    assert stats.value_bytes == sum(len(v) + len(o or b"") for v, o in raw(
        journal.path, "SELECT new_value, old_value FROM value_changes")) + sum(
        len(v) for (v,) in raw(journal.path, "SELECT value FROM change_sets"))


def test_the_maintenance_commands(tmp_path, capsys):
    from loom.cli import main

    path = tmp_path / "journal.sqlite3"
    with Journal(path) as j:
        for m in meshes(3):
            set_values(j, {"glass.mesh": m})
    assert main(["journal", "prune", str(path), "--keep-revisions", "1"]) == 0
    assert capsys.readouterr().out.startswith("dropped the bytes of 1 blobs (")
    assert main(["journal", "stats", str(path), "--json"]) == 0
    figures = __import__("json").loads(capsys.readouterr().out)
    assert figures["revisions"] == 3 and figures["prunes"] == 1 and figures["blobs"]["model/stl"]["held"] == 2
    assert main(["journal", "stats", str(path)]) == 0
    assert "3 revisions" in capsys.readouterr().out
    assert main(["journal", "stats", str(tmp_path / "none.sqlite3")]) == 1
    assert capsys.readouterr().err == f"loom journal: {tmp_path / 'none.sqlite3'}: no such journal\n"


# -- model stamps --------------------------------------------------------------------
FP = {name: hashlib.sha256(name.encode()).hexdigest() for name in ("form 2", "form 3", "glass 1")}


def test_a_revision_records_the_version_and_fingerprint_of_each_model_it_evaluated(journal, tmp_path):
    r1 = journal.commit(changes=[("form.scale", None, 1.0)], timings={"form": 0.1, "glass": 0.2},
                        models={"form": ModelStamp("2", FP["form 2"]), "glass": ("1", FP["glass 1"])})
    assert r1.models == {"form": ModelStamp("2", FP["form 2"], 1), "glass": ModelStamp("1", FP["glass 1"], 1)}
    assert r1.model_versions == {"form": "2", "glass": "1"}
    r2 = journal.commit(changes=[("form.scale", 1.0, 1.2)], timings={"form": 0.1},
                        models={"form": ModelStamp("2", FP["form 2"])})
    r3 = journal.commit(changes=[("form.scale", 1.2, 1.3)], timings={"form": 0.1, "glass": 0.2},
                        models={"form": ModelStamp("3", FP["form 3"]), "glass": ModelStamp("1", FP["glass 1"])})
    r4 = journal.commit(changes=[("cost.x", None, 1.0)], timings={"cost": 0.1})  # a model without a stamp
    for record in (r1, r2, r3, r4):
        read = journal.revision(record.revision)
        assert (read.models, read.model_versions) == (record.models, record.model_versions)
    assert r2.models == {"form": ModelStamp("2", FP["form 2"], 2)}
    assert r3.models == {"form": ModelStamp("3", FP["form 3"], 3), "glass": ModelStamp("1", FP["glass 1"], 3)}
    assert r4.models == {} and r4.model_versions == {}
    assert journal.models() == journal.models(4) == {
        "form": ModelStamp("3", FP["form 3"], 3), "glass": ModelStamp("1", FP["glass 1"], 3)}
    assert journal.models(2) == {"form": ModelStamp("2", FP["form 2"], 2), "glass": ModelStamp("1", FP["glass 1"], 1)}
    assert journal.models(0) == {}
    with pytest.raises(NotFoundError, match=r"^journal: no revision 5; the head is revision 4$"):
        journal.models(5)
    # only the stamps that changed are stored
    assert raw(tmp_path / "journal.sqlite3", "SELECT revision, model, version, fingerprint FROM model_versions "
                                              "ORDER BY 1, 2") == [
        (1, "form", "2", FP["form 2"]), (1, "glass", "1", FP["glass 1"]), (3, "form", "3", FP["form 3"])]


def test_stamping_every_model_with_every_commit_stores_only_what_changed(journal, tmp_path):
    stamps = {f"c{i}": ModelStamp("1", FP["form 2"]) for i in range(1000)}
    for i in range(3):
        journal.commit(changes=[("c0.b", None if i == 0 else float(i - 1), float(i))], timings={"c0": 0.001},
                       models=stamps)
    journal.commit(changes=[("c0.b", 2.0, 3.0)], timings={"c0": 0.001},
                   models={**stamps, "c7": ModelStamp("2", FP["form 3"])})
    journal.commit(changes=[("c0.b", 3.0, 4.0)], model_versions={"c0": "1"}, timings={"c0": 0.001})
    db = tmp_path / "journal.sqlite3"
    assert raw(db, "SELECT revision, count(*) FROM model_versions GROUP BY revision") == [(1, 1000), (4, 1), (5, 1)]
    assert journal.models()["c7"] == ModelStamp("2", FP["form 3"], 4)
    assert journal.models()["c0"] == ModelStamp("1", "", 5)  # a version alone: the fingerprint is unknown
    assert journal.models()["c1"] == ModelStamp("1", FP["form 2"], 1)
    assert journal.revision(2).models == {"c0": ModelStamp("1", FP["form 2"], 2)}


def test_stamps_changed_through_another_journal_object_are_seen(tmp_path):
    path = tmp_path / "journal.sqlite3"
    stamps = {m: ModelStamp("1", "ab") for m in ("m0", "m1")}
    with Journal(path) as first, Journal(path) as second:
        first.commit(changes=[("x.y", None, 1.0)], models=stamps)
        second.commit(changes=[("x.y", 1.0, 2.0)], models={**stamps, "m0": ModelStamp("2", "cd")})
        first.commit(changes=[("x.y", 2.0, 3.0)], models=stamps)  # what `first` gave last, but m0 changed since
        assert first.models() == second.models() == {"m0": ModelStamp("1", "ab", 3), "m1": ModelStamp("1", "ab", 1)}


def test_bad_stamps_are_listed_with_the_other_problems_and_nothing_is_written(journal):
    with pytest.raises(ValidationError) as exc:
        journal.commit(changes=[ValueChangeEntry("a.x", None, None)], model_versions={"form": "2"},
                       models={"form": ModelStamp("2", "AB12"), "glass": ("", "ab"), "": ("1", ""), "cost": 3,
                               "ergo": ("1", "not hex")})
    assert exc.value.problems == [
        "a.x: the new value is missing",
        "form: a stamp is given both in model_versions and in models",
        "form: fingerprint 'AB12' is not a lowercase hexadecimal string",
        "glass: the version must be non-empty text, not ''",
        "journal: a model stamp has no model name ('')",
        "cost: 3 is not a stamp (a ModelStamp, or (version, fingerprint))",
        "ergo: fingerprint 'not hex' is not a lowercase hexadecimal string",
    ]
    assert journal.head() == 0 and journal.models() == {}


# -- diff ----------------------------------------------------------------------------
def test_diff_lists_every_path_that_differs_sorted(journal):
    set_values(journal, {"a.x": 1.0, "a.y": 10.0, "a.mesh": MESH})
    set_values(journal, {"a.x": 2.0, "a.z": "new"})
    set_values(journal, {"a.x": 1.0, "a.y": 11.0})
    assert journal.diff(1, 3) == [ValueChangeEntry("a.y", 10.0, 11.0), ValueChangeEntry("a.z", None, "new")]
    assert journal.diff(3, 1) == [ValueChangeEntry("a.y", 11.0, 10.0), ValueChangeEntry("a.z", "new", None)]
    assert journal.diff(0, 1) == [ValueChangeEntry("a.mesh", None, MESH), ValueChangeEntry("a.x", None, 1.0),
                                  ValueChangeEntry("a.y", None, 10.0)]
    assert journal.diff(2, 2) == []


def test_diff_compares_arrays_elementwise_and_blobs_by_hash(journal):
    set_values(journal, {"a.v": np.array([1.0, 2.0]), "a.mesh": MESH, "a.zero": 0.0})
    set_values(journal, {"a.v": np.array([1.0, 2.0]), "a.mesh": Blob("model/stl", MESH.data), "a.zero": -0.0})
    set_values(journal, {"a.v": np.array([[1.0, 2.0]])})
    assert journal.diff(1, 2) == []
    (change,) = journal.diff(2, 3)
    assert change.path == "a.v" and change.old.shape == (2,) and change.new.shape == (1, 2)
    set_values(journal, {"a.mesh": Blob("model/stl", b"changed")})
    (blob_change,) = journal.diff(3, 4)
    assert blob_change.new.data == b"" and blob_change.new.sha256 == Blob("x", b"changed").sha256
    assert journal.diff(3, 4, blob_data=True)[0].new.data == b"changed"


# -- the file ------------------------------------------------------------------------
def test_the_journal_uses_wal_full_sync_and_foreign_keys(journal, tmp_path):
    set_values(journal, {"a.x": 1.0})
    assert raw(tmp_path / "journal.sqlite3", "PRAGMA journal_mode") == [("wal",)]
    for conn in [journal._writer, journal._reader()]:
        assert conn.execute("PRAGMA synchronous").fetchone() == (2,)  # FULL
        assert conn.execute("PRAGMA foreign_keys").fetchone() == (1,)


def test_a_reopened_journal_has_every_revision(tmp_path):
    path = tmp_path / "state" / "journal.sqlite3"
    with Journal(path) as j:
        set_values(j, {"a.x": 1.0, "a.mesh": MESH})
        set_values(j, {"a.x": 2.0})
    with Journal(path) as j:
        assert j.head() == 2
        assert j.state() == {"a.mesh": MESH, "a.x": 2.0}
        assert set_values(j, {"a.x": 3.0}).revision == 3


def test_a_file_that_is_not_a_journal_is_refused(tmp_path):
    text = tmp_path / "notes.txt"
    text.write_text("x" * 200)
    with pytest.raises(JournalError) as exc:
        Journal(text)
    assert exc.value.message == f"journal: {text} is not a journal: file is not a database"
    other = tmp_path / "other.sqlite3"
    raw(other, "CREATE TABLE t (x)")
    with pytest.raises(JournalError) as exc:
        Journal(other)
    assert exc.value.message == f"journal: {other} is an SQLite database, but not a journal"
    newer = tmp_path / "newer.sqlite3"
    raw(newer, "PRAGMA user_version = 9")
    with pytest.raises(JournalError) as exc:
        Journal(newer)
    assert exc.value.message == f"journal: {newer} has schema version 9; this Loom reads version 2"


def test_a_closed_journal_refuses_use(tmp_path):
    j = Journal(tmp_path / "journal.sqlite3")
    j.close()
    with pytest.raises(JournalError, match=r"^journal: .*journal\.sqlite3 is closed$"):
        j.head()
    with pytest.raises(JournalError, match=r"^journal: .*journal\.sqlite3 is closed$"):
        j.commit(changes=[ValueChangeEntry("a.x", None, 1.0)])


def test_two_journals_on_one_file_share_revisions_and_compare_and_set(tmp_path):
    path = tmp_path / "journal.sqlite3"
    with Journal(path) as first, Journal(path) as second:
        set_values(first, {"a.x": 1.0})
        assert second.head() == 1 and second.state() == {"a.x": 1.0}
        second.commit(changes=[ValueChangeEntry("a.x", 1.0, 2.0)], base_revision=1)
        with pytest.raises(ConflictError, match="^journal: base revision 1 is not the head; the head is revision 2$"):
            first.commit(changes=[ValueChangeEntry("a.x", 1.0, 5.0)], base_revision=1)
        assert first.state() == {"a.x": 2.0}


# -- threads -------------------------------------------------------------------------
def test_commits_from_several_threads_are_numbered_without_gaps(journal):
    def work(t: int) -> None:
        for i in range(20):
            journal.commit(changes=[ValueChangeEntry(f"t{t}.i", None, i), ValueChangeEntry(f"t{t}.v", None, float(i))])

    threads = [threading.Thread(target=work, args=(t,)) for t in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    records = journal.revisions(include_changes=True)
    assert [r.revision for r in records] == list(range(80, 0, -1))
    assert all(r.change_count == len(r.changes) == 2 for r in records)
    assert journal.state() == {f"t{t}.{k}": (19 if k == "i" else 19.0) for t in range(4) for k in ("i", "v")}


def test_compare_and_set_from_racing_threads_lets_exactly_one_win(journal):
    set_values(journal, {"a.x": 0.0})
    start = threading.Barrier(6)
    outcomes: list[str] = []

    def race(t: int) -> None:
        start.wait()
        try:
            journal.commit(changes=[ValueChangeEntry("a.x", 0.0, float(t))], base_revision=1)
            outcomes.append("won")
        except ConflictError as exc:
            outcomes.append(exc.message)

    threads = [threading.Thread(target=race, args=(t,)) for t in range(6)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert sorted(outcomes) == ["journal: base revision 1 is not the head; the head is revision 2"] * 5 + ["won"]
    assert journal.head() == 2


def test_readers_never_see_a_half_written_revision(journal):
    paths = [f"m.p{i}" for i in range(12)]
    done = threading.Event()
    seen: list[str] = []

    def write() -> None:
        for n in range(1, 61):
            journal.commit(changes=[ValueChangeEntry(p, None, np.full(200, float(n))) for p in paths])
        done.set()

    def read() -> None:
        while not done.is_set():
            state = journal.state()
            if state:
                firsts = {float(v[0]) for v in state.values()}
                if len(state) != len(paths) or len(firsts) != 1:
                    seen.append(f"torn state {sorted(firsts)} over {len(state)} paths")
            head = journal.head()
            if head:
                record = journal.revision(head, blob_data=False)
                if not record.change_count == len(record.changes) == len(paths):
                    seen.append(f"revision {head} has {len(record.changes)} changes")

    readers = [threading.Thread(target=read) for _ in range(2)]
    for th in readers:
        th.start()
    write()
    for th in readers:
        th.join()
    assert seen == []
    assert journal.head() == 60


# -- crashes -------------------------------------------------------------------------
def _writer_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    return env


def assert_same_state(got: dict, want: dict) -> None:
    assert list(got) == list(want)
    assert [p for p in want if not same(got[p], want[p])] == []


def _check_journal(path: Path, acked: int) -> int:
    """Every revision in the file is whole and as the writer wrote it; returns the head."""
    assert raw(path, "PRAGMA integrity_check") == [("ok",)]
    assert raw(path, "PRAGMA foreign_key_check") == []
    with Journal(path) as j:
        head = j.head()
        assert head >= acked
        records = j.revisions(include_changes=True, blob_data=True)
        assert [r.revision for r in records] == list(range(head, 0, -1))
        for record in records:
            n = record.revision
            expected = writer.changes_for(n)
            assert record.change_count == len(record.changes) == len(expected) == 6 + n % 3, n
            assert record.changes == tuple(sorted(expected, key=lambda c: c.path)), n
            assert record.change_set == tuple(writer.change_set_for(n)), n
            assert record.message == f"revision {n}"
            mesh = {c.path: c for c in record.changes}["w.mesh"].new
            assert mesh.data == writer.mesh(n).data, n
        assert_same_state(j.state(), writer.state_at(head))
        if head > 3:
            assert_same_state(j.state(head - 2), writer.state_at(head - 2))
    return head


def test_acknowledged_revisions_survive_sigkill_at_random_moments(tmp_path):
    path = tmp_path / "journal.sqlite3"
    rng = random.Random(20240611)
    acked = rounds = unacked = 0
    started = time.monotonic()
    for _ in range(8):
        proc = subprocess.Popen([sys.executable, str(WRITER), str(path)], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=_writer_env(), cwd=tmp_path)
        assert proc.stdout is not None
        lines: list[str] = []
        first = threading.Event()

        def pump(stream=proc.stdout, lines=lines, first=first) -> None:
            for line in stream:
                lines.append(line.strip())
                first.set()
            first.set()

        reader = threading.Thread(target=pump)
        reader.start()
        assert first.wait(15), "the writer acknowledged nothing"
        time.sleep(rng.uniform(0.0, 0.25))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        reader.join()
        proc.stdout.close()
        assert proc.stderr is not None
        stderr = proc.stderr.read()
        proc.stderr.close()
        assert proc.returncode == -signal.SIGKILL, stderr
        numbers = [int(line.split()[1]) for line in lines if line.startswith("acked ")]
        assert numbers == list(range(acked + 1, acked + 1 + len(numbers))), (numbers[:3], acked, stderr)
        assert numbers, stderr
        head = _check_journal(path, numbers[-1])
        unacked += head - numbers[-1]
        acked = head  # a revision committed but killed before its ack is whole too; the next round follows it
        rounds += 1
    assert rounds == 8 and acked > 8
    assert time.monotonic() - started < 30, f"{rounds} rounds, {acked} revisions, {unacked} committed unacknowledged"
