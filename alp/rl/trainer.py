"""Stage 1: exploration with intrinsic rewards, the representation's training, label collection.

One loop per rank (Algorithm 1 of the paper): collect ``num_steps`` steps from every env
with the policy; relabel them with intrinsic rewards; update the policy with PPO (the
IDM loss is added to each PPO minibatch, so both reach a shared backbone); update the
reward model with its own optimiser; on collection updates, save a random subset of the
rollout's frames with their labels. Checkpoints hold everything needed to continue
exactly, including the actions every env took, which are replayed on resume to bring
the (deterministic) simulator back to the same state.

The trainer wires the parts, each in its own module: ``networks`` (the models),
``learner`` (rewards, GAE, PPO and reward-model updates), ``sampler`` (acting and
rollouts), ``episodes`` (coverage and trajectories), ``collector`` (labelled frames),
``checkpoint`` (save, resume, replay), ``runlog`` (TensorBoard, progress, maps) and
``checks`` (everything checked before a run starts).
"""
from __future__ import annotations

import os
import random
import shutil
import time
from pathlib import Path

import numpy as np
import torch

from alp.config import save_config
from alp.config_schema import Pretrain
from alp.errors import UserError
from alp.data.frame_store import FrameStore
from alp.envs import make_vector_env
from alp.envs.scenes import resolve_scenes
from alp.explore.map_explorer import ExplorerPool
from alp.provenance import code_version
from alp.rl import distributed as ddp
from alp.signals import GracefulStop
from alp.rl.checkpoint import CHECKPOINT, atomic_save, checkpoint_path, first_line, rng_state, set_rng_state  # noqa: F401
from alp.rl.checks import check_pretrain_config, check_start
from alp.rl.collector import Collector
from alp.rl.episodes import EpisodeBook
from alp.rl.learner import Learner
from alp.rl.networks import build_networks, export_representation  # noqa: F401
from alp.rl.overlap import Overlap
from alp.rl.ppo import NonFiniteLoss
from alp.rl.runlog import RunLog, draw_trajectories
from alp.rl.sampler import Actor, Sampler
from alp.rl.storage import RolloutStorage

# CHECKPOINT, atomic_save, build_networks and export_representation are imported from
# here by alp.ssl.trainer and older scripts; they live in checkpoint.py and networks.py.


