"""``alp pretrain`` (Stage 1 for one method config; single process, or one rank under torchrun)
and ``alp eval-policy`` (coverage of a run's policy on fixed episodes)."""
from __future__ import annotations

import argparse
from pathlib import Path

from alp.cli.args import add_scale_args


def add_commands(sub) -> None:
    p = sub.add_parser("pretrain", help="Stage 1: explore, learn the representation, collect labelled frames",
                       description="Pretrain a representation. Exploration methods: rnd_alp, crl_alp, rnd, crl, "
                                   "random, rnd_alp_pg, rnd_alp_idm, ppo_sf, map_explorer (an occupancy-map frontier explorer "
                                   "like ANS; a labelled dataset, no repr.pt). Contrastive ALP (appendix C): "
                                   "rnd_alp_cpc, crl_alp_simclr. Variants: crl_original (CRL's own encoder lr "
                                   "1e-5), crl_alp_original (CRL-ALP whose InfoNCE also trains the shared backbone). Contrastive baselines on the frames "
                                   "an exploration run recorded (record_frames.enabled=true): simclr, cpc, e.g. "
                                   "`alp pretrain --config simclr data.frames=RUN_DIR` (--max-updates counts "
                                   "their optimiser steps). Multi-process DD-PPO: "
                                   "torchrun --nproc_per_node N -m alp.cli pretrain ...",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--config", required=True, help="method config name (alp/configs/NAME.yaml) or a path")
    p.add_argument("--out", default=None, help="run dir (default: runs/pretrain/NAME-SCALE)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--max-updates", type=int, default=None,
                   help="stop after this many updates (the schedules still span the full run)")
    p.add_argument("--scenes", default=None, metavar="LIST",
                   help="maps to explore (sets env.scenes): a split name or comma-separated wad:MAP")
    add_scale_args(p)
    p.set_defaults(func=run_pretrain)
    add_eval_policy(sub)


def run_pretrain(args) -> int:
    from alp.config import load_config
    from alp.rl.trainer import pretrain

    if args.scenes is not None:
        from alp.cli.args import check_scenes_override

        check_scenes_override(args.overrides, args.scenes, f"--scenes {args.scenes}")
    overrides = list(args.overrides) + ([f"env.scenes={args.scenes}"] if args.scenes is not None else [])
    cfg = load_config(args.config, args.scale, overrides)
    out = Path(args.out) if args.out else Path("runs") / "pretrain" / f"{cfg['name']}-{args.scale}"
    from alp.ssl.trainer import is_contrastive_config
    if is_contrastive_config(cfg):
        return run_contrastive(cfg, out, args)
    code, trainer = pretrain(cfg, out, resume=args.resume, max_updates=args.max_updates)
    if code == 0 and trainer.is_main:
        what = "repr.pt" if (out / "repr.pt").exists() else "checkpoint.pt"
        print(f"alp pretrain: {cfg['name']} ({args.scale}) update {trainer.update}/{trainer.num_updates}, "
              f"{trainer.frames} frames -> {out / what}")
    return code


def run_contrastive(cfg: dict, out: Path, args) -> int:
    from alp.ssl.trainer import train_contrastive

    code, tr = train_contrastive(cfg, out, resume=args.resume, max_steps=args.max_updates)
    if code == 0:
        last = tr.evals[-1]
        what = "repr.pt" if (out / "repr.pt").exists() else "checkpoint.pt"
        print(f"alp pretrain: {cfg['name']} ({args.scale}) step {tr.step}/{tr.num_steps}: held-out loss "
              f"{last['heldout/loss']:.3f}, contrastive accuracy {last['heldout/accuracy']:.3f} "
              f"(chance {last['heldout/chance']:.3f}) -> {out / what}")
    return code


def add_eval_policy(sub) -> None:
    from alp.rl import CHECKPOINTS

    p = sub.add_parser("eval-policy", help="coverage of a run's exploration policy on fixed episodes",
                       description="Replay the same fixed episodes (scenes, starts, engine seeds, action seed) "
                                   "with a pretraining run's policy and report its coverage; write JSON and a "
                                   "trajectory map into the run dir. --against compares with another evaluation.",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("run", help="run dir of `alp pretrain`")
    p.add_argument("--split", "--scenes", dest="split", default="train", metavar="SCENES",
                   help="train, test, or comma-separated wad:MAP")
    p.add_argument("--episodes-per-scene", type=int, default=2)
    p.add_argument("--checkpoint", default="final", choices=CHECKPOINTS,
                   help="final: the trained policy; start: the same network as initialised")
    p.add_argument("--seed", type=int, default=12345, help="seed of the starts and of the action sampling")
    p.add_argument("--max-steps", type=int, default=None, help="episode length (default: the run's)")
    p.add_argument("--against", default=None, help="an eval_policy JSON to pair with (same episodes)")
    p.set_defaults(func=run_eval_policy)


def run_eval_policy(args) -> int:
    import json

    from alp.errors import UserError
    from alp.eval.maps import render_scene_maps
    from alp.fileio import atomic_write_text
    from alp.rl.evaluate import evaluate_policy, paired

    res = evaluate_policy(args.run, args.split, args.episodes_per_scene, args.checkpoint, args.seed,
                          args.max_steps)
    run = Path(args.run)
    stem = f"eval_policy_{args.split if args.split in ('train', 'test') else 'scenes'}_{args.checkpoint}"
    trajectories = res.pop("trajectories")
    occupancy = res.pop("occupancy", {})
    out = run / f"{stem}.json"
    atomic_write_text(out, json.dumps(res, indent=1))
    first = dict(sorted(trajectories.items())[:6])  # a picture of the first six scenes
    png = render_scene_maps(first, run / f"{stem}.png", trajectories=True,
                            title=f"{res['method']} ({args.checkpoint}) on fixed episodes, {res['split']}")
    if occupancy:  # map explorer: its occupancy map beside the true map, first episode of each scene
        from alp.explore.map_explorer import render_occupancy
        for k, (scene, (omap, xy)) in enumerate(sorted(occupancy.items())[:6]):
            render_occupancy(omap, scene, xy, run / f"{stem}_occupancy_{scene.replace(':', '_')}.png",
                             title=f"{res['method']} on {scene}, episode 0")
    print(f"alp eval-policy: {res['method']} {args.checkpoint} on {len(res['episodes'])} episodes of {res['split']}: "
          f"mean coverage {res['mean']:.3f} ± {res['sem']:.3f} -> {out}, {png}")
    if "action_shares" in res:
        print(f"  actions (forward / left / right): {' / '.join(f'{v:.2f}' for v in res['action_shares'])}; "
              f"repeats the previous action {res['repeat_rate']:.2f} "
              f"({res['repeat_rate_if_independent']:.2f} with these shares and no memory); "
              f"{res['one_action_episodes']} of {len(res['episodes'])} episodes > 80 % one action")
    if args.against:
        try:
            other = json.loads(Path(args.against).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise UserError(f"--against {args.against}: not a readable eval-policy JSON ({e})") from None
        p = paired(res, other)
        print(f"  paired vs {other.get('method')} {other.get('checkpoint')}: {p['mean_diff']:+.3f} ± {p['se']:.3f} "
              f"over {p['pairs']} episodes ({p['a_better']} better)")
    return 0
