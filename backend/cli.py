"""The `sens` command. It sits at the top of the stack, so it may reach `model` and `backend`;
each subcommand imports what it needs when it runs, keeping `sens --help` instant.

    sens data build         build (or resume) the sketch/shape corpus
    sens data preview       contact sheets of shapes and sketch styles
    sens data import-meshes a folder of real meshes into the corpus format
    sens train shape        train the part-aware shape decoder
    sens train sketch       train the sketch network on the shape run's latents
    sens train refine       train the refinement network on the same latents
    sens eval shape         reconstruction, locality, meshing figures of the shipped decoder
    sens eval sketch        the sketch network on held-out shapes, with baselines
    sens eval parts         presence scores on partial sketches, refinement of masked parts
    sens eval drawn         sketches not made by the generator: is the shape of the drawn category?
    sens eval foreign       chairs the generator does not make, sketched: IoU and CD beside generated ones
    sens average NET NET... the mean of networks of one config (one network, as cheap to run)
    sens invert MESH        fit part latents to a mesh, decoder frozen
    sens decode LATENT      a latent (sens invert's) to a mesh file
    sens infer SKETCH       sketch image -> part-aware mesh
    sens serve              the web app (frontend, WebSocket protocol, exports)
    sens bench serve        simulated users over real WebSockets: latency, throughput, CPU
    sens bench log          what a recording takes: bytes per kind of event, restore time
    sens topology up        nginx, several replicas and PostgreSQL on this machine
    sens sample             decode a random plausible shape to a mesh file
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
from pathlib import Path

WEIGHTS = Path(__file__).resolve().parent.parent / "weights"  # the shipped networks
EXPORT_FORMATS = ("obj", "ply", "glb", "stl")   # model.meshing.EXPORT_FORMATS (a test keeps them equal)
MODELS = ("auto", "multi", "chair")  # model.pipeline.MODELS (a test keeps them equal), here so --help needs no torch


def _override(config, args, names=(), lists=()):
    """Set the config fields named in `names` (and the comma-separated `lists`) that were given."""
    for name in names:
        if getattr(args, name) is not None:
            setattr(config, name, getattr(args, name))
    for name in lists:
        if getattr(args, name):
            setattr(config, name, getattr(args, name).split(","))
    return config


def _at_least(lo: int):
    """An argparse type: an integer of at least `lo` (argparse reports anything else)."""
    def parse(text: str) -> int:
        value = int(text)
        if value < lo:
            raise argparse.ArgumentTypeError(f"must be at least {lo}, got {value}")
        return value
    parse.__name__ = "integer"   # argparse names the type so in its message
    return parse


COUNT, NONNEGATIVE = _at_least(1), _at_least(0)
FACES = _at_least(100)   # a face budget: fewer leaves no mesh worth the name


def GRID(text: str) -> int:
    """An argparse type: a meshing grid of 2^k + 1 nodes a side, 17 to 513."""
    value = int(text)
    if value not in (17, 33, 65, 129, 257, 513):
        raise argparse.ArgumentTypeError(f"must be 2^k + 1 from 17 to 513 (17, 33, 65, 129, 257, 513), got {value}")
    return value


def PORT(text: str) -> int:
    value = int(text)
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be 1 to 65535, got {value}")
    return value


def _writable(path: str, suffixes: tuple[str, ...], command: str) -> Path:
    """An output path checked before any work: a known suffix, in a folder that exists."""
    out = Path(path)
    if out.is_dir():
        raise SystemExit(f"sens {command}: {path} is a folder; name the file to write")
    if out.suffix.lower().lstrip(".") not in suffixes:
        raise SystemExit(f"sens {command}: {path}: the file name must end in one of {', '.join('.' + s for s in suffixes)}")
    if not out.parent.is_dir():
        raise SystemExit(f"sens {command}: {path}: no folder {out.parent} to write into")
    return out


def _config_file(path: str, command: str) -> dict:
    """A JSON config's object, or a one-line reason it is not one."""
    file = Path(path)
    if not file.is_file():
        raise SystemExit(f"sens {command}: no config file {path}")
    try:
        data = json.loads(file.read_text())
    except ValueError as exc:
        raise SystemExit(f"sens {command}: {path} is not JSON: {exc}")
    if not isinstance(data, dict):
        raise SystemExit(f"sens {command}: {path} must hold a JSON object of settings")
    return data


def _configured(build, data: dict, path: str, command: str):
    """`build(data)`: a config dataclass from a file's settings; an unknown or missing setting is named."""
    try:
        return build(data)
    except (TypeError, KeyError, ValueError) as exc:
        raise SystemExit(f"sens {command}: {path}: not a valid config ({exc})")


def _corpora(text: str, command: str) -> list[Path]:
    """Comma-separated corpus folders, each checked to be one (it holds a manifest.jsonl)."""
    folders = [Path(c) for c in text.split(",") if c]
    if missing := [str(f) for f in folders if not (f / "manifest.jsonl").is_file()]:
        raise SystemExit(f"sens {command}: no corpus at {', '.join(missing)} (a folder `sens data build` wrote)")
    return folders


def _data_build(args) -> int:
    from model.data.build import PAPER_COUNTS, CorpusConfig, build_corpus
    from model.data.shapes import CATEGORIES

    if args.config in ("quick", "default"):
        config = CorpusConfig.quick() if args.config == "quick" else CorpusConfig()
    else:
        data = _config_file(args.config, "data build")
        config = _configured(CorpusConfig.from_dict, data, args.config, "data build")
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise SystemExit(f"sens data build: {args.out} is a file, not a corpus folder")
    if args.categories:
        wanted = args.categories.split(",")
        unknown = sorted(set(wanted) - set(CATEGORIES))
        if unknown:
            raise SystemExit(f"sens data build: unknown categories {unknown}; expected some of {list(CATEGORIES)}")
        config.counts = {c: config.counts.get(c, PAPER_COUNTS[c]) for c in wanted}
    if args.count is not None:
        config.counts = {c: args.count for c in config.counts}
    _override(config, args, ("views", "styles_per_view", "first_seed"))
    stats = build_corpus(Path(args.out), config, workers=args.workers, progress=not args.quiet)
    print(f"built {stats['shapes']} shapes ({stats['skipped']} already there), {stats['sketches']} sketches "
          f"in {stats['seconds']:.1f} s: {stats['sketches_per_second']:.1f} sketch images per second "
          f"at {config.render_size}x{config.render_size} on {args.workers} workers")
    return 0


def _each_corpus(args, command: str, change, report) -> int:
    """`sens data COMMAND` on each of args.corpora: `change(corpus path, workers=, progress=)`
    returns its stats, printed by `report(stats)`; a corpus that cannot take it exits with why."""
    for corpus in args.corpora:
        try:
            stats = change(Path(corpus), workers=args.workers, progress=not args.quiet)
        except (ValueError, FileNotFoundError) as exc:
            raise SystemExit(f"sens data {command}: {corpus}: {exc}")
        print(f"{corpus}: {report(stats)} in {stats['seconds']:.1f} s")
    return 0


