"""The protocol's schemas and frames, and the session's history, without a server or a model."""
from __future__ import annotations

import base64
import json

import numpy as np
import pytest
import torch

from backend import protocol as P
from backend.engine import Shape, Stroke, framing, rasterize
from backend.session import Session, SessionError
from model.data.surface import Mesh


def parse(message: dict):
    return P.parse(json.dumps(message))


def test_mesh_frames_round_trip_with_both_index_widths():
    rng = np.random.default_rng(0)
    for vertices in (10, 70_000):
        v = rng.normal(size=(vertices, 3)).astype(np.float32)
        f = rng.integers(0, vertices, (7, 3))
        parts = rng.integers(0, 16, 7)
        header, v2, f2, p2 = P.read_mesh_frame(P.mesh_frame({"revision": 3}, v, f, parts))
        assert header["revision"] == 3 and header["index"] == ("uint16" if vertices < 65536 else "uint32")
        assert np.array_equal(v2, v) and np.array_equal(f2, f) and np.array_equal(p2, parts)


def test_points_are_checked_and_pressure_defaults():
    op, seq, args = parse({"op": "stroke.begin", "seq": 4, "id": "a", "points": [[1, 2], [3, 4, 0.9]]})
    assert (op, seq) == ("stroke.begin", 4)
    assert args["points"].tolist() == [[1, 2, 0.5], [3, 4, pytest.approx(0.9)]]
    for bad, code in [([[1, 2, 3, 4]], "bad_field"), ([[1, True]], "bad_field"), ([[1, 2, 1.5]], "out_of_range"),
                      ("12", "bad_field"), ([[1e6, 0]], "out_of_range")]:
        with pytest.raises(P.ProtocolError) as err:
            parse({"op": "stroke.points", "id": "a", "points": bad})
        assert err.value.code == code and err.value.op == "stroke.points"


def test_limits_and_framing():
    with pytest.raises(P.ProtocolError, match="at most") as err:
        P.parse(" " * (P.Limits().message_bytes + 1))
    assert err.value.code == "too_large"
    with pytest.raises(P.ProtocolError) as err:
        P.parse(b"\x00\x01")
    assert err.value.code == "binary"
    with pytest.raises(P.ProtocolError) as err:
        P.parse("[" * 100_000 + "]" * 100_000)
    assert err.value.code == "bad_json"
    with pytest.raises(P.ProtocolError) as err:
        parse({"op": "select", "parts": [1], "faces": [2]})
    assert "exactly one" in str(err.value)
    # faces and a lasso may name the mesh frame they were picked on; part ids name no mesh
    assert parse({"op": "select", "faces": [2], "revision": 7})[2] == {"mode": "set", "revision": 7, "faces": [2]}
    for bad, code in [({"parts": [1], "revision": 7}, "bad_field"), ({"faces": [2], "revision": -1}, "out_of_range"),
                      ({"faces": [2], "revision": "7"}, "bad_field")]:
        with pytest.raises(P.ProtocolError) as err:
            parse({"op": "select", **bad})
        assert err.value.code == code


def test_numbers_no_float_holds_and_text_no_encoder_takes_get_named_errors():
    huge = "1" + "0" * 400   # an integer JSON allows and no float holds
    with pytest.raises(P.ProtocolError) as err:
        P.parse('{"op": "ping", "seq": 5, "t": %s}' % huge)
    assert (err.value.code, err.value.op, err.value.seq) == ("out_of_range", "ping", 5)
    with pytest.raises(P.ProtocolError) as err:
        P.parse('{"op": "stroke.begin", "id": "a", "points": [[%s, 1]]}' % huge)
    assert err.value.code == "out_of_range" and "points[0].x" in str(err.value)
    with pytest.raises(P.ProtocolError) as err:   # past Python's 4,300 digits for an int
        P.parse('{"op": "ping", "t": 1%s}' % ("0" * 5000))
    assert err.value.code == "bad_json"
    for message in ('{"op": "hello", "version": 1, "session": "\\ud800"}',
                    '{"op": "save", "name": "\\udc00"}',
                    '{"op": "stroke.begin", "id": "\\ud800", "points": [[1, 1]]}',
                    '{"op": "task", "task": "\\ud800", "action": "start"}'):
        with pytest.raises(P.ProtocolError, match="surrogate") as err:
            P.parse(message)
        assert err.value.code == "bad_field"
    assert parse({"op": "save", "name": "chaise \u00e0 bascule \U0001f600"})[2]["name"].endswith("\U0001f600")


