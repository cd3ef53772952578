"""Procedural lamps: six structural families, each with continuous parameters.

Raw units are metres, +y up, the front (where a desk, reading or arc lamp throws its
light) faces +z, and every lamp is symmetric about x = 0. Standing lamps rest on y = 0;
pendants and chandeliers hang from a ceiling canopy at their top, their lowest point
near y = 0.

Families:
  floor       tall pole on a disc, square, domed or tripod base; drum, empire or bell
              shade, an up-lighting bowl (torchiere) or a gooseneck reading head
  arc         heavy base, a pole arching forward, a shade hanging from its end
  desk        small base, two or three arm segments (one rod, twin rods or flat bars)
              with hinge or ball joints, a cone, dome or can head aimed down and forward
  table       vase, ball, gourd, column or cone body, a short neck, a shade over a bulb
  pendant     ceiling canopy, one cord and shade, or a bar or disc canopy with 3-5 drops
  chandelier  canopy, rod, central column, 3-6 curved arms carrying candles or shades

Shades are open shells (`Lathe` of a profile curve) whose wall is 3.5 % of the lamp's
largest size, and rods (poles, cords, spokes) are 3.5 % across: once the longest side is
scaled to 1.8, two voxels of the 64^3 grid that reconstruction is judged on. Until corpus
version 5 they were 1.2 % and 1.5 %, under a voxel: a shade wall then fell between voxel
centres or not by chance, moving an exact lamp's surface out by 0.005 gave IoU 0.81 against
itself, and the decoder's lamps scored 0.61 against shades no 64^3 grid resolves.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import pick as _pick, shape_rng
from .sdf import (F, Capsule, Cylinder, Ellipsoid, Lathe, Node, Parts, RoundBox, Shape, Slab, Tube, Union, curve,
                  frame_from_axis, rotation)

FAMILIES = ("floor", "arc", "desk", "table", "pendant", "chandelier")

OPEN_SHADES = ("drum", "empire", "coolie", "bell")   # open at the top: hung on spokes from a hub


@dataclass
class Spokes(Node):
    """`n` straight rods of `radius` from a hub on the y axis at height `hub` out to a ring
    of radius `ring` at height `top`, at angles (k + 1/2) 2 pi / n from +z towards +x (a set
    mirror symmetric about x = 0): a shade's spider. Exact and cheap: the nearest rod is
    the one nearest in angle, so each point is measured to that one only."""
    n: int
    hub: float
    ring: float
    top: float
    radius: float

    def sdf(self, p):
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        step = 2 * np.pi / self.n
        k = np.floor(np.arctan2(x, z) / step).astype(int) % self.n
        angles = (np.arange(self.n) + 0.5) * step
        sin, cos = np.sin(angles).astype(F)[k], np.cos(angles).astype(F)[k]
        u, w = x * sin + z * cos, x * cos - z * sin     # along the nearest rod, and across it
        v = y - self.hub
        eu, ev = self.ring, self.top - self.hub
        t = np.clip((u * eu + v * ev) * (1.0 / (eu * eu + ev * ev)), 0.0, 1.0)
        u -= t * eu
        v -= t * ev
        return np.sqrt(u * u + v * v + w * w) - F(self.radius)

    def bounds(self):
        r = self.ring + self.radius
        return (np.array([-r, min(self.hub, self.top) - self.radius, -r], F),
                np.array([r, max(self.hub, self.top) + self.radius, r], F))


@dataclass
class Sizes:
    """Minimum sizes, from the lamp's largest dimension: two 64^3 voxels once normalized."""
    wall: float   # shade wall thickness
    rod: float    # radius of the thinnest rods (cords, spokes)

    @classmethod
    def of(cls, extent: float) -> "Sizes":
        return cls(0.035 * extent, 0.0175 * extent)


