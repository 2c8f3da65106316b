"""CRL's reward normalisation (issue 11): centred, so the policy is not swamped by its offset."""
import numpy as np
import pytest
import torch

from alp.config import ConfigError, load_config
from alp.errors import UserError
from alp.models.heads import augment
from alp.rl.rewards import RewardNormalizer, build_reward_model

KNOWN_DEFAULT_VIEW_SUM = 144.9382781982422  # augment(_image_batch(), seed 0) at commit 3e5a2c8


def test_centered_normalizer_known_answer():
    norm = RewardNormalizer(2, mode="centered")
    a = torch.tensor([[1.0, 2.0], [3.0, 4.0]])
    b = torch.tensor([[5.0, 7.0], [9.0, 11.0]])
    out_a = norm(a)
    torch.testing.assert_close(out_a, (a - 2.5) / a.std(unbiased=False), rtol=1e-3, atol=1e-4)
    out_b = norm(b)  # b's own mean; the std of all 8 centred rewards seen so far
    pooled = torch.cat([(a - a.mean()).flatten(), (b - b.mean()).flatten()])
    torch.testing.assert_close(out_b, (b - 8.0) / pooled.std(unbiased=False), rtol=1e-3, atol=1e-4)
    assert abs(out_b.mean().item()) < 1e-6


def test_unknown_normalisation_is_a_user_error():
    with pytest.raises(UserError, match="ppo.normalize_rewards='centred'; valid: returns, rewards, centered"):
        RewardNormalizer(1, mode="centred")


@pytest.mark.parametrize("name", ["crl", "crl_alp"])
def test_crl_configs_centre_a_fake_offset_reward(name):
    """A fake stream shaped like CRL's reward (1 - sim: ~0.15 +- 0.07 on every frame, measured
    at cpu scale) comes out of the configured normaliser with mean ~0; the paper's std-only
    normalisation (still RND's) leaves an offset of ~2 per step on every frame."""
    g = torch.Generator().manual_seed(0)
    stream = [0.15 + 0.07 * torch.randn(64, 8, generator=g) for _ in range(20)]
    cfg = load_config(name, "smoke")
    norm = RewardNormalizer(8, cfg["ppo"]["gamma"], mode=cfg["ppo"]["normalize_rewards"])
    std_only = RewardNormalizer(8, cfg["ppo"]["gamma"], mode="rewards")
    late = [(norm(r).mean().item(), std_only(r).mean().item()) for r in stream][5:]
    assert abs(np.mean([c for c, _ in late])) < 0.1
    assert np.mean([s for _, s in late]) > 1.5
    for rnd in ("rnd", "rnd_alp"):  # RND keeps the paper's normalisation
        assert load_config(rnd, "smoke")["ppo"]["normalize_rewards"] == "rewards"


def test_crl_smoke_rewards_are_centred_on_real_frames(tmp_path):
    """crl at smoke scale on the real simulator: the rewards PPO sees average 0 in every
    update, where the std-only normalisation of the same raw rewards (the old crl default)
    averages > 0.5 (measured 0.6-2.1 per update)."""
    from alp.rl.trainer import Pretrainer

    cfg = load_config("crl", "smoke", ["log.progress=false", "collect.enabled=false"])
    tr = Pretrainer(cfg, tmp_path / "crl", log=False)
    raws = []
    compute = tr.learner.reward_trainer.rewards

    def keep_raw(frames, feats, chunk=256):
        raw, cache = compute(frames, feats, chunk)
        raws.append(raw.clone())
        return raw, cache

    tr.learner.reward_trainer.rewards = keep_raw
    try:
        assert tr.train() == 0
    finally:
        tr.close()
    seen = [m["reward/intrinsic"] for m in tr.history]
    std_only = RewardNormalizer(cfg["num_envs"], mode="rewards")
    old = [std_only(r.view(-1, cfg["num_envs"])).mean().item() for r in raws]
    assert len(seen) == len(old) == 8
    assert np.mean(old) > 0.5, old
    assert max(abs(x) for x in seen) < 1e-3, seen


