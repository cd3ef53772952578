"""Procedural airplanes: five structural families, each with continuous parameters.

Raw units are metres, +y up, the nose points to +z, the span runs along x and every
airplane is symmetric about x = 0; it rests on y = 0 (on its wheels, or its lowest point
when the gear is up).

Families:
  airliner   long tube fuselage with a tapered nose and an upswept tail cone, swept
             cranked wings, two or four underwing turbofans, conventional or T-tail
  bizjet     short fuselage, swept wings (often with winglets), T-tail, two engines
             on the rear fuselage
  fighter    pointed fuselage on a flat body, delta or swept wings (maybe with leading
             edge extensions), stabilators, canards or none, one or two (canted) fins,
             side intakes, one or two nozzles, bubble canopy
  propeller  straight high or low wing (struts on some high wings), one nose propeller
             or two or four on wing nacelles, conventional or T-tail, fixed gear on some
  glider     very long slender double-tapered wings (winglets on some), pod-and-boom
             fuselage, long canopy, T-tail or conventional tail, a belly wheel on some

Wings, tails and blades are `Plate`s: a planform polygon thickened into a plate with
fully rounded edges; fuselages are tubes through stations of varying radius; nacelles
and spinners are `Lathe`s (solids of revolution, from lamps.py). Everything thin is at
least 1.3 % of the largest dimension thick (struts 1.5 % across) so it survives scaling
the longest side to 1.8 and meshing at 129^3. Propellers are not mirror symmetric
(their blades' pitch has a handedness); everything else is.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import pick as _pick, shape_rng
from .sdf import (F, Capsule, Cylinder, Ellipsoid, Lathe, Node, Part, Parts, RoundBox, Shape, Subtract, Tube, Union,
                  frame_from_axis, polygon_distance, rotation)

FAMILIES = ("airliner", "bizjet", "fighter", "propeller", "glider")

ALONG_Z = frame_from_axis([0, 0, 1])     # local y (a Lathe's axis) -> world +z (forward)
BACKWARD = frame_from_axis([0, 0, -1])   # local y -> world -z
UPRIGHT = rotation(roll=np.pi / 2)       # a Plate's local x (its span) -> world +y


@dataclass
class Plate(Node):
    """A flat polygon `outline` (K, 2) in local (x, z) grown by a ball of radius h: a plate
    of thickness 2h with fully rounded edges (a wing, tail or blade), its outline h
    beyond the polygon. h tapers linearly from `half_root` at x = 0 to `half_tip` at
    x = `span` (constant outside). Every section keeps the full thickness, so sharp
    corners never thin into slivers that meshing would break up.

    Exact for a constant h; the taper (a small slope) makes it a close bound, sign exact."""
    outline: np.ndarray
    half_root: float
    half_tip: float
    span: float

    def __post_init__(self):
        self.outline = np.asarray(self.outline, F)

    def sdf(self, p):
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        d = polygon_distance(x, z, self.outline, closed=True, fill=True)
        h = self.half_root + (self.half_tip - self.half_root) * np.clip(x / self.span, 0.0, 1.0)
        return (np.hypot(np.maximum(d, 0.0), y) - h).astype(F)

    def bounds(self):
        h = max(self.half_root, self.half_tip)
        lo, hi = self.outline.min(0) - h, self.outline.max(0) + h
        return np.array([lo[0], -h, lo[1]], F), np.array([hi[0], h, hi[1]], F)


@dataclass
class Sizes:
    """Minimum sizes that survive meshing, from the airplane's largest dimension."""
    plate: float   # full thickness of wings, tails, blades, walls
    rod: float     # radius of struts

    @classmethod
    def of(cls, extent: float) -> "Sizes":
        return cls(0.013 * extent, 0.0075 * extent)


