"""`sens train shape`: the part-aware decoder, trained over the corpus.

Every training shape has its own latent, z = encoder(labelled surface) + residual, where the
residual is a per-shape table trained as in an auto-decoder and the encoder amortizes what
is common (see part_encoder.py). Losses: occupancy (binary cross-entropy on uniform and
near-surface samples); a Gaussian loss tying part latent i to slot i of the shape (its
mean, covariance and share of the surface, from the part labels), or for unlabelled shapes
the negative log-likelihood of the surface under the Gaussian mixture (as SPAGHETTI);
a small latent norm penalty. Resumable checkpoints, a JSON-lines log and a PNG of the curves
(model/training.py).
CUDA when present; several GPUs through `torchrun` (DDP) with no code change.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as Fn

from .decoder import ShapeDecoder, ShapeDecoderConfig, grow_octaves
from .part_encoder import PartEncoder
from .shape_set import ShapeSet
from .training import TrainingRun, distributed
from .weights import load_weights, save_weights


@dataclass
class ShapeTrainConfig:
    corpora: list[str] = field(default_factory=lambda: ["data/chair", "data/lamp", "data/airplane"])
    out: str = "runs/shape"
    decoder: ShapeDecoderConfig = field(default_factory=ShapeDecoderConfig)
    steps: int = 6000
    batch: int = 16
    points: int = 2048            # occupancy samples per shape and step
    surface: int = 1024           # labelled surface points per shape and step
    lr: float = 5e-4
    residual_lr: float = 3e-3
    warmup: int = 200
    gaussian_weight: float = 1.0
    latent_weight: float = 1e-3
    checkpoint_every: int = 250
    minutes: float | None = None  # wall-clock budget: the schedule follows whichever of steps and time runs out first
    max_shapes: int | None = None
    # a shipped latent table (e.g. "weights/latents"): the training shapes keep those latents
    # and only the decoder learns, so networks that predict latents (the sketch networks)
    # stay valid for the new decoder; the encoder is not trained then
    latents: str | None = None
    # with `latents`: refit that table to a frozen decoder (`init`) instead; each shape's latent
    # learns a residual on its shipped one, kept small by `latent_weight`, so that networks
    # trained on the table stay valid while the table follows the decoder it is decoded by.
    # Shapes the table lacks (a corpus built since) start from the encoder's guess, and the
    # exported table is the whole one it started from, with these shapes' rows new or refitted
    refit: bool = False
    # with `latents` (not a refit): every shape's latent is shaken by Gaussian noise of a
    # standard deviation drawn per shape from [0, latent_noise] at every step, so latents near
    # the table's (what the sketch networks predict: their error is about 0.35 a number) decode
    # to the table shape instead of the noise a brittle decoder makes of them
    latent_noise: float = 0.0
    # with `latents` (not a refit): shape weights (e.g. "weights/shape_decoder") whose occupancy
    # at the same points and latents is the target instead of the corpus's inside/outside, so
    # that a cheaper decoder (a narrower `decoder.hidden`) learns the field of one that has
    # already been trained with the networks; its Gaussian head is the teacher's, frozen, so
    # every part keeps its frame and window, and the networks their meaning
    teacher: str | None = None
    # with `teacher`: categories that learn the corpus's inside/outside after all (their corpus
    # was rebuilt: session 41's thicker lamps, branch lamp-v5), while every other shape keeps the teacher's
    # field, so that the networks trained through the teacher still see the shapes they knew
    # (with `latent_noise`, only the teacher's shapes are shaken: around their latents the field
    # stays the teacher's, where the networks' latents land, and the learning ones fit exactly)
    learn: list[str] = field(default_factory=list)
    # category -> how many times as often its shapes are drawn into a batch as the others
    oversample: dict[str, float] = field(default_factory=dict)
    # shipped shape weights (e.g. "weights/shape_decoder") whose tensors of the same name and
    # size start this run (the Gaussian head, the encoder)
    init: str | None = None
    threads: int = 2
    seed: int = 0

    def __post_init__(self):
        if self.teacher and (not self.latents or self.refit):
            raise ValueError("a teacher's field is learnt over its latent table: give latents, and no refit")
        if self.learn and not self.teacher:
            raise ValueError("categories learn the corpus instead of a teacher's field: give the teacher")
        if any(w <= 0 for w in self.oversample.values()):
            raise ValueError(f"oversampling factors must be positive, got {self.oversample}")

    @classmethod
    def from_dict(cls, data: dict) -> "ShapeTrainConfig":
        """A config file's run. Its `decoder` entry changes the decoder that `init` names, not
        the defaults: a run from the shipped weights goes on with their window and support
        unless it says otherwise (session 41's lamp runs, whose files gave no decoder, trained
        fields that reach 3 standard deviations from weights that stop at 2)."""
        data = dict(data)
        start = json.loads(Path(data["init"]).with_suffix(".json").read_text())["decoder"] if data.get("init") else {}
        data["decoder"] = ShapeDecoderConfig(**{**start, **data.get("decoder", {})})
        return cls(**data)


class ShapeModel(nn.Module):
    """Decoder, encoder and the per-shape latent residuals of one training run; with `fixed`
    (N, m, d), the shapes' latents are those and neither encoder nor residuals train; with
    `refit` as well, the latents are `fixed` plus the residuals, which train, and the decoder
    is frozen."""

    def __init__(self, config: ShapeDecoderConfig, shapes: int, sparse: bool = True, fixed: torch.Tensor | None = None,
                 refit: bool = False, noise: float = 0.0):
        super().__init__()
        self.decoder = ShapeDecoder(config)
        self.encoder = PartEncoder(config)
        self.residual = nn.Embedding(shapes, config.parts * config.latent, sparse=sparse)
        nn.init.zeros_(self.residual.weight)
        self.fixed, self.refit, self.noise = fixed, refit, noise
        if refit and fixed is None:
            raise ValueError("refitting needs the latent table to start from")
        if noise and (fixed is None or refit):
            raise ValueError("latent noise trains a decoder on a fixed latent table (latents, no refit)")
        if fixed is not None:
            self.encoder.requires_grad_(False)
            (self.decoder if refit else self.residual).requires_grad_(False)

    def latents(self, batch: dict) -> torch.Tensor:
        """Part latents (B, m, d) of the batch's shapes."""
        if self.fixed is not None:
            z = self.fixed[batch["index"].cpu()].to(batch["x"].device)
            if self.refit:
                return z + self.residual(batch["index"]).view_as(z)
            if self.noise and self.training:
                shake = self.noise * torch.rand(len(z), 1, 1, device=z.device)
                if "shaken" in batch:   # (B,) bool: only these shapes are shaken
                    shake = shake * batch["shaken"].view(-1, 1, 1)
                z = z + shake * torch.randn_like(z)
            return z
        z = self.guess(batch)
        return z + self.residual(batch["index"]).view_as(z)

    def guess(self, batch: dict) -> torch.Tensor:
        """The encoder's part latents (B, m, d) from the batch's labelled surface points."""
        return self.encoder(batch["surface"], batch["surface_slot"], batch["slot_mean"], batch["slot_cov"], batch["slot_share"])

    def forward(self, batch: dict):
        """-> occupancy logits (B, N) at batch["x"], the Gaussians, and what the latent
        penalty applies to (B, m, d): the latents, or in a refit their change."""
        z = self.latents(batch)
        logits, g = self.decoder(z, batch["x"])
        return logits, g, self.residual(batch["index"]).view_as(z) if self.refit else z


