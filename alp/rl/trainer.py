"""Stage 1: exploration with intrinsic rewards, the representation's training, label collection.

One loop per rank (Algorithm 1 of the paper): collect ``num_steps`` steps from every env
with the policy; relabel them with intrinsic rewards; update the policy with PPO (the
IDM loss is added to each PPO minibatch, so both reach a shared backbone); update the
reward model with its own optimiser; on collection updates, save a random subset of the
rollout's frames with their labels. Checkpoints hold everything needed to continue
exactly, including the actions every env took, which are replayed on resume to bring
the (deterministic) simulator back to the same state.
"""
from __future__ import annotations

import json
import math
import os
import random
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

from alp.config import save_config
from alp.errors import UserError
from alp.models.backbone import build_backbone
from alp.models.policy import ActorCritic
from alp.rl import distributed as ddp
from alp.rl.intrinsic import IDMLoss, RewardNormalizer, RewardTrainer, build_reward_model
from alp.rl.ppo import PPO, NonFiniteLoss
from alp.rl.returns import gae
from alp.rl.storage import RolloutStorage

NUM_ACTIONS = 3
CHECKPOINT = "checkpoint.pt"


@dataclass
class Networks:
    actor_critic: ActorCritic
    aux_losses: dict[str, nn.Module]
    reward_model: nn.Module | None
    representation: nn.Module | None  # the backbone exported as repr.pt (None: no repr.pt)

    def modules(self) -> dict[str, nn.Module]:
        out = {"actor_critic": self.actor_critic}
        out.update({f"aux_{k}": v for k, v in self.aux_losses.items()})
        if self.reward_model is not None:
            out["reward_model"] = self.reward_model
        return out


def build_networks(cfg: dict) -> Networks:
    """All trainable pieces of a method, from the config alone (no environment needed)."""
    bcfg = cfg["model"]["backbone"]
    make_backbone = lambda: build_backbone(bcfg["arch"], bcfg["width"], bcfg["norm"], bcfg["input_pool"])  # noqa
    method = cfg["method"]
    if method["policy"] not in ("learned", "random", "map"):
        raise UserError(f"method.policy {method['policy']!r}; valid: learned, random, map")
    if cfg["model"]["core"] not in ActorCritic.CORES:
        raise UserError(f"model.core {cfg['model']['core']!r}; valid: {', '.join(ActorCritic.CORES)}")
    policy_backbone = make_backbone()
    ac = ActorCritic(policy_backbone, NUM_ACTIONS, cfg["model"]["hidden_size"], cfg["model"]["action_embed_dim"],
                     detach_backbone=not method["pg_to_backbone"], core=cfg["model"]["core"])
    aux: dict[str, nn.Module] = {}
    icfg = cfg["idm"]
    if icfg["enabled"]:
        if icfg["encoder"] not in ("policy", "own"):
            raise UserError(f"idm.encoder {icfg['encoder']!r}; valid: policy, own")
        enc = make_backbone() if icfg["encoder"] == "own" else None
        aux["idm"] = IDMLoss(policy_backbone.features_dim, icfg["k"], NUM_ACTIONS, enc, icfg["proj_hidden"],
                             icfg["proj_dim"], icfg["pred_hidden"], icfg["max_windows"])
    ccfg = cfg.get("contrastive")  # contrastive ALP (issue 11): CPC on M_repr beside IDM
    if ccfg and ccfg.get("type", "none") != "none":
        if ccfg["type"] != "cpc":
            raise UserError(f"contrastive.type {ccfg['type']!r}; valid: cpc, none")
        from alp.rl.contrastive import CPCAuxLoss
        aux["cpc"] = CPCAuxLoss(policy_backbone.features_dim, ccfg["proj_hidden"], ccfg["proj_dim"],
                                ccfg["pred_hidden"], ccfg["max_offset"], ccfg["max_anchors"])
    reward_model = build_reward_model(cfg["reward"], policy_backbone.features_dim, make_backbone, policy_backbone)
    rep = method["representation"]
    if rep == "none":  # map_explorer: no representation is learned, downstream starts from scratch/ImageNet
        representation = None
    elif rep == "policy":
        representation = policy_backbone
    elif rep == "reward":
        if reward_model is None or getattr(reward_model, "encoder", None) is None:
            raise UserError("method.representation=reward needs reward.encoder=own")
        representation = reward_model.encoder
    elif rep == "idm":
        if "idm" not in aux or aux["idm"].encoder is None:
            raise UserError("method.representation=idm needs idm.enabled=true and idm.encoder=own")
        representation = aux["idm"].encoder
    else:
        raise UserError(f"method.representation {rep!r}; valid: policy, reward, idm, none")
    return Networks(ac, aux, reward_model, representation)


def export_representation(net: nn.Module, cfg: dict, path: Path, extra: dict | None = None) -> None:
    """``repr.pt``: torchvision-compatible ``state_dict`` plus arch/width metadata."""
    b = cfg["model"]["backbone"]
    blob = {"state_dict": net.export_state_dict(), "arch": b["arch"], "width": b["width"], "norm": b["norm"],
            "input_pool": b["input_pool"], "method": cfg.get("name"), "scale": cfg.get("scale")}
    blob.update(extra or {})
    atomic_save(blob, path)


