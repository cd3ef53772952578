"""Benchmarks that print their figures.

`sens bench infer`: the model path alone, in this process: growing freehand sketches of each
category (stroke by stroke, as a person draws) -> part latents (rasterize + sketch network),
and -> the decimated live mesh (`Engine.generate`: 65^3 coarse-to-fine, 8000 faces).

`sens bench serve`: simulated users drawing real strokes over real WebSockets.

A `sens serve` is started as a separate process on loopback (or an existing one, or a
whole topology behind a router, is used with --url). Each user draws freehand sketches of
generated shapes, streaming the points at pen speed; after each pen-up it waits for the mesh
of that sketch, then thinks a little and draws the next stroke. With --rooms, the users share
that many rooms. Printed: latency from stroke end to mesh frame received (p50, p95, max; and
per replica behind a router), messages per second, mesh frame sizes, the server's CPU use,
and whether any generation was still waiting at the end (a backlog).
"""
from __future__ import annotations

import asyncio
import json
import os
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .client import Client

CATEGORIES = ("chair", "lamp", "airplane")


@dataclass
class BenchConfig:
    users: int = 1
    strokes: int = 12          # per user
    points_per_second: float = 120.0   # pointer events of a pen
    chunk: int = 2             # points per stroke.points message
    think: float = 0.4         # seconds between a mesh and the next stroke
    seed: int = 0
    rooms: int = 0             # 0: every user alone in their own session


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def user_strokes(user: int, count: int, seed: int) -> list[np.ndarray]:
    """`count` strokes in canvas pixels: freehand sketches of generated shapes, one after another."""
    from model.data.build import drawn_strokes

    strokes, k = [], 0
    while len(strokes) < count:
        category = CATEGORIES[(user + k) % len(CATEGORIES)]
        sketch = drawn_strokes(category, 90_000 + 97 * user + k + seed)
        strokes += [s * 2 + 40 for s in sorted(sketch, key=len, reverse=True)]
        k += 1
    return strokes[:count]


async def _user(url: str, user: int, strokes: list[np.ndarray], config: BenchConfig, stats: dict,
                room: str | None) -> None:
    async with Client.connect(url, session=room) as c:
        replica = c.state.get("replica", "main")
        await c.request("ping", t=0)
        for i, pts in enumerate(strokes):
            sid = f"u{user}-{i}"            # unique in a shared room
            pts = np.c_[pts, np.full(len(pts), 0.6)].round(2).tolist()
            await c.send("stroke.begin", id=sid, width=2.0, points=pts[:config.chunk])
            for j in range(config.chunk, len(pts), config.chunk):
                await asyncio.sleep(config.chunk / config.points_per_second)
                await c.send("stroke.points", id=sid, points=pts[j:j + config.chunk])
            stats["sent"] += len(pts) // config.chunk + 2
            ended = time.perf_counter()
            ack = await c.request("stroke.end", id=sid)
            received, header, *_ = await c.next_mesh(timeout=60, revision=ack["revision"])
            stats["latency"].append(received - ended)
            stats["replica"].append(replica)
            stats["compute"].append(header.get("compute_ms", 0) / 1000)
            await asyncio.sleep(config.think)
        stats["frames"] += c.mesh_bytes


async def run_users(url: str, config: BenchConfig) -> dict:
    strokes = [user_strokes(u, config.strokes, config.seed) for u in range(config.users)]
    stats = {"latency": [], "compute": [], "frames": [], "sent": 0, "replica": []}
    rooms = [None] * config.users
    if config.rooms:
        ids = []
        for _ in range(config.rooms):          # open the rooms, then everyone joins one
            async with Client.connect(url) as c:
                ids.append(c.state["session"])
        rooms = [ids[u % config.rooms] for u in range(config.users)]
    started = time.perf_counter()
    await asyncio.gather(*(_user(url, u, s, config, stats, room) for u, (s, room) in enumerate(zip(strokes, rooms))))
    stats["seconds"] = time.perf_counter() - started
    return stats


