"""The training loop of a fine-tune, :func:`fit`.

Iteration based (the paper trains Mask R-CNN ~120k steps), shaped like torchvision's
``references/detection``: a task gives ``loss_fn(model, batch) -> {"loss": ..., **parts}`` and
``validate_fn(model) -> {score_key: ..., ...}``; :func:`fit` does the optimisation, AMP (CUDA
only), bf16 on CPUs, logging, atomic checkpoints, resuming, picking the best model by validation
score and stopping on a non-finite loss. The model's weights, the batches and the schedule come
from ``weights``, ``loader`` and ``schedule`` beside it.
"""
from __future__ import annotations

import math
import os
import time
import warnings
from pathlib import Path
from typing import Callable

import torch
import torch.nn as nn

from alp.config import to_dict
from alp.config_schema import TrainCommon
from alp.downstream.loader import infinite_loader
from alp.errors import UserError
from alp.fileio import atomic_torch_save
from alp.models.load import torch_load
from alp.models.precision import autocast_device
from alp.provenance import code_version


class TrainingDiverged(UserError):
    """A non-finite loss stopped training; the last good checkpoint is kept."""


def fit_options(tc: TrainCommon, train, collate: Callable, max_steps: int) -> dict:
    """``fit``'s keyword arguments that come straight from a config's typed ``train`` section
    (alp.config_schema.TrainCommon), and ``max_steps`` (the task's: depth may count epochs)."""
    return {"batches": lambda epoch, skip=0: infinite_loader(train, tc.batch_size, collate, tc.workers, tc.seed,
                                                             epoch, skip),
            "max_steps": max_steps, "val_every": tc.val_every, "ckpt_every": tc.ckpt_every,
            "log_every": tc.log_every, "amp": tc.amp, "bf16": tc.bf16, "clip_grad": tc.clip_grad}


# Longer than 80 lines on purpose: everything an exact resume must capture (step, epoch and
# batch position, RNG, best score, last good step) lives in this one scope, shared by its
# three closures (checkpoint, model, validation), instead of a state object passed around.
def fit(model: nn.Module, optimizer: torch.optim.Optimizer, scheduler, loss_fn: Callable, batches: Callable,
        *, run_dir: str | os.PathLike, config, max_steps: int, device: torch.device,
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
    config = to_dict(config)  # the checkpoints hold plain data, which loads without alp's classes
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
