"""Amortized part encoder: labelled surface points -> initial part latents.

Training a pure auto-decoder (one free latent per shape) needs thousands of passes over the
corpus, far beyond 2 CPU cores. The encoder shares what it learns across shapes: it pools
each slot's surface points (PointNet-style, with the slot's moments) and lets the slots see
each other through a small transformer. A shape's latent is the encoder's output plus its
own learned residual, so every training shape still has its own latent, and shape inversion
of a new shape starts from the encoder's guess instead of from noise.
"""
from __future__ import annotations

import torch
import torch.nn as nn

from .decoder import ShapeDecoderConfig, positional_encoding


class PartEncoder(nn.Module):
    def __init__(self, config: ShapeDecoderConfig, frequencies: int = 4):
        super().__init__()
        c = config
        self.parts, self.frequencies = c.parts, frequencies
        self.point_mlp = nn.Sequential(nn.Linear(3 + 6 * frequencies, c.width), nn.GELU(),
                                       nn.Linear(c.width, c.width), nn.GELU(), nn.Linear(c.width, c.width))
        self.moments = nn.Linear(3 + 6 + 1, c.width)
        self.slot_in = nn.Linear(3 * c.width, c.width)
        layer = nn.TransformerEncoderLayer(c.width, c.heads, 2 * c.width, dropout=0.0, batch_first=True, norm_first=True)
        self.mixer = nn.TransformerEncoder(layer, 2, enable_nested_tensor=False)
        self.out = nn.Linear(c.width, c.latent)

    def forward(self, points: torch.Tensor, slot: torch.Tensor, mean: torch.Tensor, cov: torch.Tensor,
                share: torch.Tensor) -> torch.Tensor:
        """points (B, S, 3), slot (B, S) long, slot moments mean (B, m, 3), cov (B, m, 3, 3),
        share (B, m) -> part latents (B, m, d)."""
        B, S, _ = points.shape
        m = self.parts
        f = self.point_mlp(positional_encoding(points, self.frequencies))      # (B, S, w)
        w = f.shape[-1]
        index = (slot + torch.arange(B, device=slot.device)[:, None] * m).reshape(-1)
        flat = f.reshape(-1, w)
        total = torch.zeros(B * m, w, dtype=f.dtype, device=f.device).index_add_(0, index, flat)
        count = torch.zeros(B * m, dtype=f.dtype, device=f.device).index_add_(0, index, torch.ones_like(index, dtype=f.dtype))
        peak = torch.full((B * m, w), -1e4, dtype=f.dtype, device=f.device).scatter_reduce(
            0, index[:, None].expand(-1, w), flat, reduce="amax", include_self=True)
        peak = torch.where(count[:, None] > 0, peak, torch.zeros_like(peak))
        avg = total / count.clamp_min(1)[:, None]
        iu = torch.triu_indices(3, 3)
        moments = torch.cat([mean, cov[..., iu[0], iu[1]] * 10, share[..., None]], -1)  # covariances are ~1e-2
        slots = self.slot_in(torch.cat([avg.view(B, m, w), peak.view(B, m, w), self.moments(moments)], -1))
        return self.out(self.mixer(slots))