def _health(http: str) -> dict:
    return json.loads(urllib.request.urlopen(http + "/health", timeout=10).read())


def bench_serve(config: BenchConfig, url: str | None = None, port: int = 8765) -> dict:
    from .topology import spawn_serve, wait_http

    process = None
    if url is None:
        process = spawn_serve(port, None, "--quiet")
        url = f"ws://127.0.0.1:{port}/ws"
    http = url.replace("ws://", "http://").rsplit("/ws", 1)[0]
    try:
        wait_http(http + "/health", 120, process)
        # one warm-up sketch (first calls into torch are slow), not counted
        asyncio.run(run_users(url, BenchConfig(users=1, strokes=2, think=0.0, seed=config.seed + 1)))
        cpu0 = _cpu_seconds(process.pid) if process else None
        stats = asyncio.run(run_users(url, config))
        cpu = (_cpu_seconds(process.pid) - cpu0) / stats["seconds"] if process else None
        pending = _health(http).get("pending")
    finally:
        if process:
            process.terminate()
            process.wait(10)
    latency = np.array(stats["latency"]) * 1000
    replicas = np.array(stats["replica"])
    per_replica = {r: {"strokes": int((replicas == r).sum()), "p50_ms": float(np.percentile(latency[replicas == r], 50)),
                       "p95_ms": float(np.percentile(latency[replicas == r], 95))} for r in sorted(set(replicas))}
    return {"users": config.users, "rooms": config.rooms, "strokes": len(latency), "per_replica": per_replica,
            "p50_ms": float(np.percentile(latency, 50)), "p95_ms": float(np.percentile(latency, 95)),
            "max_ms": float(latency.max()), "compute_p50_ms": float(np.median(stats["compute"]) * 1000),
            "messages_per_s": (stats["sent"] + len(latency) * 2) / stats["seconds"],
            "mesh_frame_kb_mean": float(np.mean(stats["frames"]) / 1024),
            "mesh_frame_kb_max": float(np.max(stats["frames"]) / 1024),
            "server_cpu_cores": cpu, "pending_at_end": pending, "seconds": stats["seconds"]}


def report(result: dict) -> str:
    cpu = "n/a" if result["server_cpu_cores"] is None else f"{result['server_cpu_cores']:.2f} cores"
    replicas = "; ".join(f"replica {r}: p50 {v['p50_ms']:.0f} ms, p95 {v['p95_ms']:.0f} ms over {v['strokes']} strokes"
                         for r, v in result["per_replica"].items())
    return (f"{result['users']} user(s), {result['strokes']} strokes: stroke end -> mesh p50 {result['p50_ms']:.0f} ms, "
            f"p95 {result['p95_ms']:.0f} ms, max {result['max_ms']:.0f} ms (server compute p50 "
            f"{result['compute_p50_ms']:.0f} ms); {result['messages_per_s']:.0f} messages/s; mesh frames "
            f"{result['mesh_frame_kb_mean']:.0f} KB mean, {result['mesh_frame_kb_max']:.0f} KB max; server CPU {cpu}; "
            f"generations waiting at the end: {result['pending_at_end']}\n{replicas}")


def freehand_sketch(category: str, k: int) -> list:
    """The k-th freehand sketch of a generated shape that the model benchmarks draw, as strokes
    in canvas pixels."""
    from model.data.build import drawn_strokes

    from .engine import Stroke

    return [Stroke(str(i), np.c_[s * 2 + 40, np.full(len(s), 0.6)].astype(np.float32))
            for i, s in enumerate(drawn_strokes(category, 95_000 + k))]


def sketch_latents(pipe, sketches: int) -> dict:
    """The sketch network's part latents of `sketches` whole freehand sketches per category:
    what the app meshes live (`sens bench mesh --latents sketch`)."""
    from .engine import rasterize

    return {category: [pipe.infer(rasterize(freehand_sketch(category, k))).z for k in range(sketches)]
            for category in CATEGORIES}