def _data_add_style(args) -> int:
    from model.data.build import add_style

    return _each_corpus(args, "add-style", lambda corpus, **kw: add_style(corpus, args.style, **kw),
                        lambda st: f"added {st['sketches']} {args.style} sketches to {st['shapes']} shapes")


def _data_add_partials(args) -> int:
    from model.data.build import add_partials

    kind = "one-part-out" if args.one_out else "partial"
    return _each_corpus(args, "add-partials",
                        lambda corpus, **kw: add_partials(corpus, args.per_view, one_out=args.one_out, **kw),
                        lambda st: f"added {st['sketches']} {kind} sketches to {st['shapes']} shapes")


def _data_reframe(args) -> int:
    from model.data.build import reframe

    return _each_corpus(args, "reframe", reframe,
                        lambda st: f"{st['sketches']} sketches of {st['shapes']} shapes drawn again framed whole "
                                   f"({st['checked']} shapes checked)")


def _data_add_view(args) -> int:
    from model.data.build import ADDED_VIEWS, PLAN_VIEW, AddedView, add_view

    known = ADDED_VIEWS.get(args.name, PLAN_VIEW)   # a named view's ranges, the plan view's for a new name
    try:
        view = AddedView(args.name, tuple(args.azimuth or known.azimuth), tuple(args.elevation or known.elevation),
                         tuple(args.styles.split(",")) if args.styles else known.styles)
    except ValueError as exc:
        raise SystemExit(f"sens data add-view: {exc}")
    return _each_corpus(args, "add-view", lambda corpus, **kw: add_view(corpus, view, **kw),
                        lambda st: f"added view {view.name!r} with {st['sketches']} sketches to {st['shapes']} shapes")


def _data_preview(args) -> int:
    from model.data.preview import write_preview
    from model.data.shapes import CATEGORIES

    categories = args.categories.split(",")
    if unknown := [c for c in categories if c not in CATEGORIES]:
        raise SystemExit(f"sens data preview: unknown category {unknown[0]!r}; choose from {', '.join(CATEGORIES)}")
    for path in write_preview(Path(args.out), args.per_category, args.start, args.variety, categories):
        print(f"wrote {path}")
    return 0


def _data_import(args) -> int:
    from model.data.build import CorpusConfig
    from model.data.import_meshes import import_meshes

    config = CorpusConfig(counts={}, views=args.views, styles_per_view=args.styles_per_view)
    report = import_meshes(Path(args.dir), Path(args.out), config, category=args.category)
    print(json.dumps({"imported": len(report.imported), "skipped": report.skipped}, indent=1))
    return 0 if report.imported or not report.skipped else 1


def _train_shape(args) -> int:
    from model.train_shape import ShapeTrainConfig, train_shape

    config = _configured(ShapeTrainConfig.from_dict, _config_file(args.config, "train shape"), args.config,
                         "train shape") if args.config else ShapeTrainConfig()
    _override(config, args, ("out", "steps", "batch", "max_shapes", "threads", "minutes"), ("corpora",))
    print(json.dumps(train_shape(config, progress=not args.quiet)))
    return 0


def _train_sketch(args) -> int:
    from model.train_sketch import SketchTrainConfig, train_sketch

    config = _configured(SketchTrainConfig.from_dict, _config_file(args.config, "train sketch"), args.config,
                         "train sketch") if args.config else SketchTrainConfig()
    _override(config, args, ("latents", "out", "steps", "batch", "threads", "minutes"), ("corpora", "categories", "styles"))
    print(json.dumps(train_sketch(config, progress=not args.quiet)))
    return 0


def _train_refine(args) -> int:
    from model.train_sketch import RefineTrainConfig, train_refine

    config = _override(RefineTrainConfig(), args, ("latents", "out", "steps", "minutes", "threads"))
    print(json.dumps(train_refine(config, progress=not args.quiet)))
    return 0


def _train_router(args) -> int:
    import torch

    from model.router import train_router

    torch.set_num_threads(args.threads)
    try:
        router = train_router(Path(args.sketch_net), [Path(c) for c in args.corpora.split(",")], args.shapes,
                              args.per_shape, progress=not args.quiet)
    except (ValueError, FileNotFoundError) as exc:
        raise SystemExit(f"sens train router: {exc}")
    router.save(Path(args.out))
    print(json.dumps({"out": args.out, "categories": router.categories, "sketch_net": args.sketch_net}))
    return 0


def _train_polish(args) -> int:
    import torch

    from model.polish import polish

    torch.set_num_threads(args.threads)
    try:
        report = polish(Path(args.decoder), Path(args.latents), args.categories.split(","), Path(args.out),
                        args.steps, args.shapes_at_once, progress=not args.quiet)
    except (ValueError, FileNotFoundError) as exc:
        raise SystemExit(f"sens train polish: {exc}")
    print(json.dumps(report))
    return 0


def _latents_reslot(args) -> int:
    from model.reslot import reslot

    try:
        report = reslot(Path(args.latents), Path(args.out), _corpora(args.corpora, "latents reslot") if args.corpora else [],
                        args.layout, args.workers, progress=not args.quiet)
    except (ValueError, FileNotFoundError) as exc:
        raise SystemExit(f"sens latents reslot: {exc}")
    print(json.dumps(report))
    return 0


def _eval_shape(args) -> int:
    from model.eval_shape import evaluate_shape, markdown, missed_markdown, stages_markdown
    from model.shape_space import ShapeSpace

    space = ShapeSpace.load(Path(args.weights))
    results = evaluate_shape(space, args.per_category, args.heldout, args.invert_steps, args.swaps, args.timings)
    print(f"command: sens eval shape --weights {args.weights} --per-category {args.per_category} "
          f"--heldout {args.heldout} --invert-steps {args.invert_steps} --swaps {args.swaps} --timings {args.timings}")
    print(markdown(results))
    print()
    if args.timings:
        print(stages_markdown(results))
        print()
    print(missed_markdown(results))
    return 0


def _eval_pipeline(args):
    """The networks an evaluation command scores, and the options that name them (for the
    command line it prints)."""
    from model.pipeline import SketchPipeline

    pipe = SketchPipeline.load(args.model, Path(args.weights), args.sketch_net and Path(args.sketch_net))
    flags = [f"--model {args.model}"]
    if Path(args.weights) != WEIGHTS:
        flags.append(f"--weights {args.weights}")
    if args.sketch_net:
        flags.append(f"--sketch-net {args.sketch_net}")
    return pipe, " ".join(flags)


def network_options(parser, model: str) -> None:
    """The options that name the networks an evaluation command scores (`_eval_pipeline`)."""
    parser.add_argument("--model", default=model, choices=MODELS)
    parser.add_argument("--weights", default=str(WEIGHTS))
    parser.add_argument("--sketch-net", help="a sketch network's weights (e.g. runs/sketch/sketch_net) instead of --model's")


