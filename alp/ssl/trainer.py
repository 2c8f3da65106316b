"""Train a contrastive baseline (``simclr``, ``cpc``) on recorded frames; export ``repr.pt``.

Run by ``alp pretrain --config simclr|cpc data.frames=RUN``. A run dir holds the resolved
``config.yaml``, ``checkpoint.pt`` (weights, Adam, every RNG, the evaluations so far:
a resume continues exactly), ``tb/`` and, at the end, ``repr.pt`` (the backbone in the
same format as every pretraining method's) and ``metrics.json`` (held-out loss and
contrastive accuracy against chance, at the start and after training).
"""
from __future__ import annotations

import json
import os
import random
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import yaml

from alp.config import save_config, typed
from alp.config_schema import SSL
from alp.errors import UserError
from alp.fileio import atomic_torch_save, atomic_write_text
from alp.models.backbone import build_backbone
from alp.rl.checkpoint import CHECKPOINT
from alp.rl.networks import export_representation
from alp.ssl.frames import RecordedFrames, frames_dir
from alp.signals import GracefulStop
from alp.ssl.objectives import CPC, SimCLR

OBJECTIVES = ("simclr", "cpc")


def is_contrastive_config(cfg) -> bool:
    return "ssl" in cfg and "data" in cfg


def build_objective(cfg: SSL) -> nn.Module:
    """The backbone with the objective's heads (``.backbone`` is what repr.pt exports)."""
    b, s = cfg.model.backbone, cfg.ssl
    backbone = build_backbone(b.arch, b.width, b.norm, b.input_pool)
    # objective, init and init_file were checked at load (alp.config_schema.SSLObjective)
    if s.init == "imagenet":
        from alp.downstream.weights import imagenet_state_dict
        from alp.models.load import load_body_state_dict
        load_body_state_dict(backbone.body, imagenet_state_dict(b.arch, b.width, s.init_file), "ssl.init_file")
    if s.objective == "simclr":
        return SimCLR(backbone, s.proj_hidden, s.proj_dim, s.temperature)
    return CPC(backbone, s.proj_hidden, s.proj_dim, s.pred_hidden, s.max_offset, s.temperature, s.normalize,
               s.negatives)


