"""The journal: every committed propagation, one revision each, in SQLite.

One database file (the solver keeps it at ``<state_dir>/journal.sqlite3``) in WAL
mode with ``synchronous=FULL``: once :meth:`Journal.commit` returns, the revision
survives a SIGKILL of the process and a power loss.  A revision is written in one
transaction, so a reader sees all of it or none of it::

    with Journal(state_dir / "journal.sqlite3") as journal:
        record = journal.commit(
            change_set=[ChangeEntry("form.b_pillar_scale", 1.4)],
            changes=[ValueChangeEntry("form.b_pillar_scale", 1.0, 1.4),
                     ValueChangeEntry("glass.mass", 4.1, 4.6, unit="kg")],
            author="alice", message="taller B-pillar", base_revision=journal.head(),
        )
        journal.state()            # {"form.b_pillar_scale": 1.4, "glass.mass": 4.6}
        journal.diff(0, record.revision)

Values go in and come out as plain Python (``float``, ``int``, ``bool``, ``str``,
``numpy.ndarray``, :class:`loom.Blob`) and are stored as serialized
``loom.v1.Value`` messages, so the kind survives: give an entry ``type=ValueType.CHOICE``
to store a choice rather than text, and read entries carry the kind they were
stored with.  Blobs are content-addressed: their bytes are stored once, keyed by
SHA-256, and value rows keep the hash only.

Revisions are numbered 1, 2, 3 ... without gaps and are never changed once
written: the schema refuses updates and deletes.  The schema and the durability
tests are described in docs/journal.md.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import threading
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from types import TracebackType
from typing import Any

from ._exceptions import ConflictError, JournalError, NotFoundError, ValidationError
from .types import Blob, ValueType
from .v1 import parameter_pb2 as pb
from .codec import from_proto, kind_of, to_proto
from .values import same

#: The schema this module writes, kept in ``PRAGMA user_version``.
SCHEMA_VERSION = 1
#: How long a connection waits for another process's write lock, in milliseconds.
BUSY_TIMEOUT_MS = 10_000
_EMPTY_SHA256 = hashlib.sha256(b"").hexdigest()
_WHO = "journal"

_SCHEMA = tuple(statement.strip() for statement in """
CREATE TABLE revisions (
    revision     INTEGER PRIMARY KEY CHECK (revision >= 1),
    committed_at TEXT    NOT NULL,
    author       TEXT    NOT NULL,
    message      TEXT    NOT NULL,
    change_count INTEGER NOT NULL CHECK (change_count >= 0)
);
CREATE TABLE blobs (
    sha256     TEXT    PRIMARY KEY,
    media_type TEXT    NOT NULL,
    size_bytes INTEGER NOT NULL,
    data       BLOB    NOT NULL
);
CREATE TABLE paths (
    id   INTEGER PRIMARY KEY,
    path TEXT    NOT NULL UNIQUE
);
CREATE TABLE value_changes (
    revision  INTEGER NOT NULL REFERENCES revisions (revision),
    path_id   INTEGER NOT NULL REFERENCES paths (id),
    unit      TEXT    NOT NULL,
    old_value BLOB,
    new_value BLOB    NOT NULL,
    old_blob  TEXT    REFERENCES blobs (sha256),
    new_blob  TEXT    REFERENCES blobs (sha256),
    UNIQUE (path_id, revision)
);
CREATE INDEX value_changes_by_revision ON value_changes (revision);
CREATE TABLE change_sets (
    revision INTEGER NOT NULL REFERENCES revisions (revision),
    position INTEGER NOT NULL,
    path     TEXT    NOT NULL,
    unit     TEXT    NOT NULL,
    value    BLOB    NOT NULL,
    blob     TEXT    REFERENCES blobs (sha256),
    PRIMARY KEY (revision, position)
);
CREATE TABLE timings (
    revision    INTEGER NOT NULL REFERENCES revisions (revision),
    position    INTEGER NOT NULL,
    model       TEXT    NOT NULL,
    seconds     REAL    NOT NULL,
    evaluations INTEGER NOT NULL,
    PRIMARY KEY (revision, position)
);
CREATE TABLE model_versions (
    revision INTEGER NOT NULL REFERENCES revisions (revision),
    model    TEXT    NOT NULL,
    version  TEXT    NOT NULL,
    PRIMARY KEY (revision, model)
);
CREATE TRIGGER revisions_without_gaps BEFORE INSERT ON revisions
WHEN NEW.revision IS NOT (SELECT coalesce(max(revision), 0) + 1 FROM revisions)
BEGIN SELECT RAISE(ABORT, 'journal: revision numbers must follow each other without gaps'); END
""".split(";\n"))
_APPEND_ONLY = ("revisions", "value_changes", "change_sets", "timings", "model_versions", "blobs")

# The latest row of every path at or before :n, one index seek per path.
_STATE_SQL = """
SELECT p.path, v.unit, v.new_value, b.data
FROM paths AS p
JOIN value_changes AS v
  ON v.path_id = p.id
 AND v.revision = (SELECT max(w.revision) FROM value_changes AS w
                   WHERE w.path_id = p.id AND w.revision <= :n)
