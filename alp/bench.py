"""``alp bench env|pretrain``: throughput figures measured side by side in one run.

Each figure is the median over ``--repeats`` interleaved rounds (this machine is shared
and noisy), and ratios are computed from the medians of the same run.
"""
from __future__ import annotations

import argparse
import platform
import statistics
import time

import numpy as np


def _raw_vizdoom_steps(seconds: float, resolution: str, seed: int) -> float:
    """A bare ViZDoom loop: same map set, resolution and buffers (RGB, depth, labels),
    one tic per action, random turn/no-op actions, reading every buffer."""
    from alp.envs.scenes import resolve_scene
    from alp.envs.vizdoom_game import make_game

    g = make_game(resolve_scene("freedoom2:MAP01"), resolution, depth=True, labels=True, info=False, seed=seed)
    g.new_episode()
    rng = np.random.default_rng(seed)
    acts = [[0, 0], [0, 30.0], [0, -30.0]]
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        g.make_action(acts[int(rng.integers(3))], 1)
        st = g.get_state()
        _ = (st.screen_buffer, st.depth_buffer, st.labels_buffer, st.labels)
        n += 1
    dt = time.perf_counter() - t0
    g.close()
    return n / dt


def _env_steps(seconds: float, resolution: str, seed: int) -> float:
    from alp.envs.doom_env import DoomEnv

    env = DoomEnv(scenes="freedoom2:MAP01", resolution=resolution, seed=seed)
    rng = np.random.default_rng(seed)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, _, trunc, _ = env.step(int(rng.integers(3)))
        if trunc:
            env.reset()
        n += 1
    dt = time.perf_counter() - t0
    env.close()
    return n / dt


def _vec_steps(seconds: float, resolution: str, seed: int, workers: int) -> float:
    from alp.envs import make_vector_env

    venv = make_vector_env({"scenes": "freedoom2:MAP01", "resolution": resolution}, workers, seed=seed)
    venv.reset()
    rng = np.random.default_rng(seed)
    for _ in range(20):  # warm-up
        venv.step(rng.integers(0, 3, workers))
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        venv.step(rng.integers(0, 3, workers))
        n += workers
    dt = time.perf_counter() - t0
    venv.close()
    return n / dt


def bench_env(args) -> int:
    cases = {"raw vizdoom loop": lambda s: _raw_vizdoom_steps(args.seconds, args.resolution, s),
             "DoomEnv (1 process)": lambda s: _env_steps(args.seconds, args.resolution, s)}
    for w in args.workers:
        cases[f"DoomVectorEnv x{w}"] = (lambda w: lambda s: _vec_steps(args.seconds, args.resolution, s, w))(w)
    results: dict[str, list[float]] = {k: [] for k in cases}
    for r in range(args.repeats):
        for name, fn in cases.items():
            results[name].append(fn(r))
    med = {k: statistics.median(v) for k, v in results.items()}
    raw, single = med["raw vizdoom loop"], med["DoomEnv (1 process)"]
    print(f"alp bench env: {args.resolution}, RGB+depth+labels, random actions, {args.repeats} rounds of "
          f"{args.seconds:.0f} s, median; {platform.node()} {platform.processor() or platform.machine()}")
    print(f"{'case':<24}{'steps/s':>10}{'vs raw':>9}{'vs 1 env':>10}   rounds")
    for k, v in med.items():
        print(f"{k:<24}{v:>10.0f}{v / raw:>9.2f}{v / single:>10.2f}   {', '.join(f'{x:.0f}' for x in results[k])}")
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="throughput benchmarks (env, pretrain)")
    bsub = p.add_subparsers(dest="what", metavar="WHAT")
    e = bsub.add_parser("env", help="raw ViZDoom loop vs DoomEnv vs DoomVectorEnv (1, 2, 4 workers)")
    e.add_argument("--seconds", type=float, default=4.0)
    e.add_argument("--repeats", type=int, default=3)
    e.add_argument("--resolution", default="160x120")
    e.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4])
    e.set_defaults(func=bench_env)
    try:
        from alp.rl.bench import add_bench_commands
    except ImportError:
        return
    add_bench_commands(bsub)
