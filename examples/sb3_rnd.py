"""Stable-Baselines3 PPO exploring ``alp/Doom-v0`` with alp's RND reward, then coverage against random.

    pip install -e ".[sb3]"
    python examples/sb3_rnd.py --minutes 5

Trains SB3's PPO (``CnnPolicy``) on ``gymnasium.make("alp/Doom-v0", obs="rgb")`` with
``RNDRewardWrapper`` (the ``rnd`` baseline's reward model, trained online by alp's own
``RewardTrainer``) for ``--minutes`` of wall time (or ``--timesteps`` frames, whichever
comes first), then measures it as ``alp eval-policy`` does: coverage on the fixed episodes
of ``--split`` (same scenes, starts and engine seeds for every policy), with actions sampled
under a fixed seed, against alp's uniform random policy (``method.policy=random``) on the
same episodes. Prints both means, the paired difference, and writes the numbers to ``--out``.
docs/clients.md holds a measured run.
"""
from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor

import alp.envs  # noqa: F401 - registers alp/Doom-v0
from alp.envs.doom_env import make_env
from alp.envs.wrappers import RNDRewardWrapper
from alp.rl.evaluate import evaluate_actor, evaluate_episodes, paired, play_callable


class WallClock(BaseCallback):
    """Stops training after ``seconds`` of wall time; counts the intrinsic reward it saw."""

    def __init__(self, seconds: float):
        super().__init__()
        self.seconds, self.start = seconds, time.monotonic()
        self.intrinsic: list[float] = []

    def _on_step(self) -> bool:
        self.intrinsic += [float(i["intrinsic"]) for i in self.locals["infos"] if "intrinsic" in i]
        return time.monotonic() - self.start < self.seconds


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--minutes", type=float, default=5.0, help="training budget, wall-clock minutes")
    p.add_argument("--timesteps", type=int, default=10**9,
                   help="training budget, frames (the first budget reached ends training)")
    p.add_argument("--scenes", default="train", help="training scenes: train, test or a wad:MAP list")
    p.add_argument("--split", default="train", help="evaluation scenes (alp eval-policy's --split)")
    p.add_argument("--episodes-per-scene", type=int, default=1, help="alp eval-policy's (its default: 2)")
    p.add_argument("--max-steps", type=int, default=512, help="episode length, training and evaluation")
    p.add_argument("--rnd-scale", default="cpu", help="the rnd config's scale the reward model comes from")
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument("--eval-seed", type=int, default=12345, help="alp eval-policy's --seed (episodes, action sampling)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (batch-1 steps: more only contend)")
    p.add_argument("--out", default=None, help="write the results here (JSON)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)

    env = RNDRewardWrapper(gym.make("alp/Doom-v0", scenes=args.scenes, obs="rgb", labels=False,
                                    max_steps=args.max_steps), scale=args.rnd_scale, seed=args.seed)
    env = Monitor(env)
    # alp's PPO settings (alp/configs/_pretrain.yaml): 4 epochs, 2 minibatches, lr 2.5e-4, clip 0.1, entropy 0.01
    model = PPO("CnnPolicy", env, n_steps=512, batch_size=256, n_epochs=4, learning_rate=2.5e-4, clip_range=0.1,
                ent_coef=0.01, gamma=0.99, gae_lambda=0.95, seed=args.seed, device="cpu", verbose=0)
    clock = WallClock(args.minutes * 60)
    t0 = time.monotonic()
    model.learn(total_timesteps=args.timesteps, callback=clock)
    train_s = time.monotonic() - t0
    r = np.array(clock.intrinsic)
    print(f"sb3_rnd: PPO trained {model.num_timesteps} frames in {train_s:.0f} s "
          f"({model.num_timesteps / train_s:.0f}/s); "
          f"RND reward per step {r.mean():.3f} (std {r.std():.3f}), {env.get_wrapper_attr('updates')} reward-model "
          f"updates")
    env.close()

    # alp eval-policy's measure: the same fixed episodes for both policies
    eval_env = make_env({"scenes": args.split, "labels": False, "max_steps": args.max_steps, "obs": "rgb"})
    t1 = time.monotonic()
    try:
        torch.manual_seed(args.eval_seed)  # SB3's action sampling, as eval-policy seeds a learned policy's
        sb3 = evaluate_episodes(eval_env, play_callable(eval_env, lambda obs: model.predict(obs)[0]), args.split,
                                args.episodes_per_scene, args.eval_seed, progress=False, desc="sb3 ppo+rnd")
    finally:
        eval_env.close()
    rnd = evaluate_actor(None, {}, args.split, args.episodes_per_scene, args.eval_seed, args.max_steps,
                         progress=False)
    d = paired(sb3, rnd)
    eval_s = time.monotonic() - t1
    n = len(sb3["episodes"])
    print(f"sb3_rnd: coverage on {n} fixed {sb3['split']} episodes of {args.max_steps} steps "
          "(alp eval-policy's measure):")
    print(f"  SB3 PPO + RND: {sb3['mean']:.3f} ± {sb3['sem']:.3f}  (actions F/L/R {sb3['action_shares']})")
    print(f"  random:        {rnd['mean']:.3f} ± {rnd['sem']:.3f}  (actions F/L/R {rnd['action_shares']})")
    print(f"  paired PPO - random: {d['mean_diff']:+.3f} ± {d['se']:.3f}, PPO better on {d['a_better']} of {d['pairs']}"
          f" ({eval_s:.0f} s)")
    out = {"frames": int(model.num_timesteps), "train_seconds": train_s, "eval_seconds": eval_s, "args": vars(args),
           "rnd_reward_mean": float(r.mean()), "rnd_reward_std": float(r.std()),
           "sb3": {k: v for k, v in sb3.items() if k != "trajectories"},
           "random": {k: v for k, v in rnd.items() if k != "trajectories"}, "paired": d}
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main()
