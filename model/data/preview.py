"""`sens data preview`: contact sheets of the corpus for a person to look at.

`style_sheet`: one row per shape, one column per sketch style, all made exactly as
`sens data build` makes them. `variety_sheet`: many shapes of each category, shaded.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from . import sketch as S
from .build import CorpusConfig, framed_render, sketch_view, view_cameras
from .render import Camera
from .shapes import category_module, generate, shape_rng
from .surface import shape_mesh

TILE = 192


def _label(tile: np.ndarray, text: str) -> np.ndarray:
    out = cv2.cvtColor(tile, cv2.COLOR_GRAY2BGR) if tile.ndim == 2 else tile
    cv2.putText(out, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (40, 40, 200), 1, cv2.LINE_AA)
    return out


def _grid(tiles: list[np.ndarray], cols: int) -> np.ndarray:
    blank = np.full_like(tiles[0], 255)
    tiles = tiles + [blank] * (-len(tiles) % cols)
    rows = [np.concatenate(tiles[i:i + cols], 1) for i in range(0, len(tiles), cols)]
    sheet = np.concatenate(rows, 0)
    sheet[::TILE] = 200  # thin grid lines
    sheet[:, ::TILE] = 200
    return sheet


def _seeds(category: str, count: int, start: int) -> list[int]:
    """`count` seeds from `start` on, covering as many families as possible first."""
    families = category_module(category).FAMILIES
    seen, chosen, seed = set(), [], start
    while len(chosen) < count and seed < start + max(40, 10 * count):
        family = category_module(category).build(seed).family
        if family not in seen or len(seen) == len(families):
            seen.add(family)
            chosen.append(seed)
        seed += 1
    # a seed range that lacks some families (the varied chairs') fills up with the seeds it skipped
    chosen += [s for s in range(start, seed) if s not in chosen][:count - len(chosen)]
    return chosen


def style_sheet(per_category: int = 4, start: int = 0, categories=("chair", "lamp", "airplane")) -> np.ndarray:
    """Rows: shapes (covering the families); columns: every style from one view (the later ones last)."""
    config = CorpusConfig()
    styles = [*S.STYLES, *S.LATER_STYLES]
    tiles = []
    for category in categories:
        for seed in _seeds(category, per_category, start):
            shape = generate(category, seed)
            mesh = shape_mesh(shape, config.mesh_resolution, config.mesh_faces)
            rng = np.random.default_rng(shape_rng(category, seed).integers(2 ** 63))
            camera = view_cameras(CorpusConfig(views=1), rng)[0]
            row = {style: image for style, image, _ in sketch_view(mesh, camera, styles, len(shape.parts), rng, 256)}
            for k, style in enumerate(styles):
                tile = cv2.resize(row.get(style, np.full((256, 256), 255, np.uint8)), (TILE, TILE), interpolation=cv2.INTER_AREA)
                text = f"{category} {shape.family}" if k == 0 else style
                tiles.append(_label(tile, text))
    return _grid(tiles, len(styles))


def variety_sheet(per_category: int = 12, start: int = 0, categories=("chair", "lamp", "airplane"), cols: int = 12) -> np.ndarray:
    """Shaded renders of many shapes per category, families covered first."""
    tiles = []
    for category in categories:
        for seed in _seeds(category, per_category, start):
            shape = generate(category, seed)
            mesh = shape_mesh(shape, 129, 16000)
            image = S.shaded(framed_render(mesh, Camera(azimuth=35, elevation=20, distance=3.5, fov=38))[0])
            tiles.append(_label(cv2.resize(image, (TILE, TILE), interpolation=cv2.INTER_AREA), f"{seed} {shape.family}"))
    return _grid(tiles, cols)


def write_preview(out: Path, per_category: int = 4, start: int = 0, variety: int = 12,
                  categories=("chair", "lamp", "airplane")) -> list[Path]:
    """Write the style sheet to `out` and, with `variety` > 0, the variety sheet beside it."""
    out = Path(out)
    if out.suffix.lower() not in (".png", ".jpg", ".jpeg", ".webp"):
        raise ValueError(f"{out}: a sheet is a .png, .jpg or .webp file")
    out.parent.mkdir(parents=True, exist_ok=True)
    S.write_image(out, style_sheet(per_category, start, categories))
    written = [out]
    if variety > 0:
        path = out.with_name(out.stem + "_variety" + out.suffix)
        S.write_image(path, variety_sheet(variety, start, categories))
        written.append(path)
    return written


