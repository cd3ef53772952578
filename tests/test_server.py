"""The realtime backend against a real server on loopback, with the shipped weights."""
from __future__ import annotations

import asyncio
import base64
import io
import json
import time
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from backend.client import Client, ServerError
from backend.engine import SELECTED, THUMBNAIL_SIZE, trace_image
from backend.recording import Store
from backend.replay import replay
from model.data.build import drawn_strokes
from model.meshing import part_colours

SKETCHES = Path(__file__).parent / "sketches"

VIEW = {"eye": [1.6, 1.1, 2.2], "target": [0, 0, 0], "fov": 40, "aspect": 1.25}


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 120))


async def draw_chair(c: Client, seed: int = 3):
    for pts in drawn_strokes("chair", seed):
        await c.draw(pts * 2 + 40)
    return await c.next_mesh(revision=c.revision)


async def next_reply(c: Client) -> dict:
    """The next answer to a message, skipping the news of who is in the session."""
    while True:
        event = await asyncio.wait_for(c.events.get(), 10)
        if event["op"] != "participants":
            return event


def hub_session(server, client: Client):
    return server.app.state.hub.sessions[client.state["session"]]


def test_drawing_yields_a_part_labelled_mesh(server):
    async def main():
        async with Client.connect(server.ws) as c:
            _, header, vertices, faces, parts = await draw_chair(c)
            assert header["faces"] == len(faces) > 500
            assert np.isfinite(vertices).all() and np.abs(vertices).max() <= 1.01
            assert faces.max() < len(vertices)
            assert set(np.unique(parts)) <= set(header["parts"]) and len(header["parts"]) >= 2
            assert len(header["presence"]) == 16 and all(0 <= p <= 1 for p in header["presence"])
            assert header["category"] == "chair"          # the default model (auto) read it as a chair
            assert max(c.mesh_bytes) <= 200_000
    run(main())


def test_refine_changes_only_the_selected_parts_and_undo_restores_the_mesh(server):
    async def main():
        async with Client.connect(server.ws) as c:
            _, header, v0, f0, p0 = await draw_chair(c)
            session = hub_session(server, c)
            z0 = session.doc.shape.z.clone()
            counts = np.bincount(p0, minlength=16)
            part = int(np.argsort(counts)[-2])   # a big part, not the biggest
            await c.request("select", parts=[part])
            c.drain_meshes()
            await c.request("refine")
            _, h1, v1, f1, p1 = await c.next_mesh()
            assert h1["category"] == header["category"]   # refined, still the shape the sketch was read as
            z1 = session.doc.shape.z
            others = [i for i in range(16) if i != part]
            assert torch_equal(z1[others], z0[others]) and not torch_equal(z1[part], z0[part])
            assert not (len(v1) == len(v0) and np.array_equal(v1, v0))
            assert (await c.request("undo"))["change"] == f"the refine of part {part}"   # undo says what it took back
            _, h2, v2, f2, p2 = await c.next_mesh()
            assert np.array_equal(v2, v0) and np.array_equal(f2, f0) and np.array_equal(p2, p0)
            assert torch_equal(session.doc.shape.z, z0)
            assert (await c.request("redo"))["change"] == f"the refine of part {part}"
            _, _, v3, _, _ = await c.next_mesh()
            assert np.array_equal(v3, v1)
            # again from the same other parts, refine gives what it gave: said, and no undo step
            before = (session.revision, len(session.undo_stack), session.doc)
            reply = await c.request("refine")
            assert reply["unchanged"] is True and reply["undo"] == before[1]
            assert (session.revision, len(session.undo_stack), session.doc) == before
            server.app.state.hub.recorder.submit(lambda: None).result()
            replayed = replay(session.token, Store(server.app.state.hub.config.database).events(session.token))
            assert len(replayed.undo_stack) == len(session.undo_stack) and replayed.doc.change == session.doc.change
            assert [d.change for d in session.undo_stack[-2:]] == ["a stroke", "a stroke"]
            assert torch_equal(replayed.doc.shape.z, session.doc.shape.z)
    run(main())


