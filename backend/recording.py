"""Durable recording of every session: an append-only event log in a database.

Every operation the server applies is written here, and committed, before the client hears
that it was applied; every generation and model edit adds the sketch image, the part
latents, the presence scores and the mesh. The log is enough to rebuild a session at any
event (`backend.replay`), so sessions also survive a restart of the server.

SQLite (WAL, synchronous FULL) is the embedded default; `postgresql://` URLs use psycopg
when it is installed. All calls come from one thread (the server's recording worker). A
database that refuses or loses a call raises RecordingError, and nothing of that call is
kept; a PostgreSQL connection that was lost (a restart of the database) is opened again at the
next call.
"""
from __future__ import annotations

import io
import json
import logging
import sqlite3
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger("sens.recording")

SCHEMA = """
CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY,
    study TEXT,
    participant TEXT,
    created REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    session TEXT NOT NULL,
    participant TEXT,
    mono REAL NOT NULL,
    wall REAL NOT NULL,
    kind TEXT NOT NULL,
    data TEXT NOT NULL,
    arrays BLOB
);
CREATE INDEX IF NOT EXISTS events_by_session ON events (session, id);
CREATE TABLE IF NOT EXISTS shapes (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    name TEXT NOT NULL,
    session TEXT NOT NULL,
    created REAL NOT NULL,
    arrays BLOB NOT NULL
);
"""


def pack_arrays(**arrays: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)   # not compressed: zlib would cost 25 ms of CPU per shape, on the live path
    return buffer.getvalue()


def unpack_arrays(blob: bytes | None) -> dict[str, np.ndarray]:
    if not blob:
        return {}
    with np.load(io.BytesIO(bytes(blob))) as data:
        return {k: data[k] for k in data.files}


@dataclass
class Event:
    id: int
    session: str
    participant: str | None
    mono: float
    wall: float
    kind: str
    data: dict
    arrays: dict[str, np.ndarray]


class RecordingError(Exception):
    """The database refused or lost a call: nothing of it was recorded."""


# what a person is told of a RecordingError (its own text, the driver's, goes to the log)
UNAVAILABLE = "The server cannot save right now (its database does not answer), so nothing was applied."


