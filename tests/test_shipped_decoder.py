"""The shipped shape decoder (weights/shape_decoder.*) decodes real shapes, and the
operations the app relies on behave."""
import json
import time

import numpy as np
import pytest
import torch
import trimesh

from backend.cli import main
from model.data.build import shape_seed
from model.data.shapes import generate
from model.data.surface import BOX
from model.eval_shape import iou, voxel_centres
from model.polish import shape_samples
from model.shape_space import WEIGHTS, ShapeSpace
from model.weights import load_weights, save_weights


@pytest.fixture(scope="module")
def space():
    return ShapeSpace.load()


def test_shipped_weights_are_small_float16(space):
    from safetensors import safe_open

    from model.shape_space import WEIGHTS

    with safe_open(str(WEIGHTS / "shape_decoder.safetensors"), "pt") as f:
        assert all(f.get_tensor(k).dtype == torch.float16 for k in f.keys())
    assert (WEIGHTS / "shape_decoder.safetensors").stat().st_size < 16 * 2 ** 20
    assert space.latents is not None and set(space.latents.categories) == {"chair", "lamp", "airplane"}


def test_training_latents_decode_to_labelled_meshes(space):
    for category in ("chair", "lamp", "airplane"):
        z = space.latents.of(category)[0]
        mesh = space.mesh(z, res=65)
        assert len(mesh.faces) > 200, category   # the first airplane is a slim one: 440 faces at 65^3
        assert np.abs(mesh.vertices).max() <= BOX
        extent = mesh.vertices.max(0) - mesh.vertices.min(0)
        # most of the shape, whose longest side is 1.8 (at 65^3 a wing thinner than the grid
        # step loses its tips: that airplane spans 1.53 here, 1.82 at 129^3)
        assert 1.4 < extent.max() < 2.0, category
        assert mesh.face_part.min() >= 0 and mesh.face_part.max() < space.config.parts
        assert len(np.unique(mesh.face_part)) >= 4, category   # several parts show


def test_the_bfloat16_mesher_keeps_the_float32_field(space):
    from model.meshing import LIVE_BAND, LIVE_COARSEST, LatentMesher

    z = space.latents.of("chair")[0]
    fast = LatentMesher(space.decoder, bfloat16=True, band=LIVE_BAND, coarsest=LIVE_COARSEST)
    assert all(p.dtype == torch.float32 for p in space.decoder.parameters())   # a copy went to bfloat16
    points = np.random.default_rng(0).uniform(-0.9, 0.9, (20000, 3)).astype(np.float32)
    exact, rough = space.exact_mesher.occupancy(z, points), fast.occupancy(z, points)
    near = np.abs(exact) < 8
    assert near.sum() > 1000 and np.abs(rough - exact)[near].max() < 0.5
    assert ((rough > 0) != (exact > 0)).mean() < 2e-3
    mesh = fast.mesh(z, 65)
    assert 0 < len(mesh.faces) <= 8000 and mesh.face_part.min() >= 0


def test_an_export_mesh_in_bfloat16_lies_on_the_float32_surface(space):
    """Exports mesh in bfloat16 where the CPU has bfloat16 units; the surface moves by a
    small fraction of the grid's step, and the mesh stays watertight."""
    from model.eval_shape import mesh_chamfer
    from model.hardware import bfloat16_is_fast
    from model.meshing import LatentMesher
    from model.watertight import is_closed

    fast = space.mesher if bfloat16_is_fast() else LatentMesher(space.decoder, bfloat16=True)
    assert fast.network is not fast.decoder and space.exact_mesher.network is space.decoder
    for z in (space.latents.of("chair")[0], space.latents.of("lamp")[0]):
        exact, rough = space.exact_mesher.mesh(z, 65, max_faces=None), fast.mesh(z, 65, max_faces=None)
        assert abs(len(rough.faces) - len(exact.faces)) < 0.02 * len(exact.faces)
        # two samplings of one such mesh differ by about 1e-4 at 20k points; a 65^3 step is 0.031
        assert mesh_chamfer(rough, exact, 20_000) < 2e-4
        assert is_closed(fast.mesh(z, 65, max_faces=2000).faces)


