"""`sens train sketch` and `sens train refine`.

The sketch network learns to map corpus sketches (all five styles, augmented on the fly:
perspective, flip, stroke width, as SketchSet.augmentation allows) to the part latents the
shape decoder's training gave their shapes; partial sketches add the presence loss; with
`decoder`, the occupancy that the predicted latents decode to is scored too, and with
`decoder_lr` that decoder's part fields learn to decode the predicted latents as well as the
table's (the run exports it beside the network). The refinement
network learns to regenerate masked part latents from the others, on the same latents.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn as nn
from scipy.optimize import linear_sum_assignment

from .data import sketch as S
from .data.build import cut_views, read_manifest, stored_pngs
from .data.render import Camera, project
from .decoder import ShapeDecoderConfig, gaussian_mlp
from .hardware import bfloat16_step
from .pipeline import ink, load_sketch_net
from .shape_space import WEIGHTS
from .slots import assign_slots, slot_moments
from .sketch_net import RefineNet, RefineNetConfig, SketchNet, SketchNetConfig, refine_loss, sketch_losses
from .training import TrainingRun, distributed
from .weights import load_weights, save_weights


def check_reframe(reframe) -> None:
    if reframe not in (False, True, "partial"):
        raise ValueError(f"reframe must be false, true or \"partial\", got {reframe!r}")


TRAINED = ("all", "presence")


@dataclass
class SketchTrainConfig:
    latents: str = "runs/shape/latents"
    corpora: list[str] = field(default_factory=lambda: ["data/chair", "data/lamp", "data/airplane"])
    categories: list[str] | None = None   # None: every category (the multi-class network)
    styles: list[str] = field(default_factory=lambda: list(S.STYLES))  # an ablation drops "abstract" or "partial"
    # the views added to a corpus after it was built (`sens data add-view NAME`) to train on, by
    # name: None every one the corpora have, [] none (the corpus's own views only)
    views: list[str] | None = None
    # the same by corpus, as `corpora` names it, in place of `views` for that corpus:
    # {"data/airplane": ["plan", "rear"]} with views [] trains on the airplanes' added views
    # and on none of the other corpora's (configs/sketch_multi_rear_airplane.json, session 56)
    corpus_views: dict[str, list[str]] | None = None
    # leave out the views whose sketches the corpus cut at the view's edge: a shape that left a
    # close, narrow camera's view was framed by its visible part before session 52
    # (model.data.build.framed_render; 13 % of the classic chairs' sketches, 28 % of the lounge
    # chairs'). A corpus drawn again with `sens data reframe` has none left to leave out.
    whole_views: bool = False
    out: str = "runs/sketch"
    init: str | None = None   # weights to start from (the multi-class network, to fine-tune on chairs; or one with fewer layers, to grow)
    # shape weights (e.g. "weights/shape_decoder") whose frozen decoder scores the predicted latents
    # of full sketches by the occupancy they decode to, beside the paper's latent L1: the L1 weighs
    # every latent number alike, the decoder knows which ones move the surface
    decoder: str | None = None
    occupancy_weight: float = 1.0
    # with `decoder`: the weight of 1 - soft IoU (sigmoid occupancy against the truth, on the
    # uniform half of the samples, so that it weighs the volume as the IoU at 64^3 does). The
    # cross-entropy's best answer where a sketch leaves the shape uncertain is a weak field that
    # hedges; the IoU's is to commit: its expected value rises with a point's occupancy while
    # the chance that the point is inside exceeds IoU / (1 + IoU), and falls otherwise
    iou_weight: float = 0.0
    # with `iou_weight`: the soft IoU scores sigmoid(iou_sharpness * logits), so above 1 it
    # comes nearer the hard IoU at level 0, which asks only a point's side of the surface, and
    # gives less for pushing logits that are already on the right side further out
    iou_sharpness: float = 1.0
    # with `decoder`: its part fields train too, at this learning rate (0: frozen), on the
    # occupancy of the predicted latents and, with the same weight, of the table's latents of
    # the same shapes (which keeps the table decoding as before). The Gaussian head stays
    # frozen, so every table latent keeps its parts' frames and windows, and part locality.
    # The run then exports the decoder beside the network (`out`/shape_decoder, the table as
    # `out`/latents): a decoder fitted to what the network predicts, not only to the table
    decoder_lr: float = 0.0
    points: int = 1024        # occupancy samples per shape and step (half near the surface)
    # presence: a share of every batch drawn from the partial sketches (None: as they come, about
    # 1 in 5), and the weight of a full sketch in the presence loss against a partial one's 1
    partial_share: float | None = None
    full_presence: float = 1.0
    # how often a style's sketches are drawn against another's, by name (1 for a style not
    # named; None: every sketch alike): {"outline": 2} draws outlines twice as often as each
    # other style, within the partial share if one is set
    style_weights: dict[str, float] | None = None
    # the same by corpus, as `corpora` names it (1 for a corpus not named): {"data/lamp": 3}
    # keeps the lamps' share of a batch when the chairs come from three corpora
    corpus_weights: dict[str, float] | None = None
    # L_cls's weight in the loss (the paper's 1); with the occupancy term at 10 the presence
    # loss is about 1 % of the total at 1, and the shipped network was trained at 10
    presence_weight: float = 1.0
    # frame augmented sketches as inference frames its input (S.prepare), so a partial sketch
    # fills the window as a half-drawn one does in the app: "partial" the partial sketches only
    # (the shipped network; a full sketch's corpus window is about S.prepare's already), True
    # every sketch (cost thin line drawings 0.02-0.05 IoU: docs/eval_sketch.md, "Session 17"),
    # False the corpus's framing, where a partial sketch keeps its full sketch's window
    reframe: bool | str = False
    # the chance that a training sketch also goes through S.camera_artefacts (resampled,
    # blurred, JPEG) and the ink steps of inference: drawings that come as photos, scans or
    # resized files then reach the network as they will at inference (S.augment's `degrade`)
    degrade: float = 0.0
    # "presence": train only the presence branch and MLP of `init` (net.presence_layers adds
    # the branch) on L_cls; every other weight is frozen, so the part latents stay bit for bit
    # what `init` predicts and no shape figure needs measuring again
    trained: str = "all"
    # the weight of a grounding loss on partial sketches (0: none; needs net.ground): each part
    # query also says where in the sketch its slot's part lies (the projection of the slot's
    # surface centroid, framed as the network sees the sketch), drawn or not, so that a query
    # knows where to look for its part's ink; presence is then a question of ink there
    ground_weight: float = 0.0
    ground_lr: float | None = None   # the grounding head's learning rate (None: `lr`), for a head new to a trained network
    # sketch network weights whose part latents the network keeps (None: none): `teacher_weight`
    # times the mean L1 between the two networks' latents on every sketch, full or partial,
    # is added to the loss. A fine-tune for presence then moves the shapes only as far as it
    # must; the table's L1 alone lets them drift (docs/eval_sketch.md, "Session 59" and "Session 60")
    teacher: str | None = None
    teacher_weight: float = 0.0
    # the latent table the teacher was trained on, where it is not `latents` (a table moved into
    # another slot order, `sens latents reslot`): the teacher then keeps only the slots that hold
    # the same part of a row's shape in both tables (`agreeing_slots`)
    teacher_latents: str | None = None
    # presence targets that follow the network's own parts: on a partial sketch, the slots
    # whose table parts share a label (a chair's legs) are matched to the network's slots by
    # their Gaussians' means (`matched_presence`), and each slot learns the presence of the
    # part it matched. The table numbers a chair's legs in no fixed order of place, so a slot
    # told "absent" by the table is often the one whose leg the sketch draws; matched, a
    # slot's target is the part it decodes near, as the app shows it
    presence_match: bool = False
    net: SketchNetConfig = field(default_factory=SketchNetConfig)
    steps: int = 20000
    minutes: float | None = None
    batch: int = 32
    lr: float = 3e-4
    warmup: int = 200
    checkpoint_every: int = 250
    threads: int = 2
    seed: int = 0
    bfloat16: bool = True     # the forward pass in bfloat16 autocast where the device is fast at it (hardware.bfloat16_step)

    def __post_init__(self):
        check_reframe(self.reframe)   # a bad config fails here, not after the corpus has loaded
        if self.trained not in TRAINED:
            raise ValueError(f"trained must be one of {TRAINED}, got {self.trained!r}")
        if self.decoder_lr and (not self.decoder or self.trained == "presence"):
            raise ValueError("decoder_lr trains the decoder that scores the latents: give decoder, and train all")
        if self.trained == "presence" and not self.init:
            raise ValueError("trained \"presence\" fine-tunes the presence of a trained network: give init")
        known = S.STYLES + S.LATER_STYLES   # a config may train on a later style (`styles`)
        for name, names, weights in (("style_weights", known, self.style_weights), ("corpus_weights", self.corpora, self.corpus_weights)):
            for key, weight in (weights or {}).items():
                if key not in names or not (isinstance(weight, (int, float)) and 0 < weight < float("inf")):
                    raise ValueError(f"{name} wants one of {', '.join(names)} with a positive weight, got {key!r}: {weight!r}")
        for key, names in (self.corpus_views or {}).items():
            if key not in self.corpora or not (isinstance(names, list) and all(isinstance(n, str) for n in names)):
                raise ValueError(f"corpus_views wants one of {', '.join(self.corpora)} with a list of view names, "
                                 f"got {key!r}: {names!r}")
        if not 0 < self.iou_sharpness < float("inf"):
            raise ValueError(f"iou_sharpness scales the logits of the soft IoU: a positive number, got {self.iou_sharpness}")
        if not 0.0 <= self.degrade <= 1.0:
            raise ValueError(f"degrade is a chance, from 0 to 1, got {self.degrade}")
        if self.ground_weight and not self.net.ground:
            raise ValueError("ground_weight trains the network's grounding head: set net.ground")
        if bool(self.teacher) != (self.teacher_weight > 0):
            raise ValueError("teacher and teacher_weight go together: the network to keep and how hard to keep it")
        if self.teacher_latents and not self.teacher:
            raise ValueError("teacher_latents names the table of a teacher: give the teacher too")
        if self.teacher and self.trained == "presence":
            raise ValueError("a presence run keeps every latent of its init already: it takes no teacher")
        if self.presence_match and not self.decoder:
            raise ValueError("presence_match places the slots by the decoder's Gaussians: give decoder")

    @classmethod
    def from_dict(cls, data: dict) -> "SketchTrainConfig":
        data = dict(data)
        data["net"] = SketchNetConfig(**data.get("net", {}))
        return cls(**data)


class SketchSet:
    """Every corpus sketch of the shapes that have latents, with its targets."""

    def __init__(self, latents: Path, corpora: list[Path], categories=None, styles=S.STYLES, views=None,
                 whole_views: bool = False, corpus_views: dict | None = None, grounding: bool = False,
                 layout: str = "split"):
        """`views`: the added views to train on (SketchTrainConfig.views); `corpus_views` the
        same for the corpora it names, by their path as `corpora` gives it. `grounding`: also
        where each slot's part lies in each sketch (`ground_targets`; `layout` is the decoder's
        slot layout, which places the slots on the shape's surface)."""
        tensors, meta = load_weights(latents)
        self.z, slot_part = tensors["latents"], tensors["slot_part"].long().numpy()
        row_of = {sid: i for i, sid in enumerate(meta["ids"])}
        # each row's slots by the label of their part (its id in self.label_id; -1 no part)
        self.label_id: dict[str, int] = {}
        self.slot_label = torch.full(slot_part.shape, -1, dtype=torch.long)
        self.rows, self.pngs, self.present, self.styles, self.corpora = [], [], [], [], []
        self.ground, self.grounded = [], []
        for corpus in corpora:
            wanted = (corpus_views or {}).get(str(corpus), views)
            for entry in read_manifest(Path(corpus)):
                row = row_of.get(entry["id"])
                if row is None or (categories and entry["category"] not in categories):
                    continue
                data = np.load(Path(corpus) / "shapes" / f"{entry['id']}.npz")
                pngs = stored_pngs(data)
                for slot, part in enumerate(slot_part[row]):
                    if part >= 0:
                        self.slot_label[row, slot] = self.label_id.setdefault(entry["labels"][part], len(self.label_id))
                if grounding:
                    where, known = ground_targets(entry, data, slot_part[row], layout)
                left_out = {i for name, i in entry.get("added_views", {}).items() if wanted is not None and name not in wanted}
                if whole_views:
                    left_out |= cut_views(entry, data)
                for k, s in enumerate(entry["sketches"]):
                    if s["style"] not in styles or s["view"] in left_out:
                        continue
                    self.rows.append(row)
                    self.pngs.append(pngs[k].copy())
                    self.present.append(np.isin(slot_part[row], s["present"]))
                    self.styles.append(s["style"])
                    self.corpora.append(str(corpus))
                    if grounding:
                        self.ground.append(where[s["view"]])
                        self.grounded.append(known)
        if not self.rows:
            raise ValueError("no sketches match the latents, categories, styles and views asked for")
        self.rows = torch.tensor(self.rows)
        self.present = torch.from_numpy(np.stack(self.present))
        self.partial = torch.tensor([style == "partial" for style in self.styles])
        if grounding:
            self.ground, self.grounded = np.stack(self.ground), np.stack(self.grounded)

    def __len__(self) -> int:
        return len(self.rows)

    def augmentation(self, i: int) -> dict:
        """What S.augment may do to sketch i, where its defaults would be wrong:
        - a mirrored partial sketch shows the other side's part left out, while its presence
          targets still name this side's (every corpus shape is mirror symmetric, so a mirrored
          full sketch is the same shape from the mirrored view, a true pair): no flip;
        - a marker thickens lines, not shading (a min filter on grey tones grows dark blotches
          along the edges that no real input has): no marker on shaded renders."""
        return {"partial": {"flip": 0.0}, "shaded": {"bold": 0.0}}.get(self.styles[i], {})

    def batch(self, index: torch.Tensor, rng: np.random.Generator, augment: bool = True,
              reframe: bool | str = False, degrade: float = 0.0) -> dict:
        """Sketches `index`, augmented (`degrade` as SketchTrainConfig.degrade says), framed as
        SketchTrainConfig.reframe says, with their targets."""
        check_reframe(reframe)
        grounding = len(self.ground) > 0
        images, where, known = [], [], []
        for i in index.tolist():
            image = cv2.imdecode(self.pngs[i], cv2.IMREAD_GRAYSCALE)
            moved, box = np.eye(3), None   # a stored pixel -> the same point of the augmented sketch, then of the reframed one
            if augment:
                image, moved = S.augment(image, rng, degrade=degrade, with_warp=True, **self.augmentation(i))
            if reframe is True or (reframe == "partial" and self.partial[i]):
                if grounding:
                    box = S.ink_box(image < 200)   # the box S.prepare's normalize frames (to a pixel or two)
                image = S.prepare(image, len(image))
            images.append(ink(image))
            if grounding:
                px = cv2.perspectiveTransform(self.ground[i][None].astype(np.float64), moved)[0]
                px = px if box is None else box.points(px, len(image))
                where.append(px * (2 / len(image)) - 1)
                # only partial sketches: a flipped full sketch shows each slot's mirror partner there
                known.append(self.grounded[i] & bool(self.partial[i]))
        out = {"sketch": torch.stack(images), "z": self.z[self.rows[index]], "present": self.present[index],
               "partial": self.partial[index], "row": self.rows[index], "slot_label": self.slot_label[self.rows[index]]}
        if grounding:
            out["ground"] = torch.from_numpy(np.stack(where).astype(np.float32))
            out["grounded"] = torch.from_numpy(np.stack(known))
        return out


