"""The training commands end to end on a two-shape corpus and tiny networks: resuming,
export, a new decoder over a fixed latent table, a sketch network scored by a decoder; and
what the sketch training's batches are made of (partial share, augmentation per style)."""
import json
from dataclasses import replace

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as Fn

from model.data import sketch as S
from model.data.build import CorpusConfig, build_corpus, cut_views, encode_png, sketch_arrays
from model.decoder import ShapeDecoderConfig
from model.shape_set import ShapeSet
from model.shape_space import ShapeSpace
from model.sketch_net import SketchNetConfig
from model.train_shape import ShapeModel, ShapeTrainConfig, batch_rows, start_from, train_shape
from model.train_sketch import SketchSet, SketchTrainConfig, draw_batch, draw_weights, soft_iou, train_sketch
from model.weights import load_weights, save_weights

DECODER = ShapeDecoderConfig(latent=16, width=32, heads=2, hidden=32)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    folder = tmp_path_factory.mktemp("corpus")
    build_corpus(folder, CorpusConfig(counts={"chair": 2}, views=1, styles_per_view=2, uniform_samples=256,
                                      near_samples=512, surface_samples=256), workers=1, progress=False)
    return folder


def shape_config(corpus, out, **extra) -> ShapeTrainConfig:
    return ShapeTrainConfig(**{"corpora": [str(corpus)], "out": str(out), "steps": 4, "batch": 2, "points": 64,
                               "surface": 64, "warmup": 1, "checkpoint_every": 2, "threads": 1, "decoder": DECODER, **extra})


def test_shape_training_resumes_and_exports(corpus, tmp_path):
    config = shape_config(corpus, tmp_path / "run")
    train_shape(config, progress=False)
    config.steps = 6
    train_shape(config, progress=False)
    meta = json.loads((tmp_path / "run" / "checkpoint.json").read_text())
    assert meta["step"] == 6 and meta["ids"] == ["chair_000000", "chair_000001"]
    space = ShapeSpace.load(tmp_path / "run" / "shape_decoder")
    assert space.latents.z.shape == (2, 16, 16) and space.latents.categories == ["chair", "chair"]


def test_a_config_file_goes_on_with_the_decoder_its_init_names(corpus, tmp_path):
    cut = replace(DECODER, support=2.0)
    train_shape(shape_config(corpus, tmp_path / "cut", steps=1, decoder=cut), progress=False)
    init = str(tmp_path / "cut" / "shape_decoder")
    assert ShapeTrainConfig.from_dict({"init": init}).decoder == cut   # not the defaults' fields to 3 sigma
    assert ShapeTrainConfig.from_dict({"init": init, "decoder": {"hidden": 16}}).decoder == replace(cut, hidden=16)
    assert ShapeTrainConfig.from_dict({}).decoder == ShapeDecoderConfig()


def test_eval_slots_reports_each_categorys_slot_meanings(corpus, capsys):
    from backend.cli import main

    rows = {}
    for layout in ("split", "grouped"):
        assert main(["eval", "slots", "--layout", layout, "--corpora", str(corpus)]) == 0
        row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("| chair |"))
        rows[layout] = [c.strip() for c in row.strip("|").split("|")]
    for cells in rows.values():
        assert cells[1] == "2" and len(cells) == 3 + 16
        assert cells[3].startswith("seat ") and 0.5 <= float(cells[2]) <= 1.0   # slot 0 is the seat of every chair
    assert rows["grouped"][3:6] == ["seat 1.00"] * 3                               # so are slots 1 and 2
    with pytest.raises(SystemExit):   # argparse: invalid choice
        main(["eval", "slots", "--layout", "sorted", "--corpora", str(corpus)])
    assert "invalid choice: 'sorted'" in capsys.readouterr().err


def test_a_decoder_of_the_grouped_layout_exports_its_slot_owners(corpus, tmp_path):
    decoder = ShapeDecoderConfig(**{**DECODER.__dict__, "slot_layout": "grouped"})
    train_shape(shape_config(corpus, tmp_path / "run", decoder=decoder), progress=False)
    tensors, meta = load_weights(tmp_path / "run" / "latents")
    manifest = {e["id"]: e for e in map(json.loads, (corpus / "manifest.jsonl").read_text().splitlines())}
    for owner, sid in zip(tensors["slot_part"].long().tolist(), meta["ids"]):
        labels = [manifest[sid]["labels"][j] for j in owner]
        assert labels[:3] == ["seat"] * 3 and "seat" not in labels[6:11]
    assert ShapeSpace.load(tmp_path / "run" / "shape_decoder").config.slot_layout == "grouped"


def test_a_new_decoder_over_a_fixed_latent_table_keeps_it(corpus, tmp_path):
    train_shape(shape_config(corpus, tmp_path / "first"), progress=False)
    first = tmp_path / "first"
    train_shape(shape_config(corpus, tmp_path / "second", latents=str(first / "latents"), init=str(first / "shape_decoder")),
                progress=False)
    old, new = load_weights(first / "latents")[0], load_weights(tmp_path / "second" / "latents")[0]
    torch.testing.assert_close(new["latents"], old["latents"])         # the table is the same
    a, b = load_weights(first / "shape_decoder")[0], load_weights(tmp_path / "second" / "shape_decoder")[0]
    assert all(torch.equal(a[k], b[k]) for k in a if k.startswith("encoder."))   # not trained
    assert not torch.equal(a["decoder.fields.out.weight"], b["decoder.fields.out.weight"])   # trained


