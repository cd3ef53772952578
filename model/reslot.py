"""`sens latents reslot`: a latent table's rows moved into another slot layout (model/slots.py).

A table row's slot i holds part `slot_part[i]` of its shape. To try another layout (session
62: "placed", "parts_first") a trained table need not be trained again: each row's latents are
permuted so that every slot holds what the layout puts there, a part split over several slots
keeping its pieces in their order. The decoder reads a slot's latent the same wherever it
sits, save for a small learnt code per slot (`PartFields.slot`): moved rows of data/chair
decode 0.009 IoU worse in "placed" and 0.08 in "parts_first" (docs/eval_sketch.md "Session 62").

Each row's shape comes from a corpus that holds it (its stored surface samples, as training
assigned its slots), or else from the generator by its id's seed (as `sens train polish`
samples it).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .data.build import mapped, read_manifest, shape_seed
from .eval_shape import sampled_shape
from .slots import assign_slots
from .weights import load_weights, save_weights


def permutation(old: np.ndarray, new: np.ndarray) -> np.ndarray | None:
    """(m,) the old slot whose latent each new slot takes, from the part behind every slot in
    the old and the new order (-1: none). The pieces of a part split over several slots are
    matched in their order; the empty slots in theirs. None where a part has more slots in one
    order than in the other: the shape's samples split it otherwise than the table's did (a few
    rows in a thousand, whose pieces tie in size), so no permutation maps one onto the other."""
    perm = np.full(len(new), -1, np.int64)
    for part in np.unique(np.concatenate([old, new])):
        was, now = np.nonzero(old == part)[0], np.nonzero(new == part)[0]
        if len(was) != len(now):
            return None
        perm[now] = was
    return perm


def _corpus_shapes(corpora: list[Path]) -> dict[str, tuple[Path, dict]]:
    return {entry["id"]: (corpus, entry) for corpus in corpora for entry in read_manifest(corpus)}


def _owners(job) -> np.ndarray:
    """The part behind each slot of a table row's shape in the layout asked for.
    `job`: (row id, category, row, (corpus, entry) where a corpus holds the shape, slots, layout)."""
    row_id, category, row, held, slots, layout = job
    if held is not None:
        corpus, entry = held
        data = np.load(corpus / "shapes" / f"{row_id}.npz")
        points, part = data["surface_points"].astype(np.float32), data["surface_part"].astype(np.int64)
        labels, instances = entry["labels"], entry["instances"]
    else:
        shape, _, samples = sampled_shape(category, shape_seed(row_id), row)
        points, part = samples.surface_points, samples.surface_part
        labels, instances = shape.labels, [p.instance for p in shape.parts]
    return assign_slots(points, part, labels, instances, slots, layout)[1]


def reslot(latents: Path, out: Path, corpora: list[Path] = (), layout: str = "split", workers: int = 2,
           progress: bool = True) -> dict:
    """Write the table at `latents` to `out` with every row's slots in `layout` (the
    shapes no corpus holds generated on `workers` processes); returns how many rows moved, how
    many slots each moved row changed, and the rows kept as they were (`permutation`)."""
    from tqdm import tqdm

    tensors, meta = load_weights(latents)
    z, slot_part = tensors["latents"].clone(), tensors["slot_part"].clone()
    held = _corpus_shapes([Path(c) for c in corpora])
    jobs = [(sid, category, i, held.get(sid), z.shape[1], layout) for i, (sid, category) in enumerate(zip(meta["ids"], meta["categories"]))]
    slots_moved, kept = [], []
    with mapped(_owners, jobs, workers, ordered=True) as owners:
        for i, new in enumerate(tqdm(owners, total=len(jobs), desc="reslotting", unit="row", disable=not progress)):
            perm = permutation(slot_part[i].numpy(), new)
            if perm is None:
                kept.append(meta["ids"][i])
            elif (changed := int((perm != np.arange(len(perm))).sum())):
                slots_moved.append(changed)
                z[i], slot_part[i] = z[i][perm], slot_part[i][perm]
    report = {"rows": len(z), "rows_moved": len(slots_moved), "from_corpora": sum(i in held for i in meta["ids"]),
              "slots_moved_per_moved_row": float(np.mean(slots_moved)) if slots_moved else 0.0,
              "rows_kept_as_they_were": kept}
    save_weights(tensors | {"latents": z, "slot_part": slot_part}, meta | {"reslotted": {"from": str(latents)} | report}, out)
    return report
