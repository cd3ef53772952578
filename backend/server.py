"""`sens serve`: the Starlette app. The frontend at `/`, the protocol at `/ws`, `/health`,
and mesh downloads at `/export/{session}.{format}`.

Model work runs on one worker thread (torch already uses every core for one job), so the
event loop only routes messages. Each session has at most one generation in flight and one
waiting: a burst of strokes coalesces into one generation of the newest sketch. Each
connection sends through its own outbox, where a newer mesh frame replaces one not yet sent,
so a slow reader never holds up anyone else, and one that has stopped reading is dropped.
"""
from __future__ import annotations

import asyncio
import hashlib
import json
import logging
import os
import time
from collections import OrderedDict, deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from model.meshing import Cancelled

from . import protocol as P
from .engine import THUMBNAIL_SIZE, Engine, EngineConfig, Shape, Stroke, View, rounded, thumbnail, trace_image
from .metrics import Metrics
from .recording import UNAVAILABLE, RecordingError, Store
from .replay import replay, shape_arrays, shape_of
from .session import Participant, Session, SessionError, edit_change
from .study import Studies, StudyError
from .study_api import ROUTES as STUDY_ROUTES

log = logging.getLogger("sens.server")
FRONTEND = Path(__file__).resolve().parent.parent / "frontend"
PINNED = 256                         # export shapes held (a shape and its mesh: about 150 KB)...
PINNED_PER_SESSION = 8               # ...of them a session's newest, so one session cannot push out the others' links
EXPORT_CACHE_BYTES = 64 * 2 ** 20    # export files held
MEDIA_TYPES = {"obj": "model/obj", "ply": "application/octet-stream", "glb": "model/gltf-binary", "stl": "model/stl"}


OUTBOX_BYTES = 32 << 20   # frames waiting for one connection, in bytes, before it is dropped


@dataclass
class ServerConfig:
    host: str = "127.0.0.1"
    port: int = 8000
    engine: EngineConfig = field(default_factory=EngineConfig)
    limits: P.Limits = field(default_factory=P.Limits)
    database: str = "data/sens.db"    # SQLite file, or a postgresql:// URL
    replica: str = "main"             # this process's name among several (the router sends a room to one)
    session_ttl: float = 3600.0       # seconds an unattended session stays in memory (the log keeps it)
    outbox: int = 2000                # frames queued for one connection before it is dropped
    outbox_bytes: int = OUTBOX_BYTES  # and their bytes
    frontend: str = str(FRONTEND)

    @classmethod
    def from_env(cls, env=os.environ) -> "ServerConfig":
        """The defaults, overridden by the SENS_* environment variables that are set."""
        def number(name: str, default: int) -> int:
            try:
                return int(env.get(name, default))
            except ValueError:
                raise ValueError(f"{name} must be a whole number, not {env[name]!r}") from None

        config = cls(host=env.get("SENS_HOST", cls.host), port=number("SENS_PORT", cls.port),
                     database=env.get("SENS_DATABASE", cls.database), replica=env.get("SENS_REPLICA", cls.replica))
        engine = config.engine
        engine.model = env.get("SENS_MODEL", engine.model)
        engine.weights = env.get("SENS_WEIGHTS", engine.weights)
        engine.resolution = number("SENS_RESOLUTION", engine.resolution)
        engine.face_budget = number("SENS_FACES", engine.face_budget)
        engine.threads = number("SENS_THREADS", engine.threads)
        return config


class Outbox:
    """Frames waiting to go out on one connection. A frame with a `slot` drops a waiting
    frame of the same slot (only the newest state or mesh matters). Past `limit` frames or
    `byte_limit` bytes the client has stopped reading: the outbox takes nothing more, and
    `overflowed` tells the connection to go (whether or not the client sends anything)."""

    def __init__(self, limit: int, byte_limit: int = OUTBOX_BYTES):
        self.items: deque = deque()
        self.limit, self.byte_limit = limit, byte_limit
        self.bytes = 0
        self.ready = asyncio.Event()
        self.overflowed = asyncio.Event()

    def put(self, frame, slot: str | None = None) -> None:
        if self.overflowed.is_set():
            return
        if slot is not None:
            # the newer frame goes to the back: it must not overtake what was queued before it
            for i, (s, old) in enumerate(self.items):
                if s == slot:
                    del self.items[i]
                    self.bytes -= _size(old)
                    break
        # a backlog, not one big frame (a state of 400 long strokes is tens of MB)
        if len(self.items) >= self.limit or (self.items and self.bytes + _size(frame) > self.byte_limit):
            self.items.clear()
            self.bytes = 0
            self.overflowed.set()
            return
        self.items.append((slot, frame))
        self.bytes += _size(frame)
        self.ready.set()

    async def get(self) -> str | bytes:
        while not self.items:
            self.ready.clear()
            await self.ready.wait()
        frame = self.items.popleft()[1]
        self.bytes -= _size(frame)
        return frame


def _size(frame) -> int:
    return len(frame) if isinstance(frame, (str, bytes)) else 0


@dataclass(frozen=True)
class Closing:
    """An outbox's last item: the connection closes with this code and reason."""
    code: int
    reason: str


