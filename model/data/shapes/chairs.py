"""Procedural chairs: eight structural families, each with continuous parameters.

Raw units are metres; the seat's top is centred over the origin, +y up, the front
faces +z, the chair stands on y = 0. A chair is assembled from a seat, an optional back,
a support (legs, runners, a cantilever frame, an office base, a box, an X frame),
optional arms and stretchers; every piece is one labelled part.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .sdf import (F, Band, Capsule, Cylinder, Node, Parts, RoundBox, Shape, Slab, Torus, Tube, curve,
                  frame_from_axis, rotation)

# chairs with seeds in WIDE_SEEDS are drawn wider: the seat's height free of the family (bar
# chairs with backs, low lounge chairs), stools with backs, three legs under half the round
# seats, splayed legs on any legged chair, thicker cushions and backs, taller backs. Every
# other seed gives the chair it always gave, so the shipped table's rows and the
# held-out chairs (HELDOUT_SEED on) stay what they are. Seeds from WIDE_HELDOUT_SEED to the
# range's end are held out of every corpus (the wide chairs' test set).
WIDE_SEEDS = range(100_000, 200_000)
WIDE_HELDOUT_SEED = 190_000
# chairs with seeds in VARIED_SEEDS come from `chairs_varied`: new structures (rockers,
# pedestals, spindle and ladder backs, shells...) mixed with this module's pieces. Seeds from
# VARIED_HELDOUT_SEED to the range's end are held out of every corpus.
VARIED_SEEDS = range(200_000, 300_000)
VARIED_HELDOUT_SEED = 290_000
# chairs with seeds in LOUNGE_SEEDS come from `chairs_lounge`: seats and backs along one
# side-profile line (often low and reclined), hung on bent tubes or boards.
LOUNGE_SEEDS = range(300_000, 400_000)
LOUNGE_HELDOUT_SEED = 390_000

CLASSIC_FAMILIES = ("four_legs", "splayed_legs", "sled", "cantilever", "office", "box_base", "x_frame", "stool")
VARIED_FAMILIES = ("rocking", "pedestal", "panel_sides", "post_and_rail")   # only chairs_varied draws these
LOUNGE_FAMILIES = ("tube_frame", "crossed_frame", "stringer")   # only chairs_lounge draws these
FAMILIES = CLASSIC_FAMILIES + VARIED_FAMILIES + LOUNGE_FAMILIES
SEATS = ("board", "cushion", "round", "rounded_rect")
BACKS = ("panel", "slats", "rails", "frame", "rounded", "curved")
ARMS = ("none", "panel", "bar")

# local z -> world x: extrudes a Band drawn in the (z, y) side profile across the width
SIDE = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], F).T


def side_band(points, thickness: float, half_width: float, rounding: float = 0.0) -> Node:
    """A band drawn in the (z, y) side profile, extruded across the chair's width."""
    return Band(np.asarray(points, F), thickness, half_width, rounding).at([0, 0, 0], SIDE)


@dataclass
class Seat:
    kind: str
    width: float      # x
    depth: float      # z
    thickness: float
    height: float     # top of the seat above the floor
    rounding: float

    @property
    def bottom(self) -> float:
        return self.height - self.thickness

    def node(self) -> Node:
        hx, hz, hh = self.width / 2, self.depth / 2, self.thickness / 2
        corner = {"board": 0.01, "cushion": 0.05, "round": min(hx, hz), "rounded_rect": 0.35 * min(hx, hz)}[self.kind]
        if self.kind == "round":
            hx = hz = min(hx, hz) * 1.05
        return Slab(hx, hz, hh, corner, self.rounding).at([0, self.height - hh, 0])

    def corners(self, inset: float, three: bool = False) -> list[np.ndarray]:
        """Leg attachment points under the seat, front-left, front-right, back-left, back-right;
        `three`: three points 120 degrees apart instead (round seats only)."""
        if self.kind == "round":
            r = min(self.width, self.depth) / 2 - inset
            a = np.deg2rad([90, 210, 330] if three else [45, 135, -45, -135])
            return [np.array([r * np.cos(t), self.bottom, r * np.sin(t)], F) for t in a]
        x, z = self.width / 2 - inset, self.depth / 2 - inset
        return [np.array([sx * x, self.bottom, sz * z], F) for sz in (1, -1) for sx in (-1, 1)]


