"""The chairs the generator does not make (model/data/foreign.py) and `sens eval foreign`,
on the shipped networks."""
import cv2
import numpy as np
import pytest

from backend.cli import main
from model.data.foreign import DESIGNS, foreign_chair, foreign_chairs
from model.data.shapes import LABELS, category_module
from model.data.surface import shape_mesh


def test_foreign_chairs_are_canonical_labelled_chairs_of_no_generator_family():
    shapes = foreign_chairs()
    assert [s.family for s in shapes] == list(DESIGNS) and len(shapes) >= 10
    assert not set(DESIGNS) & set(category_module("chair").FAMILIES)
    for shape in shapes:
        assert shape.category == "chair" and all(label in LABELS for label in shape.labels)
        for label in set(shape.labels):  # instances of a label are numbered 0..k-1
            assert sorted(p.instance for p in shape.parts if p.label == label) == list(range(shape.labels.count(label)))
        mesh = shape_mesh(shape, 129)
        lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
        assert np.max(hi - lo) == pytest.approx(1.8, abs=0.02), shape.family   # longest side 1.8
        np.testing.assert_allclose((lo + hi) / 2, 0, atol=0.02)
        assert lo[1] < -0.3, shape.family                                       # it stands on the floor, +y up
        owned = np.bincount(mesh.face_part, minlength=len(shape.parts))
        assert (owned > 0).all(), f"{shape.family}: a part owns no surface"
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
                 "--varied", "1", "--styles", "outline", "--points", "2000", "--gallery", str(gallery)]) == 0
    out = capsys.readouterr().out
    assert "command: sens eval foreign --model auto --designs three_legged_stool --views 1 --generated 1 --wide 1 --varied 1" in out
    rows = {line.split(" | ")[0].strip("| *"): line.split(" | ")[1:] for line in out.splitlines()
            if line.startswith("| ") and not line.startswith("| shape")}
    assert set(rows) == {"three_legged_stool", "foreign chairs, all", "generated chairs (1)", "wide generated chairs (1)",
                         "varied generated chairs (1)"}
    assert len({tuple(rows[f"{kind}generated chairs (1)"]) for kind in ("", "wide ", "varied ")}) == 3
    assert rows["three_legged_stool"] == rows["foreign chairs, all"]     # one design: the set is that design
    iou, cd, mean_iou = (lambda r: (float(r[1]), float(r[2]), float(r[4])))(rows["generated chairs (1)"])
    assert 0 <= mean_iou < iou <= 1 and cd > 0      # the network beats the mean chair on a chair like its corpus's
    assert rows["generated chairs (1)"][-1].strip(" |") in ("0%", "100%")   # auto named the category
    image = cv2.imread(str(gallery), cv2.IMREAD_GRAYSCALE)
    assert image.shape == (160, 2 * 3 * 160) and image[:, :480].min() < 100   # sketch, output, truth; one design
    assert image[:, 480:].min() == 255                                        # and an empty cell beside it


@pytest.mark.parametrize("flags, message", [
    (["--designs", "sofa"], "no design 'sofa'"),
    (["--styles", "shaded"], "unknown style 'shaded'"),
    (["--views", "0"], "--views must be 1 or more"),
    (["--wide", "-1"], "--wide and --varied 0 or more"),
    (["--varied", "-1"], "--wide and --varied 0 or more"),
])
def test_sens_eval_foreign_refuses_bad_options_before_any_work(flags, message):
    with pytest.raises(SystemExit, match=message):
        main(["eval", "foreign", "--generated", "0", *flags])


def test_the_later_designs_are_scored_apart_from_the_earlier_ones_as_well():
    from model.data.foreign import LATER
    from model.eval_foreign import markdown

    assert set(LATER) < set(DESIGNS) and len(DESIGNS) - len(LATER) == 11
    rows = [{"set": "foreign", "name": name, "style": "outline", "method": method, "cd": 0.01, "emd": 0.1,
             "iou": iou if method == "sens" else 0.0, "f": 0.5}
            for name, iou in (("monobloc", 0.4), ("wassily_chair", 0.2), ("barcelona_chair", 0.1)) for method in ("sens", "mean")]
    table = {line.split(" | ")[0].strip("| *"): line.split(" | ")[1] for line in markdown(rows, ("outline",)).splitlines()[2:]}
    assert table == {"monobloc": "0.400", "wassily_chair": "0.200", "barcelona_chair": "0.100", "foreign chairs, all": "0.233",
                     "foreign chairs, the 1 earlier": "0.400", "foreign chairs, the 2 later": "0.150"}
    assert "earlier" not in markdown(rows[2:], ("outline",))   # later designs only: no split
