"""The paper's agent in ViZDoom as a gymnasium environment.

Actions (Discrete(3)): 0 = move forward ``forward_units`` map units (default 16, about
0.5 m), stopped by walls; 1 = turn left 30 degrees; 2 = turn right 30 degrees.

How the moves are made: the engine's thrust has momentum and friction, so a forward
step is our own straight-line collision test on the map geometry (the player's box,
step height and headroom, see ``geometry.py``) followed by a teleport (``warp``); turns
use TURN_LEFT_RIGHT_DELTA, which is exact. The player never has velocity, so it never
picks up items or crosses trigger lines, and a scene looks the same all episode.
``warp`` takes whole map units, so the rendered position is the pose rounded to the
nearest unit (at most 0.71 units, about 2 cm, from ``info["pose"]``).

Observation: ``{"rgb": uint8 [H, W, 3]}`` only; with ``obs="rgb"`` the bare array, a
``Box(0, 255, (H, W, 3), uint8)``, for clients that take image boxes (Stable-Baselines3's
``CnnPolicy``). Reward: always 0.0: the simulator gives none. The exploration rewards are
gymnasium wrappers (``alp.envs.wrappers``: RND and CRL novelty, new floor cells), built
on the trainer's own reward code; alp's trainer computes them itself. ``info`` holds what is for labels and
metrics and never for the policy: ``pose`` (x, y map units; heading degrees, 0 = +x,
counter-clockwise), ``scene``, ``episode_id``, ``step``, ``blocked``; and with
``labels`` on (decoded on first access, see ``StepInfo``): ``depth`` float32 [H, W] metres (0 = invalid), ``instances`` int32
[H, W] (0 background, object_id + 1), ``objects`` (list of dicts, see ``labels.py``).
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import vizdoom as vzd
from PIL import Image

from alp.envs.geometry_cache import load_geometry
from alp.envs.labels import MIN_BOX_SIDE, MIN_FILL, depth_metres, instance_labels
from alp.envs.scenes import resolve_scenes
from alp.envs.vizdoom_game import make_game, new_episode, parse_wxh
from alp.protocol import (  # noqa: F401 - ACTION_NAMES re-exported
    ACTION_NAMES, EPISODE_STEPS, FORWARD, FORWARD_UNITS, TURN_DEGREES, TURN_LEFT, TURN_RIGHT,
)

# ViZDoom freezes the player for the first tics of an episode (vizdoom-notes: ~7).
FREEZE_TICS = 8


class StepInfo(dict):
    """``info`` whose label entries (``depth``, ``instances``, ``objects``) are decoded from
    this step's buffers on first use, so a caller that does not read them (a policy
    rollout between collection events) does not pay for them. Otherwise a plain dict:
    ``in``, ``get``, iteration and copying see the label keys too."""

    LAZY = ("depth", "instances", "objects")

    def __init__(self, base: dict, decode):
        super().__init__(base)
        self._decode = decode

    def _fill(self) -> None:
        if self._decode is not None:
            decode, self._decode = self._decode, None
            dict.update(self, decode())

    def __missing__(self, key):
        if key in self.LAZY and self._decode is not None:
            self._fill()
            return dict.__getitem__(self, key)
        raise KeyError(key)

    def __contains__(self, key) -> bool:
        return dict.__contains__(self, key) or (self._decode is not None and key in self.LAZY)

    def get(self, key, default=None):
        return self[key] if key in self else default

    def _filled(name):  # noqa: N805 - builds methods that decode first
        def method(self, *a, **k):
            self._fill()
            return getattr(dict, name)(self, *a, **k)
        return method

    keys = _filled("keys")
    values = _filled("values")
    items = _filled("items")
    __iter__ = _filled("__iter__")
    __len__ = _filled("__len__")
    __repr__ = _filled("__repr__")
    __eq__ = _filled("__eq__")
    pop = _filled("pop")
    setdefault = _filled("setdefault")

    del _filled

    def copy(self) -> dict:
        self._fill()
        return dict(dict.items(self))

    def __reduce__(self):  # pickles (to a vector-env parent) as a plain, decoded dict
        return (dict, (self.copy(),))


START_MAX_DRAWS = 50  # as collect_eval.max_draws: Doom levels are sparse, most uniform views hold nothing


class DoomEnv(gym.Env):
    """One ViZDoom instance; each episode draws a scene and a random reachable pose."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 35}  # Doom runs 35 tics a second
    OBS = ("dict", "rgb")  # observation: {"rgb": frame} (alp's own code) | the frame itself

    def __init__(self, scenes: str | list[str] = "train", resolution: str = "160x120", labels: bool = True,
                 max_steps: int = EPISODE_STEPS, forward_units: float = FORWARD_UNITS,
                 turn_degrees: float = TURN_DEGREES,
                 min_box_side: float = MIN_BOX_SIDE, min_fill: float = MIN_FILL, obs_size: str | None = None,
                 obs: str = "dict", seed: int | None = None, render_mode: str | None = None,
                 start_min_instances: int = 0):
        from alp.errors import UserError

        if obs not in self.OBS:
            raise UserError(f"obs {obs!r}; valid: {', '.join(self.OBS)}")
        self.obs = obs
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise UserError(f"render_mode {render_mode!r}; valid: {', '.join(self.metadata['render_modes'])} or None")
        self.render_mode = render_mode

        self.scenes = resolve_scenes(scenes)
        self.resolution = resolution
        self.labels = bool(labels)
        self.max_steps = int(max_steps)
        self.forward_units = float(forward_units)
        self.turn_degrees = float(turn_degrees)
        self.min_box_side, self.min_fill = min_box_side, min_fill
        # start_min_instances (env.start_min_instances): an episode's start pose is redrawn, from
        # the same seeded stream, until its view holds this many labelled instances (at most
        # START_MAX_DRAWS draws, the last kept), the rule of the evaluation views. 0: uniform starts.
        if start_min_instances and not self.labels:
            raise UserError(f"env.start_min_instances={start_min_instances} needs env.labels=true (it counts "
                            "labelled instances in view)")
        self.start_min_instances = int(start_min_instances)
        w, h = parse_wxh(resolution)
        # obs_size: the RGB observation resized from the render resolution (Sample Factory's
        # 160x120 -> 128x72), done here so a vector env's workers share the work.
        self.obs_size = None
        if obs_size:
            try:
                w, h = parse_wxh(obs_size)
            except ValueError:
                raise UserError(f"env.obs_size {obs_size!r}; valid: WxH such as 128x72, or null") from None
            if self.labels:
                raise UserError(f"env.obs_size {obs_size!r} needs env.labels=false (labels stay at the render size)")
            self.obs_size = (w, h)
        rgb_space = gym.spaces.Box(0, 255, (h, w, 3), np.uint8)
        self.observation_space = rgb_space if obs == "rgb" else gym.spaces.Dict({"rgb": rgb_space})
        self.action_space = gym.spaces.Discrete(3)
        self._game: vzd.DoomGame | None = None
        self._map: str | None = None
        self._wad: str | None = None
        self._episode = -1
        self._seed: int | None = None
        self._gv_all = (vzd.GameVariable.POSITION_X, vzd.GameVariable.POSITION_Y, vzd.GameVariable.POSITION_Z,
                        vzd.GameVariable.ANGLE)
        if seed is not None:
            self.reset(seed=seed)

    # ---- engine ---------------------------------------------------------------------
    def _ensure_game(self, spec, engine_seed: int) -> None:
        if self._game is not None and self._wad != spec.wad_path:
            self.close()  # one engine holds one (prepared) WAD; another WAD needs a new engine
        if self._game is None:
            self._game = make_game(spec, self.resolution, depth=self.labels, labels=self.labels, info=False)
            self._map, self._wad = None, spec.wad_path
        if self._map != spec.name:
            self._game.set_doom_map(spec.map)
            self._map = spec.name
        # The engine's own RNG drives flickering lights and sprite animation: seed it per
        # episode so a frame depends only on our seeds, not on the process's history.
        self._game.set_seed(int(engine_seed) % (2**31))
        new_episode(self._game)  # invulnerable player, frozen monsters
        self._game.make_action([0, 0], FREEZE_TICS)

    def _engine_angle(self) -> float:
        return self._game.get_game_variable(vzd.GameVariable.ANGLE)

    def _set_heading(self, heading: float) -> None:
        # TURN_LEFT_RIGHT_DELTA is degrees per tic, + turns right (angle decreases).
        delta = (self._engine_angle() - heading + 180.0) % 360.0 - 180.0
        self._game.make_action([0, delta], 1)

    def _warp(self, x: float, y: float) -> None:
        self._game.send_game_command(f"warp {int(round(x))} {int(round(y))}")

    def engine_pose(self) -> np.ndarray:
        """(x, y, heading) as the engine has it (rounded position, BAM-quantised angle)."""
        g, GV = self._game, vzd.GameVariable
        return np.array([g.get_game_variable(GV.POSITION_X), g.get_game_variable(GV.POSITION_Y),
                         g.get_game_variable(GV.ANGLE)])

    # ---- gymnasium API --------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start the next episode (or, with ``options["episode"] = e``, episode e).

        Episode e draws its scene, start pose and engine seed from
        ``numpy.random.default_rng([seed, e])``: it depends only on the seed and its index,
        so a worker that is restarted after a crash can carry on with the same episodes an
        uninterrupted one would have had. ``options`` may also fix ``scene``, ``pose``
        ``(x, y, heading)`` and ``engine_seed``.
        """
        super().reset(seed=seed)
        options = options or {}
        if seed is not None:
            self._seed, self._episode = int(seed), -1
        elif self._seed is None:  # never seeded: draw one from gymnasium's RNG
            self._seed, self._episode = int(self.np_random.integers(2**63)), -1
        if "episode" in options:
            self._episode = int(options["episode"]) - 1
        rng = np.random.default_rng([self._seed, self._episode + 1])
        if "scene" in options:
            spec = resolve_scenes([options["scene"]])[0]
        else:
            spec = self.scenes[int(rng.integers(len(self.scenes)))]
        self.geometry = load_geometry(spec.name)
        engine_seed = options.get("engine_seed", int(rng.integers(2**31)))
        self._ensure_game(spec, engine_seed)
        self._episode += 1
        self._step = 0
        draws = 1 if "pose" in options or not self.start_min_instances else START_MAX_DRAWS
        for _ in range(draws):
            x, y, heading = (float(v) for v in options["pose"]) if "pose" in options else self.geometry.sample_pose(rng)
            self._pose = np.array([x, y, heading % 360.0])
            self._sector = int(self.geometry.sector_at(x, y)[0])
            self._warp(x, y)
            self._set_heading(self._pose[2])
            obs, info = self._observe(blocked=False)
            if len(info.get("objects", ())) >= self.start_min_instances:
                break
        return obs, info

    def step(self, action: int):
        if self._game is None:
            raise RuntimeError("call reset() before step()")
        a = int(action)
        blocked = False
        if a == FORWARD:
            x, y, blocked = self.geometry.move(self._pose[0], self._pose[1], self._pose[2], self.forward_units,
                                               sector=self._sector)
            self._sector = self.geometry.last_sector
            self._pose[:2] = (x, y)
            self._warp(x, y)
            if self.geometry.last_teleport is not None:  # crossed a teleport line
                self._pose[2] = self.geometry.last_teleport[2]
                self._set_heading(self._pose[2])
            else:
                self._game.make_action([0, 0], 1)
        elif a in (TURN_LEFT, TURN_RIGHT):
            sign = 1.0 if a == TURN_LEFT else -1.0
            self._pose[2] = (self._pose[2] + sign * self.turn_degrees) % 360.0
            self._game.make_action([0, -sign * self.turn_degrees], 1)
        else:
            raise ValueError(f"invalid action {action!r}; valid: 0 (forward), 1 (left), 2 (right)")
        self._step += 1
        st = self._game.get_state()
        if st is None or self._game.is_player_dead():
            # Should not happen with god mode; if it does, end the episode cleanly rather
            # than crash a long run (the last frame is returned again).
            info = {"pose": self._pose.copy(), "scene": self._map, "episode_id": self._episode, "step": self._step,
                    "blocked": blocked, "died": True}
            if self.labels:
                info.update({k: self._last_labels[k] for k in StepInfo.LAZY})
            return self._wrap(self._last_rgb), 0.0, False, True, info
        obs, info = self._observe(blocked, st)
        truncated = self._step >= self.max_steps
        return obs, 0.0, False, truncated, info

    def _observe(self, blocked: bool, st=None) -> tuple[dict, dict[str, Any]]:
        st = st if st is not None else self._game.get_state()
        info: dict[str, Any] = {"pose": self._pose.copy(), "scene": self._map, "episode_id": self._episode,
                                "step": self._step, "blocked": blocked}
        rgb = st.screen_buffer
        if self.obs_size is not None:  # Pillow's bilinear resize of a uint8 frame (~50 us)
            rgb = np.asarray(Image.fromarray(rgb).resize(self.obs_size, Image.BILINEAR))
        self._last_rgb = rgb
        if self.labels:
            depth_buf, labels_buf, labels = st.depth_buffer, st.labels_buffer, st.labels
            side, fill = self.min_box_side, self.min_fill

            def decode() -> dict:
                instances, objects = instance_labels(labels_buf, labels, side, fill)
                return {"depth": depth_metres(depth_buf, labels_buf), "instances": instances, "objects": objects}

            info = StepInfo(info, decode)
            self._last_labels = info
        return self._wrap(rgb), info

    def _wrap(self, rgb: np.ndarray):
        return rgb if self.obs == "rgb" else {"rgb": rgb}

    def render(self):
        """The last RGB observation, uint8 [H, W, 3] (render_mode "rgb_array"); None before reset()."""
        return getattr(self, "_last_rgb", None)

    def close(self):
        if self._game is not None:
            self._game.close()
            self._game = None


def make_env(env_cfg: dict | None = None, seed: int | None = None) -> DoomEnv:
    """A DoomEnv from the ``env:`` section of a config (keys as DoomEnv's arguments)."""
    from alp.errors import UserError
    import inspect

    cfg = dict(env_cfg or {})
    valid = set(inspect.signature(DoomEnv.__init__).parameters) - {"self", "seed"}
    bad = set(cfg) - valid
    if bad:
        raise UserError(f"unknown env key(s) {', '.join(sorted(bad))}; valid: {', '.join(sorted(valid))}")
    return DoomEnv(**cfg, seed=seed)
