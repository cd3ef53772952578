"""The recording and the studies on PostgreSQL: a real server from Debian's packages, started
for the test in a temporary folder (`./dev test` installs it)."""
from __future__ import annotations

import asyncio
import time
from contextlib import contextmanager

import numpy as np
import pytest

from backend.client import Client
from backend.recording import Store
from backend.study import Studies
from backend.topology import LocalPostgres, free_port
from model.data.build import drawn_strokes

from conftest import RunningServer


@pytest.fixture(scope="module")
def postgres():
    pg = LocalPostgres().start()
    yield pg
    pg.stop()


@pytest.fixture(scope="module")
def postgres_url(postgres):
    return postgres.url


@contextmanager
def two_servers(url: str, **config):
    """Two servers on one database, as two replicas are."""
    from backend.server import ServerConfig, create_app

    def app():
        c = ServerConfig(database=url, **config)
        c.engine.threads = 1
        return create_app(c)

    with RunningServer(app(), free_port()) as a, RunningServer(app(), free_port()) as b:
        yield a, b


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
                await c.next_mesh(revision=c.revision)
                return c.state["session"]
        token = asyncio.run(asyncio.wait_for(main(), 120))
        server.app.state.hub.recorder.submit(lambda: None).result()
    kinds = [e.kind for e in Store(postgres_url).events(token, with_arrays=False)]
    assert kinds.count("stroke.end") == 3 and "generated" in kinds and kinds[0] == "join"


def test_a_database_away_refuses_writes_and_the_session_resumes_from_its_log(postgres):
    """A restart of PostgreSQL costs nothing: the lost connection is found at the next call and
    opened again. While the database is away, writes are refused in words (`unavailable`), the
    session leaves memory (it was ahead of its log) and its members resume from the log;
    /health says 503."""
    import json
    import urllib.error
    import urllib.request

    from backend.server import ServerConfig, create_app

    def health(server):
        try:
            with urllib.request.urlopen(server.url + "/health", timeout=30) as r:
                return r.status
        except urllib.error.HTTPError as err:
            return err.code

    config = ServerConfig(database=postgres.url)
    config.engine.threads = 2
    strokes = drawn_strokes("chair", 3)
    with RunningServer(create_app(config), free_port()) as server:
        async def main():
            async with Client.connect(server.ws) as c:
                await c.request("live", on=False)
                kept = await c.draw(strokes[0] * 2 + 30)
                session = c.state["session"]
                postgres.down()   # a restart: the server's connection is cut, and it does not know yet
                postgres.up()
                kept = [kept, await c.draw(strokes[1] * 2 + 30)]   # drawn on a new connection
                postgres.down()
                await c.send_raw(json.dumps({"op": "stroke.begin", "seq": 99, "id": "cut", "width": 2,
                                             "points": [[10, 10], [20, 20]]}))
                reply = {}
                while reply.get("seq") != 99:
                    reply = await asyncio.wait_for(c.events.get(), 30)
                assert reply["op"] == "error" and reply["code"] == "unavailable", reply
                assert health(server) == 503
                try:   # the library says so too, in words
                    urllib.request.urlopen(server.url + "/api/shapes", timeout=30)
                    raise AssertionError("the library answered while the database was away")
                except urllib.error.HTTPError as err:
                    assert err.code == 503 and json.loads(err.read())["code"] == "unavailable"
                postgres.up()
            async with Client.connect(server.ws, session=session) as c:   # back, from the log
                assert [s["id"] for s in c.state["strokes"]] == kept
                await c.draw(strokes[2] * 2 + 30)
                return session
        session = asyncio.run(asyncio.wait_for(main(), 120))
        assert health(server) == 200
        server.app.state.hub.recorder.submit(lambda: None).result()
    kinds = [e.kind for e in Store(postgres.url).events(session, with_arrays=False)]
    assert kinds.count("stroke.end") == 3 and "cut" not in json.dumps([e.data for e in Store(postgres.url).events(session)])