def ground_loss(where: torch.Tensor, target: torch.Tensor, known: torch.Tensor) -> torch.Tensor:
    """Smooth L1 (beta 0.05: an error counts linearly beyond 6.4 px of a 256 px sketch) between
    where the part tokens place their parts and where they lie, (B, m, 2) in [-1, 1] across the
    image, over the slots `known` (B, m); 0 when there are none."""
    if not known.any():
        return where.new_zeros(())
    return nn.functional.smooth_l1_loss(where[known], target[known], beta=0.05)


def matched_presence(mean: torch.Tensor, table_mean: torch.Tensor, present: torch.Tensor,
                     slot_label: torch.Tensor) -> torch.Tensor:
    """Presence targets (B, m) bool that follow the network's slots (SketchTrainConfig.presence_match):
    within each label of each row (slot_label (B, m), -1 for a slot without a part), the
    network's slots (their Gaussian means `mean` (B, m, 3)) are matched one to one to the
    table's (`table_mean`) at the least total squared distance, and each takes the presence
    `present` (B, m) of the table slot it matched. Slots without a part keep their own."""
    target = present.clone()
    gap = torch.cdist(mean.float(), table_mean.float()).pow(2).cpu().numpy()   # (B, m, m): network slot, table slot
    labels, present_np = slot_label.cpu().numpy(), present.cpu().numpy()
    for b in range(len(labels)):
        for label in np.unique(labels[b][labels[b] >= 0]):
            slots = np.flatnonzero(labels[b] == label)
            if len(slots) > 1 and present_np[b, slots].any() != present_np[b, slots].all():
                mine, theirs = linear_sum_assignment(gap[b][np.ix_(slots, slots)])
                target[b, torch.from_numpy(slots[mine])] = torch.from_numpy(present_np[b, slots[theirs]])
    return target


