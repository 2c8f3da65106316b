"""Protocol v2's world on the real simulator: the prepared maps, as the engine, the
geometry and the reachability each see them, agree."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import vizdoom as vzd

from alp.envs.geometry_cache import load_geometry
from alp.envs.prepare import prepare
from alp.envs.scenes import resolve_scene
from alp.envs.vizdoom_game import make_game, new_episode

MONSTERS = ("Zombieman", "ShotgunGuy", "ChaingunGuy", "DoomImp")


def _engine_walk(game, x, y, heading, tics=24) -> float:
    """Warp the engine's own player to (x, y) facing ``heading``, run forward with the
    engine's physics (thrust, momentum, collisions), and return how far it got along
    ``heading`` (map units)."""
    new_episode(game)
    game.make_action([0, 0], 8)  # the player is frozen for the first tics
    game.send_game_command(f"warp {int(x)} {int(y)}")
    angle = game.get_game_variable(vzd.GameVariable.ANGLE)
    game.make_action([0, (angle - heading + 180) % 360 - 180], 1)
    for _ in range(tics):
        game.make_action([25, 0], 1)
    ex, ey = (game.get_game_variable(v) for v in (vzd.GameVariable.POSITION_X, vzd.GameVariable.POSITION_Y))
    h = np.deg2rad(heading)
    return float((ex - x) * np.cos(h) + (ey - y) * np.sin(h))


def _door_crossings(scene: str):
    """(door sector, start x, y, heading) where a 96-unit move crosses a formerly closed
    door into a third sector in the prepared map, and is stopped in the map as shipped."""
    geo, orig = load_geometry(scene), load_geometry(scene, ())
    cells = geo.cell_centres()
    cell_sec = geo.sector_at(cells[:, 0], cells[:, 1])
    for d in prepare(resolve_scene(scene)).info["door_sectors"]:
        if orig.ceilings[d] - orig.floors[d] >= 56 or not geo.reachable[d]:
            continue  # only doors that were shut
        for cx, cy in cells[cell_sec == d][:3]:
            for h in (0, 90, 180, 270):
                c, s = np.cos(np.deg2rad(h)), np.sin(np.deg2rad(h))
                sx, sy = round(cx - 48 * c), round(cy - 48 * s)
                a = int(geo.sector_at(sx, sy)[0])
                if a < 0 or a == d or not geo.reachable[a] or not geo.is_free(sx, sy)[0]:
                    continue
                geo.move(sx, sy, h, 200.0)
                if geo.last_teleport is not None:
                    continue  # the engine's run below would be teleported away
                _, _, blocked = geo.move(sx, sy, h, 96.0)
                if not blocked and geo.last_sector not in (a, d) and orig.move(sx, sy, h, 96.0)[2]:
                    yield d, float(sx), float(sy), float(h)


def test_walk_through_a_former_door(env_factory):
    scene = "freedoom2:MAP01"
    geo = load_geometry(scene)
    crossings = list(_door_crossings(scene))
    assert len(crossings) >= 4
    env = env_factory(scenes=scene, labels=False)
    spec = resolve_scene(scene)
    shut = make_game(spec, depth=False, labels=False, obstacles=())  # the map as shipped
    try:
        doors = set()
        for d, x, y, h in crossings[::max(1, len(crossings) // 4)][:4]:
            _, info = env.reset(options={"pose": (x, y, h)})
            secs = [int(geo.sector_at(x, y)[0])]
            for _ in range(6):
                _, _, _, _, info = env.step(0)
                assert not info["blocked"]
                secs.append(env._sector)
                ex, ey = env.engine_pose()[:2]
                assert (ex, ey) == (round(info["pose"][0]), round(info["pose"][1]))  # the engine took the warp
            assert d in secs and secs[-1] != d, secs
            doors.add(d)
            # The engine's own physics agrees: its player runs through the open door, and
            # is stopped by the same door, shut, in the map as shipped.
            assert _engine_walk(env._game, x, y, h) > 80.0
            assert _engine_walk(shut, x, y, h) < 60.0
        assert doors
    finally:
        shut.close()


@pytest.mark.parametrize("scene", ["freedoom2:MAP03", "freedoom2:MAP07", "freedoom2:MAP11"])
def test_warps_to_sampled_reachable_poses_are_accepted(env_factory, scene):
    """Starts drawn all over the prepared map (formerly behind doors, lifts and teleports):
    the engine puts the player there, on that floor, and renders the level."""
    geo = load_geometry(scene)
    env = env_factory(scenes=scene)
    rng = np.random.default_rng(4)
    behind = 0
    orig = load_geometry(scene, ())
    for _ in range(40):
        _, info = env.reset(seed=int(rng.integers(1 << 30)))
        x, y, _ = info["pose"]
        sec = int(geo.sector_at(x, y)[0])
        assert geo.reachable[sec] and geo.is_free(x, y)[0]
        ex, ey, ez, _ = (env._game.get_game_variable(v) for v in env._gv_all)
        assert (ex, ey) == (round(x), round(y))
        assert geo.floors[sec] - 1e-6 <= ez <= geo.floors[sec] + 24.0
        assert env._game.get_state().depth_buffer.max() > 0
        behind += not orig.reachable[sec]
    assert behind >= 20  # most starts lie where the map as shipped could not reach


def test_frozen_monsters_stay_in_place_for_a_whole_episode():
    """Zombies and imps never move or attack, even with the player next to them for a
    whole episode's worth of tics; without ``freeze`` they do move (the control)."""
    game = make_game(resolve_scene("freedoom2:MAP02"), depth=False, labels=False, info=True)

    def positions():
        return {o.id: (o.name, round(o.position_x), round(o.position_y)) for o in game.get_state().objects
                if o.name in MONSTERS}

    try:
        moved = {}
        for frozen in (True, False):
            if frozen:
                new_episode(game)
            else:
                game.new_episode()
                game.send_game_command("god")
            game.make_action([0, 0], 8)
            start = positions()
            assert len(start) >= 20
            near = sorted(start)[:8]
            for k in near:  # 8 x 80 tics: over an episode of 512 steps (1-2 tics each)
                game.send_game_command(f"warp {start[k][1] + 64} {start[k][2]}")
                game.make_action([0, 0], 80)
            end = positions()
            moved[frozen] = sum(start[k] != end.get(k) for k in start)
        assert moved[True] == 0
        assert moved[False] > 0
        assert game.get_game_variable(vzd.GameVariable.HEALTH) > 0
    finally:
        game.close()


