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

import pytest

from backend.client import Client
from backend.protocol import read_mesh_frame
from backend.study import StudyError, sus_score, tlx_score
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


def test_a_study_end_to_end(server, photographed):
    created = call(server, "/api/studies", {"name": "Pilot", "tasks": [
        {"title": "Free design", "instructions": "Use every feature once."},
        {"title": "Target", "reference": "data:image/png;base64,iVBORw0KGgo="}]})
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
            _, header, *_ = await c.next_mesh(revision=c.state["revision"])
            await c.request("select", parts=header["parts"][:1])
            await c.request("refine")
            await c.request("trace", image=base64.b64encode(photographed("chair_side")).decode(),
                            canvas={"width": 500, "height": 400}, mode="add")
            await c.request("task", task="t1", action="end")
    asyncio.run(asyncio.wait_for(work(), 120))

    assert call(server, f"/api/participant/{p['token']}/answers", {"kind": "sus", "data": [4, 1, 5, 2, 4, 2, 5, 1, 4, 3]})["score"] == 82.5
    tlx = {"mental": 70, "physical": 10, "temporal": 40, "performance": 20, "effort": 60, "frustration": 30}
    assert call(server, f"/api/participant/{p['token']}/answers", {"kind": "tlx", "data": tlx})["score"] == pytest.approx(230 / 6)
    with pytest.raises(urllib.error.HTTPError):
        call(server, f"/api/participant/{p['token']}/answers", {"kind": "sus", "data": [9] * 10})

    report = call(server, f"/api/studies/{study}/report", admin=admin)
    assert report["sus_per_participant"] == {"Ann": 82.5}
    assert report["feature_use"]["refine"] == 1 and report["feature_use"]["stroke.end"] == 4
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
