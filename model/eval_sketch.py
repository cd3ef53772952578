"""`sens eval sketch`: the sketch network on held-out shapes, against baselines.

Test set: shapes generated from seeds no training run uses, each sketched in every style
from several views, exactly as the corpus is, as an outline drawn with a marker ("bold",
lines 7-11 px wide where the corpus outlines are 1-5), and as one drawn in 1-pixel lines on a
1024-pixel page ("thin": a third of a pixel once normalized, as a vector tool's line drawing
comes out), and in the later styles (see-through). Metrics per (category, style), as the paper
defines them: Chamfer distance on 100k surface points (mean squared nearest-neighbour
distance, both ways, summed), EMD on 1k points (exact assignment, mean distance), IoU at
64^3 against the exact occupancy, F-score at 0.02. Baselines in the same run: nearest
neighbour retrieval of a training sketch by pixels (its shape's latent is decoded), and the
mean training latent. Novelty: the CD from each output to its nearest training shape.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from scipy.ndimage import binary_erosion, distance_transform_edt
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from .data import sketch as S
from .data.build import (AddedView, CorpusConfig, decode_png, eval_cameras, framed_render, read_manifest, sketch_view,
                         stored_pngs, view_cameras)
from .data.shapes import generate, shape_rng
from .data.surface import Mesh, shape_mesh, surface_samples
from .eval_shape import HELDOUT_SEED, chamfer, iou, voxel_centres
from .pipeline import SketchPipeline

# the styles of a whole shape (eval parts scores partial), the outline drawn with a marker, in
# thin lines on a large page, and see-through ("thin" draws no random numbers, and the styles
# that came later come after it, so the other styles' sketches are what they were before)
FULL_STYLES = [s for s in S.STYLES if s != "partial"] + ["bold", "thin", *S.LATER_STYLES]
TAU = 0.02  # F-score distance threshold (canonical units; the shape's longest side is 1.8)


def emd(a: np.ndarray, b: np.ndarray) -> float:
    """Earth mover's distance between equal-size point sets: mean distance of the optimal matching."""
    cost = np.linalg.norm(a[:, None] - b[None], axis=-1)
    rows, cols = linear_sum_assignment(cost)
    return float(cost[rows, cols].mean())


def fscore(a: np.ndarray, b: np.ndarray, tau: float = TAU) -> float:
    precision = float((cKDTree(b).query(a)[0] < tau).mean())
    recall = float((cKDTree(a).query(b)[0] < tau).mean())
    return 2 * precision * recall / max(precision + recall, 1e-9)


@dataclass
class Reference:
    """What a prediction is scored against."""
    dense: np.ndarray     # (100k, 3) surface points
    sparse: np.ndarray    # (1k, 3)
    inside: np.ndarray    # (64^3,) exact occupancy at the voxel centres


def scores(space, z: torch.Tensor, ref: Reference, grid: np.ndarray, rng, points: int) -> dict[str, float]:
    mesh = space.mesh(z, res=65, max_faces=None)
    if len(mesh.faces) == 0:
        return {"cd": float("nan"), "emd": float("nan"), "iou": 0.0, "f": 0.0}
    dense = surface_samples(mesh, points, rng)[0]
    sparse = surface_samples(mesh, len(ref.sparse), rng)[0]
    return {"cd": chamfer(dense, ref.dense), "emd": emd(sparse, ref.sparse),
            "iou": iou(space.occupancy(z, grid) > 0, ref.inside), "f": fscore(dense, ref.dense)}


class PixelRetrieval:
    """Nearest training sketch by pixels (32x32 ink images), returning its shape's latent."""

    def __init__(self, latents, corpora: list[Path], per_shape: int = 2):
        row_of = {sid: i for i, sid in enumerate(latents.ids)}
        images, rows = [], []
        for corpus in corpora:
            for entry in read_manifest(corpus):
                if entry["id"] not in row_of:
                    continue
                data = np.load(corpus / "shapes" / f"{entry['id']}.npz")
                for png in stored_pngs(data)[:per_shape]:
                    images.append(self.key(decode_png(png)))
                    rows.append(row_of[entry["id"]])
        self.keys, self.rows, self.latents = np.stack(images), np.array(rows), latents

    @staticmethod
    def key(image: np.ndarray) -> np.ndarray:
        return (1 - cv2.resize(image, (32, 32), interpolation=cv2.INTER_AREA).astype(np.float32) / 255).ravel()

    def __call__(self, sketch: np.ndarray) -> tuple[torch.Tensor, int]:
        row = int(self.rows[np.argmin(((self.keys - self.key(sketch)) ** 2).sum(1))])
        return self.latents.z[row], row


