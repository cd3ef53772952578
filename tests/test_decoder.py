"""Shape decoder on a tiny config: shapes, valid Gaussians, learning, meshing, export."""
import json
from dataclasses import replace

import numpy as np
import pytest
import torch
import trimesh

from model.decoder import EMPTY, UNREACHED, ShapeDecoderConfig, build_decoder, grow_octaves, orthonormal
from model.meshing import Cancelled, LatentMesher, export_mesh, off_the_level, part_colours, refine_occupancy
from model.data.surface import BOX, Mesh, field_mesh, grid_points
from model.slots import assign_slots, slot_moments
from model.watertight import _pairs_across_solid, is_closed, split_pinches, split_shared_edges

TINY = ShapeDecoderConfig(parts=4, latent=16, width=32, heads=2, frequencies=3, hidden=32, hidden_layers=2)


def test_forward_shapes_and_valid_gaussians():
    torch.manual_seed(0)
    net = build_decoder(TINY)
    z = torch.randn(3, 4, 16)
    x = torch.rand(3, 50, 3) * 2 - 1
    logits, g = net(z, x)
    assert logits.shape == (3, 50)
    assert g.mean.shape == (3, 4, 3) and g.axes.shape == (3, 4, 3, 3) and g.eigen.shape == (3, 4, 3)
    eye = torch.eye(3).expand(3, 4, 3, 3)
    torch.testing.assert_close(g.axes.transpose(-1, -2) @ g.axes, eye, atol=1e-5, rtol=0)
    assert torch.det(g.axes).sub(1).abs().max() < 1e-5          # proper rotations
    assert (g.eigen > 0).all()
    torch.testing.assert_close(g.weight.sum(-1), torch.ones(3))
    film, g2, present = net.mix(z)
    logits2, parts = net.occupancy(film, g2, present, x, with_parts=True)
    assert parts.shape == (3, 50, 4)
    # a part's field exists exactly inside its window; the shape is their smooth union
    inside = g2.mahalanobis(x) < TINY.window ** 2
    assert inside.any() and not inside.all()
    assert torch.equal(parts > UNREACHED, inside)
    held = inside.any(-1)
    torch.testing.assert_close(logits2[held], torch.logsumexp(parts, -1)[held])
    assert (logits2[~held] == EMPTY).all()
    torch.testing.assert_close(logits2, logits)
    with torch.no_grad():   # inference modulates pairs sorted by part, training gathers per pair: same field
        torch.testing.assert_close(net(z, x)[0], logits.detach(), atol=1e-5, rtol=1e-5)


def test_absent_parts_hold_no_point_and_get_no_weight():
    net = build_decoder(TINY)
    z = torch.randn(1, 4, 16)
    present = torch.tensor([[True, False, True, True]])
    film, g, present = net.mix(z, present)
    _, parts = net.occupancy(film, g, present, torch.rand(1, 200, 3) - 0.5, with_parts=True)
    assert torch.isinf(parts[..., 1]).all() and (parts[..., 0] > UNREACHED).any() and g.weight[0, 1] == 0


def test_a_part_latent_changes_the_shape_only_inside_its_window():
    torch.manual_seed(4)
    net = build_decoder(TINY)
    z = torch.randn(1, 4, 16)
    other = z.clone()
    other[0, 2] = torch.randn(16)
    x = torch.rand(1, 4000, 3) * 2 - 1
    with torch.no_grad():
        a, ga = net(z, x)
        b, gb = net(other, x)
    changed = (a - b).abs()[0] > 0
    window = (ga.mahalanobis(x)[0, :, 2] < TINY.window ** 2) | (gb.mahalanobis(x)[0, :, 2] < TINY.window ** 2)
    assert changed.any() and not changed[~window].any()


def test_a_support_nearer_than_the_window_cuts_every_part_field_there():
    torch.manual_seed(4)
    wide, near = build_decoder(TINY), build_decoder(replace(TINY, support=2.0))
    near.load_state_dict(wide.state_dict())
    z, x = torch.randn(1, 4, 16), torch.rand(1, 4000, 3) * 2 - 1
    with torch.no_grad():
        (a, g), (b, _) = wide(z, x), near(z, x)
    r2 = g.mahalanobis(x)[0]                                      # (N, m) in standard deviations squared
    within = (r2 < 4.0).any(-1)
    alike = ((r2 < 4.0) | (r2 >= TINY.window ** 2)).all(-1)      # no part has the point between 2 and 3 sigma
    assert alike.sum() > 100 and torch.equal(a[0, alike], b[0, alike])
    assert (b[0, ~within] == EMPTY).all() and (a[0, ~within] != EMPTY).any()   # beyond 2 sigma of every part: empty


