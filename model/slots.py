"""Which part latent stands for which piece of a shape: slot assignment.

The decoder has m part slots; a corpus shape has P labelled parts. The layouts:

- "split" (the shipped decoder's): each part gets one slot, in a stable semantic order (by
  label, then instance); the remaining slots go to the largest pieces, each split in two
  across its principal axis, until there are m pieces. Every slot covers real surface, but
  a split inserts a slot and moves every later one, so which slot holds a chair's legs
  depends on the area of its seat and back (`sens eval slots`; in the shipped table a
  four-legged chair's first leg sits anywhere in slots 3 to 12), and which leg is which on how
  the generator numbered them (one chair's legs from the left, the next one's from the right).
- "placed": "split" with the parts of one label by place (`part_order`: a chair's legs front
  left, front right, back left, back right).
- "parts_first": "placed" with each part's first piece first, then the pieces the splits
  added, so that a chair's legs sit in slots 2-5 (a stool's in 1-4) whatever the split.
- "grouped": m = 16 slots in fixed ranges per kind of part and category (`GROUPS`): a
  chair's seat is always in slots 0-2, its legs or base in 6-10. Inside its range a group
  splits its largest pieces, or puts several parts in one slot when it has more parts than
  slots. A group the shape lacks (a stool's back) lends its slots to its fallback group.

Either way a part's slots are known, which is how partial sketches name the parts they show.
Shapes without labels (imported meshes), or of no category in `GROUPS`, are one part (or
their parts) split as in "split".
"""
from __future__ import annotations

import itertools

import numpy as np

from .data.shapes.sdf import LABEL_ID


ROW = 0.1   # parts of one label whose centres lie within this of each other front to back make one row


def part_order(labels: list[str], instances: list[int], centres: dict[int, np.ndarray] | None = None) -> list[int]:
    """Part indices in the semantic slot order: by label, then by instance, or with `centres`
    (part -> (3,) centre) by place: front row first (+z), left to right (+x) along a row, so
    that a chair's legs always come front left, front right, back left, back right, in whatever
    order the generator made them (it numbers one chair's legs from the left, the next one's
    from the right: a slot that names a different leg from shape to shape cannot be learnt to
    say which leg a sketch lacks, docs/eval_sketch.md "Session 62")."""
    label = lambda j: LABEL_ID.get(labels[j], len(LABEL_ID))
    order = sorted(range(len(labels)), key=lambda j: (label(j), instances[j], j))
    if centres is None:
        return order
    placed = []
    for _, group in itertools.groupby(order, key=label):
        group = list(group)
        rows = []
        for j in sorted((j for j in group if j in centres), key=lambda j: -centres[j][2]):   # front first
            if rows and centres[rows[-1][0]][2] - centres[j][2] <= ROW:
                rows[-1].append(j)
            else:
                rows.append([j])
        placed += [j for row in rows for j in sorted(row, key=lambda j: centres[j][0])]
        placed += [j for j in group if j not in centres]   # parts without surface last, by instance
    return placed


LAYOUTS = ("split", "placed", "parts_first", "grouped")
PLACED = ("placed", "parts_first")   # the layouts that order parts of one label by place (`part_order`)

# The "grouped" layout: per category, (group, its labels, its slots, the group that takes its
# slots when the shape has none of its labels); the slots of a category sum to 16, in order.
GROUPS = {
    "chair": (("seat", ("seat",), 3, None),
              ("back", ("back",), 3, "seat"),
              ("support", ("leg", "base", "column", "wheel", "runner"), 5, "seat"),
              ("arm", ("arm",), 2, "back"),
              ("stretcher", ("stretcher",), 3, "support")),
    "lamp": (("base", ("lamp_base", "canopy"), 3, None),
             ("stem", ("pole", "lamp_arm", "joint", "cord"), 4, "base"),
             ("shade", ("shade",), 6, None),
             ("bulb", ("bulb",), 3, "shade")),
    "airplane": (("fuselage", ("fuselage", "cockpit"), 4, None),
                 ("wing", ("wing",), 4, None),
                 ("tail", ("horizontal_tail", "vertical_tail"), 3, "fuselage"),
                 ("engine", ("engine", "propeller"), 3, "wing"),
                 ("gear", ("landing_gear",), 2, "fuselage")),
}
GROUPED_SLOTS = 16