# ---------------------------------------------------------------- the views (reward.views)

def _image_batch():
    return (torch.arange(2 * 3 * 6 * 8, dtype=torch.float32).view(2, 3, 6, 8) % 17) / 16


def test_default_views_draw_what_they_always_drew():
    """The grid's cache keys assume `crl`'s views are unchanged: a seeded known answer of the
    default augmentation (crop, flip, saturation only), recorded before `jitter` existed."""
    out = augment(_image_batch(), torch.Generator().manual_seed(0))
    assert out.sum().item() == pytest.approx(KNOWN_DEFAULT_VIEW_SUM, rel=1e-6)


def _reference_augment(rgb, generator, scale=(0.08, 1.0), ratio=(3 / 4, 4 / 3), saturation=0.8, flip_p=0.5,
                       jitter=0.0, jitter_p=0.8, greyscale_p=0.0):
    """``augment`` as first written: the plain formulas, a new tensor per operation (same draws)."""
    import torch.nn.functional as F
    grey = lambda x: (0.299 * x[:, 0] + 0.587 * x[:, 1] + 0.114 * x[:, 2]).unsqueeze(1)  # noqa: E731
    B = rgb.shape[0]
    u = lambda *s: torch.rand(*s, generator=generator)  # noqa: E731
    area = scale[0] + (scale[1] - scale[0]) * u(B)
    log_r = torch.log(torch.tensor(ratio))
    r = torch.exp(log_r[0] + (log_r[1] - log_r[0]) * u(B))
    w, h = torch.sqrt(area * r).clamp(max=1.0), torch.sqrt(area / r).clamp(max=1.0)
    cx, cy = (1 - w) * (2 * u(B) - 1), (1 - h) * (2 * u(B) - 1)
    flip = torch.where(u(B) < flip_p, -1.0, 1.0)
    theta = torch.zeros(B, 2, 3)
    theta[:, 0, 0], theta[:, 0, 2], theta[:, 1, 1], theta[:, 1, 2] = w * flip, cx, h, cy
    grid = F.affine_grid(theta, list(rgb.shape), align_corners=False)
    x = F.grid_sample(rgb, grid, mode="bilinear", padding_mode="reflection", align_corners=False)
    if not jitter:
        f = (1 - saturation + 2 * saturation * u(B)).view(B, 1, 1, 1)
        return (grey(x) + f * (x - grey(x))).clamp(0, 1)
    on = (u(B) < jitter_p).float().view(B, 1, 1, 1)
    factor = lambda k: 1 + on * k * (2 * u(B) - 1).view(B, 1, 1, 1)  # noqa: E731
    x = (x * factor(0.8 * jitter)).clamp(0, 1)
    mean = grey(x).mean(dim=(2, 3), keepdim=True)
    x = (mean + factor(0.8 * jitter) * (x - mean)).clamp(0, 1)
    g = grey(x)
    x = (g + factor(0.8 * jitter) * (x - g)).clamp(0, 1)
    angle = 2 * torch.pi * min(0.2 * jitter, 0.5) * (2 * u(B) - 1) * on.view(B)
    to_yiq = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])
    rot = torch.zeros(B, 3, 3)
    rot[:, 0, 0] = 1
    rot[:, 1, 1], rot[:, 1, 2], rot[:, 2, 1], rot[:, 2, 2] = torch.cos(angle), -torch.sin(angle), torch.sin(angle), torch.cos(angle)
    x = torch.einsum("bij,bjhw->bihw", torch.linalg.inv(to_yiq) @ rot @ to_yiq, x).clamp(0, 1)
    gr = (u(B) < greyscale_p).float().view(B, 1, 1, 1)
    return gr * grey(x).expand_as(x) + (1 - gr) * x