def atomic_save(obj, path: Path) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def make_envs(env_cfg: dict, num_envs: int, seed: int):
    """The lead's worker-process vector env if present, else gymnasium's in-process one."""
    try:
        from alp.envs import make_vector_env
    except ImportError:
        make_vector_env = None
    if make_vector_env is not None:
        return make_vector_env(env_cfg, num_envs, seed)
    import gymnasium as gym
    from alp.envs.doom_env import make_env
    envs = gym.vector.SyncVectorEnv([lambda: make_env(env_cfg) for _ in range(num_envs)],
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    envs.reset(seed=[seed + i for i in range(num_envs)])
    return envs


def _coverage_tracker(scene: str):
    try:
        from alp.eval.maps import CoverageTracker
    except ImportError:
        return None
    return CoverageTracker(scene)


def _info_at(infos: dict, key: str, i: int):
    if key not in infos:
        return None
    mask = infos.get(f"_{key}")
    if mask is not None and not mask[i]:
        return None
    return infos[key][i]


class Collector:
    """Saves a random subset of rollout frames with labels, spread evenly over training.

    After collection event e (of E), each scene's quota is ``images_per_scene*(e+1)/E``;
    a scene missing from a rollout catches up at its next event.
    """

    def __init__(self, out_dir: Path, scenes: list[str], images_per_scene: int, events: int,
                 num_updates: int, rng: np.random.Generator, resume: bool, info: dict):
        from alp.data.coco import CocoWriter
        self.scenes = scenes
        self.images_per_scene = images_per_scene
        self.events = max(1, min(events, num_updates))
        self.every = max(1, num_updates // self.events)
        self.rng = rng
        self.counts = {s: 0 for s in scenes}
        self.writer = CocoWriter(out_dir, info=info, expected_images=images_per_scene * len(scenes),
                                 resume=resume and out_dir.exists())

    def is_event(self, update: int) -> bool:
        return update % self.every == 0 and update // self.every < self.events

    def collect(self, update: int, frames: list[dict]) -> int:
        e = update // self.every
        target = math.ceil(self.images_per_scene * (e + 1) / self.events)
        by_scene: dict[str, list[dict]] = {}
        for f in frames:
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


# Keys a resume may change: how the run is shown, how often it saves, how many threads it
# uses; nothing that the numbers it computes depend on.
RESUME_MAY_CHANGE = ("log.progress", "log.checkpoint_every", "log.map_every", "torch_threads", "learner_threads")

# (key, kind, minimum) of the values every run needs; kind int or float (a number).
_NUMBERS = [("seed", int, None), ("num_envs", int, 1), ("env_groups", int, 1), ("total_frames", int, 1),
            ("torch_threads", int, 0), ("learner_threads", int, 0), ("ppo.num_steps", int, 1),
            ("ppo.epochs", int, 1), ("ppo.num_minibatches", int, 1), ("ppo.lr", float, 0), ("ppo.clip", float, 0),
            ("ppo.gamma", float, 0), ("ppo.gae_lambda", float, 0), ("idm.k", int, 1), ("idm.coef", float, 0),
            ("reward.lr", float, 0), ("collect.images_per_scene", int, 1), ("collect.events", int, 1),
            ("log.interval", int, 1), ("log.checkpoint_every", int, 0), ("log.map_every", int, 0)]


def _first_line(e: BaseException) -> str:
    lines = str(e).strip().splitlines()
    return lines[0] if lines else type(e).__name__


def check_pretrain_config(cfg: dict) -> None:
    """Raise a one-line UserError for a value no run can use (a wrong type, a count below 1)."""
    from alp.config import get

    for key, kind, minimum in _NUMBERS:
        v = get(cfg, key)
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and (kind is float or float(v).is_integer())
        what = "an integer" if kind is int else "a number"
        if not ok or (minimum is not None and v < minimum):
            bound = "" if minimum is None else f" >= {minimum}"
            raise UserError(f"{key}={v!r}; valid: {what}{bound}")
    n, groups = int(cfg["num_envs"]), int(cfg["env_groups"])
    if n % groups:
        raise UserError(f"env_groups={groups}; valid: 1, or a divisor of num_envs={n}")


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


class Pretrainer:
    """Runs Stage 1 for one method config into ``run_dir``."""

    def __init__(self, cfg: dict, run_dir: str | os.PathLike, resume: bool = False, max_updates: int | None = None,
                 log: bool = True):
        check_pretrain_config(cfg)
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.dist = ddp.init_from_env(cfg["device"])
        self.rank = self.dist.rank
        self.is_main = self.dist.is_main
        self.device = self.dist.device
        self.log_enabled = log and self.is_main
        torch.set_num_threads(int(cfg["torch_threads"]))
        # The env workers sleep during the update, so it may use more cores than acting does.
        self.act_threads = torch.get_num_threads()
        self.learner_threads = int(cfg["learner_threads"]) or self.act_threads
        self.num_envs = int(cfg["num_envs"])
        self.T = int(cfg["ppo"]["num_steps"])
        per_update = self.T * self.num_envs * self.dist.world_size
        self.num_updates = max(1, int(cfg["total_frames"]) // per_update)
        self.max_updates = max_updates  # stop early (tests, benchmarks) without changing the schedule
        self.random_policy = cfg["method"]["policy"] in ("random", "map")  # no learned policy
        self.explorers = None  # map_explorer (issue 11): one occupancy-map explorer per env
        if cfg["method"]["policy"] == "map":
            from alp.explore.map_explorer import ExplorerPool
            self.explorers = ExplorerPool(int(cfg["num_envs"]), cfg.get("explorer"))
        # Everything is checked before anything is created: a run that cannot start
        # leaves no run dir behind (so the corrected command is not refused).
        ckpt_path = self._ckpt_path()
        ckpt = self._check_start(resume, ckpt_path)
        created_dir = not self.run_dir.exists()
        try:
            self._build(cfg, resume, ckpt, ckpt_path)
        except BaseException:
            # Close what started (the env workers and their engines) and, for a run that
            # never got going, remove the dir this call created.
            envs = getattr(self, "envs", None)
            if envs is not None:
                envs.close()
            if created_dir and not resume and not ckpt_path.exists():
                import shutil

                shutil.rmtree(self.run_dir, ignore_errors=True)
            raise

    def _check_start(self, resume: bool, ckpt_path: Path) -> dict | None:
        """Check the config, the run dir and (on resume) the checkpoint; create nothing.

        Returns the checkpoint on resume (loaded once, here), else None."""
        cfg = self.cfg
        if resume and not ckpt_path.exists():
            raise UserError(f"--resume: no checkpoint at {ckpt_path}")
        if not resume and (self.run_dir / CHECKPOINT).exists():
            raise UserError(f"run dir {self.run_dir} already holds a run; pass --resume or pick another --out")
        if self.run_dir.exists() and not self.run_dir.is_dir():
            raise UserError(f"--out {self.run_dir} is a file; pick a directory")
        from alp.envs.checks import check_env_config

        check_env_config(cfg["env"])
        build_networks(cfg)  # its own checks (method, core, encoders), before any env starts
        if not resume:
            return None
        try:
            ckpt = torch.load(ckpt_path, map_location=self.device, weights_only=False)
        except Exception as e:  # torch raises several kinds for a torn or foreign file
            raise UserError(f"--resume: {ckpt_path} is not a readable checkpoint ({_first_line(e)})") from None
        changed = config_changes(ckpt.get("config") or {}, cfg)
        if changed:
            raise UserError(f"--resume keeps the run's config; these differ from the checkpoint's: "
                            f"{', '.join(changed)} (only {', '.join(RESUME_MAY_CHANGE)} may change)")
        return ckpt

    def _build(self, cfg: dict, resume: bool, ckpt: dict | None, ckpt_path: Path) -> None:
        """Create the run: dir, networks, optimisers, envs, collector, logs (and load ``ckpt``)."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if self.is_main and not resume:
            save_config(cfg, self.run_dir / "config.yaml")

        seed = int(cfg["seed"])
        random.seed(seed + self.rank)
        np.random.seed(seed + self.rank)
        torch.manual_seed(seed)  # same initial weights on every rank (broadcast below anyway)
        self.nets = build_networks(cfg)
        for m in self.nets.modules().values():
            m.to(self.device)
            ddp.broadcast_module(m)
        torch.manual_seed(seed + 1000 * self.rank)
        self.np_rng = np.random.default_rng(seed + 7919 * self.rank)
        grad_hook = ddp.all_reduce_grads if self.dist.enabled else None
        self.ppo = None
        self.reward_trainer = None
        if not self.random_policy:
            icfg = cfg["idm"]
            legacy = bool((cfg.get("speed") or {}).get("legacy_update", False))  # issue 10: old path, for benches
            if "idm" in self.nets.aux_losses:
                self.nets.aux_losses["idm"].project_frames = not legacy
            self.ppo = PPO.from_config(cfg["ppo"], self.nets.actor_critic, self.nets.aux_losses,
                                       {"idm": icfg["coef"], "cpc": (cfg.get("contrastive") or {}).get("coef", 1.0)},
                                       grad_hook, legacy_update=legacy)
            if self.nets.reward_model is not None:
                r = cfg["reward"]
                self.reward_trainer = RewardTrainer(self.nets.reward_model, r["lr"], r["epochs"],
                                                    r["num_minibatches"], None, grad_hook)
        norm = cfg["ppo"]["normalize_rewards"]
        self.normalizer = RewardNormalizer(self.num_envs, cfg["ppo"]["gamma"],
                                           mode=norm if isinstance(norm, str) else "returns")

        self.env_seed = seed + 100003 * self.rank
        groups = int(cfg["env_groups"])
        self.envs = make_envs(cfg["env"], self.num_envs, self.env_seed)
        if groups > 1 and not hasattr(self.envs, "step_send"):
            self.envs.close()
            raise UserError(f"env_groups={groups} needs a vector env with step_send/step_recv (DoomVectorEnv)")
        n = self.num_envs // groups
        self.env_slices = [slice(g * n, (g + 1) * n) for g in range(groups)]
        self.obs_shape = tuple(self.envs.single_observation_space["rgb"].shape)  # (H, W, 3)
        fdim = None if self.random_policy else self.nets.actor_critic.backbone.features_dim
        self.storage = RolloutStorage(self.T, self.num_envs, self.obs_shape, cfg["model"]["hidden_size"], fdim,
                                      self.device, self.nets.actor_critic.state_layers)
        self.update = 0
        self.frames = 0
        self.action_log: list[np.ndarray] = []  # [T, N] int8 per update, replayed on resume
        self._init_episode_state()
        self.collector = None
        if cfg["collect"]["enabled"] and self.is_main:
            from alp.envs.scenes import resolve_scenes
            scenes = [s.name for s in resolve_scenes(cfg["env"]["scenes"])]
            c = cfg["collect"]
            self.collector = Collector(self.run_dir / "dataset", scenes, int(c["images_per_scene"]), int(c["events"]),
                                       self.num_updates, self.np_rng, resume,
                                       {"method": cfg.get("name"), "scale": cfg.get("scale"), "stage": "pretrain"})
        self.frame_store = None
        self._stop = False
        self.history: list[dict] = []  # per-update metrics (tests, benchmarks)
        from alp.provenance import code_version

        self._code_version = code_version()  # saved in checkpoints and repr.pt

        obs, infos = self.envs.reset()  # workers were seeded with env_seed + i
        self._track_ids(infos)
        self._start_episodes(infos, np.ones(self.num_envs, bool))
        if resume:
            self._load_checkpoint(ckpt, obs)
        else:
            self._set_first_obs(obs)
        if cfg["record_frames"]["enabled"] and self.is_main:
            from alp.data.frame_store import FrameStore
            self.frame_store = FrameStore(self.run_dir / "frames", cfg["record_frames"]["chunk_size"],
                                          self._frame_chunks if resume else None)
        self.tb = None
        if self.log_enabled:
            from torch.utils.tensorboard import SummaryWriter
            # Scalars are logged at step = frames: purge what a killed run wrote after its checkpoint.
            self.tb = SummaryWriter(str(self.run_dir / "tb"), purge_step=self.frames + 1 if resume else None)

    # ---- episodes: coverage and trajectories --------------------------------------
    def _init_episode_state(self) -> None:
        N = self.num_envs
        self.trackers = [None] * N
        self.ep_poses: list[list] = [[] for _ in range(N)]
        self.ep_scene = [None] * N
        self.ep_coverage = [0.0] * N
        self.finished: list[dict] = []  # episodes finished since the last log
        self.last_trajectories: list[tuple[str, np.ndarray]] = []
        self.worker_restarts = 0
        self.restarted_envs: set[int] = set()
        self._episode_ids = np.zeros(N, np.int64)  # per env, for the frame store
        self._steps = np.zeros(N, np.int64)
        self.restart_log: list[tuple[int, int]] = []  # (vector step, env) of each worker restart
        self._replaying = False

    def _start_episodes(self, infos: dict, which: np.ndarray, offset: int = 0) -> None:
        """Start the episodes of the envs ``offset + j`` for which ``which[j]`` (``infos`` of those envs)."""
        for j in np.nonzero(which)[0]:
            i = offset + int(j)
            scene = _info_at(infos, "scene", j)
            pose = _info_at(infos, "pose", j)
            self.ep_scene[i] = scene
            self.trackers[i] = _coverage_tracker(scene) if scene is not None else None
            self.ep_poses[i] = [] if pose is None else [np.asarray(pose, dtype=np.float64)]
            self.ep_coverage[i] = self.trackers[i].update(pose) if self.trackers[i] is not None else 0.0
            if self.explorers is not None:
                self.explorers.start(i, _info_at(infos, "depth", j), pose)

    def _observe_step(self, infos: dict, dones: np.ndarray, offset: int = 0, step_index: int = -1) -> None:
        """Episode bookkeeping after vector step ``step_index`` for the envs ``offset ..
        offset + len(dones) - 1``, whose ``infos`` these are."""
        final = infos.get("final_info")
        restarted = infos.get("worker_restarted")
        for j in range(len(dones)):
            i = offset + j
            if restarted is not None and bool(restarted[j]) and not self._replaying:
                # A dead ViZDoom worker was replaced (DoomVectorEnv._restart): its episode was
                # cut short and it went on with its next one. Logged so that a resume can
                # kill the worker at the same step and replay the run exactly.
                self.worker_restarts += 1
                self.restarted_envs.add(i)
                self.restart_log.append((step_index, i))
                print(f"alp pretrain: env worker {i} was restarted at update {self.update + 1}", file=sys.stderr)
            if dones[j]:
                if "final_pose" in infos:  # the lead's DoomVectorEnv
                    pose = infos["final_pose"][j]
                else:  # gymnasium's SAME_STEP vector envs
                    pose = _info_at(final, "pose", j) if isinstance(final, dict) else None
                # a restarted worker's lost episode has no final pose (NaN): keep the poses seen
                if pose is not None and np.all(np.isfinite(pose)):
                    self.ep_poses[i].append(np.asarray(pose, dtype=np.float64))
                    if self.trackers[i] is not None:
                        self.ep_coverage[i] = self.trackers[i].update(pose)
                self.finished.append({"coverage": self.ep_coverage[i], "length": len(self.ep_poses[i]),
                                      "scene": self.ep_scene[i], "env": i,
                                      "after_restart": i in self.restarted_envs})
                self.last_trajectories.append((self.ep_scene[i], np.stack(self.ep_poses[i])))
                self.last_trajectories = self.last_trajectories[-4 * self.num_envs:]
            else:
                pose = _info_at(infos, "pose", j)
                if pose is not None:
                    self.ep_poses[i].append(np.asarray(pose, dtype=np.float64))
                    if self.trackers[i] is not None:
                        self.ep_coverage[i] = self.trackers[i].update(pose)
                if self.explorers is not None:
                    self.explorers.observe(i, _info_at(infos, "depth", j), pose, _info_at(infos, "blocked", j))
        if dones.any():
            self._start_episodes(infos, dones, offset)

    # ---- rollout ------------------------------------------------------------------
    def _obs_tensor(self, obs) -> torch.Tensor:
        rgb = obs["rgb"] if isinstance(obs, dict) else obs
        return torch.from_numpy(np.ascontiguousarray(rgb)).to(self.device)

    @torch.no_grad()
    def _encode(self, rgb: torch.Tensor) -> torch.Tensor | None:
        if self.random_policy:
            return None
        return self.nets.actor_critic.encode(rgb)  # in eval mode: set by _rollout and _set_first_obs

    def _set_first_obs(self, obs) -> None:
        s = self.storage
        self.nets.actor_critic.eval()
        rgb = self._obs_tensor(obs)
        s.obs[0] = rgb
        s.masks[0] = 0.0
        s.prev_actions[0] = 0
        if s.features is not None:
            s.features[0] = self._encode(rgb)
        s.state.zero_()

    def _rollout(self, collect: bool, timing: dict) -> list[dict]:
        """Fill the storage with ``T`` steps of every env.

        With ``env_groups`` G > 1 (Sample Factory's double-buffered sampling) the envs are
        split into G slices: while one slice's workers simulate, the policy encodes the
        other slice's new frames and acts for it, so simulation and inference overlap. With
        G = 1 it is the plain loop (act for all, step all, encode all).
        """
        s = self.storage
        # eval mode (BatchNorm statistics) once per rollout: Module.eval() walks every
        # submodule, ~0.2 ms, more than a small policy step's own arithmetic
        self.nets.actor_critic.eval()
        state = s.state.clone()
        label_frames: list[dict] = []
        actions_log = np.zeros((self.T, self.num_envs), np.int8)
        step0 = sum(len(a) for a in self.action_log)  # index of this rollout's first vector step
        pending: dict[int, tuple] = {}
        for t in range(self.T):
            for g, sl in enumerate(self.env_slices):
                if g in pending:
                    self._finish_step(pending.pop(g), sl, step0, collect, label_frames, timing)
                pending[g] = self._act_and_send(t, sl, state, actions_log, timing)
        for g, sl in enumerate(self.env_slices):
            self._finish_step(pending.pop(g), sl, step0, collect, label_frames, timing)
        self.action_log.append(actions_log)
        self._rollout_state = state
        return label_frames

    def _act_and_send(self, t: int, sl: slice, state: torch.Tensor, actions_log: np.ndarray, timing: dict):
        """Act for envs ``sl`` at step t and send the actions to their workers (the state is updated in place)."""
        t0 = time.perf_counter()
        s, n = self.storage, sl.stop - sl.start
        if self.explorers is not None:
            actions = torch.from_numpy(self.explorers.act(sl))
            log_probs = torch.zeros(n)
            values = torch.zeros(n)
        elif self.random_policy:
            actions = torch.from_numpy(self.np_rng.integers(NUM_ACTIONS, size=n)).long()
            log_probs = torch.full((n,), -math.log(NUM_ACTIONS))
            values = torch.zeros(n)
        else:
            ac = self.nets.actor_critic
            actions, log_probs, values, state[sl] = ac.act(s.features[t, sl], s.prev_actions[t, sl], state[sl],
                                                           s.masks[t, sl])
        a_np = actions.cpu().numpy()
        actions_log[t, sl] = a_np
        if self.frame_store is not None:
            self.frame_store.add(s.obs[t, sl].cpu().numpy(), a_np, np.arange(self.num_envs)[sl],
                                 self._episode_ids[sl], self._steps[sl])
        t1 = time.perf_counter()
        if hasattr(self.envs, "step_send"):
            self.envs.step_send(a_np, sl)
            sent = None
        else:  # gymnasium's vector envs step all envs at once (env_groups is 1)
            sent = self.envs.step(a_np)
        t2 = time.perf_counter()
        timing["act"] += t1 - t0
        timing["env"] += t2 - t1  # sending counts as simulation time, as receiving does
        return t, actions, log_probs, values, sent

    def _finish_step(self, pending: tuple, sl: slice, step0: int, collect: bool, label_frames: list,
                     timing: dict) -> None:
        """Receive envs ``sl``'s step t, do its bookkeeping, encode the new frames, store it all."""
        t, actions, log_probs, values, sent = pending
        t0 = time.perf_counter()
        obs, _, term, trunc, infos = self.envs.step_recv(sl) if sent is None else sent
        t1 = time.perf_counter()
        dones = np.logical_or(term, trunc)
        self._track_ids(infos, sl)
        self._observe_step(infos, dones, sl.start, step0 + t)
        if collect:
            label_frames.extend(self._label_frames(obs, infos))
        done_t = torch.from_numpy(dones.astype(np.float32)).to(self.device)
        rgb = self._obs_tensor(obs)
        feats = self._encode(rgb)
        prev = torch.where(done_t > 0, torch.zeros_like(actions), actions + 1)
        self.storage.insert(obs=rgb, masks=1.0 - done_t, prev_actions=prev, actions=actions, log_probs=log_probs,
                            values=values, dones=done_t, features=feats, t=t, cols=sl)
        timing["env"] += t1 - t0
        timing["act"] += time.perf_counter() - t1

    def _track_ids(self, infos: dict, sl: slice = slice(None)) -> None:
        ep = infos.get("episode_id")
        st = infos.get("step")
        self._episode_ids[sl] = np.asarray(ep) if ep is not None else 0
        self._steps[sl] = np.asarray(st) if st is not None else 0

    def _label_frames(self, obs, infos: dict) -> list[dict]:
        out = []
        if "depth" not in infos:
            raise UserError("label collection needs env.labels=true (or collect.enabled=false)")
        rgb = obs["rgb"]
        for i in range(len(rgb)):
            out.append({"rgb": np.array(rgb[i]), "depth": np.array(infos["depth"][i]),
                        "instances": np.array(infos["instances"][i]), "objects": list(infos["objects"][i]),
                        "scene": str(infos["scene"][i]), "pose": np.array(infos["pose"][i]),
                        "episode_id": infos["episode_id"][i], "step": infos["step"][i]})
        return out

    # ---- one update -----------------------------------------------------------------
    def train_update(self) -> dict[str, float]:
        cfg, s = self.cfg, self.storage
        timing = {"env": 0.0, "act": 0.0, "reward": 0.0, "update": 0.0, "collect": 0.0}
        t_start = time.perf_counter()
        collect = self.collector is not None and self.collector.is_event(self.update)
        label_frames = self._rollout(collect, timing)
        metrics: dict[str, float] = {}
        frac = self.update / self.num_updates
        if not self.random_policy:
            t0 = time.perf_counter()
            torch.set_num_threads(self.learner_threads)
            ac = self.nets.actor_critic
            next_value = ac.value(s.features[-1], s.prev_actions[-1], self._rollout_state, s.masks[-1])
            s.values[-1] = next_value
            frames = s.obs[1:].flatten(0, 1)                                   # [T, N, H, W, 3] -> [T*N, ...]
            feats = s.features[1:].flatten(0, 1)                               # [T*N, D]
            cache = {}
            if self.reward_trainer is not None:
                raw, cache = self.reward_trainer.rewards(frames, feats)
                raw = raw.view(self.T, self.num_envs)                          # r_t = r(o_{t+1})
                metrics["reward/intrinsic_raw"] = float(raw.mean())
                rewards = self.normalizer(raw.cpu()).to(self.device) if cfg["ppo"]["normalize_rewards"] else raw
                metrics["reward/intrinsic"] = float(rewards.mean())
            else:
                rewards = torch.zeros(self.T, self.num_envs, device=self.device)
            s.rewards.copy_(rewards)
            advantages, returns = gae(s.rewards, s.values, s.dones, cfg["ppo"]["gamma"], cfg["ppo"]["gae_lambda"])
            # a policy that collapses to one action shows here first (issue 11: CRL's spin)
            metrics["policy/advantage_mean"] = float(advantages.mean())
            metrics["policy/advantage_std"] = float(advantages.std())
            for a in range(NUM_ACTIONS):
                metrics[f"policy/action_share_{a}"] = float((s.actions == a).float().mean())
            t1 = time.perf_counter()
            pcfg = cfg["ppo"]
            lr = pcfg["lr"] * (1 - frac if pcfg["lr_anneal"] else 1.0)
            clip = pcfg["clip"] * (1 - frac if pcfg["clip_anneal"] else 1.0)
            for g in self.ppo.optimizer.param_groups:
                g["lr"] = lr
            metrics.update(self.ppo.update(s, advantages, returns, clip))
            metrics["ppo/lr"], metrics["ppo/clip"] = lr, clip
            if self.reward_trainer is not None:
                rm = self.reward_trainer.update(frames, feats, cache)
                metrics.update({f"reward/{k}": v for k, v in rm.items()})
            if hasattr(self.nets.reward_model, "after_update"):  # a momentum encoder follows M_repr
                self.nets.reward_model.after_update()
            if self.dist.enabled:
                for m in self.nets.modules().values():
                    ddp.all_reduce_buffers(m)
            torch.set_num_threads(self.act_threads)
            t2 = time.perf_counter()
            timing["reward"] += t1 - t0
            timing["update"] += t2 - t1
        s.after_update(self._rollout_state if not self.random_policy else s.state)
        if collect:
            t0 = time.perf_counter()
            metrics["collect/added"] = self.collector.collect(self.update, label_frames)
            metrics["collect/total"] = self.collector.writer.num_written
            timing["collect"] += time.perf_counter() - t0
        self.update += 1
        self.frames += self.T * self.num_envs * self.dist.world_size
        wall = time.perf_counter() - t_start
        metrics["perf/fps"] = self.T * self.num_envs / wall
        for k, v in timing.items():
            metrics[f"perf/share_{k}"] = v / wall
            metrics[f"perf/seconds_{k}"] = v
        metrics["perf/seconds_total"] = wall
        if self.finished:
            metrics["episode/coverage"] = float(np.mean([e["coverage"] for e in self.finished]))
            metrics["episode/length"] = float(np.mean([e["length"] for e in self.finished]))
            metrics["episode/count"] = len(self.finished)
            if self.log_enabled:  # one line per episode, for per-scene comparisons of runs
                with open(self.run_dir / "episodes.jsonl", "a") as f:
                    for e in self.finished:
                        f.write(json.dumps({**e, "update": self.update, "frames": self.frames}) + "\n")
            self.finished = []
        metrics["env/worker_restarts"] = self.worker_restarts
        metrics["update"] = self.update
        return metrics

    # ---- main loop ------------------------------------------------------------------
    def train(self) -> int:
        """Run until ``num_updates`` (or ``max_updates``, or a stop signal). Returns an exit code."""
        stop_at = self.num_updates if self.max_updates is None else min(self.num_updates,
                                                                         self.update + self.max_updates)
        old = {}
        if self.is_main:
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    old[sig] = signal.signal(sig, self._on_signal)
                except ValueError:  # not the main thread
                    pass
        bar = None
        if self.log_enabled and self.cfg["log"]["progress"]:
            from tqdm import tqdm
            bar = tqdm(total=self.num_updates, initial=self.update, desc=f"pretrain {self.cfg.get('name')}",
                       unit="upd", dynamic_ncols=True)
        code = 0
        try:
            while self.update < stop_at:
                try:
                    m = self.train_update()
                except NonFiniteLoss as e:
                    print(f"alp pretrain: stopped at update {self.update}: {e}; the last good checkpoint "
                          f"({self._ckpt_path()}) is kept", flush=True)
                    return 3
                self.history.append(m)
                self._log(m)
                if bar is not None:
                    bar.update(1)
                    post = {"fps": f"{m['perf/fps']:.0f}"}
                    if "idm/accuracy" in m:
                        post["idm_acc"] = f"{m['idm/accuracy']:.2f}"
                    if "episode/coverage" in m:
                        post["cov"] = f"{m['episode/coverage']:.2f}"
                    bar.set_postfix(post)
                every = int(self.cfg["log"]["checkpoint_every"])
                collected = "collect/added" in m
                if (every and self.update % every == 0) or collected:
                    self.save_checkpoint()
                if ddp.any_rank(self._stop):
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
            for sig, h in old.items():
                signal.signal(sig, h)
        return code

    def _on_signal(self, signum, frame) -> None:
        if self._stop:  # a second signal: stop now
            raise KeyboardInterrupt
        print(f"\nalp pretrain: got signal {signum}; saving a checkpoint after this update", flush=True)
        self._stop = True

    def finish(self) -> None:
        if self.is_main:
            from alp.provenance import code_version

            if self.nets.representation is not None:
                export_representation(self.nets.representation, self.cfg, self.run_dir / "repr.pt",
                                      {"update": self.update, "frames": self.frames, "code_version": code_version()})
            if self.collector is not None:
                self.collector.writer.close()
            if self.frame_store is not None:
                self.frame_store.close()
            self._draw_map()

    def close(self) -> None:
        try:
            self.envs.close()
        finally:
            if self.tb is not None:
                self.tb.close()

    def _log(self, m: dict) -> None:
        if self.tb is None:
            return
        if self.update % max(1, int(self.cfg["log"]["interval"])) == 0:
            for k, v in m.items():
                if k != "update":
                    self.tb.add_scalar(k, v, self.frames)
        me = int(self.cfg["log"]["map_every"])
        if me and self.update % me == 0:
            self._draw_map()

    def _draw_map(self) -> None:
        if not self.last_trajectories or not self.is_main:
            return
        try:
            from alp.eval.maps import render_scene_maps
        except ImportError:
            return
        by_scene: dict[str, list] = {}
        for scene, poses in self.last_trajectories[-6:]:  # the latest finished episodes
            by_scene.setdefault(scene, []).append(poses)
        out = self.run_dir / "maps" / f"trajectories_update{self.update:06d}.png"
        out.parent.mkdir(parents=True, exist_ok=True)
        render_scene_maps(by_scene, out, trajectories=True,
                          title=f"{self.cfg.get('name')} update {self.update}: latest episodes")

    # ---- checkpoints ------------------------------------------------------------------
    def _ckpt_path(self) -> Path:
        return self.run_dir / (CHECKPOINT if self.rank == 0 else f"checkpoint.rank{self.rank}.pt")

    def save_checkpoint(self) -> None:
        frame_chunks = self.frame_store.flush() if self.frame_store is not None else None
        ckpt = {
            "update": self.update, "frames": self.frames, "config": self.cfg,
            "models": {k: m.state_dict() for k, m in self.nets.modules().items()},
            "ppo_optimizer": self.ppo.optimizer.state_dict() if self.ppo else None,
            "reward_optimizer": self.reward_trainer.optimizer.state_dict() if self.reward_trainer else None,
            "normalizer": self.normalizer.state_dict(),
            "storage": self.storage.state_dict(),
            "rng": {"torch": torch.get_rng_state(), "numpy_gen": self.np_rng.bit_generator.state,
                    "numpy_global": np.random.get_state(), "python": random.getstate()},
            "collector": self.collector.state_dict() if self.collector else None,
            "frame_chunks": frame_chunks,
            "action_log": np.concatenate(self.action_log) if self.action_log else
            np.zeros((0, self.num_envs), np.int8),
            "last_trajectories": self.last_trajectories,
            "code_version": self._code_version,
            "explorers": self.explorers.state_dict() if self.explorers is not None else None,
            "restarts": {"count": self.worker_restarts, "envs": sorted(self.restarted_envs),
                         "log": list(self.restart_log)},
        }
        atomic_save(ckpt, self._ckpt_path())

    def _load_checkpoint(self, ckpt: dict, obs) -> None:
        try:
            for k, m in self.nets.modules().items():
                m.load_state_dict(ckpt["models"][k])
        except (KeyError, RuntimeError) as e:
            raise UserError(f"--resume: the checkpoint's networks do not match this config's "
                            f"({_first_line(e)})") from None
        if self.ppo and ckpt["ppo_optimizer"]:
            self.ppo.optimizer.load_state_dict(ckpt["ppo_optimizer"])
        if self.reward_trainer and ckpt["reward_optimizer"]:
            self.reward_trainer.optimizer.load_state_dict(ckpt["reward_optimizer"])
        self.normalizer.load_state_dict(ckpt["normalizer"])
        self.update, self.frames = ckpt["update"], ckpt["frames"]
        actions = ckpt["action_log"]
        if self.cfg["log"]["replay_on_resume"] and len(actions):
            t0 = time.perf_counter()
            obs = self._replay(actions, [tuple(e) for e in (ckpt.get("restarts") or {}).get("log", [])])
            if self.log_enabled:
                print(f"alp pretrain: replayed {len(actions)} env steps in {time.perf_counter() - t0:.1f}s",
                      flush=True)
        self.action_log = [actions[i:i + self.T] for i in range(0, len(actions), self.T)]
        self.storage.load_state_dict(ckpt["storage"])
        if self.cfg["log"]["replay_on_resume"] and len(actions):
            if not np.array_equal(self._obs_tensor(obs).cpu().numpy(), self.storage.obs[0].cpu().numpy()):
                print("warning: replayed envs do not match the checkpoint; the run continues from new episodes "
                      "(not exactly as an uninterrupted run)", flush=True)
        else:
            self._set_first_obs(obs)  # fresh episodes: start the LSTM and masks from scratch
        self.last_trajectories = ckpt.get("last_trajectories", [])
        self.finished = []
        r = ckpt.get("restarts") or {}
        self.worker_restarts = int(r.get("count", 0))
        self.restarted_envs = set(r.get("envs", []))
        self.restart_log = [tuple(e) for e in r.get("log", [])]
        rng = ckpt["rng"]
        torch.set_rng_state(rng["torch"])
        self.np_rng.bit_generator.state = rng["numpy_gen"]
        np.random.set_state(rng["numpy_global"])
        random.setstate(rng["python"])
        if self.collector is not None and ckpt["collector"]:
            self.collector.load_state_dict(ckpt["collector"])
        self._frame_chunks = ckpt.get("frame_chunks") or 0
        if self.explorers is not None and ckpt.get("explorers"):  # after the replay, which rebuilt them
            self.explorers.load_state_dict(ckpt["explorers"])

    def _replay(self, actions: np.ndarray, restarts: list[tuple[int, int]] = ()):
        """Step the freshly reset envs through the recorded actions (episode bookkeeping
        included), killing a worker before the step at which the run lost it, so the same
        restart happens again."""
        kills: dict[int, list[int]] = {}
        for step, env in restarts:
            kills.setdefault(int(step), []).append(int(env))
        obs = None
        self._replaying = True
        try:
            for j, a in enumerate(actions):
                for env in kills.get(j, ()):
                    self.envs.kill_worker(env)
                obs, _, term, trunc, infos = self.envs.step(a.astype(np.int64))
                dones = np.logical_or(term, trunc)
                self._track_ids(infos)
                self._observe_step(infos, dones, 0, j)
        finally:
            self._replaying = False
        self.finished = []
        return obs


def pretrain(cfg: dict, run_dir: str | os.PathLike, resume: bool = False, max_updates: int | None = None,
             log: bool = True) -> tuple[int, Pretrainer]:
    """Build a :class:`Pretrainer`, run it, close it; returns (exit code, trainer)."""
    trainer = Pretrainer(cfg, run_dir, resume=resume, max_updates=max_updates, log=log)
    try:
        code = trainer.train()
    finally:
        trainer.close()
    return code, trainer
