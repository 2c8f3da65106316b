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


def _trajectory(steps: int, resolution: str, seed: int) -> tuple[tuple, list[int], list[tuple[int, int]]]:
    """A random-action path of our env from a random start: (start pose, actions, warp targets)."""
    from alp.envs.doom_env import DoomEnv

    env = DoomEnv(scenes="freedoom2:MAP01", resolution=resolution, max_steps=10**9, seed=seed)
    start = tuple(env._pose)
    rng = np.random.default_rng(seed)
    actions = [int(a) for a in rng.integers(0, 3, steps)]
    targets = []
    for a in actions:
        _, _, _, _, info = env.step(a)
        targets.append((int(round(info["pose"][0])), int(round(info["pose"][1]))))
    env.close()
    return start, actions, targets


def _raw_game(start, resolution: str, labels: bool = True):
    """A bare DoomGame on MAP01 with RGB (and depth and labels), placed at ``start``."""
    import vizdoom

    from alp.envs.scenes import resolve_scene
    from alp.envs.vizdoom_game import make_game, new_episode

    x, y, h = start
    g = make_game(resolve_scene("freedoom2:MAP01"), resolution, depth=labels, labels=labels, info=False, seed=0)
    new_episode(g)  # god mode and frozen monsters, as DoomEnv (protocol v2 maps have zombies and imps)
    g.make_action([0, 0], 8)
    g.send_game_command(f"warp {int(round(x))} {int(round(y))}")
    g.make_action([0, (g.get_game_variable(vizdoom.GameVariable.ANGLE) - h + 180) % 360 - 180], 1)
    return g


def _raw_step(g, a: int, target: tuple[int, int]) -> None:
    """One agent action the plain way: the same delta button for turns, a warp to where
    our env went for forward; then read every buffer."""
    if a == 0:
        g.send_game_command(f"warp {target[0]} {target[1]}")
        g.make_action([0, 0], 1)
    else:
        g.make_action([0, -30.0 if a == 1 else 30.0], 1)
    st = g.get_state()
    _ = (st.screen_buffer, st.depth_buffer, st.labels_buffer, st.labels)


def _raw_vizdoom_steps(path, resolution: str, labels: bool = True) -> float:
    """A bare ViZDoom loop over the same path: same map, resolution and buffers, one tic
    per action. It renders exactly our frames, so the gap to our env is our overhead
    (collision test, labels, depth, API)."""
    start, actions, targets = path
    g = _raw_game(start, resolution, labels)
    t0 = time.perf_counter()
    for a, tgt in zip(actions, targets):
        _raw_step(g, a, tgt)
    dt = time.perf_counter() - t0
    g.close()
    return len(actions) / dt


def _env_steps(path, resolution: str, labels: bool = True, read_labels: bool = False) -> float:
    from alp.envs.doom_env import DoomEnv

    (x, y, h), actions, _ = path
    env = DoomEnv(scenes="freedoom2:MAP01", resolution=resolution, max_steps=10**9, labels=labels)
    env.reset(options={"pose": (x, y, h)})
    t0 = time.perf_counter()
    for a in actions:
        info = env.step(a)[4]
        if read_labels:  # decode depth, masks and boxes (otherwise done only on access)
            info["depth"]
    dt = time.perf_counter() - t0
    env.close()
    return len(actions) / dt


def _interleaved(path, resolution: str) -> tuple[float, float]:
    """Raw loop and DoomEnv stepped alternately, one step each, on the same path: both
    see the same machine load at every instant (this machine is shared and noisy).
    Returns (raw steps/s, env steps/s)."""
    from alp.envs.doom_env import DoomEnv

    (x, y, h), actions, targets = path
    env = DoomEnv(scenes="freedoom2:MAP01", resolution=resolution, max_steps=10**9)
    env.reset(options={"pose": (x, y, h)})
    g = _raw_game((x, y, h), resolution)
    t_env = t_raw = 0.0
    clock = time.perf_counter
    for a, (tx, ty) in zip(actions, targets):
        t0 = clock()
        env.step(a)
        t1 = clock()
        _raw_step(g, a, (tx, ty))
        t2 = clock()
        t_env += t1 - t0
        t_raw += t2 - t1
    env.close()
    g.close()
    return len(actions) / t_raw, len(actions) / t_env


