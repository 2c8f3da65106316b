"""Label collection during pretraining: a random subset of rollout frames, spread over training.

The frames are saved with their labels (depth, instance masks, objects) as a COCO
dataset (``CocoWriter``) in the run dir; the collector's counts are checkpointed with
the trainer, so a resumed run collects exactly what an uninterrupted one would.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from alp.data.coco import CocoWriter
from alp.errors import UserError


def label_frames(obs: dict, infos: dict) -> list[dict]:
    """One dict per env of a vector step: its frame with labels, scene, pose and ids."""
    if "depth" not in infos:
        raise UserError("label collection needs env.labels=true (or collect.enabled=false)")
    rgb = obs["rgb"]
    return [{"rgb": np.array(rgb[i]), "depth": np.array(infos["depth"][i]),
             "instances": np.array(infos["instances"][i]), "objects": list(infos["objects"][i]),
             "scene": str(infos["scene"][i]), "pose": np.array(infos["pose"][i]),
             "episode_id": infos["episode_id"][i], "step": infos["step"][i]} for i in range(len(rgb))]


class Collector:
    """Saves a random subset of rollout frames with labels, spread evenly over training.

    After collection event e (of E), each scene's quota is ``images_per_scene*(e+1)/E``;
    a scene missing from a rollout catches up at its next event.

    ``min_instances`` (``collect.min_instances``) keeps only frames whose view holds at
    least that many labelled instances, the rule the evaluation views use
    (``collect_eval.min_instances``). 0, the default, is the paper's uniform subset of
    the frames; the smoke scale sets 1, so that its few images all hold an object and its
    fine-tunes have something to learn whatever the trajectory.
    """

    def __init__(self, out_dir: Path, scenes: list[str], images_per_scene: int, events: int,
                 num_updates: int, rng: np.random.Generator, resume: bool, info: dict, min_instances: int = 0):
        self.scenes = scenes
        self.min_instances = min_instances
        self.images_per_scene = images_per_scene
        self.events = max(1, min(events, num_updates))
        self.every = max(1, num_updates // self.events)
        self.rng = rng
        self.counts = {s: 0 for s in scenes}
        self.writer = CocoWriter(out_dir, info=info, expected_images=images_per_scene * len(scenes),
                                 resume=resume and out_dir.exists())

    def is_event(self, update: int) -> bool:
        """Whether update ``update`` (0-based) collects."""
        return update % self.every == 0 and update // self.every < self.events

    def collect(self, update: int, frames: list[dict]) -> int:
        """Save the picks of ``frames`` (from :func:`label_frames`) that the quotas allow; returns how many."""
        e = update // self.every
        target = math.ceil(self.images_per_scene * (e + 1) / self.events)
        by_scene: dict[str, list[dict]] = {}
        for f in frames:
            if len(f["objects"]) >= self.min_instances:
                by_scene.setdefault(f["scene"], []).append(f)
        added = 0
        for scene in self.scenes:
            want = min(target, self.images_per_scene) - self.counts[scene]
            avail = by_scene.get(scene, [])
            if want <= 0 or not avail:
                continue
            pick = self.rng.choice(len(avail), size=min(want, len(avail)), replace=False)
            for j in sorted(pick.tolist()):
                f = avail[j]
                self.writer.add(f["rgb"], f["depth"], f["instances"], f["objects"],
                                {"scene": scene, "pose": [float(v) for v in f["pose"]], "seed": None,
                                 "update": update, "episode_id": int(f["episode_id"]), "step": int(f["step"])})
                self.counts[scene] += 1
                added += 1
        return added

    def state_dict(self) -> dict:
        return {"counts": dict(self.counts), "num_written": self.writer.num_written}

    def load_state_dict(self, d: dict) -> None:
        """Continue from a checkpoint: the dataset is cut back to what the checkpoint had
        counted (a crash between a collection and its checkpoint, or a restored older
        checkpoint, left later images, which the resumed run collects again)."""
        self.counts = dict(d["counts"])
        held, due = self.writer.num_written, int(d["num_written"])
        if held < due:
            raise UserError(f"--resume: the dataset {self.writer.out_dir} holds {held} images, fewer than the "
                            f"{due} the checkpoint counted; it was changed since, so the run cannot continue it")
        dropped = self.writer.truncate(due)
        if dropped:
            print(f"alp pretrain: dropped {dropped} dataset images written after the checkpoint "
                  f"(they are collected again)", flush=True)