def torch_equal(a, b) -> bool:
    return bool((a == b).all())


def test_replace_keeps_unselected_part_latents_bit_for_bit(server):
    async def main():
        async with Client.connect(server.ws) as c:
            _, header, *_ = await draw_chair(c, seed=5)
            session = hub_session(server, c)
            z0 = session.doc.shape.z.clone()
            selected = header["parts"][:2]
            await c.request("select", parts=selected)
            await c.request("live", on=False)
            for pts in drawn_strokes("chair", 11)[:3]:   # other strokes: the new parts' sketch
                await c.draw(pts * 2 + 40)
            c.drain_meshes()
            await c.request("replace")
            await c.next_mesh()
            z1 = session.doc.shape.z
            others = [i for i in range(16) if i not in selected]
            assert torch_equal(z1[others], z0[others])
            assert not torch_equal(z1[selected], z0[selected])
    run(main())


def test_outline_puts_strokes_on_the_canvas_and_undo_takes_them_back(server):
    async def main():
        async with Client.connect(server.ws) as c:
            await draw_chair(c)
            session = hub_session(server, c)
            drawn = [s.id for s in session.doc.strokes]
            reply = await c.request("outline", view=VIEW, canvas={"width": 500, "height": 400})
            assert reply["strokes"] >= 3 and reply["width"] > 0
            strokes = session.doc.strokes
            assert len(strokes) == reply["strokes"] and not {s.id for s in strokes} & set(drawn)
            pts = np.concatenate([s.points for s in strokes])
            assert pts[:, 0].min() >= 0 and pts[:, 0].max() <= 500 and pts[:, 1].max() <= 400
            await c.request("undo")
            assert [s.id for s in session.doc.strokes] == drawn
    run(main())


def length(lines) -> float:
    return sum(float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) for pts in lines)


def test_a_photographed_drawing_becomes_strokes_a_shape_and_a_record(server, photographed):
    async def main():
        async with Client.connect(server.ws) as c:
            session = hub_session(server, c)
            reply = await c.request("trace", image=base64.b64encode(photographed("chair_front")).decode(), canvas={"width": 500, "height": 400})
            strokes = session.doc.strokes
            assert reply["strokes"] == len(strokes) >= 2 and reply["width"] > 0
            clean, _ = trace_image((SKETCHES / "chair_front.png").read_bytes(), (500, 400), 400)
            assert abs(length([s.points[:, :2] for s in strokes]) / length(clean) - 1) < 0.05   # the photo's lines, no more
            pts = np.concatenate([s.points for s in strokes])
            assert pts[:, 0].min() >= 50 and pts[:, 0].max() <= 450 and pts[:, 1].min() >= 0 and pts[:, 1].max() <= 400
            assert pts[:, 1].max() - pts[:, 1].min() > 300            # the chair fills the canvas's height
            _, header, *_ = await c.next_mesh(revision=reply["revision"])   # live: the shape follows
            assert header["category"] == "chair"
            for image, code in [(base64.b64encode(b"\x89PNG\r\n\x1a\nbroken").decode(), "bad_image"),
                                (base64.b64encode(cv2.imencode(".png", np.full((64, 64), 255, np.uint8))[1]).decode(), "bad_image")]:
                with pytest.raises(ServerError, match=code):
                    await c.request("trace", image=image, canvas={"width": 500, "height": 400})
            assert session.doc.strokes == strokes                      # the refused images changed nothing
            await c.request("undo")
            assert session.doc.strokes == ()
            return c.state["session"], strokes

    token, strokes = run(main())
    hub = server.app.state.hub
    hub.recorder.submit(lambda: None).result()
    events = Store(hub.config.database).events(token)
    traced = next(e for e in events if e.kind == "trace")
    assert cv2.imdecode(traced.arrays["image"], cv2.IMREAD_GRAYSCALE).shape == (512, 512)   # the image is kept
    again = replay(token, [e for e in events if e.id <= traced.id])
    assert [s.id for s in again.doc.strokes] == [s.id for s in strokes]
    assert all(np.array_equal(a.points, b.points) for a, b in zip(again.doc.strokes, strokes))