def test_more_octaves_grown_from_fewer_give_the_same_field_and_then_learn_their_own():
    torch.manual_seed(5)
    few, more = build_decoder(TINY), build_decoder(replace(TINY, frequencies=5))
    state = few.state_dict()
    state["fields.point_in.weight"] = grow_octaves(state["fields.point_in.weight"], 3, 5)
    more.load_state_dict(state)
    z, x = torch.randn(1, 4, 16), torch.rand(1, 3000, 3) * 2 - 1
    a, _ = few(z, x)
    b, _ = more(z, x)
    torch.testing.assert_close(a, b)
    b.sum().backward()   # the new octaves' columns are not stuck at zero: they get a gradient
    grad = more.fields.point_in.weight.grad
    assert grad[:, 3 + 3 * 5:].abs().sum() > 0 and grad[:, 3:3 + 3 * 5].unflatten(1, (3, 5))[:, :, 3:].abs().sum() > 0
    with pytest.raises(ValueError, match="shrink"):
        grow_octaves(state["fields.point_in.weight"], 5, 3)


def test_inference_path_gives_the_training_paths_logits():
    """The no-grad path (pairs sorted by part, biases folded into the modulation, the nearest
    windows chosen only where a point has more than `neighbours`) against the per-pair path."""
    torch.manual_seed(3)
    for neighbours in (4, 2):     # 2: some points lie in more windows than they may ask
        net = build_decoder(replace(TINY, neighbours=neighbours))
        z = torch.randn(2, 4, 16) * 0.3
        x = torch.rand(2, 3000, 3) * 1.6 - 0.8
        film, g, present = net.mix(z)
        windows = (((g.local(x) / TINY.window) ** 2).sum(-1) < 1).sum(-1)
        assert windows.max() > neighbours or neighbours == 4   # the choosing branch runs
        with torch.no_grad():
            fast, fast_parts = net.occupancy(film, g, present, x, with_parts=True)
        slow, slow_parts = net.occupancy(film, g, present, x, with_parts=True)
        held = fast > EMPTY
        assert held.float().mean() > 0.2                      # points inside some window were compared
        assert torch.allclose(fast, slow.detach(), atol=1e-5)
        assert torch.allclose(fast_parts, slow_parts.detach(), atol=1e-5)


def test_under_bfloat16_autocast_the_gaussians_stay_float32_and_the_field_close():
    """Training steps run the networks in bfloat16 autocast; the Gaussians, which place every
    point in its parts' frames, must not (bfloat16 keeps 3 significant digits of a mean)."""
    torch.manual_seed(5)
    net = build_decoder(TINY)
    z = torch.randn(2, 4, 16) * 0.3
    x = torch.rand(2, 2000, 3) * 1.6 - 0.8
    exact, g = net(z, x)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        fast, g16 = net(z, x)
        u = g16.local(x)
    assert g16.mean.dtype == u.dtype == fast.dtype == torch.float32
    torch.testing.assert_close(g16.mean, g.mean)
    torch.testing.assert_close(u, g.local(x))
    held = exact > EMPTY
    assert torch.equal(fast > EMPTY, held) and held.float().mean() > 0.2
    assert (fast - exact).abs().max() < 0.1 and not torch.equal(fast, exact)   # the MLP did run in bfloat16


def test_orthonormal_of_degenerate_input_is_finite():
    r = orthonormal(torch.tensor([[1.0, 0, 0, 2.0, 0, 0]]))  # parallel vectors
    assert torch.isfinite(r).all()


def test_a_few_steps_lower_the_loss():
    torch.manual_seed(1)
    net = build_decoder(TINY)
    z = torch.randn(2, 4, 16, requires_grad=True)
    x = torch.rand(2, 512, 3) * 2 - 1
    inside = (x.norm(dim=-1) < 0.5).float()
    opt = torch.optim.Adam(list(net.parameters()) + [z], lr=3e-3)
    first = None
    for _ in range(60):
        logits, _ = net(z, x)
        loss = torch.nn.functional.binary_cross_entropy_with_logits(logits, inside)
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = first if first is not None else loss.item()
    assert loss.item() < 0.7 * first


def test_coarse_to_fine_meshing_of_a_sphere_is_watertight_and_exact():
    asked = []

    def ball(p):
        asked.append(p)
        return (0.6 - np.linalg.norm(p, axis=1)) * 10  # positive inside, like occupancy logits

    fast = refine_occupancy(ball, 129)
    points = np.concatenate(asked)
    assert len(np.unique(points, axis=0)) == len(points)          # no node asked twice
    assert len(points) < 0.1 * 129 ** 3
    dense = ball(grid_points(129)).reshape(fast.shape)
    assert np.array_equal(fast > 0, dense > 0)
    near = np.abs(dense) < 10 * 2 / 128                            # within a fine cell of the surface
    assert np.allclose(fast[near], dense[near], atol=1e-5)         # exact there
    from model.data.surface import field_mesh

    v, f = field_mesh(-fast)
    tm = trimesh.Trimesh(v, f)
    assert tm.is_watertight
    assert np.abs(np.linalg.norm(v, axis=1) - 0.6).max() < 0.01