def test_a_pen_that_went_away_leaves_no_stroke_holding_a_place():
    s = Session(limits=P.Limits(strokes=3))
    gone, here = object(), object()
    for i in range(3):
        s.begin_stroke(f"g{i}", 2.0, np.zeros((1, 3), np.float32), by=gone)
    with pytest.raises(SessionError, match="at most 3"):
        s.begin_stroke("mine", 2.0, np.zeros((1, 3), np.float32), by=here)
    assert s.drawn_by(gone) == ["g0", "g1", "g2"] and s.drawn_by(here) == []
    revision = s.revision
    s.drop_drawing(s.drawn_by(gone))
    assert s.revision == revision and not s.drawing     # nothing else changes: no undo step
    s.begin_stroke("mine", 2.0, np.ones((2, 3), np.float32), by=here)
    assert s.end_stroke("mine", np.zeros((0, 3), np.float32)).id == "mine"
    # another member's New does not take a stroke from under a pen: it ends on the new sketch
    s.begin_stroke("late", 2.0, np.ones((2, 3), np.float32), by=here)
    s.clear()
    assert s.end_stroke("late", np.zeros((0, 3), np.float32)).id == "late" and len(s.doc.strokes) == 1


def fake_shape(parts) -> Shape:
    """A stand-in shape for history tests (no model involved): one face per part."""
    n = len(parts)
    mesh = Mesh(np.zeros((3, 3), np.float32), np.zeros((n, 3), np.int32), np.array(parts, np.int16))
    return Shape(torch.randn(16, 8), np.ones(16, np.float32), mesh)


def test_a_traced_image_must_be_a_png_jpeg_or_webp_in_base64():
    canvas = {"width": 500, "height": 400}
    png = base64.b64encode(b"\x89PNG\r\n\x1a\n" + b"\0" * 20).decode()
    op, _, args = parse({"op": "trace", "image": png, "canvas": canvas})
    assert op == "trace" and args["image"].startswith(b"\x89PNG") and args["mode"] == "replace"
    assert parse({"op": "trace", "image": base64.b64encode(b"RIFF0000WEBPVP8 ").decode(), "canvas": canvas})[2]["image"]
    for image, reason in [("not base64!", "base64"), (base64.b64encode(b"GIF89a....").decode(), "PNG, JPEG or WebP"),
                          ("", "base64"), (7, "base64")]:
        with pytest.raises(P.ProtocolError, match=reason):
            parse({"op": "trace", "image": image, "canvas": canvas})
    with pytest.raises(P.ProtocolError, match="mode"):
        parse({"op": "trace", "image": png, "canvas": canvas, "mode": "merge"})


def test_history_covers_strokes_and_model_edits():
    s = Session()
    me = s.join(name="Ada")
    s.begin_stroke("a", 2.0, np.zeros((0, 3), np.float32))
    s.add_points("a", np.ones((5, 3), np.float32))
    s.end_stroke("a", np.zeros((0, 3), np.float32))
    first = fake_shape([0, 1, 2])
    assert s.generated(s.doc, first) and s.doc.fresh
    s.select(me, [1], "set")
    edited = fake_shape([0, 1, 2, 3])
    s.edited(edited)
    assert s.doc.shape is edited
    s.undo()
    assert s.doc.shape is first and me.selection == {1}
    s.undo()
    assert s.doc.shape is None and s.doc.strokes == () and me.selection == set()
    s.redo()
    s.redo()
    assert s.doc.shape is edited
    with pytest.raises(SessionError) as err:
        s.redo()
    assert err.value.code == "nothing_to_redo"