def _seat(rng, family: str, wide: bool = False) -> Seat:
    kind = rng.choice(SEATS, p=[0.3, 0.25, 0.15, 0.3])
    if family == "office":
        kind = rng.choice(["cushion", "rounded_rect"])
    if family == "box_base" and kind == "round":
        kind = "board"
    width = rng.uniform(0.40, 0.58)
    if family == "stool":  # stools sit on a small, often round top
        width = rng.uniform(0.28, 0.42)
        kind = rng.choice(["round", "round", "cushion", "rounded_rect", "board"])
    depth = width * rng.uniform(0.85, 1.15)
    thickness = {"board": rng.uniform(0.02, 0.045), "cushion": rng.uniform(0.07, 0.13)}.get(kind, rng.uniform(0.03, 0.08))
    height = rng.uniform(0.40, 0.50)
    if family == "stool" and rng.random() < 0.5:
        height = rng.uniform(0.60, 0.80)  # bar stool
    if wide:
        if family != "stool":   # a wider stool top reads as a table
            width = min(width * rng.uniform(0.9, 1.3), 0.72)
        depth = width * rng.uniform(0.75, 1.3)
        if kind == "cushion":
            thickness = rng.uniform(0.07, 0.2)
        if family not in ("office", "box_base", "cantilever"):
            height = rng.uniform(0.36, 0.82)
    return Seat(str(kind), width, depth, thickness, height, min(thickness * rng.uniform(0.2, 0.5), 0.03))


def _leg(a, b, r_top: float, r_bottom: float, square: bool) -> Node:
    """A leg from a (top) to b (floor): round legs taper, square legs are rounded boxes."""
    a, b = np.asarray(a, F), np.asarray(b, F)
    if not square:
        return Tube(np.stack([a, b]), np.array([r_top, r_bottom], F))
    axis = a - b
    length = float(np.linalg.norm(axis))
    return RoundBox(np.array([r_top, length / 2, r_top], F), r_top * 0.3).at((a + b) / 2, frame_from_axis(axis))


def _legs(parts: Parts, rng, seat: Seat, splay: float, wide: bool = False) -> list[tuple[np.ndarray, np.ndarray]]:
    """Four legs (wide: three under some round seats); returns (top, foot) of each for stretchers."""
    square = rng.random() < 0.45
    r = rng.uniform(0.014, 0.03)
    taper = rng.uniform(0.55, 1.0) if (splay > 0 or rng.random() < 0.4) else 1.0
    inset = r + rng.uniform(0.0, 0.05)
    three = wide and seat.kind == "round" and rng.random() < 0.5
    ends = []
    for top in seat.corners(inset, three):
        out = np.array([top[0], 0, top[2]], F)
        out[[0, 2]] *= 1.0 + splay
        foot = np.array([out[0], 0.0, out[2]], F)
        top = top + np.array([0, 0.01, 0], F)  # overlap into the seat
        parts.add("leg", _leg(top, foot + [0, r * taper, 0], r, r * taper, square))
        ends.append((top, foot))
    return ends


def _stretchers(parts: Parts, rng, legs, radius: float):
    """Rails between the legs: an H, a box, or front and back bars."""
    kind = rng.choice(["h", "box", "side"])
    height = rng.uniform(0.12, 0.25)

    def at_height(top, foot):
        t = (height - foot[1]) / (top[1] - foot[1])
        return foot + t * (top - foot)

    fl, fr, bl, br = [at_height(*e) for e in legs]
    pairs = {"h": [(fl, bl), (fr, br)], "box": [(fl, fr), (bl, br), (fl, bl), (fr, br)], "side": [(fl, bl), (fr, br)]}[kind]
    for a, b in pairs:
        parts.add("stretcher", Capsule(a, b, radius))
    if kind == "h":
        parts.add("stretcher", Capsule((fl + bl) / 2, (fr + br) / 2, radius))


