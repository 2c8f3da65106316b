"""Stage 2: backbone init, the training loop's guarantees, bad inputs, and learning on real frames."""
import itertools
import json
import math
import warnings

import pytest
import torch
import torch.nn as nn

from alp.config import load_config
from alp.downstream import loader, loop, schedule, weights
from alp.downstream.api import evaluate_model, finetune, load_trained
from alp.downstream.depth import depth_model_from_config, evaluate_depth, resize_batch
from alp.data.transforms import hflip
from alp.downstream.detection import body_of, evaluate_detection, maskrcnn_from_config
from alp.errors import UserError
from alp.models.backbone import build_backbone

CPU = torch.device("cpu")


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """One torch thread, as the smoke config says (2 threads on 2 shared cores spin-wait); restored after."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def det_cfg(*overrides):
    return load_config("detect", "smoke", ["device=cpu", *overrides])


# ----------------------------------------------------------------------------- init


@pytest.mark.parametrize("wrapped", [False, True])
def test_repr_state_dict_loads_exactly_into_maskrcnn_and_depth(tmp_path, wrapped):
    torch.manual_seed(1)
    bb = build_backbone("resnet18", width=0.25)
    for p in bb.parameters():  # not the default init, so a silent re-init would show
        nn.init.normal_(p)
    sd = bb.export_state_dict()
    path = tmp_path / "repr.pt"
    torch.save({"state_dict": sd, "arch": "resnet18", "width": 0.25} if wrapped else sd, path)

    model = maskrcnn_from_config(det_cfg(f"init={path}", "model.width=0.25"))
    got = body_of(model).state_dict()
    assert set(got) == set(sd)
    assert all(torch.equal(got[k], sd[k]) for k in sd)

    dcfg = load_config("depth", "smoke", [f"init={path}", "model.width=0.25"])
    got = depth_model_from_config(dcfg).encoder_body.state_dict()
    assert all(torch.equal(got[k], sd[k]) for k in sd)


def test_mismatched_checkpoint_names_keys(tmp_path):
    sd = build_backbone("resnet18", width=0.25).export_state_dict()
    cases = {
        "width": (sd, "shape mismatches", "conv1.weight"),
        "missing": ({k: v for k, v in sd.items() if k != "layer4.1.bn2.running_var"}, "missing keys",
                    "layer4.1.bn2.running_var"),
        "unexpected": ({**sd, "projector.weight": torch.zeros(3)}, "unexpected keys", "projector.weight"),
    }
    for name, (bad, kind, key) in cases.items():
        path = tmp_path / f"{name}.pt"
        torch.save(bad, path)
        width = "0.5" if name == "width" else "0.25"
        with pytest.raises(UserError) as e:
            maskrcnn_from_config(det_cfg(f"init={path}", f"model.width={width}"))
        msg = str(e.value)
        assert kind in msg and key in msg and "\n" not in msg, msg

    path = tmp_path / "meta.pt"
    torch.save({"state_dict": sd, "arch": "resnet18", "width": 0.25}, path)
    with pytest.raises(UserError, match="width=0.25"):
        maskrcnn_from_config(det_cfg(f"init={path}", "model.width=0.5"))
    with pytest.raises(UserError, match="neither scratch"):
        maskrcnn_from_config(det_cfg(f"init={tmp_path / 'nope.pt'}"))
    (tmp_path / "junk.pt").write_bytes(b"not torch")
    with pytest.raises(UserError, match="not a readable torch file"):
        maskrcnn_from_config(det_cfg(f"init={tmp_path / 'junk.pt'}"))


def test_backbone_shape_is_taken_from_repr_metadata(tmp_path):
    path = tmp_path / "repr.pt"
    torch.save({"state_dict": build_backbone("resnet18", width=0.5).export_state_dict(), "arch": "resnet18",
                "width": 0.5, "norm": "bn"}, path)
    cfg, notes = weights.adopt_init_backbone(det_cfg(f"init={path}"))
    assert notes == [f"model.width=0.5 (from {path}; config had 0.125)"] and cfg.model.width == 0.5
    maskrcnn_from_config(cfg)  # loads strictly
    cfg, notes = weights.adopt_init_backbone(det_cfg(f"init={path}", "model.width=0.25"), explicit={"width"})
    assert notes == [] and cfg.model.width == 0.25


def test_imagenet_init(tmp_path):
    with pytest.raises(UserError, match="width 1.0"):
        maskrcnn_from_config(det_cfg("init=imagenet", "model.width=0.5"))
    # a local copy of torchvision-style weights (with its classifier) stands in for the download
    import torchvision

    tv = torchvision.models.resnet18().state_dict()
    path = tmp_path / "r18.pth"
    torch.save(tv, path)
    model = maskrcnn_from_config(det_cfg("init=imagenet", f"init_file={path}", "model.width=1.0",
                                         "model.fpn_channels=16"))
    got = body_of(model).state_dict()
    assert torch.equal(got["layer3.0.conv1.weight"], tv["layer3.0.conv1.weight"])
    assert "fc.weight" not in got


# ----------------------------------------------------------------------------- pieces


def test_hflip_boxes_masks_depth():
    img = torch.zeros(3, 4, 10)
    img[:, :, 1] = 1.0
    masks = torch.zeros(1, 4, 10, dtype=torch.uint8)
    masks[0, 1:3, 1:4] = 1
    t = {"boxes": torch.tensor([[1.0, 1.0, 4.0, 3.0]]), "masks": masks, "depth": torch.arange(10.0).expand(4, 10)}
    im2, t2 = hflip(img, t)
    assert im2[0, 0, 8] == 1.0
    assert t2["boxes"].tolist() == [[6.0, 1.0, 9.0, 3.0]]
    ys, xs = torch.nonzero(t2["masks"][0], as_tuple=True)
    assert (xs.min(), xs.max() + 1) == (6, 9)  # the flipped mask lies exactly in the flipped box
    assert t2["depth"][0, 0] == 9.0
    assert t["boxes"].tolist() == [[1.0, 1.0, 4.0, 3.0]]  # input untouched


def test_lr_schedule():
    kw = dict(max_steps=100, warmup_steps=10, warmup_factor=0.1)
    assert schedule.lr_lambda(0, schedule="cosine", **kw) == pytest.approx(0.1)
    assert schedule.lr_lambda(5, schedule="cosine", **kw) == pytest.approx(0.55 * 0.5 * (1 + math.cos(math.pi * .05)))
    assert schedule.lr_lambda(50, schedule="cosine", **kw) == pytest.approx(0.5)
    assert schedule.lr_lambda(100, schedule="cosine", **kw) == pytest.approx(0.0)
    step = dict(schedule="step", milestones=[0.5, 0.8], gamma=0.1, **kw)
    assert [schedule.lr_lambda(s, **step) for s in (20, 50, 79, 80)] == pytest.approx([1, 0.1, 0.1, 0.01])
    with pytest.raises(UserError, match="cosine, step"):
        schedule.lr_lambda(0, schedule="linear", **kw)


def _toy_fit(run_dir, *, max_steps, nan_at=None, resume=False, ckpt_every=2):
    torch.manual_seed(0)
    model = nn.Linear(3, 1)
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    tcfg = {"max_steps": max_steps, "warmup_steps": 0, "warmup_factor": 1.0, "schedule": "constant",
            "milestones": [], "gamma": 0.1}
    sched = schedule.build_scheduler(opt, tcfg)
    x = torch.randn(8, 3)
    calls = {"n": 0, "seen": []}

    def loss_fn(m, batch):
        calls["n"] += 1
        calls["seen"].append(batch["id"])
        loss = ((m(batch["x"]) - 1) ** 2).mean()
        if nan_at is not None and calls["n"] == nan_at:
            loss = loss * float("nan")
        return {"loss": loss, "n_images": 8}

    def batches(epoch, skip=0):
        """Epochs of 3 batches, each its own data (seeded by its place), honouring ``skip``."""
        for e in itertools.count(epoch):
            for i in range(skip if e == epoch else 0, 3):
                g = torch.Generator().manual_seed(100 * e + i)
                yield e, {"id": (e, i), "x": torch.randn(8, 3, generator=g)}

    res = loop.fit(model, opt, sched, loss_fn, batches, run_dir=run_dir, config={"task": "toy"},
                     max_steps=max_steps, device=CPU, ckpt_every=ckpt_every, resume=resume, progress=False,
                     validate_fn=lambda m: {"score": -float(((m(x) - 1) ** 2).mean())})
    res["seen"] = calls["seen"]
    return res, model


def test_nonfinite_loss_stops_and_keeps_last_good_checkpoint(tmp_path):
    with pytest.raises(loop.TrainingDiverged) as e:
        _toy_fit(tmp_path, max_steps=10, nan_at=6)
    msg = str(e.value)
    assert "non-finite loss at step 6" in msg and "last.pt (step 4)" in msg
    ck = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=True)
    assert ck["step"] == 4
    assert all(torch.isfinite(v).all() for v in ck["model"].values())


def test_resume_continues_from_checkpoint(tmp_path):
    full, m_full = _toy_fit(tmp_path / "a", max_steps=6)
    _toy_fit(tmp_path / "b", max_steps=4)
    res, m_res = _toy_fit(tmp_path / "b", max_steps=6, resume=True)
    assert res["step"] == 6 and full["step"] == 6
    # step 4 is mid-epoch (epoch 1, batch 0 used): the resume skips that batch and goes on with the
    # straight run's batches 5 and 6, so it ends on the same weights
    assert full["seen"] == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)] and res["seen"] == full["seen"][4:]
    assert torch.equal(m_full.weight, m_res.weight) and torch.equal(m_full.bias, m_res.bias)
    saved = torch.load(tmp_path / "b" / "model.pt", weights_only=True)
    assert saved["step"] == 6 and saved["config"] == {"task": "toy"}
    with pytest.raises(UserError, match="does not exist"):
        _toy_fit(tmp_path / "c", max_steps=2, resume=True)


def test_bf16_fit_runs_convolutions_in_bf16_and_keeps_fp32_weights(tmp_path, monkeypatch):
    """``fit(bf16=True)`` on a CPU with native bf16 (faked where this one has none: autocast runs
    on any CPU) autocasts the step: a convolution outputs bf16, the weights and the optimizer stay
    fp32. ``bf16=False`` is the plain fp32 step (the cpu grid's fine-tunes)."""
    import alp.models.precision as precision

    if not precision.cpu_bf16_flags():
        monkeypatch.setattr(precision, "cpu_bf16_flags", lambda cpuinfo=None: ["avx512_bf16"])
    seen = {}
    for bf16 in (False, True):
        torch.manual_seed(0)
        model = nn.Sequential(nn.Conv2d(3, 4, 3), nn.Flatten(), nn.LazyLinear(1))
        model(torch.zeros(1, 3, 6, 6))
        dtypes = set()
        model[0].register_forward_hook(lambda m, i, o: dtypes.add(o.dtype))
        opt = torch.optim.SGD(model.parameters(), lr=0.01)
        sched = schedule.build_scheduler(opt, {"max_steps": 3, "warmup_steps": 0, "warmup_factor": 1.0,
                                             "schedule": "constant", "milestones": [], "gamma": 0.1})

        def batches(epoch, skip=0):
            g = torch.Generator().manual_seed(1)
            for e in itertools.count(epoch):
                yield e, torch.randn(2, 3, 6, 6, generator=g)

        loop.fit(model, opt, sched, lambda m, x: {"loss": m(x).float().pow(2).mean(), "n_images": 2}, batches,
                   run_dir=tmp_path / str(bf16), config={}, max_steps=3, device=CPU, bf16=bf16, progress=False)
        assert all(p.dtype == torch.float32 for p in model.parameters())
        seen[bf16] = (dtypes, [p.detach().clone() for p in model.parameters()])
    assert seen[False][0] == {torch.float32} and seen[True][0] == {torch.bfloat16}
    assert not all(torch.equal(a, b) for a, b in zip(seen[False][1], seen[True][1]))  # bf16 rounds differently


class ListDataset(torch.utils.data.Dataset):
    def __init__(self, items):
        self.items = items

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        return self.items[i]


def _item(h, w, image_id, with_box=True):
    masks = torch.zeros(1 if with_box else 0, h, w, dtype=torch.uint8)
    if with_box:
        masks[0, 2:10, 3:9] = 1
    return torch.rand(3, h, w), {
        "boxes": torch.tensor([[3.0, 2.0, 9.0, 10.0]]) if with_box else torch.zeros(0, 4),
        "labels": torch.tensor([1] if with_box else [], dtype=torch.int64),
        "masks": masks, "depth": torch.rand(h, w) + 0.5, "image_id": image_id}


def test_evaluation_counts_images_and_handles_mixed_sizes():
    model = maskrcnn_from_config(det_cfg()).eval()
    ds = ListDataset([_item(40, 60, 0), _item(48, 64, 1), _item(40, 60, 2, with_box=False)])
    with pytest.warns(UserWarning, match="absent"):
        res = evaluate_detection(model, ds, CPU, batch_size=2)
    assert res["n_images"] == 3
    assert res["box_ap50_per_category"]["column"] is None and res["box_ap50_per_category"]["barrel"] is not None
    dup = ListDataset([_item(40, 60, 0), _item(40, 60, 0)])  # two images, one id: one would be dropped
    with pytest.raises(RuntimeError, match="partial"):
        evaluate_detection(model, dup, CPU)

    with pytest.raises(UserError, match="different sizes"):
        resize_batch([torch.zeros(3, 4, 6), torch.zeros(3, 5, 6)], None, None)
    x, d = resize_batch([torch.zeros(3, 4, 6), torch.zeros(3, 5, 6)], [torch.ones(4, 6), torch.zeros(5, 6)], (8, 12))
    assert x.shape == (2, 3, 8, 12) and d.shape == (2, 8, 12) and d[1].max() == 0  # invalid stays invalid
    dmodel = depth_model_from_config(load_config("depth", "smoke", ["device=cpu"]))
    r = evaluate_depth(dmodel, ds, CPU, image_size=[32, 48])
    assert r["n_images"] == 3 and math.isfinite(r["rmse"])

    from alp.downstream.detection import drop_empty

    assert drop_empty(ds).indices == [0, 1]  # the image without instances leaves training
    with pytest.warns(UserWarning, match="only learn background"):
        assert len(drop_empty(ListDataset([_item(40, 60, 0, with_box=False)]))) == 1
    with pytest.raises(UserError, match="no images"):
        evaluate_detection(model, ListDataset([]), CPU)
    with pytest.raises(UserError, match="no images"):
        loader.split_train_val(ListDataset([]), 0.1)


def test_bad_files_are_one_line_errors(tmp_path, capsys):
    from alp.cli import main
    from alp.data.coco import CocoWriter

    assert main(["evaluate", str(tmp_path / "missing"), "--split", "test", "--data", str(tmp_path)]) == 2
    assert "not found" in capsys.readouterr().err
    CocoWriter(tmp_path / "empty").close()
    assert main(["finetune", "detect", "--data", str(tmp_path / "empty"), "--init", "scratch",
                 "--out", str(tmp_path / "run")]) == 2
    assert "empty dataset" in capsys.readouterr().err
    (tmp_path / "notmodel.pt").write_bytes(b"x")
    with pytest.raises(UserError, match="not a readable torch file"):
        load_trained(tmp_path / "notmodel.pt")


# ----------------------------------------------------------------------------- real frames


def test_maskrcnn_overfits_real_frames(real_frames, tmp_path):
    from alp.data.coco import CocoDataset

    ds = CocoDataset(real_frames, load_depth=False)
    # 250 steps: at 150 the fit depends on the CPU's rounding (box / mask AP50 above 50 / 30 on the
    # Intel VM, 46.6 / 22.4 on an AMD EPYC VM, 2026-12-19); at 250 the AMD VM reaches 88.1 / 86.1.
    cfg = det_cfg("train.max_steps=250", "train.val_fraction=0", "train.hflip=0", "train.lr=0.02",
                  "model.width=0.5", "model.fpn_channels=64")
    model0 = maskrcnn_from_config(cfg).eval()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        before = evaluate_detection(model0, ds, CPU)
    with pytest.warns(UserWarning, match="no instances of"):  # 8 frames never hold all eight classes
        finetune("detect", cfg, tmp_path / "run", dataset=ds, progress=False)
    task, model, saved, _ = load_trained(tmp_path / "run")
    stored = torch.load(tmp_path / "run" / "model.pt", weights_only=False)["config"]
    assert type(stored) is dict and stored == cfg.to_dict() == saved  # plain data; loaded back typed, equal
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        after = evaluate_detection(model, ds, CPU)
    assert task == "detect" and after["n_images"] == 8
    assert after["box_ap50"] > 50, after
    assert after["mask_ap50"] > 30, after
    assert after["box_ap50"] > before["box_ap50"] + 30
    assert None in after["box_ap50_per_category"].values()  # absent classes stay absent
    # the small scales' 300 test-time proposals reach the RPN, and torchvision's 1000 find no more
    assert model.rpn._pre_nms_top_n["testing"] == model.rpn._post_nms_top_n["testing"] == 300
    model.rpn._pre_nms_top_n["testing"] = model.rpn._post_nms_top_n["testing"] = 1000
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        wide = evaluate_detection(model, ds, CPU)
    assert after["box_ap50"] >= wide["box_ap50"] - 5 and after["mask_ap50"] >= wide["mask_ap50"] - 5, (after, wide)


def test_depth_learns_real_frames(real_frames, tmp_path):
    from alp.data.coco import CocoDataset

    ds = CocoDataset(real_frames)
    cfg = load_config("depth", "smoke", ["device=cpu", "train.max_steps=100", "train.val_fraction=0",
                                         "train.hflip=0"])
    finetune("depth", cfg, tmp_path / "run", dataset=ds, progress=False)
    _, model, cfg, _ = load_trained(tmp_path / "run")
    res = evaluate_depth(model, ds, CPU, image_size=cfg["image_size"])
    assert res["n_images"] == 8
    assert res["rmse"] < 0.5 * res["rmse_mean_baseline"], res


def test_depth_channels_last_is_the_same_function(real_frames):
    """The depth model runs channels-last (weights and activations): its depth and its
    gradients equal those of the default layout (``model.channels_last=false``) up to float rounding."""
    from alp.data.coco import CocoDataset

    ds = CocoDataset(real_frames)
    torch.manual_seed(0)
    model = depth_model_from_config(load_config("depth", "cpu", ["device=cpu", "init=scratch"])).train()
    assert model.lateral[0].weight.is_contiguous(memory_format=torch.channels_last)
    torch.manual_seed(0)
    plain = depth_model_from_config(load_config("depth", "cpu", ["device=cpu", "init=scratch",
                                                                 "model.channels_last=false"])).train()
    assert plain.lateral[0].weight.is_contiguous() and not plain.channels_last
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), plain.state_dict().values()))
    x = torch.stack([ds[i][0] for i in range(4)])
    outs = []
    for m in (model, plain):
        d = m(x)
        d.mean().backward()
        outs.append((d.detach(), torch.cat([p.grad.flatten() for p in m.parameters()])))
    rel = lambda a, b: float((a - b).norm() / b.norm())  # noqa: E731
    # measured: 2.6e-7 and 7.6e-5 (the first convolution's gradient, a sum over every pixel, 1.5e-3)
    assert rel(outs[0][0], outs[1][0]) < 1e-5 and rel(outs[0][1], outs[1][1]) < 1e-3
    assert outs[1][1].norm() > 0


