"""alp.downstream.roi_align: torchvision's RoIAlign forward with a matmul backward.

Checked three ways: by ``gradcheck`` in float64 (our backward against finite differences of
torchvision's own forward), against torchvision's float32 backward on the cpu-scale shapes, and
inside a real Mask R-CNN on simulator frames (same loss, same inference, gradients equal up to
float rounding).
"""
import copy

import pytest
import torch
import torchvision

from alp.config import load_config
from alp.downstream.detection import maskrcnn_from_config, prepare_batch
from alp.downstream.roi_align import FastBackwardMultiScaleRoIAlign, roi_align
from alp.errors import UserError


def _rois(n_images: int, n: int, h: int, w: int, scale: float, seed: int = 0) -> torch.Tensor:
    """``[n, 5]`` RoIs in image coordinates, the first few pushed past the map's edges (the C++
    kernel's clamping and skipping rules) and a few under one cell (its minimum-size rule)."""
    g = torch.Generator().manual_seed(seed)
    image = torch.randint(0, n_images, (n,), generator=g).double()
    xy = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([w, h]) / scale
    wh = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([w, h]) / scale * 0.6 + 0.2
    rois = torch.cat([image[:, None], xy, xy + wh], 1)
    rois[0, 1:] = torch.tensor([-3.0, -3.0, 2.0, 2.0]) / scale            # starts outside the map
    rois[1, 1:] = torch.tensor([w - 1.5, h - 1.5, w + 4.0, h + 4.0]) / scale  # ends outside
    rois[2, 3:] = rois[2, 1:3] + 0.3 / scale                                 # smaller than a cell
    return rois


@pytest.mark.parametrize("aligned", [False, True])
def test_backward_passes_gradcheck_against_torchvisions_forward(aligned):
    torch.manual_seed(0)
    feats = torch.randn(2, 3, 7, 9, dtype=torch.float64, requires_grad=True)
    rois = _rois(2, 12, 7, 9, 0.5)
    fn = lambda f: roi_align(f, rois, (3, 4), 0.5, 2, aligned)  # noqa: E731
    assert torch.autograd.gradcheck(fn, (feats,), eps=1e-6, atol=1e-7)
    # and the forward is torchvision's, bit for bit
    assert torch.equal(fn(feats), torchvision.ops.roi_align(feats, rois, (3, 4), 0.5, 2, aligned))


@pytest.mark.parametrize("out, n, aligned", [(7, 512, False), (14, 96, False), (7, 64, True)])
def test_backward_matches_torchvisions_at_cpu_scale_shapes(out, n, aligned):
    """The box (7x7) and mask (14x14) pools of the cpu-scale model: P2 of a 120x160 image, 64 channels."""
    torch.manual_seed(1)
    feats = torch.randn(4, 64, 32, 40, requires_grad=True)
    rois = _rois(3, n, 32, 40, 0.25).float()  # image 3 has no RoI: its gradient must stay zero
    grad = torch.randn(n, 64, out, out)
    ref = torch.autograd.grad(torchvision.ops.roi_align(feats, rois, (out, out), 0.25, 2, aligned), feats, grad)[0]
    new = torch.autograd.grad(roi_align(feats, rois, (out, out), 0.25, 2, aligned), feats, grad)[0]
    assert ref.abs().max() > 1.0
    torch.testing.assert_close(new, ref, rtol=0, atol=2e-6 * ref.abs().max().item())
    assert torch.count_nonzero(new[3]) == 0


def test_no_rois_and_adaptive_grid_fall_back_or_give_zero():
    feats = torch.randn(2, 4, 8, 8, requires_grad=True)
    empty = torch.zeros(0, 5)
    (g,) = torch.autograd.grad(roi_align(feats, empty, (2, 2), 1.0, 2).sum() + feats.sum() * 0, feats)
    assert torch.count_nonzero(g) == 0
    rois = _rois(2, 5, 8, 8, 1.0).float()
    a = torch.autograd.grad(roi_align(feats, rois, (2, 2), 1.0, -1).sum(), feats)[0]  # adaptive: torchvision's
    b = torch.autograd.grad(torchvision.ops.roi_align(feats, rois, (2, 2), 1.0, -1).sum(), feats)[0]
    assert torch.equal(a, b)


