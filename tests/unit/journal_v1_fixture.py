"""A tiny writer of schema-1 journals, as Loom wrote them before schema 2, for the migration tests.

Schema 1 (loom/journal.py until schema 2): values as serialized ``loom.v1.Value``
messages (blobs with their data left empty), blob bytes uncompressed in ``blobs.data``,
old values stored as given, a ``model_versions`` row per model the caller named.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from loom import Blob, ValueType
from loom.codec import to_proto

SCHEMA_1 = """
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
"""
APPEND_ONLY = ("revisions", "value_changes", "change_sets", "timings", "model_versions", "blobs")

#: One change: (path, old, new, unit, type); old may be None.
Change = tuple[str, Any, Any, str, "ValueType | None"]


def create(path: Path) -> sqlite3.Connection:
    conn = sqlite3.connect(path, isolation_level=None)
    conn.execute("PRAGMA journal_mode = WAL")
    conn.execute("PRAGMA foreign_keys = ON")
    conn.execute("BEGIN")
    for statement in SCHEMA_1.split(";\n"):
        conn.execute(statement)
    for table in APPEND_ONLY:
        for op in ("UPDATE", "DELETE"):
            conn.execute(f"CREATE TRIGGER {table}_no_{op.lower()} BEFORE {op} ON {table} "
                         f"BEGIN SELECT RAISE(ABORT, 'journal: {table} are append-only'); END")
    conn.execute("PRAGMA user_version = 1")
    conn.execute("COMMIT")
    return conn


def _stored(conn: sqlite3.Connection, value: Any, type: ValueType | None) -> tuple[bytes, str | None]:
    sha = None
    if isinstance(value, Blob):
        sha = value.sha256
        if value.data:
            conn.execute("INSERT OR IGNORE INTO blobs VALUES (?, ?, ?, ?)",
                         (sha, value.media_type, len(value.data), value.data))
    return to_proto(value, type, blob_data=False).SerializeToString(), sha


def commit(conn: sqlite3.Connection, revision: int, changes: Sequence[Change], *,
           change_set: Sequence[tuple[str, Any, str, ValueType | None]] = (),
           timings: Mapping[str, tuple[float, int]] | None = None, versions: Mapping[str, str] | None = None,
           author: str = "fixture", message: str = "", at: str = "2026-12-01T10:00:00+00:00") -> None:
    """Revision ``revision`` as schema 1 recorded it."""
    conn.execute("BEGIN IMMEDIATE")
    conn.execute("INSERT INTO revisions VALUES (?, ?, ?, ?, ?)", (revision, at, author, message, len(changes)))
    for path, old, new, unit, type in changes:
        conn.execute("INSERT OR IGNORE INTO paths (path) VALUES (?)", (path,))
        new_value, new_blob = _stored(conn, new, type)
        old_value, old_blob = _stored(conn, old, type) if old is not None else (None, None)
        conn.execute("INSERT INTO value_changes VALUES (?, (SELECT id FROM paths WHERE path = ?), ?, ?, ?, ?, ?)",
                     (revision, path, unit, old_value, new_value, old_blob, new_blob))
    for i, (path, value, unit, type) in enumerate(change_set):
        stored, sha = _stored(conn, value, type)
        conn.execute("INSERT INTO change_sets VALUES (?, ?, ?, ?, ?, ?)", (revision, i, path, unit, stored, sha))
    for i, (model, (seconds, evaluations)) in enumerate((timings or {}).items()):
        conn.execute("INSERT INTO timings VALUES (?, ?, ?, ?, ?)", (revision, i, model, seconds, evaluations))
    for model, version in (versions or {}).items():
        conn.execute("INSERT INTO model_versions VALUES (?, ?, ?)", (revision, model, version))
    conn.execute("COMMIT")
