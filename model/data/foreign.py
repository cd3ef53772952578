"""Chairs the generator does not make: nineteen designs modelled by hand, one shape each.

The sketch network learns from the generator's chairs (`shapes.chairs`). The issue also
scores it on line drawings of chairs from elsewhere, kept out of the repo. These designs
stand in for them in `sens eval foreign`. They came in three rounds (`ROUNDS`), each of kinds
the generator did not draw at the time:

- session 48: a rocking chair, a tulip chair, a Windsor chair, a ladder-back, a club
  armchair, a director's chair, a three-legged stool, a bar chair with a footrest, an
  Adirondack chair, an egg chair and a monobloc (kinds like theirs came with
  `shapes/chairs_varied.py`);
- session 49: a butterfly chair, a Barcelona-style chair, a Wassily-style chair, a shell on a
  braced wire base (kinds like the first three came with `shapes/chairs_lounge.py`);
- session 50: an armchair on cabriole legs, a chaise longue, a papasan, a wingback.

None is a generator family, and nothing of them is in any corpus or training run. Raw units
are metres in the generator's frame (+y up, the front towards +z, standing on y = 0);
`foreign_chairs` normalizes them as `generate` does. Each piece is a labelled part with the
generator's labels, so the shapes mesh, render and sketch like the corpus's.
"""
from __future__ import annotations

import numpy as np

from .shapes.chairs import side_band
from .shapes.sdf import (F, Band, Capsule, Cone, Cylinder, Ellipsoid, Parts, RoundBox, Shape, Slab, Subtract,
                         Torus, Tube, Union, curve, rotation)


def _box(half, at, radius: float = 0.008, R=None):
    return RoundBox(np.array(half, F), radius).at(at, R)


def _disc(radius: float, half_height: float, y: float, rounding: float = 0.005):
    return Slab(radius, radius, half_height, radius, rounding).at([0, y, 0])


def _tapered(a, b, r_top: float, r_bottom: float):
    return Tube(np.array([a, b], F), np.array([r_top, r_bottom], F))


def _shell(outer, inner, *cuts):
    """The wall between two nested solids, with pieces cut away."""
    node = Subtract(outer, inner)
    for cut in cuts:
        node = Subtract(node, cut)
    return node


def _four_legs(parts: Parts, top_y: float, x: float, z: float, splay: float = 0.0, r=(0.018, 0.014)):
    """Legs from under the seat corners to the floor, front-left, front-right, back-left, back-right."""
    for sz in (1, -1):
        for sx in (-1, 1):
            parts.add("leg", _tapered([sx * x, top_y, sz * z], [sx * (x + splay), 0.0, sz * (z + splay)], *r))


def rocking_chair() -> Parts:
    p = Parts()
    w, d, h = 0.50, 0.46, 0.45
    p.add("seat", _box([w / 2, 0.018, d / 2], [0, h - 0.018, 0]))
    x = w / 2 - 0.03
    rocker = lambda z: 0.025 + 0.55 * z ** 2   # the rocker's centre line under each side, by z
    for sz in (1, -1):
        for sx in (-1, 1):
            z = sz * (d / 2 - 0.04)
            p.add("leg", Capsule([sx * x, h - 0.03, z], [sx * x, rocker(z), z], 0.016))
    zs = np.linspace(-0.48, 0.42, 12)
    for sx in (-1, 1):
        p.add("runner", Tube(np.stack([np.full_like(zs, sx * x), rocker(zs), zs], -1), 0.014))
    lean = np.array([0, 0.94, -0.34], F)
    base = np.array([0, h, -d / 2 + 0.04], F)
    top = base + lean * 0.62
    posts = [Capsule(base + [sx * x, 0, 0], top + [sx * x, 0, 0], 0.018) for sx in (-1, 1)]
    rail = Tube(curve(np.array([top + [-x, 0, 0], top + [0, 0.05, -0.02], top + [x, 0, 0]], F), 12), 0.02)
    spindles = [Capsule(base + [sx, 0, 0], top + [sx, 0.03, 0], 0.008) for sx in np.linspace(-x + 0.07, x - 0.07, 5)]
    p.add("back", Union([*posts, rail, *spindles]))
    for sx in (-1, 1):
        p.add("arm", Union([Capsule([sx * x, h + 0.22, 0.2], [sx * x, h + 0.24, -0.15], 0.02),
                            Capsule([sx * x, h, 0.19], [sx * x, h + 0.22, 0.2], 0.014)]))
    return p


