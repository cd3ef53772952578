"""The recording and the studies on PostgreSQL: a real server from Debian's packages, started
for the test in a temporary folder (`./dev test` installs it)."""
from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from backend.client import Client
from backend.recording import Store
from backend.study import Studies
from backend.topology import LocalPostgres, free_port
from model.data.build import drawn_strokes

from conftest import RunningServer


@pytest.fixture(scope="module")
def postgres_url():
    pg = LocalPostgres().start()
    yield pg.url
    pg.stop()


def test_events_studies_and_shapes_round_trip(postgres_url):
    store = Store(postgres_url)
    store.open_session("s1")
    first = store.append("s1", "p1", "stroke.end", {"id": "a"}, {"z": np.arange(6, dtype=np.float32)})
    time.sleep(0.01)
    second = store.append("s1", "p1", "undo", {})
    events = store.events("s1")
    assert [e.id for e in events] == [first, second] and events[0].arrays["z"].tolist() == [0, 1, 2, 3, 4, 5]
    assert 0.005 < events[1].mono - events[0].mono < 5      # double precision: timestamps keep their digits
    shape = store.save_shape("chair", "s1", {"z": np.ones((16, 8), np.float32)})
    assert store.shape(shape)["z"].shape == (16, 8) and store.shapes()[0]["id"] == shape
    studies = Studies(store)
    study, admin = studies.create({"name": "PG", "tasks": [{"title": "Free"}]})
    p = studies.add_participant(study, "Ann")
    assert studies.answer(p["token"], "sus", [4, 1, 5, 2, 4, 2, 5, 1, 4, 3]) == 82.5
    assert studies.report(study)["sus_per_participant"] == {"Ann": 82.5}
    store.close()


def test_the_server_records_into_postgres(postgres_url):
    from backend.server import ServerConfig, create_app

    config = ServerConfig(database=postgres_url)
    config.engine.threads = 2
    with RunningServer(create_app(config), free_port()) as server:
        async def main():
            async with Client.connect(server.ws) as c:
                for pts in drawn_strokes("chair", 3)[:3]:
                    await c.draw(pts * 2 + 30)
                await c.next_mesh(revision=c.state["revision"])
                return c.state["session"]
        token = asyncio.run(asyncio.wait_for(main(), 120))
        server.app.state.hub.recorder.submit(lambda: None).result()
    kinds = [e.kind for e in Store(postgres_url).events(token, with_arrays=False)]
    assert kinds.count("stroke.end") == 3 and "generated" in kinds and kinds[0] == "join"