def agreeing_slots(latents: Path, other: Path) -> torch.Tensor:
    """(rows of `latents`, m) bool: the slots that hold the same part of a row's shape in the
    table `other` (matched by shape id; a row `other` lacks agrees nowhere)."""
    (mine, meta), (theirs, their_meta) = load_weights(latents), load_weights(other)
    row_of = {sid: i for i, sid in enumerate(their_meta["ids"])}
    agree = torch.zeros(mine["slot_part"].shape, dtype=torch.bool)
    for i, sid in enumerate(meta["ids"]):
        if (j := row_of.get(sid)) is not None:
            agree[i] = mine["slot_part"][i] == theirs["slot_part"][j]
    return agree


def _decoder_path(config: SketchTrainConfig) -> Path:
    """The decoder whose latents the run predicts: `decoder`, or the shipped one."""
    return Path(config.decoder) if config.decoder else WEIGHTS / "shape_decoder"


def _decoder_gaussian(config: SketchTrainConfig) -> dict[str, torch.Tensor]:
    """That decoder's Gaussian MLP (ShapeDecoder.to_gaussian), for SketchNetConfig.geometry."""
    tensors, _ = load_weights(_decoder_path(config))
    prefix = "decoder.to_gaussian."
    return {k[len(prefix):]: v.float() for k, v in tensors.items() if k.startswith(prefix)}


