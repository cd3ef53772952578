"""The offline pipeline and `sens infer`: input handling, refinement, previews. Uses the
shipped shape decoder with the shipped sketch network where present; input errors are
checked on any network."""
import os
import stat
from concurrent.futures import Future
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from backend import cli
from backend.cli import main
from model.data import sketch as S
from model.data.sketch import draw_strokes
from model.eval_sketch import PAPER, lit
from model.pipeline import COMPLETION, MODELS, Result, SketchPipeline, ink, preview, sketch_input
from model.shape_space import WEIGHTS, Latents, ShapeSpace
from model.sketch_net import RefineNet, RefineNetConfig, SketchNet, SketchNetConfig
from model.weights import save_weights

F = np.float32


def chair_drawing(size=(300, 420)) -> np.ndarray:
    seat = np.array([[60, 200], [300, 200], [330, 250], [90, 250], [60, 200]], F)
    back = np.array([[60, 200], [70, 40], [290, 40], [300, 200]], F)
    legs = [np.array([[x, 250], [x, 290]], F) for x in (90, 330)] + [np.array([[x, 210], [x, 270]], F) for x in (60, 300)]
    return draw_strokes([seat, back, *legs], size, [3.0] * 6)


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    """A folder with the shipped decoder and, if none is shipped, small untrained sketch and
    refinement networks of the right latent shape (enough to test the plumbing)."""
    if (WEIGHTS / "sketch_net_multi.safetensors").exists():
        return WEIGHTS
    folder = tmp_path_factory.mktemp("weights")
    for name in ("shape_decoder", "latents"):
        for ext in (".safetensors", ".json"):
            (folder / f"{name}{ext}").write_bytes((WEIGHTS / f"{name}{ext}").read_bytes())
    torch.manual_seed(0)
    cfg = SketchNetConfig(width=32, heads=2, encoder_layers=1, decoder_layers=1)
    for model in ("multi", "chair"):
        save_weights(SketchNet(cfg).state_dict(), {"net": vars(cfg)}, folder / f"sketch_net_{model}")
    rcfg = RefineNetConfig(width=32, heads=2, layers=1)
    save_weights(RefineNet(rcfg).state_dict(), {"net": vars(rcfg)}, folder / "refine_net")
    return folder


def test_sketch_input_normalizes_any_image():
    a = sketch_input(chair_drawing((300, 420)))
    big = cv2.resize(chair_drawing((300, 420)), (840, 600), interpolation=cv2.INTER_LINEAR)
    b = sketch_input(np.stack([big] * 3, -1))        # RGB, twice the size
    assert a.shape == b.shape == (1, 1, 256, 256)
    assert (a - b).abs().mean() < 0.03
    with pytest.raises(ValueError, match="blank"):
        sketch_input(np.full((100, 100), 255, np.uint8))


def test_infer_refine_and_preview(weights):
    pipe = SketchPipeline.load("multi", weights)
    result = pipe.infer(chair_drawing())
    assert result.z.shape == (16, 128) and result.presence.shape == (16,)
    assert ((result.presence >= 0) & (result.presence <= 1)).all()
    refined = pipe.refine(result, [1, 2])
    assert torch.equal(refined.z[3:], result.z[3:]) and torch.equal(refined.z[0], result.z[0])
    with pytest.raises(ValueError, match="subset"):
        pipe.refine(result, [99])
    mesh = ShapeSpace.load(weights / "shape_decoder").mesh(ShapeSpace.load(weights / "shape_decoder").latents.z[0], res=65)
    completed = np.zeros(16, bool)
    completed[mesh.face_part[0]] = True
    image = preview(mesh, completed, size=128)
    orange = (image[..., 0] > 150) & (image[..., 2] < 100)
    assert image.shape == (128, 128, 3) and orange.any()
    assert Result(result.z, np.full(16, COMPLETION / 2)).completed.all()


