"""From a decoded latent to a part-labelled triangle mesh, fast on a CPU, and mesh export.

Coarse to fine: the occupancy logits are evaluated on a coarse grid, then, level by level,
only at the corners of the cells whose corners disagree (the surface passes through them),
following the surface from cell to cell; marching cubes runs on the finest level. Each face
gets the part that the decoder's part fields rank highest at its centroid (or, for live
meshes, at the finest grid node nearest it, asked while the field was evaluated), after
decimation.
"""
from __future__ import annotations

import copy
import io
import json
import struct
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from .data.surface import BOX, Mesh, field_mesh, grid_levels, grid_points, simplify, upsample
from .watertight import decimate_closed

F = np.float32
FAR = 20.0  # logit given to nodes far from the surface (only their sign matters)
LEVEL_NUDGE = 1e-5


def off_the_level(field: np.ndarray) -> np.ndarray:
    """`field` (in place) with every node within LEVEL_NUDGE of the level 0 held that far from
    it, on its own side (at the level counts as outside, as `field_mesh`'s inside does). A
    logit at the level, or a rounding from it (bfloat16), puts a vertex on the node for each
    cell edge around it: merged by position, as a file reader does, they pinch into an edge
    that four faces share. Only the network's field is nudged: a generated shape's SDF meshes
    as it always has, so the corpus and its renders do not change."""
    near = np.abs(field) < LEVEL_NUDGE
    field[near] = np.where(field[near] < 0, -LEVEL_NUDGE, LEVEL_NUDGE)
    return field


def pad_rows(a: np.ndarray, multiple: int, value: float = 0.0) -> np.ndarray:
    """`a` with rows of `value` appended up to a multiple of `multiple` rows."""
    extra = -len(a) % multiple
    return a if extra == 0 else np.concatenate([a, np.full((extra, *a.shape[1:]), value, a.dtype)])


# where the padding of a batch of query points goes: outside every part's window, so the
# decoder spends no network evaluation on it (the origin, inside several windows, cost a
# full point's work for every padding row)
NOWHERE = 1e3
# a batch of query points is `chunk` points, or the last of a call a multiple of this: a few
# batch shapes (the matrix kernels are generated for each new one), and the surface-following
# levels' many small calls are not padded to a whole chunk each
BATCH_STEP = 512


class Cancelled(Exception):
    """A meshing job stopped part way because nobody wants its result any more."""


def refine_occupancy(evaluate, res: int, coarsest: int = 33, near=None, band: float | Sequence[float] = 0.0) -> np.ndarray:
    """Occupancy logits (res, res, res) on the [-BOX, BOX]^3 grid, exact where the surface is.

    `evaluate(points (N, 3)) -> logits (N,)` (positive inside) makes the coarsest level;
    `near` (by default `evaluate`) the finer ones, whose points all lie by the surface.
    Each finer level follows the surface: it starts from the fine cells of the coarse cells
    whose corners disagree and asks the corners of every fine cell whose corners disagree
    (asked, or guessed from the nearest coarse node), again and again, until no such cell has
    a guessed corner. So every cell that the surface crosses is exact, even where it leaves
    the coarse cells it was seen in, and few nodes beside it are asked. Thin parts that fall
    between the nodes of the coarsest grid can be missed, so `coarsest` should resolve them,
    or `band` catch them: in the coarse cells where some corner's logit exceeds -band (a thin
    part that passes between the nodes still raises the field around it) the fine nodes at
    the centres of the cell and of its faces are asked, and the surface is followed from
    whatever they find. One band for every level, or one per level from the coarsest (the
    last one holds for the rest).
    No node is asked twice: a fine node on a coarse node keeps that node's logit."""
    near = near or evaluate
    levels = grid_levels(res, coarsest)
    field = evaluate(grid_points(levels[0])).reshape((levels[0],) * 3).astype(F)
    known = np.ones(field.shape, bool)   # nodes whose logit was asked (the others hold +-FAR)
    bands = list(band) if isinstance(band, Sequence) else [band]
    for level, (coarse, fine) in enumerate(zip(levels[:-1], levels[1:])):
        corners = [field[i:coarse - 1 + i, j:coarse - 1 + j, k:coarse - 1 + k] for i, j, k in _CUBE]
        highest, lowest = np.maximum.reduce(corners), np.minimum.reduce(corners)
        crossed = (highest > 0) & (lowest <= 0)
        banded = (highest > -bands[min(level, len(bands) - 1)]) & (lowest <= 0) & ~crossed
        out = upsample(np.where(field > 0, F(FAR), F(-FAR)), fine)
        out[::2, ::2, ::2] = field                      # the coarse nodes, exact where they were asked
        asked = np.zeros(out.shape, bool)
        asked[::2, ::2, ::2] = known
        _follow_surface(out, asked, crossed, banded, near)
        field, known = out, asked
    return field


