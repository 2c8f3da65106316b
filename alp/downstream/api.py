"""Stage 2's API: fine-tune, load, evaluate and picture a downstream model, by task
name. ``alp finetune``, ``alp evaluate`` and ``alp show-predictions`` (``alp.cli.downstream``)
and ``alp bench finetune`` are thin wrappers of these functions.

A run dir holds ``config.yaml`` (the resolved config), ``model.pt`` (the weights picked on
the held-out training slice, with their config), ``checkpoints/last.pt`` and ``tb/``.
``MODEL`` is a run dir or a ``.pt`` file in one.
"""
from __future__ import annotations

import datetime as _dt
import math
import os
from pathlib import Path

import torch

from alp.config import merge, save_config, typed
from alp.errors import UserError
from alp.fileio import atomic_path, atomic_write_json

TASKS = ("detect", "depth")


# ----------------------------------------------------------------------------- helpers


def open_dataset(path, task: str):
    from alp.data.coco import CocoDataset

    if path is None:
        raise UserError("no dataset given; pass --data DIR")
    return CocoDataset(path, load_depth=(task == "depth"))


def finetune(task: str, cfg: dict, run_dir, *, resume: bool = False, progress: bool = True, dataset=None) -> dict:
    """Train ``task`` with ``cfg`` into ``run_dir`` (config saved first); returns :func:`alp.downstream.loop.fit`'s summary.

    The data's boxes are checked first (``CocoDataset.check_boxes``; the rest of ``alp check``'s
    checks run as each image is read). A fresh run that fails before its first checkpoint (an
    init file that does not fit, a bad image) removes what it wrote in ``run_dir``, so the
    corrected command starts cleanly."""
    from alp.data.coco import CocoDataset
    from alp.downstream.depth import finetune_depth
    from alp.downstream.detection import finetune_detection

    from alp.downstream.device import set_threads
    from alp.downstream.loader import base_dataset

    cfg = typed(cfg)
    set_threads(cfg.torch_threads)
    run_dir = Path(run_dir)
    dataset = dataset if dataset is not None else open_dataset(cfg.data, task)
    if task == "detect" and isinstance(base_dataset(dataset), CocoDataset):  # depth does not read the boxes
        base_dataset(dataset).check_boxes()
    before = set(os.listdir(run_dir)) if run_dir.is_dir() else None
    fn = finetune_detection if task == "detect" else finetune_depth
    try:
        save_config(cfg, run_dir / "config.yaml")
        return fn(cfg, run_dir, dataset, resume=resume, progress=progress)
    except BaseException:
        if not resume and not (run_dir / "checkpoints" / "last.pt").exists():
            _remove_new(run_dir, before)
        raise


def _remove_new(run_dir: Path, before: set[str] | None) -> None:
    """Remove what a failed start wrote: ``run_dir`` itself if it did not exist (``before`` is
    None), else the entries that were not in it before."""
    import shutil

    if before is None:
        shutil.rmtree(run_dir, ignore_errors=True)
        return
    for name in set(os.listdir(run_dir)) - before if run_dir.is_dir() else ():
        p = run_dir / name
        shutil.rmtree(p, ignore_errors=True) if p.is_dir() and not p.is_symlink() else p.unlink(missing_ok=True)


def resolve_model_path(model: str | os.PathLike) -> Path:
    p = Path(model)
    if p.is_dir():
        p = p / "model.pt"
    if not p.is_file():
        raise UserError(f"model {model} not found (expected a run dir with model.pt, or a .pt file)")
    return p


def load_trained(model: str | os.PathLike, device: str | torch.device = "cpu"):
    """A fine-tuned model file (``model.pt`` or ``checkpoints/last.pt``) or run dir ->
    ``(task, model in eval mode, its typed config, path)``."""
    from alp.downstream.depth import depth_model_from_config
    from alp.downstream.detection import maskrcnn_from_config
    from alp.models.load import load_body_state_dict, torch_load

    path = resolve_model_path(model)
    ck = torch_load(path, "model file")
    state = ck.get("state_dict", ck.get("model")) if isinstance(ck, dict) else None
    cfg = ck.get("config") if isinstance(ck, dict) else None
    if not isinstance(state, dict) or not isinstance(cfg, dict) or cfg.get("task") not in TASKS:
        raise UserError(f"{path} is not a fine-tuned alp model (no state_dict/config/task); "
                        "an `alp pretrain` repr.pt goes to `alp finetune --init` instead")
    task, cfg = cfg["task"], typed(cfg)
    net = maskrcnn_from_config(cfg, load_init=False) if task == "detect" else depth_model_from_config(cfg, False)
    load_body_state_dict(net, state, what=f"model {path}")
    return task, net.to(device).eval(), cfg, path