def test_the_traced_network_infers_what_the_network_does(weights):
    pipe = SketchPipeline.load("multi", weights)
    for image in (chair_drawing(), chair_drawing((500, 260))):
        with torch.no_grad():
            z, logits = pipe.sketch_net(sketch_input(image))
        result = pipe.infer(image)
        torch.testing.assert_close(result.z, z[0], atol=1e-4, rtol=1e-4)
        np.testing.assert_allclose(result.presence, torch.sigmoid(logits[0]).numpy(), atol=1e-5)
    assert not torch.allclose(pipe.infer(chair_drawing()).z, z[0], atol=1e-3)   # it reads the sketch


def test_the_nearest_training_latents_name_the_category():
    z = torch.zeros(7, 2, 3)
    z[:3] += 1.0                                    # three chairs about (1, ..., 1)
    z[3:, 0, 0] = torch.tensor([-1.0, -1.1, -1.2, -1.3])   # four lamps about the origin
    table = Latents(z, [f"s{i}" for i in range(7)], ["chair"] * 3 + ["lamp"] * 4)
    assert table.category_of(torch.full((2, 3), 0.9)) == "chair"
    assert table.category_of(torch.zeros(2, 3)) == "lamp"
    assert table.category_of(torch.full((2, 3), 0.9), k=7) == "lamp"    # most of the seven
    assert table.category_of(torch.full((2, 3), 0.9), k=6) == "chair"   # three all: the nearer


def test_the_nearest_training_latents_are_those_of_all_the_distances():
    # latents of 96 main directions and noise in all 256: the principal directions' bound is
    # loose enough that the search widens its candidates, to part of the table for some queries
    # and to all of it for others
    g = torch.Generator().manual_seed(0)
    flat = torch.randn(3000, 96, generator=g) @ torch.randn(96, 256, generator=g) / 8 + 0.8 * torch.randn(3000, 256, generator=g)
    table = Latents(flat.reshape(3000, 4, 64), [f"s{i}" for i in range(3000)], ["chair"] * 3000)
    for i in range(0, 3000, 150):
        z = table.z[i] + 0.5 * torch.randn(4, 64, generator=g)
        every = ((flat - z.flatten()) ** 2).sum(1)
        assert table.nearest(z, 5).tolist() == torch.argsort(every)[:5].tolist()
    assert table.nearest(table.z[42], 1).tolist() == [42]


def test_auto_infers_a_chair_again_with_the_chair_network(weights):
    auto, multi, chair = (SketchPipeline.load(m, weights) for m in ("auto", "multi", "chair"))
    drawn = {name: cv2.imread(str(Path(__file__).parent / "sketches" / f"{name}.png"), cv2.IMREAD_GRAYSCALE)
             for name in ("chair_front", "lamp", "airplane")}
    for image in drawn.values():
        result, first = auto.infer(image), multi.infer(image)
        assert result.category == auto.category_of(first.z)
        expected = chair.infer(image) if result.category == "chair" else first
        torch.testing.assert_close(result.z, expected.z)
        # a part is drawn only where both networks see it drawn
        np.testing.assert_allclose(result.presence, np.minimum(expected.presence, first.presence), rtol=1e-6)
        assert first.category is None
    # the chair network runs beside the multi-class one, or in line while the last sketch's
    # still runs: the same latents either way
    auto._spare_busy = Future()   # never done
    for image in drawn.values():
        result = auto.infer(image)
        torch.testing.assert_close(result.z, (chair if result.category == "chair" else multi).infer(image).z)
    if weights == WEIGHTS:   # the shipped networks read the drawings right
        assert [auto.infer(image).category for image in drawn.values()] == ["chair", "lamp", "airplane"]
    with pytest.raises(ValueError, match="unknown model"):
        SketchPipeline.load("sofa", weights)
    assert cli.MODELS == MODELS


