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
and ``instances`` [N, H, W]. Observations are ``{"rgb": [N, H, W, 3]}``, or the bare
``[N, H, W, 3]`` array with ``obs="rgb"`` in the env config. Rewards are 0 (see ``DoomEnv``).
``gymnasium.make_vec("alp/Doom-v0", num_envs=N, vectorization_mode="vector_entry_point")``
builds this class (``alp.envs.vector_entry_point``).
"""
from __future__ import annotations

import multiprocessing as mp
import time
import traceback
from typing import Any

import gymnasium as gym
import numpy as np

from alp.envs.doom_env import StepInfo, make_env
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


# ---- the step protocol (issue 10) --------------------------------------------------
# A step is two semaphore posts and no pickling: the parent writes the command and action
# into the worker's slot of a shared array and posts ``go``; the worker writes the step's
# scalars into its slot of ``res`` (and the frame into shared memory) and posts ``done``.
# Measured here, a pipe round trip with pickled tuples cost ~60 us plus ~40 us of
# (un)pickling and dict building per env step; semaphores are futexes. The pipe remains for
# the rare, variable-size messages: reset options, errors, and the objects of a label read.
# Labels are decoded in the worker only when the parent reads them (``StepInfo``): a
# rollout that does not collect pays nothing for them, as with an in-process env.
CMD_STEP, CMD_RESET, CMD_LABELS, CMD_CLOSE, CMD_CRASH = range(5)
OK, ERROR = 1.0, -1.0
# res slot: status, pose (3), final pose (3), episode_id, step, blocked, end, terminated, truncated
RES = 13
SCENE_BYTES = 128


def _worker(index: int, env_cfg: dict, seed: int, pipe, shared: dict, shapes: dict, ctl, res, scenes,
            go, done, nice: int = 0) -> None:
    import os
    import signal

    if nice:
        os.nice(nice)  # before the engine starts: it inherits the increment

    # Ctrl-C in a terminal reaches the whole process group: let the parent decide
    # (checkpoint, then close us) instead of workers dying mid-step.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Die with the parent, even when it is killed without closing us (SIGKILL, a crash);
    # our engine then dies with us (alp.envs.lifetime).
    die_with_parent()
    buf = _views(shared, shapes, index)
    ctl_v = np.frombuffer(ctl, dtype=np.int64).reshape(-1, 2)[index]
    res_v = np.frombuffer(res, dtype=np.float64).reshape(-1, RES)[index]
    scene_v = np.frombuffer(scenes, dtype=np.uint8).reshape(-1, SCENE_BYTES)[index]
    parent = os.getppid()
    env = None
    info: dict = {}
    try:
        env = make_env(env_cfg)

        def publish(obs, info, end=False, term=False, trunc=False, final_pose=None):
            """Frame to shared memory, the step's scalars to this worker's ``res`` slot."""
            buf["rgb"][...] = obs["rgb"]
            name = str(info["scene"]).encode()[:SCENE_BYTES]
            if bytes(scene_v[:len(name) + 1]) != name + b"\0":
                scene_v[:] = 0
                scene_v[:len(name)] = np.frombuffer(name, np.uint8)
            fp = (np.nan, np.nan, np.nan) if final_pose is None else final_pose
            res_v[1:] = (*info["pose"], *fp, info["episode_id"], info["step"], bool(info["blocked"]), end, term,
                         trunc)
            res_v[0] = OK

        first = True
        while True:
            while not go.acquire(timeout=1.0):
                if os.getppid() != parent:  # the parent died without closing us
                    return
            cmd, arg = int(ctl_v[0]), int(ctl_v[1])
            if cmd == CMD_STEP:
                obs, rew, term, trunc, info = env.step(arg)
                final_pose = None
                if term or trunc:
                    final_pose = info["pose"]
                    obs, info = env.reset()
                publish(obs, info, bool(term or trunc), bool(term), bool(trunc), final_pose)
            elif cmd == CMD_RESET:
                obs, info = env.reset(seed=seed if first else None, options=pipe.recv())
                first = False
                publish(obs, info)
            elif cmd == CMD_LABELS:  # decode this step's labels (lazy in DoomEnv too)
                buf["depth"][...] = info["depth"]
                buf["instances"][...] = info["instances"]
                pipe.send(tuple((o["object_id"], o["category_id"], o["thing"], tuple(o["bbox"]))
                                for o in info["objects"]))
                res_v[0] = OK
            elif cmd == CMD_CRASH:  # for tests: die the way a segfaulting ViZDoom does
                os._exit(1)
            elif cmd == CMD_CLOSE:
                break
            done.release()
    except (KeyboardInterrupt, EOFError):
        pass
    except Exception:
        try:
            pipe.send(traceback.format_exc())
            res_v[0] = ERROR
            done.release()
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

    def __init__(self, env_cfg: dict, num_envs: int, seed: int = 0, context: str = "spawn", timeout: float = 120.0,
                 nice: int = 0):
        probe = make_env(env_cfg)  # validates the config here, with a clear error, and gives spaces
        self.single_observation_space = probe.observation_space
        self.single_action_space = probe.action_space
        self.labels = probe.labels
        # obs="rgb": the batch of frames itself instead of {"rgb": frames}; the workers always
        # hand the parent a frame (shared memory), so only the parent's wrapping differs.
        self.obs = probe.obs
        probe.close()
        self.num_envs = int(num_envs)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.spaces.MultiDiscrete([3] * self.num_envs)
        self.env_cfg, self.seed, self.timeout = {**env_cfg, "obs": "dict"}, int(seed), timeout
        if not 0 <= int(nice) <= 19:
            raise ValueError(f"nice={nice}: the workers' nice increment must be 0-19")
        # how much nicer than us the workers (and the engines they start, which inherit it) run:
        # scheduling only, the same frames come out (Pretrainer sets it with ppo.overlap)
        self.nice = int(nice)
        self._ctx = mp.get_context(context)
        h, w, _ = (probe.observation_space if self.obs == "rgb" else probe.observation_space["rgb"]).shape
        self._shapes = {"rgb": (self.num_envs, h, w, 3)}
        if self.labels:
            self._shapes.update(depth=(self.num_envs, h, w), instances=(self.num_envs, h, w))
        self._shared = {k: self._ctx.RawArray("b", int(np.prod(s)) * np.dtype(_BUFFERS[k]).itemsize)
                        for k, s in self._shapes.items()}
        self._bufs = _views(self._shared, self._shapes)
        N = self.num_envs
        self._ctl_raw = self._ctx.RawArray("b", N * 2 * 8)           # [N, 2] int64: command, action
        self._res_raw = self._ctx.RawArray("b", N * RES * 8)         # [N, RES] float64: step scalars
        self._scene_raw = self._ctx.RawArray("b", N * SCENE_BYTES)   # [N, SCENE_BYTES] scene names
        self._ctl = np.frombuffer(self._ctl_raw, dtype=np.int64).reshape(N, 2)
        self._res = np.frombuffer(self._res_raw, dtype=np.float64).reshape(N, RES)
        self._scene_bytes = np.frombuffer(self._scene_raw, dtype=np.uint8).reshape(N, SCENE_BYTES)
        self._go: list = [None] * N
        self._done: list = [None] * N
        self._generation = np.zeros(N, dtype=np.int64)  # steps taken, to refuse stale label reads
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
        # fresh semaphores per worker start: a killed worker may have left a count behind
        self._go[i], self._done[i] = self._ctx.Semaphore(0), self._ctx.Semaphore(0)
        p = self._ctx.Process(target=_worker, args=(i, self.env_cfg, seed, child, self._shared, self._shapes,
                                                    self._ctl_raw, self._res_raw, self._scene_raw, self._go[i],
                                                    self._done[i], self.nice),
                              daemon=True, name=f"alp-doom-{i}")
        p.start()
        child.close()
        self._procs[i], self._pipes[i] = p, parent

    def _recv(self, i: int) -> tuple[str, Any]:
        """Wait for worker ``i``'s answer: ("ok", its step scalars), ("error", traceback) or ("dead", None)."""
        done = self._done[i]
        # Wait in slices and check the process: a killed worker never posts, and its
        # ViZDoom engine (which inherited the pipe) may live on.
        if not done.acquire(timeout=0.05):
            deadline = time.monotonic() + self.timeout
            while not done.acquire(timeout=0.05):
                if not self._procs[i].is_alive() or time.monotonic() > deadline:
                    return "dead", None
        if self._res[i, 0] == ERROR:
            try:
                return "error", self._pipes[i].recv()
            except (EOFError, OSError):
                return "dead", None
        if not self._engine_pids[i]:
            self._engine_pids[i] = _child_pids(self._procs[i].pid)
        return "ok", None

    def _command(self, i: int, cmd: int, arg: int = 0, payload=None) -> bool:
        """Post a command to worker ``i`` (``payload`` goes by pipe); False if it is gone."""
        try:
            if payload is not None or cmd == CMD_RESET:
                self._pipes[i].send(payload)
        except (BrokenPipeError, ConnectionResetError, OSError):
            return False
        self._res[i, 0] = 0.0
        self._ctl[i] = (cmd, arg)
        self._go[i].release()
        return True

    def _restart(self, i: int) -> dict:
        p = self._procs[i]
        if p is not None and p.is_alive():
            p.kill()
        if p is not None:
            p.join(timeout=5)
        self._kill_engines(i)
        self.restarts[i] += 1
        self._start(i)
        self._command(i, CMD_RESET, payload={"episode": int(self._last_episode[i]) + 1})
        status, info = self._recv(i)
        if status != "ok":
            raise RuntimeError(f"worker {i} failed again after a restart: {info}")
        r = self._res[i]
        r[10], r[12] = 1.0, 1.0  # the lost episode ended (truncated); no final pose (NaN)
        r[11] = 0.0
        r[4:7] = np.nan
        return {"worker_restarted": True}

    def _gather(self, results: list[dict], idx: slice = slice(None)) -> dict[str, Any]:
        """Infos of the envs ``idx`` (all by default) from their ``res`` slots; ``results``
        holds one dict per env (``worker_restarted`` for a replaced worker)."""
        n = len(results)
        r = self._res[idx]
        self._last_episode[idx] = r[:, 7].astype(np.int64)
        names = [bytes(b).rstrip(b"\0").decode() for b in self._scene_bytes[idx]]
        base: dict[str, Any] = {
            "pose": r[:, 1:4].copy(),
            "scene": np.array(names, dtype=object),
            "episode_id": r[:, 7].astype(np.int64),
            "step": r[:, 8].astype(np.int64),
            "blocked": r[:, 9] > 0,
            "episode_end": r[:, 10] > 0,
            "worker_restarted": np.array([bool(x.get("worker_restarted", False)) for x in results]),
            "final_pose": r[:, 4:7].copy(),
        }
        if not self.labels:
            return base
        envs = range(self.num_envs)[idx]
        gen = self._generation[idx].copy()
        return StepInfo(base, lambda: self._read_labels(envs, idx, gen, n))

    def _read_labels(self, envs: range, idx: slice, gen: np.ndarray, n: int) -> dict[str, Any]:
        """Depth, instances and objects of the last step of ``envs``, decoded by their workers now."""
        if not np.array_equal(self._generation[idx], gen) or any(i in self._sent for i in envs):
            raise RuntimeError("DoomVectorEnv: labels (depth, instances, objects) of a step must be read "
                               "before those envs step again")
        for i in envs:
            self._command(i, CMD_LABELS)
        objects = np.empty(n, dtype=object)
        for j, i in enumerate(envs):
            status, msg = self._recv(i)
            if status != "ok":
                raise RuntimeError(f"worker {i} failed while decoding labels ({status}): {msg}")
            objects[j] = [{"object_id": o[0], "category_id": o[1], "thing": o[2], "bbox": list(o[3])}
                          for o in self._pipes[i].recv()]
        # Copies: the shared buffers are overwritten by the next step.
        return {"depth": self._bufs["depth"][idx].copy(), "instances": self._bufs["instances"][idx].copy(),
                "objects": objects}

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
            self._command(i, CMD_RESET, payload=options)
        for i in range(self.num_envs):
            status, info = self._recv(i)
            if status == "error":
                raise RuntimeError(f"worker {i} failed:\n{info}")
            results.append({} if status == "ok" else self._restart(i))
        self._generation += 1
        return self._wrap(self._bufs["rgb"].copy()), self._gather(results)

    def _wrap(self, rgb: np.ndarray):
        return rgb if self.obs == "rgb" else {"rgb": rgb}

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
            self._sent[i] = self._command(i, CMD_STEP, int(a))

    def step_recv(self, idx: slice = slice(None)):
        """Results of the envs ``idx`` (obs, rewards, terminated, truncated, infos), each of their length."""
        results = []
        for i in range(self.num_envs)[idx]:
            if i not in self._sent:
                raise RuntimeError(f"step_recv: env {i} has no step in flight (call step_send first)")
            status, info = self._recv(i) if self._sent.pop(i) else ("dead", None)
            if status == "error":
                raise RuntimeError(f"worker {i} failed:\n{info}")
            results.append({} if status == "ok" else self._restart(i))
            self._generation[i] += 1
        infos = self._gather(results, idx)
        rewards = np.zeros(len(results), dtype=np.float32)  # the simulator gives none; rewards are intrinsic
        terminated = self._res[idx, 11] > 0
        truncated = self._res[idx, 12] > 0
        return self._wrap(self._bufs["rgb"][idx].copy()), rewards, terminated, truncated, infos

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
            if self._procs[i] is not None and self._procs[i].is_alive():
                self._command(i, CMD_CLOSE)
        for i, p in enumerate(self._procs):
            if p is not None:
                p.join(timeout=5)
                if p.is_alive():
                    p.kill()
                    p.join(timeout=5)
                    self._kill_engines(i)
        self.closed = True
