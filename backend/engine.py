"""The model operations the server runs for a session, synchronous and free of networking.

Strokes in canvas pixels go in; shapes (part latents, presence scores and their decimated,
part-labelled mesh) come out. Every method is safe to call from worker threads: the networks
are in eval mode and hold no per-call state.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import torch

from model.data import sketch as S
from model.data.render import Camera, Render, render
from model.data.surface import Mesh
from model.hardware import bfloat16_is_fast
from model.meshing import LIVE_BAND, LIVE_COARSEST, LatentMesher, export_mesh, part_colours
from model.pipeline import COMPLETION, Result, SketchPipeline
from model.shape_space import WEIGHTS

F = np.float32


@dataclass(frozen=True, eq=False)
class Stroke:
    """One pen stroke: points (K, 3) of x, y in canvas pixels and pen pressure in [0, 1]."""
    id: str
    points: np.ndarray
    width: float = 2.0

    def as_json(self, precise: bool = False) -> dict:
        """`precise`: the exact float32 coordinates (for the log), else rounded to 0.01 px."""
        return {"id": self.id, "width": self.width, "points": (self.points if precise else rounded(self.points)).tolist()}


def rounded(points: np.ndarray) -> np.ndarray:
    """Points to 0.01 px for a message: in float64, which prints 123.46 where float32 prints
    123.45999908447266 (a state of long strokes 2.5 times the size)."""
    return np.round(np.asarray(points, np.float64), 2)


@dataclass(frozen=True, eq=False)
class Shape:
    """A decoded shape: part latents z (m, d), presence scores (m,), its mesh, the sketch
    image (256, 256) the sketch network saw, when it came from one, and the category the
    sketch was read as, when the model routes sketches by category ("auto")."""
    z: torch.Tensor
    presence: np.ndarray
    mesh: Mesh
    sketch: np.ndarray | None = None
    category: str | None = None

    @property
    def completed(self) -> np.ndarray:
        """(m,) bool: parts the sketch does not show, which the network completed."""
        return self.presence < COMPLETION

    @property
    def parts(self) -> list[int]:
        """Part slots that own at least one face of the mesh."""
        return sorted(set(np.unique(self.mesh.face_part).tolist()) - {-1})


@dataclass(frozen=True)
class View:
    """The client's 3D view: camera eye and target in world units, vertical field of view
    in degrees, and the viewport's width / height."""
    eye: tuple[float, float, float]
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fov: float = 40.0
    aspect: float = 1.0

    def camera(self, width: int, height: int) -> tuple[Camera, int]:
        """The renderer's square camera that holds this view, and the square's side: the
        view is its central width x height crop."""
        d = np.asarray(self.eye, F) - np.asarray(self.target, F)
        distance = float(np.linalg.norm(d))
        elevation = math.degrees(math.asin(float(np.clip(d[1] / distance, -1, 1))))
        azimuth = math.degrees(math.atan2(float(d[0]), float(d[2])))
        side = max(width, height)
        # the square's vertical field of view spans `side` pixels where the view's spans `height`
        fov = 2 * math.degrees(math.atan(math.tan(math.radians(self.fov) / 2) * side / height))
        return Camera(azimuth, elevation, distance, fov, tuple(float(t) for t in self.target)), side

    def render(self, mesh: Mesh, width: int, height: int) -> Render:
        camera, side = self.camera(width, height)
        r = render(mesh, camera, side)
        y0, x0 = (side - height) // 2, (side - width) // 2
        crop = np.s_[y0:y0 + height, x0:x0 + width]
        return Render(r.depth[crop], r.normal[crop], r.part[crop], r.camera)


