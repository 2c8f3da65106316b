"""How much of a CRL run's per-frame reward is the frame, and how much the draw of its two views?

    python scripts/probe_reward_noise.py RUN_DIR [RUN_DIR ...] [--steps 512] [--draws 8] [--out noise.json]

CRL's reward for a frame is 1 - sim(view 1, view 2) with the two views drawn at random, once,
when the rollout is scored. For each run (its final ``checkpoint.pt``, and the same networks as
initialised) this scores the frames of one fixed random walk in the training scenes (uniform
actions, seed 7, as ``probe_reward_by_action.py``) ``--draws`` times, and splits the variance of
one draw's reward over frames into

- *within*: the mean over frames of the variance across draws (the views' noise), and
- *between*: the variance over frames of the per-frame mean, less within / draws (the part that
  depends on the frame, which is all a policy can learn from),

and prints ``signal = between / (between + within)``, the share of one draw's variance that the
frame explains. ``shared``: the same split when all frames of a draw share one set of view
parameters (common random numbers) and each draw is centred over the frames, as a rollout's
centring would. RND's reward has no random views: its signal share is 1 by construction.

Issue 11 (docs/baselines.md, "CRL's reward is mostly the draw of its views").
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from probe_reward_by_action import random_walk  # noqa: E402  (a sibling script, not a package)


def split(R: np.ndarray) -> dict:
    """``R`` ``[draws, frames]`` -> within, between and the signal share of one draw's variance."""
    within = float(R.var(0, ddof=1).mean())
    between = float(R.mean(0).var(ddof=1) - within / R.shape[0])
    return {"within": within, "between": between, "signal": between / (between + within)}


def score(reward, frames: torch.Tensor, draws: int, shared: bool) -> np.ndarray:
    """Raw rewards ``[draws, N]``; ``shared``: one draw of view parameters for every frame."""
    from alp.models.heads import augment
    from alp.rl.intrinsic import to_chw_float

    x = to_chw_float(frames)
    out = []
    for k in range(draws):
        if shared:  # every frame restarts the same generator: identical crops, flips and colours
            pairs = []
            for n in range(len(x)):
                g = torch.Generator().manual_seed(100 + k)
                pairs.append((augment(x[n:n + 1], g, **reward.view_args), augment(x[n:n + 1], g, **reward.view_args)))
            views = [torch.cat([p[i] for p in pairs]) for i in (0, 1)]
        else:
            g = torch.Generator().manual_seed(100 + k)
            views = [augment(x, g, **reward.view_args), augment(x, g, **reward.view_args)]
        with torch.no_grad():
            f1, f2 = (torch.cat([reward._encode(v) for v in vs.split(256)]) for vs in views)
            out.append((1 - reward.head.similarity(f1, f2)).numpy())
    return np.stack(out)


def main(argv=None) -> int:
    from alp.rl.evaluate import run_config
    from alp.rl.networks import build_networks

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--steps", type=int, default=512, help="frames of the walk")
    ap.add_argument("--draws", type=int, default=8)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    frames, out = None, {"steps": args.steps, "draws": args.draws, "runs": {}}
    for run in args.runs:
        cfg = run_config(run / "config.yaml")
        if cfg["reward"]["type"] != "crl":
            raise SystemExit(f"{run}: reward.type={cfg['reward']['type']!r}; valid: a run with a crl reward")
        if frames is None:  # one walk for every run: the same frames
            frames, *_ = random_walk({**cfg["env"], "scenes": "train"}, args.steps)
        blob = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=False)
        res = {"method": cfg["name"], "seed": cfg["seed"], "update": blob.get("update")}
        for tag in ("init", "trained"):
            torch.manual_seed(int(cfg["seed"]))  # the trainer's seeding: the networks as initialised
            nets = build_networks(cfg)
            if tag == "trained":
                nets.reward_model.load_state_dict(blob["models"]["reward_model"])
            reward = nets.reward_model.eval()
            R = score(reward, frames, args.draws, shared=False)
            res[tag] = {"mean": float(R.mean()), **split(R)}
        S = score(reward, frames, args.draws, shared=True)
        res["trained_shared"] = split(S - S.mean(1, keepdims=True))
        out["runs"][str(run)] = res
        print(f"{run.name}: reward {res['trained']['mean']:.4f}; signal share of one draw "
              f"{res['init']['signal']:.3f} at init, {res['trained']['signal']:.3f} trained, "
              f"{res['trained_shared']['signal']:.3f} with shared view parameters", flush=True)
    if args.out:
        args.out.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