def _decoder_config(config: SketchTrainConfig) -> ShapeDecoderConfig:
    """The config of the decoder whose latents the run predicts (`decoder`, or the shipped one)."""
    return ShapeDecoderConfig(**json.loads(_decoder_path(config).with_suffix(".json").read_text())["decoder"])


def _slot_layout(config: SketchTrainConfig) -> str:
    """The slot layout of that decoder, from its config alone."""
    return _decoder_config(config).slot_layout


GROUND_POINTS = 1024   # surface points per shape that frame a view as framed_render's silhouette does


def ground_targets(entry: dict, data, slot_part: np.ndarray, layout: str) -> tuple[np.ndarray, np.ndarray]:
    """Where each slot's part lies in each view's stored sketches: (views, m, 2) pixels (the
    projection of the slot's surface centroid), and (m,) which slots that says something of:
    those with surface whose part is the one the latent table gives the slot (a shape whose
    slots came out otherwise than the table's gets none). Each view is framed as the corpus
    framed it (S.SIZE pixels), by the square round the whole shape's projection with the
    sketches' margin."""
    surface = data["surface_points"].astype(np.float32)
    slot, owner = assign_slots(surface, data["surface_part"].astype(np.int64), entry["labels"],
                               entry["instances"], len(slot_part), layout)
    mean, _, share = slot_moments(surface, slot, len(slot_part))
    known = (share > 0) & (owner == slot_part).all()
    outline = surface[np.linspace(0, len(surface) - 1, GROUND_POINTS).astype(int)]
    where = []
    for view in entry["views"]:
        camera = Camera(**view)
        px = project(outline, camera, S.SIZE)
        (x0, y0), (x1, y1) = px.min(0), px.max(0) + 1
        box = S.square_box(x0, x1, y0, y1)
        where.append(project(mean, camera, S.SIZE, (box.x0, box.y0, box.side)))
    return np.stack(where).astype(np.float32), known


