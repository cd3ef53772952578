"""Corpus build: deterministic, resumable, compact, readable; mesh import; the CLI."""
import json

import numpy as np
import pytest
import trimesh

from backend.cli import main
from model.data import sketch as S
from model.data.build import (AddedView, CorpusConfig, add_partials, add_style, add_view, build_corpus, build_shape, cut_views, decode_sketches,
                              encode_png, framed_render, parts_in_sight, read_manifest, reframe, save_entry, sketch_arrays,
                              view_cameras)
from model.data.import_meshes import import_meshes
from model.data.render import Camera
from model.data.shapes import generate
from model.data.surface import shape_mesh

SMALL = dict(views=2, styles_per_view=len(S.STYLES), uniform_samples=512, near_samples=1024, surface_samples=512)


def test_build_shape_is_deterministic_and_compact():
    config = CorpusConfig(counts={"chair": 1}, **SMALL)
    (e1, a1), (e2, a2) = build_shape("chair", 11, config), build_shape("chair", 11, config)
    assert e1 == e2
    assert a1.keys() == a2.keys()
    for key in a1:
        np.testing.assert_array_equal(a1[key], a2[key])
    assert a1["uniform_points"].dtype == np.float16 and a1["surface_part"].dtype == np.uint8
    styles = {s["style"] for s in e1["sketches"]}
    assert styles == set(S.STYLES)
    n_parts = len(e1["labels"])
    for s in e1["sketches"]:
        present = set(s["present"])
        assert present <= set(range(n_parts)) and present
        assert (len(present) < n_parts) == (s["style"] == "partial")


def test_samples_agree_with_the_shape():
    config = CorpusConfig(counts={"chair": 1}, **SMALL)
    entry, arrays = build_shape("chair", 4, config)
    shape = generate("chair", 4)
    pts = arrays["near_points"].astype(np.float32)
    sdf = shape.sdf(pts)
    stored = arrays["near_sdf"].astype(np.float32)
    assert np.mean(np.sign(sdf) == np.sign(stored)) > 0.995   # float16 rounding flips only a hair's breadth
    assert np.abs(shape.sdf(arrays["surface_points"].astype(np.float32))).max() < 0.02  # on the surface
    normals = arrays["surface_normals"].astype(np.float32)
    assert np.allclose(np.linalg.norm(normals, axis=1), 1, atol=0.01)
    # the uniform samples hold both inside and outside points
    inside = (arrays["uniform_sdf"] < 0).mean()
    assert 0.001 < inside < 0.5
    # every part owns some surface samples (part labels cover the surface)
    assert set(np.unique(arrays["surface_part"])) == set(range(len(entry["labels"])))


