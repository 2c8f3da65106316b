"""Frozen probes (``alp probe``): the metrics against known answers, the command on a real
``repr.pt`` and on scratch, and a depth probe that tells a backbone trained on depth from a
random one.

The data are real simulator frames: two small collect-eval sets of the same two train maps
(80 images each, different poses), one to fine-tune a depth model on, one to probe.
"""
from __future__ import annotations

import json
import math

import pytest
import torch

from alp.config import load_config
from alp.downstream.probe import average_precision, iou_from_confusion, run_probe, semantic_labels

SCENES = ["freedoom2:MAP01", "freedoom2:MAP02"]


# ----------------------------------------------------------------------------- metrics, known answers


def test_average_precision_known_answers():
    # scikit-learn's documented example of average_precision_score: 0.8333...
    assert average_precision(torch.tensor([0.1, 0.4, 0.35, 0.8]), torch.tensor([0, 0, 1, 1])) == \
        pytest.approx(5 / 6, abs=1e-12)
    # By hand: ranks 1 (pos), 2 (neg), 3 (pos), 4 (neg), 5 (pos): (1/1 + 2/3 + 3/5) / 3.
    assert average_precision(torch.tensor([5., 4, 3, 2, 1]), torch.tensor([1, 0, 1, 0, 1])) == \
        pytest.approx((1 + 2 / 3 + 3 / 5) / 3, abs=1e-12)
    # Tied scores enter together: one threshold, precision 1/2 at recall 1.
    assert average_precision(torch.full((4,), 0.5), torch.tensor([1, 0, 1, 0])) == pytest.approx(0.5)
    # A tie between the top positive and a negative: precision 1/2 at recall 1/2, then 2/3 at 1.
    assert average_precision(torch.tensor([0.9, 0.9, 0.5]), torch.tensor([1, 0, 1])) == \
        pytest.approx(0.5 * 0.5 + 0.5 * 2 / 3)
    assert average_precision(torch.tensor([0.9, 0.1]), torch.tensor([1, 0])) == 1.0
    assert average_precision(torch.tensor([0.9, 0.1]), torch.tensor([0, 0])) is None


def test_iou_and_semantic_labels():
    confusion = torch.tensor([[5, 1, 0], [2, 3, 0], [0, 0, 0]])  # rows truth, columns prediction
    assert iou_from_confusion(confusion) == [pytest.approx(5 / 8), pytest.approx(3 / 6), None]
    big = torch.zeros(4, 4, dtype=torch.uint8)
    big[:, :3] = 1
    small = torch.zeros(4, 4, dtype=torch.uint8)
    small[1:3, 1:3] = 1
    labels = semantic_labels({"masks": torch.stack([small, big]), "labels": torch.tensor([8, 2])}, 4, 4)
    assert labels[1, 1] == 8 and labels[0, 0] == 2 and labels[0, 3] == 0  # the smaller instance is in front


# ----------------------------------------------------------------------------- real data


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """Two collect-eval sets of MAP01 and MAP02, 40 views per map each: ``(fit, probe)``."""
    from alp.data.collect_eval import collect_eval

    env = load_config("collect_eval", "smoke")["env"]  # as `alp collect-eval --scale smoke --scenes ...`
    base = tmp_path_factory.mktemp("probe_data")
    return tuple(collect_eval(env, SCENES, 40, base / name, seed=seed, progress=False)
                 for name, seed in (("fit", 5), ("probe", 9)))


@pytest.fixture(scope="module")
def depth_repr(frames, tmp_path_factory):
    """A real repr.pt of a backbone trained on depth: 150 steps of the smoke depth fine-tune on the
    ``fit`` frames, its ResNet body exported by Stage 1's writer (arch, width, norm, input_pool)."""
    from alp.downstream.api import finetune, load_trained
    from alp.rl.networks import export_representation

    out = tmp_path_factory.mktemp("depth_ft")
    cfg = load_config("depth", "smoke", ["device=cpu", f"data={frames[0]}", "train.max_steps=150",
                                         "train.val_fraction=0", "train.ckpt_every=0", "train.warmup_steps=10",
                                         "train.lr=3e-3", "train.seed=0"])
    finetune("depth", cfg, out / "run", progress=False)
    _, net, c, _ = load_trained(out / "run", "cpu")
    backbone = {k: c["model"][k] for k in ("arch", "width", "norm", "input_pool")}
    export_representation(net.backbone, {"model": {"backbone": backbone}, "name": "depth-finetune"}, out / "repr.pt")
    return out / "repr.pt"