def test_a_mesh_says_where_its_time_went(space):
    from model.meshing import MESH_STAGES

    z = space.latents.of("chair")[0]
    started = time.perf_counter()
    mesh = space.mesher.mesh(z, 65, max_faces=2000)
    took = time.perf_counter() - started
    stages = space.mesher.stages
    assert len(mesh.faces) and set(stages) == set(MESH_STAGES)
    assert all(seconds > 0 for seconds in stages.values())
    # the network runs inside the field and the part labels; the stages but the network add up
    assert stages["network"] < stages["field"] + stages["part labels"]
    assert sum(v for k, v in stages.items() if k != "network") <= took
    space.mesher.mesh(z, 65, max_faces=None, dense=True)   # no decimation, every node asked
    assert space.mesher.stages["decimation"] < stages["decimation"] and space.mesher.stages["field"] > stages["field"]


def test_leaving_parts_out_removes_their_surface(space):
    z = space.latents.of("chair")[5]
    whole = space.mesh(z, res=65, max_faces=None)
    present = np.ones(space.config.parts, bool)
    gone = np.bincount(whole.face_part, minlength=space.config.parts).argmax()
    present[gone] = False
    partial = space.mesh(z, res=65, max_faces=None, present=present)
    assert len(partial.faces) > 0 and gone not in set(partial.face_part)
    # the shape is a union of part fields: without one, it is a subset of the whole
    grid = np.random.default_rng(0).uniform(-BOX, BOX, (50_000, 3)).astype(np.float32)
    a, b = space.occupancy(z, grid) > 0, space.occupancy(z, grid, present=present) > 0
    assert not (b & ~a).any() and b.sum() < a.sum()
    with pytest.raises(ValueError, match="no part"):
        space.mesh(z, present=np.zeros(space.config.parts, bool))


def test_latent_operations(space):
    a, b = space.latents.of("chair")[0], space.latents.of("chair")[1]
    mixed = space.replace_parts(a, b, [2, 3])
    assert torch.equal(mixed[2:4], b[2:4]) and torch.equal(mixed[:2], a[:2]) and torch.equal(mixed[4:], a[4:])
    with pytest.raises(ValueError, match="part ids"):
        space.replace_parts(a, b, [space.config.parts])
    torch.testing.assert_close(space.interpolate(a, b, 0.0), a)
    torch.testing.assert_close(space.interpolate(a, b, 1.0), b)
    z = space.sample("airplane", np.random.default_rng(0))
    assert torch.isfinite(z).all() and len(space.mesh(z, res=65).faces) > 200
    with pytest.raises(ValueError, match="category"):
        space.sample("table", np.random.default_rng(0))


