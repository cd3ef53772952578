"""`sens train shape`: the part-aware decoder, trained over the corpus.

Every training shape has its own latent, z = encoder(labelled surface) + residual, where the
residual is a per-shape table trained as in an auto-decoder and the encoder amortizes what
is common (see part_encoder.py). Losses: occupancy (binary cross-entropy on uniform and
near-surface samples); a Gaussian loss tying part latent i to slot i of the shape (its
mean, covariance and share of the surface, from the part labels), or for unlabelled shapes
the negative log-likelihood of the surface under the Gaussian mixture (as SPAGHETTI);
a small latent norm penalty. Resumable checkpoints, a JSON-lines log and a PNG of the curves.
CUDA when present; several GPUs through `torchrun` (DDP) with no code change.
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as Fn

from .decoder import ShapeDecoder, ShapeDecoderConfig
from .part_encoder import PartEncoder
from .shape_set import ShapeSet
from .weights import load_checkpoint, load_optimizer_tensors, optimizer_tensors, save_checkpoint, save_weights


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
    threads: int = 2
    seed: int = 0

    @classmethod
    def from_dict(cls, data: dict) -> "ShapeTrainConfig":
        data = dict(data)
        data["decoder"] = ShapeDecoderConfig(**data.get("decoder", {}))
        return cls(**data)


class ShapeModel(nn.Module):
    """Decoder, encoder and the per-shape latent residuals of one training run."""

    def __init__(self, config: ShapeDecoderConfig, shapes: int, sparse: bool = True):
        super().__init__()
        self.decoder = ShapeDecoder(config)
        self.encoder = PartEncoder(config)
        self.residual = nn.Embedding(shapes, config.parts * config.latent, sparse=sparse)
        nn.init.zeros_(self.residual.weight)

    def latents(self, batch: dict) -> torch.Tensor:
        """Part latents (B, m, d) of the batch's shapes."""
        z = self.encoder(batch["surface"], batch["surface_slot"], batch["slot_mean"], batch["slot_cov"], batch["slot_share"])
        return z + self.residual(batch["index"]).view_as(z)

    def forward(self, batch: dict):
        """-> occupancy logits (B, N) at batch["x"], the Gaussians, the latents (B, m, d)."""
        z = self.latents(batch)
        logits, g = self.decoder(z, batch["x"])
        return logits, g, z


def losses(logits, g, z: torch.Tensor, batch: dict, config: ShapeTrainConfig) -> dict[str, torch.Tensor]:
    occupancy = Fn.binary_cross_entropy_with_logits(logits, batch["inside"])
    labelled = batch["labelled"].float()
    tied = ((g.mean - batch["slot_mean"]).abs().mean((1, 2))
            + 10 * (g.covariance() - batch["slot_cov"]).abs().mean((1, 2, 3))
            + (g.weight - batch["slot_share"]).abs().sum(1))
    mixture = -torch.logsumexp(torch.log(g.weight.clamp_min(1e-8))[:, None] + g.log_density(batch["surface"]), -1).mean(1)
    gaussian = (labelled * tied + (1 - labelled) * 0.01 * mixture).mean()
    latent = (z ** 2).mean()
    total = occupancy + config.gaussian_weight * gaussian + config.latent_weight * latent
    with torch.no_grad():
        pred, true = logits > 0, batch["inside"] > 0.5
        iou = ((pred & true).sum() / (pred | true).sum().clamp_min(1)).float()
    return {"loss": total, "occupancy": occupancy, "gaussian": gaussian, "latent": latent, "batch_iou": iou}


