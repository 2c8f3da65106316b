"""Contrastive ALP variants (appendix C): rnd_alp_cpc and crl_alp_simclr on the real simulator."""
import numpy as np
import pytest
import torch

from alp.config import load_config
from alp.rl.contrastive import MomentumEncoder, masked_info_nce
from alp.rl.trainer import pretrain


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


def test_crl_alp_simclr_infonce_falls(tmp_path):
    # 32 updates: over 16 the fall depends on the CPU's rounding (Intel VM, 2026-12-18: fitted fall
    # 0.33; AMD EPYC VM, 2026-12-19: 0.11); over 32 the AMD VM's fitted fall is 0.59.
    tr = _run("crl_alp_simclr", tmp_path, frames=2048)
    loss = [m["reward/loss"] for m in tr.history]
    # The fall of a least-squares line through all updates, not the first 3 against the last 3:
    # an update's loss moves by ~0.3 with the frames its rollout found (on the Intel VM of
    # 2026-12-18 the 3-vs-3 means fell by 0.20 while the fitted fall was 0.33, t = -2.5).
    slope = np.polyfit(np.arange(len(loss)), loss, 1)[0]
    assert slope * (len(loss) - 1) < -0.2, loss
