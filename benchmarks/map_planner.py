"""The map explorer's planner: Dijkstra stopped at a kept goal against Dijkstra to every cell.

One real walk per scene (the explorer drives it); a second explorer that always searches the
whole crop sees the same frames and must choose the same action at every step. Each ``act()``
is timed in thread CPU time (the mapping, ``observe()``, is the same code in both and is timed
once). It prints, per round, the CPU ms per step of both planners and of the mapping, and the
median ratios over rounds.

    python benchmarks/map_planner.py [--steps 512] [--rounds 3] [--scenes freedoom2:MAP01,...]
"""
from __future__ import annotations

import argparse
import statistics as st
import time

import numpy as np


def walk(scene: str, steps: int, seed: int) -> tuple[float, float, float]:
    """(stopped-search act CPU s, full-search act CPU s, observe CPU s) over one walk."""
    from alp.envs.doom_env import DoomEnv
    from alp.explore.map_explorer import FrontierExplorer

    class FullSearch(FrontierExplorer):
        @staticmethod
        def _search(cost, start, end=None):
            return FrontierExplorer._search(cost, start)

    env = DoomEnv(scenes=scene)
    try:
        _, info = env.reset(seed=seed)
        fast, full = FrontierExplorer(), FullSearch()
        t_fast = t_full = t_obs = 0.0
        for t in range(steps):
            blocked = bool(info.get("blocked", False))
            c0 = time.thread_time()
            fast.observe(info["depth"], info["pose"], blocked)
            t_obs += time.thread_time() - c0
            full.observe(info["depth"], info["pose"], blocked)
            c0 = time.thread_time()
            a = fast.act()
            c1 = time.thread_time()
            b = full.act()
            c2 = time.thread_time()
            t_fast, t_full = t_fast + c1 - c0, t_full + c2 - c1
            if a != b:
                raise SystemExit(f"{scene} step {t}: stopped search chose {a}, full search {b}")
            _, _, _, _, info = env.step(a)
        return t_fast, t_full, t_obs
    finally:
        env.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=512, help="steps per walk (an episode is 512)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--scenes", default="freedoom2:MAP01,freedoom2:MAP03,freedoom2:MAP04")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    ratios, shares = [], []
    for r in range(args.rounds):
        fast = full = obs = 0.0
        for i, scene in enumerate(args.scenes.split(",")):
            f, g, o = walk(scene, args.steps, seed=r * 100 + i)
            fast, full, obs = fast + f, full + g, obs + o
        n = args.steps * len(args.scenes.split(","))
        ratios.append(full / fast)
        shares.append((full - fast) / (full + obs))
        print(f"round {r + 1}: act {1e3 * fast / n:.2f} ms/step stopped, {1e3 * full / n:.2f} full "
              f"({full / fast:.2f}x); observe {1e3 * obs / n:.2f} ms/step; same actions on {n} steps")
    print(f"median: planner {st.median(ratios):.2f}x; saved {100 * st.median(shares):.0f} % of the explorer's "
          f"act+observe CPU")


if __name__ == "__main__":
    main()
