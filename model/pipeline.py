"""The offline SENS pipeline: a sketch image in, a part-labelled mesh out.

    pipe = SketchPipeline.load()                  # shipped weights, "auto" (below)
    result = pipe.infer(image)                    # any size, dark strokes on light paper
    result = pipe.refine(result, parts=[3, 4])    # regenerate some parts from the others
    mesh = pipe.mesh(result)                      # parts with presence < 0.01 are completions
"""
from __future__ import annotations

import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from .data import sketch as S
from .data.render import Camera, render
from .data.surface import Mesh
from .router import Router, file_digest
from .shape_space import WEIGHTS, ShapeSpace
from .sketch_net import RefineNet, RefineNetConfig, SketchNet, SketchNetConfig
from .weights import load_weights

COMPLETION = 0.01  # below this presence score a part was not drawn: the network completed it
# "multi": one network for chairs, lamps and airplanes, no class hint; "chair": the chair network;
# "auto": the multi-class network names the category (the router beside it, model/router.py,
# classifies its latents; without one, their nearest training latents vote) and a category
# with a network of its own is inferred again by that one, which gives the latents; a part
# counts as drawn only where both networks see it drawn (`SketchPipeline.infer`).
MODELS = ("auto", "multi", "chair")
SPECIALISTS = ("chair",)


@dataclass
class Result:
    z: torch.Tensor         # (m, d) part latents
    presence: np.ndarray    # (m,) presence scores in [0, 1]
    category: str | None = None   # what "auto" took the sketch for

    @property
    def completed(self) -> np.ndarray:
        """(m,) bool: parts the sketch does not show."""
        return self.presence < COMPLETION


def sketch_input(image: np.ndarray, size: int = S.SIZE) -> torch.Tensor:
    """Any sketch image -> the network's input (1, 1, size, size): normalized, ink 1 on paper 0."""
    return ink(S.prepare(image, size))[None]


def ink(image: np.ndarray) -> torch.Tensor:
    """uint8 sketch (H, W) already framed for the network, dark ink on white -> float (1, H, W),
    ink 1 on paper 0."""
    return torch.from_numpy(1.0 - image.astype(np.float32) / 255.0)[None]


def load_sketch_net(path: Path) -> SketchNet:
    tensors, meta = load_weights(path)
    net = SketchNet(SketchNetConfig(**meta["net"]))
    net.load_state_dict(tensors)
    return net.eval()


def load_refine_net(path: Path) -> RefineNet:
    tensors, meta = load_weights(path)
    net = RefineNet(RefineNetConfig(**meta["net"]))
    net.load_state_dict(tensors)
    return net.eval()


def router_of(sketch_net: Path, path: Path) -> Router | None:
    """The router at `path` where it was trained on the network at `sketch_net` (another
    network's router would route by latents it has never seen), else None."""
    if not path.with_suffix(".safetensors").exists():
        return None
    router = Router.load(path)
    return router if router.sketch_net_sha256 == file_digest(sketch_net.with_suffix(".safetensors")) else None


def traced_for_one_sketch(net: SketchNet) -> torch.jit.ScriptModule:
    """`net` traced for a batch of one sketch, frozen (weights folded in as constants) and
    optimized for inference (MKL-DNN convolutions, fused operations). It computes what `net`
    does, within float rounding, without Python between the 150 small operations of a forward
    pass, which at batch 1 cost about as much as their arithmetic. With the drawing of strokes
    as polylines, `sens bench infer`'s sketch -> latents p50 went from 23.6-24.8 to 19.3-20.7 ms
    (docs/eval_sketch.md, "Speed"). torch.compile took 51 s to build and ran slower."""
    example = torch.zeros(1, 1, net.config.image, net.config.image)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)   # the batch of one is traced in
        traced = torch.jit.trace(net.eval(), example, check_trace=False)
        return torch.jit.optimize_for_inference(torch.jit.freeze(traced))


def _no_grad(net, x: torch.Tensor):
    with torch.no_grad():   # grad mode is per thread
        return net(x)