LEFT JOIN blobs AS b ON :blob_data AND b.sha256 = v.new_blob
{where}
ORDER BY p.path
"""




# -- records ---------------------------------------------------------------------
def _values_equal(a: Any, b: Any) -> bool:
    return (a is None and b is None) or (a is not None and b is not None and same(a, b))


@dataclass(frozen=True, eq=False)
class ChangeEntry:
    """One entry of a change set as requested, after unit conversion.

    ``type`` tells the journal which kind to store (text or choice, real or
    integer); entries read back carry the kind they were stored with.  Entries
    compare by path, unit and value (arrays elementwise), not by ``type``.
    """

    path: str
    value: Any
    unit: str = ""
    type: ValueType | None = None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ChangeEntry):
            return NotImplemented
        return (self.path, self.unit) == (other.path, other.unit) and _values_equal(self.value, other.value)

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, eq=False)
class ValueChangeEntry:
    """One value that changed; ``old`` is None when the path had no value yet.

    ``type`` and equality as in :class:`ChangeEntry`.
    """

    path: str
    old: Any
    new: Any
    unit: str = ""
    type: ValueType | None = None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ValueChangeEntry):
            return NotImplemented
        return ((self.path, self.unit) == (other.path, other.unit)
                and _values_equal(self.old, other.old)
                and _values_equal(self.new, other.new))

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class TimingEntry:
    """Time spent in one model during one propagation, summed over loop sweeps."""

    model: str
    seconds: float
    evaluations: int = 1


@dataclass(frozen=True, eq=False)
class RevisionRecord:
    """A committed revision as the journal keeps it.

    ``changes`` is empty when the revision was listed without its changes;
    ``change_count`` always says how many values changed.
    """

    revision: int
    committed_at: datetime
    author: str
    message: str
    change_set: tuple[ChangeEntry, ...]
    changes: tuple[ValueChangeEntry, ...]
    timings: tuple[TimingEntry, ...]
    change_count: int
    #: model name -> the version it published, when the solver recorded it.
    model_versions: Mapping[str, str] = field(default_factory=dict)


# -- encoding --------------------------------------------------------------------
@dataclass(slots=True)
class _Encoded:
    value: bytes
    blob_sha256: str | None
    decoded: Any


def _encode(value: Any, type: ValueType | None, path: str, what: str,
            blobs: dict[str, Blob], refs: dict[str, str], problems: list[str]) -> _Encoded | None:
    """The stored form of ``value``, blob bytes left out.

    A blob with data goes into ``blobs`` (by hash); one given by hash only goes
    into ``refs`` (hash -> path), to be found in the journal when committing.
    """
    try:
        message = to_proto(value, type, blob_data=False)
    except (TypeError, ValueError) as exc:
        problems.append(f"{path}: {what} {value!r} cannot be stored: {exc}")
        return None
    sha: str | None = None
    if isinstance(value, Blob):
        sha = value.sha256
        if value.data or sha == _EMPTY_SHA256:
            if value.digest:  # both given: they must agree (without a digest, sha256 was just computed)
                actual = hashlib.sha256(value.data).hexdigest()
                if actual != sha:
                    problems.append(
                        f"{path}: {what} blob claims sha256 {sha[:12]}, but its data hashes to {actual[:12]}")
                    return None
            blobs.setdefault(sha, value)
        else:
            refs.setdefault(sha, path)
    return _Encoded(message.SerializeToString(), sha, value)


def _decode(raw: bytes, data: bytes | None) -> tuple[Any, ValueType | None]:
    message = pb.Value.FromString(raw)
    value = from_proto(message)
    if isinstance(value, Blob) and data is not None:
        value = Blob(value.media_type, bytes(data), digest=value.sha256, size=len(data))
    return value, kind_of(message)


def _as_timings(timings: Iterable[TimingEntry | tuple[Any, ...]] | Mapping[str, Any]) -> list[TimingEntry]:
    if isinstance(timings, Mapping):
        out = []
        for model, spent in timings.items():
            seconds, evaluations = spent if isinstance(spent, tuple) else (spent, 1)
            out.append(TimingEntry(model, float(seconds), int(evaluations)))
        return out
    return [t if isinstance(t, TimingEntry) else TimingEntry(*t) for t in timings]


def _timestamp(text: str) -> datetime:
    return datetime.fromisoformat(text)


# -- the journal -----------------------------------------------------------------
class Journal:
    """A durable, append-only record of revisions in one SQLite file.

    Safe to share between threads: commits are serialised by a lock (and, across
    processes, by SQLite's write lock), and each thread reads through its own
    connection inside a read transaction, so it sees a consistent snapshot.
    The path must be a file; its parent directories are created.
    """

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._local = threading.local()
        self._connections: list[sqlite3.Connection] = []
        self._closed = False
        self._writer = self._connect()
        try:
            self._create_or_check_schema()
        except BaseException:
            self.close()
            raise

    # -- lifecycle ---------------------------------------------------------------
    def _connect(self) -> sqlite3.Connection:
        try:
            conn = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False,
                                   timeout=BUSY_TIMEOUT_MS / 1000)
        except sqlite3.DatabaseError as exc:
            raise JournalError(f"{_WHO}: {self.path} cannot be opened: {exc}") from exc
        try:
            conn.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
            mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            conn.execute("PRAGMA synchronous = FULL")
            conn.execute("PRAGMA foreign_keys = ON")
        except sqlite3.DatabaseError as exc:
            conn.close()
            raise JournalError(f"{_WHO}: {self.path} is not a journal: {exc}") from exc
        if mode.lower() != "wal":
            conn.close()
            raise JournalError(f"{_WHO}: {self.path} cannot use write-ahead logging (journal_mode is {mode})")
        self._connections.append(conn)
        return conn

    def _create_or_check_schema(self) -> None:
        conn = self._writer
        with self._lock:
            try:
                conn.execute("BEGIN IMMEDIATE")
                version = conn.execute("PRAGMA user_version").fetchone()[0]
                if version == 0:
                    tables = conn.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]
                    if tables:
                        conn.execute("ROLLBACK")
                        raise JournalError(f"{_WHO}: {self.path} is an SQLite database, but not a journal")
                    for statement in _SCHEMA:
                        conn.execute(statement)
                    for table in _APPEND_ONLY:
                        for op in ("UPDATE", "DELETE"):
                            conn.execute(
                                f"CREATE TRIGGER {table}_no_{op.lower()} BEFORE {op} ON {table} "
                                f"BEGIN SELECT RAISE(ABORT, 'journal: {table} are append-only'); END")
                    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
                elif version != SCHEMA_VERSION:
                    conn.execute("ROLLBACK")
                    raise JournalError(f"{_WHO}: {self.path} has schema version {version}; "
                                       f"this Loom reads version {SCHEMA_VERSION}")
                conn.execute("COMMIT")
            except sqlite3.DatabaseError as exc:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
                raise JournalError(f"{_WHO}: {self.path} is not a journal: {exc}") from exc

    def close(self) -> None:
        """Close every connection; the journal cannot be used afterwards."""
        with self._lock:
            self._closed = True
            for conn in self._connections:
                conn.close()
            self._connections.clear()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise JournalError(f"{_WHO}: {self.path} is closed")

    def _reader(self) -> sqlite3.Connection:
        self._check_open()
        conn: sqlite3.Connection | None = getattr(self._local, "conn", None)
        if conn is None:
            with self._lock:
                self._check_open()
                conn = self._connect()
            self._local.conn = conn
        return conn

    def _snapshot(self) -> _Snapshot:
        return _Snapshot(self._reader())

    # -- writing -----------------------------------------------------------------
    def commit(
        self,
        *,
        changes: Iterable[ValueChangeEntry | tuple[Any, ...]],
        change_set: Iterable[ChangeEntry | tuple[Any, ...]] = (),
        author: str = "",
        message: str = "",
        timings: Iterable[TimingEntry | tuple[Any, ...]] | Mapping[str, float | tuple[float, int]] = (),
        model_versions: Mapping[str, str] | None = None,
        base_revision: int | None = None,
    ) -> RevisionRecord:
        """Append the next revision, durably, and return it as :meth:`revision` would.

        With ``base_revision`` the commit is a compare-and-set: it fails with
        :class:`loom.ConflictError` unless the head is that revision when the
        transaction begins.  Bad entries (a path twice, a value that cannot be
        stored, a blob given by hash that the journal does not hold) fail with
        :class:`loom.ValidationError` listing every one; nothing is written then.

        Entries may be given as plain tuples in field order (``(path, old, new, unit)``,
        ``(path, value, unit)``), and ``timings`` as a mapping ``{model: seconds}`` or
        ``{model: (seconds, evaluations)}``.
        """
        changes = [c if isinstance(c, ValueChangeEntry) else ValueChangeEntry(*c) for c in changes]
        change_set = [c if isinstance(c, ChangeEntry) else ChangeEntry(*c) for c in change_set]
        timings = _as_timings(timings)
        problems: list[str] = []
        blobs: dict[str, Blob] = {}
        refs: dict[str, str] = {}
        rows: list[tuple[str, str, _Encoded | None, _Encoded]] = []
        seen: set[str] = set()
        for entry in changes:
            if not isinstance(entry.path, str) or not entry.path:
                problems.append(f"{_WHO}: a changed value has no path")
                continue
            if entry.path in seen:
                problems.append(f"{entry.path}: changes twice in one revision")
                continue
            seen.add(entry.path)
            if entry.new is None:
                problems.append(f"{entry.path}: the new value is missing")
                continue
            old = None if entry.old is None else _encode(
                entry.old, entry.type, entry.path, "old value", blobs, refs, problems)
            new = _encode(entry.new, entry.type, entry.path, "new value", blobs, refs, problems)
            if new is not None and (old is not None or entry.old is None):
                rows.append((entry.path, entry.unit, old, new))
        requested: list[tuple[ChangeEntry, _Encoded]] = []
        for item in change_set:
            if item.value is None:
                problems.append(f"{item.path}: the requested value is missing")
                continue
            enc = _encode(item.value, item.type, item.path, "requested value", blobs, refs, problems)
            if enc is not None:
                requested.append((item, enc))
        versions = dict(model_versions or {})
        if problems:
            raise ValidationError(problems)

        conn = self._writer
        with self._lock:
            self._check_open()
            conn.execute("BEGIN IMMEDIATE")
            committed_at = datetime.now(timezone.utc)
            try:
                head = conn.execute("SELECT coalesce(max(revision), 0) FROM revisions").fetchone()[0]
                if base_revision is not None and base_revision != head:
                    raise ConflictError(
                        f"{_WHO}: base revision {base_revision} is not the head; the head is revision {head}",
                        metadata={"base_revision": str(base_revision), "head_revision": str(head)},
                    )
                revision = head + 1
                _store_blobs(conn, blobs, refs)
                conn.execute(
                    "INSERT INTO revisions (revision, committed_at, author, message, change_count) "
                    "VALUES (?, ?, ?, ?, ?)",
                    (revision, committed_at.isoformat(), author, message, len(rows)))
                conn.executemany("INSERT OR IGNORE INTO paths (path) VALUES (?)", [(r[0],) for r in rows])
                conn.executemany(
                    "INSERT INTO value_changes (revision, path_id, unit, old_value, new_value, old_blob, new_blob) "
                    "VALUES (?, (SELECT id FROM paths WHERE path = ?), ?, ?, ?, ?, ?)",
                    [(revision, path, unit, None if old is None else old.value, new.value,
                      None if old is None else old.blob_sha256, new.blob_sha256)
                     for path, unit, old, new in rows])
                conn.executemany(
                    "INSERT INTO change_sets (revision, position, path, unit, value, blob) VALUES (?, ?, ?, ?, ?, ?)",
                    [(revision, i, item.path, item.unit, enc.value, enc.blob_sha256)
                     for i, (item, enc) in enumerate(requested)])
                conn.executemany(
                    "INSERT INTO timings (revision, position, model, seconds, evaluations) VALUES (?, ?, ?, ?, ?)",
                    [(revision, i, t.model, float(t.seconds), int(t.evaluations)) for i, t in enumerate(timings)])
                conn.executemany(
                    "INSERT INTO model_versions (revision, model, version) VALUES (?, ?, ?)",
                    [(revision, m, str(v)) for m, v in versions.items()])
                conn.execute("COMMIT")
            except BaseException:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
                raise

        def stored(enc: _Encoded) -> tuple[Any, ValueType | None]:
            value, kind = _decode(enc.value, None)
            return (enc.decoded if isinstance(enc.decoded, Blob) else value), kind

        out_changes = []
        for path, unit, old, new in sorted(rows, key=lambda row: row[0]):
            new_value, kind = stored(new)
            out_changes.append(ValueChangeEntry(path, None if old is None else stored(old)[0], new_value, unit, kind))
        out_set = []
        for item, enc in requested:
            value, kind = stored(enc)
            out_set.append(ChangeEntry(item.path, value, item.unit, kind))
        return RevisionRecord(
            revision=revision, committed_at=committed_at, author=author, message=message,
            change_set=tuple(out_set), changes=tuple(out_changes),
            timings=tuple(TimingEntry(t.model, float(t.seconds), int(t.evaluations)) for t in timings),
            change_count=len(rows), model_versions=versions,
        )

    # -- reading -----------------------------------------------------------------
    def head(self) -> int:
        """The newest revision; 0 when the journal is empty."""
        with self._snapshot() as conn:
            return _head(conn)

    def state(self, revision: int | None = None, *, paths: Iterable[str] | None = None,
              blob_data: bool = True) -> dict[str, Any]:
        """The latest value of every path at or before ``revision`` (default: the head).

        Only paths the journal ever wrote appear, sorted; ``paths`` restricts the
        answer to those (unknown ones are left out).  Revision 0 is the empty state.
        """
        with self._snapshot() as conn:
            n = _check_revision(conn, revision, allow_zero=True)
            return {path: latest.value for path, latest in _state(conn, n, paths, blob_data).items()}

    def revision(self, n: int, *, blob_data: bool = True) -> RevisionRecord:
        """Revision ``n`` with every change; :class:`loom.NotFoundError` if there is none."""
        with self._snapshot() as conn:
            _check_revision(conn, n, allow_zero=False)
            return _records(conn, n, n, include_changes=True, blob_data=blob_data)[0]

    def revisions(self, *, limit: int = 0, include_changes: bool = False,
                  blob_data: bool = False, upto: int | None = None) -> list[RevisionRecord]:
        """The revisions, newest first, from ``upto`` (the head when None) down; at most ``limit`` (0: all).

        Without ``include_changes`` each record's ``changes`` is empty and only
        ``change_count`` says how many there were.
        """
        with self._snapshot() as conn:
            head = _head(conn) if upto is None else min(upto, _head(conn))
            if head <= 0:
                return []
            low = max(1, head - limit + 1) if limit > 0 else 1
            return _records(conn, low, head, include_changes=include_changes, blob_data=blob_data)[::-1]

    def diff(self, a: int, b: int, *, blob_data: bool = False) -> list[ValueChangeEntry]:
        """Every path whose value differs between ``state(a)`` and ``state(b)``, sorted.

        ``old`` is the value at ``a`` (None if the path had none yet), ``new``
        the value at ``b``.  Blobs compare by hash; they carry their bytes only with
        ``blob_data``.
        """
        with self._snapshot() as conn:
            na = _check_revision(conn, a, allow_zero=True)
            nb = _check_revision(conn, b, allow_zero=True)
            before = _state(conn, na, None, blob_data)
            after = _state(conn, nb, None, blob_data)
        out = []
        for path in sorted(before.keys() | after.keys()):
            old, new = before.get(path), after.get(path)
            if old is not None and new is not None and (old.stored == new.stored or same(old.value, new.value)):
                continue
            either = new if new is not None else old
            assert either is not None
            out.append(ValueChangeEntry(path, None if old is None else old.value, None if new is None else new.value,
                                        either.unit, either.kind))
        return out

    def blob(self, sha256: str) -> Blob:
        """The blob with this hash and its bytes; :class:`loom.NotFoundError` if the journal has none."""
        with self._snapshot() as conn:
            row = conn.execute("SELECT media_type, data FROM blobs WHERE sha256 = ?", (sha256,)).fetchone()
        if row is None:
            raise NotFoundError(f"{_WHO}: no blob with sha256 {sha256}", metadata={"sha256": sha256})
        return Blob(row[0], bytes(row[1]), digest=sha256, size=len(row[1]))


def _store_blobs(conn: sqlite3.Connection, blobs: Mapping[str, Blob], refs: Mapping[str, str]) -> None:
    """Store each blob's bytes once; every blob given by hash only must be there already."""
    conn.executemany("INSERT OR IGNORE INTO blobs (sha256, media_type, size_bytes, data) VALUES (?, ?, ?, ?)",
                     [(sha, blob.media_type, len(blob.data), blob.data) for sha, blob in blobs.items()])
    missing = [f"{path}: blob {sha} was given by hash only, and the journal does not hold it"
               for sha, path in refs.items()
               if sha not in blobs and conn.execute("SELECT 1 FROM blobs WHERE sha256 = ?", (sha,)).fetchone() is None]
    if missing:
        raise ValidationError(missing)


class _Snapshot:
    """A read transaction: every query inside sees the same committed revisions."""

    def __init__(self, conn: sqlite3.Connection) -> None:
        self.conn = conn

    def __enter__(self) -> sqlite3.Connection:
        self.conn.execute("BEGIN DEFERRED")
        return self.conn

    def __exit__(self, *exc: object) -> None:
        self.conn.execute("COMMIT")


def _head(conn: sqlite3.Connection) -> int:
    return int(conn.execute("SELECT coalesce(max(revision), 0) FROM revisions").fetchone()[0])


def _check_revision(conn: sqlite3.Connection, revision: int | None, *, allow_zero: bool) -> int:
    head = _head(conn)
    if revision is None:
        return head
    low = 0 if allow_zero else 1
    if isinstance(revision, bool) or not isinstance(revision, int) or not low <= revision <= head:
        raise NotFoundError(f"{_WHO}: no revision {revision!r}; the head is revision {head}",
                            metadata={"revision": str(revision), "head_revision": str(head)})
    return revision


@dataclass(frozen=True, slots=True)
class _Latest:
    value: Any
    kind: ValueType | None
    unit: str
    stored: bytes


def _state(conn: sqlite3.Connection, n: int, paths: Iterable[str] | None, blob_data: bool) -> dict[str, _Latest]:
    params: dict[str, Any] = {"n": n, "blob_data": blob_data}
    where = ""
    if paths is not None:
        where = "WHERE p.path IN (SELECT value FROM json_each(:paths))"
        params["paths"] = json.dumps(list(paths))
    out: dict[str, _Latest] = {}
    for path, unit, stored, data in conn.execute(_STATE_SQL.format(where=where), params):
        value, kind = _decode(stored, data)
        out[path] = _Latest(value, kind, unit, stored)
    return out


def _records(conn: sqlite3.Connection, low: int, high: int, *, include_changes: bool,
             blob_data: bool) -> list[RevisionRecord]:
    """Revisions ``low`` to ``high``, oldest first, each with its change set and timings."""
    span = (low, high)
    change_sets: dict[int, list[ChangeEntry]] = {}
    for rev, path, unit, value, data in conn.execute(
            "SELECT c.revision, c.path, c.unit, c.value, b.data FROM change_sets AS c "
            "LEFT JOIN blobs AS b ON ? AND b.sha256 = c.blob "
            "WHERE c.revision BETWEEN ? AND ? ORDER BY c.revision, c.position", (blob_data, *span)):
        decoded, kind = _decode(value, data)
        change_sets.setdefault(rev, []).append(ChangeEntry(path, decoded, unit, kind))
    timings: dict[int, list[TimingEntry]] = {}
    for rev, model, seconds, evaluations in conn.execute(
            "SELECT revision, model, seconds, evaluations FROM timings "
            "WHERE revision BETWEEN ? AND ? ORDER BY revision, position", span):
        timings.setdefault(rev, []).append(TimingEntry(model, seconds, evaluations))
    versions: dict[int, dict[str, str]] = {}
    for rev, model, version in conn.execute(
            "SELECT revision, model, version FROM model_versions WHERE revision BETWEEN ? AND ? "
            "ORDER BY revision, model", span):
        versions.setdefault(rev, {})[model] = version
    changes: dict[int, list[ValueChangeEntry]] = {}
    if include_changes:
        for rev, path, unit, old, new, old_data, new_data in conn.execute(
                "SELECT v.revision, p.path, v.unit, v.old_value, v.new_value, bo.data, bn.data "
                "FROM value_changes AS v JOIN paths AS p ON p.id = v.path_id "
                "LEFT JOIN blobs AS bo ON ? AND bo.sha256 = v.old_blob "
                "LEFT JOIN blobs AS bn ON ? AND bn.sha256 = v.new_blob "
                "WHERE v.revision BETWEEN ? AND ? ORDER BY v.revision, p.path", (blob_data, blob_data, *span)):
            new_value, kind = _decode(new, new_data)
            old_value = None if old is None else _decode(old, old_data)[0]
            changes.setdefault(rev, []).append(ValueChangeEntry(path, old_value, new_value, unit, kind))
    return [
        RevisionRecord(
            revision=rev, committed_at=_timestamp(at), author=author, message=message,
            change_set=tuple(change_sets.get(rev, ())), changes=tuple(changes.get(rev, ())),
            timings=tuple(timings.get(rev, ())), change_count=count, model_versions=versions.get(rev, {}),
        )
        for rev, at, author, message, count in conn.execute(
            "SELECT revision, committed_at, author, message, change_count FROM revisions "
            "WHERE revision BETWEEN ? AND ? ORDER BY revision", span)
    ]

