"""The wire protocol (docs/protocol.md): JSON text frames for control, binary frames for meshes.

Every client message is an object with an `op` and an optional integer `seq`, which the
server's reply echoes. `parse` checks a frame against its operation's schema and the limits,
and raises `ProtocolError` with a code and a readable reason; nothing is applied before a
message has passed. Binary server frames are: uint32 little-endian header length, the UTF-8
JSON header, zero padding to a multiple of 4 bytes, then the arrays the header describes.
"""
from __future__ import annotations

import base64
import binascii
import json
import math
import re
import struct
from dataclasses import dataclass

import numpy as np

VERSION = 1
SESSION_ID = re.compile(r"[A-Za-z0-9_-]{22}")   # 16 random bytes, URL-safe base64


@dataclass(frozen=True)
class Limits:
    message_bytes: int = 256 * 1024      # one text frame
    points_per_stroke: int = 4096
    strokes: int = 400                   # per sketch
    coordinate: float = 100_000.0        # |x|, |y| in canvas pixels
    messages_per_second: float = 240.0   # sustained, per connection
    burst: int = 480
    lasso_points: int = 4096
    faces_per_selection: int = 200_000


class ProtocolError(ValueError):
    """A message the server refuses; `code` is machine-readable, the text is for people."""

    def __init__(self, code: str, message: str, op: str | None = None, seq: int | None = None):
        super().__init__(message)
        self.code, self.op, self.seq = code, op, seq

    def frame(self) -> dict:
        return error_frame(self.code, str(self), self.op, self.seq)


def error_frame(code: str, message: str, about: str | None = None, seq: int | None = None) -> dict:
    """The one shape of every error the server sends: what, why, about which op and message."""
    return {"op": "error", "code": code, "message": message, "about": about, "seq": seq}


# ---------------------------------------------------------------- field checks

