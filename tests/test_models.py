"""Heads, policy and the gradient routing of each method (no simulator)."""
import pytest
import torch

from alp.config import load_config
from alp.errors import UserError
from alp.models.backbone import build_backbone
from alp.models.heads import CRLHead, IDMHead, augment
from alp.rl.rewards import RNDReward, RewardTrainer
from alp.rl.networks import build_networks


def test_idm_head_shapes_and_loss():
    head = IDMHead(features_dim=16, k=4, proj_hidden=8, proj_dim=8, pred_hidden=8)
    feats = torch.randn(5, 5, 16)                 # [B, k+1, D]
    logits = head(feats)
    assert logits.shape == (5, 4, 3)
    actions = torch.randint(0, 3, (5, 4))
    out = head.loss(feats, actions)
    ce = torch.nn.functional.cross_entropy(logits.reshape(-1, 3), actions.reshape(-1))
    assert torch.allclose(out["loss"], ce) and 0 <= out["accuracy"] <= 1


def test_rnd_reward_falls_on_a_repeated_observation():
    torch.manual_seed(0)
    model = RNDReward(features_dim=32, hidden=64, out_dim=16)
    trainer = RewardTrainer(model, lr=1e-3, epochs=1, num_minibatches=1)
    seen, novel = torch.randn(1, 32), torch.randn(1, 32)
    first = model.error(None, seen).item()
    for _ in range(100):
        trainer.update(torch.zeros(1, 1, 1, 3, dtype=torch.uint8), seen, {})
    assert model.error(None, seen).item() < 0.1 * first
    assert model.error(None, novel).item() > 5 * model.error(None, seen).item()


def test_augment_keeps_shape_and_range_and_differs():
    torch.manual_seed(0)
    x = torch.rand(4, 3, 24, 32)
    a, b = augment(x), augment(x)
    assert a.shape == x.shape and a.min() >= 0 and a.max() <= 1
    assert not torch.allclose(a, b)


def test_crl_infonce_prefers_matching_views():
    torch.manual_seed(0)
    head = CRLHead(8, 16, 16, temperature=0.07)
    f = torch.randn(6, 8)
    matched = head.loss(f, f + 0.01 * torch.randn(6, 8))["loss"]
    shuffled = head.loss(f, f[torch.randperm(6)])["loss"]
    assert matched < shuffled
    assert torch.allclose(head.similarity(f, f), torch.ones(6), atol=1e-5)


def test_backbone_export_loads_into_torchvision_resnet():
    import torchvision
    bb = build_backbone("resnet18", 1.0)
    net = torchvision.models.resnet18()
    missing, unexpected = net.load_state_dict(bb.export_state_dict(), strict=False)
    assert set(missing) == {"fc.weight", "fc.bias"} and not unexpected


# ---- gradient routing: which losses reach which backbone ------------------------------

def _batch(cfg, T=10, n=2):
    torch.manual_seed(1)
    return {
        "obs": torch.randint(0, 255, (T + 1, n, 32, 40, 3), dtype=torch.uint8),
        "masks": torch.ones(T + 1, n), "prev_actions": torch.randint(0, 4, (T + 1, n)),
        "actions": torch.randint(0, 3, (T, n)), "log_probs": torch.full((T, n), -1.1),
        "values": torch.zeros(T, n), "dones": torch.zeros(T, n), "advantages": torch.randn(T, n),
        "returns": torch.randn(T, n), "state": torch.zeros(n, 2, cfg["model"]["hidden_size"]),
    }


def _grad_norm(module):
    gs = [p.grad.abs().sum() for p in module.parameters() if p.grad is not None]
    return float(sum(gs)) if gs else 0.0


def _ppo_and_idm_grads(name):
    from alp.rl.ppo import PPO
    cfg = load_config(name, "smoke")
    nets = build_networks(cfg)
    batch = _batch(cfg)
    out = {}
    for part in ("ppo", "idm"):
        ppo = PPO(nets.actor_critic, nets.aux_losses if part == "idm" else {})
        ppo.optimizer.zero_grad(set_to_none=True)
        for m in nets.modules().values():
            m.zero_grad(set_to_none=True)
        if part == "ppo":
            loss, _ = ppo.minibatch_loss(batch, clip=0.1)
        else:
            ac = nets.actor_critic
            feats = ac.encode(batch["obs"].flatten(0, 1)).view(11, 2, -1)
            loss = nets.aux_losses["idm"](batch, feats)["loss"] if "idm" in nets.aux_losses else None
        if loss is not None:
            loss.backward()
        out[part] = (_grad_norm(nets.representation), _grad_norm(nets.actor_critic.backbone))
    return out