def test_latent_noise_shakes_the_table_in_training_only(corpus, tmp_path):
    train_shape(shape_config(corpus, tmp_path / "first"), progress=False)
    first = tmp_path / "first"
    train_shape(shape_config(corpus, tmp_path / "noisy", latents=str(first / "latents"), init=str(first / "shape_decoder"),
                             latent_noise=0.5), progress=False)
    old, new = load_weights(first / "latents")[0], load_weights(tmp_path / "noisy" / "latents")[0]
    torch.testing.assert_close(new["latents"], old["latents"])         # exported without the noise
    table = old["latents"].float()
    model = ShapeModel(DECODER, shapes=2, fixed=table, noise=0.5)
    batch = {"index": torch.tensor([0, 1]), "x": torch.zeros(2, 1, 3)}
    shaken = model.latents(batch)
    assert not torch.equal(shaken, table) and (shaken - table).abs().max() < 0.5 * 6   # a draw of at most 6 sigma
    torch.testing.assert_close(model.eval().latents(batch), table)
    one = model.train().latents(batch | {"shaken": torch.tensor([False, True])})   # only the second shape is shaken
    assert torch.equal(one[0], table[0]) and not torch.equal(one[1], table[1])
    with pytest.raises(ValueError, match="fixed latent table"):
        ShapeModel(DECODER, shapes=2, noise=0.5)
    with pytest.raises(ValueError, match="fixed latent table"):
        ShapeModel(DECODER, shapes=2, fixed=table, refit=True, noise=0.5)


def test_a_narrower_decoder_learns_the_field_of_its_teacher_under_the_teachers_gaussians(corpus, tmp_path):
    teacher_dir = tmp_path / "teacher"
    train_shape(shape_config(corpus, teacher_dir, steps=20), progress=False)
    common = {"latents": str(teacher_dir / "latents"), "init": str(teacher_dir / "shape_decoder"),
              "teacher": str(teacher_dir / "shape_decoder"), "decoder": replace(DECODER, hidden=16), "lr": 3e-3}
    for name, steps in (("short", 1), ("long", 80)):
        train_shape(shape_config(corpus, tmp_path / name, steps=steps, **common), progress=False)
    teacher = ShapeSpace.load(teacher_dir / "shape_decoder")
    z, x = teacher.latents.z, torch.rand(2, 4000, 3) * 2 - 1
    gap = {}
    with torch.no_grad():
        target = torch.sigmoid(teacher.decoder(z, x)[0])
        for name in ("short", "long"):
            student = ShapeSpace.load(tmp_path / name / "shape_decoder")
            assert student.config.hidden == 16
            assert all(torch.equal(v, teacher.decoder.to_gaussian.state_dict()[k])
                       for k, v in student.decoder.to_gaussian.state_dict().items())   # the teacher's, frozen
            gap[name] = float((torch.sigmoid(student.decoder(z, x)[0]) - target).abs().mean())
    assert gap["long"] < 0.5 * gap["short"]
    with pytest.raises(ValueError, match="latent table"):
        ShapeTrainConfig(teacher=str(teacher_dir / "shape_decoder"))


def test_a_category_learns_its_rebuilt_corpus_while_the_others_keep_the_teachers_field(tmp_path):
    corpus = tmp_path / "corpus"
    build_corpus(corpus, CorpusConfig(counts={"chair": 1, "lamp": 1}, views=1, styles_per_view=1, uniform_samples=256,
                                      near_samples=512, surface_samples=256), workers=1, progress=False)
    teacher_dir = tmp_path / "teacher"
    train_shape(shape_config(corpus, teacher_dir, steps=10), progress=False)
    common = {"steps": 60, "lr": 3e-3, "latents": str(teacher_dir / "latents"), "init": str(teacher_dir / "shape_decoder")}
    train_shape(shape_config(corpus, tmp_path / "kept", teacher=str(teacher_dir / "shape_decoder"), learn=["lamp"],
                             oversample={"lamp": 3.0}, **common), progress=False)
    train_shape(shape_config(corpus, tmp_path / "free", **common), progress=False)   # both learn the corpus
    shapes = ShapeSet.load([corpus], DECODER.parts)
    x, inside = shapes.uniform_points.float(), (shapes.uniform_sdf < 0).float()
    teacher = ShapeSpace.load(teacher_dir / "shape_decoder")
    z = teacher.latents.z
    with torch.no_grad():
        t = teacher.decoder(z, x)[0]
        fields = {name: ShapeSpace.load(tmp_path / name / "shape_decoder").decoder(z, x)[0] for name in ("kept", "free")}
    assert shapes.categories == ["chair", "lamp"]
    assert torch.equal(ShapeSpace.load(tmp_path / "kept" / "shape_decoder").latents.z, z)   # the table is fixed
    lamp_error = {name: float(Fn.binary_cross_entropy_with_logits(f[1], inside[1])) for name, f in fields.items()}
    assert lamp_error["kept"] < 0.7 * float(Fn.binary_cross_entropy_with_logits(t[1], inside[1]))   # the lamp learnt its corpus
    drift = {name: float((torch.sigmoid(f[0]) - torch.sigmoid(t[0])).abs().mean()) for name, f in fields.items()}
    assert drift["kept"] < 0.5 * drift["free"], (drift, lamp_error)   # the chair kept the teacher's field
    rows = batch_rows(2, 4000, torch.Generator().manual_seed(0), torch.tensor([1.0, 3.0]))
    assert 0.72 < rows.float().mean() < 0.78                     # the lamp three times as often: 3 / 4 of the rows
    with pytest.raises(ValueError, match="give the teacher"):
        ShapeTrainConfig(learn=["lamp"])
    with pytest.raises(ValueError, match="positive"):
        ShapeTrainConfig(oversample={"lamp": 0.0})


