"""Sketch and refinement networks on tiny configs: shapes, the paper's losses, learning."""
import math
from dataclasses import replace

import pytest
import torch

from model.sketch_net import RefineNet, RefineNetConfig, SketchNet, SketchNetConfig, refine_loss, sketch_losses

TINY = SketchNetConfig(image=64, patch=16, width=32, heads=2, encoder_layers=1, decoder_layers=1, parts=4, latent=8)


def test_forward_shapes():
    net = SketchNet(TINY)
    z, presence = net(torch.rand(3, 1, 64, 64))
    assert z.shape == (3, 4, 8) and presence.shape == (3, 4)
    with pytest.raises(ValueError, match="multiple"):
        SketchNet(SketchNetConfig(image=100, patch=16))


def test_partial_loss_ignores_absent_parts():
    z_true = torch.zeros(2, 4, 8)
    z_pred = torch.zeros(2, 4, 8)
    z_pred[:, 3] = 5.0                                   # wrong only on part 3
    present = torch.tensor([[True, True, True, False], [True, True, True, True]])
    partial = torch.tensor([True, False])
    terms = sketch_losses(z_pred, torch.zeros(2, 4), z_true, present, partial)
    assert terms["part"] == 0                            # part 3 is not in the partial sketch
    assert terms["full"] == pytest.approx(5.0 / 4)       # the full sketch sees it: mean over parts
    # the presence loss is the BCE against c: confident right answers cost little
    logits = torch.where(present, 10.0, -10.0)
    assert sketch_losses(z_true, logits, z_true, present, partial)["cls"] < 1e-3


def test_full_sketches_weigh_less_in_the_presence_loss_when_asked():
    z = torch.zeros(2, 4, 8)
    present = torch.tensor([[True, False, True, False], [True, True, True, True]])
    partial = torch.tensor([True, False])
    logits = torch.zeros(2, 4)
    logits[1] = -2.0                                     # the full sketch's slots look absent
    partial_bce, full_bce = math.log(2), math.log(1 + math.exp(2))   # BCE(0, c) and BCE(-2, 1)
    assert sketch_losses(z, logits, z, present, partial)["cls"] == pytest.approx((partial_bce + full_bce) / 2)
    assert sketch_losses(z, logits, z, present, partial, full_presence=0.25)["cls"] == pytest.approx(
        (partial_bce + 0.25 * full_bce) / 1.25)
    # the paper's L_cls: partial sketches only
    assert sketch_losses(z, logits, z, present, partial, full_presence=0.0)["cls"] == pytest.approx(partial_bce)


def test_the_presence_weight_scales_only_the_presence_term_of_the_loss():
    z_true, z_pred = torch.zeros(2, 4, 8), torch.full((2, 4, 8), 0.5)
    present = torch.tensor([[True, False, True, False], [True, True, True, True]])
    partial = torch.tensor([True, False])
    logits = torch.zeros(2, 4)
    plain = sketch_losses(z_pred, logits, z_true, present, partial)
    heavy = sketch_losses(z_pred, logits, z_true, present, partial, presence_weight=10.0)
    assert heavy["cls"] == pytest.approx(plain["cls"]) and heavy["latent"] == pytest.approx(plain["latent"])
    assert plain["loss"] == pytest.approx(plain["latent"] + plain["cls"])
    assert heavy["loss"] == pytest.approx(plain["latent"] + 10.0 * plain["cls"])


def test_a_few_steps_lower_the_sketch_loss():
    torch.manual_seed(0)
    net = SketchNet(TINY)
    sketches = (torch.rand(8, 1, 64, 64) > 0.9).float()
    z_true = torch.randn(8, 4, 8)
    present = torch.rand(8, 4) > 0.3
    partial = torch.rand(8) > 0.5
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    losses = []
    for _ in range(40):
        terms = sketch_losses(*net(sketches), z_true, present, partial)
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()
        losses.append(terms["loss"].item())
    assert losses[-1] < 0.8 * losses[0]


