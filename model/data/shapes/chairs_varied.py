"""Varied chairs (seeds 200,000-299,999): structures that the eight families of `chairs` lack.

The seeds in `chairs.VARIED_SEEDS` are drawn here instead. Each chair puts together a
support, a seat, a back and arms; at least one of them is new:

- supports: four legs standing on two curved rockers, a pedestal (one column on a disc, a
  cone or a cross of feet), two side panels standing on the floor, and four legs whose back
  pair runs on up as the back's posts;
- seats: slats across the frame, or a dished (ellipsoidal) seat;
- backs: spindles under a straight or bowed top rail, a ladder of slats between posts, a
  tub shell wrapping round the seat, a sling between two posts, a panel with a hole in it,
  a fan of slats;
- arms: flat boards on front posts, or loops along the seat's sides, rising from its back
  corners and falling to its front ones.

The chairs also use the generator's own seats, backs, legs, arms and stretchers. Raw units
and frame are those of `chairs`; every piece is one labelled part, sixteen at most.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from . import chairs, pick as _pick
from .chairs import VARIED_FAMILIES as FAMILIES, Seat
from .sdf import (F, Capsule, Cone, Cylinder, Ellipsoid, Parts, RoundBox, Shape, Slab, Subtract, Tube, Union, curve,
                  frame_from_axis, rotation)

# with plain legs the chair is one of the classic families' ("four_legs" or "splayed_legs")
SUPPORTS = FAMILIES + ("legs",)
NEW_SEATS = ("slats", "dish")
NEW_BACKS = ("spindles", "ladder", "shell", "sling", "pierced", "fan")
NEW_ARMS = ("board", "loop")
PROBABILITY_NEW = 0.6   # of a new kind of back


def _seat(rng, support: str) -> Seat:
    width = rng.uniform(0.38, 0.62)
    kind = _pick(rng, ("board", "cushion", "round", "rounded_rect") + NEW_SEATS, p=[0.12, 0.12, 0.1, 0.16, 0.25, 0.25])
    if support in ("panel_sides", "post_and_rail") and kind == "round":
        kind = "board"
    thickness = {"cushion": rng.uniform(0.06, 0.16), "dish": rng.uniform(0.04, 0.09)}.get(kind, rng.uniform(0.02, 0.06))
    height = rng.uniform(0.38, 0.5)
    if support == "legs" and rng.random() < 0.35:
        height = rng.uniform(0.6, 0.82)   # bar chairs
    return Seat(kind, width, width * rng.uniform(0.8, 1.2), thickness, height, min(thickness * 0.3, 0.02))


def _seat_node(rng, seat: Seat):
    hx, hz, hh = seat.width / 2, seat.depth / 2, seat.thickness / 2
    centre = np.array([0, seat.height - hh, 0], F)
    if seat.kind == "dish":
        return Ellipsoid(np.array([hx, hh, hz], F)).at(centre)
    if seat.kind != "slats":
        return seat.node()
    n = int(rng.integers(4, 9))
    gap = rng.uniform(0.15, 0.4) * seat.depth / n
    slat = (seat.depth - (n - 1) * gap) / n
    # the slats lie on three rails of the seat's full thickness, along its sides and middle,
    # which the legs or the column under the seat meet
    rails = [RoundBox(np.array([0.035, hh, hz], F), 0.006).at(centre + [sx * (hx - 0.035), 0, 0]) for sx in (-1, 0, 1)]
    slats = [RoundBox(np.array([hx, hh * 0.7, slat / 2], F), 0.005).at(centre + [0, hh * 0.3, -hz + slat / 2 + i * (slat + gap)])
             for i in range(n)]
    return Union(rails + slats)


def _rockers(parts: Parts, rng, seat: Seat):
    """Four legs down to two runners that curve up at both ends."""
    r = rng.uniform(0.012, 0.026)
    runner_r = rng.uniform(0.01, 0.02)
    tops = seat.corners(r + rng.uniform(0.0, 0.04))
    x = float(abs(tops[0][0]))
    front, back = seat.depth / 2 * rng.uniform(1.1, 1.6), seat.depth / 2 * rng.uniform(1.3, 2.2)
    rise = rng.uniform(0.04, 0.14)
    lift = lambda z: runner_r + rise * (z / np.where(z > 0, front, back)) ** 2
    zs = np.linspace(-back, front, 16)
    for sx in (-1, 1):
        parts.add("runner", Tube(np.stack([np.full_like(zs, sx * x), lift(zs), zs], -1), runner_r))
    square = rng.random() < 0.4
    for top in tops:
        top = top + np.array([0, 0.01, 0], F)
        z = float(np.clip(top[2] * rng.uniform(1.0, 1.15), -back, front))
        parts.add("leg", chairs._leg(top, [top[0], float(lift(np.array(z))), z], r, r * 0.9, square))


def _pedestal(parts: Parts, rng, seat: Seat):
    """One column under the seat's centre, on a disc, a cone or a cross of four feet."""
    foot = _pick(rng, ("disc", "cone", "cross"))
    foot_h = rng.uniform(0.015, 0.04) if foot != "cone" else rng.uniform(0.05, 0.15)
    reach = min(seat.width, seat.depth) / 2 * rng.uniform(0.7, 1.1)
    column_r = rng.uniform(0.025, 0.06)
    top_r = column_r * rng.uniform(0.6, 1.0)
    length = seat.bottom - foot_h + 0.01
    parts.add("column", Cone(column_r, top_r, length / 2).at([0, foot_h + length / 2 - 0.005, 0]))
    if foot == "disc":
        parts.add("base", Slab(reach, reach, foot_h / 2, reach, foot_h * 0.4).at([0, foot_h / 2, 0]))
    elif foot == "cone":
        parts.add("base", Cone(reach, column_r * 1.2, foot_h / 2).at([0, foot_h / 2, 0]))
    else:
        r = rng.uniform(0.015, 0.03)
        for a in np.pi / 4 + np.arange(4) * np.pi / 2:
            parts.add("base", Capsule([0, foot_h + r, 0], [reach * np.cos(a), r, reach * np.sin(a)], r))


