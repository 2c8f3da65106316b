# Usage: python benchmarks/profile/crl_views.py [--threads 1 2] [--rounds 5]
"""CRL's views, plain formulas vs in place, interleaved in one process on real frames.

A CRL update draws two views of every rollout frame for its reward and two more for its
InfoNCE, so at cpu scale (8 envs x 64 steps) it runs ``augment`` on 2,048 frame-sized images
per update. This times ``alp.models.heads.augment`` against the plain-formula reference kept in
``tests/test_crl_reward.py`` (same draws, bit-identical output, checked here too) on 256 frames
of a real random walk, and the whole reward of a 512-frame rollout (views + encoder, the
``crl`` cpu-scale config) both ways. Medians of interleaved rounds; ratios of medians.
"""
import argparse
import statistics as st
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "scripts"))
from test_crl_reward import _reference_augment  # noqa: E402  (the plain formulas, one copy)
from probe_reward_by_action import random_walk  # noqa: E402

from alp.config import load_config  # noqa: E402
from alp.models import heads  # noqa: E402
from alp.rl.intrinsic import to_chw_float  # noqa: E402
from alp.rl.networks import build_networks  # noqa: E402


def timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    cfg = load_config("crl", "cpu", ["log.progress=false"])
    frames, *_ = random_walk({**cfg["env"], "scenes": "train"}, 512)
    x = to_chw_float(frames[:256])
    views = {"scale": (0.3, 1.0), "jitter": 1.2, "jitter_p": 0.8, "greyscale_p": 0.2}
    same = torch.equal(heads.augment(x, torch.Generator().manual_seed(0), **views),
                       _reference_augment(x, torch.Generator().manual_seed(0), **views))
    print(f"bit-identical views: {same}")
    reward = build_networks(cfg).reward_model.eval()
    fast_augment = heads.augment

    def reward_rollout(fn):
        # the reward module looks `augment` up in its own module at call time
        import alp.rl.intrinsic as intrinsic
        intrinsic.augment = fn
        reward.generator = torch.Generator().manual_seed(0)
        with torch.no_grad():
            for f in frames.split(256):
                reward.rewards(f, None)
        intrinsic.augment = fast_augment

    for threads in args.threads:
        torch.set_num_threads(threads)
        rows = {"views of 256 frames": {"plain": [], "in place": []},
                "reward of a 512-frame rollout": {"plain": [], "in place": []}}
        for _ in range(args.rounds):
            for name, fn in (("plain", _reference_augment), ("in place", fast_augment)):
                rows["views of 256 frames"][name].append(timed(lambda: fn(x, torch.Generator().manual_seed(0), **views)))
                rows["reward of a 512-frame rollout"][name].append(timed(lambda: reward_rollout(fn)))
        for what, r in rows.items():
            p, n = st.median(r["plain"]), st.median(r["in place"])
            print(f"{threads} thread(s), {what}: plain {p:.3f} s, in place {n:.3f} s (median of {args.rounds}): "
                  f"{p / n:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
