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
            models={"form": ModelStamp("2", "9f86d081884c7d65"), "glass": ModelStamp("1", "60303ae22b998861")},
            author="alice", message="taller B-pillar", base_revision=journal.head(),
        )
        journal.state()            # {"form.b_pillar_scale": 1.4, "glass.mass": 4.6}
        journal.diff(0, record.revision)
        journal.models()           # {"form": ModelStamp("2", "9f86...", revision=1), ...}

Values go in and come out as plain Python (``float``, ``int``, ``bool``, ``str``,
``numpy.ndarray``, :class:`loom.Blob`) and are stored in the journal's own encoding
(:mod:`loom._journal_encoding`: a kind tag and a payload), so the kind survives: give an
entry ``type=ValueType.CHOICE`` to store a choice rather than text, and read entries
carry the kind they were stored with.  Blobs are content-addressed: their bytes are
stored once, keyed by the SHA-256 of the uncompressed bytes, compressed
(:mod:`loom._blobstore`), and value rows keep the hash only.  :meth:`Journal.prune_blobs`
drops the bytes of old blobs and keeps every value.

Revisions are numbered 1, 2, 3 ... without gaps and are never changed once
written: the schema refuses updates and deletes (pruning deletes blob bytes only,
and records what it dropped).  The schema and the durability tests are described
in docs/journal.md.  ``loom journal stats|prune`` runs the
maintenance from a shell.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import re
import socket
import sqlite3
import threading
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from types import TracebackType
from typing import Any

from . import _blobstore
from ._exceptions import ConflictError, JournalError, JournalLocked, NotFoundError, ValidationError
from ._journal_encoding import EncodingError, decode, encode
from .types import Blob, ValueType
from .values import same