class Connection:
    def __init__(self, ws: WebSocket, limits: P.Limits, outbox: int, outbox_bytes: int = OUTBOX_BYTES):
        self.ws = ws
        self.outbox = Outbox(outbox, outbox_bytes)
        self.session: Session | None = None
        self.participant: Participant | None = None
        self.tokens, self.stamp = float(limits.burst), time.monotonic()
        self.limits = limits

    def allow(self) -> bool:
        """Token bucket over the message rate."""
        now = time.monotonic()
        self.tokens = min(self.limits.burst, self.tokens + (now - self.stamp) * self.limits.messages_per_second)
        self.stamp = now
        if self.tokens < 1:
            return False
        self.tokens -= 1
        return True

    def send(self, message: dict) -> None:
        self.outbox.put(json.dumps(message, separators=(",", ":")))

    def close_soon(self, code: int, reason: str) -> None:
        """Close the connection once the frames queued so far (and the answer to the message
        being handled now) have gone out."""
        asyncio.get_running_loop().call_soon(self.outbox.put, Closing(code, reason))

    async def pump(self) -> None:
        while True:
            frame = await self.outbox.get()
            if isinstance(frame, Closing):
                await self.ws.close(frame.code, frame.reason)
                return
            if isinstance(frame, bytes):
                await self.ws.send_bytes(frame)
            else:
                await self.ws.send_text(frame)


def _server_strokes(stamp: str, lines: list[np.ndarray], width: float) -> list[Stroke]:
    """Polylines (K, 2) in canvas pixels that the server drew (an outline, a traced image) as
    strokes at mid pressure, with ids that name their revision."""
    return [Stroke(f"{stamp}-{i}", np.c_[pts, np.full(len(pts), 0.5)].astype(np.float32), width)
            for i, pts in enumerate(lines)]


def relayed(args: dict) -> dict:
    """A stroke message for the other members: its points to the hundredth, as states give
    them (the log keeps the exact values)."""
    return jsonable({**args, "points": rounded(args["points"])})


