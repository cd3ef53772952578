"""`sens eval parts`: the two part-level figures of the sketch network issue.

- Presence: partial outlines of held-out shapes (seeds no training run used, drawn like the
  corpus's "partial" style), one per view; a slot is drawn when the part behind it is, and
  the network's presence score (> 0.5) should say so. Each is framed as any input is (its
  ink fills the window), or with --window as the corpus stores it (its full sketch's window).
  Accuracy over all slots, and over the slots that were left out of the drawing (the harder
  half), also per label of the part behind them (a chair's left-out leg is one of four).
  Also per part, as the issue words it ("parts classified right"): a part is called drawn
  when the mean score of its slots is above 0.5. A seat or back split over several slots
  counts once, so this weighs legs and bases, the hard parts, more than the slot figure does.
  Also over the slots whose part is in sight in the full sketch's view (at least SEEN_PIXELS
  pixels of its render): leaving out a part that nothing shows (a bulb inside its shade, a
  landing gear behind an engine) leaves the sketch as it was, so no network can tell.
  And over the slots judged by the part they decode to (the part of the true shape nearest
  most of the slot's faces in the output's mesh at the app's live grid, 65^3): what the app
  shows, where a part that the network completed is coloured apart. The other figures judge
  a slot by the part the latent table gives it, which the network's slot need not decode to.
  With `ceiling`, also the best per-part figure any network could reach: some partial sketches
  draw alike whichever of a chair's legs they leave out (three lone legs, framed to fill the
  window), or whether a hidden part is left out at all, so that is not in the sketch
  (`alike_subsets`, `best_rates`).
- Refinement: part latents of held-out shapes (inverted with the shipped decoder frozen),
  25 % of the slots masked at random; L1 between the refinement network's regenerated slots
  and the true ones, against filling them with the mean training latent of each slot (and,
  stricter, the mean of the shape's own category, which the network is not told).
"""
from __future__ import annotations

import itertools
from collections import Counter, defaultdict

import numpy as np
import torch
from scipy.ndimage import distance_transform_edt
from scipy.spatial import cKDTree

from .data import sketch as S
from .data.build import SEEN_PIXELS, CorpusConfig, framed_render, parts_in_sight, sketch_view, view_cameras
from .data.shapes import shape_rng
from .eval_shape import HELDOUT_SEED, heldout_shape, invert_samples
from .pipeline import SketchPipeline
from .slots import assign_slots


DECODED_FACES = 5   # a slot with fewer faces in the output's mesh is not judged by the part it decodes to
DECODED_RES = 65    # the app's live grid (the mesh itself is `pipe.mesh`'s: the export mesher's bands and repair)


def slot_owners(shape, samples, config) -> np.ndarray:
    """(m,) the shape's part index behind each slot, in the decoder `config`'s layout."""
    return assign_slots(samples.surface_points, samples.surface_part, shape.labels,
                        [p.instance for p in shape.parts], config.parts, config.slot_layout)[1]


def decoded_owners(mesh, surface_points: np.ndarray, surface_part: np.ndarray, slots: int,
                   least_faces: int = DECODED_FACES) -> np.ndarray:
    """(m,) the true shape's part that each slot of an output `mesh` decodes to: the part of
    the surface point nearest most of the slot's face centroids; -1 for a slot with fewer than
    `least_faces` faces (it shows nothing to judge)."""
    owner = np.full(slots, -1, np.int64)
    if not len(mesh.faces):
        return owner
    nearest = surface_part[cKDTree(surface_points).query(mesh.vertices[mesh.faces].mean(1))[1]]
    for s in range(slots):
        mine = nearest[mesh.face_part == s]
        if len(mine) >= least_faces:
            owner[s] = np.bincount(mine).argmax()
    return owner


ALIKE_PX = 2.0      # ink within this distance of the other drawing's counts as drawn by both
ALIKE_SUBSETS = 40  # the most subsets of as many parts of each label tried for one partial sketch


def ink_difference(a: np.ndarray, b: np.ndarray, px: float = ALIKE_PX) -> int:
    """How many ink pixels of either mask lie farther than `px` from the other's ink (all of
    them when the other is blank)."""
    far = lambda x, y: int(x.sum()) if not y.any() else int((distance_transform_edt(~y)[x] > px).sum())
    return far(a, b) + far(b, a)