WALK_POINTS, WALK_RINGS = 256, 3   # see _follow_surface
_CUBE = np.array([(i, j, k) for i in (0, 1) for j in (0, 1) for k in (0, 1)])   # a cell's corners
# the fine nodes at the centre of a coarse cell and at the centres of its faces
_PROBES = np.array([(1, 1, 1), (0, 1, 1), (2, 1, 1), (1, 0, 1), (1, 2, 1), (1, 1, 0), (1, 1, 2)])


def _follow_surface(field: np.ndarray, asked: np.ndarray, crossed: np.ndarray, banded: np.ndarray, near) -> None:
    """One level of refine_occupancy, in place: `field` (n, n, n) holds the fine logits (asked
    where `asked`, guessed elsewhere); `crossed` and `banded` mark the coarse cells whose
    corners disagree and those in the band. Works on lists of node and cell ids (a cell by its
    lowest corner), so its cost follows the surface, not the grid."""
    n = len(field)
    flat, done = field.reshape(-1), asked.reshape(-1)
    inside = flat > 0
    strides = np.array([n * n, n, 1])
    corner = _CUBE @ strides
    axis = np.linspace(-BOX, BOX, n, dtype=F)
    scratch = np.zeros(n ** 3, bool)

    def distinct(ids):
        if len(ids) < 4096:
            return np.unique(ids)
        scratch[ids] = True   # a pass over the grid beats sorting a long list
        ids = np.flatnonzero(scratch)
        scratch[ids] = False
        return ids

    def fresh(nodes):
        """The distinct nodes among `nodes` not asked yet."""
        return distinct(nodes[~done[nodes]])

    def ask(nodes):
        """Ask `near` at fresh nodes; returns them."""
        if len(nodes):
            i, j, k = np.unravel_index(nodes, field.shape)
            flat[nodes] = near(np.stack([axis[i], axis[j], axis[k]], -1))
            done[nodes] = True
            inside[nodes] = flat[nodes] > 0
        return nodes

    def touching(nodes):
        """The cells with a corner among `nodes`."""
        # a node is the corner (0 or 1 along an axis) of a cell if it is not on that axis's last
        # (for corner 0) or first (for corner 1) plane of the grid
        sides = [((c <= n - 2), (c >= 1)) for c in np.unravel_index(nodes, field.shape)]
        return distinct(np.concatenate([nodes[sides[0][a] & sides[1][b] & sides[2][c]] - step
                                        for (a, b, c), step in zip(_CUBE, corner)]))

    corners_of = lambda cells: (cells[:, None] + corner).reshape(-1)
    lowest = lambda cells: (2 * np.stack(np.nonzero(cells), -1)) @ strides   # a coarse cell's lowest fine node
    found = ask(fresh((lowest(banded)[:, None] + _PROBES @ strides).reshape(-1)))
    # the 8 fine cells of a coarse cell have the corner offsets of its lowest fine node
    frontier = np.concatenate([corners_of(lowest(crossed)), touching(found)])
    while len(frontier):
        count = np.zeros(len(frontier), np.uint8)   # corners inside, asked or guessed
        for step in corner:
            count += inside[frontier + step]
        nodes = fresh(corners_of(frontier[(count > 0) & (count < 8)]))
        # where the surface leaves what the coarse grid saw (a wing thinner than its cells),
        # it is followed a cell a step; a batch of a few hundred points costs as much as a
        # few, so a short list takes the nodes around it too and the walk goes rings + 1
        # cells a step
        for _ in range(WALK_RINGS):
            if not 0 < len(nodes) < WALK_POINTS:
                break
            nodes = fresh(np.concatenate([nodes, corners_of(touching(nodes))]))
        frontier = touching(ask(nodes))