def test_a_sketch_framed_for_the_network_can_be_taken_as_it_is(weights):
    pipe = SketchPipeline.load("multi", weights)
    # the seat and legs alone, low in a full chair's window, as the corpus stores a partial sketch
    seat = np.array([[60, 200], [300, 200], [330, 250], [90, 250], [60, 200]], F) * 0.7
    legs = [np.array([[x, 250], [x, 340]], F) * 0.7 for x in (90, 330)]
    image = draw_strokes([seat, *legs], 256, [3.0] * 3)
    as_is, reframed = pipe.infer(image, reframe=False), pipe.infer(image)
    with torch.no_grad():
        z, _ = pipe.sketch_net(torch.from_numpy(1 - image.astype(np.float32) / 255)[None, None])
    torch.testing.assert_close(as_is.z, z[0], atol=1e-4, rtol=1e-4)
    assert not torch.allclose(as_is.z, reframed.z, atol=1e-3)   # reframing blows the drawing up
    with pytest.raises(ValueError, match="256 x 256"):
        pipe.infer(chair_drawing((500, 260)), reframe=False)


def test_cli_infer_rejects_bad_input(tmp_path, weights):
    (tmp_path / "notes.png").write_text("not an image")
    with pytest.raises(SystemExit, match="not a readable image"):
        main(["infer", str(tmp_path / "notes.png"), "-o", str(tmp_path / "x.obj"), "--weights", str(weights)])
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((64, 64), 255, np.uint8))
    with pytest.raises(SystemExit, match="blank"):
        main(["infer", str(tmp_path / "blank.png"), "-o", str(tmp_path / "x.obj"), "--weights", str(weights)])
    assert not (tmp_path / "x.obj").exists()


def test_the_cli_says_in_a_line_what_is_wrong_with_its_inputs_and_writes_nothing(tmp_path, capsys):
    from model.meshing import EXPORT_FORMATS

    assert cli.EXPORT_FORMATS == EXPORT_FORMATS

    def refused(argv, why, code=1):
        with pytest.raises(SystemExit) as exit_:
            if (status := main(argv)) != 0:     # a failure the top-level handler caught
                raise SystemExit(status)
        said = str(exit_.value.code) + capsys.readouterr().err
        assert (exit_.value.code if isinstance(exit_.value.code, int) else 1) == code and why in said, said
        assert "Traceback" not in said

    sketch = str(Path(__file__).parent / "sketches" / "chair_front.png")
    refused(["infer", sketch, "-o", str(tmp_path / "x.xyz")], "must end in one of .obj")
    refused(["infer", sketch, "-o", str(tmp_path / "no" / "x.obj")], "no folder")
    refused(["infer", sketch, "-o", str(tmp_path / "x.obj"), "--refine", "abc"], "part numbers")
    refused(["infer", sketch, "-o", str(tmp_path / "x.obj"), "--res", "100"], "2^k + 1", code=2)
    (tmp_path / "empty.png").write_bytes(b"")
    refused(["infer", str(tmp_path / "empty.png"), "-o", str(tmp_path / "x.obj")], "not a readable image")
    refused(["infer", str(tmp_path / "nope.png"), "-o", str(tmp_path / "x.obj")], "nope.png: no such file")
    refused(["infer", str(tmp_path), "-o", str(tmp_path / "x.obj")], "is a folder")
    refused(["invert", str(tmp_path / "nope.obj"), "-o", str(tmp_path / "l.safetensors")], "nope.obj: no such file")
    broken = tmp_path / "broken"
    broken.with_suffix(".safetensors").write_bytes((WEIGHTS / "router.safetensors").read_bytes()[:100])
    broken.with_suffix(".json").write_text("{}")
    refused(["sample", "-o", str(tmp_path / "s.obj"), "--weights", str(broken)], "not a readable safetensors file")
    (tmp_path / "list.json").write_text("[1, 2]")
    refused(["train", "shape", "--config", str(tmp_path / "list.json")], "JSON object")
    (tmp_path / "bogus.json").write_text('{"bogus": 1}')
    refused(["train", "sketch", "--config", str(tmp_path / "bogus.json")], "not a valid config")
    refused(["data", "build", "--count", "-1", "--out", str(tmp_path / "c")], "at least 1", code=2)
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    (meshes / "flat.obj").write_text("v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n")
    refused(["invert", str(meshes / "flat.obj"), "-o", str(tmp_path / "l.safetensors")], "degenerate")
    refused(["data", "import-meshes", str(meshes), "--out", str(tmp_path / "imp"), "--category", "../x"], "a category is")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bogus.json", "broken.json", "broken.safetensors",
                                                         "empty.png", "list.json", "meshes"]   # nothing written
    # a name with dots names its pair of files as it is
    assert main(["average", str(WEIGHTS / "router"), str(WEIGHTS / "router"), "-o", str(tmp_path / "avg.v2")]) == 0
    assert (tmp_path / "avg.v2.safetensors").is_file() and (tmp_path / "avg.v2.json").is_file()
    # written as any file is, under the umask (safetensors' own writer makes them 0600)
    umask = os.umask(0o022)
    os.umask(umask)
    for suffix in (".safetensors", ".json"):
        assert stat.S_IMODE((tmp_path / f"avg.v2{suffix}").stat().st_mode) == 0o666 & ~umask