def _u(rng, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


# ---------------------------------------------------------------- fuselage

@dataclass
class Body:
    """A fuselage: a tube through stations (z, centre height, radius), nose first."""
    z: np.ndarray
    y: np.ndarray
    r: np.ndarray

    @classmethod
    def make(cls, length: float, radius: float, nose: float, tail: float, nose_tip: float = 0.15,
             tail_tip: float = 0.15, upsweep: float = 0.0, droop: float = 0.0, power: float = 1.0,
             ogive: float = 0.5) -> "Body":
        """Nose at z = length / 2. `nose`, `tail`: fractions of the length that taper;
        `nose_tip`, `tail_tip`: end radii relative to `radius`; `upsweep`: how far the tail
        end rises (in radii); `droop`: how far the nose tip sinks; `power` > 1 fills the
        tail cone out, < 1 thins it; `ogive` 0.5 makes an elliptical (blunt) nose, 1 a
        pointed one."""
        fn = np.array([0.0, 0.04, 0.13, 0.28, 0.5, 0.75, 1.0])           # nose stations
        ft = np.array([0.25, 0.5, 0.75, 1.0])                             # tail stations
        u = np.concatenate([fn * nose, [nose + (1 - nose - tail) * 0.5], 1 - tail + ft * tail])
        r = np.ones_like(u)
        a = u < nose
        r[a] = nose_tip + (1 - nose_tip) * (1 - (1 - u[a] / nose) ** 2) ** ogive
        b = u > 1 - tail
        s = (u[b] - (1 - tail)) / tail
        r[b] = 1 - (1 - tail_tip) * s ** power
        y = np.zeros_like(u)
        y[a] = -droop * (1 - u[a] / nose) ** 2
        y[b] = upsweep * s ** 1.6
        return cls((length / 2 - u * length).astype(F), (y * radius).astype(F), (r * radius).astype(F))

    def node(self) -> Node:
        return Tube(np.stack([np.zeros_like(self.z), self.y, self.z], -1), self.r)

    def at(self, z: float) -> tuple[float, float]:
        """Centre height and radius at z."""
        return float(np.interp(-z, -self.z, self.y)), float(np.interp(-z, -self.z, self.r))

    @property
    def nose(self) -> float:
        return float(self.z[0])

    @property
    def tail(self) -> float:
        return float(self.z[-1])


# ---------------------------------------------------------------- lifting surfaces

def _trapezoid(span: float, root: float, taper: float, sweep: float) -> np.ndarray:
    """Planform (x, z) of a right wing, root leading edge at the origin, leading edge
    swept back by `sweep` (radians), tip chord `taper` * root."""
    le = -span * np.tan(sweep)
    return np.array([[0, 0], [span, le], [span, le - root * taper], [0, -root]], F)


def _cranked(span: float, chord: float, taper: float, sweep: float, kink: float) -> np.ndarray:
    """An airliner's planform: the trailing edge runs straight out from the root to the
    kink (fraction of the span), where the chord is `chord`, then tapers to the tip."""
    xk = kink * span
    le_k, le_t = -xk * np.tan(sweep), -span * np.tan(sweep)
    te_k = le_k - chord
    return np.array([[0, 0], [span, le_t], [span, le_t - chord * taper], [xk, te_k], [0, te_k]], F)


def _double_taper(span: float, root: float, kink: float, kink_chord: float, taper: float, sweep: float) -> np.ndarray:
    """A glider's planform: chord `root` at the root, `kink_chord` * root at the kink
    (fraction of the span), `taper` * root at the tip."""
    xk = kink * span
    le_k, le_t = -xk * np.tan(sweep), -span * np.tan(sweep)
    return np.array([[0, 0], [xk, le_k], [span, le_t], [span, le_t - root * taper], [xk, le_k - root * kink_chord],
                     [0, -root]], F)


def _with_strake(outline: np.ndarray, length: float, width: float) -> np.ndarray:
    """A fighter's leading edge extension: the root leading edge pulled `length` forward,
    meeting the wing's leading edge `width` out."""
    le_w = outline[1, 1] * width / outline[1, 0]
    return np.concatenate([[[0, length], [width, le_w]], outline[1:]]).astype(F)


@dataclass
class Wing:
    """A right lifting surface (wing or tail half): planform, thickness ratio, the world
    position of its root leading edge and its dihedral (radians)."""
    outline: np.ndarray
    thickness: float
    root: np.ndarray
    dihedral: float

    @property
    def span(self) -> float:
        return float(self.outline[:, 0].max())

    def edges(self, x: float) -> tuple[float, float]:
        """Leading and trailing edge z (local) at span station x."""
        tip = int(np.argmax(self.outline[:, 0]))
        le, te = self.outline[:tip + 1], self.outline[tip + 1:][::-1]
        return float(np.interp(x, le[:, 0], le[:, 1])), float(np.interp(x, te[:, 0], te[:, 1]))

    @property
    def frame(self) -> np.ndarray:
        return rotation(roll=self.dihedral)

    def point(self, x: float, frac: float, below: float = 0.0) -> np.ndarray:
        """World point at span station x, `frac` of the chord back from the leading edge,
        `below` under the mid plane."""
        le, te = self.edges(x)
        return self.frame @ np.array([x, -below, le + (te - le) * frac], F) + self.root

    def half_thickness(self, x: float, sizes: Sizes) -> float:
        le, te = self.edges(x)
        return max(self.thickness * (le - te) / 2, sizes.plate / 2)

    def node(self, sizes: Sizes) -> Node:
        plate = Plate(self.outline, self.half_thickness(0, sizes), self.half_thickness(self.span, sizes), self.span)
        return plate.at(self.root, self.frame)

    def winglet(self, sizes: Sizes, height: float, cant: float) -> Node:
        """An upturned fin on the tip, canted out by `cant` (radians) from vertical."""
        le, te = self.edges(self.span)
        fin = Plate(_trapezoid(height, (le - te) * 0.85, 0.4, np.deg2rad(40)), sizes.plate / 2, sizes.plate / 2, height)
        tip = self.point(self.span - sizes.plate / 2, 0.0)
        return fin.at(tip, rotation(roll=self.dihedral + np.pi / 2 - cant))


def _fin(height: float, root: float, taper: float, sweep: float, sizes: Sizes) -> Plate:
    """A vertical tail in its own frame (x up the fin, root leading edge at the origin);
    UPRIGHT stands it up."""
    return Plate(_trapezoid(height, root, taper, sweep), max(0.05 * root, sizes.plate / 2),
                 max(0.05 * root * taper, sizes.plate / 2), height)


# ---------------------------------------------------------------- engines, propellers, gear

def _turbofan(length: float, radius: float, sizes: Sizes) -> Node:
    """A turbofan nacelle along local y, exhaust at y = 0, intake at y = length: a hollow
    intake lip around a recessed fan face, where the lip can be made thick enough."""
    R, L = radius, length
    outer = [[0, -0.12 * L], [0.42 * R, 0], [0.78 * R, 0], [0.84 * R, 0.12 * L], [0.97 * R, 0.45 * L],
             [R, 0.78 * L], [0.96 * R, 0.96 * L], [0.9 * R, L]]
    lip = 0.9 * R - max(sizes.plate * 1.2, 0.12 * R)
    inner = [[lip, L], [lip, 0.88 * L], [0, 0.88 * L]] if lip > 0.45 * R else [[0, L]]
    return Lathe(np.array(outer + inner, F))


def _pod(front: np.ndarray, length: float, radius: float) -> Node:
    """A piston-engine nacelle from `front` back along -z, blunt in front, tapering behind."""
    u = np.array([0.0, 0.12, 0.35, 0.7, 1.0])
    r = radius * np.array([0.75, 1.0, 1.0, 0.7, 0.3])
    return Tube(np.stack([np.zeros(5), np.zeros(5), -u * length], -1) + front, r)


def _propeller(radius: float, blades: int, sizes: Sizes, rng) -> tuple[Node, float]:
    """Spinner and blades turning in the plane z = 0 (facing +z); also the spinner's radius."""
    spinner_r = radius * _u(rng, 0.14, 0.2)
    spinner = Lathe(np.array([[0, -spinner_r * 0.4], [spinner_r, -spinner_r * 0.4], [spinner_r * 0.95, spinner_r * 0.3],
                              [spinner_r * 0.55, spinner_r * 1.0], [0, spinner_r * 1.5]], F)).at([0, 0, 0], ALONG_Z)
    h = sizes.plate / 2
    # a paddle blade along local x, chord along z, drawn h inside its final outline (a Plate grows by h)
    c = max(radius * _u(rng, 0.055, 0.08) - h, h * 0.6)   # half the widest chord
    x = radius - h
    paddle = np.array([[0, 0.6 * c], [0.35 * x, c], [0.8 * x, 0.8 * c], [x, 0.25 * c],
                       [x, -0.25 * c], [0.8 * x, -0.8 * c], [0.35 * x, -c], [0, -0.6 * c]], F)
    blade = Plate(paddle, h, h, radius)
    pitch = np.deg2rad(_u(rng, 20, 35))
    # blade frame: local x radial (world x), chord in the disc plane (world y), thickness along z
    flat = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], F)
    nodes: list[Node] = [spinner]
    for k in range(blades):
        R = rotation(roll=np.pi / 2 + 2 * np.pi * k / blades) @ flat @ rotation(pitch=pitch)
        nodes.append(blade.at([0, 0, 0], R))
    return Union(nodes, spinner_r * 0.3), spinner_r


