"""Which part latent stands for which piece of a shape: slot assignment.

The decoder has m part slots; a corpus shape has P labelled parts (P <= m). Each part gets
one slot, in a stable semantic order (by label, then instance); the remaining slots go to
the largest pieces, each split in two across its principal axis, until there are m pieces.
So slot i of a chair is always the same kind of thing (its seat comes first), every slot
covers real surface, and a part's slots are known, which is how partial sketches name the
parts they show. Shapes without labels (imported meshes) are one part, split the same way.
"""
from __future__ import annotations

import numpy as np

from .data.shapes.sdf import LABEL_ID


def part_order(labels: list[str], instances: list[int]) -> list[int]:
    """Part indices sorted by (label, instance): the semantic slot order."""
    return sorted(range(len(labels)), key=lambda j: (LABEL_ID.get(labels[j], len(LABEL_ID)), instances[j], j))


def assign_slots(points: np.ndarray, part: np.ndarray, labels: list[str], instances: list[int],
                 slots: int) -> tuple[np.ndarray, np.ndarray]:
    """Surface points (S, 3) with part indices (S,) -> (slot of every point (S,), part of every slot (m,)).

    Parts with no surface point get no slot of their own; more parts than slots is an error."""
    pieces = []  # (part index, point indices)
    for j in part_order(labels, instances):
        idx = np.nonzero(part == j)[0]
        if len(idx):
            pieces.append((j, idx))
    if not pieces:
        raise ValueError("no surface points to assign")
    if len(pieces) > slots:
        raise ValueError(f"{len(pieces)} parts do not fit in {slots} slots")
    while len(pieces) < slots:
        k = max(range(len(pieces)), key=lambda i: len(pieces[i][1]))
        j, idx = pieces[k]
        if len(idx) < 2:
            break
        a, b = _split(points[idx])
        pieces[k:k + 1] = [(j, idx[a]), (j, idx[b])]
    slot = np.zeros(len(points), np.int64)
    owner = np.full(slots, -1, np.int64)
    for i, (j, idx) in enumerate(pieces):
        slot[idx] = i
        owner[i] = j
    return slot, owner


def _split(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Halve a point set across its principal axis; the half towards -axis comes first,
    the axis signed so that its largest component is positive (a stable order)."""
    centred = p - p.mean(0)
    _, _, vt = np.linalg.svd(centred[:: max(1, len(p) // 512)], full_matrices=False)
    axis = vt[0] * np.sign(vt[0][np.argmax(np.abs(vt[0]))])
    t = centred @ axis
    order = np.argsort(t, kind="stable")
    half = len(p) // 2
    return np.sort(order[:half]), np.sort(order[half:])


def slot_moments(points: np.ndarray, slot: np.ndarray, slots: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-slot mean (m, 3), covariance (m, 3, 3) and share of the surface (m,)."""
    mean = np.zeros((slots, 3), np.float32)
    cov = np.tile(np.eye(3, dtype=np.float32) * 1e-4, (slots, 1, 1))
    share = np.zeros(slots, np.float32)
    for i in range(slots):
        p = points[slot == i]
        if len(p) == 0:
            continue
        mean[i] = p.mean(0)
        if len(p) > 1:
            cov[i] = np.cov(p.T).astype(np.float32) + np.eye(3, dtype=np.float32) * 1e-4
        share[i] = len(p) / len(points)
    return mean, cov, share


def slot_agreement(owner_labels: np.ndarray) -> tuple[list[str], np.ndarray]:
    """How stable the meaning of each slot is across shapes: for owner labels (S, m) (the
    label of the part behind slot i of shape s), each slot's most common label and the share
    of shapes whose slot holds it. 1 everywhere would mean slot i is always the same kind of
    part; splits that insert slots shift every later slot of a shape, which lowers it."""
    common, share = [], np.zeros(owner_labels.shape[1])
    for i, column in enumerate(owner_labels.T):
        names, counts = np.unique(column, return_counts=True)
        common.append(str(names[counts.argmax()]))
        share[i] = counts.max() / len(column)
    return common, share