def test_a_decoder_with_more_octaves_starts_from_one_with_fewer(corpus, tmp_path):
    train_shape(shape_config(corpus, tmp_path / "first"), progress=False)
    first = ShapeSpace.load(tmp_path / "first" / "shape_decoder")
    wider = ShapeModel(replace(DECODER, frequencies=DECODER.frequencies + 2), shapes=2)
    start_from(wider, tmp_path / "first" / "shape_decoder")
    z, x = first.latents.z[:1], torch.rand(1, 2000, 3) * 2 - 1
    with torch.no_grad():
        torch.testing.assert_close(wider.decoder(z, x)[0], first.decoder(z, x)[0], atol=1e-5, rtol=1e-4)


def test_a_refit_moves_the_table_towards_a_frozen_decoder(corpus, tmp_path):
    train_shape(shape_config(corpus, tmp_path / "first"), progress=False)
    first = tmp_path / "first"
    config = shape_config(corpus, tmp_path / "refit", latents=str(first / "latents"), init=str(first / "shape_decoder"),
                          refit=True, steps=30)
    train_shape(config, progress=False)
    a, b = load_weights(first / "shape_decoder")[0], load_weights(tmp_path / "refit" / "shape_decoder")[0]
    assert all(torch.equal(a[k], b[k]) for k in a)                       # the decoder is frozen
    old, new = ShapeSpace.load(first / "shape_decoder"), ShapeSpace.load(tmp_path / "refit" / "shape_decoder")
    change = (new.latents.z - old.latents.z).abs().mean()
    assert 0 < change < 0.5 * old.latents.z.abs().mean()    # moved from the table it started from, not re-drawn

    def error(space):  # occupancy cross-entropy at every sample of the two shapes
        total = 0.0
        for i, shape in enumerate(space.latents.ids):
            data = np.load(corpus / "shapes" / f"{shape}.npz")
            x = np.concatenate([data["uniform_points"], data["near_points"]]).astype(np.float32)
            inside = np.concatenate([data["uniform_sdf"], data["near_sdf"]]) < 0
            logits = torch.from_numpy(space.occupancy(space.latents.z[i], x))
            total += float(Fn.binary_cross_entropy_with_logits(logits, torch.from_numpy(inside).float()))
        return total
    assert error(new) < error(old)
    with pytest.raises(ValueError, match="latent table"):
        train_shape(shape_config(corpus, tmp_path / "no_table", refit=True), progress=False)


def test_a_refit_fits_new_shapes_and_keeps_the_rest_of_its_table(corpus, tmp_path):
    train_shape(shape_config(corpus, tmp_path / "first"), progress=False)
    first = tmp_path / "first"
    tensors, meta = load_weights(first / "latents")
    # the table knows chair 0 and a lamp the corpus does not have; chair 1 is new to it
    lamp = torch.randn(1, *tensors["latents"].shape[1:])
    save_weights({"latents": torch.cat([tensors["latents"][:1], lamp]), "slot_part": tensors["slot_part"][[0, 0]]},
                 {"ids": ["chair_000000", "lamp_000007"], "categories": ["chair", "lamp"]}, tmp_path / "table")
    train_shape(shape_config(corpus, tmp_path / "refit", latents=str(tmp_path / "table"),
                             init=str(first / "shape_decoder"), refit=True, steps=10), progress=False)
    out, out_meta = load_weights(tmp_path / "refit" / "latents")
    assert out_meta["ids"] == ["lamp_000007", "chair_000000", "chair_000001"]
    assert out_meta["categories"] == ["lamp", "chair", "chair"]
    assert torch.equal(out["latents"][0], lamp[0].half().float())                 # not in the run: as it was
    assert torch.equal(out["slot_part"][2], tensors["slot_part"][1])

    space = ShapeSpace.load(first / "shape_decoder")
    data = np.load(corpus / "shapes" / "chair_000001.npz")
    x = np.concatenate([data["uniform_points"], data["near_points"]]).astype(np.float32)
    inside = torch.from_numpy(np.concatenate([data["uniform_sdf"], data["near_sdf"]]) < 0).float()
    error = lambda z: float(Fn.binary_cross_entropy_with_logits(torch.from_numpy(space.occupancy(z, x)), inside))
    # the new shape started from the encoder's guess, not from nothing
    assert error(out["latents"][2]) < error(torch.zeros_like(out["latents"][2]))
    assert error(out["latents"][2]) < error(out["latents"][1])
    with pytest.raises(ValueError, match="no latent"):
        train_shape(shape_config(corpus, tmp_path / "not_a_refit", latents=str(tmp_path / "table")), progress=False)