def test_views_include_the_views_people_draw_from(tmp_path):
    rng = np.random.default_rng(0)
    cams = np.array([[c.azimuth, c.elevation] for _ in range(500) for c in view_cameras(CorpusConfig(), rng)])
    low = cams[:, 1] < 8
    for azimuth in (0, 90, -90):  # front and sides, near the horizon: several % each, not one in 200
        assert np.mean(low & (np.abs(cams[:, 0] - azimuth) < 5)) > 0.02, azimuth
    assert cams[:, 0].min() >= -90 and cams[:, 0].max() <= 90 and cams[:, 1].max() <= 45
    sectors = view_cameras(CorpusConfig(canonical=0.0), rng)  # spread over the range, one per sector
    assert [int((c.azimuth + 90) // 45) for c in sectors] == [0, 1, 2, 3]
    old = CorpusConfig(counts={"chair": 1}).__dict__ | {"version": 3}
    del old["canonical"]
    (tmp_path / "corpus.json").write_text(json.dumps(old))
    assert CorpusConfig.load(tmp_path / "corpus.json").canonical == 0.0  # a version 3 corpus had none


def test_corpus_build_resumes_and_skips_done_shapes(tmp_path):
    config = CorpusConfig(counts={"chair": 2, "lamp": 1}, **SMALL)
    first = build_corpus(tmp_path, config, workers=1, progress=False)
    assert first["shapes"] == 3 and first["sketches"] > 0
    with open(tmp_path / "manifest.jsonl", "a") as f:
        f.write('{"id": "torn')  # an interrupted write
    config.counts = {"chair": 3, "lamp": 1}
    with pytest.raises(ValueError, match="another config"):
        build_corpus(tmp_path, config, workers=1, progress=False)
    (tmp_path / "corpus.json").unlink()
    second = build_corpus(tmp_path, config, workers=1, progress=False)
    assert second["shapes"] == 1 and second["skipped"] == 3
    entries = read_manifest(tmp_path)
    assert sorted(e["id"] for e in entries) == ["chair_000000", "chair_000001", "chair_000002", "lamp_000000"]
    data = np.load(tmp_path / "shapes" / "chair_000002.npz")
    images = decode_sketches(data)
    assert len(images) == len(entries[-1]["sketches"]) and images[0].shape == (256, 256)


def test_a_later_style_is_added_once_to_every_shape_and_survives_an_interruption(tmp_path):
    config = CorpusConfig(counts={"chair": 2, "lamp": 1}, **SMALL)
    build_corpus(tmp_path, config, workers=1, progress=False)
    before = {e["id"]: e for e in read_manifest(tmp_path)}
    with pytest.raises(ValueError, match="unknown added style"):
        add_style(tmp_path, "outline", workers=1, progress=False)
    assert add_style(tmp_path, "see_through", workers=1, progress=False)["sketches"] == 3
    for entry in read_manifest(tmp_path):
        old = before[entry["id"]]["sketches"]
        assert entry["sketches"][:-1] == old and entry["sketches"][-1]["style"] == "see_through"
        images = decode_sketches(np.load(tmp_path / "shapes" / f"{entry['id']}.npz"))
        assert len(images) == len(old) + 1 and (images[-1] < 128).any()   # the new sketch has ink
    after = (tmp_path / "manifest.jsonl").read_text()
    assert add_style(tmp_path, "see_through", workers=1, progress=False)["shapes"] == 0   # nothing left to add
    # interrupted after the files got their sketch but before the manifest did: the entries come
    # back as they were, without drawing again
    (tmp_path / "manifest.jsonl").write_text("".join(json.dumps(e) + "\n" for e in before.values()))
    assert add_style(tmp_path, "see_through", workers=1, progress=False)["shapes"] == 0
    assert (tmp_path / "manifest.jsonl").read_text() == after


def test_an_added_view_is_added_once_and_an_interrupted_shape_is_drawn_again_the_same(tmp_path):
    build_corpus(tmp_path, CorpusConfig(counts={"airplane": 2}, **SMALL), workers=1, progress=False)
    before = {e["id"]: e for e in read_manifest(tmp_path)}
    with pytest.raises(ValueError, match="whole-shape styles"):
        AddedView("plan", (160, 200), (70, 90), ("partial",))
    plan = AddedView("plan", (170, 190), (80, 90))
    stats = add_view(tmp_path, plan, workers=1, progress=False)
    assert (stats["shapes"], stats["sketches"]) == (2, 4)
    after = (tmp_path / "manifest.jsonl").read_text()
    files = {i: (tmp_path / "shapes" / f"{i}.npz").read_bytes() for i in before}
    for entry in read_manifest(tmp_path):
        old = before[entry["id"]]
        view = len(old["views"])
        assert entry["added_views"] == {"plan": view} and entry["views"][:view] == old["views"]
        assert 80 <= entry["views"][view]["elevation"] <= 90
        assert entry["sketches"][:len(old["sketches"])] == old["sketches"]
        assert [(s["view"], s["style"]) for s in entry["sketches"][len(old["sketches"]):]] == [(view, "outline"), (view, "freehand")]
        images = decode_sketches(np.load(tmp_path / "shapes" / f"{entry['id']}.npz"))
        assert len(images) == len(entry["sketches"]) and all((im < 128).any() for im in images[-2:])
    assert add_view(tmp_path, plan, workers=1, progress=False)["shapes"] == 0   # each name once
    # interrupted after the files got their sketches but before the manifest did: each file is
    # cut back to its entry and drawn again, to the same bytes
    (tmp_path / "manifest.jsonl").write_text("".join(json.dumps(e) + "\n" for e in before.values()))
    assert add_view(tmp_path, plan, workers=1, progress=False)["sketches"] == 4
    assert (tmp_path / "manifest.jsonl").read_text() == after
    assert all((tmp_path / "shapes" / f"{i}.npz").read_bytes() == files[i] for i in before)


def test_partial_sketches_are_added_to_each_own_view_once_and_an_interrupted_shape_is_drawn_again_the_same(tmp_path):
    build_corpus(tmp_path, CorpusConfig(counts={"chair": 2}, **SMALL), workers=1, progress=False)
    add_view(tmp_path, AddedView("rear", (100, 260), (0, 45)), workers=1, progress=False)   # not drawn in partially
    before = {e["id"]: e for e in read_manifest(tmp_path)}
    with pytest.raises(ValueError, match="at least one"):
        add_partials(tmp_path, 0, workers=1, progress=False)
    stats = add_partials(tmp_path, 3, workers=1, progress=False)
    assert stats["shapes"] == 2 and stats["sketches"] == 2 * SMALL["views"] * 3   # every own view draws some part
    after = (tmp_path / "manifest.jsonl").read_text()
    files = {i: (tmp_path / "shapes" / f"{i}.npz").read_bytes() for i in before}
    for entry in read_manifest(tmp_path):
        old = before[entry["id"]]["sketches"]
        new = entry["sketches"][len(old):]
        assert entry["sketches"][:len(old)] == old and entry["added_partials"] == 3
        assert sorted(s["view"] for s in new) == [0, 0, 0, 1, 1, 1]            # the rear view (2) gets none
        parts = len(entry["labels"])
        assert all(s["style"] == "partial" and 0 < len(s["present"]) < parts for s in new)
        assert len({tuple(s["present"]) for s in new}) > 1                      # each its own subset
        images = decode_sketches(np.load(tmp_path / "shapes" / f"{entry['id']}.npz"))
        assert len(images) == len(entry["sketches"]) and all((im < 128).any() for im in images[len(old):])
    assert add_partials(tmp_path, 3, workers=1, progress=False)["shapes"] == 0   # once
    # interrupted after the files got their sketches but before the manifest did: each file is
    # cut back to its entry and drawn again, to the same bytes
    (tmp_path / "manifest.jsonl").write_text("".join(json.dumps(e) + "\n" for e in before.values()))
    assert add_partials(tmp_path, 3, workers=1, progress=False)["sketches"] == stats["sketches"]
    assert (tmp_path / "manifest.jsonl").read_text() == after
    assert all((tmp_path / "shapes" / f"{i}.npz").read_bytes() == files[i] for i in before)
    with pytest.raises(SystemExit, match="add-partials"):
        main(["data", "add-partials", str(tmp_path / "missing"), "--quiet"])


def test_one_part_out_sketches_each_lack_a_different_part_in_sight_beside_the_random_ones(tmp_path):
    """`sens data add-partials --one-out`: in each own view, sketches of the shape less one part
    the view shows (a lone leg, the case presence misses most), a different part each; added
    once, beside the random subsets."""
    build_corpus(tmp_path, CorpusConfig(counts={"chair": 2}, **SMALL), workers=1, progress=False)
    add_partials(tmp_path, 1, workers=1, progress=False)
    before = {e["id"]: e for e in read_manifest(tmp_path)}
    assert main(["data", "add-partials", str(tmp_path), "--one-out", "--per-view", "3", "--workers", "1",
                 "--quiet"]) == 0
    config = CorpusConfig.load(tmp_path / "corpus.json")
    for entry in read_manifest(tmp_path):
        old = before[entry["id"]]["sketches"]
        new = entry["sketches"][len(old):]
        parts = len(entry["labels"])
        assert entry["added_one_out"] == 3 and entry["added_partials"] == 1
        assert len(new) == 3 * SMALL["views"] and all(len(s["present"]) == parts - 1 for s in new)
        mesh = shape_mesh(generate("chair", entry["seed"]), config.mesh_resolution, config.mesh_faces)
        images = decode_sketches(np.load(tmp_path / "shapes" / f"{entry['id']}.npz"))[len(old):]
        for view in range(SMALL["views"]):
            framed = framed_render(mesh, Camera(**entry["views"][view]), config.render_size)
            sight = parts_in_sight(framed, parts)
            left = [(set(range(parts)) - set(s["present"])).pop() for s in new if s["view"] == view]
            assert len(set(left)) == 3 and all(sight[p] for p in left)
            inks = [im < 128 for im, s in zip(images, new) if s["view"] == view]
            assert all(ink.any() for ink in inks) and not (inks[0] == inks[1]).all()
    assert add_partials(tmp_path, 3, workers=1, progress=False, one_out=True)["shapes"] == 0   # once


def test_the_cli_adds_a_named_view_with_its_own_ranges(tmp_path):
    """`sens data add-view rear` draws the chair from behind (the corpus's views turn from -90 to
    90 degrees and stay in front), unless --azimuth says otherwise."""
    build_corpus(tmp_path, CorpusConfig(counts={"chair": 2}, **SMALL), workers=1, progress=False)
    assert main(["data", "add-view", "rear", str(tmp_path), "--workers", "1", "--quiet"]) == 0
    assert main(["data", "add-view", "side", str(tmp_path), "--azimuth", "85", "95", "--elevation", "0", "5",
                 "--styles", "outline", "--workers", "1", "--quiet"]) == 0
    for entry in read_manifest(tmp_path):
        rear, side = (entry["views"][entry["added_views"][name]] for name in ("rear", "side"))
        assert 100 <= rear["azimuth"] <= 260 and 0 <= rear["elevation"] <= 45
        assert Camera(**rear).eye[2] < 0 < min(Camera(**v).eye[2] for v in entry["views"][:SMALL["views"]]) + 1e-6
        assert 85 <= side["azimuth"] <= 95 and 0 <= side["elevation"] <= 5
        assert [s["style"] for s in entry["sketches"] if s["view"] == entry["added_views"]["side"]] == ["outline"]


def test_reframe_draws_a_cut_view_again_whole_and_leaves_every_other_sketch_as_it_was(tmp_path):
    build_corpus(tmp_path, CorpusConfig(counts={"chair": 2}, **SMALL), workers=1, progress=False)
    entries = read_manifest(tmp_path)
    built = {e["id"]: np.load(tmp_path / "shapes" / f"{e['id']}.npz") for e in entries}
    assert not any(cut_views(e, built[e["id"]]) for e in entries)
    # the first chair's view 0 as a corpus built before session 52 may hold it: every sketch of
    # the view slid off the image's left edge
    first = entries[0]
    images = decode_sketches(built[first["id"]])
    old = [np.concatenate([im[:, 80:], np.full((256, 80), 255, np.uint8)], 1) if s["view"] == 0 else im
           for s, im in zip(first["sketches"], images)]
    save_entry(tmp_path, first, {**built[first["id"]], **sketch_arrays([encode_png(im) for im in old])})
    assert cut_views(first, np.load(tmp_path / "shapes" / f"{first['id']}.npz")) == {0}
    second = (tmp_path / "shapes" / f"{entries[1]['id']}.npz").read_bytes()

    stats = reframe(tmp_path, workers=1, progress=False)
    in_view = [k for k, s in enumerate(first["sketches"]) if s["view"] == 0]
    assert (stats["checked"], stats["shapes"], stats["sketches"]) == (2, 1, len(in_view))
    after = read_manifest(tmp_path)
    assert all(e.pop("framed_whole") for e in after) and after == entries   # same views, styles and parts
    arrays = np.load(tmp_path / "shapes" / f"{first['id']}.npz")
    assert not cut_views(first, arrays)
    assert all(np.array_equal(arrays[k], built[first["id"]][k]) for k in arrays.files if not k.startswith("sketch"))
    for k, (s, image) in enumerate(zip(first["sketches"], decode_sketches(arrays))):
        if s["view"] != 0 or s["style"] == "shaded":   # the other views as they were; shading draws no random numbers
            assert np.array_equal(image, images[k]), (k, s)
        else:
            assert (image < 200).any() and not np.array_equal(image, old[k])
    assert (tmp_path / "shapes" / f"{entries[1]['id']}.npz").read_bytes() == second   # nothing cut, not rewritten
    assert reframe(tmp_path, workers=1, progress=False)["checked"] == 0   # each shape is looked at once


def test_cli_build_prints_throughput(tmp_path, capsys):
    assert main(["data", "build", "--config", "quick", "--categories", "airplane", "--count", "1",
                 "--out", str(tmp_path), "--workers", "1", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "sketch images per second" in out
    assert json.loads((tmp_path / "corpus.json").read_text())["counts"] == {"airplane": 1}


def test_cli_add_style_rejects_an_unknown_style_and_a_folder_without_a_corpus(tmp_path):
    with pytest.raises(SystemExit, match="unknown added style 'outline'"):
        main(["data", "add-style", "outline", str(tmp_path), "--quiet"])
    with pytest.raises(SystemExit, match="corpus.json"):
        main(["data", "add-style", "see_through", str(tmp_path), "--quiet"])
    with pytest.raises(SystemExit, match="reframe: .*corpus.json"):
        main(["data", "reframe", str(tmp_path), "--quiet"])


def test_import_meshes_skips_broken_files(tmp_path):
    src = tmp_path / "meshes"
    src.mkdir()
    box = trimesh.creation.box(extents=(2.0, 1.0, 0.5))
    box.apply_translation((5, 5, 5))
    box.export(src / "box.obj")
    trimesh.creation.capsule(height=1.0, radius=0.3).export(src / "capsule.ply")
    (src / "broken.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 9\nthis is not a mesh\n")
    bowl = trimesh.creation.icosphere(subdivisions=2)
    bowl.update_faces(bowl.triangles_center[:, 1] < 0.2)  # an open bowl: no inside
    bowl.export(src / "open.stl")
    (src / "notes.txt").write_text("ignored")
    logged = []
    config = CorpusConfig(counts={}, **SMALL)
    report = import_meshes(src, tmp_path / "out", config, log=logged.append)
    assert sorted(report.imported) == ["imported_box", "imported_capsule"]
    assert set(report.skipped) == {"broken.obj", "open.stl"}
    assert "watertight" in report.skipped["open.stl"] or "triangles" in report.skipped["open.stl"]
    assert len(logged) == 2
    data = np.load(tmp_path / "out" / "shapes" / "imported_box.npz")
    pts = data["uniform_points"].astype(np.float32)
    # the box is normalized to the canonical frame: longest side 1.8, centred
    inside = (np.abs(pts) < [0.9, 0.45, 0.225]).all(1)
    assert np.mean((data["uniform_sdf"] < 0) == inside) > 0.99
    surface = data["surface_points"].astype(np.float32)
    np.testing.assert_allclose(surface.max(0), [0.9, 0.45, 0.225], atol=0.01)
    entry = read_manifest(tmp_path / "out")[0]
    assert entry["labels"] == ["unlabelled"] and entry["sketches"]
    # importing again changes nothing
    again = import_meshes(src, tmp_path / "out", config, log=logged.append)
    assert again.imported == []


def test_preview_of_the_varied_chairs_fills_up_with_the_seeds_of_the_families_it_has(tmp_path, capsys):
    import cv2

    from model.data.preview import TILE, _seeds

    seeds = _seeds("chair", 6, 200_000)   # the varied range draws none of the classic families but two
    assert len(seeds) == len(set(seeds)) == 6 and all(200_000 <= s < 200_040 for s in seeds)
    assert main(["data", "preview", "--out", str(tmp_path / "sheet.png"), "--categories", "chair",
                 "--per-category", "1", "--variety", "2", "--start", "200000"]) == 0
    assert "sheet_variety.png" in capsys.readouterr().out
    assert cv2.imread(str(tmp_path / "sheet_variety.png")).shape[:2] == (TILE, 12 * TILE)
    with pytest.raises(SystemExit, match="unknown category 'sofa'"):
        main(["data", "preview", "--out", str(tmp_path / "x.png"), "--categories", "chair,sofa"])