def tulip_chair() -> Parts:
    p = Parts()
    p.add("base", _disc(0.26, 0.012, 0.012, 0.008))
    p.add("column", Cone(0.07, 0.035, 0.19).at([0, 0.21, 0]))
    p.add("seat", Ellipsoid(np.array([0.25, 0.05, 0.24], F)).at([0, 0.44, 0.02]))
    # a tub: a shell, open at the front above the arms, which fall towards the seat's front
    outer = Ellipsoid(np.array([0.29, 0.28, 0.28], F)).at([0, 0.5, 0])
    inner = Ellipsoid(np.array([0.265, 0.26, 0.255], F)).at([0, 0.515, 0.01])
    cut_front = _box([0.4, 0.3, 0.3], [0, 0.78, 0.24], 0.0, rotation(pitch=0.5))
    cut_low = _box([0.4, 0.2, 0.4], [0, 0.25, 0], 0.0)
    p.add("back", _shell(outer, inner, cut_front, cut_low))
    return p


def windsor_chair() -> Parts:
    p = Parts()
    h = 0.45
    p.add("seat", Slab(0.23, 0.21, 0.022, 0.1, 0.012).at([0, h - 0.022, 0]))
    _four_legs(p, h - 0.04, 0.15, 0.12, splay=0.07, r=(0.02, 0.013))
    y = 0.16
    for sx in (-1, 1):
        p.add("stretcher", Capsule([sx * 0.19, y, 0.16], [sx * 0.19, y, -0.16], 0.011))
    p.add("stretcher", Capsule([-0.19, y, 0], [0.19, y, 0], 0.011))
    angles = np.linspace(0, np.pi, 15)
    lean = 0.08
    bow = np.stack([0.2 * np.cos(angles), h + 0.5 * np.sin(angles), -0.16 - lean * np.sin(angles)], -1)
    spindles = [Capsule([x, h, -0.15], [x, h + 0.5 * np.sqrt(max(1 - (x / 0.2) ** 2, 0)) - 0.01,
                                        -0.16 - lean * np.sqrt(max(1 - (x / 0.2) ** 2, 0))], 0.007)
                for x in np.linspace(-0.13, 0.13, 7)]
    p.add("back", Union([Tube(bow, 0.016), *spindles]))
    return p


def ladder_back() -> Parts:
    p = Parts()
    w, d, h = 0.46, 0.42, 0.46
    p.add("seat", _box([w / 2, 0.02, d / 2], [0, h - 0.02, 0], 0.01))
    x, z = w / 2 - 0.02, d / 2 - 0.02
    for sx in (-1, 1):
        p.add("leg", Cylinder(0.018, (h - 0.02) / 2).at([sx * x, (h - 0.02) / 2, z]))
    for sx in (-1, 1):
        p.add("leg", Cylinder(0.018, (h - 0.02) / 2).at([sx * x, (h - 0.02) / 2, -z]))
    top = 1.12
    posts = [Capsule([sx * x, h, -z], [sx * x, top, -z - 0.05], 0.018) for sx in (-1, 1)]
    finials = [Ellipsoid(np.array([0.026, 0.035, 0.026], F)).at([sx * x, top + 0.04, -z - 0.052]) for sx in (-1, 1)]
    slats = [_box([x, 0.03, 0.008], [0, y, -z - 0.05 * (y - h) / (top - h)], 0.006)
             for y in np.linspace(h + 0.2, top - 0.06, 4)]
    p.add("back", Union([*posts, *finials, *slats]))
    for y in (0.14, 0.26):
        p.add("stretcher", Capsule([-x, y, z], [x, y, z], 0.01))
    for sx in (-1, 1):
        p.add("stretcher", Capsule([sx * x, 0.18, z], [sx * x, 0.18, -z], 0.01))
    return p


def club_armchair() -> Parts:
    p = Parts()
    for sz in (1, -1):
        for sx in (-1, 1):
            p.add("leg", Cone(0.02, 0.028, 0.035).at([sx * 0.38, 0.035, sz * 0.36]))
    p.add("base", _box([0.44, 0.11, 0.42], [0, 0.18, 0], 0.04))
    p.add("seat", _box([0.30, 0.07, 0.34], [0, 0.36, 0.04], 0.05))
    p.add("back", _box([0.44, 0.26, 0.11], [0, 0.54, -0.31], 0.07, rotation(pitch=-0.12)))
    for sx in (-1, 1):
        p.add("arm", _box([0.09, 0.17, 0.40], [sx * 0.36, 0.42, 0.0], 0.07))
    return p


