"""Paired coverage against the random policy, one bar per run: the picture of issue 11's question
"does this method explore more than random on the same episodes?".

    python scripts/plot_paired_coverage.py OUT.png LABEL=RUN_EVAL.json:RANDOM_EVAL.json ...

Each argument pairs an ``alp eval-policy`` output with the random policy's output on the same
episodes (same split, seed and episodes per scene); the bar is the mean difference in coverage
with ± 1 and ± 2 standard errors, and the label gives how many episodes the run covered more.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from alp.rl.evaluate import paired  # noqa: E402


def main(argv: list[str]) -> int:
    if len(argv) < 2 or any("=" not in a or ":" not in a.split("=", 1)[1] for a in argv[1:]):
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    rows = []
    for arg in argv[1:]:
        label, files = arg.split("=", 1)
        run, rand = (json.loads(Path(f).read_text()) for f in files.split(":", 1))
        rows.append((label, paired(run, rand)))
    fig, ax = plt.subplots(figsize=(8, 0.45 * len(rows) + 1.4))
    y = range(len(rows))
    means = [r["mean_diff"] for _, r in rows]
    ax.barh(y, means, color=["tab:green" if m - 2 * r["se"] > 0 else "tab:grey" for m, (_, r) in zip(means, rows)])
    ax.errorbar(means, y, xerr=[2 * r["se"] for _, r in rows], fmt="none", ecolor="k", lw=0.8, capsize=3)
    ax.errorbar(means, y, xerr=[r["se"] for _, r in rows], fmt="none", ecolor="k", lw=2)
    ax.set_yticks(list(y), [f"{lab}  ({r['a_better']}/{r['pairs']} better)" for lab, r in rows], fontsize=8)
    ax.axvline(0, color="k", lw=0.6)
    ax.invert_yaxis()
    ax.set_xlabel("coverage minus random's, same episodes (±1, ±2 s.e.; green: > 2 s.e.)")
    fig.tight_layout()
    Path(argv[0]).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(argv[0], dpi=110)
    print(f"picture: {argv[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
