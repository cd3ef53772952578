"""The trained part latent space and the operations the app needs on it.

    space = ShapeSpace.load("weights/shape_decoder")
    mesh = space.mesh(z)                      # decode (m, d) part latents to a labelled mesh
    mesh = space.mesh(z, present=mask)        # some parts left out (partial shapes, completion)
    z = space.replace_parts(z, other, parts)  # part-based modelling
    z = space.sample("chair", rng)            # a random plausible shape
    z = space.interpolate(a, b, t)
    z = space.invert(points, sdf, surface)    # fit latents to a new shape, decoder frozen
    z = space.fit(z, points, inside, steps)   # or fit further from given latents, shapes batched
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as Fn

from .data.surface import Mesh
from .decoder import ShapeDecoder, ShapeDecoderConfig
from .hardware import bfloat16_is_fast
from .meshing import LatentMesher
from .part_encoder import PartEncoder
from .slots import assign_slots, slot_moments
from .weights import load_weights

WEIGHTS = Path(__file__).resolve().parent.parent / "weights"
INDEX_DIRECTIONS = 64   # principal directions of the training latents that `Latents.nearest` bounds with


@dataclass
class Latents:
    """Latents of the training shapes, by id and category."""
    z: torch.Tensor          # (N, m, d)
    ids: list[str]
    categories: list[str]

    @cached_property
    def _index(self) -> tuple[torch.Tensor, ...]:
        """The table flat, its rows' squared norms, and each row split into its part in the
        table's leading principal directions (`basis`) and the length of the rest."""
        table = self.z.flatten(1).float()
        with torch.random.fork_rng(devices=[]):   # the randomized PCA leaves the caller's random stream alone
            torch.manual_seed(0)
            basis = torch.pca_lowrank(table, q=min(INDEX_DIRECTIONS, *table.shape))[2]
        seen, squares = table @ basis, (table ** 2).sum(1)
        seen_squares = (seen ** 2).sum(1)
        return table, squares, basis, seen, seen_squares, (squares - seen_squares).clamp_min(0).sqrt()

    def of(self, category: str) -> torch.Tensor:
        rows = [i for i, c in enumerate(self.categories) if c == category]
        if not rows:
            raise ValueError(f"no training shapes of category {category!r}; have {sorted(set(self.categories))}")
        return self.z[rows]

    def nearest(self, z: torch.Tensor, k: int = 5) -> torch.Tensor:
        """The rows of the `k` training latents nearest to `z` (m, d), nearest first: exactly
        those of all the distances, at a sixth of their cost (0.3 against 2 ms for a sketch's
        latents on 1 thread; the shipped 5,300 x 2,048 table is 43 MB to read per query).
        Every row's distance has a lower bound that needs only 64 numbers of it: the distance
        within the principal directions, plus the difference of the lengths of the rest
        (`_index`). The true distances of the rows lowest by that bound, 128 at first
        (sketches' latents need 31 at the median, 103 at most), settle it once the k-th
        nearest of them is no farther than the next row's bound."""
        table, squares, basis, seen, seen_squares, unseen = self._index
        x = z.flatten().float()
        q, x_square = x @ basis, (x ** 2).sum()
        q_square = (q ** 2).sum()
        rest = (x_square - q_square).clamp_min(0).sqrt()
        bound = seen_squares - 2 * (seen @ q) + q_square + (unseen - rest) ** 2
        bound -= 1e-4 * (seen_squares + q_square)   # the slack of float rounding, which the norms set
        n, size = len(bound), 128
        while True:
            low = torch.topk(bound, min(size + 1, n), largest=False)
            rows = low.indices[:size]
            near = squares[rows] - 2 * (table.index_select(0, rows) @ x)
            best = torch.topk(near, min(k, len(rows)), largest=False)
            if len(rows) == n or best.values[-1] + x_square <= low.values[size]:
                return rows[best.indices]
            size *= 4

    def category_of(self, z: torch.Tensor, k: int = 5) -> str:
        """The category most of the `k` training latents nearest to `z` (m, d) belong to. On the
        sketch network's latents of held-out sketches it names the category every time
        (docs/eval_sketch.md, "Session 26")."""
        votes = [self.categories[i] for i in self.nearest(z, k).tolist()]
        return max(dict.fromkeys(votes), key=votes.count)   # a tie goes to the nearer latent's category