def test_cli_invert_decode_and_sample(tmp_path, capsys):
    box = trimesh.creation.box(extents=(10.0, 6.0, 8.0))   # centimetres, say, away from the origin
    box.apply_translation((30.0, 5.0, -20.0))
    box.export(tmp_path / "box.obj")
    assert main(["invert", str(tmp_path / "box.obj"), "-o", str(tmp_path / "z.safetensors"), "--steps", "40",
                 "--mesh-out", str(tmp_path / "box_fit.ply")]) == 0
    tensors, meta = load_weights(tmp_path / "z")
    assert tensors["latent"].shape == (16, 128) and meta["source"].endswith("box.obj")
    assert meta["centre"] == pytest.approx([30.0, 5.0, -20.0]) and meta["scale"] == pytest.approx(0.18)

    def near_the_box(path):   # the fit lies where the box was, at its size
        lo, hi = trimesh.load(path, force="mesh").bounds
        return np.allclose(lo, box.bounds[0], atol=1.5) and np.allclose(hi, box.bounds[1], atol=1.5)

    assert near_the_box(tmp_path / "box_fit.ply")
    assert main(["decode", str(tmp_path / "z.safetensors"), "-o", str(tmp_path / "decoded.stl"), "--res", "65"]) == 0
    assert near_the_box(tmp_path / "decoded.stl")
    assert main(["decode", str(tmp_path / "z.safetensors"), "-o", str(tmp_path / "canonical.obj"), "--res", "65",
                 "--canonical"]) == 0
    lo, hi = trimesh.load(tmp_path / "canonical.obj", force="mesh").bounds
    assert np.abs(np.concatenate([lo, hi])).max() < 1.0 and (hi - lo).max() == pytest.approx(1.8, abs=0.15)
    with pytest.raises(SystemExit, match="not a latent of this decoder"):
        main(["decode", str(WEIGHTS / "router.safetensors"), "-o", str(tmp_path / "x.obj")])
    meta["scale"] = 0
    (tmp_path / "z.json").write_text(json.dumps(meta))
    with pytest.raises(SystemExit, match="z.json: its centre and scale do not place a shape"):
        main(["decode", str(tmp_path / "z.safetensors"), "-o", str(tmp_path / "x.obj")])
    (tmp_path / "z.json").unlink()   # a latent alone decodes in the canonical frame
    assert main(["decode", str(tmp_path / "z.safetensors"), "-o", str(tmp_path / "alone.obj"), "--res", "65"]) == 0
    lo, hi = trimesh.load(tmp_path / "alone.obj", force="mesh").bounds
    assert np.abs(np.concatenate([lo, hi])).max() < 1.0
    assert main(["sample", "--category", "chair", "-o", str(tmp_path / "chair.obj"), "--res", "65"]) == 0
    assert len(trimesh.load(tmp_path / "chair.obj", force="mesh").faces) > 100
    (tmp_path / "bad.obj").write_text("garbage")
    with pytest.raises(SystemExit, match="bad.obj"):
        main(["invert", str(tmp_path / "bad.obj"), "-o", str(tmp_path / "x.safetensors")])


def test_shapes_fitted_together_are_fitted_as_each_alone(space):
    rows = [i for i, c in enumerate(space.latents.categories) if c == "lamp"][:2]
    samples = [shape_samples("lamp", space.latents.ids[i], i) for i in rows]
    points, inside = np.stack([p for p, _ in samples]), np.stack([y for _, y in samples])
    start = space.latents.z[rows]
    together = space.fit(start, points, inside, steps=5)
    for k in range(2):
        alone = space.fit(start[k:k + 1], points[k:k + 1], inside[k:k + 1], steps=5)[0]
        assert torch.allclose(together[k], alone, atol=1e-4)
    assert not torch.allclose(together, start)


