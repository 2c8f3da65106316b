"""Which code produced a result: the package version and the git commit of its checkout."""
from __future__ import annotations

import importlib.metadata
import json
import subprocess
from pathlib import Path

import alp

# What each kind of `alp reproduce` node computes, as a number: bump a kind's version in the
# same commit as any change that alters its results (numbers, datasets, models). A refactor
# that keeps results identical (seeded smoke runs give the same losses and tensors) keeps
# the number, so finished grid nodes stay valid across sessions while the code is reshaped.
# The source hash of the packages a node runs is still recorded with its result.
# evaluate 2: detection records carry per-image bootstrap 95 % intervals of AP50.
# eval, pretrain, policy 2: map geometry is probed with a seeded engine (GEOMETRY_VERSION 7),
# so the solid things an agent bumps into no longer depend on which process probed the map first.
RESULT_VERSIONS = {"eval": 2, "pretrain": 2, "policy": 2, "finetune": 1, "evaluate": 2, "probe": 1}


def code_version() -> dict:
    """``{"alp": version, "package": installed version or None, "source": where, "git_commit": sha
    or None, "git_dirty": bool or None}``.

    ``alp`` is ``alp.__version__``, always. ``package`` is the version of the installed
    distribution (``importlib.metadata``; None when alp is imported from a path without
    installing it). ``source`` is where the running code comes from: ``"checkout"`` (a git work
    tree: ``pip install -e .`` or ``PYTHONPATH``), ``"vcs"`` (``pip install git+URL``: the commit
    is the one pip recorded), ``"package"`` (any other install, e.g. ``pip install .``: no
    commit is known). ``git_dirty`` is whether tracked files differ from the commit (untracked
    run outputs do not count); None where there is no checkout.
    """
    out = {"alp": alp.__version__, "package": None, "source": "package", "git_commit": None, "git_dirty": None}
    url: dict = {}
    try:
        dist = importlib.metadata.distribution("alp")
        out["package"] = dist.version
        url = json.loads(dist.read_text("direct_url.json") or "{}")  # PEP 610, written by pip
    except (importlib.metadata.PackageNotFoundError, ValueError):
        pass
    root = Path(alp.__file__).resolve().parent.parent
    top = _git(root, "rev-parse", "--show-toplevel")
    # Only the checkout alp itself lives in: a venv inside some other repo (or inside this
    # checkout, installed with `pip install .`) is not that repo's code.
    if top and Path(top).resolve() == root:
        out["source"] = "checkout"
        out["git_commit"] = _git(root, "rev-parse", "HEAD") or None
        status = _git(root, "status", "--porcelain", "--untracked-files=no")
        out["git_dirty"] = None if status is None else bool(status.strip())
    elif isinstance(url.get("vcs_info"), dict) and url["vcs_info"].get("commit_id"):
        out["source"] = "vcs"
        out["git_commit"] = url["vcs_info"]["commit_id"]
    return out


def _git(root: Path, *args: str) -> str | None:
    """``git -C root ARGS``'s output, stripped; None if git is missing or fails."""
    try:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10,
                              check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
