"""Signed distance primitives and the part-labelled shape they build.

Every node maps query points `p` of shape (N, 3), float32, to signed distances (N,):
negative inside, positive outside, in the node's own length unit. Primitives are exact
SDFs (the ellipsoid and the smooth blends are tight bounds that keep the sign exact),
so occupancy (`sdf < 0`) is exact everywhere.

A `Shape` is a list of `Part`s, each a semantic label, an instance index and one SDF
node; the shape's SDF is the smooth union of its parts, and the part that owns a point
is the one with the smallest part SDF there. `Shape.normalized()` puts it in the
canonical frame of DESIGN.md: centred on its bounding box, longest side 1.8.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

F = np.float32


def _length(v: np.ndarray) -> np.ndarray:
    """Row norms of (N, k); einsum is several times faster than a sum over the last axis."""
    return np.sqrt(np.einsum("ij,ij->i", v, v))


def _max_col(v: np.ndarray) -> np.ndarray:
    """Row maxima of (N, k) for small k, without numpy's slow last-axis reduction."""
    out = v[:, 0]
    for k in range(1, v.shape[1]):
        out = np.maximum(out, v[:, k])
    return out


def rotation(yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """Rotation matrix (3, 3): roll about z, then pitch about x, then yaw about y (radians)."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cx, sx = np.cos(pitch), np.sin(pitch)
    cz, sz = np.cos(roll), np.sin(roll)
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return (ry @ rx @ rz).astype(F)


def frame_from_axis(axis: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) taking local +y onto the unit vector `axis`."""
    y = np.asarray(axis, F) / max(np.linalg.norm(axis), 1e-9)
    helper = np.array([1, 0, 0], F) if abs(y[0]) < 0.9 else np.array([0, 0, 1], F)
    x = np.cross(helper, y)
    x /= np.linalg.norm(x)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=1).astype(F)


class Node:
    """An SDF node. Subclasses implement `sdf` and `bounds` (world AABB, lo and hi (3,))."""

    def sdf(self, p: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def at(self, t, R: np.ndarray | None = None) -> "Node":
        """This node rotated by R then moved to t."""
        return Placed(self, np.asarray(t, F), np.eye(3, dtype=F) if R is None else np.asarray(R, F))

    def mirrored_x(self) -> "Node":
        return Mirrored(self)


@dataclass
class Placed(Node):
    node: Node
    t: np.ndarray
    R: np.ndarray

    def sdf(self, p):
        return self.node.sdf((p - self.t) @ self.R)  # R^T (p - t), row-vector form

    def bounds(self):
        lo, hi = self.node.bounds()
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])], F)
        world = corners @ self.R.T + self.t
        return world.min(0), world.max(0)


@dataclass
class Mirrored(Node):
    """Reflection about the x = 0 plane."""
    node: Node

    def sdf(self, p):
        return self.node.sdf(p * np.array([-1, 1, 1], F))

    def bounds(self):
        lo, hi = self.node.bounds()
        return np.array([-hi[0], lo[1], lo[2]], F), np.array([-lo[0], hi[1], hi[2]], F)


# ---------------------------------------------------------------- primitives (local frame)

@dataclass
class RoundBox(Node):
    """Box of half extents `half` (3,) with edges rounded by `radius` (inside the extents)."""
    half: np.ndarray
    radius: float = 0.0

    def sdf(self, p):
        r = min(self.radius, float(np.min(self.half)) * 0.999)
        q = np.abs(p) - (np.asarray(self.half, F) - r)
        outside = _length(np.maximum(q, 0.0))
        inside = np.minimum(_max_col(q), 0.0)
        return outside + inside - r

    def bounds(self):
        h = np.asarray(self.half, F)
        return -h, h


