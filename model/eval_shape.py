"""`sens eval shape`: how good the shipped shape decoder is, per category.

- reconstruction IoU at 64^3 against the exact occupancy of the generator, on training
  shapes (their shipped latents) and on held-out shapes after inversion; and for the training
  shapes, the share of each part label's inside voxels that the decoder leaves out, and their
  IoU once Gaussian noise of standard deviation NOISE is added to their latents (how brittle
  the latent space is: a sketch network's latents are off by about 0.35 a number);
- part locality: swap one part latent for the same part of another shape; the share of the
  changed occupancy voxels that lie within 2 sigma of that part's Gaussian (old or new);
- meshing: p50 time of a 128^3-effective coarse-to-fine mesh (float32, parts asked at the
  face centroids), against dense evaluation, and of the same mesh the way the app meshes
  live (bfloat16 where the CPU has it, LIVE_COARSEST and LIVE_BAND, parts from the grid);
- decimation: Chamfer distance between the decimated (8k faces) and the full mesh; and
  between the coarse-to-fine full mesh and the dense one (what coarse-to-fine misses); the
  share of decimated meshes that are watertight, as exported and as the live mesher leaves them.
"""
from __future__ import annotations

import time
from collections import Counter

import numpy as np
import torch
from scipy.spatial import cKDTree

from .data.build import shape_seed
from .data.shapes import generate
from .data.surface import nearest_part, sample_shape, shape_mesh, surface_samples
from .hardware import bfloat16_is_fast
from .meshing import LIVE_BAND, LIVE_COARSEST, MESH_STAGES, LatentMesher
from .shape_space import ShapeSpace
from .watertight import is_closed

HELDOUT_SEED = 900_000  # far beyond any training seed range
NOISE = 0.2             # the latent noise of the noisy train IoU


def voxel_centres(res: int = 64) -> np.ndarray:
    axis = (np.arange(res, dtype=np.float32) + 0.5) / res * 2 - 1
    return np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def chamfer(a: np.ndarray, b: np.ndarray) -> float:
    """Mean squared nearest-neighbour distance, both ways, summed (the paper's CD)."""
    return float((cKDTree(b).query(a)[0] ** 2).mean() + (cKDTree(a).query(b)[0] ** 2).mean())


def mesh_chamfer(a, b, points: int = 100_000) -> float:
    """Chamfer distance between two meshes on `points` surface points each (with 20k, two
    samplings of one mesh already differ by about 1e-4 on a chair)."""
    rng = np.random.default_rng(0)
    return chamfer(surface_samples(a, points, rng)[0], surface_samples(b, points, rng)[0])


def sampled_shape(category: str, seed: int, sample_seed: int):
    """The generator's shape `seed` of a category: the shape, its mesh, and its occupancy and
    labelled surface samples (drawn with `sample_seed`), as inversion fits them."""
    shape = generate(category, seed)
    mesh = shape_mesh(shape, 129, 16000)
    return shape, mesh, sample_shape(shape.sdf, nearest_part(shape), mesh, np.random.default_rng(sample_seed),
                                     8192, 16384, 4096)


def heldout_shape(category: str, k: int):
    """Held-out shape k of a category (a seed no training run used), as `sampled_shape`."""
    return sampled_shape(category, HELDOUT_SEED + k, k)


def occupancy_samples(samples) -> tuple[np.ndarray, np.ndarray]:
    """A shape's occupancy samples: points (N, 3), uniform then near the surface, and inside (N,) bool."""
    return (np.concatenate([samples.uniform_points, samples.near_points]),
            np.concatenate([samples.uniform_sdf, samples.near_sdf]) < 0)


def invert_samples(space: ShapeSpace, shape, samples, steps: int) -> torch.Tensor:
    """Part latents fitted to a shape's samples, decoder frozen."""
    points, inside = occupancy_samples(samples)
    return space.invert(points, inside, samples.surface_points, steps=steps, part=samples.surface_part,
                        labels=shape.labels, instances=[p.instance for p in shape.parts])


def mean(values) -> float:
    return float(np.mean(values)) if len(values) else float("nan")   # nan, not a warning, for a skipped figure


def median(values) -> float:
    return float(np.median(values)) if len(values) else float("nan")