def test_maskrcnn_on_real_frames_same_loss_same_inference_close_gradients(real_frames):
    from alp.data.coco import CocoDataset
    from alp.data.transforms import collate

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        ds = CocoDataset(real_frames, load_depth=False)
        cfg = load_config("detect", "cpu", ["device=cpu", "init=scratch"])
        torch.manual_seed(0)
        fast = maskrcnn_from_config(cfg)
        assert isinstance(fast.roi_heads.box_roi_pool, FastBackwardMultiScaleRoIAlign)
        assert isinstance(fast.roi_heads.mask_roi_pool, FastBackwardMultiScaleRoIAlign)
        slow = copy.deepcopy(fast)
        slow.roi_heads.box_roi_pool = torchvision.ops.MultiScaleRoIAlign(["0", "1", "2", "3"], 7, 2)
        slow.roi_heads.mask_roi_pool = torchvision.ops.MultiScaleRoIAlign(["0", "1", "2", "3"], 14, 2)
        images, targets = prepare_batch(collate([ds[i] for i in range(4)]), torch.device("cpu"))
        losses = []
        for model in (fast, slow):
            model.train()
            torch.manual_seed(1)  # the RoI sampler draws
            loss = sum(model(images, targets).values())
            model.zero_grad()
            loss.backward()
            losses.append(loss)
        assert torch.equal(losses[0], losses[1])  # the same pooled values, so the same loss
        pairs = [(p.grad, q.grad) for p, q in zip(fast.parameters(), slow.parameters()) if q.grad is not None]
        body = fast.backbone.body.conv1.weight.grad  # upstream of both pools: the whole gradient passed through
        assert body is not None and body.abs().max() > 0
        for a, b in pairs:
            torch.testing.assert_close(a, b, rtol=1e-3, atol=1e-4 * b.abs().max().item() + 1e-12)
        for model in (fast, slow):
            model.eval()
        with torch.no_grad():
            out_fast, out_slow = fast(images), slow(images)
        for a, b in zip(out_fast, out_slow):
            assert all(torch.equal(a[k], b[k]) for k in ("boxes", "scores", "labels", "masks"))
    finally:
        torch.set_num_threads(n)


def test_roi_backward_option_is_validated():
    cfg = load_config("detect", "smoke", ["device=cpu", "init=scratch", "model.roi_backward=torchvision"])
    model = maskrcnn_from_config(cfg)
    assert type(model.roi_heads.box_roi_pool) is torchvision.ops.MultiScaleRoIAlign
    with pytest.raises(UserError, match="roi_backward"):
        load_config("detect", "smoke", ["model.roi_backward=cuda"])
    # the default (detect.yaml's matmul), also for a model.pt's config saved before the key was written out
    saved = load_config("detect", "smoke", ["device=cpu", "init=scratch"]).to_dict()
    assert saved["model"].pop("roi_backward") == "matmul"
    assert type(maskrcnn_from_config(saved).roi_heads.mask_roi_pool) is FastBackwardMultiScaleRoIAlign


def test_bench_finetune_times_variants_side_by_side(real_frames, capsys):
    from alp.cli import main

    assert main(["bench", "finetune", "--data", str(real_frames), "--scale", "smoke", "--tasks", "detect",
                 "--steps", "2", "--repeats", "1", "--variant", "model.roi_backward=torchvision", "train.max_steps=2"]) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines() if line.startswith("detect")]
    assert [r[1] for r in rows] == ["(base)", "model.roi_backward=torchvision"]
    assert rows[0][5] == "1.00x" and float(rows[1][5].rstrip("x")) > 0