def directors_chair() -> Parts:
    p = Parts()
    x, h = 0.26, 0.46
    for sx in (-1, 1):
        p.add("leg", Capsule([sx * x, 0.02, 0.22], [sx * x, h, -0.2], 0.014))
        p.add("leg", Capsule([sx * x, 0.02, -0.22], [sx * x, h, 0.2], 0.014))
    p.add("seat", _box([x - 0.01, 0.008, 0.2], [0, h, 0], 0.004))
    posts = [Capsule([sx * x, h, -0.2], [sx * x, 0.9, -0.25], 0.014) for sx in (-1, 1)]
    canvas = _box([x, 0.1, 0.006], [0, 0.78, -0.238], 0.004, rotation(pitch=-0.11))
    p.add("back", Union([*posts, canvas]))
    for sx in (-1, 1):
        p.add("arm", Union([_box([0.025, 0.01, 0.24], [sx * x, 0.67, -0.02], 0.006),
                            Capsule([sx * x, h, 0.2], [sx * x, 0.66, 0.2], 0.012)]))
    for z in (0.22, -0.22):
        p.add("stretcher", Capsule([-x, 0.03, z], [x, 0.03, z], 0.012))
    return p


def three_legged_stool() -> Parts:
    p = Parts()
    h = 0.64
    p.add("seat", _disc(0.17, 0.02, h - 0.02, 0.01))
    for a in np.deg2rad([90, 210, 330]):
        c, s = np.cos(a), np.sin(a)
        p.add("leg", _tapered([0.1 * c, h - 0.03, 0.1 * s], [0.22 * c, 0.0, 0.22 * s], 0.02, 0.014))
    p.add("stretcher", Torus(0.18, 0.01).at([0, 0.24, 0]))
    return p


def bar_chair() -> Parts:
    p = Parts()
    h = 0.74
    p.add("seat", _box([0.2, 0.035, 0.19], [0, h - 0.035, 0], 0.03))
    _four_legs(p, h - 0.06, 0.16, 0.15, splay=0.04, r=(0.016, 0.014))
    y = 0.28
    p.add("stretcher", Capsule([-0.18, y, 0.18], [0.18, y, 0.18], 0.014))   # the footrest
    p.add("stretcher", Capsule([-0.18, y + 0.1, -0.18], [0.18, y + 0.1, -0.18], 0.01))
    for sx in (-1, 1):
        p.add("stretcher", Capsule([sx * 0.185, y + 0.05, 0.17], [sx * 0.185, y + 0.05, -0.17], 0.01))
    posts = [Capsule([sx * 0.16, h, -0.17], [sx * 0.16, h + 0.26, -0.21], 0.014) for sx in (-1, 1)]
    panel = Band(curve(np.array([[-0.2, -0.19], [0, -0.23], [0.2, -0.19]], F), 12), 0.02, 0.06, 0.008)
    # Band bends in its local xy: lay it in the xz plane, then raise it
    p.add("back", Union([*posts, panel.at([0, h + 0.22, 0], rotation(pitch=np.pi / 2))]))
    return p


def adirondack_chair() -> Parts:
    p = Parts()
    x = 0.3
    # the seat slopes down towards the back, in five slats
    slats = [_box([x - 0.02, 0.01, 0.04], [0, 0.38 - 0.1 * (0.25 - z) / 0.45, z], 0.005, rotation(pitch=-0.22))
             for z in np.linspace(0.25, -0.2, 5)]
    p.add("seat", Union(slats))
    lean = rotation(pitch=-0.45)
    up = lean @ np.array([0, 1, 0], F)
    foot = np.array([0, 0.3, -0.27], F)
    fan = [_box([0.04, 0.36, 0.01], foot + up * 0.36 + [sx * 1.25, 0, 0], 0.005, lean @ rotation(roll=-sx * 0.6))
           for sx in np.linspace(-0.17, 0.17, 5)]
    p.add("back", Union([*fan, Capsule(foot + up * 0.25 + [-0.26, 0, 0], foot + up * 0.25 + [0.26, 0, 0], 0.012)]))
    for sx in (-1, 1):
        p.add("arm", _box([0.07, 0.012, 0.38], [sx * (x + 0.05), 0.6, 0.02], 0.006))
    for sx in (-1, 1):
        p.add("leg", _box([0.02, 0.3, 0.04], [sx * x, 0.3, 0.3], 0.006))
    for sx in (-1, 1):
        # a stringer under the seat's side, bent down at the back into a rear leg
        p.add("leg", Tube(np.array([[sx * x, 0.35, 0.33], [sx * x, 0.25, -0.2], [sx * x, 0.02, -0.3]], F), 0.022))
    return p


