"""`sens data build`: the corpus of (sketch, shape) pairs, parallel, resumable, deterministic.

Layout of a corpus folder:
    corpus.json       the CorpusConfig it was built with
    manifest.jsonl    one JSON object per shape: id, category, seed, family, part labels
                      and instances, views (camera of each), sketches (view, style, parts present)
    shapes/<id>.npz   samples (float16 points and SDF, uint8 part ids) and the sketches as
                      PNG bytes (`sketch_png` blob cut by `sketch_offsets`)
A shape's file is written atomically and its manifest line after it, so an interrupted
build resumes where it stopped and never reads a half-written file.
"""
from __future__ import annotations

import io
import json
import os
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path

import cv2
import numpy as np

from . import sketch as S
from .render import Camera, render
from .shapes import generate, shape_rng
from .surface import Mesh, nearest_part, sample_shape, shape_mesh

PAPER_COUNTS = {"chair": 6755, "lamp": 833, "airplane": 1775}
VERSION = 5  # bumped whenever the same config would build different files (2: framed renders, 3: stick style,
             # 4: canonical views, 5: lamp walls and rods two 64^3 voxels thick)
CANONICAL_AZIMUTHS = (0.0, -45.0, 45.0, -90.0, 90.0)   # front, three-quarter, side: how people draw


@dataclass
class CorpusConfig:
    counts: dict[str, int] = field(default_factory=lambda: dict(PAPER_COUNTS))
    first_seed: int = 0              # seeds first_seed .. first_seed + count - 1; held-out sets use another range
    views: int = 4
    styles_per_view: int = 3         # drawn at random per view without repetition; 6 = every style
    styles: tuple[str, ...] = S.STYLES
    mesh_resolution: int = 129       # 2^k + 1 grid nodes over [-1, 1]^3
    mesh_faces: int = 16000          # decimation target of the mesh that is rendered and sampled
    render_size: int = 256
    uniform_samples: int = 8192
    near_samples: int = 16384
    surface_samples: int = 8192
    azimuth: tuple[float, float] = (-90.0, 90.0)   # degrees, 0 = front, 90 = the right side
    elevation: tuple[float, float] = (0.0, 45.0)
    distance: tuple[float, float] = (3.2, 3.8)
    fov: tuple[float, float] = (32.0, 45.0)
    canonical: float = 0.3           # chance that a view is a front, three-quarter or side view from low down
    version: int = VERSION

    @classmethod
    def quick(cls) -> "CorpusConfig":
        """A small corpus for tests and smoke runs: every style of every view."""
        return cls(counts={"chair": 6, "lamp": 3, "airplane": 3}, views=2, styles_per_view=len(S.STYLES),
                   uniform_samples=2048, near_samples=4096, surface_samples=2048)

    @classmethod
    def load(cls, path: Path) -> "CorpusConfig":
        return cls.from_dict(json.loads(Path(path).read_text()))

    @classmethod
    def from_dict(cls, data: dict) -> "CorpusConfig":
        data = dict(data)
        data.setdefault("version", 1)
        data.setdefault("canonical", 0.0)  # before version 4
        for key in ("azimuth", "elevation", "distance", "fov", "styles"):
            data[key] = tuple(data[key])
        return cls(**data)


def shape_id(category: str, seed: int) -> str:
    return f"{category}_{seed:06d}"


def shape_seed(row_id: str) -> int:
    """The generator seed in a generated shape's id (`shape_id`'s inverse)."""
    try:
        return int(row_id.rsplit("_", 1)[1])
    except (IndexError, ValueError):
        raise ValueError(f"{row_id!r} names no generator seed: it is not a generated shape's id") from None