def _back(parts: Parts, rng, seat: Seat, kind: str, lean: float, height: float, thickening: float = 1.0):
    """A back rising from the rear of the seat, tilted back by `lean` (radians); `thickening`
    scales its thickness."""
    width = seat.width * rng.uniform(0.8, 1.0)
    if seat.kind == "round":
        width = min(width, seat.width * 0.8)
    z0 = -seat.depth / 2 + 0.02
    if seat.kind == "round":
        z0 = -min(seat.width, seat.depth) / 2 * 0.85
    thick = rng.uniform(0.02, 0.06) * thickening
    base = np.array([0, seat.bottom, z0], F)
    up = np.array([0, np.cos(lean), -np.sin(lean)], F)
    tilt = rotation(pitch=-lean)
    mid = base + up * (height / 2 + (seat.height - seat.bottom) / 2)
    post_r = rng.uniform(0.012, 0.022)
    top = base + up * (height + seat.thickness)

    def panel(h, y_mid, w=width, t=thick, r=None):
        return RoundBox(np.array([w / 2, h / 2, t / 2], F), r if r is not None else t * 0.4).at(base + up * y_mid, tilt)

    posts = [Capsule(base + [sx * (width / 2 - post_r), 0, 0], top + [sx * (width / 2 - post_r), 0, 0], post_r)
             for sx in (-1, 1)]
    rail_h = rng.uniform(0.04, 0.12)
    total = height + seat.thickness
    if kind == "panel":
        parts.add("back", panel(total, total / 2))
    elif kind == "rounded":
        corner = width / 2 * rng.uniform(0.5, 1.0)
        slab = Slab(width / 2, total / 2, thick / 2, corner, thick * 0.4)
        # Slab extrudes along y; turn it to stand up, facing +z
        parts.add("back", slab.at(base + up * total / 2, tilt @ rotation(pitch=np.pi / 2)))
    elif kind == "curved":
        bend = rng.uniform(0.04, 0.12)
        arc = curve(np.array([[-width / 2, -bend], [0, 0], [width / 2, -bend]], F), 12)
        band = Band(arc, thick, total / 2, thick * 0.4)
        # band drawn in local xy (x across, y = depth offset), extruded along local z -> up
        to_up = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], F).T  # local z -> world y, local y -> world -z
        parts.add("back", band.at(base + up * total / 2 + [0, 0, bend * 0.5], tilt @ to_up))
    elif kind == "slats":
        n = int(rng.integers(2, 7))
        top_rail = panel(rail_h, total - rail_h / 2, width, thick)
        span = width - 4 * post_r
        slat_w = min(span / n * rng.uniform(0.3, 0.7), 0.08)
        bottom = rng.uniform(0.0, 0.08)
        h = total - rail_h - bottom
        slats = [RoundBox(np.array([slat_w / 2, h / 2 + 0.01, thick * 0.35], F), 0.004)
                 .at(base + up * (bottom + h / 2) + [(-span / 2 + span * (i + 0.5) / n), 0, 0], tilt) for i in range(n)]
        parts.add("back", *posts, top_rail, *slats)
    elif kind == "rails":
        n = int(rng.integers(2, 5))
        spacing = total * 0.65 / n
        rail = min(rail_h, spacing * rng.uniform(0.3, 0.6))  # leave real gaps between rails
        rails = [panel(rail, total * 0.35 + spacing * (i + 1) - rail / 2, width, thick * 0.8) for i in range(n)]
        parts.add("back", *posts, *rails)
    else:  # open frame: posts, top rail, bottom rail, nothing between
        parts.add("back", *posts, panel(rail_h, total - rail_h / 2), panel(rail_h * 0.6, total * 0.3))
    return mid


def _arms(parts: Parts, rng, seat: Seat, kind: str, back_lean: float):
    height = seat.height + rng.uniform(0.16, 0.26)
    x = seat.width / 2 + rng.uniform(-0.01, 0.04)
    length = seat.depth * rng.uniform(0.7, 1.0)
    z_front = seat.depth / 2 * rng.uniform(0.7, 1.0)
    t = rng.uniform(0.03, 0.07)       # panel thickness
    r = rng.uniform(0.012, 0.025)     # bar radius
    to_floor = rng.random() < 0.4     # panels that reach the floor
    for sx in (-1, 1):
        if kind == "panel":
            h = height - (0.01 if to_floor else seat.bottom)
            panel = RoundBox(np.array([t / 2, h / 2, length / 2], F), t * 0.4)
            parts.add("arm", panel.at([sx * (x + t / 2 - 0.01), height - h / 2, z_front - length / 2]))
        else:
            front = np.array([sx * x, height, z_front], F)
            back = np.array([sx * x, height + rng.uniform(-0.02, 0.04), z_front - length], F)
            post = Capsule([sx * x, seat.height - 0.01, z_front - 0.03], front + [0, 0, -0.03], r)
            parts.add("arm", Capsule(front, back, r * 1.3), post, blend=0.01)