def evaluate_sketch(pipe: SketchPipeline, corpora: list[Path], categories, shapes: int = 10, views: int = 2,
                    points: int = 100_000, gallery: Path | None = None, first_seed: int = HELDOUT_SEED,
                    view: AddedView | None = None, iou_only: bool = False, alter: str | None = None, log=print) -> dict:
    """`iou_only`: the network's IoU alone, without meshes, baselines or novelty, a tenth of
    the time per sketch, to compare two networks on more shapes.
    `first_seed` 0 scores training shapes (the corpus's seeds and views, other random sketch
    draws) instead: against the held-out figures, it tells underfitting from overfitting. There
    retrieval finds the shape's own sketches and novelty is near 0, by construction.
    `view`: each shape is sketched from `views` cameras of that added view, in its styles,
    instead of the corpus's views in every style.
    `alter`: a PAPER condition every test sketch goes through first (the same shapes as a
    photo, a scan, a resized file)."""
    if alter is not None and alter not in PAPER:
        raise ValueError(f"no condition {alter!r}: one of {', '.join(PAPER)}")
    if iou_only and gallery is not None:
        raise ValueError("a gallery shows the nearest training shapes, which iou_only does not look for")
    space = pipe.space
    grid = voxel_centres(64)
    rng = np.random.default_rng(0)
    retrieval = None if iou_only else PixelRetrieval(space.latents, corpora)
    mean_latent = space.latents.z.mean(0)
    training = TrainingShapes(space)
    results: dict[tuple[str, str, str], list[dict]] = {}
    rows_for_gallery = []
    for category in categories:
        for k in range(shapes):
            seed = first_seed + k
            shape = generate(category, seed)
            mesh = shape_mesh(shape, 129, 16000)
            inside = shape.sdf(grid) < 0
            ref = None if iou_only else Reference(surface_samples(mesh, points, rng)[0], surface_samples(mesh, 1000, rng)[0], inside)
            vrng = np.random.default_rng(shape_rng(category, seed).integers(2 ** 63))
            for camera in eval_cameras(views, vrng, view):
                for style, image, _ in sketch_view(mesh, camera, FULL_STYLES if view is None else list(view.styles),
                                                   len(shape.parts), vrng, 256):
                    if alter is not None:
                        image = PAPER[alter](image)
                    result = pipe.infer(image)
                    z = result.z
                    routed = {} if result.category is None else {"routed": float(result.category == category)}
                    if iou_only:
                        results.setdefault((category, style, "sens"), []).append({"iou": iou(space.occupancy(z, grid) > 0, inside), **routed})
                        continue
                    retrieved, row = retrieval(image)
                    for method, latent in (("sens", z), ("retrieval", retrieved), ("mean", mean_latent)):
                        results.setdefault((category, style, method), []).append(scores(space, latent, ref, grid, rng, points))
                    nov, top = training.nearest(z, output_points(space, z, rng), category)
                    results[(category, style, "sens")][-1].update(novelty=nov, **routed)
                    if len(rows_for_gallery) < 12 and style in ("outline", "freehand"):
                        rows_for_gallery.append((image, z, top))
            log(f"{category} {k + 1}/{shapes}")
    if gallery is not None:
        write_gallery(space, rows_for_gallery, gallery)
    return {key: {m: float(np.nanmean([r[m] for r in rs])) for m in rs[0]} for key, rs in results.items()}


def output_points(space, z, rng) -> np.ndarray:
    """1k surface points of the shape that latents z decode to."""
    return surface_samples(space.mesh(z, res=65, max_faces=None), 1000, rng)[0]