#: The schema this module writes, kept in ``PRAGMA user_version``.  Schema-1 files are
#: migrated when opened.
SCHEMA_VERSION = 2
#: How long a connection waits for another process's write lock, in milliseconds.
BUSY_TIMEOUT_MS = 10_000
#: The writer's lock beside the journal: ``journal.sqlite3`` -> ``journal.sqlite3.lock``.
LOCK_SUFFIX = ".lock"
#: Seconds an exclusive opener retries the lock (a :func:`holder` probe holds it shared for an instant).
LOCK_WAIT = 1.0
_EMPTY_SHA256 = hashlib.sha256(b"").hexdigest()
_WHO = "journal"
#: Stored as an old value: "the same as this path's previous new value" (never a value itself).
_AS_BEFORE = b""
_HEX = re.compile(r"[0-9a-f]*")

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
    size_bytes INTEGER NOT NULL CHECK (size_bytes >= 0)
);
CREATE TABLE blob_bytes (
    sha256 TEXT PRIMARY KEY REFERENCES blobs (sha256),
    codec  TEXT NOT NULL,
    data   BLOB NOT NULL
);
CREATE TABLE prunes (
    prune          INTEGER PRIMARY KEY,
    pruned_at      TEXT    NOT NULL,
    head_revision  INTEGER NOT NULL,
    keep_revisions INTEGER NOT NULL,
    blob_count     INTEGER NOT NULL,
    stored_bytes   INTEGER NOT NULL
);
CREATE TABLE pruned_blobs (
    prune  INTEGER NOT NULL REFERENCES prunes (prune),
    sha256 TEXT    NOT NULL REFERENCES blobs (sha256),
    PRIMARY KEY (prune, sha256)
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
    typed    TEXT    NOT NULL DEFAULT '',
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
CREATE INDEX timings_by_model ON timings (model, revision);
CREATE TABLE timing_starts (
    revision      INTEGER NOT NULL REFERENCES revisions (revision),
    position      INTEGER NOT NULL,
    start_seconds REAL    NOT NULL,
    PRIMARY KEY (revision, position)
);
CREATE TABLE model_versions (
    revision    INTEGER NOT NULL REFERENCES revisions (revision),
    model       TEXT    NOT NULL,
    version     TEXT    NOT NULL,
    fingerprint TEXT    NOT NULL,
    PRIMARY KEY (revision, model)
);
CREATE INDEX model_versions_by_model ON model_versions (model, revision);
CREATE TRIGGER revisions_without_gaps BEFORE INSERT ON revisions
WHEN NEW.revision IS NOT (SELECT coalesce(max(revision), 0) + 1 FROM revisions)
BEGIN SELECT RAISE(ABORT, 'journal: revision numbers must follow each other without gaps'); END;
CREATE TRIGGER blob_bytes_no_update BEFORE UPDATE ON blob_bytes
BEGIN SELECT RAISE(ABORT, 'journal: blob_bytes are never changed, only pruned'); END;
CREATE TRIGGER blob_bytes_deleted_by_pruning_only BEFORE DELETE ON blob_bytes
WHEN NOT EXISTS (SELECT 1 FROM pruned_blobs
                 WHERE sha256 = OLD.sha256 AND prune = (SELECT max(prune) FROM prunes))
BEGIN SELECT RAISE(ABORT, 'journal: blob_bytes are deleted only by pruning, which records them first'); END
""".split(";\n"))
#: Tables that refuse every update and delete.  ``blob_bytes`` refuses updates, and
#: deletes of rows the latest prune did not list in ``pruned_blobs``.
_APPEND_ONLY = ("revisions", "paths", "value_changes", "change_sets", "timings", "model_versions", "blobs",
                "prunes", "pruned_blobs", "timing_starts")
#: Added to schema 2 after its release, without a new version: a file without it gains it when opened, and its
#: older revisions simply have no start offsets (``TimingEntry.start`` None).  An older Loom ignores it.
_ADDED_TABLES = {"timing_starts": next(s for s in _SCHEMA if s.startswith("CREATE TABLE timing_starts"))}

# The latest row of every path at or before :n, one index seek per path.
_STATE_SQL = """
SELECT p.path, v.revision, v.unit, v.new_value, v.new_blob, b.codec, b.data
FROM paths AS p
JOIN value_changes AS v
  ON v.path_id = p.id
 AND v.revision = (SELECT max(w.revision) FROM value_changes AS w
                   WHERE w.path_id = p.id AND w.revision <= :n)
LEFT JOIN blob_bytes AS b ON :blob_data AND b.sha256 = v.new_blob
{where}
ORDER BY p.path
"""

# The stamp in force of every model at or before :n.
_STAMPS_SQL = """
SELECT s.model, s.version, s.fingerprint,
       max(s.revision, coalesce((SELECT max(t.revision) FROM timings AS t
                                 WHERE t.model = s.model AND t.revision <= :n), 0))
FROM model_versions AS s
JOIN (SELECT model, max(revision) AS revision FROM model_versions WHERE revision <= :n GROUP BY model) AS last
  ON last.model = s.model AND last.revision = s.revision
ORDER BY s.model
"""

# Every blob a prune keeps: those of the head state and of the revisions after :low.
_KEPT_BLOBS_SQL = """
SELECT new_blob FROM value_changes WHERE revision > :low AND new_blob IS NOT NULL
UNION SELECT old_blob FROM value_changes WHERE revision > :low AND old_blob IS NOT NULL
UNION SELECT blob FROM change_sets WHERE revision > :low AND blob IS NOT NULL
UNION SELECT v.new_blob FROM paths AS p
      JOIN value_changes AS v
        ON v.path_id = p.id
       AND v.revision = (SELECT max(w.revision) FROM value_changes AS w WHERE w.path_id = p.id)
      WHERE v.new_blob IS NOT NULL
"""


# -- records ---------------------------------------------------------------------
def _values_equal(a: Any, b: Any) -> bool:
    return (a is None and b is None) or (a is not None and b is not None and same(a, b))


@dataclass(frozen=True, eq=False)
class ChangeEntry:
    """One entry of a change set as requested, after unit conversion.

    ``type`` tells the journal which kind to store (text or choice, real or
    integer); entries read back carry the kind they were stored with.  ``typed``
    is the entry as its author wrote it when that was in another unit (``"45 ft"``),
    empty otherwise.  Entries compare by path, unit and value (arrays elementwise),
    not by ``type`` or ``typed``.
    """

    path: str
    value: Any
    unit: str = ""
    type: ValueType | None = None
    typed: str = ""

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
    #: Seconds from the start of the propagation to the model's first evaluation; None where the journal did not
    #: record it (revisions written before start offsets were).
    start: float | None = None


@dataclass(frozen=True)
class ModelStamp:
    """Which model computed: its version and the fingerprint of its interface.

    ``fingerprint`` is a lowercase hexadecimal hash the caller computes (the solver:
    a hash of the model's DescribeModel answer); empty when unknown.  ``revision`` is
    filled in on reading: the last revision, at or before the one asked about, that
    evaluated the model or recorded its stamp.  It is ignored when committing.
    """

    version: str
    fingerprint: str = ""
    revision: int = 0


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
    #: model name -> the version it published, for every model with a stamp in :attr:`models`.
    model_versions: Mapping[str, str] = field(default_factory=dict)
    #: model name -> the stamp in force, for the models this revision evaluated (its timings)
    #: and those whose stamp it recorded; each stamp's ``revision`` is this one.
    models: Mapping[str, ModelStamp] = field(default_factory=dict)


@dataclass(frozen=True)
class BlobStats:
    """The blobs of one media type in a journal."""

    #: distinct blobs ever committed, and their bytes uncompressed
    count: int
    size_bytes: int
    #: those whose bytes the journal still holds (not pruned): their bytes uncompressed, and stored
    held: int
    held_bytes: int
    stored_bytes: int

    @property
    def ratio(self) -> float:
        """Uncompressed over stored bytes of the held blobs (1.0 when there are none)."""
        return self.held_bytes / self.stored_bytes if self.stored_bytes else 1.0


@dataclass(frozen=True)
class JournalStats:
    """What a journal holds and what it takes on disk."""

    revisions: int
    #: bytes of the pages in use (what the file needs; pages freed by a prune excluded), and of the whole file
    used_bytes: int
    file_bytes: int
    #: bytes of the stored values (value changes and change sets), blobs' bytes excluded
    value_bytes: int
    #: media type -> its blobs
    blobs: Mapping[str, BlobStats]
    #: how many prunes have dropped blob bytes
    prunes: int

    @property
    def bytes_per_revision(self) -> float:
        """Used bytes over revisions (0.0 for an empty journal)."""
        return self.used_bytes / self.revisions if self.revisions else 0.0


@dataclass(frozen=True)
class PruneReport:
    """What :meth:`Journal.prune_blobs` dropped."""

    #: the prune's number in the journal (0: nothing was dropped, nothing recorded)
    prune: int
    head_revision: int
    keep_revisions: int
    #: blobs whose bytes were dropped, and the stored (compressed) bytes they took
    blob_count: int
    stored_bytes: int
    #: blobs whose bytes the journal still holds
    held: int


class PrunedBlobError(NotFoundError):
    """A blob's bytes were asked for, but :meth:`Journal.prune_blobs` dropped them."""

    reason = "BLOB_PRUNED"

    def __init__(self, sha256: str, path: str, revision: int) -> None:
        super().__init__(
            f"{_WHO}: blob {sha256} of {path} at revision {revision} was pruned; the journal keeps its hash, "
            f"media type and size, not its bytes",
            metadata={"sha256": sha256, "path": path, "revision": str(revision)})
        self.sha256 = sha256
        self.path = path
        self.revision = revision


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
    sha: str | None = None
    if isinstance(value, Blob) and type is not ValueType.CHOICE:
        sha = value.sha256
        if value.data or sha == _EMPTY_SHA256:
            if value.digest:  # both given: they must agree (without a digest, sha256 was just computed)
                actual = hashlib.sha256(value.data).hexdigest()
                if actual != sha:
                    problems.append(
                        f"{path}: {what} blob claims sha256 {sha[:12]}, but its data hashes to {actual[:12]}")
                    return None
    try:
        stored = encode(value, type, sha256=sha)
    except (TypeError, ValueError) as exc:
        problems.append(f"{path}: {what} {value!r} cannot be stored: {exc}")
        return None
    if sha is not None:
        if value.data or sha == _EMPTY_SHA256:
            blobs.setdefault(sha, value)
        else:
            refs.setdefault(sha, path)
    return _Encoded(stored, sha, value)


def _check_blob(sha: str, data: bytes) -> None:
    actual = hashlib.sha256(data).hexdigest()
    if actual != sha:
        raise JournalError(f"{_WHO}: blob {sha} reads back as bytes with sha256 {actual}; the file is damaged",
                           metadata={"sha256": sha})


def _value(raw: bytes, *, sha: str | None, codec: str | None, data: bytes | None, blob_data: bool,
           path: str, revision: int) -> tuple[Any, ValueType]:
    """A stored value, with its blob's bytes put back when ``blob_data``."""
    try:
        value, kind = decode(raw)
    except EncodingError as exc:
        raise JournalError(f"{_WHO}: the value of {path} at revision {revision} cannot be read: {exc}") from exc
    if blob_data and isinstance(value, Blob) and sha is not None:
        if codec is None:
            raise PrunedBlobError(sha, path, revision)
        try:
            content = _blobstore.unpack(codec, data or b"")
        except _blobstore.CodecError as exc:
            raise JournalError(f"{_WHO}: blob {sha} of {path} cannot be read: {exc}",
                               metadata={"sha256": sha}) from exc
        _check_blob(sha, content)
        value = Blob(value.media_type, content, digest=sha, size=len(content))
    return value, kind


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


# -- the writer's lock -------------------------------------------------------------
@dataclass(frozen=True)
class Holder:
    """Who holds a journal for writing: a process on a host, since when, and the address it serves ("" until known)."""

    pid: int
    host: str
    since: datetime
    address: str = ""

    def describe(self) -> str:
        """"pid 4242 on host build-2 since 2025-03-01 14:02:11 UTC, serving 127.0.0.1:50051"."""
        serving = f", serving {self.address}" if self.address else ""
        return f"pid {self.pid} on host {self.host} since {self.since:%Y-%m-%d %H:%M:%S} UTC{serving}"

    def to_json(self) -> str:
        return json.dumps({"pid": self.pid, "host": self.host, "since": self.since.isoformat(),
                           "address": self.address})

    @classmethod
    def from_json(cls, text: str) -> Holder | None:
        try:
            data = json.loads(text)
            return cls(int(data["pid"]), str(data["host"]), datetime.fromisoformat(data["since"]),
                       str(data.get("address", "")))
        except (ValueError, KeyError, TypeError):
            return None


def lock_path(path: Path | str) -> Path:
    """The lock file beside the journal at ``path``."""
    path = Path(path)
    return path.with_name(path.name + LOCK_SUFFIX)


def holder(path: Path | str) -> Holder | None:
    """Who holds the journal at ``path`` for writing; None if nobody does.

    A probe: it takes the lock shared for an instant (an exclusive opener retries
    for :data:`LOCK_WAIT`) and creates nothing.  A holder that has not written its
    record yet is reported with pid 0.
    """
    try:
        fd = os.open(lock_path(path), os.O_RDONLY)
    except FileNotFoundError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _read_holder(fd)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def check_unheld(path: Path | str) -> None:
    """Raise :class:`JournalLocked` naming the holder if a writer holds the journal at ``path`` (a probe)."""
    found = holder(path)
    if found is not None:
        raise _locked(Path(path), found)


def _read_holder(fd: int) -> Holder:
    text = os.pread(fd, 4096, 0).decode(errors="replace")
    return Holder.from_json(text) or Holder(0, "unknown", datetime.fromtimestamp(0, timezone.utc))


def _locked(path: Path, found: Holder) -> JournalLocked:
    who = found.describe() if found.pid else "a process that has not recorded itself yet"
    return JournalLocked(
        f"{_WHO}: {path} is held for writing by another solver: {who} (lock {lock_path(path)}); "
        f"stop that one first (`loom down` where it was started)",
        metadata={"path": str(path), "pid": str(found.pid), "host": found.host,
                  "since": found.since.isoformat(), "address": found.address})


class _WriterLock:
    """An exclusive ``flock`` on the lock file beside the journal, held until :meth:`release` (or the process dies:
    the kernel drops it), and a record of the holder in that file."""

    def __init__(self, path: Path) -> None:
        self.path = lock_path(path)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)  # not inherited by children (PEP 446)
        deadline = time.monotonic() + LOCK_WAIT
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    found = _read_holder(fd)
                    os.close(fd)
                    raise _locked(path, found) from None
                time.sleep(0.02)
        self.fd = fd
        self.holder = Holder(os.getpid(), socket.gethostname(), datetime.now(timezone.utc).replace(microsecond=0))
        self._write()

    def announce(self, address: str) -> None:
        self.holder = Holder(self.holder.pid, self.holder.host, self.holder.since, address)
        self._write()

    def _write(self) -> None:
        data = self.holder.to_json().encode()
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, data, 0)
        os.fsync(self.fd)

    def release(self) -> None:
        os.ftruncate(self.fd, 0)  # no stale record for the next reader
        fcntl.flock(self.fd, fcntl.LOCK_UN)
        os.close(self.fd)


