"""alp leaves nothing in the user's working directory, and records which code ran.

ViZDoom's engine writes its user folder ``./_vizdoom/`` and its settings ``_vizdoom.ini``
relative to its working directory; alp starts its engines in ``$ALP_CACHE/vizdoom``
(``alp.envs.vizdoom_game.engine_home``). Real engines here, in a fresh working directory
and a fresh cache.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import alp
from alp.envs.scenes import resolve_scene

ROOT = Path(alp.__file__).resolve().parent.parent


@pytest.fixture
def fresh_dirs(tmp_path, monkeypatch):
    """(working directory, cache), both empty; the process is in the first."""
    cwd, cache = tmp_path / "work", tmp_path / "cache"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    monkeypatch.setenv("ALP_CACHE", str(cache))
    return cwd, cache


def test_engine_home_exists_before_engines_start_and_is_under_the_cache(fresh_dirs, monkeypatch):
    """Two engines started at once in a directory without ``_vizdoom/`` could both try to create
    it; the loser ended with "Failed to create ./_vizdoom/ directory: File exists" and crashed
    its node (seen in a grid). make_game creates it first, now in the engines' home."""
    from alp.envs import vizdoom_game as vg

    cwd, cache = fresh_dirs
    home = cache / "vizdoom"
    assert vg.engine_home() == home
    made = []
    real_init = vg.vzd.DoomGame.init

    def init_after_check(game):
        made.append((home / vg.ENGINE_HOME).is_dir())  # what the engine's own check will see
        return real_init(game)

    monkeypatch.setattr(vg.vzd.DoomGame, "init", init_after_check)
    game = vg.make_game(resolve_scene("freedoom2:MAP01"), depth=False, labels=False)
    try:
        assert made == [True]
        assert (home / vg.ENGINE_HOME).stat().st_mode & 0o777 == 0o700
        game.new_episode()
        assert game.get_state().screen_buffer.shape == (120, 160, 3)
    finally:
        game.close()
    assert (home / "_vizdoom.ini").is_file()  # the engine wrote its settings there, at close
    assert sorted(os.listdir(cwd)) == []
    vg.ensure_engine_home(home)  # again, with the folder there: no error


def test_envs_leave_nothing_in_the_working_directory(fresh_dirs):
    """A real env and a real vector env (worker processes) run a few steps in an empty
    working directory; nothing of ViZDoom's is there afterwards (before: ``_vizdoom/`` and
    ``_vizdoom.ini``)."""
    from alp.envs.doom_env import make_env
    from alp.envs.vector import DoomVectorEnv

    cwd, cache = fresh_dirs
    env = make_env({"scenes": ["MAP01"], "labels": False})
    try:
        obs, _ = env.reset(seed=0)
        for _ in range(3):
            obs, *_ = env.step(env.action_space.sample())
        assert np.asarray(obs["rgb"]).shape == (120, 160, 3)
    finally:
        env.close()
    venv = DoomVectorEnv({"scenes": ["MAP02"], "labels": False}, num_envs=1, seed=0)
    try:
        venv.reset(seed=0)
        for _ in range(3):
            venv.step(np.zeros((1,), dtype=np.int64))
    finally:
        venv.close()
    assert sorted(os.listdir(cwd)) == []
    assert (cache / "vizdoom" / "_vizdoom").is_dir() and (cache / "vizdoom" / "_vizdoom.ini").is_file()


def test_code_version_of_the_checkout():
    """Run from this git checkout: the commit is the checkout's HEAD."""
    from alp.provenance import code_version

    v = code_version()
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode != 0:
        pytest.skip("not run from a git checkout")
    assert v["alp"] == alp.__version__ and v["source"] == "checkout"
    assert v["git_commit"] == head.stdout.strip() and isinstance(v["git_dirty"], bool)


def test_code_version_of_a_non_editable_install(tmp_path):
    """``pip install .`` (here: into a target folder, from a copy of the sources outside any
    git repo) gives code that knows its package version but no commit; it says so."""
    src, target = tmp_path / "src", tmp_path / "site"
    shutil.copytree(ROOT / "alp", src / "alp", ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    pip = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                          "--target", str(target), str(src)], capture_output=True, text=True, cwd=tmp_path)
    if pip.returncode != 0 and "No module named pip" in pip.stderr:
        pytest.skip("no pip in this environment")
    assert pip.returncode == 0, pip.stderr[-2000:]
    code = "import json, alp, alp.provenance as p; print(json.dumps([alp.__file__, p.code_version()]))"
    env = {**os.environ, "PYTHONPATH": str(target)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, env=env,
                         check=True)
    where, v = json.loads(out.stdout)
    assert Path(where).resolve().is_relative_to(target.resolve())  # the installed copy ran
    assert v == {"alp": alp.__version__, "package": alp.__version__, "source": "package",
                 "git_commit": None, "git_dirty": None}
