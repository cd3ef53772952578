"""From an SDF shape to what the networks learn from: a part-labelled mesh and point samples.

All coordinates are canonical (the shape fits in [-0.9, 0.9]^3); meshes live on the
grid over [-1, 1]^3.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from skimage.measure import marching_cubes

from .shapes.sdf import Shape

F = np.float32
BOX = 1.0  # meshing grid spans [-BOX, BOX]^3


@dataclass
class Mesh:
    """Triangle mesh with one part index per face (index into the shape's parts, -1: none)."""
    vertices: np.ndarray   # (V, 3) float32
    faces: np.ndarray      # (F, 3) int32
    face_part: np.ndarray  # (F,) int16
    normals: np.ndarray | None = None  # (V, 3) area-weighted vertex normals, made on first use

    def vertex_normals(self) -> np.ndarray:
        if self.normals is None:
            n = np.cross(*(self.vertices[self.faces[:, k]] - self.vertices[self.faces[:, 0]] for k in (1, 2)))
            out = np.zeros_like(self.vertices)
            for k in range(3):
                np.add.at(out, self.faces[:, k], n)
            self.normals = out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)
        return self.normals

    def face_normals(self) -> np.ndarray:
        v = self.vertices[self.faces]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)

    def face_areas(self) -> np.ndarray:
        v = self.vertices[self.faces]
        return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)

    def subset(self, face_mask: np.ndarray) -> "Mesh":
        return Mesh(self.vertices, self.faces[face_mask], self.face_part[face_mask], self.vertex_normals())