def egg_chair() -> Parts:
    p = Parts()
    for a in np.deg2rad([0, 90, 180, 270]) + np.pi / 4:
        p.add("base", Capsule([0, 0.03, 0], [0.32 * np.cos(a), 0.02, 0.32 * np.sin(a)], 0.018))
    p.add("column", Cylinder(0.03, 0.2).at([0, 0.23, 0]))
    p.add("seat", Ellipsoid(np.array([0.3, 0.06, 0.28], F)).at([0, 0.47, 0.04]))
    outer = Ellipsoid(np.array([0.44, 0.6, 0.42], F)).at([0, 0.85, -0.02])
    inner = Ellipsoid(np.array([0.4, 0.56, 0.38], F)).at([0, 0.86, 0.02])
    opening = Ellipsoid(np.array([0.34, 0.42, 0.4], F)).at([0, 0.9, 0.38])
    p.add("back", _shell(outer, inner, opening, _box([0.6, 0.2, 0.6], [0, 0.3, 0], 0.0)))
    return p


def monobloc() -> Parts:
    p = Parts()
    h = 0.44
    p.add("seat", Slab(0.23, 0.22, 0.016, 0.08, 0.01).at([0, h - 0.016, 0]))
    _four_legs(p, h - 0.02, 0.2, 0.18, splay=0.05, r=(0.026, 0.017))
    panel = Slab(0.22, 0.24, 0.012, 0.1, 0.008).at([0, 0, 0], rotation(pitch=np.pi / 2))
    hole = Ellipsoid(np.array([0.12, 0.05, 0.1], F))
    p.add("back", Subtract(panel, hole).at([0, h + 0.24, -0.24], rotation(pitch=-0.2)))
    for sx in (-1, 1):
        p.add("arm", Tube(curve(np.array([[sx * 0.24, h + 0.2, -0.2], [sx * 0.26, h + 0.2, 0.08],
                                          [sx * 0.24, h, 0.2]], F), 10), 0.018))
    return p


# The four designs of session 49, after the generator's varied structures: a sling hung in a
# frame of bent rod, two crossed flat-bar frames under loose cushions, a tubular frame with
# canvas straps, a one-piece shell on a braced wire base.

def _side_band(points, thickness: float, half_width: float, x: float = 0.0):
    """A band drawn in the (z, y) side profile, `half_width` across, centred at `x`."""
    return side_band(curve(np.array(points, F), 4 * len(points)), thickness, half_width, thickness * 0.45).at([x, 0, 0])


def butterfly_chair() -> Parts:
    p = Parts()
    for sx in (-1, 1):   # each side: a rod from the front corner, down to the floor and up to the back corner
        path = np.array([[sx * 0.36, 0.56, 0.36], [sx * 0.34, 0.015, 0.2], [sx * 0.34, 0.015, -0.24], [sx * 0.36, 0.95, -0.34]], F)
        p.add("leg", Tube(curve(path, 20), 0.011))
    p.add("stretcher", Tube(curve(np.array([[-0.36, 0.56, 0.36], [0, 0.5, 0.4], [0.36, 0.56, 0.36]], F), 10), 0.011))
    p.add("seat", _side_band([[0.36, 0.55], [0.2, 0.36], [0.0, 0.3], [-0.16, 0.38]], 0.012, 0.3))
    p.add("back", _side_band([[-0.16, 0.38], [-0.28, 0.6], [-0.34, 0.94]], 0.012, 0.31))
    return p


def barcelona_chair() -> Parts:
    p = Parts()
    for sx in (-1, 1):   # each side: two flat bars crossing under the seat
        p.add("leg", _side_band([[0.36, 0.0], [0.22, 0.22], [0.0, 0.34], [-0.24, 0.5], [-0.36, 0.86]], 0.014, 0.025, sx * 0.33))
        p.add("leg", _side_band([[-0.38, 0.0], [-0.2, 0.24], [0.1, 0.36], [0.32, 0.4]], 0.014, 0.025, sx * 0.33))
    p.add("seat", _box([0.31, 0.055, 0.3], [0, 0.42, 0.03], 0.04, rotation(pitch=-0.08)))
    p.add("back", _box([0.31, 0.3, 0.055], [0, 0.68, -0.27], 0.04, rotation(pitch=-0.45)))
    for z in (0.3, -0.25):
        p.add("stretcher", Capsule([-0.33, 0.38 if z > 0 else 0.47, z], [0.33, 0.38 if z > 0 else 0.47, z], 0.012))
    return p