def test_a_page_unlikely_to_be_a_drawing_is_said_to_be_one_and_ctrl_c_ends_in_a_line(tmp_path, weights, monkeypatch, capsys):
    tiny = np.full((3, 3), 255, np.uint8)
    tiny[1, :2] = 0
    noise = np.random.default_rng(0).integers(0, 256, (256, 256)).astype(np.uint8)
    for name, image, doubt in [("tiny", tiny, "only 3 x 3 pixels"), ("noise", noise, "a photo, or noise")]:
        cv2.imwrite(str(tmp_path / f"{name}.png"), image)
        assert main(["infer", str(tmp_path / f"{name}.png"), "-o", str(tmp_path / f"{name}.obj"), "--res", "33",
                     "--weights", str(weights)]) == 0   # a shape all the same, and a warning
        err = capsys.readouterr().err
        assert "warning" in err and doubt in err, err
    assert main(["infer", str(Path(__file__).parent / "sketches" / "chair_front.png"), "-o", str(tmp_path / "c.obj"),
                 "--res", "33", "--weights", str(weights)]) == 0
    assert "warning" not in capsys.readouterr().err

    def interrupted(args):
        raise KeyboardInterrupt
    monkeypatch.setattr(cli, "_sample", interrupted)
    assert main(["sample", "-o", str(tmp_path / "s.obj")]) == 130
    assert capsys.readouterr().err == "sens sample: interrupted\n"


def test_sens_serve_checks_its_environment_as_it_checks_its_options(monkeypatch, capsys):
    monkeypatch.setenv("SENS_RESOLUTION", "100")
    with pytest.raises(SystemExit, match=r"--resolution \(SENS_RESOLUTION\) must be 2\^k \+ 1"):
        main(["serve", "--quiet"])
    monkeypatch.setenv("SENS_RESOLUTION", "65")
    monkeypatch.setenv("SENS_PORT", "abc")
    assert main(["serve", "--quiet"]) == 1 and "SENS_PORT must be a whole number" in capsys.readouterr().err


@pytest.mark.parametrize("name", sorted(p.stem for p in (Path(__file__).parent / "sketches").glob("*.png")))
def test_cli_infer_on_hand_drawn_sketches(tmp_path, weights, name):
    """tests/sketches/: line drawings whose strokes a developer wrote by hand (not the
    corpus generator's renders) give a closed, non-empty mesh and a preview, closed also when
    decimated hard."""
    import trimesh

    sketch = Path(__file__).parent / "sketches" / f"{name}.png"
    assert main(["infer", str(sketch), "-o", str(tmp_path / "full.obj"), "--res", "65", "--faces", "0",
                 "--weights", str(weights), "--preview", str(tmp_path / "out.png")]) == 0
    full = trimesh.load(tmp_path / "full.obj", force="mesh")
    assert len(full.faces) > 200 and full.is_watertight
    assert cv2.imread(str(tmp_path / "out.png")).shape == (512, 512, 3)
    assert main(["infer", str(sketch), "-o", str(tmp_path / "small.stl"), "--res", "65", "--faces", "1000",
                 "--weights", str(weights)]) == 0
    small = trimesh.load(tmp_path / "small.stl", force="mesh")   # STL: vertices merged by position
    assert 0 < len(small.faces) <= 1000 < len(full.faces) and small.is_watertight