def test_cli_finetune_evaluate_show_resume(real_frames, tmp_path):
    from alp.cli import main

    run = tmp_path / "run"
    common = ["--data", str(real_frames), "--init", "scratch", "--out", str(run), "--no-progress"]
    assert main(["finetune", "detect", *common, "train.max_steps=4", "train.val_fraction=0.25"]) == 0
    assert (run / "config.yaml").is_file() and (run / "model.pt").is_file()
    assert main(["finetune", "detect", *common, "train.max_steps=4"]) == 2  # refuses to overwrite a run
    assert main(["finetune", "detect", "--out", str(run), "--resume", "--no-progress", "train.max_steps=6"]) == 0
    assert torch.load(run / "checkpoints" / "last.pt", weights_only=True)["step"] == 6
    assert main(["finetune", "detect", "--out", str(run), "--resume", "train.lr=0.5"]) == 2

    assert main(["evaluate", str(run), "--split", "train", "--data", str(real_frames)]) == 0
    rec = json.loads((run / "eval_train.json").read_text())
    assert rec["n_images"] == 8 and rec["split"] == "train" and rec["task"] == "detect"
    assert rec["code_version"]["alp"] and "box_ap50" in rec["metrics"] and rec["config"]["task"] == "detect"
    assert rec["model"].endswith("model.pt") and rec["data"] == str(real_frames.resolve())
    rec2 = evaluate_model(run, real_frames, backend="faster_coco_eval")
    for key in ("box_ap50", "mask_ap50"):
        a, b = rec["metrics"][key], rec2["metrics"][key]
        assert (a is None and b is None) or a == pytest.approx(b, abs=1e-6)

    png = tmp_path / "pred.png"
    assert main(["show-predictions", str(run), str(real_frames), "--out", str(png), "--num", "2"]) == 0
    assert png.stat().st_size > 1000

    drun = tmp_path / "drun"
    assert main(["finetune", "depth", "--data", str(real_frames), "--init", "scratch", "--out", str(drun),
                 "--no-progress", "train.max_steps=3"]) == 0
    assert main(["evaluate", str(drun), "--split", "test", "--data", str(real_frames),
                 "--out", str(tmp_path / "d.json")]) == 0
    drec = json.loads((tmp_path / "d.json").read_text())
    assert drec["metrics"]["n_images"] == 8 and drec["metrics"]["rmse"] > 0
    assert main(["show-predictions", str(drun), str(real_frames), "--out", str(tmp_path / "d.png"), "--num", "2"]) == 0