def test_a_late_generation_of_an_old_sketch_is_dropped():
    s = Session()
    s.begin_stroke("a", 2.0, np.ones((3, 3), np.float32))
    s.end_stroke("a", np.zeros((0, 3), np.float32))
    old = s.doc
    s.begin_stroke("b", 2.0, np.ones((3, 3), np.float32))
    s.end_stroke("b", np.zeros((0, 3), np.float32))
    revision = s.revision
    assert not s.generated(old, fake_shape([0]))
    assert s.doc.shape is None and s.revision == revision


def test_a_generation_does_not_overwrite_an_edit_made_while_it_ran_and_edits_wait_for_the_newest_strokes():
    s = Session()
    me = s.join(name="Ada")
    s.begin_stroke("a", 2.0, np.ones((3, 3), np.float32))
    s.end_stroke("a", np.zeros((0, 3), np.float32))
    first = fake_shape([0, 1])
    assert s.generated(s.doc, first)
    assert s.current_shape() is first
    s.begin_stroke("b", 2.0, np.ones((3, 3), np.float32))
    s.end_stroke("b", np.zeros((0, 3), np.float32))
    asked = s.doc            # a generation of the sketch with "b" starts here
    with pytest.raises(SessionError) as err:   # refine and take start from a shape that lacks "b"
        s.current_shape()
    assert err.value.code == "behind"
    s.select(me, [1], "set")
    redrawn = fake_shape([0, 1, 2])
    s.edited(redrawn)        # Redraw parts, from the sketch with "b", lands first
    assert s.doc.fresh and s.current_shape() is redrawn
    revision = s.revision
    assert not s.generated(asked, fake_shape([0]))   # the same strokes, but not the same document
    assert s.doc.shape is redrawn and s.revision == revision
    s.undo()
    assert s.doc is asked and s.generated(asked, fake_shape([0]))   # undone back to it: it lands


def test_strokes_added_to_a_sketch_with_no_shape_are_its_to_follow():
    s = Session()
    s.begin_stroke("a", 2.0, np.ones((3, 3), np.float32))
    s.end_stroke("a", np.zeros((0, 3), np.float32))
    s.generated(s.doc, fake_shape([0]))
    s.clear()
    assert s.doc.fresh and s.doc.shape is None          # nothing to follow
    s.add_strokes([Stroke("o1", np.ones((4, 3), np.float32), 2.0)], replace_all=False)
    assert not s.doc.fresh                                # Generate and Live make its shape


def test_a_pick_on_a_mesh_frame_of_a_replaced_shape_is_refused():
    s = Session()
    s.begin_stroke("a", 2.0, np.ones((3, 3), np.float32))
    s.end_stroke("a", np.zeros((0, 3), np.float32))
    s.generated(s.doc, fake_shape([0, 1]))
    shown = s.revision                   # a frame of this revision shows that shape
    s.begin_stroke("b", 2.0, np.ones((3, 3), np.float32))
    s.end_stroke("b", np.zeros((0, 3), np.float32))
    s.require_shown(shown)               # a stroke leaves the shape as it was
    s.require_shown(None)
    s.edited(fake_shape([0, 1, 2]))
    for revision in (shown, s.revision + 1):
        with pytest.raises(SessionError) as err:
            s.require_shown(revision)
        assert err.value.code == "stale"
    s.require_shown(s.revision)


def test_refused_edits_change_nothing():
    s = Session()
    s.begin_stroke("a", 2.0, np.ones((3, 3), np.float32))
    s.end_stroke("a", np.zeros((0, 3), np.float32))
    doc, revision = s.doc, s.revision
    for call, code in [(lambda: s.erase(["a", "ghost"], []), "unknown_stroke"),
                       (lambda: s.erase(["a"], [{"id": "p", "width": 1, "points": np.ones((2, 3))}] * 2), "duplicate_stroke"),
                       (lambda: s.begin_stroke("a", 1.0, np.ones((1, 3))), "duplicate_stroke"),
                       (lambda: s.select(s.join(), [0], "set"), "no_shape"),
                       (lambda: s.end_stroke("zz", np.zeros((0, 3))), "unknown_stroke")]:
        with pytest.raises(SessionError) as err:
            call()
        assert err.value.code == code
        assert s.doc is doc and s.revision == revision