def _panel_sides(parts: Parts, rng, seat: Seat):
    """Two panels, one under each side of the seat, from the floor to the seat; sometimes a
    rail between them at the back."""
    t = rng.uniform(0.02, 0.06)
    inset = rng.uniform(0.0, 0.05)
    depth = seat.depth * rng.uniform(0.7, 1.0)
    h = seat.bottom / 2 + 0.005
    arch = rng.random() < 0.5   # a cut-out arch under each panel
    for sx in (-1, 1):
        x = sx * (seat.width / 2 - inset - t / 2)
        panel = RoundBox(np.array([t / 2, h, depth / 2], F), t * 0.3).at([x, h, 0])
        if arch:
            panel = Subtract(panel, Cylinder(depth * 0.35, t, 0.0).at([x, 0, 0], rotation(roll=np.pi / 2)))
        parts.add("leg", panel)
    if rng.random() < 0.5:
        parts.add("stretcher", RoundBox(np.array([seat.width / 2 - inset, 0.04, t / 2], F), 0.008)
                  .at([0, seat.bottom * rng.uniform(0.3, 0.7), -depth / 2 + t]))


def _legs(parts: Parts, rng, seat: Seat, support: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """The classic legs (splayed half the time, three under some round seats), and stretchers
    under bar chairs and some others; the (top, foot) of each leg."""
    splay = rng.uniform(0.0, 0.25) if rng.random() < 0.5 else 0.0
    if support == "post_and_rail":
        splay = 0.0
    legs = chairs._legs(parts, rng, seat, splay, wide=support == "legs")
    if len(legs) == 4 and (seat.height > 0.55 or rng.random() < 0.4):
        chairs._stretchers(parts, rng, legs, rng.uniform(0.008, 0.016))
    return legs


@dataclass
class BackFrame:
    """Where a new back stands: from `base` (the seat's underside, at the back) along `up`
    (tilted back) for `total`, between two posts at +-x; its boards `thick`."""
    base: np.ndarray
    up: np.ndarray
    lean: float
    total: float
    x: float
    width: float
    post_r: float
    thick: float

    @property
    def top(self) -> np.ndarray:
        return self.along(self.total)

    @property
    def tilt(self) -> np.ndarray:
        return rotation(pitch=-self.lean)

    def along(self, s: float) -> np.ndarray:
        return self.base + self.up * s

    def posts(self) -> list:
        return [Capsule(self.base + [sx * self.x, 0, 0], self.top + [sx * self.x, 0, 0], self.post_r) for sx in (-1, 1)]


def _spindles(rng, f: BackFrame):
    """Spindles under a top rail between the posts, or under one rail bent from the seat's
    back left, up and over, to its back right."""
    bow = rng.random() < 0.5
    n = int(rng.integers(3, 10))
    xs = np.linspace(-f.x * 0.8, f.x * 0.8, n)
    if bow:
        a = np.linspace(0, np.pi, 16)
        rail = Tube(f.base + np.outer(f.x * np.cos(a), [1, 0, 0]) + np.outer(f.total * np.sin(a), f.up), f.post_r)
        heights = f.total * np.sqrt(np.clip(1 - (xs / f.x) ** 2, 0, 1))
        return Union([rail] + [Capsule(f.along(0) + [s, 0, 0], f.along(h) + [s, 0, 0], f.post_r * 0.5) for s, h in zip(xs, heights)])
    crest = Tube(curve(np.array([f.top + [-f.x, 0, 0], f.top + [0, rng.uniform(0, 0.05), -rng.uniform(0, 0.06)],
                                 f.top + [f.x, 0, 0]], F), 10), f.post_r * 1.2)
    return Union(f.posts() + [crest] + [Capsule(f.along(0) + [s, 0, 0], f.along(f.total) + [s, 0, 0], f.post_r * 0.5) for s in xs])


def _ladder(rng, f: BackFrame):
    n = int(rng.integers(2, 6))
    slat_h = rng.uniform(0.03, 0.08)
    ys = np.linspace(f.total * rng.uniform(0.3, 0.5), f.total - slat_h, n)
    slats = [RoundBox(np.array([f.x, slat_h / 2, f.thick / 2], F), f.thick * 0.4).at(f.along(y), f.tilt) for y in ys]
    finials = [Ellipsoid(np.array([f.post_r, f.post_r * 1.6, f.post_r], F) * 1.4).at(f.top + [sx * f.x, f.post_r, 0])
               for sx in (-1, 1)] if rng.random() < 0.5 else []
    return Union(f.posts() + slats + finials)


def _sling(rng, f: BackFrame):
    h = f.total * rng.uniform(0.3, 0.5)
    sheet = RoundBox(np.array([f.x, h / 2, 0.006], F), 0.004).at(f.along(f.total - h / 2 - f.post_r), f.tilt)
    return Union(f.posts() + [sheet])


def _pierced(rng, f: BackFrame):
    w, t = f.width / 2, rng.uniform(0.015, 0.04)
    corner = w * rng.uniform(0.1, 0.8)
    panel = Slab(w, f.total / 2, t / 2, corner, t * 0.4).at([0, 0, 0], rotation(pitch=np.pi / 2))
    hole_y = f.total * rng.uniform(0.1, 0.3)
    hole = (Ellipsoid(np.array([w * rng.uniform(0.3, 0.6), f.total * rng.uniform(0.06, 0.15), 0.2], F))
            if rng.random() < 0.5 else RoundBox(np.array([w * rng.uniform(0.3, 0.6), f.total * rng.uniform(0.04, 0.1), 0.2], F), 0.02))
    return Subtract(panel, hole.at([0, hole_y, 0])).at(f.along(f.total / 2), f.tilt)


def _fan(rng, f: BackFrame):
    """Slats side by side at the seat, spreading out towards the top, on a rail behind them."""
    n = int(rng.integers(4, 8))
    spread = rng.uniform(0.08, 0.3)
    length = f.total * rng.uniform(0.85, 1.1)
    slat_w = min(f.width / n * rng.uniform(0.5, 0.8), 0.1)
    slats = []
    for a, sx in zip(np.linspace(-spread, spread, n), np.linspace(-f.x * 0.6, f.x * 0.6, n)):
        R = f.tilt @ rotation(roll=-a)
        slats.append(RoundBox(np.array([slat_w / 2, length / 2, f.thick / 2], F), 0.005)
                     .at(f.along(0) + [sx, 0, 0] + R @ np.array([0, length / 2, 0], F), R))
    behind = np.array([0, 0, -(f.thick / 2 + f.post_r * 0.5)], F)   # against the slats' backs
    mid = f.along(f.total * 0.5) + behind
    return Union(slats + [Capsule(mid - [f.x, 0, 0], mid + [f.x, 0, 0], f.post_r)])


def _tub(rng, seat: Seat, f: BackFrame):
    """A tub shell round the seat: back and arms in one piece."""
    hx, hz = seat.width / 2 * rng.uniform(1.0, 1.15), seat.depth / 2 * rng.uniform(0.95, 1.1)
    ht = f.total * rng.uniform(0.8, 1.1)
    wall = rng.uniform(0.015, 0.04)
    centre = np.array([0, seat.bottom, 0], F)
    outer = Ellipsoid(np.array([hx, ht, hz], F)).at(centre)
    inner = Ellipsoid(np.array([hx - wall, ht - wall, hz - wall], F)).at(centre + [0, 0, wall * 0.5])
    # cut away what lies above a plane falling from over the shell's back to low at its front
    front_y, back_y = seat.height + ht * rng.uniform(-0.1, 0.3), seat.bottom + ht * rng.uniform(0.75, 1.15)
    normal = np.array([0, 2 * hz, back_y - front_y], F)   # up and forwards
    normal /= np.linalg.norm(normal)
    big = 2.0
    front_cut = RoundBox(np.full(3, big, F)).at(np.array([0, (front_y + back_y) / 2, 0], F) + normal * big,
                                               frame_from_axis(normal))
    below = RoundBox(np.array([hx * 2, ht, hz * 2], F), 0.0).at(centre - [0, ht - 0.005, 0])
    return Subtract(Subtract(Subtract(outer, inner), front_cut), below)


def _new_back(parts: Parts, rng, seat: Seat, kind: str, lean: float, height: float, leg_top: np.ndarray | None):
    """A new kind of back, tilted back by `lean`, `height` above the seat; `leg_top`: the top
    of the back right leg, which then runs on up as the right post (and its mirror the left)."""
    width = seat.width * rng.uniform(0.75, 1.0)
    post_r = rng.uniform(0.012, 0.024)
    rear = -seat.depth / 2 + 0.02
    if seat.kind == "round":   # inside the disc, where it is still 1.3 radii wide
        radius = min(seat.width, seat.depth) / 2
        rear, width = -0.75 * radius, min(width, 1.3 * radius)
    x, z = (width / 2 - post_r, rear) if leg_top is None else (abs(float(leg_top[0])), float(leg_top[2]))
    up = np.array([0, np.cos(lean), -np.sin(lean)], F)
    f = BackFrame(np.array([0, seat.bottom, z], F), up, lean, height + seat.thickness, x, width, post_r,
                  rng.uniform(0.012, 0.03))
    if kind == "shell":
        parts.add("back", _tub(rng, seat, f))
    else:
        parts.add("back", {"spindles": _spindles, "ladder": _ladder, "sling": _sling, "pierced": _pierced, "fan": _fan}[kind](rng, f))


def _new_arms(parts: Parts, rng, seat: Seat, kind: str):
    """Arms on the seat's sides (not round seats): a board on a post at the front, or a loop
    rising from the seat's back corner and falling to its front corner."""
    height = seat.height + rng.uniform(0.15, 0.28)
    r = rng.uniform(0.012, 0.024)
    x, z_front, z_back = seat.width / 2 - r, seat.depth / 2 - r - rng.uniform(0.0, 0.05), -seat.depth / 2 + r
    for sx in (-1, 1):
        if kind == "board":
            w, t = rng.uniform(0.05, 0.15), rng.uniform(0.015, 0.035)
            length = seat.depth * rng.uniform(0.8, 1.2)
            board = RoundBox(np.array([w / 2, t / 2, length / 2], F), t * 0.4).at(
                [sx * (x + w * rng.uniform(0.0, 0.4)), height, z_front + 0.04 - length / 2])
            post = Capsule([sx * x, seat.bottom, z_front], [sx * x, height, z_front], r)
            parts.add("arm", board, post, blend=0.01)
        else:
            out = rng.uniform(0.0, 0.05)
            path = np.array([[x, seat.height - 0.01, z_back], [x + out, height, z_back + 0.05], [x + out, height, z_front * 0.5],
                             [x + out * 0.5, height * 0.8 + seat.height * 0.2, z_front], [x, seat.height - 0.01, z_front]], F)
            parts.add("arm", Tube(curve(path * [sx, 1, 1], 18), r))


def build(seed: int) -> Shape:
    from . import shape_rng

    rng = shape_rng("chair", seed)
    support = _pick(rng, SUPPORTS, p=[0.2, 0.2, 0.15, 0.2, 0.25])
    seat = _seat(rng, support)
    lean = rng.uniform(0.0, 0.3) if support != "rocking" else rng.uniform(0.1, 0.35)
    back_height = rng.choice([rng.uniform(0.25, 0.45), rng.uniform(0.45, 0.7), rng.uniform(0.7, 1.0)], p=[0.25, 0.5, 0.25])
    back_kind = _pick(rng, NEW_BACKS) if rng.random() < PROBABILITY_NEW else _pick(rng, chairs.BACKS)
    if support == "legs" and seat.kind not in NEW_SEATS:
        back_kind = _pick(rng, NEW_BACKS)   # plain legs and a seat of old: the back has to be new
    if back_kind == "shell" and seat.kind not in ("round", "dish", "rounded_rect", "cushion"):
        back_kind = _pick(rng, ("spindles", "ladder", "pierced"))
    if support == "post_and_rail" and back_kind not in ("spindles", "ladder", "sling"):
        back_kind = _pick(rng, ("spindles", "ladder", "sling"))
    if seat.kind in ("round", "dish") and back_kind in ("slats", "rails", "frame"):
        back_kind = _pick(rng, ("panel", "rounded", "curved"))   # their posts would stand off the disc
    # arms stand on a straight side of the seat (the classic ones can stand off it)
    arm_kind = "none" if rng.random() < 0.5 or back_kind == "shell" or seat.kind in ("round", "dish") else _pick(rng, NEW_ARMS)
    family = support if support != "legs" else "four_legs"
    parts = Parts()
    parts.add("seat", _seat_node(rng, seat))
    seat_kind = seat.kind
    if seat.kind == "dish":   # legs go where a round seat's would, inside the ellipse, up to its middle
        seat = replace(seat, kind="round", thickness=seat.thickness / 2)
    leg_top = None
    if support == "rocking":
        _rockers(parts, rng, seat)
    elif support == "pedestal":
        _pedestal(parts, rng, seat)
    elif support == "panel_sides":
        _panel_sides(parts, rng, seat)
    else:
        legs = _legs(parts, rng, seat, support)
        if any(np.linalg.norm(foot[[0, 2]]) > np.linalg.norm(top[[0, 2]]) + 0.02 for top, foot in legs):
            family = "splayed_legs" if support == "legs" else family
        if support == "post_and_rail":
            leg_top = legs[-1][0]
    if back_kind in NEW_BACKS:
        _new_back(parts, rng, seat, back_kind, lean, float(back_height), leg_top)
    else:
        chairs._back(parts, rng, seat, back_kind, lean, float(back_height))
    if arm_kind != "none":
        _new_arms(parts, rng, seat, arm_kind)
    params = {"family": family, "seat": seat_kind, "back": back_kind, "arms": arm_kind, "varied": True,
              "seat_width": seat.width, "seat_depth": seat.depth, "seat_height": seat.height,
              "seat_thickness": seat.thickness, "back_lean": lean, "back_height": float(back_height)}
    return Shape("chair", seed, family, parts.parts, blend=0.006, params=params)
