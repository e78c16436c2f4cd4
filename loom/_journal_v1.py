"""Schema 1 of the journal, read once to migrate a file to schema 2.

Schema 1 stored every value as a serialized ``loom.v1.Value`` message and the bytes of
blobs uncompressed in ``blobs.data``.  This module is the only part of the journal that
imports the wire contract, and :class:`loom.journal.Journal` imports it only when it
opens a schema-1 file.

:func:`migrate` runs inside the caller's write transaction (with foreign keys off, as
SQLite's recipe for schema changes asks): it renames the schema-1 tables, creates the
schema-2 ones, copies every row over with its values re-encoded (each checked to decode
to exactly the value it was), and drops the old tables.  Nothing is committed if
anything fails.
"""

from __future__ import annotations

import hashlib
import sqlite3
from collections.abc import Callable
from typing import Any

from google.protobuf.message import DecodeError

from ._blobstore import pack
from ._journal_encoding import decode, encode, identical
from .types import Blob, ValueType
from .v1 import parameter_pb2 as pb
from .codec import from_proto, kind_of

#: The tables of schema 1, parents before children.
TABLES = ("revisions", "blobs", "paths", "value_changes", "change_sets", "timings", "model_versions")
_BATCH = 1000


class MigrationError(Exception):
    """A schema-1 row that cannot be carried over faithfully."""


def read_value(raw: bytes) -> tuple[Any, ValueType]:
    """(value, kind) of a schema-1 stored value."""
    try:
        message = pb.Value.FromString(raw)
    except DecodeError as exc:
        raise MigrationError(f"a stored value is not a loom.v1.Value message: {exc}") from exc
    kind = kind_of(message)
    if kind is None:
        raise MigrationError("a stored value has no kind")
    return from_proto(message), kind


def convert(raw: bytes, where: str) -> bytes:
    """The schema-2 form of a schema-1 value, checked to decode to exactly the same value and kind."""
    try:
        value, kind = read_value(raw)
    except MigrationError as exc:
        raise MigrationError(f"{where}: {exc}") from exc
    try:
        stored = encode(value, kind, sha256=value.sha256 if isinstance(value, Blob) else None)
        back, back_kind = decode(stored)
    except (ValueError, TypeError) as exc:
        raise MigrationError(f"{where}: {exc}") from exc
    if back_kind is not kind or not identical(back, value):
        raise MigrationError(f"{where}: the {kind.name.lower()} {value!r} does not survive the new encoding")
    return stored


def migrate(conn: sqlite3.Connection, create_schema: Callable[[sqlite3.Connection], None]) -> None:
    """Rewrite a schema-1 journal as schema 2, inside the caller's transaction."""
    for kind, name in conn.execute(
            "SELECT type, name FROM sqlite_master WHERE type IN ('trigger', 'index') AND sql IS NOT NULL").fetchall():
        conn.execute(f"DROP {kind.upper()} {name}")
    for table in TABLES:
        conn.execute(f"ALTER TABLE {table} RENAME TO v1_{table}")
    create_schema(conn)

    conn.execute("INSERT INTO revisions (revision, committed_at, author, message, change_count) "
                 "SELECT revision, committed_at, author, message, change_count FROM v1_revisions ORDER BY revision")
    conn.execute("INSERT INTO paths (id, path) SELECT id, path FROM v1_paths ORDER BY id")
    for sha, media_type, size, data in conn.execute("SELECT sha256, media_type, size_bytes, data FROM v1_blobs"):
        data = bytes(data)
        if hashlib.sha256(data).hexdigest() != sha or len(data) != size:
            raise MigrationError(f"blob {sha}: its {len(data)} stored bytes do not match its hash and size")
        conn.execute("INSERT INTO blobs (sha256, media_type, size_bytes) VALUES (?, ?, ?)", (sha, media_type, size))
        codec, stored = pack(media_type, data)
        conn.execute("INSERT INTO blob_bytes (sha256, codec, data) VALUES (?, ?, ?)", (sha, codec, stored))

    # Old values that repeat the path's previous new value are stored as b"" (see loom.journal).
    previous: dict[int, bytes] = {}
    batch: list[tuple[Any, ...]] = []
    insert = ("INSERT INTO value_changes (revision, path_id, unit, old_value, new_value, old_blob, new_blob) "
              "VALUES (?, ?, ?, ?, ?, ?, ?)")
    for revision, path_id, unit, old, new, old_blob, new_blob in conn.execute(
            "SELECT revision, path_id, unit, old_value, new_value, old_blob, new_blob FROM v1_value_changes "
            "ORDER BY path_id, revision"):
        where = f"revision {revision}, path {path_id}"
        new_value = convert(new, where)
        old_value = None if old is None else convert(old, where)
        if old_value is not None and previous.get(path_id) == old_value:
            old_value = b""
        previous[path_id] = new_value
        batch.append((revision, path_id, unit, old_value, new_value, old_blob, new_blob))
        if len(batch) >= _BATCH:
            conn.executemany(insert, batch)
            batch.clear()
    conn.executemany(insert, batch)

    conn.executemany(
        "INSERT INTO change_sets (revision, position, path, unit, value, blob) VALUES (?, ?, ?, ?, ?, ?)",
        [(revision, position, path, unit, convert(value, f"revision {revision}, change set entry {position}"), blob)
         for revision, position, path, unit, value, blob in conn.execute(
            "SELECT revision, position, path, unit, value, blob FROM v1_change_sets ORDER BY revision, position")])
    conn.execute("INSERT INTO timings (revision, position, model, seconds, evaluations) "
                 "SELECT revision, position, model, seconds, evaluations FROM v1_timings")
    conn.execute("INSERT INTO model_versions (revision, model, version, fingerprint) "
                 "SELECT revision, model, version, '' FROM v1_model_versions")
    for table in reversed(TABLES):
        conn.execute(f"DROP TABLE v1_{table}")