def _office_base(parts: Parts, rng, seat: Seat):
    column_r = rng.uniform(0.025, 0.045)
    foot_h = rng.uniform(0.06, 0.1)
    parts.add("column", Cylinder(column_r, (seat.bottom - foot_h) / 2 + 0.01).at([0, (seat.bottom + foot_h) / 2, 0]))
    reach = rng.uniform(0.26, 0.34)
    wheels = rng.random() < 0.75
    wheel_r = rng.uniform(0.025, 0.035)
    arm_r = rng.uniform(0.015, 0.025)
    for i in range(5):
        a = 2 * np.pi * i / 5 + np.pi / 2
        d = np.array([np.cos(a), 0, np.sin(a)], F)
        end_y = 2 * wheel_r + arm_r if wheels else arm_r
        tip = d * reach + [0, end_y, 0]
        arm = Tube(np.stack([[0, foot_h, 0], tip]), np.array([arm_r * 1.5, arm_r], F))
        if wheels:
            wheel = Cylinder(wheel_r, wheel_r * 0.6, wheel_r * 0.3).at(d * reach + [0, wheel_r, 0], rotation(yaw=a) @ rotation(roll=np.pi / 2))
            parts.add("base", arm, wheel, Capsule(tip, tip - [0, end_y - 1.5 * wheel_r, 0], arm_r * 0.5), blend=0.005)
        else:
            parts.add("base", arm, Cylinder(arm_r * 1.2, arm_r * 0.5).at(d * reach + [0, arm_r * 0.5, 0]), blend=0.01)


def _sled(parts: Parts, rng, seat: Seat):
    r = rng.uniform(0.01, 0.02)
    x = seat.width / 2 * rng.uniform(0.8, 1.0)
    zf, zb = seat.depth / 2 * rng.uniform(0.7, 1.05), -seat.depth / 2 * rng.uniform(0.7, 1.05)
    y = seat.bottom + 0.005
    for sx in (-1, 1):
        bend = 0.04
        path = np.array([[sx * x, y, zf - bend], [sx * x, bend, zf], [sx * x, r, zf - bend], [sx * x, r, zb + bend],
                         [sx * x, bend, zb], [sx * x, y, zb + bend]], F)
        parts.add("runner", Tube(curve(path, 28), r))
    if rng.random() < 0.5:
        parts.add("stretcher", Capsule([-x, y - 0.02, zb + bend], [x, y - 0.02, zb + bend], r))


def _cantilever(parts: Parts, rng, seat: Seat, back_kind: str | None):
    """Either one S-shaped band forming back, seat and base (Panton), or two S-shaped tubes
    carrying a separate seat and back (Breuer)."""
    z_front, z_back = seat.depth / 2, -seat.depth / 2
    foot_z = z_back - rng.uniform(0.0, 0.12)
    lean = rng.uniform(0.05, 0.3)
    if rng.random() < 0.5:
        thick = rng.uniform(0.02, 0.035)
        hw = seat.width / 2
        back_h = rng.uniform(0.4, 0.6)
        # side profile in (z, y): back top -> seat rear -> seat front -> down and back to the floor
        top = [z_back - back_h * np.sin(lean), seat.height + back_h * np.cos(lean)]
        profile = {
            "back": curve(np.array([top, [z_back - 0.02, seat.height + back_h * 0.4], [z_back + 0.03, seat.height]], F), 10),
            "seat": curve(np.array([[z_back + 0.03, seat.height], [0, seat.height - 0.02], [z_front, seat.height - 0.05]], F), 10),
            "base": curve(np.array([[z_front, seat.height - 0.05], [z_front + 0.05, seat.height * 0.5],
                                    [z_front * 0.9, thick], [foot_z, thick * 0.5]], F), 14),
        }
        for label, pts in profile.items():
            parts.add(label, side_band(pts, thick, hw, thick * 0.45))
        return True
    r = rng.uniform(0.01, 0.016)
    x = seat.width / 2 * 0.9
    for sx in (-1, 1):
        path = np.array([[sx * x, seat.bottom - r, z_back + 0.05], [sx * x, seat.bottom - r, z_front - 0.02],
                         [sx * x, seat.bottom * 0.5, z_front + 0.02], [sx * x, r, z_front - 0.05], [sx * x, r, foot_z]], F)
        parts.add("runner", Tube(curve(path, 24), r))
    return False