def view_cameras(config: CorpusConfig, rng: np.random.Generator) -> list[Camera]:
    """Views spread over the azimuth range (one per sector, jittered), random elevation and
    lens. With chance `config.canonical` a view is instead one of the views people draw
    from (front, three-quarter, side; within 5 degrees) at an elevation in the lowest
    15 degrees of the range. Uniform sampling makes them rare: a view within 5 degrees of
    the right side and 8 degrees of the horizon was one in 200."""
    lo, hi = config.azimuth
    edges = np.linspace(lo, hi, config.views + 1)
    canonical = [a for a in CANONICAL_AZIMUTHS if lo <= a <= hi]
    cameras = []
    for i in range(config.views):
        azimuth, elevation = rng.uniform(edges[i], edges[i + 1]), rng.uniform(*config.elevation)
        if canonical and rng.random() < config.canonical:
            azimuth = np.clip(rng.choice(canonical) + rng.uniform(-5, 5), lo, hi)
            elevation = rng.uniform(config.elevation[0], min(config.elevation[0] + 15, config.elevation[1]))
        cameras.append(Camera(float(azimuth), float(elevation), float(rng.uniform(*config.distance)),
                              float(rng.uniform(*config.fov))))
    return cameras


def _silhouette_window(mesh: Mesh, camera: Camera, probe: int, field: tuple[float, float, float]):
    """The square window (x0, y0, side) that holds the silhouette with the normalization
    margin, found on a quick probe x probe render of `field` (a window of the same kind),
    both in pixels of the full probe x probe view; and whether the silhouette reaches the
    field's edge. (None, False) when the shape is out of the field."""
    mask = render(mesh, camera, probe, smooth=False, window=field).mask
    if not mask.any():
        return None, False
    cut = bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
    box = S.ink_box(np.pad(mask, 1), margin=S.MARGIN)  # the padding keeps edge pixels inside the box
    k = field[2] / probe
    return (field[0] + (box.x0 - 1) * k, field[1] + (box.y0 - 1) * k, box.side * k), cut


def framed_render(mesh: Mesh, camera: Camera, size: int = 256, probe: int = 96, **kw):
    """Render a view framed like a normalized sketch: a quick low-resolution pass finds the
    silhouette, then the square window around it (with the normalization margin) is
    rendered at full resolution. Returns (render, window in full-view pixels) or None
    when the shape is out of sight.

    A shape that leaves the view (a wide chair from close by and a narrow lens: before
    session 52, 13 % of the classic chairs' sketches and 28 % of the lounge chairs' were cut
    at the view's edge) is found whole on a probe of three times the field, and then framed
    on a probe of its own window: the window always holds all of it."""
    window, cut = _silhouette_window(mesh, camera, probe, (0.0, 0.0, float(probe)))
    if window is None:
        return None
    if cut:
        wide, _ = _silhouette_window(mesh, camera, probe, (-float(probe), -float(probe), 3.0 * probe))
        window, _ = _silhouette_window(mesh, camera, probe, wide)
    window = tuple(v * size / probe for v in window)
    return render(mesh, camera, size, window=window, **kw), window


def sketch_view(mesh: Mesh, camera: Camera, styles: list[str], n_parts: int, rng, size: int, framed=None):
    """The sketches of one view, each normalized to 256x256 (every style of a view shares
    the window of the full shape, so partial sketches align with their full sketch).
    `framed`: the view's framed_render, if the caller has it already.

    Yields (style, image, present (P,) bool)."""
    framed = framed_render(mesh, camera, size) if framed is None else framed
    if framed is None:
        return
    everything = np.ones(n_parts, bool)
    for style in styles:
        present = _parts_to_keep(n_parts, rng) if style == "partial" else everything
        image = draw_style(style, mesh, camera, framed, present, rng, size)
        if (image < 200).any():
            yield style, image, present


def draw_style(style: str, mesh: Mesh, camera: Camera, framed, present: np.ndarray, rng, size: int) -> np.ndarray:
    """One sketch of a view in `style`, normalized like every style of that view (`framed` is
    its framed_render); "partial" draws the parts `present` (P,) bool."""
    r, window = framed
    if style == "shaded":
        return S.shaded(r)
    if style == "outline":
        return S.outline(r, width=rng.uniform(1.0, 2.0))
    if style == "partial":
        return S.partial(mesh, camera, present, width=rng.uniform(1.0, 2.0), size=size, window=window)[0]
    if style == "abstract":
        return S.abstract(r, rng)[0]
    if style == "freehand":
        return S.freehand(r, rng)[0]
    if style == "stick":
        return S.stick(r, rng)[0]
    if style == "see_through":
        return S.see_through(mesh, camera, width=rng.uniform(1.0, 2.0), size=size, window=window)
    if style == "bold":   # a test style: the outline drawn with a marker (training thickens lines in augment)
        return S.outline(r, width=rng.uniform(3.0, 4.5))
    if style == "thin":   # a test style: the outline in 1-pixel lines at 4 times the size, as a vector tool draws it
        return S.outline(framed_render(mesh, camera, 4 * size)[0], width=1.0)
    raise ValueError(f"unknown sketch style {style!r}")