def _vec_steps(seconds: float, resolution: str, seed: int, workers: int) -> float:
    from alp.envs import make_vector_env

    # Episodes are long so that resets (a level reload) weigh as little as in the
    # single-env path above.
    venv = make_vector_env({"scenes": "freedoom2:MAP01", "resolution": resolution, "max_steps": 10**9}, workers,
                           seed=seed)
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


def _vec_interleaved(steps: int, resolution: str, seed: int, workers: int) -> tuple[float, float]:
    """A DoomVectorEnv with ``workers`` workers and an in-process DoomEnv stepped
    alternately (one vector step, then one env step), so both see the same machine load at
    every instant; returns (vector env steps/s counting every worker's step, DoomEnv steps/s).
    The vector workers are idle while the in-process env steps, and the other way round."""
    from alp.envs import make_vector_env
    from alp.envs.doom_env import DoomEnv

    cfg = {"scenes": "freedoom2:MAP01", "resolution": resolution, "max_steps": 10**9}
    venv = make_vector_env(cfg, workers, seed=seed)
    env = DoomEnv(scenes="freedoom2:MAP01", resolution=resolution, max_steps=10**9, seed=seed)
    try:
        venv.reset()
        env.reset()
        rng = np.random.default_rng(seed)
        acts = rng.integers(0, 3, (steps + 20, workers))
        for a in acts[:20]:  # warm-up
            venv.step(a)
            env.step(int(a[0]))
        t_vec = t_env = 0.0
        clock = time.perf_counter
        for a in acts[20:]:
            t0 = clock()
            venv.step(a)
            t1 = clock()
            env.step(int(a[0]))
            t2 = clock()
            t_vec += t1 - t0
            t_env += t2 - t1
    finally:
        venv.close()
        env.close()
    return steps * workers / t_vec, steps / t_env