def test_sketch_training_scored_by_a_decoder(corpus, tmp_path):
    train_shape(shape_config(corpus, tmp_path / "shape"), progress=False)
    shape = tmp_path / "shape"
    net = SketchNetConfig(image=256, patch=32, width=32, heads=2, encoder_layers=1, decoder_layers=1, parts=16, latent=16)
    last = train_sketch(SketchTrainConfig(latents=str(shape / "latents"), corpora=[str(corpus)], out=str(tmp_path / "sketch"),
                                          net=net, decoder=str(shape / "shape_decoder"), points=64, steps=3, batch=4,
                                          warmup=1, threads=1, occupancy_weight=2.0, iou_weight=3.0), progress=False)
    assert last["occupancy"] > 0 and 0 < last["soft_iou"] < 1
    assert last["loss"] == pytest.approx(last["latent"] + last["cls"] + 2 * last["occupancy"] + 3 * last["soft_iou"], rel=1e-5)
    assert (tmp_path / "sketch" / "sketch_net.safetensors").exists()
    assert not (tmp_path / "sketch" / "shape_decoder.safetensors").exists()   # the decoder was frozen


def test_a_shape_batch_marks_its_uniform_samples(corpus):
    from model.shape_set import ShapeSet

    shapes = ShapeSet.load([corpus], 16)
    batch = shapes.batch(torch.tensor([0, 1]), 11, 1, torch.Generator().manual_seed(0))
    assert batch["uniform"].tolist() == [True] * 6 + [False] * 5
    for row in range(2):   # the marked samples are drawn from the shape's uniform ones, the rest are not
        uniform = {tuple(p) for p in shapes.uniform_points[row].float().tolist()}
        marked = [tuple(p) in uniform for p in batch["x"][row].tolist()]
        assert marked == batch["uniform"].tolist()