def test_rnd_alp_backbone_gets_gradient_from_ppo_and_from_idm():
    g = _ppo_and_idm_grads("rnd_alp")
    assert g["ppo"][0] > 0, "PPO loss must reach the shared backbone"
    assert g["idm"][0] > 0, "IDM loss must reach the shared backbone"


def test_rnd_representation_gets_no_gradient_from_ppo():
    g = _ppo_and_idm_grads("rnd")
    rep_grad, policy_backbone_grad = g["ppo"]
    assert rep_grad == 0.0 and policy_backbone_grad > 0


def test_rnd_alp_idm_representation_trained_only_by_idm():
    g = _ppo_and_idm_grads("rnd_alp_idm")
    assert g["ppo"][0] == 0.0 and g["idm"][0] > 0 and g["idm"][1] == 0.0


def test_rnd_alp_pg_has_no_idm_and_pg_reaches_backbone():
    cfg = load_config("rnd_alp_pg", "smoke")
    assert not build_networks(cfg).aux_losses
    assert _ppo_and_idm_grads("rnd_alp_pg")["ppo"][0] > 0


@pytest.mark.parametrize("name", ["rnd", "crl"])
def test_reward_loss_trains_own_representation(name):
    cfg = load_config(name, "smoke")
    nets = build_networks(cfg)
    obs = torch.randint(0, 255, (6, 32, 40, 3), dtype=torch.uint8)
    out = nets.reward_model.loss(obs, None, {})
    out["loss"].backward()
    assert _grad_norm(nets.representation) > 0
    assert _grad_norm(nets.actor_critic.backbone) == 0.0


def test_rnd_alp_reward_loss_does_not_reach_shared_backbone():
    nets = build_networks(load_config("rnd_alp", "smoke"))
    obs = torch.randint(0, 255, (6, 32, 40, 3), dtype=torch.uint8)
    feats = nets.actor_critic.encode(obs)
    r, cache = nets.reward_model.rewards(obs, feats)
    assert r.shape == (6,)
    nets.reward_model.loss(obs, feats, cache)["loss"].backward()
    assert _grad_norm(nets.actor_critic.backbone) == 0.0
    assert _grad_norm(nets.reward_model.head) > 0


def test_crl_alp_backbone_gets_ppo_and_idm_and_its_reward_network_only_the_infonce():
    """crl_alp as the paper's Algorithm 1: M_repr from PPO and the IDM, the reward network (CRL's own
    encoder) from its InfoNCE alone."""
    from alp.rl.rewards import RewardTrainer

    g = _ppo_and_idm_grads("crl_alp")
    assert g["ppo"][0] > 0 and g["idm"][0] > 0
    nets = build_networks(load_config("crl_alp", "smoke"))
    obs = torch.randint(0, 255, (6, 32, 40, 3), dtype=torch.uint8)
    nets.reward_model.loss(obs, nets.actor_critic.encode(obs), {})["loss"].backward()
    assert _grad_norm(nets.actor_critic.backbone) == 0.0 and _grad_norm(nets.reward_model) > 0
    backbone_ids = {id(p) for p in nets.actor_critic.backbone.parameters()}
    assert not backbone_ids & {id(p) for p in RewardTrainer(nets.reward_model).params}


def test_crl_alp_original_contrastive_loss_trains_the_shared_backbone():
    from alp.rl.rewards import RewardTrainer

    nets = build_networks(load_config("crl_alp_original", "smoke"))
    obs = torch.randint(0, 255, (6, 32, 40, 3), dtype=torch.uint8)
    feats = nets.actor_critic.encode(obs)
    r, cache = nets.reward_model.rewards(obs, feats)
    assert r.shape == (6,) and not cache  # no cached no-grad features: the loss re-encodes with grad
    nets.reward_model.loss(obs, feats, cache)["loss"].backward()
    assert _grad_norm(nets.actor_critic.backbone) > 0 and _grad_norm(nets.reward_model.head) > 0
    trainer = RewardTrainer(nets.reward_model)
    backbone_ids = {id(p) for p in nets.actor_critic.backbone.parameters()}
    assert backbone_ids <= {id(p) for p in trainer.params}, "its optimiser steps the shared backbone"


def test_normalized_advantages_make_the_policy_loss_blind_to_their_offset_and_scale(tmp_path):
    """ppo.normalize_advantages: advantages A and 3A + 5 give the same loss; unset, they do not."""
    from alp.rl.ppo import PPO

    cfg = load_config("crl_alp", "smoke")
    nets = build_networks(cfg)
    batch = _batch(cfg)
    shifted = batch | {"advantages": 3 * batch["advantages"] + 5}
    with torch.no_grad():
        for normalize, same in ((True, True), (False, False)):
            ppo = PPO(nets.actor_critic, {}, normalize_advantages=normalize)
            a, b = ppo.minibatch_loss(batch, 0.1)[0], ppo.minibatch_loss(shifted, 0.1)[0]
            assert torch.allclose(a, b, atol=1e-5) == same, (normalize, a, b)
    on = tmp_path / "on.yaml"  # an optional key: set in a config file, not as key=value
    on.write_text("base: crl_alp\nppo: {normalize_advantages: true}\n")
    assert PPO.from_config(load_config(str(on), "smoke")["ppo"], nets.actor_critic, {}, {}).normalize_advantages
    assert not PPO.from_config(cfg["ppo"], nets.actor_critic, {}, {}).normalize_advantages