def test_a_huge_page_is_refused_from_its_header_before_it_is_decoded():
    png = cv2.imencode(".png", np.full((8, 8), 255, np.uint8))[1].tobytes()
    huge = png[:16] + (30_000).to_bytes(4, "big") * 2 + png[24:]   # 900 million pixels promised
    with pytest.raises(ValueError, match="30000 x 30000 pixels; at most 40 million"):
        trace_image(huge, (500, 400), 400)


def test_lasso_selects_visible_parts_and_exports_parse(server):
    async def main():
        async with Client.connect(server.ws) as c:
            await draw_chair(c)
            reply = await c.request("select", lasso=[[0, 0], [1, 0], [1, 1], [0, 1]], view=VIEW)
            assert len(reply["parts"]) >= 2
            none = await c.request("select", lasso=[[0, 0], [0.01, 0], [0.01, 0.01]], view=VIEW)
            assert none["parts"] == []
            for fmt in ("obj", "ply", "glb", "stl"):
                url = (await c.request("export", format=fmt))["url"]
                data = urllib.request.urlopen(server.url + url, timeout=60).read()
                mesh = trimesh.load(io.BytesIO(data), file_type=fmt, force="mesh")
                assert len(mesh.faces) > 500 and np.isfinite(mesh.vertices).all()
    run(main())


def test_a_new_name_midway_through_a_stroke_keeps_the_stroke(server):
    async def main():
        async with Client.connect(server.ws) as c:
            await c.request("live", on=False)
            await c.send("stroke.begin", id="a", width=2, points=[[10, 10], [20, 20]])
            await c.request("hello", version=1, session=c.state["session"], participant=c.state["you"]["id"], name="Ann")
            await c.request("stroke.end", id="a", points=[[30, 30]])
            assert [s.id for s in hub_session(server, c).doc.strokes] == ["a"]
    run(main())


def test_an_export_link_downloads_the_shape_it_was_asked_for_made_once(server):
    def fetch(url):
        try:
            with urllib.request.urlopen(server.url + url, timeout=60) as response:
                return response.status, response.read(), response.headers.get("Content-Disposition")
        except urllib.error.HTTPError as err:
            return err.code, err.read(), None

    async def main():
        async with Client.connect(server.ws) as c:
            await draw_chair(c)
            url = (await c.request("export", format="stl"))["url"]
            revision = int(url.rpartition("revision=")[2])
            hub = server.app.state.hub
            made = hub.engine.export
            calls = []
            hub.engine.export = lambda *a: calls.append(a) or made(*a)
            try:   # three downloads at once: one mesh made
                first = await asyncio.gather(*[asyncio.to_thread(fetch, url) for _ in range(3)])
            finally:
                hub.engine.export = made
            assert len(calls) == 1 and all(f[0] == 200 and f[1] == first[0][1] for f in first)
            assert f"-r{revision}.stl" in first[0][2]
            await c.draw(drawn_strokes("lamp", 1)[0] * 2 + 40)   # the shape changes
            await c.next_mesh(revision=c.revision)
            assert fetch(url)[1] == first[0][1]                   # the link still gives the shape it named
            current = fetch(url.partition("?")[0])                 # no revision: the shape now
            assert current[0] == 200 and current[1] != first[0][1]
            token = c.state["session"]
            hub.pinned.clear()   # as after a restart: an older revision cannot be made again
            gone = fetch(url)
            assert gone[0] == 410 and b"export it again" in gone[1]
            assert fetch(f"/export/{token}.stl?revision=abc")[0] == 400
    run(main())


@pytest.mark.parametrize("message,code", [
    ('{"op": "refine"}', "no_hello"),
    ("not json", "bad_json"),
    ('[1, 2]', "bad_message"),
    ('{"op": "fly"}', "unknown_op"),
])
def test_errors_before_hello(server, message, code):
    async def main():
        async with Client.connect(server.ws, hello=False) as c:
            await c.send_raw(message)
            reply = await next_reply(c)
            assert reply["op"] == "error" and reply["code"] == code
    run(main())


