"""Studies: scoring by hand-computed examples, and a study run through the real server."""
from __future__ import annotations

import asyncio
import base64
import csv
import io
import json
import urllib.error
import urllib.request
import zipfile

import cv2
import numpy as np
import pytest

from backend.client import Client, ServerError
from backend.protocol import read_mesh_frame
from backend.study import StudyError, folder_names, sus_score, task_names, tlx_score
from model.data.build import drawn_strokes


@pytest.mark.parametrize("answers,expected", [
    ([5, 1, 5, 1, 5, 1, 5, 1, 5, 1], 100.0),
    ([1, 5, 1, 5, 1, 5, 1, 5, 1, 5], 0.0),
    ([3] * 10, 50.0),
    ([4, 1, 5, 2, 4, 2, 5, 1, 4, 3], 82.5),   # odd items 3+4+3+4+3, even 4+3+3+4+2: 33 x 2.5
])
def test_sus_score(answers, expected):
    assert sus_score(answers) == expected


def test_tlx_score_and_bad_answers():
    assert tlx_score({"mental": 70, "physical": 10, "temporal": 40, "performance": 20, "effort": 60,
                      "frustration": 30}) == pytest.approx(230 / 6)
    for bad in ([5] * 9, [0] + [3] * 9, [3.5] + [3] * 9, [True] + [3] * 9):
        with pytest.raises(StudyError):
            sus_score(bad)
    with pytest.raises(StudyError):
        tlx_score({"mental": 101, "physical": 0, "temporal": 0, "performance": 0, "effort": 0, "frustration": 0})


def call(server, path, body=None, admin=None, raw=False):
    request = urllib.request.Request(server.url + path, data=None if body is None else json.dumps(body).encode(),
                                     headers={"X-Admin-Token": admin} if admin else {},
                                     method="POST" if body is not None else "GET")
    with urllib.request.urlopen(request, timeout=60) as response:
        data = response.read()
    return data if raw else json.loads(data)


def png_url(image) -> str:
    return "data:image/png;base64," + base64.b64encode(cv2.imencode(".png", image)[1].tobytes()).decode()


def status(server, path, body: bytes | None = None, admin=None) -> tuple[int, dict]:
    """A request with raw bytes for a body: (status, the JSON reply)."""
    request = urllib.request.Request(server.url + path, data=body, headers={"X-Admin-Token": admin} if admin else {},
                                     method="POST" if body is not None else "GET")
    try:
        with urllib.request.urlopen(request, timeout=60) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read())


def test_bad_study_requests_get_clear_errors_and_the_study_page_keeps_working(server):
    created = call(server, "/api/studies", {"name": "Robust", "tasks": [{"title": "Free"}]})
    study, admin = created["study"], created["admin"]
    token = call(server, f"/api/studies/{study}/participants", {"label": "Bo"}, admin=admin)["token"]
    answers = f"/api/participant/{token}/answers"
    surrogate = b'"\\ud800"'
    bad = [  # (path, body, admin): each a 4xx with a message, never a 500
        (f"/api/studies/{study}/participants", b"[1]", admin),
        (f"/api/studies/{study}/participants", b'{"label": 5}', admin),
        (f"/api/studies/{study}/participants", b'{"label": ' + surrogate + b"}", admin),
        (answers, b"[1]", None),
        (answers, b'{"kind": "sus", "data": 5}', None),
        (answers, b'{"kind": "sus", "data": [1.0, 2, 3, 4, 5, 1, 2, 3, 4, 5]}', None),
        (answers, b'{"kind": "tlx", "data": null}', None),
        (answers, b'{"kind": "demographics", "data": {"age": NaN}}', None),
        (answers, b'{"kind": "demographics", "data": {"age": -3}}', None),
        (answers, b'{"kind": "demographics", "data": {"age": 30, "drawing": "wizard"}}', None),
        (answers, b'{"kind": "demographics", "data": {"age": 30, "job": "x"}}', None),
        (f"/api/studies/{study}/participants", b'{"label": "Bo"}', admin),   # labels key the report: one each
        (answers, b'{"kind": "comments", "data": ' + surrogate + b"}", None),
        ("/api/studies", b'{"name": "x", "tasks": [{"title": "t"}], "questionnaires": [[1]]}', None),
        ("/api/studies", b'{"name": ' + surrogate + b', "tasks": [{"title": "t"}]}', None),
        ("/api/studies", b'{"name": 1' + b"0" * 5000 + b"}", None),
        ("/api/studies", b"[" * 100_000 + b"]" * 100_000, None),
        ("/api/studies", b"\xff\xfe", None),
        ("/api/studies", b'{"name": "x", "tasks": [{"title": "Target"}, {"title": " target "}]}', None),  # the report keys by title
        ("/api/studies", json.dumps({"name": "x", "tasks": [{"title": "t", "instructions": "w" * 4001}]}).encode(), None),
    ]
    for reference, why in [("data:image/png;base64," + base64.b64encode(b"not a png").decode(), "PNG, JPEG or WebP"),
                           ("data:image/png;base64," + base64.b64encode(cv2.imencode(".png", np.zeros((8, 8), np.uint8))[1]
                                                                         .tobytes()[:40]).decode(), "could not be read"),
                           ("data:image/svg+xml,<svg onload=alert(1)>", "base64 data: URL")]:
        body = json.dumps({"name": "refs", "tasks": [{"title": "t", "reference": reference}]}).encode()
        code, reply = status(server, "/api/studies", body)
        assert code == 400 and why in reply["error"], (reference[:40], reply)
    for path, body, key in bad:
        code, reply = status(server, path, body, key)
        assert code == 400 and reply["error"], (path, body[:60], code, reply)
    code, _ = status(server, answers, b'{"kind": "comments", "data": "fine \\u00e9t\\u00e9"}')
    assert code == 200
    assert status(server, answers, b'{"kind": "demographics", "data": {"age": 30, "drawing": "some"}}')[0] == 200
    assert call(server, f"/api/studies/{study}/participants", {}, admin=admin)["label"] == "P2"
    code, page = status(server, f"/api/studies/{study}", admin=admin)
    assert code == 200 and [p["label"] for p in page["participants"]] == ["Bo", "P2"]
    assert status(server, f"/api/studies/{study}/report", admin=admin)[0] == 200
    session = page["participants"][0]["session"]
    header, *_ = read_mesh_frame(call(server, f"/api/studies/{study}/sessions/{session}/at/{2 ** 64}", admin=admin,
                                      raw=True))   # past the last event: the whole session
    assert header["strokes"] == []