def _gear_leg(top, ground: float, wheel_r: float, wheels: int, sizes: Sizes, fairing: bool = False,
              splay: float = 0.0) -> Node:
    """A strut from `top` down to an axle wheel_r above the ground (`splay` further out
    in x), with one wheel (in a streamlined fairing if asked) or two side by side."""
    top = np.asarray(top, F)
    axle = np.array([top[0] + splay, ground + wheel_r, top[2]], F)
    width = max(wheel_r * 0.35, sizes.plate * 0.7)
    strut = max(sizes.rod, wheel_r * 0.15)
    nodes: list[Node] = [Capsule(top, axle, strut)]
    for dx in ([0.0] if wheels == 1 else [-width * 1.2, width * 1.2]):
        nodes.append(Cylinder(wheel_r, width, width * 0.4).at(axle + [dx, 0, 0], UPRIGHT))
    if fairing:
        pants = Ellipsoid(np.array([width * 1.5, wheel_r * 1.15, wheel_r * 2.0], F))
        nodes.append(pants.at(axle + [0, wheel_r * 0.2, 0]))
    return Union(nodes, strut)


# ---------------------------------------------------------------- tails

@dataclass
class TailSpec:
    kind: str          # conventional, t, cruciform
    fin_height: float
    fin_root: float
    fin_taper: float
    fin_sweep: float   # radians
    h_span: float      # one half of the horizontal tail
    h_root: float
    h_sweep: float     # radians


def _tail_spec(rng, kind: str, fin_height: float, fin_root: float, h_span: float, h_root: float,
               swept: bool) -> TailSpec:
    fin_sweep = np.deg2rad(_u(rng, 32, 50) if swept else _u(rng, 10, 35))
    taper = _u(rng, 0.55, 0.8) if kind == "t" else _u(rng, 0.3, 0.6)
    h_sweep = np.deg2rad(_u(rng, 22, 38) if swept else _u(rng, 0, 12))
    return TailSpec(kind, fin_height, fin_root, taper, fin_sweep, h_span, h_root, h_sweep)


def _tail(parts: Parts, rng, body: Body, sizes: Sizes, spec: TailSpec) -> None:
    """A fin on the tail cone and a horizontal tail on the fuselage (conventional), on the
    fin's tip (T) or part way up it (cruciform)."""
    fin_le = body.tail + spec.fin_root * _u(rng, 1.0, 1.15)
    yc, rc = body.at(fin_le - spec.fin_root * 0.4)
    base = np.array([0, yc + rc * 0.4, fin_le], F)   # the fin's root sits inside the fuselage
    height = spec.fin_height + rc * 0.6
    parts.add("vertical_tail", _fin(height, spec.fin_root, spec.fin_taper, spec.fin_sweep, sizes).at(base, UPRIGHT))

    taper = _u(rng, 0.35, 0.55)
    if spec.kind == "conventional":
        z = body.tail + spec.h_root * _u(rng, 1.0, 1.3)
        root = np.array([0, body.at(z - spec.h_root * 0.5)[0], z], F)
        dihedral = np.deg2rad(_u(rng, 0, 8))
        h_root = spec.h_root
    else:
        up = height if spec.kind == "t" else height * _u(rng, 0.3, 0.5)
        fin_chord = spec.fin_root * (1 - (1 - spec.fin_taper) * up / height)
        h_root = min(spec.h_root, fin_chord * 1.1)
        root = base + [0, up - sizes.plate * 0.3, -up * np.tan(spec.fin_sweep) - (fin_chord - h_root) * 0.5]
        dihedral = np.deg2rad(_u(rng, -3, 3))
    half = Wing(_trapezoid(spec.h_span, h_root, taper, spec.h_sweep), 0.1, root, dihedral)
    parts.pair("horizontal_tail", half.node(sizes))


