"""The scale-out topology on loopback: nginx hashing the room id over two `sens serve`
replicas, both recording into one PostgreSQL."""
from __future__ import annotations

import asyncio
import base64
import json
import urllib.request

import cv2
import numpy as np
import pytest

from backend.client import Client
from backend.recording import Store
from backend.topology import Topology
from model.data.build import drawn_strokes


@pytest.fixture(scope="module")
def topology():
    t = Topology(replicas=2).start()
    yield t
    t.stop()


def test_a_room_stays_on_one_replica_and_both_replicas_record(topology):
    ws = topology.url.replace("http://", "ws://") + "/ws"

    async def main():
        replicas, rooms = {}, []
        for _ in range(10):                       # rooms spread over the replicas by their id
            async with Client.connect(ws) as c:
                replicas.setdefault(c.state["replica"], []).append(c.state["session"])
                rooms.append(c.state["session"])
                await c.draw(drawn_strokes("chair", 3)[0] * 2 + 30)
        assert set(replicas) == {"r1", "r2"}
        room = rooms[0]
        async with Client.connect(ws, session=room) as a, Client.connect(ws, session=room) as b:
            assert a.state["replica"] == b.state["replica"]
            await a.draw(drawn_strokes("chair", 3)[1] * 2 + 30, stroke_id="from-a")
            while True:
                event = await asyncio.wait_for(b.events.get(), 30)
                if event["op"] == "stroke.end":
                    break
            assert event["stroke"]["id"] == "from-a"
            _, header, *_ = await b.next_mesh(timeout=60)
            assert header["faces"] > 0
        return replicas

    replicas = asyncio.run(asyncio.wait_for(main(), 240))
    recorded = {s["session"]: s["events"] for s in Store(topology.database).sessions()}
    for name, sessions in replicas.items():
        assert all(recorded.get(s, 0) >= 2 for s in sessions), name   # join + the stroke, from each replica
    health = json.loads(urllib.request.urlopen(topology.url + "/health", timeout=10).read())
    assert health["status"] == "ok"


def test_nginx_passes_large_requests_and_a_second_topology_on_its_port_is_refused(topology):
    # a study with a reference image: nginx buffers a body this large to a temp file
    image = cv2.imencode(".png", np.random.default_rng(0).integers(0, 256, (160, 160), np.uint8))[1].tobytes()
    study = {"name": "via nginx", "tasks": [{"title": "Target", "reference": "data:image/png;base64,"
                                             + base64.b64encode(image).decode()}]}
    body = json.dumps(study).encode()
    assert len(body) > 30_000
    request = urllib.request.Request(topology.url + "/api/studies", body, {"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=60) as reply:
        assert reply.status == 201 and json.loads(reply.read())["study"]
    with pytest.raises(RuntimeError, match=f"port {topology.port} is in use"):
        Topology(replicas=1, port=topology.port).start()   # before it starts anything


def test_a_replica_that_dies_is_named_and_its_log_can_be_kept(topology):
    """Last in this module: it kills a replica. The others take its rooms (nginx routes round it)."""
    name, port, process = topology.servers[-1]
    process.kill()
    process.wait(20)
    assert [(n, p) for n, p, _, _ in topology.exited()] == [(name, port)]
    log = topology.exited()[0][3]
    assert log.is_file()
    ws = topology.url.replace("http://", "ws://") + "/ws"

    async def main():
        for _ in range(4):   # every room reaches a live replica
            async with Client.connect(ws) as c:
                assert c.state["replica"] != name
    asyncio.run(asyncio.wait_for(main(), 120))
