"""How long one seed of a grid takes on J cores, from the CPU seconds its nodes measured.

    python scripts/seed_makespan.py RESULTS_DIR SEED [J] [--methods a,b,...]

RESULTS_DIR is an ``alp reproduce --results`` folder (plan.json and nodes/*.json). Each node of
the seed (and the shared evaluation sets) takes its ``cpu_seconds`` on one of J workers, in the
plan's dependency order, the lowest-numbered ready node first: a list-scheduling estimate of the
wall time on J free cores, which the nodes' own wall times (taken on a shared machine) are not.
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
    a = ap.parse_args()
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
    deps = {n: [d for d in plan[n]["deps"] if d in cpu] for n in cpu}
    order = list(cpu)
    finished: set[str] = set()
    ready = [n for n in order if not deps[n]]
    waiting = [n for n in order if deps[n]]
    running: list[tuple[float, str]] = []
    t = 0.0
    while ready or running:
        while ready and len(running) < a.jobs:
            n = ready.pop(0)
            heapq.heappush(running, (t + cpu[n], n))
        t, n = heapq.heappop(running)
        finished.add(n)
        for w in [w for w in waiting if all(d in finished for d in deps[w])]:
            waiting.remove(w)
            ready.append(w)
    print(f"seed {a.seed}: {len(cpu)} nodes, {sum(cpu.values()) / 60:.0f} CPU-min; on {a.jobs} free cores "
          f"about {t / 60:.0f} min" + (f" ({len(missing)} nodes not finished, left out)" if missing else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