BAD = [
    ({"op": "stroke.begin", "id": "a", "points": [[float("nan"), 1]]}, "bad_field"),
    ({"op": "stroke.begin", "id": "a", "points": [[1e9, 1]]}, "out_of_range"),
    ({"op": "stroke.points", "id": "nobody", "points": [[1, 1]]}, "unknown_stroke"),
    ({"op": "stroke.begin", "id": "a", "points": [[1, 2]] * 5000}, "bad_field"),
    ({"op": "select", "parts": [99]}, "no_shape"),
    ({"op": "refine"}, "no_shape"),
    ({"op": "undo"}, "nothing_to_undo"),
    ({"op": "erase", "ids": ["ghost"]}, "unknown_stroke"),
    ({"op": "export", "format": "exe"}, "bad_field"),
    ({"op": "outline", "view": {"eye": [0, 0, 0]}, "canvas": {"width": 100, "height": 100}}, "out_of_range"),
    ({"op": "hello", "version": 99}, "version"),
    ({"op": "hello", "version": 1, "session": "nope"}, "unknown_session"),
    ({"op": "generate"}, "blank_sketch"),
    ({"op": "live", "on": "yes"}, "bad_field"),
    ({"op": "refine", "extra": 1}, "unknown_field"),
    ({"op": "trace", "image": "a photo", "canvas": {"width": 100, "height": 100}}, "bad_field"),
]


def test_bad_messages_get_named_errors_and_change_nothing(server):
    async def main():
        async with Client.connect(server.ws) as c:
            session = hub_session(server, c)
            for message, code in BAD:
                revision = session.revision
                await c.send_raw(json.dumps({**message, "seq": 7}))   # NaN goes out as a bare NaN token
                reply = await next_reply(c)
                assert (reply["op"], reply["code"], reply["seq"]) == ("error", code, 7), (message, reply)
                assert reply["about"] == message["op"] and reply["message"]
                assert session.revision == revision and session.doc.strokes == ()
            assert c.state["session"] == session.token   # the failed resume kept the session
            await draw_chair(c)                            # and the connection still works
            with pytest.raises(ServerError, match="unknown_part"):
                await c.request("select", parts=[16])
    run(main())


def test_fuzzed_messages_leave_another_session_untouched(server):
    """A thousand random and mutated messages from one client: each gets an error frame
    (or is valid and acknowledged), and a second client's session is unaffected."""
    rng = np.random.default_rng(0)

    def junk():
        kind = rng.integers(6)
        if kind == 0:
            return bytes(rng.integers(0, 256, rng.integers(1, 64), dtype=np.uint8)).decode("latin-1")
        ops = ["stroke.begin", "stroke.points", "stroke.end", "erase", "select", "refine", "replace", "outline",
               "export", "undo", "hello", "live", "nope", None, 3]
        values = [None, True, -1, 1e308, "x" * 100, [], {}, [[1]], [[0, 0, 5]], [["a", 1]], {"eye": 1}, 2 ** 70]
        fields = ["id", "points", "ids", "parts", "faces", "lasso", "view", "canvas", "format", "on", "mode",
                  "version", "session", "width", "pieces"]
        msg = {"op": ops[rng.integers(len(ops))]}
        for _ in range(rng.integers(0, 4)):
            msg[fields[rng.integers(len(fields))]] = values[rng.integers(len(values))]
        text = json.dumps(msg)
        return text[: rng.integers(1, len(text) + 1)] if kind == 1 else text

    async def main():
        async with Client.connect(server.ws) as victim, Client.connect(server.ws) as fuzzer:
            await draw_chair(victim)
            session = hub_session(server, victim)
            doc, revision = session.doc, session.revision
            sent = 1000
            for _ in range(sent):
                await fuzzer.send_raw(junk())
            await asyncio.sleep(2.5)                    # the rate limit's bucket fills again
            await fuzzer.request("ping", t=1)           # everything before it has been answered
            answers = []
            while not fuzzer.events.empty():
                answers.append(fuzzer.events.get_nowait())
            errors = [a for a in answers if a["op"] == "error"]
            assert len(errors) >= sent * 0.9 and all(a["message"] for a in errors)
            assert not any(a.get("code") == "internal" for a in errors), [a for a in errors if a["code"] == "internal"]
            assert session.doc is doc and session.revision == revision
            pong = await victim.request("ping", t=2)
            assert pong["t"] == 2
            await victim.request("undo")
            assert session.revision == revision + 1
    run(main())


