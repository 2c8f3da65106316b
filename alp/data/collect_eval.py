"""Collect an evaluation set: random reachable poses per scene, with labels.

Pose ``i`` of scene ``s`` comes from ``numpy.random.default_rng([seed, s, i])``: the first
pose drawn from it whose view holds at least ``min_instances`` labelled instances (up to
``max_draws`` draws; the last one is kept if none does). Doom levels are large and sparse
(most random views of them show no labelled thing, unlike the paper's furnished houses),
so an evaluation set of uniform views would score detection mostly on empty frames;
``min_instances=0`` gives uniform views. Every image is rendered from a fresh episode
(``new_episode`` resets the tic counter, so animated sprites are in the same frame), so an
image depends on nothing but
(seed, scene, i): a resumed collection writes exactly the images an uninterrupted one
would.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
from tqdm import tqdm

from alp.data.coco import CocoWriter, stored_info
from alp.envs.checks import check_env_config
from alp.envs import make_env
from alp.envs.geometry_cache import load_geometry
from alp.envs.scenes import resolve_scenes, scene_label
from alp.errors import UserError


def eval_poses(scene: str, scene_index: int, n: int, seed: int) -> list[tuple[float, float, float]]:
    geo = load_geometry(scene)
    return [geo.sample_pose(np.random.default_rng([seed, scene_index, i])) for i in range(n)]


def collect_eval(env_cfg: dict, scenes: str | list[str], images_per_scene: int, out: str | Path, seed: int,
                 resume: bool = False, info: dict | None = None, progress: bool = True, min_instances: int = 1,
                 max_draws: int = 50, precheck: bool = True) -> Path:
    """Write a COCO dataset of ``images_per_scene`` random-pose frames for each scene.

    Everything is checked before the output dir is created; a resume must use the
    values the partial dataset was collected with (``info["collection"]`` records them).
    ``precheck``: a draw with no labelled thing in its field of view
    (``MapGeometry.may_see_a_labelled_thing``) is not rendered, unless it is the last. It would
    have been rejected, so the images are the same; sparse maps render 40 % fewer views.
    """
    specs = resolve_scenes(scenes)
    env_cfg = {**env_cfg, "labels": True}
    check_env_config(env_cfg)
    if int(images_per_scene) < 1:
        raise UserError(f"images per scene {images_per_scene!r}; valid: 1 or more")
    total = len(specs) * images_per_scene
    collection = json.loads(json.dumps({"scenes": [s.name for s in specs], "images_per_scene": int(images_per_scene),
                                        "seed": int(seed), "env": env_cfg, "min_instances": int(min_instances),
                                        "max_draws": int(max_draws)}))
    if resume:
        _check_resume(Path(out), collection)
    created = not Path(out).exists()
    writer = CocoWriter(out, info={**(info or {}), "collection": collection}, expected_images=total, resume=resume)
    done = writer.num_written
    env = make_env(env_cfg)
    try:
        with tqdm(total=total, initial=done, desc=f"collect {Path(out).name} ({scene_label(scenes)})",
                  disable=not progress, unit="img") as bar:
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
                    draws = max(1, max_draws)
                    for draw in range(draws):
                        pose = geo.sample_pose(rng)
                        if (precheck and min_instances > 0 and draw < draws - 1
                                and not geo.may_see_a_labelled_thing(*pose)):
                            continue  # nothing labelled in view: the render would be rejected
                        obs, inf = env.reset(options={"scene": spec.name, "pose": pose, "engine_seed": k})
                        if len(inf["objects"]) >= min_instances:
                            break
                    writer.add(obs["rgb"], inf["depth"], inf["instances"], inf["objects"],
                               meta={"scene": spec.name, "pose": [float(v) for v in inf["pose"]],
                                     "seed": [seed, s, i], "draws": draw + 1, "source": "eval"})
                    k += 1
                    bar.update(1)
    except BaseException:
        if created and writer.num_written == 0:  # it never started (the engine failed): leave nothing
            writer.abandon()
            shutil.rmtree(out, ignore_errors=True)
        raise
    finally:
        env.close()
    return writer.close()


def _check_resume(out: Path, collection: dict) -> None:
    """Refuse to resume a partial dataset with values that would change its images."""
    info = stored_info(out)
    if info is None:
        return  # nothing to resume yet: the collection starts afresh
    old = info.get("collection")
    if old is None:
        raise UserError(f"--resume: {out} does not record what it was collected with (an older alp); "
                        f"collect it again into another --out")
    diff = _differences(old, collection)
    if diff:
        raise UserError(f"--resume: {out} was collected with other values: {'; '.join(diff)}; "
                        f"resume with the same ones or pick another --out")


def _differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k), new.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{k}.")
        elif a != b:
            name = {"images_per_scene": "images per scene"}.get(k, k)
            out.append(f"{prefix}{name} {a!r} there, {b!r} now")
    return out
