"""Lounge and frame chairs (seeds 300,000-399,999): a seat and back hung on bent frames.

The seeds in `chairs.LOUNGE_SEEDS` are drawn here instead. Every chair is built round one
line in its side profile, the seat's line from the front edge to the rear, then up the back
(often tilted back and low, a lounge chair's). A cover lies along the line:

- a sling: one sheet, seat and back in one piece, sagging between the sides;
- straps: a strap for the seat and a shorter one high on the back;
- cushions: a thick seat and back, tilted with the line;
- slats: slats across two side rails, the back's upright or across.

Then a frame on each side carries it, meeting the line at the seat's front, the seat's rear
or the back's top:

- "tube_frame": one bent tube a side, as a sled that runs on up the back, a cantilever, a
  closed loop, or two props (floor to the seat's front, floor to the back's top);
- "crossed_frame": two tubes a side crossing under the seat (floor front to seat rear and
  on up the back, floor rear to seat front);
- "stringer": boards, a slanted one from the floor at the rear to the seat's front and an
  upright one at the front (the way many wooden deck chairs are built).

Tubes across join the sides; arms are tubes, boards on the front posts or straps. Raw units
and frame are those of `chairs`; every piece is one labelled part, sixteen at most.
"""
from __future__ import annotations

import numpy as np

from . import pick as _pick
from .chairs import LOUNGE_FAMILIES as FAMILIES, side_band
from .sdf import F, Capsule, Parts, RoundBox, Shape, Tube, curve, rotation

COVERS = ("sling", "straps", "cushions", "slats")
BENT_TUBES = ("sled", "cantilever", "loop", "props")
ARMS = ("none", "tube", "board", "strap")


class Line:
    """The seat's line in the side profile (z, y): `front` and `rear` of the seat, `top` of
    the back; and the chair's half width `x` (where the frame's sides stand)."""

    def __init__(self, rng, family: str):
        self.depth = rng.uniform(0.4, 0.6)
        height = rng.uniform(0.3, 0.46) if rng.random() < 0.7 else rng.uniform(0.42, 0.52)
        drop = rng.uniform(0.0, 0.12)   # the seat's rear lower than its front
        self.lean = rng.uniform(0.15, 0.6)
        self.back = rng.uniform(0.4, 0.85)
        self.front = np.array([self.depth / 2, height], F)
        self.rear = np.array([-self.depth / 2, height - drop], F)
        self.up = np.array([-np.sin(self.lean), np.cos(self.lean)], F)
        self.top = self.rear + self.up * self.back
        self.x = rng.uniform(0.22, 0.34)
        self.r = rng.uniform(0.009, 0.02) if family != "stringer" else 0.0
        seat = self.front - self.rear
        self.along = seat / np.linalg.norm(seat)

    def seat_at(self, s: float) -> np.ndarray:
        """A point of the seat's line, s = 0 at the rear, 1 at the front."""
        return self.rear + s * (self.front - self.rear)

    def back_at(self, s: float) -> np.ndarray:
        """A point of the back's line, s = 0 at the seat's rear, 1 at the top."""
        return self.rear + self.up * (s * self.back)


def _at_x(points2d: np.ndarray, x: float) -> np.ndarray:
    """Side-profile points (K, 2) of (z, y) -> world points (K, 3) at x."""
    p = np.asarray(points2d, F)
    return np.stack([np.full(len(p), x, F), p[:, 1], p[:, 0]], -1)


def _across(point2d: np.ndarray, x: float, r: float):
    """A tube across the chair at a side-profile point, from -x to x."""
    z, y = float(point2d[0]), float(point2d[1])
    return Capsule([-x, y, z], [x, y, z], r)


def _bent(points2d, bend: float, samples_per_corner: int = 6) -> np.ndarray:
    """A smooth polyline through side-profile points, straight between them and bent round
    each inner corner within `bend` of it."""
    p = np.asarray(points2d, F)
    control = [p[0]]
    for a, c, b in zip(p[:-2], p[1:-1], p[2:]):
        into, out = c - a, b - c
        k = min(bend, 0.45 * float(np.linalg.norm(into)), 0.45 * float(np.linalg.norm(out)))
        control += [c - into / np.linalg.norm(into) * k, c + out / np.linalg.norm(out) * k]
    control.append(p[-1])
    return curve(np.array(control, F), samples_per_corner * len(control))


def _tilted_box(a: np.ndarray, b: np.ndarray, half_x: float, thick: float, lift: float = 0.0, rounding: float = 0.005):
    """A box from profile point a to b, `thick` through, lying `lift` above the line a -> b
    (on its side that faces up or forwards)."""
    d = b - a
    length = float(np.linalg.norm(d))
    normal = np.array([-d[1], d[0]], F) / length
    if normal[1] < 0 or (abs(normal[1]) < 1e-6 and normal[0] < 0):
        normal = -normal
    centre = (a + b) / 2 + normal * lift
    pitch = -float(np.arctan2(d[1], d[0]))   # box's local z along a -> b
    return RoundBox(np.array([half_x, thick / 2, length / 2], F), min(rounding, thick * 0.45)).at(
        [0, centre[1], centre[0]], rotation(pitch=pitch))


