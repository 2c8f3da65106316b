"""How many RPN proposals a detection evaluation keeps at test time: CPU time and AP50, side by side.

One fine-tuned Mask R-CNN (``alp finetune detect``'s run dir) is evaluated on one dataset with
each ``--proposals`` N as ``model.rpn_pre_nms_top_n_test = model.rpn_post_nms_top_n_test = N``
(torchvision's default is 1000 / 1000; the smoke and cpu scales set 300). Each round runs every N
once, in a rotated order, in this process and on 1 torch thread, so all see the same load. Prints
per N the median CPU seconds (this process and its loader worker), box / mask AP50, and the CPU
ratio against the first N.

    python benchmarks/eval_proposals.py --model RUN_DIR --data DATASET_DIR [--proposals 1000 300] [--rounds 2]
"""
from __future__ import annotations

import argparse
import resource
import statistics as st
import time
import warnings


def cpu_seconds() -> float:
    """User + system CPU of this process and its reaped children (the data loader's worker)."""
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help="a fine-tuned detection run dir or model.pt")
    ap.add_argument("--data", required=True, help="a labelled dataset dir to evaluate on")
    ap.add_argument("--proposals", type=int, nargs="+", default=[1000, 300])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--batch-size", type=int, default=8)
    a = ap.parse_args()
    if any(n < 1 for n in a.proposals):
        ap.error(f"--proposals {a.proposals}: each must be a positive count")

    import torch

    from alp.downstream.api import load_trained, open_dataset
    from alp.downstream.detection import evaluate_detection

    torch.set_num_threads(1)
    task, model, _, path = load_trained(a.model)
    if task != "detect":
        ap.error(f"--model {path} is a {task} model; this benchmark needs a detection model")
    ds = open_dataset(a.data, "detect")
    cpu = {n: [] for n in a.proposals}
    ap50 = {}
    for r in range(a.rounds):
        order = a.proposals[r % len(a.proposals):] + a.proposals[:r % len(a.proposals)]
        for n in order:
            model.rpn._pre_nms_top_n["testing"] = model.rpn._post_nms_top_n["testing"] = n
            t = cpu_seconds()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = evaluate_detection(model, ds, torch.device("cpu"), batch_size=a.batch_size, workers=1)
            cpu[n].append(cpu_seconds() - t)
            ap50[n] = (res["box_ap50"], res["mask_ap50"])  # deterministic: the same every round
            print(f"round {r + 1}: {n:5d} proposals  {cpu[n][-1]:7.1f} CPU-s  box AP50 {res['box_ap50']:.2f}  "
                  f"mask AP50 {res['mask_ap50']:.2f}", flush=True)
    base = st.median(cpu[a.proposals[0]])
    print(f"\n{len(ds)} images, {time.strftime('%Y-%m-%d %H:%M')}, medians of {a.rounds} rounds")
    print("| proposals | CPU-s | speed vs first | box AP50 | mask AP50 |\n|---|---|---|---|---|")
    for n in a.proposals:
        m = st.median(cpu[n])
        print(f"| {n} | {m:.1f} | {base / m:.2f}x | {ap50[n][0]:.2f} | {ap50[n][1]:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
