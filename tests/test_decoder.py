"""Shape decoder on a tiny config: shapes, valid Gaussians, learning, meshing, export."""
import numpy as np
import pytest
import torch
import trimesh

from model.decoder import ShapeDecoderConfig, build_decoder, orthonormal
from model.meshing import Cancelled, LatentMesher, export_mesh, refine_occupancy
from model.data.surface import grid_points
from model.slots import assign_slots, slot_moments

TINY = ShapeDecoderConfig(parts=4, latent=16, width=32, heads=2, mixing_layers=1, frequencies=3, hidden=32, hidden_layers=2)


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
    mixed, g2, present = net.mix(z)
    _, attention = net.occupancy(mixed, g2, present, x, with_parts=True)
    assert attention.shape == (3, 50, 4)
    torch.testing.assert_close(attention.sum(-1), torch.ones(3, 50))


def test_absent_parts_get_no_attention_and_no_weight():
    net = build_decoder(TINY)
    z = torch.randn(1, 4, 16)
    present = torch.tensor([[True, False, True, True]])
    mixed, g, present = net.mix(z, present)
    _, attention = net.occupancy(mixed, g, present, torch.rand(1, 20, 3), with_parts=True)
    assert attention[..., 1].abs().max() == 0 and g.weight[0, 1] == 0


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
    def ball(p):
        return (0.6 - np.linalg.norm(p, axis=1)) * 10  # positive inside, like occupancy logits

    fast = refine_occupancy(ball, 129)
    dense = ball(grid_points(129)).reshape(fast.shape)
    assert np.array_equal(fast > 0, dense > 0)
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

    def occupancy(self, mixed, g, present, x, with_parts=False):
        self.batches.append(x.shape[1])
        _, parts = self.inner.occupancy(mixed, g, present, x, with_parts=True)
        logits = (0.5 - x.norm(dim=-1)) * 10
        return (logits, parts) if with_parts else logits

    def eval(self):
        return self


def test_mesh_part_ids_survive_decimation_and_export(tmp_path):
    torch.manual_seed(2)
    net = build_decoder(TINY)
    mesher = LatentMesher(Ball(net), cull=None)  # random Gaussians say nothing about the ball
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
    assert list(owner[4:]) == [0, 2, 3, 4]
    mean, cov, share = slot_moments(points, slot, 8)
    assert share.sum() == pytest.approx(1.0) and (np.linalg.eigvalsh(cov) > 0).all()
    with pytest.raises(ValueError, match="do not fit"):
        assign_slots(points, part, labels, [0, 0, 1, 2, 3], 4)


def test_training_resumes_and_exports(tmp_path):
    from model.data.build import CorpusConfig, build_corpus
    from model.shape_space import ShapeSpace
    from model.train_shape import ShapeTrainConfig, train_shape

    build_corpus(tmp_path / "corpus", CorpusConfig(counts={"chair": 2}, views=1, styles_per_view=1, uniform_samples=256,
                                                   near_samples=512, surface_samples=256), workers=1, progress=False)
    config = ShapeTrainConfig(corpora=[str(tmp_path / "corpus")], out=str(tmp_path / "run"), steps=4, batch=2,
                              points=64, surface=64, warmup=1, checkpoint_every=2, threads=1,
                              decoder=ShapeDecoderConfig(latent=16, width=32, heads=2, mixing_layers=1, hidden=32))
    train_shape(config, progress=False)
    config.steps = 6
    train_shape(config, progress=False)
    import json

    meta = json.loads((tmp_path / "run" / "checkpoint.json").read_text())
    assert meta["step"] == 6 and meta["ids"] == ["chair_000000", "chair_000001"]
    space = ShapeSpace.load(tmp_path / "run" / "shape_decoder")
    assert space.latents.z.shape == (2, 16, 16) and space.latents.categories == ["chair", "chair"]
    assert (tmp_path / "run" / "checkpoint.safetensors").exists()


def test_meshing_batches_have_one_size_and_a_cancelled_job_stops():
    torch.manual_seed(3)
    z = torch.randn(4, 16)
    ball = Ball(build_decoder(TINY))
    small = LatentMesher(ball, cull=None, chunk=512).mesh(z, 33, max_faces=None)
    assert set(ball.batches) == {512}           # the last batch of each level padded to the chunk
    large = LatentMesher(Ball(ball.inner), cull=None, chunk=1 << 16).mesh(z, 33, max_faces=None)
    np.testing.assert_allclose(small.vertices, large.vertices, atol=1e-5)   # padding changes nothing

    asked = []
    ball.batches.clear()
    with pytest.raises(Cancelled):
        LatentMesher(ball, cull=None, chunk=512).mesh(z, 33, cancelled=lambda: asked.append(1) or len(asked) > 3)
    assert len(asked) == 4 and len(ball.batches) == 3     # it stopped at once: no batch after the "yes"
