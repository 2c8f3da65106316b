"""alp's allocator setting (alp/allocator.py) against glibc's defaults, side by side.

Each round runs the same commands twice, once with ``ALP_MALLOC=reuse`` (alp's default) and once
with ``ALP_MALLOC=default`` (glibc's own settings, what alp did before), alternating which goes
first, so both see the same load:

- ``alp evaluate MODEL --split test --data EVAL`` (Mask R-CNN or depth inference and scoring),
  timed by wall clock, with its peak resident memory; its metrics must come out identical;
- ``alp bench finetune --data DATA --tasks detect depth --repeats 1`` (training images/s).

Then ``alp bench pretrain --configs rnd_alp rnd_alp:ALP_MALLOC=default crl crl:ALP_MALLOC=default``
(its own interleaved rounds). Prints medians and ratios (reuse over default).

    python benchmarks/allocator.py --model RUN_DIR --eval-data DIR --data DIR [--rounds 3] [--skip-pretrain]
"""
from __future__ import annotations

import argparse
import json
import os
import re
import statistics as st
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ALP = [sys.executable, "-P", "-m", "alp.cli"]  # -P: the alp on PYTHONPATH/installed, not the working directory's


def run(cmd: list[str], mode: str) -> tuple[float, float, str]:
    """(wall s, peak RSS MiB, stdout) of one command under ``ALP_MALLOC=mode``."""
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        t = time.perf_counter()
        p = subprocess.Popen(cmd, env={**os.environ, "ALP_MALLOC": mode}, stdout=out, stderr=err, text=True)
        _, status, usage = os.wait4(p.pid, 0)  # the child's own rusage (peak RSS), unlike Popen.wait
        wall = time.perf_counter() - t
        out.seek(0), err.seek(0)
        if os.waitstatus_to_exitcode(status) != 0:
            sys.exit(f"allocator.py: {' '.join(cmd)} failed under ALP_MALLOC={mode}:\n{err.read()[-2000:]}")
        return wall, usage.ru_maxrss / 1024, out.read()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help="a fine-tuned run dir (alp finetune's output)")
    ap.add_argument("--eval-data", required=True, help="an evaluation set dir")
    ap.add_argument("--data", required=True, help="a labelled training dataset dir (alp bench finetune)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=20, help="alp bench finetune --steps")
    ap.add_argument("--skip-pretrain", action="store_true")
    a = ap.parse_args()
    modes = ("reuse", "default")
    evals: dict[str, list[float]] = {m: [] for m in modes}
    rss: dict[str, list[float]] = {m: [] for m in modes}
    metrics: dict[str, list[dict]] = {m: [] for m in modes}
    fine: dict[str, dict[str, list[float]]] = {m: {} for m in modes}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.rounds):
            for m in (modes if r % 2 == 0 else modes[::-1]):
                out = Path(tmp) / f"eval-{m}-{r}.json"
                wall, peak, _ = run([*ALP, "evaluate", a.model, "--split", "test", "--data", a.eval_data,
                                     "--out", str(out), "--no-progress"], m)
                evals[m].append(wall)
                rss[m].append(peak)
                metrics[m].append({k: v for k, v in json.loads(out.read_text())["metrics"].items()
                                   if "seconds" not in k})  # the scores, not the timings
                _, _, text = run([*ALP, "bench", "finetune", "--data", a.data, "--tasks", "detect", "depth",
                                  "--repeats", "1", "--steps", str(a.steps)], m)
                for task, bare in re.findall(r"^(detect|depth)\s+\(base\)\s+([\d.]+)", text, re.M):
                    fine[m].setdefault(task, []).append(float(bare))
                print(f"round {r + 1} {m:<8} evaluate {wall:6.1f} s, peak RSS {peak:6.0f} MiB   bench finetune img/s "
                      + ", ".join(f"{t} {v[-1]:.2f}" for t, v in fine[m].items()), flush=True)
    same = all(x == metrics["reuse"][0] for m in modes for x in metrics[m])
    print(f"\nevaluate wall (median of {a.rounds}): reuse {st.median(evals['reuse']):.1f} s, "
          f"default {st.median(evals['default']):.1f} s: {st.median(evals['default']) / st.median(evals['reuse']):.2f}x"
          f"; peak RSS {st.median(rss['reuse']):.0f} vs {st.median(rss['default']):.0f} MiB"
          f"; metrics identical in every run: {same}")
    for task in fine["reuse"]:
        r_, d_ = st.median(fine["reuse"][task]), st.median(fine["default"][task])
        print(f"bench finetune {task} img/s (median): reuse {r_:.2f}, default {d_:.2f}: {r_ / d_:.2f}x")
    if not a.skip_pretrain:
        subprocess.run([*ALP, "bench", "pretrain", "--configs", "rnd_alp", "rnd_alp:ALP_MALLOC=default",
                        "crl", "crl:ALP_MALLOC=default", "--updates", "3", "--repeats", str(a.rounds),
                        "--scale", "cpu"], check=True)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
