"""The part-aware implicit shape decoder (after SPAGHETTI).

A shape is m part latents z (m, d). Each part latent becomes a 3D Gaussian (mean,
orthonormal axes, eigenvalues, mixture weight) and a small occupancy field of its own, in the
Gaussian's frame, reaching `window` standard deviations from its mean (or `support`, if
nearer: 2 makes part locality at 2 sigma 1). The shape is the smooth union of the part
fields. So the latent space is part-local by construction: changing part latent i changes
the shape only inside part i's support (old or new), a point far from every Gaussian costs
no network evaluation, and a point's part is the part whose field is largest there.
SPAGHETTI mixes the parts with a transformer before decoding, which makes every part latent
reach the whole shape; here the sketch and refinement networks, which see all parts, keep
them coherent instead (see docs/shape_decoder.md).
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
    width: int = 128            # part code width (and the part encoder's)
    heads: int = 4              # attention heads of the part encoder
    frequencies: int = 6        # positional encoding of a point in a part's frame: sin/cos at 2^0 .. 2^(k-1)
    hidden: int = 128           # part field MLP width (its cost per (point, part) pair dominates meshing)
    hidden_layers: int = 3
    window: float = 3.0         # a part's field reaches this many standard deviations from its mean
    # where a part's field holds, in standard deviations from its mean, if nearer than the window
    # (whose size still scales the field's input): part locality is judged at 2 of them
    support: float | None = None
    neighbours: int = 4         # the most parts one query point asks (the nearest by Mahalanobis distance)
    min_eigenvalue: float = 1e-4  # variance floor of a part Gaussian (canonical units^2)
    symmetric: bool = False     # reflect the field about x = 0
    slot_layout: str = "split"  # which piece of a shape each slot stands for (model/slots.py)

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

    def local(self, x: torch.Tensor, unit: float = 1.0) -> torch.Tensor:
        """Points x (B, N, 3) in every part's frame, in units of `unit` standard deviations:
        (B, N, m, 3); in float32 under autocast too (the Gaussians place every point)."""
        B, N, _ = x.shape
        m = self.mean.shape[1]
        with torch.autocast(x.device.type, enabled=False):
            # one (N, 3) x (3, 3m) product for every part's axes, each scaled to its unit, the
            # means projected apart: the same numbers as projecting (x - mean_i) per part and
            # dividing, several times faster on a CPU
            axes = self.axes / (self.eigen.sqrt() * unit)[:, :, None, :]
            local = x.float() @ axes.permute(0, 2, 1, 3).reshape(B, 3, m * 3)
            return local.view(B, N, m, 3) - torch.einsum("bmk,bmkj->bmj", self.mean, axes)[:, None]

    def mahalanobis(self, x: torch.Tensor) -> torch.Tensor:
        """Squared Mahalanobis distance of points x (B, N, 3) to every part: (B, N, m)."""
        return (self.local(x) ** 2).sum(-1)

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


def grow_octaves(weight: torch.Tensor, old: int, new: int) -> torch.Tensor:
    """A layer's weight (out, 3 + 6 old) on positional_encoding(x, old), widened to take
    positional_encoding(x, new): the new octaves' columns are zero, so it computes the same."""
    if new < old:
        raise ValueError(f"cannot shrink a positional encoding from {old} to {new} octaves")
    out = weight.new_zeros(len(weight), 3 + 6 * new)
    out[:, :3] = weight[:, :3]
    for block in range(2):   # sin, then cos: (coordinate, octave) in turn
        old_cols = weight[:, 3 + 3 * old * block:3 + 3 * old * (block + 1)].unflatten(1, (3, old))
        out[:, 3 + 3 * new * block:3 + 3 * new * (block + 1)].unflatten(1, (3, new))[:, :, :old] = old_cols
    return out


