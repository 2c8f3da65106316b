"""Environment throughput, measured as ``alp bench env`` reports it (``alp.cli.bench``):
a bare ViZDoom loop, :class:`~alp.envs.doom_env.DoomEnv` and the vector env on the same
random-action paths, alone or stepped alternately so that both see the same machine load.
Each function returns steps per second.
"""
from __future__ import annotations

import time

import numpy as np


def trajectory(steps: int, resolution: str, seed: int) -> tuple[tuple, list[int], list[tuple[int, int]]]:
    """A random-action path of our env from a random start: (start pose, actions, warp targets)."""
    from alp.envs.doom_env import DoomEnv

    env = DoomEnv(scenes="freedoom2:MAP01", resolution=resolution, max_steps=10**9, seed=seed)
    start = tuple(env._pose)
    rng = np.random.default_rng(seed)
    actions = [int(a) for a in rng.integers(0, 3, steps)]
    targets = []
    for a in actions:
        _, _, _, _, info = env.step(a)
        targets.append((int(round(info["pose"][0])), int(round(info["pose"][1]))))
    env.close()
    return start, actions, targets


def _raw_game(start, resolution: str, labels: bool = True):
    """A bare DoomGame on MAP01 with RGB (and depth and labels), placed at ``start``."""
    import vizdoom

    from alp.envs.scenes import resolve_scene
    from alp.envs.vizdoom_game import make_game, new_episode

    x, y, h = start
    g = make_game(resolve_scene("freedoom2:MAP01"), resolution, depth=labels, labels=labels, info=False, seed=0)
    new_episode(g)  # god mode and frozen monsters, as DoomEnv (protocol v2 maps have zombies and imps)
    g.make_action([0, 0], 8)
    g.send_game_command(f"warp {int(round(x))} {int(round(y))}")
    g.make_action([0, (g.get_game_variable(vizdoom.GameVariable.ANGLE) - h + 180) % 360 - 180], 1)
    return g


def _raw_step(g, a: int, target: tuple[int, int]) -> None:
    """One agent action the plain way: the same delta button for turns, a warp to where
    our env went for forward; then read every buffer."""
    if a == 0:
        g.send_game_command(f"warp {target[0]} {target[1]}")
        g.make_action([0, 0], 1)
    else:
        g.make_action([0, -30.0 if a == 1 else 30.0], 1)
    st = g.get_state()
    _ = (st.screen_buffer, st.depth_buffer, st.labels_buffer, st.labels)


def raw_vizdoom_steps(path, resolution: str, labels: bool = True) -> float:
    """A bare ViZDoom loop over the same path: same map, resolution and buffers, one tic
    per action. It renders exactly our frames, so the gap to our env is our overhead
    (collision test, labels, depth, API)."""
    start, actions, targets = path
    g = _raw_game(start, resolution, labels)
    t0 = time.perf_counter()
    for a, tgt in zip(actions, targets):
        _raw_step(g, a, tgt)
    dt = time.perf_counter() - t0
    g.close()
    return len(actions) / dt


def env_steps(path, resolution: str, labels: bool = True, read_labels: bool = False) -> float:
    from alp.envs.doom_env import DoomEnv

    (x, y, h), actions, _ = path
    env = DoomEnv(scenes="freedoom2:MAP01", resolution=resolution, max_steps=10**9, labels=labels)
    env.reset(options={"pose": (x, y, h)})
    t0 = time.perf_counter()
    for a in actions:
        info = env.step(a)[4]
        if read_labels:  # decode depth, masks and boxes (otherwise done only on access)
            info["depth"]
    dt = time.perf_counter() - t0
    env.close()
    return len(actions) / dt


def interleaved(path, resolution: str) -> tuple[float, float]:
    """Raw loop and DoomEnv stepped alternately, one step each, on the same path: both
    see the same machine load at every instant (this machine is shared and noisy).
    Returns (raw steps/s, env steps/s)."""
    from alp.envs.doom_env import DoomEnv

    (x, y, h), actions, targets = path
    env = DoomEnv(scenes="freedoom2:MAP01", resolution=resolution, max_steps=10**9)
    env.reset(options={"pose": (x, y, h)})
    g = _raw_game((x, y, h), resolution)
    t_env = t_raw = 0.0
    clock = time.perf_counter
    for a, (tx, ty) in zip(actions, targets):
        t0 = clock()
        env.step(a)
        t1 = clock()
        _raw_step(g, a, (tx, ty))
        t2 = clock()
        t_env += t1 - t0
        t_raw += t2 - t1
    env.close()
    g.close()
    return len(actions) / t_raw, len(actions) / t_env


def vec_steps(seconds: float, resolution: str, seed: int, workers: int) -> float:
    from alp.envs import make_vector_env

    # Episodes are long so that resets (a level reload) weigh as little as in the
    # single-env path above.
    venv = make_vector_env({"scenes": "freedoom2:MAP01", "resolution": resolution, "max_steps": 10**9}, workers,
                           seed=seed)
    venv.reset()
    rng = np.random.default_rng(seed)
    for _ in range(20):  # warm-up
        venv.step(rng.integers(0, 3, workers))
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        venv.step(rng.integers(0, 3, workers))
        n += workers
    dt = time.perf_counter() - t0
    venv.close()
    return n / dt


def vec_interleaved(steps: int, resolution: str, seed: int, workers: int) -> tuple[float, float]:
    """A DoomVectorEnv with ``workers`` workers and an in-process DoomEnv stepped
    alternately (one vector step, then one env step), so both see the same machine load at
    every instant; returns (vector env steps/s counting every worker's step, DoomEnv steps/s).
    The vector workers are idle while the in-process env steps, and the other way round."""
    from alp.envs import make_vector_env
    from alp.envs.doom_env import DoomEnv

    cfg = {"scenes": "freedoom2:MAP01", "resolution": resolution, "max_steps": 10**9}
    venv = make_vector_env(cfg, workers, seed=seed)
    env = DoomEnv(scenes="freedoom2:MAP01", resolution=resolution, max_steps=10**9, seed=seed)
    try:
        venv.reset()
        env.reset()
        rng = np.random.default_rng(seed)
        acts = rng.integers(0, 3, (steps + 20, workers))
        for a in acts[:20]:  # warm-up
            venv.step(a)
            env.step(int(a[0]))
        t_vec = t_env = 0.0
        clock = time.perf_counter
        for a in acts[20:]:
            t0 = clock()
            venv.step(a)
            t1 = clock()
            env.step(int(a[0]))
            t2 = clock()
            t_vec += t1 - t0
            t_env += t2 - t1
    finally:
        venv.close()
        env.close()
    return steps * workers / t_vec, steps / t_env
