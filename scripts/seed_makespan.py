"""How long one seed of a grid takes on J cores, from the CPU seconds its nodes measured.

    python scripts/seed_makespan.py RESULTS_DIR SEED [J] [--methods a,b,...] [--speedup REGEX=FACTOR ...]
                                    [--fill-from OTHER_RESULTS] [--fill-missing]

RESULTS_DIR is an ``alp reproduce --results`` folder (plan.json and nodes/*.json). Each node of
the seed (and the shared evaluation sets) takes its ``cpu_seconds`` on one of J workers, in the
plan's dependency order, the lowest-numbered ready node first: a list-scheduling estimate of the
wall time on J free cores, which the nodes' own wall times (taken on a shared machine) are not.

``--speedup 'finetune/detect/=1.3'`` divides the CPU of the nodes whose name matches the regex by
the factor: a projection of the same grid with a speed-up measured elsewhere (a benchmark's ratio),
printed beside the measured figure and labelled as such.

``--fill-missing`` gives each unfinished fine-tune or evaluation node the median CPU of the
finished nodes of its kind and task (``finetune/detect``, ``evaluate/depth``, ...), so that a
partly run seed still yields an estimate (its line says how many nodes were filled). Pretraining
and policy nodes differ per method and are never filled.

``--fill-from OTHER_RESULTS`` gives each unfinished node the CPU of the node of the same name in
another results folder: the same node measured in another run (for example the fine-tunes of a
seed run at another pretraining budget, whose cost does not depend on it). Its line says how many
nodes came from there; ``--fill-missing`` then fills what is still missing.
"""
from __future__ import annotations

import argparse
import heapq
import json
import re
from pathlib import Path


def node_file(name: str) -> str:
    return name.replace("/", "__").replace("@", "_on_") + ".json"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path)
    ap.add_argument("seed", type=int)
    ap.add_argument("jobs", type=int, nargs="?", default=2)
    ap.add_argument("--methods", default=None, help="comma list: only nodes that name one of these")
    ap.add_argument("--speedup", nargs="*", default=[], metavar="REGEX=FACTOR",
                    help="project: divide the CPU of the nodes matching REGEX by FACTOR (> 0)")
    ap.add_argument("--fill-from", type=Path, default=None, metavar="OTHER_RESULTS",
                    help="unfinished nodes take the CPU of the same-named node in this other results folder")
    ap.add_argument("--fill-missing", action="store_true",
                    help="unfinished fine-tunes and evaluations take the median CPU of their kind's finished ones")
    a = ap.parse_args()
    speedups = []
    for item in a.speedup:
        pattern, _, factor = item.rpartition("=")
        try:
            regex, value = re.compile(pattern), float(factor)
        except (re.error, ValueError):
            regex, value = None, 0.0
        if not pattern or regex is None or not value > 0:
            ap.error(f"--speedup {item!r}: expected REGEX=FACTOR with a factor > 0, e.g. 'finetune/detect/=1.3'")
        speedups.append((regex, value))
    plan = json.loads((a.results / "plan.json").read_text())["nodes"]
    methods = a.methods.split(",") if a.methods else None
    cpu, missing = {}, []
    for name in plan:
        m = re.search(r"/s(\d+)(?:/|$)", name)
        if m and int(m.group(1)) != a.seed:
            continue
        if m and methods and not any(re.search(rf"[/@]{x}(?:[/@]|$)", name) for x in methods):
            continue
        f = a.results / "nodes" / node_file(name)
        if f.exists():
            cpu[name] = json.loads(f.read_text())["cpu_seconds"]
        else:
            missing.append(name)
    borrowed = fill_from(cpu, missing, a.fill_from) if a.fill_from else []
    missing = [n for n in missing if n not in borrowed]
    filled = fill_missing(cpu, missing) if a.fill_missing else []
    missing = [n for n in missing if n not in filled]
    total, t = makespan(plan, cpu, a.jobs)
    note = (f" ({len(borrowed)} nodes not measured here, taken from {a.fill_from})" if borrowed else "") + \
        (f" ({len(filled)} unfinished nodes filled with their kind's median)" if filled else "") + \
        (f" ({len(missing)} nodes not finished, left out)" if missing else "")
    print(f"seed {a.seed}: {len(cpu)} nodes, {total / 60:.0f} CPU-min; on {a.jobs} free cores about {t / 60:.0f} min{note}")
    if speedups:
        projected = dict(cpu)
        for n in projected:
            for pattern, factor in speedups:
                if pattern.search(n):
                    projected[n] /= factor
        total, t = makespan(plan, projected, a.jobs)
        hit = sum(any(p.search(n) for p, _ in speedups) for n in cpu)
        print(f"  projected with {' '.join(a.speedup)} ({hit} nodes): {total / 60:.0f} CPU-min; "
              f"on {a.jobs} free cores about {t / 60:.0f} min")
    return 0


def fill_from(cpu: dict[str, float], missing: list[str], other: Path) -> list[str]:
    """Give each missing node the CPU of ``other``'s node of the same name, where it has one (in place)."""
    if not (other / "nodes").is_dir():
        raise SystemExit(f"seed_makespan: --fill-from {other}: no nodes/ folder there; expected an alp reproduce --results folder")
    taken = []
    for n in missing:
        f = other / "nodes" / node_file(n)
        if f.exists():
            cpu[n] = json.loads(f.read_text())["cpu_seconds"]
            taken.append(n)
    return taken


def fill_missing(cpu: dict[str, float], missing: list[str]) -> list[str]:
    """Give each missing fine-tune/evaluation node its kind's median CPU (in place); the names filled."""
    import statistics

    def kind(name: str) -> str | None:
        parts = name.split("/")
        return "/".join(parts[:2]) if parts[0] in ("finetune", "evaluate") else None

    by_kind: dict[str, list[float]] = {}
    for n, c in cpu.items():
        k = kind(n)
        if k:
            by_kind.setdefault(k, []).append(c)
    filled = [n for n in missing if kind(n) in by_kind]
    for n in filled:
        cpu[n] = statistics.median(by_kind[kind(n)])
    return filled


def makespan(plan: dict, cpu: dict[str, float], jobs: int) -> tuple[float, float]:
    """(total CPU s, list-scheduled wall s on ``jobs`` workers) of the nodes in ``cpu``."""
    deps = {n: [d for d in plan[n]["deps"] if d in cpu] for n in cpu}
    finished: set[str] = set()
    ready = [n for n in cpu if not deps[n]]
    waiting = [n for n in cpu if deps[n]]
    running: list[tuple[float, str]] = []
    t = 0.0
    while ready or running:
        while ready and len(running) < jobs:
            n = ready.pop(0)
            heapq.heappush(running, (t + cpu[n], n))
        t, n = heapq.heappop(running)
        finished.add(n)
        for w in [w for w in waiting if all(d in finished for d in deps[w])]:
            waiting.remove(w)
            ready.append(w)
    return sum(cpu.values()), t


if __name__ == "__main__":
    raise SystemExit(main())
