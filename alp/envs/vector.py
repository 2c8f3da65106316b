"""N DoomEnvs in worker processes, observations in shared memory, dead workers restarted.

Why not ``gymnasium.vector.AsyncVectorEnv``: it has the shared-memory pipe design we
want but cannot replace a worker that dies (ViZDoom crashes with many processes and
grows memory in long runs, #355/#484); the whole vector env is then lost. Here a dead
worker is restarted, its episode reset, and the other workers carry on.

API (gymnasium ``VectorEnv``, autoreset mode SAME_STEP): ``step`` returns the first
observation of the next episode for an env whose episode just ended, with its last
pose in ``info["final_pose"]``. ``infos`` is a dict of arrays over envs: ``pose``
[N, 3], ``scene``, ``episode_id``, ``step``, ``blocked``, ``objects`` (object array of
lists), ``episode_end``, ``worker_restarted``; with labels: ``depth`` [N, H, W] metres
and ``instances`` [N, H, W].
"""
from __future__ import annotations

import multiprocessing as mp
import time
import traceback
from typing import Any

import gymnasium as gym
import numpy as np

from alp.envs.doom_env import make_env
from alp.envs.lifetime import die_with_parent

_BUFFERS = {"rgb": np.uint8, "depth": np.float32, "instances": np.int32}


def _views(shared: dict, shapes: dict, i: int | None = None) -> dict[str, np.ndarray]:
    out = {}
    for k, arr in shared.items():
        v = np.frombuffer(arr, dtype=_BUFFERS[k]).reshape(shapes[k])
        out[k] = v if i is None else v[i]
    return out


def _child_pids(pid: int) -> list[int]:
    """Child processes of ``pid`` (Linux /proc; empty elsewhere). ViZDoom runs its engine
    as a child process, which outlives a worker that is killed."""
    import glob

    out = []
    for f in glob.glob(f"/proc/{pid}/task/*/children"):
        try:
            out += [int(x) for x in open(f).read().split()]
        except OSError:
            pass
    return out


def _worker(index: int, env_cfg: dict, seed: int, pipe, shared: dict, shapes: dict) -> None:
    import signal

    # Ctrl-C in a terminal reaches the whole process group: let the parent decide
    # (checkpoint, then close us) instead of workers dying mid-step.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Die with the parent, even when it is killed without closing us (SIGKILL, a crash);
    # our engine then dies with us (alp.envs.lifetime).
    die_with_parent()
    buf = _views(shared, shapes, index)
    env = None
    try:
        env = make_env(env_cfg)

        def publish(obs, info, end=False, term=False, trunc=False, final_pose=None):
            """Write arrays to shared memory; return a compact tuple for the pipe (plain
            Python scalars pickle several times faster than a dict holding arrays)."""
            buf["rgb"][...] = obs["rgb"]
            objects = ()
            if "depth" in buf:
                buf["depth"][...] = info["depth"]
                buf["instances"][...] = info["instances"]
                objects = tuple((o["object_id"], o["category_id"], o["thing"], tuple(o["bbox"])) for o in info["objects"])
            pose = tuple(float(v) for v in info["pose"])
            fp = None if final_pose is None else tuple(float(v) for v in final_pose)
            return (pose, info["scene"], info["episode_id"], info["step"], bool(info["blocked"]), end, term, trunc,
                    fp, objects)

        first = True
        while True:
            cmd, arg = pipe.recv()
            if cmd == "reset":
                obs, info = env.reset(seed=seed if first else None, options=arg)
                first = False
                pipe.send(("ok", publish(obs, info)))
            elif cmd == "step":
                obs, rew, term, trunc, info = env.step(arg)
                final_pose = None
                if term or trunc:
                    final_pose = info["pose"]
                    obs, info = env.reset()
                pipe.send(("ok", publish(obs, info, bool(term or trunc), bool(term), bool(trunc), final_pose)))
            elif cmd == "crash":  # for tests: die the way a segfaulting ViZDoom does
                import os

                os._exit(1)
            elif cmd == "close":
                break
    except (KeyboardInterrupt, EOFError):
        pass
    except Exception:
        try:
            pipe.send(("error", traceback.format_exc()))
        except Exception:
            pass
    finally:
        if env is not None:
            env.close()


class DoomVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` DoomEnvs; worker ``i`` is seeded with ``seed + i``.

    A worker that dies (ViZDoom can segfault) is replaced by a fresh one with the same seed
    that starts the next episode of the dead one's sequence (``DoomEnv.reset``'s
    ``episode`` option): the scenes and starts stay those of an uninterrupted run, and a
    replay that kills the worker at the same step reproduces the restart exactly.
    """

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}

    def __init__(self, env_cfg: dict, num_envs: int, seed: int = 0, context: str = "spawn", timeout: float = 120.0):
        probe = make_env(env_cfg)  # validates the config here, with a clear error, and gives spaces
        self.single_observation_space = probe.observation_space
        self.single_action_space = probe.action_space
        self.labels = probe.labels
        probe.close()
        self.num_envs = int(num_envs)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.spaces.MultiDiscrete([3] * self.num_envs)
        self.env_cfg, self.seed, self.timeout = dict(env_cfg), int(seed), timeout
        self._ctx = mp.get_context(context)
        h, w, _ = self.single_observation_space["rgb"].shape
        self._shapes = {"rgb": (self.num_envs, h, w, 3)}
        if self.labels:
            self._shapes.update(depth=(self.num_envs, h, w), instances=(self.num_envs, h, w))
        self._shared = {k: self._ctx.RawArray("b", int(np.prod(s)) * np.dtype(_BUFFERS[k]).itemsize)
                        for k, s in self._shapes.items()}
        self._bufs = _views(self._shared, self._shapes)
        self.restarts = np.zeros(self.num_envs, dtype=np.int64)
        self._last_episode = np.full(self.num_envs, -1, dtype=np.int64)  # per worker, for restarts
        self._sent: dict[int, bool] = {}  # env -> whether its step command went out (False: dead pipe)
        self._procs: list = [None] * self.num_envs
        self._engine_pids: list[list[int]] = [[] for _ in range(self.num_envs)]
        self._pipes: list = [None] * self.num_envs
        for i in range(self.num_envs):
            self._start(i)
        self.closed = False

    # ---- workers --------------------------------------------------------------------
    def _start(self, i: int) -> None:
        parent, child = self._ctx.Pipe()
        seed = self.seed + i
        p = self._ctx.Process(target=_worker, args=(i, self.env_cfg, seed, child, self._shared, self._shapes),
                              daemon=True, name=f"alp-doom-{i}")
        p.start()
        child.close()
        self._procs[i], self._pipes[i] = p, parent

    def _recv(self, i: int) -> tuple[str, Any]:
        pipe = self._pipes[i]
        try:
            # Poll in slices and check the process: a killed worker's pipe does not
            # reach EOF while its ViZDoom engine (which inherited the pipe) lives on.
            deadline = time.monotonic() + self.timeout
            while not pipe.poll(0.05):
                if not self._procs[i].is_alive() or time.monotonic() > deadline:
                    return "dead", None
            status, msg = pipe.recv()
        except (EOFError, ConnectionResetError, BrokenPipeError, OSError):
            return "dead", None
        if status != "ok":
            return status, msg
        if not self._engine_pids[i]:
            self._engine_pids[i] = _child_pids(self._procs[i].pid)
        pose, scene, ep, step, blocked, end, term, trunc, fp, objects = msg
        return "ok", {"pose": pose, "scene": scene, "episode_id": ep, "step": step, "blocked": blocked,
                      "episode_end": end, "terminated": term, "truncated": trunc,
                      "final_pose": fp if fp is not None else (np.nan, np.nan, np.nan),
                      "objects": [{"object_id": o[0], "category_id": o[1], "thing": o[2], "bbox": list(o[3])}
                                  for o in objects]}

    def _send(self, i: int, msg) -> bool:
        try:
            self._pipes[i].send(msg)
            return True
        except (BrokenPipeError, ConnectionResetError, OSError):
            return False

    def _restart(self, i: int) -> dict:
        p = self._procs[i]
        if p is not None and p.is_alive():
            p.kill()
        if p is not None:
            p.join(timeout=5)
        self._kill_engines(i)
        self.restarts[i] += 1
        self._start(i)
        self._send(i, ("reset", {"episode": int(self._last_episode[i]) + 1}))
        status, info = self._recv(i)
        if status != "ok":
            raise RuntimeError(f"worker {i} failed again after a restart: {info}")
        info.update(episode_end=True, worker_restarted=True, truncated=True)
        return info

    def _gather(self, results: list[dict], idx: slice = slice(None)) -> dict[str, Any]:
        """Infos of the envs ``idx`` (all by default), from their workers' results."""
        n = len(results)
        self._last_episode[idx] = [r["episode_id"] for r in results]
        infos: dict[str, Any] = {
            "pose": np.array([r["pose"] for r in results], dtype=np.float64),
            "scene": np.array([r["scene"] for r in results], dtype=object),
            "episode_id": np.array([r["episode_id"] for r in results]),
            "step": np.array([r["step"] for r in results]),
            "blocked": np.array([r.get("blocked", False) for r in results]),
            "episode_end": np.array([r.get("episode_end", False) for r in results]),
            "worker_restarted": np.array([r.get("worker_restarted", False) for r in results]),
            "final_pose": np.array([r["final_pose"] for r in results], dtype=np.float64),
        }
        objects = np.empty(n, dtype=object)
        for i, r in enumerate(results):
            objects[i] = r.get("objects", [])
        infos["objects"] = objects
        if self.labels:
            # Copies: the shared buffers are overwritten by the next step.
            infos["depth"] = self._bufs["depth"][idx].copy()
            infos["instances"] = self._bufs["instances"][idx].copy()
        return infos

    # ---- VectorEnv API ---------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.seed = int(seed)
            for i in range(self.num_envs):  # re-seed: fresh workers with the new seeds
                self._procs[i].kill()
                self._procs[i].join(timeout=5)
                self._kill_engines(i)
                self._start(i)
        results = []
        for i in range(self.num_envs):
            self._send(i, ("reset", options))
        for i in range(self.num_envs):
            status, info = self._recv(i)
            if status == "error":
                raise RuntimeError(f"worker {i} failed:\n{info}")
            results.append(info if status == "ok" else self._restart(i))
        return {"rgb": self._bufs["rgb"].copy()}, self._gather(results)

    def step(self, actions):
        self.step_send(actions)
        return self.step_recv()

    # Stepping a subset: Sample Factory's double-buffered sampling steps one half of the
    # envs while the policy acts for the other half. step_send returns at once (the
    # workers run in their own processes); step_recv waits for those same envs.
    def step_send(self, actions, idx: slice = slice(None)) -> None:
        """Send ``actions`` (one per env of ``idx``, a slice of the env indices)."""
        envs = range(self.num_envs)[idx]
        actions = np.asarray(actions).reshape(len(envs))
        for i, a in zip(envs, actions):
            self._sent[i] = self._send(i, ("step", int(a)))

    def step_recv(self, idx: slice = slice(None)):
        """Results of the envs ``idx`` (obs, rewards, terminated, truncated, infos), each of their length."""
        results = []
        for i in range(self.num_envs)[idx]:
            if i not in self._sent:
                raise RuntimeError(f"step_recv: env {i} has no step in flight (call step_send first)")
            status, info = self._recv(i) if self._sent.pop(i) else ("dead", None)
            if status == "error":
                raise RuntimeError(f"worker {i} failed:\n{info}")
            results.append(info if status == "ok" else self._restart(i))
        infos = self._gather(results, idx)
        rewards = np.zeros(len(results), dtype=np.float32)  # the simulator gives none; rewards are intrinsic
        terminated = np.array([r.get("terminated", False) for r in results])
        truncated = np.array([r.get("truncated", False) for r in results])
        return {"rgb": self._bufs["rgb"][idx].copy()}, rewards, terminated, truncated, infos

    def _kill_engines(self, i: int) -> None:
        import os
        import signal

        for pid in self._engine_pids[i]:
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        self._engine_pids[i] = []

    def engine_pids(self) -> list[list[int]]:
        """ViZDoom engine processes of each worker."""
        return [list(p) for p in self._engine_pids]

    def kill_worker(self, i: int) -> None:
        """Kill worker ``i`` abruptly (SIGKILL), as a crash would; for tests and drills."""
        self._procs[i].kill()
        self._procs[i].join(timeout=5)

    def worker_pids(self) -> list[int]:
        return [p.pid for p in self._procs]

    def close_extras(self, **kwargs):
        for i in range(self.num_envs):
            self._send(i, ("close", None))
        for i, p in enumerate(self._procs):
            if p is not None:
                p.join(timeout=5)
                if p.is_alive():
                    p.kill()
                    p.join(timeout=5)
                    self._kill_engines(i)
        self.closed = True