def draw_weights(data: SketchSet, styles: dict[str, float] | None, corpora: dict[str, float] | None) -> torch.Tensor | None:
    """(len(data),) how often each sketch is drawn against another, by its style's and its
    corpus's weight (SketchTrainConfig.style_weights, corpus_weights); None: every one alike."""
    if styles is None and corpora is None:
        return None
    styles, corpora = styles or {}, {str(Path(c)): w for c, w in (corpora or {}).items()}   # "data/lamp/" too
    return torch.tensor([styles.get(s, 1.0) * corpora.get(c, 1.0) for s, c in zip(data.styles, data.corpora)])


def draw_batch(partial: torch.Tensor, size: int, partial_share: float | None, generator: torch.Generator,
               weights: torch.Tensor | None = None) -> torch.Tensor:
    """Sketch indices for a batch, given which sketches are partial: uniform, or with
    `partial_share` of them partial sketches; with `weights` (one per sketch) in proportion to
    them."""
    def draw(pool: torch.Tensor, n: int) -> torch.Tensor:
        if weights is None:
            return pool[torch.randint(0, len(pool), (n,), generator=generator)]
        return pool[torch.multinomial(weights[pool], n, replacement=True, generator=generator)]

    if partial_share is None:
        return draw(torch.arange(len(partial)), size)
    counts = (round(size * partial_share), size - round(size * partial_share))
    pools = (torch.nonzero(partial)[:, 0], torch.nonzero(~partial)[:, 0])
    if any(n and not len(pool) for pool, n in zip(pools, counts)):
        raise ValueError("partial_share asks for sketches of a kind these styles do not have")
    return torch.cat([draw(pool, n) for pool, n in zip(pools, counts) if n])