def _eval_sketch(args) -> int:
    from model.eval_shape import HELDOUT_SEED
    from model.data.build import ADDED_VIEWS
    from model.data.shapes import CATEGORIES
    from model.eval_sketch import evaluate_sketch, markdown

    categories = args.categories.split(",")
    if unknown := [c for c in categories if c not in CATEGORIES]:
        raise SystemExit(f"sens eval sketch: unknown category {unknown[0]!r}; choose from {', '.join(CATEGORIES)}")
    corpora = [Path(c) for c in args.corpora.split(",")]   # retrieval's: those not built are passed over
    pipe, flags = _eval_pipeline(args)
    first_seed = HELDOUT_SEED if args.first_seed is None else args.first_seed
    try:
        results = evaluate_sketch(pipe, corpora, categories, args.shapes, args.views,
                                  args.points, Path(args.gallery) if args.gallery else None, first_seed,
                                  view=ADDED_VIEWS.get(args.view), iou_only=args.iou_only, alter=args.alter)
    except ValueError as exc:   # options that do not go together
        raise SystemExit(f"sens eval sketch: {exc}")
    seeds = "" if args.first_seed is None else f" --first-seed {args.first_seed}"
    print(f"command: sens eval sketch {flags} --categories {args.categories} --shapes {args.shapes} "
          f"--views {args.views} --points {args.points}{seeds}" + (f" --{args.view}" if args.view else "")
          + (" --iou-only" if args.iou_only else f" --corpora {args.corpora}")
          + (f" --alter {shlex.quote(args.alter)}" if args.alter else ""))
    print(markdown(results))
    return 0


def _eval_drawn(args) -> int:
    from model.eval_sketch import drawn_markdown, evaluate_drawn

    pipe, flags = _eval_pipeline(args)
    rows = evaluate_drawn(pipe, Path(args.folder), Path(args.gallery) if args.gallery else None)
    if not rows:
        raise SystemExit(f"sens eval drawn: no .png sketch in {args.folder}")
    print(f"command: sens eval drawn {flags} --folder {args.folder}")
    print(drawn_markdown(rows))
    return 0


def _eval_foreign(args) -> int:
    from model.data.build import REAR_VIEW
    from model.data.foreign import DESIGNS
    from model.eval_foreign import GENERATED, evaluate_foreign, markdown

    designs, styles = args.designs.split(",") if args.designs else list(DESIGNS), args.styles.split(",")
    if unknown := [d for d in designs if d not in DESIGNS]:
        raise SystemExit(f"sens eval foreign: no design {unknown[0]!r}; choose from {', '.join(DESIGNS)}")
    generated = {option: getattr(args, option) for option in GENERATED}
    if args.points < 1000:   # the counts' own ranges are argparse's (COUNT, NONNEGATIVE)
        raise SystemExit("sens eval foreign: --points must be 1000 or more")
    pipe, flags = _eval_pipeline(args)
    try:
        rows = evaluate_foreign(pipe, designs, args.views, generated, args.points, styles,
                                Path(args.gallery) if args.gallery else None, REAR_VIEW if args.rear else None)
    except ValueError as exc:
        raise SystemExit(f"sens eval foreign: {exc}")
    chosen = f" --designs {args.designs}" if args.designs else ""
    counts = "".join(f" --{option} {n}" for option, n in generated.items())
    print(f"command: sens eval foreign {flags}{chosen} --views {args.views}{counts} --points {args.points} "
          f"--styles {args.styles}" + (" --rear" if args.rear else ""))
    print(markdown(rows, styles))
    return 0


def _eval_paper(args) -> int:
    from model.eval_sketch import evaluate_paper, paper_markdown

    pipe, flags = _eval_pipeline(args)
    rows = evaluate_paper(pipe, Path(args.folder))
    if not rows:
        raise SystemExit(f"sens eval paper: no .png sketch in {args.folder}")
    print(f"command: sens eval paper {flags} --folder {args.folder}")
    print(paper_markdown(rows))
    return 0


def _eval_parts(args) -> int:
    from model.eval_parts import evaluate_presence, evaluate_refinement, markdown

    pipe, flags = _eval_pipeline(args)
    categories = args.categories.split(",")
    try:
        presence = evaluate_presence(pipe, categories, args.shapes, args.views, reframe=not args.window,
                                     first=args.first_shape, ceiling=args.ceiling)
    except ValueError as exc:   # a --first-shape before the held-out shapes
        raise SystemExit(f"sens eval parts: {exc}")
    refinement = (evaluate_refinement(pipe, categories, args.shapes, args.trials, invert_steps=args.invert_steps)
                  if args.trials else {})
    print(f"command: sens eval parts {flags} --categories {args.categories} --shapes {args.shapes} "
          f"--views {args.views} --trials {args.trials} --invert-steps {args.invert_steps}"
          + (" --window" if args.window else "") + (f" --first-shape {args.first_shape}" if args.first_shape else "")
          + (" --ceiling" if args.ceiling else ""))
    print(markdown(presence, refinement))
    return 0


def _eval_slots(args) -> int:
    import numpy as np

    from model.data.build import read_manifest
    from model.slots import assign_slots, slot_agreement

    corpora = _corpora(args.corpora, "eval slots")
    print(f"command: sens eval slots --layout {args.layout} --corpora {args.corpora}")
    print("| category | shapes | mean | " + " | ".join(f"slot {i}" for i in range(args.slots)) + " |")
    print("|" + "---|" * (args.slots + 3))
    for corpus in corpora:
        by_category: dict[str, list] = {}
        for entry in read_manifest(corpus):
            data = np.load(corpus / "shapes" / f"{entry['id']}.npz")
            _, owner = assign_slots(data["surface_points"].astype(np.float32), data["surface_part"].astype(np.int64),
                                    entry["labels"], entry["instances"], args.slots, args.layout)
            labels = [entry["labels"][j] if j >= 0 else "-" for j in owner]
            by_category.setdefault(entry["category"], []).append(labels)
        for category, labels in sorted(by_category.items()):
            common, share = slot_agreement(np.array(labels))
            cells = " | ".join(f"{name} {s:.2f}" for name, s in zip(common, share))
            print(f"| {category} | {len(labels)} | {share.mean():.3f} | {cells} |")
    return 0


