"""A small asyncio client of the protocol, for the tests and `sens bench serve`.

    async with Client.connect("ws://127.0.0.1:8000/ws") as c:
        await c.draw(points)                   # begin, streamed points, end
        header, vertices, faces, parts = await c.next_mesh()
        await c.request("select", parts=[3])
        await c.request("refine")
"""
from __future__ import annotations

import asyncio
import itertools
import json
import secrets
import time
from contextlib import asynccontextmanager

import numpy as np
import websockets

from . import protocol as P


class ServerError(RuntimeError):
    def __init__(self, frame: dict):
        super().__init__(f"{frame.get('code')}: {frame.get('message')}")
        self.frame = frame
        self.code = frame.get("code")


class Client:
    def __init__(self, ws):
        self.ws = ws
        self.seq = itertools.count(1)
        self.waiting: dict[int, asyncio.Future] = {}
        self.events: asyncio.Queue = asyncio.Queue()     # server messages that answer no request
        self.meshes: asyncio.Queue = asyncio.Queue()     # (received at, header, vertices, faces, parts)
        self.mesh_bytes: list[int] = []
        self.state: dict | None = None
        self.revision = 0    # the newest revision this client has heard of (states, acks, others' strokes)
        self.reader = asyncio.get_running_loop().create_task(self._read())

    @classmethod
    @asynccontextmanager
    async def connect(cls, url: str, session: str | None = None, hello: bool = True):
        """Join `session`, or create a new one under a fresh id. The id also goes in the URL
        (`?session=`), which is what a router hashes to keep a room on one replica."""
        create = session is None
        session = session or secrets.token_urlsafe(16)
        async with websockets.connect(f"{url}?session={session}", max_size=2 ** 24) as ws:
            client = cls(ws)
            try:
                if hello:
                    client.state = await client.request("hello", version=P.VERSION, session=session, create=create)
                yield client
            finally:
                client.reader.cancel()

    async def _read(self) -> None:
        try:
            async for frame in self.ws:
                if isinstance(frame, bytes):
                    header, vertices, faces, parts = P.read_mesh_frame(frame)
                    self.mesh_bytes.append(len(frame))
                    await self.meshes.put((time.perf_counter(), header, vertices, faces, parts))
                    continue
                message = json.loads(frame)
                if message.get("op") == "state":
                    self.state = message
                if message.get("op") in ("state", "ack", "stroke.end") and "revision" in message:
                    self.revision = max(self.revision, message["revision"])
                future = self.waiting.pop(message.get("seq"), None) if message.get("seq") is not None else None
                if future is not None and not future.done():
                    future.set_result(message)
                else:
                    await self.events.put(message)
        finally:   # closed: a request waiting for its answer hears so at once, not at its timeout
            for future in self.waiting.values():
                if not future.done():
                    future.set_exception(ConnectionError("the connection closed before the answer came"))
            self.waiting.clear()

    async def send_raw(self, text: str) -> None:
        await self.ws.send(text)

    async def send(self, op: str, **fields) -> int:
        seq = next(self.seq)
        await self.ws.send(json.dumps({"op": op, "seq": seq, **fields}))
        return seq

    async def request(self, op: str, timeout: float = 30.0, **fields) -> dict:
        """Send one message and wait for its answer; a server error frame raises ServerError."""
        seq = next(self.seq)
        if self.reader.done():
            raise ConnectionError("the connection is closed")
        future = asyncio.get_running_loop().create_future()
        self.waiting[seq] = future
        await self.ws.send(json.dumps({"op": op, "seq": seq, **fields}))
        reply = await asyncio.wait_for(future, timeout)
        if reply.get("op") == "error":
            raise ServerError(reply)
        return reply

    async def draw(self, points: np.ndarray, width: float = 2.0, stroke_id: str | None = None,
                   chunk: int = 12) -> str:
        """Stream one stroke as a pen would: begin, points in chunks, end (which is awaited)."""
        stroke_id = stroke_id or f"s{next(self.seq)}"
        pts = np.asarray(points, float).round(2).tolist()
        await self.send("stroke.begin", id=stroke_id, width=width, points=pts[:chunk])
        for i in range(chunk, len(pts), chunk):
            await self.send("stroke.points", id=stroke_id, points=pts[i:i + chunk])
        await self.request("stroke.end", id=stroke_id)
        return stroke_id

    async def next_mesh(self, timeout: float = 30.0, revision: int | None = None):
        """The next mesh frame (with a revision of at least `revision`; `self.revision` for the
        shape of everything this client has heard of)."""
        deadline = time.monotonic() + timeout
        while True:
            item = await asyncio.wait_for(self.meshes.get(), max(deadline - time.monotonic(), 0.01))
            if revision is None or item[1]["revision"] >= revision:
                return item

    def drain_meshes(self) -> None:
        while not self.meshes.empty():
            self.meshes.get_nowait()
