"""What a node pays for being forked from `alp reproduce`'s fork server instead of starting fresh.

    python benchmarks/forked_nodes.py learners [--updates 8] [--threads 2] [--rounds 1]
    python benchmarks/forked_nodes.py loaders [--rounds 2]

``learners``: two ``alp pretrain --config crl --scale cpu --max-updates N`` runs at once (as two grid
jobs), first both forked from the fork server (``alp.reproduce.launch.forkserver_context``), then both
fresh interpreters; it prints each run's wall time and process CPU (self + children). The fresh runs'
figures include the ~3 CPU-s of imports the forked ones did in the server. Session 18 measured
1.16-1.25x the CPU forked with ``learner_threads=2`` and none with 1 (docs/benchmarks.md).

``loaders``: in a forked process, the seconds to start a 1-worker DataLoader over a recorded dataset
and read 2 batches, with the start method a forked process gets ("forkserver") and with the one
``alp.reproduce.node.like_a_fresh_process`` restores.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path


def _cpu() -> float:
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def _pretrain_args(updates: int, threads: int, out: str) -> list[str]:
    return ["pretrain", "--config", "crl", "--scale", "cpu", "--max-updates", str(updates), "seed=0",
            "log.progress=false", f"learner_threads={threads}", "--out", out]


def _forked_pretrain(q, args: list[str]) -> None:
    from alp.cli import main

    t0, c0 = time.perf_counter(), _cpu()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        main(args)
    q.put((time.perf_counter() - t0, _cpu() - c0))


_FRESH = """import resource, sys, time
from alp.cli import main
def cpu():
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime
t0, c0 = time.perf_counter(), cpu()
main({args!r})
print("RESULT", time.perf_counter() - t0, cpu() - c0)
"""


def learners(a) -> None:
    from alp.reproduce.launch import forkserver_context

    ctx = forkserver_context()
    with tempfile.TemporaryDirectory(prefix="alp-forked-") as tmp:
        for r in range(a.rounds):
            for mode in ("forked", "fresh"):
                outs = [str(Path(tmp) / f"{mode}-{i}") for i in range(2)]
                for o in outs:
                    shutil.rmtree(o, ignore_errors=True)
                res = [None, None]
                if mode == "forked":
                    qs = [ctx.Queue() for _ in outs]
                    ps = [ctx.Process(target=_forked_pretrain, args=(q, _pretrain_args(a.updates, a.threads, o)))
                          for q, o in zip(qs, outs)]
                    for p in ps:
                        p.start()
                    res = [q.get() for q in qs]
                    for p in ps:
                        p.join()
                else:
                    def fresh(i: int) -> None:
                        code = _FRESH.format(args=_pretrain_args(a.updates, a.threads, outs[i]))
                        p = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True)
                        line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT")]
                        if not line:
                            raise SystemExit(f"fresh run failed: {p.stderr[-1500:]}")
                        res[i] = tuple(float(v) for v in line[-1].split()[1:])
                    ts = [threading.Thread(target=fresh, args=(i,)) for i in range(2)]
                    for t in ts:
                        t.start()
                    for t in ts:
                        t.join()
                print(f"round {r + 1} {mode:6s}: wall {res[0][0]:.1f}, {res[1][0]:.1f} s; "
                      f"CPU {res[0][1]:.1f}, {res[1][1]:.1f} s", flush=True)


def _loader_start(q, data: str, restore: bool) -> None:
    import multiprocessing as mp

    from torch.utils.data import DataLoader

    from alp.data.coco import CocoDataset
    from alp.data.transforms import collate
    from alp.reproduce.node import like_a_fresh_process

    if restore:
        like_a_fresh_process("fork")
    ds = CocoDataset(data)
    t0 = time.perf_counter()
    for _ in range(3):
        for i, _batch in enumerate(DataLoader(ds, batch_size=8, num_workers=1, collate_fn=collate)):
            if i == 1:
                break
    q.put((mp.get_start_method(), (time.perf_counter() - t0) / 3))


def loaders(a) -> None:
    from alp.reproduce.launch import forkserver_context

    ctx = forkserver_context()
    with tempfile.TemporaryDirectory(prefix="alp-loaders-") as tmp:
        data = Path(tmp) / "eval"
        subprocess.run([sys.executable, "-P", "-m", "alp.cli", "collect-eval", "--split", "test", "--images-per-scene",
                        "4", "--scale", "smoke", "--out", str(data)], check=True, capture_output=True)
        for r in range(a.rounds):
            for restore in (False, True):
                q = ctx.Queue()
                p = ctx.Process(target=_loader_start, args=(q, str(data), restore))
                p.start()
                method, seconds = q.get()
                p.join()
                print(f"round {r + 1}: start method {method!r}: {seconds:.2f} s per loader start and 2 batches",
                      flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    p = sub.add_parser("learners")
    p.add_argument("--updates", type=int, default=8)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--rounds", type=int, default=1)
    p = sub.add_parser("loaders")
    p.add_argument("--rounds", type=int, default=2)
    a = ap.parse_args()
    (learners if a.what == "learners" else loaders)(a)


if __name__ == "__main__":
    main()
