"""alp/Doom-v0 for other libraries, on the real simulator: the reward wrappers (through
Stable-Baselines3's PPO), ``obs="rgb"`` under SB3's ``check_env``, ``make_vec``'s vector entry
point, and eval-policy's measure for a policy of any library."""
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch

import alp.envs  # noqa: F401 - registers alp/Doom-v0
from alp.envs.geometry_cache import load_geometry
from alp.errors import UserError

sb3 = pytest.importorskip("stable_baselines3")

SCENES = "freedoom2:MAP01,freedoom2:MAP03"


def test_obs_rgb_is_a_plain_image_box_that_passes_sb3_check_env():
    from stable_baselines3.common.env_checker import check_env

    env = gym.make("alp/Doom-v0", scenes=SCENES, obs="rgb", labels=False, max_steps=20)
    try:
        assert env.observation_space == gym.spaces.Box(0, 255, (120, 160, 3), np.uint8)
        check_env(env)  # raises on a mismatch; warns on style only
        obs, _ = env.reset(seed=3)
        assert isinstance(obs, np.ndarray) and obs.shape == (120, 160, 3) and obs.dtype == np.uint8
    finally:
        env.close()
    dict_env = gym.make("alp/Doom-v0", scenes=SCENES, labels=False)  # the default stays {"rgb"}
    try:
        assert isinstance(dict_env.observation_space, gym.spaces.Dict)
    finally:
        dict_env.close()
    with pytest.raises(UserError, match="obs 'grey'; valid: dict, rgb"):
        gym.make("alp/Doom-v0", obs="grey")


def test_make_vec_vector_entry_point_gives_doom_vector_env():
    from alp.envs.vector import DoomVectorEnv

    v = gym.make_vec("alp/Doom-v0", num_envs=2, vectorization_mode="vector_entry_point", scenes=SCENES,
                     obs="rgb", labels=False, max_episode_steps=3, seed=5)
    try:
        assert isinstance(v, DoomVectorEnv) and v.num_envs == 2 and v.seed == 5
        obs, _ = v.reset()
        assert obs.shape == (2, 120, 160, 3) and obs.dtype == np.uint8
        for _ in range(3):
            obs, rewards, term, trunc, infos = v.step(np.array([0, 1]))
        assert trunc.all() and (infos["step"] == 0).all(), "max_episode_steps reached DoomEnv's max_steps"
        assert (rewards == 0).all()
    finally:
        v.close()


