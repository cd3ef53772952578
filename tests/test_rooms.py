"""Shared rooms: clients doing random operations at once converge on the server's state."""
from __future__ import annotations

import asyncio
import json
import urllib.request

import numpy as np

from backend.client import Client
from model.data.build import drawn_strokes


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