def gaussian_kl(g, mean: torch.Tensor, cov: torch.Tensor) -> torch.Tensor:
    """KL(N(mean, cov) || part Gaussian) per part, (B, m): zero when they agree, and as
    strict about a thin part's thickness as about its length (no unit scale)."""
    a = g.axes.transpose(-1, -2) @ cov @ g.axes                     # the slot's covariance in the part's frame
    d = (g.axes.transpose(-1, -2) @ (mean - g.mean)[..., None])[..., 0]
    trace = (torch.diagonal(a, dim1=-2, dim2=-1) / g.eigen).sum(-1)
    return 0.5 * (trace + (d ** 2 / g.eigen).sum(-1) - 3 + torch.log(g.eigen).sum(-1) - torch.logdet(cov))


def losses(logits, g, z: torch.Tensor, batch: dict, config: ShapeTrainConfig) -> dict[str, torch.Tensor]:
    occupancy = Fn.binary_cross_entropy_with_logits(logits, batch["inside"])
    labelled = batch["labelled"].float()
    tied = 0.1 * gaussian_kl(g, batch["slot_mean"], batch["slot_cov"]).mean(1) + (g.weight - batch["slot_share"]).abs().sum(1)
    mixture = -torch.logsumexp(torch.log(g.weight.clamp_min(1e-8))[:, None] + g.log_density(batch["surface"]), -1).mean(1)
    gaussian = (labelled * tied + (1 - labelled) * 0.01 * mixture).mean()
    latent = (z ** 2).mean()
    total = occupancy + config.gaussian_weight * gaussian + config.latent_weight * latent
    with torch.no_grad():
        pred, true = logits > 0, batch["inside"] > 0.5
        iou = ((pred & true).sum() / (pred | true).sum().clamp_min(1)).float()
    return {"loss": total, "occupancy": occupancy, "gaussian": gaussian, "latent": latent, "batch_iou": iou}