class PartFields(nn.Module):
    """One small occupancy field per part, in that part's own frame.

    A part's field sees the query point in its Gaussian's coordinates (axes, in standard
    deviations, divided by the window) and its part latent, which scales and shifts every
    hidden layer (FiLM), so the cost per (point, part) pair is one plain MLP."""

    def __init__(self, c: "ShapeDecoderConfig"):
        super().__init__()
        self.code = nn.Sequential(nn.Linear(c.latent, c.width), nn.GELU(), nn.Linear(c.width, c.width))
        self.slot = nn.Parameter(torch.zeros(c.parts, c.width))   # what slot i usually is (a seat, a leg...)
        self.film = nn.Linear(c.width, 2 * c.hidden * c.hidden_layers)
        self.point_in = nn.Linear(3 + 6 * c.frequencies, c.hidden)
        self.layers = nn.ModuleList(nn.Linear(c.hidden, c.hidden) for _ in range(c.hidden_layers - 1))
        self.out = nn.Linear(c.hidden, 1)
        self.frequencies, self.hidden = c.frequencies, c.hidden

    def modulation(self, z: torch.Tensor) -> torch.Tensor:
        """z (B, m, d) -> per part scale and shift of every hidden layer, (B, m, 2 L h)."""
        film = self.film(self.code(z) + self.slot)
        one = torch.tensor([1.0, 0.0], dtype=film.dtype, device=film.device)   # scales are 1 + a learnt change
        return (film.unflatten(-1, (-1, 2, self.hidden)) + one[:, None]).flatten(-3)

    def forward(self, u: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        """u (P, 3) points in their part's frame, film (P, 2 L h) of their part -> logits (P,)."""
        h = self.point_in(positional_encoding(u, self.frequencies))
        # unbind, not indexing: its backward is one stack instead of a zero tensor per slice
        for layer, mod in zip([None, *self.layers], film.view(len(u), len(self.layers) + 1, 2, self.hidden).unbind(1)):
            scale, shift = mod.unbind(1)
            h = Fn.gelu(torch.addcmul(shift, h if layer is None else layer(h), scale))
        return self.out(h).squeeze(-1)

    @torch.no_grad()
    def grouped(self, u: torch.Tensor, film: torch.Tensor, counts: list[int]) -> torch.Tensor:
        """The same logits for pairs sorted by part: u (P, 3) holds counts[g] points of part g
        in turn (then padding), film (G, 2 L h) one row per part. Modulating slices in place
        instead of gathering a modulation row per pair moves far fewer bytes (inference only);
        each layer's bias goes into its parts' shifts ((hW + b) s + t = hW s + (b s + t)), which
        spares a pass over h. The MLP runs in the dtype of its weights (a bfloat16 copy, say);
        the positional encoding, whose high octaves bfloat16 would blur, in u's."""
        h = positional_encoding(u, self.frequencies).to(self.out.weight.dtype)
        mods = film.view(len(film), len(self.layers) + 1, 2, self.hidden).to(h.dtype)
        for k, layer in enumerate([self.point_in, *self.layers]):
            h = Fn.linear(h, layer.weight)
            scales = mods[:, k, 0]
            shifts = torch.addcmul(mods[:, k, 1], layer.bias, scales)
            start = 0
            for count, scale, shift in zip(counts, scales.unbind(), shifts.unbind()):
                if count:
                    piece = h[start:start + count]
                    torch.addcmul(shift, piece, scale, out=piece)   # one pass, not mul_ then add_
                    start += count
            h = Fn.gelu(h)
        return self.out(h).squeeze(-1)


EMPTY = -12.0   # logit of a point that no part's window holds: outside, without asking any network
UNREACHED = -1e4  # part score where the part's window does not reach (less the squared distance to it)
GAUSSIAN = 3 + 6 + 3 + 1   # a part's raw Gaussian: mean, two axis vectors, eigenvalues, mixture weight
PAIRS = 512    # (point, part) pairs go to the network in multiples of this (one kernel shape per size)


def gaussian_mlp(latent: int, width: int) -> nn.Sequential:
    """A part latent -> its raw Gaussian (GAUSSIAN numbers): the decoder's, and the sketch
    network's frozen copy of it (SketchNetConfig.geometry)."""
    return nn.Sequential(nn.Linear(latent, width), nn.GELU(), nn.Linear(width, GAUSSIAN))


def _pairs_logsumexp(f: torch.Tensor, point: torch.Tensor, points: int) -> torch.Tensor:
    """Log-sum-exp (points,) of the pair values f (P,) of each point (`point` (P,) says whose),
    EMPTY for a point without pairs: over the few pairs there are, not a (points, m) table
    of mostly -inf (some 10 % of a mesh's time went to that table)."""
    with torch.no_grad():   # the result does not depend on the shift, nor its gradient
        top = f.new_full((points,), float("-inf")).scatter_reduce(0, point, f, "amax")
    total = f.new_zeros(points).index_add(0, point, torch.exp(f - top[point]))
    held = total > 0
    return torch.where(held, top + torch.log(torch.where(held, total, 1.0)), EMPTY)


class ShapeDecoder(nn.Module):
    """Part latents -> Gaussians and an occupancy field made of part fields.

    The occupancy at x is a smooth maximum (log-sum-exp) over the parts whose window (the
    ellipsoid `window` standard deviations around their Gaussian) holds x, of those parts'
    fields; outside every window it is EMPTY. So a part latent changes the shape only inside
    its own window, and each point's part is the part whose field is largest there."""

    def __init__(self, config: ShapeDecoderConfig):
        super().__init__()
        c = self.config = config
        self.to_gaussian = gaussian_mlp(c.latent, c.width)
        self.fields = PartFields(c)

    def gaussians(self, z: torch.Tensor, present: torch.Tensor | None = None) -> Gaussians:
        """z (B, m, d) -> the part Gaussians."""
        with torch.autocast(z.device.type, enabled=False):   # float32 under autocast too, as Gaussians.local
            raw = self.to_gaussian(z.float())
        mean = raw[..., :3]
        axes = orthonormal(raw[..., 3:9] + torch.tensor([1, 0, 0, 0, 1, 0], dtype=raw.dtype, device=raw.device))
        eigen = Fn.softplus(raw[..., 9:12] - 3.0) + self.config.min_eigenvalue
        logit = raw[..., 12]
        if present is not None:
            logit = logit.masked_fill(~present, float("-inf"))
        return Gaussians(mean, axes, eigen, logit.softmax(-1))

    def mix(self, z: torch.Tensor, present: torch.Tensor | None = None):
        """z (B, m, d) -> (per part modulation (B, m, 2 L h), Gaussians, present (B, m) bool):
        everything about the parts that does not depend on the query point.

        Parts where `present` is false are left out: no point is in their window."""
        if present is None:
            present = torch.ones(z.shape[:2], dtype=torch.bool, device=z.device)
        return self.fields.modulation(z), self.gaussians(z, present), present

    def occupancy(self, film, g: Gaussians, present, x: torch.Tensor, with_parts: bool = False):
        """Occupancy logits (B, N) at points x (B, N, 3); with `with_parts`, also every
        part's score there (B, N, m), whose argmax is the point's part: the part's field inside
        its window, UNREACHED less the squared distance to the window outside, -inf if absent."""
        if self.config.symmetric:
            mirrored = x * torch.tensor([-1.0, 1.0, 1.0], dtype=x.dtype, device=x.device)
            a, pa = self._occupancy(film, g, present, x, with_parts)
            b, pb = self._occupancy(film, g, present, mirrored, with_parts)
            logits, parts = torch.maximum(a, b), (torch.maximum(pa, pb) if with_parts else None)
        else:
            logits, parts = self._occupancy(film, g, present, x, with_parts)
        return (logits, parts) if with_parts else logits

    def _occupancy(self, film, g: Gaussians, present, x, with_parts: bool):
        B, N, _ = x.shape
        c = self.config
        u = g.local(x, c.window)                                       # (B, N, m, 3): 1 = the window's edge
        r2 = (u ** 2).sum(-1).masked_fill(~present[:, None], float("inf"))
        k = min(c.neighbours, r2.shape[-1])
        edge = 1.0 if c.support is None else (c.support / c.window) ** 2   # where a field stops, in r2
        inside = r2 < edge
        if inside.sum(-1).max() <= k:                                  # no point needs choosing among its windows
            b, n, i = torch.nonzero(inside, as_tuple=True)
        else:
            near, part = r2.topk(k, dim=-1, largest=False)             # the k parts nearest each point
            b, n, j = torch.nonzero(near < edge, as_tuple=True)        # the pairs inside a field's reach
            i = part[b, n, j]
        m = r2.shape[-1]
        pad = lambda t: Fn.pad(t, (0, -len(t) % PAIRS))               # padding pairs repeat pair 0
        if torch.is_grad_enabled():
            pu = u.reshape(-1, 3).index_select(0, pad((b * N + n) * m + i))
            f = self.fields(pu, film.reshape(B * m, -1).index_select(0, pad(b * m + i)))
        else:  # the pairs sorted by part, each part's modulation applied to its slice
            order = torch.argsort(b * m + i)
            b, n, i = b[order], n[order], i[order]
            pu = u.reshape(-1, 3).index_select(0, pad((b * N + n) * m + i))
            f = self.fields.grouped(pu, film.reshape(B * m, -1), torch.bincount(b * m + i, minlength=B * m).tolist())
        f = f[:len(b)].float()
        logits = _pairs_logsumexp(f, b * N + n, B * N).view(B, N)
        if not with_parts:
            return logits, None
        fields = torch.full((B, N, m), float("-inf"), dtype=f.dtype, device=x.device).index_put((b, n, i), f)
        # a point no window holds (a surface cut at a window's edge, say) belongs to the nearest window
        return logits, torch.where(torch.isfinite(fields), fields, UNREACHED - r2.to(f.dtype))

    def forward(self, z: torch.Tensor, x: torch.Tensor, present: torch.Tensor | None = None):
        """z (B, m, d), x (B, N, 3) -> occupancy logits (B, N) and the Gaussians."""
        film, g, present = self.mix(z, present)
        return self.occupancy(film, g, present, x), g


def build_decoder(config: ShapeDecoderConfig) -> ShapeDecoder:
    return ShapeDecoder(config)
