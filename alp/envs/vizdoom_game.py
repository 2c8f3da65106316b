"""Creating a configured ``vizdoom.DoomGame``: the one place that knows ViZDoom settings."""
from __future__ import annotations

import os
from pathlib import Path

import vizdoom as vzd

from alp.envs.lifetime import bind_engine
from alp.envs.prepare import OBSTACLES, prepare_wad
from alp.config_schema import parse_wxh  # noqa: F401  (the one parser of WxH; re-exported)
from alp.envs.scenes import SceneSpec
from alp.errors import UserError




def resolutions() -> dict[str, "vzd.ScreenResolution"]:
    return {name[4:].lower(): getattr(vzd.ScreenResolution, name)
            for name in dir(vzd.ScreenResolution) if name.startswith("RES_")}


ENGINE_HOME = "_vizdoom"  # the engine's user folder, relative to the engine's working directory


def engine_home() -> Path:
    """The engines' working directory: ``$ALP_CACHE/vizdoom`` (default ``~/.cache/alp/vizdoom``).

    An engine writes its user folder ``./_vizdoom/`` (relative to its working directory, by a
    path built into the engine) and its settings file ``_vizdoom.ini`` there; alp starts its
    engines here so that nothing of theirs lands in the user's working directory."""
    return (Path(os.environ.get("ALP_CACHE", Path.home() / ".cache" / "alp")) / "vizdoom").absolute()


def ensure_engine_home(where: str | os.PathLike = ".") -> None:
    """Create the engine's user folder (``WHERE/_vizdoom``) before an engine starts in ``where``.

    Each engine creates it on start if it is missing, by a check and then a ``mkdir``. When two
    engines start at the same instant in the same working directory (``alp reproduce --jobs 2``
    starts two nodes together), the second ``mkdir`` fails with "File exists", the engine ends
    with a fatal error, and ViZDoom's binding then crashes the Python process that started it
    (SIGSEGV). An ``exist_ok`` creation here leaves the engines nothing to race over. A folder
    that cannot be created is left to the engine to report, as before.
    """
    try:
        os.makedirs(os.path.join(where, ENGINE_HOME), mode=0o700, exist_ok=True)
    except OSError:
        pass


def make_game(spec: SceneSpec, resolution: str = "160x120", depth: bool = True, labels: bool = True,
              info: bool = False, seed: int | None = None, obstacles: tuple[str, ...] = OBSTACLES) -> vzd.DoomGame:
    """An initialised, invisible DoomGame on the prepared copy of ``spec``'s map
    (``prepare.py``: doors open, only the protocol's monsters), with no HUD or weapon.
    Start episodes with ``new_episode`` below (god mode, frozen monsters).

    Buttons: MOVE_FORWARD_BACKWARD_DELTA and TURN_LEFT_RIGHT_DELTA (degrees per tic,
    exact). Forward motion is done by teleporting (``warp``, needs ``sv_cheats``) after
    our own collision test, because the engine's thrust has momentum (vizdoom-notes).
    """
    res = resolutions()
    if resolution.lower() not in res:
        raise UserError(f"unknown resolution {resolution!r}; valid: {', '.join(sorted(res, key=parse_wxh))}")
    g = vzd.DoomGame()
    prepared, _ = prepare_wad(spec.wad_path, spec.iwad, tuple(obstacles))
    # Absolute paths: the engine runs in engine_home(), not in this process's working directory.
    iwad = spec.wad_path if spec.iwad else os.path.join(os.path.dirname(vzd.__file__), "freedoom2.wad")
    g.set_doom_game_path(os.path.abspath(iwad))
    g.set_doom_scenario_path(os.path.abspath(prepared))
    g.set_doom_map(spec.map)
    g.set_screen_resolution(res[resolution.lower()])
    g.set_screen_format(vzd.ScreenFormat.RGB24)
    g.set_depth_buffer_enabled(depth)
    g.set_labels_buffer_enabled(labels)
    g.set_objects_info_enabled(info)
    g.set_sectors_info_enabled(info)
    for setter in ("set_render_hud", "set_render_weapon", "set_render_crosshair", "set_render_particles",
                   "set_render_decals", "set_render_messages", "set_render_screen_flashes", "set_render_effects_sprites"):
        getattr(g, setter)(False)
    g.set_render_corpses(True)  # corpses are a category
    g.set_window_visible(False)
    g.set_sound_enabled(False)
    g.set_mode(vzd.Mode.PLAYER)
    g.set_episode_timeout(0)
    # Monsters spawn (the prepared map holds only zombies and imps); skill 3 is the
    # protocol's and ViZDoom's default.
    g.set_doom_skill(3)
    g.add_game_args("+sv_cheats 1 +freelook 0")
    g.set_available_buttons([vzd.Button.MOVE_FORWARD_BACKWARD_DELTA, vzd.Button.TURN_LEFT_RIGHT_DELTA])
    g.set_available_game_variables([vzd.GameVariable.POSITION_X, vzd.GameVariable.POSITION_Y,
                                    vzd.GameVariable.POSITION_Z, vzd.GameVariable.ANGLE])
    if seed is not None:
        g.set_seed(int(seed) % (2**31))
    home = engine_home()
    g.set_doom_config_path(str(home / "_vizdoom.ini"))  # also where the engine is started directly
    ensure_engine_home(home)  # creates home too
    # The engine dies with this process and runs in home (alp.envs.lifetime); without the
    # launcher (not Linux) it runs here and makes ./_vizdoom, created first against the race.
    if not bind_engine(g, home):
        ensure_engine_home()
    g.init()
    return g


def new_episode(game: vzd.DoomGame) -> None:
    """Start an episode of the static world: the player invulnerable, monsters frozen.

    A new episode clears cheats, so both are sent every time. ``freeze`` stops every
    non-player actor (monsters neither move, animate nor attack: the protocol's frozen
    zombies and imps); ``god`` keeps the player alive on damaging floors (nukage).
    """
    game.new_episode()
    game.send_game_command("god")
    game.send_game_command("freeze")
