"""`sens eval foreign`: the sketch network on chairs the generator does not make.

The designs of `model/data/foreign.py` (a rocking chair, a tulip chair, an egg chair...) are
each sketched from `views` views drawn as the corpus draws them, in the styles of line
drawings (outline, thin lines on a large page, see-through, freehand), and go through
`SketchPipeline.infer` as any input does. Each output is scored as `sens eval sketch` scores
one: CD on surface points, IoU at 64^3 against the exact occupancy, F-score at 0.02; the
mean training chair is the baseline. Held-out chairs of the generator go through the same in
the same run, so the gap between the generator's chairs and the others is one run's figure:
classic ones ("generated"), ones of its wider seed range ("wide"), of its varied
structures ("varied") and its lounge and frame chairs ("lounge"; `shapes/chairs.py`). This
stands in for the issue's set of chairs from elsewhere, which is kept out of the repo: a
design here that goes wrong shows what the corpus lacks.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .data import sketch as S
from .data.build import AddedView, CorpusConfig, eval_cameras, framed_render, sketch_view, view_cameras
from .data.foreign import ROUNDS, foreign_chair
from .data.shapes import generate, shape_rng
from .data.shapes.chairs import LOUNGE_HELDOUT_SEED, VARIED_HELDOUT_SEED, WIDE_HELDOUT_SEED
from .data.surface import Mesh, shape_mesh, surface_samples
from .eval_shape import HELDOUT_SEED, mean, voxel_centres
from .eval_sketch import Reference, scores
from .pipeline import SketchPipeline

STYLES = ("outline", "thin", "see_through", "freehand")
# the sets of generated held-out chairs: their option and name, and their first seed
GENERATED = {"generated": ("generated", HELDOUT_SEED), "wide": ("wide generated", WIDE_HELDOUT_SEED),
             "varied": ("varied generated", VARIED_HELDOUT_SEED), "lounge": ("lounge generated", LOUNGE_HELDOUT_SEED)}


def shapes_to_sketch(designs, generated: dict[str, int]):
    """(set, name, shape, view rng) for each design, then for the first `generated[option]`
    held-out chairs of each set of GENERATED."""
    for name in designs:
        shape = foreign_chair(name)
        yield "foreign", name, shape, np.random.default_rng([48, shape.seed])
    for option, (kind, first) in GENERATED.items():
        for seed in range(first, first + generated.get(option, 0)):
            yield kind, f"chair {seed}", generate("chair", seed), np.random.default_rng(shape_rng("chair", seed).integers(2 ** 63))


def evaluate_foreign(pipe: SketchPipeline, designs, views: int = 3, generated: dict[str, int] | None = None,
                     points: int = 20_000, styles=STYLES, gallery: Path | None = None, view: AddedView | None = None,
                     log=print) -> list[dict]:
    """One row per (shape, view, style, method): set, name, style, method ("sens" or "mean"),
    cd, emd, iou, f, and for "sens" with `auto` whether the sketch was read as a chair.
    `generated`: how many held-out chairs of each set of GENERATED (default 10 classic ones).
    `view`: the cameras are that added view's (from behind, say) instead of the corpus's."""
    unknown = [s for s in styles if s not in STYLES]
    if unknown:
        raise ValueError(f"unknown style {unknown[0]!r}; choose from {', '.join(STYLES)}")
    space = pipe.space
    grid = voxel_centres(64)
    rng = np.random.default_rng(0)
    mean_chair = space.latents.of("chair").mean(0)
    rows, tiles = [], []
    for kind, name, shape, vrng in shapes_to_sketch(designs, {"generated": 10} if generated is None else generated):
        mesh = shape_mesh(shape, 129, 16000)
        ref = Reference(surface_samples(mesh, points, rng)[0], surface_samples(mesh, 1000, rng)[0], shape.sdf(grid) < 0)
        for v, camera in enumerate(eval_cameras(views, vrng, view)):
            for style, image, _ in sketch_view(mesh, camera, list(styles), len(shape.parts), vrng, 256):
                result = pipe.infer(image)
                for method, z in (("sens", result.z), ("mean", mean_chair)):
                    row = {"set": kind, "name": name, "style": style, "method": method,
                           **scores(space, z, ref, grid, rng, points)}
                    if method == "sens" and result.category is not None:
                        row["chair"] = float(result.category == "chair")
                    rows.append(row)
                if kind == "foreign" and v == 0 and style == styles[0]:
                    tiles.append((image, space.mesh(result.z, res=65), mesh))
        log(f"{kind} {name}: done")
    if gallery is not None and tiles:
        write_gallery(tiles, gallery)
    return rows


def _shaded(mesh: Mesh, size: int = 160) -> np.ndarray:
    """A mesh shaded from the gallery's three-quarter view, or white paper when nothing shows."""
    framed = framed_render(mesh, view_cameras(CorpusConfig(views=1), np.random.default_rng(0))[0], size) if len(mesh.faces) else None
    return S.shaded(framed[0]) if framed else np.full((size, size), 255, np.uint8)