def test_soft_iou_against_hand_computed_values():
    # probabilities 0.5 and 0.25 against truth 1 and 0: both 0.5, either 1 + 0.25
    logits = torch.log(torch.tensor([[1.0, 1 / 3], [1.0, 1 / 3], [-1e9, -1e9]]))
    inside = torch.tensor([[1.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    assert soft_iou(logits, inside) == pytest.approx(torch.tensor([0.5 / 1.25, 0.0, 1.0]), abs=1e-6)
    confident = torch.tensor([[20.0, -20.0]])   # a sure, right answer scores 1
    assert float(soft_iou(confident, torch.tensor([[1.0, 0.0]]))) == pytest.approx(1.0, abs=1e-6)
    # sharpness 3 on logits log 3 and -log 3: probabilities 27/28 and 1/28
    sharp = soft_iou(torch.log(torch.tensor([[3.0, 1 / 3]])), torch.tensor([[1.0, 0.0]]), sharpness=3.0)
    assert float(sharp) == pytest.approx((27 / 28) / (1 + 1 / 28), abs=1e-6)


@pytest.mark.parametrize("sharpness", [0.0, -1.0, float("nan"), float("inf")])
def test_a_config_with_a_bad_iou_sharpness_is_refused(sharpness):
    with pytest.raises(ValueError, match="iou_sharpness"):
        SketchTrainConfig(iou_sharpness=sharpness)


def test_a_decoder_trained_with_the_sketch_network_keeps_its_gaussians_and_table(corpus, tmp_path):
    train_shape(shape_config(corpus, tmp_path / "shape"), progress=False)
    shape = tmp_path / "shape"
    net = SketchNetConfig(image=256, patch=32, width=32, heads=2, encoder_layers=1, decoder_layers=1, parts=16, latent=16)
    config = SketchTrainConfig(latents=str(shape / "latents"), corpora=[str(corpus)], out=str(tmp_path / "joint"), net=net,
                               decoder=str(shape / "shape_decoder"), decoder_lr=1e-3, points=64, steps=3, batch=4,
                               warmup=1, threads=1, checkpoint_every=2)
    last = train_sketch(config, progress=False)
    assert last["table_occupancy"] > 0 and last["loss"] > last["latent"] + last["occupancy"] + last["table_occupancy"]
    before, after = load_weights(shape / "shape_decoder")[0], load_weights(tmp_path / "joint" / "shape_decoder")[0]
    assert before.keys() == after.keys()
    assert not torch.equal(before["decoder.fields.out.weight"], after["decoder.fields.out.weight"])   # trained
    assert all(torch.equal(before[k], after[k]) for k in before if not k.startswith("decoder.fields."))
    space = ShapeSpace.load(tmp_path / "joint" / "shape_decoder")   # with the table beside it
    torch.testing.assert_close(space.latents.z, load_weights(shape / "latents")[0]["latents"].float())
    with pytest.raises(ValueError, match="decoder_lr"):
        train_sketch(replace(config, decoder=None, out=str(tmp_path / "bad")), progress=False)


def test_a_teacher_keeps_the_latents_it_predicts_and_adds_its_l1_to_the_loss(corpus, tmp_path):
    train_shape(shape_config(corpus, tmp_path / "shape"), progress=False)
    net = SketchNetConfig(image=256, patch=32, width=32, heads=2, encoder_layers=1, decoder_layers=1, parts=16, latent=16)
    common = dict(latents=str(tmp_path / "shape" / "latents"), corpora=[str(corpus)], batch=4, warmup=1, threads=1, net=net)
    train_sketch(SketchTrainConfig(out=str(tmp_path / "base"), steps=3, **common), progress=False)
    base = str(tmp_path / "base" / "sketch_net")
    with pytest.raises(ValueError, match="teacher"):
        SketchTrainConfig(teacher=base, **common)
    with pytest.raises(ValueError, match="teacher"):
        SketchTrainConfig(teacher=base, teacher_weight=1.0, init=base, trained="presence", **common)
    last = train_sketch(SketchTrainConfig(out=str(tmp_path / "kept"), init=base, teacher=base, teacher_weight=4.0,
                                          presence_weight=50.0, steps=1, lr=1e-2, **common), progress=False)
    # the first step starts at the teacher: nothing to keep yet (the frozen teacher runs
    # torch's inference kernels, which round otherwise)
    assert last["teacher"] < 1e-2
    assert last["loss"] == pytest.approx(last["latent"] + 50 * last["cls"] + 4 * last["teacher"], rel=1e-5)
    drifts = {}
    for weight in (0.0, 1e3):   # a strong presence pull, with and without the teacher
        out = tmp_path / f"kept_{weight}"
        train_sketch(SketchTrainConfig(out=str(out), init=base, teacher=base if weight else None, teacher_weight=weight,
                                       presence_weight=50.0, steps=6, lr=1e-2, seed=1, **common), progress=False)
        last = train_sketch(SketchTrainConfig(out=str(tmp_path / f"probe_{weight}"), init=str(out / "sketch_net"),
                                              teacher=base, teacher_weight=1.0, steps=1, lr=0.0, seed=2, **common), progress=False)
        drifts[weight] = last["teacher"]
    assert 0 <= drifts[1e3] < 0.5 * drifts[0.0]


def test_a_teacher_of_another_slot_order_keeps_only_the_slots_that_hold_the_same_part(tmp_path):
    from model.train_sketch import agreeing_slots
    from model.weights import save_weights

    z = torch.zeros(3, 4, 2)
    save_weights({"latents": z, "slot_part": torch.tensor([[0, 1, 2, 3], [0, 0, 1, 2], [0, 1, 2, -1]])},
                 {"ids": ["a", "b", "c"], "categories": ["chair"] * 3}, tmp_path / "old")
    # the new table lists its rows in another order, two legs of "a" swapped, and a row the old one lacks
    save_weights({"latents": z, "slot_part": torch.tensor([[0, 0, 1, 2], [0, 2, 1, 3], [0, 1, 2, 3]])},
                 {"ids": ["b", "a", "d"], "categories": ["chair"] * 3}, tmp_path / "new")
    agree = agreeing_slots(tmp_path / "new", tmp_path / "old")
    assert agree.tolist() == [[True] * 4, [True, False, False, True], [False] * 4]
    with pytest.raises(ValueError, match="teacher_latents"):
        SketchTrainConfig(teacher_latents=str(tmp_path / "old"))


def test_matched_presence_gives_each_slot_the_presence_of_the_same_label_part_it_lies_at():
    from model.train_sketch import matched_presence

    # slots 0-1 a seat in two pieces (label 0), 2-4 three legs (label 1), 5 nothing (-1)
    label = torch.tensor([[0, 0, 1, 1, 1, -1]] * 2)
    table = torch.tensor([[0, 0, 0], [0, 0, 0.1], [1, 0, 0], [0, 0, 1], [-1, 0, 0], [5, 5, 5]], dtype=torch.float32)
    present = torch.tensor([[True, True, False, True, True, False]] * 2)   # the table's leg of slot 2 left out
    # row 0: the network's legs lie where the table's do; row 1: its slot 3 holds the leg at x = 1,
    # its slot 4 the one at z = 1 and its slot 2 the one at x = -1
    mean = torch.stack([table, table[[0, 1, 4, 2, 3, 5]]])
    target = matched_presence(mean, table.expand(2, -1, -1), present, label)
    assert target[0].tolist() == present[0].tolist()
    assert target[1].tolist() == [True, True, True, False, True, False]   # the left-out leg is now slot 3's
    # a label all drawn (or all left out) keeps its targets, wherever its slots lie
    assert matched_presence(mean, table.expand(2, -1, -1), torch.ones(2, 6, dtype=torch.bool), label).all()


def test_presence_training_moves_the_presence_scores_and_nothing_else(corpus, tmp_path):
    train_shape(shape_config(corpus, tmp_path / "shape"), progress=False)
    latents = str(tmp_path / "shape" / "latents")
    net = SketchNetConfig(image=256, patch=32, width=32, heads=2, encoder_layers=1, decoder_layers=1, parts=16, latent=16)
    common = dict(latents=latents, corpora=[str(corpus)], steps=3, batch=4, warmup=1, threads=1)
    train_sketch(SketchTrainConfig(out=str(tmp_path / "base"), net=net, **common), progress=False)
    with pytest.raises(ValueError, match="init"):
        SketchTrainConfig(trained="presence", **common)
    with pytest.raises(ValueError, match="trained"):
        SketchTrainConfig(trained="latents", init=str(tmp_path / "base" / "sketch_net"), **common)
    last = train_sketch(SketchTrainConfig(out=str(tmp_path / "presence"), init=str(tmp_path / "base" / "sketch_net"),
                                          net=SketchNetConfig(**{**vars(net), "presence_layers": 1}), trained="presence",
                                          partial_share=0.5, lr=1e-2, **common), progress=False)
    assert last["loss"] == last["cls"]
    before, _ = load_weights(tmp_path / "base" / "sketch_net")
    after, _ = load_weights(tmp_path / "presence" / "sketch_net")
    moved = {k for k in after if k not in before or not torch.equal(after[k], before[k])}
    assert moved and all(k.startswith(("presence_branch.", "to_presence.")) for k in moved)
    # with the targets matched to the network's own parts (which needs the decoder's Gaussians)
    with pytest.raises(ValueError, match="presence_match"):
        SketchTrainConfig(presence_match=True, **common)
    last = train_sketch(SketchTrainConfig(out=str(tmp_path / "matched"), init=str(tmp_path / "base" / "sketch_net"),
                                          net=SketchNetConfig(**{**vars(net), "presence_layers": 1}), trained="presence",
                                          presence_match=True, decoder=str(tmp_path / "shape" / "shape_decoder"),
                                          partial_share=0.5, lr=1e-2, **common), progress=False)
    assert last["loss"] == last["cls"] and last["cls"] > 0
    # with a grounding head on the branch: the head trains too (at its own rate), and its loss
    # joins L_cls; the latents still do not move
    last = train_sketch(SketchTrainConfig(out=str(tmp_path / "grounded"), init=str(tmp_path / "base" / "sketch_net"),
                                          net=SketchNetConfig(**{**vars(net), "presence_layers": 1, "ground": True}),
                                          trained="presence", ground_weight=0.5, ground_lr=1e-2, partial_share=0.5,
                                          lr=1e-2, **common), progress=False)
    assert last["ground"] > 0 and last["loss"] == pytest.approx(last["cls"] + 0.5 * last["ground"])
    after, _ = load_weights(tmp_path / "grounded" / "sketch_net")
    moved = {k for k in after if k not in before or not torch.equal(after[k], before[k])}
    assert any(k.startswith("to_ground.") for k in moved)
    assert all(k.startswith(("presence_branch.", "to_presence.", "to_ground.")) for k in moved)


def test_batches_draw_the_asked_share_of_partial_sketches():
    partial = torch.zeros(50, dtype=torch.bool)
    partial[[3, 17, 40]] = True
    generator = torch.Generator().manual_seed(0)
    index = draw_batch(partial, 32, 0.5, generator)
    assert len(index) == 32 and partial[index].sum() == 16
    assert set(index[partial[index]].tolist()) <= {3, 17, 40}
    assert len(draw_batch(partial, 32, None, generator)) == 32
    with pytest.raises(ValueError, match="partial_share"):
        draw_batch(torch.zeros(50, dtype=torch.bool), 32, 0.5, generator)


def test_batches_draw_styles_in_proportion_to_their_weights():
    """Sketches 0-9 weigh 3, 10-39 weigh 1: a quarter of the 40 sketches, half the draws.
    Within a partial share the weights apply to each pool alone (even sketches partial: 5 of
    each pool's 20 weigh 3, half its draws again)."""
    weights = torch.tensor([3.0] * 10 + [1.0] * 30)
    generator = torch.Generator().manual_seed(0)
    index = draw_batch(torch.zeros(40, dtype=torch.bool), 4000, None, generator, weights)
    assert abs((index < 10).float().mean().item() - 0.5) < 0.04
    partial = torch.arange(40) % 2 == 0
    index = draw_batch(partial, 4000, 0.25, generator, weights)
    assert partial[index].sum() == 1000
    assert abs((index[partial[index]] < 10).float().mean().item() - 0.5) < 0.06
    assert abs((index[~partial[index]] < 10).float().mean().item() - 0.5) < 0.04


@pytest.mark.parametrize("style_weights", [{"outlines": 2.0}, {"outline": 0.0}, {"outline": float("nan")}, {"outline": "2"}])
def test_a_config_with_bad_style_weights_is_refused(style_weights):
    with pytest.raises(ValueError, match="style_weights"):
        SketchTrainConfig(style_weights=style_weights)


@pytest.mark.parametrize("corpus_weights", [{"data/lamps": 3.0}, {"data/lamp": -1.0}, {"data/lamp": float("inf")}])
def test_a_config_with_bad_corpus_weights_is_refused(corpus_weights):
    with pytest.raises(ValueError, match="corpus_weights"):
        SketchTrainConfig(corpus_weights=corpus_weights)


def test_a_sketch_is_drawn_by_its_styles_weight_times_its_corpuss():
    """A stand-in for SketchSet: only its sketches' styles and corpora count here."""
    from types import SimpleNamespace

    data = SimpleNamespace(styles=["outline", "shaded", "outline", "shaded"],
                           corpora=["data/chair", "data/chair", "data/lamp", "data/lamp"])
    assert draw_weights(data, None, None) is None
    assert draw_weights(data, {"outline": 2.0}, {"data/lamp": 3.0}).tolist() == [2.0, 1.0, 6.0, 3.0]
    assert draw_weights(data, None, {"data/lamp/": 3.0}).tolist() == [1.0, 1.0, 3.0, 3.0]


def test_a_later_style_may_be_weighted():
    config = SketchTrainConfig(styles=["outline", "see_through"], style_weights={"see_through": 2.0})
    assert config.style_weights == {"see_through": 2.0}


def test_augmentation_never_mirrors_a_partial_sketch_nor_thickens_a_shaded_one(tmp_path, monkeypatch):
    folder = tmp_path / "corpus"
    build_corpus(folder, CorpusConfig(counts={"chair": 1}, views=2, styles=("outline", "shaded", "partial"),
                                      styles_per_view=3, uniform_samples=64, near_samples=64, surface_samples=64),
                 workers=1, progress=False)
    save_weights({"latents": torch.zeros(1, 16, 8), "slot_part": torch.zeros(1, 16, dtype=torch.long)},
                 {"ids": ["chair_000000"], "categories": ["chair"]}, tmp_path / "latents")
    data = SketchSet(tmp_path / "latents", [folder])
    assert len(data) == 6 and data.styles.count("shaded") == 2 and data.partial.sum() == 2
    asked = []
    augment = S.augment
    monkeypatch.setattr(S, "augment", lambda image, rng, **options: asked.append(options) or augment(image, rng, **options))
    data.batch(torch.arange(6), np.random.default_rng(0), degrade=0.25)
    # outlines: the defaults (a chance of a flip and of a marker); partial: no flip; shaded: no
    # marker; every style the camera's artefacts at the chance asked
    assert asked == [{"degrade": 0.25, "with_warp": True,
                      **({"flip": 0.0} if style == "partial" else {"bold": 0.0} if style == "shaded" else {})}
                     for style in data.styles]
    asked.clear()
    data.batch(torch.arange(6), np.random.default_rng(0), augment=False)
    assert asked == []


def test_reframed_training_sketches_are_framed_as_inference_frames_its_input(tmp_path):
    from model.pipeline import sketch_input

    folder = tmp_path / "corpus"
    build_corpus(folder, CorpusConfig(counts={"chair": 1}, views=1, styles=("outline", "partial"), styles_per_view=2,
                                      uniform_samples=64, near_samples=64, surface_samples=64), workers=1, progress=False)
    save_weights({"latents": torch.zeros(1, 16, 8), "slot_part": torch.zeros(1, 16, dtype=torch.long)},
                 {"ids": ["chair_000000"], "categories": ["chair"]}, tmp_path / "latents")
    data = SketchSet(tmp_path / "latents", [folder])
    rng = np.random.default_rng(0)
    kept = data.batch(torch.arange(len(data)), rng, augment=False)["sketch"]
    reframed = data.batch(torch.arange(len(data)), rng, augment=False, reframe=True)["sketch"]
    for i in range(len(data)):
        image = cv2.imdecode(data.pngs[i], cv2.IMREAD_GRAYSCALE)
        assert torch.equal(reframed[i], sketch_input(image, len(image))[0])
    # the partial sketch keeps its full sketch's window unless reframed: then its ink fills it
    spans = lambda t: (t[0] > 0.3).nonzero().amax(0) - (t[0] > 0.3).nonzero().amin(0)
    p = data.styles.index("partial")
    assert spans(reframed[p]).max() > spans(kept[p]).max()
    assert spans(reframed[p]).max() >= 0.85 * 256
    # "partial": the partial sketch reframed, the full one in the corpus's framing
    only = data.batch(torch.arange(len(data)), rng, augment=False, reframe="partial")["sketch"]
    assert torch.equal(only[p], reframed[p]) and torch.equal(only[1 - p], kept[1 - p])
    with pytest.raises(ValueError, match="reframe"):
        data.batch(torch.arange(len(data)), rng, augment=False, reframe="full")
    with pytest.raises(ValueError, match="reframe"):
        SketchTrainConfig.from_dict({"reframe": "full"})
    with pytest.raises(ValueError, match="degrade"):
        SketchTrainConfig.from_dict({"degrade": 1.5})


def test_the_augmentation_says_where_each_pixel_went():
    image = np.full((256, 256), 255, np.uint8)
    cv2.circle(image, (60, 90), 3, 0, -1)
    for flip in (0.0, 1.0):
        out, moved = S.augment(image, np.random.default_rng(1), flip=flip, bold=0.0, width=(0, 0), with_warp=True)
        ys, xs = np.nonzero(out < 128)
        went = cv2.perspectiveTransform(np.array([[[60.0, 90.0]]]), moved)[0, 0]
        assert np.hypot(xs.mean() - went[0], ys.mean() - went[1]) < 1.5
    assert (went[0] > 128) == (60 < 128)   # the flipped one went to the other side


def test_grounding_targets_lie_on_their_parts_in_each_sketch_as_the_network_sees_it(tmp_path):
    from model.data.build import framed_render
    from model.data.render import Camera
    from model.data.shapes import generate
    from model.data.surface import shape_mesh
    from model.slots import assign_slots

    folder = tmp_path / "corpus"
    build_corpus(folder, CorpusConfig(counts={"chair": 1}, views=2, styles=("outline", "partial"), styles_per_view=2,
                                      uniform_samples=64, near_samples=64, surface_samples=2048), workers=1, progress=False)
    entry = json.loads((folder / "manifest.jsonl").read_text().splitlines()[0])
    arrays = np.load(folder / "shapes" / f"{entry['id']}.npz")
    _, owner = assign_slots(arrays["surface_points"].astype(np.float32), arrays["surface_part"].astype(np.int64),
                            entry["labels"], entry["instances"], 16)
    latents = {"latents": torch.zeros(1, 16, 8), "slot_part": torch.from_numpy(owner)[None]}
    save_weights(latents, {"ids": [entry["id"]], "categories": ["chair"]}, tmp_path / "latents")
    data = SketchSet(tmp_path / "latents", [folder], grounding=True)
    assert data.grounded.all()
    # in the corpus's framing: each slot's target lies in the box of its part's pixels in the
    # render the sketches were drawn from (framed by the renderer, not by the targets' code)
    mesh = shape_mesh(generate("chair", entry["seed"]), 129)
    kept = data.batch(torch.arange(len(data)), np.random.default_rng(0), augment=False)
    checked = 0
    for i, s in enumerate(entry["sketches"]):
        render = framed_render(mesh, Camera(**entry["views"][s["view"]]), 256)[0]
        for slot, part in enumerate(owner):
            ys, xs = np.nonzero(render.part == part)
            if len(xs) < 50:   # hidden from this view
                continue
            x, y = (kept["ground"][i, slot].numpy() + 1) * 128
            assert xs.min() - 6 <= x <= xs.max() + 6 and ys.min() - 6 <= y <= ys.max() + 6
            checked += 1
    assert checked >= len(entry["sketches"]) * len(set(owner)) // 2
    # partial sketches framed as inference frames them: the targets of the drawn parts move
    # with the ink, into the box of the reframed sketch's ink; full sketches give no target
    framed = data.batch(torch.arange(len(data)), np.random.default_rng(0), augment=False, reframe="partial")
    p = data.styles.index("partial")
    ys, xs = np.nonzero(framed["sketch"][p, 0].numpy() > 0.3)
    drawn = framed["ground"][p][framed["present"][p]].numpy()
    x, y = (drawn[:, 0] + 1) * 128, (drawn[:, 1] + 1) * 128
    assert (x >= xs.min() - 6).all() and (x <= xs.max() + 6).all() and (y >= ys.min() - 6).all() and (y <= ys.max() + 6).all()
    assert framed["grounded"][p].all() and not framed["grounded"][1 - p].any()
    with pytest.raises(ValueError, match="set net.ground"):
        SketchTrainConfig(ground_weight=1.0)


def test_a_view_whose_full_sketches_reach_the_border_is_a_cut_one():
    whole, cut = np.full((256, 256), 255, np.uint8), np.full((256, 256), 255, np.uint8)
    cv2.rectangle(whole, (40, 20), (200, 236), 0, 2)
    cv2.line(cut, (0, 100), (120, 100), 0, 2)                     # leaves the image on the left
    sketches = [("outline", whole), ("abstract", cut), ("outline", whole), ("partial", cut), ("stick", whole)]
    pngs = [encode_png(image) for _, image in sketches]
    entry = {"sketches": [{"view": v, "style": style} for v, (style, _) in zip((0, 0, 1, 1, 2), sketches)]}
    # view 0: one of its full sketches is cut; view 1: only a partial one reaches the border
    # (it may draw a part near the margin of its full sketch's window); view 2: whole
    assert cut_views(entry, sketch_arrays(pngs)) == {0}


def test_a_corpus_built_from_close_narrow_cameras_has_no_cut_view(tmp_path):
    folder = tmp_path / "corpus"
    build_corpus(folder, CorpusConfig(counts={"chair": 1}, views=3, distance=(2.2, 2.2), fov=(30.0, 30.0),
                                      styles=("outline", "abstract"), styles_per_view=2,
                                      uniform_samples=64, near_samples=64, surface_samples=64), workers=1, progress=False)
    save_weights({"latents": torch.zeros(1, 16, 8), "slot_part": torch.zeros(1, 16, dtype=torch.long)},
                 {"ids": ["chair_000000"], "categories": ["chair"]}, tmp_path / "latents")
    every = SketchSet(tmp_path / "latents", [folder])
    assert len(SketchSet(tmp_path / "latents", [folder], whole_views=True)) == len(every) == 6
    for png in every.pngs:
        ink = cv2.imdecode(png, cv2.IMREAD_GRAYSCALE) < 128
        rows, cols = np.nonzero(ink.any(1))[0], np.nonzero(ink.any(0))[0]
        assert min(rows[0], cols[0], 255 - rows[-1], 255 - cols[-1]) >= 8   # the margin, not the edge


def test_the_sketches_of_an_added_view_train_only_where_the_config_names_it(tmp_path):
    from model.data.build import AddedView, add_view

    folder = tmp_path / "corpus"
    build_corpus(folder, CorpusConfig(counts={"airplane": 1}, views=1, styles=("outline",), styles_per_view=1,
                                      uniform_samples=64, near_samples=64, surface_samples=64), workers=1, progress=False)
    add_view(folder, AddedView("plan", (170, 190), (80, 90)), workers=1, progress=False)
    save_weights({"latents": torch.zeros(1, 16, 8), "slot_part": torch.zeros(1, 16, dtype=torch.long)},
                 {"ids": ["airplane_000000"], "categories": ["airplane"]}, tmp_path / "latents")
    every = SketchSet(tmp_path / "latents", [folder])
    own = SketchSet(tmp_path / "latents", [folder], views=[])
    assert (len(every), len(own), len(SketchSet(tmp_path / "latents", [folder], views=["plan"]))) == (3, 1, 3)
    # the corpus's own sketch is the one kept, byte for byte
    assert np.array_equal(own.pngs[0], every.pngs[0]) and own.styles == ["outline"]
    assert every.corpora == [str(folder)] * 3   # what SketchTrainConfig.corpus_weights weighs by
    assert len(SketchSet(tmp_path / "latents", [folder], views=["elevation"])) == 1   # a name the corpus lacks adds nothing
    with pytest.raises(ValueError, match="views"):
        SketchSet(tmp_path / "latents", [folder], styles=("freehand",), views=[])
    # by corpus: the named corpus takes its own list, the others `views`
    assert len(SketchSet(tmp_path / "latents", [folder], views=[], corpus_views={str(folder): ["plan"]})) == 3
    assert len(SketchSet(tmp_path / "latents", [folder], corpus_views={str(folder): []})) == 1
    assert len(SketchSet(tmp_path / "latents", [folder], views=[], corpus_views={"data/elsewhere": ["plan"]})) == 1
    with pytest.raises(ValueError, match="corpus_views wants one of"):
        SketchTrainConfig(corpora=["data/airplane"], corpus_views={"data/lamp": ["plan"]})
    with pytest.raises(ValueError, match="corpus_views wants one of"):
        SketchTrainConfig(corpora=["data/airplane"], corpus_views={"data/airplane": "plan"})