def independent_cell_count(scene: str, poses, radius: float = 64.0) -> list[int]:
    """Free floor cells within ``radius`` of a path, counted from the geometry alone (a set of
    cells per pose, by distance between cell indices, as CoverageTracker defines it), after each pose."""
    geo = load_geometry(scene)
    iy, ix = np.nonzero(geo.free)
    seen, counts = set(), []
    for x, y, _ in poses:
        px = int((x - geo.grid_origin[0]) // geo.cell)
        py = int((y - geo.grid_origin[1]) // geo.cell)
        near = ((ix - px) ** 2 + (iy - py) ** 2) * geo.cell ** 2 <= radius ** 2
        seen |= set(zip(iy[near].tolist(), ix[near].tolist()))
        counts.append(len(seen))
    return counts


def test_coverage_reward_is_the_count_of_new_cells():
    from alp.envs.wrappers import CoverageRewardWrapper

    env = CoverageRewardWrapper(gym.make("alp/Doom-v0", scenes=SCENES, labels=False, max_steps=150))
    try:
        obs, info = env.reset(seed=11)
        poses, rewards = [info["pose"]], []
        blocked = False
        for _ in range(150):  # forward unless blocked, then turn: the walk moves by construction
            obs, r, term, trunc, info = env.step(1 if blocked else 0)
            blocked = info["blocked"]
            poses.append(info["pose"])
            rewards.append(r)
            if term or trunc:
                break
        counts = independent_cell_count(info["scene"], poses)
        assert rewards == [float(b - a) for a, b in zip(counts, counts[1:])]
        assert sum(rewards) > 0
        assert info["coverage"] == pytest.approx(counts[-1] / load_geometry(info["scene"]).free.sum())
    finally:
        env.close()


def test_sb3_ppo_learns_through_the_rnd_and_coverage_wrappers():
    """SB3 PPO (CnnPolicy) for 256 steps: every reward SB3 receives is the RND reward (the
    model's squared error on the new frame, so strictly positive, and varying with the frame)
    plus the new cells; the reward model trained every 64 steps, so its novelty fell."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    from alp.envs.wrappers import CoverageRewardWrapper, RNDRewardWrapper

    rnd = RNDRewardWrapper(gym.make("alp/Doom-v0", scenes=SCENES, obs="rgb", labels=False, max_steps=64),
                           scale="smoke", update_every=64, seed=0)
    env = CoverageRewardWrapper(rnd)
    probe, _ = env.reset(seed=1)
    before = rnd.novelty(probe)

    class Record(BaseCallback):
        def __init__(self):
            super().__init__()
            self.rewards, self.intrinsic, self.raw, self.cells = [], [], [], []

        def _on_step(self) -> bool:
            info = self.locals["infos"][0]
            self.rewards.append(float(self.locals["rewards"][0]))
            self.intrinsic.append(info["intrinsic"])
            self.raw.append(info["intrinsic_raw"])
            self.cells.append(info["new_cells"])
            return True

    rec = Record()
    torch_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = PPO("CnnPolicy", env, n_steps=128, batch_size=64, n_epochs=1, seed=0, device="cpu")
        model.learn(total_timesteps=256, callback=rec)
    finally:
        torch.set_num_threads(torch_threads)
        env.close()
    raw = np.array(rec.raw)
    assert len(raw) == 256 and rnd.updates == 4
    assert (raw > 0).all(), "a squared error against a random network's output"
    # varies with the frame: the first 64 steps (one model) turn through many views
    assert len(np.unique(raw[:64])) > 10 and raw[:64].std() > 0
    # online: as the predictor learns the frames it is shown, they pay less (here ~10x)
    assert raw[-64:].mean() < raw[:64].mean()
    assert np.allclose(rec.rewards, np.array(rec.intrinsic) + np.array(rec.cells), rtol=1e-5, atol=1e-6)
    assert rnd.novelty(probe) != before, "the reward model trained online"


def test_crl_reward_is_centred_and_scaled_by_the_trainers_normaliser_per_window():
    """CRL (``ppo.normalize_rewards: centered``): after each window of ``update_every`` frames the
    trainer's RewardNormalizer takes that window's raw rewards; the next window's rewards are
    (raw - that window's mean) / its running std."""
    from alp.envs.wrappers import CRLRewardWrapper
    from alp.rl.rewards import RewardNormalizer

    env = CRLRewardWrapper(gym.make("alp/Doom-v0", scenes=SCENES, labels=False, max_steps=40), scale="smoke",
                           update_every=8, seed=0)
    try:
        env.reset(seed=2)
        steps = [env.step(i % 3) for i in range(16)]
    finally:
        env.close()
    raw = torch.tensor([info["intrinsic_raw"] for *_, info in steps], dtype=torch.float64)
    rewards = np.array([r for _, r, *_ in steps])
    assert env.updates == 2 and "reward_model" in steps[7][-1] and "reward_model" in steps[15][-1]
    assert np.allclose(rewards[:8], raw[:8].numpy()), "before the first update the running std is 1"
    ref = RewardNormalizer(1, 0.99, "centered")
    ref(raw[:8].view(-1, 1))
    assert np.allclose(rewards[8:], ref.scale(raw[8:] - raw[:8].mean()).numpy())
    assert len(np.unique(raw.numpy())) == 16


def test_wrappers_refuse_a_reward_that_reads_the_policy():
    from alp.envs.wrappers import IntrinsicRewardWrapper

    with pytest.raises(UserError, match="rnd_alp.*valid: a method whose reward model has its own encoder"):
        IntrinsicRewardWrapper(gym.make("alp/Doom-v0", scenes=SCENES, labels=False), method="rnd_alp", scale="smoke")


def test_envs_wrappers_names_the_rl_classes_without_loading_rl():
    import alp.envs.wrappers as named
    import alp.rl.wrappers as home

    assert all(getattr(named, n) is getattr(home, n) for n in named.__all__)
    code = "import sys, alp.envs, alp.envs.wrappers; print(sorted(m for m in sys.modules if m.startswith('alp.rl')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "[]", out.stderr


def test_a_callable_policy_is_measured_as_eval_policy_measures():
    """evaluate_episodes + play_callable (any library's policy) on the fixed episodes give the same
    coverage as the trainer's Actor when they draw the same actions: alp's random policy."""
    from alp.envs.doom_env import make_env
    from alp.rl.evaluate import evaluate_actor, evaluate_episodes, play_callable

    kw = dict(split=SCENES, episodes_per_scene=1, seed=7)
    ref = evaluate_actor(None, {}, max_steps=40, progress=False, **kw)
    rng = np.random.default_rng(7)  # as Actor draws: one integer array per step
    env = make_env({"scenes": SCENES, "labels": False, "max_steps": 40, "obs": "rgb"})
    try:
        got = evaluate_episodes(env, play_callable(env, lambda obs: rng.integers(3, size=1)[0]), progress=False, **kw)
    finally:
        env.close()
    assert [e["coverage"] for e in got["episodes"]] == [e["coverage"] for e in ref["episodes"]]
    assert got["episodes"] == ref["episodes"] and all(e["steps"] == 40 for e in got["episodes"])