def test_monster_classes_in_the_prepared_maps():
    """Only zombies and imps are left, at skill 3; they are solid for the geometry."""
    geo = load_geometry("freedoom2:MAP11")
    names = {n for n, _, _ in geo.objects}
    assert {"Zombieman", "ShotgunGuy", "DoomImp"} <= names
    for gone in ("Demon", "Cacodemon", "HellKnight", "BaronOfHell", "Revenant", "LostSoul", "Arachnotron"):
        assert gone not in names
    imp = next((x, y) for n, x, y in geo.objects if n == "DoomImp")
    assert not geo.is_free(imp[0] + 30, imp[1])[0]  # inside 16 + 20 units of its centre


def test_teleport_moves_the_agent_to_its_destination(env_factory):
    scene = "freedoom2:MAP01"
    geo = load_geometry(scene)
    assert len(geo.teleports)
    env = env_factory(scenes=scene, labels=False)
    done = 0
    for x1, y1, x2, y2, dx, dy, da in geo.teleports:
        mx, my = (x1 + x2) / 2, (y1 + y2) / 2
        n = np.array([y2 - y1, -(x2 - x1)]) / np.hypot(x2 - x1, y2 - y1)  # towards the front side
        sx, sy = round(mx + 24 * n[0]), round(my + 24 * n[1])
        h = float(np.rad2deg(np.arctan2(-n[1], -n[0])))
        if not geo.is_free(sx, sy)[0]:
            continue
        env.reset(options={"pose": (sx, sy, h)})
        for _ in range(3):
            _, _, _, _, info = env.step(0)
            if info["pose"][0] == dx and info["pose"][1] == dy:
                break
        assert (info["pose"][0], info["pose"][1]) == (dx, dy)
        assert info["pose"][2] == pytest.approx(da % 360)
        ex, ey, eh = env.engine_pose()
        assert (ex, ey) == (dx, dy) and abs((eh - da + 180) % 360 - 180) < 0.05
        done += 1
    assert done >= 1