class Store:
    """The event log. `url`: a file path or sqlite:///path (the default), or postgresql://..."""

    def __init__(self, url: str):
        self.url = url
        if url.startswith(("postgresql://", "postgres://")):
            import psycopg   # only a deployment with PostgreSQL needs it

            self.db = psycopg.connect(url)
            self.postgres = True
            self.errors: tuple[type[BaseException], ...] = (psycopg.Error,)
        else:
            path = Path(url.removeprefix("sqlite:///"))
            path.parent.mkdir(parents=True, exist_ok=True)
            self.db = sqlite3.connect(path, check_same_thread=False)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=FULL")   # committed means on disk
            self.postgres = False
            self.errors = (sqlite3.Error,)
        self.in_transaction = False      # this transaction has written or locked something
        self.claimed: set[str] = set()   # the sessions this server holds (claim)
        self.lost: set[str] = set()      # ...and those it held and another took while the database was away
        self.create_tables(SCHEMA)

    def create_tables(self, schema: str) -> None:
        """CREATE TABLE IF NOT EXISTS ... in one transaction. On PostgreSQL under a lock:
        two replicas creating the same table at once would otherwise clash in its catalog."""
        if self.postgres:
            self._execute("SELECT pg_advisory_xact_lock(7206)")
        for statement in filter(str.strip, schema.split(";")):
            self._execute(self.dialect(statement))
        self._commit()

    def dialect(self, sql: str) -> str:
        """Table definitions written for SQLite, in this database's words."""
        if not self.postgres:
            return sql
        return (sql.replace("INTEGER PRIMARY KEY AUTOINCREMENT", "BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY")
                .replace(" REAL", " DOUBLE PRECISION")     # PostgreSQL's REAL has 4 bytes: no room for timestamps
                .replace(" BLOB", " BYTEA"))

    def _execute(self, sql: str, args=()):
        try:
            return self._cursor(sql, args)
        except self.errors as exc:
            # a connection found lost (the database restarted) before this transaction wrote or
            # locked anything has lost nothing: the statement runs again on a new connection
            if not (self.postgres and self.db.broken and not self.in_transaction):
                raise self._refused("refused this", exc) from exc
        try:
            return self._cursor(sql, args)
        except self.errors as exc:
            raise self._refused("refused this", exc) from exc

    def _refused(self, what: str, exc: BaseException) -> "RecordingError":
        """The error for a call the database refused, its transaction rolled back."""
        self._rollback()
        return RecordingError(f"the recording {what} ({str(exc).strip()[:200]})")

    def _cursor(self, sql: str, args):
        if self.postgres and (self.db.closed or self.db.broken):
            self._reconnect()
        cur = self.db.cursor()
        cur.execute(sql.replace("?", "%s") if self.postgres else sql, args)
        self.in_transaction = self.in_transaction or not sql.lstrip().upper().startswith("SELECT")
        return cur

    def _commit(self) -> None:
        try:
            self.db.commit()
            self.in_transaction = False
        except self.errors as exc:
            raise self._refused("could not commit this", exc) from exc

    def _rollback(self) -> None:
        self.in_transaction = False
        try:
            self.db.rollback()
        except self.errors:   # a lost connection has nothing to roll back
            pass

    @contextmanager
    def locked(self, key: str):
        """Hold `key` against every other server on the database until the transaction that the
        block ends with commits (or fails, rolled back): a check and the write it allows are
        then one step. SQLite has one writer anyway."""
        try:
            if self.postgres:
                self._execute("SELECT pg_advisory_xact_lock(hashtext(?))", (key,))
                self.in_transaction = True   # the lock dies with the connection: no silent retry past it
            yield
        except BaseException:
            self._rollback()
            raise

    # ------------------------------------------------------------ rooms held by one server

    # a session's 64-bit key for PostgreSQL's advisory locks (two 32-bit halves)
    _KEY = "hashtext(?), hashtext(reverse(?))"

    def claim(self, session: str) -> bool:
        """Hold `session` for this server, whose memory now has it live, against every other
        server on the database (PostgreSQL): False if another holds it. A server that dies lets
        go with its connection. SQLite has one server."""
        if not self.postgres or session in self.claimed:
            return True
        held = self._execute(f"SELECT pg_try_advisory_lock({self._KEY})", (session, session)).fetchone()[0]
        self._commit()
        if held:
            self.claimed.add(session)
        return bool(held)

    def release(self, session: str) -> None:
        """Let another server take `session` (this one has let it go from memory)."""
        if session not in self.claimed:
            return
        self.claimed.discard(session)
        try:
            self._execute(f"SELECT pg_advisory_unlock({self._KEY})", (session, session)).fetchone()
            self._commit()
        except RecordingError:   # a lost connection holds no lock
            pass

    def _reconnect(self) -> None:
        """A new connection, claiming again what the lost one held: a room that another server
        took while the database was away goes to `lost`, for the server to let go of."""
        import psycopg

        self.db = psycopg.connect(self.url)
        self.in_transaction = False
        held, self.claimed = self.claimed, set()
        for session in held:
            if not self.claim(session):
                log.warning("session %s was taken by another server while the database was away", session)
                self.lost.add(session)

    def ping(self) -> None:
        """A round trip to the database; RecordingError if it does not answer."""
        self._execute("SELECT 1").fetchone()
        self._commit()

    # ------------------------------------------------------------ writing

    def open_session(self, session: str, study: str | None = None, participant: str | None = None) -> None:
        self._execute("INSERT INTO sessions (id, study, participant, created) VALUES (?, ?, ?, ?) "
                      "ON CONFLICT (id) DO NOTHING", (session, study, participant, time.time()))
        self._commit()

    def append(self, session: str, participant: str | None, kind: str, data: dict,
               arrays: dict[str, np.ndarray] | None = None) -> int:
        """Write one event and commit it; returns its id (events are ordered by id)."""
        blob = pack_arrays(**arrays) if arrays else None
        cur = self._execute("INSERT INTO events (session, participant, mono, wall, kind, data, arrays) "
                            "VALUES (?, ?, ?, ?, ?, ?, ?)" + (" RETURNING id" if self.postgres else ""),
                            (session, participant, time.monotonic(), time.time(), kind,
                             json.dumps(data, separators=(",", ":")), blob))
        event_id = cur.fetchone()[0] if self.postgres else cur.lastrowid
        self._commit()
        return event_id

    def save_shape(self, name: str, session: str, arrays: dict[str, np.ndarray]) -> int:
        """Keep a shape (part latents, presence, mesh) in the library; returns its id."""
        cur = self._execute("INSERT INTO shapes (name, session, created, arrays) VALUES (?, ?, ?, ?)"
                            + (" RETURNING id" if self.postgres else ""),
                            (name, session, time.time(), pack_arrays(**arrays)))
        shape_id = cur.fetchone()[0] if self.postgres else cur.lastrowid
        self._commit()
        return shape_id

    def shape(self, shape_id: int) -> dict[str, np.ndarray] | None:
        row = self._execute("SELECT arrays FROM shapes WHERE id = ?", (shape_id,)).fetchone()
        return None if row is None else unpack_arrays(row[0])

    def shapes(self) -> list[dict]:
        rows = self._execute("SELECT id, name, created FROM shapes ORDER BY id DESC LIMIT 200").fetchall()
        return [{"id": r[0], "name": r[1], "created": r[2]} for r in rows]

    # ------------------------------------------------------------ reading

    def has_session(self, session: str) -> bool:
        return self._execute("SELECT 1 FROM sessions WHERE id = ?", (session,)).fetchone() is not None

    def events(self, session: str, until: int | None = None, with_arrays: bool = True) -> list[Event]:
        """The session's events in order, up to and including event id `until`."""
        columns = "id, session, participant, mono, wall, kind, data, " + ("arrays" if with_arrays else "NULL")
        sql = f"SELECT {columns} FROM events WHERE session = ?" + (" AND id <= ?" if until is not None else "")
        rows = self._execute(sql + " ORDER BY id", (session,) + ((until,) if until is not None else ())).fetchall()
        return [Event(r[0], r[1], r[2], r[3], r[4], r[5], json.loads(r[6]), unpack_arrays(r[7])) for r in rows]

    def sizes(self) -> tuple[list[tuple[str, int, float]], tuple[str, int] | None]:
        """What the log holds: (kind, events, mean bytes of data and arrays) per kind of event,
        and the session with the most events and their count (None for an empty log)."""
        kinds = self._execute("SELECT kind, COUNT(*), AVG(length(data) + COALESCE(length(arrays), 0)) FROM events "
                              "GROUP BY kind ORDER BY kind").fetchall()
        longest = self._execute("SELECT session, COUNT(*) FROM events GROUP BY session ORDER BY COUNT(*) DESC "
                                "LIMIT 1").fetchone()
        return [(k, int(n), float(b)) for k, n, b in kinds], (tuple(longest) if longest else None)

    def sessions(self) -> list[dict]:
        rows = self._execute("SELECT s.id, s.study, s.participant, s.created, COUNT(e.id) FROM sessions s "
                             "LEFT JOIN events e ON e.session = s.id GROUP BY s.id, s.study, s.participant, "
                             "s.created ORDER BY s.created").fetchall()
        return [{"session": r[0], "study": r[1], "participant": r[2], "created": r[3], "events": r[4]} for r in rows]

    def close(self) -> None:
        self.db.close()
