"""The pretraining budget study (issue 28, part 2): frozen probes of one run's representation
at each snapshot (``log.snapshot_frames``) and at its end, so that the frame budget is chosen
where the probes stop improving.

    python scripts/probe_budget.py run --run rnd_alp=RUN_DIR --run rnd=RUN_DIR \
        --data EVAL_PROBE --eval train=EVAL_TRAIN --eval test=EVAL_TEST --scale cpu-long \
        --results docs/results-cpu-long/budget
    python scripts/probe_budget.py table --results docs/results-cpu-long/budget \
        --figure docs/results-cpu-long/figures/budget.png

``run`` probes ``RUN_DIR/snapshots/repr-F.pt`` and ``RUN_DIR/repr.pt`` (and ``scratch``, the
floor) with ``alp probe``, one JSON per point in ``--results`` (a rerun skips the points done).
A snapshot is the backbone as it was at F frames of a longer run: its learning rate had not
annealed to zero yet, so it may read a little worse than a run of F frames would.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from alp.reproduce.probes import COLUMNS, flat_metrics  # (key, column title, percent, higher is better)


def points(run_dir: Path) -> list[tuple[int, Path]]:
    """(frames, repr path) of a run's snapshots and its final repr.pt, in frame order."""
    import torch

    out = []
    for p in sorted((run_dir / "snapshots").glob("repr-*.pt")):
        out.append((int(p.stem.split("-", 1)[1]), p))
    final = run_dir / "repr.pt"
    if final.exists():
        out.append((int(torch.load(final, map_location="cpu", weights_only=False)["frames"]), final))
    return sorted(set(out))


def probe(repr_: str, out: Path, a) -> None:
    evals = [x for e in a.eval for x in ("--eval", e)]
    tmp = out.with_suffix(".tmp.json")
    subprocess.run([sys.executable, "-m", "alp.cli", "probe", repr_, "--data", a.data, *evals, "--out", str(tmp),
                    "--scale", a.scale, "--no-progress", *a.overrides], check=True)
    tmp.replace(out)


def run(a) -> None:
    res = Path(a.results)
    res.mkdir(parents=True, exist_ok=True)
    todo = [("scratch", 0, "scratch")]
    for spec in a.run:
        method, run_dir = spec.split("=", 1)
        todo += [(method, f, str(p)) for f, p in points(Path(run_dir))]
    for method, frames, repr_ in todo:
        out = res / f"{method}-{frames}.json"
        if out.exists():
            continue
        print(f"probe_budget: {method} at {frames} frames ({repr_})", flush=True)
        probe(repr_, out, a)


def load(results: Path) -> list[dict]:
    recs = []
    for p in sorted(results.glob("*.json")):
        r = json.loads(p.read_text())
        method, frames = p.stem.rsplit("-", 1)
        recs.append({"method": method, "frames": int(frames), "metrics": r["metrics"]})
    return sorted(recs, key=lambda r: (r["method"] != "scratch", r["method"], r["frames"]))


def _value(rec: dict, split: str, key: str) -> float | None:
    return flat_metrics(rec["metrics"].get(split) or {})[key]


def table(a) -> None:
    recs = load(Path(a.results))
    splits = [s for s in ("train", "test", "holdout") if any(s in r["metrics"] for r in recs)]
    head = [f"{title} ({s})" for _, title, _, _ in COLUMNS for s in splits]
    print("| representation | frames | " + " | ".join(head) + " |")
    print("|---|---|" + "---|" * len(head))
    for r in recs:
        cells = []
        for key, _, pct, _ in COLUMNS:
            for s in splits:
                v = _value(r, s, key)
                cells.append("—" if v is None else f"{100 * v:.1f}" if pct else f"{v:.3f}")
        print(f"| {r['method']} | {r['frames']:,} | " + " | ".join(cells) + " |")
    if a.figure:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(COLUMNS), figsize=(4 * len(COLUMNS), 3.2))
        floor = next((r for r in recs if r["method"] == "scratch"), None)
        for ax, (key, title, pct, _) in zip(axes, COLUMNS):
            for i, method in enumerate(sorted({r["method"] for r in recs} - {"scratch"})):
                rs = [r for r in recs if r["method"] == method]
                for s, style in zip(splits, ("-", "--", ":")):
                    ys = [_value(r, s, key) for r in rs]
                    ax.plot([r["frames"] for r in rs], [None if y is None else (100 * y if pct else y) for y in ys],
                            style, marker="o", color=f"C{i}", label=f"{method} ({s})")
            if floor is not None:
                for s, style in zip(splits, ("-", "--", ":")):
                    v = _value(floor, s, key)
                    if v is not None:
                        ax.axhline(100 * v if pct else v, color="grey", ls=style, lw=0.8,
                                   label=f"random init ({s})")
            ax.set_xscale("log")
            ax.set_xlabel("pretraining frames")
            ax.set_title(title)
        axes[0].legend(fontsize=6)
        fig.tight_layout()
        Path(a.figure).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(a.figure, dpi=120)
        print(f"figure: {a.figure}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="probe every snapshot of the runs")
    r.add_argument("--run", action="append", required=True, metavar="METHOD=RUN_DIR")
    r.add_argument("--data", required=True, help="the labelled set the probes are fitted on (eval/probe)")
    r.add_argument("--eval", action="append", default=[], metavar="NAME=DIR")
    r.add_argument("--scale", default="cpu-long")
    r.add_argument("--results", required=True)
    r.add_argument("overrides", nargs="*", help="alp probe config overrides (key=value)")
    t = sub.add_parser("table", help="the study's table (markdown) and figure")
    t.add_argument("--results", required=True)
    t.add_argument("--figure")
    a = p.parse_args()
    run(a) if a.cmd == "run" else table(a)


if __name__ == "__main__":
    main()