@dataclass
class Cylinder(Node):
    """Cylinder along local y: radius, half height, edge rounding."""
    radius: float
    half_height: float
    rounding: float = 0.0

    def sdf(self, p):
        r = min(self.rounding, self.radius * 0.999, self.half_height * 0.999)
        d = np.stack([_length(p[:, [0, 2]]) - (self.radius - r), np.abs(p[:, 1]) - (self.half_height - r)], -1)
        return np.minimum(_max_col(d), 0.0) + _length(np.maximum(d, 0.0)) - r

    def bounds(self):
        h = np.array([self.radius, self.half_height, self.radius], F)
        return -h, h


@dataclass
class Cone(Node):
    """Capped cone (frustum) along local y from radius `r_bottom` at -h to `r_top` at +h."""
    r_bottom: float
    r_top: float
    half_height: float

    def sdf(self, p):
        # Exact capped-cone distance in the (radial, height) half plane.
        h, r1, r2 = self.half_height, self.r_bottom, self.r_top
        q = np.stack([_length(p[:, [0, 2]]), p[:, 1]], -1)
        k1 = np.array([r2, h], F)
        k2 = np.array([r2 - r1, 2.0 * h], F)
        ca = np.stack([q[:, 0] - np.minimum(q[:, 0], np.where(q[:, 1] < 0, r1, r2)), np.abs(q[:, 1]) - h], -1)
        t = np.clip(((k1 - q) @ k2) / float(k2 @ k2), 0.0, 1.0)
        cb = q - k1 + t[:, None] * k2
        s = np.where((cb[:, 0] < 0) & (ca[:, 1] < 0), -1.0, 1.0)
        return (s * np.sqrt(np.minimum(np.einsum("ij,ij->i", ca, ca), np.einsum("ij,ij->i", cb, cb)))).astype(F)

    def bounds(self):
        r = max(self.r_bottom, self.r_top)
        h = np.array([r, self.half_height, r], F)
        return -h, h


@dataclass
class Ellipsoid(Node):
    """Ellipsoid of semi-axes `radii` (3,); distance is the usual tight bound, sign exact."""
    radii: np.ndarray

    def sdf(self, p):
        r = np.asarray(self.radii, F)
        k0 = _length(p / r)
        k1 = _length(p / (r * r))
        return (k0 * (k0 - 1.0) / np.maximum(k1, 1e-9)).astype(F)

    def bounds(self):
        r = np.asarray(self.radii, F)
        return -r, r


@dataclass
class Torus(Node):
    """Torus in the local xz plane: ring radius `major`, tube radius `minor`."""
    major: float
    minor: float

    def sdf(self, p):
        q = np.stack([_length(p[:, [0, 2]]) - self.major, p[:, 1]], -1)
        return _length(q) - self.minor

    def bounds(self):
        r = self.major + self.minor
        return np.array([-r, -self.minor, -r], F), np.array([r, self.minor, r], F)


