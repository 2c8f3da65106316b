"""``alp eval-policy``: exploration coverage of a run's policy on fixed episodes.

Training-time coverage mixes the policy with the draw of scenes (each update sees other
scenes). This replays the *same* episodes for every policy: episode i of scene s starts
at ``eval_poses(scene, s, n, seed)[i]`` (the evaluation sets' pose sampler, with its own
seed) with engine seed i, and the policy samples its actions with a fixed torch seed. So
two runs, or one run's first and last policy (``--checkpoint start|final``), can be
compared episode by episode, on the train scenes or on the unseen test scenes.

Coverage is ``CoverageTracker``'s (share of reachable floor within 64 units of the
path), as logged during training. Each episode also counts its actions and how often an
action repeats the one before: a policy that keeps doing what it just did (a habit the
previous-action input and the recurrent state make easy) repeats more often than its
action shares alone would give (``repeat_rate`` against ``repeat_rate_if_independent``;
1/3 each for the uniform random policy), and ``one_action_episodes`` counts the episodes
it spent almost entirely on one action.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
import yaml
from tqdm import tqdm

from alp.errors import UserError
from alp.protocol import NUM_ACTIONS
from alp.rl import CHECKPOINTS


def run_config(path: Path) -> dict:
    """A run's saved config over today's defaults of its method and scale, so runs saved
    before a key existed (e.g. ``model.core``) load with that key's default; checked against
    the schema like any config, so a hand-edited or corrupt file fails in one line."""
    from alp.config import ConfigError, check_config, load_config, merge

    try:
        saved = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise UserError(f"cannot read {path} ({type(e).__name__}); valid: the config.yaml `alp pretrain` saved") \
            from None
    if not isinstance(saved, dict) or not isinstance(saved.get("name"), str):
        raise UserError(f"{path} is not a saved run config (no name: key); valid: the config.yaml `alp pretrain` saved")
    try:
        defaults = load_config(saved["name"], saved.get("scale"))
    except ConfigError:  # a config file that is gone or renamed: the saved one must be complete
        return check_config(saved)
    return check_config(merge(defaults, saved, strict=False))


def policy_from_run(run_dir: Path, cfg: dict, checkpoint: str):
    """The run's ActorCritic: as trained (``final``: ``checkpoint.pt``) or as initialised
    (``start``: the trainer's seeding reproduces its initial weights). None for ``random``."""
    from alp.rl.checkpoint import CHECKPOINT
    from alp.rl.networks import build_networks

    if cfg.method.policy in ("random", "map"):  # no network acts (map: see evaluate_policy)
        return None
    torch.manual_seed(cfg.seed)  # as Pretrainer, right before build_networks (cfg: run_config's, typed)
    nets = build_networks(cfg)
    if checkpoint == "final":
        path = run_dir / CHECKPOINT
        if not path.exists():
            raise UserError(f"no {CHECKPOINT} in {run_dir}; valid: a run dir of `alp pretrain`")
        try:
            blob = torch.load(path, map_location="cpu", weights_only=False)
            nets.actor_critic.load_state_dict(blob["models"]["actor_critic"])
        except (KeyError, RuntimeError, EOFError, OSError) as e:
            raise UserError(f"{path} is not a readable pretraining checkpoint: {e}") from None
    return nets.actor_critic.eval()


def evaluate_policy(run_dir: str | os.PathLike, split: str = "train", episodes_per_scene: int = 2,
                    checkpoint: str = "final", seed: int = 12345, max_steps: int | None = None,
                    progress: bool = True) -> dict:
    """Run the fixed episodes; returns ``{"mean", "episodes": [{scene, index, coverage}], ...}``
    and keeps the paths for pictures under ``"trajectories"``."""
    # imported here, where they are needed: importing this module stays light
    from alp.envs.scenes import scene_label
    from alp.explore.map_explorer import ExplorerPool

    run_dir = Path(run_dir)
    if checkpoint not in CHECKPOINTS:
        raise UserError(f"--checkpoint {checkpoint!r}; valid: {', '.join(CHECKPOINTS)}")
    cfg_path = run_dir / "config.yaml"
    if not cfg_path.exists():
        raise UserError(f"no config.yaml in {run_dir}; valid: a run dir of `alp pretrain`")
    cfg = run_config(cfg_path)
    torch.set_num_threads(cfg.torch_threads)  # batch-1 steps: more threads only contend
    ac = policy_from_run(run_dir, cfg, checkpoint)
    explorers = None
    if cfg.method.policy == "map":  # the occupancy-map explorer has no checkpointed weights
        explorers = ExplorerPool(1, cfg.explorer.to_dict() if cfg.explorer else None)
    steps = int(max_steps or cfg.env.max_steps)
    occupancy = {}  # map explorer: its map of each scene's first episode, for a picture

    def on_episode(scene: str, index: int, path: np.ndarray) -> None:
        if explorers is not None and index == 0:
            occupancy[scene] = (explorers.explorers[0].map, path[:, :2])

    out = evaluate_actor(ac, cfg.env.to_dict(), split, episodes_per_scene, seed, steps, explorers, progress,
                         f"eval-policy {cfg.name} {checkpoint} {scene_label(split)}", on_episode)
    return {"run": str(run_dir), "method": cfg.name, "checkpoint": checkpoint, **out, "occupancy": occupancy}


def fixed_episodes(split: str | list[str], episodes_per_scene: int, seed: int) -> list[tuple[str, int, dict]]:
    """eval-policy's fixed episodes as ``(scene, index, reset options)``: episode i of the s-th
    scene of ``split`` starts at ``eval_poses(scene, s, n, seed)[i]`` with engine seed i, so
    ``env.reset(options=options)`` gives every policy, of any library, the same episodes."""
    from alp.data.collect_eval import eval_poses
    from alp.envs.scenes import resolve_scenes

    return [(spec.name, i, {"scene": spec.name, "pose": pose, "engine_seed": i})
            for s, spec in enumerate(resolve_scenes(split))
            for i, pose in enumerate(eval_poses(spec.name, s, episodes_per_scene, seed))]


def episode_record(scene: str, index: int, path: np.ndarray, actions: np.ndarray) -> dict:
    """One episode's entry: its coverage (``CoverageTracker`` over the path of poses ``[L, 3]``,
    start included), steps, action counts and repeats (``actions`` ``[L - 1]`` int)."""
    from alp.eval.maps import CoverageTracker

    tracker = CoverageTracker(scene)
    for p in path:
        tracker.update(p)
    actions = np.asarray(actions, dtype=np.int64)
    return {"scene": scene, "index": index, "start": [float(v) for v in path[0]], "coverage": tracker.coverage,
            "steps": len(path) - 1, "actions": np.bincount(actions, minlength=NUM_ACTIONS).tolist(),
            "repeats": int((actions[1:] == actions[:-1]).sum())}


def evaluate_episodes(env, play, split: str | list[str] = "train", episodes_per_scene: int = 2, seed: int = 12345,
                      progress: bool = True, desc: str = "eval-policy", on_episode=None) -> dict:
    """The fixed episodes (``fixed_episodes``) in ``env`` (a ``DoomEnv``), each acted by
    ``play(obs, info) -> (path [L, 3], actions [L - 1])`` from the episode's first frame;
    ``on_episode(scene, index, path)`` is called after each. Returns the summary
    (``mean``, ``sem``, action stats), the ``episodes`` and their ``trajectories``."""
    from alp.envs.scenes import resolve_scenes, scene_label

    episodes, trajectories = [], {}
    todo = fixed_episodes(split, episodes_per_scene, seed)
    with tqdm(total=len(todo), desc=desc, unit="ep", disable=not progress) as bar, torch.no_grad():
        for scene, i, options in todo:
            obs, info = env.reset(options=options)
            path, actions = play(obs, info)
            if on_episode is not None:
                on_episode(scene, i, path)
            episodes.append(episode_record(scene, i, path, actions))
            trajectories.setdefault(scene, []).append(path)
            bar.update(1)
    cov = np.array([e["coverage"] for e in episodes])
    # "split": a short name (the split's, or "36 scenes"); "scenes": every map, in order.
    return {"split": scene_label(split), "scenes": [s.name for s in resolve_scenes(split)],
            "seed": seed, "episodes_per_scene": episodes_per_scene,
            "max_steps": env.unwrapped.max_steps,
            "mean": float(cov.mean()), "sem": float(cov.std(ddof=1) / np.sqrt(len(cov))) if len(cov) > 1 else 0.0,
            **action_stats(episodes), "episodes": episodes, "trajectories": trajectories}


def evaluate_actor(actor_critic, env_cfg: dict | None = None, split: str | list[str] = "train",
                   episodes_per_scene: int = 2, seed: int = 12345, max_steps: int = 512, explorers=None,
                   progress: bool = True, desc: str = "eval-policy", on_episode=None) -> dict:
    """``evaluate_episodes`` acted by the trainer's ``Actor``: ``actor_critic`` (None with no
    ``explorers``: the uniform random policy of ``method.policy=random``), its action
    sampling seeded by ``seed`` (torch for a learned policy, numpy for the random one)."""
    from alp.envs.doom_env import make_env
    from alp.rl.sampler import Actor

    # The fixed episodes give every start pose, so the run's start redraw (env.start_min_instances,
    # which needs labels) plays no part here; without labels it would be refused.
    env = make_env({**(env_cfg or {}), "scenes": split, "labels": explorers is not None, "max_steps": max_steps,
                    "start_min_instances": 0})
    torch.manual_seed(seed)  # the learned policy's action sampling
    actor = Actor(actor_critic, np.random.default_rng(seed), explorers)  # the rng draws the random policy's actions
    try:
        return evaluate_episodes(env, lambda obs, info: run_episode(env, actor, obs, info, max_steps), split,
                                 episodes_per_scene, seed, progress, desc, on_episode)
    finally:
        env.close()


def play_callable(env, act):
    """A ``play`` for ``evaluate_episodes`` from ``act(obs) -> action`` (any library's policy:
    ``obs`` is what ``env`` returns), acting until the episode ends."""
    def play(obs, info) -> tuple[np.ndarray, np.ndarray]:
        path, actions = [info["pose"]], []
        while True:
            a = int(act(obs))
            obs, _, term, trunc, info = env.step(a)
            path.append(info["pose"])
            actions.append(a)
            if term or trunc:
                return np.stack(path), np.asarray(actions, dtype=np.int64)
    return play


def action_stats(episodes: list[dict], one_action: float = 0.8) -> dict:
    """Pooled over episodes: each action's share; the share of steps that repeat the previous
    action, against what a memoryless policy with the same shares would repeat (sum of the
    squared shares); and how many episodes one action takes more than ``one_action`` of (a
    policy that locks into spinning or running in some episodes)."""
    if not episodes:
        return {}
    counts = np.array([e["actions"] for e in episodes], dtype=float)  # [E, A]
    transitions = counts.sum() - len(episodes)  # each episode's steps minus one
    if transitions <= 0:
        return {}
    shares = counts.sum(0) / counts.sum()
    return {"action_shares": shares.round(4).tolist(),
            "repeat_rate": round(sum(e["repeats"] for e in episodes) / float(transitions), 4),
            "repeat_rate_if_independent": round(float((shares ** 2).sum()), 4),
            "one_action_episodes": int((counts.max(1) > one_action * counts.sum(1)).sum())}


def run_episode(env, actor, obs: dict, info: dict, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Act in one env (just reset to ``obs``, ``info``) for up to ``steps`` steps with the
    trainer's acting convention (``alp.rl.sampler.Actor``); returns the path of poses ``[L, 3]``
    (start included) and the actions taken ``[L - 1]`` (int)."""
    path, actions = [info["pose"]], []
    actor.episode_start(0, info.get("depth"), info["pose"])
    prev, mask, state = actor.first_inputs(1)
    for _ in range(steps):
        feats = actor.encode(torch.from_numpy(np.ascontiguousarray(obs["rgb"]))[None])
        action, _, _, state = actor.act(feats, prev, state, mask, slice(0, 1))
        obs, _, term, trunc, info = env.step(int(action[0]))
        path.append(info["pose"])
        actions.append(int(action[0]))
        actor.observe(0, info.get("depth"), info["pose"], info.get("blocked"))  # the last frame too (its map)
        if term or trunc:
            break
        prev, mask = actor.next_inputs(action, torch.zeros(1))
    return np.stack(path), np.asarray(actions, dtype=np.int64)


def paired(a: dict, b: dict) -> dict:
    """Mean difference a - b over the episodes both evaluated (same scene, index and start)."""
    def key(e):
        return e["scene"], e["index"], tuple(e.get("start", ()))

    kb = {key(e): e["coverage"] for e in b["episodes"]}
    d = np.array([e["coverage"] - kb[key(e)] for e in a["episodes"] if key(e) in kb])
    if len(d) == 0:
        raise UserError("the two evaluations share no episodes (other split, seed or episodes per scene)")
    return {"pairs": int(len(d)), "mean_diff": float(d.mean()),
            "se": float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else 0.0, "a_better": int((d > 0).sum())}