def _invert(args) -> int:
    import numpy as np

    from model.data.import_meshes import MeshImportError, framed_mesh
    from model.shape_space import ShapeSpace
    from model.weights import save_weights

    latent = _writable(args.output, ("safetensors",), "invert")
    if args.mesh_out:
        _writable(args.mesh_out, EXPORT_FORMATS, "invert")
    _readable(args.mesh, "invert")
    try:
        tm, frame = framed_mesh(Path(args.mesh))
    except MeshImportError as exc:
        raise SystemExit(f"sens invert: {args.mesh}: {exc}")
    rng = np.random.default_rng(0)
    surface = np.asarray(tm.sample(4096), np.float32)
    near = surface + rng.normal(0, 0.02, surface.shape).astype(np.float32)
    points = np.concatenate([rng.uniform(-1, 1, (8192, 3)).astype(np.float32), near])
    inside = tm.contains(points)
    space = ShapeSpace.load(Path(args.weights))
    z = space.invert(points, inside, surface, steps=args.steps)
    # the latent is of the shape in the canonical frame; its metadata says where the mesh was
    save_weights({"latent": z}, {"source": str(args.mesh), "decoder": str(args.weights),
                                 "centre": [float(c) for c in frame.centre], "scale": float(frame.scale)},
                 latent.with_suffix(""))
    print(f"wrote {latent} and {latent.with_suffix('.json')}")
    if args.mesh_out:
        _write_decoded(space, z, frame, Path(args.mesh_out))
    return 0


def _write_decoded(space, z, frame, path: Path, res: int = 129, faces: int | None = 8000) -> None:
    """The mesh of latent z written to `path`, where `frame` (None: the canonical frame) puts it."""
    from model.data.surface import Mesh
    from model.meshing import export_mesh

    mesh = space.mesh(z, res=res, max_faces=faces)
    if frame is not None:
        mesh = Mesh(frame.back(mesh.vertices), mesh.faces, mesh.face_part)
    export_mesh(mesh, path)
    print(f"wrote {path}")


def _decode(args) -> int:
    import numpy as np

    import math

    from model.data.import_meshes import Frame
    from model.shape_space import ShapeSpace
    from model.weights import beside, read_tensors

    output = _writable(args.output, EXPORT_FORMATS, "decode")
    if args.faces and args.faces < 100:
        raise SystemExit("sens decode: --faces must be 0 (no decimation) or at least 100")
    _readable(args.latent, "decode")
    tensors = read_tensors(beside(Path(args.latent), ".safetensors"))
    metadata = beside(Path(args.latent), ".json")
    meta = _config_file(str(metadata), "decode") if metadata.is_file() and not args.canonical else {}
    space = ShapeSpace.load(Path(args.weights))
    z = tensors.get("latent")
    want = (space.config.parts, space.config.latent)
    if z is None or tuple(z.shape) != want:
        raise SystemExit(f"sens decode: {args.latent}: not a latent of this decoder (a 'latent' of shape {want}, "
                         f"as sens invert writes; found {None if z is None else tuple(z.shape)})")
    if not z.isfinite().all():
        raise SystemExit(f"sens decode: {args.latent}: the latent holds NaN or infinite values")
    frame = None
    if "scale" in meta or "centre" in meta:
        try:
            frame = Frame(np.asarray(meta["centre"], np.float32).reshape(3), float(meta["scale"]))
        except (KeyError, TypeError, ValueError):
            frame = None
        if frame is None or not (np.isfinite(frame.centre).all() and math.isfinite(frame.scale) and frame.scale > 0):
            raise SystemExit(f"sens decode: {metadata}: its centre and scale do not place a shape (three numbers "
                             "and a positive number); --canonical decodes without them")
    _write_decoded(space, z, frame, output, args.res, args.faces or None)
    return 0


def _readable(path: str, command: str) -> None:
    """An input path that names a file, or a one-line reason it does not."""
    if not Path(path).exists():
        raise SystemExit(f"sens {command}: {path}: no such file")
    if Path(path).is_dir():
        raise SystemExit(f"sens {command}: {path} is a folder; name a file")


def _infer(args) -> int:
    import cv2

    from model.data import sketch as S
    from model.meshing import export_mesh, without_specks
    from model.pipeline import SketchPipeline, preview

    output = _writable(args.output, EXPORT_FORMATS, "infer")
    if args.preview:
        _writable(args.preview, ("png", "jpg", "jpeg", "webp"), "infer")
    if args.faces and args.faces < 100:
        raise SystemExit("sens infer: --faces must be 0 (no decimation) or at least 100")
    try:
        refine = [int(p) for p in args.refine.split(",")] if args.refine else []
    except ValueError:
        raise SystemExit(f"sens infer: --refine takes part numbers separated by commas, not {args.refine!r}")
    _readable(args.sketch, "infer")
    try:
        image = S.read_image(Path(args.sketch).read_bytes())
    except ValueError as exc:   # too many pixels
        raise SystemExit(f"sens infer: {args.sketch}: {exc}")
    if image is None:
        raise SystemExit(f"sens infer: {args.sketch} is not a readable image")
    for doubt in S.doubts(image):
        print(f"sens infer: {args.sketch}: warning: {doubt}", file=sys.stderr)
    pipe = SketchPipeline.load(args.model, Path(args.weights))
    try:
        result = pipe.infer(image)
        if refine:
            result = pipe.refine(result, refine)
    except ValueError as exc:
        raise SystemExit(f"sens infer: {args.sketch}: {exc}")
    mesh = without_specks(pipe.mesh(result, res=args.res, max_faces=args.faces or None))   # as the file holds it
    export_mesh(mesh, output)
    read = f"; read as {result.category}" if result.category else ""
    print(f"wrote {args.output}: {len(mesh.faces)} faces{read}; completed parts: {list(map(int, result.completed.nonzero()[0]))}")
    if args.preview:
        S.write_image(args.preview, cv2.cvtColor(preview(mesh, result.completed), cv2.COLOR_RGB2BGR))
        print(f"wrote {args.preview}")
    return 0


def _sample(args) -> int:
    import numpy as np

    from model.meshing import export_mesh
    from model.shape_space import ShapeSpace

    output = _writable(args.output, EXPORT_FORMATS, "sample")
    space = ShapeSpace.load(Path(args.weights))
    z = space.sample(args.category, np.random.default_rng(args.seed))
    export_mesh(space.mesh(z, res=args.res), output)
    print(f"wrote {args.output}")
    return 0


def _training_args(p: argparse.ArgumentParser, batch: bool = True) -> None:
    """The options every training command takes; each overrides its config's field."""
    p.add_argument("--out")
    p.add_argument("--steps", type=COUNT)
    if batch:
        p.add_argument("--batch", type=COUNT)
    p.add_argument("--threads", type=COUNT)
    p.add_argument("--minutes", type=float, help="wall-clock budget; the learning-rate schedule fits into it")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _serve(args) -> int:
    from backend.server import ServerConfig, serve

    config = ServerConfig.from_env()
    for name in ("host", "port", "database"):
        if getattr(args, name) is not None:
            setattr(config, name, getattr(args, name))
    for name in ("model", "weights", "resolution", "threads"):
        if getattr(args, name) is not None:
            setattr(config.engine, name, getattr(args, name))
    if args.faces is not None:
        config.engine.face_budget = args.faces
    if config.engine.model not in MODELS:
        raise SystemExit(f"sens serve: unknown model {config.engine.model!r} (SENS_MODEL); choose one of {', '.join(MODELS)}")
    # the environment's settings pass the checks the options do
    for value, check, name in ((config.port, PORT, "--port (SENS_PORT)"), (config.engine.resolution, GRID, "--resolution (SENS_RESOLUTION)"),
                               (config.engine.face_budget, FACES, "--faces (SENS_FACES)"), (config.engine.threads, COUNT, "--threads (SENS_THREADS)")):
        try:
            check(str(value))
        except argparse.ArgumentTypeError as exc:
            raise SystemExit(f"sens serve: {name} {exc}")
    json_logs = args.log_json or os.environ.get("SENS_LOG_FORMAT") == "json"
    if not args.quiet and not json_logs:
        print(f"SENS studio on http://{config.host}:{config.port}/ (model {config.engine.model})")
    serve(config, quiet=args.quiet, json_logs=json_logs)
    return 0