@dataclass
class Tube(Node):
    """Tube swept along a polyline `points` (K, 3) in world units, radius per point (K,) or scalar.

    A capsule is a two-point tube. The distance to a polyline is the minimum over its
    segments, so the SDF is exact for a constant radius.
    """
    points: np.ndarray
    radius: np.ndarray | float

    def __post_init__(self):
        self.points = np.asarray(self.points, F)
        self.radii = np.broadcast_to(np.asarray(self.radius, F), (len(self.points),)).astype(F)

    def sdf(self, p):
        a, b = self.points[:-1], self.points[1:]
        ra, rb = self.radii[:-1], self.radii[1:]
        best = np.full(len(p), np.inf, F)
        for i in range(len(a)):  # segments are few (< 40); points are many
            ab = b[i] - a[i]
            ap = p - a[i]
            t = np.clip((ap @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
            d = _length(ap - t[:, None] * ab) - (ra[i] + (rb[i] - ra[i]) * t)
            np.minimum(best, d, out=best)
        return best

    def bounds(self):
        r = float(self.radii.max())
        return self.points.min(0) - r, self.points.max(0) + r


def Capsule(a, b, radius: float) -> Tube:
    return Tube(np.stack([np.asarray(a, F), np.asarray(b, F)]), radius)


# ---------------------------------------------------------------- operations

def smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum with blend radius k (k = 0 is the plain minimum)."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


@dataclass
class Union(Node):
    children: list[Node]
    blend: float = 0.0

    def sdf(self, p):
        d = self.children[0].sdf(p)
        for c in self.children[1:]:
            d = smooth_min(d, c.sdf(p), self.blend)
        return d

    def bounds(self):
        los, his = zip(*(c.bounds() for c in self.children))
        return np.min(los, 0) - self.blend, np.max(his, 0) + self.blend


@dataclass
class Subtract(Node):
    """`base` with `cut` removed."""
    base: Node
    cut: Node

    def sdf(self, p):
        return np.maximum(self.base.sdf(p), -self.cut.sdf(p))

    def bounds(self):
        return self.base.bounds()


@dataclass
class Part:
    label: str      # semantic label, one of LABELS
    instance: int   # index among the shape's parts with the same label
    node: Node


class Parts:
    """Collects parts, numbering instances of each label."""

    def __init__(self):
        self.parts: list[Part] = []

    def add(self, label: str, *nodes: Node, blend: float = 0.0):
        instance = sum(p.label == label for p in self.parts)
        node = nodes[0] if len(nodes) == 1 else Union(list(nodes), blend)
        self.parts.append(Part(label, instance, node))

    def rotate(self, R: np.ndarray):
        """Turn every part about the origin."""
        self.parts = [Part(p.label, p.instance, p.node.at(np.zeros(3, F), R)) for p in self.parts]

    def pair(self, label: str, right: Node):
        """A part on the right (+x), then its mirror image on the left."""
        self.add(label, right)
        self.add(label, right.mirrored_x())


LABELS = (
    # chairs
    "seat", "back", "leg", "arm", "stretcher", "runner", "column", "base", "wheel",
    # lamps
    "lamp_base", "pole", "lamp_arm", "joint", "shade", "bulb", "canopy", "cord",
    # airplanes
    "fuselage", "wing", "horizontal_tail", "vertical_tail", "engine", "propeller", "cockpit", "landing_gear",
    # imported meshes carry no labels
    "unlabelled",
)
LABEL_ID = {name: i for i, name in enumerate(LABELS)}


@dataclass
class Shape:
    """A part-labelled shape. `scale` and `offset` map raw to canonical: x = scale * raw + offset."""
    category: str
    seed: int
    family: str
    parts: list[Part]
    blend: float = 0.0
    params: dict = field(default_factory=dict)
    scale: float = 1.0
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3, F))

    def _raw(self, p: np.ndarray) -> np.ndarray:
        return (np.asarray(p, F) - self.offset) / self.scale

    def part_sdf(self, p: np.ndarray, cull: float | None = None) -> np.ndarray:
        """Signed distance to each part, (N, P). With `cull`, points farther than `cull`
        (canonical units) outside a part's bounding box get `cull` instead of the exact
        distance, which is all a mesher needs and far cheaper."""
        raw = self._raw(p)
        out = np.empty((len(raw), len(self.parts)), F)
        columns = raw.T.copy()  # contiguous x, y, z for the box tests
        for j, part in enumerate(self.parts):
            if cull is None:
                out[:, j] = part.node.sdf(raw) * self.scale
                continue
            lo, hi = part.node.bounds()
            margin = cull / self.scale
            near = (columns[0] >= lo[0] - margin) & (columns[0] <= hi[0] + margin)
            for k in (1, 2):
                near &= (columns[k] >= lo[k] - margin) & (columns[k] <= hi[k] + margin)
            out[:, j] = cull
            if near.any():
                out[near, j] = np.minimum(part.node.sdf(raw[near]) * self.scale, cull)
        return out

    def sdf(self, p: np.ndarray, cull: float | None = None) -> np.ndarray:
        """Signed distance of the whole shape (N,), canonical units."""
        return self.combine(self.part_sdf(p, cull))

    def combine(self, part_sdf: np.ndarray) -> np.ndarray:
        """Shape SDF (N,) from part SDFs (N, P): the smooth union of the parts."""
        d = part_sdf[:, 0]
        for j in range(1, part_sdf.shape[1]):
            d = smooth_min(d, part_sdf[:, j], self.blend * self.scale)
        return d

    def occupancy(self, p: np.ndarray) -> np.ndarray:
        return self.sdf(p) < 0

    def raw_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        los, his = zip(*(part.node.bounds() for part in self.parts))
        return np.min(los, 0), np.max(his, 0)

    @property
    def labels(self) -> list[str]:
        return [p.label for p in self.parts]

    def without(self, keep: np.ndarray) -> "Shape":
        """The shape with only the parts where `keep` (P,) bool is true."""
        return replace(self, parts=[p for p, k in zip(self.parts, keep) if k])

    def normalized(self, res: int = 65) -> "Shape":
        """The same shape in the canonical frame: centred on its bounding box, longest side 1.8.

        The box is that of the zero level set, measured by marching cubes on a coarse-to-fine
        `res`^3 grid over the primitives' bounds (vertices interpolate the SDF, so it is
        accurate far below one grid step)."""
        from skimage.measure import marching_cubes

        from ..surface import refine_field

        raw = replace(self, scale=1.0, offset=np.zeros(3, F))
        lo, hi = raw.raw_bounds()
        pad = (hi - lo) * 0.03 + 1e-3
        lo, hi = lo - pad, hi + pad
        cull = float(np.max(hi - lo)) / 8
        field = refine_field(lambda p: raw.sdf(p, cull=cull), res, lo, hi)
        if field.min() >= 0:
            raise ValueError(f"{self.category} seed {self.seed}: the shape is empty")
        verts = marching_cubes(field, 0.0, spacing=tuple((hi - lo) / (res - 1)))[0] + lo
        box_lo, box_hi = verts.min(0), verts.max(0)
        s = 1.8 / float(np.max(box_hi - box_lo))
        return replace(self, scale=s, offset=(-(box_lo + box_hi) * 0.5 * s).astype(F))