class Ball(torch.nn.Module):
    """A decoder whose field is a sphere whatever the latents say (the parts come from a real
    decoder), so that a test is about the mesher. It notes the size of every batch."""

    def __init__(self, inner):
        super().__init__()
        self.inner = inner
        self.batches = []

    def mix(self, z, present=None):
        return self.inner.mix(z, present)

    def occupancy(self, film, g, present, x, with_parts=False):
        self.batches.append(x.shape[1])
        _, parts = self.inner.occupancy(film, g, present, x, with_parts=True)
        logits = (0.5 - x.norm(dim=-1)) * 10
        return (logits, parts) if with_parts else logits

    def eval(self):
        return self


def test_exports_leave_out_specks_and_hollows_inside_a_solid(tmp_path):
    def closed(box, part, inward=False):
        faces = box.faces[:, ::-1] if inward else box.faces
        return box.vertices.astype(np.float32), faces, np.full(len(faces), part, np.int16)

    solid = trimesh.creation.box(extents=(1.0, 0.8, 0.6))
    hollow = trimesh.creation.box(extents=(0.3, 0.3, 0.3))            # inside the solid, facing in
    speck = trimesh.creation.box(extents=(0.006,) * 3)                 # 2e-7, under a fine cell
    speck.apply_translation((0.9, 0.0, 0.0))
    leg = trimesh.creation.box(extents=(0.02, 0.3, 0.02))              # thin, but a part: 1.2e-4
    leg.apply_translation((0.0, -0.6, 0.0))
    pieces = [closed(solid, 0), closed(hollow, 0, inward=True), closed(speck, 1), closed(leg, 2)]
    vertices, faces, parts, first = [], [], [], 0
    for v, f, p in pieces:
        vertices.append(v); faces.append(f + first); parts.append(p); first += len(v)
    mesh = Mesh(np.concatenate(vertices), np.concatenate(faces).astype(np.int32), np.concatenate(parts))
    for scale in (1.0, 0.05, 30.0):   # a speck is one by its share of the shape, in any units
        export_mesh(Mesh(mesh.vertices * scale, mesh.faces, mesh.face_part), tmp_path / "out.stl")
        loaded = trimesh.load(tmp_path / "out.stl")
        assert len(loaded.faces) == 24 and loaded.is_watertight
        assert loaded.volume == pytest.approx((0.48 + 0.02 * 0.3 * 0.02) * scale ** 3, rel=1e-5)   # the solid and the leg
    export_mesh(mesh, tmp_path / "out.obj")
    assert (tmp_path / "out.obj").read_text().count("\no ") == 2           # part 1 was only the speck


def test_mesh_part_ids_survive_decimation_and_export(tmp_path):
    torch.manual_seed(2)
    net = build_decoder(TINY)
    mesher = LatentMesher(Ball(net))
    z = torch.randn(4, 16)
    full = mesher.mesh(z, 65, max_faces=None)
    small = mesher.mesh(z, 65, max_faces=800)
    assert len(small.faces) <= 820 < len(full.faces)
    assert set(np.unique(small.face_part)) <= set(range(4))
    for fmt in ("obj", "ply", "glb", "stl"):
        data = export_mesh(small, tmp_path / f"out.{fmt}")
        loaded = trimesh.load(tmp_path / f"out.{fmt}", force="mesh")
        assert len(loaded.faces) == len(small.faces), fmt
        assert len(data) > 100
    with pytest.raises(ValueError, match="unknown mesh format"):
        export_mesh(small, tmp_path / "out.fbx")
    # OBJ coordinates are the float32 vertices exactly (six decimals made faces of no area)
    obj = np.array([line.split()[1:4] for line in (tmp_path / "out.obj").read_text().splitlines() if line.startswith("v ")],
                   np.float64)
    firsts = np.unique(np.concatenate([np.unique(small.faces[small.face_part == p]) for p in np.unique(small.face_part)]))
    assert set(map(tuple, obj.astype(np.float32))) == set(map(tuple, small.vertices[firsts]))

    # one object per part, in its colour exactly: no colour blended across a part's border
    palette = part_colours(4)
    faces_of = {f"part_{p:02d}": int((small.face_part == p).sum()) for p in np.unique(small.face_part)}
    objects, name = {}, None
    for line in (tmp_path / "out.obj").read_text().splitlines():
        if line.startswith("o "):
            name = line[2:]
            objects[name] = {"colours": set(), "faces": 0}
        elif line.startswith("v "):
            objects[name]["colours"].add(tuple(round(255 * float(c)) for c in line.split()[4:7]))
        elif line.startswith("f "):
            objects[name]["faces"] += 1
    assert {k: v["faces"] for k, v in objects.items()} == faces_of
    assert all(v["colours"] == {tuple(palette[int(k[5:]), :3])} for k, v in objects.items())
    scene = trimesh.load(tmp_path / "out.glb")
    assert {k: len(g.faces) for k, g in scene.geometry.items()} == faces_of
    assert all(g.visual.material.name == k for k, g in scene.geometry.items())
    glb = (tmp_path / "out.glb").read_bytes()
    assert len(glb) == int.from_bytes(glb[8:12], "little") and int.from_bytes(glb[12:16], "little") % 4 == 0
    for material in json.loads(glb[20:20 + int.from_bytes(glb[12:16], "little")])["materials"]:
        linear = np.array(material["pbrMetallicRoughness"]["baseColorFactor"][:3])   # glTF's factors are linear
        srgb = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055)
        np.testing.assert_array_equal(np.round(srgb * 255), palette[int(material["name"][5:]), :3])
    ply = trimesh.load(tmp_path / "out.ply", process=False)
    np.testing.assert_array_equal(ply.visual.face_colors, palette[small.face_part])