def _parts_to_keep(n_parts: int, rng) -> np.ndarray:
    """A random part subset with at least one part kept and, when there are two, one removed."""
    keep = rng.random(n_parts) > rng.uniform(0.2, 0.6)
    keep[rng.integers(n_parts)] = True
    if n_parts > 1 and keep.all():
        keep[rng.choice(np.nonzero(keep)[0])] = False
    return keep


SEEN_PIXELS = 16   # a part in sight covers at least this many pixels of the 256 x 256 view (a 4 x 4 patch)


def parts_in_sight(framed, n_parts: int) -> np.ndarray:
    """(P,) bool: which parts a view's full render shows; `framed` is its framed_render (the
    render the view's sketches are drawn from), None when the shape is out of sight."""
    if framed is None:
        return np.zeros(n_parts, bool)
    part = framed[0].part
    return np.bincount(part[part >= 0], minlength=n_parts)[:n_parts] >= SEEN_PIXELS


def _one_out_subsets(in_sight: np.ndarray, count: int, rng) -> list[np.ndarray]:
    """Up to `count` part subsets (P,) bool that each leave out one part in sight, a different
    one each: a part the view does not show would leave the sketch as it was."""
    if len(in_sight) < 2:
        return []
    subsets = []
    for part in rng.permutation(np.nonzero(in_sight)[0])[:count]:
        keep = np.ones(len(in_sight), bool)
        keep[part] = False
        subsets.append(keep)
    return subsets


def encode_png(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def sketch_arrays(pngs: list) -> dict:
    """A shape file's sketch arrays holding `pngs` (PNG bytes, or stored_pngs' uint8 views) in
    turn: the blob and where each one starts (stored_pngs reads them back)."""
    return {"sketch_png": np.frombuffer(b"".join(pngs), np.uint8),
            "sketch_offsets": np.cumsum([0] + [len(p) for p in pngs]).astype(np.int64)}


def stored_pngs(arrays) -> list[np.ndarray]:
    """The sketches stored in a shape file (its arrays, or the opened .npz: its blob is read
    once), each as its PNG bytes: a uint8 view of the blob (copy one to keep it alone)."""
    blob, off = arrays["sketch_png"], arrays["sketch_offsets"]
    return [blob[off[k]:off[k + 1]] for k in range(len(off) - 1)]


def decode_png(png: np.ndarray) -> np.ndarray:
    """A stored sketch's PNG bytes -> uint8 (256, 256) image."""
    return cv2.imdecode(png, cv2.IMREAD_GRAYSCALE)


def decode_sketches(arrays) -> list[np.ndarray]:
    """The sketches stored in a shape file, as uint8 (256, 256) images."""
    return [decode_png(png) for png in stored_pngs(arrays)]


def build_entry(sid: str, category: str, seed: int | None, family: str, labels: list[str], instances: list[int],
                mesh: Mesh, sdf, part_of, config: CorpusConfig, rng) -> tuple[dict, dict]:
    """Samples and sketches of one shape -> (manifest entry, arrays for its .npz)."""
    samples = sample_shape(sdf, part_of, mesh, rng, config.uniform_samples, config.near_samples, config.surface_samples)
    cameras = view_cameras(config, rng)
    pngs, entries = [], []
    # a partial sketch needs a part to remove
    choices = [s for s in config.styles if s != "partial" or len(labels) > 1]
    for v, camera in enumerate(cameras):
        styles = list(rng.choice(choices, size=min(config.styles_per_view, len(choices)), replace=False))
        for style, image, present in sketch_view(mesh, camera, styles, len(labels), rng, config.render_size):
            pngs.append(encode_png(image))
            entries.append({"view": v, "style": str(style), "present": np.nonzero(present)[0].tolist()})
    arrays = {**samples.arrays(), **sketch_arrays(pngs)}
    entry = {"id": sid, "category": category, "seed": seed, "family": family, "labels": labels,
             "instances": instances, "views": [asdict(c) for c in cameras], "sketches": entries}
    return entry, arrays


def build_shape(category: str, seed: int, config: CorpusConfig) -> tuple[dict, dict]:
    shape = generate(category, seed)
    mesh = shape_mesh(shape, config.mesh_resolution, config.mesh_faces)
    rng = np.random.default_rng(shape_rng(category, seed).integers(2 ** 63))
    return build_entry(shape_id(category, seed), category, seed, shape.family, shape.labels,
                       [p.instance for p in shape.parts], mesh, shape.sdf, nearest_part(shape), config, rng)


def save_entry(out: Path, entry: dict, arrays: dict) -> None:
    """Write shapes/<id>.npz atomically."""
    path = out / "shapes" / f"{entry['id']}.npz"
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)


