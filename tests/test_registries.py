"""Rewards and auxiliary losses are built from name -> class tables (alp.rl.rewards.REWARDS,
alp.rl.aux_losses.AUX_LOSSES): a reward that a test registers, with no edit to alp, is accepted
by the config and trained at smoke scale on the real simulator."""
import pytest
import torch
import torch.nn as nn

from alp.config import ConfigError, load_config
from alp.config_schema import REWARD_TYPES
from alp.rl.aux_losses import AUX_LOSSES, CPCAuxLoss, IDMLoss
from alp.rl.rewards import REWARDS, CRLReward, RNDReward, register_reward
from alp.rl.trainer import Pretrainer

TOY = "toy_brightness"


class BrightnessReward(nn.Module):
    """Toy reward: a learned linear map of a frame's mean colour; its loss pulls the reward to 0."""

    def __init__(self):
        super().__init__()
        self.w = nn.Linear(3, 1)

    @classmethod
    def from_config(cls, cfg, features_dim, make_backbone, policy_backbone, generator=None):
        return cls()

    def _reward(self, rgb):
        return self.w(rgb.float().mean(dim=(1, 2)) / 255.0).squeeze(-1)  # [B, H, W, 3] -> [B]

    @torch.no_grad()
    def rewards(self, rgb, feats):
        return self._reward(rgb), {}

    def loss(self, rgb, feats, cache=None):
        r = self._reward(rgb)
        return {"loss": (r ** 2).mean(), "mean": r.mean().detach()}


@pytest.fixture
def toy_reward():
    """Registered for this test only (other tests' messages list the valid reward types)."""
    register_reward(TOY)(BrightnessReward)
    try:
        yield BrightnessReward
    finally:
        REWARDS.pop(TOY, None)
        if TOY in REWARD_TYPES:
            REWARD_TYPES.remove(TOY)


def test_the_tables_hold_the_shipped_rewards_and_losses():
    assert REWARDS == {"rnd": RNDReward, "crl": CRLReward} and REWARD_TYPES == ["rnd", "crl", "none"]
    assert list(AUX_LOSSES) == ["idm", "cpc"] and AUX_LOSSES["idm"] is IDMLoss and AUX_LOSSES["cpc"] is CPCAuxLoss


def test_each_aux_loss_reads_its_own_coef():
    from alp.rl.networks import build_networks
    cfg = load_config("rnd_alp_cpc", "smoke", ["idm.coef=0.25", "contrastive.coef=0.5"])
    aux = build_networks(cfg).aux_losses
    assert list(aux) == ["idm", "cpc"] and aux["idm"].coef == 0.25 and aux["cpc"].coef == 0.5
    assert list(build_networks(load_config("rnd", "smoke")).aux_losses) == []  # idm.enabled false, no cpc


def test_a_reward_registered_by_a_test_alone_trains_at_smoke_scale(tmp_path, toy_reward):
    msg = str(pytest.raises(ConfigError, load_config, "rnd_alp", "smoke", ["reward.type=toy_nope"]).value)
    assert f"valid: one of rnd, crl, none, {TOY}" in msg
    cfg = load_config("rnd_alp", "smoke", [f"reward.type={TOY}", "collect.enabled=false", "log.progress=false"])
    tr = Pretrainer(cfg, tmp_path / "run", log=False)
    try:
        assert isinstance(tr.nets.reward_model, toy_reward)
        w0 = tr.nets.reward_model.w.weight.detach().clone()
        metrics = [tr.train_update() for _ in range(2)]
        w1 = tr.nets.reward_model.w.weight.detach()
        rewards = tr.storage.rewards.clone()
    finally:
        tr.close()
    assert not torch.equal(w0, w1), "the reward trainer stepped the toy's weights"
    assert all(k in metrics[0] for k in ("reward/intrinsic_raw", "reward/intrinsic", "reward/loss", "reward/mean"))
    assert rewards.abs().sum() > 0 and torch.isfinite(rewards).all()  # PPO's rewards came from the toy