def _u(rng, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _around(angle: float, radius: float, y: float) -> np.ndarray:
    """Point at `radius` from the y axis, `angle` from +z towards +x, height y."""
    return np.array([radius * np.sin(angle), y, radius * np.cos(angle)], F)


def _symmetric_angles(n: int, staggered: bool) -> np.ndarray:
    """n evenly spaced angles about y whose set is mirror symmetric about x = 0."""
    return (np.arange(n) + (0.5 if staggered else 0.0)) * 2 * np.pi / n


def _rod_y(radius: float, y0: float, y1: float) -> Node:
    """A vertical cylinder on the y axis from height y0 to y1."""
    return Cylinder(radius, (y1 - y0) / 2).at([0, (y0 + y1) / 2, 0])


def _down_frame(direction) -> np.ndarray:
    """Rotation taking a shade's local -y (from its top towards its opening) onto `direction`."""
    return frame_from_axis(-np.asarray(direction, F))


# ---------------------------------------------------------------- shades and bulbs

def _shade_profile(kind: str, r: float, h: float, rng) -> np.ndarray:
    """Profile (K, 2) of a shade at most r wide (the opening's radius, but for a globe) with
    its opening at y = 0 and top at y = h, from the rim up. Closed kinds end on the axis."""
    if kind in ("drum", "empire", "coolie"):
        top = {"drum": _u(rng, 0.82, 1.0), "empire": _u(rng, 0.45, 0.68), "coolie": _u(rng, 0.14, 0.3)}[kind]
        return np.array([[r, 0], [r * top, h]], F)
    if kind == "bell":
        top = _u(rng, 0.4, 0.6)
        flare = _u(rng, 0.0, 0.12)
        control = [[r, 0], [r * (0.86 - flare), 0.18 * h], [r * (top + 0.08), 0.62 * h], [r * top, h]]
        return curve(np.array(control, F), 7)
    if kind == "dome":
        # a quarter ellipse, fuller (squarer) or flatter with `power`
        power = _u(rng, 0.6, 1.0)
        a = np.linspace(0, np.pi / 2, 8)
        return np.stack([r * np.cos(a) ** power, h * np.sin(a) ** power], -1).astype(F)
    if kind == "cone":
        top = _u(rng, 0.1, 0.25)
        return np.array([[r, 0], [r * top, h], [0, h]], F)
    if kind == "can":
        return np.array([[r, 0], [r * _u(rng, 0.85, 1.0), h], [0, h]], F)
    if kind == "globe":
        # a sphere of radius r with a round opening at the bottom (h is not used)
        c = r * np.sqrt(1 - _u(rng, 0.45, 0.7) ** 2)
        a = np.linspace(-np.arcsin(c / r), np.pi / 2, 9)
        return np.stack([r * np.cos(a), c + r * np.sin(a)], -1).astype(F)
    raise ValueError(kind)


@dataclass
class ShadeGeom:
    """A built shade: its node, profile and wall thickness."""
    node: Node            # in the shade's frame: opening centred at the origin, top up
    profile: np.ndarray   # (K, 2) radius and height, rim first
    wall: float

    @property
    def height(self) -> float:
        return float(self.profile[:, 1].max())

    def hanging_bulb(self, r: float, shape: str = "pear") -> Node:
        """A bulb of radius r hanging from the inside of the top, in the shade's frame. Its
        socket is long enough for the glass to hang clear of a narrow top (a glass that
        plugged the neck of a cone would seal off a void)."""
        open_part = self.profile[self.profile[:, 0] > 1e-6]
        order = np.argsort(open_part[:, 1])

        def inner(depth):  # inner radius of the wall this far below the top
            return np.interp(self.height - depth, open_part[order, 1], open_part[order, 0]) - self.wall

        neck = 0.0
        while neck < self.height * 0.6 and min(inner(neck + 0.7 * r), inner(neck + 1.9 * r) / 1.25) < r:
            neck += 0.25 * r
        return _bulb(r, False, shape, neck).at([0, self.height, 0])


def _shade(kind: str, r: float, h: float, sizes: Sizes, rng, hub_y: float | None = None) -> ShadeGeom:
    """A hollow shade. Open-topped kinds get three spokes from a hub on the axis at
    `hub_y` (default: the top) to the top rim, which is how they are carried."""
    profile = _shade_profile(kind, r, h, rng)
    top = profile[-1]
    nodes: list[Node] = [Lathe(profile, sizes.wall)]
    if kind in OPEN_SHADES:
        hub = float(top[1]) if hub_y is None else hub_y
        nodes.append(Spokes(3, hub, float(top[0]), float(top[1]), max(sizes.rod, sizes.wall * 0.6)))
    node = nodes[0] if len(nodes) == 1 else Union(nodes)
    return ShadeGeom(node, profile, sizes.wall)


def _bulb(r: float, up: bool, shape: str = "pear", neck: float = 0.0) -> Node:
    """A bulb with its socket end at the origin, growing along +y (up) or -y: a pear
    (ellipsoid on a neck), a globe or a candle flame. `neck` lengthens the socket."""
    s = 1.0 if up else -1.0
    if shape == "candle":
        return Union([Cylinder(r * 0.55, r * 0.6).at([0, s * r * 0.6, 0]),
                      Ellipsoid(np.array([r * 0.7, r * 1.6, r * 0.7], F)).at([0, s * r * 2.5, 0])], r * 0.3)
    radii = np.array([r, r * 1.15, r], F) if shape == "pear" else np.full(3, r, F)
    socket = r * 0.45 + neck / 2
    return Union([Cylinder(r * 0.45, socket).at([0, s * socket, 0]),
                  Ellipsoid(radii).at([0, s * (neck + r * 0.7 + radii[1]), 0])], r * 0.3)


# ---------------------------------------------------------------- bases

def _floor_base(parts: Parts, rng, kind: str, size: float) -> float:
    """A standing base centred on the y axis; returns the height of its top."""
    thick = _u(rng, 0.018, 0.05) * size / 1.6
    if kind == "disc":
        r = size * _u(rng, 0.09, 0.13)
        parts.add("lamp_base", Slab(r, r, thick / 2, r, thick * 0.4).at([0, thick / 2, 0]))
    elif kind == "square":
        a = size * _u(rng, 0.08, 0.12)
        parts.add("lamp_base", Slab(a, a, thick / 2, a * _u(rng, 0.05, 0.4), thick * 0.3).at([0, thick / 2, 0]))
    else:  # domed: a low solid of revolution
        r = size * _u(rng, 0.1, 0.14)
        rise = r * _u(rng, 0.15, 0.4)
        prof = np.concatenate([[[0, 0], [r, 0]], curve(np.array([[r, thick * 0.5], [r * 0.6, thick * 0.5 + rise * 0.8],
                                                                  [0, thick * 0.5 + rise]], F), 7)])
        parts.add("lamp_base", Lathe(prof))
        thick = thick * 0.5 + rise
    return thick


# ---------------------------------------------------------------- families

def _floor(parts: Parts, rng) -> dict:
    height = _u(rng, 1.4, 1.85)
    base_kind = _pick(rng, ["disc", "square", "domed", "tripod"], p=[0.35, 0.2, 0.2, 0.25])
    head = _pick(rng, ["drum", "empire", "bell", "torchiere", "reading"], p=[0.25, 0.25, 0.15, 0.15, 0.2])
    sizes = Sizes.of(height)
    pole_r = max(sizes.rod * 1.2, _u(rng, 0.01, 0.02))
    params = {"height": height, "base": base_kind, "head": head, "pole_radius": pole_r}

    if base_kind == "tripod":
        hub = height * _u(rng, 0.3, 0.6)
        spread = _u(rng, 0.2, 0.32)
        leg_r = max(sizes.rod * 1.2, _u(rng, 0.011, 0.018))
        legs = [Capsule([0, hub, 0], _around(a, spread, leg_r), leg_r) for a in _symmetric_angles(3, False) + np.pi]
        parts.add("lamp_base", *legs, Ellipsoid(np.full(3, leg_r * 2, F)).at([0, hub, 0]), blend=leg_r)
        pole_from = hub
        params |= {"tripod_hub": hub, "tripod_spread": spread}
    else:
        pole_from = _floor_base(parts, rng, base_kind, height) - 0.005

    if head in ("drum", "empire", "bell"):
        r = _u(rng, 0.16, 0.26)
        h = r * _u(rng, 0.9, 1.5) if head != "drum" else r * _u(rng, 0.7, 1.3)
        socket = h * _u(rng, 0.25, 0.5)
        shade = _shade(head, r, h, sizes, rng, hub_y=socket)
        y0 = height - shade.height
        parts.add("pole", _rod_y(pole_r, pole_from, y0 + socket))
        parts.add("shade", shade.node.at([0, y0, 0]))
        parts.add("bulb", _bulb(min(0.035, r * 0.3), True).at([0, y0 + socket, 0]))
        params |= {"shade_radius": r, "shade_height": h}
    elif head == "torchiere":
        r = _u(rng, 0.15, 0.24)
        depth = r * _u(rng, 0.35, 0.8)
        bowl = curve(np.array([[0, 0], [r * 0.35, depth * 0.12], [r * 0.75, depth * 0.5], [r, depth]], F), 7)
        y0 = height - depth
        parts.add("pole", _rod_y(pole_r, pole_from, y0 + sizes.wall))
        parts.add("shade", Lathe(bowl, sizes.wall * 1.2).at([0, y0, 0]))
        parts.add("bulb", _bulb(min(0.035, r * 0.25), True, "globe").at([0, y0, 0]))
        params |= {"shade_radius": r, "shade_height": depth}
    else:  # reading: a gooseneck bends the top of the pole forward over a small down-lighting head
        reach = _u(rng, 0.15, 0.35)
        rise = _u(rng, 0.05, 0.15)
        y_top = height - rise - 0.05
        parts.add("pole", _rod_y(pole_r, pole_from, y_top + pole_r))
        neck = curve(np.array([[0, y_top, 0], [0, y_top + rise, reach * 0.3], [0, y_top + rise * 0.8, reach * 0.8],
                               [0, y_top + rise * 0.3, reach]], F), 8)
        parts.add("lamp_arm", Tube(neck, pole_r * 0.8))
        aim = np.deg2rad(_u(rng, 55, 85))
        direction = np.array([0, -np.sin(aim), np.cos(aim)], F)
        r = _u(rng, 0.06, 0.1)
        shade = _shade(_pick(rng, ["cone", "dome", "can"]), r, r * _u(rng, 0.9, 1.6), sizes, rng)
        R = _down_frame(direction)
        place = neck[-1] - R @ np.array([0, shade.height, 0], F)
        parts.add("shade", shade.node.at(place, R))
        parts.add("bulb", shade.hanging_bulb(r * 0.4).at(place, R))
        params |= {"shade_radius": r, "neck_reach": reach, "aim_deg": float(np.rad2deg(aim))}
    return params


def _arc(parts: Parts, rng) -> dict:
    top = _u(rng, 1.7, 2.15)
    reach = _u(rng, 0.8, 1.6)
    end_y = _u(rng, 1.15, 1.6)
    sizes = Sizes.of(max(top, reach + 0.4))
    pole_r = max(sizes.rod * 1.2, _u(rng, 0.011, 0.02))
    base_kind = _pick(rng, ["disc", "block"])
    style = _pick(rng, ["bow", "bent"])
    if base_kind == "disc":
        r = _u(rng, 0.16, 0.24)
        thick = _u(rng, 0.03, 0.07)
        parts.add("lamp_base", Slab(r, r, thick / 2, r, thick * 0.3).at([0, thick / 2, 0]))
    else:  # a marble block, deeper than wide
        hx, hy, hz = _u(rng, 0.1, 0.16), _u(rng, 0.12, 0.25), _u(rng, 0.14, 0.22)
        parts.add("lamp_base", RoundBox(np.array([hx, hy, hz], F), 0.02).at([0, hy, 0]))
        thick = 2 * hy
    if style == "bow":
        control = [[0, thick - 0.01, 0], [0, top * 0.55, -0.02 * reach], [0, top * 0.92, 0.2 * reach],
                   [0, top, 0.55 * reach], [0, (top + end_y) / 2 + 0.05, 0.9 * reach], [0, end_y, reach]]
    else:  # bent: straight up, a straight diagonal forward, a short drop
        knee = top * _u(rng, 0.55, 0.8)
        control = [[0, thick - 0.01, 0], [0, knee, 0], [0, top, reach * 0.85], [0, end_y, reach]]
    path = curve(np.array(control, F), 12) if style == "bow" else np.array(control, F)
    parts.add("pole", Tube(path, pole_r))
    kind = _pick(rng, ["dome", "cone", "drum", "globe"], p=[0.45, 0.25, 0.2, 0.1])
    r = _u(rng, 0.16, 0.25) if kind != "globe" else _u(rng, 0.12, 0.2)
    shade = _shade(kind, r, r * _u(rng, 0.5, 0.9) if kind != "drum" else r * _u(rng, 0.6, 1.0), sizes, rng)
    place = np.array([0, end_y - shade.height, reach], F)
    parts.add("shade", shade.node.at(place))
    parts.add("bulb", shade.hanging_bulb(min(0.04, r * 0.3)).at(place))
    return {"base": base_kind, "arc": style, "top": top, "reach": reach, "end_height": end_y, "shade": kind,
            "shade_radius": r, "pole_radius": pole_r}


def _desk(parts: Parts, rng) -> dict:
    n_seg = int(rng.choice([2, 3], p=[0.6, 0.4]))
    arm_style = _pick(rng, ["single", "twin", "bar"])
    joint_style = _pick(rng, ["hinge", "ball"])
    lengths = [_u(rng, 0.24, 0.4), _u(rng, 0.22, 0.38)] + ([_u(rng, 0.06, 0.12)] if n_seg == 3 else [])
    sizes = Sizes.of(sum(lengths[:2]) * 0.9)
    arm_r = max(sizes.rod * 1.1, _u(rng, 0.006, 0.012))
    gap = _u(rng, 0.012, 0.022)  # half distance between twin rods
    joint_r = arm_r * _u(rng, 1.5, 2.2) if arm_style != "twin" else arm_r * 1.6

    base_r = _u(rng, 0.07, 0.11)
    base_t = _u(rng, 0.015, 0.04)
    square = rng.random() < 0.35
    # joint positions in the yz plane: up from the base (tilted), then forward, then a short drop
    lean = np.deg2rad(_u(rng, -30, 15))            # first segment, from vertical (+: forward)
    aim = np.deg2rad(_u(rng, 45, 90))              # head axis, below horizontal
    shade_kind = _pick(rng, ["cone", "dome", "can"])
    shade_r = _u(rng, 0.045, 0.08)
    shade_h = shade_r * (_u(rng, 0.9, 1.7) if shade_kind != "dome" else _u(rng, 0.6, 1.0))
    j0 = np.array([0, base_t + joint_r * 0.8, -base_r * _u(rng, 0.0, 0.5)], F)
    riser = _rod_y(base_r * 0.3, base_t - 0.005, j0[1]).at([0, 0, j0[2]])
    parts.add("lamp_base", Slab(base_r, base_r, base_t / 2, base_r * (0.15 if square else 1.0), base_t * 0.4)
              .at([0, base_t / 2, 0]), riser)
    j1 = j0 + lengths[0] * np.array([0, np.cos(lean), np.sin(lean)], F)
    # lowest allowed end joint: the head must clear the desk
    clear = 0.02 + shade_h * np.sin(aim) + shade_r * np.cos(aim) + (lengths[2] if n_seg == 3 else 0.0)
    lift_min = np.arcsin(np.clip((clear - j1[1]) / lengths[1], -1, 1))
    lift = max(np.deg2rad(_u(rng, -25, 40)), lift_min)
    joints = [j0, j1, j1 + lengths[1] * np.array([0, np.sin(lift), np.cos(lift)], F)]
    direction = np.array([0, -np.sin(aim), np.cos(aim)], F)
    if n_seg == 3:
        neck = np.deg2rad(_u(rng, 30, 90))
        joints.append(joints[-1] + lengths[2] * np.array([0, -np.sin(neck), np.cos(neck)], F))

    for a, b in zip(joints[:-1], joints[1:]):
        axis = b - a
        if arm_style == "single":
            parts.add("lamp_arm", Capsule(a, b, arm_r))
        elif arm_style == "twin":
            parts.add("lamp_arm", *[Capsule(a + [sx * gap, 0, 0], b + [sx * gap, 0, 0], arm_r) for sx in (-1, 1)])
        else:
            bar = RoundBox(np.array([arm_r * 1.8, float(np.linalg.norm(axis)) / 2, arm_r], F), arm_r * 0.5)
            parts.add("lamp_arm", bar.at((a + b) / 2, frame_from_axis(axis)))
    width = (gap + arm_r * 1.5) if arm_style == "twin" else arm_r * 2.2
    for j in joints[:-1]:
        if joint_style == "hinge":
            parts.add("joint", Cylinder(joint_r, width).at(j, rotation(roll=np.pi / 2)))
        else:
            parts.add("joint", Ellipsoid(np.array([width, joint_r, joint_r], F) * 1.1).at(j))
    # the head hangs from the last joint by its top
    shade = _shade(shade_kind, shade_r, shade_h, sizes, rng)
    R = _down_frame(direction)
    end = joints[-1]
    parts.add("joint", Ellipsoid(np.full(3, joint_r * 1.1, F)).at(end))
    place = end + direction * joint_r * 0.9 - R @ np.array([0, shade.height, 0], F)
    parts.add("shade", shade.node.at(place, R))
    parts.add("bulb", shade.hanging_bulb(shade_r * 0.4).at(place, R))
    return {"segments": n_seg, "arm": arm_style, "joint": joint_style, "lengths": [float(x) for x in lengths],
            "lean_deg": float(np.rad2deg(lean)), "lift_deg": float(np.rad2deg(lift)), "aim_deg": float(np.rad2deg(aim)),
            "shade": shade_kind, "shade_radius": shade_r, "shade_height": shade_h, "arm_radius": arm_r}


def _table_body(parts: Parts, rng, kind: str, hb: float, rb: float) -> None:
    """The body standing on the table, from y = 0 to hb, widest radius about rb."""
    if kind == "vase":
        belly = _u(rng, 0.35, 0.65)
        neck = _u(rng, 0.25, 0.5)
        foot = _u(rng, 0.45, 0.8)
        control = [[rb * foot, 0], [rb, hb * belly], [rb * (neck + 0.15), hb * 0.85], [rb * neck, hb]]
        side = curve(np.array(control, F), 9)
        parts.add("lamp_base", Lathe(np.concatenate([[[0, 0]], side, [[0, hb]]])))
    elif kind == "ball":
        foot_h = hb * _u(rng, 0.04, 0.12)
        r = (hb - foot_h * 0.5) / 2   # the ball sinks into its foot
        parts.add("lamp_base", Ellipsoid(np.full(3, r, F)).at([0, hb - r, 0]),
                  Cylinder(r * _u(rng, 0.6, 0.9), foot_h / 2 + 0.005, 0.004).at([0, foot_h / 2 + 0.005, 0]), blend=0.02)
    elif kind == "gourd":
        k = _u(rng, 0.5, 0.8)                   # upper bulge relative to the lower
        r1 = hb / (1.8 + 1.7 * k)               # the bulges overlap by 0.3 of the upper radius
        r2 = r1 * k
        parts.add("lamp_base", Ellipsoid(np.array([r1, r1 * 0.9, r1], F)).at([0, r1 * 0.9, 0]),
                  Ellipsoid(np.full(3, r2, F)).at([0, hb - r2, 0]), blend=r2 * 0.6)
    elif kind == "column":
        plinth = _u(rng, 0.015, 0.03)
        w = rb * _u(rng, 0.35, 0.6)
        post = (RoundBox(np.array([w, hb / 2, w], F), w * 0.2) if rng.random() < 0.5
                else Cylinder(w, hb / 2, w * 0.1)).at([0, hb / 2, 0])
        slab = Slab(rb, rb, plinth / 2, rb * _u(rng, 0.2, 1.0), plinth * 0.3)
        parts.add("lamp_base", post, slab.at([0, plinth / 2, 0]))
    else:  # cone: a tapered solid, wide at the foot
        top = _u(rng, 0.2, 0.5)
        parts.add("lamp_base", Lathe(np.array([[0, 0], [rb, 0], [rb, 0.01], [rb * top, hb], [0, hb]], F)))


def _table(parts: Parts, rng) -> dict:
    body = _pick(rng, ["vase", "ball", "gourd", "column", "cone"])
    shade_kind = _pick(rng, ["drum", "empire", "bell", "coolie", "dome"], p=[0.28, 0.28, 0.16, 0.12, 0.16])
    hb = _u(rng, 0.2, 0.42)
    rb = min(hb * _u(rng, 0.25, 0.42), 0.14)
    neck_h = _u(rng, 0.06, 0.2) if shade_kind != "dome" else _u(rng, 0.12, 0.3)
    r = max(rb * 1.4, _u(rng, 0.12, 0.2))
    h = {"coolie": r * _u(rng, 0.4, 0.65), "dome": r * _u(rng, 0.45, 0.75)}.get(shade_kind, r * _u(rng, 0.75, 1.1))
    sizes = Sizes.of(max(hb + neck_h + h, 2 * r))
    neck_r = max(sizes.rod * 1.2, _u(rng, 0.008, 0.016))
    _table_body(parts, rng, body, hb, rb)

    socket = hb + neck_h
    if shade_kind == "dome":
        # mushroom lamp: the stem carries the dome at its crown, the bulb hangs inside
        shade = _shade("dome", r, h, sizes, rng)
        y0 = socket - shade.height
        parts.add("pole", _rod_y(neck_r, hb - 0.01, socket))
        parts.add("shade", shade.node.at([0, y0, 0]))
        parts.add("bulb", shade.hanging_bulb(min(0.03, r * 0.25), "globe").at([0, y0, 0]))
    else:
        inside = h * _u(rng, 0.2, 0.45)          # socket height above the shade's rim
        y0 = max(socket - inside, hb + 0.01)
        shade = _shade(shade_kind, r, h, sizes, rng, hub_y=socket - y0)
        parts.add("pole", _rod_y(neck_r, hb - 0.01, socket))
        parts.add("shade", shade.node.at([0, y0, 0]))
        parts.add("bulb", _bulb(min(0.03, r * 0.25), True).at([0, socket, 0]))
    return {"body": body, "body_height": hb, "body_radius": rb, "neck_height": neck_h, "shade": shade_kind,
            "shade_radius": r, "shade_height": h}


def _drop(parts: Parts, anchor: np.ndarray, end: np.ndarray, shade: ShadeGeom, bulb: Node, sizes: Sizes) -> None:
    """A cord from `anchor` (on the canopy) to `end`, a shade and its bulb (both in the
    shade's frame) hanging from its end."""
    place = end - [0, shade.height - sizes.wall * 0.5, 0]
    parts.add("cord", Capsule(anchor + [0, 0.005, 0], end, sizes.rod))
    parts.add("shade", shade.node.at(place))
    parts.add("bulb", bulb.at(place))


def _bulb_shape(kind: str) -> str:
    return "globe" if kind == "globe" else "pear"


def _pendant(parts: Parts, rng) -> dict:
    layout = _pick(rng, ["single", "bar", "disc"], p=[0.55, 0.25, 0.2])
    kind = _pick(rng, ["dome", "cone", "globe", "drum", "bell", "can"], p=[0.25, 0.15, 0.15, 0.15, 0.15, 0.15])
    canopy_t = _u(rng, 0.02, 0.05)
    if layout == "single":
        r = _u(rng, 0.1, 0.28) if kind != "globe" else _u(rng, 0.1, 0.2)
        h = r * (_u(rng, 0.5, 0.9) if kind in ("dome", "cone") else _u(rng, 0.6, 1.2))
        length = _u(rng, 0.25, 1.0)
        sizes = Sizes.of(max(length + 2 * r + canopy_t, 2 * r))
        shade = _shade(kind, r, h, sizes, rng)
        top = np.array([0, length + shade.height, 0], F)
        canopy_r = _u(rng, 0.05, 0.08)
        parts.add("canopy", Cylinder(canopy_r, canopy_t / 2, canopy_t * 0.3).at(top + [0, canopy_t / 2, 0]))
        bulb = shade.hanging_bulb(min(0.035, r * 0.35), _bulb_shape(kind))
        _drop(parts, top, top - [0, length, 0], shade, bulb, sizes)
        return {"layout": layout, "shade": kind, "shade_radius": r, "shade_height": h, "cord_length": length}

    n = int(rng.integers(3, 6 if layout == "bar" else 5))   # five shades in a ring: too much surface to mesh fast
    r = _u(rng, 0.07, 0.14)
    h = r * _u(rng, 0.6, 1.1)
    base_len = _u(rng, 0.25, 0.7)
    stagger = _u(rng, 0.0, 0.5) if rng.random() < 0.6 else 0.0   # varied drop lengths, mirror symmetric
    if layout == "bar":
        spacing = r * 2 * _u(rng, 1.15, 1.8)
        xs = (np.arange(n) - (n - 1) / 2) * spacing
        points = anchors = [np.array([x, 0, 0], F) for x in xs]
        span = max(abs(x) for x in xs) + r
        canopy = Slab(span + 0.03, _u(rng, 0.04, 0.07), canopy_t / 2, 0.03, canopy_t * 0.3)
        ranks = np.abs(xs) / max(abs(xs).max(), 1e-6)
    else:
        # a round canopy, the cords splaying out from it to a wider ring of shades
        ring = r * _u(rng, 1.3, 2.0) / np.sin(np.pi / n)
        canopy_r = min(_u(rng, 0.07, 0.14), ring)
        points = [_around(a, ring, 0) for a in _symmetric_angles(n, False)]
        anchors = [_around(a, canopy_r * 0.6, 0) for a in _symmetric_angles(n, False)]
        span = ring + r
        canopy = Cylinder(canopy_r, canopy_t / 2, canopy_t * 0.3)
        ranks = np.array([abs(np.cos(a / 2)) for a in _symmetric_angles(n, False)])
    lengths = base_len * (1 + stagger * (ranks - 0.5))
    sizes = Sizes.of(max(float(lengths.max()) + 2 * r + canopy_t, 2 * span))
    shade = _shade(kind, r, h, sizes, rng)
    bulb = shade.hanging_bulb(min(0.035, r * 0.35), _bulb_shape(kind))
    top_y = float(lengths.max()) + shade.height
    parts.add("canopy", canopy.at([0, top_y + canopy_t / 2, 0]))
    for anchor, p, length in zip(anchors, points, lengths):
        _drop(parts, anchor + [0, top_y, 0], p + [0, top_y - length, 0], shade, bulb, sizes)
    return {"layout": layout, "shade": kind, "drops": n, "shade_radius": r, "shade_height": h,
            "cord_length": base_len, "stagger": stagger}


def _chandelier(parts: Parts, rng) -> dict:
    n = int(rng.integers(3, 7))
    ends = _pick(rng, ["candle", "shade_up", "shade_down"])
    reach = _u(rng, 0.22, 0.42)
    rod = _u(rng, 0.15, 0.5)
    body_h = _u(rng, 0.2, 0.4)
    body_r = _u(rng, 0.03, 0.06)
    arm_y = body_h * _u(rng, 0.25, 0.55)       # arms leave the body this high above its foot
    total = rod + body_h + 0.2
    sizes = Sizes.of(max(total, 2 * reach + 0.2))
    arm_r = max(sizes.rod * 1.2, _u(rng, 0.007, 0.012))
    canopy_t = _u(rng, 0.02, 0.04)
    foot = 0.08
    top = foot + body_h + rod
    parts.add("canopy", Cylinder(_u(rng, 0.05, 0.09), canopy_t / 2, canopy_t * 0.3).at([0, top + canopy_t / 2, 0]))
    parts.add("cord", _rod_y(max(sizes.rod, arm_r * 0.8), top - rod - 0.01, top))
    # central column: a turned profile (heights increasing, so it never folds), widest at
    # the knop where the arms meet it, ending in a finial below
    knop = foot + arm_y
    top_y = foot + body_h
    column = curve(np.array([[0.001, foot - 0.04], [body_r * 0.6, foot], [body_r * 1.6, knop],
                             [body_r * 0.7, knop + 0.4 * (top_y - knop)], [body_r, knop + 0.8 * (top_y - knop)],
                             [body_r * 0.6, top_y], [0.001, top_y + 0.01]], F), 10)
    parts.add("pole", Lathe(np.concatenate([[[0, foot - 0.04]], column, [[0, top_y + 0.01]]])))

    up = ends != "shade_down"
    drop = _u(rng, 0.02, 0.1)
    rise = _u(rng, 0.05, 0.15) if up else -_u(rng, 0.02, 0.08)
    with_bulbs = 3 + 3 * n <= 16   # canopy, rod and column, then arm, shade and bulb each: 16 parts at most
    kind = _pick(rng, ["drum", "empire", "bell"]) if ends == "shade_up" else _pick(rng, ["dome", "bell", "cone"])
    r = _u(rng, 0.045, 0.08)
    h = r * _u(rng, 0.9, 1.3)
    inside = h * 0.3   # an upright shade's spokes meet the top of its cup this far above the rim
    shade = _shade(kind, r, h, sizes, rng, hub_y=inside if up else None)
    for a in _symmetric_angles(n, rng.random() < 0.5):
        # an S-curve in the arm's vertical plane: out from the knop, dipping, up (or down) to its cup
        path = curve(np.array([_around(a, body_r, knop), _around(a, reach * 0.45, knop - drop),
                               _around(a, reach * 0.9, knop - drop * 0.5), _around(a, reach, knop + rise)], F), 6)
        cup = path[-1]
        cup_h = 0.03 if up else 0.0
        nodes = [Tube(path, arm_r)]
        if up:
            nodes.append(Cylinder(arm_r * 2.2, cup_h / 2, 0.003).at(cup + [0, cup_h / 2, 0]))
        parts.add("lamp_arm", *nodes)
        if ends == "candle":
            parts.add("bulb", _bulb(r * 0.3, True, "candle").at(cup + [0, cup_h, 0]))
            continue
        if up:
            parts.add("shade", shade.node.at(cup + [0, cup_h - inside, 0]))
            if with_bulbs:
                parts.add("bulb", _bulb(min(r * 0.35, 0.03), True).at(cup + [0, cup_h, 0]))
        else:
            place = cup - [0, shade.height - sizes.wall * 0.5, 0]
            parts.add("shade", shade.node.at(place))
            if with_bulbs:
                parts.add("bulb", shade.hanging_bulb(min(r * 0.35, 0.03)).at(place))
    return {"arms": n, "ends": ends, "reach": reach, "rod_length": rod, "body_height": body_h, "body_radius": body_r,
            "shade": kind if ends != "candle" else "none", "shade_radius": r, "arm_radius": arm_r}


_BUILDERS = {"floor": _floor, "arc": _arc, "desk": _desk, "table": _table, "pendant": _pendant,
             "chandelier": _chandelier}


def build(seed: int) -> Shape:
    """The lamp of this seed, in raw units (see the module docstring)."""
    rng = shape_rng("lamp", seed)
    family = _pick(rng, FAMILIES, p=[0.2, 0.12, 0.2, 0.2, 0.16, 0.12])
    parts = Parts()
    params = {"family": family} | _BUILDERS[family](parts, rng)
    return Shape("lamp", seed, family, parts.parts, blend=0.008, params=params)