def open_manifest(out: Path):
    """The manifest, opened for appending; a torn last line (an interrupted write) is ended
    first, so the next entry starts on a line of its own."""
    path = Path(out) / "manifest.jsonl"
    if path.exists() and path.stat().st_size:
        with open(path, "rb") as f:
            f.seek(-1, os.SEEK_END)
            torn = f.read(1) != b"\n"
        if torn:
            with open(path, "a") as f:
                f.write("\n")
    return open(path, "a")


def read_manifest(out: Path) -> list[dict]:
    """Manifest entries whose shape file exists (a torn last line is ignored)."""
    path = Path(out) / "manifest.jsonl"
    if not path.exists():
        return []
    entries = []
    for line in path.read_text().splitlines():
        try:
            entry = json.loads(line)
        except json.JSONDecodeError:
            continue
        if (Path(out) / "shapes" / f"{entry['id']}.npz").exists():
            entries.append(entry)
    return entries


def _init_worker():
    import torch
    from threadpoolctl import threadpool_limits

    # one process per core: multithreaded BLAS under contention makes the SDF matrix
    # products many times slower
    torch.set_num_threads(1)
    threadpool_limits(1)


@contextmanager
def mapped(work, jobs, workers: int, ordered: bool):
    """`work` over `jobs`: on `workers` processes (one thread each), or in this one."""
    if workers <= 1:
        _init_worker()
        yield map(work, jobs)
        return
    pool = get_context("spawn").Pool(workers, initializer=_init_worker)
    try:
        yield (pool.imap if ordered else pool.imap_unordered)(work, jobs, chunksize=1)
    finally:
        pool.close()
        pool.join()


def _work(job):
    category, seed, config = job
    entry, arrays = build_shape(category, seed, config)
    return entry, arrays


def build_corpus(out: Path, config: CorpusConfig, workers: int = 2, progress: bool = True) -> dict:
    """Build (or resume) the corpus in `out`; returns throughput figures."""
    from tqdm import tqdm

    out = Path(out)
    (out / "shapes").mkdir(parents=True, exist_ok=True)
    config_path = out / "corpus.json"
    if config_path.exists() and CorpusConfig.load(config_path) != config:
        raise ValueError(f"{out} holds a corpus built with another config; use a new folder")
    config_path.write_text(json.dumps(asdict(config), indent=1))
    done = {e["id"] for e in read_manifest(out)}
    jobs = [(c, s, config) for c, n in config.counts.items() for s in range(config.first_seed, config.first_seed + n)
            if shape_id(c, s) not in done]
    start, sketches = time.time(), 0
    with open_manifest(out) as manifest, mapped(_work, jobs, workers, ordered=False) as results:
        for entry, arrays in tqdm(results, total=len(jobs), disable=not progress, desc="shapes", unit="shape"):
            save_entry(out, entry, arrays)
            manifest.write(json.dumps(entry) + "\n")
            manifest.flush()
            sketches += len(entry["sketches"])
    seconds = time.time() - start
    return {"shapes": len(jobs), "skipped": len(done), "sketches": sketches, "seconds": seconds,
            "sketches_per_second": sketches / seconds if seconds > 0 else 0.0}


