"""Exact checks of the RL math (no simulator): GAE, IDM windows, storage, normaliser, LSTM masks."""
import numpy as np
import pytest
import torch

from alp.rl.rewards import RewardNormalizer, RunningMeanStd
from alp.rl.returns import gae
from alp.rl.aux_losses import idm_windows
from alp.rl.storage import RolloutStorage


def test_gae_matches_hand_computation():
    g, lam = 0.9, 0.8
    rewards = torch.tensor([[1.0], [0.0], [2.0]])
    values = torch.tensor([[0.5], [1.0], [-1.0], [3.0]])
    dones = torch.tensor([[0.0], [1.0], [0.0]])  # step 1 ends the episode: no bootstrap from V(o_2)
    adv, ret = gae(rewards, values, dones, g, lam)
    d2 = 2.0 + g * 3.0 - (-1.0)            # 4.7
    d1 = 0.0 + 0.0 - 1.0                   # -1.0 (done)
    d0 = 1.0 + g * 1.0 - 0.5               # 1.4
    a2 = d2
    a1 = d1                                 # the done cuts the trace
    a0 = d0 + g * lam * a1
    assert torch.allclose(adv[:, 0], torch.tensor([a0, a1, a2]))
    assert torch.allclose(ret, adv + values[:-1])


def test_gae_lambda_one_is_discounted_return():
    T = 5
    rewards = torch.arange(1.0, T + 1).view(T, 1)
    values = torch.zeros(T + 1, 1)
    adv, ret = gae(rewards, values, torch.zeros(T, 1), gamma=0.5, gae_lambda=1.0)
    expect = [sum(0.5 ** (j - t) * float(rewards[j]) for j in range(t, T)) for t in range(T)]
    assert torch.allclose(ret[:, 0], torch.tensor(expect))


def test_idm_windows_never_cross_an_episode_end():
    torch.manual_seed(0)
    T, N, k = 64, 6, 8
    dones = (torch.rand(T, N) < 0.05).float()
    dones[10, 0] = 1.0
    t_idx, n_idx = idm_windows(dones, k)
    # episode index of every frame o_0..o_T: frame t+1 starts a new episode when dones[t]
    episode = torch.cat([torch.zeros(1, N), dones.cumsum(0)])
    assert len(t_idx) > 0
    for t, n in zip(t_idx.tolist(), n_idx.tolist()):
        assert 0 <= t and t + k <= T
        assert episode[t, n] == episode[t + k, n], (t, n)
    # and every window that stays inside one episode is used
    valid = {(t, n) for t in range(T - k + 1) for n in range(N) if episode[t, n] == episode[t + k, n]}
    assert valid == set(zip(t_idx.tolist(), n_idx.tolist()))
    # env 0: no window may contain both o_10 and o_11
    assert not any(n == 0 and t <= 10 < t + k for t, n in zip(t_idx.tolist(), n_idx.tolist()))


