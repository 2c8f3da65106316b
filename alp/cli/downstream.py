"""Stage-2 commands: ``alp finetune``, ``alp evaluate``, ``alp show-predictions``.

    alp finetune detect|depth --data DIR --init scratch|imagenet|PATH [--out RUN_DIR] [--resume]
                 [--scale smoke|cpu|paper] [key=value ...]
    alp evaluate MODEL --split train|test [--data DIR] [--out JSON]
    alp show-predictions MODEL DATA --out PNG [--num N]

The work is done by :mod:`alp.downstream.api`; these handlers check the arguments, pick
default paths and print one summary line.
"""
from __future__ import annotations

import sys
from pathlib import Path

from alp.cli.args import add_scale_args
from alp.errors import UserError

DEFAULT_EVAL_DIR = "data/eval/{split}"


def _init_tag(init: str) -> str:
    if init in ("scratch", "imagenet"):
        return init
    p = Path(init)
    return p.parent.name if p.stem in ("repr", "model") and p.parent.name else p.stem


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _cmd_finetune(args) -> int:
    from alp.config import check_config, load_config, merge, parse_overrides
    from alp.downstream.api import finetune
    from alp.downstream.weights import adopt_init_backbone
    from alp.models.load import torch_load

    task = args.task
    if args.resume:
        if not args.out:
            raise UserError("--resume needs --out RUN_DIR (the run to continue)")
        run_dir = Path(args.out)
        saved = run_dir / "config.yaml"
        if not saved.is_file():
            raise UserError(f"cannot resume: {saved} does not exist")
        ck = torch_load(run_dir / "checkpoints" / "last.pt", "checkpoint to resume")
        base = ck["config"]
        extra = parse_overrides(args.overrides)
        if args.data:
            extra["data"] = args.data
        if args.init:
            extra["init"] = args.init
        # checked again with the new overrides: the fine-tune reads every value as the schema typed it
        cfg = check_config(merge(base, extra), defaults=base)
        flat_new, flat_old = _flatten(cfg.to_dict()), _flatten(base)
        changed = [k for k in sorted(set(flat_new) | set(flat_old))
                   if flat_new.get(k) != flat_old.get(k) and k != "train.max_steps"]
        if changed:
            raise UserError(f"--resume keeps the run's config; these differ from it: {', '.join(changed)} "
                            "(only train.max_steps may change)")
    else:
        if not args.data:
            raise UserError("finetune needs --data DIR (a dataset written by collect-eval or a collector)")
        if not args.init:
            raise UserError("finetune needs --init scratch|imagenet|PATH")
        cfg = load_config(task, args.scale, [*args.overrides, f"data={args.data}", f"init={args.init}"])
        explicit = set(parse_overrides(args.overrides).get("model", {}))
        cfg, notes = adopt_init_backbone(cfg, explicit)
        for note in notes:
            print(f"alp finetune {task}: {note}", file=sys.stderr)
        run_dir = Path(args.out or f"runs/finetune/{task}-{_init_tag(args.init)}-{args.scale}")
        if (run_dir / "checkpoints" / "last.pt").exists() or (run_dir / "model.pt").exists():
            raise UserError(f"run dir {run_dir} already holds a run; pass --resume to continue it or another --out")
    print(f"alp finetune {task}: run dir {run_dir}", file=sys.stderr)
    res = finetune(task, cfg, run_dir, resume=args.resume, progress=not args.no_progress)
    best = res["best"]
    picked = ""
    if best.get("metrics"):
        m = best["metrics"]
        val = (f"box AP50 {m['box_ap50']:.1f}" if m.get("box_ap50") is not None else "box AP50 absent") \
            if task == "detect" else f"RMSE {m['rmse']:.3f} m"
        picked = f"; picked step {best['step']} (validation {val})"
    print(f"trained {res['step']} steps in {res['seconds']:.0f} s ({res['images_per_s']:.1f} images/s){picked}; "
          f"model: {run_dir / 'model.pt'}")
    return 0