def test_a_room_lives_on_one_server_until_it_lets_it_go(postgres):
    """Two servers on one database (a replica back after a failover, say): a room live on one
    is refused by the other (`elsewhere`), which takes it once the first lets it go; its
    members then see one history, not two."""
    from backend.client import ServerError

    with two_servers(postgres.url, session_ttl=0.0) as (a, b):
        async def main():
            async with Client.connect(a.ws) as first:
                await first.request("live", on=False)
                await first.draw(drawn_strokes("chair", 3)[0] * 2 + 30, stroke_id="on-a")
                session = first.state["session"]
                with pytest.raises(ServerError) as refused:
                    async with Client.connect(b.ws, session=session):
                        pass
                assert refused.value.code == "elsewhere"
            await asyncio.sleep(0.2)
            a.app.state.hub.expire()                          # nobody left in it on a: let go
            a.app.state.hub.recorder.submit(lambda: None).result()
            async with Client.connect(b.ws, session=session) as second:   # now b takes it, from the log
                assert [s["id"] for s in second.state["strokes"]] == ["on-a"]
                await second.draw(drawn_strokes("chair", 3)[1] * 2 + 30, stroke_id="on-b")
                with pytest.raises(ServerError) as back:
                    async with Client.connect(a.ws, session=session):
                        pass
                assert back.value.code == "elsewhere"
        asyncio.run(asyncio.wait_for(main(), 120))


def test_a_room_another_server_took_while_the_database_was_away_leaves_the_first(postgres):
    """A database restart cuts every server's locks: a room idle on one may be taken by another
    before the first calls the database again. The first then lets its copy go and closes its
    members' connections (they come back to the room where it lives), so only one writes."""
    import urllib.request

    with two_servers(postgres.url) as (a, b):
        async def main():
            async with Client.connect(a.ws) as member:
                await member.request("live", on=False)
                await member.draw(drawn_strokes("chair", 3)[0] * 2 + 30)
                session = member.state["session"]
                postgres.down()
                postgres.up()
                async with Client.connect(b.ws, session=session):      # b takes the room: a's lock went
                    urllib.request.urlopen(a.url + "/health", timeout=30).read()   # a calls the database again
                    await asyncio.wait_for(member.ws.wait_closed(), 10)
                    assert member.ws.close_code == 1011
                    assert session not in a.app.state.hub.sessions and session in b.app.state.hub.sessions
        asyncio.run(asyncio.wait_for(main(), 120))


def test_the_studio_page_comes_back_by_itself_once_the_database_does(postgres):
    """In the browser: strokes refused while the database is away, the page offline and
    trying again, then online by itself once the database is back, showing what the server
    recorded (not the stroke it refused), and drawing on."""
    from playwright.sync_api import sync_playwright

    from backend.server import ServerConfig, create_app
    from test_browser import CHROMIUM, POLL_MS, draw

    config = ServerConfig(database=postgres.url)
    config.engine.threads = 1
    strokes = drawn_strokes("chair", 3)
    with RunningServer(create_app(config), free_port()) as server, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
        page = browser.new_page(viewport={"width": 1280, "height": 760})
        page.goto(server.url + "/")
        page.wait_for_function(polling=POLL_MS, expression="window.sens && window.sens.conn.open", timeout=30_000)
        draw(page, strokes[:1])
        page.wait_for_function(polling=POLL_MS, expression="window.sens.stats.meshes >= 1", timeout=60_000)
        postgres.down()
        try:
            draw(page, strokes[1:2])
            page.wait_for_function(polling=POLL_MS, expression="!window.sens.conn.open", timeout=30_000)
        finally:
            postgres.up()
        page.wait_for_function(polling=POLL_MS, expression="window.sens.conn.open", timeout=60_000)
        page.wait_for_function(polling=POLL_MS, expression="window.sens.pad.strokes.size === 1", timeout=10_000)
        session = page.evaluate("window.sens.conn.session")
        assert len(Store(postgres.url).events(session, with_arrays=False)) > 0
        draw(page, strokes[2:3])
        page.wait_for_function(polling=POLL_MS, expression="window.sens.pad.strokes.size === 2", timeout=30_000)
        recorded = [e.data["id"] for e in Store(postgres.url).events(session, with_arrays=False) if e.kind == "stroke.end"]
        assert sorted(recorded) == sorted(page.evaluate("[...window.sens.pad.strokes.keys()]"))
        browser.close()
