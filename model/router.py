"""The category of a sketch, for `--model auto`: a linear classifier on the multi-class
network's part latents.

`auto` hands a sketch to the chair network when the multi-class network takes it for a chair.
It used to ask which category most of the five training latents nearest to the multi-class
network's latents belong to (`Latents.category_of`). That names the category of every
held-out generated sketch, but a chair unlike the table's (a tulip chair: a disc foot, a
column, a shell on top) lands among the lamps, and the lamp it then becomes scores a third of
what the chair network makes of it (docs/eval_sketch.md, "Session 51"). A classifier trained
on the network's own latents of corpus sketches of every kind of chair draws the boundary
where the categories meet, not where the table's rows happen to lie.

The router belongs to one multi-class network: it keeps the SHA-256 of that network's weights
file, and `SketchPipeline.load` uses it only beside that network.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from .data.build import read_manifest, stored_pngs
from .sketch_net import SketchNet
from .weights import load_weights, save_weights


def file_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclass
class Router:
    mean: torch.Tensor      # (m*d,) the training latents' mean and spread, by which they are scaled
    scale: torch.Tensor     # (m*d,)
    weight: torch.Tensor    # (m*d, C)
    bias: torch.Tensor      # (C,)
    categories: list[str]
    sketch_net_sha256: str  # the multi-class network's weights file it was trained on

    def logits(self, z: torch.Tensor) -> torch.Tensor:
        """z (B, m, d) or (m, d) -> (B, C) or (C,)."""
        x = z.reshape(*z.shape[:-2], -1).float()
        return ((x - self.mean) / self.scale) @ self.weight + self.bias

    def category_of(self, z: torch.Tensor) -> str:
        return self.categories[int(self.logits(z).argmax())]

    def save(self, path: Path) -> None:
        save_weights({"mean": self.mean, "scale": self.scale, "weight": self.weight, "bias": self.bias},
                     {"categories": self.categories, "sketch_net_sha256": self.sketch_net_sha256}, path, half=False)

    @classmethod
    def load(cls, path: Path) -> "Router":
        tensors, meta = load_weights(path)
        return cls(tensors["mean"], tensors["scale"], tensors["weight"], tensors["bias"], list(meta["categories"]),
                   meta["sketch_net_sha256"])


def fit_router(z: torch.Tensor, labels: list[str], sketch_net_sha256: str, decay: float = 1e-3, steps: int = 300) -> Router:
    """A multinomial logistic regression of `labels` on the latents z (N, m, d), each category
    weighted alike whatever its count, with an L2 penalty `decay` on the weights (L-BFGS)."""
    categories = sorted(set(labels))
    if len(categories) < 2:
        raise ValueError(f"a router tells categories apart: it needs sketches of two at least, got {categories}")
    x = z.flatten(1).float()
    y = torch.tensor([categories.index(c) for c in labels])
    mean, scale = x.mean(0), x.std(0) + 1e-6
    x = (x - mean) / scale
    counts = torch.bincount(y, minlength=len(categories)).float()
    balance = counts.sum() / (len(categories) * counts)
    weight = torch.zeros(x.shape[1], len(categories), requires_grad=True)
    bias = torch.zeros(len(categories), requires_grad=True)
    opt = torch.optim.LBFGS([weight, bias], max_iter=steps, line_search_fn="strong_wolfe")

    def loss():
        opt.zero_grad()
        value = torch.nn.functional.cross_entropy(x @ weight + bias, y, weight=balance) + decay * (weight ** 2).sum()
        value.backward()
        return value

    opt.step(loss)
    return Router(mean, scale, weight.detach(), bias.detach(), categories, sketch_net_sha256)


def corpus_sketches(corpora: list[Path], shapes: int, per_shape: int, seed: int = 0):
    """(png bytes, category) of `per_shape` random sketches (any style, partial ones too: the
    app routes half-drawn sketches) of `shapes` random shapes of each corpus."""
    rng = np.random.default_rng(seed)
    for corpus in corpora:
        entries = read_manifest(Path(corpus))
        if not entries:
            raise ValueError(f"no corpus at {corpus}")
        for e in (entries[i] for i in rng.choice(len(entries), min(shapes, len(entries)), replace=False)):
            data = np.load(Path(corpus) / "shapes" / f"{e['id']}.npz")
            pngs = stored_pngs(data)
            for k in rng.choice(len(e["sketches"]), min(per_shape, len(e["sketches"])), replace=False):
                yield pngs[k], e["category"]


def train_router(net_path: Path, corpora: list[Path], shapes: int = 800, per_shape: int = 3, batch: int = 64,
                 progress: bool = True) -> Router:
    """The router of the sketch network at `net_path`, on its latents of corpus sketches."""
    from tqdm import tqdm

    from .pipeline import load_sketch_net, sketch_input

    net: SketchNet = load_sketch_net(Path(net_path))
    sketches = list(corpus_sketches(corpora, shapes, per_shape))
    z = []
    with torch.no_grad():
        for i in tqdm(range(0, len(sketches), batch), disable=not progress, desc="router: latents of sketches"):
            x = torch.cat([sketch_input(cv2.imdecode(png, cv2.IMREAD_GRAYSCALE), net.config.image)   # as inference takes it
                           for png, _ in sketches[i:i + batch]])
            z.append(net(x)[0])
    return fit_router(torch.cat(z), [c for _, c in sketches], file_digest(Path(net_path).with_suffix(".safetensors")))
