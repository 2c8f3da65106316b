"""Does a pretraining run's intrinsic reward tell new places from seen ones?

    python scripts/probe_reward_novelty.py RUN_DIR [--steps 2048] [--out probe.json]

RUN_DIR is an ``alp pretrain`` run with an intrinsic reward (``crl*`` or ``rnd*``) and its
``checkpoint.pt``. Two fixed random walks (uniform actions, seed 7, as in
``probe_reward_by_action.py``) run in the run's training scenes, where its policy spent all of
its frames, and in the held-out test scenes, which its reward networks never saw. A novelty
reward should pay more on the second. It prints, for the raw reward (CRL: 1 - sim, mean of 4
view draws; RND: the predictor's error):

- its mean ± s.e. on each walk, and test / train;
- the AUC: the chance that a test-scene frame's reward beats a training-scene frame's
  (0.5: the reward cannot tell them apart);
- its coefficient of variation (std / mean) on the training walk;
- within the training scenes, the AUC of the walk's *unfamiliar* frames against its familiar
  ones: familiarity is how many of the run's recorded frames (``dataset/metadata.json``, a random
  sample of every frame its policy saw) lie within 128 map units of the frame's position; the
  least familiar third against the most familiar third. Scene content differs less here than
  between the two walks.

Each figure comes for the trained networks and for the same networks as initialised, which show
how much of it the frames' content gives a reward that has learned nothing.

``--infonce`` (CRL runs only) adds the same AUCs for another candidate reward: each frame's own
InfoNCE loss (NT-Xent, both views, the mean of 4 view draws) against the other frames of a
rollout-shaped batch (8 runs of 64 consecutive frames of the walk, 512 frames, as a cpu-scale
rollout). That is "the contrastive loss" itself, negatives included, where CRL's reward is only its
alignment term, 1 - sim.

Issue 11 (docs/baselines.md, "Does CRL's reward see novelty?"): CRL's policies at cpu scale
cover about as much as a random walk, more on some seeds and less on others, where RND-ALP's
always cover more.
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

RADIUS = 128.0  # map units


def familiarity(where: list, metadata: list) -> np.ndarray:
    """For each (scene, x, y): how many recorded frames of that scene lie within ``RADIUS``."""
    seen: dict[str, np.ndarray] = {}
    for m in metadata:
        seen.setdefault(m["scene"], []).append(m["pose"][:2])
    seen = {k: np.asarray(v) for k, v in seen.items()}
    out = np.zeros(len(where))
    for i, (scene, x, y) in enumerate(where):
        p = seen.get(scene)
        if p is not None:
            out[i] = float((np.hypot(p[:, 0] - x, p[:, 1] - y) < RADIUS).sum())
    return out


def auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """P(a random ``pos`` > a random ``neg``), ties counted half (Mann-Whitney U / (n m)).

    Every pair compared (a few million for two walks), rather than scipy, which alp does not use."""
    d = pos[:, None] - neg[None, :]
    return float((d > 0).mean() + 0.5 * (d == 0).mean())


def rewards(nets, kind: str, frames: torch.Tensor) -> np.ndarray:
    """Raw rewards ``[N]`` of frames ``[N, H, W, 3]`` uint8 (CRL: the mean of 4 view draws)."""
    nets.reward_model.generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        if kind == "rnd":  # one draw (its error has no random views), on the policy's features if it reads them
            return torch.cat([nets.reward_model.rewards(f, nets.actor_critic.encode(f))[0]
                              for f in frames.split(256)]).numpy()
        # CRL reads only its views, never the policy's features
        draws = [torch.cat([nets.reward_model.rewards(f, None)[0] for f in frames.split(256)]) for _ in range(4)]
    return torch.stack(draws).mean(0).numpy()


def infonce_rewards(nets, frames: torch.Tensor, chunk: int = 64, per_batch: int = 8, draws: int = 4) -> np.ndarray:
    """Per-frame NT-Xent loss ``[N]`` of frames ``[N, H, W, 3]`` uint8 against the other frames of
    batches of ``per_batch`` runs of ``chunk`` consecutive frames (a fixed shuffle of the runs),
    averaged over ``draws`` view draws and over the frame's two views."""
    import torch.nn.functional as F

    rm = nets.reward_model
    rm.generator = torch.Generator().manual_seed(0)
    runs = torch.randperm(len(frames) // chunk, generator=torch.Generator().manual_seed(1)).tolist()
    out = torch.zeros(draws, len(frames))
    with torch.no_grad():
        for d in range(draws):
            for b in range(0, len(runs), per_batch):
                idx = torch.cat([torch.arange(c * chunk, (c + 1) * chunk) for c in runs[b:b + per_batch]])
                v1, v2 = rm.views(frames[idx])
                z = torch.cat([rm.head.embed(rm._encode(v1)), rm.head.embed(rm._encode(v2))])  # [2B, D]
                n = len(idx)
                logits = z @ z.t() / rm.head.temperature
                logits.fill_diagonal_(float("-inf"))
                target = torch.cat([torch.arange(n, 2 * n), torch.arange(0, n)])
                loss = F.cross_entropy(logits, target, reduction="none")
                out[d, idx] = 0.5 * (loss[:n] + loss[n:])
    return out.mean(0).numpy()


def main(argv=None) -> int:
    from alp.rl.evaluate import run_config
    from alp.rl.networks import build_networks

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--steps", type=int, default=2048, help="frames per walk")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--infonce", action="store_true", help="also probe each frame's InfoNCE loss as a reward (CRL)")
    args = ap.parse_args(argv)
    cfg = run_config(args.run / "config.yaml")
    kind = cfg["reward"]["type"]
    if kind not in ("crl", "rnd"):
        raise SystemExit(f"{args.run}: reward.type={kind!r}; valid: a run with a crl or rnd reward")
    if args.infonce and kind != "crl":
        raise SystemExit(f"{args.run}: --infonce needs a crl reward, this run's is {kind!r}")
    blob = torch.load(args.run / "checkpoint.pt", map_location="cpu", weights_only=False)
    frames, where = {}, {}
    for split in ("train", "test"):
        frames[split], _, _, where[split] = random_walk({**cfg["env"], "scenes": split}, args.steps)
    meta = json.loads((args.run / "dataset" / "metadata.json").read_text())
    fam = familiarity(where["train"], meta)
    lo, hi = np.quantile(fam, [1 / 3, 2 / 3])
    unfamiliar, familiar = fam <= lo, fam >= max(hi, lo + 1)  # disjoint even when many counts tie
    out = {"run": str(args.run), "method": cfg["name"], "reward": kind, "update": blob.get("update"),
           "steps": args.steps, "recorded_frames": len(meta), "radius": RADIUS,
           "familiarity_thirds": [float(fam[unfamiliar].mean()), float(fam[familiar].mean())],
           "frames_in_thirds": [int(unfamiliar.sum()), int(familiar.sum())]}
    # "init": the same networks as initialised (the trainer's seeding), to see how much of
    # test / train the frames' content gives a reward that has learned nothing yet
    for tag in ("init", "trained"):
        torch.manual_seed(int(cfg["seed"]))
        nets = build_networks(cfg)
        if tag == "trained":
            nets.actor_critic.load_state_dict(blob["models"]["actor_critic"])
            nets.reward_model.load_state_dict(blob["models"]["reward_model"])
        nets.actor_critic.eval()
        nets.reward_model.eval()
        r = {split: rewards(nets, kind, f) for split, f in frames.items()}
        pre = "" if tag == "trained" else "init_"
        for split, v in r.items():
            out[f"{pre}reward_{split}"] = [float(v.mean()), float(v.std() / np.sqrt(len(v)))]
        out[f"{pre}test_over_train"] = out[f"{pre}reward_test"][0] / out[f"{pre}reward_train"][0]
        out[f"{pre}auc_test_vs_train"] = auc(r["test"], r["train"])
        out[f"{pre}cv_train"] = float(r["train"].std() / r["train"].mean())
        out[f"{pre}auc_unfamiliar_vs_familiar"] = auc(r["train"][unfamiliar], r["train"][familiar])
        if args.infonce:
            q = {split: infonce_rewards(nets, f) for split, f in frames.items()}
            out[f"{pre}infonce_auc_test_vs_train"] = auc(q["test"], q["train"])
            out[f"{pre}infonce_auc_unfamiliar_vs_familiar"] = auc(q["train"][unfamiliar], q["train"][familiar])
    print(f"{cfg['name']} (update {out['update']}): reward train {out['reward_train'][0]:.4g} ± "
          f"{out['reward_train'][1]:.2g}, test {out['reward_test'][0]:.4g} ± {out['reward_test'][1]:.2g}; "
          f"test/train {out['test_over_train']:.3f} (init {out['init_test_over_train']:.3f}), "
          f"AUC {out['auc_test_vs_train']:.3f} (init {out['init_auc_test_vs_train']:.3f}), "
          f"std/mean on train {out['cv_train']:.2f}; unfamiliar vs familiar AUC "
          f"{out['auc_unfamiliar_vs_familiar']:.3f} (init {out['init_auc_unfamiliar_vs_familiar']:.3f}; "
          f"{out['familiarity_thirds'][0]:.1f} vs {out['familiarity_thirds'][1]:.1f} recorded frames near)")
    if args.infonce:
        print(f"  InfoNCE loss as the reward: unfamiliar vs familiar AUC {out['infonce_auc_unfamiliar_vs_familiar']:.3f} "
              f"(init {out['init_infonce_auc_unfamiliar_vs_familiar']:.3f}), test vs train AUC "
              f"{out['infonce_auc_test_vs_train']:.3f} (init {out['init_infonce_auc_test_vs_train']:.3f})")
    if args.out:
        args.out.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