def _style_rng(entry: dict, style: str) -> np.random.Generator:
    """The random numbers of one shape's added sketch: the same on every run."""
    return np.random.default_rng([*shape_rng(entry["category"], entry["seed"]).integers(2 ** 63, size=2),
                                  sum(map(ord, style))])


def _style_work(job):
    """One shape's sketch of an added style: (view, PNG bytes), or (view, None) when that view
    draws nothing."""
    entry, style, config = job
    rng = _style_rng(entry, style)
    view = int(rng.integers(len(entry["views"])))
    mesh = shape_mesh(generate(entry["category"], entry["seed"]), config.mesh_resolution, config.mesh_faces)
    for _, image, _ in sketch_view(mesh, Camera(**entry["views"][view]), [style], len(entry["labels"]), rng,
                                   config.render_size):
        return view, encode_png(image)
    return view, None


def _with_sketches(arrays: dict, pngs: list[bytes]) -> dict:
    """A shape file's arrays with the sketches `pngs` (PNG bytes) appended."""
    ends = arrays["sketch_offsets"][-1] + np.cumsum([len(png) for png in pngs], dtype=np.int64)
    return {**arrays, "sketch_offsets": np.concatenate([arrays["sketch_offsets"], ends]),
            "sketch_png": np.concatenate([arrays["sketch_png"], np.frombuffer(b"".join(pngs), np.uint8)])}


def _write_manifest(out: Path, entries: list[dict]) -> None:
    path = Path(out) / "manifest.jsonl"
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(e) + "\n" for e in entries))
    os.replace(tmp, path)


def add_style(out: Path, style: str, workers: int = 2, progress: bool = True) -> dict:
    """Add one sketch of `style` (one of S.LATER_STYLES) from one of its views, drawn at
    random, to every generated shape of the corpus in `out` that has none yet. Each shape's
    file is rewritten atomically with the sketch appended, and the manifest every 100 shapes
    and at the end; an interrupted run resumes, and a shape whose file got its sketch before
    the manifest did gets its manifest entry back without drawing it again."""
    from tqdm import tqdm

    if style not in S.LATER_STYLES:
        raise ValueError(f"unknown added style {style!r}; expected one of {S.LATER_STYLES}")
    out = Path(out)
    config = CorpusConfig.load(out / "corpus.json")
    entries = read_manifest(out)
    whole = lambda entry, view: {"view": view, "style": style, "present": list(range(len(entry["labels"])))}
    jobs = []
    for entry in entries:
        if entry["seed"] is None or any(s["style"] == style for s in entry["sketches"]):
            continue   # an imported mesh (no generator to draw it again from), or done
        stored = len(np.load(out / "shapes" / f"{entry['id']}.npz")["sketch_offsets"]) - 1
        if stored > len(entry["sketches"]):   # drawn and saved, then interrupted before the manifest
            view = int(_style_rng(entry, style).integers(len(entry["views"])))
            entry["sketches"].append(whole(entry, view))
        else:
            jobs.append((entry, style, config))
    start, added = time.time(), 0
    try:
        with mapped(_style_work, jobs, workers, ordered=True) as results:
            for k, ((entry, _, _), (view, png)) in enumerate(tqdm(zip(jobs, results), total=len(jobs),
                                                                   disable=not progress, desc=style, unit="shape")):
                if png is not None:
                    save_entry(out, entry, _with_sketches(dict(np.load(out / "shapes" / f"{entry['id']}.npz")), [png]))
                    entry["sketches"].append(whole(entry, view))
                    added += 1
                if k % 100 == 99:
                    _write_manifest(out, entries)
    finally:
        _write_manifest(out, entries)
    return {"shapes": len(jobs), "sketches": added, "seconds": time.time() - start}