class SketchPipeline:
    def __init__(self, space: ShapeSpace, sketch_net: SketchNet, refine_net: RefineNet | None = None,
                 specialists: dict[str, SketchNet] | None = None, router: Router | None = None):
        """`specialists`: networks of one category each; a sketch that `sketch_net`'s latents
        place in such a category is inferred again by that category's network (the latents
        are its; the presence scores the lower of the two networks'). `router`: what places
        them, trained on `sketch_net`'s latents (otherwise the training latents nearest to them)."""
        specialists = specialists or {}
        for net in (sketch_net, *specialists.values()):
            if (net.config.parts, net.config.latent) != (space.config.parts, space.config.latent):
                raise ValueError("the sketch network and the shape decoder disagree on the part latent shape")
            if net.config.image != sketch_net.config.image:
                raise ValueError("the category networks take sketches of another size than the first network")
        if specialists and router is None:
            if space.latents is None:
                raise ValueError("routing sketches to category networks needs a router or the training latents")
            space.latents.nearest(space.latents.z[0])   # build its index now, not at the first sketch
        self.space, self.sketch_net, self.refine_net = space, sketch_net, refine_net
        self.router = router
        self._one_sketch = traced_for_one_sketch(sketch_net)   # holds a copy of the weights as they are now
        self._specialists = {c: traced_for_one_sketch(net) for c, net in specialists.items()}
        # the category networks run on a thread of their own, beside the first network
        # (`infer`); torch calls release the GIL, so on two cores they overlap
        self._spare = ThreadPoolExecutor(1, "sens-specialist", initializer=torch.set_flush_denormal,
                                         initargs=(True,)) if specialists else None
        self._spare_busy = None   # the last sketch's category networks, maybe still running

    @classmethod
    def load(cls, model: str = "auto", weights: Path = WEIGHTS, sketch_net: Path | None = None) -> "SketchPipeline":
        """`model`: one of MODELS; `sketch_net`: another sketch network's weights (a training
        run's export, say) to use instead of the multi-class or chair network."""
        if model not in MODELS:
            raise ValueError(f"unknown model {model!r}; choose one of {', '.join(MODELS)}")
        weights = Path(weights)
        refine = weights / "refine_net"
        first = Path(sketch_net or weights / f"sketch_net_{'multi' if model == 'auto' else model}")
        specialists = {c: load_sketch_net(weights / f"sketch_net_{c}") for c in SPECIALISTS} if model == "auto" else None
        return cls(ShapeSpace.load(weights / "shape_decoder"), load_sketch_net(first),
                   load_refine_net(refine) if refine.with_suffix(".safetensors").exists() else None, specialists,
                   router_of(first, weights / "router") if model == "auto" else None)

    @torch.no_grad()
    def infer(self, image: np.ndarray, reframe: bool = True) -> Result:
        """`reframe` False: `image` is already framed for the network (grayscale, its size, as
        the corpus stores sketches: a partial sketch in its full sketch's window), taken as it is."""
        size = self.sketch_net.config.image
        if not reframe and image.shape != (size, size):
            raise ValueError(f"a sketch taken as it is must be {size} x {size} grayscale, got {image.shape}")
        x = sketch_input(image, size) if reframe else ink(image)[None]
        # the category networks start at once, before the first network has named the
        # category: a chair sketch then costs the slower of the two networks, not both
        # (docs/eval_sketch.md, "Session 31"). Not while the last sketch's still run (the
        # sketches come faster than a network runs): that sketch waits for no queue.
        ahead = {}
        if self._spare and (self._spare_busy is None or self._spare_busy.done()):
            ahead = {c: self._spare.submit(_no_grad, net, x) for c, net in self._specialists.items()}
            self._spare_busy = list(ahead.values())[-1]   # one thread: the last submitted ends last
        z, logits = self._one_sketch(x)
        category = self.category_of(z[0]) if self._specialists else None
        if category in self._specialists:
            # the category's network gives the latents; a part counts as drawn only where both
            # networks see it drawn: on held-out partial chairs (`sens eval parts`' sketches,
            # chairs 0-9 and, with --first-shape 10, 10-19) the chair network alone scores
            # 0.815 / 0.769, the multi-class one 0.808 / 0.815, the lower of the two 0.821 / 0.808
            # (session 40)
            z, own = ahead[category].result() if ahead else self._specialists[category](x)
            logits = torch.minimum(logits, own)
        return Result(z[0], torch.sigmoid(logits[0]).numpy(), category)

    def category_of(self, z: torch.Tensor) -> str:
        """The category of the first network's latents z (m, d): the router's, or without one the
        vote of the nearest training latents."""
        return (self.router or self.space.latents).category_of(z)

    @torch.no_grad()
    def refine(self, result: Result, parts) -> Result:
        """Regenerate the part latents listed in `parts` from the others."""
        if self.refine_net is None:
            raise ValueError("no refinement network was loaded")
        parts = list(parts)
        m = len(result.z)
        if not parts or any(not 0 <= p < m for p in parts):
            raise ValueError(f"parts to refine must be a non-empty subset of 0..{m - 1}, got {parts}")
        mask = torch.zeros(1, m, dtype=torch.bool)
        mask[0, parts] = True
        return replace(result, z=self.refine_net(result.z[None], mask)[0])

    def mesh(self, result: Result, res: int = 129, max_faces: int | None = 8000) -> Mesh:
        return self.space.mesh(result.z, res=res, max_faces=max_faces)


def preview(mesh: Mesh, completed: np.ndarray, camera: Camera = Camera(35, 20, 3.4), size: int = 512) -> np.ndarray:
    """RGB (size, size, 3) uint8: the shape shaded grey, completed parts in orange (as the paper)."""
    r = render(mesh, camera, size)
    light = np.array([-0.4, 0.6, 0.7], np.float32)
    shade = 0.3 + 0.7 * np.clip(r.normal @ (light / np.linalg.norm(light)), 0, 1)
    colour = np.where(completed[np.maximum(r.part, 0)][..., None], [255, 150, 40], [200, 200, 200]).astype(np.float32)
    return np.where(r.mask[..., None], colour * shade[..., None], 255).astype(np.uint8)