def evaluate_shape(space: ShapeSpace, per_category: int = 20, heldout: int = 20, invert_steps: int = 150,
                   swaps: int = 20, timings: int = 10, seed: int = 0, log=print) -> dict[str, dict[str, float]]:
    grid = voxel_centres(64)
    live_mesher = LatentMesher(space.decoder, bfloat16=bfloat16_is_fast(), grid_parts=True, band=LIVE_BAND,
                               coarsest=LIVE_COARSEST)  # the app's
    results = {}
    categories = sorted(set(space.latents.categories))
    for k, category in enumerate(categories):
        # one stream per category, so that a category's sample does not depend on the other options
        rng = np.random.default_rng((seed, k))
        rows = [i for i, c in enumerate(space.latents.categories) if c == category]
        chosen = rng.choice(rows, size=min(per_category, len(rows)), replace=False)
        train_iou, noisy_iou, inside, missed = [], [], Counter(), Counter()
        noise = torch.Generator().manual_seed(seed * 1000 + k)
        for i in chosen:
            shape = generate(category, shape_seed(space.latents.ids[i]))
            exact = shape.sdf(grid) < 0
            z = space.latents.z[i]
            decoded = space.occupancy(z, grid) > 0
            train_iou.append(iou(decoded, exact))
            noisy_iou.append(iou(space.occupancy(z + NOISE * torch.randn(z.shape, generator=noise), grid) > 0, exact))
            # each inside voxel's part label (that of its nearest part), and whether the decoder has it
            labels = np.array(shape.labels)[nearest_part(shape)(grid[exact])]
            inside.update(labels)
            missed.update(labels[~decoded[exact]])
        held_iou = []
        for k in range(heldout):
            shape, _, samples = heldout_shape(category, k)
            z = invert_samples(space, shape, samples, invert_steps)
            held_iou.append(iou(space.occupancy(z, grid) > 0, shape.sdf(grid) < 0))
        local = []
        pool = space.latents.z[rows]
        for _ in range(swaps):
            a, b = pool[rng.integers(len(pool))], pool[rng.integers(len(pool))]
            part = int(rng.integers(space.config.parts))
            swapped = space.replace_parts(a, b, [part])
            changed = (space.occupancy(a, grid) > 0) != (space.occupancy(swapped, grid) > 0)
            if changed.sum() == 0:
                continue
            x = torch.from_numpy(grid[changed])[None]
            near = np.zeros(int(changed.sum()), bool)
            for z in (a, swapped):
                g = space.gaussians(z)
                near |= (g.mahalanobis(x)[0, :, part] < 4.0).numpy()
            local.append(float(near.mean()))
        exact, live, dense, decim, coarse, closed, live_closed = [], [], [], [], [], [], []
        stages = {stage: [] for stage in MESH_STAGES}
        for _ in range(timings):
            z = pool[rng.integers(len(pool))]
            t = time.perf_counter()
            small = space.mesher.mesh(z, 129, max_faces=8000)
            exact.append(time.perf_counter() - t)
            for stage, seconds in space.mesher.stages.items():
                stages[stage].append(seconds)
            t = time.perf_counter()
            fast = live_mesher.mesh(z, 129, max_faces=8000, closed=False)
            live.append(time.perf_counter() - t)
            closed.append(is_closed(small.faces))
            live_closed.append(is_closed(fast.faces))
            t = time.perf_counter()
            full_dense = space.mesher.mesh(z, 129, max_faces=None, dense=True)
            dense.append(time.perf_counter() - t)
            full = space.mesher.mesh(z, 129, max_faces=None)
            if len(small.faces) and len(full.faces):
                decim.append(mesh_chamfer(small, full))
                coarse.append(mesh_chamfer(full, full_dense))
        results[category] = {
            "train_iou": mean(train_iou), "noisy_train_iou": mean(noisy_iou), "heldout_iou": mean(held_iou),
            "locality": mean(local),
            "mesh_p50_ms": 1000 * median(exact), "live_p50_ms": 1000 * median(live),
            "mesh_stages_p50_ms": {stage: 1000 * median(v) for stage, v in stages.items()},
            "dense_p50_ms": 1000 * median(dense), "speedup": median(dense) / median(exact),
            "decimation_cd": mean(decim), "coarse_to_fine_cd": mean(coarse),
            "watertight": mean(closed), "live_watertight": mean(live_closed),
            # of the training shapes' inside voxels of each part label, the share the decoder leaves out
            "missed_by_label": {str(label): missed[label] / count for label, count in sorted(inside.items())},
        }
        log(f"{category}: {results[category]}")
    return results


def markdown(results: dict[str, dict[str, float]]) -> str:
    head = (f"| category | train IoU | train IoU, latent noise {NOISE} | held-out IoU (inverted) | part locality "
            "| mesh p50 (ms) | fast mesh p50 (ms) | dense p50 (ms) | speed-up | decimation CD | coarse-to-fine CD "
            "| watertight, decimated (live) |")
    lines = [head, "|" + "---|" * 12]
    for c, r in results.items():
        lines.append(f"| {c} | {r['train_iou']:.3f} | {r['noisy_train_iou']:.3f} | {r['heldout_iou']:.3f} | {r['locality']:.3f} | "
                     f"{r['mesh_p50_ms']:.0f} | {r['live_p50_ms']:.0f} | {r['dense_p50_ms']:.0f} | {r['speedup']:.1f}x | "
                     f"{r['decimation_cd']:.2e} | {r['coarse_to_fine_cd']:.2e} | "
                     f"{r['watertight']:.2f} ({r['live_watertight']:.2f}) |")
    return "\n".join(lines)


