# Usage: [OVR="key=value ..."] [WORKERS="0 1"] python detection_step.py DATASET_DIR [STEPS]
"""Where a cpu-scale detection fine-tune step goes: data loading and the model's parts (thread CPU time)."""
import sys, time, statistics as st, torch
from collections import defaultdict
from alp.config import load_config
from alp.downstream.api import open_dataset
from alp.downstream.detection import maskrcnn_from_config, collate, detection_loss, drop_empty
from alp.downstream.engine import infinite_loader
clock = time.thread_time
import os; cfg = load_config("detect", "cpu", ["init=scratch", *os.environ.get("OVR", "").split()])
torch.set_num_threads(1)
ds = drop_empty(open_dataset(sys.argv[1], "detect"))
print("train images with objects", len(ds))
model = maskrcnn_from_config(cfg).train()
opt = torch.optim.SGD(model.parameters(), lr=0.02, momentum=0.9, weight_decay=1e-4)
acc = defaultdict(float)
def hook(name, m):
    def pre(mod, inp): mod._t0 = clock()
    def post(mod, inp, out): acc[name] += clock() - mod._t0
    m.register_forward_pre_hook(pre); m.register_forward_hook(post)
rh = model.roi_heads
for name, m in [("transform", model.transform), ("backbone+fpn", model.backbone), ("rpn", model.rpn),
                ("roi_heads(all)", rh), ("box_pool", rh.box_roi_pool), ("box_head+pred", rh.box_head),
                ("mask_pool", rh.mask_roi_pool), ("mask_head", rh.mask_head), ("mask_pred", rh.mask_predictor)]:
    hook(name, m)
bs = cfg["train"]["batch_size"]
for workers in [int(w) for w in os.environ.get("WORKERS", "0 1").split()]:
    it = infinite_loader(ds, bs, collate, workers, 0)
    next(it)
    acc.clear(); rows = []
    N = int(sys.argv[2]) if len(sys.argv) > 2 else 12
    for i in range(N):
        t0 = clock(); w0 = time.perf_counter()
        _, batch = next(it)
        t1 = clock(); w1 = time.perf_counter()
        out = detection_loss(model, batch, torch.device("cpu"), 0.5)
        t2 = clock()
        opt.zero_grad(); out["loss"].backward(); t3 = clock()
        opt.step(); t4 = clock(); w4 = time.perf_counter()
        rows.append((t1 - t0, w1 - w0, t2 - t1, t3 - t2, t4 - t3, w4 - w0))
    load_cpu, load_wall, fwd, bwd, optim, wall = (sum(r[k] for r in rows) / N for k in range(6))
    tot = load_cpu + fwd + bwd + optim
    print(f"workers={workers}: per step (main-thread CPU ms): data {load_cpu*1e3:.0f} (wall wait {load_wall*1e3:.0f}), "
          f"forward {fwd*1e3:.0f}, backward {bwd*1e3:.0f}, sgd {optim*1e3:.0f}; CPU total {tot*1e3:.0f}; wall {wall*1e3:.0f}")
    print("   forward parts (ms/step): " + ", ".join(f"{k} {v / N * 1e3:.0f}" for k, v in acc.items()))