def trace_image(data: bytes, canvas: tuple[float, float], max_strokes: int, size: int = 384,
                width: float = 3.0) -> tuple[list[np.ndarray], float]:
    """A drawing on paper (the bytes of a PNG, JPEG or WebP photo or scan) as polylines in
    canvas pixels: framed as `sens infer` frames it (paper levelled, faint ink darkened,
    thin lines grown, cropped to the ink; S.prepare) in a square of `size` pixels, thinned
    and traced (S.vectorize), and that square centred in the canvas; drawn `width` wide
    (the pen's default). The `max_strokes` longest strokes are kept (a noisy photo leaves
    specks)."""
    image = S.read_image(data)   # a huge page raises, before it is decoded
    if image is None:
        raise ValueError("the image could not be read: send a PNG, JPEG or WebP file")
    lines = S.vectorize(S.prepare(image, size))
    lines = sorted(lines, key=lambda pts: -np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())[:max_strokes]
    if not lines:
        raise ValueError("no strokes were found in the image: draw dark lines on light paper")
    side = min(canvas)
    offset = np.array([(canvas[0] - side) / 2, (canvas[1] - side) / 2], F)
    return [(pts.astype(F) + 0.5) * (side / size) + offset for pts in lines], width


SELECTED = (255, 138, 31)   # selected parts' orange (frontend/src/viewer.js)
THUMBNAIL_VIEW = Camera(35, 20, 3.4)   # sens infer --preview's three-quarter view from the front
THUMBNAIL_SIZE = 192


def thumbnail(mesh: Mesh, size: int = THUMBNAIL_SIZE, parts: list[int] | None = None) -> bytes:
    """A PNG of a saved shape for the library: shaded, each part in its colour (the viewer's
    and the exports'), transparent around it; with `parts`, those orange and the rest grey, as
    the viewer shows a selection (what Take would bring of it)."""
    if len(mesh.faces) == 0:
        raise ValueError("the shape has no surface to show")
    r = render(mesh, THUMBNAIL_VIEW, size)
    light = np.array([-0.4, 0.6, 0.7], F)
    shade = 0.35 + 0.65 * np.clip(r.normal @ (light / np.linalg.norm(light)), 0, 1)
    colours = part_colours(max(int(mesh.face_part.max()), *(parts or [0])) + 1)[:, :3].astype(F)
    if parts is not None:
        colours[:] = 215
        colours[parts] = SELECTED
    rgb = colours[np.maximum(r.part, 0)] * shade[..., None]
    rgba = (np.dstack([rgb, np.full(r.mask.shape, 255.0)]) * r.mask[..., None]).astype(np.uint8)
    ok, png = cv2.imencode(".png", rgba[..., [2, 1, 0, 3]])
    if not ok:
        raise ValueError("the thumbnail could not be encoded as PNG")
    return png.tobytes()


STRAY_GAP = 0.15     # strokes whose ink comes within this share of the sketch's extent of each other group
STRAY_SHARE = 0.1    # a group of less of the sketch's ink...
STRAY_FAR = 0.25     # ...farther than this share of the main group's extent from it is a stray mark


def framing(strokes: list[Stroke]) -> list[Stroke]:
    """The strokes whose box frames the sketch: all of them but stray marks, small groups of
    strokes far from the drawing (a tick or a dot in a corner of the canvas), which would shrink
    it into a corner of the network's window and change what it reads (an airplane's outline
    and a tick became a chair). Strokes group where their ink comes near each other (on a grid
    of a quarter of STRAY_GAP), so a drawing of dots or dashes is one group; the group of most
    ink is the drawing. A stray mark falls outside the window: the network does not see it."""
    from scipy import ndimage
    from scipy.spatial import cKDTree

    points = [s.points[:, :2] for s in strokes]
    every = np.concatenate(points)
    lo, extent = every.min(0), float(np.ptp(every, axis=0).max())
    if len(strokes) < 2 or extent <= 0:
        return strokes
    cell = STRAY_GAP * extent / 4
    cells = [np.floor((p - lo) / cell).astype(int) for p in points]
    grid = np.zeros(np.concatenate(cells).max(0) + 1, bool)
    for c in cells:
        grid[c[:, 0], c[:, 1]] = True
    groups, count = ndimage.label(ndimage.binary_dilation(grid, np.ones((3, 3), bool), iterations=2), np.ones((3, 3)))
    if count < 2:
        return strokes
    group = np.array([groups[c[0, 0], c[0, 1]] for c in cells])
    ink = np.array([np.linalg.norm(np.diff(p, axis=0), axis=1).sum() + s.width for p, s in zip(points, strokes)])
    share = np.bincount(group, ink, count + 1) / ink.sum()
    main = int(share.argmax())
    drawing = np.concatenate([p for p, g in zip(points, group) if g == main])
    tree, far = cKDTree(drawing), STRAY_FAR * float(np.ptp(drawing, axis=0).max())

    def stray(g: int) -> bool:
        return share[g] < STRAY_SHARE and tree.query(np.concatenate([p for p, h in zip(points, group) if h == g]))[0].min() > far

    strays = {g for g in set(group.tolist()) - {main} if stray(g)}
    return [s for s, g in zip(strokes, group) if g not in strays]


