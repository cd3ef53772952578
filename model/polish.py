"""`sens train polish`: the latent table's rows of some categories fitted further to their
shapes, the decoder frozen.

Training and refitting fit a row on 512 occupancy points a step, shared with thousands of
other rows, and stop when the time is up: a row ends short of what its shape's own inversion
reaches (a lamp's thin shade walls most). Polishing starts each row from its table latent and
runs the inversion of `ShapeSpace.fit` on the shape's own samples (24k occupancy points, drawn
as `sens eval shape` draws a held-out shape's), several shapes at once. The other rows, the
decoder and every network trained on the table stay as they were; a polished row stays close
to its table latent (`POLISH_LR` and the steps bound how far it moves).

Resumable: the rows polished so far are checkpointed every batch of shapes.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from .data.build import shape_seed
from .eval_shape import occupancy_samples, sampled_shape
from .shape_space import ShapeSpace
from .weights import load_checkpoint, load_weights, save_checkpoint, save_weights

POLISH_LR = 3e-3   # the inversion's


def shape_samples(category: str, row_id: str, row: int) -> tuple[np.ndarray, np.ndarray]:
    """Occupancy points (N, 3) and inside (N,) of the generated shape behind a table row
    (its id is category_seed), sampled as a held-out shape is in `sens eval shape`."""
    return occupancy_samples(sampled_shape(category, shape_seed(row_id), row)[2])


def polish(decoder: Path, latents: Path, categories: list[str], out: Path, steps: int = 300,
           shapes_at_once: int = 4, progress: bool = True) -> dict:
    """Write the table at `latents` to `out` with the rows of `categories` polished; returns
    how many rows were polished and how far they moved (mean absolute change)."""
    from tqdm import tqdm

    tensors, meta = load_weights(latents)
    space = ShapeSpace.load(decoder, latents)
    unknown = set(categories) - set(meta["categories"])
    if unknown:
        raise ValueError(f"the table has no rows of {sorted(unknown)} (it has {sorted(set(meta['categories']))})")
    rows = [i for i, c in enumerate(meta["categories"]) if c in categories]
    z = tensors["latents"].clone()
    state = Path(out).with_name(Path(out).name + "_checkpoint")
    done, run = 0, {"rows": rows, "steps": steps, "latents": str(latents), "decoder": str(decoder)}
    if (saved := load_checkpoint(state)) is not None:
        if saved[1] != run:
            raise ValueError(f"{state} is of another polish (other rows, steps, table or decoder): remove it to start again")
        z[rows], done = saved[0]["rows"], int(saved[0]["done"])
    bar = tqdm(total=len(rows), initial=done, desc="polishing", unit="row", disable=not progress)
    while done < len(rows):
        chunk = rows[done:done + shapes_at_once]
        samples = [shape_samples(meta["categories"][i], meta["ids"][i], i) for i in chunk]
        z[chunk] = space.fit(z[chunk], np.stack([p for p, _ in samples]), np.stack([y for _, y in samples]),
                             steps, POLISH_LR)
        done += len(chunk)
        save_checkpoint(state, {"rows": z[rows], "done": torch.tensor(done)}, run)
        bar.update(len(chunk))
    bar.close()
    save_weights(tensors | {"latents": z}, meta | {"polished": {"categories": categories, "steps": steps}}, out)
    moved = (z[rows] - tensors["latents"][rows]).abs().mean().item()
    return {"rows": len(rows), "mean_abs_change": moved}