class TrainingShapes:
    """The decoded training shapes of a table, to find those nearest an output by CD on 1k
    surface points (novelty, and the drawn sketches' category). Meshing every training shape
    (0.2 s each) and comparing the output with each (9 ms a CD) takes minutes per sketch with
    thousands of them. So a category's shapes are first ranked by a coarse CD, between the
    boundary voxels of their occupancy at 24^3 and the output's (by distance transforms), and
    only the `shortlist` best are meshed (once) and compared by CD. On 20 held-out chair
    sketches against 300 training chairs, the truly nearest ranked 0-22nd by the coarse CD
    (0-289th at 16^3). `pool`: only each category's first `pool` training shapes, to compare
    categories with as many shapes each."""

    def __init__(self, space, shortlist: int | None = 64, pool: int | None = None, res: int = 24):
        self.space, self.shortlist, self.pool, self.res = space, shortlist, pool, res
        self.grid = voxel_centres(res)
        self.coarse: dict[str, tuple] = {}                          # category -> rows, boundaries, distances^2
        self.points: dict[int, np.ndarray | None] = {}              # row -> 1k surface points (None: empty)
        self.rng = np.random.default_rng(0)

    def _voxels(self, z) -> tuple[np.ndarray, np.ndarray]:
        """The boundary voxels of z's occupancy (res^3,) and every voxel's squared distance to them."""
        r = self.res
        occupied = (self.space.occupancy(z, self.grid) > 0).reshape(r, r, r)
        boundary = occupied & ~binary_erosion(occupied)
        if not boundary.any():   # an empty shape: as far as the cube's diagonal from everything
            return boundary.ravel(), np.full(r ** 3, 12.0, np.float32)
        return boundary.ravel(), ((distance_transform_edt(~boundary) * (2 / r)) ** 2).astype(np.float32).ravel()

    def _coarse(self, category: str) -> tuple:
        if category not in self.coarse:
            rows = np.array([i for i, c in enumerate(self.space.latents.categories) if c == category][:self.pool], dtype=int)
            voxels = [self._voxels(self.space.latents.z[row]) for row in rows]
            self.coarse[category] = (rows, np.array([b for b, _ in voxels]).reshape(len(rows), -1),
                                     np.array([d for _, d in voxels]).reshape(len(rows), -1))
        return self.coarse[category]

    def _surface(self, row: int) -> np.ndarray | None:
        if row not in self.points:
            mesh = self.space.mesh(self.space.latents.z[row], res=33, max_faces=None)
            self.points[row] = surface_samples(mesh, 1000, self.rng)[0] if len(mesh.faces) else None
        return self.points[row]

    def nearest(self, z, out: np.ndarray, category: str, top: int = 4) -> tuple[float, list[int]]:
        """CD from the output (latents z, surface points `out`) to the nearest training shape
        of `category`, and the rows of the `top` nearest."""
        rows, boundaries, distances = self._coarse(category)
        boundary, distance = self._voxels(z)
        counts = boundaries.sum(1)
        coarse = boundaries @ distance / np.maximum(counts, 1) + distances[:, boundary].sum(1) / max(boundary.sum(), 1)
        coarse[counts == 0] = np.inf                                # an empty training shape comes last
        order = np.argsort(coarse, kind="stable")[:self.shortlist]
        best = sorted((chamfer(out, points), int(row)) for row in rows[order] if (points := self._surface(int(row))) is not None)
        return (best[0][0] if best else float("nan")), [r for _, r in best[:top]]


def _read_drawing(path: Path) -> np.ndarray:
    """A drawing of the folder, gray; a file that is no image stops the evaluation with its name."""
    image = S.read_image(path.read_bytes())
    if image is None:
        raise ValueError(f"{path} is not a readable image")
    return S.to_gray(image)