def rasterize(strokes: list[Stroke], size: int = S.SIZE) -> np.ndarray:
    """Strokes -> the network's input sketch: uint8 (size, size), dark ink on white, framed as
    the corpus frames its sketches (ink box centred, 6 % margin). Widths scale with the frame
    and stay within the corpus's 1-3 pixels, so a small drawing is not a thick blot."""
    if not strokes:
        raise ValueError("the sketch is blank: draw something first")
    points = np.concatenate([s.points[:, :2] for s in framing(strokes)])
    lo, hi = points.min(0), points.max(0)
    extent = max(float((hi - lo).max()), 1.0)
    side = extent / (1 - 2 * S.MARGIN)
    box = S.Box(float((lo[0] + hi[0] - side) / 2), float((lo[1] + hi[1] - side) / 2), side)
    scale = size / side
    lines, widths = [], []
    for s in strokes:
        lines.append(box.points(s.points[:, :2], size))
        pressure = np.clip(s.points[:, 2], 0.05, 1.0)
        widths.append(np.clip(s.width * scale, 1.0, 3.0) * (0.6 + 0.4 * pressure))
    return S.draw_strokes(lines, size, widths)


@dataclass
class EngineConfig:
    model: str = "auto"               # which shipped sketch networks: "auto", "multi" or "chair" (model.pipeline)
    weights: str = str(WEIGHTS)
    resolution: int = 65              # live meshing grid (2^k + 1)
    coarsest: int = LIVE_COARSEST     # live meshing's coarse grid; its cells are refined where the surface
    band: tuple[float, ...] = LIVE_BAND   # crosses them or nearly reaches (a band per level)
    face_budget: int = 8000           # faces of a live mesh
    export_resolution: int = 129      # exports are meshed again at this grid, in float32
    export_faces: int = 40000
    bfloat16: bool | None = None      # None: where the CPU has bfloat16 units
    # torch threads: the cores less one (for the event loop, the recorder and the rest), at most 4.
    # Under load a team of OpenMP threads that wait for each other at every operation loses to
    # fewer threads: on 2 cores beside a browser, 1 thread gave p50 317 ms pen-up -> shape, 2 gave 461.
    threads: int = max(1, min(4, (os.cpu_count() or 2) - 1))


