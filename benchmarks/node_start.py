"""How `alp reproduce` starts a node's process: forked from a preloaded server, or a fresh interpreter.

Each round runs the same small grid twice into empty caches, once with ``--node-start forkserver``
(every node forked) and once with ``--node-start fresh`` (every node a new ``python``, as before), in
alternating order so both see the same load. It prints, per mode, the median over rounds of the
grid's wall time and of the summed ``cpu_seconds`` of its nodes (their own records: self plus reaped
children), and the ratios (fresh over forkserver). The nodes' metrics must come out identical.

    python benchmarks/node_start.py [--rounds 3] [--jobs 2] [-- REPRODUCE_ARGS ...]

The default grid is table T4's RND-ALP row at smoke scale with small eval sets and fine-tunes (7
nodes: 2 eval sets, a pretraining run, its policy map, a fine-tune and 2 evaluations).
"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics as st
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ALP = [sys.executable, "-P", "-m", "alp.cli"]  # -P: the alp on PYTHONPATH/installed, not the working directory's
GRID = ["--scale", "smoke", "--only", "T4", "--methods", "rnd_alp", "collect_eval.images_per_scene.train=1",
        "collect_eval.images_per_scene.test=2", "finetune.train.max_steps=12"]


def run_grid(mode: str, jobs: int, args: list[str], work: Path) -> tuple[float, float, dict]:
    """(wall seconds, summed node CPU seconds, {node: summary}) of one grid run from an empty cache."""
    cache, results = work / f"cache-{mode}", work / f"results-{mode}"
    shutil.rmtree(cache, ignore_errors=True)
    shutil.rmtree(results, ignore_errors=True)
    t0 = time.perf_counter()
    r = subprocess.run([*ALP, "reproduce", *args, "--jobs", str(jobs), "--node-start", mode, "--cache", str(cache),
                        "--results", str(results)], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        sys.exit(f"alp reproduce --node-start {mode} failed (exit {r.returncode}): {r.stdout[-800:]}{r.stderr[-800:]}")
    nodes = [json.loads(p.read_text()) for p in sorted((results / "nodes").glob("*.json"))]
    return wall, sum(n["cpu_seconds"] for n in nodes), {n["name"]: n["summary"] for n in nodes}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("grid", nargs="*", help="alp reproduce arguments instead of the default grid (after --)")
    a = ap.parse_args()
    grid = a.grid or GRID
    walls: dict[str, list[float]] = {"forkserver": [], "fresh": []}
    cpus: dict[str, list[float]] = {"forkserver": [], "fresh": []}
    with tempfile.TemporaryDirectory(prefix="alp-node-start-") as tmp:
        for r in range(a.rounds):
            order = ("forkserver", "fresh") if r % 2 == 0 else ("fresh", "forkserver")
            summaries = {}
            for mode in order:
                wall, cpu, summaries[mode] = run_grid(mode, a.jobs, grid, Path(tmp))
                walls[mode].append(wall)
                cpus[mode].append(cpu)
                print(f"round {r + 1} {mode:>10}: wall {wall:6.1f} s, nodes' CPU {cpu:6.1f} s", flush=True)
            if summaries["forkserver"] != summaries["fresh"]:
                sys.exit("the two modes' node results differ: " + ", ".join(
                    k for k in summaries["fresh"] if summaries["fresh"][k] != summaries["forkserver"].get(k)))
    nodes = len(summaries["fresh"])
    w = {m: st.median(v) for m, v in walls.items()}
    c = {m: st.median(v) for m, v in cpus.items()}
    print(f"\n{nodes} nodes, --jobs {a.jobs}, medians of {a.rounds} rounds (results identical in every round):")
    print(f"{'':>12}{'wall s':>10}{'nodes CPU s':>14}")
    for m in ("forkserver", "fresh"):
        print(f"{m:>12}{w[m]:>10.1f}{c[m]:>14.1f}")
    print(f"fresh / forkserver: wall {w['fresh'] / w['forkserver']:.2f}x, CPU {c['fresh'] / c['forkserver']:.2f}x; "
          f"CPU saved per node {(c['fresh'] - c['forkserver']) / nodes:.1f} s")


if __name__ == "__main__":
    main()