def bench_infer(model: str = "auto", sketches: int = 4, threads: int | None = None, pause: float = 0.0) -> dict:
    """p50 / p95 of sketch -> part latents and sketch -> decimated mesh, over `sketches`
    freehand sketches per category, each timed after every stroke (warm-up not counted).
    `pause`: seconds idle before each timed stroke, as the app is between a user's strokes (on
    this machine's virtual cores the same work ran 1.1-1.3x slower after an idle second: README)."""
    from .engine import Engine, EngineConfig, rasterize

    if not pause >= 0:
        raise ValueError(f"the pause before each stroke must be 0 s or more, got {pause}")
    config = EngineConfig(model=model)
    if threads:
        config.threads = threads
    engine = Engine(config)
    growing = []
    for k in range(sketches):
        for category in CATEGORIES:
            strokes = freehand_sketch(category, k)
            growing += [strokes[:n] for n in range(1, len(strokes) + 1)]
    latents, meshes, faces = [], [], []
    for i, strokes in enumerate([growing[0]] * 3 + growing):   # three warm-up calls
        if i >= 3:
            time.sleep(pause)
        started = time.perf_counter()
        engine.pipeline.infer(rasterize(strokes))
        middle = time.perf_counter()
        try:
            shape = engine.generate(strokes)
        except ValueError:            # decoded to nothing: no mesh to time
            continue
        if i >= 3:
            latents.append(middle - started)
            meshes.append(time.perf_counter() - middle)
            faces.append(len(shape.mesh.faces))
    ms = lambda a, q: float(np.percentile(np.array(a) * 1000, q))  # noqa: E731
    return {"model": model, "threads": engine.config.threads, "pause_s": pause, "sketches": len(meshes),
            "latents_p50_ms": ms(latents, 50), "latents_p95_ms": ms(latents, 95),
            "mesh_p50_ms": ms(meshes, 50), "mesh_p95_ms": ms(meshes, 95), "faces_mean": float(np.mean(faces))}


def report_infer(r: dict) -> str:
    return (f"{r['sketches']} sketches, model {r['model']}, {r['threads']} torch thread(s), {r['pause_s']:g} s idle "
            f"before each: sketch -> part latents "
            f"p50 {r['latents_p50_ms']:.1f} ms, p95 {r['latents_p95_ms']:.1f} ms; sketch -> decimated mesh "
            f"({r['faces_mean']:.0f} faces on average) p50 {r['mesh_p50_ms']:.0f} ms, p95 {r['mesh_p95_ms']:.0f} ms")


def bench_log(database: str) -> dict:
    """What a recording takes: per kind of event, how many and their mean size; and how long
    the session with the longest log takes to restore (read, then replayed, as after a restart)."""
    from .recording import Store
    from .replay import SHAPE_EVENTS, replay

    store = Store(database)
    try:
        kinds, longest = store.sizes()
        result = {"database": database, "kinds": {k: {"events": n, "mean_kb": b / 1024} for k, n, b in kinds},
                  "total_mb": sum(n * b for _, n, b in kinds) / 2 ** 20}
        if longest is not None:
            started = time.perf_counter()
            events = store.events(longest[0])
            read = time.perf_counter() - started
            replay(longest[0], events)
            result["longest"] = {"events": longest[1], "shape_events": sum(e.kind in SHAPE_EVENTS for e in events),
                                 "read_s": read, "replay_s": time.perf_counter() - started - read}
    finally:
        store.close()
    return result


def report_log(r: dict) -> str:
    lines = [f"{kind:14s} {k['events']:7d} events  {k['mean_kb']:8.1f} KB each" for kind, k in r["kinds"].items()]
    lines.append(f"in all {r['total_mb']:.1f} MB")
    if "longest" in r:
        x = r["longest"]
        lines.append(f"longest session: {x['events']} events, {x['shape_events']} shapes; restored in "
                     f"{x['read_s']:.2f} s reading + {x['replay_s']:.2f} s replaying")
    return "\n".join(lines)