def test_replies_render_whatever_an_older_recording_holds():
    from backend.study_api import _Reply   # NaN and lone surrogates that were stored before they were refused
    assert json.loads(_Reply({"age": float("nan"), "note": "\ud83d", "n": [1.5]}).body) == \
        {"age": None, "note": "\ud83d", "n": [1.5]}


def test_a_study_end_to_end(server, photographed):
    created = call(server, "/api/studies", {"name": "Pilot", "tasks": [
        {"title": "Free design", "instructions": "Use every feature once."},
        {"title": "Target", "reference": png_url(np.full((30, 40), 200, np.uint8))}]})
    study, admin = created["study"], created["admin"]
    with pytest.raises(urllib.error.HTTPError) as err:
        call(server, f"/api/studies/{study}", admin="wrong")
    assert err.value.code == 403
    p = call(server, f"/api/studies/{study}/participants", {"label": "Ann"}, admin=admin)
    info = call(server, f"/api/participant/{p['token']}")
    assert info["label"] == "Ann" and len(info["study"]["tasks"]) == 2 and len(info["sus_items"]) == 10

    async def work():
        async with Client.connect(server.ws, session=info["session"]) as c:
            await c.request("task", task="t1", action="start")
            for pts in drawn_strokes("chair", 3)[:4]:
                await c.draw(pts * 2 + 30)
            _, header, *_ = await c.next_mesh(revision=c.revision)
            await c.request("select", parts=header["parts"][:1])
            await c.request("refine")
            assert (await c.request("refine"))["unchanged"]   # recorded with no shape: the zip still builds
            await c.request("trace", image=base64.b64encode(photographed("chair_side")).decode(),
                            canvas={"width": 500, "height": 400}, mode="add")
            await c.request("task", task="t1", action="end")
            await c.draw(drawn_strokes("chair", 3)[4] * 2 + 30)   # between the tasks: no feature use
            with pytest.raises(ServerError, match=r'task 1 \("Free design"\) is done already'):
                await c.request("task", task="t1", action="start")
    asyncio.run(asyncio.wait_for(work(), 120))
    page = call(server, f"/api/studies/{study}", admin=admin)
    assert [(t["title"], t["has_reference"], "reference" in t) for t in page["config"]["tasks"]] == \
        [("Free design", False, False), ("Target", True, False)]
    assert call(server, f"/api/participant/{p['token']}")["study"]["tasks"][1]["reference"].startswith("data:image/png")

    assert call(server, f"/api/participant/{p['token']}/answers", {"kind": "sus", "data": [4, 1, 5, 2, 4, 2, 5, 1, 4, 3]})["score"] == 82.5
    tlx = {"mental": 70, "physical": 10, "temporal": 40, "performance": 20, "effort": 60, "frustration": 30}
    assert call(server, f"/api/participant/{p['token']}/answers", {"kind": "tlx", "data": tlx})["score"] == pytest.approx(230 / 6)
    with pytest.raises(urllib.error.HTTPError):
        call(server, f"/api/participant/{p['token']}/answers", {"kind": "sus", "data": [9] * 10})

    report = call(server, f"/api/studies/{study}/report", admin=admin)
    assert report["sus_per_participant"] == {"Ann": 82.5}
    assert report["feature_use"]["refine"] == 2 and report["feature_use"]["stroke.end"] == 4
    assert report["feature_use"]["trace"] == 1
    assert report["task_seconds"]["Free design"]["n"] == 1 and report["task_seconds"]["Free design"]["mean"] > 0
    assert report["sus_per_question"][0]["mean"] == 4

    scores = list(csv.DictReader(io.StringIO(call(server, f"/api/studies/{study}/export/scores.csv", admin=admin,
                                                  raw=True).decode())))
    assert scores[0]["participant"] == "Ann" and float(scores[0]["sus"]) == 82.5
    events = list(csv.DictReader(io.StringIO(call(server, f"/api/studies/{study}/export/events.csv", admin=admin,
                                                  raw=True).decode())))
    assert [e["kind"] for e in events].count("task.start") == 1
    bundle = zipfile.ZipFile(io.BytesIO(call(server, f"/api/studies/{study}/export/study.zip", admin=admin, raw=True)))
    names = bundle.namelist()
    assert {"study.json", "events.csv", "scores.csv"} <= set(names)
    assert any(n.endswith("_refine.obj") for n in names) and any(n.endswith("_sketch.png") for n in names)
    imported = [n for n in names if n.endswith("_imported.jpg")]
    assert len(imported) == 1 and bundle.read(imported[0]) == photographed("chair_side")

    # replay: the session at the refinement event, then at its very start
    listed = call(server, f"/api/studies/{study}/sessions/{info['session']}/events", admin=admin)
    refine = next(e for e in listed if e["kind"] == "refine")
    header, vertices, faces, _ = read_mesh_frame(
        call(server, f"/api/studies/{study}/sessions/{info['session']}/at/{refine['id']}", admin=admin, raw=True))
    assert len(faces) > 0 and len(header["strokes"]) == 4
    header, vertices, faces, _ = read_mesh_frame(
        call(server, f"/api/studies/{study}/sessions/{info['session']}/at/{listed[0]['id']}", admin=admin, raw=True))
    assert len(faces) == 0 and header["strokes"] == []


