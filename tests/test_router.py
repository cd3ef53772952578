"""The router of `--model auto` (model/router.py): a linear classifier of the category on the
multi-class network's latents, used only beside the network it was trained on."""
import json
from dataclasses import asdict

import pytest
import torch

from backend.cli import main
from model.data.build import CorpusConfig, build_corpus
from model.pipeline import SketchPipeline, router_of
from model.router import Router, file_digest, fit_router
from model.shape_space import WEIGHTS
from model.sketch_net import SketchNet, SketchNetConfig
from model.weights import save_weights


def blobs(n=60, seed=0):
    """Latents (3n, 4, 8) of three categories around three random centres."""
    g = torch.Generator().manual_seed(seed)
    centres = torch.randn(3, 4, 8, generator=g)
    z = torch.cat([c + 0.6 * torch.randn(n, 4, 8, generator=g) for c in centres])
    return z, ["airplane"] * n + ["chair"] * n + ["lamp"] * n


def test_a_router_learns_the_categories_and_reads_back_the_same(tmp_path):
    z, labels = blobs()
    router = fit_router(z, labels, "abc")
    test, truth = blobs(seed=0)   # the same centres, other draws
    test = test + 0.1 * torch.randn(test.shape, generator=torch.Generator().manual_seed(1))
    assert router.categories == ["airplane", "chair", "lamp"]
    assert sum(router.category_of(t) == c for t, c in zip(test, truth)) >= 0.95 * len(truth)
    router.save(tmp_path / "router")
    again = Router.load(tmp_path / "router")
    torch.testing.assert_close(again.logits(test), router.logits(test))
    assert again.sketch_net_sha256 == "abc"
    with pytest.raises(ValueError, match="two at least"):
        fit_router(z[:5], ["chair"] * 5, "abc")


def test_a_router_routes_only_beside_the_network_it_was_trained_on(tmp_path):
    net = SketchNet(SketchNetConfig(image=64, patch=16, width=32, heads=2, encoder_layers=1, decoder_layers=1,
                                    parts=4, latent=8))
    save_weights(net.state_dict(), {"net": {}}, tmp_path / "net")
    other = SketchNet(net.config)
    save_weights(other.state_dict(), {"net": {}}, tmp_path / "other")
    z, labels = blobs()
    fit_router(z, labels, file_digest(tmp_path / "net.safetensors")).save(tmp_path / "router")
    assert router_of(tmp_path / "net", tmp_path / "router") is not None
    assert router_of(tmp_path / "other", tmp_path / "router") is None
    assert router_of(tmp_path / "net", tmp_path / "no_router") is None


def test_sens_train_router_fits_a_networks_latents_of_corpus_sketches(tmp_path, capsys):
    corpus = tmp_path / "corpus"
    build_corpus(corpus, CorpusConfig(counts={"chair": 3, "lamp": 3}, views=1, styles=("outline", "partial"),
                                      styles_per_view=2, uniform_samples=64, near_samples=64, surface_samples=64),
                 workers=1, progress=False)
    config = SketchNetConfig(image=256, patch=32, width=32, heads=2, encoder_layers=1, decoder_layers=1, parts=4, latent=8)
    save_weights(SketchNet(config).state_dict(), {"net": asdict(config)}, tmp_path / "net")
    assert main(["train", "router", "--sketch-net", str(tmp_path / "net"), "--corpora", str(corpus),
                 "--out", str(tmp_path / "router"), "--quiet"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["categories"] == ["chair", "lamp"]
    assert router_of(tmp_path / "net", tmp_path / "router").categories == ["chair", "lamp"]
    with pytest.raises(SystemExit, match="no corpus"):
        main(["train", "router", "--sketch-net", str(tmp_path / "net"), "--corpora", str(tmp_path / "nothing"),
              "--out", str(tmp_path / "r2"), "--quiet"])
    assert not (tmp_path / "r2.safetensors").exists()


def test_the_shipped_router_belongs_to_the_shipped_multi_class_network():
    """A new multi-class network needs its own router (`sens train router`): `auto` would
    otherwise fall back to the nearest training latents without a word."""
    assert router_of(WEIGHTS / "sketch_net_multi", WEIGHTS / "router") is not None
    assert SketchPipeline.load("auto").router is not None