class Engine:
    def __init__(self, config: EngineConfig, pipeline: SketchPipeline | None = None):
        self.config = config
        self.pipeline = pipeline or SketchPipeline.load(config.model, Path(config.weights))
        fast = bfloat16_is_fast() if config.bfloat16 is None else config.bfloat16
        self.live_mesher = LatentMesher(self.pipeline.space.decoder, bfloat16=fast, band=config.band,
                                        coarsest=config.coarsest, grid_parts=True)
        self.parts = self.pipeline.space.config.parts
        torch.set_num_threads(config.threads)
        torch.set_flush_denormal(True)

    # ------------------------------------------------------------ shapes

    def _shape(self, z: torch.Tensor, presence: np.ndarray, sketch: np.ndarray | None = None,
               cancelled: Callable[[], bool] | None = None, category: str | None = None) -> Shape:
        mesh = self.live_mesher.mesh(z, self.config.resolution, max_faces=self.config.face_budget,
                                     cancelled=cancelled, closed=False)
        if len(mesh.faces) == 0:
            raise ValueError("the shape decoded to nothing; add strokes or undo")
        return Shape(z, presence.astype(F), mesh, sketch, category)

    def generate(self, strokes: list[Stroke], cancelled: Callable[[], bool] | None = None) -> Shape:
        """The SENS inference: the sketch network's part latents, meshed. `cancelled()` is asked
        between the stages; when it says true, `Cancelled` is raised."""
        sketch = rasterize(strokes)
        result = self.pipeline.infer(sketch)
        return self._shape(result.z, result.presence, sketch, cancelled, result.category)

    def refine(self, shape: Shape, parts: list[int]) -> Shape:
        """Regenerate the selected parts' latents from the others (refinement)."""
        refined = self.pipeline.refine(Result(shape.z, shape.presence), parts)
        return self._shape(refined.z, shape.presence, category=shape.category)

    def replace(self, shape: Shape, strokes: list[Stroke], parts: list[int]) -> Shape:
        """Part-based modelling: the selected parts' latents (and presence) from the current
        sketch, every other part's latent kept bit for bit."""
        sketch = rasterize(strokes)
        result = self.pipeline.infer(sketch)
        return self.take(shape, result.z, result.presence, parts, sketch)

    def take(self, shape: Shape, source_z: torch.Tensor, source_presence: np.ndarray, parts: list[int],
             sketch: np.ndarray | None = None) -> Shape:
        """Part-based modelling across shapes: the listed parts' latents (and presence) from
        another shape, every other part's latent kept bit for bit."""
        z = self.pipeline.space.replace_parts(shape.z, torch.as_tensor(source_z), parts)
        presence = shape.presence.copy()
        presence[parts] = np.asarray(source_presence)[parts]
        return self._shape(z, presence, sketch, category=shape.category)

    # ------------------------------------------------------------ selection and outline

    def parts_in_lasso(self, shape: Shape, view: View, polygon: np.ndarray, width: int = 320,
                       min_pixels: int = 3) -> list[int]:
        """Parts whose visible surface falls inside `polygon` (K, 2), given in viewport
        fractions (0..1, y down) of `view`."""
        height = max(1, round(width / view.aspect))
        r = view.render(shape.mesh, width, height)
        mask = np.zeros((height, width), np.uint8)
        cv2.fillPoly(mask, [np.round(polygon * [width, height]).astype(np.int32)], 1)
        hits = r.part[(mask > 0) & (r.part >= 0)]
        counts = np.bincount(hits, minlength=self.parts)
        return [int(p) for p in np.nonzero(counts >= min_pixels)[0]]

    def outline(self, shape: Shape, view: View, canvas: tuple[float, float], size: int = 384,
                base_width: float = 2.0) -> tuple[list[np.ndarray], float]:
        """The shape's outline at the client's view (depth, Gaussian blur, Canny, as the
        corpus), traced into polylines in canvas pixels; the view fills the canvas as the
        viewer fills its panel. The stroke width follows the zoom: closer, thicker."""
        cw, ch = canvas
        width = size if view.aspect >= 1 else max(1, round(size * view.aspect))
        height = max(1, round(width / view.aspect))
        r = view.render(shape.mesh, width, height)
        edges = S.outline_edges(r)
        scale = min(cw / width, ch / height)
        offset = np.array([(cw - width * scale) / 2, (ch - height * scale) / 2], F)
        lines = []
        for chain in S.trace(edges, min_length=5):
            pts = S.smooth_polyline(S.resample(chain, 2.0), 1)
            pts = cv2.approxPolyDP(pts.astype(F)[:, None], 0.6, False)[:, 0]
            lines.append((pts + 0.5) * scale + offset)
        distance = float(np.linalg.norm(np.subtract(view.eye, view.target)))
        return lines, float(np.clip(base_width * 2.6 / max(distance, 1e-3), 0.5, 8.0))

    # ------------------------------------------------------------ export

    def export(self, shape: Shape, file_type: str) -> bytes:
        """The shape meshed again at export quality (float32, finer grid), in `file_type`."""
        mesh = self.pipeline.space.mesh(shape.z, res=self.config.export_resolution, max_faces=self.config.export_faces)
        return export_mesh(mesh, file_type=file_type)
