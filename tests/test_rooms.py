"""Shared rooms: clients doing random operations at once converge on the server's state."""
from __future__ import annotations

import asyncio
import hashlib
import json
import threading
import time
import urllib.request
from contextlib import asynccontextmanager

import numpy as np
import pytest

from backend.client import Client, ServerError
from model.data.build import drawn_strokes


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 120))


class RoomView:
    """What one client knows of the room, folded from what the server sent it."""

    def __init__(self, client: Client):
        self.client = client
        self.revision = client.state["revision"]
        self.strokes = {s["id"]: s["points"] for s in client.state["strokes"]}

    def fold(self) -> None:
        while not self.client.events.empty():
            self.apply(self.client.events.get_nowait())

    def apply(self, m: dict) -> None:
        if m["op"] == "state" and m["revision"] >= self.revision:
            self.revision = m["revision"]
            self.strokes = {s["id"]: s["points"] for s in m["strokes"]}
        elif m["op"] == "stroke.end" and m["revision"] > self.revision:
            self.revision = m["revision"]
            self.strokes[m["stroke"]["id"]] = m["stroke"]["points"]

    def own_stroke(self, ack: dict, stroke_id: str, points) -> None:
        if ack["revision"] > self.revision:
            self.revision = ack["revision"]
            self.strokes[stroke_id] = points


async def random_user(client: Client, view: RoomView, rng: np.random.Generator, name: str, steps: int) -> None:
    pool = [s * 2 + 30 for s in drawn_strokes("chair", int(rng.integers(100)))]
    for k in range(steps):
        view.fold()
        action = rng.choice(["draw", "draw", "draw", "undo", "redo", "erase", "select"])
        try:
            if action == "draw":
                pts = np.c_[pool[k % len(pool)], np.full(len(pool[k % len(pool)]), 0.5)].round(2)
                sid = f"{name}-{k}"
                await client.send("stroke.begin", id=sid, points=pts[:5].tolist())
                await client.send("stroke.points", id=sid, points=pts[5:].tolist())
                ack = await client.request("stroke.end", id=sid)
                view.fold()
                view.own_stroke(ack, sid, pts.tolist())
            elif action == "erase":
                if view.strokes:
                    await client.request("erase", ids=[sorted(view.strokes)[int(rng.integers(len(view.strokes)))]])
            elif action == "select":
                await client.request("select", parts=[int(rng.integers(16))])
            else:
                await client.request(str(action))
        except Exception as exc:   # refusals (a stroke erased by someone else, nothing to undo) are part of the game
            assert getattr(exc, "code", None) in {"unknown_stroke", "nothing_to_undo", "nothing_to_redo", "no_shape",
                                                   "unknown_part", "stale"}, exc
        await asyncio.sleep(float(rng.uniform(0, 0.05)))


def test_three_clients_in_one_room_converge(server):
    async def main():
        async with Client.connect(server.ws) as a:
            token = a.state["session"]
            async with Client.connect(server.ws, session=token) as b, Client.connect(server.ws, session=token) as c:
                views = [RoomView(x) for x in (a, b, c)]
                rng = np.random.default_rng(7)
                await asyncio.gather(*(random_user(x, v, np.random.default_rng(rng.integers(1 << 30)), n, 14)
                                       for x, v, n in zip((a, b, c), views, "abc")))
                # quiet: no generation running, everything delivered
                for _ in range(200):
                    health = json.loads(urllib.request.urlopen(server.url + "/health", timeout=5).read())
                    if health["pending"] == 0:
                        break
                    await asyncio.sleep(0.1)
                for x in (a, b, c):
                    await x.request("ping", t=0)
                await asyncio.sleep(0.3)
                for v in views:
                    v.fold()
                session = server.app.state.hub.sessions[token]
                truth = {s.id: np.round(s.points, 2).tolist() for s in session.doc.strokes}
                assert len(truth) > 0
                for v in views:
                    assert v.revision == session.revision
                    assert sorted(v.strokes) == sorted(truth)
                    for sid, pts in truth.items():
                        assert np.allclose(np.asarray(v.strokes[sid])[:, :2], np.asarray(pts)[:, :2], atol=0.011)
                # the same shape everywhere: the newest mesh frame of each client
                last = []
                for x in (a, b, c):
                    frames = []
                    while not x.meshes.empty():
                        frames.append(x.meshes.get_nowait())
                    last.append(frames[-1] if frames else None)
                if session.doc.shape is not None:
                    for item in last:
                        assert item is not None and np.array_equal(item[2], session.doc.shape.mesh.vertices)

                # a late joiner gets the full state at once
                async with Client.connect(server.ws, session=token) as late:
                    assert late.state["revision"] == session.revision
                    assert sorted(s["id"] for s in late.state["strokes"]) == sorted(truth)
                    assert {p["id"] for p in late.state["participants"]} >= {a.state["you"]["id"], b.state["you"]["id"]}
    asyncio.run(asyncio.wait_for(main(), 240))


