"""Sessions in SQLite: one file in the service's state folder, so a restarted service carries on.

Three tables, each row a JSON document written by the session model itself:

    sessions     (id, header, head, created_at)       the spec, seed, starting values
    generations  (session_id, number, document)       one row per generation, rewritten when
                                                      verdicts or commits are added
    operations   (session_id, idx, name, settings, at) the log, append-only

WAL journal mode; every call is one transaction, and :meth:`SqliteSessionStore.record` writes
all an operation changed in one.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from loom._exceptions import NotFoundError
from loom.models.evolution import Generation, Session

FILE_NAME = "evolution.sqlite3"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY, header TEXT NOT NULL, head INTEGER NOT NULL, created_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS generations (
    session_id TEXT NOT NULL, number INTEGER NOT NULL, document TEXT NOT NULL,
    PRIMARY KEY (session_id, number));
CREATE TABLE IF NOT EXISTS operations (
    session_id TEXT NOT NULL, idx INTEGER NOT NULL, name TEXT NOT NULL, settings TEXT NOT NULL, at REAL NOT NULL,
    PRIMARY KEY (session_id, idx));
"""


class SqliteSessionStore:
    """The SessionStore port on an SQLite file (``state_dir/evolution.sqlite3``)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.executescript(_SCHEMA)
        self._lock = threading.Lock()

    @classmethod
    def in_folder(cls, state_dir: str | Path) -> SqliteSessionStore:
        return cls(Path(state_dir) / FILE_NAME)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def _write(self, sql: str, args: tuple) -> None:
        with self._lock:
            self._db.execute(sql, args)

    def save_header(self, session: Session) -> None:
        self._write("INSERT INTO sessions (id, header, head, created_at) VALUES (?, ?, ?, ?) "
                    "ON CONFLICT(id) DO UPDATE SET header = excluded.header, head = excluded.head",
                    (session.id, json.dumps(session.header()), session.head, session.created_at))

    _SAVE_GENERATION = ("INSERT INTO generations (session_id, number, document) VALUES (?, ?, ?) "
                        "ON CONFLICT(session_id, number) DO UPDATE SET document = excluded.document")
    _SET_HEAD = "UPDATE sessions SET head = ? WHERE id = ?"
    _LOG = ("INSERT INTO operations (session_id, idx, name, settings, at) VALUES (?, "
            "(SELECT COUNT(*) FROM operations WHERE session_id = ?), ?, ?, ?)")

    def save_generation(self, session_id: str, generation: Generation) -> None:
        self._write(self._SAVE_GENERATION, (session_id, generation.number, json.dumps(generation.to_dict())))

    def set_head(self, session_id: str, head: int) -> None:
        self._write(self._SET_HEAD, (head, session_id))

    def log(self, session_id: str, operation: str, settings: Mapping[str, Any]) -> None:
        self._write(self._LOG, (session_id, session_id, operation, json.dumps(dict(settings)), time.time()))

    def record(self, session_id: str, generation: Generation | None, head: int | None, operation: str,
               settings: Mapping[str, Any]) -> None:
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                if generation is not None:
                    self._db.execute(self._SAVE_GENERATION,
                                     (session_id, generation.number, json.dumps(generation.to_dict())))
                if head is not None:
                    self._db.execute(self._SET_HEAD, (head, session_id))
                self._db.execute(self._LOG, (session_id, session_id, operation, json.dumps(dict(settings)),
                                             time.time()))
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

    def load(self, session_id: str) -> Session:
        with self._lock:
            row = self._db.execute("SELECT header, head FROM sessions WHERE id = ?", (session_id,)).fetchone()
            if row is None:
                raise NotFoundError(f"session {session_id}: no such session")
            docs = [json.loads(d) for (d,) in self._db.execute(
                "SELECT document FROM generations WHERE session_id = ? ORDER BY number", (session_id,))]
        return Session.from_header(json.loads(row[0]), docs, int(row[1]))

    def sessions(self, *, offset: int = 0, limit: int | None = None) -> list[dict[str, Any]]:
        with self._lock:
            rows = self._db.execute(
                "SELECT s.id, s.header, s.head, s.created_at, "
                "(SELECT COUNT(*) FROM generations g WHERE g.session_id = s.id) "
                "FROM sessions s ORDER BY s.rowid LIMIT ? OFFSET ?",  # in the order they were saved: append-only
                (-1 if limit is None else int(limit), int(offset))).fetchall()
        out = []
        for sid, header, head, created, count in rows:
            h = json.loads(header)
            out.append({"id": sid, "seed": int(h["seed"]), "name": h["spec"].get("name", ""), "created_at": created,
                        "head": int(head), "generations": int(count)})
        return out

    def operations(self, session_id: str, *, offset: int = 0, limit: int | None = None) -> list[dict[str, Any]]:
        with self._lock:
            rows = self._db.execute("SELECT idx, name, settings, at FROM operations WHERE session_id = ? "
                                    "ORDER BY idx LIMIT ? OFFSET ?",
                                    (session_id, -1 if limit is None else int(limit), int(offset))).fetchall()
        return [{"index": int(i), "operation": n, "settings": json.loads(s), "at": float(a)} for i, n, s, a in rows]
