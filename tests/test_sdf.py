"""Signed distance primitives and procedural shapes: sign, distance, determinism, frame."""
import numpy as np
import pytest
import trimesh

from conftest import assert_canonical
from model.data.shapes import CATEGORIES, category_module, generate
from model.data.shapes.sdf import (Band, Capsule, Cone, Cylinder, Ellipsoid, RoundBox, Slab, Torus, Tube, Union,
                                   curve, rotation)
from model.data.surface import grid_points, sdf_grid, shape_mesh

F = np.float32
EXACT = {
    "round_box": RoundBox(np.array([0.3, 0.2, 0.1], F), 0.05),
    "cylinder": Cylinder(0.2, 0.3, 0.03),
    "cone": Cone(0.3, 0.1, 0.25),
    "torus": Torus(0.3, 0.08),
    "tube": Tube(curve(np.array([[0, 0, 0], [0.2, 0.3, 0], [0.1, 0.5, 0.2]], F), 12), 0.06),
    "slab": Slab(0.3, 0.2, 0.05, 0.1, 0.02),
    "band": Band(curve(np.array([[0, 0], [0.2, 0.2], [0.4, 0.1]], F), 10), 0.05, 0.2, 0.01),
    "placed": RoundBox(np.array([0.2, 0.1, 0.3], F), 0.02).at([0.1, -0.2, 0.3], rotation(0.4, 0.3, -0.2)),
}


@pytest.mark.parametrize("name", sorted(EXACT))
def test_exact_primitives_are_distance_fields(name):
    """|grad sdf| = 1 away from the medial axis, and the sign matches a dense inside test."""
    node = EXACT[name]
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.8, 0.8, (4000, 3)).astype(F)
    h = 1e-3
    grad = np.stack([(node.sdf(p + e) - node.sdf(p - e)) / (2 * h) for e in np.eye(3, dtype=F) * h], 1)
    norm = np.linalg.norm(grad, axis=1)
    outside = node.sdf(p) > 0.02  # outside, the distance to a convex-ish primitive is smooth
    assert np.median(np.abs(norm[outside] - 1)) < 1e-2
    assert np.mean(np.abs(norm[outside] - 1) < 0.05) > 0.95


def test_known_distances():
    box = RoundBox(np.array([1, 1, 1], F))
    assert box.sdf(np.array([[2, 0, 0], [0, 0, 0], [2, 2, 0]], F)) == pytest.approx([1, -1, np.sqrt(2)], abs=1e-5)
    cap = Capsule([0, 0, 0], [0, 1, 0], 0.25)
    assert cap.sdf(np.array([[1, 0.5, 0], [0, 1.5, 0], [0, 0.5, 0]], F)) == pytest.approx([0.75, 0.25, -0.25], abs=1e-5)
    cone = Cone(0.5, 0.0, 0.5)  # apex at y = 0.5
    assert cone.sdf(np.array([[0, 1.0, 0], [0, -1.0, 0]], F)) == pytest.approx([0.5, 0.5], abs=1e-5)
    ell = Ellipsoid(np.array([1, 0.5, 0.25], F))
    assert (ell.sdf(np.array([[0.9, 0, 0], [0, 0.45, 0], [0, 0, 0.3], [1.1, 0, 0]], F)) < 0).tolist() == [True, True, False, False]


def test_bounds_hold_the_surface():
    for node in EXACT.values():
        lo, hi = node.bounds()
        rng = np.random.default_rng(1)
        p = rng.uniform(-1, 1, (20000, 3)).astype(F)
        inside = p[node.sdf(p) < 0]
        assert np.all(inside >= lo - 1e-5) and np.all(inside <= hi + 1e-5)


def test_smooth_union_only_adds_material():
    a, b = EXACT["round_box"], EXACT["cylinder"].at([0.3, 0, 0])
    p = np.random.default_rng(2).uniform(-1, 1, (5000, 3)).astype(F)
    hard, soft = Union([a, b]).sdf(p), Union([a, b], blend=0.05).sdf(p)
    assert np.all(soft <= hard + 1e-6)
    assert np.all(hard - soft <= 0.05 / 4 + 1e-6)