def test_scenes_of_another_wad_collect_exactly_those_maps(tmp_path):
    """--scenes with Freedoom 1 and a ViZDoom scenario PWAD: the dataset holds exactly
    those maps, and the saved config says so."""
    import yaml

    from alp.config import load_config

    pwad = os.path.join(os.path.dirname(vzd.__file__), "scenarios", "my_way_home.wad")
    scenes = f"freedoom1:E1M1,freedoom1:E1M2,{pwad}:MAP01"
    out = tmp_path / "ds"
    r = subprocess.run([sys.executable, "-m", "alp.cli", "collect-eval", "--scenes", scenes, "--images-per-scene",
                        "2", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    meta = json.loads((out / "metadata.json").read_text())
    used = [m["scene"] for m in (meta if isinstance(meta, list) else meta["images"])]
    expected = ["freedoom1:E1M1", "freedoom1:E1M2", f"{pwad}:MAP01"]
    assert sorted(set(used)) == sorted(expected) and len(used) == 6
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["env"]["scenes"] == expected and cfg["images_per_scene"]["train"] == 2
    assert load_config(str(out / "config.yaml")) == cfg  # a loadable config, not a log
    info = json.loads((out / "annotations.json").read_text())["info"]
    assert info["scenes_used"] == expected and info["images_per_scene"] == 2
    # Both splits at once is a one-line error.
    r = subprocess.run([sys.executable, "-m", "alp.cli", "collect-eval", "--split", "test", "--scenes", "train",
                        "--out", str(tmp_path / "x")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "x").exists()


def test_smoke_pretraining_collects_labelled_instances(tmp_path):
    """The smoke pipeline's fine-tuning data holds instances by its collection rule
    (collect.min_instances=1 at smoke: only frames that hold an object are kept), not by the
    trajectory's luck: every image has an annotation. Its run is a function of the seed alone
    (the map geometry no longer depends on the cache's history: test below)."""
    from alp.config import load_config
    from alp.rl.trainer import pretrain

    cfg = load_config("rnd_alp", "smoke", ["log.progress=false"])
    assert cfg["collect"]["min_instances"] == 1
    code, _ = pretrain(cfg, tmp_path / "run", log=False)
    assert code == 0
    ann = json.loads((tmp_path / "run" / "dataset" / "annotations.json").read_text())
    with_ann = {a["image_id"] for a in ann["annotations"]}
    assert len(ann["images"]) >= 12 and with_ann == {im["id"] for im in ann["images"]}


def test_map_geometry_is_the_same_whichever_cache_probes_it(tmp_path):
    """Two fresh processes on two cold caches probe MAP14 (whose zombies step before `freeze`
    lands) into the same geometry: the solid things and free cells that block the agent's
    moves. Unseeded, one probe in eleven put a Zombieman 8 units off, and runs on that cache
    took other paths (the smoke test above then collected 0 instances)."""
    import os
    import subprocess
    import sys

    code = ("import hashlib, json; from alp.envs.geometry_cache import load_geometry; "
            "g = load_geometry('freedoom2:MAP14'); "
            "print(hashlib.sha1(json.dumps(g.objects).encode() + g.free.tobytes() + g.reachable.tobytes()).hexdigest())")
    out = []
    for i in range(2):
        env = {**os.environ, "ALP_CACHE": str(tmp_path / f"cache{i}")}
        out.append(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                  check=True).stdout.strip())
        assert list((tmp_path / f"cache{i}" / "maps").glob("freedoom2_MAP14-*.npz"))  # probed there, not read
    assert out[0] == out[1] and len(out[0]) == 40