def write_gallery(tiles, path: Path, columns: int = 2) -> None:
    """Rows of (sketch, output, the true shape), `columns` designs side by side."""
    cells = [np.concatenate([cv2.resize(image, (160, 160), interpolation=cv2.INTER_AREA), _shaded(out), _shaded(truth)], 1)
             for image, out, truth in tiles]
    cells += [np.full_like(cells[0], 255)] * (-len(cells) % columns)
    lines = [np.concatenate(cells[i:i + columns], 1) for i in range(0, len(cells), columns)]
    S.write_image(path, np.concatenate(lines, 0))


def markdown(rows: list[dict], styles=STYLES) -> str:
    """A row per design, then per set (the designs together, each round of ROUNDS apart as well
    when more than one is there, each set of generated chairs):
    the network's IoU per style and over all, its CD and F-score, the mean chair's IoU and CD,
    and with `auto` the share of sketches read as chairs."""
    def of(**match):
        return [r for r in rows if all(r[k] == v for k, v in match.items())]

    names = list(dict.fromkeys(r["name"] for r in rows if r["set"] == "foreign"))
    foreign = of(set="foreign")
    groups = [(n, of(name=n)) for n in names] + [("foreign chairs, all", foreign)]
    rounds = {session: [n for n in names if n in designs] for session, designs in ROUNDS.items()}
    rounds = {session: round_names for session, round_names in rounds.items() if round_names}
    if len(rounds) > 1:
        groups += [(f"foreign chairs of session {session} ({len(round_names)})", [r for r in foreign if r["name"] in round_names])
                   for session, round_names in rounds.items()]
    groups += [(f"{kind} chairs ({len({r['name'] for r in of(set=kind)})})", of(set=kind)) for kind, _ in GENERATED.values() if of(set=kind)]
    read = any("chair" in r for r in rows)
    lines = ["| shape | " + " | ".join(f"IoU {s}" for s in styles) + " | IoU | CD | F@0.02 | mean chair IoU | mean chair CD |"
             + (" read as a chair |" if read else ""), "|" + "---|" * (len(styles) + 6 + read)]
    for title, rs in groups:
        sens, base = [r for r in rs if r["method"] == "sens"], [r for r in rs if r["method"] == "mean"]
        cells = [f"{mean([r['iou'] for r in sens if r['style'] == s]):.3f}" for s in styles]
        cells += [f"{mean([r['iou'] for r in sens]):.3f}", f"{mean([r['cd'] for r in sens]):.4f}",
                  f"{mean([r['f'] for r in sens]):.3f}", f"{mean([r['iou'] for r in base]):.3f}",
                  f"{mean([r['cd'] for r in base]):.4f}"]
        if read:
            cells.append(f"{mean([r['chair'] for r in sens if 'chair' in r]):.0%}")
        bold = title not in names
        lines.append(f"| {'**' + title + '**' if bold else title} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