def test_recurrent_minibatches_keep_whole_env_sequences():
    T, N = 8, 4
    s = RolloutStorage(T, N, (2, 2, 3), hidden_size=3)
    for t in range(T):
        s.insert(obs=torch.full((N, 2, 2, 3), t + 1, dtype=torch.uint8), masks=torch.ones(N),
                 prev_actions=torch.zeros(N, dtype=torch.long), actions=torch.arange(N),
                 log_probs=torch.zeros(N), values=torch.zeros(N), dones=torch.zeros(N))
    adv = torch.arange(T * N, dtype=torch.float).view(T, N)
    seen = []
    for b in s.recurrent_minibatches(adv, adv, 2):
        assert b["obs"].shape[:2] == (T + 1, N // 2)
        assert torch.equal(b["actions"][0], b["env_idx"])          # column = env
        assert torch.equal(b["advantages"], adv[:, b["env_idx"]])  # every time step of that env
        seen += b["env_idx"].tolist()
    assert sorted(seen) == list(range(N))


def test_running_mean_std_matches_numpy():
    rms = RunningMeanStd()
    xs = [torch.randn(50) * 3 + 1 for _ in range(4)]
    for x in xs:
        rms.update(x)
    allx = torch.cat(xs).numpy()
    assert abs(rms.mean - allx.mean()) < 1e-3 and abs(rms.var - allx.var()) < 1e-2


def test_reward_normalizer_divides_by_std_of_discounted_returns():
    norm = RewardNormalizer(num_envs=1, gamma=0.0)  # gamma 0: the "return" is the reward itself
    r = torch.tensor([[2.0], [4.0], [6.0], [8.0]])
    out = norm(r)
    std = np.std([2.0, 4.0, 6.0, 8.0])
    assert torch.allclose(out, r / std, rtol=1e-3)


@pytest.mark.parametrize("core,layers", [("lstm", 2), ("gru", 1)])
def test_recurrent_state_is_reset_at_episode_starts(core, layers):
    from alp.models.policy import ActorCritic
    import torch.nn as nn

    class Feat(nn.Module):
        features_dim = 4

    torch.manual_seed(0)
    ac = ActorCritic(Feat(), hidden_size=8, action_embed_dim=2, core=core)
    assert ac.initial_state(3).shape == (3, layers, 8)
    T, N = 6, 2
    feats, prev = torch.randn(T, N, 4), torch.randint(0, 4, (T, N))
    state = torch.randn(N, layers, 8)
    masks = torch.ones(T, N)
    masks[3, 1] = 0.0  # env 1 starts a new episode at t=3
    out, _ = ac.unroll(feats, prev, state, masks)
    # env 1 from t=3 must equal a fresh run from zero state on its frames 3..5
    fresh, _ = ac.unroll(feats[3:, 1:], prev[3:, 1:], torch.zeros(1, layers, 8), torch.ones(3, 1))
    assert torch.allclose(out[3:, 1:], fresh, atol=1e-6)
    # env 0 (no reset) equals one step at a time
    step_out, st = [], state[:1]
    for t in range(T):
        o, st = ac.unroll(feats[t:t + 1, :1], prev[t:t + 1, :1], st, torch.ones(1, 1))
        step_out.append(o)
    assert torch.allclose(out[:, :1], torch.cat(step_out), atol=1e-6)



@pytest.mark.parametrize("core", ["lstm", "gru"])
def test_checkpoints_that_call_the_core_lstm_still_load(core):
    """The core was ``self.lstm`` for either core type; a state dict saved then loads strictly."""
    from alp.models.policy import ActorCritic
    import torch.nn as nn

    class Feat(nn.Module):
        features_dim = 4

    torch.manual_seed(0)
    saved = ActorCritic(Feat(), hidden_size=8, action_embed_dim=2, core=core).state_dict()
    old = {k.replace("core.", "lstm.", 1) if k.startswith("core.") else k: v for k, v in saved.items()}
    assert any(k.startswith("lstm.") for k in old) and not any(k.startswith("core.") for k in old)
    torch.manual_seed(1)
    ac = ActorCritic(Feat(), hidden_size=8, action_embed_dim=2, core=core)
    assert not torch.equal(ac.core.weight_ih_l0, saved["core.weight_ih_l0"])
    ac.load_state_dict(old)  # strict
    assert list(ac.state_dict()) == list(saved) and all(torch.equal(ac.state_dict()[k], saved[k]) for k in saved)
    with pytest.raises(RuntimeError, match="Unexpected key"):
        ac.load_state_dict({**old, "lstm.bogus": torch.zeros(1)})

def test_reward_normalizer_modes_known_answers():
    import torch

    from alp.rl.rewards import RewardNormalizer

    r = torch.tensor([[1.0], [2.0], [3.0], [4.0]])  # [T, N=1]
    by_rewards = RewardNormalizer(1, mode="rewards")(r)
    assert torch.allclose(by_rewards, r / r.std(unbiased=False), rtol=1e-3)
    # returns mode: discounted sums 1, 2.99*, ... with gamma 0.5 -> 1, 2.5, 4.25, 6.125
    rets = torch.tensor([1.0, 2.5, 4.25, 6.125])
    by_returns = RewardNormalizer(1, gamma=0.5, mode="returns")(r)
    assert torch.allclose(by_returns, r / rets.std(unbiased=False), rtol=1e-3)


def test_acting_convention_of_the_sampler_known_answers():
    """alp.rl.sampler.Actor, which both the trainer and eval-policy act through: previous
    action a+1 and mask 1 inside an episode, 0 and 0 at its first frame; a random policy
    draws from its generator (uniform log-prob), one value per env."""
    from alp.rl.sampler import Actor

    prev, masks = Actor.next_inputs(torch.tensor([0, 2, 1]), torch.tensor([0.0, 1.0, 0.0]))
    assert prev.tolist() == [1, 0, 2] and masks.tolist() == [1.0, 0.0, 1.0]
    actor = Actor(None, np.random.default_rng(3))
    p0, m0, state = actor.first_inputs(4)
    assert p0.tolist() == [0] * 4 and m0.tolist() == [0.0] * 4 and state is None
    a, logp, v, _ = actor.act(None, p0, state, m0, slice(0, 4))
    assert a.tolist() == np.random.default_rng(3).integers(3, size=4).tolist()
    assert torch.allclose(logp, torch.full((4,), -np.log(3.0))) and v.tolist() == [0.0] * 4


@pytest.mark.parametrize("anneal", [True, False])
def test_ppo_owns_its_linear_lr_and_clip_schedule(anneal):
    """Known answers: lr and clip fall linearly to 0 over the run when annealed (DD-PPO), and
    the optimiser's lr follows; with annealing off both stay at their start values."""
    import torch.nn as nn

    from alp.config import load_config
    from alp.models.policy import ActorCritic
    from alp.rl.ppo import PPO

    class Feat(nn.Module):
        features_dim = 4

    cfg = load_config("rnd_alp", "smoke", [f"ppo.lr_anneal={str(anneal).lower()}",
                                           f"ppo.clip_anneal={str(anneal).lower()}"])["ppo"]
    ppo = PPO.from_config(cfg, ActorCritic(Feat(), hidden_size=8, action_embed_dim=2), {}, {})
    for frac in (0.0, 0.25, 0.5):
        lr, clip = ppo.set_progress(frac)
        keep = 1 - frac if anneal else 1.0
        assert lr == pytest.approx(cfg["lr"] * keep) and clip == pytest.approx(cfg["clip"] * keep)
        assert {g["lr"] for g in ppo.optimizer.param_groups} == {lr}