# ---------------------------------------------------------------- families

def _jet_wing(parts: Parts, rng, sizes: Sizes, outline: np.ndarray, thickness: float, root, dihedral: float,
              winglet: float = 0.0) -> Wing:
    """Left and right wing parts, with winglets `winglet` high if > 0."""
    wing = Wing(outline, thickness, np.asarray(root, F), dihedral)
    node = wing.node(sizes)
    if winglet > 0:
        node = Union([node, wing.winglet(sizes, winglet, np.deg2rad(_u(rng, 5, 25)))])
    parts.pair("wing", node)
    return wing


def _underwing_engine(wing: Wing, x: float, radius: float, length: float, sizes: Sizes, rng) -> Node:
    """A turbofan slung under the wing at span station x on a pylon."""
    lead = length * _u(rng, 0.45, 0.7)            # how far the intake is ahead of the leading edge
    le = wing.point(x, 0.0, below=wing.half_thickness(x, sizes))
    centre = le + [0, -radius * _u(rng, 1.0, 1.25), lead - length * 0.55]
    nacelle = _turbofan(length, radius, sizes).at(centre - [0, 0, length * 0.55], ALONG_Z)
    gap = le[1] - centre[1]
    pylon = RoundBox(np.array([max(sizes.plate * 0.6, radius * 0.12), gap / 2 + sizes.plate, length * 0.35], F),
                     sizes.plate * 0.3).at([centre[0], centre[1] + gap / 2, le[2] - length * 0.15])
    return Union([nacelle, pylon], sizes.plate * 0.5)


def _airliner(parts: Parts, rng) -> dict:
    length = _u(rng, 30, 70)
    radius = length * _u(rng, 0.045, 0.06)
    span = length * _u(rng, 0.85, 1.1)
    sizes = Sizes.of(max(length, span))
    body = Body.make(length, radius, nose=radius * _u(rng, 2.0, 2.8) / length, tail=_u(rng, 0.22, 0.3),
                     nose_tip=_u(rng, 0.08, 0.2), tail_tip=_u(rng, 0.12, 0.2), upsweep=_u(rng, 0.45, 0.8),
                     droop=_u(rng, 0.15, 0.35), power=_u(rng, 1.3, 1.8))
    engines = int(rng.choice([2, 4], p=[0.7, 0.3]))
    fuselage: list[Node] = [body.node()]
    if engines == 4 and rng.random() < 0.4:   # an upper deck hump
        hump = length * _u(rng, 0.12, 0.3)
        fuselage.append(Ellipsoid(np.array([radius * 0.7, radius * 0.75, hump], F))
                        .at([0, radius * 0.45, body.nose - radius * 1.5 - hump * 0.6]))
    parts.add("fuselage", *fuselage, blend=radius * 0.3)

    sweep = np.deg2rad(_u(rng, 22, 37))
    chord = span * _u(rng, 0.09, 0.12)
    taper = _u(rng, 0.22, 0.35)
    kink = _u(rng, 0.28, 0.38)
    semi = span / 2
    root = [0, -radius * _u(rng, 0.45, 0.6), body.nose - length * _u(rng, 0.33, 0.42)]
    winglet = chord * taper * _u(rng, 0.8, 1.6) if rng.random() < 0.5 else 0.0
    wing = _jet_wing(parts, rng, sizes, _cranked(semi, chord, taper, sweep, kink), _u(rng, 0.1, 0.13), root,
                     np.deg2rad(_u(rng, 4, 7)), winglet)

    engine_r = radius * (_u(rng, 0.5, 0.72) if engines == 2 else _u(rng, 0.4, 0.55))
    engine_len = engine_r * _u(rng, 3.2, 4.2)
    stations = [_u(rng, 0.3, 0.38)] if engines == 2 else [_u(rng, 0.3, 0.38), _u(rng, 0.58, 0.7)]
    for eta in stations:
        parts.pair("engine", _underwing_engine(wing, eta * semi, engine_r, engine_len, sizes, rng))

    tail = _pick(rng, ["conventional", "t"], p=[0.85, 0.15])
    spec = _tail_spec(rng, tail, radius * _u(rng, 2.8, 3.8), radius * _u(rng, 2.5, 3.5), semi * _u(rng, 0.3, 0.38),
                      chord * _u(rng, 0.5, 0.7), True)
    _tail(parts, rng, body, sizes, spec)

    gear = rng.random() < 0.35
    if gear:
        wheel = radius * _u(rng, 0.2, 0.26)
        lowest = min(-radius, wing.point(stations[0] * semi, 0.5)[1] - engine_r * 2.3)
        ground = lowest - radius * _u(rng, 0.25, 0.45)
        main = wing.point(radius * 1.3, 0.6, below=wing.half_thickness(radius, sizes))
        parts.pair("landing_gear", _gear_leg(main, ground, wheel, 2, sizes))
        nose = [0, -radius * 0.8, body.nose - length * 0.1]
        parts.add("landing_gear", _gear_leg(nose, ground, wheel * 0.7, 2, sizes))
    return {"length": length, "radius": radius, "span": span, "sweep_deg": float(np.rad2deg(sweep)), "chord": chord,
            "taper": taper, "kink": kink, "winglet": winglet, "engines": engines, "engine_radius": engine_r,
            "tail": tail, "fin_height": spec.fin_height, "gear": bool(gear)}


