"""``alp bench env|pretrain|finetune``: throughput figures measured side by side in one run.

Each figure is the median over ``--repeats`` interleaved rounds (this machine is shared
and noisy), and ratios are computed from the medians of the same run. The measurements
are :mod:`alp.bench.env`, :mod:`alp.bench.pretrain` and
:func:`alp.downstream.api.benchmark_finetune`; this module prints them.
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics

from alp.protocol import SCALES


def _print_vec_interleaved(args, w: int) -> None:
    from alp.bench import env as eb

    pairs = [eb.vec_interleaved(args.steps // 2, args.resolution, r, w) for r in range(args.repeats)]
    rs = [v / e for v, e in pairs]
    print(f"DoomVectorEnv x{w} / DoomEnv, stepped alternately: median {statistics.median(rs):.2f} "
          f"(rounds {', '.join(f'{x:.2f}' for x in rs)}; vector {statistics.median(v for v, _ in pairs):.0f}, "
          f"DoomEnv {statistics.median(e for _, e in pairs):.0f} steps/s)", flush=True)


def bench_env(args) -> int:
    from alp.bench import env as eb

    if getattr(args, "only_vector", False):
        for w in args.workers:
            _print_vec_interleaved(args, w)
        return 0
    paths = [eb.trajectory(args.steps, args.resolution, r) for r in range(args.repeats)]
    cases = {"raw vizdoom loop": lambda r: eb.raw_vizdoom_steps(paths[r], args.resolution),
             "DoomEnv (1 process)": lambda r: eb.env_steps(paths[r], args.resolution),
             "DoomEnv, labels read": lambda r: eb.env_steps(paths[r], args.resolution, read_labels=True),
             "raw loop, RGB only": lambda r: eb.raw_vizdoom_steps(paths[r], args.resolution, labels=False),
             "DoomEnv labels=False": lambda r: eb.env_steps(paths[r], args.resolution, labels=False)}
    for w in args.workers:
        cases[f"DoomVectorEnv x{w}"] = (lambda w: lambda r: eb.vec_steps(args.seconds, args.resolution, r, w))(w)
    results: dict[str, list[float]] = {k: [] for k in cases}
    inter: dict[str, list[float]] = {"raw": [], "env": []}
    for r in range(args.repeats):
        for name, fn in cases.items():
            results[name].append(fn(r))
        raw_i, env_i = eb.interleaved(paths[r], args.resolution)
        inter["raw"].append(raw_i)
        inter["env"].append(env_i)
    med = {k: statistics.median(v) for k, v in results.items()}
    raw, single = med["raw vizdoom loop"], med["DoomEnv (1 process)"]
    print(f"alp bench env: {args.resolution}, RGB+depth+labels, random actions, median of {args.repeats} "
          f"interleaved rounds ({args.steps} steps on one path per round for raw/single; {args.seconds:.0f} s "
          f"for vector envs); {platform.machine()}, {os.cpu_count()} cores")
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
    """Training images/s of ``alp finetune``'s loop vs the bare torchvision step on one batch.

    With ``--variant`` (repeatable), every round times the base config and then each variant (its
    ``key=value,...`` on top of the overrides), so all of them see the same load; the last
    column is each one's bare img/s over the first's.
    """
    import statistics as st

    from alp.config import load_config
    from alp.data.coco import load_dataset
    from alp.downstream.api import benchmark_finetune

    ds = load_dataset(args.data)
    variants = [""] + list(args.variants)
    print(f"alp bench finetune: data {args.data} ({len(ds)} images), scale {args.scale}, "
          f"median of {args.repeats} rounds{', variants interleaved' if args.variants else ''}")
    print(f"{'task':<8}{'variant':<36}{'bare img/s':>12}{'loop img/s':>12}{'loop/bare':>11}{'bare vs 1st':>13}")
    for task in args.tasks:
        cfgs = [load_config(task, args.scale, [*args.overrides, *filter(None, v.split(","))]) for v in variants]
        rows: list[list[dict]] = [[] for _ in variants]
        for _ in range(args.repeats):
            for i, cfg in enumerate(cfgs):
                rows[i].append(benchmark_finetune(task, cfg, ds, steps=args.steps))
        first = st.median(r["bare_images_per_s"] for r in rows[0])
        for v, rs in zip(variants, rows):
            bare = st.median(r["bare_images_per_s"] for r in rs)
            loop = st.median(r["loop_images_per_s"] for r in rs)
            rounds = ", ".join(f"{r['bare_images_per_s']:.2f}" for r in rs)
            print(f"{task:<8}{v or '(base)':<36}{bare:>12.2f}{loop:>12.2f}"
                  f"{st.median(r['loop_over_bare'] for r in rs):>11.2f}{bare / first:>12.2f}x   bare rounds: {rounds}")
    return 0


def bench_pretrain(args) -> int:
    from alp.bench.pretrain import bench_pretrain as run

    return run(args.configs, scale=args.scale, updates=args.updates, out=args.out, overrides=args.overrides,
               repeats=args.repeats, reference=args.reference, reference_seconds=args.reference_seconds)


def add_bench_pretrain_args(p: argparse.ArgumentParser) -> None:
    from alp.bench.pretrain import DEFAULT_CONFIGS

    p.add_argument("--configs", nargs="+", default=list(DEFAULT_CONFIGS),
                   help="method configs to time; NAME:key=value,key=value times a variant")
    p.add_argument("--repeats", type=int, default=1,
                   help="rounds over all configs (interleaved); the table gives each one's median")
    p.add_argument("--updates", type=int, default=4, help="updates per config (the first is a warm-up)")
    p.add_argument("--scale", default="cpu", choices=list(SCALES))
    p.add_argument("--out", default="runs/bench/pretrain", help="where the table and figure go")
    p.add_argument("--reference", choices=["sample-factory"], default=None,
                   help="also run Sample Factory 2.1.1's ViZDoom APPO (alp/bench/sample_factory.sh, its own venv) "
                        "in every round, interleaved with the configs (ppo_sf added if missing), and print the ratio")
    p.add_argument("--reference-seconds", type=int, default=150, help="wall time of each Sample Factory run")
    p.add_argument("overrides", nargs="*", metavar="key=value")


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
    t = bsub.add_parser("pretrain", help="agent steps/s of the training loop with time shares (random, rnd, rnd_alp, ppo_sf)")
    add_bench_pretrain_args(t)
    t.set_defaults(func=bench_pretrain)
    f = bsub.add_parser("finetune", help="fine-tuning images/s: our loop vs the bare torchvision step")
    f.add_argument("--data", required=True, help="a labelled dataset dir")
    f.add_argument("--tasks", nargs="+", default=["detect", "depth"], choices=["detect", "depth"])
    f.add_argument("--scale", default="cpu", choices=list(SCALES))
    f.add_argument("--steps", type=int, default=20)
    f.add_argument("--repeats", type=int, default=3)
    # one value per flag (append), so that key=value overrides after it stay overrides
    f.add_argument("--variant", dest="variants", action="append", default=[], metavar="KEY=VALUE[,KEY=VALUE]",
                   help="also time these overrides, interleaved round by round with the base config; "
                        "repeatable (e.g. --variant model.roi_backward=torchvision)")
    f.add_argument("overrides", nargs="*", metavar="key=value")
    f.set_defaults(func=bench_finetune)
    p.set_defaults(func=lambda args: p.print_help())
