"""Contrastive baselines (simclr, cpc) on the real frames an rnd_alp smoke run recorded."""
import numpy as np
import pytest
import torch

from alp.config import load_config
from alp.errors import UserError
from alp.rl.trainer import pretrain
from alp.ssl.frames import RecordedFrames
from alp.ssl.trainer import ContrastiveTrainer, train_contrastive


@pytest.fixture(scope="module")
def frames_run(tmp_path_factory):
    """An rnd_alp smoke run with every frame recorded: 2 envs x 512 steps, 32 episodes of 32 steps."""
    run = tmp_path_factory.mktemp("rnd_alp_frames")
    cfg = load_config("rnd_alp", "smoke", ["log.progress=false", "total_frames=1024", "env.max_steps=32",
                                           "record_frames.enabled=true", "record_frames.chunk_size=256",
                                           "collect.enabled=false"])
    code, _ = pretrain(cfg, run, log=False)
    assert code == 0
    return run


def _cfg(name, frames, *over):
    return load_config(name, "smoke", ["log.progress=false", f"data.frames={frames}", *over])


def test_frames_split_by_episode_and_successors(frames_run):
    d = RecordedFrames(frames_run, holdout=0.1)
    assert len(d) == 1024 and d.num_episodes == 32
    assert not set(d.episode[d.train]) & set(d.episode[d.heldout])
    assert set(d.env[d.heldout]) == {0, 1}  # every env keeps held-out episodes (CPC's negatives)
    nxt = d.successors(4)
    for k in range(4):
        ok = nxt[:, k] >= 0
        assert np.all(d.episode[nxt[ok, k]] == d.episode[ok]) and np.all(d.step[nxt[ok, k]] - d.step[ok] == k + 1)
    # every step of a 32-step episode but the last 4 has all 4 successors (steps 0..31 recorded)
    assert (nxt >= 0).all(1).sum() == 32 * 28


@pytest.mark.parametrize("name", ["simclr", "cpc"])
def test_loss_falls_and_heldout_accuracy_beats_chance(frames_run, tmp_path, name):
    code, tr = train_contrastive(_cfg(name, frames_run), tmp_path / name, log=False)
    assert code == 0 and (tmp_path / name / "repr.pt").exists() and (tmp_path / name / "metrics.json").exists()
    first, last = tr.evals[0], tr.evals[-1]
    assert last["heldout/loss"] < first["heldout/loss"] - 0.3, tr.evals
    assert last["heldout/accuracy"] > 3 * last["heldout/chance"], tr.evals
    train = [m["train/loss"] for m in tr.history]
    assert np.mean(train[-10:]) < np.mean(train[:10]) - 0.3
    # repr.pt loads strictly into the downstream models' backbone
    from alp.downstream.weights import init_state_dict
    from alp.models.load import load_body_state_dict
    from alp.models.backbone import build_backbone
    b = tr.cfg["model"]["backbone"]
    sd = init_state_dict(str(tmp_path / name / "repr.pt"), b["arch"], b["width"])
    net = build_backbone(b["arch"], b["width"], b["norm"], b["input_pool"])
    load_body_state_dict(net.body, sd)
    assert torch.equal(net.body.conv1.weight, tr.model.backbone.body.conv1.weight.cpu())


def test_resume_continues_exactly(frames_run, tmp_path):
    over = ("optim.steps=6", "log.checkpoint_every=3", "eval.every=3", "eval.batches=1")
    _, full = train_contrastive(_cfg("cpc", frames_run, *over), tmp_path / "full", log=False)
    _, first = train_contrastive(_cfg("cpc", frames_run, *over), tmp_path / "split", max_steps=3, log=False)
    assert first.step == 3 and not (tmp_path / "split" / "repr.pt").exists()
    _, second = train_contrastive(_cfg("cpc", frames_run, *over), tmp_path / "split", resume=True, log=False)
    assert second.step == 6
    assert [m["train/loss"] for m in full.history[3:]] == [m["train/loss"] for m in second.history]
    assert [e["heldout/loss"] for e in full.evals] == [e["heldout/loss"] for e in second.evals]
    with pytest.raises(UserError, match="already holds a run"):
        ContrastiveTrainer(_cfg("cpc", frames_run, *over), tmp_path / "full", log=False)


def test_imagenet_init_needs_a_weights_file(frames_run, tmp_path):
    with pytest.raises(UserError, match="needs a weights file"):
        ContrastiveTrainer(_cfg("simclr", frames_run, "ssl.init=imagenet"), tmp_path / "a", log=False)
    from alp.models.backbone import build_backbone
    torch.manual_seed(123)
    ref = build_backbone("resnet18", 0.125)
    path = tmp_path / "weights.pt"
    torch.save(ref.export_state_dict(), path)
    tr = ContrastiveTrainer(_cfg("simclr", frames_run, "ssl.init=imagenet", f"ssl.init_file={path}"),
                            tmp_path / "b", log=False)
    assert torch.equal(tr.model.backbone.body.layer4[1].conv2.weight, ref.body.layer4[1].conv2.weight)
    with pytest.raises(UserError, match="data.frames"):
        ContrastiveTrainer(_cfg("simclr", tmp_path / "nothing"), tmp_path / "c", log=False)