def assign_slots(points: np.ndarray, part: np.ndarray, labels: list[str], instances: list[int],
                 slots: int, layout: str = "split") -> tuple[np.ndarray, np.ndarray]:
    """Surface points (S, 3) with part indices (S,) -> (slot of every point (S,), part of every slot (m,)).

    Parts with no surface point get no slot of their own. In the "split" layout more parts
    than slots is an error; in "grouped" a slot may hold several parts (its owner is the first)."""
    if layout not in LAYOUTS:
        raise ValueError(f"unknown slot layout {layout!r}; have {LAYOUTS}")
    held = {j: np.nonzero(part == j)[0] for j in range(len(labels))}
    centres = {j: points[idx].mean(0) for j, idx in held.items() if len(idx)} if layout in PLACED else None
    pieces = [(j, held[j]) for j in part_order(labels, instances, centres) if len(held[j])]
    if not pieces:
        raise ValueError("no surface points to assign")
    groups = _category_groups(labels) if layout == "grouped" else None
    if groups is None:
        if len(pieces) > slots:
            raise ValueError(f"{len(pieces)} parts do not fit in {slots} slots")
        ranges = [(list(range(slots)), [], pieces)]
    else:
        if slots != GROUPED_SLOTS:
            raise ValueError(f"the grouped slot layout has {GROUPED_SLOTS} slots, not {slots}")
        ranges = _group_ranges(groups, pieces, labels)
    slot = np.zeros(len(points), np.int64)
    owner = np.full(slots, -1, np.int64)
    for own, lent, group in ranges:
        pieces = _fit(points, group, len(own))
        if layout == "parts_first":
            pieces = _parts_first(pieces)
        where = own[:len(pieces)]
        for extra in lent:   # the second half of the largest piece; its own slot keeps the first
            k = _split_largest(points, pieces)
            if k is None:
                break
            where.insert(k + 1, extra)
        for i, (j, idx) in zip(where, pieces):
            slot[idx] = i
            owner[i] = j
    return slot, owner


def _parts_first(pieces: list) -> list:
    """Each part's first piece in their order, then the pieces its splits added, in theirs."""
    first = [k == 0 or pieces[k - 1][0] != piece[0] for k, piece in enumerate(pieces)]
    return [p for p, f in zip(pieces, first) if f] + [p for p, f in zip(pieces, first) if not f]


def _category_groups(labels: list[str]):
    """The groups of the one category whose groups hold every label, or None."""
    for groups in GROUPS.values():
        known = {name for _, names, _, _ in groups for name in names}
        if set(labels) <= known:
            return groups
    return None


def _group_ranges(groups, pieces, labels) -> list[tuple[list[int], list[int], list]]:
    """(own slots, lent slots, pieces) of every group the shape has: a group fills its own
    range as it would alone, then splits its pieces further into the slots of the groups it
    stands in for, so that its own slots mean the same with or without them."""
    start, slots_of, lent, pieces_of, fallback = 0, {}, {}, {}, {}
    for name, names, count, back in groups:
        slots_of[name], lent[name] = list(range(start, start + count)), []
        pieces_of[name] = [(j, idx) for j, idx in pieces if labels[j] in names]
        fallback[name] = back
        start += count
    for name, _, _, _ in groups:
        if pieces_of[name]:
            continue
        heir = fallback[name]
        while heir is not None and not pieces_of[heir]:
            heir = fallback[heir]
        if heir is None:   # no fallback the shape has: the group with the most surface
            heir = max(pieces_of, key=lambda g: sum(len(idx) for _, idx in pieces_of[g]))
        lent[heir] += slots_of[name]
    return [(slots_of[name], lent[name], pieces_of[name]) for name, _, _, _ in groups if pieces_of[name]]


def _fit(points: np.ndarray, pieces: list, count: int) -> list:
    """`pieces` (part, point indices) made `count`: the largest split in two until there are
    enough (or nothing is left to split), consecutive ones merged when there are too many."""
    pieces = list(pieces)
    if len(pieces) > count:   # consecutive parts share a slot; its owner is the first of them
        chunk = np.arange(len(pieces)) * count // len(pieces)
        merged = []
        for c in range(count):
            members = [piece for piece, k in zip(pieces, chunk) if k == c]
            merged.append((members[0][0], np.concatenate([idx for _, idx in members])))
        return merged
    while len(pieces) < count and _split_largest(points, pieces) is not None:
        pass
    return pieces


def _split_largest(points: np.ndarray, pieces: list) -> int | None:
    """Halve the piece with the most points, in place (its second half right after it); its
    index, or None when no piece has two points."""
    k = max(range(len(pieces)), key=lambda i: len(pieces[i][1]))
    j, idx = pieces[k]
    if len(idx) < 2:
        return None
    a, b = _split(points[idx])
    pieces[k:k + 1] = [(j, idx[a]), (j, idx[b])]
    return k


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