# ---------------------------------------------------------------- edits that race each other
# The model's worker thread and the recorder's are held by a gate (in this process, on the real
# server and model), so that another member's change lands while an operation waits: the order
# that two people acting at once give only now and then, every time.

VIEW = {"eye": [1.6, 1.1, 2.2], "target": [0, 0, 0], "fov": 40, "aspect": 1.25}


class Gate:
    """Holds a thread pool's one thread until opened."""

    def __init__(self, pool):
        self.opened = threading.Event()
        self.held = pool.submit(self.opened.wait)

    def open(self):
        self.opened.set()
        self.held.result(10)


async def until(condition, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "the server never got there"
        await asyncio.sleep(0.01)


async def chair(c: Client, strokes=None) -> None:
    for pts in strokes or drawn_strokes("chair", 3):
        await c.draw(pts * 2 + 40)
    await c.next_mesh(revision=c.revision)


@asynccontextmanager
async def two_in_a_room(server):
    """A with a chair and its first part selected, and B in the same room: (a, b, session)."""
    async with Client.connect(server.ws) as a:
        await chair(a)
        session = server.app.state.hub.sessions[a.state["session"]]
        async with Client.connect(server.ws, session=session.token) as b:
            await a.request("select", parts=session.doc.shape.parts[:1])
            yield a, b, session


def quiet(hub) -> None:
    """Every queued model job and write has run."""
    hub.worker.submit(lambda: None).result(60)
    hub.recorder.submit(lambda: None).result(60)


async def refused(request, pool, change) -> None:
    """`request` is refused with `stale` when `change()` lands while it waits for `pool`."""
    gate = Gate(pool)
    try:
        asked = asyncio.ensure_future(request)
        await asyncio.sleep(0.2)            # the request waits at the gate now
        await change()
    finally:
        gate.open()
    with pytest.raises(ServerError) as err:
        await asked
    assert err.value.code == "stale"


def test_an_operation_computed_from_a_document_that_changed_while_it_waited_is_refused(server):
    hub = server.app.state.hub

    async def main():
        async with two_in_a_room(server) as (a, b, session):
            saved = (await a.request("save", name="for take"))["shape"]
            # parts taken from the library while the other member undoes (the take waits for
            # the database, the undo's record behind it): before, it landed on the undone document
            undone = []

            async def undo():
                revision = session.revision
                undone.append(asyncio.ensure_future(b.request("undo")))
                await until(lambda: session.revision > revision)

            await refused(a.request("take", shape=saved), hub.recorder, undo)
            await undone[0]
            await a.request("redo")
            quiet(hub)
            # an outline while the other member clears: before, the old shape's outline landed on
            # the new sketch, as if it showed that sketch's shape, and Generate did nothing
            strokes = session.doc.strokes
            await refused(a.request("outline", view=VIEW, canvas={"width": 800, "height": 600}, mode="add"),
                          hub.worker, lambda: b.request("clear"))
            assert session.doc.strokes == () and session.doc.shape is None
            await b.request("undo")
            assert session.doc.strokes == strokes
            quiet(hub)
            # a refine while the other member draws
            await a.request("select", parts=session.doc.shape.parts[:1])
            await refused(a.request("refine"), hub.worker, lambda: b.draw(drawn_strokes("chair", 5)[0] * 2))
            quiet(hub)
    run(main())


def test_live_waits_while_parts_are_selected_so_redraw_keeps_every_other_part(server):
    """Select parts, draw them anew, Redraw parts: with Live on, each stroke used to remake
    the whole shape before Redraw could keep the other parts. Refine and take wait for the
    newest strokes instead of leaving them out of the shape for good."""
    hub = server.app.state.hub

    async def main():
        async with Client.connect(server.ws) as c:
            await chair(c, drawn_strokes("chair", 5))
            session = hub.sessions[c.state["session"]]
            shape = session.doc.shape
            picked = shape.parts[:2]
            await c.request("select", parts=picked)
            c.drain_meshes()
            for pts in drawn_strokes("chair", 11)[:2]:
                await c.draw(pts * 2 + 40)
            quiet(hub)
            assert session.doc.shape is shape and not session.doc.fresh and c.meshes.empty()
            with pytest.raises(ServerError) as err:
                await c.request("refine")
            assert err.value.code == "behind"
            await c.request("replace")
            z0, z1 = shape.z, session.doc.shape.z
            others = [i for i in range(16) if i not in picked]
            assert bool((z1[others] == z0[others]).all()) and not bool((z1[picked] == z0[picked]).all())
            assert session.doc.fresh
            # with nothing selected, Live takes the strokes again: a stroke, then a shape of all of them
            await c.request("select", parts=[], mode="set")
            await c.draw(drawn_strokes("chair", 11)[2] * 2 + 40)
            await c.next_mesh(revision=session.revision)
            assert session.doc.fresh and session.doc.shape is not shape
    run(main())


def test_a_member_sees_the_strokes_being_drawn_and_the_log_says_who_was_there_and_where_parts_came_from(server):
    hub = server.app.state.hub

    async def main():
        async with Client.connect(server.ws) as a, Client.connect(server.ws) as other:
            await chair(a)
            await chair(other, drawn_strokes("chair", 12))
            token = a.state["session"]
            session = hub.sessions[token]
            # a stroke being drawn is in the state a member is sent meanwhile, and a late joiner's
            head = (drawn_strokes("chair", 5)[0] * 2 + 40).round(2)[:6]
            await a.send("stroke.begin", id="open", points=np.c_[head, np.full(len(head), 0.5)].tolist())
            await a.request("ping", t=0)
            async with Client.connect(server.ws, session=token) as late:
                drawing = {d["id"]: d for d in late.state["drawing"]}
                assert list(drawing) == ["open"] and np.allclose(np.asarray(drawing["open"]["points"])[:, :2], head)
                late_id = late.state["you"]["id"]
            async with Client.connect(server.ws, session=token) as again:   # those online, not every tab that came
                assert late_id not in {p["id"] for p in again.state["participants"]}
                assert {p["id"] for p in again.state["participants"]} == {a.state["you"]["id"], again.state["you"]["id"]}
            await a.request("stroke.end", id="open", points=[])
            # an ack names the revision its own change made, though another member's change
            # follows it while it is recorded
            async with Client.connect(server.ws, session=token) as b:
                gate = Gate(hub.recorder)
                try:
                    undo = asyncio.ensure_future(a.request("undo"))   # applied at once, acked once recorded
                    await until(lambda: bool(session.redo_stack))
                    mine = session.revision
                    redo = asyncio.ensure_future(b.request("redo"))
                    await until(lambda: session.revision > mine)
                finally:
                    gate.open()
                assert (await undo)["revision"] == mine and (await redo)["revision"] == mine + 1
            quiet(hub)
            # parts taken: the log names where from, a session by a digest of its id only
            theirs = other.state["session"]
            await a.request("take", session=theirs, parts=[0])
            saved = (await other.request("save", name="x"))["shape"]
            await a.request("take", shape=saved, parts=[1])
        quiet(hub)
        events = hub.store.events(token)
        takes = [e.data["from"] for e in events if e.kind == "take"]
        assert takes == [{"session": hashlib.sha256(theirs.encode()).hexdigest()[:16]}, {"shape": saved}]
        assert all(theirs not in json.dumps(e.data) for e in events)
        comings = [(e.kind, e.data["participant"]) for e in events if e.kind in ("join", "leave")]
        assert ("join", late_id) in comings and ("leave", late_id) in comings
        assert comings.index(("join", late_id)) < comings.index(("leave", late_id))
    run(main())


def test_a_stroke_of_a_member_with_parts_selected_does_not_lose_another_members_shape(server):
    """B draws with Live on; A, with parts selected, draws while B's shape is being made. A's
    stroke stops that generation (its result would be stale), and no generation of A's own
    follows: before, B's shape never came, and B's spinner turned for good."""
    hub = server.app.state.hub

    async def main():
        async with two_in_a_room(server) as (a, b, session):
            gate = Gate(hub.worker)
            try:
                await b.draw(drawn_strokes("chair", 5)[0] * 2 + 40, stroke_id="b-1")   # its generation waits
                await a.draw(drawn_strokes("chair", 5)[1] * 2 + 40, stroke_id="a-1")   # and is stopped by this
                drawn = session.revision
            finally:
                gate.open()
            await b.next_mesh(revision=drawn + 1)
            quiet(hub)
            assert session.doc.fresh and {"b-1", "a-1"} <= session.doc.stroke_ids()
    run(main())
