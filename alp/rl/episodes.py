"""Episode bookkeeping of a vector env: coverage, trajectories, worker restarts, frame ids.

Fed once per vector step with the step's ``infos`` (``DoomVectorEnv``'s dict of arrays,
SAME_STEP autoreset: an env whose episode ended already shows its next episode's first
frame, and its last pose is in ``final_pose``). It keeps, per env, the running episode's
poses and coverage (``CoverageTracker``: share of reachable floor passed within 2 m),
and collects finished episodes until the trainer logs them.
"""
from __future__ import annotations

import sys

import numpy as np

from alp.eval.maps import CoverageTracker


class EpisodeBook:
    """Per-env episodes of one trainer rank; ``finished`` holds the episodes since the last log."""

    def __init__(self, num_envs: int):
        N = self.num_envs = num_envs
        self.trackers: list[CoverageTracker | None] = [None] * N
        self.poses: list[list[np.ndarray]] = [[] for _ in range(N)]  # per env: [x, y, angle] of each frame
        self.scene: list[str | None] = [None] * N
        self.coverage = [0.0] * N
        self.finished: list[dict] = []  # {coverage, length, scene, env, after_restart}
        self.last_trajectories: list[tuple[str, np.ndarray]] = []  # (scene, poses [L, 3]), the latest ones
        self.worker_restarts = 0
        self.restarted_envs: set[int] = set()
        self.restart_log: list[tuple[int, int]] = []  # (vector step, env) of each worker restart
        self.episode_ids = np.zeros(N, np.int64)  # per env, for the frame store
        self.steps = np.zeros(N, np.int64)

    def track_ids(self, infos: dict, sl: slice = slice(None)) -> None:
        """Remember the episode id and step of envs ``sl`` (the frame store labels frames with them)."""
        self.episode_ids[sl] = infos["episode_id"]
        self.steps[sl] = infos["step"]

    def start(self, infos: dict, which: np.ndarray, offset: int = 0) -> None:
        """Start the episodes of the envs ``offset + j`` for which ``which[j]`` (``infos`` of those envs)."""
        for j in np.nonzero(which)[0]:
            i = offset + int(j)
            scene, pose = infos["scene"][j], infos["pose"][j]
            self.scene[i] = scene
            self.trackers[i] = CoverageTracker(scene)
            self.poses[i] = [np.asarray(pose, dtype=np.float64)]
            self.coverage[i] = self.trackers[i].update(pose)

    def observe(self, infos: dict, dones: np.ndarray, offset: int, step_index: int, update: int,
                replaying: bool = False) -> None:
        """Bookkeeping after vector step ``step_index`` (of update ``update``) for the envs
        ``offset .. offset + len(dones) - 1``, whose ``infos`` these are. A replay (resume)
        does not count the worker restarts again: the checkpoint already did."""
        restarted = infos["worker_restarted"]
        for j in range(len(dones)):
            i = offset + j
            if restarted[j] and not replaying:
                # A dead ViZDoom worker was replaced (DoomVectorEnv._restart): its episode was
                # cut short and it went on with its next one. Logged so that a resume can
                # kill the worker at the same step and replay the run exactly.
                self.worker_restarts += 1
                self.restarted_envs.add(i)
                self.restart_log.append((step_index, i))
                print(f"alp pretrain: env worker {i} was restarted at update {update + 1}", file=sys.stderr)
            if dones[j]:
                self._end(i, infos["final_pose"][j])
            else:
                self._add_pose(i, infos["pose"][j])
        if dones.any():
            self.start(infos, dones, offset)

    def _add_pose(self, i: int, pose) -> None:
        self.poses[i].append(np.asarray(pose, dtype=np.float64))
        self.coverage[i] = self.trackers[i].update(pose)

    def _end(self, i: int, final_pose) -> None:
        if np.all(np.isfinite(final_pose)):  # a restarted worker's lost episode has none (NaN)
            self._add_pose(i, final_pose)
        self.finished.append({"coverage": self.coverage[i], "length": len(self.poses[i]), "scene": self.scene[i],
                              "env": i, "after_restart": i in self.restarted_envs})
        self.last_trajectories.append((self.scene[i], np.stack(self.poses[i])))
        self.last_trajectories = self.last_trajectories[-4 * self.num_envs:]

    def pop_finished(self) -> list[dict]:
        out, self.finished = self.finished, []
        return out

    def state_dict(self) -> dict:
        """What a checkpoint keeps (the running episodes are rebuilt by the replay)."""
        return {"last_trajectories": self.last_trajectories,
                "restarts": {"count": self.worker_restarts, "envs": sorted(self.restarted_envs),
                             "log": list(self.restart_log)}}

    def load_state_dict(self, d: dict) -> None:
        self.last_trajectories = d.get("last_trajectories", [])
        self.finished = []
        r = d.get("restarts") or {}
        self.worker_restarts = int(r.get("count", 0))
        self.restarted_envs = set(r.get("envs", []))
        self.restart_log = [tuple(e) for e in r.get("log", [])]