def _cover(parts: Parts, rng, line: Line, kind: str):
    """The seat and the back along the line."""
    w = line.x + line.r * 0.5   # edges buried in the side frames
    if kind == "sling":
        t = rng.uniform(0.014, 0.024)   # thinner sheets fall between the 129^3 samples
        sag, bow = rng.uniform(0.0, 0.07), rng.uniform(0.0, 0.05)
        normal_back = np.array([line.up[1], -line.up[0]], F)   # backwards, out of the back
        seat = curve(np.array([line.rear, line.seat_at(0.5) - [0, sag], line.front + [0.02, 0.0]], F), 12)
        back = curve(np.array([line.top, line.back_at(0.5) + normal_back * bow, line.rear], F), 12)
        parts.add("seat", side_band(seat, t, w, t * 0.45))
        parts.add("back", side_band(back, t, w, t * 0.45))
    elif kind == "straps":
        t = rng.uniform(0.014, 0.022)
        seat = curve(np.array([line.seat_at(0.05), line.seat_at(0.5) - [0, rng.uniform(0.0, 0.05)], line.seat_at(0.97)], F), 10)
        low = rng.uniform(0.35, 0.6)
        parts.add("seat", side_band(seat, t, w, t * 0.45))
        parts.add("back", side_band(np.array([line.back_at(low), line.back_at(1.0)], F), t, w, t * 0.45))
    elif kind == "cushions":
        ts, tb = rng.uniform(0.05, 0.14), rng.uniform(0.05, 0.12)
        rounding = rng.uniform(0.01, 0.04)
        parts.add("seat", _tilted_box(line.rear, line.front, w, ts, ts / 2 - line.r, rounding))
        parts.add("back", _tilted_box(line.back_at(0.1), line.top, w, tb, tb / 2 - line.r, rounding))
    else:   # slats on rails
        rail_t = rng.uniform(0.03, 0.06)
        seat_line, post_r = np.array([line.rear, line.front], F), max(line.r, 0.012)
        if line.r:
            rails = [Tube(_at_x(seat_line, sx * line.x), line.r) for sx in (-1, 1)]
        else:   # boards on a stringer chair
            rails = [side_band(seat_line, rail_t, 0.012).at([sx * line.x, 0, 0]) for sx in (-1, 1)]
        n = int(rng.integers(4, 9))
        slat_t, slat_w = rng.uniform(0.012, 0.025), line.depth / n * rng.uniform(0.5, 0.8)
        slats = [_tilted_box(line.seat_at(s) - line.along * slat_w / 2, line.seat_at(s) + line.along * slat_w / 2,
                             w, slat_t, slat_t / 2, 0.004) for s in np.linspace(0.08, 0.92, n)]
        parts.add("seat", *rails, *slats)
        posts = [Tube(_at_x(np.array([line.rear, line.top], F), sx * line.x), post_r) for sx in (-1, 1)]
        if rng.random() < 0.5:   # upright slats of uneven lengths on two rails across
            k = int(rng.integers(3, 8))
            width = 2 * line.x / k * rng.uniform(0.5, 0.8)
            slats = [_tilted_box(line.back_at(0.05), line.back_at(rng.uniform(0.9, 1.05)), width / 2, slat_t, 0.0, 0.004)
                     .at([u, 0, 0]) for u in np.linspace(-line.x * 0.75, line.x * 0.75, k)]
            cross = [_across(line.back_at(s), line.x, post_r) for s in (0.25, 0.8)]
            parts.add("back", *posts, *slats, *cross)
        else:   # slats across
            k = int(rng.integers(3, 7))
            slats = [_tilted_box(line.back_at(s - 0.04), line.back_at(s + 0.04), w, slat_t, 0.0, 0.004)
                     for s in np.linspace(0.3, 0.97, k)]
            parts.add("back", *posts, *slats)