@dataclass(frozen=True)
class AddedView:
    """A view added to every shape of a built corpus, `name`d so it is added once: a camera
    drawn from these ranges (degrees; distance and lens from the corpus's), sketched in
    `styles`. The corpus's own views stop at the elevation people mostly draw from; a plan
    view (an airplane drawn from above, nose up the page) is behind and high above the shape:
    azimuth about 180, elevation about 90."""
    name: str
    azimuth: tuple[float, float]
    elevation: tuple[float, float]
    styles: tuple[str, ...] = ("outline", "freehand")

    def __post_init__(self):
        unknown = [s for s in self.styles if s not in S.STYLES + S.LATER_STYLES or s == "partial"]
        if unknown or not self.styles:
            raise ValueError(f"an added view is drawn in whole-shape styles, not {unknown or 'none'}")
        if not (-90 <= self.elevation[0] <= self.elevation[1] <= 90):
            raise ValueError(f"elevation range {self.elevation} is not within [-90, 90]")

    def camera(self, rng: np.random.Generator, config: CorpusConfig) -> Camera:
        return Camera(float(rng.uniform(*self.azimuth)), float(rng.uniform(*self.elevation)),
                      float(rng.uniform(*config.distance)), float(rng.uniform(*config.fov)))


PLAN_VIEW = AddedView("plan", (160.0, 200.0), (70.0, 90.0))   # the airplanes' fifth view (session 23)
# the back half of the circle the corpus's views leave out (they turn from -90 to 90 degrees),
# at their elevations: a chair drawn from behind, or its outline put back on the canvas from
# a view turned round it (session 55)
REAR_VIEW = AddedView("rear", (100.0, 260.0), (0.0, 45.0))
ADDED_VIEWS = {view.name: view for view in (PLAN_VIEW, REAR_VIEW)}


def eval_cameras(views: int, rng: np.random.Generator, view: AddedView | None = None) -> list[Camera]:
    """An evaluation's `views` cameras of one shape: the corpus's (`view_cameras`), or with
    `view` that added view's."""
    config = CorpusConfig(views=views)
    return view_cameras(config, rng) if view is None else [view.camera(rng, config) for _ in range(views)]


def _view_work(job):
    """One shape's added view: (camera, [PNG bytes of each style that draws something])."""
    entry, view, config = job
    rng = _style_rng(entry, f"view {view.name}")
    camera = view.camera(rng, config)
    mesh = shape_mesh(generate(entry["category"], entry["seed"]), config.mesh_resolution, config.mesh_faces)
    drawn = sketch_view(mesh, camera, list(view.styles), len(entry["labels"]), rng, config.render_size)
    return asdict(camera), [(style, encode_png(image)) for style, image, _ in drawn]


def _cut_sketches(arrays: dict, count: int) -> dict:
    """A shape file's arrays with only its first `count` sketches."""
    end = arrays["sketch_offsets"][count]
    return {**arrays, "sketch_offsets": arrays["sketch_offsets"][:count + 1], "sketch_png": arrays["sketch_png"][:end]}


def _append_to_shapes(out: Path, entries: list[dict], jobs: list[tuple], work, record, workers: int,
                      progress: bool, desc: str) -> dict:
    """Draw each job's new sketches in `workers` processes (`work(job)`, the job's first item its
    manifest entry) and append them to the shape's file: the file is first cut back to its entry
    (saved, then interrupted before the manifest: drawn again, the same way) and rewritten
    atomically; `record(entry, result)` notes them in the entry and returns their PNG bytes. The
    manifest is written every 100 shapes and at the end."""
    from tqdm import tqdm

    start, added = time.time(), 0
    try:
        with mapped(work, jobs, workers, ordered=True) as results:
            for k, (job, result) in enumerate(tqdm(zip(jobs, results), total=len(jobs), disable=not progress,
                                                   desc=desc, unit="shape")):
                entry = job[0]
                arrays = _cut_sketches(dict(np.load(out / "shapes" / f"{entry['id']}.npz")), len(entry["sketches"]))
                pngs = record(entry, result)
                save_entry(out, entry, _with_sketches(arrays, pngs))
                added += len(pngs)
                if k % 100 == 99:
                    _write_manifest(out, entries)
    finally:
        _write_manifest(out, entries)
    return {"shapes": len(jobs), "sketches": added, "seconds": time.time() - start}


