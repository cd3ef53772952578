"""Recording: the event log is durable, complete enough to replay, and restores sessions."""
from __future__ import annotations

import asyncio
import os
import signal
import subprocess
from pathlib import Path

import numpy as np

from backend.client import Client
from backend.recording import Store
from backend.replay import replay
from backend.topology import free_port, spawn_serve, wait_http
from model.data.build import drawn_strokes


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 180))


def test_replaying_the_log_gives_back_the_session_bit_for_bit(server):
    async def main():
        async with Client.connect(server.ws) as c:
            for pts in drawn_strokes("chair", 3):
                await c.draw(pts * 2 + 40)
            _, header, *_ = await c.next_mesh(revision=c.state["revision"])
            await c.request("select", parts=header["parts"][:1])
            c.drain_meshes()
            await c.request("refine")
            await c.next_mesh()
            await c.request("undo")
            await c.request("redo")
            await c.request("live", on=False)
            await c.draw(drawn_strokes("chair", 8)[0] * 2 + 40)
            # a part of the shape as it is now: the refined part may have left the shape, and the
            # selection with it
            await c.request("select", parts=c.state["shape"]["parts"][:1])
            await c.request("replace")
            await c.request("erase", ids=[c.state["strokes"][0]["id"]] if c.state["strokes"] else ["nothing"])
            return c.state["session"]

    token = run(main())
    hub = server.app.state.hub
    live = hub.sessions[token]
    hub.recorder.submit(lambda: None).result()          # every queued write has landed
    events = Store(hub.config.database).events(token)
    again = replay(token, events)
    assert again.doc.shape is not None
    assert bool((again.doc.shape.z == live.doc.shape.z).all())
    assert np.array_equal(again.doc.shape.mesh.vertices, live.doc.shape.mesh.vertices)
    assert [s.id for s in again.doc.strokes] == [s.id for s in live.doc.strokes]
    assert all(np.array_equal(a.points, b.points) for a, b in zip(again.doc.strokes, live.doc.strokes))
    assert (len(again.undo_stack), len(again.redo_stack)) == (len(live.undo_stack), len(live.redo_stack))
    # and at an earlier event: the shape right after the refinement
    refined = next(e for e in events if e.kind == "refine")
    at = replay(token, [e for e in events if e.id <= refined.id])
    assert np.array_equal(at.doc.shape.z.numpy(), refined.arrays["z"])


def start_server(port: int, database: Path) -> subprocess.Popen:
    process = spawn_serve(port, {"SENS_DATABASE": str(database), "SENS_THREADS": "1"}, "--quiet")
    try:
        wait_http(f"http://127.0.0.1:{port}/health", 90, process)
    except RuntimeError:
        process.kill()
        raise
    return process


def test_sigkill_loses_no_acknowledged_event_and_the_session_comes_back(tmp_path):
    database = tmp_path / "sens.db"
    port = free_port()
    url = f"ws://127.0.0.1:{port}/ws"
    process = start_server(port, database)
    acked: list[str] = []

    async def work():
        async with Client.connect(url) as c:
            token, me = c.state["session"], c.state["you"]["id"]
            await c.request("live", on=False)
            for i, pts in enumerate(drawn_strokes("lamp", 4)):
                acked.append(await c.draw(pts * 2 + 30, stroke_id=f"k{i}"))
            await c.request("generate")
            await c.next_mesh()
            # keep streaming while the server is killed: whatever was acknowledged must be on disk
            for i in range(200):
                stroke = f"late{i}"
                await c.send("stroke.begin", id=stroke, points=[[10.0 + i, 10.0], [20.0 + i, 30.0]])
                try:
                    await c.request("stroke.end", id=stroke, timeout=5)
                except Exception:
                    break
                acked.append(stroke)
                if i == 20:
                    os.kill(process.pid, signal.SIGKILL)
            return token, me

    try:
        token, me = run(work())
    finally:
        process.kill()
        process.wait(10)
    events = Store(str(database)).events(token, with_arrays=False)
    ended = {e.data["id"] for e in events if e.kind == "stroke.end"}
    assert set(acked) <= ended and len(acked) >= 25
    assert any(e.kind == "generated" for e in events)

    # a new server on the same database: the participant resumes where they were
    process = start_server(port, database)
    try:
        async def resume():
            async with Client.connect(url, session=token) as c:
                assert c.state["session"] == token
                assert [s["id"] for s in c.state["strokes"]] == [i for i in [*acked] if i in ended]
                _, header, *_ = await c.next_mesh()
                assert header["faces"] > 0
            async with Client.connect(url, session=token) as c:
                await c.request("hello", version=1, session=token, participant=me)
                assert c.state["you"]["id"] == me
        run(resume())
    finally:
        process.terminate()
        process.wait(10)