def train_shape(config: ShapeTrainConfig, progress: bool = True, shapes: ShapeSet | None = None) -> dict:
    """Train (or resume) in config.out; returns the last logged losses."""
    from tqdm import tqdm

    torch.set_num_threads(config.threads)
    rank, world, device = distributed()
    shapes = shapes or ShapeSet.load([Path(c) for c in config.corpora], config.decoder.parts, config.max_shapes,
                                     progress=progress and rank == 0, layout=config.decoder.slot_layout)
    torch.manual_seed(config.seed)
    fixed, missing = fixed_latents(Path(config.latents), shapes.ids, config.refit) if config.latents else (None, [])
    model = ShapeModel(config.decoder, len(shapes), sparse=world == 1, fixed=fixed,
                       refit=config.refit, noise=config.latent_noise).to(device)
    if config.init:
        start_from(model, Path(config.init))
    if missing:
        if not config.init:
            raise ValueError("shapes without a latent start from the encoder's guess: give init, the weights that have it")
        with torch.no_grad():
            model.fixed[missing] = torch.cat([model.guess(b) for b in whole_surface(shapes, torch.tensor(missing), device)]).cpu()
    teacher = None
    if config.teacher:
        teacher = load_teacher(Path(config.teacher), model.decoder).to(device)
    nets = [p for n, p in model.named_parameters() if not n.startswith("residual") and p.requires_grad]
    optimizers = {"residual_opt": (torch.optim.SparseAdam if world == 1 else torch.optim.Adam)(
        model.residual.parameters(), lr=config.residual_lr)}
    if nets:
        optimizers["opt"] = torch.optim.AdamW(nets, lr=config.lr, weight_decay=0.0)
    # a refit has only the latents to learn: they follow the schedule the networks follow otherwise
    schedule = {"residual_opt": config.residual_lr} if config.refit else {"opt": config.lr}
    run = TrainingRun(Path(config.out), model, optimizers, config.steps, config.minutes, config.warmup,
                      shapes.ids, asdict(config), rank)
    ddp = nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None) \
        if world > 1 else model
    generator = torch.Generator().manual_seed(config.seed * 1000 + rank + run.start)
    taught = torch.tensor([c not in config.learn for c in shapes.categories])
    draw = torch.tensor([config.oversample.get(c, 1.0) for c in shapes.categories]) if config.oversample else None
    last, done = {}, run.start
    bar = tqdm(range(run.start, config.steps), initial=run.start, total=config.steps,
               disable=not progress or rank != 0, desc="shape decoder")
    for step in bar:
        if not run.set_lr(step, schedule):
            break
        index = batch_rows(len(shapes), config.batch, generator, draw)
        batch = {k: v.to(device) for k, v in shapes.batch(index, config.points, config.surface, generator).items()}
        kept = taught[index].to(device)   # the rows whose target is the teacher's field, if there is one
        if config.learn:
            batch["shaken"] = kept
        logits, g, z = ddp(batch)
        if teacher is not None:
            with torch.no_grad():
                batch["inside"] = torch.where(kept[:, None], torch.sigmoid(teacher(z, batch["x"])[0]), batch["inside"])
        terms = losses(logits, g, z, batch, config)
        for opt in optimizers.values():
            opt.zero_grad(set_to_none=True)
        terms["loss"].backward()
        torch.nn.utils.clip_grad_norm_(nets, 1.0)
        for opt in optimizers.values():
            opt.step()
        last = {k: float(v.detach()) for k, v in terms.items()}
        bar.set_postfix(loss=f"{last['loss']:.4f}", iou=f"{last['batch_iou']:.3f}")
        done = step + 1
        run.after_step(done, last, checkpoint_every=config.checkpoint_every)
    if rank == 0 and last:
        run.checkpoint(done)
        export(model, shapes, config, out=Path(config.out))
    return last