# -- model stamps ----------------------------------------------------------------
@dataclass(frozen=True)
class _Stamps:
    """The stamps in force at ``revision`` (never changed once made), and what the last commit passed."""

    revision: int
    current: Mapping[str, tuple[str, str]]
    last_versions: Mapping[str, Any]
    last_models: Mapping[str, Any]


def _load_stamps(conn: sqlite3.Connection, n: int) -> _Stamps:
    current = {model: (version, fingerprint)
               for model, version, fingerprint, _ in conn.execute(_STAMPS_SQL, {"n": n})}
    return _Stamps(n, current, {}, {})


def _stamp_key(stamp: Any) -> tuple[Any, Any] | None:
    if isinstance(stamp, ModelStamp):
        return stamp.version, stamp.fingerprint
    if isinstance(stamp, str):
        return stamp, ""
    if isinstance(stamp, tuple) and len(stamp) == 2:
        return stamp
    return None


def _changed_stamps(stamps: _Stamps, versions: Mapping[str, Any], models: Mapping[str, Any],
                    problems: list[str]) -> dict[str, tuple[str, str]]:
    """The stamps given that differ from those in force: only those are stored.

    Passing the same mappings as the last commit is one dictionary comparison; else
    the work is one lookup per model given.
    """
    if versions == stamps.last_versions and models == stamps.last_models:
        return {}
    changed: dict[str, tuple[str, str]] = {}
    for model in sorted(versions.keys() & models.keys()):
        problems.append(f"{model}: a stamp is given both in model_versions and in models")
    for given, is_version in ((versions, True), (models, False)):
        for model, stamp in given.items():
            key = (str(stamp), "") if is_version else _stamp_key(stamp)
            if key is not None and stamps.current.get(model) == key:
                continue
            if not isinstance(model, str) or not model:
                problems.append(f"{_WHO}: a model stamp has no model name ({model!r})")
            elif key is None:
                problems.append(f"{model}: {stamp!r} is not a stamp (a ModelStamp, or (version, fingerprint))")
            elif not isinstance(key[0], str) or not key[0]:
                problems.append(f"{model}: the version must be non-empty text, not {key[0]!r}")
            elif not isinstance(key[1], str) or not _HEX.fullmatch(key[1]):
                problems.append(f"{model}: fingerprint {key[1]!r} is not a lowercase hexadecimal string")
            else:
                changed[model] = key
    return changed


