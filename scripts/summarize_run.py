"""A pretraining run's learning signals in one JSON: first 10, last 10 and all updates' means.

    python scripts/summarize_run.py RUN [--out JSON] [--tags reward/loss ppo/entropy ...]

Reads the run's TensorBoard scalars (``RUN/tb``) with TensorBoard's own event reader. The default
tags are the ones that tell whether an exploration policy collapsed: the reward model's loss and
accuracy, the policy's entropy and action shares (forward / left / right), the advantages, the raw
intrinsic reward and the IDM's accuracy. This is what ``docs/results-crl/*_summary.json`` hold.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

TAGS = ("reward/loss", "reward/accuracy", "ppo/entropy", "policy/advantage_mean", "policy/advantage_std",
        "reward/intrinsic_raw", "idm/accuracy", "policy/action_share_0", "policy/action_share_1",
        "policy/action_share_2", "coverage/episode_mean")


def summarize(run: Path, tags=TAGS) -> dict:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tb = run / "tb"
    if not tb.is_dir():
        raise SystemExit(f"{tb}: no TensorBoard folder; is {run} a pretraining run (alp pretrain --out RUN)?")
    acc = EventAccumulator(str(tb), size_guidance={"scalars": 0})  # 0: keep every point
    acc.Reload()
    have = set(acc.Tags()["scalars"])
    out: dict = {"run": str(run)}
    for tag in tags:
        if tag not in have:
            continue
        v = [e.value for e in sorted(acc.Scalars(tag), key=lambda e: e.step)]
        out[tag] = {"first10": round(sum(v[:10]) / len(v[:10]), 4), "last10": round(sum(v[-10:]) / len(v[-10:]), 4),
                    "all": round(sum(v) / len(v), 4), "n": len(v)}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--tags", nargs="+", default=list(TAGS))
    a = ap.parse_args()
    text = json.dumps(summarize(a.run, a.tags), indent=1)
    if a.out is None:
        print(text)
    else:
        a.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