@pytest.mark.parametrize("views", [{}, {"scale": (0.3, 1.0), "jitter": 1.2, "jitter_p": 0.8, "greyscale_p": 0.2}],
                         ids=["default", "original"])
def test_in_place_views_are_bit_identical_to_the_plain_formulas(views):
    """augment's colour steps work in place for speed; the views of a frame-sized batch (from
    uint8, as the reward sees them) must equal the plain formulas' bit for bit, so no cached
    CRL or SimCLR run changes."""
    frames = torch.randint(0, 256, (16, 120, 160, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(4))
    x = frames.permute(0, 3, 1, 2).float().div(255.0)
    fast = augment(x, torch.Generator().manual_seed(5), **views)
    assert torch.equal(fast, _reference_augment(x, torch.Generator().manual_seed(5), **views))
    assert torch.equal(x, frames.permute(0, 3, 1, 2).float().div(255.0))  # the input is left alone


def test_crop_grid_is_affine_grid_bit_for_bit():
    """augment builds its crop's sampling grid without affine_grid's bmm, for speed; the grid
    must be affine_grid's exactly (flips, crops inside and past the image, odd sizes)."""
    import torch.nn.functional as F
    from alp.models.heads import crop_grid
    g = torch.Generator().manual_seed(3)
    for B, H, W in ((64, 120, 160), (7, 33, 45)):
        sx, sy = torch.rand(B, generator=g) * 4 - 2, torch.rand(B, generator=g) * 2
        tx, ty = torch.rand(B, generator=g) * 2 - 1, torch.rand(B, generator=g) * 2 - 1
        theta = torch.zeros(B, 2, 3)
        theta[:, 0, 0], theta[:, 0, 2], theta[:, 1, 1], theta[:, 1, 2] = sx, tx, sy, ty
        assert torch.equal(crop_grid(sx, tx, sy, ty, H, W), F.affine_grid(theta, [B, 3, H, W], align_corners=False))


def test_colour_jitter_is_the_identity_when_it_does_not_fire():
    x = torch.rand(4, 3, 12, 16, generator=torch.Generator().manual_seed(1))
    same = dict(scale=(1.0, 1.0), ratio=(1.0, 1.0), flip_p=0.0, greyscale_p=0.0)
    out = augment(x, torch.Generator().manual_seed(2), jitter=1.2, jitter_p=0.0, **same)
    torch.testing.assert_close(out, x, atol=1e-5, rtol=0)
    moved = augment(x, torch.Generator().manual_seed(2), jitter=1.2, jitter_p=1.0, **same)
    assert (moved - x).abs().mean() > 0.02  # and it does change the colours when it fires


def test_greyscale_views_have_equal_channels():
    out = augment(torch.rand(4, 3, 12, 16), torch.Generator().manual_seed(3), jitter=1.2, greyscale_p=1.0)
    torch.testing.assert_close(out[:, 0], out[:, 1])
    torch.testing.assert_close(out[:, 1], out[:, 2])


def test_crl_original_config_reaches_the_reward_and_bad_views_are_one_line_errors():
    cfg = load_config("crl_original", "smoke")
    reward = build_reward_model(cfg["reward"], 32, lambda: torch.nn.Linear(1, 32), None)
    assert reward.view_args == {"scale": (0.3, 1.0), "jitter": 1.2, "jitter_p": 0.8, "greyscale_p": 0.2}
    assert cfg["reward"]["lr"] == 1e-5
    for name in ("crl", "crl_alp", "crl_alp_original"):  # every CRL exploration method has the original's views
        assert load_config(name, "smoke")["reward"]["views"] == cfg["reward"]["views"], name
    with pytest.raises(ConfigError, match=r"reward.views.crop_scale=\[0.9, 0.2\]; valid: low <= high"):
        load_config("crl_original", "smoke", ["reward.views.crop_scale=[0.9,0.2]"])


@pytest.mark.parametrize("encoder", ["shared", "momentum"])
def test_frozen_view_stats_keep_the_shared_backbones_running_statistics(encoder, tmp_path):
    """reward.view_stats=frozen: the InfoNCE's augmented views still train the shared backbone
    (its weights get gradients, BatchNorm normalises with the views' batch statistics), but the
    running statistics the policy acts with stay exactly as they were; with update (the default), they move."""
    from alp.models.backbone import build_backbone

    def run(view_stats):
        torch.manual_seed(0)
        cfg = load_config("crl_alp", "smoke")["reward"].to_dict() | {"encoder": encoder}  # a section built in code
        assert cfg["view_stats"] == "update"  # _pretrain.yaml's default
        cfg["view_stats"] = view_stats
        backbone = build_backbone("resnet18", 0.125, "bn", True)
        reward = build_reward_model(cfg, backbone.features_dim, None, backbone, torch.Generator().manual_seed(0))
        stats = {k: v.clone() for k, v in backbone.state_dict().items() if "running" in k}
        rgb = torch.randint(0, 256, (6, 48, 64, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(1))
        out = reward.loss(rgb, None, {})
        out["loss"].backward()
        assert sum(p.grad.abs().sum() for p in backbone.parameters() if p.grad is not None) > 0
        moved = [k for k, v in backbone.state_dict().items() if "running" in k and not torch.equal(v, stats[k])]
        return moved, out["loss"].item()

    frozen, loss_frozen = run("frozen")
    assert frozen == []
    moved, loss_update = run("update")
    assert len(moved) > 10  # every BatchNorm layer's mean and var
    assert loss_frozen == pytest.approx(loss_update, rel=1e-6)  # the same loss: only the bookkeeping differs
    bad = tmp_path / "bad.yaml"
    bad.write_text("base: crl_alp\nreward: {view_stats: always}\n")
    with pytest.raises(ConfigError, match=r"reward.view_stats='always'; valid: one of update, frozen"):
        load_config(str(bad), "smoke")


def test_reward_draws_average_independent_pairs_and_leave_the_default_alone():
    """reward.draws=n: the reward is the mean of n pairs of views, drawn one after another from
    the run's generator (so n single-pair calls on the same generator give the same mean). The
    default, in every resolved config, is the original's one pair."""
    cfg = load_config("crl", "smoke", ["reward.draws=3"])["reward"]
    assert cfg["draws"] == 3 and load_config("crl", "cpu")["reward"]["draws"] == 1
    assert load_config("rnd_alp", "smoke").reward.draws == 1  # the default is no crl-only setting
    from alp.models.backbone import build_backbone

    torch.manual_seed(0)
    make = lambda: build_backbone("resnet18", 0.125, "bn", True)  # noqa: E731
    reward = build_reward_model(cfg, make().features_dim, make, None)
    frames = torch.randint(0, 256, (6, 24, 32, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(1))
    reward.generator = torch.Generator().manual_seed(2)
    mean3, _ = reward.rewards(frames, None)
    reward.generator, reward.draws = torch.Generator().manual_seed(2), 1
    singles = torch.stack([reward.rewards(frames, None)[0] for _ in range(3)])
    torch.testing.assert_close(mean3, singles.mean(0), rtol=1e-6, atol=1e-7)
    assert (singles.std(0) > 1e-4).all()  # the three pairs do differ: the mean is not one pair
    with pytest.raises(ConfigError, match=r"reward.draws=0; valid: an integer >= 1"):
        load_config("crl", "smoke", ["reward.draws=0"])
    with pytest.raises(ConfigError, match=r"reward.draws=2 with reward.type=rnd.*valid: draws > 1 only for a crl"):
        load_config("rnd_alp", "smoke", ["reward.draws=2"])  # RND has no views: the key would do nothing
    with pytest.raises(ConfigError, match=r"reward.draws=2 with reward.type=crl, encoder=momentum"):
        load_config("crl_alp_simclr", "smoke", ["reward.draws=2"])