def jsonable(value):
    """Checked message arguments -> JSON values (arrays become lists of exact float32 values)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    return value


def _report_failed_write(future) -> None:
    if not future.cancelled() and future.exception() is not None:
        log.error("a shape event could not be recorded", exc_info=future.exception())


def mesh_frame(session: Session, shape: Shape, started: float | None = None) -> bytes:
    header = {"revision": session.revision}
    if started is not None:
        header["compute_ms"] = round(1000 * (time.perf_counter() - started), 1)
    return P.shape_frame(shape, header)


class Hub:
    """Every session, the engine and its worker; the protocol's operations."""

    def __init__(self, config: ServerConfig, engine: Engine | None = None):
        self.config = config
        self.engine = engine or Engine(config.engine)
        # denormal flushing is a per-thread CPU flag: without it the networks run several times slower
        self.worker = ThreadPoolExecutor(1, "sens-model", initializer=torch.set_flush_denormal, initargs=(True,))
        self.exporter = ThreadPoolExecutor(1, "sens-export", initializer=torch.set_flush_denormal, initargs=(True,))
        self.recorder = ThreadPoolExecutor(1, thread_name_prefix="sens-record")   # one thread: the log's order
        self.store = Store(config.database)
        self.studies = Studies(self.store)
        self.metrics = Metrics()
        self.sessions: dict[str, Session] = {}
        self.members: dict[str, set[Connection]] = {}
        self.pending: dict[str, bool] = {}   # session -> a generation is running (value: another is wanted)
        self.stopping = False   # the server is shutting down: its model thread takes no more work
        # an export names the shape it was asked for: (session, revision) -> that shape, the
        # newest PINNED; and the files made of them, (session, revision, format) -> the job
        # making or holding them, the newest within EXPORT_CACHE_BYTES
        self.pinned: OrderedDict[tuple[str, int], Shape] = OrderedDict()
        self.exports: OrderedDict[tuple[str, int, str], asyncio.Future] = OrderedDict()

    async def compute(self, fn, *args):
        started = time.perf_counter()
        try:
            return await asyncio.get_running_loop().run_in_executor(self.worker, fn, *args)
        finally:
            self.metrics.observe(fn.__name__, time.perf_counter() - started)

    def database(self, fn, *args) -> asyncio.Future:
        """`fn(*args)` on the recorder's thread, the one thread that touches the database."""
        done = asyncio.get_running_loop().run_in_executor(self.recorder, fn, *args)
        done.add_done_callback(lambda _: self._let_go_of_lost())
        return done

    def _let_go_of_lost(self) -> None:
        """Rooms another server took while the database was away (Store.lost): this server's
        copies must not write on, so they `lose` their members, who then find the room there."""
        while self.store.lost:
            session = self.sessions.get(self.store.lost.pop())
            if session is not None:
                self.lose(session)

    def record(self, session: Session, who: Participant | None, kind: str, data: dict, arrays=None):
        """Commit one event to the log; await the result before acknowledging. The write is
        queued at once, so the log's order is the order in which the server applied things.
        A write the database refuses leaves the session ahead of its log: `lose` it."""
        def refused(write: asyncio.Future) -> None:
            if not write.cancelled() and isinstance(write.exception(), RecordingError):
                self.lose(session)

        written = self.database(self.store.append, session.token, who.id if who else None, kind, data, arrays)
        written.add_done_callback(refused)
        return written

    def lose(self, session: Session) -> None:
        """Forget a session whose changes the log did not take, and close its members'
        connections: they come back with hello and resume from the log, which is the truth."""
        if self.sessions.get(session.token) is session:
            del self.sessions[session.token]
            self.database(self.store.release, session.token)
        for conn in self.members.pop(session.token, set()):
            conn.session = conn.participant = None
            conn.close_soon(1011, "the recording failed; reconnect to resume from it")
        log.warning("session %s left memory: the recording refused a write", session.token)

    # ------------------------------------------------------------ membership

    async def _from_log(self, token: str) -> Session | None:
        """Session `token` rebuilt from the recording; None when the log never heard of it."""
        if not P.is_text(token):   # a NUL, say, from a download's address: no log holds it
            return None
        events = await self.database(self.store.events, token)
        if not events and not await self.database(self.store.has_session, token):
            return None
        return replay(token, events, self.config.limits)

    async def snapshot(self, token: str) -> Session:
        """Session `token` to read from (take, export): the live one, or rebuilt from the log
        without taking it over (with several replicas it may live on another)."""
        session = self.sessions.get(token) or await self._from_log(token)
        if session is None:
            raise SessionError("unknown_session", f"no session {token!r}")
        return session

    async def restore(self, token: str, create: bool = False) -> Session:
        """Session `token` from memory, or rebuilt from the log (after a restart or expiry);
        with `create`, a new session of that id if there is none."""
        if token in self.sessions:
            return self.sessions[token]
        # live in one server's memory only: two copies of a room would each write to its log
        if not await self.database(self.store.claim, token):
            raise SessionError("elsewhere", "This session is open on another server just now (it moved there "
                               "while this one was away). It comes back here a minute after everyone there leaves.")
        try:
            session = await self._from_log(token)   # read once claimed: nobody else adds to the log now
            if token in self.sessions:       # another hello made it meanwhile
                return self.sessions[token]
            if session is None:
                if not create:
                    raise SessionError("unknown_session", f"no session {token!r}; start a new one")
                session = Session(token, self.config.limits)
                await self.database(self.store.open_session, token)
            else:   # nobody is connected to a session rebuilt from the log: its unfinished strokes have no pen
                self.drop_drawing(session, None, session.drawn_by(None))
        except BaseException:
            if token not in self.sessions:
                self.database(self.store.release, token)
            raise
        return self.sessions.setdefault(token, session)

    async def attach(self, conn: Connection, token: str | None, participant: str | None = None,
                     name: str | None = None, create: bool = False) -> Session:
        """Join (or resume in) session `token`, or start a new one; as `participant` again
        after a reconnection, or as a new participant."""
        if token is None:
            session = Session(limits=self.config.limits)
            await self.database(self.store.open_session, session.token)
            await self.database(self.store.claim, session.token)
        else:
            session = await self.restore(token, create)
        who = session.join(participant, name)   # recorded at every arrival: the log says who was there when
        await self.record(session, who, "join", {"participant": who.id, "name": who.name, "colour": who.colour})
        self.sessions[session.token] = session
        if conn.session is not session:   # a hello again in the same session (a new name) keeps the pen's stroke
            self.detach(conn)
        conn.session, conn.participant = session, who
        self.members.setdefault(session.token, set()).add(conn)
        self.roster(session)
        return session

    def detach(self, conn: Connection) -> None:
        if conn.session is not None:
            session = conn.session
            self.members.get(session.token, set()).discard(conn)
            self.drop_drawing(session, conn.participant, session.drawn_by(conn))
            self._note(session, conn.participant, "leave", {"participant": conn.participant.id})
            session.touched = time.time()
            conn.session = conn.participant = None
            self.roster(session)

    def _note(self, session: Session, who: Participant | None, kind: str, data: dict) -> None:
        """Record an event nobody waits for (a pen or a member gone), queued now, in the log's order."""
        try:
            self.record(session, who, kind, data)
        except RuntimeError:   # the server is stopping: rebuilt from the log, the session drops what it must anyway
            pass

    def drop_drawing(self, session: Session, who: Participant | None, ids: list[str]) -> None:
        """Strokes begun and never ended, whose connection is gone: dropped, recorded and told,
        so that they take none of the sketch's places (400 begun strokes would lock the room)."""
        if ids:
            session.drop_drawing(ids)
            self._note(session, who, "stroke.drop", {"ids": ids})
            self.broadcast(session, {"op": "stroke.drop", "ids": ids})

    def expire(self) -> None:
        """Let sessions nobody is in go from memory (the log keeps them), and let other servers
        take them; with several servers (PostgreSQL) after a minute, so that a room that moved
        during a failover can come back to the server the router sends it to."""
        now = time.time()
        ttl = min(self.config.session_ttl, 60.0) if self.store.postgres else self.config.session_ttl
        if self.store.postgres:   # a database that restarted is found now, and the rooms' claims taken again
            self.database(self.store.ping).add_done_callback(lambda f: f.cancelled() or f.exception())
        for token, session in list(self.sessions.items()):
            if not self.members.get(token) and now - session.touched > ttl and token not in self.pending:
                del self.sessions[token]
                self.members.pop(token, None)
                self.database(self.store.release, token)

    def broadcast(self, session: Session, message: dict | bytes, skip: Connection | None = None, slot=None) -> None:
        frame = message if isinstance(message, bytes) else json.dumps(message, separators=(",", ":"))
        for conn in self.members.get(session.token, ()):
            if conn is not skip:
                conn.outbox.put(frame, slot)

    def people(self, session: Session) -> list[dict]:
        """Who is in the session now (each tab that ever joined stays a participant, in the
        log: a room open for long would otherwise send hundreds with every state)."""
        online = {c.participant.id for c in self.members.get(session.token, ())}
        return [p.as_json() | {"online": True} for p in session.participants.values() if p.id in online]

    def roster(self, session: Session) -> None:
        """Who is in the session and online, to every member."""
        self.broadcast(session, {"op": "participants", "participants": self.people(session)}, slot="participants")

    def state(self, session: Session, conn: Connection) -> dict:
        return {"op": "state", "version": P.VERSION, **session.summary(conn.participant),
                "participants": self.people(session), "replica": self.config.replica}

    def publish(self, session: Session, started: float | None = None) -> None:
        """The session's state (each member's own view of it) and its mesh to every member."""
        frame = None if session.doc.shape is None else mesh_frame(session, session.doc.shape, started)
        for conn in self.members.get(session.token, ()):
            conn.outbox.put(json.dumps(self.state(session, conn), separators=(",", ":")), "state")
            if frame is not None:
                conn.outbox.put(frame, "mesh")

    # ------------------------------------------------------------ generation

    def want_generation(self, session: Session) -> None:
        token = session.token
        if token in self.pending:
            self.pending[token] = True      # the running one is followed by one more, of the newest sketch
            return
        self.pending[token] = False
        asyncio.get_running_loop().create_task(self._generate(session))

    async def _generate(self, session: Session) -> None:
        token = session.token
        try:
            while not self.stopping:
                doc = session.doc
                if doc.strokes and not doc.fresh:
                    started = time.perf_counter()
                    self.broadcast(session, {"op": "busy", "what": "generate", "revision": session.revision})
                    try:
                        # stopped part way once the document changes: its result would be dropped
                        shape = await self.compute(self.engine.generate, list(doc.strokes),
                                                   lambda: session.doc is not doc)
                    except Cancelled:
                        pass                        # the newer sketch's generation follows
                    except ValueError as exc:
                        self.broadcast(session, P.error_frame("generation_failed", str(exc), "generate"))
                    else:
                        if session.generated(doc, shape):
                            # queued first (the log keeps the order), sent while it is written; the
                            # next generation does not wait for the disk either
                            written = self.record(session, None, "generated", {"revision": session.revision},
                                                  shape_arrays(shape))
                            written.add_done_callback(_report_failed_write)
                            self.publish(session, started)
                if not self.pending.get(token):
                    break
                self.pending[token] = False
        finally:
            self.pending.pop(token, None)

    # ------------------------------------------------------------ operations

    async def handle(self, conn: Connection, op: str, seq, args: dict) -> None:
        if op == "hello":
            session = await self.attach(conn, args.get("session"), args.get("participant"), args.get("name"),
                                        args.get("create", False))
            conn.send(self.state(session, conn) | {"seq": seq})
            if session.doc.shape is not None:
                conn.outbox.put(mesh_frame(session, session.doc.shape), "mesh")
            return
        if op == "ping":
            conn.send({"op": "pong", "t": args["t"], "seq": seq})
            return
        session = conn.session
        if session is None:
            raise SessionError("no_hello", "say hello first: {\"op\": \"hello\", \"version\": 1}")
        if op == "cursor":   # a stream of positions: relayed, never acknowledged
            self.broadcast(session, {"op": "cursor", "participant": conn.participant.id, **args}, skip=conn,
                           slot=f"cursor-{conn.participant.id}")
            return
        reply = await getattr(self, "op_" + op.replace(".", "_"))(conn, session, args)
        self.metrics.messages[op] += 1
        # an op that changed the document names the revision it made (others may follow while
        # it is written), and the history's depths then
        conn.send({"op": "ack", "about": op, "seq": seq, **applied(session), **(reply or {})})

    def _follow(self, session: Session, conn: Connection) -> None:
        """After `conn` changed the sketch, if the shape no longer follows it: a generation with
        Live on, but not while its member has parts selected, whose strokes are for Redraw parts
        (a generation would remake every part). A generation already running or wanted (another
        member's) takes this change too: it is stopped by it, and one that only waited for the
        change would be lost."""
        if session.doc.fresh:
            return
        if (session.live and not conn.participant.selection) or session.token in self.pending:
            self.want_generation(session)

    async def op_stroke_begin(self, conn, session, args):
        session.begin_stroke(args["id"], args["width"], args["points"], by=conn)
        await self.record(session, conn.participant, "stroke.begin", jsonable(args))
        self.broadcast(session, {"op": "stroke.begin", **relayed(args)}, skip=conn)

    async def op_stroke_points(self, conn, session, args):
        session.add_points(args["id"], args["points"])
        await self.record(session, conn.participant, "stroke.points", jsonable(args))
        self.broadcast(session, {"op": "stroke.points", **relayed(args)}, skip=conn)

    async def op_stroke_end(self, conn, session, args):
        stroke = session.end_stroke(args["id"], args["points"])
        done = applied(session)
        await self.record(session, conn.participant, "stroke.end", jsonable(args))
        self.broadcast(session, {"op": "stroke.end", "stroke": stroke.as_json(), "revision": done["revision"]}, skip=conn)
        self._follow(session, conn)
        return done

    async def _changed(self, conn, session: Session, op: str, args: dict, regenerate: bool = True) -> dict:
        done = applied(session)
        await self.record(session, conn.participant, op, jsonable(args))
        self.publish(session)
        if regenerate:
            self._follow(session, conn)
        return done

    async def op_erase(self, conn, session, args):
        session.erase(args["ids"], args["pieces"])
        return await self._changed(conn, session, "erase", args)

    async def op_undo(self, conn, session, args):
        undone = session.doc.change
        session.undo()
        return await self._changed(conn, session, "undo", args) | {"change": undone}

    async def op_redo(self, conn, session, args):
        session.redo()
        return await self._changed(conn, session, "redo", args) | {"change": session.doc.change}

    async def op_clear(self, conn, session, args):
        session.clear()
        done = await self._changed(conn, session, "clear", args, regenerate=False)
        self.broadcast(session, {"op": "cleared", "participant": conn.participant.id, "name": conn.participant.name},
                       skip=conn)   # the others are told who started the new sketch
        return done

    async def op_live(self, conn, session, args):
        session.live = args["on"]
        return await self._changed(conn, session, "live", args)

    async def op_generate(self, conn, session, args):
        if not session.doc.strokes:
            raise SessionError("blank_sketch", "the sketch is blank: draw something first")
        await self.record(session, conn.participant, "generate", {})
        if session.doc.fresh and session.doc.shape is not None:
            self.publish(session)   # nothing changed since the last generation: send it again
            return
        self.want_generation(session)

    async def op_select(self, conn, session, args):
        session.require_shown(args.get("revision"))
        if "lasso" in args:
            shape, asked = session.require_shape(), session.revision
            parts = await self.compute(self.engine.parts_in_lasso, shape, View(**args["view"]), args["lasso"])
            session.require_shown(asked)   # the shape it was drawn around is still the shape
        elif "faces" in args:
            parts = session.parts_of_faces(args["faces"])
        else:
            parts = args["parts"]
        who = conn.participant
        session.select(who, parts, args["mode"])
        await self.record(session, who, "select", {**jsonable(args), "picked": parts, "parts": sorted(who.selection)})
        self.broadcast(session, {"op": "selection", "participant": who.id, "parts": sorted(who.selection),
                                 "revision": session.revision})
        if not who.selection:
            self._follow(session, conn)   # the strokes drawn for Redraw parts: Live takes them now
        return {"parts": parts}

    async def _edit(self, conn, session: Session, op: str, parts: list[int], shape: Shape, revision: int, fn, *args,
                    source: dict | None = None) -> dict:
        """`fn(shape, *args)`, a model edit of `shape` in the document of `revision` (both
        taken when it was asked, before any wait): refused with `stale` if the document has
        changed since. The ack names the selected parts that came out with no surface
        (`empty`), which undo brings back, or says the edit gave the shape it had (`unchanged`:
        recorded, but no undo step)."""
        started = time.perf_counter()
        edited = await self.compute(fn, shape, *args)
        session.require_unchanged(revision)
        data = {"parts": parts, **({"from": source} if source else {})}
        if torch.equal(edited.z, shape.z):   # refine again from the same other parts, say: no undo step for nothing
            await self.record(session, conn.participant, op, data | {"unchanged": True})
            return applied(session) | {"unchanged": True}
        session.edited(edited, edit_change(op, parts))
        done = applied(session)
        written = self.record(session, conn.participant, op, data, shape_arrays(edited))
        self.publish(session, started)
        await written   # the ack waits for the commit
        empty = sorted(set(shape.parts).intersection(parts) - set(edited.parts))
        return done | ({"empty": empty} if empty else {})

    async def op_refine(self, conn, session, args):
        parts = session.require_selection(conn.participant)
        return await self._edit(conn, session, "refine", parts, session.current_shape(), session.revision,
                                self.engine.refine, parts)

    async def op_replace(self, conn, session, args):
        parts = session.require_selection(conn.participant)
        if not session.doc.strokes:
            raise SessionError("blank_sketch", "draw the new parts first")
        return await self._edit(conn, session, "replace", parts, session.doc.shape, session.revision,
                                self.engine.replace, list(session.doc.strokes), parts)

    async def op_outline(self, conn, session, args):
        shape, revision = session.require_shape(), session.revision
        lines, width = await self.compute(self.engine.outline, shape, View(**args["view"]), args["canvas"])
        session.require_unchanged(revision)   # an outline of the shape of then, on the sketch of then
        strokes = _server_strokes(f"o{session.revision}", lines, width)
        if not strokes:   # replacing the sketch by nothing would wipe it
            raise SessionError("empty_outline", "the shape shows no outline from this view: turn it into sight first")
        session.add_strokes(strokes, args["mode"] == "replace")
        done = applied(session)
        await self.record(session, conn.participant, "outline",
                          {**jsonable(args), "strokes": [s.as_json(precise=True) for s in strokes]})
        self.publish(session)
        return done | {"strokes": len(strokes), "width": width}

    async def op_trace(self, conn, session, args):
        """A drawing on paper, photographed or scanned, as ordinary strokes on the canvas (one
        undo step); the image is kept with the event, so the record holds what was imported."""
        room = session.limits.strokes - (0 if args["mode"] == "replace" else len(session.doc.strokes))
        if room < 1:
            raise SessionError("too_many_strokes", f"a sketch holds at most {session.limits.strokes} strokes")
        revision = session.revision
        try:
            lines, width = await self.compute(trace_image, args["image"], args["canvas"], room)
        except ValueError as exc:
            raise SessionError("bad_image", str(exc)) from None
        if args["mode"] == "replace":   # the sketch it replaces is the one of when it was asked
            session.require_unchanged(revision)
        strokes = _server_strokes(f"i{session.revision}", lines, width)
        session.add_strokes(strokes, args["mode"] == "replace", new_drawing=True)
        done = applied(session)
        await self.record(session, conn.participant, "trace",
                          {"canvas": jsonable(args["canvas"]), "mode": args["mode"],
                           "strokes": [s.as_json(precise=True) for s in strokes]},
                          {"image": np.frombuffer(args["image"], np.uint8)})
        self.publish(session)
        self._follow(session, conn)
        return done | {"strokes": len(strokes), "width": width}

    async def op_save(self, conn, session, args):
        shape = session.require_shape()
        shape_id = await self.database(self.store.save_shape, args["name"], session.token, shape_arrays(shape))
        await self.record(session, conn.participant, "save", {"name": args["name"], "shape": shape_id})
        return {"shape": shape_id}

    async def op_take(self, conn, session, args):
        """Part-based modelling across people: parts of another session's shape, or of a saved
        one. The log names the source: a saved shape by its id, a session by a digest of its
        id (the id is the key to it, and study exports hold the log)."""
        shape, revision = session.current_shape(), session.revision
        parts = args.get("parts") or session.require_selection(conn.participant)
        if any(p >= len(shape.z) for p in parts):
            raise SessionError("unknown_part", f"part slots go from 0 to {len(shape.z) - 1}")
        if "session" in args:
            taken = (await self.snapshot(args["session"])).require_shape()
            z, presence = taken.z, taken.presence
            source = {"session": hashlib.sha256(args["session"].encode()).hexdigest()[:16]}
        else:
            arrays = await self.database(self.store.shape, args["shape"])
            if arrays is None:
                raise SessionError("unknown_shape", f"no saved shape {args['shape']}")
            z, presence = arrays["z"], arrays["presence"]
            source = {"shape": args["shape"]}
        done = await self._edit(conn, session, "take", parts, shape, revision, self.engine.take, z, presence, parts,
                                source=source) | {"parts": parts}
        # parts of another kind of shape: its slots hold other parts (a chair's seat where a lamp's shade was)
        theirs = self.engine.pipeline.category_of(torch.as_tensor(z)) if shape.category else None
        return done | ({"from_category": theirs, "category": shape.category} if theirs and theirs != shape.category else {})

    async def op_task(self, conn, session, args):
        try:   # checked and recorded in one call on the recording thread: nothing comes between
            await self.database(self.studies.mark_task, session.token, conn.participant.id, args["task"], args["action"])
        except StudyError as exc:
            raise SessionError("bad_task", str(exc)) from None

    async def op_export(self, conn, session, args):
        shape, revision = session.require_shape(), session.revision
        await self.record(session, conn.participant, "export", args)
        self.pin(session.token, revision, shape)
        # ?session= lets a router send the download to this session's replica
        return {"url": f"/export/{session.token}.{args['format']}?session={session.token}&revision={revision}"}

    def pin(self, token: str, revision: int, shape: Shape) -> None:
        """Hold the shape an export link names: its download is of this shape, whatever comes next."""
        self.pinned[(token, revision)] = shape
        self.pinned.move_to_end((token, revision))
        own = [key for key in self.pinned if key[0] == token]
        for key in own[:-PINNED_PER_SESSION]:
            del self.pinned[key]
        while len(self.pinned) > PINNED:
            self.pinned.popitem(last=False)

    async def export(self, token: str, file_type: str, revision: int | None = None) -> tuple[bytes, int]:
        """The file of session `token`'s shape at `revision` (the current one if None) and
        that revision. Each file is made once, also for requests that come while it is made."""
        shape = self.pinned.get((token, revision)) if revision is not None else None
        if shape is None:
            session = await self.snapshot(token)
            if revision is not None and revision != session.revision:
                raise SessionError("stale_export", f"session {token!r} has changed since revision {revision} was "
                                   "exported (and that shape is no longer held): export it again")
            shape, revision = session.require_shape(), session.revision
        key = (token, revision, file_type)
        job = self.exports.get(key)
        if job is None or _failed(job):
            job = self.exports[key] = asyncio.ensure_future(
                asyncio.get_running_loop().run_in_executor(self.exporter, self.engine.export, shape, file_type))
        self.exports.move_to_end(key)
        try:
            data = await asyncio.shield(job)   # a request that goes away leaves the file to the others
        finally:
            self._trim_exports()
        return data, revision

    def _trim_exports(self) -> None:
        held = 0
        for key, job in reversed(list(self.exports.items())):   # newest first
            if job.done():
                held += 0 if _failed(job) else len(job.result())
                if held > EXPORT_CACHE_BYTES or _failed(job):
                    del self.exports[key]