def test_vit_depth_decoder_shapes_and_init(tmp_path):
    from alp.downstream.depth import ViTDepth, depth_loss
    from alp.models.backbone import ViTBackbone

    torch.manual_seed(0)
    enc = ViTBackbone("vit_b_16", image_size=32)
    sd = enc.export_state_dict()
    path = tmp_path / "vit.pt"
    torch.save(sd, path)
    cfg = load_config("depth", "paper", [f"init={path}", "model.vit_image_size=32", "model.vit_decoder_dim=32",
                                          "model.vit_decoder_layers=1"])
    model = depth_model_from_config(cfg, init_depth=2.0)
    assert isinstance(model, ViTDepth) and model.decoder.layers[0].self_attn.num_heads == 8
    got = model.encoder_body.state_dict()
    assert all(torch.equal(got[k], sd[k]) for k in sd)
    x = torch.rand(2, 3, 24, 32)
    pred = model(x)
    assert pred.shape == (2, 24, 32) and bool((pred > 0).all())
    assert pred.mean().item() == pytest.approx(2.0, rel=1e-3)  # readout starts at the training mean depth
    target = torch.full((2, 24, 32), 3.0)
    target[:, :4] = 0  # invalid rows are not in the loss
    assert depth_loss(pred, target, "l1").item() == pytest.approx(1.0, rel=1e-3)
    depth_loss(pred, target, "silog").backward()


def test_random_hflip_draws_once_per_image_only_when_it_may_flip():
    """detection and depth share one flip: prob 0 leaves the random stream alone, prob 1
    always mirrors; otherwise one draw per image decides, as before the merge."""
    from alp.data.transforms import random_hflip

    img = torch.arange(6.0).reshape(1, 2, 3).expand(3, 2, 3)
    t = {"boxes": torch.tensor([[0.0, 0.0, 1.0, 2.0]]), "depth": torch.arange(6.0).reshape(2, 3)}
    g = torch.Generator().manual_seed(0)
    state = g.get_state()
    same, t0 = random_hflip(img, t, 0.0, g)
    assert same is img and t0 is t and torch.equal(g.get_state(), state)
    flipped, t1 = random_hflip(img, t, 1.0, g)
    assert torch.equal(flipped, img.flip(-1)) and t1["boxes"].tolist() == [[2.0, 0.0, 3.0, 2.0]]
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    picks = [random_hflip(img, t, 0.5, g1)[0] is not img for _ in range(20)]
    assert picks == [float(torch.rand((), generator=g2)) < 0.5 for _ in range(20)] and 0 < sum(picks) < 20