def _other_subsets(present: np.ndarray, labels: list[str], limit: int):
    """The part subsets a partial sketch could be mistaken for: those with as many parts of
    each label as `present` (which legs, which arms; at most `limit` of them), then `present`
    with one part toggled (a part hidden behind others draws nothing either way)."""
    groups = defaultdict(list)
    for i, label in enumerate(labels):
        groups[label].append(i)
    choices = [itertools.combinations(idx, int(present[idx].sum())) for idx in groups.values()]
    for combo in itertools.islice(itertools.product(*map(list, choices)), limit + 1):
        subset = np.zeros(len(labels), bool)
        subset[[i for chosen in combo for i in chosen]] = True
        if (subset != present).any():
            yield subset
    for i in range(len(labels)):
        toggled = present.copy()
        toggled[i] = not toggled[i]
        if toggled.any():
            yield toggled


def alike_subsets(mesh, camera, window, present: np.ndarray, labels: list[str],
                  pixels: int = SEEN_PIXELS, limit: int = ALIKE_SUBSETS) -> list[np.ndarray]:
    """The other part subsets (`_other_subsets`) whose partial sketch differs from the one
    `present` draws by fewer than `pixels` ink pixels (`ink_difference`; both drawn at one line
    width in the view's `window`; framing them as any input is framed cannot tell them apart
    either, as it depends on the drawing alone): sketches no network can tell from this one."""
    def drawn(keep):
        return S.partial(mesh, camera, keep, size=S.SIZE, window=window)[0] < 128

    mine = drawn(present)
    return [subset for subset in _other_subsets(present, labels, limit) if ink_difference(mine, drawn(subset)) < pixels]


def best_rates(subsets: list[np.ndarray]) -> np.ndarray:
    """(P,) the best chance of calling each part right when the sketch is any of `subsets`
    (bool (P,) each, equally likely): the share of the majority's answer."""
    drawn = np.stack(subsets).mean(0)
    return np.maximum(drawn, 1 - drawn)


def evaluate_presence(pipe: SketchPipeline, categories, shapes: int = 10, views: int = 3, reframe: bool = True,
                      first: int = 0, ceiling: bool = False, log=print) -> dict:
    """`reframe` False: each partial sketch goes to the network in its full sketch's window, as
    the corpus trains it (True: framed as any input is, `SketchPipeline.infer`). `first`: the
    held-out shapes are `first` to `first + shapes - 1` (a second set to check a first one's finding).
    `ceiling`: also the per-part figure of a network that calls right every part the sketch shows
    (`alike_subsets`, `best_rates`)."""
    if first < 0:
        raise ValueError(f"held-out shapes are numbered from 0, got first {first}")
    out = {}
    for category in categories:
        right = total = seen_right = seen = decoded_right = decoded = part_right = parts = 0
        decoded_part_right = decoded_parts = 0
        best = 0.0
        dropped, dropped_right = Counter(), Counter()   # left-out slots, and those scored right, per owner label
        shown_out, shown_out_right = Counter(), Counter()   # the same by the part a slot decodes to
        for k in range(first, first + shapes):
            shape, mesh, samples = heldout_shape(category, k)
            owner = slot_owners(shape, samples, pipe.space.config)
            rng = np.random.default_rng(shape_rng(category, HELDOUT_SEED + k).integers(2 ** 63))
            for camera in view_cameras(CorpusConfig(views=views), rng):
                framed = framed_render(mesh, camera, 256)
                sight = parts_in_sight(framed, len(shape.parts))
                for _, image, present in sketch_view(mesh, camera, ["partial"], len(shape.parts), rng, 256, framed):
                    truth = np.isin(owner, np.nonzero(present)[0])
                    result = pipe.infer(image, reframe)
                    guess = result.presence > 0.5
                    right += int((guess == truth).sum())
                    total += len(truth)
                    judged_parts = np.unique(owner[owner >= 0])
                    for p in judged_parts:
                        part_right += int((result.presence[owner == p].mean() > 0.5) == present[p])
                        parts += 1
                    if ceiling:
                        alike = alike_subsets(mesh, camera, framed[1], present, shape.labels)
                        best += float(best_rates([present] + alike)[judged_parts].sum())
                    decidable = (owner < 0) | sight[np.maximum(owner, 0)]   # a slot without a part is decidable
                    seen_right += int((guess == truth)[decidable].sum())
                    seen += int(decidable.sum())
                    shown = decoded_owners(pipe.mesh(result, DECODED_RES), samples.surface_points,
                                           samples.surface_part, len(truth))
                    judged = shown >= 0
                    shown_drawn = present[np.maximum(shown, 0)]   # whether the part each slot decodes to is drawn
                    decoded_right += int((guess == shown_drawn)[judged].sum())
                    decoded += int(judged.sum())
                    for slot in np.nonzero(judged & ~shown_drawn)[0]:
                        shown_out[shape.labels[shown[slot]]] += 1
                        shown_out_right[shape.labels[shown[slot]]] += int(not guess[slot])
                    for p in np.unique(shown[judged]):   # per part, by the slots that decode to it
                        decoded_part_right += int((result.presence[shown == p].mean() > 0.5) == present[p])
                        decoded_parts += 1
                    for slot in np.nonzero(~truth)[0]:
                        label = shape.labels[owner[slot]] if owner[slot] >= 0 else "none"
                        dropped[label] += 1
                        dropped_right[label] += int(not guess[slot])
            log(f"presence {category} {k + 1 - first}/{shapes}")
        out[category] = {"accuracy": right / max(total, 1), "part_accuracy": part_right / max(parts, 1), "parts": parts,
                         **({"part_ceiling": best / max(parts, 1)} if ceiling else {}),
                         "in_sight_accuracy": seen_right / max(seen, 1),
                         "in_sight_slots": seen,
                         "decoded_accuracy": decoded_right / max(decoded, 1), "decoded_slots": decoded,
                         "decoded_part_accuracy": decoded_part_right / max(decoded_parts, 1), "decoded_parts": decoded_parts,
                         "left_out_accuracy": dropped_right.total() / max(dropped.total(), 1), "slots": total,
                         "left_out_by_label": {label: (dropped_right[label], n) for label, n in sorted(dropped.items())},
                         "decoded_left_out_by_label": {label: (shown_out_right[label], n) for label, n in sorted(shown_out.items())}}
    return out


