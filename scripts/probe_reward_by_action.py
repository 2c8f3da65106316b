"""What a pretraining run's CRL reward prefers, on the frames of one fixed random walk.

    python scripts/probe_reward_by_action.py RUN_DIR [--steps 3000] [--out probe.json]

RUN_DIR is an ``alp pretrain`` run of a CRL method (``crl``, ``crl_alp``, ...) with its
``checkpoint.pt``. The walk (uniform random actions, seed 7, the run's training scenes) is the
same for every run, so two runs' numbers compare on the same frames. It prints:

- the raw reward 1 - sim (mean of 4 view draws) grouped by the action that led to the frame,
  with standard errors, and by the distance of the wall ahead (centre depth, quartiles);
- the held-out accuracy of a linear probe that tells from *one* frame's policy-backbone
  features whether the action that led to it was "forward", for the trained backbone and
  for the same architecture at initialisation (the first half of the walk trains the probe,
  the second half scores it).

Issue 11 (docs/baselines.md, "Why crl_alp drifts to forward"): a reward that is higher on
frames reached by "forward" pays the policy for walking forward, whatever the frame shows.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

ACTIONS = ("forward", "left", "right")


def random_walk(env_cfg: dict, steps: int, seed: int = 7):
    """-> frames ``[steps, H, W, 3]`` uint8, the action before each ``[steps]``, centre depth (m),
    and each frame's (scene, x, y) in map units."""
    from alp.envs import make_env

    env = make_env(env_cfg, seed=seed)
    rng = np.random.default_rng(seed)
    frames, acts, near, where = [], [], [], []
    env.reset(seed=seed)
    for _ in range(steps):
        a = int(rng.integers(len(ACTIONS)))
        obs, _, term, trunc, info = env.step(a)
        d = info["depth"]
        h, w = d.shape
        frames.append(obs["rgb"])
        acts.append(a)
        near.append(float(np.median(d[h // 3:2 * h // 3, w // 3:2 * w // 3])))
        where.append((info["scene"], float(info["pose"][0]), float(info["pose"][1])))
        if term or trunc:
            env.reset()
    env.close()
    return torch.from_numpy(np.stack(frames)), np.array(acts), np.array(near), where


def linear_probe(x: np.ndarray, y: np.ndarray, epochs: int = 500) -> float:
    """Held-out accuracy of a logistic regression (first half trains, second half scores).

    A few lines of torch rather than scikit-learn, which alp does not depend on."""
    half = len(x) // 2
    mu, sd = x[:half].mean(0), x[:half].std(0) + 1e-6
    x = torch.tensor((x - mu) / sd, dtype=torch.float32)
    y = torch.tensor(y, dtype=torch.float32)
    lin = torch.nn.Linear(x.shape[1], 1)
    opt = torch.optim.Adam(lin.parameters(), 1e-2, weight_decay=1e-3)
    for _ in range(epochs):
        opt.zero_grad()
        torch.nn.functional.binary_cross_entropy_with_logits(lin(x[:half])[:, 0], y[:half]).backward()
        opt.step()
    with torch.no_grad():
        return float(((lin(x[half:])[:, 0] > 0).float() == y[half:]).float().mean())


def main(argv=None) -> int:
    from alp.models.policy import encode_rgb
    from alp.rl.evaluate import run_config
    from alp.rl.networks import build_networks

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    cfg = run_config(args.run / "config.yaml")
    if cfg["reward"]["type"] != "crl":
        raise SystemExit(f"{args.run}: reward.type={cfg['reward']['type']!r}; valid: a crl run")
    blob = torch.load(args.run / "checkpoint.pt", map_location="cpu", weights_only=False)
    frames, acts, near, _ = random_walk(cfg["env"], args.steps)
    out = {"run": str(args.run), "update": blob.get("update"), "steps": args.steps}

    torch.manual_seed(int(cfg["seed"]))
    init = build_networks(cfg)
    torch.manual_seed(int(cfg["seed"]))
    nets = build_networks(cfg)
    nets.actor_critic.load_state_dict(blob["models"]["actor_critic"])
    nets.reward_model.load_state_dict(blob["models"]["reward_model"])
    nets.actor_critic.eval()
    nets.reward_model.eval()
    nets.reward_model.generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        draws = [torch.cat([nets.reward_model.rewards(frames[i:i + 256], None)[0]
                            for i in range(0, len(frames), 256)]) for _ in range(4)]
    r = torch.stack(draws).mean(0).numpy()
    out["reward_std"] = float(r.std())
    for a, name in enumerate(ACTIONS):
        m = acts == a
        out[f"reward_after_{name}"] = [float(r[m].mean()), float(r[m].std() / np.sqrt(m.sum()))]
    q = np.quantile(near, [0.25, 0.75])
    for name, m in (("nearest_quarter", near <= q[0]), ("farthest_quarter", near > q[1])):
        out[f"reward_{name}"] = [float(r[m].mean()), float(r[m].std() / np.sqrt(m.sum())), float(near[m].mean())]
    out["corr_reward_depth"] = float(np.corrcoef(r, near)[0, 1])

    y = (acts == 0).astype(np.float32)
    out["probe_majority"] = float(max(y[len(y) // 2:].mean(), 1 - y[len(y) // 2:].mean()))
    encoders = [("init", init.actor_critic.backbone), ("trained", nets.actor_critic.backbone)]
    if getattr(nets.reward_model, "encoder", None) is not None:  # crl: the reward's own encoder
        encoders.append(("reward_encoder", nets.reward_model.encoder))
    for name, bb in encoders:
        bb.eval()
        with torch.no_grad():
            x = torch.cat([encode_rgb(bb, frames[i:i + 256]) for i in range(0, len(frames), 256)]).numpy()
        out[f"probe_{name}"] = linear_probe(x, y)

    for a in ACTIONS:
        m, se = out[f"reward_after_{a}"]
        print(f"reward after {a:7s}: {m:.4f} +- {se:.4f}")
    print(f"reward, nearest / farthest quarter of walls: {out['reward_nearest_quarter'][0]:.4f} / "
          f"{out['reward_farthest_quarter'][0]:.4f}  (corr with depth {out['corr_reward_depth']:+.3f})")
    print(f"one frame -> 'the last action was forward': trained policy backbone {out['probe_trained']:.3f}, "
          f"reward encoder {out.get('probe_reward_encoder', out['probe_trained']):.3f}, "
          f"init {out['probe_init']:.3f}, majority {out['probe_majority']:.3f}")
    if args.out:
        args.out.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
