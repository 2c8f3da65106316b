"""What a Stage 1 run shows: TensorBoard scalars, a progress bar, episodes.jsonl, trajectory maps.

Scalars are logged at step = frames (comparable across runs with other rollout shapes);
``episodes.jsonl`` gets one line per finished episode, so runs can be paired by env and
scene (``alp.rl.run_files.paired_coverage``); ``maps/`` gets the latest episodes' paths.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from alp.config_schema import Pretrain
from alp.envs.scenes import scene_label
from alp.eval.maps import render_scene_maps


class RunLog:
    """The main rank's logs of a run in ``run_dir``; all calls are no-ops when not ``enabled``."""

    def __init__(self, run_dir: Path, cfg: Pretrain, enabled: bool, resume_frames: int | None = None):
        self.run_dir, self.cfg, self.enabled = Path(run_dir), cfg, enabled
        self.interval = cfg.log.interval  # >= 1: the schema's
        self.map_every = cfg.log.map_every
        self.tb = None
        if enabled:
            # Scalars are logged at step = frames: purge what a killed run wrote after its checkpoint.
            purge = None if resume_frames is None else resume_frames + 1
            self.tb = SummaryWriter(str(self.run_dir / "tb"), purge_step=purge)

    def progress(self, total: int, initial: int) -> tqdm | None:
        """A progress bar over updates (``log.progress``), or None."""
        if not (self.enabled and self.cfg.log.progress):
            return None
        desc = f"pretrain {self.cfg.name} {scene_label(self.cfg.env.scenes)}"
        return tqdm(total=total, initial=initial, desc=desc, unit="upd", dynamic_ncols=True)

    @staticmethod
    def advance(bar: tqdm | None, m: dict) -> None:
        if bar is None:
            return
        bar.update(1)
        post = {"fps": f"{m['perf/fps']:.0f}"}
        if "idm/accuracy" in m:
            post["idm_acc"] = f"{m['idm/accuracy']:.2f}"
        if "episode/coverage" in m:
            post["cov"] = f"{m['episode/coverage']:.2f}"
        bar.set_postfix(post)

    def scalars(self, m: dict, update: int, frames: int, trajectories: list) -> None:
        """After update ``update`` (1-based), at ``frames``: every ``log.interval`` the scalars
        of ``m``, every ``log.map_every`` a map of ``trajectories``."""
        if self.tb is None:
            return
        if update % self.interval == 0:
            for k, v in m.items():
                if k != "update":
                    self.tb.add_scalar(k, v, frames)
        if self.map_every and update % self.map_every == 0:
            draw_trajectories(self.run_dir, self.cfg, trajectories, update)

    def episodes(self, finished: list[dict], update: int, frames: int) -> None:
        if not self.enabled or not finished:
            return
        with open(self.run_dir / "episodes.jsonl", "a") as f:
            for e in finished:
                f.write(json.dumps({**e, "update": update, "frames": frames}) + "\n")

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def draw_trajectories(run_dir: Path, cfg: dict, trajectories: list[tuple[str, np.ndarray]], update: int) -> None:
    """``maps/trajectories_updateNNNNNN.png``: the latest six finished episodes' paths, one panel per scene."""
    if not trajectories:
        return
    by_scene: dict[str, list] = {}
    for scene, poses in trajectories[-6:]:
        by_scene.setdefault(scene, []).append(poses)
    out = Path(run_dir) / "maps" / f"trajectories_update{update:06d}.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    render_scene_maps(by_scene, out, trajectories=True, title=f"{cfg.get('name')} update {update}: latest episodes")
