"""Procedural, part-labelled shapes: `generate(category, seed)` in the canonical frame.

Each category module has `FAMILIES` (names) and `build(seed) -> Shape` in raw units
(metres, +y up, front towards +z, resting on y = 0); `generate` normalizes it.
(category, seed) always gives the same shape.
"""
from __future__ import annotations

import importlib

from .sdf import LABEL_ID, LABELS, Part, Shape

CATEGORIES = ("chair", "lamp", "airplane")
_MODULES = {"chair": "chairs", "lamp": "lamps", "airplane": "airplanes"}


def category_module(category: str):
    """The generator module of a category (FAMILIES, build)."""
    if category not in _MODULES:
        raise ValueError(f"unknown category {category!r}; expected one of {list(CATEGORIES)}")
    return importlib.import_module(f"{__name__}.{_MODULES[category]}")


def generate(category: str, seed: int) -> Shape:
    """The shape (category, seed), normalized to the canonical frame."""
    return category_module(category).build(int(seed)).normalized()


def shape_rng(category: str, seed: int):
    """The random generator a category module draws its parameters from."""
    import numpy as np
    code = sum(ord(c) * 31 ** i for i, c in enumerate(category)) % (2 ** 31)
    return np.random.default_rng([code, int(seed)])


def pick(rng, options, p=None) -> str:
    """One of `options` (weighted by `p`), drawn from `rng`, as a plain string."""
    return str(rng.choice(options, p=p))


__all__ = ["CATEGORIES", "category_module", "LABELS", "LABEL_ID", "Part", "Shape", "generate", "pick", "shape_rng"]
