"""End to end: Debian's Chromium, driven by Playwright, against a real `sens serve`.

The pen is the mouse; the sketch is a freehand drawing of a generated chair. Screenshots go
to runs/e2e/, and the pen-up -> shape-on-screen times to runs/e2e/latency.json.
"""
from __future__ import annotations

import asyncio
import csv
import io
import json
import os
import re
import subprocess
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from backend.client import Client
from backend.topology import free_port, spawn_serve, wait_http
from model.data.build import drawn_strokes

CHROMIUM = os.environ.get("SENS_CHROMIUM", "/usr/bin/chromium")
OUT = Path(__file__).resolve().parent.parent / "runs" / "e2e"
# Conditions are polled on a timer: Playwright's default, every animation frame, keeps the page
# drawing frames non-stop, over a core of software WebGL taken from the server being measured.
POLL_MS = 50
POINTER_HZ = 120      # a mouse's event rate; the hand draws and travels at about 700 px/s


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """`sens serve` in a process of its own, as a person runs it, on a fresh database file
    (the test driver's own Python threads stay out of the server's way)."""
    port = free_port()
    database = tmp_path_factory.mktemp("db") / "sens.db"
    process = spawn_serve(port, {"SENS_DATABASE": str(database)}, "--quiet")
    try:
        wait_http(f"http://127.0.0.1:{port}/health", 120, process)
        yield SimpleNamespace(url=f"http://127.0.0.1:{port}")
    finally:
        process.terminate()
        try:
            process.wait(30)
        except subprocess.TimeoutExpired:
            process.kill()


def strokes_on_server(server, session: str) -> int:
    """How many strokes the server's copy of `session` holds, asked over the protocol."""
    async def ask():
        async with Client.connect(server.url.replace("http://", "ws://") + "/ws", session=session) as c:
            return len(c.state["strokes"])
    with ThreadPoolExecutor(1) as thread:    # Playwright's sync API holds this thread's event loop
        return thread.submit(asyncio.run, ask()).result()


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).exists():
        pytest.fail(f"no Chromium at {CHROMIUM}: `./dev test` installs Debian's chromium package")
    OUT.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as p:
        # WebGL without a GPU: SwiftShader. The page is composited in software: compositing it
        # through SwiftShader's GL took 1.5 cores while the pen moved, a core taken from the server
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                                                              "--disable-gpu-compositing"])
        yield b
        b.close()


@pytest.fixture
def page(browser, server):
    context = browser.new_context(viewport={"width": 1280, "height": 760}, accept_downloads=True)
    page = context.new_page()
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.url + "/")
    page.wait_for_function(polling=POLL_MS, expression="window.sens && window.sens.conn.open", timeout=30_000)
    yield page
    context.close()
    assert not errors, errors


def draw(page, strokes, offset=30.0, scale=2.0):
    """Draw the strokes with the mouse as a hand does: one pointer event every 1/120 s, and
    between strokes the pointer travels (hovering) to the next stroke's start."""
    box = page.locator("#sketch").bounding_box()
    clock = [time.perf_counter()]

    def move(x, y):
        clock[0] += 1 / POINTER_HZ
        time.sleep(max(0.0, clock[0] - time.perf_counter()))
        page.mouse.move(box["x"] + float(x), box["y"] + float(y))

    last = None
    for pts in strokes:
        pts = np.asarray(pts) * scale + offset
        if last is not None:
            steps = int(np.linalg.norm(pts[0] - last) / 6)
            for t in np.linspace(0, 1, steps + 2)[1:-1]:
                move(*(last + t * (pts[0] - last)))
        move(*pts[0])
        page.mouse.down()
        for x, y in pts[1:]:
            move(x, y)
        page.mouse.up()
        last = pts[-1]


def meshes(page) -> int:
    return page.evaluate("window.sens.stats.meshes")


def wait_for_mesh(page, after: int):
    page.wait_for_function(polling=POLL_MS, expression=f"window.sens.stats.meshes > {after}", timeout=60_000)


def frame(page) -> dict:
    return page.evaluate("""() => { const f = window.sens.viewer.frame;
        return {revision: f.header.revision, faces: f.header.faces, parts: f.header.parts,
                vertices: Array.from(f.vertices.slice(0, 3000))}; }""")