# exports, `sens infer`, `sens eval`: a 17^3 coarse grid, a band of 6 on its first two levels
# and 1 on the last (a thin part between the nodes is probed wherever the field rises near it,
# then followed). On 24 training latents at 129^3 (`sens bench mesh --latents table --shapes
# 8`) it gives the dense mesh's face count on 21, with 48-64 % fewer points than session 7's
# mesher (33^3, band 6 at every level, which also cut off an airplane's sliver: Chamfer 1.4e-3
# to the dense mesh, now 2.4e-5); the same 33^3 settings with this mesher give 22 for 1.5-2x
# the points. `sens eval shape`: mesh p50 124 / 334 / 146 ms against 125 / 479 / 180 with them
# (airplane / chair / lamp). A band of 0 on the last level lost slivers on 7 more.
EXACT_COARSEST = 17
EXACT_BAND = (6.0, 6.0, 1.0)
# the app's live meshes: a band of 3 on the coarsest level only; the finer levels follow the
# surface from what that found (`sens bench mesh --latents sketch`, docs/shape_decoder.md)
LIVE_COARSEST = 17
LIVE_BAND = (3.0, 0.0)


class LatentMesher:
    """Meshes latents with a decoder; one instance per decoder, reused across calls.

    `bfloat16`: the occupancy network runs in bfloat16 (about twice as fast on CPUs with
    AMX or AVX-512 BF16; the surface moves by a fraction of a grid cell), for live previews.
    `coarsest`, `band`: the coarse grid, and the logit band under which its cells are probed
    for thin parts (one band, or one per level: refine_occupancy).
    Without a band, parts thinner than a coarse cell that pass between its nodes and nowhere
    near the rest of the surface are lost (a chair's legs, an airplane's wing tips: Chamfer
    1e-2 to the dense mesh). Exports: EXACT_BAND, live meshes: LIVE_BAND.
    `grid_parts`: a face takes the part of the finest grid node nearest its centroid, asked
    while the field was evaluated, instead of asking the decoder at every centroid again
    (some 15 % faster; 90-98 % of the faces get the same part, the others lie on borders).
    `chunk`: points go to the network in batches of this many, the last of a call padded to a
    multiple of BATCH_STEP: the CPU's matrix kernels are generated (JIT) for every new batch
    shape, which costs more than the padding (a live mesh ran 1.5x slower with batches of
    varying size)."""

    def __init__(self, decoder, chunk: int = 4096, bfloat16: bool = False, grid_parts: bool = False,
                 band: float | Sequence[float] = EXACT_BAND, coarsest: int = EXACT_COARSEST):
        self.band, self.coarsest = band, coarsest
        self.points_asked = 0   # by every call so far (a measure of meshing work)
        self.network_seconds = 0.0   # spent in the network by every call so far
        self.stages: dict[str, float] = {}   # seconds per stage of the last mesh (MESH_STAGES)
        self.grid_parts = grid_parts
        self.decoder = decoder.eval()
        # the network that answers the points: the decoder, or a bfloat16 copy of it taken now
        # (casting native weights once beats autocast, which casts inputs and outputs per layer)
        self.network = copy.deepcopy(self.decoder).bfloat16() if bfloat16 else self.decoder
        self.chunk = chunk

    @torch.no_grad()
    def _prepare(self, z: torch.Tensor, present: torch.Tensor | None):
        z = z[None] if z.dim() == 2 else z
        if present is not None:
            present = present[None] if present.dim() == 1 else present
        return self.decoder.mix(z.float(), present)   # in float32: the Gaussians place every point

    @torch.no_grad()
    def _query(self, state, points: np.ndarray, with_parts: bool, check=None):
        """Logits (and with `with_parts` the part) of every point, a chunk at a time;
        `check()` runs before each chunk (it may raise to stop the job)."""
        film, g, present = state
        self.points_asked += len(points)
        started = time.perf_counter()
        logits, parts = [], []
        for i in range(0, len(points), self.chunk):
            if check is not None:
                check()
            x = torch.from_numpy(pad_rows(points[i:i + self.chunk], min(self.chunk, BATCH_STEP), NOWHERE))[None]
            n = min(self.chunk, len(points) - i)
            out = self.network.occupancy(film, g, present, x, with_parts=with_parts)
            if with_parts:
                logits.append(out[0][0, :n].float().numpy())
                parts.append(out[1][0, :n].argmax(-1).numpy())
            else:
                logits.append(out[0, :n].float().numpy())
        logits = np.concatenate(logits) if logits else np.zeros(0, F)
        self.network_seconds += time.perf_counter() - started
        return (logits, np.concatenate(parts) if parts else np.zeros(0, np.int64)) if with_parts else logits

    def occupancy(self, z: torch.Tensor, points: np.ndarray, present=None) -> np.ndarray:
        """Occupancy logits (N,) of part latents z (m, d) at points (N, 3), every point evaluated."""
        return self._query(self._prepare(z, present), np.ascontiguousarray(points, F), False)

    def mesh(self, z: torch.Tensor, res: int = 129, present=None, max_faces: int | None = 8000,
             dense: bool = False, cancelled: Callable[[], bool] | None = None, closed: bool = True) -> Mesh:
        """Mesh of the part latents z (m, d) at res^3 effective resolution; parts where
        `present` (m,) is false are left out. Face part ids index the m slots. The mesh is
        watertight, also decimated, unless `closed` is false: then decimation may leave a few
        pinched edges (a view does not mind, and it saves `decimate_closed`'s work). `cancelled()`
        is asked before each batch of points and before the surface is extracted; when it
        says true, `Cancelled` is raised."""
        def check():
            if cancelled is not None and cancelled():
                raise Cancelled

        clock = _StageClock(self)
        state = self._prepare(z, present)
        # with grid_parts, the part of each finest-grid node evaluated (-1: not evaluated)
        node_part = np.full((res,) * 3, -1, np.int16) if self.grid_parts else None

        def near(points):
            if node_part is None:
                return self._query(state, points, False, check)
            logits, part = self._query(state, points, True, check)
            index = np.round((points + BOX) * ((res - 1) / (2 * BOX))).astype(np.int64)
            node_part[index[:, 0], index[:, 1], index[:, 2]] = part   # the last (finest) level wins
            return logits

        if dense:
            field = near(grid_points(res)).reshape(res, res, res)
        else:
            field = refine_occupancy(lambda p: self._query(state, p, False, check), res, self.coarsest, near, self.band)
        clock.lap("field")
        check()
        if field.max() <= 0 or field.min() >= 0:
            return Mesh(np.zeros((0, 3), F), np.zeros((0, 3), np.int32), np.zeros(0, np.int16))
        verts, faces = field_mesh(off_the_level(-field))  # field_mesh expects negative inside
        clock.lap("marching cubes")
        if max_faces is not None and len(faces) > max_faces:
            verts, faces = (decimate_closed if closed else simplify)(verts, faces, max_faces)
        clock.lap("decimation")
        # a face's part: with grid_parts, that of the grid node nearest its centroid (the
        # decoder was asked there already); the decoder is asked at the centroids otherwise
        centroids = verts[faces].mean(1).astype(F)
        if node_part is None:
            part = np.full(len(faces), -1, np.int16)
        else:
            index = np.clip(np.round((centroids + BOX) * ((res - 1) / (2 * BOX))).astype(np.int64), 0, res - 1)
            part = node_part[index[:, 0], index[:, 1], index[:, 2]]
        missing = part < 0
        if missing.any():
            part[missing] = self._query(state, np.ascontiguousarray(centroids[missing]), True)[1]
        clock.lap("part labels")
        return Mesh(verts, faces, part.astype(np.int16))