def _depth_only(*over):
    return load_config("probe", "smoke", ["device=cpu", "presence.enabled=false", "semantic.enabled=false",
                                          "data.holdout=0.5", *over])


def test_depth_probe_separates_a_backbone_trained_on_depth_from_random_ones(frames, depth_repr):
    """Held-out views of the maps the backbone learned depth on: its linear depth probe must beat
    every random initialisation's by a margin. Measured (this machine, ridge 0.1, 40 fit / 40 held-out
    images): fine-tunes of seeds 0, 1, 2 give 3.54, 3.60, 3.57 m; random seeds 0-3 give 4.07, 4.18,
    3.86, 4.22 m; predicting the mean depth gives 4.22 m. The worst trained to the best random: 0.26 m."""
    probe_data = frames[1]
    trained = run_probe(_depth_only(), str(depth_repr), str(probe_data))
    assert trained["backbone"]["init"] == "file" and trained["backbone"]["input_pool"] is False  # from the file
    t = trained["metrics"]["holdout"]["depth"]
    randoms = [run_probe(_depth_only("model.input_pool=false", f"seed={s}"), "scratch", str(probe_data))
               ["metrics"]["holdout"]["depth"] for s in range(3)]
    best_random = min(r["rmse"] for r in randoms)
    print(f"depth probe RMSE: trained {t['rmse']:.3f} m, random {[round(r['rmse'], 3) for r in randoms]} m, "
          f"mean depth {t['rmse_mean_baseline']:.3f} m")
    assert t["rmse"] < best_random - 0.15, (t["rmse"], [r["rmse"] for r in randoms])
    assert t["rmse"] < 0.9 * t["rmse_mean_baseline"], t
    assert len({r["rmse"] for r in randoms}) == 3  # the seeds draw different backbones


def test_cli_probes_a_pretrained_repr_and_scratch(frames, tmp_path, capsys):
    """``alp probe`` on a real ``alp pretrain`` repr.pt (smoke rnd_alp, 128 frames) and on scratch:
    every probe scored on the held-out share and on an --eval set, a JSON written, deterministic."""
    from alp.cli import main
    from alp.rl.trainer import pretrain

    cfg = load_config("rnd_alp", "smoke", ["total_frames=128", "collect.enabled=false", "log.progress=false",
                                           "log.map_every=0"])
    code, _ = pretrain(cfg, tmp_path / "pre")
    assert code == 0
    fit, probe_data = frames
    outs = {}
    for name, rep in (("pre", str(tmp_path / "pre" / "repr.pt")), ("scratch", "scratch"), ("again", "scratch")):
        outs[name] = tmp_path / f"{name}.json"
        rc = main(["probe", rep, "--data", str(probe_data), "--eval", f"other={fit}", "--out", str(outs[name]),
                   "--no-progress", "device=cpu"])
        assert rc == 0
        assert "depth RMSE" in capsys.readouterr().out
    rec = json.loads(outs["pre"].read_text())
    assert rec["backbone"]["method"] == "rnd_alp" and rec["backbone"]["width"] == 0.125
    assert rec["backbone"]["input_pool"] is True  # pretraining's input pool, from the repr.pt
    assert rec["n_images"] == {"fit": 60, "holdout": 20, "other": 80}
    for split in ("holdout", "other"):
        m = rec["metrics"][split]
        assert math.isfinite(m["depth"]["rmse"]) and m["depth"]["rmse_mean_baseline"] > 0
        assert 0 <= m["presence"]["map"] <= 1 and m["presence"]["n_categories_scored"] >= 1
        assert 0 <= m["semantic"]["miou"] <= 1 and set(m["semantic"]["iou_per_class"]) >= {"background", "imp"}
    assert rec["code_version"]["alp"] and rec["config"]["task"] == "probe"
    assert not list(tmp_path.glob("*.tmp"))
    a, b = (json.loads(outs[k].read_text()) for k in ("scratch", "again"))
    assert a["backbone"]["init"] == "random" and a["metrics"] == b["metrics"]  # deterministic given the seed
    assert a["metrics"] != rec["metrics"]
    # Bad input: one line naming it.
    assert main(["probe", "nothing.pt", "--data", str(probe_data)]) == 2
    assert "neither scratch nor random nor an existing file" in capsys.readouterr().err
    assert main(["probe", str(tmp_path / "pre" / "repr.pt"), "--data", str(probe_data), "model.width=0.25",
                 "--out", str(tmp_path / "x.json")]) == 2
    assert "do not fit the model" in capsys.readouterr().err