def test_two_members_of_a_session_see_each_others_strokes(server):
    async def main():
        async with Client.connect(server.ws) as a:
            async with Client.connect(server.ws, session=a.state["session"]) as b:
                pts = drawn_strokes("chair", 3)[0] * 2
                await a.draw(pts, stroke_id="shared-1")
                seen, relayed = [], []
                while True:
                    event = await next_reply(b)
                    seen.append(event["op"])
                    relayed += event.get("points", [])
                    if event["op"] == "stroke.end":
                        break
                assert event["stroke"]["id"] == "shared-1" and "stroke.begin" in seen
                assert len(event["stroke"]["points"]) == len(pts) == len(relayed)
                # to the hundredth, as states give them (float32's digits doubled the messages)
                hundredths = np.asarray(relayed + event["stroke"]["points"]) * 100
                assert np.abs(hundredths - np.round(hundredths)).max() < 1e-6
    run(main())


def test_strokes_a_member_leaves_unfinished_are_dropped_when_they_go(server):
    """Strokes begun and never ended would lock the room: they go with their connection,
    the others are told, and the log says so, so that a restart does not bring them back."""
    async def main():
        async with Client.connect(server.ws) as a:
            await a.draw(drawn_strokes("chair", 3)[0] * 2 + 40, stroke_id="a-1")
            token = a.state["session"]
            async with Client.connect(server.ws, session=token) as b:
                for i in range(399):   # with a-1, the sketch's 400
                    await b.send_raw(json.dumps({"op": "stroke.begin", "id": f"b-{i}", "points": [[1, 1]]}))
                await b.request("ping", t=1)   # all 399 have been applied
                with pytest.raises(ServerError, match="too_many_strokes"):
                    await a.request("stroke.begin", id="a-2", points=[[5, 5]])
            while (event := await next_reply(a))["op"] != "stroke.drop":
                pass
            assert sorted(event["ids"]) == sorted(f"b-{i}" for i in range(399))
            await a.draw(drawn_strokes("chair", 3)[1] * 2 + 40, stroke_id="a-3")   # the room is free again
            return token

    token = run(main())
    hub = server.app.state.hub
    hub.recorder.submit(lambda: None).result()          # every queued write has landed
    again = replay(token, Store(hub.config.database).events(token))
    assert not again.drawing and [s.id for s in again.doc.strokes] == ["a-1", "a-3"]


def test_a_session_rebuilt_from_its_log_drops_the_strokes_its_last_run_left_unfinished(server):
    """After a crash no pen is down: strokes the log shows begun and not ended hold no place."""
    hub = server.app.state.hub
    token = "u" * 22
    hub.recorder.submit(hub.store.open_session, token).result()
    for i in range(400):
        hub.recorder.submit(hub.store.append, token, None, "stroke.begin",
                            {"id": f"lost-{i}", "width": 2.0, "points": [[1.0, 1.0, 0.5]]}).result()

    async def main():
        async with Client.connect(server.ws, session=token) as c:
            await c.draw(drawn_strokes("chair", 3)[0] * 2 + 40, stroke_id="after")
            assert [s.id for s in hub_session(server, c).doc.strokes] == ["after"]

    run(main())
    hub.recorder.submit(lambda: None).result()
    events = Store(hub.config.database).events(token)
    assert any(e.kind == "stroke.drop" and len(e.data["ids"]) == 400 for e in events)
    assert not replay(token, events).drawing


