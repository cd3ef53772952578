"""What every training command shares: device and DDP set-up, a wall-clock-aware schedule,
resumable checkpoints (safetensors + JSON, optimizer moments included), a JSON-lines log and
a PNG of the curves."""
from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import torch

from .weights import load_checkpoint, load_optimizer_tensors, optimizer_tensors, save_checkpoint


def distributed() -> tuple[int, int, torch.device]:
    """(rank, world size, device); starts the process group under torchrun."""
    # tiny optimizer moments and activations become denormal floats, which the CPU computes
    # with many times more cycles: a run slowed from 0.4 to 1.5 s per step without this
    torch.set_flush_denormal(True)
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    device = torch.device(f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}" if torch.cuda.is_available() else "cpu")
    return int(os.environ.get("RANK", "0")), world, device


class TrainingRun:
    """One resumable run in `out`: `model` and named optimizers are restored from the last
    checkpoint if there is one made with the same `identity` (e.g. the training shape ids)."""

    def __init__(self, out: Path, model: torch.nn.Module, optimizers: dict[str, torch.optim.Optimizer],
                 steps: int, minutes: float | None, warmup: int, identity, config: dict, rank: int = 0):
        self.out, self.model, self.optimizers = Path(out), model, optimizers
        self.steps, self.minutes, self.warmup = steps, minutes, warmup
        self.identity, self.config, self.rank = identity, config, rank
        self.out.mkdir(parents=True, exist_ok=True)
        self.start, self.minutes_before = 0, 0.0
        ckpt = load_checkpoint(self.out / "checkpoint")
        if ckpt is not None:
            tensors, meta = ckpt
            if meta["ids"] != identity:
                raise ValueError(f"{self.out} holds a run over other data; use a new --out")
            model.load_state_dict({k[len("model."):]: v for k, v in tensors.items() if k.startswith("model.")})
            for name, opt in optimizers.items():
                load_optimizer_tensors(opt, tensors, name)
            self.start, self.minutes_before = meta["step"], meta.get("minutes", 0.0)
        self.began = time.time()

    @property
    def elapsed_minutes(self) -> float:
        return self.minutes_before + (time.time() - self.began) / 60

    def lr_scale(self, step: int) -> float | None:
        """Linear warm-up, then cosine decay to a tenth over whichever of the step count and
        the wall-clock budget runs out first; None when the run is done."""
        progress = max(step / self.steps, self.elapsed_minutes / self.minutes if self.minutes else 0.0)
        if progress >= 1.0:
            return None
        return min(1.0, (step + 1) / self.warmup) * (0.1 + 0.45 * (1 + math.cos(math.pi * progress)))

    def set_lr(self, step: int, base: dict[str, float]) -> bool:
        """Apply the schedule to the optimizers named in `base`; false when the run is done."""
        scale = self.lr_scale(step)
        if scale is None:
            return False
        for name, lr in base.items():
            for group in self.optimizers[name].param_groups:
                group["lr"] = lr * scale
        return True

    def after_step(self, done: int, terms: dict[str, float], log_every: int = 25, checkpoint_every: int = 250) -> None:
        if self.rank != 0:
            return
        if done % log_every == 0:
            with open(self.out / "log.jsonl", "a") as f:
                f.write(json.dumps({"step": done, "minutes": self.elapsed_minutes, **terms}) + "\n")
        if done % checkpoint_every == 0:
            self.checkpoint(done)

    def checkpoint(self, step: int) -> None:
        if self.rank != 0:
            return
        tensors = {f"model.{k}": v for k, v in self.model.state_dict().items()}
        for name, opt in self.optimizers.items():
            tensors.update(optimizer_tensors(opt, name))
        save_checkpoint(self.out / "checkpoint", tensors, {"step": step, "minutes": self.elapsed_minutes,
                                                         "ids": self.identity, "config": self.config})
        plot_log(self.out / "log.jsonl", self.out / "curves.png")


def plot_log(log_path: Path, png: Path) -> None:
    """One panel per logged quantity against the step (log scale for the losses)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not Path(log_path).exists():
        return
    rows = [json.loads(line) for line in Path(log_path).read_text().splitlines() if line.strip()]
    if not rows:
        return
    keys = [k for k in rows[-1] if k not in ("step", "minutes")]
    fig, axes = plt.subplots(1, len(keys), figsize=(3.5 * len(keys), 3), squeeze=False)
    for ax, key in zip(axes[0], keys):
        ax.plot([r["step"] for r in rows], [r[key] for r in rows])
        ax.set_title(key)
        ax.set_xlabel("step")
        if "iou" not in key and min(r[key] for r in rows) > 0:
            ax.set_yscale("log")
    fig.tight_layout()
    fig.savefig(png, dpi=80)
    plt.close(fig)