# the stages of LatentMesher.mesh, as its `stages` names them: the field (surface following and
# the network's points), the network's share of everything, marching cubes, decimation (with
# the watertight repair), and each face's part
MESH_STAGES = ("field", "network", "marching cubes", "decimation", "part labels")


class _StageClock:
    """Fills `mesher.stages` as one mesh goes: the seconds since the last lap, per stage,
    and the seconds the network took since the mesh began."""

    def __init__(self, mesher: LatentMesher):
        self.mesher, self.last, self.network = mesher, time.perf_counter(), mesher.network_seconds
        mesher.stages = {}

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.mesher.stages[stage] = now - self.last
        self.mesher.stages["network"] = self.mesher.network_seconds - self.network
        self.last = now


# ---------------------------------------------------------------- export

GOLDEN = 0.618033988749895
PART_LIGHTNESS = (0.62, 0.45, 0.76)   # in turn: parts whose golden-angle hues come close (5, 8 or 13 apart) differ in it


def part_colours(count: int) -> np.ndarray:
    """(count, 4) uint8 RGBA, sRGB: part i's colour, the same everywhere (frontend/src/viewer.js
    `partColour` computes the same): hues a golden angle apart, lightness in turn."""
    import colorsys

    return np.array([[*(round(255 * c) for c in colorsys.hls_to_rgb((i * GOLDEN) % 1.0, PART_LIGHTNESS[i % 3], 0.6)), 255]
                     for i in range(count)], np.uint8)