def test_part_colours_tell_apart_the_parts_whose_hues_come_close():
    colours = part_colours(16)[:, :3].astype(float)
    gaps = np.linalg.norm(colours[:, None] - colours[None], axis=-1)[np.triu_indices(16, 1)]
    assert gaps.min() > 40   # out of 441 (black to white); hues alone left parts 0 and 13 26 apart


def test_decimation_keeps_marching_cubes_vertices_and_a_closed_surface():
    """`simplify` collapses edges onto their ends: the vertices left are marching cubes' own,
    within a grid step of the sphere, and a closed surface stays closed."""
    from model.data.surface import simplify

    ball = np.linalg.norm(grid_points(65), axis=1).reshape(65, 65, 65) - 0.6
    verts, faces = field_mesh(ball)
    small_verts, small_faces = simplify(verts, faces, 1000)
    assert 900 <= len(small_faces) <= 1000 < len(faces)
    assert len(np.unique(small_faces)) == len(small_verts)              # no vertex left unused
    assert {tuple(v) for v in small_verts} <= {tuple(v) for v in verts}
    assert np.abs(np.linalg.norm(small_verts, axis=1) - 0.6).max() < 2 * BOX / 64
    assert is_closed(small_faces)


def _touching_boxes(*bounds) -> trimesh.Trimesh:
    """Boxes as one mesh, the vertices they share merged (as decimation leaves them)."""
    boxes = [trimesh.creation.box(bounds=b) for b in bounds]
    return trimesh.Trimesh(np.vstack([b.vertices for b in boxes]),
                           np.vstack([b.faces + 8 * i for i, b in enumerate(boxes)]))


def _reloaded_stl(verts, faces) -> trimesh.Trimesh:
    """What a reader of STL sees: vertices merged by position."""
    mesh = trimesh.Trimesh(verts, faces, process=False)
    return trimesh.load(trimesh.util.wrap_as_stream(mesh.export(file_type="stl")), file_type="stl")


def test_a_field_at_the_level_on_grid_nodes_meshes_closed_once_nudged():
    """Logits exactly at the level on nodes (or a bfloat16 rounding to it) put several cells'
    vertices on one node; a file reader merges them into a pinch, or marching cubes finds no
    crossing along a plane of nodes. The network's field is nudged off the level first."""
    x, y, z = grid_points(33).T.reshape(3, 33, 33, 33)
    cube = lambda c, half: np.maximum(np.abs(x - c), np.maximum(np.abs(y - c), np.abs(z - c))) - half
    for field in (cube(0.0, 0.5),                                        # every face on a plane of nodes
                  np.minimum(cube(0.25, 0.25), cube(-0.25, 0.25)),       # two cubes that touch at one node
                  np.linalg.norm(grid_points(33), axis=1).reshape(33, 33, 33) - 0.5 + 1e-9):   # nodes a hair out
        nudged = off_the_level(field.astype(np.float32))
        assert (np.abs(nudged) >= 1e-5).all()
        assert np.array_equal(nudged < 0, field < 0)                    # nothing changes side
        verts, faces = field_mesh(nudged)
        mesh = trimesh.Trimesh(verts, faces)                             # merged by position, as a reader does
        assert mesh.is_watertight and len(mesh.faces) > 100