def test_rnd_cannot_train_a_shared_backbone():
    with pytest.raises(UserError, match="reward.encoder=shared is for crl"):
        build_networks(load_config("rnd_alp", "smoke", ["reward.encoder=shared"]))


def test_input_pool_is_avg_pool_bit_for_bit():
    """The backbone's 2x2 input pool is written as three adds for speed; it must round as
    torch's avg_pool2d does, on both memory layouts, with gradient, and fall back on odd sizes."""
    import torch.nn.functional as F
    from alp.models.backbone import AvgPool2x2
    g = torch.Generator().manual_seed(0)
    pool = AvgPool2x2()
    x = torch.rand(5, 3, 120, 160, generator=g)
    frames = torch.randint(0, 256, (5, 120, 160, 3), dtype=torch.uint8, generator=g)
    for inp in (x, x * 1e-3 - 0.5, frames.permute(0, 3, 1, 2).float().div(255.0)):  # last: channels-last
        assert torch.equal(pool(inp), F.avg_pool2d(inp, 2))
    from alp.models.policy import prepare_inputs  # the policy's frames: uint8 [B, H, W, 3]
    bb = build_backbone("resnet18", 0.125)
    plain = F.avg_pool2d(frames.permute(0, 3, 1, 2).float(), 2).mul_(1.0 / 255.0)
    assert torch.equal(prepare_inputs(bb, frames), (plain - bb.mean) / bb.std)
    odd = torch.rand(2, 3, 7, 9, generator=g)
    assert torch.equal(pool(odd), F.avg_pool2d(odd, 2))
    a, b = x[:2].clone().requires_grad_(), x[:2].clone().requires_grad_()
    (pool(a) * x[:2, :, ::2, ::2]).sum().backward()
    (F.avg_pool2d(b, 2) * x[:2, :, ::2, ::2]).sum().backward()
    assert torch.equal(a.grad, b.grad)


def test_encode_rgb_equals_backbone_forward():
    from alp.models.policy import encode_rgb
    torch.manual_seed(0)
    bb = build_backbone("resnet18", 0.125).eval()
    x = torch.randint(0, 255, (3, 24, 32, 3), dtype=torch.uint8)
    with torch.no_grad():
        assert torch.allclose(encode_rgb(bb, x), bb(x.permute(0, 3, 1, 2)), atol=1e-4)


# ---- issue 10: the faster update computes the same function as the plain one -----------------
# (speed.legacy_update, which ran the plain one in training, was removed in issue 31)

def test_idm_per_frame_projection_equals_per_window():
    from alp.rl.aux_losses import IDMLoss, idm_windows
    torch.manual_seed(0)
    idm = IDMLoss(features_dim=16, k=4, proj_hidden=8, proj_dim=8, pred_hidden=8)
    batch = {"dones": torch.zeros(9, 3), "actions": torch.randint(0, 3, (9, 3)),
             "obs": torch.zeros(10, 3, 1, 1, 3, dtype=torch.uint8)}
    batch["dones"][4, 1] = 1  # an episode end: windows of env 1 must not cross it
    feats = torch.randn(10, 3, 16, requires_grad=True)
    out = idm(batch, feats)  # the projection once per frame
    (g1,) = torch.autograd.grad(out["loss"], feats)
    t_idx, n_idx = idm_windows(batch["dones"], 4)
    tt = t_idx[:, None] + torch.arange(5)
    ref = idm.head.loss(feats[tt, n_idx[:, None]], batch["actions"][tt[:, :-1], n_idx[:, None]])  # per window
    (g2,) = torch.autograd.grad(ref["loss"], feats)
    assert out["windows"] == 6 * 3 - 4  # 6 starts per env; those at t = 1..4 of env 1 cross its end at step 4
    assert torch.allclose(out["loss"], ref["loss"], atol=1e-6) and torch.allclose(g1, g2, atol=1e-6)