EXPORT_FORMATS = ("obj", "ply", "glb", "stl")


def export_mesh(mesh: Mesh, path: Path | None = None, file_type: str | None = None) -> bytes:
    """Write a mesh in one colour per part and return its bytes; the format comes from
    `file_type` or the path's suffix. OBJ and GLB hold one object per part, named part_NN
    (NN its slot), in its colour exactly: OBJ as vertex colours, GLB as a material; a vertex
    on the border of two parts is in each. PLY is the one closed surface with a colour per
    face; STL the closed surface alone. +y up, front towards +z, the units of the shape space."""
    file_type = (file_type or Path(path).suffix.lstrip(".")).lower()
    if file_type not in EXPORT_FORMATS:
        raise ValueError(f"unknown mesh format {file_type!r}; expected one of {EXPORT_FORMATS}")
    if len(mesh.faces) == 0:
        raise ValueError("the mesh is empty")
    mesh = without_specks(mesh)
    part = np.maximum(mesh.face_part, 0)
    colours = part_colours(int(part.max()) + 1)
    data = {"obj": _obj, "glb": _glb}.get(file_type, _one_surface)(mesh, part, colours, file_type)
    if path is not None:
        Path(path).write_bytes(data)
    return data


# a closed piece of less volume, as a share of the cube on the mesh's longest side, is a speck
# decimation left: 1e-6 in the canonical frame (longest side 1.8), under a fine cell's 3.8e-6
SPECK = 1e-6 / 1.8 ** 3


