"""Recording: the event log is durable, complete enough to replay, and restores sessions."""
from __future__ import annotations

import asyncio
import os
import signal
import subprocess
from pathlib import Path

import numpy as np
import torch

from backend.bench import bench_log
from backend.client import Client
from backend.engine import Shape
from backend.recording import Store, pack_arrays, unpack_arrays
from backend.replay import replay, shape_arrays, shape_of
from backend.topology import free_port, spawn_serve, wait_http
from model.data.build import drawn_strokes
from model.data.surface import Mesh


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 180))


def test_replaying_the_log_gives_back_the_session_bit_for_bit(server):
    async def main():
        async with Client.connect(server.ws) as c:
            for pts in drawn_strokes("chair", 3):
                await c.draw(pts * 2 + 40)
            _, header, *_ = await c.next_mesh(revision=c.revision)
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
    assert np.array_equal(again.doc.shape.mesh.faces, live.doc.shape.mesh.faces)
    assert live.doc.shape.sketch is not None and np.array_equal(again.doc.shape.sketch, live.doc.shape.sketch)
    assert [s.id for s in again.doc.strokes] == [s.id for s in live.doc.strokes]
    assert all(np.array_equal(a.points, b.points) for a, b in zip(again.doc.strokes, live.doc.strokes))
    assert (len(again.undo_stack), len(again.redo_stack)) == (len(live.undo_stack), len(live.redo_stack))
    # and at an earlier event: the shape right after the refinement
    refined = next(e for e in events if e.kind == "refine")
    at = replay(token, [e for e in events if e.id <= refined.id])
    assert np.array_equal(at.doc.shape.z.numpy(), refined.arrays["z"])
    # what `sens bench log` reads of the same database: sizes by kind, and a restore timed
    log = bench_log(hub.config.database)
    assert log["kinds"]["refine"]["events"] >= 1 and 10 < log["kinds"]["refine"]["mean_kb"] < 400
    assert log["longest"]["events"] >= len(events) and log["longest"]["read_s"] > 0


def test_shape_events_are_recorded_compactly_and_older_ones_still_read():
    """A long session records hundreds of shapes: faces go as uint16 and the sketch as a PNG
    (the layout before held int32 faces and the sketch's raw pixels, and is still read)."""
    rng = np.random.default_rng(0)
    sketch = np.full((256, 256), 255, np.uint8)
    for _ in range(12):   # a drawing's lines
        y, x = rng.integers(0, 256, 2)
        sketch[y, max(0, x - 40):x + 40] = 0
    mesh = Mesh(rng.random((4000, 3), np.float32), rng.integers(0, 4000, (8000, 3)).astype(np.int32),
                rng.integers(0, 16, 8000).astype(np.int16))
    shape = Shape(torch.from_numpy(rng.random((16, 128), np.float32)), rng.random(16).astype(np.float32), mesh, sketch)
    compact = pack_arrays(**shape_arrays(shape))
    older = pack_arrays(z=shape.z.numpy(), presence=shape.presence, vertices=mesh.vertices, faces=mesh.faces,
                        face_part=mesh.face_part, sketch=sketch)
    assert len(compact) < 0.6 * len(older)
    for blob in (compact, older):
        again = shape_of(unpack_arrays(blob))
        assert again.mesh.faces.dtype == np.int32 and np.array_equal(again.mesh.faces, mesh.faces)
        assert np.array_equal(again.sketch, sketch) and np.array_equal(again.mesh.vertices, mesh.vertices)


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