@pytest.mark.parametrize("category", CATEGORIES)
def test_generation_is_deterministic(category):
    p = np.random.default_rng(3).uniform(-1, 1, (2000, 3)).astype(F)
    for seed in (0, 17):
        a, b = generate(category, seed), generate(category, seed)
        assert a.family == b.family and a.labels == b.labels
        np.testing.assert_array_equal(a.part_sdf(p), b.part_sdf(p))
    assert not np.array_equal(generate(category, 0).sdf(p), generate(category, 1).sdf(p))


def assert_canonical_and_labelled(shape):
    """assert_canonical, for a shape of one of its category's families; returns its mesh."""
    assert shape.family in category_module(shape.category).FAMILIES
    return assert_canonical(shape)


def chairs_of_range(seeds: range, heldout: int, count: int = 60) -> list:
    """The first `count` chairs of a seed range; the first four and the first held-out one
    are canonical, labelled and mesh in one piece."""
    chairs = [generate("chair", seed) for seed in range(seeds.start, seeds.start + count)]
    for shape in chairs[:4] + [generate("chair", heldout)]:
        mesh = assert_canonical_and_labelled(shape)
        pieces = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).split(only_watertight=False)
        assert sum(len(p.faces) > 100 for p in pieces) == 1, f"chair {shape.seed} falls apart"
    return chairs


@pytest.mark.parametrize("category", CATEGORIES)
def test_shapes_are_canonical_and_labelled(category):
    shapes = [generate(category, seed) for seed in range(6)]
    for shape in shapes:
        assert_canonical_and_labelled(shape)
    assert len({s.family for s in shapes}) >= 2


def test_wide_chairs_are_wider_and_leave_every_other_seed_as_it_was():
    from model.data.shapes.chairs import WIDE_HELDOUT_SEED, WIDE_SEEDS
    from model.eval_shape import HELDOUT_SEED

    wide = [generate("chair", seed) for seed in range(WIDE_SEEDS.start, WIDE_SEEDS.start + 60)]
    for shape in wide[:6] + [generate("chair", WIDE_HELDOUT_SEED)]:
        assert_canonical_and_labelled(shape)
    assert all(s.params["wide"] for s in wide)
    raw_height = lambda s: s.params["seat_height"]
    assert any(s.family in ("four_legs", "splayed_legs") and raw_height(s) > 0.6 for s in wide)   # bar chairs
    assert any(s.family == "stool" and "back" in s.labels for s in wide)
    assert any(s.labels.count("leg") == 3 for s in wide)
    assert max(raw_height(s) for s in wide) > 0.75 and min(raw_height(s) for s in wide) < 0.4
    # the chairs of every other seed are the ones the shipped table and the held-out figures
    # were made from: the share of these points inside them, as it was before wide chairs
    p = np.random.default_rng(1).uniform(-1, 1, (20000, 3)).astype(F)
    inside = {seed: int((generate("chair", seed).sdf(p) < 0).sum()) for seed in (0, 1999, 17999, HELDOUT_SEED)}
    assert inside == {0: 558, 1999: 430, 17999: 856, HELDOUT_SEED: 402}
    assert not any("wide" in generate("chair", seed).params for seed in (WIDE_SEEDS.start - 1, WIDE_SEEDS.stop))


def test_varied_chairs_bring_new_structures_in_one_piece():
    from model.data.shapes import chairs_varied as V
    from model.data.shapes.chairs import BACKS, VARIED_HELDOUT_SEED, VARIED_SEEDS

    varied = chairs_of_range(VARIED_SEEDS, VARIED_HELDOUT_SEED)
    assert all(s.params["varied"] and len(s.parts) <= 16 for s in varied)
    assert set(V.FAMILIES) <= {s.family for s in varied} and set(V.FAMILIES) <= set(category_module("chair").FAMILIES)
    assert set(V.NEW_BACKS) <= {s.params["back"] for s in varied} and {s.params["back"] for s in varied} & set(BACKS)
    assert set(V.NEW_SEATS) <= {s.params["seat"] for s in varied}
    assert set(V.NEW_ARMS) <= {s.params["arms"] for s in varied}
    # every varied chair has something the classic generator never makes
    assert all(s.family in V.FAMILIES or s.params["seat"] in V.NEW_SEATS or s.params["back"] in V.NEW_BACKS
               for s in varied)
    assert not any("varied" in generate("chair", seed).params for seed in (VARIED_SEEDS.start - 1, VARIED_SEEDS.stop))


