"""The `sens` command. It sits at the top of the stack, so it may reach `model` and `backend`;
each subcommand imports what it needs when it runs, keeping `sens --help` instant.

    sens data build         build (or resume) the sketch/shape corpus
    sens data preview       contact sheets of shapes and sketch styles
    sens data import-meshes a folder of real meshes into the corpus format
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _data_build(args) -> int:
    from model.data.build import PAPER_COUNTS, CorpusConfig, build_corpus
    from model.data.shapes import CATEGORIES

    config = CorpusConfig.quick() if args.config == "quick" else (
        CorpusConfig() if args.config == "default" else CorpusConfig.load(Path(args.config)))
    if args.categories:
        wanted = args.categories.split(",")
        unknown = sorted(set(wanted) - set(CATEGORIES))
        if unknown:
            raise SystemExit(f"sens data build: unknown categories {unknown}; expected some of {list(CATEGORIES)}")
        config.counts = {c: config.counts.get(c, PAPER_COUNTS[c]) for c in wanted}
    if args.count is not None:
        config.counts = {c: args.count for c in config.counts}
    for name in ("views", "styles_per_view", "first_seed"):
        if getattr(args, name) is not None:
            setattr(config, name, getattr(args, name))
    stats = build_corpus(Path(args.out), config, workers=args.workers, progress=not args.quiet)
    print(f"built {stats['shapes']} shapes ({stats['skipped']} already there), {stats['sketches']} sketches "
          f"in {stats['seconds']:.1f} s: {stats['sketches_per_second']:.1f} sketch images per second "
          f"at {config.render_size}x{config.render_size} on {args.workers} workers")
    return 0


def _data_preview(args) -> int:
    from model.data.preview import write_preview

    for path in write_preview(Path(args.out), args.per_category, args.start, args.variety):
        print(f"wrote {path}")
    return 0


def _data_import(args) -> int:
    from model.data.build import CorpusConfig
    from model.data.import_meshes import import_meshes

    config = CorpusConfig(counts={}, views=args.views, styles_per_view=args.styles_per_view)
    report = import_meshes(Path(args.dir), Path(args.out), config, category=args.category)
    print(json.dumps({"imported": len(report.imported), "skipped": report.skipped}, indent=1))
    return 0 if report.imported or not report.skipped else 1


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sens", description="SENS studio: sketch-based part-aware 3D modelling")
    top = p.add_subparsers(dest="command", required=True)

    data = top.add_parser("data", help="the training corpus").add_subparsers(dest="action", required=True)
    b = data.add_parser("build", help="build or resume the corpus (parallel, deterministic)")
    b.add_argument("--config", default="default", help="default | quick | path to a corpus.json")
    b.add_argument("--out", default="data/corpus")
    b.add_argument("--categories", help="comma-separated subset, e.g. chair,lamp")
    b.add_argument("--count", type=int, help="shapes per category (overrides the config)")
    b.add_argument("--views", type=int)
    b.add_argument("--styles-per-view", type=int)
    b.add_argument("--first-seed", type=int)
    b.add_argument("--workers", type=int, default=2)
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b.set_defaults(run=_data_build)

    v = data.add_parser("preview", help="write contact sheets (shapes x styles, and variety)")
    v.add_argument("--out", default="docs/contact_sheet.png")
    v.add_argument("--per-category", type=int, default=4)
    v.add_argument("--variety", type=int, default=12, help="shapes per category on the variety sheet (0: none)")
    v.add_argument("--start", type=int, default=0, help="first seed")
    v.set_defaults(run=_data_preview)

    i = data.add_parser("import-meshes", help="import a folder of OBJ/PLY/GLB/STL meshes (no part labels)")
    i.add_argument("dir")
    i.add_argument("--out", default="data/imported")
    i.add_argument("--category", default="imported")
    i.add_argument("--views", type=int, default=4)
    i.add_argument("--styles-per-view", type=int, default=2)
    i.set_defaults(run=_data_import)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