def _bizjet(parts: Parts, rng) -> dict:
    length = _u(rng, 15, 30)
    radius = length * _u(rng, 0.05, 0.065)
    span = length * _u(rng, 0.85, 1.15)
    sizes = Sizes.of(max(length, span))
    body = Body.make(length, radius, nose=radius * _u(rng, 2.4, 3.4) / length, tail=_u(rng, 0.3, 0.38),
                     nose_tip=_u(rng, 0.05, 0.15), tail_tip=_u(rng, 0.12, 0.2), upsweep=_u(rng, 0.3, 0.6),
                     droop=_u(rng, 0.1, 0.3), power=_u(rng, 1.2, 1.7))
    parts.add("fuselage", body.node())
    sweep = np.deg2rad(_u(rng, 18, 35))
    chord = span * _u(rng, 0.11, 0.15)
    taper = _u(rng, 0.3, 0.45)
    semi = span / 2
    root = [0, -radius * _u(rng, 0.45, 0.6), body.nose - length * _u(rng, 0.38, 0.46)]
    winglet = chord * taper * _u(rng, 1.0, 1.8) if rng.random() < 0.6 else 0.0
    wing = _jet_wing(parts, rng, sizes, _trapezoid(semi, chord, taper, sweep), _u(rng, 0.1, 0.13), root,
                     np.deg2rad(_u(rng, 2, 5)), winglet)

    # engines on short pylons either side of the rear fuselage
    engine_r = radius * _u(rng, 0.38, 0.5)
    engine_len = engine_r * _u(rng, 3.5, 5.0)
    z = body.tail + length * _u(rng, 0.22, 0.3)
    yc, rc = body.at(z)
    centre = np.array([rc + engine_r * _u(rng, 1.15, 1.5), yc + rc * _u(rng, 0.2, 0.45), z], F)
    nacelle = _turbofan(engine_len, engine_r, sizes).at(centre - [0, 0, engine_len * 0.5], ALONG_Z)
    pylon = RoundBox(np.array([centre[0] / 2, max(sizes.plate * 0.6, engine_r * 0.12), engine_len * 0.3], F),
                     sizes.plate * 0.3).at([centre[0] / 2, centre[1], z])
    parts.pair("engine", Union([nacelle, pylon], sizes.plate * 0.5))

    tail = _pick(rng, ["t", "cruciform"], p=[0.85, 0.15])
    spec = _tail_spec(rng, tail, radius * _u(rng, 2.6, 3.6), radius * _u(rng, 2.6, 3.6), semi * _u(rng, 0.3, 0.4),
                      chord * _u(rng, 0.45, 0.65), True)
    _tail(parts, rng, body, sizes, spec)

    gear = rng.random() < 0.3
    if gear:
        wheel = radius * _u(rng, 0.22, 0.3)
        ground = -radius * _u(rng, 1.5, 1.9)
        main = wing.point(radius * 1.4, 0.55, below=wing.half_thickness(radius, sizes))
        parts.pair("landing_gear", _gear_leg(main, ground, wheel, 1, sizes))
        nose = [0, -radius * 0.8, body.nose - length * 0.1]
        parts.add("landing_gear", _gear_leg(nose, ground, wheel * 0.7, 1, sizes))
    return {"length": length, "radius": radius, "span": span, "sweep_deg": float(np.rad2deg(sweep)), "chord": chord,
            "taper": taper, "winglet": winglet, "engine_radius": engine_r, "tail": tail, "gear": bool(gear)}


def _intake(length: float, half_w: float, half_h: float, sizes: Sizes) -> Node:
    """A box intake duct along z, its front at z = 0, open when its walls can be thick enough."""
    duct = RoundBox(np.array([half_w, half_h, length / 2], F), min(half_w, half_h) * 0.35).at([0, 0, -length / 2])
    wall = sizes.plate
    if min(half_w, half_h) - wall < sizes.plate * 0.6:
        return duct
    mouth = RoundBox(np.array([half_w - wall, half_h - wall, length * 0.2], F), (min(half_w, half_h) - wall) * 0.3)
    return Subtract(duct, mouth)


