"""Shared Stage-2 machinery: backbone initialisation, checkpoints, schedules, the training loop.

The loop is iteration based (the paper trains Mask R-CNN ~120k steps), shaped like
torchvision's ``references/detection``: a task gives ``loss_fn(model, batch) -> {"loss":
..., **parts}`` and ``validate_fn(model) -> {score_key: ..., ...}``; :func:`fit` does the
optimisation, AMP (CUDA only), logging, atomic checkpoints, resuming, picking the best
model by validation score and stopping on a non-finite loss.
"""
from __future__ import annotations

import math
import os
import time
import warnings
from pathlib import Path
from typing import Callable, Iterator

import torch
import torch.nn as nn
from torch.utils.data import DataLoader, Dataset, Subset

from alp.errors import UserError
from alp.fileio import atomic_torch_save
from alp.models.load import load_body_state_dict, torch_load, unwrap_state_dict  # noqa: F401  (their home is alp.models)
from alp.models.precision import autocast_device
from alp.provenance import code_version  # noqa: F401  (re-exported: results record it)

# ----------------------------------------------------------------------------- init


def imagenet_state_dict(arch: str, width: float, init_file: str | None) -> dict[str, torch.Tensor]:
    """torchvision's ImageNet weights for ``arch`` (downloaded or cached), or ``init_file``."""
    if init_file:
        return unwrap_state_dict(torch_load(init_file, "init_file"))[0]
    if width != 1.0:
        raise UserError(f"ImageNet weights exist only for width 1.0, not width {width}")
    import torchvision

    try:
        weights = torchvision.models.get_model_weights(arch).IMAGENET1K_V1
    except (ValueError, AttributeError):
        raise UserError(f"torchvision has no ImageNet weights for {arch!r}") from None
    try:
        sd = torch.hub.load_state_dict_from_url(weights.url, progress=False, map_location="cpu")
    except Exception as e:  # noqa: BLE001 - no network, blocked host...
        raise UserError(f"could not download ImageNet weights for {arch} from {weights.url} "
                        f"({type(e).__name__}); fetch the file elsewhere and pass init_file=PATH") from None
    return unwrap_state_dict(sd)[0]


def init_state_dict(init: str, arch: str, width: float, init_file: str | None = None) -> dict | None:
    """``init`` = scratch | imagenet | PATH (an ``alp pretrain`` ``repr.pt`` or a compatible state dict).

    Returns the state dict for the backbone body, or None for scratch.
    """
    if init == "scratch":
        return None
    if init == "imagenet":
        return imagenet_state_dict(arch, width, init_file)
    if not Path(init).exists():
        raise UserError(f"--init {init!r} is neither scratch, imagenet nor an existing file")
    sd, meta = unwrap_state_dict(torch_load(init, "init checkpoint"))
    for key, want in (("arch", arch), ("width", width)):
        if key in meta and meta[key] is not None and meta[key] != want:
            raise UserError(f"{init} holds a {key}={meta[key]!r} backbone but the config says {key}={want!r}; "
                            f"pass model.{key}={meta[key]}")
    return sd


# What shapes the weights; the input pool is the downstream model's choice, kept from its config.
BACKBONE_META_KEYS = ("arch", "width", "norm")


def adopt_init_backbone(cfg: dict, explicit: set[str] = frozenset()) -> list[str]:
    """Take ``model.arch/width/norm`` from an init file's metadata (``alp pretrain``'s
    repr.pt records them), except keys the user set explicitly (``explicit``, e.g. ``{"width"}``),
    which stay and are checked strictly at load. Edits ``cfg`` in place; returns notes on what changed."""
    init = str(cfg.get("init"))
    if init in ("scratch", "imagenet") or not Path(init).is_file():
        return []
    _, meta = unwrap_state_dict(torch_load(init, "init checkpoint"))
    notes = []
    for key in BACKBONE_META_KEYS:
        if key in cfg["model"] and key in meta and key not in explicit and meta[key] != cfg["model"][key]:
            notes.append(f"model.{key}={meta[key]} (from {init}; config had {cfg['model'][key]})")
            cfg["model"][key] = meta[key]
    return notes


# ----------------------------------------------------------------------------- data