def without_specks(mesh: Mesh) -> Mesh:
    """The mesh less its closed pieces of volume under SPECK of its size (a few faces that
    decimation left loose) and those inside out (a hollow inside a solid, which nobody sees and
    which a printer would take for a void to leave), at whatever scale the mesh is. A mesh of
    no such piece comes back as it is; a mesh that is nothing but such pieces too."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces, n = mesh.faces, len(mesh.vertices)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    count, label = connected_components(coo_matrix((np.ones(len(edges), np.int8), (edges[:, 0], edges[:, 1])),
                                                   shape=(n, n)), directed=False)
    piece = label[faces[:, 0]]
    corners = mesh.vertices.astype(np.float64)[faces]
    volume = np.bincount(piece, np.einsum("ij,ij->i", corners[:, 0], np.cross(corners[:, 1], corners[:, 2])) / 6, count)
    keep = volume[piece] >= SPECK * float(np.ptp(mesh.vertices, axis=0).max()) ** 3
    if keep.all() or not keep.any():
        return mesh
    used, kept = np.unique(faces[keep], return_inverse=True)
    return Mesh(mesh.vertices[used], kept.reshape(-1, 3).astype(faces.dtype), mesh.face_part[keep])


def _pieces(mesh: Mesh, part: np.ndarray):
    """Per part present, in slot order: (slot, its vertices' indices in the mesh, its faces
    indexing those)."""
    for slot in np.unique(part):
        used, faces = np.unique(mesh.faces[part == slot], return_inverse=True)
        yield int(slot), used, faces.reshape(-1, 3)


def _obj(mesh: Mesh, part: np.ndarray, colours: np.ndarray, _) -> bytes:
    out = io.StringIO()
    out.write("# SENS studio: one object per part, its colour on its vertices; +y up, front towards +z\n")
    first = 1
    for slot, used, faces in _pieces(mesh, part):
        out.write(f"o part_{slot:02d}\n")
        rgb = np.broadcast_to(colours[slot, :3] / 255.0, (len(used), 3))
        np.savetxt(out, np.hstack([mesh.vertices[used], rgb]), fmt="v %.9g %.9g %.9g %.4f %.4f %.4f")   # float32 exactly
        np.savetxt(out, faces + first, fmt="f %d %d %d")
        first += len(used)
    return out.getvalue().encode()


def _glb(mesh: Mesh, part: np.ndarray, colours: np.ndarray, _) -> bytes:
    import trimesh
    from trimesh.visual.material import PBRMaterial

    normals = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).vertex_normals   # smooth across parts
    scene, factors = trimesh.Scene(), {}
    for slot, used, faces in _pieces(mesh, part):
        piece = trimesh.Trimesh(mesh.vertices[used], faces, vertex_normals=normals[used], process=False)
        name = f"part_{slot:02d}"
        material = PBRMaterial(name=name, baseColorFactor=colours[slot], metallicFactor=0.0, roughnessFactor=0.8)
        piece.visual = trimesh.visual.TextureVisuals(material=material)
        scene.add_geometry(piece, node_name=name, geom_name=name)
        factors[name] = _linear(colours[slot])
    return _with_colour_factors(scene.export(file_type="glb", include_normals=True), factors)


def _with_colour_factors(glb: bytes, factors: dict[str, np.ndarray]) -> bytes:
    """The GLB with each named material's baseColorFactor set to the given linear colour in
    full: trimesh keeps factors as bytes, and a linear byte does not convert back to the sRGB
    byte it came from."""
    length = struct.unpack_from("<I", glb, 12)[0]
    doc = json.loads(glb[20:20 + length])
    for material in doc["materials"]:
        material["pbrMetallicRoughness"]["baseColorFactor"] = [round(float(c), 6) for c in factors[material["name"]]]
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)   # chunks are 4-byte aligned; JSON pads with spaces
    body = struct.pack("<I", len(text)) + glb[16:20] + text + glb[20 + length:]
    return glb[:8] + struct.pack("<I", 12 + len(body)) + body


def _linear(rgba: np.ndarray) -> np.ndarray:
    """sRGB bytes -> glTF's linear colour factors (alpha is linear already)."""
    c = rgba / 255.0
    rgb = np.where(c[:3] <= 0.04045, c[:3] / 12.92, ((c[:3] + 0.055) / 1.055) ** 2.4)
    return np.append(rgb, c[3])


def _one_surface(mesh: Mesh, part: np.ndarray, colours: np.ndarray, file_type: str) -> bytes:
    import trimesh

    data = trimesh.Trimesh(mesh.vertices, mesh.faces, face_colors=colours[part], process=False).export(file_type=file_type)
    return data.encode() if isinstance(data, str) else data