def wassily_chair() -> Parts:
    p = Parts()
    r = 0.012
    for sx in (-1, 1):   # each side: a floor runner bent up into the back post, and a front post bent back into the armrest
        x = sx * 0.3
        p.add("leg", Tube(curve(np.array([[x, r, 0.34], [x, r, -0.3], [x, 0.3, -0.34], [x, 0.78, -0.4]], F), 16), r))
        p.add("arm", Tube(curve(np.array([[x, r, 0.32], [x, 0.6, 0.32], [x, 0.6, 0.0], [x, 0.62, -0.36]], F), 16), r),
              _box([0.006, 0.04, 0.3], [x, 0.6, -0.02], 0.004))
    p.add("stretcher", Capsule([-0.3, 0.42, 0.32], [0.3, 0.42, 0.32], r))
    p.add("stretcher", Capsule([-0.3, 0.28, -0.33], [0.3, 0.28, -0.33], r))
    p.add("seat", _side_band([[0.32, 0.42], [0.0, 0.37], [-0.3, 0.3]], 0.008, 0.3))
    p.add("back", _box([0.3, 0.13, 0.005], [0, 0.6, -0.37], 0.003, rotation(pitch=-0.2)))
    return p


def shell_on_wire_base() -> Parts:
    p = Parts()
    # the shell: one bent sheet, its sides rolled up, seat and back in one
    p.add("seat", Union([_side_band([[0.24, 0.43], [0.1, 0.42], [-0.12, 0.44], [-0.2, 0.5]], 0.012, 0.24),
                         *[_side_band([[0.2, 0.44], [0.0, 0.47], [-0.18, 0.52]], 0.012, 0.006, sx * 0.236) for sx in (-1, 1)]]))
    p.add("back", _side_band([[-0.2, 0.5], [-0.25, 0.64], [-0.25, 0.82]], 0.012, 0.22))
    tops = [np.array([sx * 0.13, 0.43, sz * 0.13], F) for sz in (1, -1) for sx in (-1, 1)]
    feet = [np.array([sx * 0.23, 0.01, sz * 0.25], F) for sz in (1, -1) for sx in (-1, 1)]
    for top, foot in zip(tops, feet):
        p.add("leg", Capsule(top, foot, 0.007))
    mid = lambda a, b, t: a + t * (b - a)
    for i, j in ((0, 1), (2, 3), (0, 2), (1, 3)):   # an X between each pair of legs
        p.add("stretcher", Union([Capsule(mid(tops[i], feet[i], 0.3), mid(tops[j], feet[j], 0.75), 0.005),
                                  Capsule(mid(tops[j], feet[j], 0.3), mid(tops[i], feet[i], 0.75), 0.005)]))
    return p


# The four designs of session 50, after the generator's lounge and frame chairs: an armchair
# on curved cabriole legs with an oval back, a long chaise longue, a bowl on a ring stand and a
# wingback armchair.

def _cabriole(parts: Parts, top, out: float, height: float):
    """A leg curving out below the knee and back in to a small foot, under `top`."""
    top = np.asarray(top, F)
    direction = np.array([np.sign(top[0]), 0, np.sign(top[2])], F) * out
    path = np.array([top, top + direction * 0.6 - [0, height * 0.2, 0], top - direction * 0.2 - [0, height * 0.75, 0],
                     top + direction * 0.15 - [0, height - 0.015, 0]], F)
    parts.add("leg", Tube(curve(path, 16), np.linspace(0.024, 0.012, 16)))


def cabriole_armchair() -> Parts:
    p = Parts()
    h = 0.44
    p.add("seat", Slab(0.27, 0.25, 0.045, 0.12, 0.03).at([0, h - 0.045, 0.01]))
    for sz in (1, -1):
        for sx in (-1, 1):
            _cabriole(p, [sx * 0.23, h - 0.08, sz * 0.2], 0.05, h - 0.08)
    # an oval padded back on a short neck above the seat's rear
    p.add("back", Union([_box([0.1, 0.06, 0.02], [0, h + 0.05, -0.24], 0.01),
                         Ellipsoid(np.array([0.21, 0.27, 0.04], F)).at([0, h + 0.33, -0.27], rotation(pitch=-0.12))], 0.01))
    for sx in (-1, 1):   # padded arms on curved supports rising from the front legs
        p.add("arm", Tube(curve(np.array([[sx * 0.25, h, 0.17], [sx * 0.27, h + 0.12, 0.2], [sx * 0.27, h + 0.21, 0.1]], F), 8), 0.018),
              _box([0.035, 0.025, 0.19], [sx * 0.27, h + 0.22, -0.05], 0.02), blend=0.01)
    return p


