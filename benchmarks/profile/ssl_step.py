# Usage: python benchmarks/profile/ssl_step.py [--batch 64] [--rounds 7]
"""SimCLR's and CPC's loss + backward with the encoder as before (``backbone(x)`` on float frames) and
as now (``encode_float`` for SimCLR's views, the policy's uint8 path for CPC's frames), alternated,
1 thread, thread CPU time, on random 160x120 frames through the cpu scale's backbone (resnet18 x0.125).
Prints medians and the ratio (before over now)."""
import argparse
import statistics as st
import time

import torch

from alp.models.backbone import build_backbone
from alp.models.heads import augment
from alp.rl.contrastive import masked_info_nce
from alp.rl.intrinsic import to_chw_float
from alp.ssl.objectives import CPC, SimCLR


def simclr_before(m: SimCLR, batch: dict, g: torch.Generator) -> torch.Tensor:
    x = to_chw_float(batch["rgb"])
    f = m.backbone(torch.cat([augment(x, g), augment(x, g)]))
    return m.head.loss(f[:len(x)], f[len(x):])["loss"]


def cpc_before(m: CPC, batch: dict, g: torch.Generator) -> torch.Tensor:
    a, p = to_chw_float(batch["anchor"]), to_chw_float(batch["positive"])
    z = m.proj(m.backbone(torch.cat([a, p])))
    return masked_info_nce(m.pred(z[:len(a)]), z[len(a):], batch["group"], m.temperature, m.normalize)["loss"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    b = args.batch
    frames = torch.randint(0, 256, (b, 120, 160, 3), dtype=torch.uint8)
    cases = (("simclr", SimCLR(build_backbone("resnet18", 0.125)), {"rgb": frames}, simclr_before),
             ("cpc", CPC(build_backbone("resnet18", 0.125)),
              {"anchor": frames, "positive": frames.flip(0), "group": torch.arange(b) % 8,
               "offset": torch.ones(b, dtype=torch.long)}, cpc_before))
    print(f"batch {b}, 1 thread, {args.rounds} alternated rounds: loss + backward, thread CPU ms (median)")
    for name, model, batch, before in cases:
        times = {"before": [], "now": []}
        for r in range(args.rounds):
            for key in ("before", "now"):
                g = torch.Generator().manual_seed(r)
                t0 = time.thread_time()
                loss = before(model, batch, g) if key == "before" else model.loss(batch, g)["loss"]
                model.zero_grad()
                loss.backward()
                times[key].append(time.thread_time() - t0)
        a, n = st.median(times["before"]) * 1e3, st.median(times["now"]) * 1e3
        print(f"{name:>7}: before {a:6.0f}  now {n:6.0f}  {a / n:.2f}x")


if __name__ == "__main__":
    main()