def test_an_outline_from_a_view_that_sees_nothing_is_refused_and_keeps_the_sketch(server):
    async def main():
        async with Client.connect(server.ws) as c:
            await draw_chair(c)
            session = hub_session(server, c)
            strokes, revision = session.doc.strokes, session.revision
            away = {"eye": [0, 0, 5], "target": [0, 0, 10], "fov": 40, "aspect": 1}   # looking away from the shape
            with pytest.raises(ServerError, match="empty_outline"):
                await c.request("outline", view=away, canvas={"width": 800, "height": 600})
            assert session.doc.strokes == strokes and session.revision == revision
    run(main())


def test_taking_parts_from_another_session_and_from_a_saved_shape(server):
    async def main():
        async with Client.connect(server.ws) as mine, Client.connect(server.ws) as theirs:
            await draw_chair(mine, seed=3)
            await draw_chair(theirs, seed=12)
            me, them = hub_session(server, mine), hub_session(server, theirs)
            parts = them.doc.shape.parts[:2]
            z_mine = me.doc.shape.z.clone()
            await theirs.request("select", parts=parts)
            saved = (await theirs.request("save", name="their chair"))["shape"]
            mine.drain_meshes()
            reply = await mine.request("take", session=them.token, parts=parts)
            assert reply["parts"] == parts and "from_category" not in reply   # a chair's parts into a chair
            await mine.next_mesh()
            z = me.doc.shape.z
            others = [i for i in range(16) if i not in parts]
            assert torch_equal(z[parts], them.doc.shape.z[parts]) and torch_equal(z[others], z_mine[others])
            await mine.request("undo")
            assert torch_equal(me.doc.shape.z, z_mine)
            picked = me.doc.shape.parts[:1]
            await mine.request("select", parts=picked)
            await mine.request("take", shape=saved)          # the selected slots, from the library
            assert torch_equal(me.doc.shape.z[picked], them.doc.shape.z[picked])
            library = json.loads(urllib.request.urlopen(server.url + "/api/shapes", timeout=10).read())
            assert library[0]["id"] == saved and library[0]["name"] == "their chair"
            # its picture: the shape in its parts' colours, transparent around it; with ?parts=,
            # those orange (what Take would bring, as a selection shows), the rest grey
            def lit(query=""):   # the parts whose colours show, and "selected" where orange does
                with urllib.request.urlopen(f"{server.url}/api/shapes/{saved}.png{query}", timeout=10) as r:
                    assert r.headers["Content-Type"] == "image/png"
                    picture = cv2.imdecode(np.frombuffer(r.read(), np.uint8), cv2.IMREAD_UNCHANGED)
                assert picture.shape == (THUMBNAIL_SIZE, THUMBNAIL_SIZE, 4)
                assert picture[0, 0, 3] == 0 and 0.05 < (picture[..., 3] > 0).mean() < 0.9
                shown = {tuple(c) for c in picture[picture[..., 3] > 0][:, 2::-1].astype(int)}   # BGR to RGB
                colours = {**dict(enumerate(part_colours(16)[:, :3].astype(int))), "selected": np.array(SELECTED)}
                return {p for p, colour in colours.items()
                        if any(np.allclose(np.array(c) / max(c), colour / max(colour), atol=0.02) for c in shown if max(c) > 40)}

            everything = lit()
            assert len(everything) >= 2 and everything <= set(them.doc.shape.parts)
            assert lit(f"?parts={min(everything)}") == {"selected"}
            lacks = sorted(set(range(16)) - set(them.doc.shape.parts))
            assert lacks and lit(f"?parts={lacks[0]}") == set()   # a slot it lacks: all grey
            for bad in ("?parts=x", "?parts=1,,2", "?parts=99", "?parts=-1"):
                with pytest.raises(urllib.error.HTTPError) as refused:
                    urllib.request.urlopen(f"{server.url}/api/shapes/{saved}.png{bad}", timeout=10)
                assert refused.value.code == 400
            for missing in (10 ** 9, 10 ** 30):
                with pytest.raises(urllib.error.HTTPError) as refused:
                    urllib.request.urlopen(f"{server.url}/api/shapes/{missing}.png", timeout=10)
                assert refused.value.code == 404 and json.loads(refused.value.read())["code"] == "unknown_shape"
            with pytest.raises(ServerError, match="unknown_shape"):
                await mine.request("take", shape=10 ** 9)
            async with Client.connect(server.ws) as plane:   # parts of another kind of shape: said
                for pts in drawn_strokes("airplane", 0):
                    await plane.draw(pts * 2 + 30)
                await plane.next_mesh(revision=plane.revision)
                reply = await mine.request("take", session=hub_session(server, plane).token, parts=picked)
                assert (reply["from_category"], reply["category"]) == ("airplane", "chair")
    run(main())