def chaise_longue() -> Parts:
    p = Parts()
    h = 0.36
    # one long cushion, raised at the head end into a reclined back
    p.add("seat", _box([0.3, 0.06, 0.55], [0, h - 0.06, 0.25], 0.04))
    p.add("back", _box([0.3, 0.32, 0.07], [0, h + 0.22, -0.42], 0.05, rotation(pitch=-0.6)))
    for z in (0.72, 0.1, -0.36):
        for sx in (-1, 1):
            p.add("leg", _tapered([sx * 0.25, h - 0.12, z], [sx * 0.26, 0.0, z + 0.02 * np.sign(z)], 0.022, 0.014))
    return p


def papasan() -> Parts:
    p = Parts()
    # a wide bowl on a ring stand, tilted back a little, with a cushion in it
    tilt = rotation(pitch=-0.25)
    outer = Ellipsoid(np.array([0.6, 0.4, 0.6], F)).at([0, 0.85, 0], tilt)
    inner = Ellipsoid(np.array([0.57, 0.38, 0.57], F)).at([0, 0.87, 0], tilt)
    cap = _box([0.8, 0.4, 0.8], [0, 0.95 + 0.4, 0], 0.0, tilt)
    p.add("back", _shell(outer, inner, cap))
    p.add("seat", Ellipsoid(np.array([0.48, 0.08, 0.48], F)).at([0, 0.6, 0.02], tilt))
    p.add("base", Subtract(Cone(0.4, 0.22, 0.24).at([0, 0.24, 0]), Cone(0.36, 0.18, 0.26).at([0, 0.24, 0])))
    return p


def wingback() -> Parts:
    p = Parts()
    h = 0.44
    for sz in (1, -1):
        for sx in (-1, 1):
            p.add("leg", _tapered([sx * 0.3, 0.16, sz * 0.3], [sx * 0.31, 0.0, sz * 0.32], 0.022, 0.016))
    p.add("base", _box([0.36, 0.08, 0.36], [0, 0.23, 0], 0.02))
    p.add("seat", _box([0.27, 0.06, 0.32], [0, h - 0.07, 0.04], 0.04))
    p.add("back", _box([0.34, 0.42, 0.06], [0, h + 0.38, -0.31], 0.04, rotation(pitch=-0.1)))
    for sx in (-1, 1):   # wings at the back's sides, turned forwards; rolled arms below them
        p.add("back", _box([0.03, 0.27, 0.13], [sx * 0.32, h + 0.42, -0.22], 0.03, rotation(yaw=sx * 0.35)))
        p.add("arm", _box([0.06, 0.12, 0.33], [sx * 0.31, h + 0.02, 0.0], 0.05),
              Cylinder(0.07, 0.065, 0.01).at([sx * 0.32, h + 0.12, 0.28], rotation(roll=np.pi / 2)), blend=0.01)
    return p


DESIGNS = {f.__name__: f for f in (rocking_chair, tulip_chair, windsor_chair, ladder_back, club_armchair,
                                   directors_chair, three_legged_stool, bar_chair, adirondack_chair, egg_chair,
                                   monobloc, butterfly_chair, barcelona_chair, wassily_chair, shell_on_wire_base,
                                   cabriole_armchair, chaise_longue, papasan, wingback)}
# the designs by the session that added them; each round is of kinds that the generator did
# not draw when it was added (the earlier rounds' kinds it has learnt since)
ROUNDS = {48: tuple(list(DESIGNS)[:11]),
          49: ("butterfly_chair", "barcelona_chair", "wassily_chair", "shell_on_wire_base"),
          50: ("cabriole_armchair", "chaise_longue", "papasan", "wingback")}


def foreign_chair(name: str) -> Shape:
    """One design, in the canonical frame; its `seed` is its place in DESIGNS, its `family` its name."""
    if name not in DESIGNS:
        raise ValueError(f"no foreign chair {name!r}; choose one of {', '.join(DESIGNS)}")
    return Shape("chair", list(DESIGNS).index(name), name, DESIGNS[name]().parts, blend=0.006).normalized()


def foreign_chairs() -> list[Shape]:
    return [foreign_chair(name) for name in DESIGNS]