def test_sheets_that_touch_along_an_edge_or_at_a_vertex_come_apart_watertight():
    for bounds in ([[1, 1, 0], [2, 2, 1]], [[1, 1, 1], [2, 2, 2]]):   # an edge shared, a corner shared
        touching = _touching_boxes([[0, 0, 0], [1, 1, 1]], bounds)
        assert len(touching.vertices) < 16                          # the boxes share vertices
        verts, faces = split_pinches(touching.vertices.astype(np.float32), touching.faces.astype(np.int32))
        assert is_closed(faces) and len(faces) == 24
        mesh = _reloaded_stl(verts, faces)
        assert mesh.is_watertight and len(mesh.split(only_watertight=True)) == 2
        assert abs(mesh.volume - 2.0) < 1e-3
    # where the sheets cannot be parted at the ends, the shared edge is split in the middle
    edge = _touching_boxes([[0, 0, 0], [1, 1, 1]], [[1, 1, 0], [2, 2, 1]])
    verts, faces = split_shared_edges(edge.vertices.astype(np.float32), edge.faces.astype(np.int32))
    assert is_closed(faces) and len(faces) == 24 + 4 and len(verts) == 14 + 2
    assert abs(trimesh.Trimesh(verts, faces, process=False).volume - 2.0) < 1e-3


def _outward(verts: np.ndarray, faces: list[list[int]], inside: np.ndarray) -> np.ndarray:
    """`faces` each wound counter-clockwise seen from outside a convex solid around `inside`."""
    out = []
    for face in faces:
        a, b, c = verts[face]
        out.append(face if np.cross(b - a, c - a) @ (a - inside) > 0 else face[::-1])
    return np.array(out, np.int32)


