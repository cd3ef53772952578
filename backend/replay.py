"""Rebuild a session from its recorded events, at the end or at any event.

The log holds the inputs (strokes, erasures, undo, redo, selections, outlines, traced
images) and, for each generation and model edit, the part latents and mesh that came out;
applying the events in
order to a fresh `Session` gives back the exact state of then: the same strokes, the same
history, the same part latents bit for bit. The server uses it to restore sessions after a
restart; the study tools use it to scrub through a participant's session.
"""
from __future__ import annotations

import cv2
import numpy as np
import torch

from model.data.surface import Mesh

from .engine import Shape, Stroke
from .recording import Event
from .session import Participant, Session, edit_change

SHAPE_EVENTS = ("generated", "refine", "replace", "take")


def shape_arrays(shape: Shape) -> dict[str, np.ndarray]:
    """What a shape event records: part latents, presence, mesh (and the sketch the network
    saw). Compact, as a long session records hundreds: faces as uint16 where the vertices
    allow (as mesh frames send them), the sketch as a PNG (4 KB where its pixels are 64 KB);
    `shape_of` reads these and the older layout (int32 faces, the sketch's raw pixels)."""
    mesh = shape.mesh
    arrays = {"z": shape.z.detach().float().numpy(), "presence": shape.presence, "vertices": mesh.vertices,
              "faces": mesh.faces.astype(np.uint16) if len(mesh.vertices) < 1 << 16 else mesh.faces,
              "face_part": mesh.face_part}
    if shape.sketch is not None:
        ok, png = cv2.imencode(".png", shape.sketch)
        if not ok:
            raise ValueError("the sketch could not be encoded as PNG")
        arrays["sketch_png"] = png.reshape(-1)
    return arrays


def shape_of(arrays: dict[str, np.ndarray]) -> Shape:
    mesh = Mesh(arrays["vertices"], arrays["faces"].astype(np.int32), arrays["face_part"])
    sketch = arrays.get("sketch")
    if "sketch_png" in arrays:
        sketch = cv2.imdecode(arrays["sketch_png"], cv2.IMREAD_UNCHANGED)
    return Shape(torch.from_numpy(arrays["z"].copy()), arrays["presence"], mesh, sketch)


def _points(points) -> np.ndarray:
    return np.asarray(points, np.float32).reshape(-1, 3)


def apply(session: Session, event: Event) -> None:
    """Apply one recorded event to `session` as the server applied it."""
    d, who = event.data, session.participants.get(event.participant)
    kind = event.kind
    if kind == "join":
        session.participants.setdefault(d["participant"], Participant(d["participant"], d["name"], d["colour"]))
        session.participants[d["participant"]].name = d["name"]
    elif kind == "stroke.begin":
        session.begin_stroke(d["id"], d["width"], _points(d["points"]))
    elif kind == "stroke.points":
        session.add_points(d["id"], _points(d["points"]))
    elif kind == "stroke.end":
        session.end_stroke(d["id"], _points(d["points"]))
    elif kind == "stroke.drop":
        session.drop_drawing(d["ids"])
    elif kind == "erase":
        session.erase(d["ids"], [{**p, "points": _points(p["points"])} for p in d["pieces"]])
    elif kind in ("outline", "trace"):
        strokes = [Stroke(s["id"], _points(s["points"]), s["width"]) for s in d["strokes"]]
        session.add_strokes(strokes, d["mode"] == "replace", new_drawing=kind == "trace")
    elif kind in ("undo", "redo", "clear"):
        getattr(session, kind)()
    elif kind == "live":
        session.live = d["on"]
    elif kind == "select":
        who.selection = set(d["parts"])
        who.dropped.clear()   # as Session.select: the member chose anew
    elif kind == "generated":
        session.generated(session.doc, shape_of(event.arrays))
    elif kind in ("refine", "replace", "take") and not d.get("unchanged"):
        session.edited(shape_of(event.arrays), edit_change(kind, d.get("parts", [])))
    # other kinds (export, questionnaire answers, task marks) change no modelling state


def replay(token: str, events: list[Event], limits=None) -> Session:
    session = Session(token, **({"limits": limits} if limits else {}))
    for event in events:
        apply(session, event)
    return session