def add_view(out: Path, view: AddedView, workers: int = 2, progress: bool = True) -> dict:
    """Add `view` and its sketches to every generated shape of the corpus in `out` that has no
    view of that name yet (the entry's "added_views" maps names to view indices). Resumable
    (`_append_to_shapes`): a shape's random numbers depend on the shape and the name only."""
    out = Path(out)
    config = CorpusConfig.load(out / "corpus.json")
    entries = read_manifest(out)
    jobs = [(e, view, config) for e in entries if e["seed"] is not None and view.name not in e.get("added_views", {})]

    def record(entry, result):
        camera, pngs = result
        index = len(entry["views"])
        entry["views"].append(camera)
        entry["sketches"] += [{"view": index, "style": style, "present": list(range(len(entry["labels"])))}
                              for style, _ in pngs]
        entry.setdefault("added_views", {})[view.name] = index
        return [png for _, png in pngs]

    return _append_to_shapes(out, entries, jobs, _view_work, record, workers, progress, view.name)


def _partials_work(job):
    """One shape's added partial sketches: [(view, present part indices, PNG bytes)], `per_view`
    drawn in each of the corpus's own views (not the added ones): random part subsets as the
    corpus draws its own, or with `one_out` each leaving out a single part in sight."""
    entry, per_view, one_out, config = job
    rng = _style_rng(entry, f"one out {per_view}" if one_out else f"partials {per_view}")
    mesh = shape_mesh(generate(entry["category"], entry["seed"]), config.mesh_resolution, config.mesh_faces)
    added = set(entry.get("added_views", {}).values())
    n_parts = len(entry["labels"])
    drawn = []
    for v, view in enumerate(entry["views"]):
        if v in added:
            continue
        camera = Camera(**view)
        framed = framed_render(mesh, camera, config.render_size)
        if one_out:
            subsets = _one_out_subsets(parts_in_sight(framed, n_parts), per_view, rng)
            sketches = ((draw_style("partial", mesh, camera, framed, present, rng, config.render_size), present)
                        for present in subsets)
        else:
            sketches = ((image, present) for _, image, present in
                        sketch_view(mesh, camera, ["partial"] * per_view, n_parts, rng, config.render_size, framed))
        drawn += [(v, np.nonzero(present)[0].tolist(), encode_png(image)) for image, present in sketches
                  if (image < 200).any()]
    return drawn


def add_partials(out: Path, per_view: int, workers: int = 2, progress: bool = True, one_out: bool = False) -> dict:
    """Add `per_view` partial sketches (each a random subset of the parts, as the corpus's own;
    with `one_out`, each the shape less one part in sight, a different part each) to each view
    of every generated shape of the corpus in `out` that has none of that kind added yet (its
    entry's "added_partials" or "added_one_out"): the presence scores learn from one partial
    sketch in about two views a shape otherwise, and a lone leg left out is the case they miss
    most. Resumable (`_append_to_shapes`): a shape's random numbers depend on the shape, the
    kind and `per_view` only."""
    if per_view < 1:
        raise ValueError(f"add at least one partial sketch a view, got {per_view}")
    out = Path(out)
    config = CorpusConfig.load(out / "corpus.json")
    entries = read_manifest(out)
    key = "added_one_out" if one_out else "added_partials"
    jobs = [(e, per_view, one_out, config) for e in entries if e["seed"] is not None and not e.get(key)]

    def record(entry, drawn):
        entry["sketches"] += [{"view": v, "style": "partial", "present": present} for v, present, _ in drawn]
        entry[key] = per_view
        return [png for _, _, png in drawn]

    return _append_to_shapes(out, entries, jobs, _partials_work, record, workers, progress,
                             "one out" if one_out else "partials")


def cut_views(entry: dict, arrays, edge: int = 2) -> set[int]:
    """The views of a corpus shape (its manifest entry and shape file) whose sketches were cut
    at the view's edge: a full sketch (not a partial one, which may draw only parts inside) with
    ink within `edge` pixels of the image's border, where a whole shape's framing leaves the
    normalization margin. Corpora built before session 52 have them: framed_render then framed
    a shape that left a close, narrow camera's field by its part in sight (`reframe` draws them
    again whole)."""
    cut = set()
    for s, png in zip(entry["sketches"], stored_pngs(arrays)):
        if s["style"] == "partial" or s["view"] in cut:
            continue
        ink = decode_png(png) < 128
        if ink[:edge].any() or ink[-edge:].any() or ink[:, :edge].any() or ink[:, -edge:].any():
            cut.add(s["view"])
    return cut