def _print_vec_interleaved(args, w: int) -> None:
    pairs = [_vec_interleaved(args.steps // 2, args.resolution, r, w) for r in range(args.repeats)]
    rs = [v / e for v, e in pairs]
    print(f"DoomVectorEnv x{w} / DoomEnv, stepped alternately: median {statistics.median(rs):.2f} "
          f"(rounds {', '.join(f'{x:.2f}' for x in rs)}; vector {statistics.median(v for v, _ in pairs):.0f}, "
          f"DoomEnv {statistics.median(e for _, e in pairs):.0f} steps/s)", flush=True)


def bench_env(args) -> int:
    if getattr(args, "only_vector", False):
        for w in args.workers:
            _print_vec_interleaved(args, w)
        return 0
    paths = [_trajectory(args.steps, args.resolution, r) for r in range(args.repeats)]
    cases = {"raw vizdoom loop": lambda r: _raw_vizdoom_steps(paths[r], args.resolution),
             "DoomEnv (1 process)": lambda r: _env_steps(paths[r], args.resolution),
             "DoomEnv, labels read": lambda r: _env_steps(paths[r], args.resolution, read_labels=True),
             "raw loop, RGB only": lambda r: _raw_vizdoom_steps(paths[r], args.resolution, labels=False),
             "DoomEnv labels=False": lambda r: _env_steps(paths[r], args.resolution, labels=False)}
    for w in args.workers:
        cases[f"DoomVectorEnv x{w}"] = (lambda w: lambda r: _vec_steps(args.seconds, args.resolution, r, w))(w)
    results: dict[str, list[float]] = {k: [] for k in cases}
    inter: dict[str, list[float]] = {"raw": [], "env": []}
    for r in range(args.repeats):
        for name, fn in cases.items():
            results[name].append(fn(r))
        raw_i, env_i = _interleaved(paths[r], args.resolution)
        inter["raw"].append(raw_i)
        inter["env"].append(env_i)
    med = {k: statistics.median(v) for k, v in results.items()}
    raw, single = med["raw vizdoom loop"], med["DoomEnv (1 process)"]
    print(f"alp bench env: {args.resolution}, RGB+depth+labels, random actions, median of {args.repeats} "
          f"interleaved rounds ({args.steps} steps on one path per round for raw/single; {args.seconds:.0f} s "
          f"for vector envs); {platform.machine()}, {__import__('os').cpu_count()} cores")
    print(f"{'case':<24}{'steps/s':>10}{'vs raw':>9}{'vs 1 env':>10}   rounds")
    for k, v in med.items():
        print(f"{k:<24}{v:>10.0f}{v / raw:>9.2f}{v / single:>10.2f}   {', '.join(f'{x:.0f}' for x in results[k])}")
    for w in args.workers:  # the vector env against one in-process env, stepped alternately
        _print_vec_interleaved(args, w)
    ratios = [e / r for e, r in zip(inter["env"], inter["raw"])]
    print(f"interleaved step by step on the same path: raw {statistics.median(inter['raw']):.0f}, DoomEnv "
          f"{statistics.median(inter['env']):.0f} steps/s; DoomEnv/raw median {statistics.median(ratios):.2f} "
          f"(rounds {', '.join(f'{x:.2f}' for x in ratios)})")
    print(f"without labels (RGB only, both): DoomEnv/raw {med['DoomEnv labels=False'] / med['raw loop, RGB only']:.2f}")
    print(f"targets: DoomEnv >= 0.90 x raw: separate loops {single / raw:.2f}, interleaved {statistics.median(ratios):.2f}; "
          + (f"2 workers >= 1.6 x DoomEnv: {med['DoomVectorEnv x2'] / single:.2f}" if "DoomVectorEnv x2" in med else ""))
    return 0


def bench_finetune(args) -> int:
    """Training images/s of ``alp finetune``'s loop vs the bare torchvision step on one batch."""
    import statistics as st

    from alp.config import load_config
    from alp.data.coco import load_dataset
    from alp.downstream.commands import benchmark_finetune

    ds = load_dataset(args.data)
    print(f"alp bench finetune: data {args.data} ({len(ds)} images), scale {args.scale}, median of {args.repeats}")
    print(f"{'task':<8}{'bare img/s':>12}{'loop img/s':>12}{'loop/bare':>11}")
    for task in args.tasks:
        cfg = load_config(task, args.scale, args.overrides)
        rows = [benchmark_finetune(task, cfg, ds, steps=args.steps) for _ in range(args.repeats)]
        bare = st.median(r["bare_images_per_s"] for r in rows)
        loop = st.median(r["loop_images_per_s"] for r in rows)
        print(f"{task:<8}{bare:>12.2f}{loop:>12.2f}{st.median(r['loop_over_bare'] for r in rows):>11.2f}")
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="throughput benchmarks (env, pretrain)")
    bsub = p.add_subparsers(dest="what", metavar="WHAT")
    e = bsub.add_parser("env", help="raw ViZDoom loop vs DoomEnv vs DoomVectorEnv (1, 2, 4 workers)")
    e.add_argument("--seconds", type=float, default=4.0, help="seconds per vector-env measurement")
    e.add_argument("--steps", type=int, default=2000, help="steps of the shared path for raw loop vs DoomEnv")
    e.add_argument("--repeats", type=int, default=3)
    e.add_argument("--resolution", default="160x120")
    e.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4])
    e.add_argument("--only-vector", action="store_true",
                   help="only the vector env against DoomEnv, stepped alternately (the fair ratio on a loaded machine)")
    e.set_defaults(func=bench_env)
    from alp.rl.bench import add_bench_args, bench_pretrain

    t = bsub.add_parser("pretrain", help="agent steps/s of the training loop with time shares (random, rnd, rnd_alp, ppo_sf)")
    add_bench_args(t)
    t.set_defaults(func=bench_pretrain)
    f = bsub.add_parser("finetune", help="fine-tuning images/s: our loop vs the bare torchvision step")
    f.add_argument("--data", required=True, help="a labelled dataset dir")
    f.add_argument("--tasks", nargs="+", default=["detect", "depth"], choices=["detect", "depth"])
    f.add_argument("--scale", default="cpu", choices=["smoke", "cpu", "paper"])
    f.add_argument("--steps", type=int, default=20)
    f.add_argument("--repeats", type=int, default=3)
    f.add_argument("overrides", nargs="*", metavar="key=value")
    f.set_defaults(func=bench_finetune)
    p.set_defaults(func=lambda args: p.print_help())