def batch_rows(shapes: int, batch: int, generator: torch.Generator, weights: torch.Tensor | None = None) -> torch.Tensor:
    """The rows of a batch: drawn uniformly, or in proportion to `weights` (shapes,)."""
    if weights is None:
        return torch.randint(0, shapes, (batch,), generator=generator)
    return torch.multinomial(weights, batch, replacement=True, generator=generator)


def load_teacher(path: Path, student: ShapeDecoder) -> ShapeDecoder:
    """The frozen decoder of shape weights `path`, whose Gaussian head `student` takes, frozen too."""
    from .shape_space import ShapeSpace

    teacher = ShapeSpace.load(path).decoder.eval().requires_grad_(False)
    if (teacher.config.parts, teacher.config.latent, teacher.config.width) != (student.config.parts, student.config.latent,
                                                                              student.config.width):
        raise ValueError(f"the teacher {path} has other parts, latents or Gaussian head than the decoder it teaches")
    student.to_gaussian.load_state_dict(teacher.to_gaussian.state_dict())
    student.to_gaussian.requires_grad_(False)
    return teacher


def fixed_latents(path: Path, ids: list[str], allow_missing: bool = False) -> tuple[torch.Tensor, list[int]]:
    """The shipped latents of the shapes `ids`, in that order, and the positions of the shapes
    the table lacks (zeros there); those are an error unless `allow_missing`."""
    tensors, meta = load_weights(path)
    row = {k: i for i, k in enumerate(meta["ids"])}
    missing = [j for j, k in enumerate(ids) if k not in row]
    if missing and not allow_missing:
        raise ValueError(f"{len(missing)} training shapes have no latent in {path} (first: {ids[missing[0]]})")
    z = torch.zeros(len(ids), *tensors["latents"].shape[1:])
    known = [j for j, k in enumerate(ids) if k in row]
    z[known] = tensors["latents"][[row[ids[j]] for j in known]]
    return z, missing


def whole_surface(shapes: ShapeSet, index: torch.Tensor, device):
    """Batches of the shapes `index`, 64 at a time, with every labelled surface point."""
    everything = shapes.surface_points.shape[1]
    for chunk in index.split(64):
        yield {k: v.to(device) for k, v in shapes.batch(chunk, 2, everything, torch.Generator().manual_seed(0)).items()}


def start_from(model: ShapeModel, path: Path) -> None:
    """Copy the tensors of shipped shape weights whose name and size match into `model`. A
    decoder with fewer positional octaves carries over too: the new octaves start at zero."""
    tensors, meta = load_weights(path)
    octaves = meta["decoder"]["frequencies"], model.decoder.config.frequencies
    if octaves[0] != octaves[1]:
        name = "decoder.fields.point_in.weight"
        tensors[name] = grow_octaves(tensors[name], *octaves)
    own = model.state_dict()
    same = {k: v for k, v in tensors.items() if k in own and own[k].shape == v.shape}
    if not same:
        raise ValueError(f"no tensor of {path} fits this model")
    model.load_state_dict(same, strict=False)


def export(model: ShapeModel, shapes: ShapeSet, config: ShapeTrainConfig, out: Path) -> None:
    """Ship the decoder and encoder (float16) and the training shapes' latents (without the
    training's latent noise)."""
    model.eval()
    c = asdict(config.decoder)
    save_weights({f"decoder.{k}": v for k, v in model.decoder.state_dict().items()}
                 | {f"encoder.{k}": v for k, v in model.encoder.state_dict().items()},
                 {"decoder": c, "trained_with": asdict(config)}, out / "shape_decoder")
    with torch.no_grad():
        latents = torch.cat([model.latents(b) for b in whole_surface(shapes, torch.arange(len(shapes)),
                                                                     next(model.parameters()).device)]).cpu()
    slot_part = shapes.slot_part
    ids, categories = list(shapes.ids), list(shapes.categories)
    if config.refit:   # the rest of the table the refit started from stays as it was
        tensors, meta = load_weights(Path(config.latents))
        ours = set(ids)
        kept = [i for i, k in enumerate(meta["ids"]) if k not in ours]
        latents = torch.cat([tensors["latents"][kept], latents])
        slot_part = torch.cat([tensors["slot_part"][kept].to(slot_part.dtype), slot_part])
        ids = [meta["ids"][i] for i in kept] + ids
        categories = [meta["categories"][i] for i in kept] + categories
    save_weights({"latents": latents, "slot_part": slot_part}, {"ids": ids, "categories": categories}, out / "latents")

