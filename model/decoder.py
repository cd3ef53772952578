"""The part-aware implicit shape decoder (after SPAGHETTI).

A shape is m part latents z (m, d). Each part latent becomes a 3D Gaussian (mean,
orthonormal axes, eigenvalues, mixture weight) and a part embedding; a mixing transformer
over the parts keeps the shape coherent; the occupancy head answers a query point by
cross-attention over the mixed parts, biased towards the parts whose Gaussians hold the
point, then an MLP. That bias is what makes the latent space part-local: changing one part
latent changes the surface near that part's Gaussian and little else.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as Fn


@dataclass
class ShapeDecoderConfig:
    parts: int = 16             # m: part latents per shape
    latent: int = 128           # d: size of one part latent
    width: int = 128            # part embedding and attention width
    heads: int = 4
    mixing_layers: int = 2      # transformer encoder layers over the parts
    frequencies: int = 6        # positional encoding of the query point: sin/cos at 2^0 .. 2^(k-1)
    hidden: int = 192           # occupancy MLP width (its cost per query point dominates meshing)
    hidden_layers: int = 3
    min_eigenvalue: float = 1e-4  # variance floor of a part Gaussian (canonical units^2)
    symmetric: bool = False     # reflect the field about x = 0

    def save(self, path: Path) -> None:
        Path(path).write_text(json.dumps(asdict(self), indent=1))

    @classmethod
    def load(cls, path: Path) -> "ShapeDecoderConfig":
        return cls(**json.loads(Path(path).read_text()))


@dataclass
class Gaussians:
    """Per-part Gaussians of a batch of shapes."""
    mean: torch.Tensor     # (B, m, 3)
    axes: torch.Tensor     # (B, m, 3, 3), columns orthonormal
    eigen: torch.Tensor    # (B, m, 3) positive variances along the axes
    weight: torch.Tensor   # (B, m) mixture weights, softmax over the present parts

    def covariance(self) -> torch.Tensor:
        """(B, m, 3, 3) = axes diag(eigen) axes^T."""
        return self.axes @ torch.diag_embed(self.eigen) @ self.axes.transpose(-1, -2)

    def mahalanobis(self, x: torch.Tensor) -> torch.Tensor:
        """Squared Mahalanobis distance of points x (B, N, 3) to every part: (B, N, m)."""
        B, N, _ = x.shape
        m = self.mean.shape[1]
        # one (N, 3) x (3, 3m) product for every part's axes, the means projected apart: the
        # same numbers as projecting (x - mean_i) per part, several times faster on a CPU
        axes = self.axes.permute(0, 2, 1, 3).reshape(B, 3, m * 3)
        local = (x @ axes).view(B, N, m, 3) - torch.einsum("bmk,bmkj->bmj", self.mean, self.axes)[:, None]
        return (local ** 2 / self.eigen[:, None]).sum(-1)

    def log_density(self, x: torch.Tensor) -> torch.Tensor:
        """log N(x; mean_i, cov_i), (B, N, m)."""
        log_det = torch.log(self.eigen).sum(-1)[:, None]
        return -0.5 * (self.mahalanobis(x) + log_det + 3 * math.log(2 * math.pi))


def orthonormal(raw: torch.Tensor) -> torch.Tensor:
    """Two raw 3-vectors (..., 6) -> rotation matrix (..., 3, 3) by Gram-Schmidt (columns)."""
    a, b = raw[..., :3], raw[..., 3:]
    e1 = Fn.normalize(a, dim=-1)
    e2 = Fn.normalize(b - (e1 * b).sum(-1, keepdim=True) * e1, dim=-1)
    e3 = torch.cross(e1, e2, dim=-1)
    return torch.stack([e1, e2, e3], -1)


def positional_encoding(x: torch.Tensor, frequencies: int) -> torch.Tensor:
    """(..., 3) -> (..., 3 + 6 k): the point and sin/cos of it at k octaves."""
    scales = 2.0 ** torch.arange(frequencies, device=x.device, dtype=x.dtype) * math.pi
    angles = x[..., None] * scales                       # (..., 3, k)
    return torch.cat([x, torch.sin(angles).flatten(-2), torch.cos(angles).flatten(-2)], -1)


class GaussianBiasedAttention(nn.Module):
    """Cross-attention from query points to parts, logits biased by the Gaussians' log density."""

    def __init__(self, width: int, heads: int):
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(width, width)
        self.kv = nn.Linear(width, 2 * width)
        self.out = nn.Linear(width, width)
        self.bias_scale = nn.Parameter(torch.ones(heads))

    def forward(self, queries, parts, bias, present):
        """queries (B, N, w), parts (B, m, w), bias (B, N, m), present (B, m) bool
        -> (B, N, w) attended features and (B, N, m) attention averaged over heads."""
        B, N, w = queries.shape
        h, dh = self.heads, w // self.heads
        q = self.q(queries).view(B, N, h, dh).transpose(1, 2)            # (B, h, N, dh)
        k, v = self.kv(parts).view(B, -1, 2, h, dh).permute(2, 0, 3, 1, 4)  # (B, h, m, dh) each
        logits = q @ k.transpose(-1, -2) / math.sqrt(dh)                 # (B, h, N, m)
        logits = logits + self.bias_scale.view(1, h, 1, 1) * bias[:, None]
        logits = logits.masked_fill(~present[:, None, None, :], float("-inf"))
        attn = logits.softmax(-1)
        out = (attn @ v).transpose(1, 2).reshape(B, N, w)
        return self.out(out), attn.mean(1)


