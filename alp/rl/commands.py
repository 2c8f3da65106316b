"""``alp pretrain``: Stage 1 for one method config (single process, or one rank under torchrun)."""
from __future__ import annotations

import argparse
from pathlib import Path


def add_commands(sub) -> None:
    from alp.cli import add_scale_args

    p = sub.add_parser("pretrain", help="Stage 1: explore, learn the representation, collect labelled frames",
                       description="Pretrain a representation (rnd_alp, crl_alp, rnd, crl, random, rnd_alp_pg, "
                                   "rnd_alp_idm, ppo_sf). Multi-process DD-PPO: "
                                   "torchrun --nproc_per_node N -m alp.cli pretrain ...",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--config", required=True, help="method config name (alp/configs/NAME.yaml) or a path")
    p.add_argument("--out", default=None, help="run dir (default: runs/pretrain/NAME-SCALE)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--max-updates", type=int, default=None,
                   help="stop after this many updates (the schedules still span the full run)")
    add_scale_args(p)
    p.set_defaults(func=run_pretrain)


def run_pretrain(args) -> int:
    from alp.config import load_config
    from alp.rl.trainer import pretrain

    cfg = load_config(args.config, args.scale, args.overrides)
    out = Path(args.out) if args.out else Path("runs") / "pretrain" / f"{cfg['name']}-{args.scale}"
    code, trainer = pretrain(cfg, out, resume=args.resume, max_updates=args.max_updates)
    if code == 0 and trainer.is_main:
        what = "repr.pt" if (out / "repr.pt").exists() else "checkpoint.pt"
        print(f"alp pretrain: {cfg['name']} ({args.scale}) update {trainer.update}/{trainer.num_updates}, "
              f"{trainer.frames} frames -> {out / what}")
    return code