def test_another_sketch_network_can_stand_in_for_the_shipped_one(tmp_path, weights):
    torch.manual_seed(0)
    cfg = SketchNetConfig(width=32, heads=2, encoder_layers=1, decoder_layers=1)
    save_weights(SketchNet(cfg).state_dict(), {"net": vars(cfg)}, tmp_path / "sketch_net")
    pipe = SketchPipeline.load("multi", weights, sketch_net=tmp_path / "sketch_net")
    assert pipe.sketch_net.config.width == 32 and pipe.refine_net is not None   # the rest still from `weights`
    assert pipe.infer(chair_drawing()).z.shape == (16, 128)


def test_a_sketch_on_gray_paper_reads_like_one_on_white():
    white = chair_drawing()
    photo = (white.astype(F) * 0.6 + np.random.default_rng(0).normal(0, 2, white.shape)).clip(0, 255).astype(np.uint8)
    assert (photo < 200).all()                     # without levelling, every pixel would be ink
    assert (sketch_input(photo) - sketch_input(white)).abs().mean() < 0.01
    assert torch.equal(sketch_input(white), sketch_input(np.stack([white] * 3, -1)))   # white paper is left alone
    with pytest.raises(ValueError, match="dark"):
        sketch_input(np.full((100, 100), 30, np.uint8))
    assert torch.equal(sketch_input(PAPER["light lines on black"](white)), sketch_input(white))


def test_a_sketch_lit_unevenly_reads_like_one_on_white():
    white = chair_drawing((420, 420))
    for name in ["darker corners (40 % of the light)", "light from one side (50 %)", "a soft shadow (55 %)"]:
        photo = PAPER[name](white)
        assert (photo < 200).mean() > 0.05, name                   # as it is, much of the page reads as ink
        assert (sketch_input(photo) - sketch_input(white)).abs().mean() < 0.02, name   # framed a pixel apart at most


def test_a_filled_region_stays_ink_on_unevenly_lit_paper():
    page = chair_drawing((420, 420))
    page[260:330, 120:300] = 60                                     # shading between the legs
    y, x = np.mgrid[-1:1:420j, -1:1:420j]
    levelled = S.level_paper(lit(page, 1 - 0.3 * (x ** 2 + y ** 2)))
    assert (levelled[270:320, 130:290] < 100).all()                 # the fill is not taken for shadow
    paper = np.r_[levelled[:30], levelled[-30:]]                      # above the back, below the legs
    assert (paper > 200).all() and paper.mean() > 245                # reads as paper, not ink


def test_a_frame_around_the_page_is_not_part_of_the_sketch():
    drawing = chair_drawing((420, 420))
    framed = PAPER["a frame round the page"](drawing)
    assert (framed < 128).sum() > (drawing < 128).sum() + 4 * 400
    assert (sketch_input(framed) - sketch_input(drawing)).abs().mean() < 0.002
    crossed = drawing.copy()                                        # strokes from edge to edge are no frame
    cv2.line(crossed, (0, 300), (419, 300), 0, 3)
    cv2.line(crossed, (210, 0), (210, 419), 0, 3)
    assert S.drop_frame(crossed) is crossed


def test_a_faint_pencil_line_drawing_reads_like_one_in_ink():
    pen = chair_drawing()
    pencil = PAPER["pencil (darkest stroke 153)"](pen)
    as_drawn = (ink(S.normalize(pencil)) - ink(S.normalize(pen))).abs().mean()
    assert (sketch_input(pencil) - sketch_input(pen)).abs().mean() < 0.1 * as_drawn