def test_metrics_in_the_prometheus_format(server):
    async def main():
        async with Client.connect(server.ws) as c:
            await draw_chair(c)
            with pytest.raises(ServerError):
                await c.request("redo")
    run(main())
    text = urllib.request.urlopen(server.url + "/metrics", timeout=10).read().decode()
    count = [line for line in text.splitlines() if line.startswith('sens_inference_seconds_count{op="generate"}')]
    assert count and int(count[0].split()[-1]) >= 1
    assert 'sens_errors_total{code="nothing_to_redo"}' in text and "sens_queue_depth " in text
    assert any(line.startswith('sens_messages_total{op="stroke.end"}') for line in text.splitlines())


def test_a_member_that_stops_reading_is_dropped_though_it_sends_nothing(server):
    """A tab frozen or a link half gone: the member reads nothing and sends nothing. Its frames
    queued up on the server with no end (6 MB a second in a busy room), because the outbox was
    only checked when the member sent something; now it is dropped once its outbox is full."""
    import base64 as b64
    import os
    import socket
    import struct

    hub = server.app.state.hub
    outbox = hub.config.outbox
    hub.config.outbox = 50

    def frame(text: str) -> bytes:   # a masked client text frame
        data, mask = text.encode(), os.urandom(4)
        head = b"\x81" + (bytes([0x80 | len(data)]) if len(data) < 126 else bytes([0x80 | 126]) + struct.pack(">H", len(data)))
        return head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data))

    async def main():
        async with Client.connect(server.ws) as b:
            token = b.state["session"]
            await b.request("live", on=False)
            sock = socket.socket()
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            sock.connect(("127.0.0.1", server.port))
            key = b64.b64encode(os.urandom(16)).decode()
            sock.sendall((f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                          f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
            reply = b""
            while b"\r\n\r\n" not in reply:
                reply += sock.recv(1)
            sock.sendall(frame(json.dumps({"op": "hello", "version": 1, "session": token})))   # then reads nothing
            await until(lambda: len(hub.members.get(token, ())) == 2)
            points = [[float(i % 300), float(i // 300), 0.5] for i in range(400)]
            for k in range(40):
                await b.send("stroke.begin", id=f"b{k}", points=points)
                for _ in range(8):
                    await b.send("stroke.points", id=f"b{k}", points=points)
                await b.request("stroke.end", id=f"b{k}")
                if len(hub.members.get(token, ())) == 1:
                    break
            await until(lambda: len(hub.members.get(token, ())) == 1)
            sock.close()
            await b.request("ping", t=1)   # the room goes on
    try:
        run(main())
    finally:
        hub.config.outbox = outbox


async def until(condition, timeout: float = 20.0) -> None:
    deadline = asyncio.get_running_loop().time() + timeout
    while not condition():
        assert asyncio.get_running_loop().time() < deadline, "the server never got there"
        await asyncio.sleep(0.02)


def test_a_request_hears_at_once_that_its_connection_closed(server):
    """The test client (and `sens bench serve`): a request waiting for an answer when the
    connection closes fails then, not at its timeout, and one sent after fails at once."""
    async def main():
        async with Client.connect(server.ws) as c:
            await draw_chair(c)
            # an outline is answered once it is traced: a while
            waiting = asyncio.create_task(c.request("outline", timeout=60, view=VIEW, canvas={"width": 500, "height": 400},
                                                    mode="add"))
            await asyncio.sleep(0.01)
            started = time.monotonic()
            await c.ws.close()
            with pytest.raises(ConnectionError):
                await waiting
            assert time.monotonic() - started < 10
            with pytest.raises(ConnectionError):
                await c.request("undo")
    run(main())