def test_tasks_of_one_title_in_an_older_study_keep_their_own_times_in_the_report():
    tasks = [{"id": "t1", "title": "Target"}, {"id": "t2", "title": "Target"}, {"id": "t3", "title": "Free"}]
    assert {name: t["id"] for name, t in task_names(tasks).items()} == {"Target (t1)": "t1", "Target (t2)": "t2", "Free": "t3"}


def test_task_times_from_an_older_log_name_what_they_skip():
    from backend.recording import Event
    from backend.study import task_times

    marks = [("task.start", "t1", 10.0), ("task.start", "t1", 11.0), ("task.end", "t1", 15.0), ("task.end", "t1", 16.0),
             ("task.end", "t2", 17.0), ("task.start", "t3", 18.0), ("task.start", "t9", 19.0)]
    events = [Event(i, "s", None, mono, 1000 + mono, kind, {"task": task}, {}) for i, (kind, task, mono) in enumerate(marks)]
    times, notes = task_times(events, ["t1", "t2", "t3"])
    assert times == {"t1": 5.0}   # from its first start to its first end
    assert notes == ["t1: started again; timed from its first start", "t1: ended again; timed to its first end",
                     "t2: ended without a start; not timed", "t9: not a task of this study",
                     "t3: started, not ended (yet); not timed"]
    # a session that moved to a machine of another monotonic clock: the wall clock times it
    moved = [Event(1, "s", None, 5000.0, 1000.0, "task.start", {"task": "t1"}, {}),
             Event(2, "s", None, 20.0, 1042.5, "task.end", {"task": "t1"}, {})]
    times, notes = task_times(moved, ["t1"])
    assert times == {"t1": 42.5} and "monotonic clock changed" in notes[0]
    # a wall clock set back meanwhile: the monotonic clock times it; neither plausible: not timed
    stepped = [Event(1, "s", None, 0.0, 1000.0, "task.start", {"task": "t1"}, {}),
               Event(2, "s", None, 60.0, 900.0, "task.end", {"task": "t1"}, {})]
    times, notes = task_times(stepped, ["t1"])
    assert times == {"t1": 60.0} and "wall clock was set" in notes[0]
    stepped[1].mono = -5.0
    assert task_times(stepped, ["t1"])[0] == {}