def test_sens_eval_paper_scores_each_condition_against_the_clean_drawing(tmp_path, weights, capsys):
    cv2.imwrite(str(tmp_path / "chair_a.png"), chair_drawing())
    assert main(["eval", "paper", "--folder", str(tmp_path), "--weights", str(weights)]) == 0
    table = capsys.readouterr().out
    rows = [line for line in table.splitlines() if line.startswith("| ") and "condition" not in line]
    assert len(rows) == len(PAPER)
    light = next(r for r in rows if r.startswith("| light lines on black"))
    assert light.split(" | ")[1:5] == ["1.000", "1.000", "0.0000", "0 of 1 |"]   # exactly the drawing again


def test_a_slot_is_judged_by_the_true_part_nearest_most_of_its_faces():
    from model.data.surface import Mesh
    from model.eval_parts import decoded_owners

    surface = np.array([[-0.5, 0, 0], [-0.5, 0.1, 0], [0.5, 0, 0], [0.5, 0.1, 0]], np.float32)
    surface_part = np.array([0, 0, 1, 1])

    def faces_at(*centres):   # one small triangle at each centre, and the slot of each
        vertices = np.concatenate([np.array(c, np.float32) + np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0]], np.float32)
                                   for c, _ in centres])
        faces = np.arange(len(vertices), dtype=np.int32).reshape(-1, 3)
        return Mesh(vertices, faces, np.array([slot for _, slot in centres], np.int16))

    # slot 0: five faces at part 0; slot 1: four faces (too few to judge); slot 2: six faces at
    # part 1 and one at part 0; slot 3: none
    mesh = faces_at(*[((-0.5, 0, 0), 0)] * 5, *[((0.5, 0, 0), 1)] * 4, *[((0.5, 0.1, 0), 2)] * 6, ((-0.5, 0, 0), 2))
    assert decoded_owners(mesh, surface, surface_part, 4).tolist() == [0, -1, 1, -1]
    assert decoded_owners(mesh, surface, surface_part, 4, least_faces=4).tolist() == [0, 1, 1, -1]
    empty = Mesh(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros(0, np.int16))
    assert decoded_owners(empty, surface, surface_part, 4).tolist() == [-1] * 4


def test_the_presence_ceiling_counts_parts_the_sketch_does_not_show_at_the_best_guess_odds():
    from model.data.build import CorpusConfig, framed_render, view_cameras
    from model.data import sketch as S
    from model.eval_parts import _other_subsets, alike_subsets, best_rates, ink_difference
    from model.eval_shape import heldout_shape

    line = np.zeros((32, 32), bool)
    line[10, 5:25] = True
    assert ink_difference(line, line) == 0 and ink_difference(line, np.roll(line, 2, axis=0)) == 0
    assert ink_difference(line, np.roll(line, 3, axis=0)) == 40            # 3 px lower: each line's 20 pixels
    assert ink_difference(line, np.zeros_like(line)) == 20
    labels = ["seat", "leg", "leg", "leg"]
    present = np.array([True, True, True, False])
    others = [tuple(map(bool, s)) for s in _other_subsets(present, labels, 40)]
    assert sorted(others[:2]) == [(True, False, True, True), (True, True, False, True)]   # another leg left out
    assert others[2:] == [(False, True, True, False), (True, False, True, False), (True, True, False, False),
                          (True, True, True, True)]                                     # then each part toggled
    assert len(list(_other_subsets(present, labels, 1))) == 1 + 4
    # two subsets alike: the legs they differ on are a coin toss, the rest certain
    assert best_rates([present, np.array([True, True, False, True])]).tolist() == [1.0, 1.0, 0.5, 0.5]
    shape, mesh, _ = heldout_shape("chair", 0)
    camera = view_cameras(CorpusConfig(views=1), np.random.default_rng(0))[0]
    window = framed_render(mesh, camera, 256)[1]
    legs = [i for i, label in enumerate(shape.labels) if label == "leg"]
    keep = np.ones(len(shape.labels), bool)
    keep[legs[0]] = False
    everything = alike_subsets(mesh, camera, window, keep, shape.labels, pixels=10 ** 9)
    moved = everything[:len(legs) - 1]   # another leg left out; then each part toggled (all drawn among them)
    assert all((~s).sum() == 1 and s[legs].sum() == len(legs) - 1 for s in moved)
    assert len(everything) == len(legs) - 1 + len(shape.labels) and any(s.all() for s in everything)
    drawn = lambda k: S.partial(mesh, camera, k, size=S.SIZE, window=window)[0] < 128
    same = alike_subsets(mesh, camera, window, keep, shape.labels, pixels=1)   # only drawings identical to it
    assert all(ink_difference(drawn(keep), drawn(s)) == 0 for s in same) and not any(s.all() for s in same)