class ShapeSpace:
    def __init__(self, decoder: ShapeDecoder, encoder: PartEncoder, latents: Latents | None = None):
        self.decoder, self.encoder, self.latents = decoder.eval(), encoder.eval(), latents
        self.config: ShapeDecoderConfig = decoder.config
        # meshes in bfloat16 where the CPU has bfloat16 units: the network 1.5-2x faster, and the surface
        # moves less than two samplings of one mesh differ (docs/shape_decoder.md, "Session 57");
        # occupancy, which the evaluations and latent fitting read, stays float32
        self.mesher = LatentMesher(self.decoder, bfloat16=bfloat16_is_fast())
        self.exact_mesher = LatentMesher(self.decoder)

    @classmethod
    def load(cls, path: Path = WEIGHTS / "shape_decoder", latents: Path | None = None) -> "ShapeSpace":
        tensors, meta = load_weights(path)
        config = ShapeDecoderConfig(**meta["decoder"])
        decoder, encoder = ShapeDecoder(config), PartEncoder(config)
        decoder.load_state_dict({k[8:]: v for k, v in tensors.items() if k.startswith("decoder.")})
        encoder.load_state_dict({k[8:]: v for k, v in tensors.items() if k.startswith("encoder.")})
        latents_path = Path(latents) if latents else Path(path).with_name("latents")
        known = None
        if latents_path.with_suffix(".safetensors").exists():
            lt, lm = load_weights(latents_path)
            known = Latents(lt["latents"], lm["ids"], lm["categories"])
        return cls(decoder, encoder, known)

    # ------------------------------------------------------------ decoding

    def mesh(self, z: torch.Tensor, present=None, res: int = 129, max_faces: int | None = 8000) -> Mesh:
        """Labelled mesh of part latents z (m, d); `present` (m,) bool leaves parts out."""
        if present is not None:
            present = torch.as_tensor(np.asarray(present), dtype=torch.bool)
            if not present.any():
                raise ValueError("no part is present: nothing to decode")
        return self.mesher.mesh(torch.as_tensor(z), res, present, max_faces)

    @torch.no_grad()
    def occupancy(self, z: torch.Tensor, points: np.ndarray, present=None) -> np.ndarray:
        """Occupancy logits (N,) of part latents z (m, d) at points (N, 3)."""
        return self.exact_mesher.occupancy(torch.as_tensor(z), points, None if present is None else torch.as_tensor(present))

    @torch.no_grad()
    def gaussians(self, z: torch.Tensor):
        return self.decoder.gaussians(torch.as_tensor(z)[None])

    # ------------------------------------------------------------ latent operations

    @staticmethod
    def replace_parts(z: torch.Tensor, other: torch.Tensor, parts) -> torch.Tensor:
        """z with the part latents listed in `parts` taken from `other` (part-based modelling)."""
        parts = list(parts)
        if any(not 0 <= p < len(z) for p in parts):
            raise ValueError(f"part ids must lie in 0..{len(z) - 1}, got {parts}")
        out = z.clone()
        out[parts] = other[parts]
        return out

    @staticmethod
    def interpolate(a: torch.Tensor, b: torch.Tensor, t: float) -> torch.Tensor:
        return (1 - t) * a + t * b

    def sample(self, category: str, rng: np.random.Generator) -> torch.Tensor:
        """A random plausible latent: a blend of two training shapes of the category,
        part by part, with a little noise of the latent spread."""
        if self.latents is None:
            raise ValueError("no training latents were shipped with this decoder")
        pool = self.latents.of(category)
        a, b = pool[rng.integers(len(pool))], pool[rng.integers(len(pool))]
        t = torch.from_numpy(rng.uniform(0.0, 1.0, (len(a), 1)).astype(np.float32))
        noise = torch.from_numpy(rng.normal(0, 0.05, a.shape).astype(np.float32)) * pool.std(0)
        return (1 - t) * a + t * b + noise

    # ------------------------------------------------------------ inversion

    @torch.no_grad()
    def encode(self, surface: np.ndarray, part: np.ndarray | None = None, labels=None, instances=None) -> torch.Tensor:
        """The encoder's latents (m, d) for surface points (S, 3), optionally part-labelled."""
        m = self.config.parts
        if part is None:
            part, labels, instances = np.zeros(len(surface), np.int64), ["unlabelled"], [0]
        slot, _ = assign_slots(surface, part, labels, instances, m, self.config.slot_layout)
        mean, cov, share = slot_moments(surface, slot, m)
        t = lambda a: torch.from_numpy(np.asarray(a))[None]
        return self.encoder(t(surface.astype(np.float32)), t(slot), t(mean), t(cov), t(share))[0]

    def invert(self, points: np.ndarray, inside: np.ndarray, surface: np.ndarray, steps: int = 200,
               lr: float = 3e-3, part=None, labels=None, instances=None, batch: int = 4096, seed: int = 0) -> torch.Tensor:
        """Shape inversion: part latents (m, d) that reproduce the occupancy `inside` (N,) bool at
        `points` (N, 3), starting from the encoder's guess, with the decoder frozen."""
        start = self.encode(surface, part, labels, instances)
        return self.fit(start[None], points[None], inside[None], steps, lr, batch, seed)[0]

    def fit(self, z: torch.Tensor, points: np.ndarray, inside: np.ndarray, steps: int, lr: float = 3e-3,
            batch: int = 4096, seed: int = 0) -> torch.Tensor:
        """Part latents (B, m, d) fitted from `z` (B, m, d) to B shapes at once, the occupancy
        `inside` (B, N) bool at `points` (B, N, 3), with the decoder frozen: Adam on each shape's
        binary cross-entropy over `batch` random points a step, plus a small latent norm."""
        z = z.detach().clone().float().requires_grad_(True)
        x = torch.from_numpy(np.ascontiguousarray(points, np.float32))
        y = torch.from_numpy(np.asarray(inside, np.float32))
        opt = torch.optim.Adam([z], lr=lr)
        gen = torch.Generator().manual_seed(seed)
        for p in self.decoder.parameters():
            p.requires_grad_(False)
        for _ in range(steps):
            j = torch.randint(0, x.shape[1], (min(batch, x.shape[1]),), generator=gen)
            logits, _ = self.decoder(z, x[:, j])
            per_shape = Fn.binary_cross_entropy_with_logits(logits, y[:, j], reduction="none").mean(1)
            loss = (per_shape + 1e-3 * (z ** 2).mean((1, 2))).sum()   # shapes apart: each its own fit
            opt.zero_grad()
            loss.backward()
            opt.step()
        return z.detach()