def _distributed() -> tuple[int, int]:
    """(rank, world size); starts the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return int(os.environ.get("RANK", "0")), world


def train_shape(config: ShapeTrainConfig, progress: bool = True, shapes: ShapeSet | None = None) -> dict:
    """Train (or resume) in config.out; returns the last logged losses."""
    from tqdm import tqdm

    torch.set_num_threads(config.threads)
    rank, world = _distributed()
    device = torch.device(f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}" if torch.cuda.is_available() else "cpu")
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    shapes = shapes or ShapeSet.load([Path(c) for c in config.corpora], config.decoder.parts, config.max_shapes,
                                     progress=progress and rank == 0)
    torch.manual_seed(config.seed)
    model = ShapeModel(config.decoder, len(shapes), sparse=world == 1).to(device)
    nets = [p for n, p in model.named_parameters() if not n.startswith("residual")]
    opt = torch.optim.AdamW(nets, lr=config.lr, weight_decay=0.0)
    residual_opt = (torch.optim.SparseAdam if world == 1 else torch.optim.Adam)(model.residual.parameters(), lr=config.residual_lr)
    start, meta_minutes = 0, 0.0
    ckpt = load_checkpoint(out / "checkpoint")
    if ckpt is not None:
        tensors, meta = ckpt
        if meta["ids"] != shapes.ids:
            raise ValueError(f"{out} holds a run over other shapes; use a new --out")
        model.load_state_dict({k[len("model."):]: v for k, v in tensors.items() if k.startswith("model.")})
        load_optimizer_tensors(opt, tensors, "opt")
        load_optimizer_tensors(residual_opt, tensors, "residual_opt")
        start, meta_minutes = meta["step"], meta.get("minutes", 0.0)
    ddp = model
    if world > 1:
        ddp = nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    generator = torch.Generator().manual_seed(config.seed * 1000 + rank + start)
    log_path = out / "log.jsonl"
    last, began = {}, time.time()
    bar = tqdm(range(start, config.steps), initial=start, total=config.steps, disable=not progress or rank != 0, desc="shape decoder")
    for step in bar:
        elapsed = (time.time() - began) / 60 + meta_minutes
        progress = max(step / config.steps, elapsed / config.minutes if config.minutes else 0.0)
        if progress >= 1.0:
            break
        # linear warm-up, then cosine decay to a tenth
        lr_scale = min(1.0, (step + 1) / config.warmup) * (0.1 + 0.45 * (1 + math.cos(math.pi * progress)))
        for group in opt.param_groups:
            group["lr"] = config.lr * lr_scale
        index = torch.randint(0, len(shapes), (config.batch,), generator=generator)
        batch = {k: v.to(device) if torch.is_tensor(v) else v for k, v in shapes.batch(index, config.points, config.surface, generator).items()}
        terms = losses(*ddp(batch), batch, config)
        opt.zero_grad(set_to_none=True)
        residual_opt.zero_grad(set_to_none=True)
        terms["loss"].backward()
        torch.nn.utils.clip_grad_norm_(nets, 1.0)
        opt.step()
        residual_opt.step()
        last = {k: float(v.detach()) for k, v in terms.items()}
        bar.set_postfix(loss=f"{last['loss']:.4f}", iou=f"{last['batch_iou']:.3f}")
        done = step + 1
        minutes = meta_minutes + (time.time() - began) / 60
        if rank == 0 and done % 25 == 0:
            with open(log_path, "a") as f:
                f.write(json.dumps({"step": done, "minutes": minutes, **last}) + "\n")
        if rank == 0 and done % config.checkpoint_every == 0:
            _checkpoint(out, model, opt, residual_opt, shapes, config, done, minutes, log_path)
    if rank == 0 and last:
        _checkpoint(out, model, opt, residual_opt, shapes, config, done, meta_minutes + (time.time() - began) / 60, log_path)
        export(model, shapes, config, out)
    return last


def _checkpoint(out, model, opt, residual_opt, shapes, config, step, minutes, log_path) -> None:
    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
    tensors.update(optimizer_tensors(opt, "opt"))
    tensors.update(optimizer_tensors(residual_opt, "residual_opt"))
    save_checkpoint(out / "checkpoint", tensors, {"step": step, "minutes": minutes, "ids": shapes.ids, "config": asdict(config)})
    plot_log(log_path, out / "curves.png")


def export(model: ShapeModel, shapes: ShapeSet, config: ShapeTrainConfig, out: Path) -> None:
    """Ship the decoder and encoder (float16) and the training shapes' latents."""
    c = asdict(config.decoder)
    save_weights({f"decoder.{k}": v for k, v in model.decoder.state_dict().items()}
                 | {f"encoder.{k}": v for k, v in model.encoder.state_dict().items()},
                 {"decoder": c, "trained_with": asdict(config)}, out / "shape_decoder")
    with torch.no_grad():
        latents = torch.cat([model.latents({k: v for k, v in shapes.batch(torch.arange(i, min(i + 64, len(shapes))), 2, shapes.surface_points.shape[1],
                                                                              torch.Generator().manual_seed(0)).items()})
                             for i in range(0, len(shapes), 64)])
    save_weights({"latents": latents, "slot_part": shapes.slot_part}, {"ids": shapes.ids, "categories": shapes.categories},
                 out / "latents")


def plot_log(log_path: Path, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not Path(log_path).exists():
        return
    rows = [json.loads(line) for line in Path(log_path).read_text().splitlines() if line.strip()]
    if not rows:
        return
    keys = ["loss", "occupancy", "gaussian", "batch_iou"]
    fig, axes = plt.subplots(1, len(keys), figsize=(4 * len(keys), 3))
    for ax, key in zip(axes, keys):
        ax.plot([r["step"] for r in rows], [r[key] for r in rows])
        ax.set_title(key)
        ax.set_xlabel("step")
        if key != "batch_iou":
            ax.set_yscale("log")
    fig.tight_layout()
    fig.savefig(png, dpi=80)
    plt.close(fig)
