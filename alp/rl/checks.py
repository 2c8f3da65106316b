"""Checks of a Stage 1 run before anything starts: config values, run dir, resume.

Everything is checked before anything is created, so a run that cannot start leaves
no run dir behind (and the corrected command is not refused).
"""
from __future__ import annotations

from pathlib import Path

from alp.config import check_config, to_dict
from alp.config_schema import Pretrain
from alp.envs.checks import check_env_config
from alp.errors import UserError
from alp.rl.checkpoint import CHECKPOINT, read_checkpoint

# Keys a resume may change: how the run is shown, how often it saves, how many threads it
# uses and at what priority; nothing that the numbers it computes depend on.
RESUME_MAY_CHANGE = ("log.progress", "log.checkpoint_every", "log.map_every", "log.snapshot_frames", "torch_threads",
                     "learner_threads", "overlap_worker_nice")

def check_pretrain_config(cfg: Pretrain | dict) -> Pretrain:
    """The typed config the run reads. One from ``load_config`` was checked there and is taken as
    it is; a dict (a config built in code) is checked against the schema here (a one-line error
    for a value no run can use), so every value is of its key's type and the trainer re-casts nothing."""
    return cfg if isinstance(cfg, Pretrain) else check_config(cfg)


def config_changes(old: dict, new: dict, may_change=RESUME_MAY_CHANGE) -> list[str]:
    """Dotted keys whose values differ between two configs, as ``key: old -> new``."""
    def flat(d, prefix=""):
        out = {}
        for k, v in d.items():
            out.update(flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
        return out

    a, b = flat(old), flat(new)
    return [f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in sorted(set(a) | set(b))
            if a.get(k) != b.get(k) and k not in may_change]


def check_start(cfg: Pretrain, run_dir: Path, resume: bool, ckpt_path: Path, device) -> dict | None:
    """Check the config, the run dir and (on resume) the checkpoint; create nothing.

    Returns the checkpoint on resume (loaded once, here), else None. ``cfg`` has passed
    :func:`check_pretrain_config`."""
    if resume and not ckpt_path.exists():
        raise UserError(f"--resume: no checkpoint at {ckpt_path}")
    if not resume and (run_dir / CHECKPOINT).exists():
        raise UserError(f"run dir {run_dir} already holds a run; pass --resume or pick another --out")
    if run_dir.exists() and not run_dir.is_dir():
        raise UserError(f"--out {run_dir} is a file; pick a directory")
    check_env_config(cfg.env)
    # the networks' rules (method, core, encoders, representation) are the schema's, checked
    # already; the networks are built once, by the trainer (a failure there removes a new run dir)
    if not resume:
        return None
    ckpt = read_checkpoint(ckpt_path, device)
    # both as the schema fills them, so that a checkpoint saved before a key was written out
    # (issue 31's defaults, the dropped speed.legacy_update) compares by the value it ran with
    old = to_dict(ckpt.get("config") or {})
    try:
        old = check_config(old).model_dump()
    except UserError as e:
        raise UserError(f"--resume: the checkpoint's config no longer loads: {e}") from None
    changed = config_changes(old, cfg.model_dump())
    if changed:
        raise UserError(f"--resume keeps the run's config; these differ from the checkpoint's: "
                        f"{', '.join(changed)} (only {', '.join(RESUME_MAY_CHANGE)} may change)")
    return ckpt
