"""``alp.models.load_backbone``: a ``repr.pt`` read into a plain torchvision ResNet gives the
features alp's own backbone gives.

The files are written by the real export (``alp.rl.networks.export_representation``) from
the real networks of a smoke config (random weights: nothing is trained), with batch-norm
statistics drawn at random so that the eval-mode numbers depend on every buffer too.
"""
from __future__ import annotations

import pytest
import torch
import torchvision

from alp.config import load_config
from alp.errors import UserError
from alp.models import load_backbone
from alp.models.backbone import Backbone, build_backbone
from alp.rl.networks import build_networks, export_representation


def _randomise(net: torch.nn.Module, seed: int) -> None:
    """Draw every norm layer's affine parameters and running statistics (convolutions keep
    torchvision's initialisation, so the features stay of order 1)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, (torch.nn.BatchNorm2d, torch.nn.GroupNorm)):
                m.weight.copy_(torch.rand(m.weight.shape, generator=g) + 0.5)
                m.bias.copy_(torch.randn(m.bias.shape, generator=g) * 0.1)
                if isinstance(m, torch.nn.BatchNorm2d):
                    m.running_mean.copy_(torch.randn(m.running_mean.shape, generator=g) * 0.1)
                    m.running_var.copy_(torch.rand(m.running_var.shape, generator=g) + 0.5)


def _features_equal(ours: torch.nn.Module, path, images) -> torchvision.models.ResNet:
    model, transform = load_backbone(path)
    assert isinstance(model, torchvision.models.ResNet)
    ours.eval()
    model.eval()
    with torch.no_grad():
        want = ours(images)
        got = model(transform(images))
    assert got.shape == want.shape and want.abs().mean() > 0.05  # features that a wrong load would change
    assert torch.allclose(got, want, rtol=1e-5, atol=1e-6), (got - want).abs().max()
    return model


def test_smoke_repr_loads_into_torchvision_resnet_with_alps_features(tmp_path):
    """rnd_alp at smoke scale: ResNet-18 at width 0.125 (8..64 channels), 2x2 input pool."""
    torch.manual_seed(0)  # the networks' initialisation and the images: the same every run
    cfg = load_config("rnd_alp", "smoke")
    b = cfg["model"]["backbone"]
    assert (b["arch"], b["width"], b["input_pool"]) == ("resnet18", 0.125, True)
    rep = build_networks(cfg).representation
    _randomise(rep, 0)
    path = tmp_path / "repr.pt"
    export_representation(rep, cfg, path, {"update": 0, "frames": 0})
    blob = torch.load(path, weights_only=True)
    assert blob["widths"] == [8, 16, 32, 64] and blob["mean"] == list(Backbone.MEAN)

    images = torch.randint(0, 256, (3, 3, 120, 160), dtype=torch.uint8)  # the env's 160x120 frames
    model = _features_equal(rep, path, images)
    assert model.conv1.out_channels == 8 and model.num_features == 64
    assert model.alp_meta["method"] == cfg["name"] and model.alp_meta["width"] == 0.125
    _features_equal(rep, path, images.float() / 255)  # float input in [0, 1] too

    # A file from before widths/mean/std were recorded loads the same way.
    for key in ("widths", "mean", "std"):
        del blob[key]
    torch.save(blob, tmp_path / "old.pt")
    _features_equal(rep, tmp_path / "old.pt", images)


@pytest.mark.parametrize("arch,width,norm,input_pool", [("resnet50", 0.125, "gn", False), ("resnet34", 0.25, "bn", True)])
def test_other_archs_norms_and_no_input_pool(tmp_path, arch, width, norm, input_pool):
    cfg = load_config("rnd_alp", "smoke", [f"model.backbone.arch={arch}", f"model.backbone.width={width}",
                                           f"model.backbone.norm={norm}", f"model.backbone.input_pool={input_pool}"])
    torch.manual_seed(1)
    net = build_backbone(arch, width, norm, input_pool)
    _randomise(net, 1)
    export_representation(net, cfg, tmp_path / "repr.pt")
    _features_equal(net, tmp_path / "repr.pt", torch.rand(2, 3, 64, 96))


def test_plain_torchvision_state_dict_loads_and_mismatches_are_one_line_errors(tmp_path):
    """A torchvision resnet18's own state dict (fc dropped) loads without metadata: no input
    pool, ImageNet normalisation; a file of another encoder is a UserError naming it."""
    torch.manual_seed(2)
    ref = torchvision.models.resnet18()
    _randomise(ref, 2)
    torch.save(ref.state_dict(), tmp_path / "tv.pt")
    model, transform = load_backbone(tmp_path / "tv.pt")
    ref.fc = torch.nn.Identity()
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        want = ref.eval()(torchvision.transforms.v2.Normalize(list(Backbone.MEAN), list(Backbone.STD))(x))
        assert torch.allclose(model.eval()(transform(x)), want, rtol=1e-5, atol=1e-6)

    cfg = load_config("rnd_alp", "smoke", ["model.backbone.arch=sf_conv"])  # as ppo_sf's
    export_representation(build_backbone("sf_conv"), cfg, tmp_path / "sf.pt")
    with pytest.raises(UserError, match="'sf_conv' encoder"):
        load_backbone(tmp_path / "sf.pt")
    with pytest.raises(UserError, match="does not exist"):
        load_backbone(tmp_path / "missing.pt")