def split_train_val(dataset: Dataset, val_fraction: float, seed: int = 0, val_max: int | None = None
                    ) -> tuple[Subset, Subset | None]:
    """Hold out a fixed random ``val_fraction`` of the *training* data for model selection."""
    n = len(dataset)
    if n == 0:
        raise UserError("the training dataset has no images")
    n_val = int(round(n * val_fraction)) if val_fraction > 0 else 0
    if val_max:
        n_val = min(n_val, val_max)
    if val_fraction > 0 and n_val == 0:
        n_val = 1
    if n_val >= n:
        raise UserError(f"val_fraction={val_fraction} leaves no training images out of {n}")
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed)).tolist()
    val = Subset(dataset, sorted(perm[:n_val])) if n_val else None
    return Subset(dataset, sorted(perm[n_val:])), val


class _SkipBatches(torch.utils.data.Sampler):
    """A batch sampler without its first ``skip`` batches: where a resumed epoch goes on.
    The indices are drawn as before (the same permutation); only batches are dropped, so
    no image is read for them."""

    def __init__(self, batch_sampler, skip: int):
        self.batch_sampler, self.skip = batch_sampler, int(skip)

    def __iter__(self):
        for n, batch in enumerate(self.batch_sampler):
            if n >= self.skip:
                yield batch

    def __len__(self) -> int:
        return max(0, len(self.batch_sampler) - self.skip)


def infinite_loader(dataset: Dataset, batch_size: int, collate_fn, workers: int, seed: int, start_epoch: int = 0,
                    skip: int = 0) -> Iterator[tuple[int, object]]:
    """Yield ``(epoch, batch)`` forever, reshuffled each epoch with ``seed + epoch``; the first
    ``skip`` batches of ``start_epoch`` are left out (a resume in the middle of an epoch)."""
    from torch.utils.data import BatchSampler, RandomSampler

    epoch = start_epoch
    bs = min(batch_size, len(dataset))
    while True:
        g = torch.Generator().manual_seed(seed + epoch)
        # What DataLoader(shuffle=True, generator=g, drop_last=...) builds, with the skip added;
        # the loader draws its worker seed from g before the sampler's permutation, as it would.
        batches = BatchSampler(RandomSampler(dataset, generator=g), bs, drop_last=len(dataset) >= batch_size)
        loader = DataLoader(dataset, batch_sampler=_SkipBatches(batches, skip if epoch == start_epoch else 0),
                            generator=g, num_workers=workers, collate_fn=collate_fn, persistent_workers=False)
        for batch in loader:
            yield epoch, batch
        epoch += 1


def base_dataset(ds: Dataset) -> Dataset:
    while isinstance(ds, Subset):
        ds = ds.dataset
    return ds


# ----------------------------------------------------------------------------- optimisation


def lr_lambda(step: int, *, max_steps: int, warmup_steps: int, warmup_factor: float, schedule: str,
              milestones: list[float] = (), gamma: float = 0.1, min_factor: float = 0.0) -> float:
    """Multiplier of the base lr at ``step``: linear warm-up, then cosine or step decay.

    ``milestones`` are fractions of ``max_steps`` (detectron2's 3x: [0.67, 0.89]).
    """
    if warmup_steps > 0 and step < warmup_steps:
        warm = warmup_factor + (1 - warmup_factor) * step / warmup_steps
    else:
        warm = 1.0
    if schedule == "cosine":
        t = min(1.0, step / max(1, max_steps))
        decay = min_factor + (1 - min_factor) * 0.5 * (1 + math.cos(math.pi * t))
    elif schedule == "step":
        decay = gamma ** sum(step >= m * max_steps for m in milestones)
    elif schedule == "constant":
        decay = 1.0
    else:
        raise UserError(f"unknown lr schedule {schedule!r}; valid: cosine, step, constant")
    return warm * decay


def build_scheduler(optimizer: torch.optim.Optimizer, tcfg: dict) -> torch.optim.lr_scheduler.LambdaLR:
    kw = dict(max_steps=int(tcfg["max_steps"]), warmup_steps=int(tcfg["warmup_steps"]),
              warmup_factor=float(tcfg["warmup_factor"]), schedule=tcfg["schedule"],
              milestones=list(tcfg.get("milestones") or []), gamma=float(tcfg.get("gamma", 0.1)))
    lr_lambda(0, **kw)  # validate the schedule name now, not at step 1
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_lambda(s, **kw))