def _number(value, name: str, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProtocolError("bad_field", f"{name} must be a finite number")
    try:
        number = float(value)   # an integer of 309 digits or more has no float
    except OverflowError:
        raise ProtocolError("out_of_range", f"{name} must lie in [{lo}, {hi}]") from None
    if not math.isfinite(number):
        raise ProtocolError("bad_field", f"{name} must be a finite number")
    if not lo <= number <= hi:
        raise ProtocolError("out_of_range", f"{name} must lie in [{lo}, {hi}], got {number:g}")
    return number


def _integer(value, name: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ProtocolError("bad_field", f"{name} must be an integer")
    if not lo <= value <= hi:
        raise ProtocolError("out_of_range", f"{name} must lie in [{lo}, {hi}], got {value}")
    return value


def _string(value, name: str, max_length: int = 64) -> str:
    if not isinstance(value, str) or not 0 < len(value) <= max_length:
        raise ProtocolError("bad_field", f"{name} must be a string of 1 to {max_length} characters")
    if not is_text(value):
        raise ProtocolError("bad_field", f"{name} must be text a database can keep: it holds a lone surrogate or a NUL")
    return value


def is_text(value: str) -> bool:
    """False for a string that no UTF-8 file, database or reply can hold: JSON's \\ud800-style
    escapes can spell lone UTF-16 surrogates, which Python keeps and every encoder refuses,
    and NUL (\\u0000), which PostgreSQL's text refuses."""
    if "\x00" in value:
        return False
    try:
        value.encode("utf-8")
        return True
    except UnicodeEncodeError:
        return False


def _points(value, name: str, limit: int, coordinate: float, min_points: int = 1) -> np.ndarray:
    """[[x, y] or [x, y, pressure], ...] -> float32 (K, 3), pressure 0.5 where not given."""
    if not isinstance(value, list) or not min_points <= len(value) <= limit:
        raise ProtocolError("bad_field", f"{name} must be a list of {min_points} to {limit} points")
    out = np.empty((len(value), 3), np.float32)
    for i, p in enumerate(value):
        if not isinstance(p, list) or len(p) not in (2, 3):
            raise ProtocolError("bad_field", f"{name}[{i}] must be [x, y] or [x, y, pressure]")
        out[i, 0] = _number(p[0], f"{name}[{i}].x", -coordinate, coordinate)
        out[i, 1] = _number(p[1], f"{name}[{i}].y", -coordinate, coordinate)
        out[i, 2] = _number(p[2], f"{name}[{i}].pressure", 0.0, 1.0) if len(p) == 3 else 0.5
    return out


def _int_list(value, name: str, limit: int, hi: int) -> list[int]:
    if not isinstance(value, list) or len(value) > limit:
        raise ProtocolError("bad_field", f"{name} must be a list of at most {limit} integers")
    return sorted({_integer(v, f"{name}[{i}]", 0, hi) for i, v in enumerate(value)})


def _vector(value, name: str, bound: float = 1000.0) -> tuple[float, float, float]:
    if not isinstance(value, list) or len(value) != 3:
        raise ProtocolError("bad_field", f"{name} must be [x, y, z]")
    return tuple(_number(v, f"{name}[{i}]", -bound, bound) for i, v in enumerate(value))


def _view(value) -> dict:
    if not isinstance(value, dict):
        raise ProtocolError("bad_field", "view must be an object {eye, target, fov, aspect}")
    _only(value, {"eye", "target", "fov", "aspect"}, "view")
    eye = _vector(value.get("eye"), "view.eye")
    target = _vector(value.get("target", [0, 0, 0]), "view.target")
    if math.dist(eye, target) < 1e-3:
        raise ProtocolError("out_of_range", "view.eye must differ from view.target")
    return {"eye": eye, "target": target, "fov": _number(value.get("fov", 40), "view.fov", 5, 120),
            "aspect": _number(value.get("aspect", 1), "view.aspect", 0.1, 10)}


def _size(value, name: str) -> tuple[float, float]:
    if not isinstance(value, dict):
        raise ProtocolError("bad_field", f"{name} must be an object {{width, height}}")
    _only(value, {"width", "height"}, name)
    return (_number(value.get("width"), f"{name}.width", 16, 16384),
            _number(value.get("height"), f"{name}.height", 16, 16384))


def _only(message: dict, allowed: set[str], what: str) -> None:
    extra = set(message) - allowed
    if extra:
        raise ProtocolError("unknown_field", f"{what} does not take {sorted(extra)}")


# ---------------------------------------------------------------- operations

def _hello(m, limits):
    out = {"version": _integer(m.get("version"), "version", 0, 10 ** 6)}
    if out["version"] != VERSION:
        raise ProtocolError("version", f"this server speaks protocol version {VERSION}, not {out['version']}")
    if "session" in m:
        out["session"] = _string(m["session"], "session")
    if m.get("create") is not None:
        if not isinstance(m["create"], bool) or "session" not in out:
            raise ProtocolError("bad_field", "create is true or false, with the session id to create")
        if m["create"] and not SESSION_ID.fullmatch(out["session"]):
            raise ProtocolError("bad_field", "a new session id is 22 URL-safe base64 characters (128 random bits)")
        out["create"] = m["create"]
    if "participant" in m:
        out["participant"] = _string(m["participant"], "participant")
        if "session" not in out:
            raise ProtocolError("bad_field", "participant needs the session it belongs to")
    if "name" in m:
        out["name"] = _string(m["name"], "name", 40).strip() or None
    return out


def _stroke_begin(m, limits):
    return {"id": _string(m.get("id"), "id"), "width": _number(m.get("width", 2.0), "width", 0.1, 64),
            "points": _points(m.get("points", []), "points", limits.points_per_stroke, limits.coordinate, 0)}


def _stroke_points(m, limits):
    return {"id": _string(m.get("id"), "id"),
            "points": _points(m.get("points"), "points", limits.points_per_stroke, limits.coordinate)}


def _stroke_end(m, limits):
    return {"id": _string(m.get("id"), "id"),
            "points": _points(m.get("points", []), "points", limits.points_per_stroke, limits.coordinate, 0)}


def _erase(m, limits):
    ids = m.get("ids")
    if not isinstance(ids, list) or not 0 < len(ids) <= limits.strokes:
        raise ProtocolError("bad_field", f"ids must list 1 to {limits.strokes} stroke ids")
    pieces = m.get("pieces", [])
    if not isinstance(pieces, list) or len(pieces) > limits.strokes:
        raise ProtocolError("bad_field", f"pieces must be a list of at most {limits.strokes} strokes")
    out = []
    for i, p in enumerate(pieces):
        if not isinstance(p, dict):
            raise ProtocolError("bad_field", f"pieces[{i}] must be a stroke object {{id, width, points}}")
        _only(p, {"id", "width", "points"}, f"pieces[{i}]")
        out.append({"id": _string(p.get("id"), f"pieces[{i}].id"),
                    "width": _number(p.get("width", 2.0), f"pieces[{i}].width", 0.1, 64),
                    "points": _points(p.get("points"), f"pieces[{i}].points", limits.points_per_stroke,
                                      limits.coordinate)})
    return {"ids": [_string(v, f"ids[{i}]") for i, v in enumerate(ids)], "pieces": out}


def _select(m, limits):
    mode = m.get("mode", "set")
    if mode not in ("set", "add", "remove"):
        raise ProtocolError("bad_field", "mode must be set, add or remove")
    given = [k for k in ("parts", "faces", "lasso") if k in m]
    if len(given) != 1:
        raise ProtocolError("bad_field", "select takes exactly one of parts, faces or lasso")
    out = {"mode": mode}
    if "revision" in m:   # of the mesh frame the faces or the lasso were picked on
        if "parts" in m:
            raise ProtocolError("bad_field", "revision goes with faces or a lasso, which name a mesh frame")
        out["revision"] = _integer(m["revision"], "revision", 0, 2 ** 53)
    if "parts" in m:
        out["parts"] = _int_list(m["parts"], "parts", 1024, 10 ** 6)
    elif "faces" in m:
        out["faces"] = _int_list(m["faces"], "faces", limits.faces_per_selection, 10 ** 9)
    else:
        lasso = _points(m["lasso"], "lasso", limits.lasso_points, 10.0, 3)
        out["lasso"], out["view"] = lasso[:, :2], _view(m.get("view"))
    return out


def _mode(m) -> str:
    mode = m.get("mode", "replace")
    if mode not in ("replace", "add"):
        raise ProtocolError("bad_field", "mode must be replace or add")
    return mode


def _outline(m, limits):
    return {"view": _view(m.get("view")), "canvas": _size(m.get("canvas"), "canvas"), "mode": _mode(m)}


IMAGE_MAGIC = (b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff")   # PNG, JPEG (WebP: RIFF....WEBP)


def _trace(m, limits):
    data = m.get("image")
    if not isinstance(data, str) or not data:
        raise ProtocolError("bad_field", "image must be a PNG, JPEG or WebP file in base64")
    try:
        raw = base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError):
        raise ProtocolError("bad_field", "image is not valid base64") from None
    if not (raw.startswith(IMAGE_MAGIC) or (raw[:4] == b"RIFF" and raw[8:12] == b"WEBP")):
        raise ProtocolError("bad_field", "image must be a PNG, JPEG or WebP file")
    return {"image": raw, "canvas": _size(m.get("canvas"), "canvas"), "mode": _mode(m)}


def _export(m, limits):
    fmt = m.get("format")
    if fmt not in ("obj", "ply", "glb", "stl"):
        raise ProtocolError("bad_field", "format must be obj, ply, glb or stl")
    return {"format": fmt}


def _live(m, limits):
    if not isinstance(m.get("on"), bool):
        raise ProtocolError("bad_field", "on must be true or false")
    return {"on": m["on"]}


def _cursor(m, limits):
    """Where the participant's pen is: on the canvas (x, y in pixels) or off it (both null)."""
    if m.get("x") is None and m.get("y") is None:
        return {"x": None, "y": None}
    return {"x": _number(m.get("x"), "x", -limits.coordinate, limits.coordinate),
            "y": _number(m.get("y"), "y", -limits.coordinate, limits.coordinate)}


def _save(m, limits):
    return {"name": _string(m.get("name", "untitled"), "name", 80)}


def _take(m, limits):
    """Parts from another session's shape or a saved shape: {session} or {shape}, and `parts`
    (slot ids; by default the sender's selection)."""
    if ("session" in m) == ("shape" in m):
        raise ProtocolError("bad_field", "take needs exactly one of session (a session id) or shape (a saved shape id)")
    out = {"session": _string(m["session"], "session")} if "session" in m else \
        {"shape": _integer(m["shape"], "shape", 1, 2 ** 62)}
    if "parts" in m:
        out["parts"] = _int_list(m["parts"], "parts", 1024, 10 ** 6)
    return out


def _task(m, limits):
    if m.get("action") not in ("start", "end"):
        raise ProtocolError("bad_field", "action must be start or end")
    return {"task": _string(m.get("task"), "task", 16), "action": m["action"]}


def _ping(m, limits):
    return {"t": _number(m.get("t", 0), "t", -1e18, 1e18)}


def _nothing(m, limits):
    return {}


# op -> (allowed fields besides op and seq, checker)
OPERATIONS = {
    "hello": ({"version", "session", "create", "participant", "name"}, _hello),
    "stroke.begin": ({"id", "width", "points"}, _stroke_begin),
    "stroke.points": ({"id", "points"}, _stroke_points),
    "stroke.end": ({"id", "points"}, _stroke_end),
    "erase": ({"ids", "pieces"}, _erase),
    "undo": (set(), _nothing),
    "redo": (set(), _nothing),
    "clear": (set(), _nothing),
    "generate": (set(), _nothing),
    "live": ({"on"}, _live),
    "select": ({"mode", "parts", "faces", "lasso", "view", "revision"}, _select),
    "refine": (set(), _nothing),
    "replace": (set(), _nothing),
    "outline": ({"view", "canvas", "mode"}, _outline),
    "trace": ({"image", "canvas", "mode"}, _trace),
    "export": ({"format"}, _export),
    "cursor": ({"x", "y"}, _cursor),
    "task": ({"task", "action"}, _task),
    "save": ({"name"}, _save),
    "take": ({"session", "shape", "parts"}, _take),
    "ping": ({"t"}, _ping),
}


def parse(text: str | bytes, limits: Limits = Limits()) -> tuple[str, int | None, dict]:
    """A client text frame -> (op, seq, checked arguments). Raises ProtocolError."""
    if isinstance(text, bytes):
        raise ProtocolError("binary", "clients send JSON text frames only")
    if len(text) > limits.message_bytes:
        raise ProtocolError("too_large", f"a message may hold at most {limits.message_bytes} bytes, got {len(text)}")
    try:
        message = json.loads(text)
    except (ValueError, RecursionError) as exc:   # ValueError: also an integer of over 4,300 digits
        raise ProtocolError("bad_json", f"not valid JSON: {str(exc)[:200]}") from None
    if not isinstance(message, dict):
        raise ProtocolError("bad_message", "a message must be a JSON object with an op")
    op, seq = message.get("op"), message.get("seq")
    if seq is not None and (isinstance(seq, bool) or not isinstance(seq, int) or abs(seq) > 2 ** 53):
        raise ProtocolError("bad_field", "seq must be an integer", op if isinstance(op, str) else None)
    if not isinstance(op, str) or op not in OPERATIONS:
        raise ProtocolError("unknown_op", f"unknown operation {str(op)[:40]!r}; known: {sorted(OPERATIONS)}", None, seq)
    allowed, check = OPERATIONS[op]
    try:
        _only(message, allowed | {"op", "seq"}, op)
        return op, seq, check(message, limits)
    except ProtocolError as exc:
        exc.op, exc.seq = op, seq
        raise


# ---------------------------------------------------------------- binary frames

def pack(header: dict, *arrays: np.ndarray) -> bytes:
    """A binary frame: the header (which must describe the arrays) and the raw arrays."""
    head = json.dumps(header, separators=(",", ":")).encode()
    pad = (-(4 + len(head))) % 4
    return b"".join([struct.pack("<I", len(head)), head, b" " * pad] + [np.ascontiguousarray(a).tobytes() for a in arrays])


def unpack(frame: bytes) -> tuple[dict, memoryview]:
    """A binary frame -> (header, the payload after the padding)."""
    (n,) = struct.unpack_from("<I", frame)
    header = json.loads(frame[4:4 + n])
    start = 4 + n + (-(4 + n)) % 4
    return header, memoryview(frame)[start:]


def mesh_frame(header: dict, vertices: np.ndarray, faces: np.ndarray, face_part: np.ndarray) -> bytes:
    """Mesh frame: float32 vertices (V, 3), uint16 or uint32 faces (F, 3), uint8 part per face."""
    index = np.uint16 if len(vertices) < 65536 else np.uint32
    header = {**header, "kind": "mesh", "vertices": len(vertices), "faces": len(faces),
              "index": "uint16" if index is np.uint16 else "uint32"}
    pad = np.zeros((-(len(faces) * 3 * np.dtype(index).itemsize)) % 4, np.uint8)
    return pack(header, vertices.astype(np.float32), faces.astype(index), pad, face_part.astype(np.uint8))


def shape_frame(shape, header: dict) -> bytes:
    """The mesh frame of a shape (an `engine.Shape`, or None for an empty frame): its mesh and,
    in the header, its parts, presence scores, completed parts and (when known) the category
    its sketch was read as, besides `header`."""
    if shape is None:
        return mesh_frame(header, np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros(0, np.uint8))
    m = shape.mesh
    header = {**header, "presence": np.round(shape.presence, 4).tolist(),
              "completed": np.nonzero(shape.completed)[0].tolist(), "parts": shape.parts}
    if shape.category is not None:
        header["category"] = shape.category
    return mesh_frame(header, m.vertices, m.faces, np.maximum(m.face_part, 0))


def read_mesh_frame(frame: bytes) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
    """The inverse of mesh_frame: (header, vertices (V, 3), faces (F, 3), face_part (F,))."""
    header, payload = unpack(frame)
    V, Fc = header["vertices"], header["faces"]
    index = np.dtype(header["index"])
    vertices = np.frombuffer(payload, np.float32, V * 3).reshape(V, 3)
    at = V * 12
    faces = np.frombuffer(payload, index, Fc * 3, at).reshape(Fc, 3)
    at += Fc * 3 * index.itemsize
    at += (-at) % 4
    face_part = np.frombuffer(payload, np.uint8, Fc, at)
    return header, vertices, faces, face_part