def _fighter(parts: Parts, rng) -> dict:
    length = _u(rng, 14, 20)
    radius = length * _u(rng, 0.035, 0.045)
    engines = int(rng.choice([1, 2]))
    planform = _pick(rng, ["delta", "swept"], p=[0.4, 0.6])
    semi = length * (_u(rng, 0.26, 0.34) if planform == "delta" else _u(rng, 0.27, 0.36))
    sizes = Sizes.of(max(length, 2 * semi))
    body = Body.make(length, radius, nose=_u(rng, 0.24, 0.34), tail=_u(rng, 0.08, 0.15), nose_tip=0.05,
                     tail_tip=_u(rng, 0.6, 0.85), droop=_u(rng, 0.0, 0.3), ogive=_u(rng, 0.8, 1.1))
    # the flat lower body that blends fuselage, intakes and wing roots
    width = radius * (_u(rng, 1.4, 1.8) if engines == 2 else _u(rng, 1.2, 1.5))
    front, back = body.nose - length * _u(rng, 0.22, 0.3), body.tail + radius * 0.3
    shoulder = front - length * 0.2
    flat = np.array([[0, front], [width, shoulder], [width, back], [-width, back], [-width, shoulder]], F)
    thick = radius * _u(rng, 0.45, 0.6)
    parts.add("fuselage", body.node(), Plate(flat, thick, thick, 1.0).at([0, -radius * 0.25, 0]), blend=radius * 0.5)

    if planform == "delta":
        root_chord = length * _u(rng, 0.45, 0.58)
        outline = _trapezoid(semi, root_chord, _u(rng, 0.04, 0.12), np.deg2rad(_u(rng, 50, 62)))
    else:
        root_chord = length * _u(rng, 0.25, 0.34)
        outline = _trapezoid(semi, root_chord, _u(rng, 0.2, 0.35), np.deg2rad(_u(rng, 35, 50)))
    strake = planform == "swept" and rng.random() < 0.5
    if strake:
        outline = _with_strake(outline, length * _u(rng, 0.1, 0.18), width * 1.1)
    root_le = body.tail + radius * _u(rng, 0.5, 1.5) + root_chord
    wing_y = radius * _u(rng, -0.25, 0.25)
    wing = _jet_wing(parts, rng, sizes, outline, 0.05, [0, wing_y, root_le], np.deg2rad(_u(rng, -5, 0)))

    tails = _pick(rng, ["stabilator", "canard", "none"], p=[0.15, 0.45, 0.4] if planform == "delta" else [1, 0, 0])
    if tails == "stabilator":
        h_root = root_chord * _u(rng, 0.45, 0.6) if not strake else length * _u(rng, 0.12, 0.16)
        outline = _trapezoid(semi * _u(rng, 0.45, 0.6), h_root, _u(rng, 0.25, 0.4), np.deg2rad(_u(rng, 35, 50)))
        root = np.array([0, wing_y - radius * 0.1, body.tail + h_root * _u(rng, 0.75, 0.95)], F)
        half = Wing(outline, 0.05, root, np.deg2rad(_u(rng, -8, 0)))
        parts.pair("horizontal_tail", half.node(sizes))
    elif tails == "canard":
        c_root = length * _u(rng, 0.1, 0.15)
        outline = _trapezoid(semi * _u(rng, 0.35, 0.5), c_root, _u(rng, 0.15, 0.3), np.deg2rad(_u(rng, 45, 58)))
        root = np.array([0, radius * 0.35, root_le + c_root * _u(rng, 1.1, 1.6)], F)
        half = Wing(outline, 0.05, root, np.deg2rad(_u(rng, -5, 10)))
        parts.pair("horizontal_tail", half.node(sizes))

    fins = int(rng.choice([1, 2], p=[0.5, 0.5] if engines == 2 else [0.85, 0.15]))
    fin_h = length * _u(rng, 0.14, 0.2) / (1.15 if fins == 2 else 1.0)
    fin_root = length * _u(rng, 0.14, 0.2)
    fin = _fin(fin_h, fin_root, _u(rng, 0.25, 0.45), np.deg2rad(_u(rng, 38, 55)), sizes)
    fin_le = body.tail + fin_root * _u(rng, 0.9, 1.1)
    if fins == 1:
        yc, rc = body.at(fin_le - fin_root * 0.5)
        parts.add("vertical_tail", fin.at([0, yc + rc * 0.6, fin_le], UPRIGHT))
    else:
        cant = np.deg2rad(_u(rng, 8, 28))
        parts.pair("vertical_tail", fin.at([width * _u(rng, 0.5, 0.85), thick * 0.5 - radius * 0.25, fin_le],
                                           rotation(roll=np.pi / 2 - cant)))

    # side intakes (one each side), and one or two nozzles
    intake_front = body.nose - length * _u(rng, 0.3, 0.4)
    duct_w, duct_h = radius * _u(rng, 0.45, 0.6), radius * _u(rng, 0.55, 0.8)
    duct = _intake(intake_front - root_le + root_chord * 0.4, duct_w, duct_h, sizes)
    parts.pair("engine", duct.at([radius * 0.85 + width * 0.1, -radius * 0.2, intake_front]))
    # nozzles stick out of the fuselage's rounded end, which reaches r_tail behind its last station
    r_tail = float(body.r[-1])
    nozzle_r = r_tail * _u(rng, 1.0, 1.12) if engines == 1 else radius * _u(rng, 0.5, 0.6)
    # a solid cup (a hollow shell would seal a void against the fuselage's end)
    n_len, n_end = r_tail + nozzle_r * _u(rng, 0.4, 0.9), nozzle_r * _u(rng, 0.8, 0.95)
    inner = max(n_end - sizes.plate, n_end * 0.5)
    nozzle = Lathe(np.array([[0, -nozzle_r * 0.3], [nozzle_r, 0], [n_end, n_len], [inner, n_len],
                             [inner * 0.9, n_len * 0.5], [0, n_len * 0.5]], F))
    z_noz = body.tail
    if engines == 1:
        parts.add("engine", nozzle.at([0, 0, z_noz], BACKWARD))
    else:
        parts.pair("engine", nozzle.at([nozzle_r * 1.05, -radius * 0.15, z_noz], BACKWARD))

    parts.add("cockpit", Ellipsoid(np.array([radius * 0.55, radius * 0.6, length * _u(rng, 0.07, 0.1)], F))
              .at([0, radius * 0.6, body.nose - length * _u(rng, 0.2, 0.26)]))

    gear = rng.random() < 0.25
    if gear:
        wheel = radius * _u(rng, 0.3, 0.4)
        ground = -radius * _u(rng, 2.0, 2.6)
        main = wing.point(width * 1.2, 0.6, below=wing.half_thickness(width, sizes))
        parts.pair("landing_gear", _gear_leg(main, ground, wheel, 1, sizes))
        nose = [0, -radius * 0.7, body.nose - length * 0.25]
        parts.add("landing_gear", _gear_leg(nose, ground, wheel * 0.7, 1, sizes))
    return {"length": length, "radius": radius, "span": 2 * semi, "planform": planform, "strake": bool(strake),
            "root_chord": root_chord, "tails": tails, "fins": fins, "engines": engines, "gear": bool(gear)}