def set_threads(n: int) -> None:
    """Use ``n`` torch CPU threads (0 = leave torch's default)."""
    if int(n) > 0:
        torch.set_num_threads(int(n))


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise UserError(f"device={name} asked but CUDA is not available; use device=cpu or auto")
    return torch.device(name)


# ----------------------------------------------------------------------------- files


class TrainingDiverged(UserError):
    """A non-finite loss stopped training; the last good checkpoint is kept."""


# ----------------------------------------------------------------------------- loop


def fit_options(tc: dict, train, collate: Callable) -> dict:
    """``fit``'s keyword arguments that come straight from a config's ``train`` section."""
    return {"batches": lambda epoch, skip=0: infinite_loader(train, int(tc["batch_size"]), collate,
                                                             int(tc["workers"]), int(tc["seed"]), epoch, skip),
            "max_steps": int(tc["max_steps"]), "val_every": int(tc["val_every"]),
            "ckpt_every": int(tc["ckpt_every"]), "log_every": int(tc["log_every"]), "amp": bool(tc["amp"]),
            "bf16": bool(tc["bf16"]), "clip_grad": float(tc["clip_grad"])}


# Longer than 80 lines on purpose: everything an exact resume must capture (step, epoch and
# batch position, RNG, best score, last good step) lives in this one scope, shared by its
# three closures (checkpoint, model, validation), instead of a state object passed around.
def fit(model: nn.Module, optimizer: torch.optim.Optimizer, scheduler, loss_fn: Callable, batches: Callable,
        *, run_dir: str | os.PathLike, config: dict, max_steps: int, device: torch.device,
        validate_fn: Callable[[nn.Module], dict] | None = None, score_key: str = "score",
        val_every: int = 0, ckpt_every: int = 0, log_every: int = 20, amp: bool = True, bf16: bool = False,
        clip_grad: float = 0.0, resume: bool = False, progress: bool = True, task: str = "") -> dict:
    """Train ``model`` for ``max_steps`` optimizer steps and write the run's files.

    ``batches(start_epoch, skip)`` yields ``(epoch, batch)``, without the first ``skip`` batches of
    ``start_epoch``; ``loss_fn(model, batch)`` returns a dict
    with ``"loss"`` (a scalar tensor) and parts to log, plus ``"n_images"`` (int) for throughput.
    Files in ``run_dir``: ``checkpoints/last.pt`` (model, optimizer, scheduler, scaler, step,
    epoch, batches used in that epoch, torch RNG states, best, config; so a resume goes on
    exactly, mid-epoch included; every ``ckpt_every`` steps and at the end), ``model.pt`` (the weights with
    the best ``validate_fn(model)[score_key]``; the last weights without validation), ``tb/``.
    Returns ``{"step", "best", "seconds", "images_per_s", "val_seconds"}``; ``seconds`` and
    ``images_per_s`` count training steps only (validation excluded), for this session.
    """
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    run_dir = Path(run_dir)
    ckpt_path = run_dir / "checkpoints" / "last.pt"
    model_path = run_dir / "model.pt"
    use_amp = bool(amp) and device.type == "cuda"
    # bf16 on a CPU: autocast's bf16 needs no loss scaling (bf16 keeps fp32's exponent range)
    cpu_bf16 = not use_amp and device.type == "cpu" and autocast_device(device, bool(bf16)) == "cpu"
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    step, epoch, best = 0, 0, {"score": -math.inf, "step": None, "metrics": None}
    used = 0  # batches of `epoch` used so far
    model.to(device)  # before loading optimizer state, which follows its parameters' device
    if resume:
        ck = torch_load(ckpt_path, "checkpoint to resume")
        model.load_state_dict(ck["model"])
        optimizer.load_state_dict(ck["optimizer"])
        scheduler.load_state_dict(ck["scheduler"])
        scaler.load_state_dict(ck["scaler"])
        step, best = int(ck["step"]), ck["best"]
        if "epoch_batches" in ck:  # go on in the same epoch, after the batches it used, with its RNG
            epoch, used = int(ck["epoch"]), int(ck["epoch_batches"])
            torch.set_rng_state(ck["rng"]["torch"])
            if ck["rng"]["cuda"] and torch.cuda.is_available():
                torch.cuda.set_rng_state_all(ck["rng"]["cuda"])
        else:  # a checkpoint from before positions were saved: the next epoch
            epoch = int(ck["epoch"]) + 1
        if step >= max_steps:
            warnings.warn(f"checkpoint is at step {step} >= max_steps {max_steps}; nothing to train")

    def save_checkpoint():
        atomic_torch_save({"model": model.state_dict(), "optimizer": optimizer.state_dict(),
                           "scheduler": scheduler.state_dict(), "scaler": scaler.state_dict(),
                           "step": step, "epoch": epoch, "epoch_batches": used, "best": best, "config": config,
                           "rng": {"torch": torch.get_rng_state(),
                                   "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else []}},
                          ckpt_path)

    def save_model(metrics):
        atomic_torch_save({"task": task, "state_dict": model.state_dict(), "config": config, "step": step,
                           "val": metrics, "code_version": code_version()}, model_path)

    def run_validation():
        nonlocal best, val_seconds
        t_val = time.perf_counter()
        model.eval()
        metrics = validate_fn(model)
        model.train()
        score = metrics.get(score_key)
        for k, v in metrics.items():
            if isinstance(v, (int, float)) and v is not None and math.isfinite(v):
                writer.add_scalar(f"val/{k}", v, step)
        if score is not None and math.isfinite(score) and score > best["score"]:
            best = {"score": float(score), "step": step, "metrics": metrics}
            save_model(metrics)
        val_seconds += time.perf_counter() - t_val
        return metrics

    writer = SummaryWriter(str(run_dir / "tb"))
    model.train()
    bar = tqdm(total=max_steps, initial=step, disable=not progress, desc=f"finetune {task}", dynamic_ncols=True)
    t0, n_images, last_good, val_seconds = time.perf_counter(), 0, (step if resume else None), 0.0
    it = batches(epoch, used) if used else batches(epoch)
    try:
        while step < max_steps:
            e, batch = next(it)
            used = used + 1 if e == epoch else 1
            epoch = e
            with torch.autocast(device_type=device.type, enabled=use_amp or cpu_bf16,
                                dtype=torch.bfloat16 if cpu_bf16 else None):
                out = loss_fn(model, batch)
            loss = out["loss"]
            if not torch.isfinite(loss):
                parts = ", ".join(f"{k}={float(v.detach()):.4g}" for k, v in out.items() if isinstance(v, torch.Tensor))
                where = f"{ckpt_path} (step {last_good})" if last_good is not None else "none written yet"
                raise TrainingDiverged(f"non-finite loss at step {step + 1} ({parts}); training stopped; "
                                       f"last good checkpoint: {where}; try a lower lr or a longer warm-up")
            optimizer.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            if clip_grad > 0:
                scaler.unscale_(optimizer)
                nn.utils.clip_grad_norm_(model.parameters(), clip_grad)
            scaler.step(optimizer)
            scaler.update()
            scheduler.step()
            step += 1
            n_images += int(out.get("n_images", 0))
            bar.update(1)
            if step % max(1, log_every) == 0 or step == max_steps:
                for k, v in out.items():
                    if isinstance(v, torch.Tensor) and v.numel() == 1:
                        writer.add_scalar(f"train/{k}", float(v.detach()), step)
                writer.add_scalar("train/lr", optimizer.param_groups[0]["lr"], step)
                writer.add_scalar("train/images_per_s",
                                  n_images / max(1e-9, time.perf_counter() - t0 - val_seconds), step)
                bar.set_postfix(loss=f"{float(loss.detach()):.3f}", lr=f"{optimizer.param_groups[0]['lr']:.2g}")
            if validate_fn is not None and val_every and step % val_every == 0 and step != max_steps:
                run_validation()
            if ckpt_every and step % ckpt_every == 0:
                save_checkpoint()
                last_good = step
        seconds = time.perf_counter() - t0 - val_seconds  # training only: validation time left out
        if validate_fn is not None and best["step"] != step:
            run_validation()
        if validate_fn is None or best["step"] is None:
            save_model(None)  # no validation (or it never scored): keep the last weights
        save_checkpoint()
    finally:
        bar.close()
        writer.close()
    return {"step": step, "best": best, "seconds": seconds, "images_per_s": n_images / max(1e-9, seconds),
            "val_seconds": val_seconds}