def applied(session: Session) -> dict:
    """What an ack names of the change it answers: the revision it made, the history's depths."""
    return {"revision": session.revision, "undo": len(session.undo_stack), "redo": len(session.redo_stack)}


def _failed(job: asyncio.Future) -> bool:
    return job.done() and (job.cancelled() or job.exception() is not None)


# ---------------------------------------------------------------- routes

async def websocket_endpoint(ws: WebSocket) -> None:
    """One connection: its messages handled in turn, its frames sent by its pump. A client
    that stops reading (its outbox overflows) is dropped at once, also one that sends nothing."""
    hub: Hub = ws.app.state.hub
    await ws.accept()
    conn = Connection(ws, hub.config.limits, hub.config.outbox, hub.config.outbox_bytes)
    tasks = [asyncio.create_task(conn.pump()), asyncio.create_task(_receive(hub, conn)),
             asyncio.create_task(conn.outbox.overflowed.wait())]
    try:
        await asyncio.wait(tasks[1:], return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        hub.detach(conn)
    if conn.outbox.overflowed.is_set():
        hub.metrics.errors["overflow"] += 1
        log.warning("dropped a connection whose client stopped reading")
        try:   # the socket may be full: the close is tried, not waited for
            await asyncio.wait_for(ws.close(1008, "the client does not read its messages"), 1)
        except Exception:
            pass


async def _receive(hub: Hub, conn: Connection) -> None:
    ws, limits = conn.ws, hub.config.limits
    try:
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                break
            text, op, seq = message.get("text"), None, None
            try:
                allowed = conn.allow()   # every frame costs a token, malformed or not
                op, seq, args = P.parse(text if text is not None else message.get("bytes", b""), limits)
                if not allowed:
                    raise P.ProtocolError("rate_limited", f"more than {limits.messages_per_second:.0f} messages "
                                                          "per second; this one was dropped", op, seq)
                await hub.handle(conn, op, seq, args)
            except P.ProtocolError as exc:
                hub.metrics.errors[exc.code] += 1
                conn.send(exc.frame())
            except SessionError as exc:
                hub.metrics.errors[exc.code] += 1
                conn.send(P.error_frame(exc.code, str(exc), op, seq))
            except RecordingError as exc:   # the database: nothing was applied (see Hub.lose)
                hub.metrics.errors["unavailable"] += 1
                log.warning("while handling %s: %s", op, exc)
                conn.send(P.error_frame("unavailable", UNAVAILABLE, op, seq))
            except ValueError as exc:   # the model refused (a blank sketch, an empty decode)
                hub.metrics.errors["failed"] += 1
                conn.send(P.error_frame("failed", str(exc), op, seq))
            except Exception as exc:    # a bug: reported, logged, and the connection goes on
                hub.metrics.errors["internal"] += 1
                log.exception("while handling %s", op)
                conn.send(P.error_frame("internal", f"internal error: {exc}", op, seq))
    except WebSocketDisconnect:
        pass


async def health(request: Request) -> JSONResponse:
    """503 while the database does not answer: a replica that cannot record serves nobody."""
    hub: Hub = request.app.state.hub
    try:
        await asyncio.wait_for(hub.database(hub.store.ping), 5)
    except (RecordingError, asyncio.TimeoutError) as exc:
        return JSONResponse({"status": "database unavailable", "error": str(exc) or "no answer in 5 s",
                             "replica": hub.config.replica}, 503)
    return JSONResponse({"status": "ok", "protocol": P.VERSION, "model": hub.config.engine.model,
                         "replica": hub.config.replica,
                         "sessions": len(hub.sessions), "connections": sum(len(c) for c in hub.members.values()),
                         "pending": len(hub.pending)})


async def metrics(request: Request) -> Response:
    hub: Hub = request.app.state.hub
    text = hub.metrics.render({
        "sens_sessions": ("Sessions held in memory.", len(hub.sessions)),
        "sens_connections": ("Open WebSocket connections.", sum(len(c) for c in hub.members.values())),
        "sens_queue_depth": ("Sessions with a generation running or waiting.", len(hub.pending)),
    })
    return Response(text, media_type="text/plain; version=0.0.4")


def _unavailable() -> JSONResponse:
    """What an HTTP read answers while the database does not."""
    return JSONResponse({"error": "The server cannot read its database right now. Try again shortly.",
                         "code": "unavailable"}, 503)


async def shapes(request: Request) -> JSONResponse:
    """The library of saved shapes (newest first), to take parts from."""
    hub: Hub = request.app.state.hub
    try:
        return JSONResponse(await hub.database(hub.store.shapes))
    except RecordingError as exc:
        log.warning("library: %s", exc)
        return _unavailable()


async def shape_thumbnail(request: Request) -> Response:
    """A saved shape's picture for the library (a PNG, drawn on the export thread)."""
    hub: Hub = request.app.state.hub
    shape_id = request.path_params["id"]
    asked = request.query_params.get("parts")
    parts = None
    if asked is not None:   # ?parts=1,4: those in colour, the rest grey
        pieces = asked.split(",")
        parts = [int(p) for p in pieces if p.isascii() and p.isdigit() and len(p) < 3]
        if len(parts) != len(pieces) or len(parts) > 64 or not all(p < 64 for p in parts):
            return JSONResponse({"error": f"parts must be slot numbers separated by commas, got {asked[:40]!r}",
                                 "code": "bad_field"}, 400)
    try:
        arrays = await hub.database(hub.store.shape, shape_id) if shape_id < 1 << 63 else None
    except RecordingError as exc:
        log.warning("thumbnail %s: %s", shape_id, exc)
        return _unavailable()
    if arrays is None:
        return JSONResponse({"error": f"no saved shape {shape_id}", "code": "unknown_shape"}, 404)
    try:
        png = await asyncio.get_running_loop().run_in_executor(hub.exporter, thumbnail, shape_of(arrays).mesh,
                                                               THUMBNAIL_SIZE, parts)
    except ValueError as exc:   # a shape with no surface
        return JSONResponse({"error": str(exc), "code": "empty_shape"}, 422)
    # a saved shape never changes
    return Response(png, media_type="image/png", headers={"Cache-Control": "private, max-age=86400"})


async def export(request: Request) -> Response:
    hub: Hub = request.app.state.hub
    name = request.path_params["name"]
    token, _, file_type = name.rpartition(".")
    if file_type not in MEDIA_TYPES:
        return JSONResponse({"error": f"unknown format {file_type!r}; use obj, ply, glb or stl"}, 400)
    asked = request.query_params.get("revision")
    if asked is not None and not (asked.isascii() and asked.isdigit() and len(asked) < 19):
        return JSONResponse({"error": f"revision must be a whole number, got {asked[:40]!r}"}, 400)
    try:
        data, revision = await hub.export(token, file_type, None if asked is None else int(asked))
    except SessionError as exc:
        return JSONResponse({"error": str(exc), "code": exc.code}, 410 if exc.code == "stale_export" else 404)
    except RecordingError as exc:
        log.warning("export %s: %s", name, exc)
        return _unavailable()
    filename = f"sens-{''.join(c for c in token[:8] if c.isalnum())}-r{revision}.{file_type}"
    return Response(data, media_type=MEDIA_TYPES[file_type],
                    headers={"Content-Disposition": f'attachment; filename="{filename}"'})


async def _expire_sessions(hub: Hub) -> None:
    while True:
        await asyncio.sleep(15)
        hub.expire()


def create_app(config: ServerConfig | None = None, engine: Engine | None = None) -> Starlette:
    import contextlib

    config = config or ServerConfig.from_env()
    hub = Hub(config, engine)

    @contextlib.asynccontextmanager
    async def lifespan(app):
        task = asyncio.create_task(_expire_sessions(hub))
        yield
        task.cancel()
        hub.stopping = True
        hub.worker.shutdown(wait=True, cancel_futures=True)    # the running job ends, queued ones do not start
        hub.exporter.shutdown(wait=True, cancel_futures=True)
        hub.recorder.shutdown(wait=True)   # every queued event reaches the log
        hub.store.close()

    routes = [
        WebSocketRoute("/ws", websocket_endpoint),
        Route("/health", health),
        Route("/metrics", metrics),
        Route("/api/shapes", shapes),
        Route("/api/shapes/{id:int}.png", shape_thumbnail),
        Route("/export/{name}", export),
        *STUDY_ROUTES,
    ]
    if Path(config.frontend).is_dir():
        routes.append(Mount("/", StaticFiles(directory=config.frontend, html=True)))
    app = Starlette(routes=routes, lifespan=lifespan)
    app.state.hub = hub
    return app


def serve(config: ServerConfig, quiet: bool = False, json_logs: bool = False) -> None:
    import uvicorn

    from .logs import configure

    configure(logging.WARNING if quiet else logging.INFO, json_logs)
    app = create_app(config)
    # frames above our own limit are refused by us with an error frame; far larger ones close.
    # On SIGTERM uvicorn stops accepting, and the lifespan below finishes the model job in
    # flight and writes every queued event before the process ends.
    uvicorn.run(app, host=config.host, port=config.port, ws_max_size=4 * config.limits.message_bytes,
                log_config=None, log_level="warning" if quiet else "info", timeout_graceful_shutdown=10)