def evaluate_drawn(pipe: SketchPipeline, folder: Path, gallery: Path | None = None, pool: int = 300,
                   log=print) -> list[dict]:
    """Sketches not made by the corpus generator (`folder`/*.png, named `<category>_*.png` or
    `<category>.png`): is the output recognizably of the drawn category? Its nearest training
    shape (CD, as novelty, among the first `pool` of every category) should be of that category."""
    space = pipe.space
    categories = sorted(set(space.latents.categories))
    training = TrainingShapes(space, pool=pool)
    rows, gallery_rows = [], []
    for path in sorted(Path(folder).glob("*.png")):
        drawn = path.stem.split("_")[0]
        image = _read_drawing(path)
        z = pipe.infer(image).z
        out = output_points(space, z, np.random.default_rng(0))
        nearest = {c: training.nearest(z, out, c) for c in categories}
        best = min(categories, key=lambda c: nearest[c][0])
        rows.append({"sketch": path.name, "drawn": drawn, "nearest": best, **{f"cd_{c}": nearest[c][0] for c in categories}})
        gallery_rows.append((image, z, nearest[best][1]))
        log(f"{path.name}: nearest training shapes are {best}s")
    if gallery is not None and gallery_rows:
        write_gallery(space, gallery_rows, gallery)
    return rows


def lit(page: np.ndarray, light: np.ndarray) -> np.ndarray:
    """A page photographed under `light` (H, W; 1 where it is brightest), with sensor noise."""
    noise = np.random.default_rng(0).normal(0, 3, page.shape)
    return (page.astype(np.float32) * 0.95 * light + noise).clip(0, 255).astype(np.uint8)


def _light(page: np.ndarray, falloff) -> np.ndarray:
    y, x = np.mgrid[-1:1:page.shape[0] * 1j, -1:1:page.shape[1] * 1j]
    return lit(page, falloff(x, y))


