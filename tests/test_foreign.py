"""The chairs the generator does not make (model/data/foreign.py) and `sens eval foreign`,
on the shipped networks."""
import cv2
import numpy as np
import pytest

from backend.cli import main
from conftest import assert_canonical
from model.data.foreign import DESIGNS, foreign_chair, foreign_chairs
from model.data.shapes import category_module


def test_foreign_chairs_are_canonical_labelled_chairs_of_no_generator_family():
    shapes = foreign_chairs()
    assert [s.family for s in shapes] == list(DESIGNS) and len(shapes) >= 10
    assert not set(DESIGNS) & set(category_module("chair").FAMILIES)
    for shape in shapes:
        assert shape.category == "chair"
        assert_canonical(shape)
    # each design is its own shape, the same every time
    p = np.random.default_rng(0).uniform(-1, 1, (4000, 3)).astype(np.float32)
    inside = [s.sdf(p) < 0 for s in shapes]
    assert all((a != b).mean() > 0.01 for i, a in enumerate(inside) for b in inside[i + 1:])
    np.testing.assert_array_equal(foreign_chair("egg_chair").sdf(p), shapes[list(DESIGNS).index("egg_chair")].sdf(p))
    with pytest.raises(ValueError, match="no foreign chair 'sofa'"):
        foreign_chair("sofa")


def test_sens_eval_foreign_scores_the_designs_beside_generated_chairs(tmp_path, capsys):
    gallery = tmp_path / "gallery.png"
    assert main(["eval", "foreign", "--designs", "three_legged_stool", "--views", "1", "--generated", "1", "--wide", "1",
                 "--varied", "1", "--lounge", "1", "--styles", "outline", "--points", "2000", "--gallery", str(gallery)]) == 0
    out = capsys.readouterr().out
    assert "command: sens eval foreign --model auto --designs three_legged_stool --views 1 --generated 1 --wide 1 --varied 1 --lounge 1" in out
    rows = {line.split(" | ")[0].strip("| *"): line.split(" | ")[1:] for line in out.splitlines()
            if line.startswith("| ") and not line.startswith("| shape")}
    assert set(rows) == {"three_legged_stool", "foreign chairs, all", "generated chairs (1)", "wide generated chairs (1)",
                         "varied generated chairs (1)", "lounge generated chairs (1)"}
    assert len({tuple(rows[f"{kind}generated chairs (1)"]) for kind in ("", "wide ", "varied ", "lounge ")}) == 4
    assert rows["three_legged_stool"] == rows["foreign chairs, all"]     # one design: the set is that design
    iou, cd, mean_iou = (lambda r: (float(r[1]), float(r[2]), float(r[4])))(rows["generated chairs (1)"])
    assert 0 <= mean_iou < iou <= 1 and cd > 0      # the network beats the mean chair on a chair like its corpus's
    assert rows["generated chairs (1)"][-1].strip(" |") in ("0%", "100%")   # auto named the category
    image = cv2.imread(str(gallery), cv2.IMREAD_GRAYSCALE)
    assert image.shape == (160, 2 * 3 * 160) and image[:, :480].min() < 100   # sketch, output, truth; one design
    assert image[:, 480:].min() == 255                                        # and an empty cell beside it
    # --rear: the same design drawn from behind, a view the corpus's cameras never take
    assert main(["eval", "foreign", "--designs", "three_legged_stool", "--views", "1", "--generated", "0",
                 "--styles", "outline", "--points", "2000", "--rear"]) == 0
    out = capsys.readouterr().out
    assert "--styles outline --rear" in out
    behind = [line.split(" | ")[1:] for line in out.splitlines() if line.startswith("| three_legged_stool")]
    assert len(behind) == 1 and behind[0] != rows["three_legged_stool"]


@pytest.mark.parametrize("flags, message", [
    (["--designs", "sofa"], "no design 'sofa'"),
    (["--styles", "shaded"], "unknown style 'shaded'"),
    (["--points", "10"], "--points must be 1000 or more"),
])
def test_sens_eval_foreign_refuses_bad_options_before_any_work(flags, message):
    with pytest.raises(SystemExit, match=message):
        main(["eval", "foreign", "--generated", "0", *flags])


@pytest.mark.parametrize("flags", [["--views", "0"], ["--wide", "-1"], ["--varied", "-1"], ["--lounge", "-1"]])
def test_sens_eval_foreign_counts_out_of_range_are_usage_errors(flags, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["eval", "foreign", "--generated", "0", *flags])
    assert exit_.value.code == 2 and "must be at least" in capsys.readouterr().err


def test_each_round_of_designs_is_scored_apart_as_well():
    from model.data.foreign import ROUNDS
    from model.eval_foreign import markdown

    assert sorted(n for names in ROUNDS.values() for n in names) == sorted(DESIGNS) and len(ROUNDS[48]) == 11
    rows = [{"set": "foreign", "name": name, "style": "outline", "method": method, "cd": 0.01, "emd": 0.1,
             "iou": iou if method == "sens" else 0.0, "f": 0.5}
            for name, iou in (("monobloc", 0.4), ("wassily_chair", 0.2), ("barcelona_chair", 0.1), ("papasan", 0.3))
            for method in ("sens", "mean")]
    table = {line.split(" | ")[0].strip("| *"): line.split(" | ")[1] for line in markdown(rows, ("outline",)).splitlines()[2:]}
    assert table == {"monobloc": "0.400", "wassily_chair": "0.200", "barcelona_chair": "0.100", "papasan": "0.300",
                     "foreign chairs, all": "0.250", "foreign chairs of session 48 (1)": "0.400",
                     "foreign chairs of session 49 (2)": "0.150", "foreign chairs of session 50 (1)": "0.300"}
    assert "session" not in markdown(rows[2:6], ("outline",))   # one round only: no split