def _clean(obj):
    """JSON-safe copy: NaN/inf -> None, tensors -> numbers."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, torch.Tensor):
        return _clean(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def check_writable(path: str | os.PathLike, what: str) -> None:
    """Raise a one-line UserError unless the file ``path`` could be written (creates nothing)."""
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{what} {path} is a directory; give a file name such as {path / 'eval.json'}")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise UserError(f"{what} {path}: cannot write there ({parent} is not a writable directory)")
    if path.exists() and not os.access(path, os.W_OK):
        raise UserError(f"{what} {path}: the file exists and is not writable")


def write_json_atomic(obj, path) -> Path:
    """An evaluation record as JSON (NaN/inf as null), written atomically."""
    return atomic_write_json(path, _clean(obj), indent=1, allow_nan=False, mkdir=True)


def evaluate_model(model, data, *, split: str | None = None, device: str = "auto", batch_size: int | None = None,
                   backend: str | None = None, threads: int | None = None, progress: bool = False) -> dict:
    """Evaluate a fine-tuned model on a dataset dir; returns the result record written by ``alp evaluate``."""
    from alp.downstream.depth import evaluate_depth
    from alp.downstream.detection import evaluate_detection
    from alp.downstream.device import resolve_device, set_threads
    from alp.provenance import code_version

    dev = resolve_device(device)
    task, net, cfg, path = load_trained(model, dev)
    set_threads(cfg.torch_threads if threads is None else threads)  # default: as the model trained
    ds = open_dataset(data, task)
    ec = cfg.eval
    bs = int(batch_size or ec.batch_size)
    if task == "detect":
        metrics = evaluate_detection(net, ds, dev, batch_size=bs, backend=backend or ec.backend, progress=progress)
    else:
        metrics = evaluate_depth(net, ds, dev, image_size=cfg.image_size, batch_size=bs, progress=progress)
    if metrics["n_images"] != len(ds):  # evaluate_* raise already; a second guard costs nothing
        raise RuntimeError(f"evaluated {metrics['n_images']} of {len(ds)} images")
    return {
        "task": task, "split": split, "model": str(path.resolve()), "data": str(Path(data).resolve()),
        "n_images": metrics["n_images"], "metrics": metrics, "device": str(dev),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "code_version": code_version(), "config": cfg.to_dict(),
    }


def summary_line(record: dict) -> str:
    m = record["metrics"]
    if record["task"] == "detect":
        def f(v):
            return "absent" if v is None else f"{v:.1f}"
        per = ", ".join(f"{k} {f(v)}" for k, v in m["box_ap50_per_category"].items())
        return (f"box AP50 {f(m['box_ap50'])}, mask AP50 {f(m['mask_ap50'])} on {m['n_images']} images "
                f"({m['seconds_per_1000_images']:.1f} s/1000 images); box AP50 per category: {per}")
    return (f"depth RMSE {m['rmse']:.3f} m (predicting the training mean: {m['rmse_mean_baseline']:.3f} m) "
            f"on {m['n_images']} images ({m['seconds_per_1000_images']:.1f} s/1000 images)")


def benchmark_finetune(task: str, cfg: dict, dataset, *, steps: int = 30, warmup: int = 3) -> dict:
    """Training throughput of :func:`finetune`'s loop vs the bare model step on one fixed batch.

    ``bare``: forward + backward + SGD/AdamW step of the same model on one pre-loaded batch
    (the first ``batch_size`` images that hold objects), nothing else; ``loop``: ``steps`` steps
    of the real loop (data loader reading and decoding the files, flips, logging) over those
    same images, so both see the same content. Images per second, on the config's device and threads.
    """
    import tempfile
    import time

    from alp.downstream.depth import depth_model_from_config, depth_train_loss
    from alp.data.transforms import collate
    from alp.downstream.detection import maskrcnn_from_config
    from alp.downstream.device import resolve_device, set_threads

    set_threads(cfg.get("torch_threads", 0))
    dev = resolve_device(cfg["device"])
    from torch.utils.data import Subset

    bs = cfg["train"]["batch_size"]
    with_objects = [i for i in range(len(dataset)) if len(dataset[i][1]["labels"])][:bs] or list(range(bs))
    idx = [with_objects[i % len(with_objects)] for i in range(bs)]
    batch = collate([dataset[i] for i in idx])
    torch.manual_seed(0)
    if task == "detect":
        model = maskrcnn_from_config({**cfg, "init": "scratch"}).to(dev).train()
        opt = torch.optim.SGD(model.parameters(), lr=1e-4, momentum=0.9)
        images, targets = batch[0], batch[1]
        from alp.downstream.detection import prepare_batch

        images, targets = prepare_batch((images, targets), dev)

        def bare_step():
            loss = sum(model(images, targets).values())
            opt.zero_grad()
            loss.backward()
            opt.step()
    else:
        model = depth_model_from_config({**cfg, "init": "scratch"}).to(dev).train()
        opt = torch.optim.AdamW(model.parameters(), lr=1e-5)

        def bare_step():
            loss = depth_train_loss(model, batch, dev, image_size=cfg.get("image_size"), kind=cfg["train"]["loss"],
                                    flip_prob=0.0)["loss"]
            opt.zero_grad()
            loss.backward()
            opt.step()

    for _ in range(warmup):
        bare_step()
    if dev.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(steps):
        bare_step()
    if dev.type == "cuda":
        torch.cuda.synchronize()
    bare = steps * bs / (time.perf_counter() - t0)
    with tempfile.TemporaryDirectory() as tmp:
        c = merge(cfg, {"init": "scratch", "train": {"max_steps": steps, "val_fraction": 0, "ckpt_every": 0,
                                                      "warmup_steps": 0}})
        res = finetune(task, c, tmp, dataset=Subset(dataset, idx * (steps + 1)), progress=False)
    return {"task": task, "batch_size": bs, "steps": steps, "bare_images_per_s": bare,
            "loop_images_per_s": res["images_per_s"], "loop_over_bare": res["images_per_s"] / bare,
            "device": str(dev), "torch_threads": torch.get_num_threads()}


# ----------------------------------------------------------------------------- pictures


def show_predictions(model, data, out_png, *, num: int = 4, seed: int = 0, score_threshold: float = 0.5,
                     device: str = "auto") -> Path:
    """Render ``num`` images of ``data``: truth vs prediction (masks and boxes, or depth) side by side."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from alp.downstream.depth import predict_depth
    from alp.downstream.detection import predict
    from alp.downstream.device import resolve_device
    from alp.eval.show import depth_panel, overlay_instances

    dev = resolve_device(device)
    task, net, cfg, _ = load_trained(model, dev)
    ds = open_dataset(data, task)
    pool = list(range(len(ds)))
    if task == "detect":  # eval sets are mostly empty views: show images that hold objects where there are some
        pool = [i for i in pool if ds.annotations(i)] or pool
    n = max(1, min(int(num), len(pool)))
    picks = sorted(np.random.default_rng(seed).choice(pool, size=n, replace=False).tolist())
    cols = 2 if task == "detect" else 3
    h, w = ds[picks[0]][0].shape[-2:]
    fig = Figure(figsize=(cols * 3.4, n * (3.4 * h / w + 0.4)), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(n, cols, squeeze=False)
    for row, i in enumerate(picks):
        image, target = ds[i]
        iid = target["image_id"]
        if task == "detect":
            pred = predict(net, [image], dev)[0]
            overlay_instances(axes[row, 0], image, target["boxes"], target["labels"], target["masks"],
                              title=f"#{iid} truth ({len(target['labels'])})")
            keep = pred["scores"] >= score_threshold
            overlay_instances(axes[row, 1], image, pred["boxes"][keep], pred["labels"][keep], pred["masks"][keep],
                              scores=pred["scores"][keep], title=f"prediction (score >= {score_threshold})")
        else:
            pred = predict_depth(net, [image], dev, cfg.get("image_size"))[0]
            gt = target["depth"]
            valid = gt > 0
            vmax = float(torch.quantile(gt[valid], 0.99)) if bool(valid.any()) else None
            overlay_instances(axes[row, 0], image, title=f"#{iid}")
            depth_panel(axes[row, 1], gt, vmax=vmax, title="true depth (m)")
            rmse = float(((pred - gt)[valid] ** 2).mean().sqrt()) if bool(valid.any()) else float("nan")
            depth_panel(axes[row, 2], pred, vmax=vmax, title=f"predicted (RMSE {rmse:.2f} m)")
    fig.tight_layout()
    out_png = Path(out_png)
    with atomic_path(out_png, mkdir=True) as tmp:
        fig.savefig(tmp, format="png")
    return out_png