def _framed(page: np.ndarray) -> np.ndarray:
    out, (h, w) = page.copy(), page.shape
    inset, width = max(2, w // 100), max(1, w // 150)
    cv2.rectangle(out, (inset, inset), (w - 1 - inset, h - 1 - inset), 0, width)
    return out


# a drawing on paper as it may reach `sens infer` or the studio's Import (uint8 gray page -> page)
PAPER = {
    "pencil (darkest stroke 153)": lambda p: (255 - (255 - p.astype(np.float32)) * 0.4).astype(np.uint8),
    "darker corners (40 % of the light)": lambda p: _light(p, lambda x, y: 1 - 0.3 * (x ** 2 + y ** 2)),
    "light from one side (50 %)": lambda p: _light(p, lambda x, y: 1 - 0.25 * (x + 1)),
    "a soft shadow (55 %)": lambda p: _light(p, lambda x, y: 1 - 0.45 * np.exp(-((x - 0.5) ** 2 + (y + 0.3) ** 2) / 0.15)),
    "a frame round the page": _framed,
    "light lines on black": lambda p: 255 - p,
    "JPEG at quality 40": lambda p: S.jpeg(p, 40),
    "4x the pixels": lambda p: cv2.resize(p, (p.shape[1] * 4, p.shape[0] * 4), interpolation=cv2.INTER_CUBIC),
    "a quarter of the pixels": lambda p: cv2.resize(p, (p.shape[1] // 2, p.shape[0] // 2), interpolation=cv2.INTER_AREA),
    "out of focus (blur sigma 2 px)": lambda p: cv2.GaussianBlur(p, (0, 0), 2.0),
}


def evaluate_paper(pipe: SketchPipeline, folder: Path, res: int = 40, log=print) -> list[dict]:
    """How much a drawing's shape moves when the same drawing comes as a photo, a scan or in
    pencil (PAPER): per condition and sketch (`folder`/*.png), the IoU at res^3 between the
    shapes of the clean and the altered drawing, and the mean difference of the network's
    inputs (ink 0 to 1). 1.0 and 0: the condition changes nothing. A drawing that `infer`
    refuses counts IoU 0."""
    points, size = voxel_centres(res), pipe.sketch_net.config.image
    # each page framed once, as `infer` frames it, then taken as it is
    shape_of = lambda framed: pipe.space.occupancy(pipe.infer(framed, reframe=False).z, points) > 0
    rows = []
    for path in sorted(Path(folder).glob("*.png")):
        page = _read_drawing(path)
        clean_input = S.prepare(page, size)
        clean = shape_of(clean_input)
        for condition, alter in PAPER.items():
            try:
                framed = S.prepare(alter(page), size)
            except ValueError:             # refused (a dark page, say): no shape at all
                rows.append({"sketch": path.name, "condition": condition, "iou": 0.0, "input": float("nan")})
                continue
            rows.append({"sketch": path.name, "condition": condition, "iou": iou(shape_of(framed), clean),
                         "input": float(np.abs(framed.astype(np.float32) - clean_input).mean() / 255)})
        log(f"{path.name}: done")
    return rows


def paper_markdown(rows: list[dict]) -> str:
    lines = ["| condition | shape IoU to the clean drawing's, mean | lowest | network input difference, mean | refused |",
             "|---|---|---|---|---|"]
    for condition in dict.fromkeys(r["condition"] for r in rows):
        of = [r for r in rows if r["condition"] == condition]
        inputs = [r["input"] for r in of if not np.isnan(r["input"])]
        lines.append(f"| {condition} | {np.mean([r['iou'] for r in of]):.3f} | {min(r['iou'] for r in of):.3f} | "
                     + (f"{np.mean(inputs):.4f}" if inputs else "") + f" | {len(of) - len(inputs)} of {len(of)} |")
    return "\n".join(lines)


def write_gallery(space, rows, path: Path) -> None:
    """One row per example: sketch, output, the top-4 nearest training shapes."""
    def shaded(mesh: Mesh) -> np.ndarray:
        if len(mesh.faces) == 0:
            return np.full((160, 160), 255, np.uint8)
        framed = framed_render(mesh, view_cameras(CorpusConfig(views=1), np.random.default_rng(0))[0], 160)
        return S.shaded(framed[0]) if framed else np.full((160, 160), 255, np.uint8)

    lines = []
    for image, z, top in rows:
        tiles = [cv2.resize(image, (160, 160), interpolation=cv2.INTER_AREA), shaded(space.mesh(z, res=65))]
        tiles += [shaded(space.mesh(space.latents.z[r], res=65)) for r in top]
        tiles += [np.full((160, 160), 255, np.uint8)] * (6 - len(tiles))
        lines.append(np.concatenate(tiles, 1))
    S.write_image(path, np.concatenate(lines, 0))


def markdown(results: dict) -> str:
    """The table, and per category the network's mean IoU over the styles of the corpus of
    record and the two drawings of outlines (the later styles apart, as in earlier tables)."""
    lines = ["| category | style | method | CD | EMD | IoU 64^3 | F@0.02 | novelty CD |", "|" + "---|" * 8]
    cell = lambda r, m, digits: f"{r[m]:.{digits}f}" if m in r else ""
    for (category, style, method), r in sorted(results.items()):
        lines.append(f"| {category} | {style} | {method} | " + " | ".join(
            cell(r, m, d) for m, d in (("cd", 4), ("emd", 4), ("iou", 3), ("f", 3), ("novelty", 4))) + " |")
    lines.append("")
    for category in sorted({c for c, _, _ in results}):
        ious = [r["iou"] for (c, style, m), r in results.items() if (c, m) == (category, "sens") and style not in S.LATER_STYLES]
        routed = [r["routed"] for (c, _, m), r in results.items() if (c, m) == (category, "sens") and "routed" in r]
        lines.append(f"{category}: mean IoU {np.mean(ious):.3f} over {len(ious)} styles (later styles apart)"
                     + (f"; sketches read as {category}s: {np.mean(routed):.1%}" if routed else ""))
    return "\n".join(lines)



def drawn_markdown(rows: list[dict]) -> str:
    categories = sorted(k[3:] for k in rows[0] if k.startswith("cd_")) if rows else []
    lines = ["| sketch | drawn | nearest training shape | " + " | ".join(f"CD to nearest {c}" for c in categories) + " |",
             "|" + "---|" * (3 + len(categories))]
    for r in rows:
        lines.append(f"| {r['sketch']} | {r['drawn']} | {r['nearest']} | " + " | ".join(f"{r['cd_' + c]:.4f}" for c in categories) + " |")
    right = sum(r["drawn"] == r["nearest"] for r in rows)
    return "\n".join(lines + ["", f"{right} of {len(rows)} sketches give a shape of the drawn category."])