@dataclass
class Slab(Node):
    """Rounded rectangle (half extents hx, hz, corner radius `corner`) in local xz, extruded
    along y by `half_height`, edges rounded by `rounding`. A disc when corner = hx = hz."""
    hx: float
    hz: float
    half_height: float
    corner: float = 0.0
    rounding: float = 0.0

    def sdf(self, p):
        r = min(self.rounding, self.half_height * 0.999, self.hx * 0.999, self.hz * 0.999)
        hx, hz = self.hx - r, self.hz - r
        c = min(self.corner, hx, hz)
        q = np.abs(p[:, [0, 2]]) - np.array([hx - c, hz - c], F)
        d2 = _length(np.maximum(q, 0.0)) + np.minimum(_max_col(q), 0.0) - c
        w = np.stack([d2, np.abs(p[:, 1]) - (self.half_height - r)], -1)
        return np.minimum(_max_col(w), 0.0) + _length(np.maximum(w, 0.0)) - r

    def bounds(self):
        h = np.array([self.hx, self.half_height, self.hz], F)
        return -h, h


@dataclass
class Band(Node):
    """A band swept along a polyline `points` (K, 2) in local xy: the curve thickened by
    `thickness`, extruded along local z by `half_width`, edges rounded by `rounding`.
    Exact: the distance to a polyline, extruded."""
    points: np.ndarray
    thickness: float
    half_width: float
    rounding: float = 0.0

    def __post_init__(self):
        self.points = np.asarray(self.points, F)

    def sdf(self, p):
        r = min(self.rounding, self.thickness * 0.499, self.half_width * 0.999)
        xy = p[:, :2]
        best = np.full(len(p), np.inf, F)
        for a, b in zip(self.points[:-1], self.points[1:]):
            ab, ap = b - a, xy - a
            t = np.clip((ap @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
            np.minimum(best, _length(ap - t[:, None] * ab), out=best)
        w = np.stack([best - (self.thickness * 0.5 - r), np.abs(p[:, 2]) - (self.half_width - r)], -1)
        return np.minimum(_max_col(w), 0.0) + _length(np.maximum(w, 0.0)) - r

    def bounds(self):
        t = self.thickness * 0.5
        lo, hi = self.points.min(0) - t, self.points.max(0) + t
        return np.array([lo[0], lo[1], -self.half_width], F), np.array([hi[0], hi[1], self.half_width], F)


def curve(control: np.ndarray, samples: int = 16) -> np.ndarray:
    """Smooth polyline (samples, D) through a few control points (K, D): Catmull-Rom."""
    c = np.asarray(control, F)
    c = np.concatenate([2 * c[:1] - c[1:2], c, 2 * c[-1:] - c[-2:-1]])
    seg = len(c) - 3
    t = np.linspace(0, seg, samples, dtype=F)
    i = np.minimum(t.astype(int), seg - 1)
    u = (t - i)[:, None]
    p0, p1, p2, p3 = c[i], c[i + 1], c[i + 2], c[i + 3]
    return 0.5 * (2 * p1 + (p2 - p0) * u + (2 * p0 - 5 * p1 + 4 * p2 - p3) * u ** 2
                  + (3 * p1 - p0 - 3 * p2 + p3) * u ** 3)


def polygon_distance(u: np.ndarray, v: np.ndarray, vertices: np.ndarray, closed: bool, fill: bool) -> np.ndarray:
    """Distance (N,) from planar points (u, v), each (N,), to the polyline `vertices` (K, 2),
    back to its first vertex when `closed`; with `fill`, negative inside (crossing number
    along +u). Separate coordinate columns: this loop is the hot path of lamp and wing meshing."""
    best = np.full(len(u), np.inf, F)
    inside = np.zeros(len(u), bool)
    pts = np.asarray(vertices).tolist()
    for (au, av), (bu, bv) in (zip(pts, pts[1:] + pts[:1]) if closed else zip(pts[:-1], pts[1:])):
        eu, ev = bu - au, bv - av
        du, dv = u - au, v - av
        t = np.clip((du * eu + dv * ev) * (1.0 / max(eu * eu + ev * ev, 1e-12)), 0.0, 1.0)
        du -= t * eu
        dv -= t * ev
        np.minimum(best, du * du + dv * dv, out=best)
        if fill and ev != 0:
            inside ^= ((av > v) != (bv > v)) & (u < au + (v - av) * (eu / ev))
    best = np.sqrt(best)
    return np.where(inside, -best, best) if fill else best


@dataclass
class Lathe(Node):
    """Surface of revolution about local y of a profile polyline (K, 2) of (radius, height).

    With `thickness` > 0 the profile curve itself is thickened into a wall (an open shell
    such as a lamp shade). With thickness 0 the profile must start and end on the axis
    (radius 0) and the region it closes with the axis is revolved into a solid.
    The profile must not cross itself. Exact: the distance to a surface of revolution is
    the distance in its half plane."""
    profile: np.ndarray
    thickness: float = 0.0

    def __post_init__(self):
        self.profile = np.asarray(self.profile, F)

    def sdf(self, p):
        qr, qy = np.sqrt(p[:, 0] ** 2 + p[:, 2] ** 2), p[:, 1]
        # the closing edge of a solid profile lies on the axis and is never crossed
        d = polygon_distance(qr, qy, self.profile, closed=False, fill=self.thickness <= 0)
        return d - F(self.thickness * 0.5) if self.thickness > 0 else d.astype(F)

    def bounds(self):
        t = self.thickness * 0.5
        r = float(self.profile[:, 0].max()) + t
        return (np.array([-r, self.profile[:, 1].min() - t, -r], F),
                np.array([r, self.profile[:, 1].max() + t, r], F))
