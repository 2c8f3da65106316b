"""Creating a configured ``vizdoom.DoomGame``: the one place that knows ViZDoom settings."""
from __future__ import annotations

import os

import vizdoom as vzd

from alp.envs.lifetime import bind_engine
from alp.envs.scenes import SceneSpec
from alp.errors import UserError


def resolutions() -> dict[str, "vzd.ScreenResolution"]:
    return {name[4:].lower(): getattr(vzd.ScreenResolution, name)
            for name in dir(vzd.ScreenResolution) if name.startswith("RES_")}


def make_game(spec: SceneSpec, resolution: str = "160x120", depth: bool = True, labels: bool = True,
              info: bool = False, seed: int | None = None) -> vzd.DoomGame:
    """An initialised, invisible DoomGame on ``spec``: no monsters, god mode, no HUD/weapon.

    Buttons: MOVE_FORWARD_BACKWARD_DELTA and TURN_LEFT_RIGHT_DELTA (degrees per tic,
    exact). Forward motion is done by teleporting (``warp``, needs ``sv_cheats``) after
    our own collision test, because the engine's thrust has momentum (vizdoom-notes).
    """
    res = resolutions()
    if resolution.lower() not in res:
        raise UserError(f"unknown resolution {resolution!r}; valid: {', '.join(sorted(res, key=lambda r: int(r.split('x')[0])))}")
    g = vzd.DoomGame()
    if spec.iwad:
        g.set_doom_game_path(spec.wad_path)
    else:
        g.set_doom_game_path(os.path.join(os.path.dirname(vzd.__file__), "freedoom2.wad"))
        g.set_doom_scenario_path(spec.wad_path)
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
    g.add_game_args("-nomonsters +sv_cheats 1 +freelook 0")
    g.set_available_buttons([vzd.Button.MOVE_FORWARD_BACKWARD_DELTA, vzd.Button.TURN_LEFT_RIGHT_DELTA])
    g.set_available_game_variables([vzd.GameVariable.POSITION_X, vzd.GameVariable.POSITION_Y,
                                    vzd.GameVariable.POSITION_Z, vzd.GameVariable.ANGLE])
    if seed is not None:
        g.set_seed(int(seed) % (2**31))
    bind_engine(g)  # the engine process dies with this one (alp.envs.lifetime)
    g.init()
    return g