def _propeller_plane(parts: Parts, rng) -> dict:
    engines = int(rng.choice([1, 2, 4], p=[0.5, 0.32, 0.18]))
    length = {1: _u(rng, 7, 11), 2: _u(rng, 10, 18), 4: _u(rng, 22, 34)}[engines]
    radius = length * _u(rng, 0.055, 0.075)
    span = length * _u(rng, 1.2, 1.5)
    sizes = Sizes.of(span)
    body = Body.make(length, radius, nose=_u(rng, 0.1, 0.16), tail=_u(rng, 0.45, 0.55),
                     nose_tip=_u(rng, 0.55, 0.75) if engines == 1 else _u(rng, 0.15, 0.3), tail_tip=_u(rng, 0.15, 0.25),
                     upsweep=_u(rng, 0.5, 0.8), droop=_u(rng, 0.0, 0.2), power=_u(rng, 0.9, 1.2))
    parts.add("fuselage", body.node())

    high = rng.random() < {1: 0.5, 2: 0.4, 4: 1.0}[engines]
    semi = span / 2
    chord = span * _u(rng, 0.1, 0.14)
    taper = 1.0 if rng.random() < 0.35 else _u(rng, 0.45, 0.75)
    root_z = body.nose - length * _u(rng, 0.2, 0.3)
    root = np.array([0, radius * 0.92 if high else -radius * 0.6, root_z], F)
    dihedral = np.deg2rad(_u(rng, 0.5, 3) if high else _u(rng, 4, 7))
    wing = Wing(_trapezoid(semi, chord, taper, np.deg2rad(_u(rng, 0, 5))), _u(rng, 0.12, 0.15), root, dihedral)
    struts = high and engines == 1 and rng.random() < 0.6
    if struts:   # a braced high wing: a strut from the lower fuselage side to mid span
        foot = np.array([radius * 0.75, -radius * 0.45, root_z - chord * 0.4], F)
        top = wing.point(semi * 0.55, 0.4, below=wing.half_thickness(semi * 0.55, sizes))
        parts.pair("wing", Union([wing.node(sizes), Capsule(foot, top, sizes.rod)], sizes.rod))
    else:
        parts.pair("wing", wing.node(sizes))

    blades = int(rng.choice([2, 3, 4], p=[0.4, 0.35, 0.25]))
    if engines == 1:
        prop_r = max(length * _u(rng, 0.1, 0.12), radius * 1.6)
        prop, spinner = _propeller(prop_r, blades, sizes, rng)
        centre = np.array([0, body.y[0], body.nose + spinner * 0.3], F)
        parts.add("propeller", prop.at(centre))
        lowest_prop = centre[1] - prop_r
    else:
        pod_r = radius * _u(rng, 0.4, 0.55)
        xs = [semi * _u(rng, 0.28, 0.36)] if engines == 2 else [semi * _u(rng, 0.22, 0.28), semi * _u(rng, 0.45, 0.55)]
        # a propeller must clear the fuselage and its neighbour
        room = min([xs[0] - radius * 1.1] + [(b - a) * 0.48 for a, b in zip(xs, xs[1:])])
        prop_r = min(length * _u(rng, 0.08, 0.11), room)
        lowest_prop = np.inf
        for x in xs:
            le = wing.point(x, 0.0)
            front = le + [0, -pod_r * 0.2 if high else pod_r * 0.15, pod_r * _u(rng, 2.0, 3.0)]
            parts.pair("engine", _pod(front, front[2] - wing.point(x, 1.0)[2] + pod_r, pod_r))
            prop, spinner = _propeller(prop_r, blades, sizes, rng)
            parts.pair("propeller", prop.at(front + [0, 0, spinner * 0.3]))
            lowest_prop = min(lowest_prop, front[1] - prop_r)

    spec = _tail_spec(rng, _pick(rng, ["conventional", "t"], p=[0.7, 0.3]), radius * _u(rng, 2.2, 3.2),
                      radius * _u(rng, 2.2, 3.2), semi * _u(rng, 0.3, 0.4), chord * _u(rng, 0.6, 0.85), False)
    _tail(parts, rng, body, sizes, spec)
    parts.add("cockpit", Ellipsoid(np.array([radius * 0.82, radius * 0.6, radius * _u(rng, 1.5, 2.2)], F))
              .at([0, radius * 0.45, root_z + radius * (0.5 if high else -0.6)]))

    gear = engines < 4 and rng.random() < (0.6 if engines == 1 else 0.4)
    layout = _pick(rng, ["tricycle", "taildragger"], p=[0.65, 0.35]) if gear else "none"
    if gear:
        wheel = radius * _u(rng, 0.28, 0.36)
        ground = min(-radius * _u(rng, 1.5, 1.9), lowest_prop - radius * 0.25)
        fairing = rng.random() < 0.4
        if high:   # sprung legs splayed out from the lower fuselage
            main = np.array([radius * 0.6, -radius * 0.7, root_z - chord * (0.55 if layout == "tricycle" else 0.05)], F)
            splay = radius * _u(rng, 0.9, 1.4)
        else:
            frac = 0.55 if layout == "tricycle" else 0.1
            main = wing.point(radius * 1.6, frac, below=wing.half_thickness(radius, sizes))
            splay = 0.0
        parts.pair("landing_gear", _gear_leg(main, ground, wheel, 1, sizes, fairing, splay))
        if layout == "tricycle":
            parts.add("landing_gear", _gear_leg([0, body.y[2] - radius * 0.7, body.nose - length * 0.08], ground,
                                                wheel * 0.8, 1, sizes, fairing))
        else:
            # a short tail wheel leg; the airplane then sits tail down on both
            z = body.tail + length * 0.06
            yc, rc = body.at(z)
            tail_wheel = wheel * 0.45
            tail_ground = yc - rc - tail_wheel * 1.6
            parts.add("landing_gear", _gear_leg([0, yc - rc * 0.5, z], tail_ground, tail_wheel, 1, sizes))
            parts.rotate(rotation(pitch=-np.arctan2(tail_ground - ground, main[2] - z)))
    return {"engines": engines, "length": length, "radius": radius, "span": span, "chord": chord, "taper": taper,
            "high_wing": bool(high), "struts": bool(struts), "blades": blades, "propeller_radius": float(prop_r),
            "tail": spec.kind, "gear": layout}