def test_a_participants_tasks_run_in_order_their_answers_are_final_and_the_exports_keep_their_links_secret(server):
    created = call(server, "/api/studies", {"name": "Order", "tasks": [{"title": "One"}, {"title": "Two"}]})
    study, admin = created["study"], created["admin"]
    p = call(server, f"/api/studies/{study}/participants", {"label": '=HYPERLINK("http://x","../../evil")'}, admin=admin)
    info = call(server, f"/api/participant/{p['token']}")
    assert info["tasks"] == {"done": [], "running": None}

    async def work():
        async with Client.connect(server.ws, session=info["session"]) as c:
            refused = []
            for task, action in [("t2", "start"), ("t1", "end"), ("t3", "start"), ("t1", "start"), ("t1", "start"),
                                 ("t2", "start"), ("t1", "end"), ("t1", "start"), ("t1", "end"), ("t2", "start")]:
                try:
                    await c.request("task", task=task, action=action)
                except ServerError as exc:
                    assert exc.code == "bad_task", exc
                    refused.append((task, action))
            assert refused == [("t2", "start"), ("t1", "end"), ("t3", "start"), ("t1", "start"), ("t2", "start"),
                               ("t1", "start"), ("t1", "end")]
        async with Client.connect(server.ws) as other:   # a session of no study has no tasks to time
            with pytest.raises(ServerError, match="not a study participant's"):
                await other.request("task", task="t1", action="start")
    asyncio.run(asyncio.wait_for(work(), 60))
    assert call(server, f"/api/participant/{p['token']}")["tasks"] == {"done": ["t1"], "running": "t2"}

    answers = f"/api/participant/{p['token']}/answers"
    assert call(server, answers, {"kind": "sus", "data": [3] * 10})["score"] == 50
    code, reply = status(server, answers, json.dumps({"kind": "sus", "data": [5, 1] * 5}).encode())
    assert code == 409 and "final" in reply["error"]
    report = call(server, f"/api/studies/{study}/report", admin=admin)
    assert report["sus"] == {"mean": 50.0, "sd": None, "n": 1}
    assert report["task_notes"] == {p["label"]: ["t2: started, not ended (yet); not timed"]}
    assert report["task_seconds"]["One"]["n"] == 1 and report["task_seconds"]["Two"]["n"] == 0

    exported = call(server, f"/api/studies/{study}/export/study.json", admin=admin, raw=True).decode()
    assert p["token"] not in exported and info["session"] not in exported
    log = json.loads(exported)["participants"][0]["log"]
    assert [e["kind"] for e in log if e["kind"].startswith("task.")] == ["task.start", "task.end", "task.start"]
    assert [e["data"]["score"] for e in log if e["kind"] == "answer"] == [50]
    scores = list(csv.reader(io.StringIO(call(server, f"/api/studies/{study}/export/scores.csv", admin=admin,
                                              raw=True).decode())))
    assert scores[1][0].startswith("'=HYPERLINK") and scores[1][scores[0].index("sus_q1")] == "3"
    events = list(csv.reader(io.StringIO(call(server, f"/api/studies/{study}/export/events.csv", admin=admin,
                                              raw=True).decode())))
    assert all(row[0].startswith("'=") for row in events[1:])
    # the label becomes a folder inside the zip, never a path out of it, nor one of its files
    assert folder_names(["scores.csv", "Ann", "ann", "..", "a/b"]) == \
        {"scores.csv": "scores.csv-2", "Ann": "Ann", "ann": "ann-2", "..": "participant", "a/b": "a_b"}
    async def draw():
        async with Client.connect(server.ws, session=info["session"]) as c:
            for pts in drawn_strokes("chair", 3)[:3]:
                await c.draw(pts * 2 + 30)
            await c.next_mesh(revision=c.revision)
    asyncio.run(asyncio.wait_for(draw(), 120))
    names = zipfile.ZipFile(io.BytesIO(call(server, f"/api/studies/{study}/export/study.zip", admin=admin, raw=True))).namelist()
    assert any(n.endswith(".obj") for n in names)
    assert all(".." not in n.split("/") and not n.startswith("/") for n in names), names
