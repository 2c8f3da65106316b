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


def test_cross_validated_ridge_equals_explicit_fold_fits():
    """The held-out error of each fold, from the normal equations' sums, is that of a model fitted
    on the other folds and applied to it (a linear model with a bias, weighted rows)."""
    from alp.downstream.probe import _normal_equations, _solve_ridge, fit_depth

    g = torch.Generator().manual_seed(0)
    x = torch.randn(600, 5, generator=g)
    y = x @ torch.randn(5, generator=g) + 0.5 * torch.randn(600, generator=g) + 3
    w, groups = torch.rand(600, generator=g), torch.arange(60).repeat_interleave(10)
    _, info = fit_depth(x, y, w, [0.01, 1.0, 100.0], groups=groups, folds=3)
    for r in (0.01, 1.0, 100.0):
        sq = 0.0
        for f in range(3):
            held = groups % 3 == f
            a, b, _, t = _normal_equations(x[~held], y[~held], w[~held])
            coef = _solve_ridge(a, b, t, r).float()
            pred = x[held] @ coef[:-1] + coef[-1]
            sq += float((w[held] * (pred - y[held]) ** 2).sum())
        assert info["cv_rmse"][f"{r:g}"] == pytest.approx((sq / float(w.sum())) ** 0.5, rel=1e-5)
    assert info["ridge"] == 0.01  # little noise, 60 images, 5 features: the weakest penalty wins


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
    every random initialisation's by a margin. Measured (this machine, ridge picked by 5-fold
    cross-validation, 40 fit / 40 held-out images): fine-tunes of seeds 0, 1, 2 give 3.57, 3.67, 3.55 m;
    random seeds 0-3 give 4.02, 4.21, 3.93, 4.12 m; predicting the mean depth gives 4.22 m. The worst
    trained to the best random: 0.26 m; this test's pair (seed 0 against random 0-2): 0.36 m."""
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


# ----------------------------------------------------------------------------- alp reproduce


def test_reproduce_plans_a_probe_per_representation_and_seed(tmp_path):
    """Table P adds ``probe/REP/sS`` for each representation of the other requested tables (one
    shared fit set, eval/probe, and the two evaluation sets); without P the plan has none; a probe
    override or a probe result-version bump changes the probe nodes' keys only."""
    from alp import provenance
    from alp.reproduce.graph import Planner, parse_overrides

    without = Planner("smoke", 2, tmp_path).plan(["T3"], {"scratch", "rnd_alp"})
    assert not [n for n in without.nodes if n.startswith("probe/")] and "eval/probe" not in without.nodes
    p = Planner("smoke", 2, tmp_path).plan(["T3", "P"], {"scratch", "rnd_alp"})
    probes = {n for n in p.nodes if n.startswith("probe/")}
    assert probes == {f"probe/{r}/s{s}" for r in ("scratch", "rnd_alp") for s in (0, 1)}
    assert [e["representation"] for e in p.probes] == ["scratch", "rnd_alp"]
    assert set(p.nodes["probe/rnd_alp/s1"].deps) == {"pretrain/rnd_alp/s1", "eval/probe", "eval/train", "eval/test"}
    assert set(p.nodes["probe/scratch/s0"].deps) == {"eval/probe", "eval/train", "eval/test"}
    assert p.nodes["probe/scratch/s0"].key != p.nodes["probe/scratch/s1"].key  # seeded random inits
    assert p.nodes["eval/probe"].key not in (p.nodes["eval/train"].key, p.nodes["eval/test"].key)
    assert {n: v.key for n, v in without.nodes.items()} == {n: p.nodes[n].key for n in without.nodes}
    two = {"scratch", "rnd_alp"}
    q = Planner("smoke", 2, tmp_path, parse_overrides(["probe.depth.folds=3"])).plan(["T3", "P"], two)
    assert {n for n in p.nodes if p.nodes[n].key != q.nodes[n].key} == probes
    bumped = dict(provenance.RESULT_VERSIONS, probe=provenance.RESULT_VERSIONS["probe"] + 1)
    import unittest.mock

    with unittest.mock.patch.dict(provenance.RESULT_VERSIONS, bumped):
        r = Planner("smoke", 2, tmp_path).plan(["T3", "P"], {"scratch", "rnd_alp"})
    assert {n for n in p.nodes if p.nodes[n].key != r.nodes[n].key} == probes
    only = Planner("smoke", 1, tmp_path).plan(["P"], {"scratch", "rnd_alp", "crl"})  # P alone: every table's
    assert [e["representation"] for e in only.probes] == ["scratch", "crl", "rnd_alp"]


def test_report_shows_the_probe_table_with_differences_to_scratch(tmp_path):
    """The report's probe table from made-up node results (a unit test of the report's arithmetic):
    means, stds and the paired differences to the random initialisation, said to be alp's own."""
    from alp.reproduce.graph import Planner, plan_to_json
    from alp.reproduce.node import write_json
    from alp.reproduce.report import build_report, flat

    plan = Planner("smoke", 2, tmp_path / "cache").plan(["P"], {"scratch", "rnd_alp"})
    results = tmp_path / "results"
    (results / "nodes").mkdir(parents=True)
    write_json(plan_to_json(plan), results / "plan.json")
    made_up = {("scratch", 0): 4.0, ("scratch", 1): 4.2, ("rnd_alp", 0): 3.5, ("rnd_alp", 1): 3.9}
    for (rep, seed), rmse in made_up.items():
        node = plan.nodes[f"probe/{rep}/s{seed}"]
        m = {"depth_rmse": rmse, "depth_rmse_mean_baseline": 5.0, "presence_map": 0.5 + 0.1 * (rep == "rnd_alp"),
             "semantic_miou": 0.2, "semantic_miou_objects": 0.1}
        write_json({"name": node.name, "kind": "probe", "key": node.key,
                    "summary": {"metrics": {"train": m, "test": m}}, "seconds": 1.0, "cpu_seconds": 1.0,
                    "finished": "now", "machine": {"host": "h", "cores": 2}},
                   results / "nodes" / f"{flat(node.name)}.json")
    md, _ = build_report(results)
    text = md.read_text()
    assert "## P: Frozen probes (alp's addition, not the paper's)" in text
    assert "alp's addition, not the paper's: the paper only fine-tunes" in text
    rows = [ln for ln in text.splitlines() if ln.startswith(("| From Scratch |", "| RND-ALP |"))]
    assert rows[0].startswith("| From Scratch | 4.100 ± 0.141 | 50.0 ± 0.0 | 20.0 ± 0.0 |")
    assert rows[1].startswith("| RND-ALP | 3.700 ± 0.283 | 60.0 ± 0.0 |")
    assert "train depth RMSE +0.400 ± 0.141 (2/2 seeds better); train presence mAP +10.0 ± 0.0 (2/2" in text
    assert "Predicting the fit set's mean depth everywhere: Train Split 5.000 m, Test Split 5.000 m." in text