def _glider(parts: Parts, rng) -> dict:
    length = _u(rng, 6.5, 8.5)
    radius = _u(rng, 0.3, 0.36)
    span = _u(rng, 15, 22)
    sizes = Sizes.of(span)
    # pod and boom: a round nose, the cockpit pod, then a slim boom to the tail
    u = np.array([0.0, 0.02, 0.06, 0.12, 0.2, 0.3, 0.4, 0.5, 0.62, 0.8, 1.0])
    boom = _u(rng, 0.28, 0.38)
    r = radius * np.array([0.3, 0.62, 0.85, 0.98, 1.0, 0.95, 0.75, 0.55, 0.42 + boom * 0.3, boom + 0.05, boom])
    y = radius * np.array([-0.25, -0.12, -0.04, 0, 0, 0, 0.06, 0.15, 0.25, 0.32, 0.35]) * _u(rng, 0.6, 1.2)
    body = Body((length / 2 - u * length).astype(F), y.astype(F), r.astype(F))
    parts.add("fuselage", body.node())

    semi = span / 2
    root = _u(rng, 0.85, 1.25)
    kink, kink_chord, taper = _u(rng, 0.4, 0.6), _u(rng, 0.8, 0.95), _u(rng, 0.32, 0.5)
    outline = _double_taper(semi, root, kink, kink_chord, taper, np.deg2rad(_u(rng, -1, 2)))
    root_z = body.nose - length * _u(rng, 0.28, 0.34)
    winglet = _u(rng, 0.4, 0.7) if rng.random() < 0.5 else 0.0
    _jet_wing(parts, rng, sizes, outline, 0.14, [0, radius * _u(rng, 0.55, 0.8), root_z], np.deg2rad(_u(rng, 2, 4.5)),
              winglet)

    tail = _pick(rng, ["t", "conventional"], p=[0.7, 0.3])
    spec = _tail_spec(rng, tail, _u(rng, 1.0, 1.4), _u(rng, 0.8, 1.1), _u(rng, 1.2, 1.7), _u(rng, 0.45, 0.65), False)
    _tail(parts, rng, body, sizes, spec)
    parts.add("cockpit", Ellipsoid(np.array([radius * 0.72, radius * 0.62, length * _u(rng, 0.13, 0.17)], F))
              .at([0, radius * 0.5, body.nose - length * _u(rng, 0.16, 0.2)]))
    gear = rng.random() < 0.5
    if gear:   # one main wheel half out of the pod
        wheel = radius * _u(rng, 0.5, 0.65)
        z = root_z - root * 0.2
        yc, rc = body.at(z)
        parts.add("landing_gear", _gear_leg([0, yc - rc * 0.5, z], yc - rc - wheel * 0.6, wheel, 1, sizes))
    return {"length": length, "radius": radius, "span": span, "root_chord": root, "winglet": winglet, "tail": tail,
            "gear": bool(gear)}


_BUILDERS = {"airliner": _airliner, "bizjet": _bizjet, "fighter": _fighter, "propeller": _propeller_plane,
             "glider": _glider}


def build(seed: int) -> Shape:
    """The airplane of this seed, in raw units (see the module docstring)."""
    rng = shape_rng("airplane", seed)
    family = _pick(rng, FAMILIES, p=[0.26, 0.14, 0.24, 0.24, 0.12])
    parts = Parts()
    params = {"family": family} | _BUILDERS[family](parts, rng)
    shape = Shape("airplane", seed, family, parts.parts, blend=0.004 * params["span"], params=params)
    lift = -_lowest(shape)
    shape.parts = [Part(p.label, p.instance, p.node.at([0, lift, 0])) for p in shape.parts]
    return shape


def _lowest(shape: Shape, n: int = 64) -> float:
    """Height of the shape's lowest point. From points p on a plane below it, the surface
    is no lower than p_y + sdf(p) (a nearest surface point is at most sdf(p) above p),
    and directly under the lowest point that bound is met."""
    lo, hi = shape.raw_bounds()
    below = lo[1] - 0.25 * float(np.max(hi - lo))
    x, z = np.meshgrid(np.linspace(lo[0], hi[0], n, dtype=F), np.linspace(lo[2], hi[2], n, dtype=F))
    p = np.stack([x.ravel(), np.full(n * n, below, F), z.ravel()], -1)
    return below + float(shape.sdf(p).min())