def soft_iou(logits: torch.Tensor, inside: torch.Tensor, sharpness: float = 1.0) -> torch.Tensor:
    """(B,) IoU of each shape's occupancy probabilities sigmoid(sharpness * logits) (B, N)
    against `inside` (B, N) in {0, 1}: sum(p t) / sum(p + t - p t), 1 where both are empty."""
    p = torch.sigmoid(sharpness * logits)
    both = (p * inside).sum(-1)
    either = (p + inside).sum(-1) - both
    return torch.where(either > 0, both / either.clamp_min(1e-6), torch.ones_like(both))


class OccupancyScore:
    """A shape decoder and the training shapes' occupancy samples: binary cross-entropy and
    soft IoU of the occupancy that predicted latents decode to. The decoder is frozen, or with
    `fields` its part fields train (SketchTrainConfig.decoder_lr)."""

    def __init__(self, weights: Path, latents: Path, corpora: list[Path], points: int, device, bfloat16: bool = False,
                 fields: bool = False, sharpness: float = 1.0):
        from .shape_set import ShapeSet
        from .shape_space import ShapeSpace

        space = ShapeSpace.load(weights, latents)
        self.weights, self.latents = weights, latents   # what export writes the trained decoder beside
        self.decoder = space.decoder.to(device).requires_grad_(False)
        if fields:
            self.decoder.train().fields.requires_grad_(True)
        ids = space.latents.ids
        self.shapes = ShapeSet.load(corpora, self.decoder.config.parts, ids=set(ids), layout=self.decoder.config.slot_layout)
        where = {sid: i for i, sid in enumerate(self.shapes.ids)}
        self.shape_of_row = torch.tensor([where.get(sid, -1) for sid in ids])
        self.points, self.device, self.bfloat16, self.sharpness = points, device, bfloat16, sharpness

    def __call__(self, z: torch.Tensor, rows: torch.Tensor, generator: torch.Generator,
                 table: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Loss terms of latents z (B, m, d) of training rows `rows`: "occupancy", the
        cross-entropy, and "soft_iou", 1 - soft IoU on the uniform samples (`soft_iou`, at the
        score's sharpness); with `table` (their table latents) also "table_occupancy", the
        table latents' cross-entropy at the same points."""
        index = self.shape_of_row[rows.cpu()]
        samples = self.shapes.batch(index, self.points, 1, generator)
        x, inside, uniform = (samples[k].to(self.device) for k in ("x", "inside", "uniform"))
        with bfloat16_step(self.device, self.bfloat16):
            logits = self.decoder(z, x)[0].float()
            terms = {"occupancy": nn.functional.binary_cross_entropy_with_logits(logits, inside),
                     "soft_iou": 1 - soft_iou(logits[:, uniform], inside[:, uniform], self.sharpness).mean()}
            if table is not None:
                terms["table_occupancy"] = nn.functional.binary_cross_entropy_with_logits(self.decoder(table, x)[0].float(), inside)
        return terms

    def export(self, out: Path, trained_with: dict) -> None:
        """The decoder as shape weights in `out`/shape_decoder (the encoder and config of the
        weights it started from), and the latent table beside it as `out`/latents."""
        import shutil

        tensors, meta = load_weights(self.weights)
        tensors.update({f"decoder.{k}": v for k, v in self.decoder.state_dict().items()})
        save_weights(tensors, {**meta, "fine_tuned_with": trained_with}, out / "shape_decoder")
        for suffix in (".safetensors", ".json"):
            shutil.copyfile(self.latents.with_suffix(suffix), (out / "latents").with_suffix(suffix))


class Joint(nn.Module):
    """The sketch network and a decoder that trains with it, as one module: one checkpoint,
    and under DDP one set of synchronised gradients; calling it runs the network."""

    def __init__(self, net: SketchNet, decoder: nn.Module):
        super().__init__()
        self.net, self.decoder = net, decoder

    def forward(self, sketch, ground: bool = False):
        return self.net(sketch, ground)


def train_sketch(config: SketchTrainConfig, progress: bool = True) -> dict:
    from tqdm import tqdm

    torch.set_num_threads(config.threads)
    rank, world, device = distributed()
    data = SketchSet(Path(config.latents), [Path(c) for c in config.corpora], config.categories, config.styles,
                     config.views, config.whole_views, config.corpus_views, grounding=config.ground_weight > 0,
                     layout=_slot_layout(config) if config.ground_weight else "split")
    torch.manual_seed(config.seed)
    net = SketchNet(config.net).to(device)
    start = None
    if config.init:
        tensors, meta = load_weights(Path(config.init))
        start = SketchNetConfig(**meta["net"])
        net.load_grown(tensors, start)   # the same network, or one with fewer layers
    if config.net.geometry and not (start and start.geometry):
        net.load_gaussian(_decoder_gaussian(config))
    teacher = load_sketch_net(Path(config.teacher)).to(device).requires_grad_(False) if config.teacher else None
    kept_slots = agreeing_slots(Path(config.latents), Path(config.teacher_latents)).to(device) if config.teacher_latents else None
    where_of = None   # z (B, m, d) -> the slots' Gaussian means (B, m, 3), for presence_match
    if config.presence_match:
        decoder = _decoder_config(config)
        gaussian = gaussian_mlp(decoder.latent, decoder.width).to(device)
        gaussian.load_state_dict(_decoder_gaussian(config))
        where_of = lambda z: gaussian(z.float())[..., :3]
    presence_only = config.trained == "presence"
    if presence_only:
        net.requires_grad_(False)
        for p in net.presence_parameters():
            p.requires_grad_(True)
    score = OccupancyScore(Path(config.decoder), Path(config.latents), [Path(c) for c in config.corpora], config.points,
                           device, config.bfloat16, fields=config.decoder_lr > 0,
                           sharpness=config.iou_sharpness) if config.decoder and not presence_only else None
    head = {id(p) for p in net.to_ground.parameters()} if net.to_ground is not None and config.ground_lr else set()
    body = [p for p in net.parameters() if p.requires_grad and id(p) not in head]
    optimizers = {"opt": torch.optim.AdamW(body, lr=config.lr, weight_decay=0.01)}
    schedule = {"opt": config.lr}
    if head:
        optimizers["ground_opt"] = torch.optim.AdamW(net.to_ground.parameters(), lr=config.ground_lr, weight_decay=0.01)
        schedule["ground_opt"] = config.ground_lr
    trained = net
    if config.decoder_lr:
        trained = Joint(net, score.decoder)
        optimizers["decoder_opt"] = torch.optim.AdamW(score.decoder.fields.parameters(), lr=config.decoder_lr, weight_decay=0.0)
        schedule["decoder_opt"] = config.decoder_lr
    run = TrainingRun(Path(config.out), trained, optimizers, config.steps, config.minutes, config.warmup,
                      [len(data)], asdict(config), rank)   # a checkpoint in `out`, if any, wins over `init`
    model = torch.nn.parallel.DistributedDataParallel(trained) if world > 1 else trained
    generator = torch.Generator().manual_seed(config.seed * 1000 + rank + run.start)
    weights = draw_weights(data, config.style_weights, config.corpus_weights)
    rng = np.random.default_rng([config.seed, rank, run.start])
    last, done = {}, run.start
    bar = tqdm(range(run.start, config.steps), initial=run.start, total=config.steps,
               disable=not progress or rank != 0, desc="sketch network")
    for step in bar:
        if not run.set_lr(step, schedule):
            break
        index = draw_batch(data.partial, config.batch, config.partial_share, generator, weights)
        batch = {k: v.to(device) for k, v in data.batch(index, rng, reframe=config.reframe, degrade=config.degrade).items()}
        with bfloat16_step(device, config.bfloat16):
            z, presence, *where = model(batch["sketch"], ground=config.ground_weight > 0)
        z, presence = z.float(), presence.float()
        target = None
        if where_of is not None:   # presence_match
            with torch.no_grad():
                target = matched_presence(where_of(z), where_of(batch["z"]), batch["present"], batch["slot_label"])
        terms = sketch_losses(z, presence, batch["z"], batch["present"], batch["partial"],
                              config.full_presence, config.presence_weight, target)
        if presence_only:
            terms["loss"] = terms["cls"]
        if teacher is not None:
            with torch.no_grad(), bfloat16_step(device, config.bfloat16):
                kept = teacher(batch["sketch"])[0].float()
            gap = (z - kept).abs().mean(-1)
            if kept_slots is None:
                terms["teacher"] = gap.mean()
            else:
                mask = kept_slots[batch["row"]].float()
                terms["teacher"] = (gap * mask).sum() / mask.sum().clamp_min(1)
            terms["loss"] = terms["loss"] + config.teacher_weight * terms["teacher"]
        if config.ground_weight:
            terms["ground"] = ground_loss(where[0].float(), batch["ground"], batch["grounded"])
            terms["loss"] = terms["loss"] + config.ground_weight * terms["ground"]
        if score is not None:
            full = ~batch["partial"]
            if not full.any():
                terms["occupancy"] = terms["soft_iou"] = z.new_zeros(())
            else:
                terms.update(score(z[full], batch["row"][full], generator, batch["z"][full] if config.decoder_lr else None))
                terms["loss"] = (terms["loss"] + config.occupancy_weight * (terms["occupancy"] + terms.get("table_occupancy", 0.0))
                                 + config.iou_weight * terms["soft_iou"])
        for opt in optimizers.values():
            opt.zero_grad(set_to_none=True)
        terms["loss"].backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        if config.decoder_lr:
            torch.nn.utils.clip_grad_norm_(score.decoder.fields.parameters(), 1.0)
        for opt in optimizers.values():
            opt.step()
        last = {k: float(v.detach()) for k, v in terms.items()}
        bar.set_postfix(loss=f"{last['loss']:.4f}")
        done = step + 1
        run.after_step(done, last, checkpoint_every=config.checkpoint_every)
    if rank == 0 and last:
        run.checkpoint(done)
        save_weights(net.state_dict(), {"net": asdict(config.net), "trained_with": asdict(config)}, Path(config.out) / "sketch_net")
        if config.decoder_lr:
            score.export(Path(config.out), asdict(config))
    return last


@dataclass
class RefineTrainConfig:
    latents: str = "runs/shape/latents"
    out: str = "runs/refine"
    net: RefineNetConfig = field(default_factory=RefineNetConfig)
    steps: int = 3000
    minutes: float | None = None
    batch: int = 64
    lr: float = 5e-4
    warmup: int = 100
    threads: int = 2
    seed: int = 0


def train_refine(config: RefineTrainConfig, progress: bool = True) -> dict:
    from tqdm import tqdm

    torch.set_num_threads(config.threads)
    tensors, meta = load_weights(Path(config.latents))
    z = tensors["latents"]
    config.net.parts, config.net.latent = z.shape[1], z.shape[2]
    torch.manual_seed(config.seed)
    net = RefineNet(config.net)
    opt = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=0.01)
    run = TrainingRun(Path(config.out), net, {"opt": opt}, config.steps, config.minutes, config.warmup,
                      meta["ids"], asdict(config))
    generator = torch.Generator().manual_seed(config.seed + run.start)
    last, done = {}, run.start
    for step in tqdm(range(run.start, config.steps), initial=run.start, total=config.steps, disable=not progress,
                     desc="refinement network"):
        if not run.set_lr(step, {"opt": config.lr}):
            break
        loss = refine_loss(net, z[torch.randint(0, len(z), (config.batch,), generator=generator)], generator)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        last = {"masked_l1": float(loss.detach())}
        done = step + 1
        run.after_step(done, last)
    if last:
        run.checkpoint(done)
        save_weights(net.state_dict(), {"net": asdict(config.net), "trained_with": asdict(config)}, Path(config.out) / "refine_net")
    return last
