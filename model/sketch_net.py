"""The SENS sketch network and the refinement network.

Sketch network (paper section 3.2, DETR-like): a ViT encodes the normalized 256x256 sketch
(square patches, learnable position encoding; the shipped network makes its 8x8 tokens
with a small strided CNN instead of linear patches: after the same 2,000 steps of 32
sketches its latent L1 was 0.475 against the ViT's 0.57); a transformer decoder turns m learnable part
queries, through self-attention and cross-attention to the patch embeddings, into m part
latents of the shape decoder and m presence scores (is part i drawn in the sketch).

Refinement network (section 3.4): a bidirectional transformer encoder over the m part
latents with the selected ones zeroed; it regenerates them from the others.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import torch
import torch.nn as nn

from .decoder import GAUSSIAN, gaussian_mlp


@dataclass
class SketchNetConfig:
    image: int = 256
    patch: int = 32            # 8x8 = 64 tokens: the paper's 16x16 patches cost 5x more per step on a CPU
    width: int = 192
    heads: int = 4
    encoder_layers: int = 4
    decoder_layers: int = 4
    parts: int = 16            # m, as the shape decoder
    latent: int = 128          # d, as the shape decoder
    stem: str = "patch"        # "patch": the paper's ViT patches; "conv": a small strided CNN
    # decoder layers of a presence branch: the part tokens attend to the sketch again before
    # the presence MLP, beside the latent MLP (0: the paper's network, both MLPs on one token)
    presence_layers: int = 0
    # a grounding head: each part token also says where its part lies in the sketch (training's
    # ground_weight; inference reads only the latents and presence). It reads the presence
    # branch's tokens where there is a branch: the latent tokens are trained to be the same from
    # every view (a part latent is), so they may keep little of where a part lies in this sketch
    ground: bool = False
    # the presence branch also asks each part token about a place on the shape: the Gaussian of
    # the latent the token predicts (through a frozen copy of the shape decoder's Gaussian MLP,
    # whose hidden width this is; its mean Fourier-encoded), added to the token before the branch.
    # In the "split" slot layout a slot's index names no fixed part (a chair's legs sit in slots
    # 10-13 of one chair and 5-8 of the next), so the place is what tells which leg is missing (0: none;
    # on the frozen chair network it gained nothing, docs/eval_sketch.md "Session 59")
    geometry: int = 0

    def save(self, path: Path) -> None:
        Path(path).write_text(json.dumps(asdict(self), indent=1))


FREQUENCIES = 6             # octaves of a Gaussian mean's encoding (pi to 32 pi across [-1, 1])


def _mlp(width: int, out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(width, width), nn.GELU(), nn.Linear(width, out))


def conv_stem(width: int, patch: int) -> nn.Sequential:
    """Strided convolutions down to the patch grid: the CNN's locality prior learns from a
    few thousand shapes far faster on a CPU than a ViT's patches do. The image is first
    averaged 2x2 (strokes stay several pixels wide at 128) to cut the cost."""
    stages = patch.bit_length() - 2          # after the 2x2 pool, log2(patch) - 1 stride-2 stages
    if patch < 4 or patch & (patch - 1):
        raise ValueError(f"the conv stem needs a power-of-two patch size of at least 4, got {patch}")
    layers: list[nn.Module] = [nn.AvgPool2d(2)]
    channels = [1] + [min(width, 32 * 2 ** i) for i in range(stages - 1)] + [width]
    for i, (cin, cout) in enumerate(zip(channels, channels[1:])):
        layers += [nn.Conv2d(cin, cout, 3, stride=2, padding=1), nn.GroupNorm(8, cout), nn.GELU()]
        if i >= stages - 2:                  # a second conv only on the coarse grids, where it is cheap
            layers += [nn.Conv2d(cout, cout, 3, padding=1), nn.GroupNorm(8, cout), nn.GELU()]
    return nn.Sequential(*layers)


class SketchNet(nn.Module):
    def __init__(self, config: SketchNetConfig):
        super().__init__()
        c = self.config = config
        if c.image % c.patch:
            raise ValueError(f"image size {c.image} is not a multiple of the patch size {c.patch}")
        tokens = (c.image // c.patch) ** 2
        if c.stem == "patch":
            self.patches = nn.Conv2d(1, c.width, c.patch, stride=c.patch)
        elif c.stem == "conv":
            self.patches = conv_stem(c.width, c.patch)
        else:
            raise ValueError(f"unknown stem {c.stem!r}: use 'patch' or 'conv'")
        self.position = nn.Parameter(torch.randn(1, tokens, c.width) * 0.02)
        enc = nn.TransformerEncoderLayer(c.width, c.heads, 4 * c.width, dropout=0.0, batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(enc, c.encoder_layers, enable_nested_tensor=False)
        self.part_queries = nn.Parameter(torch.randn(1, c.parts, c.width) * 0.02)
        dec = nn.TransformerDecoderLayer(c.width, c.heads, 4 * c.width, dropout=0.0, batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(dec, c.decoder_layers)
        self.norm = nn.LayerNorm(c.width)
        self.to_latent = _mlp(c.width, c.latent)
        self.presence_branch = nn.TransformerDecoder(dec, c.presence_layers) if c.presence_layers else None
        self.to_presence = _mlp(c.width, 1)
        self.to_ground = _mlp(c.width, 2) if c.ground else None
        if c.geometry and not c.presence_layers:
            raise ValueError("geometry is read by the presence branch: give presence_layers")
        self.part_gaussian = gaussian_mlp(c.latent, c.geometry) if c.geometry else None
        self.from_geometry = nn.Sequential(nn.Linear(GAUSSIAN + 6 * FREQUENCIES, c.width), nn.GELU(),
                                           nn.Linear(c.width, c.width)) if c.geometry else None
        if c.geometry:
            self.part_gaussian.requires_grad_(False)     # the decoder's, loaded with `load_gaussian`
            nn.init.zeros_(self.from_geometry[-1].weight)   # a new branch input starts as nothing
            nn.init.zeros_(self.from_geometry[-1].bias)

    def load_gaussian(self, tensors: dict[str, torch.Tensor]) -> None:
        """Copy the shape decoder's Gaussian MLP (the state of ShapeDecoder.to_gaussian) into the
        geometry input."""
        if tensors["0.weight"].shape[0] != self.config.geometry:
            raise ValueError(f"the decoder's Gaussian MLP is {tensors['0.weight'].shape[0]} wide, "
                             f"the network's geometry {self.config.geometry}")
        self.part_gaussian.load_state_dict(tensors)

    def geometry_features(self, z: torch.Tensor) -> torch.Tensor:
        """(B, m, d) predicted latents -> (B, m, GAUSSIAN + 6 FREQUENCIES): each part's raw
        Gaussian (mean, axes, eigenvalues, weight before the decoder's normalization) with its
        mean's sines and cosines at FREQUENCIES octaves."""
        with torch.autocast(z.device.type, enabled=False):
            raw = self.part_gaussian(z.detach().float())
            angle = raw[..., :3, None] * (torch.pi * 2.0 ** torch.arange(FREQUENCIES, device=z.device))
            return torch.cat([raw, angle.sin().flatten(-2), angle.cos().flatten(-2)], -1)

    def presence_parameters(self) -> list[nn.Parameter]:
        """The weights a presence run trains (`"trained": "presence"`): the presence branch and
        MLP and the branch's geometry input, which only the presence scores depend on, and the
        grounding head, which reads the branch."""
        heads = [self.to_presence] + [m for m in (self.presence_branch, self.to_ground, self.from_geometry) if m is not None]
        return [p for head in heads for p in head.parameters()]

    def load_grown(self, tensors: dict[str, torch.Tensor], trained: SketchNetConfig) -> None:
        """Start from the weights of a trained network that has fewer encoder, decoder or presence
        layers and is otherwise this one. The extra layers come after the trained ones and start as
        the identity (the outputs of their attention and feed-forward blocks zeroed: a pre-norm
        layer adds them to its input), so the grown network computes what the trained one does,
        and training goes on from there with more capacity."""
        c = self.config
        depths = ("encoder_layers", "decoder_layers", "presence_layers")
        same = replace(trained, ground=c.ground, geometry=c.geometry, **{d: getattr(c, d) for d in depths}) == c
        if (not same or any(getattr(trained, d) > getattr(c, d) for d in depths) or trained.ground > c.ground
                or trained.geometry not in (0, c.geometry)):
            raise ValueError(f"a network {asdict(trained)} cannot grow into {asdict(c)}: only layers and heads can be added")
        stacks = [("encoder", self.encoder, trained.encoder_layers), ("decoder", self.decoder, trained.decoder_layers)]
        if self.presence_branch is not None:
            stacks.append(("presence_branch", self.presence_branch, trained.presence_layers))
        new = tuple(f"{name}.layers.{i}." for name, stack, first in stacks for i in range(first, len(stack.layers)))
        new += ("to_ground.",) if c.ground and not trained.ground else ()
        new += ("part_gaussian.", "from_geometry.") if c.geometry and not trained.geometry else ()
        missing, unexpected = self.load_state_dict(tensors, strict=False)
        if unexpected or any(not key.startswith(new) for key in missing):
            raise ValueError(f"the weights do not match the network: {(unexpected + missing)[:3]}")
        for _, stack, first in stacks:
            for layer in stack.layers[first:]:
                attention = [layer.self_attn] + ([layer.multihead_attn] if hasattr(layer, "multihead_attn") else [])
                for out in [a.out_proj for a in attention] + [layer.linear2]:
                    nn.init.zeros_(out.weight)
                    nn.init.zeros_(out.bias)

    def forward(self, sketch: torch.Tensor, ground: bool = False):
        """sketch (B, 1, H, W) float, ink 1 on paper 0 -> part latents (B, m, d), presence logits
        (B, m); with `ground` (a network with the head) also where each part lies in the
        sketch, (B, m, 2) in [-1, 1] across the image (x right, y down), read off the presence
        branch's tokens (or the latent tokens, without a branch)."""
        tokens = self.patches(sketch).flatten(2).transpose(1, 2) + self.position   # (B, T, w)
        memory = self.encoder(tokens)
        queries = self.part_queries.expand(len(sketch), -1, -1)
        h = self.norm(self.decoder(queries, memory))                                # (B, m, w)
        z = self.to_latent(h)
        asked = h if self.from_geometry is None else h + self.from_geometry(self.geometry_features(z)).to(h.dtype)
        seen = h if self.presence_branch is None else self.presence_branch(asked, memory)
        out = z, self.to_presence(seen).squeeze(-1)
        return (*out, self.to_ground(seen)) if ground else out


def sketch_losses(z_pred, presence_logit, z_true, present, partial, full_presence: float = 1.0,
                  presence_weight: float = 1.0, presence_target=None) -> dict[str, torch.Tensor]:
    """The paper's losses. z (B, m, d); present (B, m) bool (which parts the sketch shows);
    partial (B,) bool. Full sketches: L_full = mean_i |z~_i - z_i|_1. Partial sketches:
    L_part = sum_i c_i |z~_i - z_i|_1 / |c|_0 and L_cls = mean_i BCE(c~_i, c_i). The presence
    of a full sketch (every part) is learnt with the same BCE, weighted by `full_presence`
    against a partial sketch's 1 (0: the paper's L_cls, on partial sketches only), so c~
    means something there too without "present" drowning out the partial sketches.
    The loss is the latent term plus `presence_weight` times L_cls (the paper's sum: 1).
    `presence_target` (B, m) bool, if given, is what L_cls learns instead of `present`
    (SketchTrainConfig.presence_match); L_part still weighs the slots by `present`."""
    per_part = (z_pred - z_true).abs().mean(-1)                                     # (B, m)
    c = present.float()
    full = per_part.mean(-1)
    part = (per_part * c).sum(-1) / c.sum(-1).clamp_min(1)
    latent = torch.where(partial, part, full).mean()
    weight = torch.where(partial, 1.0, full_presence)
    c_cls = c if presence_target is None else presence_target.float()
    bce = nn.functional.binary_cross_entropy_with_logits(presence_logit, c_cls, reduction="none").mean(-1)
    cls = (weight * bce).sum() / weight.sum().clamp_min(1e-9)
    return {"loss": latent + presence_weight * cls, "latent": latent, "cls": cls,
            "full": full[~partial].mean() if (~partial).any() else full.new_zeros(()),
            "part": part[partial].mean() if partial.any() else part.new_zeros(())}


@dataclass
class RefineNetConfig:
    parts: int = 16
    latent: int = 128
    width: int = 256
    heads: int = 4
    layers: int = 4


class RefineNet(nn.Module):
    """Bidirectional transformer over part latents; masked (selected) parts are regenerated."""

    def __init__(self, config: RefineNetConfig):
        super().__init__()
        c = self.config = config
        self.inp = nn.Linear(c.latent, c.width)
        self.slot = nn.Parameter(torch.randn(1, c.parts, c.width) * 0.02)
        layer = nn.TransformerEncoderLayer(c.width, c.heads, 4 * c.width, dropout=0.0, batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, c.layers, enable_nested_tensor=False)
        self.out = nn.Sequential(nn.LayerNorm(c.width), nn.Linear(c.width, c.latent))

    def forward(self, z: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """z (B, m, d), mask (B, m) bool (true: regenerate) -> z with the masked parts replaced."""
        h = self.inp(z * ~mask[..., None]) + self.slot   # the selected parts are zeroed, as in the paper
        pred = self.out(self.encoder(h))
        return torch.where(mask[..., None], pred, z)


def refine_loss(net: RefineNet, z: torch.Tensor, generator: torch.Generator, low: float = 0.05, high: float = 0.4):
    """Mask 5-40 % of the parts at random (at least one) and score L1 on the masked ones."""
    B, m, _ = z.shape
    share = low + (high - low) * torch.rand(B, 1, generator=generator)
    mask = torch.rand(B, m, generator=generator) < share
    mask[torch.arange(B), torch.randint(0, m, (B,), generator=generator)] = True
    pred = net(z, mask)
    return ((pred - z).abs().mean(-1) * mask).sum() / mask.sum()