def evaluate_refinement(pipe: SketchPipeline, categories, shapes: int = 10, trials: int = 8, share: float = 0.25,
                        invert_steps: int = 100, log=print) -> dict:
    if pipe.refine_net is None:
        raise ValueError("no refinement network was loaded")
    space = pipe.space
    m = space.config.parts
    every_mean = space.latents.z.mean(0)
    out = {}
    for category in categories:
        own_mean = space.latents.of(category).mean(0)
        errors = {"refined": [], "mean": [], "category_mean": []}
        rng = np.random.default_rng(0)
        for k in range(shapes):
            shape, _, samples = heldout_shape(category, k)
            z = invert_samples(space, shape, samples, invert_steps)
            for _ in range(trials):
                mask = np.zeros(m, bool)
                mask[rng.choice(m, max(1, round(share * m)), replace=False)] = True
                with torch.no_grad():
                    refined = pipe.refine_net(z[None], torch.from_numpy(mask)[None])[0]
                for name, fill in (("refined", refined), ("mean", every_mean), ("category_mean", own_mean)):
                    errors[name].append(float((fill[mask] - z[mask]).abs().mean()))
            log(f"refinement {category} {k + 1}/{shapes}")
        r = {name: float(np.mean(v)) for name, v in errors.items()}
        r["ratio"] = r["refined"] / r["mean"]
        r["ratio_category"] = r["refined"] / r["category_mean"]
        out[category] = r
    return out


def markdown(presence: dict, refinement: dict) -> str:
    lines = ["| category | presence accuracy | on left-out slots | slots | per part (parts) | on parts in sight (slots) |"
             " by the parts the slots decode to (slots) | per part, by the slots that decode to it (parts) | refined L1 | mean-latent L1 | ratio | category-mean L1 | ratio |",
             "|" + "---|" * 13]
    for c in sorted(presence.keys() | refinement.keys()):
        p, r = presence.get(c), refinement.get(c)
        left = (f"{p['accuracy']:.3f} | {p['left_out_accuracy']:.3f} | {p['slots']} | "
                f"{p['part_accuracy']:.3f} ({p['parts']})"
                + (f", ceiling {p['part_ceiling']:.3f}" if "part_ceiling" in p else "") + " | "
                f"{p['in_sight_accuracy']:.3f} ({p['in_sight_slots']}) | "
                f"{p['decoded_accuracy']:.3f} ({p['decoded_slots']}) | "
                f"{p['decoded_part_accuracy']:.3f} ({p['decoded_parts']})") if p else " | | | | | | "
        right = (f"{r['refined']:.4f} | {r['mean']:.4f} | {r['ratio']:.2f} | {r['category_mean']:.4f} | "
                 f"{r['ratio_category']:.2f}") if r else " | | | | "
        lines.append(f"| {c} | {left} | {right} |")
    if presence:
        by_label = lambda counts: ", ".join(f"{label} {k}/{n}" for label, (k, n) in counts.items())
        lines += ["", "| category | left-out slots right, by the label of their part | slots that decode to a left-out part, right, by its label |",
                  "|---|---|---|"]
        lines += [f"| {c} | {by_label(p['left_out_by_label'])} | {by_label(p['decoded_left_out_by_label'])} |"
                  for c, p in sorted(presence.items())]
    return "\n".join(lines)