def test_solids_that_cross_each_other_on_a_shared_edge_come_apart_watertight():
    """Decimation can leave two solids on one edge that pass through each other there: around
    the edge their faces do not alternate in and out, so no two neighbours enclose a wedge of
    solid between them. Faces that run the edge opposite ways are paired instead."""
    at = lambda degrees: [np.cos(np.radians(degrees)), np.sin(np.radians(degrees)), 0.5]
    # two tetrahedra on the edge from vertex 0 to vertex 1, over the wedges 0-90 and 30-150 degrees
    verts = np.array([[0, 0, 0], [0, 0, 1], at(0), at(90), at(30), at(150)], np.float32)
    faces = []
    for a, b in ((2, 3), (4, 5)):
        corners = [0, 1, a, b]
        faces.append(_outward(verts, [[0, 1, a], [0, 1, b], [0, a, b], [1, a, b]], verts[corners].mean(0)))
    faces = np.vstack(faces)
    assert not is_closed(faces)                                        # four faces on one edge
    on = [(f, c) for f in range(len(faces)) for c in range(3) if {faces[f, c], faces[f, (c + 1) % 3]} == {0, 1}]
    edge = np.array([3 * f + c for f, c in on])                        # each face's edge 0-1 (a row of 3 x face + corner)
    pairs = _pairs_across_solid(verts, faces, edge)
    assert len(pairs) == 2                                             # none, by the wedges alone
    runs = lambda row: tuple(faces[row // 3, [row % 3, (row % 3 + 1) % 3]])
    assert all(runs(a) == runs(b)[::-1] for a, b in pairs)
    out_verts, out_faces = split_pinches(verts, faces)
    assert is_closed(out_faces)
    assert _reloaded_stl(out_verts, out_faces).is_watertight          # merged by position too


def test_a_fin_goes_and_a_closed_mesh_stays_as_it_is():
    box = trimesh.creation.box()
    verts, faces = box.vertices.astype(np.float32), box.faces.astype(np.int32)
    fin = np.array([[0, 1, 8], [0, 8, 1]], np.int32)   # a face and its reverse, on an edge of the box
    out_verts, out_faces = split_pinches(np.vstack([verts, [[-0.5, -0.5, -1.0]]]).astype(np.float32),
                                         np.vstack([faces, fin]))
    assert is_closed(out_faces) and np.array_equal(out_faces, faces)
    _, out_faces = split_pinches(verts, np.vstack([faces, faces[:1], faces[:1, ::-1]]))   # a face twice, its reverse once
    assert is_closed(out_faces) and sorted(map(tuple, out_faces)) == sorted(map(tuple, faces))
    same_verts, same_faces = split_pinches(verts, faces)
    assert same_verts is verts and np.array_equal(same_faces, faces)


def test_slot_assignment_fills_every_slot_in_label_order():
    rng = np.random.default_rng(0)
    seat = rng.normal([0, 0, 0], 0.1, (600, 3))
    legs = [rng.normal([x, -0.5, z], 0.02, (100, 3)) for x in (-0.3, 0.3) for z in (-0.3, 0.3)]
    points = np.concatenate([seat, *legs]).astype(np.float32)
    part = np.repeat([1, 0, 2, 3, 4], [600, 100, 100, 100, 100])   # part 1 is the seat
    labels = ["leg", "seat", "leg", "leg", "leg"]
    slot, owner = assign_slots(points, part, labels, [0, 0, 1, 2, 3], 8)
    assert set(np.unique(slot)) == set(range(8))
    assert owner[0] == 1 and owner[1] == 1 and owner[2] == 1 and owner[3] == 1   # the seat, split, comes first
    assert list(owner[4:]) == [0, 2, 3, 4]                                  # the legs by instance
    assert list(assign_slots(points, part, labels, [0, 0, 1, 2, 3], 8, "placed")[1]) == [1, 1, 1, 1, 2, 4, 0, 3]
    # parts first: the seat's first piece, the legs by place (front left, front right, back
    # left, back right), then the seat's other pieces
    assert list(assign_slots(points, part, labels, [0, 0, 1, 2, 3], 8, "parts_first")[1]) == [1, 2, 4, 0, 3, 1, 1, 1]
    mean, cov, share = slot_moments(points, slot, 8)
    assert share.sum() == pytest.approx(1.0) and (np.linalg.eigvalsh(cov) > 0).all()
    with pytest.raises(ValueError, match="do not fit"):
        assign_slots(points, part, labels, [0, 0, 1, 2, 3], 4)


def _chair_points(rng, leg_order):
    """A seat and four legs, the legs' part numbers given in `leg_order` of the places
    front left, front right, back left, back right."""
    places = {"FL": [-0.3, -0.5, 0.3], "FR": [0.3, -0.5, 0.3], "BL": [-0.3, -0.5, -0.28], "BR": [0.3, -0.5, -0.32]}
    points = _blobs(rng, [[0, 0, 0]] + [places[p] for p in leg_order], [600] + [100] * 4)
    return points, np.repeat(np.arange(5), [600] + [100] * 4)


def test_parts_of_one_label_take_their_slots_by_place_whatever_the_generator_numbered_them():
    rng = np.random.default_rng(2)
    labels, instances = ["seat"] + ["leg"] * 4, [0, 0, 1, 2, 3]
    by_place = {}
    for order in (["FL", "FR", "BL", "BR"], ["FR", "FL", "BR", "BL"], ["BR", "BL", "FL", "FR"]):
        points, part = _chair_points(rng, order)
        owner = assign_slots(points, part, labels, instances, 8, "placed")[1]
        by_place[tuple(order)] = [order[j - 1] for j in owner[4:]]   # the place of the leg in each leg slot
    assert all(places == ["FL", "FR", "BL", "BR"] for places in by_place.values()), by_place
    # parts of one label that lie level front to back (within ROW) are one row, left to right,
    # whatever the small difference in depth (the back legs above lie 0.04 apart)
    from model.slots import part_order
    assert part_order(["arm", "arm"], [0, 1], {0: np.array([0.4, 0, 0.0]), 1: np.array([-0.4, 0, 0.05])}) == [1, 0]
    assert part_order(["arm", "arm"], [0, 1]) == [0, 1]   # without centres: by instance


def test_reslot_moves_a_table_rows_latents_with_their_parts_into_the_order_by_place(tmp_path):
    import json

    from model.reslot import permutation, reslot
    from model.weights import load_weights, save_weights

    rng = np.random.default_rng(3)
    corpus, labels, instances = tmp_path / "corpus", ["seat"] + ["leg"] * 4, [0, 0, 1, 2, 3]
    (corpus / "shapes").mkdir(parents=True)
    orders = {"chair_000000": ["FL", "FR", "BL", "BR"], "chair_000001": ["FR", "FL", "BR", "BL"]}
    for sid, order in orders.items():
        points, part = _chair_points(rng, order)
        np.savez(corpus / "shapes" / f"{sid}.npz", surface_points=points, surface_part=part)
        with open(corpus / "manifest.jsonl", "a") as f:
            f.write(json.dumps({"id": sid, "category": "chair", "labels": labels, "instances": instances}) + "\n")
    # the old order: by instance (seat split over slots 0-3, legs 1-4 in slots 4-7)
    old = np.array([0, 0, 0, 0, 1, 2, 3, 4])
    z = torch.arange(2 * 8, dtype=torch.float32).reshape(2, 8, 1).repeat(1, 1, 4)   # row r slot i holds 8 r + i
    save_weights({"latents": z, "slot_part": torch.from_numpy(np.stack([old, old]))},
                 {"ids": list(orders), "categories": ["chair"] * 2}, tmp_path / "latents", half=False)
    report = reslot(tmp_path / "latents", tmp_path / "reslotted", [corpus], "placed", workers=1, progress=False)
    assert report["rows_moved"] == 1 and report["rows_kept_as_they_were"] == []
    tensors, meta = load_weights(tmp_path / "reslotted")
    assert meta["ids"] == list(orders)
    np.testing.assert_array_equal(tensors["latents"][0], z[0])             # numbered by place already
    assert tensors["slot_part"][1, 4:8].tolist() == [2, 1, 4, 3]           # FL, FR, BL, BR were parts 2, 1, 4, 3
    assert tensors["latents"][1, 4:8, 0].tolist() == [8 + 5, 8 + 4, 8 + 7, 8 + 6]   # each latent went with its part
    # a part split over more slots in one order than in the other has no permutation
    assert permutation(old, np.array([0, 0, 0, 1, 1, 2, 3, 4])) is None


def test_slot_agreement_drops_where_a_split_shifts_the_later_slots():
    from model.slots import slot_agreement

    # two chairs: the second one's larger seat took two slots, so its back and leg moved up one
    owners = np.array([["seat", "back", "leg", "leg"], ["seat", "seat", "back", "leg"], ["seat", "back", "leg", "leg"]])
    common, share = slot_agreement(owners)
    assert common == ["seat", "back", "leg", "leg"]
    np.testing.assert_allclose(share, [1, 2 / 3, 2 / 3, 1])


def _blobs(rng, centres, counts, spread=0.02):
    return np.concatenate([rng.normal(c, spread, (n, 3)) for c, n in zip(centres, counts)]).astype(np.float32)


def test_grouped_slots_keep_each_kind_of_part_in_its_range_and_lend_missing_groups():
    rng = np.random.default_rng(0)
    legs = [[x, -0.5, z] for x in (-0.3, 0.3) for z in (-0.3, 0.3)]
    points = _blobs(rng, [[0, 0, 0], [0, 0.5, -0.3], *legs], [600, 400, 100, 100, 100, 100])
    part = np.repeat([0, 1, 2, 3, 4, 5], [600, 400, 100, 100, 100, 100])
    labels = ["seat", "back", "leg", "leg", "leg", "leg"]
    slot, owner = assign_slots(points, part, labels, [0, 0, 0, 1, 2, 3], 16, "grouped")
    assert set(np.unique(slot)) == set(range(16))
    assert list(owner[:3]) == [0, 0, 0] and list(owner[3:6]) == [1, 1, 1]       # seat, back
    assert set(owner[6:11]) == {2, 3, 4, 5}                                      # the legs, one split
    assert list(owner[11:13]) == [1, 1]                                          # no arms: the back's
    assert set(owner[13:16]) <= {2, 3, 4, 5}                                      # no stretchers: the legs'
    # a stool: the seat takes the back's slots, the legs keep theirs
    stool = part != 1
    _, stool_owner = assign_slots(points[stool], part[stool], labels, [0, 0, 0, 1, 2, 3], 16, "grouped")
    assert list(stool_owner[:6]) == [0] * 6 and set(stool_owner[6:11]) == {2, 3, 4, 5}
    # the "split" layout moves the legs up when the seat takes more slots
    assert assign_slots(points, part, labels, [0, 0, 0, 1, 2, 3], 16)[1][6] != 2


def test_grouped_slots_share_a_slot_when_a_group_has_more_parts_than_slots():
    rng = np.random.default_rng(1)
    shades = [[x, 0.3, 0] for x in np.linspace(-0.8, 0.8, 6)]
    bulbs = [[x, 0.2, 0] for x in np.linspace(-0.8, 0.8, 6)]
    points = _blobs(rng, [[0, 0.9, 0], *shades, *bulbs], [200] + [100] * 6 + [30] * 6)
    part = np.repeat(np.arange(13), [200] + [100] * 6 + [30] * 6)
    labels = ["canopy"] + ["shade"] * 6 + ["bulb"] * 6
    instances = [0] + list(range(6)) * 2
    slot, owner = assign_slots(points, part, labels, instances, 16, "grouped")
    assert list(owner[7:13]) == [1, 2, 3, 4, 5, 6]          # one shade a slot
    assert list(owner[13:16]) == [7, 9, 11]                  # bulbs two a slot, owned by the first
    assert (slot[part == 8] == 13).all() and (slot[part == 12] == 15).all()
    with pytest.raises(ValueError, match="16 slots, not 8"):
        assign_slots(points, part, labels, instances, 8, "grouped")
    with pytest.raises(ValueError, match="unknown slot layout"):
        assign_slots(points, part, labels, instances, 16, "sorted")
    # labels of no category in the table (an imported mesh) fall back to splitting
    one = np.zeros(len(points), np.int64)
    _, owner = assign_slots(points, one, ["unlabelled"], [0], 16, "grouped")
    assert (owner == 0).all()


def test_meshing_batches_have_one_size_and_a_cancelled_job_stops():
    torch.manual_seed(3)
    z = torch.randn(4, 16)
    ball = Ball(build_decoder(TINY))
    small = LatentMesher(ball, chunk=512).mesh(z, 33, max_faces=None)
    assert set(ball.batches) == {512}           # the last batch of each level padded to the chunk
    large = LatentMesher(Ball(ball.inner), chunk=1 << 16).mesh(z, 33, max_faces=None)
    np.testing.assert_allclose(small.vertices, large.vertices, atol=1e-5)   # padding changes nothing

    asked = []
    ball.batches.clear()
    with pytest.raises(Cancelled):
        LatentMesher(ball, chunk=512).mesh(z, 33, cancelled=lambda: asked.append(1) or len(asked) > 3)
    assert len(asked) == 4 and len(ball.batches) == 3     # it stopped at once: no batch after the "yes"


def test_the_band_finds_a_part_thinner_than_a_coarse_cell():
    def slab(p):  # 0.02 thick, between the nodes of the 33^3 and 65^3 grids; logits fall off with distance
        return (0.01 - np.abs(p[:, 0] - 0.02)) * 300

    dense = slab(grid_points(129)).reshape((129,) * 3) > 0
    assert dense.any()
    assert not (refine_occupancy(slab, 129, band=0) > 0).any()       # the sign test alone misses it
    assert np.array_equal(refine_occupancy(slab, 129, band=6) > 0, dense)


def test_the_finer_levels_follow_the_surface_where_the_coarse_grids_did_not_see_it():
    step = 2 * BOX / 128                      # the finest grid's spacing
    axis = np.array([0.0, 2 * step, 2 * step])  # a rod on a line of 65^3 nodes, between those of the 17^3 and 33^3 grids

    def ball_and_rod(p):   # a ball the coarse grid sees, and a rod out of it that only the 65^3 and 129^3 nodes reach
        ball = 0.3 - np.linalg.norm(p - [-0.5, 0, 0], axis=1)
        t = np.clip(p[:, 0], -0.5, 0.7)
        rod = 0.6 * step - np.linalg.norm(p - axis - t[:, None] * [1, 0, 0], axis=1)
        return np.maximum(ball, rod) * 100

    dense = ball_and_rod(grid_points(129)).reshape((129,) * 3) > 0
    asked = []
    fast = refine_occupancy(lambda p: asked.append(len(p)) or ball_and_rod(p), 129, coarsest=17, band=0)
    assert np.array_equal(fast > 0, dense)    # the whole rod, though no 33^3 cell's corners saw it
    assert sum(asked) < 0.05 * 129 ** 3


def test_a_band_on_the_coarsest_level_only_finds_a_part_between_its_nodes():
    step = 2 * BOX / 16                       # the 17^3 grid's spacing

    def slab(p):  # 0.6 of a cell of that grid thick, around a node of the 33^3 grid, between those of the 17^3 one
        return (0.3 * step - np.abs(p[:, 0] - step / 2)) * 100

    dense = slab(grid_points(129)).reshape((129,) * 3) > 0
    assert not (refine_occupancy(slab, 129, coarsest=17, band=0) > 0).any()
    assert np.array_equal(refine_occupancy(slab, 129, coarsest=17, band=(4, 0)) > 0, dense)
    with_band_everywhere, asked = [], []
    refine_occupancy(lambda p: asked.append(len(p)) or slab(p), 129, coarsest=17, band=(4, 0))
    refine_occupancy(lambda p: with_band_everywhere.append(len(p)) or slab(p), 129, coarsest=17, band=4)
    assert sum(asked) < sum(with_band_everywhere)   # the finer levels ask only where the surface is


def test_the_log_sum_exp_over_pairs_is_that_of_the_dense_table_in_value_and_gradient():
    from model.decoder import _pairs_logsumexp

    rng = torch.Generator().manual_seed(0)
    table = torch.randn(40, 6, generator=rng) * 5
    table[torch.rand(40, 6, generator=rng) < 0.6] = float("-inf")
    table[3] = float("-inf")                                   # a point no window holds
    point, part = torch.nonzero(torch.isfinite(table), as_tuple=True)
    f = table[point, part].clone().requires_grad_()
    got = _pairs_logsumexp(f, point, len(table))
    dense = torch.full_like(table, float("-inf")).index_put((point, part), f)
    want = torch.logsumexp(dense, -1)
    held = torch.isfinite(want)
    torch.testing.assert_close(got[held], want[held])
    assert (got[~held] == EMPTY).all() and not held.all()
    weights = torch.rand(len(table), generator=rng)
    mine, = torch.autograd.grad((got[held] * weights[held]).sum(), f)
    theirs, = torch.autograd.grad((want[held] * weights[held]).sum(), f)
    torch.testing.assert_close(mine, theirs)