# -- the journal -----------------------------------------------------------------
class Journal:
    """A durable, append-only record of revisions in one SQLite file.

    Safe to share between threads: commits are serialised by a lock (and, across
    processes, by SQLite's write lock), and each thread reads through its own
    connection inside a read transaction, so it sees a consistent snapshot.
    The path must be a file; its parent directories are created.  A schema-1
    file is migrated to schema 2 when opened, in one transaction.

    ``exclusive=True`` opens it as its one writer (the solver does): it holds an
    ``flock`` on ``<path>.lock`` until :meth:`close` or its process dies, records
    itself there (pid, host, since when; :meth:`announce` adds the address it
    serves), and raises :class:`JournalLocked` naming the holder if another
    process holds it.  Other openers (``loom journal``, readers) do not take it.
    """

    def __init__(self, path: Path | str, *, exclusive: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer_lock = _WriterLock(self.path) if exclusive else None
        self._lock = threading.Lock()
        self._local = threading.local()
        self._connections: list[sqlite3.Connection] = []
        self._closed = False
        self._stamps: _Stamps | None = None
        try:
            self._writer = self._connect()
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
                if conn.execute("PRAGMA user_version").fetchone()[0] == 1:
                    self._migrate_from_1()
                conn.execute("BEGIN IMMEDIATE")
                version = conn.execute("PRAGMA user_version").fetchone()[0]
                if version == 0:
                    tables = conn.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]
                    if tables:
                        conn.execute("ROLLBACK")
                        raise JournalError(f"{_WHO}: {self.path} is an SQLite database, but not a journal")
                    _create_schema(conn)
                    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
                elif version != SCHEMA_VERSION:
                    conn.execute("ROLLBACK")
                    raise JournalError(f"{_WHO}: {self.path} has schema version {version}; "
                                       f"this Loom reads version {SCHEMA_VERSION}")
                else:
                    _add_missing_tables(conn)
                conn.execute("COMMIT")
            except sqlite3.DatabaseError as exc:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
                raise JournalError(f"{_WHO}: {self.path} is not a journal: {exc}") from exc

    def _migrate_from_1(self) -> None:
        """Rewrite a schema-1 file as schema 2 in one transaction (see :mod:`loom._journal_v1`)."""
        from . import _journal_v1

        conn = self._writer
        conn.execute("PRAGMA foreign_keys = OFF")  # a no-op inside a transaction: set before BEGIN
        try:
            conn.execute("BEGIN IMMEDIATE")
            try:
                if conn.execute("PRAGMA user_version").fetchone()[0] == 1:  # not migrated meanwhile by another
                    _journal_v1.migrate(conn, _create_schema)
                    broken = conn.execute("PRAGMA foreign_key_check").fetchall()
                    if broken:
                        raise _journal_v1.MigrationError(f"{len(broken)} rows refer to rows that do not exist, "
                                                         f"the first in {broken[0][0]}")
                    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
                conn.execute("COMMIT")
            except BaseException:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
                raise
        except (_journal_v1.MigrationError, sqlite3.DatabaseError) as exc:
            raise JournalError(f"{_WHO}: {self.path} has schema version 1 and cannot be migrated to "
                               f"version {SCHEMA_VERSION}: {exc}; the file is unchanged") from exc
        finally:
            conn.execute("PRAGMA foreign_keys = ON")

    def close(self) -> None:
        """Close every connection (and give up the writer's lock); the journal cannot be used afterwards."""
        with self._lock:
            self._closed = True
            for conn in self._connections:
                conn.close()
            self._connections.clear()
            if self._writer_lock is not None:
                self._writer_lock.release()
                self._writer_lock = None

    @property
    def holder(self) -> Holder | None:
        """This journal's record as the writer (``exclusive=True``), else None."""
        return self._writer_lock.holder if self._writer_lock is not None else None

    def announce(self, address: str) -> None:
        """Record in the lock file the address the writer serves, for whoever finds the journal held."""
        if self._writer_lock is None:
            raise JournalError(f"{_WHO}: {self.path} was not opened exclusive; it holds no lock to record in")
        self._writer_lock.announce(address)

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
        starts: Mapping[str, float] | None = None,
        models: Mapping[str, ModelStamp | tuple[str, str]] | None = None,
        model_versions: Mapping[str, str] | None = None,
        base_revision: int | None = None,
    ) -> RevisionRecord:
        """Append the next revision, durably, and return it as :meth:`revision` would.

        With ``base_revision`` the commit is a compare-and-set: it fails with
        :class:`loom.ConflictError` unless the head is that revision when the
        transaction begins.  Bad entries (a path twice, a value that cannot be
        stored, a blob given by hash that the journal does not hold, a malformed
        stamp) fail with :class:`loom.ValidationError` listing every one; nothing
        is written then.

        ``models`` stamps the models this revision evaluated: model name ->
        :class:`ModelStamp` (version and interface fingerprint) or ``(version,
        fingerprint)``.  ``model_versions`` (model name -> version) is the same
        without fingerprints.  A stamp is stored only when it differs from the
        model's stamp in force, so passing every model's stamp with every commit
        costs one comparison, not a row per model.

        Entries may be given as plain tuples in field order (``(path, old, new, unit)``,
        ``(path, value, unit)``), and ``timings`` as a mapping ``{model: seconds}`` or
        ``{model: (seconds, evaluations)}``; ``starts`` ({model: seconds from the propagation's start to
        the model's first evaluation}) fills in the timings' :attr:`TimingEntry.start`.
        """
        changes = [c if isinstance(c, ValueChangeEntry) else ValueChangeEntry(*c) for c in changes]
        change_set = [c if isinstance(c, ChangeEntry) else ChangeEntry(*c) for c in change_set]
        timings = _as_timings(timings)
        if starts:
            timings = [t if t.model not in starts else replace(t, start=float(starts[t.model]))
                       for t in timings]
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
        versions: Mapping[str, Any] = model_versions or {}
        stamps: Mapping[str, Any] = models or {}
        known = self._stamps
        if known is None and (versions or stamps):  # the first commit through this object
            with self._snapshot() as conn:
                known = _load_stamps(conn, _head(conn))
        changed: dict[str, tuple[str, str]] | None = None
        if known is not None and versions == known.last_versions and stamps == known.last_models:
            versions, stamps, changed = known.last_versions, known.last_models, {}  # as last time: nothing to copy
        else:
            versions, stamps = dict(versions), dict(stamps)  # kept, to compare the next commit's with
            if known is not None:
                changed = _changed_stamps(known, versions, stamps, problems)
        if problems:
            raise ValidationError(problems)
        packed = self._pack_new_blobs(blobs)  # compressing takes a while: not under the write lock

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
                if known is None or known.revision != head:  # another thread's or process's commits since
                    known = self._stamps
                    if known is None or known.revision != head:
                        known = _load_stamps(conn, head)
                    changed = _changed_stamps(known, versions, stamps, problems)
                    if problems:
                        raise ValidationError(problems)
                assert changed is not None
                _store_blobs(conn, blobs, packed, refs)
                conn.execute(
                    "INSERT INTO revisions (revision, committed_at, author, message, change_count) "
                    "VALUES (?, ?, ?, ?, ?)",
                    (revision, committed_at.isoformat(), author, message, len(rows)))
                conn.executemany("INSERT OR IGNORE INTO paths (path) VALUES (?)", [(r[0],) for r in rows])
                before = _previous_values(conn, [path for path, _, old, _ in rows if old is not None])
                conn.executemany(
                    "INSERT INTO value_changes (revision, path_id, unit, old_value, new_value, old_blob, new_blob) "
                    "VALUES (?, (SELECT id FROM paths WHERE path = ?), ?, ?, ?, ?, ?)",
                    [(revision, path, unit,
                      None if old is None else _AS_BEFORE if before.get(path) == old.value else old.value,
                      new.value, None if old is None else old.blob_sha256, new.blob_sha256)
                     for path, unit, old, new in rows])
                conn.executemany(
                    "INSERT INTO change_sets (revision, position, path, unit, value, blob, typed) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?)",
                    [(revision, i, item.path, item.unit, enc.value, enc.blob_sha256, item.typed)
                     for i, (item, enc) in enumerate(requested)])
                conn.executemany(
                    "INSERT INTO timings (revision, position, model, seconds, evaluations) VALUES (?, ?, ?, ?, ?)",
                    [(revision, i, t.model, float(t.seconds), int(t.evaluations)) for i, t in enumerate(timings)])
                conn.executemany(
                    "INSERT INTO timing_starts (revision, position, start_seconds) VALUES (?, ?, ?)",
                    [(revision, i, float(t.start)) for i, t in enumerate(timings) if t.start is not None])
                conn.executemany(
                    "INSERT INTO model_versions (revision, model, version, fingerprint) VALUES (?, ?, ?, ?)",
                    [(revision, m, v, fp) for m, (v, fp) in changed.items()])
                conn.execute("COMMIT")
            except BaseException:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
                raise
            current = {**known.current, **changed} if changed else known.current
            self._stamps = _Stamps(revision, current, versions, stamps)

        def stored(enc: _Encoded) -> tuple[Any, ValueType | None]:
            value, kind = decode(enc.value)
            return (enc.decoded if isinstance(enc.decoded, Blob) else value), kind

        out_changes = []
        for path, unit, old, new in sorted(rows, key=lambda row: row[0]):
            new_value, kind = stored(new)
            out_changes.append(ValueChangeEntry(path, None if old is None else stored(old)[0], new_value, unit, kind))
        out_set = []
        for item, enc in requested:
            value, kind = stored(enc)
            out_set.append(ChangeEntry(item.path, value, item.unit, kind, item.typed))
        stamped = {m: ModelStamp(*current[m], revision=revision)
                   for m in sorted({t.model for t in timings} | changed.keys()) if m in current}
        return RevisionRecord(
            revision=revision, committed_at=committed_at, author=author, message=message,
            change_set=tuple(out_set), changes=tuple(out_changes),
            timings=tuple(TimingEntry(t.model, float(t.seconds), int(t.evaluations), t.start) for t in timings),
            change_count=len(rows), model_versions={m: s.version for m, s in stamped.items()}, models=stamped,
        )

    def _pack_new_blobs(self, blobs: Mapping[str, Blob]) -> dict[str, tuple[str, bytes]]:
        """(codec, stored bytes) of every blob whose bytes the journal does not hold yet."""
        if not blobs:
            return {}
        with self._snapshot() as conn:
            held = {sha for (sha,) in conn.execute(
                "SELECT sha256 FROM blob_bytes WHERE sha256 IN (SELECT value FROM json_each(?))",
                (json.dumps(list(blobs)),))}
        return {sha: _blobstore.pack(blob.media_type, blob.data) for sha, blob in blobs.items() if sha not in held}

    def prune_blobs(self, keep_revisions: int, *, vacuum: bool = False) -> PruneReport:
        """Drop the bytes of every blob that neither the head state nor the last ``keep_revisions`` revisions use.

        Every value is kept: value rows keep the blob's hash, media type and size,
        and reading the bytes of a dropped blob raises :class:`PrunedBlobError`
        (a :class:`loom.NotFoundError`) naming the hash, the path and the revision.
        A blob committed again later is stored again.  The prune is one transaction
        and is recorded (``prunes``, ``pruned_blobs``).  Freed pages are reused by
        later revisions; ``vacuum`` also gives them back to the file system (VACUUM
        rewrites the file: it takes a while and needs as much free disk again).
        """
        if isinstance(keep_revisions, bool) or not isinstance(keep_revisions, int) or keep_revisions < 0:
            raise ValidationError([f"{_WHO}: keep_revisions must be a whole number >= 0, not {keep_revisions!r}"])
        conn = self._writer
        with self._lock:
            self._check_open()
            conn.execute("BEGIN IMMEDIATE")
            try:
                head = _head(conn)
                dropped = conn.execute(
                    f"SELECT sha256, length(data) FROM blob_bytes WHERE sha256 NOT IN ({_KEPT_BLOBS_SQL})",
                    {"low": head - keep_revisions}).fetchall()
                prune = 0
                if dropped:
                    stored_bytes = sum(size for _, size in dropped)
                    prune = conn.execute(
                        "INSERT INTO prunes (pruned_at, head_revision, keep_revisions, blob_count, stored_bytes) "
                        "VALUES (?, ?, ?, ?, ?)",
                        (datetime.now(timezone.utc).isoformat(), head, keep_revisions, len(dropped), stored_bytes),
                    ).lastrowid
                    conn.executemany("INSERT INTO pruned_blobs (prune, sha256) VALUES (?, ?)",
                                     [(prune, sha) for sha, _ in dropped])
                    conn.execute("DELETE FROM blob_bytes WHERE sha256 IN "
                                 "(SELECT sha256 FROM pruned_blobs WHERE prune = ?)", (prune,))
                held = conn.execute("SELECT count(*) FROM blob_bytes").fetchone()[0]
                conn.execute("COMMIT")
            except BaseException:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
                raise
            if vacuum:
                conn.execute("VACUUM")
        return PruneReport(prune=int(prune or 0), head_revision=head, keep_revisions=keep_revisions,
                           blob_count=len(dropped), stored_bytes=sum(size for _, size in dropped), held=held)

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
        With ``blob_data``, a blob whose bytes were pruned raises :class:`PrunedBlobError`.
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
        """The blob with this hash and its bytes.

        :class:`loom.NotFoundError` if the journal never held it, :class:`PrunedBlobError`
        if its bytes were pruned.
        """
        with self._snapshot() as conn:
            row = conn.execute("SELECT b.media_type, d.codec, d.data FROM blobs AS b "
                               "LEFT JOIN blob_bytes AS d ON d.sha256 = b.sha256 WHERE b.sha256 = ?",
                               (sha256,)).fetchone()
            if row is not None and row[1] is None:
                path, revision = _a_use_of(conn, sha256)
                raise PrunedBlobError(sha256, path, revision)
        if row is None:
            raise NotFoundError(f"{_WHO}: no blob with sha256 {sha256}", metadata={"sha256": sha256})
        try:
            data = _blobstore.unpack(row[1], row[2])
        except _blobstore.CodecError as exc:
            raise JournalError(f"{_WHO}: blob {sha256} cannot be read: {exc}", metadata={"sha256": sha256}) from exc
        _check_blob(sha256, data)
        return Blob(row[0], data, digest=sha256, size=len(data))

    def models(self, revision: int | None = None) -> dict[str, ModelStamp]:
        """Every model's stamp in force at ``revision`` (default: the head), sorted by model.

        For each model ever stamped: the version and fingerprint recorded last at or
        before ``revision``; the stamp's ``revision`` is the last revision, at or
        before ``revision``, that evaluated the model (named it in its timings) or
        recorded its stamp.  Revision 0 has no stamps.
        """
        with self._snapshot() as conn:
            n = _check_revision(conn, revision, allow_zero=True)
            return {model: ModelStamp(version, fingerprint, last)
                    for model, version, fingerprint, last in conn.execute(_STAMPS_SQL, {"n": n})}

    def stats(self) -> JournalStats:
        """What the journal holds: revisions, bytes in use, value bytes, blobs per media type, prunes."""
        with self._snapshot() as conn:
            revisions = _head(conn)
            pages, free, page = (conn.execute(f"PRAGMA {p}").fetchone()[0]
                                 for p in ("page_count", "freelist_count", "page_size"))
            value_bytes = conn.execute(
                "SELECT (SELECT coalesce(sum(length(new_value) + coalesce(length(old_value), 0)), 0) "
                "        FROM value_changes) + "
                "       (SELECT coalesce(sum(length(value)), 0) FROM change_sets)").fetchone()[0]
            blobs = {media: BlobStats(count, size, held, held_bytes or 0, stored or 0)
                     for media, count, size, held, held_bytes, stored in conn.execute(
                         "SELECT b.media_type, count(*), sum(b.size_bytes), count(d.sha256), "
                         "       sum(CASE WHEN d.sha256 IS NOT NULL THEN b.size_bytes END), sum(length(d.data)) "
                         "FROM blobs AS b LEFT JOIN blob_bytes AS d ON d.sha256 = b.sha256 "
                         "GROUP BY b.media_type ORDER BY b.media_type")}
            prunes = conn.execute("SELECT count(*) FROM prunes").fetchone()[0]
        return JournalStats(revisions=revisions, used_bytes=(pages - free) * page, file_bytes=pages * page,
                            value_bytes=value_bytes, blobs=blobs, prunes=prunes)