def test_draw_select_refine_undo_outline_export(page):
    chair = drawn_strokes("chair", 3)
    draw(page, chair)
    # the shape of the whole sketch on screen (while the server is slower than the pen, one
    # shape answers several strokes, so there may be fewer latencies than strokes)
    page.wait_for_function(polling=POLL_MS, expression="window.sens.stats.latencies.length >= 1 && !window.sens.stats.awaiting",
                           timeout=90_000)
    assert page.evaluate("window.sens.pad.strokes.size") == len(chair)
    page.wait_for_timeout(300)
    first = frame(page)
    assert first["faces"] > 500 and len(first["parts"]) >= 2
    assert page.text_content("#latency").endswith("read as chair")
    page.screenshot(path=str(OUT / "drawn.png"))
    page.check("#part-colours")        # each part in its colour: the README's picture
    page.wait_for_timeout(300)
    page.screenshot(path=str(OUT / "parts.png"))
    page.uncheck("#part-colours")
    latencies = page.evaluate("window.sens.stats.latencies")
    (OUT / "latency.json").write_text(json.dumps({"pen_up_to_shape_ms": latencies,
                                                  "breakdown": page.evaluate("window.sens.stats.breakdown"),
                                                  "p50_ms": float(np.median(latencies))}))
    assert np.median(latencies) < 10_000   # a hang, not a speed check: `sens bench serve` measures speed

    # lasso over the whole view: every visible part; then refine, and the mesh changes
    page.click("#tool-select")
    view = page.locator("#viewer canvas").bounding_box()
    x0, y0, w, h = view["x"], view["y"], view["width"], view["height"]
    page.mouse.move(x0 + 0.35 * w, y0 + 0.3 * h)
    page.mouse.down()
    for fx, fy in [(0.65, 0.3), (0.65, 0.7), (0.35, 0.7), (0.35, 0.31)]:
        page.mouse.move(x0 + fx * w, y0 + fy * h, steps=5)
    page.mouse.up()
    page.wait_for_function(polling=POLL_MS, expression="document.getElementById('selection-info').textContent.startsWith('selected')", timeout=20_000)
    page.screenshot(path=str(OUT / "selected.png"))
    assert page.is_enabled("#refine")
    before = meshes(page)
    page.click("#refine")
    wait_for_mesh(page, before)
    refined = frame(page)
    assert refined["revision"] > first["revision"] and refined["vertices"] != first["vertices"]

    # undo restores the exact mesh of before the refinement
    before = meshes(page)
    page.keyboard.press("Control+z")
    wait_for_mesh(page, before)
    assert frame(page)["vertices"] == first["vertices"]

    # outline: the shape's contours land on the canvas as strokes, replacing the sketch
    strokes_before = page.evaluate("window.sens.pad.strokes.size")
    page.click("#outline")
    page.wait_for_function(polling=POLL_MS, expression="[...window.sens.pad.strokes.keys()].some(k => k.startsWith('o'))", timeout=20_000)
    ids = page.evaluate("[...window.sens.pad.strokes.keys()]")
    assert len(ids) >= 3 and all(i.startswith("o") for i in ids) and strokes_before == len(chair)
    page.screenshot(path=str(OUT / "outline.png"))

    # export downloads a mesh that parses
    page.select_option("#export-format", "glb")
    with page.expect_download(timeout=60_000) as download:
        page.click("#export")
    path = download.value.path()
    mesh = trimesh.load(path, file_type="glb", force="mesh")
    assert len(mesh.faces) > 500
    assert re.fullmatch(r"sens-\w+-r\d+\.glb", download.value.suggested_filename)   # named by session and revision
    assert len(trimesh.load(path, file_type="glb").geometry) >= 2                   # an object per part