class ShapeDecoder(nn.Module):
    """Part latents -> Gaussians, mixed part embeddings, and an occupancy field."""

    def __init__(self, config: ShapeDecoderConfig):
        super().__init__()
        c = self.config = config
        self.to_gaussian = nn.Sequential(nn.Linear(c.latent, c.width), nn.GELU(), nn.Linear(c.width, 3 + 6 + 3 + 1))
        self.to_embedding = nn.Sequential(nn.Linear(c.latent, c.width), nn.GELU(), nn.Linear(c.width, c.width))
        self.gaussian_code = nn.Linear(3 + 9, c.width)  # the Gaussian's mean and covariance, seen by the mixer
        layer = nn.TransformerEncoderLayer(c.width, c.heads, 2 * c.width, dropout=0.0, batch_first=True, norm_first=True)
        self.mixer = nn.TransformerEncoder(layer, c.mixing_layers, enable_nested_tensor=False)
        self.point_in = nn.Linear(3 + 6 * c.frequencies, c.width)
        self.attend = GaussianBiasedAttention(c.width, c.heads)
        layers, size = [], 2 * c.width
        for _ in range(c.hidden_layers):
            layers += [nn.Linear(size, c.hidden), nn.GELU()]
            size = c.hidden
        self.occupancy_head = nn.Sequential(*layers, nn.Linear(size, 1))

    def gaussians(self, z: torch.Tensor, present: torch.Tensor | None = None) -> Gaussians:
        """z (B, m, d) -> the part Gaussians."""
        raw = self.to_gaussian(z)
        mean = raw[..., :3]
        axes = orthonormal(raw[..., 3:9] + torch.tensor([1, 0, 0, 0, 1, 0], dtype=z.dtype, device=z.device))
        eigen = Fn.softplus(raw[..., 9:12] - 3.0) + self.config.min_eigenvalue
        logit = raw[..., 12]
        if present is not None:
            logit = logit.masked_fill(~present, float("-inf"))
        return Gaussians(mean, axes, eigen, logit.softmax(-1))

    def mix(self, z: torch.Tensor, present: torch.Tensor | None = None):
        """z (B, m, d) -> (mixed part embeddings (B, m, w), Gaussians, present (B, m) bool).

        Parts where `present` is false are left out: nothing attends to them."""
        if present is None:
            present = torch.ones(z.shape[:2], dtype=torch.bool, device=z.device)
        g = self.gaussians(z, present)
        cov = g.covariance().flatten(-2)
        e = self.to_embedding(z) + self.gaussian_code(torch.cat([g.mean, cov], -1))
        mixed = self.mixer(e, src_key_padding_mask=~present)
        return mixed, g, present

    def occupancy(self, mixed, g: Gaussians, present, x: torch.Tensor, with_parts: bool = False):
        """Occupancy logits (B, N) at points x (B, N, 3); with `with_parts`, also the
        attention over parts (B, N, m), whose argmax is the part a point belongs to."""
        if self.config.symmetric:
            mirrored = x * torch.tensor([-1.0, 1.0, 1.0], dtype=x.dtype, device=x.device)
            a, pa = self._occupancy(mixed, g, present, x)
            b, pb = self._occupancy(mixed, g, present, mirrored)
            logits, parts = 0.5 * (a + b), 0.5 * (pa + pb)
        else:
            logits, parts = self._occupancy(mixed, g, present, x)
        return (logits, parts) if with_parts else logits

    def _occupancy(self, mixed, g, present, x):
        q = self.point_in(positional_encoding(x, self.config.frequencies))
        bias = g.log_density(x).clamp_min(-50.0)  # far from every Gaussian, fall back to content
        attended, attn = self.attend(q, mixed, bias, present)
        return self.occupancy_head(torch.cat([q, attended], -1)).squeeze(-1), attn

    def forward(self, z: torch.Tensor, x: torch.Tensor, present: torch.Tensor | None = None):
        """z (B, m, d), x (B, N, 3) -> occupancy logits (B, N) and the Gaussians."""
        mixed, g, present = self.mix(z, present)
        return self.occupancy(mixed, g, present, x), g


def build_decoder(config: ShapeDecoderConfig) -> ShapeDecoder:
    return ShapeDecoder(config)