def _reframe_work(job):
    """One shape's cut views drawn again: {sketch index: PNG bytes} (empty when none is cut).
    Each sketch keeps its style and, if partial, its parts; its random numbers (a line's width,
    a freehand wobble) are drawn anew, the same on every run."""
    out, entry, config = job
    arrays = np.load(out / "shapes" / f"{entry['id']}.npz")
    cut = cut_views(entry, arrays)
    if not cut:
        return {}
    mesh = shape_mesh(generate(entry["category"], entry["seed"]), config.mesh_resolution, config.mesh_faces)
    redrawn = {}
    for view in sorted(cut):
        camera = Camera(**entry["views"][view])
        framed = framed_render(mesh, camera, config.render_size)
        if framed is None:
            continue
        for k, s in enumerate(entry["sketches"]):
            if s["view"] == view:
                present = np.isin(np.arange(len(entry["labels"])), s["present"])
                image = draw_style(s["style"], mesh, camera, framed, present, _style_rng(entry, f"reframe {k}"),
                                   config.render_size)
                if (image < 200).any():
                    redrawn[k] = encode_png(image)
    return redrawn


def _with_replaced_sketches(arrays: dict, pngs: dict[int, bytes]) -> dict:
    """A shape file's arrays with sketch k replaced by pngs[k] (PNG bytes) for each k given."""
    return {**arrays, **sketch_arrays([pngs.get(k, png) for k, png in enumerate(stored_pngs(arrays))])}


def reframe(out: Path, workers: int = 2, progress: bool = True) -> dict:
    """Draw again, framed whole, every view of the corpus in `out` whose sketches were cut at
    the view's edge (`cut_views`), in the same styles and, for partial sketches, with the same
    parts; every other sketch stays byte for byte. A shape checked gets "framed_whole" in its
    manifest entry, so a second run (or an interrupted one, resumed) does not look at it
    again; the manifest is written every 100 shapes and at the end, each file atomically
    before it. Imported meshes (no generator to draw them from) are left as they are."""
    from tqdm import tqdm

    out = Path(out)
    config = CorpusConfig.load(out / "corpus.json")
    entries = read_manifest(out)
    jobs = [(out, e, config) for e in entries if e["seed"] is not None and not e.get("framed_whole")]
    start, shapes, sketches = time.time(), 0, 0
    try:
        with mapped(_reframe_work, jobs, workers, ordered=True) as results:
            for k, ((_, entry, _), pngs) in enumerate(tqdm(zip(jobs, results), total=len(jobs),
                                                        disable=not progress, desc="reframe", unit="shape")):
                if pngs:
                    save_entry(out, entry, _with_replaced_sketches(dict(np.load(out / "shapes" / f"{entry['id']}.npz")),
                                                                   pngs))
                    shapes, sketches = shapes + 1, sketches + len(pngs)
                entry["framed_whole"] = True
                if k % 100 == 99:
                    _write_manifest(out, entries)
    finally:
        _write_manifest(out, entries)
    return {"checked": len(jobs), "shapes": shapes, "sketches": sketches, "seconds": time.time() - start}


def drawn_strokes(category: str, seed: int, style: str = "freehand", camera: Camera | None = None,
                  res: int = 65) -> list[np.ndarray]:
    """The strokes (polylines (K, 2), pixels of a 256x256 page) of a freehand or abstract
    sketch of a generated shape: what a person's pen might have drawn, for tests and
    benchmarks of the app."""
    if style not in ("freehand", "abstract"):
        raise ValueError(f"only freehand and abstract sketches are made of strokes, not {style!r}")
    rng = np.random.default_rng([seed, 7])
    mesh = shape_mesh(generate(category, seed), res=res)
    framed = framed_render(mesh, camera or Camera(30.0, 20.0), S.SIZE)
    if framed is None:
        raise ValueError(f"{category} {seed} is out of sight of the camera")
    return (S.freehand if style == "freehand" else S.abstract)(framed[0], rng)[1]
