"""Contrastive ALP variants (appendix C): rnd_alp_cpc and crl_alp_simclr on the real simulator."""
import copy

import numpy as np
import pytest
import torch

from alp.config import load_config
from alp.rl.contrastive import MomentumEncoder, masked_info_nce
from alp.rl.trainer import pretrain

# The fall of the InfoNCE (nats) on fixed frames and views over 16 updates, measured on the AMD
# EPYC VM, 2026-12-21: 0.34, 0.48, 0.51, 0.64 for seeds 0-3; with reward.lr=0 (PPO and the IDM
# still train the backbone) 0.02 for seed 0.
MARGIN = 0.2


def test_momentum_update_is_the_moving_average():
    src = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.BatchNorm1d(4))
    mom = MomentumEncoder(src, momentum=0.9)
    before = [p.clone() for p in mom.encoder.parameters()]
    with torch.no_grad():
        for p in src.parameters():
            p.add_(1.0)
    src.train()(torch.randn(5, 3))  # moves the BN statistics
    mom.update()
    for b, pm, p in zip(before, mom.encoder.parameters(), src.parameters()):
        torch.testing.assert_close(pm, 0.9 * b + 0.1 * p)
    torch.testing.assert_close(mom.encoder[1].running_mean, src[1].running_mean)
    assert not any(p.requires_grad for p in mom.encoder.parameters())


def test_masked_info_nce_masks_the_anchor_env():
    q = torch.eye(4)
    z = torch.eye(4)
    out = masked_info_nce(q, z * 10, torch.tensor([0, 0, 1, 1]))
    assert out["accuracy"] == 1.0 and out["chance"] == pytest.approx(1 / 3)


def _run(name, tmp_path, frames=1024):
    cfg = load_config(name, "smoke", ["log.progress=false", "collect.enabled=false", f"total_frames={frames}",
                                      "ppo.lr=0.001", "ppo.lr_anneal=false", "reward.lr=0.001"])
    code, tr = pretrain(cfg, tmp_path / name, log=False)
    assert code == 0 and (tmp_path / name / "repr.pt").exists()
    assert tr.nets.aux_losses["idm"].head.k == 1  # single-step IDM
    mom = tr.nets.reward_model.momentum.encoder.body.conv1.weight
    pol = tr.nets.actor_critic.backbone.body.conv1.weight
    assert not torch.equal(mom, pol)  # a lagging copy, not the backbone itself
    return tr


def test_rnd_alp_cpc_cpc_loss_falls(tmp_path):
    tr = _run("rnd_alp_cpc", tmp_path)
    loss = [m["cpc/loss"] for m in tr.history]
    acc = [m["cpc/accuracy"] for m in tr.history]
    chance = tr.history[-1]["cpc/chance"]
    # medians: a new episode (another scene) can make one update's loss jump
    assert np.median(loss[-4:]) < np.median(loss[:3]) - 1.0, loss
    assert np.median(acc[-4:]) > 5 * chance, acc


def _info_nce_on(model, frames, draws: int = 8) -> float:
    """The mean InfoNCE of ``model`` (a copy: its passes move BatchNorm statistics) on ``frames``
    ``[B, H, W, 3]`` over ``draws`` fixed pairs of views (generator seeds 0..draws-1)."""
    m = copy.deepcopy(model)
    out = []
    with torch.no_grad():
        for s in range(draws):
            m.generator = torch.Generator().manual_seed(s)
            out.append(float(m.loss(frames, None, None)["loss"]))
    return float(np.mean(out))


def test_crl_alp_simclr_infonce_falls(tmp_path, monkeypatch):
    """The InfoNCE that trains the shared backbone falls on the frames of the first rollout,
    scored with the same 8 pairs of views by the reward model before its first update and after
    the last. Fixed frames and views: the loss logged per update moves by ~0.3 with the frames
    each rollout finds, so its trend over 32 updates fell by 0.59 on one host, 0.33 on another
    and 0.15 on a third (stop 38's CI failure); this comparison has no such term."""
    from alp.rl.rewards import RewardTrainer

    first: dict = {}
    update = RewardTrainer.update

    def spy(self, frames, feats, cache, generator=None):
        if not first:
            first["frames"] = frames.clone()
            first["before"] = _info_nce_on(self.model, frames)
        return update(self, frames, feats, cache, generator)

    monkeypatch.setattr(RewardTrainer, "update", spy)
    tr = _run("crl_alp_simclr", tmp_path)
    after = _info_nce_on(tr.nets.reward_model, first["frames"])
    assert after < first["before"] - MARGIN, (first["before"], after)