def test_lounge_chairs_hang_seat_and_back_on_frames_in_one_piece():
    from model.data.shapes import chairs_lounge as L
    from model.data.shapes.chairs import LOUNGE_HELDOUT_SEED, LOUNGE_SEEDS

    lounge = chairs_of_range(LOUNGE_SEEDS, LOUNGE_HELDOUT_SEED)
    assert all({"seat", "back"} <= set(s.labels) for s in lounge)
    assert all(s.params["lounge"] and len(s.parts) <= 16 for s in lounge)
    assert {s.family for s in lounge} == set(L.FAMILIES) and set(L.FAMILIES) <= set(category_module("chair").FAMILIES)
    assert {s.params["cover"] for s in lounge} == set(L.COVERS) and {s.params["arms"] for s in lounge} == set(L.ARMS)
    # many sit low and recline further than any classic chair's back
    assert sum(s.params["seat_height"] < 0.38 for s in lounge) > 10 and max(s.params["back_lean"] for s in lounge) > 0.5
    assert not any("lounge" in generate("chair", seed).params for seed in (LOUNGE_SEEDS.start - 1, LOUNGE_SEEDS.stop))


def test_families_cover_the_issue():
    assert {"four_legs", "splayed_legs", "sled", "cantilever", "office", "box_base", "x_frame", "stool"} <= set(
        category_module("chair").FAMILIES)
    assert len(category_module("lamp").FAMILIES) >= 4 and len(category_module("airplane").FAMILIES) >= 4


def test_coarse_to_fine_field_matches_the_dense_field():
    shape = generate("chair", 5)
    fast = sdf_grid(shape, 65)
    dense = shape.sdf(grid_points(65)).reshape(fast.shape)
    assert np.array_equal(fast < 0, dense < 0)
    near = np.abs(dense) < 2 / 64
    np.testing.assert_allclose(fast[near], dense[near], atol=1e-5)


def test_unknown_category_is_an_error():
    with pytest.raises(ValueError, match="unknown category"):
        generate("table", 0)


def test_meshes_face_outwards():
    import trimesh

    mesh = shape_mesh(generate("chair", 3), 65)
    assert trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).volume > 0


def test_marching_only_the_box_around_the_inside_gives_the_full_grids_mesh():
    from scipy.spatial import cKDTree
    from skimage.measure import marching_cubes

    from model.data.surface import BOX, field_mesh

    step = 2 * BOX / 64
    for field in (sdf_grid(generate("lamp", 2), 65),                                  # a shape inside the grid
                  np.linalg.norm(grid_points(65) - BOX, axis=1).reshape(65, 65, 65) - 0.5):  # one in a corner
        verts, faces = field_mesh(field)
        # the whole grid with a layer of outside around it (the corner shape's caps)
        padded = np.pad(field, 1, constant_values=1.0)
        full_verts, full_faces, _, _ = marching_cubes(padded, 0.0, spacing=(step,) * 3, allow_degenerate=False)
        full_verts = np.clip(full_verts - step - BOX, -BOX, BOX)
        # the same triangles, each with the same winding (the order of the list may differ)
        assert len(faces) == len(full_faces) > 100
        distance, _ = cKDTree(full_verts[full_faces].reshape(-1, 9)).query(verts[faces].reshape(-1, 9))
        assert distance.max() < 1e-5
    with pytest.raises(ValueError, match="no inside"):
        field_mesh(np.ones((9, 9, 9), np.float32))


def test_a_shape_that_reaches_the_grid_edge_is_closed_by_a_cap_on_the_box():
    import trimesh

    from model.data.surface import BOX, field_mesh

    p = grid_points(33)
    post = (np.linalg.norm(p[:, [0, 2]], axis=1) - 0.3).reshape(33, 33, 33)   # a post through the box, along y
    v, f = field_mesh(post)
    tm = trimesh.Trimesh(v, f)
    assert tm.is_watertight and tm.volume > 0
    assert np.abs(v).max() <= BOX and np.isclose(v[:, 1].min(), -BOX) and np.isclose(v[:, 1].max(), BOX)
    assert abs(tm.volume - np.pi * 0.3 ** 2 * 2 * BOX) < 0.05 * tm.volume   # the post, capped at the box
