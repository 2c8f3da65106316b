"""Collect an evaluation set: random reachable poses per scene, with labels.

Pose ``i`` of scene ``s`` comes from ``numpy.random.default_rng([seed, s, i])``: the first
pose drawn from it whose view holds at least ``min_instances`` labelled instances (up to
``max_draws`` draws; the last one is kept if none does). Doom levels are large and sparse
(most random views of them show no labelled thing, unlike the paper's furnished houses),
so an evaluation set of uniform views would score detection mostly on empty frames;
``min_instances=0`` gives uniform views. Every image is rendered from a fresh episode (``new_episode`` resets the tic counter, so
animated sprites are in the same frame), so an image depends on nothing but
(seed, scene, i): a resumed collection writes exactly the images an uninterrupted one
would.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from alp.data.coco import CocoWriter
from alp.envs.doom_env import make_env
from alp.envs.geometry import load_geometry
from alp.envs.scenes import resolve_scenes


def eval_poses(scene: str, scene_index: int, n: int, seed: int) -> list[tuple[float, float, float]]:
    geo = load_geometry(scene)
    return [geo.sample_pose(np.random.default_rng([seed, scene_index, i])) for i in range(n)]


def collect_eval(env_cfg: dict, scenes: str | list[str], images_per_scene: int, out: str | Path, seed: int,
                 resume: bool = False, info: dict | None = None, progress: bool = True, min_instances: int = 0,
                 max_draws: int = 50) -> Path:
    """Write a COCO dataset of ``images_per_scene`` random-pose frames for each scene."""
    specs = resolve_scenes(scenes)
    total = len(specs) * images_per_scene
    writer = CocoWriter(out, info=info, expected_images=total, resume=resume)
    done = writer.num_written
    env = make_env({**env_cfg, "labels": True})
    try:
        with tqdm(total=total, initial=done, desc=f"collect {Path(out).name}", disable=not progress,
                  unit="img") as bar:
            k = 0
            for s, spec in enumerate(specs):
                if k + images_per_scene <= done:
                    k += images_per_scene
                    continue
                geo = load_geometry(spec.name)
                for i in range(images_per_scene):
                    if k < done:
                        k += 1
                        continue
                    rng = np.random.default_rng([seed, s, i])
                    for draw in range(max(1, max_draws)):
                        obs, inf = env.reset(options={"scene": spec.name, "pose": geo.sample_pose(rng),
                                                      "engine_seed": k})
                        if len(inf["objects"]) >= min_instances:
                            break
                    writer.add(obs["rgb"], inf["depth"], inf["instances"], inf["objects"],
                               meta={"scene": spec.name, "pose": [float(v) for v in inf["pose"]],
                                     "seed": [seed, s, i], "draws": draw + 1, "source": "eval"})
                    k += 1
                    bar.update(1)
    finally:
        env.close()
    return writer.close()