def stages_markdown(results: dict[str, dict]) -> str:
    """Where an export mesh's time goes, per category: each stage's p50."""
    lines = ["| category | export mesh p50 (ms) | " + " | ".join(f"{stage} p50" for stage in MESH_STAGES) + " |",
             "|" + "---|" * (len(MESH_STAGES) + 2)]
    for c, r in results.items():
        lines.append(f"| {c} | {r['mesh_p50_ms']:.0f} | " + " | ".join(f"{r['mesh_stages_p50_ms'][stage]:.0f}" for stage in MESH_STAGES) + " |")
    return "\n".join(lines)


def missed_markdown(results: dict[str, dict]) -> str:
    """Where train IoU goes: per category, each part label's share of inside voxels missed."""
    lines = ["| category | inside voxels missed, by part label |", "|---|---|"]
    for c, r in results.items():
        lines.append(f"| {c} | " + ", ".join(f"{label} {share:.2f}" for label, share in r["missed_by_label"].items()) + " |")
    return "\n".join(lines)


def table_latents(space: ShapeSpace, shapes: int, seed: int = 0) -> dict[str, list[torch.Tensor]]:
    """`shapes` training latents of every category, drawn at random."""
    rng = np.random.default_rng(seed)
    out = {}
    for category in sorted(set(space.latents.categories)):
        pool = space.latents.of(category)
        out[category] = [pool[rng.integers(len(pool))] for _ in range(shapes)]
    return out


def parse_setting(text: str) -> tuple[int, tuple[float, ...]]:
    """"COARSEST:BAND[,BAND...]" (e.g. "17:3,0") -> (coarsest grid, bands from the coarsest level)."""
    try:
        coarsest, bands = text.split(":")
        return int(coarsest), tuple(float(b) for b in bands.split(","))
    except ValueError:
        raise ValueError(f"a meshing setting is COARSEST:BAND[,BAND...], e.g. 17:3,0; got {text!r}") from None


def compare_meshers(space: ShapeSpace, settings: list[tuple[int, tuple[float, ...]]], latents: dict[str, list],
                    res: int = 129, bfloat16: bool = False, log=print) -> list[dict]:
    """Coarse-to-fine meshing with each (coarsest grid, bands) setting against dense evaluation
    of the same grid: network points asked per mesh, p50 time, and the Chamfer distance
    between the undecimated coarse-to-fine and dense meshes (what the setting lets slip), and
    how many meshes have exactly the dense mesh's face count (a sliver that Chamfer on 50k
    points cannot tell from sampling noise still changes it)."""
    rows = []
    dense_mesher = LatentMesher(space.decoder, bfloat16=bfloat16)   # the settings' own network, every node asked
    for category, zs in latents.items():
        dense = [dense_mesher.mesh(z, res, max_faces=None, dense=True) for z in zs]
        for coarsest, bands in settings:
            mesher = LatentMesher(space.decoder, bfloat16=bfloat16, band=bands, coarsest=coarsest)
            mesher.mesh(zs[0], res, max_faces=None)   # warm-up, not counted
            mesher.points_asked = 0
            times, cds, same = [], [], 0
            for z, reference in zip(zs, dense):
                t = time.perf_counter()
                full = mesher.mesh(z, res, max_faces=None)
                times.append(time.perf_counter() - t)
                cds.append(mesh_chamfer(full, reference, 50_000) if len(full.faces) else float("inf"))
                same += len(full.faces) == len(reference.faces)
            rows.append({"category": category, "coarsest": coarsest, "band": ",".join(f"{b:g}" for b in bands),
                         "points": mesher.points_asked / len(zs), "p50_ms": 1000 * float(np.median(times)),
                         "cd_median": float(np.median(cds)), "cd_max": max(cds),
                         "dense_faces": f"{same}/{len(zs)}"})
            log(rows[-1])
    return rows


def meshers_markdown(rows: list[dict]) -> str:
    lines = ["| category | coarsest grid | band | points asked per mesh | p50 (ms, undecimated) | CD to dense, median | "
             "CD to dense, max | as many faces as dense |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['category']} | {r['coarsest']} | {r['band']} | {r['points']:.0f} | {r['p50_ms']:.0f} | "
                     f"{r['cd_median']:.1e} | {r['cd_max']:.1e} | {r['dense_faces']} |")
    return "\n".join(lines)