def test_presence_figures_count_every_left_out_slot_by_its_label(weights):
    from model.eval_parts import evaluate_presence, markdown, slot_owners
    from model.eval_shape import heldout_shape

    pipe = SketchPipeline.load("multi", weights)
    result = evaluate_presence(pipe, ["chair"], shapes=1, views=1, log=lambda _: None)
    chair = result["chair"]
    by_label = chair["left_out_by_label"]
    dropped = sum(n for _, n in by_label.values())
    assert chair["slots"] == 16 and 0 < dropped < 16    # a partial sketch leaves some parts out, not all
    assert all(0 <= k <= n for k, n in by_label.values())
    assert sum(k for k, _ in by_label.values()) == round(chair["left_out_accuracy"] * dropped)
    assert "left-out slots right, by the label" in markdown(result, {})
    assert 0 < chair["in_sight_slots"] <= 16 and 0 <= chair["in_sight_accuracy"] <= 1
    assert 0 < chair["decoded_slots"] <= 16 and 0 <= chair["decoded_accuracy"] <= 1
    assert "by the parts the slots decode to" in markdown(result, {})
    # by the part a slot decodes to: each such part once, and no more left-out ones than slots judged
    assert 0 < chair["decoded_parts"] <= chair["decoded_slots"] and 0 <= chair["decoded_part_accuracy"] <= 1
    assert sum(n for _, n in chair["decoded_left_out_by_label"].values()) <= chair["decoded_slots"]
    assert all(0 <= k <= n for k, n in chair["decoded_left_out_by_label"].values())
    assert "slots that decode to a left-out part" in markdown(result, {})
    # per part: each part with a slot counts once, however many slots it has
    shape, _, samples = heldout_shape("chair", 0)
    owner = slot_owners(shape, samples, pipe.space.config)
    assert chair["parts"] == len(np.unique(owner[owner >= 0])) and 0 <= chair["part_accuracy"] <= 1
    assert "per part (parts)" in markdown(result, {})
    # `first`: a later set of held-out shapes; the two sets' counts add up to the set of both
    later = evaluate_presence(pipe, ["chair"], shapes=1, views=1, first=1, log=lambda _: None)["chair"]
    both = evaluate_presence(pipe, ["chair"], shapes=2, views=1, log=lambda _: None)["chair"]
    right = lambda r: round(r["accuracy"] * r["slots"])
    assert both["slots"] == 32 and right(both) == right(chair) + right(later)
    part_right = lambda r: round(r["part_accuracy"] * r["parts"])
    assert both["parts"] == chair["parts"] + later["parts"] and part_right(both) == part_right(chair) + part_right(later)
    # the ceiling: the same scores, and a best figure no lower than a network's could be wrong
    ceiling = evaluate_presence(pipe, ["chair"], shapes=1, views=1, ceiling=True, log=lambda _: None)
    assert ceiling["chair"]["part_accuracy"] == chair["part_accuracy"] and "part_ceiling" not in chair
    assert 0.5 <= ceiling["chair"]["part_ceiling"] <= 1 and ", ceiling " in markdown(ceiling, {})
    with pytest.raises(ValueError, match="numbered from 0"):
        evaluate_presence(pipe, ["chair"], shapes=1, first=-1, log=lambda _: None)
    with pytest.raises(SystemExit) as exit_:   # refused as the command is read
        main(["eval", "parts", "--model", "multi", "--weights", str(weights), "--first-shape", "-1", "--trials", "0"])
    assert exit_.value.code == 2