def test_refinement_keeps_unselected_parts_and_learns():
    torch.manual_seed(1)
    net = RefineNet(RefineNetConfig(parts=4, latent=8, width=32, heads=2, layers=1))
    z = torch.randn(5, 4, 8)
    mask = torch.tensor([[True, False, False, False]] * 5)
    out = net(z, mask)
    assert torch.equal(out[:, 1:], z[:, 1:]) and not torch.equal(out[:, 0], z[:, 0])
    # the network must not see the selected parts: changing them changes nothing
    z2 = z.clone()
    z2[:, 0] += 3.0
    torch.testing.assert_close(net(z2, mask)[:, 0], out[:, 0])
    # structured latents (part 0 = - part 1) are learnt
    base = torch.randn(256, 1, 8)
    data = torch.cat([base, -base, base * 0.5, torch.randn(256, 1, 8)], 1)
    opt = torch.optim.Adam(net.parameters(), 3e-3)
    gen = torch.Generator().manual_seed(0)
    first = refine_loss(net, data, gen).item()
    for _ in range(150):
        loss = refine_loss(net, data[torch.randint(0, 256, (64,), generator=gen)], gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert refine_loss(net, data, gen).item() < 0.8 * first


def test_a_grown_network_starts_as_the_trained_one_and_its_new_layers_learn():
    small = TINY   # one encoder and one decoder layer
    torch.manual_seed(2)
    trained = SketchNet(small)
    deeper = SketchNet(replace(small, encoder_layers=3, decoder_layers=2, presence_layers=1))
    deeper.load_grown(trained.state_dict(), small)
    sketch = torch.rand(2, 1, TINY.image, TINY.image)
    for a, b in zip(trained(sketch), deeper(sketch)):
        torch.testing.assert_close(a, b)
    z, presence = deeper(sketch)
    (z.square().mean() + presence.mean()).backward()
    new = [deeper.encoder.layers[2].linear2.weight, deeper.decoder.layers[1].multihead_attn.out_proj.weight,
           deeper.presence_branch.layers[0].multihead_attn.out_proj.weight]
    assert all(p.grad.abs().sum() > 0 for p in new)
    with pytest.raises(ValueError, match="cannot grow"):
        SketchNet(replace(small, width=2 * small.width)).load_grown(trained.state_dict(), small)
    with pytest.raises(ValueError, match="do not match"):
        broken = {k: v for k, v in trained.state_dict().items() if not k.startswith("to_latent")}
        SketchNet(small).load_grown(broken, small)


def test_a_grounding_head_places_each_part_and_grows_onto_a_network_without_one():
    from model.train_sketch import ground_loss

    torch.manual_seed(3)
    trained = SketchNet(TINY)
    grounded = SketchNet(replace(TINY, ground=True))
    grounded.load_grown(trained.state_dict(), TINY)
    sketch = torch.rand(2, 1, TINY.image, TINY.image)
    z, presence, where = grounded(sketch, ground=True)
    assert where.shape == (2, TINY.parts, 2)
    for a, b in zip(trained(sketch), (z, presence)):   # the head changes nothing else
        torch.testing.assert_close(a, b)
    with pytest.raises(ValueError, match="cannot grow"):   # a head is not taken away
        SketchNet(TINY).load_grown(grounded.state_dict(), replace(TINY, ground=True))
    # smooth L1 at beta 0.05 over the known slots only: |0.5| -> 0.5 - 0.025, and 0
    target = torch.zeros(1, 2, 2)
    guess = torch.tensor([[[0.5, 0.0], [9.0, 9.0]]])
    known = torch.tensor([[True, False]])
    assert ground_loss(guess, target, known).item() == pytest.approx((0.5 - 0.025) / 2)
    assert ground_loss(guess, target, torch.zeros_like(known)).item() == 0.0


def test_the_presence_branch_asks_each_part_token_about_its_gaussian_from_the_decoder():
    from model.decoder import ShapeDecoder, ShapeDecoderConfig

    torch.manual_seed(4)
    decoder = ShapeDecoder(ShapeDecoderConfig(parts=TINY.parts, latent=TINY.latent, width=24))
    trained = SketchNet(TINY)
    asking = SketchNet(replace(TINY, presence_layers=1, geometry=24))
    asking.load_grown(trained.state_dict(), TINY)
    asking.load_gaussian(decoder.to_gaussian.state_dict())
    sketch = torch.rand(2, 1, TINY.image, TINY.image)
    for a, b in zip(trained(sketch), asking(sketch)):   # the new branch and input start as nothing
        torch.testing.assert_close(a, b)
    z, presence = asking(sketch)
    features = asking.geometry_features(z)
    torch.testing.assert_close(features[..., :3], decoder.gaussians(z).mean)   # the decoder's part means
    torch.testing.assert_close(features[..., 13 + 5], torch.sin(32 * torch.pi * features[..., 0]))
    presence.sum().backward()
    assert asking.from_geometry[-1].weight.grad.abs().sum() > 0          # the branch input learns ...
    assert all(not p.requires_grad for p in asking.part_gaussian.parameters())   # ... the decoder's MLP stays
    trainable = {id(p) for p in asking.presence_parameters()}
    assert not any(id(p) in trainable for p in asking.part_gaussian.parameters())
    with pytest.raises(ValueError, match="16 wide"):
        SketchNet(replace(TINY, presence_layers=1, geometry=24)).load_gaussian(
            ShapeDecoder(ShapeDecoderConfig(parts=TINY.parts, latent=TINY.latent, width=16)).to_gaussian.state_dict())
    with pytest.raises(ValueError, match="presence_layers"):
        SketchNet(replace(TINY, geometry=24))


def test_sens_average_writes_the_mean_network_and_refuses_networks_of_other_configs(tmp_path):
    from dataclasses import asdict

    from backend.cli import main
    from model.pipeline import load_sketch_net
    from model.weights import load_weights, save_weights

    nets = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        nets.append(SketchNet(TINY))
        save_weights(nets[-1].state_dict(), {"net": asdict(TINY)}, tmp_path / f"net{seed}")
    assert main(["average", str(tmp_path / "net0"), str(tmp_path / "net1"), "-o", str(tmp_path / "mean")]) == 0
    mean = load_sketch_net(tmp_path / "mean")          # loads as any sketch network of its config
    ours, a, b = mean.state_dict(), nets[0].state_dict(), nets[1].state_dict()
    for name in a:
        assert torch.allclose(ours[name], (a[name].half().float() + b[name].half().float()) / 2, atol=1e-3), name
    assert load_weights(tmp_path / "mean")[1]["averaged"] == [str(tmp_path / "net0"), str(tmp_path / "net1")]

    save_weights(SketchNet(replace(TINY, width=16)).state_dict(), {"net": asdict(replace(TINY, width=16))}, tmp_path / "narrow")
    with pytest.raises(SystemExit, match="one config"):
        main(["average", str(tmp_path / "net0"), str(tmp_path / "narrow"), "-o", str(tmp_path / "bad")])
    with pytest.raises(SystemExit, match="no weights"):
        main(["average", str(tmp_path / "net0"), str(tmp_path / "missing"), "-o", str(tmp_path / "bad")])
    assert not (tmp_path / "bad.safetensors").exists()