class Pretrainer:
    """Runs Stage 1 for one method config into ``run_dir``."""

    def __init__(self, cfg: Pretrain | dict, run_dir: str | os.PathLike, resume: bool = False,
                 max_updates: int | None = None, log: bool = True):
        cfg = check_pretrain_config(cfg)  # the typed config (a dict built in code is checked here, once)
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        if cfg.ppo.overlap and int(os.environ.get("WORLD_SIZE", "1")) > 1:
            raise UserError("ppo.overlap=true with DD-PPO (WORLD_SIZE > 1) is not supported; valid: ppo.overlap=false")
        self.dist = ddp.init_from_env(cfg.device)
        self.rank, self.is_main, self.device = self.dist.rank, self.dist.is_main, self.dist.device
        self.log_enabled = log and self.is_main
        torch.set_num_threads(cfg.torch_threads)
        # The env workers sleep during the update, so it may use more cores than acting does.
        self.act_threads = torch.get_num_threads()
        self.learner_threads = cfg.learner_threads or self.act_threads
        self.num_envs = cfg.num_envs
        self.T = cfg.ppo.num_steps
        self.num_updates = max(1, cfg.total_frames // (self.T * self.num_envs * self.dist.world_size))
        self.max_updates = max_updates  # stop early (tests, benchmarks) without changing the schedule
        # map_explorer (issue 11): one occupancy-map explorer per env, on the keys explorer: sets
        explorers = None
        if cfg.method.policy == "map":
            explorers = ExplorerPool(self.num_envs, cfg.explorer.to_dict() if cfg.explorer else None)
        # Everything is checked before anything is created: a run that cannot start
        # leaves no run dir behind (so the corrected command is not refused).
        ckpt_path = checkpoint_path(self.run_dir, self.rank)
        ckpt = check_start(cfg, self.run_dir, resume, ckpt_path, self.device)
        created_dir = not self.run_dir.exists()
        self.envs = None
        try:
            self._build(cfg, ckpt, explorers)
        except BaseException:
            # Close what started (the env workers and their engines) and, for a run that
            # never got going, remove the dir this call created.
            if self.envs is not None:
                self.envs.close()
            if created_dir and not resume and not ckpt_path.exists():
                shutil.rmtree(self.run_dir, ignore_errors=True)
            raise

    def _build(self, cfg: Pretrain, ckpt: dict | None, explorers: ExplorerPool | None) -> None:
        """Create the run: dir, networks, optimisers, envs, collector, logs (and restore ``ckpt``)."""
        resume = ckpt is not None
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if self.is_main and not resume:
            save_config(cfg, self.run_dir / "config.yaml")
        self._build_learning(cfg.seed)
        self.env_seed = cfg.seed + 100003 * self.rank
        overlapped = self.learner is not None and cfg.ppo.overlap
        # With overlap the update thread sets the pace and the envs wait for it (docs/benchmarks.md):
        # the env workers and their engines yield their core to it (overlap_worker_nice; timing only)
        self.envs = make_vector_env(cfg.env, self.num_envs, self.env_seed,
                                    nice=cfg.overlap_worker_nice if overlapped else 0)
        obs_shape = tuple(self.envs.single_observation_space["rgb"].shape)  # (H, W, 3)
        ac = self.nets.actor_critic
        self.storage = RolloutStorage(self.T, self.num_envs, obs_shape, cfg.model.hidden_size,
                                      None if self.learner is None else ac.backbone.features_dim, self.device,
                                      ac.state_layers)
        self.update = 0
        self.frames = 0
        self.episodes = EpisodeBook(self.num_envs)
        # ppo.overlap: the envs are acted by a copy of the policy while the update runs (alp.rl.overlap);
        # methods without a learner have nothing to overlap. The envs then never wait for the update,
        # so it runs on torch_threads, not on the cores that learner_threads lends it while they wait
        # (measured: 2 threads beside the acting thread were no faster for rnd_alp, and slowed ppo_sf's
        # acting, docs/benchmarks.md)
        self.overlap = None
        if overlapped:
            self.overlap = Overlap(ac, self.storage, self.act_threads, cfg.seed + 1000 * self.rank + 500009)
        actor = Actor(None if self.learner is None else (self.overlap.acting if self.overlap else ac), self.np_rng,
                      explorers, generator=self.overlap.generator if self.overlap else None)
        self.sampler = Sampler(self.envs, actor, self.storage, self.episodes, cfg.env_groups, self.device)
        self.collector = None
        if cfg.collect.enabled and self.is_main:
            scenes = [s.name for s in resolve_scenes(cfg.env.scenes)]
            c = cfg.collect
            self.collector = Collector(self.run_dir / "dataset", scenes, c.images_per_scene, c.events,
                                       self.num_updates, self.np_rng, resume,
                                       {"method": cfg.name, "scale": cfg.scale, "stage": "pretrain"},
                                       min_instances=c.min_instances)
        self.history: list[dict] = []  # per-update metrics (tests, benchmarks)
        self.code_version = code_version()  # saved in checkpoints (repr.pt gets the one at its export)
        obs = self.sampler.reset()  # the workers were seeded with env_seed + i
        if resume:
            self.load_state_dict(ckpt, obs)
        else:
            self.sampler.set_first_obs(obs)
        if cfg.record_frames.enabled and self.is_main:
            self.sampler.frame_store = FrameStore(self.run_dir / "frames", cfg.record_frames.chunk_size,
                                                  (ckpt.get("frame_chunks") or 0) if resume else None)
        self.runlog = RunLog(self.run_dir, cfg, self.log_enabled, self.frames if resume else None)

    def _build_learning(self, seed: int) -> None:
        """Seed the RNGs, build the networks (the same on every rank) and the learner."""
        random.seed(seed + self.rank)
        np.random.seed(seed + self.rank)
        torch.manual_seed(seed)  # same initial weights on every rank (broadcast below anyway)
        self.nets = build_networks(self.cfg)
        for m in self.nets.modules().values():
            m.to(self.device)
            ddp.broadcast_module(m)
        torch.manual_seed(seed + 1000 * self.rank)
        self.np_rng = np.random.default_rng(seed + 7919 * self.rank)
        learned = self.cfg.method.policy == "learned"  # random and map policies learn nothing
        self.learner = Learner(self.cfg, self.nets, self.num_envs, self.device, self.dist.enabled) if learned else None

    # ---- one update -----------------------------------------------------------------
    def train_update(self) -> dict[str, float]:
        """One rollout, its update and (on a collection event) its labelled frames; returns the metrics."""
        if self.overlap is not None:
            return self._train_update_overlapped()
        timing = {"env": 0.0, "act": 0.0, "reward": 0.0, "update": 0.0, "collect": 0.0}
        t_start = time.perf_counter()
        collect = self._collects(self.update)
        label_frames = self.sampler.rollout(self.update, collect, timing)
        metrics: dict[str, float] = {}
        if self.learner is not None:
            torch.set_num_threads(self.learner_threads)
            metrics.update(self.learner.update(self.storage, self.sampler.rollout_state,
                                               self.update / self.num_updates, timing))
            torch.set_num_threads(self.act_threads)
        self.storage.after_update(self.sampler.rollout_state)
        if collect:
            t0 = time.perf_counter()
            metrics["collect/added"] = self.collector.collect(self.update, label_frames)
            metrics["collect/total"] = self.collector.writer.num_written
            timing["collect"] += time.perf_counter() - t0
        self.update += 1
        return self._finish_metrics(metrics, timing, t_start, self.episodes.pop_finished())

    def _finish_metrics(self, metrics: dict, timing: dict, t_start: float, finished: list[dict]) -> dict[str, float]:
        """Add the update's timing and ``finished`` episodes to ``metrics``, and log the episodes."""
        self.frames += self.T * self.num_envs * self.dist.world_size
        wall = time.perf_counter() - t_start
        metrics["perf/fps"] = self.T * self.num_envs / wall
        for k, v in timing.items():
            metrics[f"perf/share_{k}"] = v / wall
            metrics[f"perf/seconds_{k}"] = v
        metrics["perf/seconds_total"] = wall
        if finished:
            metrics["episode/coverage"] = float(np.mean([e["coverage"] for e in finished]))
            metrics["episode/length"] = float(np.mean([e["length"] for e in finished]))
            metrics["episode/count"] = len(finished)
            self.runlog.episodes(finished, self.update, self.frames)  # one line each, to pair runs by env and scene
        metrics["env/worker_restarts"] = self.episodes.worker_restarts
        metrics["update"] = self.update
        return metrics

    def _collects(self, update: int) -> bool:
        """Whether update ``update`` (0-based) saves labelled frames."""
        return self.collector is not None and self.collector.is_event(update)

    def _step_collects(self) -> bool:
        """Whether the next ``train_update`` saves labelled frames (it is then checkpointed at once)."""
        if self.overlap is None:
            return self._collects(self.update)
        first = self.overlap.pending is None and self._collects(self.update)  # it acts rollout `update` first
        return first or (self.update + 1 < self.num_updates and self._collects(self.update + 1))

    # ---- one update, overlapped with the next rollout (ppo.overlap; see alp.rl.overlap) ---
    def _train_update_overlapped(self) -> dict[str, float]:
        """Update ``self.update`` on the pending rollout in the update thread while the acting copy
        collects the next rollout (none after the last update); then sync the acting copy."""
        ov = self.overlap
        timing = {"env": 0.0, "act": 0.0, "reward": 0.0, "update": 0.0, "collect": 0.0, "wait": 0.0}
        t_start = time.perf_counter()
        u = self.update
        if ov.pending is None:  # the run's first rollout (nothing to learn from yet)
            self._overlapped_rollout(u, timing)
            self._next_storage()
        held, state_after, logs = ov.pending
        learn_timing = {"reward": 0.0, "update": 0.0}
        job = ov.submit(self._learn_on, held, state_after, u / self.num_updates, learn_timing)
        try:
            ov.pending = None
            if u + 1 < self.num_updates:
                self._overlapped_rollout(u + 1, timing)
        finally:
            t0 = time.perf_counter()
            try:
                metrics = job.result()  # a NonFiniteLoss is raised here
            finally:
                timing["wait"] += time.perf_counter() - t0  # the main thread idle, waiting for the update
        for k, v in learn_timing.items():
            timing[k] += v
        t0 = time.perf_counter()
        ov.sync()  # the next rollout is acted by the weights after this update
        if ov.pending is not None:
            self._next_storage()
        timing["act"] += time.perf_counter() - t0
        metrics.update(logs["metrics"])
        self.update += 1
        return self._finish_metrics(metrics, timing, t_start, logs["episodes"])

    def _learn_on(self, storage: RolloutStorage, state: torch.Tensor, frac: float, timing: dict) -> dict:
        """The update thread's job: the learner's update on one filled rollout."""
        self.nets.actor_critic.eval()  # the mode a rollout leaves it in without overlap (the rewards read it)
        return self.learner.update(storage, state, frac, timing)

    def _overlapped_rollout(self, r: int, timing: dict) -> None:
        """Rollout ``r`` (0-based) into ``self.storage`` with the acting copy, its labelled frames
        collected (main thread); it becomes the pending rollout."""
        collect = self._collects(r)
        label_frames = self.sampler.rollout(r, collect, timing)
        logs = {"episodes": self.episodes.pop_finished(), "metrics": {}}
        if collect:
            t0 = time.perf_counter()
            logs["metrics"]["collect/added"] = self.collector.collect(r, label_frames)
            logs["metrics"]["collect/total"] = self.collector.writer.num_written
            timing["collect"] += time.perf_counter() - t0
        self.overlap.pending = (self.storage, self.sampler.rollout_state, logs)

    def _next_storage(self) -> None:
        """The next rollout goes into the other storage, continuing the pending one (the update
        that read the other storage has finished)."""
        held, state_after, _ = self.overlap.pending
        nxt = self.overlap.other(held)
        nxt.continue_from(held, state_after)
        self.storage = self.sampler.storage = nxt

    # ---- main loop ------------------------------------------------------------------
    def train(self) -> int:
        """Run until ``num_updates`` (or ``max_updates``, or a stop signal). Returns an exit code:
        0 done (or stopped at ``max_updates``), 3 a non-finite loss, 130 stopped by a signal."""
        stop_at = self.num_updates if self.max_updates is None else min(self.num_updates,
                                                                         self.update + self.max_updates)
        bar = self.runlog.progress(self.num_updates, self.update)
        with GracefulStop("update", enabled=self.is_main) as stop:
            try:
                while self.update < stop_at:
                    collected = self._step_collects()  # a collection is checkpointed at once
                    before = self.frames
                    try:
                        m = self.train_update()
                    except NonFiniteLoss as e:
                        # Name a checkpoint only if one exists (a run that diverges at once has none).
                        ck = checkpoint_path(self.run_dir, self.rank)
                        kept = f"the last good checkpoint ({ck}) is kept" if ck.exists() else \
                            "no checkpoint was written yet, so the run dir is removed; try a lower learning rate"
                        print(f"alp pretrain: stopped at update {self.update}: {e}; {kept}", flush=True)
                        return 3
                    self.history.append(m)
                    self._export_snapshots(before, self.frames)
                    self.runlog.scalars(m, self.update, self.frames, self.episodes.last_trajectories)
                    RunLog.advance(bar, m)
                    every = self.cfg.log.checkpoint_every
                    if (every and self.update % every == 0) or collected:
                        self.save_checkpoint()
                    if ddp.any_rank(stop.requested):  # rank 0's signal stops every rank
                        self.save_checkpoint()
                        print(f"alp pretrain: stopped by signal at update {self.update}; resume with --resume",
                              flush=True)
                        return 130
                self.save_checkpoint()
                if self.update >= self.num_updates:
                    self.finish()
            finally:
                if bar is not None:
                    bar.close()
        return 0

    # ---- checkpoints: the parts' own states, assembled ------------------------------
    def state_dict(self) -> dict:
        """The run's whole state (a checkpoint, ``alp.rl.checkpoint``), from its parts' own."""
        sampler = self.sampler.state_dict()
        learner = self.learner.state_dict() if self.learner else {"ppo_optimizer": None, "reward_optimizer": None,
                                                                  "normalizer": None}
        ckpt = {
            "update": self.update, "frames": self.frames, "config": self.cfg.to_dict(),  # plain data: loads without alp's classes
            "models": {k: m.state_dict() for k, m in self.nets.modules().items()},
            **learner,
            "storage": self.storage.state_dict(),
            "rng": rng_state(self.np_rng),
            "collector": self.collector.state_dict() if self.collector else None,
            "frame_chunks": sampler["frame_chunks"],
            "action_log": sampler["action_log"],
            "code_version": self.code_version,
            "explorers": sampler["explorers"],
            **self.episodes.state_dict(),  # last_trajectories, restarts
        }
        if self.overlap is not None:  # ppo.overlap: the pending rollout, the acting generator
            ckpt["overlap"] = self.overlap.state_dict()
        return ckpt

    def load_state_dict(self, ckpt: dict, obs: dict) -> None:
        """Bring this freshly built trainer (envs just reset, first observation ``obs``) to the
        state ``ckpt`` holds: weights, optimisers, envs (by replay), storage, RNGs, collector."""
        try:
            for k, m in self.nets.modules().items():
                m.load_state_dict(ckpt["models"][k])
        except (KeyError, RuntimeError) as e:
            raise UserError(f"--resume: the checkpoint's networks do not match this config's "
                            f"({first_line(e)})") from None
        if self.learner is not None:
            self.learner.load_state_dict(ckpt)
        if self.overlap is not None:
            self.overlap.sync()  # the acting copy encodes the first frames below
        self.update, self.frames = ckpt["update"], ckpt["frames"]
        actions = ckpt["action_log"]
        replay = self.cfg.log.replay_on_resume and len(actions) > 0
        if replay:
            t0 = time.perf_counter()
            restarts = [tuple(e) for e in (ckpt.get("restarts") or {}).get("log", [])]
            obs = self.sampler.replay(actions, restarts, self.update)
            if self.log_enabled:
                print(f"alp pretrain: replayed {len(actions)} env steps in {time.perf_counter() - t0:.1f}s", flush=True)
        self.storage.load_state_dict(ckpt["storage"])
        if replay:
            if not np.array_equal(self.sampler.obs_tensor(obs).cpu().numpy(), self.storage.obs[0].cpu().numpy()):
                print("warning: replayed envs do not match the checkpoint; the run continues from new episodes "
                      "(not exactly as an uninterrupted run)", flush=True)
        else:
            self.sampler.set_first_obs(obs)  # fresh episodes: start the recurrent state and masks from scratch
        self.episodes.load_state_dict(ckpt)
        set_rng_state(ckpt["rng"], self.np_rng)
        if self.collector is not None and ckpt["collector"]:
            self.collector.load_state_dict(ckpt["collector"])
        self.sampler.load_state_dict(ckpt)  # its action log, and the explorers after the replay
        if self.overlap is not None:
            self.overlap.load_state_dict(ckpt["overlap"], self.storage)

    def save_checkpoint(self) -> None:
        atomic_save(self.state_dict(), checkpoint_path(self.run_dir, self.rank))

    def finish(self) -> None:
        """The run's outputs: ``repr.pt``, the closed dataset and frame store, a last trajectory map."""
        if not self.is_main:
            return
        if self.nets.representation is not None:
            export_representation(self.nets.representation, self.cfg, self.run_dir / "repr.pt",
                                  {"update": self.update, "frames": self.frames, "code_version": code_version()})
        if self.collector is not None:
            self.collector.writer.close()
        if self.sampler.frame_store is not None:
            self.sampler.frame_store.close()
        draw_trajectories(self.run_dir, self.cfg, self.episodes.last_trajectories, self.update)

    def _export_snapshots(self, before: int, after: int) -> None:
        """``log.snapshot_frames``: export the representation as ``snapshots/repr-F.pt`` for each
        F this update passed (before < F <= after). Before the update's checkpoint, so a run
        killed in between redoes the update and writes the same file again."""
        marks = self.cfg.log.snapshot_frames or []
        if not self.is_main or self.nets.representation is None:
            return
        for f in marks:
            if before < f <= after:
                (self.run_dir / "snapshots").mkdir(exist_ok=True)
                export_representation(self.nets.representation, self.cfg, self.run_dir / "snapshots" / f"repr-{f}.pt",
                                      {"update": self.update, "frames": self.frames, "code_version": code_version()})

    def close(self) -> None:
        try:
            if self.overlap is not None:
                self.overlap.close()
            self.envs.close()
        finally:
            self.runlog.close()
            ddp.shutdown(self.dist)


def pretrain(cfg: Pretrain | dict, run_dir: str | os.PathLike, resume: bool = False, max_updates: int | None = None,
             log: bool = True) -> tuple[int, Pretrainer]:
    """Build a :class:`Pretrainer`, run it, close it; returns (exit code, trainer).

    A fresh run that ends without writing a checkpoint (a non-finite loss at once, a full disk)
    leaves no run dir behind: it could be neither resumed nor started again in the same --out."""
    run_dir = Path(run_dir)
    created = not resume and not run_dir.exists()
    trainer = Pretrainer(cfg, run_dir, resume=resume, max_updates=max_updates, log=log)
    code = None
    try:
        code = trainer.train()
    finally:
        trainer.close()
        if created and code != 0 and trainer.is_main and not checkpoint_path(run_dir, 0).exists():
            shutil.rmtree(run_dir, ignore_errors=True)
    return code, trainer