def test_the_quick_sketch_evaluation_scores_every_style_of_a_held_out_chair(weights):
    from model.eval_sketch import FULL_STYLES, evaluate_sketch, markdown

    results = evaluate_sketch(SketchPipeline.load("multi", weights), [], ["chair"], shapes=1, views=1,
                              iou_only=True, log=lambda _: None)
    assert set(results) == {("chair", style, "sens") for style in FULL_STYLES}
    assert all(set(r) == {"iou"} and 0 <= r["iou"] <= 1 for r in results.values())
    table = markdown(results)
    assert "| chair | outline | sens |  |  | " in table and f"over {len(FULL_STYLES) - 1} styles" in table
    with pytest.raises(ValueError, match="gallery"):   # before any work, not after the whole run
        evaluate_sketch(SketchPipeline.load("multi", weights), [], ["chair"], gallery=Path("g.png"), iou_only=True)
    # `alter`: the same sketches through a condition of `sens eval paper` first
    quick = lambda alter: evaluate_sketch(SketchPipeline.load("multi", weights), [], ["chair"], shapes=1, views=1,
                                          iou_only=True, alter=alter, log=lambda _: None)
    assert quick("light lines on black") == results       # inverted, then inverted back: the same inputs
    assert quick("out of focus (blur sigma 2 px)") != results
    with pytest.raises(ValueError, match="no condition"):
        quick("underwater")


def test_the_sketch_evaluation_from_behind_scores_the_rear_views_styles(weights, capsys):
    """`sens eval sketch --rear`: each chair sketched from rear views (outline and freehand),
    not the corpus's views in every style; --plan and --rear do not go together."""
    args = ["eval", "sketch", "--model", "multi", "--weights", str(weights), "--categories", "chair",
            "--shapes", "1", "--views", "1", "--iou-only"]
    assert main(args + ["--rear"]) == 0
    out = capsys.readouterr().out
    assert "--views 1 --points 100000 --rear --iou-only" in out
    assert {row.split("|")[2].strip() for row in out.splitlines() if row.startswith("| chair |")} == {"outline", "freehand"}
    with pytest.raises(SystemExit):
        main(args + ["--rear", "--plan"])


def test_the_nearest_training_shapes_are_found_through_a_coarse_shortlist():
    from model.eval_sketch import TrainingShapes, output_points

    space = ShapeSpace.load()
    table = space.latents
    rows = [i for i, c in enumerate(table.categories) if c == "chair"][:10] + [i for i, c in enumerate(table.categories) if c == "lamp"][:3]
    space.latents = Latents(table.z[rows], [table.ids[i] for i in rows], [table.categories[i] for i in rows])
    z = space.latents.z[6]                                      # a training chair as the output
    out = output_points(space, z, np.random.default_rng(1))
    short, every = TrainingShapes(space, shortlist=3), TrainingShapes(space, shortlist=None)
    cd, top = short.nearest(z, out, "chair")
    assert top[0] == 6 and cd < 0.02 and len(top) == 3          # 1k points each: about 0.005 apart
    assert set(short.points) == set(top)                        # only the shortlist was meshed
    assert every.nearest(z, out, "chair")[1][0] == 6 and len(every.points) == 10
    assert short.nearest(z, out, "lamp")[0] > 3 * cd            # no lamp is as near as the chair itself
    assert set(TrainingShapes(space, pool=4).nearest(z, out, "chair")[1]) <= {0, 1, 2, 3}


def test_serve_refuses_an_unknown_model_before_it_starts(monkeypatch):
    monkeypatch.setenv("SENS_MODEL", "sofa")
    with pytest.raises(SystemExit, match="unknown model 'sofa'"):
        main(["serve", "--port", "1"])