def test_rasterize_frames_the_ink_like_the_corpus():
    line = np.c_[np.linspace(100, 900, 50), np.linspace(300, 310, 50), np.full(50, 0.5)]
    image = rasterize([Stroke("a", line, 4.0)])
    ys, xs = np.nonzero(image < 200)
    assert image.shape == (256, 256)
    assert xs.min() == pytest.approx(256 * 0.06, abs=3) and xs.max() == pytest.approx(256 * 0.94, abs=3)
    assert 2 <= ys.max() - ys.min() <= 12      # thin: the width is capped at the corpus's few pixels
    with pytest.raises(ValueError, match="blank"):
        rasterize([])


def test_a_stray_mark_away_from_the_drawing_does_not_shrink_it_into_a_corner():
    from model.data.build import drawn_strokes

    def strokes(lines):
        return [Stroke(f"s{i}", np.c_[p, np.full(len(p), 0.5)].astype(np.float32), 3.0) for i, p in enumerate(lines)]

    drawing = [np.asarray(p, np.float32) * 2 + 200 for p in drawn_strokes("airplane", 3)]
    alone = rasterize(strokes(drawing))
    tick = np.array([[20, 20], [35, 30]], np.float32)          # a corner of the canvas
    assert np.array_equal(rasterize(strokes(drawing + [tick])), alone)
    dot = np.array([[20, 20], [20, 20]], np.float32)
    assert np.array_equal(rasterize(strokes([dot] + drawing)), alone)
    # a small stroke by the drawing frames it, as does a long one anywhere
    lo = np.concatenate(drawing).min(0)
    assert not np.array_equal(rasterize(strokes(drawing + [lo - [30, 30] + [[0, 0], [8, 6]]])), alone)
    far_line = np.c_[np.linspace(20, 400, 40), np.full(40, 20.0)].astype(np.float32)
    assert not np.array_equal(rasterize(strokes(drawing + [far_line])), alone)
    # a drawing of dots, and one dash: every dot frames it (the dash alone did)
    dots = [np.repeat(p[i:i + 1], 2, 0) for p in drawing for i in range(0, len(p), 6)]
    dotted = strokes(dots + [np.array([[300, 300], [322, 300]], np.float32)])
    assert framing(dotted) == dotted


def test_points_go_out_to_the_hundredth_and_a_single_big_frame_is_no_backlog():
    """A state of 400 long strokes is tens of MB: float32 points printed as 123.45999908447266
    made it 2.5 times that, and an outbox took one such frame for a reader that had stopped."""
    from backend.server import Outbox

    stroke = Stroke("a", np.array([[123.456, 7.0, 0.5]], np.float32), 2.0)
    assert json.dumps(stroke.as_json()["points"]) == "[[123.46, 7.0, 0.5]]"
    box = Outbox(limit=10, byte_limit=100)
    box.put("x" * 1000)                       # one big frame into an empty outbox: it goes
    assert not box.overflowed.is_set() and len(box.items) == 1
    box.put("y" * 10)                         # behind it, the backlog is past the bytes
    assert box.overflowed.is_set() and not box.items


def test_undo_gives_back_the_selected_parts_an_edit_left_empty():
    """A redraw that left a selected part empty took it out of the selection; undo brings the
    part back, and now the selection with it (and redo takes both away again)."""
    s = Session()
    ann, bob = s.join(name="Ann"), s.join(name="Bob")
    s.begin_stroke("a", 2.0, np.ones((2, 3), np.float32))
    s.end_stroke("a", np.zeros((0, 3), np.float32))
    s.generated(s.doc, fake_shape([0, 1, 2]))
    s.select(ann, [1, 2], "set")
    s.select(bob, [2], "set")
    s.edited(fake_shape([0, 1]))                     # part 2 came out empty
    assert ann.selection == {1} and bob.selection == set()
    s.undo()
    assert ann.selection == {1, 2} and bob.selection == {2}
    s.redo()
    assert ann.selection == {1} and bob.selection == set()
    s.select(bob, [0], "set")                        # Bob chose anew: his old part stays out
    s.undo()
    assert ann.selection == {1, 2} and bob.selection == {0}
