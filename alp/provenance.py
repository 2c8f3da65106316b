"""Which code produced a result: the package version and the git commit of its checkout."""
from __future__ import annotations

import subprocess
from pathlib import Path

import alp

# What each kind of `alp reproduce` node computes, as a number: bump a kind's version in the
# same commit as any change that alters its results (numbers, datasets, models). A refactor
# that keeps results identical (seeded smoke runs give the same losses and tensors) keeps
# the number, so finished grid nodes stay valid across sessions while the code is reshaped.
# The source hash of the packages a node runs is still recorded with its result.
RESULT_VERSIONS = {"eval": 1, "pretrain": 1, "policy": 1, "finetune": 1, "evaluate": 1}


def code_version() -> dict:
    """``{"alp": version, "git_commit": sha or None, "git_dirty": bool or None}``.

    ``git_dirty`` is whether tracked files differ from the commit (untracked run outputs
    do not count); both git fields are None outside a git checkout.
    """
    out = {"alp": alp.__version__, "git_commit": None, "git_dirty": None}
    root = Path(alp.__file__).resolve().parent.parent
    try:
        out["git_commit"] = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                                           text=True, timeout=10, check=True).stdout.strip() or None
        status = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, timeout=10, check=True).stdout
        out["git_dirty"] = bool(status.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    return out