def _x_frame(parts: Parts, rng, seat: Seat):
    r = rng.uniform(0.012, 0.02)
    x = seat.width / 2 + r
    spread = seat.depth / 2 * rng.uniform(0.9, 1.2)
    for sx in (-1, 1):
        parts.add("leg", Capsule([sx * x, seat.bottom, -seat.depth / 2 + 0.02], [sx * x, r, spread], r))
        parts.add("leg", Capsule([sx * x, seat.bottom, seat.depth / 2 - 0.02], [sx * x, r, -spread], r))
    if rng.random() < 0.7:
        parts.add("stretcher", Capsule([-x, r, spread], [x, r, spread], r))
        parts.add("stretcher", Capsule([-x, r, -spread], [x, r, -spread], r))


def build(seed: int) -> Shape:
    from . import shape_rng

    if seed in VARIED_SEEDS:
        from .chairs_varied import build as build_varied
        return build_varied(seed)
    if seed in LOUNGE_SEEDS:
        from .chairs_lounge import build as build_lounge
        return build_lounge(seed)
    rng = shape_rng("chair", seed)
    wide = seed in WIDE_SEEDS
    family = str(rng.choice(CLASSIC_FAMILIES, p=[0.2, 0.14, 0.1, 0.1, 0.13, 0.09, 0.08, 0.16]))
    seat = _seat(rng, family, wide)
    parts = Parts()
    back_kind = None if family == "stool" else str(rng.choice(BACKS))
    if family == "office" and back_kind in ("slats", "rails"):
        back_kind = "rounded"
    arm_kind = "none" if family in ("stool", "x_frame") else str(rng.choice(ARMS, p=[0.55, 0.2, 0.25]))
    if family == "box_base" and arm_kind == "bar":
        arm_kind = "panel"
    lean = rng.uniform(0.0, 0.35)
    back_height = rng.choice([rng.uniform(0.2, 0.35), rng.uniform(0.35, 0.55), rng.uniform(0.55, 0.8)], p=[0.25, 0.5, 0.25])
    thickening, splay = 1.0, 0.0
    if wide:   # drawn after everything the other seeds draw, so that those stay as they were
        if family == "stool" and rng.random() < 0.5:
            back_kind = str(rng.choice(BACKS))
        if rng.random() < 0.2:
            back_height = rng.uniform(0.8, 1.05)
        if back_kind in ("panel", "rounded", "curved") and rng.random() < 0.4:
            thickening = rng.uniform(1.5, 3.0)
        splay = rng.uniform(0.0, 0.2) if rng.random() < 0.5 else 0.0
    params = {"family": family, "seat": seat.kind, "back": back_kind, "arms": arm_kind,
              "seat_width": seat.width, "seat_depth": seat.depth, "seat_height": seat.height,
              "seat_thickness": seat.thickness, "back_lean": lean, "back_height": float(back_height)}
    if wide:
        params["wide"] = True

    whole_band = family == "cantilever" and _cantilever(parts, rng, seat, back_kind)
    if not whole_band:
        parts.add("seat", seat.node())
        if back_kind is not None:
            _back(parts, rng, seat, back_kind, lean, float(back_height), thickening)
    if family in ("four_legs", "splayed_legs", "stool"):
        splay = max(splay, rng.uniform(0.08, 0.3) if family == "splayed_legs" else (rng.uniform(0, 0.12) if family == "stool" else 0.0))
        legs = _legs(parts, rng, seat, splay, wide)
        tall = seat.height > 0.55
        if tall:  # bar stools get a foot ring
            ring_h = rng.uniform(0.2, 0.32)
            t = 1 - ring_h / seat.bottom
            ring_r = float(np.linalg.norm(legs[0][1][[0, 2]] * (1 - t) + legs[0][0][[0, 2]] * t))
            parts.add("stretcher", Torus(ring_r, 0.012).at([0, ring_h, 0]))
        elif rng.random() < 0.45 and len(legs) == 4:
            _stretchers(parts, rng, legs, rng.uniform(0.008, 0.015))
    elif family == "sled":
        _sled(parts, rng, seat)
    elif family == "office":
        _office_base(parts, rng, seat)
    elif family == "box_base":
        inset = rng.uniform(0.0, 0.04)
        h = seat.bottom / 2 + 0.005
        parts.add("base", Slab(seat.width / 2 - inset, seat.depth / 2 - inset, h,
                               0.02 if seat.kind != "round" else seat.width / 2, 0.01).at([0, h, 0]))
    elif family == "x_frame":
        _x_frame(parts, rng, seat)
    if arm_kind != "none" and not whole_band:
        _arms(parts, rng, seat, arm_kind, lean)
    return Shape("chair", seed, family, parts.parts, blend=0.006, params=params)