def test_polish_fits_the_chosen_rows_closer_keeps_the_rest_and_resumes(tmp_path):
    tensors, meta = load_weights(WEIGHTS / "latents")
    lamps = [i for i, c in enumerate(meta["categories"]) if c == "lamp"][:2]
    rows = lamps + [0]   # and a chair, which stays as it is
    ids, categories = [meta["ids"][i] for i in rows], [meta["categories"][i] for i in rows]
    table = {k: v[rows] for k, v in tensors.items()}
    # the lamps' rows shaken off their shapes, so that polishing has something to win back
    table["latents"][:2] += 0.1 * torch.randn(table["latents"][:2].shape, generator=torch.Generator().manual_seed(0))
    save_weights(table, {"ids": ids, "categories": categories}, tmp_path / "table")
    polish = ["train", "polish", "--categories", "lamp", "--latents", str(tmp_path / "table"), "--steps", "40",
              "--shapes-at-once", "1", "--threads", "1", "--quiet", "--out", str(tmp_path / "polished")]
    assert main(polish) == 0
    before, _ = load_weights(tmp_path / "table")
    after, after_meta = load_weights(tmp_path / "polished")
    assert after_meta["ids"] == ids and after_meta["categories"] == categories
    assert torch.equal(after["latents"][2], before["latents"][2]) and torch.equal(after["slot_part"], before["slot_part"])
    space = ShapeSpace.load(latents=tmp_path / "polished")
    grid = voxel_centres(48)
    for k, row_id in enumerate(ids[:2]):
        exact = generate("lamp", shape_seed(row_id)).sdf(grid) < 0
        gain = iou(space.occupancy(after["latents"][k], grid) > 0, exact) - iou(space.occupancy(before["latents"][k], grid) > 0, exact)
        assert gain > 0.02, gain
    (tmp_path / "polished.safetensors").unlink()
    assert main(polish) == 0   # every row is in the checkpoint: the same table again, nothing refitted
    assert torch.equal(load_weights(tmp_path / "polished")[0]["latents"], after["latents"])
    with pytest.raises(SystemExit, match="another polish"):
        main([*polish, "--steps", "41"])
    with pytest.raises(SystemExit, match="no rows of \\['table'\\]"):
        main(["train", "polish", "--categories", "table", "--latents", str(tmp_path / "table"), "--out", str(tmp_path / "x")])
    save_weights({k: v[:1] for k, v in before.items()}, {"ids": ["lamp_x"], "categories": ["lamp"]}, tmp_path / "odd")
    with pytest.raises(SystemExit, match="names no generator seed"):
        main(["train", "polish", "--categories", "lamp", "--latents", str(tmp_path / "odd"), "--out", str(tmp_path / "y")])


def test_bench_mesh_compares_settings_against_dense_meshes(capsys):
    assert main(["bench", "mesh", "--settings", "33:0", "33:6", "--shapes", "1", "--res", "65", "--threads", "1"]) == 0
    rows = [line.split("|")[1:-1] for line in capsys.readouterr().out.splitlines() if line.startswith("| ") and "band" not in line]
    assert sorted({r[0].strip() for r in rows}) == ["airplane", "chair", "lamp"] and len(rows) == 6
    matched = lambda row: int(row[7].split("/")[0])                        # meshes with as many faces as dense
    for without, with_band in zip(rows[::2], rows[1::2]):
        assert float(with_band[3]) != float(without[3]) > 0                # the band asks other points (its probes,
        # and the walk from what they find: not always more of them in all, session 42's airplane asks 16 fewer)
        assert float(with_band[5]) <= float(without[5]) + 1e-6 and float(with_band[5]) < 1e-2   # nearer the dense surface
        assert matched(with_band) >= matched(without)                      # the surface the walk alone misses
    # the live setting on the sketch network's latents
    assert main(["bench", "mesh", "--settings", "17:3,0", "--latents", "sketch", "--shapes", "1", "--res", "65",
                 "--threads", "1"]) == 0
    rows = [line.split("|")[1:-1] for line in capsys.readouterr().out.splitlines() if line.startswith("| ") and "band" not in line]
    assert [(r[1].strip(), r[2].strip()) for r in rows] == [("17", "3,0")] * 3 and all(float(r[3]) > 0 for r in rows)
    with pytest.raises(SystemExit, match="COARSEST:BAND"):
        main(["bench", "mesh", "--settings", "17"])


def test_eval_shape_says_which_part_labels_the_decoder_misses_and_what_latent_noise_costs(space):
    from model.eval_shape import evaluate_shape, missed_markdown

    results = evaluate_shape(space, per_category=2, heldout=0, swaps=0, timings=0, log=lambda *_: None)
    for category, r in results.items():
        missed = r["missed_by_label"]
        assert missed and all(0.0 <= share <= 1.0 for share in missed.values()), category
        assert min(missed.values()) < 0.2, category   # the bulk of a training shape decodes
    assert {"seat", "back"} <= set(results["chair"]["missed_by_label"])
    assert {"fuselage", "wing"} <= set(results["airplane"]["missed_by_label"])
    assert "| chair | " in missed_markdown(results)
    for category, r in results.items():   # noise in the latents costs IoU, but leaves a shape
        assert 0.1 < r["noisy_train_iou"] < r["train_iou"], category
