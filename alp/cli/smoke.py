"""``alp smoke``: the README's main job, the whole pipeline at a given scale.

1. Evaluation sets (Train Split, Test Split) from random reachable poses, with pictures.
2. Stage 1: ``alp pretrain --config rnd_alp`` (exploration, shared backbone + IDM, and the
   labelled frames it collects).
3. Stage 2: Mask R-CNN and depth fine-tuned from the exported ``repr.pt`` on those
   frames, evaluated on both splits; a table of box/mask AP50 and depth RMSE.
Each step is the same CLI command a user would run; outputs go under ``--out``.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from alp.protocol import SCALES


def _run(argv: list[str]) -> None:
    from alp.cli import main
    from alp.errors import UserError

    print(f"\n$ alp {' '.join(argv)}", flush=True)
    rc = main(argv)
    if rc != 0:
        raise UserError(f"step failed (exit {rc}): alp {' '.join(argv)}")


def _smoke(args) -> int:
    t0 = time.time()
    out = Path(args.out)
    scale = args.scale
    pictures: list[Path] = []
    evals = {}
    for split in ("train", "test"):
        d = out / "eval" / split
        if not (d / "status.json").exists() or '"complete": false' in (d / "status.json").read_text():
            _run(["collect-eval", "--split", split, "--out", str(d), "--scale", scale] +
                 (["--resume"] if d.exists() else []))
        _run(["show", str(d)])
        pictures += [d / "figures" / "grid.png", d / "figures" / "poses_map.png"]
        evals[split] = d
    results = {}
    run = out / "pretrain" / args.method
    # A rerun into the same --out picks up where the last one stopped.
    if not (run / "repr.pt").exists():
        _run(["pretrain", "--config", args.method, "--scale", scale, "--out", str(run)] +
             (["--resume"] if (run / "checkpoint.pt").exists() else []))
    repr_pt, data = run / "repr.pt", run / "dataset"
    for task in ("detect", "depth"):
        ft = out / "finetune" / task
        if not (ft / "model.pt").exists():
            _run(["finetune", task, "--data", str(data), "--init", str(repr_pt), "--out", str(ft), "--scale",
                  scale] + (["--resume"] if (ft / "checkpoints" / "last.pt").exists() else []))
        for split in ("train", "test"):
            res = ft / f"eval_{split}.json"
            _run(["evaluate", str(ft), "--split", split, "--data", str(evals[split]), "--out", str(res)])
            results[(task, split)] = json.loads(res.read_text())
        png = ft / "predictions.png"
        _run(["show-predictions", str(ft), str(evals["test"]), "--out", str(png)])
        pictures.append(png)
    pictures += sorted(run.glob("maps/*.png"))[-1:]
    _print_table(results)
    print(f"\nalp smoke ({scale}) finished in {time.time() - t0:.0f} s. Pictures:")
    for p in pictures:
        print(f"  {p}")
    return 0


def _metric(res: dict, *names):
    for n in names:
        node = res
        for part in n.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        if node is not None:
            return node
    return None


def _print_table(results: dict) -> None:
    print("\n| split | box AP50 | mask AP50 | depth RMSE (m) |")
    print("|---|---|---|---|")
    for split in ("train", "test"):
        det, dep = results.get(("detect", split), {}), results.get(("depth", split), {})
        box = _metric(det, "metrics.box_ap50", "box_ap50", "bbox.ap50")
        mask = _metric(det, "metrics.mask_ap50", "mask_ap50", "segm.ap50")
        rmse = _metric(dep, "metrics.rmse", "rmse", "depth_rmse")
        fmt = lambda v, f: "n/a" if v is None else format(v, f)  # noqa: E731
        print(f"| {split} | {fmt(box, '.1f')} | {fmt(mask, '.1f')} | {fmt(rmse, '.3f')} |")


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("smoke", help="the whole pipeline (eval sets, pretraining, fine-tuning, evaluation)")
    p.add_argument("--scale", choices=list(SCALES), default="smoke")
    p.add_argument("--method", default="rnd_alp", help="pretraining config (default rnd_alp)")
    p.add_argument("--out", default="runs/smoke", help="output dir (default runs/smoke)")
    p.set_defaults(func=_smoke)