def _average(args) -> int:
    from model.weights import average_weights, save_weights

    try:
        tensors, meta = average_weights([Path(p) for p in args.networks])
    except (FileNotFoundError, ValueError) as error:
        raise SystemExit(f"sens average: {error}") from None
    save_weights(tensors, meta, Path(args.out))
    print(f"{args.out}.safetensors: the mean of {len(args.networks)} networks")
    return 0


def _topology(args) -> int:
    import signal
    import threading

    from backend.topology import Topology

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):   # a background job ignores SIGINT unless told otherwise
        signal.signal(sig, lambda *_: stop.set())
    try:
        topology = Topology(args.replicas, args.port, args.database, args.threads).start()
    except RuntimeError as exc:
        raise SystemExit(f"sens topology up: {exc}")
    replicas = ", ".join(f"{name} on {port}" for name, port, _ in topology.servers)
    print(f"{args.replicas} replicas ({replicas}) behind nginx at {topology.url}/ (database {topology.database}; "
          f"logs in {topology.root}, removed on stop unless a replica died); Ctrl+C or SIGTERM stops", flush=True)
    said = set()
    try:
        while not stop.wait(2):   # a replica that dies is said once; nginx sends its rooms to the others
            exited = topology.exited()
            for name, port, code, log in exited:
                if name not in said:
                    said.add(name)
                    left = len(topology.servers) - len(exited)
                    print(f"replica {name} (port {port}) exited with status {code}; "
                          + (f"its rooms move to the {left} left" if left else "no replica is left")
                          + f". Its log: {log}", file=sys.stderr, flush=True)
    finally:
        topology.stop(keep_logs=bool(said))
        if said:
            print(f"the logs are kept in {topology.root}", file=sys.stderr)
    return 0


def _bench_serve(args) -> int:
    from backend.bench import BenchConfig, bench_serve, report

    config = BenchConfig(users=args.users, strokes=args.strokes, think=args.think, rooms=args.rooms)
    result = bench_serve(config, url=args.url, port=args.port)
    print(report(result))
    print(json.dumps(result))
    return 0


def _bench_log(args) -> int:
    from backend.bench import bench_log, report_log

    if "://" not in args.database and not (Path(args.database).is_file() and Path(args.database).stat().st_size):
        raise SystemExit(f"sens bench log: no database in {args.database}")
    try:
        result = bench_log(args.database)
    except Exception as exc:   # not a database, or one that does not answer: said in a line
        raise SystemExit(f"sens bench log: {args.database}: {str(exc).strip().splitlines()[0]}") from None
    print(report_log(result))
    print(json.dumps(result))
    return 0


def _bench_infer(args) -> int:
    from backend.bench import bench_infer, report_infer

    try:
        result = bench_infer(args.model, args.sketches, args.threads, args.pause)
    except ValueError as exc:
        raise SystemExit(f"sens bench infer: {exc}")
    print(report_infer(result))
    print(json.dumps(result))
    return 0


def _bench_mesh(args) -> int:
    import torch

    from backend.bench import sketch_latents
    from model.eval_shape import compare_meshers, meshers_markdown, parse_setting, table_latents
    from model.pipeline import SketchPipeline

    torch.set_num_threads(args.threads)
    try:
        settings = [parse_setting(s) for s in args.settings]
    except ValueError as error:
        raise SystemExit(str(error)) from None
    pipe = SketchPipeline.load("multi", Path(args.weights))
    latents = (sketch_latents(pipe, args.shapes) if args.latents == "sketch"
               else table_latents(pipe.space, args.shapes))
    rows = compare_meshers(pipe.space, settings, latents, args.res, args.bfloat16)
    print(f"command: sens bench mesh --settings {' '.join(args.settings)} --latents {args.latents} --shapes {args.shapes} "
          f"--res {args.res} --threads {args.threads}" + (" --bfloat16" if args.bfloat16 else ""))
    print(meshers_markdown(rows))
    return 0