def _cmd_evaluate(args) -> int:
    from alp.downstream.api import check_writable, evaluate_model, resolve_model_path, summary_line, write_json_atomic

    if args.split == "fit" and not args.data:
        raise UserError("--split fit scores a model on its own training data: pass that dataset as --data DIR")
    data = args.data or DEFAULT_EVAL_DIR.format(split=args.split)
    if not Path(data).exists():
        raise UserError(f"evaluation data {data} does not exist; write it with "
                        f"`alp collect-eval --split {args.split} --out {data}` or pass --data DIR")
    out = Path(args.out) if args.out else resolve_model_path(args.model).parent / f"eval_{args.split}.json"
    check_writable(out, "--out")  # before the minutes of evaluation, not after
    rec = evaluate_model(args.model, data, split=args.split, device=args.device, batch_size=args.batch_size,
                         backend=args.backend, threads=args.threads, progress=not args.no_progress)
    write_json_atomic(rec, out)
    print(f"{args.split} split: {summary_line(rec)}; written {out}")
    return 0


def _cmd_show(args) -> int:
    from alp.downstream.api import show_predictions

    out = show_predictions(args.model, args.data, args.out, num=args.num, seed=args.seed,
                           score_threshold=args.score_threshold, device=args.device)
    print(f"written {out}")
    return 0


def add_commands(sub) -> None:
    p = sub.add_parser("finetune", help="train a downstream model (Mask R-CNN or depth) on a labelled dataset",
                       description="Fine-tune Mask R-CNN (detect) or a depth encoder-decoder (depth) whose backbone "
                                   "starts from scratch, ImageNet, or an `alp pretrain` repr.pt.")
    tasks = p.add_subparsers(dest="task", metavar="TASK", required=True)
    for task, what in (("detect", "Mask R-CNN: boxes and instance masks"), ("depth", "depth in metres")):
        t = tasks.add_parser(task, help=what, description=f"Fine-tune {what} (config alp/configs/{task}.yaml).")
        t.add_argument("--data", help="training dataset dir (COCO + depth, as collectors write)")
        t.add_argument("--init", help="scratch | imagenet | PATH to repr.pt or a compatible state dict")
        t.add_argument("--out", help="run dir (default runs/finetune/TASK-INIT-SCALE)")
        t.add_argument("--resume", action="store_true", help="continue the run in --out from checkpoints/last.pt")
        t.add_argument("--no-progress", action="store_true", help="no progress bar")
        add_scale_args(t)
        t.set_defaults(func=_cmd_finetune)

    p = sub.add_parser("evaluate", help="box/mask AP50 or depth RMSE of a fine-tuned model on an eval split",
                       description="Evaluate a fine-tuned model on the Train Split or Test Split evaluation set; "
                                   "writes a JSON record (metrics, model, data, config, code version).")
    p.add_argument("model", help="run dir or model .pt file")
    p.add_argument("--split", choices=["train", "test", "fit"], required=True,
                   help="the Train or Test Split evaluation set, or fit: the model's own training data given as "
                        "--data (a check that it learned, not a held-out score)")
    p.add_argument("--data", help=f"eval dataset dir (default {DEFAULT_EVAL_DIR}; required with --split fit)")
    p.add_argument("--out", help="JSON to write (default RUN_DIR/eval_SPLIT.json)")
    p.add_argument("--device", default="auto")
    p.add_argument("--batch-size", type=int)
    p.add_argument("--backend", choices=["pycocotools", "faster_coco_eval"])
    p.add_argument("--threads", type=int, help="torch CPU threads (default: the model's torch_threads; 0 = torch's)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("show-predictions", help="picture of predicted vs true masks/boxes or depth",
                       description="Render images of DATA with the truth beside MODEL's predictions.")
    p.add_argument("model", help="run dir or model .pt file")
    p.add_argument("data", help="dataset dir")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--num", type=int, default=4, help="images to show")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--score-threshold", type=float, default=0.5)
    p.add_argument("--device", default="auto")
    p.set_defaults(func=_cmd_show)

