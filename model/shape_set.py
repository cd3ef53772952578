"""Corpus shapes in memory, as the shape decoder trains on them."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .data.build import read_manifest
from .slots import assign_slots, slot_moments

KEYS = ("uniform_points", "uniform_sdf", "near_points", "near_sdf", "surface_points")


@dataclass
class ShapeSet:
    """N shapes: occupancy samples, surface points with their slot, slot moments."""
    ids: list[str]
    categories: list[str]
    labelled: torch.Tensor        # (N,) bool: part labels known (else unsupervised Gaussians)
    uniform_points: torch.Tensor  # (N, U, 3) float16
    uniform_sdf: torch.Tensor     # (N, U) float16
    near_points: torch.Tensor     # (N, V, 3) float16
    near_sdf: torch.Tensor        # (N, V)
    surface_points: torch.Tensor  # (N, S, 3) float16
    surface_slot: torch.Tensor    # (N, S) int64
    slot_part: torch.Tensor       # (N, m) int64: the shape's part index behind each slot
    slot_mean: torch.Tensor       # (N, m, 3)
    slot_cov: torch.Tensor        # (N, m, 3, 3)
    slot_share: torch.Tensor      # (N, m)

    def __len__(self) -> int:
        return len(self.ids)

    @classmethod
    def load(cls, corpora: list[Path], slots: int, max_shapes: int | None = None, ids: set[str] | None = None,
             progress: bool = False, layout: str = "split") -> "ShapeSet":
        from tqdm import tqdm

        entries = [(Path(c), e) for c in corpora for e in read_manifest(Path(c))]
        if ids is not None:
            entries = [(c, e) for c, e in entries if e["id"] in ids]
        entries = entries[:max_shapes]
        if not entries:
            raise ValueError(f"no shapes in {[str(c) for c in corpora]}")
        columns = {k: [] for k in KEYS + ("surface_slot", "slot_part", "slot_mean", "slot_cov", "slot_share")}
        sizes = None
        for corpus, e in tqdm(entries, desc="loading shapes", disable=not progress):
            data = np.load(corpus / "shapes" / f"{e['id']}.npz")
            arrays = {k: data[k] for k in KEYS}
            if sizes is None:
                sizes = {k: len(arrays[k]) for k in KEYS}
            for k in KEYS:  # corpora of other sample counts are cut to the first one's
                if len(arrays[k]) < sizes[k]:
                    raise ValueError(f"{e['id']}: {len(arrays[k])} {k}, fewer than the {sizes[k]} of the first shape")
                columns[k].append(arrays[k][:sizes[k]])
            surface = arrays["surface_points"].astype(np.float32)
            slot, owner = assign_slots(surface, data["surface_part"][:sizes["surface_points"]].astype(np.int64),
                                       e["labels"], e["instances"], slots, layout)
            mean, cov, share = slot_moments(surface, slot, slots)
            for k, v in zip(("surface_slot", "slot_part", "slot_mean", "slot_cov", "slot_share"), (slot, owner, mean, cov, share)):
                columns[k].append(v)
        tensors = {k: torch.from_numpy(np.stack(v)) for k, v in columns.items()}
        labelled = torch.tensor([e["labels"] != ["unlabelled"] for _, e in entries])
        return cls([e["id"] for _, e in entries], [e["category"] for _, e in entries], labelled, **tensors)

    def batch(self, index: torch.Tensor, points: int, surface: int, generator: torch.Generator) -> dict:
        """Training batch for shapes `index` (B,): `points` occupancy samples per shape, half
        near the surface and half uniform ("uniform" (points,) marks the uniform ones), and
        `surface` labelled surface points."""
        B = len(index)
        half = points // 2

        def pick(t, n):
            j = torch.randint(0, t.shape[1], (B, n), generator=generator)
            return j

        ju, jn, js = pick(self.uniform_points, points - half), pick(self.near_points, half), pick(self.surface_points, surface)
        rows = index[:, None]
        x = torch.cat([self.uniform_points[rows, ju], self.near_points[rows, jn]], 1).float()
        sdf = torch.cat([self.uniform_sdf[rows, ju], self.near_sdf[rows, jn]], 1).float()
        return {
            "index": index, "x": x, "inside": (sdf < 0).float(), "uniform": torch.arange(points) < points - half,
            "surface": self.surface_points[rows, js].float(), "surface_slot": self.surface_slot[rows, js],
            "slot_mean": self.slot_mean[index], "slot_cov": self.slot_cov[index], "slot_share": self.slot_share[index],
            "labelled": self.labelled[index],
        }