def parser() -> argparse.ArgumentParser:
    from model.slots import LAYOUTS

    p = argparse.ArgumentParser(prog="sens", description="SENS studio: sketch-based part-aware 3D modelling")
    top = p.add_subparsers(dest="command", required=True)

    data = top.add_parser("data", help="the training corpus").add_subparsers(dest="action", required=True)
    b = data.add_parser("build", help="build or resume the corpus (parallel, deterministic)")
    b.add_argument("--config", default="default", help="default | quick | path to a corpus.json")
    b.add_argument("--out", default="data/corpus")
    b.add_argument("--categories", help="comma-separated subset, e.g. chair,lamp")
    b.add_argument("--count", type=COUNT, help="shapes per category (overrides the config)")
    b.add_argument("--views", type=COUNT)
    b.add_argument("--styles-per-view", type=COUNT)
    b.add_argument("--first-seed", type=NONNEGATIVE)
    b.add_argument("--workers", type=COUNT, default=2)
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b.set_defaults(run=_data_build)

    a = data.add_parser("add-style", help="add one sketch of a later style to every shape of built corpora")
    a.add_argument("style", help="see_through: every part's outline drawn whole, as if the others were glass")
    a.add_argument("corpora", nargs="+", help="corpus folders, e.g. data/chair data/lamp")
    a.add_argument("--workers", type=COUNT, default=2)
    a.add_argument("--quiet", action="store_true", help="no progress bar")
    a.set_defaults(run=_data_add_style)

    pa = data.add_parser("add-partials", help="add partial sketches to every view of every shape of built corpora")
    pa.add_argument("corpora", nargs="+", help="corpus folders, e.g. data/chair")
    pa.add_argument("--per-view", type=COUNT, default=4, help="partial sketches added to each view (default 4)")
    pa.add_argument("--one-out", action="store_true",
                    help="each sketch leaves out a single part in sight, a different one each, instead of a random "
                         "subset (once per corpus, beside the random ones)")
    pa.add_argument("--workers", type=COUNT, default=2)
    pa.add_argument("--quiet", action="store_true", help="no progress bar")
    pa.set_defaults(run=_data_add_partials)

    r = data.add_parser("reframe", help="draw again, framed whole, the views of built corpora whose sketches were cut "
                                         "at the view's edge (corpora built before session 52)")
    r.add_argument("corpora", nargs="+", help="corpus folders, e.g. data/chair data/chair_lounge")
    r.add_argument("--workers", type=COUNT, default=2)
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(run=_data_reframe)

    w = data.add_parser("add-view", help="add a named view, sketched in some styles, to every shape of built corpora")
    w.add_argument("name", help="the view's name: a shape gets each named view once")
    w.add_argument("corpora", nargs="+", help="corpus folders, e.g. data/airplane")
    w.add_argument("--azimuth", type=float, nargs=2, metavar=("LO", "HI"),
                   help="degrees, 0 = front, 180 = behind (default: the named view's, plan 160 200 (nose up the "
                        "page) and rear 100 260; a new name's the plan view's)")
    w.add_argument("--elevation", type=float, nargs=2, metavar=("LO", "HI"),
                   help="degrees above the horizon (default: the named view's, plan 70 90 and rear 0 45)")
    w.add_argument("--styles", help="comma-separated whole-shape styles (default: outline,freehand)")
    w.add_argument("--workers", type=COUNT, default=2)
    w.add_argument("--quiet", action="store_true", help="no progress bar")
    w.set_defaults(run=_data_add_view)

    v = data.add_parser("preview", help="write contact sheets (shapes x styles, and variety)")
    v.add_argument("--out", default="docs/contact_sheet.png")
    v.add_argument("--per-category", type=COUNT, default=4)
    v.add_argument("--variety", type=NONNEGATIVE, default=12, help="shapes per category on the variety sheet (0: none)")
    v.add_argument("--start", type=NONNEGATIVE, default=0, help="first seed")
    v.add_argument("--categories", default="chair,lamp,airplane")
    v.set_defaults(run=_data_preview)

    i = data.add_parser("import-meshes", help="import a folder of OBJ/PLY/GLB/STL meshes (no part labels)")
    i.add_argument("dir")
    i.add_argument("--out", default="data/imported")
    i.add_argument("--category", default="imported")
    i.add_argument("--views", type=COUNT, default=4)
    i.add_argument("--styles-per-view", type=COUNT, default=2)
    i.set_defaults(run=_data_import)

    decoder_weights = str(WEIGHTS / "shape_decoder")
    train = top.add_parser("train", help="train a network").add_subparsers(dest="network", required=True)
    t = train.add_parser("shape", help="the part-aware shape decoder (resumable)")
    t.add_argument("--config", help="a JSON ShapeTrainConfig (defaults otherwise)")
    t.add_argument("--corpora", help="comma-separated corpus folders")
    t.add_argument("--max-shapes", type=COUNT)
    _training_args(t)
    t.set_defaults(run=_train_shape)

    k = train.add_parser("sketch", help="the sketch network (resumable)")
    k.add_argument("--config", help="a JSON SketchTrainConfig (defaults otherwise)")
    k.add_argument("--latents", help="the shape run's latents (runs/shape/latents)")
    k.add_argument("--corpora", help="comma-separated corpus folders")
    k.add_argument("--categories", help="comma-separated; default every category (multi-class)")
    k.add_argument("--styles", help="comma-separated sketch styles to train on (ablations)")
    _training_args(k)
    k.set_defaults(run=_train_sketch)

    r = train.add_parser("refine", help="the refinement network, on the shape run's latents")
    r.add_argument("--latents")
    _training_args(r, batch=False)
    r.set_defaults(run=_train_refine)

    o = train.add_parser("polish", help="fit the latent table's rows of some categories further, decoder frozen (resumable)")
    o.add_argument("--categories", required=True, help="comma-separated, e.g. lamp")
    o.add_argument("--decoder", default=decoder_weights)
    o.add_argument("--latents", default=str(WEIGHTS / "latents"), help="the table to start from")
    o.add_argument("--out", required=True, help="the polished table (e.g. runs/polish/latents)")
    o.add_argument("--steps", type=COUNT, default=300, help="inversion steps per row")
    o.add_argument("--shapes-at-once", type=COUNT, default=4, help="shapes batched (4 was fastest on the 2 cores)")
    o.add_argument("--threads", type=COUNT, default=2)
    o.add_argument("--quiet", action="store_true", help="no progress bar")
    o.set_defaults(run=_train_polish)

    lat = top.add_parser("latents", help="a latent table").add_subparsers(dest="action", required=True)
    rs = lat.add_parser("reslot", help="permute every row's slots into another slot layout (model/reslot.py)")
    rs.add_argument("latents", help="the table (e.g. weights/latents)")
    rs.add_argument("-o", "--out", required=True, help="the reslotted table (e.g. runs/reslot/latents)")
    rs.add_argument("--corpora", help="comma-separated corpus folders holding some rows' shapes (the rest are generated)")
    rs.add_argument("--layout", choices=LAYOUTS, default="split", help="the layout to move the rows into")
    rs.add_argument("--workers", type=COUNT, default=2, help="processes generating the shapes no corpus holds")
    rs.add_argument("--quiet", action="store_true", help="no progress bar")
    rs.set_defaults(run=_latents_reslot)

    u = train.add_parser("router", help="the category classifier of --model auto, on a multi-class network's latents")
    u.add_argument("--sketch-net", default=str(WEIGHTS / "sketch_net_multi"))
    u.add_argument("--corpora", default="data/chair,data/chair_v,data/chair_lounge,data/lamp,data/airplane",
                   help="comma-separated corpus folders, every category the network knows")
    u.add_argument("--shapes", type=COUNT, default=800, help="random shapes per corpus")
    u.add_argument("--per-shape", type=COUNT, default=3, help="random sketches per shape")
    u.add_argument("--out", default=str(WEIGHTS / "router"))
    u.add_argument("--threads", type=COUNT, default=2)
    u.add_argument("--quiet", action="store_true", help="no progress bar")
    u.set_defaults(run=_train_router)

    evaluate = top.add_parser("eval", help="evaluate a shipped network").add_subparsers(dest="network", required=True)
    e = evaluate.add_parser("shape", help="the shape decoder")
    e.add_argument("--weights", default=decoder_weights)
    e.add_argument("--per-category", type=COUNT, default=50)
    e.add_argument("--heldout", type=NONNEGATIVE, default=100)
    e.add_argument("--invert-steps", type=NONNEGATIVE, default=150)
    e.add_argument("--swaps", type=NONNEGATIVE, default=30)
    e.add_argument("--timings", type=NONNEGATIVE, default=10)
    e.set_defaults(run=_eval_shape)

    es = evaluate.add_parser("sketch", help="the sketch network on held-out shapes, with baselines")
    network_options(es, "multi")
    es.add_argument("--corpora", default="data/chair,data/lamp,data/airplane", help="training corpora (retrieval baseline)")
    es.add_argument("--categories", default="chair,lamp,airplane")
    es.add_argument("--shapes", type=COUNT, default=10, help="held-out shapes per category")
    es.add_argument("--views", type=COUNT, default=2)
    es.add_argument("--points", type=COUNT, default=100_000, help="surface points for CD")
    es.add_argument("--gallery", help="PNG: sketch, output, top-4 nearest training shapes")
    es.add_argument("--first-seed", type=NONNEGATIVE,
                    help="the test shapes' first seed (default: the held-out range; 0: training shapes, to tell "
                         "underfitting from overfitting)")
    seen_from = es.add_mutually_exclusive_group()
    seen_from.add_argument("--plan", dest="view", action="store_const", const="plan",
                           help="sketch each shape from --views plan views instead (from behind and high above, "
                                "outline and freehand: the view `sens data add-view plan` adds)")
    seen_from.add_argument("--rear", dest="view", action="store_const", const="rear",
                           help="sketch each shape from --views rear views instead (azimuth 100 to 260, outline and "
                                "freehand: the view `sens data add-view rear` adds)")
    es.add_argument("--iou-only", action="store_true",
                    help="the network's IoU alone: no CD, EMD, F-score, baselines or novelty (a tenth of the time "
                         "per sketch, to compare two networks on more shapes)")
    es.add_argument("--alter", help="a condition of `sens eval paper` (its table's first column, quoted) that every "
                                    "test sketch goes through first: the same sketches as photos, scans, resized files")
    es.set_defaults(run=_eval_sketch)

    ed = evaluate.add_parser("drawn", help="sketches not made by the generator: is the shape of the drawn category?")
    network_options(ed, "multi")
    ed.add_argument("--folder", default="tests/sketches", help="<category>_*.png sketches")
    ed.add_argument("--gallery", help="PNG: sketch, output, the 4 nearest training shapes")
    ed.set_defaults(run=_eval_drawn)

    ef = evaluate.add_parser("foreign", help="chairs the generator does not make, sketched: IoU and CD against the "
                                             "generator's held-out chairs in the same run")
    network_options(ef, "auto")
    ef.add_argument("--designs", help="some of model/data/foreign.py's designs, comma-separated (default: all)")
    ef.add_argument("--views", type=COUNT, default=3, help="views per shape, drawn as the corpus draws them")
    ef.add_argument("--generated", type=NONNEGATIVE, default=10, help="held-out generated chairs scored alike in the same run")
    ef.add_argument("--wide", type=NONNEGATIVE, default=0, help="held-out chairs of the generator's wider range "
                                                        "(WIDE_SEEDS in shapes/chairs.py) scored alike in the same run")
    ef.add_argument("--varied", type=NONNEGATIVE, default=0, help="held-out chairs of the generator's varied structures "
                                                          "(shapes/chairs_varied.py) scored alike in the same run")
    ef.add_argument("--lounge", type=NONNEGATIVE, default=0, help="held-out lounge and frame chairs of the generator "
                                                          "(shapes/chairs_lounge.py) scored alike in the same run")
    ef.add_argument("--points", type=COUNT, default=20_000, help="surface points for CD")
    ef.add_argument("--styles", default="outline,thin,see_through,freehand")
    ef.add_argument("--gallery", help="PNG: each design's outline sketch, the output, the true shape")
    ef.add_argument("--rear", action="store_true",
                    help="draw every shape from --views rear views instead (azimuth 100 to 260: from behind)")
    ef.set_defaults(run=_eval_foreign)

    ea = evaluate.add_parser("paper", help="the same drawings as photos, scans, in pencil: how far their shapes move")
    network_options(ea, "auto")
    ea.add_argument("--folder", default="tests/sketches", help="the clean drawings (*.png)")
    ea.set_defaults(run=_eval_paper)

    ep = evaluate.add_parser("parts", help="presence scores on partial sketches, refinement of masked parts")
    network_options(ep, "multi")
    ep.add_argument("--categories", default="chair,lamp,airplane")
    ep.add_argument("--shapes", type=COUNT, default=10, help="held-out shapes per category")
    ep.add_argument("--views", type=COUNT, default=3, help="partial sketches per shape")
    ep.add_argument("--trials", type=NONNEGATIVE, default=8, help="random 25 %% masks per shape (0: presence only)")
    ep.add_argument("--invert-steps", type=NONNEGATIVE, default=100)
    ep.add_argument("--window", action="store_true",
                    help="partial sketches in their full sketch's window, as training sees them (default: framed as any input)")
    ep.add_argument("--first-shape", type=NONNEGATIVE, default=0,
                    help="presence on held-out shapes from this one on (default 0; refinement always starts at 0)")
    ep.add_argument("--ceiling", action="store_true",
                    help="also the best per-part presence any network could score: parts whose presence the "
                         "sketch does not show (another subset of as many parts of each label, or one part "
                         "toggled, draws alike) count at the best guess's odds (a few seconds a shape)")
    ep.set_defaults(run=_eval_parts)

    esl = evaluate.add_parser("slots", help="how stable each part slot's meaning is across a corpus's shapes")
    esl.add_argument("--layout", default="split", choices=LAYOUTS, help="the shipped decoder's is split (model/slots.py)")
    esl.add_argument("--slots", type=COUNT, default=16)
    esl.add_argument("--corpora", default="data/chair,data/lamp,data/airplane")
    esl.set_defaults(run=_eval_slots)

    avg = top.add_parser("average", help="the mean, tensor by tensor, of networks of one config")
    avg.add_argument("networks", nargs="+", help="weights paths without the suffix (runs/x/sketch_net)")
    avg.add_argument("-o", "--out", required=True, help="path of the mean network, without the suffix")
    avg.set_defaults(run=_average)

    inv = top.add_parser("invert", help="fit part latents to a mesh (decoder frozen)")
    inv.add_argument("mesh")
    inv.add_argument("-o", "--output", required=True,
                     help="latent.safetensors (and beside it latent.json: the source, the decoder, and the "
                          "centre and scale that took the mesh to the canonical frame)")
    inv.add_argument("--weights", default=decoder_weights)
    inv.add_argument("--steps", type=COUNT, default=300)
    inv.add_argument("--mesh-out", help="also write the decoded mesh (obj, ply, glb, stl), where the input was")
    inv.set_defaults(run=_invert)

    dec = top.add_parser("decode", help="a latent (sens invert's) to a mesh file")
    dec.add_argument("latent", help="latent.safetensors")
    dec.add_argument("-o", "--output", required=True, help="out.obj | .ply | .glb | .stl")
    dec.add_argument("--res", type=GRID, default=129, help="meshing grid (2^k + 1): 65, 129, 257")
    dec.add_argument("--faces", type=int, default=8000, help="decimate to this many faces; 0 keeps them all")
    dec.add_argument("--canonical", action="store_true",
                     help="the shape in the canonical frame (+y up, longest side 1.8), not where the inverted mesh was")
    dec.add_argument("--weights", default=decoder_weights)
    dec.set_defaults(run=_decode)

    inf = top.add_parser("infer", help="sketch image -> part-aware mesh (the offline pipeline)")
    inf.add_argument("sketch", help="an image of dark strokes on a light background, any size")
    inf.add_argument("-o", "--output", required=True, help="out.obj | .ply | .glb | .stl")
    inf.add_argument("--model", default="auto", choices=MODELS,
                     help="auto (default): the multi-class network, then the chair network for a chair")
    inf.add_argument("--res", type=GRID, default=129, help="meshing grid (2^k + 1): 65, 129, 257")
    inf.add_argument("--faces", type=int, default=8000,
                     help="decimate to this many faces (the mesh stays watertight); 0 keeps the full "
                          "marching-cubes mesh")
    inf.add_argument("--refine", help="comma-separated part ids to regenerate from the others")
    inf.add_argument("--preview", help="PNG of the shape, completed parts (presence < 0.01) in orange")
    inf.add_argument("--weights", default=str(WEIGHTS))
    inf.set_defaults(run=_infer)

    smp = top.add_parser("sample", help="decode a random plausible shape")
    smp.add_argument("--category", default="chair")
    smp.add_argument("-o", "--output", required=True, help="out.obj | .ply | .glb | .stl")
    smp.add_argument("--seed", type=NONNEGATIVE, default=0)
    smp.add_argument("--res", type=GRID, default=129)
    smp.add_argument("--weights", default=decoder_weights)
    smp.set_defaults(run=_sample)

    srv = top.add_parser("serve", help="the web app: frontend, WebSocket protocol, exports")
    srv.add_argument("--host", help="default 127.0.0.1 (SENS_HOST); 0.0.0.0 to serve the network")
    srv.add_argument("--port", type=PORT, help="default 8000 (SENS_PORT)")
    srv.add_argument("--model", choices=MODELS, help="sketch network (SENS_MODEL), default auto")
    srv.add_argument("--weights", help="weights folder (SENS_WEIGHTS), default the shipped weights/")
    srv.add_argument("--resolution", type=GRID, help="live meshing grid, 2^k + 1 (SENS_RESOLUTION), default 65")
    srv.add_argument("--faces", type=FACES, help="face budget of a live mesh (SENS_FACES), default 8000")
    srv.add_argument("--threads", type=COUNT, help="torch threads (SENS_THREADS), default the cores less one, at most 4")
    srv.add_argument("--database", help="SQLite file or postgresql:// URL (SENS_DATABASE), default data/sens.db")
    srv.add_argument("--log-json", action="store_true", help="one JSON object a log line (SENS_LOG_FORMAT=json)")
    srv.add_argument("--quiet", action="store_true", help="log warnings only")
    srv.set_defaults(run=_serve)

    topo = top.add_parser("topology", help="the deployment on this machine: nginx, N replicas, PostgreSQL")
    topo.add_argument("action", choices=["up"])
    topo.add_argument("--replicas", type=COUNT, default=2)
    topo.add_argument("--port", type=PORT, default=8080, help="the router's port (default 8080)")
    topo.add_argument("--database", help="a postgresql:// URL (default: a throw-away local cluster)")
    topo.add_argument("--threads", type=COUNT, default=1, help="torch threads per replica")
    topo.set_defaults(run=_topology)

    bench = top.add_parser("bench", help="benchmarks that print their figures").add_subparsers(dest="what", required=True)
    bs = bench.add_parser("serve", help="N simulated users drawing over real WebSockets")
    bs.add_argument("--users", type=COUNT, default=1)
    bs.add_argument("--strokes", type=COUNT, default=12, help="strokes per user")
    bs.add_argument("--think", type=float, default=0.4, help="seconds between a mesh and the next stroke")
    bs.add_argument("--rooms", type=NONNEGATIVE, default=0, help="users share this many rooms (0: each alone)")
    bs.add_argument("--url", help="an already running server's or router's ws:// URL (default: start one)")
    bs.add_argument("--port", type=PORT, default=8765, help="port of the server the benchmark starts")
    bs.set_defaults(run=_bench_serve)
    bi = bench.add_parser("infer", help="sketch -> part latents and sketch -> decimated mesh, in this process")
    bi.add_argument("--model", default="auto", choices=MODELS, help="default auto, as sens serve")
    bi.add_argument("--sketches", type=COUNT, default=4, help="freehand sketches per category, timed stroke by stroke")
    bi.add_argument("--threads", type=COUNT, help="torch threads (default: as sens serve)")
    bi.add_argument("--pause", type=float, default=0.0,
                    help="seconds idle before each timed stroke, as between a user's strokes (default 0)")
    bi.set_defaults(run=_bench_infer)
    bl = bench.add_parser("log", help="what a recording takes: bytes per kind of event, the longest session's restore")
    bl.add_argument("--database", default=os.environ.get("SENS_DATABASE", "data/sens.db"),
                    help="SQLite file or postgresql:// URL (SENS_DATABASE), default data/sens.db")
    bl.set_defaults(run=_bench_log)
    bm = bench.add_parser("mesh", help="coarse-to-fine meshing settings against dense evaluation")
    bm.add_argument("--settings", nargs="+", default=["33:6", "17:6,6,1", "17:3,0"],
                    help="COARSEST:BAND[,BAND...] each: coarse grid and logit band per level from it")
    bm.add_argument("--latents", default="table", choices=["table", "sketch"],
                    help="training latents, or the sketch network's of freehand sketches (as meshed live)")
    bm.add_argument("--shapes", type=COUNT, default=3, help="latents per category")
    bm.add_argument("--res", type=GRID, default=129)
    bm.add_argument("--bfloat16", action="store_true", help="as live meshes on CPUs with bfloat16 units")
    bm.add_argument("--threads", type=COUNT, default=2)
    bm.add_argument("--weights", default=str(WEIGHTS), help="folder of the shipped weights")
    bm.set_defaults(run=_bench_mesh)
    return p


def main(argv: list[str] | None = None) -> int:
    """Runs a command. What goes wrong with its inputs (a missing or broken file, an option a
    network refuses, a folder that cannot be written) ends it with one line and exit status 1;
    SENS_DEBUG=1 shows the traceback instead."""
    args = parser().parse_args(argv)
    try:
        return args.run(args)
    except KeyboardInterrupt:
        print(f"sens {args.command}: interrupted", file=sys.stderr)
        return 130
    except _expected_failures() as exc:
        if os.environ.get("SENS_DEBUG"):
            raise
        command = " ".join(filter(None, ["sens", args.command, getattr(args, "action", None),
                                         getattr(args, "network", None), getattr(args, "what", None)]))
        print(f"{command}: {f'missing entry {exc}' if isinstance(exc, KeyError) else exc}", file=sys.stderr)
        return 1


def _expected_failures() -> tuple[type[BaseException], ...]:
    import sqlite3

    import cv2
    from safetensors import SafetensorError

    return ValueError, OSError, KeyError, sqlite3.Error, cv2.error, SafetensorError, MemoryError


if __name__ == "__main__":
    sys.exit(main())