def _add_missing_tables(conn: sqlite3.Connection) -> None:
    """Create the tables of :data:`_ADDED_TABLES` that a schema-2 file lacks (inside the caller's transaction)."""
    have = {name for (name,) in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    for table, statement in _ADDED_TABLES.items():
        if table not in have:
            conn.execute(statement)
            for op in ("UPDATE", "DELETE"):
                conn.execute(
                    f"CREATE TRIGGER {table}_no_{op.lower()} BEFORE {op} ON {table} "
                    f"BEGIN SELECT RAISE(ABORT, 'journal: {table} are append-only'); END")


def _create_schema(conn: sqlite3.Connection) -> None:
    """Schema 2's tables, indexes and triggers (inside the caller's transaction)."""
    for statement in _SCHEMA:
        conn.execute(statement)
    for table in _APPEND_ONLY:
        for op in ("UPDATE", "DELETE"):
            conn.execute(
                f"CREATE TRIGGER {table}_no_{op.lower()} BEFORE {op} ON {table} "
                f"BEGIN SELECT RAISE(ABORT, 'journal: {table} are append-only'); END")


def _store_blobs(conn: sqlite3.Connection, blobs: Mapping[str, Blob], packed: dict[str, tuple[str, bytes]],
                 refs: Mapping[str, str]) -> None:
    """Store each blob's bytes once; every blob given by hash only must be held already."""
    conn.executemany("INSERT OR IGNORE INTO blobs (sha256, media_type, size_bytes) VALUES (?, ?, ?)",
                     [(sha, blob.media_type, len(blob.data)) for sha, blob in blobs.items()])
    for sha, blob in blobs.items():  # held when checked before the lock; pruned since?
        if sha not in packed and conn.execute("SELECT 1 FROM blob_bytes WHERE sha256 = ?", (sha,)).fetchone() is None:
            packed[sha] = _blobstore.pack(blob.media_type, blob.data)
    conn.executemany("INSERT OR IGNORE INTO blob_bytes (sha256, codec, data) VALUES (?, ?, ?)",
                     [(sha, codec, data) for sha, (codec, data) in packed.items()])
    missing = []
    for sha, path in refs.items():
        if sha in blobs or conn.execute("SELECT 1 FROM blob_bytes WHERE sha256 = ?", (sha,)).fetchone():
            continue
        if conn.execute("SELECT 1 FROM blobs WHERE sha256 = ?", (sha,)).fetchone():
            missing.append(f"{path}: blob {sha} was given by hash only, and its bytes were pruned from the journal")
        else:
            missing.append(f"{path}: blob {sha} was given by hash only, and the journal does not hold it")
    if missing:
        raise ValidationError(missing)


def _previous_values(conn: sqlite3.Connection, paths: list[str]) -> dict[str, bytes]:
    """path -> its newest stored value, for those of ``paths`` the journal has written."""
    if not paths:
        return {}
    return dict(conn.execute(
        "SELECT p.path, v.new_value FROM paths AS p JOIN value_changes AS v "
        "ON v.path_id = p.id AND v.revision = (SELECT max(w.revision) FROM value_changes AS w WHERE w.path_id = p.id) "
        "WHERE p.path IN (SELECT value FROM json_each(?))", (json.dumps(paths),)).fetchall())


def _a_use_of(conn: sqlite3.Connection, sha256: str) -> tuple[str, int]:
    """(path, revision) of the newest value that is this blob (("", 0) if none is)."""
    row = conn.execute(
        "SELECT p.path, v.revision FROM value_changes AS v JOIN paths AS p ON p.id = v.path_id "
        "WHERE v.new_blob = :sha OR v.old_blob = :sha "
        "UNION ALL SELECT path, revision FROM change_sets WHERE blob = :sha "
        "ORDER BY 2 DESC LIMIT 1", {"sha": sha256}).fetchone()
    return (row[0], row[1]) if row else ("", 0)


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
    for path, revision, unit, stored, sha, codec, data in conn.execute(_STATE_SQL.format(where=where), params):
        value, kind = _value(stored, sha=sha, codec=codec, data=data, blob_data=blob_data, path=path,
                             revision=revision)
        out[path] = _Latest(value, kind, unit, stored)
    return out


def _records(conn: sqlite3.Connection, low: int, high: int, *, include_changes: bool,
             blob_data: bool) -> list[RevisionRecord]:
    """Revisions ``low`` to ``high``, oldest first, each with its change set, timings and stamps."""
    span = {"low": low, "high": high, "blob_data": blob_data}
    change_sets: dict[int, list[ChangeEntry]] = {}
    for rev, path, unit, value, sha, codec, data, typed in conn.execute(
            "SELECT c.revision, c.path, c.unit, c.value, c.blob, b.codec, b.data, c.typed FROM change_sets AS c "
            "LEFT JOIN blob_bytes AS b ON :blob_data AND b.sha256 = c.blob "
            "WHERE c.revision BETWEEN :low AND :high ORDER BY c.revision, c.position", span):
        decoded, kind = _value(value, sha=sha, codec=codec, data=data, blob_data=blob_data, path=path, revision=rev)
        change_sets.setdefault(rev, []).append(ChangeEntry(path, decoded, unit, kind, typed))
    timings: dict[int, list[TimingEntry]] = {}
    for rev, model, seconds, evaluations, start in conn.execute(
            "SELECT t.revision, t.model, t.seconds, t.evaluations, s.start_seconds FROM timings AS t "
            "LEFT JOIN timing_starts AS s ON s.revision = t.revision AND s.position = t.position "
            "WHERE t.revision BETWEEN :low AND :high ORDER BY t.revision, t.position", span):
        timings.setdefault(rev, []).append(TimingEntry(model, seconds, evaluations, start))
    stamps: dict[int, dict[str, ModelStamp]] = {}
    for rev, model, version, fingerprint in conn.execute(
            "SELECT e.revision, e.model, s.version, s.fingerprint "
            "FROM (SELECT revision, model FROM timings WHERE revision BETWEEN :low AND :high "
            "      UNION SELECT revision, model FROM model_versions WHERE revision BETWEEN :low AND :high) AS e "
            "JOIN model_versions AS s ON s.model = e.model AND s.revision = "
            "     (SELECT max(w.revision) FROM model_versions AS w WHERE w.model = e.model AND w.revision <= e.revision) "
            "ORDER BY e.revision, e.model", span):
        stamps.setdefault(rev, {})[model] = ModelStamp(version, fingerprint, rev)
    changes: dict[int, list[ValueChangeEntry]] = {}
    if include_changes:
        for rev, path, unit, old, new, old_sha, new_sha, old_codec, old_data, new_codec, new_data in conn.execute(
                "SELECT v.revision, p.path, v.unit, "
                "       CASE WHEN v.old_value = x'' THEN (SELECT w.new_value FROM value_changes AS w "
                "            WHERE w.path_id = v.path_id AND w.revision < v.revision "
                "            ORDER BY w.revision DESC LIMIT 1) ELSE v.old_value END, "
                "       v.new_value, v.old_blob, v.new_blob, bo.codec, bo.data, bn.codec, bn.data "
                "FROM value_changes AS v JOIN paths AS p ON p.id = v.path_id "
                "LEFT JOIN blob_bytes AS bo ON :blob_data AND bo.sha256 = v.old_blob "
                "LEFT JOIN blob_bytes AS bn ON :blob_data AND bn.sha256 = v.new_blob "
                "WHERE v.revision BETWEEN :low AND :high ORDER BY v.revision, p.path", span):
            new_value, kind = _value(new, sha=new_sha, codec=new_codec, data=new_data, blob_data=blob_data,
                                     path=path, revision=rev)
            old_value = None if old is None else _value(
                old, sha=old_sha, codec=old_codec, data=old_data, blob_data=blob_data, path=path, revision=rev)[0]
            changes.setdefault(rev, []).append(ValueChangeEntry(path, old_value, new_value, unit, kind))
    return [
        RevisionRecord(
            revision=rev, committed_at=_timestamp(at), author=author, message=message,
            change_set=tuple(change_sets.get(rev, ())), changes=tuple(changes.get(rev, ())),
            timings=tuple(timings.get(rev, ())), change_count=count,
            model_versions={m: s.version for m, s in stamps.get(rev, {}).items()}, models=stamps.get(rev, {}),
        )
        for rev, at, author, message, count in conn.execute(
            "SELECT revision, committed_at, author, message, change_count FROM revisions "
            "WHERE revision BETWEEN :low AND :high ORDER BY revision", span)
    ]


# -- maintenance from a shell ----------------------------------------------------