def test_eraser_removes_strokes_and_reload_restores_the_session(page, server):
    draw(page, drawn_strokes("chair", 5)[:3])
    page.wait_for_function(polling=POLL_MS, expression="window.sens.pad.strokes.size === 3", timeout=20_000)
    session = page.evaluate("window.sens.conn.session")
    page.wait_for_function(polling=POLL_MS, expression="!document.getElementById('undo').disabled", timeout=20_000)
    # wipe across the whole canvas with the eraser: every stroke is cut or removed
    page.click("#tool-eraser")
    box = page.locator("#sketch").bounding_box()
    page.mouse.move(box["x"] + 5, box["y"] + 5)
    page.mouse.down()
    for y in range(5, int(box["height"]), 16):
        page.mouse.move(box["x"] + (box["width"] - 5 if (y // 16) % 2 else 5), box["y"] + y, steps=2)
    page.mouse.up()
    page.wait_for_function(polling=POLL_MS, expression="window.sens.pad.strokes.size === 0", timeout=20_000)
    page.wait_for_timeout(500)
    assert strokes_on_server(server, session) == 0
    page.keyboard.press("Control+z")
    page.wait_for_function(polling=POLL_MS, expression="window.sens.pad.strokes.size === 3", timeout=20_000)
    assert page.url.endswith(f"#s={session}")   # the address names the session
    page.reload()
    page.wait_for_function(polling=POLL_MS, expression="window.sens.conn.open && window.sens.pad.strokes.size === 3", timeout=30_000)
    assert page.evaluate("window.sens.conn.session") == session
    # another session's address pasted into the address bar goes there
    other = page.context.new_page()
    other.goto(server.url + "/")
    other.wait_for_function(polling=POLL_MS, expression="window.sens && window.sens.conn.open", timeout=30_000)
    theirs = other.evaluate("window.sens.conn.session")
    assert theirs != session and other.url.endswith(f"#s={theirs}")
    page.evaluate(f"location.hash = '#s={theirs}'")
    page.wait_for_function(polling=POLL_MS, expression=f"window.sens && window.sens.conn.open && window.sens.conn.session === '{theirs}'",
                           timeout=30_000)
    assert page.evaluate("window.sens.pad.strokes.size") == 0
    other.close()


def test_importing_a_photographed_drawing(page, tmp_path, photographed):
    (tmp_path / "photo.jpg").write_bytes(photographed("chair_armchair"))
    page.set_input_files("#import-file", str(tmp_path / "photo.jpg"))
    # its lines land on the canvas as strokes, and (live) the shape follows
    page.wait_for_function(polling=POLL_MS, expression="window.sens.pad.strokes.size >= 2 && window.sens.stats.meshes > 0",
                           timeout=60_000)
    assert page.evaluate("window.sens.viewer.frame.header.category") == "chair"
    # no pen-up asked for this shape: the status bar still says what it was read as
    page.wait_for_function(polling=POLL_MS, expression="document.getElementById('latency').textContent.endsWith('read as chair')",
                           timeout=10_000)
    # a message floats clear of the panes' hints
    page.evaluate("document.getElementById('message').textContent = 'A message long enough to reach the hints of both panes of the studio, left and right'")
    message, hint = (page.locator(s).bounding_box() for s in ("#message", "#viewer-hint"))
    assert message["y"] + message["height"] <= hint["y"], (message, hint)
    page.screenshot(path=str(OUT / "imported.png"))
    page.click("#undo")
    page.wait_for_function(polling=POLL_MS, expression="window.sens.pad.strokes.size === 0", timeout=20_000)


def test_a_study_in_the_browser(browser, server):
    """A researcher creates a study, a participant does the tasks and the questionnaires,
    and the researcher's report shows the scores."""
    context = browser.new_context(viewport={"width": 1280, "height": 800}, accept_downloads=True)
    errors = []
    researcher = context.new_page()
    researcher.on("pageerror", lambda e: errors.append(str(e)))
    researcher.goto(server.url + "/study.html")
    researcher.fill("input[name=name]", "Browser pilot")
    researcher.click("#create-study")
    researcher.wait_for_selector("#manage:not([hidden])", timeout=20_000)
    researcher.fill("#add-participant input[name=label]", "P-browser")
    researcher.click("#add-participant button")
    link = researcher.wait_for_selector("#participants tbody code", timeout=20_000).inner_text()

    participant = context.new_page()
    participant.on("pageerror", lambda e: errors.append(str(e)))
    participant.goto(link)
    participant.wait_for_selector("#task-start", timeout=30_000)
    for task in range(2):
        participant.click("#task-start")
        participant.wait_for_selector("#task-finish")
        if task == 0:
            draw(participant, drawn_strokes("chair", 3)[:3])
            participant.wait_for_function(polling=POLL_MS, expression="window.sens.stats.meshes > 0", timeout=60_000)
            # the link opened in another browser (nothing stored there) resumes the running task
            elsewhere = browser.new_context(viewport={"width": 1280, "height": 800})
            again = elsewhere.new_page()
            again.goto(link)
            again.wait_for_selector("#task-finish", timeout=30_000)
            assert "Task 1 of 2" in again.inner_text("#study")
            elsewhere.close()
        else:   # "I am done" while the server cannot be reached: the clock still runs, and the page says so
            context.set_offline(True)   # no request and no new connection gets through; the open one is cut
            participant.evaluate("window.sens.conn.ws.close()")
            participant.wait_for_function(polling=POLL_MS, expression="!window.sens.conn.open", timeout=20_000)
            participant.click("#task-finish")
            participant.wait_for_function(polling=POLL_MS, expression="window.sens.stats.errors.length > 0", timeout=20_000)
            assert participant.is_visible("#task-finish") and not participant.is_visible("#task-start")
            context.set_offline(False)
            participant.wait_for_function(polling=POLL_MS, expression="window.sens.conn.open", timeout=30_000)
        participant.click("#task-finish")
    participant.wait_for_selector("#q-sus")
    for i, value in enumerate([4, 1, 5, 2, 4, 2, 5, 1, 4, 3]):
        participant.check(f"input[name=sus{i}][value='{value}']")
    participant.dblclick("#q-sus button[type=submit]")      # sent once, and the next form is not sent untouched
    participant.wait_for_selector("#q-tlx")
    participant.wait_for_timeout(300)
    assert participant.evaluate("window.sens.study.info.answered") == ["sus"]
    # the same link in a second tab answers the TLX first: this tab then moves on from it
    second = context.new_page()
    second.goto(link)
    second.wait_for_selector("#q-tlx", timeout=30_000)
    second.click("#q-tlx button[type=submit]")               # every subscale left at 50
    second.wait_for_selector("#q-demographics")
    second.close()
    participant.click("#q-tlx button[type=submit]")
    participant.wait_for_selector("#q-demographics")
    participant.fill("input[name=age]", "31")                # the two scales left unsaid
    participant.click("#q-demographics button[type=submit]")
    participant.wait_for_selector("#q-comments")
    participant.fill("textarea[name=comments]", "Lovely.")
    # the connection drops and comes back: the page asks the server again and keeps what is typed
    participant.evaluate("window.sens.conn.ws.close()")
    participant.wait_for_function(polling=POLL_MS, expression="!window.sens.conn.open", timeout=20_000)
    participant.wait_for_function(polling=POLL_MS, expression="window.sens.conn.open", timeout=30_000)
    participant.wait_for_timeout(1000)
    assert participant.input_value("textarea[name=comments]") == "Lovely."
    participant.click("#q-comments button[type=submit]")
    participant.wait_for_selector("text=Thank you!")
    participant.screenshot(path=str(OUT / "study_participant.png"))

    researcher.reload()
    researcher.wait_for_function(polling=POLL_MS, expression="document.querySelector('#participants tbody td:nth-child(5)')?.textContent === '82.5'",
                                 timeout=30_000)
    assert researcher.inner_text("#participants tbody td:nth-child(6)") == "50.0"
    researcher.click("#participants .replay")
    researcher.wait_for_function(polling=POLL_MS, expression="document.getElementById('scrub-label').textContent.includes('event')", timeout=30_000)
    researcher.screenshot(path=str(OUT / "study_report.png"), full_page=True)
    with researcher.expect_download(timeout=30_000) as download:
        researcher.click("#x-scores")
    scores = list(csv.DictReader(io.StringIO(Path(download.value.path()).read_text())))
    assert [(r["sus"], r["age"], r["modelling"], r["drawing"]) for r in scores] == [("82.5", "31", "", "")]
    # said once, for the TLX the second tab sent first; the double-clicked SUS went once
    assert sum("answered already" in e for e in participant.evaluate("window.sens.stats.errors")) == 1
    context.close()
    assert not errors, errors


def test_two_people_in_one_room(browser, server):
    """A share link opens the same session: strokes, shape and cursors are seen by both."""
    context = browser.new_context(viewport={"width": 1280, "height": 760})
    errors = []
    ann, bob = context.new_page(), browser.new_context(viewport={"width": 1280, "height": 760}).new_page()
    for page in (ann, bob):
        page.on("pageerror", lambda e: errors.append(str(e)))
    ann.goto(server.url + "/")
    ann.wait_for_function(polling=POLL_MS, expression="window.sens && window.sens.conn.open", timeout=30_000)
    token = ann.evaluate("window.sens.conn.session")
    bob.goto(f"{server.url}/#s={token}")
    bob.wait_for_function(polling=POLL_MS, expression="window.sens && window.sens.conn.open", timeout=30_000)
    assert bob.evaluate("window.sens.conn.session") == token
    ann.wait_for_function(polling=POLL_MS, expression="document.getElementById('people').textContent.includes('Guest 2')", timeout=20_000)
    draw(ann, drawn_strokes("chair", 3)[:4])
    bob.wait_for_function(polling=POLL_MS, expression="window.sens.pad.strokes.size === 4 && window.sens.stats.meshes > 0", timeout=60_000)
    box = bob.locator("#sketch").bounding_box()
    bob.mouse.move(box["x"] + 100, box["y"] + 120)
    bob.mouse.move(box["x"] + 140, box["y"] + 150)
    ann.wait_for_selector(".cursor", timeout=20_000)
    ann.wait_for_function(polling=POLL_MS, expression="window.sens.stats.meshes > 0", timeout=60_000)
    # the shape each shows at one revision: a mesh of a later stroke may land between the two
    # reads, so read both again until they name the same revision, then they show the same shape
    shown = "() => [window.sens.viewer.frame.header.revision, Array.from(window.sens.viewer.frame.vertices.slice(0, 300))]"
    deadline = time.monotonic() + 30
    while (a := ann.evaluate(shown))[0] != (b := bob.evaluate(shown))[0] and time.monotonic() < deadline:
        time.sleep(POLL_MS / 1000)
    assert a == b
    ann.screenshot(path=str(OUT / "room.png"))
    context.close()
    assert not errors, errors


def test_a_sketch_stays_whole_when_its_canvas_shrinks_and_shortcuts_wait_behind_a_dialog(page, server):
    draw(page, drawn_strokes("chair", 4)[:3], offset=40.0, scale=2.6)
    page.wait_for_function(polling=POLL_MS, expression="window.sens.pad.strokes.size === 3", timeout=20_000)
    page.wait_for_function(polling=POLL_MS, expression="!document.getElementById('undo').disabled", timeout=20_000)
    session = page.evaluate("window.sens.conn.session")
    page.set_viewport_size({"width": 700, "height": 700})
    page.wait_for_function(polling=POLL_MS, expression="window.sens.pad.view.scale < 1", timeout=10_000)
    # every point of every stroke is on the page, at the frame's scale
    inside = page.evaluate("""() => { const pad = window.sens.pad, area = pad.area;
        return [...pad.strokes.values()].every((s) => s.points.every(([x, y]) => {
            const [sx, sy] = pad.screenPoint(x, y);
            return sx >= 0 && sy >= 0 && sx <= area.width && sy <= area.height; })); }""")
    assert inside
    # a stroke drawn now lands where the pen went, in the sketch's frame
    box = page.locator("#sketch").bounding_box()
    page.mouse.move(box["x"] + 20, box["y"] + 20)
    page.mouse.down()
    for t in range(1, 11):
        page.mouse.move(box["x"] + 20 + 5 * t, box["y"] + 20 + 3 * t)
    page.mouse.up()
    page.wait_for_function(polling=POLL_MS, expression="window.sens.pad.strokes.size === 4", timeout=20_000)
    end = page.evaluate("""() => { const pad = window.sens.pad, s = [...pad.strokes.values()].at(-1);
        const p = s.points.at(-1); return pad.screenPoint(p[0], p[1]); }""")
    assert abs(end[0] - 70) < 2 and abs(end[1] - 50) < 2
    page.wait_for_timeout(500)
    assert strokes_on_server(server, session) == 4
    # N (New) with a dialog open does nothing behind it
    page.evaluate("document.getElementById('library').showModal()")
    page.keyboard.press("n")
    page.wait_for_timeout(500)
    page.evaluate("document.getElementById('library').close()")
    assert page.evaluate("window.sens.pad.strokes.size") == 4 and strokes_on_server(server, session) == 4


def test_a_keyboard_alone_selects_parts_refines_them_and_turns_the_view(page):
    """Without a mouse in the 3D view: the parts as buttons (select mode), arrow keys turn the
    view, the shape is announced; single-key shortcuts can be switched off."""
    draw(page, drawn_strokes("chair", 4)[:4])
    page.wait_for_function(polling=POLL_MS, expression="window.sens.stats.meshes >= 1 && !window.sens.stats.awaiting",
                           timeout=90_000)
    assert page.inner_text("#announce").startswith("Shape ready:")
    assert "parts" in page.get_attribute("#viewer canvas", "aria-label")
    page.keyboard.press("s")
    chips = page.locator("#parts-list .part-chip")
    chips.first.wait_for(timeout=10_000)
    assert chips.count() == len(frame(page)["parts"])
    chips.nth(0).focus()
    page.keyboard.press("Enter")
    page.wait_for_function(polling=POLL_MS, expression="document.querySelector('.part-chip').getAttribute('aria-pressed') === 'true'",
                           timeout=10_000)
    assert page.evaluate("document.activeElement.classList.contains('part-chip')")   # the focus stays on the part
    page.keyboard.press("ArrowRight")   # the parts are one Tab stop; arrows move between them
    assert page.evaluate("document.activeElement.dataset.part") == chips.nth(1).inner_text()
    page.keyboard.press("ArrowLeft")
    part = int(chips.nth(0).inner_text())
    before = meshes(page)
    page.keyboard.press("r")   # refine the selected part
    wait_for_mesh(page, before)
    assert page.inner_text("#selection-info") == f"selected parts: {part}"
    eye = page.evaluate("window.sens.viewer.view().eye")
    page.locator("#viewer canvas").focus()
    page.keyboard.press("ArrowLeft")
    page.keyboard.press("-")
    turned = page.evaluate("window.sens.viewer.view().eye")
    assert np.linalg.norm(np.subtract(turned, eye)) > 0.3
    # out of select mode with nothing selected, the parts' buttons go (and with them their Tab stops)
    page.click("#tool-pen")
    page.keyboard.press("Escape")
    page.wait_for_function(polling=POLL_MS, expression="document.getElementById('parts-list').offsetParent === null",
                           timeout=10_000)
    assert page.locator("#parts-list .part-chip").count() == 0
    # shortcuts off: N is a letter, not New
    page.uncheck("#shortcuts")
    page.locator("#viewer canvas").focus()
    page.keyboard.press("n")
    page.wait_for_timeout(500)
    assert page.evaluate("window.sens.pad.strokes.size") == 4


def test_a_member_in_a_small_window_sees_the_whole_sketch_and_the_strokes_others_are_drawing(browser, server):
    """Two members draw in larger windows than this page's: their chair is shown whole, and a
    stroke one of them is drawing stays on screen through the state that the other's new shape
    brings (it used to vanish until its pen came up)."""
    context = browser.new_context(viewport={"width": 560, "height": 800})
    page = context.new_page()
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.url + "/")
    page.wait_for_function(polling=POLL_MS, expression="window.sens && window.sens.conn.open", timeout=30_000)
    token = page.evaluate("window.sens.conn.session")
    ws = server.url.replace("http://", "ws://") + "/ws"
    shown, looked, news = threading.Event(), threading.Event(), {}
    head = (drawn_strokes("chair", 5)[0] * 2.8 + 60).round(2)[:6]

    async def others():
        async with Client.connect(ws, session=token) as bob, Client.connect(ws, session=token) as cat:
            for i, pts in enumerate(drawn_strokes("chair", 3)[:3]):
                await bob.draw(pts * 2.8 + 60, stroke_id=f"bob-{i}")   # up to 720 x 720 px: beyond this page's canvas
            await bob.send("stroke.begin", id="open", points=np.c_[head, np.full(len(head), 0.5)].tolist())
            await bob.request("ping", t=0)
            last = (drawn_strokes("chair", 3)[3] * 2.8 + 60).round(2).tolist()
            await cat.send("stroke.begin", id="cat-0", points=last[:1])
            ended = await cat.request("stroke.end", id="cat-0", points=last[1:])
            _, header, *_ = await cat.next_mesh(revision=ended["revision"] + 1)   # its shape, with "open" being drawn
            news["revision"] = header["revision"]
            shown.set()
            await asyncio.get_running_loop().run_in_executor(None, looked.wait, 60)
            await bob.request("stroke.end", id="open", points=[])

    with ThreadPoolExecutor(1) as thread:
        done = thread.submit(asyncio.run, others())
        while not shown.wait(0.2):
            assert not done.done(), done.result()   # its failure, said
        page.wait_for_function(polling=POLL_MS, timeout=30_000,
                               expression=f"window.sens.viewer.frame && window.sens.viewer.frame.header.revision >= {news['revision']}")
        page.wait_for_timeout(300)
        seen = page.evaluate("""() => { const pad = window.sens.pad, area = pad.area;
            const open = pad.strokes.get("open");
            const points = [...pad.strokes.values()].flatMap((s) => s.points.map(([x, y]) => pad.screenPoint(x, y)));
            return {open: open ? open.points.length : 0, strokes: pad.strokes.size, points: points.length,
                    inside: points.filter(([x, y]) => x >= 0 && y >= 0 && x <= area.width && y <= area.height).length}; }""")
        looked.set()
        done.result(60)
    page.screenshot(path=str(OUT / "small_window.png"))
    assert seen["open"] == len(head) and seen["strokes"] == 5
    assert seen["inside"] == seen["points"] > 0, seen

    # a stroke far away (the protocol takes coordinates up to 100,000) shrinks the view only so
    # far, the page can still draw, and the view comes back once that stroke is gone
    def far(action):
        async def go():
            async with Client.connect(ws, session=token) as dan:
                if action == "draw":
                    await dan.draw(np.array([[90_000, 100], [90_010, 110]]), stroke_id="far")
                else:
                    await dan.request("erase", ids=["far"])
        with ThreadPoolExecutor(1) as thread:
            thread.submit(asyncio.run, go()).result(60)

    scale = page.evaluate("window.sens.pad.view.scale")
    far("draw")
    page.wait_for_function(polling=POLL_MS, expression="window.sens.pad.strokes.has('far')", timeout=20_000)
    assert page.evaluate("window.sens.pad.view.scale") > scale / 8
    draw(page, [drawn_strokes("chair", 5)[1]], offset=60.0)
    page.wait_for_function(polling=POLL_MS, expression="window.sens.pad.strokes.size === 7", timeout=20_000)
    page.wait_for_timeout(500)
    assert strokes_on_server(server, token) == 7 and not page.evaluate("window.sens.stats.errors.length")
    far("erase")
    page.wait_for_function(polling=POLL_MS, expression="!window.sens.pad.strokes.has('far')", timeout=20_000)
    assert abs(page.evaluate("window.sens.pad.view.scale") / scale - 1) < 0.02   # (the page's own stroke came meanwhile)
    context.close()
    assert not errors, errors


def test_shortcuts_after_a_checkbox_and_a_new_sketch_that_others_share(page, server):
    """A click on a checkbox no longer swallows the shortcuts; New asks first while others are
    in the session, and a new sketch someone else started is said in words."""
    token = page.evaluate("window.sens.conn.session")
    ws = server.url.replace("http://", "ws://") + "/ws"
    draw(page, drawn_strokes("chair", 3)[:2])
    page.wait_for_function(polling=POLL_MS, expression="window.sens.pad.strokes.size === 2", timeout=20_000)
    page.click("#part-colours")
    page.keyboard.press("e")
    assert page.get_attribute("#tool-eraser", "aria-pressed") == "true"
    page.keyboard.press("p")
    joined, leave, asked = threading.Event(), threading.Event(), []

    async def bob(action):
        async with Client.connect(ws, session=token) as b:
            joined.set()
            await asyncio.get_running_loop().run_in_executor(None, leave.wait, 60)
            if action == "clear":
                await b.request("clear")

    page.on("dialog", lambda d: (asked.append(d.message), d.accept()))
    with ThreadPoolExecutor(1) as thread:
        done = thread.submit(asyncio.run, bob("stay"))
        assert joined.wait(30)
        page.wait_for_function(polling=POLL_MS, expression="document.getElementById('people').textContent.includes('Guest 2')", timeout=20_000)
        page.keyboard.press("n")
        page.wait_for_function(polling=POLL_MS, expression="window.sens.pad.strokes.size === 0", timeout=20_000)
        leave.set()
        done.result(30)
    assert asked and "everyone in this session" in asked[0]
    page.keyboard.press("Control+z")                 # the sketch back, then Bob starts a new one
    page.wait_for_function(polling=POLL_MS, expression="window.sens.pad.strokes.size === 2", timeout=20_000)
    joined.clear(), leave.clear()
    with ThreadPoolExecutor(1) as thread:
        done = thread.submit(asyncio.run, bob("clear"))
        assert joined.wait(30)
        leave.set()
        done.result(30)
    page.wait_for_function(polling=POLL_MS, expression="document.getElementById('message').textContent.includes('started a new sketch')",
                           timeout=20_000)