def _frame(parts: Parts, rng, line: Line, family: str, cover: str, arm_y: float | None) -> dict[str, np.ndarray]:
    """The frame on both sides; the side-profile points where tubes across may join them.
    A stringer chair's front legs run up to its arms (at `arm_y`) where it has them."""
    r, x = line.r, line.x
    floor_front = np.array([line.front[0] + rng.uniform(-0.05, 0.12), r], F)
    floor_back = np.array([min(line.rear[0], line.top[0]) - rng.uniform(-0.02, 0.12), r], F)
    if family == "stringer":
        depth, t = rng.uniform(0.06, 0.11), rng.uniform(0.018, 0.03)
        floor_front[1] = floor_back[1] = depth / 2
        past = line.front + line.along * rng.uniform(0.0, 0.06)
        leg_top = np.array([line.front[0], arm_y if arm_y is not None else line.front[1] + depth / 2], F)
        for sx in (-1, 1):
            side = [np.array([floor_back, past], F), np.array([floor_front, leg_top], F),
                    np.array([line.rear - line.up * 0.05, line.top], F)]
            for points in side:
                parts.add("leg", side_band(points, depth, t / 2, t * 0.3).at([sx * (x + t / 2), 0, 0]))
        return {"floor_front": floor_front + [0, depth / 2], "seat_front": line.front - [0, depth / 2]}
    bend = rng.uniform(0.03, 0.1)
    if family == "crossed_frame":
        sides = [[floor_front, line.rear, line.top], [floor_back, line.front]]
    else:
        kind = _pick(rng, BENT_TUBES)
        sides = {"sled": [[floor_back, floor_front, line.front, line.rear, line.top]],
                 "cantilever": [[line.top, line.rear, line.front, floor_front, floor_back]],
                 "loop": [[floor_back, floor_front, line.front, line.rear, line.top, floor_back]],
                 "props": [[floor_front, (floor_front + line.front) / 2 + [rng.uniform(0.0, 0.08), 0], line.front],
                           [floor_back, (floor_back + line.top) / 2 - [rng.uniform(0.0, 0.1), 0], line.top]]}[kind]
        if kind == "props" and (cover != "sling" or rng.random() < 0.5):
            sides.append([floor_front, floor_back])   # only a sling holds the props together by itself
    tubes = [_bent(np.array(points, F), bend) for points in sides]
    for sx in (-1, 1):
        for points, tube in zip(sides, tubes):
            label = "runner" if all(p[1] <= r * 1.5 for p in points) else "leg"
            parts.add(label, Tube(_at_x(tube, sx * x), r))
    joints = {"floor_front": floor_front, "floor_back": floor_back, "seat_front": line.front, "back_top": line.top}
    if family == "crossed_frame":
        joints.pop("back_top")
    # the bends cut the corners: tubes across meet the frame where it passes nearest
    samples = np.concatenate(tubes)
    return {name: samples[np.argmin(np.linalg.norm(samples - p, axis=1))] for name, p in joints.items()}


def _arms(parts: Parts, rng, line: Line, kind: str, family: str, y: float):
    """Arms on both sides at height `y`, from the back's line forwards."""
    s = min((y - float(line.rear[1])) / (float(line.up[1]) * line.back), 0.95)
    back, front = line.back_at(s), np.array([line.front[0] - rng.uniform(0.0, 0.05), y], F)
    r = max(line.r, 0.012)
    x = line.x
    for sx in (-1, 1):
        if kind == "tube":
            points = [back, front, line.front] if rng.random() < 0.6 else [back, front + [0.05, 0], line.front]
            parts.add("arm", Tube(_at_x(_bent(np.array(points, F), 0.05), sx * x), r))
        elif kind == "board":
            w, t = rng.uniform(0.06, 0.16), rng.uniform(0.015, 0.03)
            length = float(front[0] - back[0]) + rng.uniform(0.03, 0.1)
            board = RoundBox(np.array([w / 2, t / 2, length / 2], F), t * 0.4).at(
                [sx * (x + w * rng.uniform(0.0, 0.4)), y + t / 2, float(back[0]) + length / 2])
            post = [] if family == "stringer" else [Tube(_at_x(np.array([line.front, front], F), sx * x), r)]
            parts.add("arm", board, *post)
        else:   # a strap from the back's line to a post over the seat's front
            h = rng.uniform(0.05, 0.1)
            strap = side_band(np.array([back - [0, h / 2], front - [0, h / 2]], F), h, 0.008).at([sx * x, 0, 0])
            parts.add("arm", strap, Tube(_at_x(np.array([line.front, front], F), sx * x), r))


def build(seed: int) -> Shape:
    from . import shape_rng

    rng = shape_rng("chair", seed)
    family = _pick(rng, FAMILIES, p=[0.55, 0.2, 0.25])
    line = Line(rng, family)
    cover = _pick(rng, ("slats", "cushions")) if family == "stringer" else _pick(rng, COVERS, p=[0.35, 0.2, 0.25, 0.2])
    arms = "none" if rng.random() < 0.45 else _pick(rng, ARMS[1:] if family != "stringer" else ("board",))
    arm_y = float(line.front[1]) + rng.uniform(0.14, 0.26) if arms != "none" else None
    parts = Parts()
    _cover(parts, rng, line, cover)
    joints = _frame(parts, rng, line, family, cover, arm_y)
    r = max(line.r, 0.012)
    for name in rng.choice(sorted(joints), size=min(int(rng.integers(1, 4)), len(joints)), replace=False):
        parts.add("stretcher", _across(joints[name], line.x, r))
    if arms != "none":
        _arms(parts, rng, line, arms, family, arm_y)
    params = {"family": family, "cover": cover, "arms": arms, "lounge": True, "seat_width": 2 * line.x,
              "seat_depth": line.depth, "seat_height": float(line.front[1]), "back_lean": line.lean,
              "back_height": line.back}
    return Shape("chair", seed, family, parts.parts, blend=0.006, params=params)