def grid_points(res: int, lo=-BOX, hi=BOX) -> np.ndarray:
    """Nodes of the res^3 grid over the box [lo, hi] (scalars or (3,)), (res^3, 3), x slowest."""
    lo, hi = np.broadcast_to(np.asarray(lo, F), (3,)), np.broadcast_to(np.asarray(hi, F), (3,))
    axes = [np.linspace(lo[i], hi[i], res, dtype=F) for i in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def grid_levels(res: int, coarsest: int = 17) -> list[int]:
    """Nested grid sizes from `coarsest` to `res` (each 2^k + 1, so every coarse node is a fine node)."""
    if res < coarsest or (res - 1) & (res - 2):
        raise ValueError(f"grid size must be 2^k + 1 and at least {coarsest}, got {res}")
    levels = [res]
    while levels[-1] > coarsest:
        levels.append((levels[-1] - 1) // 2 + 1)
    return levels[::-1]


def upsample(grid: np.ndarray, fine: int, ties_up: bool = False) -> np.ndarray:
    """Nearest-node upsampling of a (c, c, c) grid to (fine, fine, fine), fine = 2c - 1: fine
    node n takes coarse node n // 2, or (n + 1) // 2 with `ties_up` (a broadcast copy;
    fancy indexing was 4x slower)."""
    c = len(grid)
    blocks = np.broadcast_to(grid[:, None, :, None, :, None], (c, 2, c, 2, c, 2)).reshape(2 * c, 2 * c, 2 * c)
    start = int(ties_up)
    return np.ascontiguousarray(blocks[start:start + fine, start:start + fine, start:start + fine])


def refine_field(evaluate, res: int, lo=-BOX, hi=BOX, coarsest: int = 17) -> np.ndarray:
    """A field (res, res, res) on the grid over [lo, hi], exact near its zero level set, coarse beyond.

    Coarse to fine: `evaluate(points (N, 3)) -> (N,)` runs on the whole coarsest grid, then
    on each finer level only at nodes whose nearest coarser node lies within one coarse
    cell diagonal of the surface; a distance field is 1-Lipschitz, so the other nodes
    keep the sign of that coarser node."""
    lo, hi = np.broadcast_to(np.asarray(lo, F), (3,)), np.broadcast_to(np.asarray(hi, F), (3,))
    levels = grid_levels(res, coarsest)
    field = evaluate(grid_points(levels[0], lo, hi)).reshape((levels[0],) * 3).astype(F)
    for coarse, fine in zip(levels[:-1], levels[1:]):
        field = upsample(field, fine, ties_up=True)
        band = float(np.linalg.norm((hi - lo) / (coarse - 1)))
        idx = np.nonzero(np.abs(field) < band)
        axes = [np.linspace(lo[i], hi[i], fine, dtype=F) for i in range(3)]
        field[idx] = evaluate(np.stack([axes[i][idx[i]] for i in range(3)], -1))
    return field


def sdf_grid(shape: Shape, res: int = 129) -> np.ndarray:
    """Shape SDF on the res^3 grid (res = 2^k + 1), exact near the surface."""
    return refine_field(lambda p: shape.sdf(p, cull=0.25), res)


def field_mesh(field: np.ndarray, level: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Marching cubes on a field sampled on the [-BOX, BOX]^3 grid -> (vertices, faces).

    For a field negative inside (an SDF), faces wind counter-clockwise seen from outside.
    Only the box around the inside (one node wider) is marched: the same triangles, and a
    shape that fills half the grid's box costs half. Where the inside reaches the grid's
    edge, the surface is closed by a flat cap on the box's face, so the mesh is always
    watertight."""
    res = field.shape[0]
    step = 2 * BOX / (res - 1)
    inside = field < level
    if not inside.any():
        raise ValueError("the field has no inside: no surface to extract")
    box = []
    for axis in range(3):
        hit = np.flatnonzero(inside.any(axis=tuple(a for a in range(3) if a != axis)))
        box.append(slice(max(hit[0] - 1, 0), min(hit[-1] + 2, res)))
    # a layer of outside beyond the grid's edge, where the block reaches it
    pad = [(int(b.start == 0), int(b.stop == res)) for b in box]
    block = np.pad(field[tuple(box)], pad, constant_values=level + 1.0)
    verts, faces, _, _ = marching_cubes(block, level, spacing=(step, step, step), allow_degenerate=False)
    verts = verts + step * np.array([b.start - p[0] for b, p in zip(box, pad)]) - BOX
    return np.clip(verts, -BOX, BOX).astype(F), faces.astype(np.int32)   # the caps onto the box's faces


def shape_mesh(shape: Shape, res: int = 129, max_faces: int | None = None) -> Mesh:
    """Part-labelled mesh of a shape: each face belongs to the part nearest its centroid.

    With `max_faces`, the marching-cubes mesh is decimated (quadric error) to about that
    many faces first; far fewer faces render much faster and look the same at 256^2."""
    verts, faces = field_mesh(sdf_grid(shape, res))
    if max_faces is not None and len(faces) > max_faces:
        verts, faces = decimate(verts, faces, max_faces)
    face_part = nearest_part(shape)(verts[faces].mean(1)).astype(np.int16)
    return Mesh(verts, faces, face_part)


def decimate(verts: np.ndarray, faces: np.ndarray, max_faces: int, agg: float = 7.0) -> tuple[np.ndarray, np.ndarray]:
    """Quadric-error decimation to about `max_faces` faces (fast-simplification; `agg`, its
    aggressiveness: higher is faster and a little coarser)."""
    import fast_simplification

    v, f = fast_simplification.simplify(verts, faces, 1.0 - max_faces / len(faces), agg=agg)
    return v.astype(F), f.astype(np.int32)


def simplify(verts: np.ndarray, faces: np.ndarray, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Edge-collapse decimation to at most `max_faces` faces (meshoptimizer), for decoded
    meshes: each collapse moves a vertex onto a neighbour, so the vertices left are marching
    cubes' own. On a chair's 129^3 mesh it is about 3 times faster than `decimate`, as close to
    the full mesh, and leaves fewer pinches for the watertight repair (docs/shape_decoder.md,
    "Session 57"). The corpus's meshes keep `decimate`: its sketches are drawn from them."""
    from meshoptimizer import simplify as collapse

    indices = np.ascontiguousarray(faces, np.uint32).reshape(-1)
    kept = np.zeros_like(indices)
    # no error bound (1 is the mesh's whole extent): the face budget alone says when to stop
    count = collapse(kept, indices, np.ascontiguousarray(verts, F), target_index_count=3 * max_faces, target_error=1.0)
    used, faces = np.unique(kept[:count], return_inverse=True)
    return np.ascontiguousarray(verts[used], F), faces.reshape(-1, 3).astype(np.int32)


def surface_samples(mesh: Mesh, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area-uniform surface points (count, 3), their unit normals (count, 3) and part indices (count,)."""
    areas = mesh.face_areas()
    face = rng.choice(len(areas), size=count, p=areas / areas.sum())
    u, v = rng.random(count, dtype=F), rng.random(count, dtype=F)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    tri = mesh.vertices[mesh.faces[face]]
    points = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    return points.astype(F), mesh.face_normals()[face].astype(F), mesh.face_part[face]


@dataclass
class ShapeSamples:
    """What one shape contributes to the corpus, all canonical coordinates."""
    uniform_points: np.ndarray   # (U, 3) in [-1, 1]^3
    uniform_sdf: np.ndarray      # (U,)
    near_points: np.ndarray      # (N, 3) surface points jittered by N(0, sigma^2)
    near_sdf: np.ndarray         # (N,)
    surface_points: np.ndarray   # (S, 3)
    surface_normals: np.ndarray  # (S, 3) unit, outward
    surface_part: np.ndarray     # (S,) part index

    def arrays(self) -> dict[str, np.ndarray]:
        """Compact on-disk form: float16 positions and distances (1e-3 precision in [-1, 1]
        is far below the meshing step), uint8 part indices."""
        out = {k: v.astype(np.float16) for k, v in vars(self).items() if v.dtype.kind == "f"}
        out["surface_part"] = self.surface_part.astype(np.uint8)
        return out


def sample_shape(sdf, part_of, mesh: Mesh, rng: np.random.Generator, uniform: int = 8192,
                 near: int = 16384, surface: int = 8192, sigmas: tuple[float, ...] = (0.01, 0.04)) -> ShapeSamples:
    """Occupancy samples (uniform and near-surface, with their SDF) and labelled surface points.

    `sdf(points) -> (N,)` and `part_of(points) -> (N,)` part indices describe the shape;
    `mesh` is its surface."""
    uniform_points = rng.uniform(-BOX, BOX, size=(uniform, 3)).astype(F)
    base, _, _ = surface_samples(mesh, near, rng)
    sigma = np.array(sigmas, F)[rng.integers(0, len(sigmas), near)]
    near_points = np.clip(base + rng.normal(size=base.shape).astype(F) * sigma[:, None], -BOX, BOX)
    surface_points, surface_normals, _ = surface_samples(mesh, surface, rng)
    return ShapeSamples(uniform_points, sdf(uniform_points), near_points, sdf(near_points),
                        surface_points, surface_normals, part_of(surface_points).astype(np.int16))


def nearest_part(shape: Shape):
    """part_of for a procedural shape: the part with the smallest SDF owns a point."""
    return lambda p: np.argmin(shape.part_sdf(p, cull=0.1), axis=1)