def _storage(cfg, T=12, N=4, seed=3):
    from alp.rl.storage import RolloutStorage
    g = torch.Generator().manual_seed(seed)
    s = RolloutStorage(T, N, (32, 40, 3), cfg["model"]["hidden_size"], 8, state_layers=2)
    s.obs.copy_(torch.randint(0, 255, s.obs.shape, dtype=torch.uint8, generator=g))
    s.actions.copy_(torch.randint(0, 3, s.actions.shape, generator=g))
    s.prev_actions.copy_(torch.randint(0, 4, s.prev_actions.shape, generator=g))
    s.masks.fill_(1.0)
    s.log_probs.fill_(-1.1)
    s.values.copy_(torch.randn(s.values.shape, generator=g))
    s.dones[5, 2] = 1.0
    s.masks[6, 2] = 0.0
    return s, torch.randn(T, N, generator=g), torch.randn(T, N, generator=g)


def test_inputs_prepared_once_per_update_give_the_minibatch_loss_of_encoding_each_minibatch():
    """PPO.update prepares every frame's input (uint8 -> float, pool, normalise) once per update;
    a minibatch's loss and metrics from those inputs are bit-identical to encoding its frames."""
    from alp.rl.ppo import PPO
    cfg = load_config("rnd_alp", "smoke")
    s, adv, ret = _storage(cfg)
    torch.manual_seed(0)
    nets = build_networks(cfg)
    ppo = PPO.from_config(cfg["ppo"], nets.actor_critic, nets.aux_losses, {"idm": 1.0})
    inputs = ppo.prepare_inputs(s.obs)
    assert inputs is not None and inputs.shape[:2] == s.obs.shape[:2]
    batch = next(s.recurrent_minibatches(adv, ret, ppo.num_minibatches, torch.Generator().manual_seed(0)))
    nets.actor_critic.train()
    nets.aux_losses["idm"].train()
    torch.manual_seed(1)  # the IDM's window subsample draws from the global generator
    plain, m_plain = ppo.minibatch_loss(batch, 0.1)
    torch.manual_seed(1)
    once, m_once = ppo.minibatch_loss({**batch, "inputs": inputs[:, batch["env_idx"]]}, 0.1)
    assert torch.equal(plain, once) and m_plain.keys() == m_once.keys()
    assert all(torch.equal(m_plain[k], m_once[k]) for k in m_plain)


def test_encode_float_is_the_backbone_in_float64_with_gradients_and_serves_simclr_and_cpc():
    """encode_float (pool first, channels-last) must be the function ``backbone(x)`` computes: in
    float64 the features and the parameters' gradients agree to 1e-10 (BatchNorm in training mode,
    as in every contrastive update), and SimCLR's and CPC's losses (float32 frames) to rounding."""
    import copy
    from alp.models.heads import augment
    from alp.models.policy import encode_float
    from alp.ssl.objectives import CPC, SimCLR
    torch.manual_seed(0)
    bb = build_backbone("resnet18", 0.125).double().train()
    ref = copy.deepcopy(bb)
    x = torch.rand(6, 3, 48, 64, dtype=torch.float64)
    fa, fb = encode_float(bb, x), ref(x)
    assert torch.allclose(fa, fb, rtol=0, atol=1e-10) and fa.abs().max() > 1e-3
    (fa ** 2).sum().backward()
    (fb ** 2).sum().backward()
    for (n, p), q in zip(bb.named_parameters(), ref.parameters()):
        assert torch.allclose(p.grad, q.grad, rtol=0, atol=1e-10), n

    frames = torch.randint(0, 256, (4, 48, 64, 3), dtype=torch.uint8)
    sim = SimCLR(build_backbone("resnet18", 0.125))
    with torch.no_grad():  # the reference: the same views through backbone(x)
        loss = sim.loss({"rgb": frames}, torch.Generator().manual_seed(1))["loss"]
        g = torch.Generator().manual_seed(1)
        v = frames.permute(0, 3, 1, 2).float().div(255.0)
        views = torch.cat([augment(v, g), augment(v, g)])
        f = sim.backbone(views)
        assert torch.allclose(loss, sim.head.loss(f[:4], f[4:])["loss"], rtol=1e-5, atol=0)
    cpc = CPC(build_backbone("resnet18", 0.125))
    batch = {"anchor": frames, "positive": frames.flip(0), "group": torch.tensor([0, 0, 1, 1]),
             "offset": torch.ones(4, dtype=torch.long)}
    with torch.no_grad():
        got = cpc.loss(batch)["loss"]
        both = torch.cat([frames, frames.flip(0)]).permute(0, 3, 1, 2).float().div(255.0)
        z = cpc.proj(cpc.backbone(both))
        from alp.rl.contrastive import masked_info_nce
        want = masked_info_nce(cpc.pred(z[:4]), z[4:], batch["group"], cpc.temperature, cpc.normalize)["loss"]
        assert torch.allclose(got, want, rtol=1e-5, atol=0)