class ContrastiveTrainer:
    """One contrastive run into ``run_dir`` (single process)."""

    def __init__(self, cfg: SSL | dict, run_dir: str | os.PathLike, resume: bool = False,
                 max_steps: int | None = None, log: bool = True):
        cfg = typed(cfg)  # from alp.config.load_config: every value of its type and range
        self.cfg, self.run_dir = cfg, Path(run_dir)
        ckpt = self.run_dir / CHECKPOINT
        if resume and not ckpt.exists():
            raise UserError(f"--resume: no checkpoint at {ckpt}")
        if not resume and ckpt.exists():
            raise UserError(f"run dir {self.run_dir} already holds a run; pass --resume or pick another --out")
        dev = cfg.device
        use_cuda = torch.cuda.is_available() if dev == "auto" else dev.startswith("cuda")
        self.device = torch.device("cuda" if use_cuda else "cpu")
        torch.set_num_threads(cfg.torch_threads)
        o = cfg.optim
        self.batch_size, self.num_steps = o.batch_size, o.steps
        d = cfg.data
        self.data = RecordedFrames(d.frames, d.holdout, d.max_frames, cfg.seed)
        self._check_backbone_matches_run()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        save_config(cfg, self.run_dir / "config.yaml")
        seed = cfg.seed
        random.seed(seed)
        torch.manual_seed(seed)
        self.model = build_objective(cfg).to(self.device)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=o.lr)
        self.rng = np.random.default_rng(seed)
        self.aug = torch.Generator().manual_seed(seed + 1)  # training views (CPU: augment draws on the CPU)
        self.step = 0
        self.max_steps = max_steps
        self.history: list[dict] = []
        self.evals: list[dict] = []
        if resume:
            self._load(ckpt)
        self.tb = None
        if log:
            from torch.utils.tensorboard import SummaryWriter
            self.tb = SummaryWriter(str(self.run_dir / "tb"), purge_step=self.step + 1 if resume else None)
        self.progress = log and cfg.log.progress

    def _check_backbone_matches_run(self) -> None:
        """repr.pt must fit the same downstream models as the recording run's: warn on a mismatch."""
        saved = frames_dir(self.cfg.data.frames).parent / "config.yaml"
        if saved.exists():
            theirs = (yaml.safe_load(saved.read_text()).get("model") or {}).get("backbone")
            ours = self.cfg.model.backbone.to_dict()
            if theirs and any(theirs.get(k) != ours[k] for k in ("arch", "width", "norm")):
                print(f"note: the recording run's backbone is {theirs}, this run's {ours}")

    def _batch(self, batch: dict) -> dict:
        return {k: v.to(self.device) for k, v in batch.items()}

    def train_step(self) -> dict[str, float]:
        self.model.train()
        batch = self._batch(self.model.sample(self.data, self.data.train, self.batch_size, self.rng))
        out = self.model.loss(batch, self.aug)
        if not torch.isfinite(out["loss"]):
            from alp.rl.ppo import NonFiniteLoss
            raise NonFiniteLoss(f"contrastive loss is {out['loss'].item()}")
        self.optimizer.zero_grad(set_to_none=True)
        out["loss"].backward()
        self.optimizer.step()
        self.step += 1
        return {"step": self.step, **{f"train/{k}": float(v.detach()) for k, v in out.items()}}

    @torch.no_grad()
    def evaluate(self, split: str = "heldout") -> dict[str, float]:
        """Mean loss, accuracy and chance over fixed batches of ``split`` (the same every call)."""
        e = self.cfg.eval
        rng = np.random.default_rng(self.cfg.seed + 17)
        gen = torch.Generator().manual_seed(self.cfg.seed + 18)
        pool = self.data.split(split)
        self.model.eval()
        sums: dict[str, float] = {}
        for _ in range(e.batches):
            out = self.model.loss(self._batch(self.model.sample(self.data, pool, e.batch_size, rng)), gen)
            for k, v in out.items():
                sums[k] = sums.get(k, 0.0) + float(v)
        self.model.train()
        return {k: v / e.batches for k, v in sums.items()}

    def _eval_and_log(self) -> dict:
        r = {"step": self.step, **{f"heldout/{k}": v for k, v in self.evaluate().items()}}
        self.evals.append(r)
        if self.tb is not None:
            for k, v in r.items():
                if k != "step":
                    self.tb.add_scalar(k, v, self.step)
        return r

    def train(self) -> int:
        """Run to ``optim.steps`` (or ``max_steps`` more, or a signal). Returns an exit code."""
        stop_at = self.num_steps if self.max_steps is None else min(self.num_steps, self.step + self.max_steps)
        bar = None
        if self.progress:
            from tqdm import tqdm
            bar = tqdm(total=self.num_steps, initial=self.step, desc=f"pretrain {self.cfg.name}",
                       unit="step", dynamic_ncols=True)
        every, ck = self.cfg.eval.every, self.cfg.log.checkpoint_every
        with GracefulStop("step") as stop:
            try:
                if not self.evals:
                    self._eval_and_log()  # step 0: the initial network
                while self.step < stop_at:
                    m = self.train_step()
                    self.history.append(m)
                    if self.tb is not None and self.step % self.cfg.log.interval == 0:
                        for k, v in m.items():
                            if k != "step":
                                self.tb.add_scalar(k, v, self.step)
                    if every and self.step % every == 0 and self.step < self.num_steps:
                        self._eval_and_log()
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix(loss=f"{m['train/loss']:.3f}", acc=f"{m['train/accuracy']:.2f}")
                    if (ck and self.step % ck == 0) or stop.requested:
                        self.save_checkpoint()
                    if stop.requested:
                        print(f"alp pretrain: stopped by signal at step {self.step}; resume with --resume",
                              flush=True)
                        return 130
                if self.step >= self.num_steps:
                    self._eval_and_log()
                    self.save_checkpoint()
                    self.finish()
                else:
                    self.save_checkpoint()
            finally:
                if bar is not None:
                    bar.close()
        return 0

    def finish(self) -> None:
        from alp.provenance import code_version

        first, last = self.evals[0], self.evals[-1]
        summary = {"method": self.cfg.name, "scale": self.cfg.scale, "steps": self.step,
                   "frames": {"train": len(self.data.train), "heldout": len(self.data.heldout),
                              "episodes": self.data.num_episodes},
                   "heldout_start": first, "heldout_final": last, "evaluations": self.evals}
        export_representation(self.model.backbone, self.cfg, self.run_dir / "repr.pt",
                              {"update": self.step, "frames": int(self.step * self.batch_size),
                               "code_version": code_version(), "heldout": last})
        out = self.run_dir / "metrics.json"
        atomic_write_text(out, json.dumps(summary, indent=1))

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()

    def save_checkpoint(self) -> None:
        atomic_torch_save({"step": self.step, "config": self.cfg.to_dict(), "model": self.model.state_dict(),
                           "optimizer": self.optimizer.state_dict(), "evals": self.evals,
                           "rng": {"numpy_gen": self.rng.bit_generator.state, "aug": self.aug.get_state(),
                                   "torch": torch.get_rng_state(), "python": random.getstate()}},
                          self.run_dir / CHECKPOINT)

    def _load(self, path: Path) -> None:
        ckpt = torch.load(path, map_location=self.device, weights_only=False)
        if "model" not in ckpt or "step" not in ckpt:
            raise UserError(f"{path} is not a contrastive-run checkpoint (was it made by another method?)")
        self.model.load_state_dict(ckpt["model"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.step, self.evals = int(ckpt["step"]), list(ckpt["evals"])
        r = ckpt["rng"]
        self.rng.bit_generator.state = r["numpy_gen"]
        self.aug.set_state(r["aug"])
        torch.set_rng_state(r["torch"])
        random.setstate(r["python"])


def train_contrastive(cfg: SSL | dict, run_dir, resume: bool = False, max_steps: int | None = None,
                      log: bool = True) -> tuple[int, ContrastiveTrainer]:
    trainer = ContrastiveTrainer(cfg, run_dir, resume=resume, max_steps=max_steps, log=log)
    try:
        code = trainer.train()
    finally:
        trainer.close()
    return code, trainer
