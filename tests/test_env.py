"""The ViZDoom environment on the real simulator."""
import collections

import numpy as np
import pytest

from alp.envs.categories import CATEGORY_NAMES, category_of
from alp.envs.geometry_cache import load_geometry
from alp.envs.labels import DEPTH_TO_METRES, MAP_UNITS_PER_METRE, keep_mask, tight_box
from alp.envs.scenes import SPLITS, resolve_scene
from alp.errors import UserError

PROTOCOL_COUNTS = {  # shared/protocol.md: (train, test)
    "barrel": (132, 61), "column": (157, 70), "tree": (192, 121),
    "lamp": (325, 129), "corpse": (237, 151), "medkit": (638, 123),
    "zombie": (1055, 362), "imp": (770, 187),  # protocol v2
}


def _open_pose(env, rng, scene="freedoom2:MAP01", turn=30):
    """A reachable pose, heading a multiple of ``turn`` degrees, whose next forward step is
    not blocked (by the geometry)."""
    geo = load_geometry(scene)
    for _ in range(500):
        x, y, h = geo.sample_pose(rng)
        h = float(rng.integers(360 // turn)) * turn
        nx, ny, blocked = geo.move(x, y, h, 64.0)
        if not blocked:
            return x, y, h
    raise AssertionError("no open pose found")


def test_forward_moves_set_distance_in_open_space(env_factory):
    env = env_factory(scenes="freedoom2:MAP01")
    rng = np.random.default_rng(0)
    for _ in range(5):
        pose = _open_pose(env, rng)
        _, info0 = env.reset(options={"pose": pose})
        e0 = env.engine_pose()
        _, _, _, _, info1 = env.step(0)
        assert not info1["blocked"]
        d = np.hypot(*(info1["pose"][:2] - info0["pose"][:2]))
        assert d == pytest.approx(16.0, abs=1e-9)
        # The engine renders at the pose rounded to whole map units.
        e1 = env.engine_pose()
        assert np.hypot(*(e1[:2] - info1["pose"][:2])) <= 0.71
        assert np.hypot(*(e1[:2] - e0[:2])) == pytest.approx(16.0, abs=1.5)


def test_forward_against_wall_moves_less_and_engine_agrees(env_factory):
    env = env_factory(scenes="freedoom2:MAP01")
    rng = np.random.default_rng(1)
    short = 0
    for _ in range(4):
        # Axis-aligned headings: the engine's player slides along a wall it meets at an
        # angle, which would count as progress along the heading.
        pose = _open_pose(env, rng, turn=90)
        _, info = env.reset(options={"pose": pose})
        for _ in range(400):
            prev = info["pose"].copy()
            _, _, _, _, info = env.step(0)
            if info["blocked"]:
                break
        assert info["blocked"], "walked 400 steps without meeting a wall"
        d = np.hypot(*(info["pose"][:2] - prev[:2]))
        assert d < 16.0
        short += 1
        # The engine's own player, thrust forward from here, cannot get further than a
        # few units either (it may slide along the wall, which our agent does not).
        g = env._game
        e0 = env.engine_pose()
        env._game.make_action([50, 0], 1)
        g.make_action([0, 0], 40)
        e1 = env.engine_pose()
        h = np.deg2rad(e0[2])
        advance = (e1[0] - e0[0]) * np.cos(h) + (e1[1] - e0[1]) * np.sin(h)
        assert advance < 4.0, f"engine moved {advance:.1f} units forward past our wall"
    assert short == 4


def test_turns_are_exact(env_factory):
    env = env_factory(scenes="freedoom2:MAP02")
    env.reset(seed=3)
    for a, sign in [(1, 1), (1, 1), (2, -1), (2, -1), (2, -1)] * 3:
        before = env.engine_pose()[2]
        _, _, _, _, info = env.step(a)
        after = env.engine_pose()[2]
        change = (after - before + 180) % 360 - 180
        assert change == pytest.approx(30.0 * sign, abs=0.01)
        assert abs((after - info["pose"][2] + 180) % 360 - 180) < 0.05


def test_same_seed_same_frames_and_poses(env_factory):
    runs = []
    for _ in range(2):
        env = env_factory(scenes="train")
        obs, info = env.reset(seed=11)
        frames, poses = [obs["rgb"].copy()], [info["pose"].copy()]
        rng = np.random.default_rng(5)
        for _ in range(30):
            obs, _, _, _, info = env.step(int(rng.integers(3)))
            frames.append(obs["rgb"].copy())
            poses.append(info["pose"].copy())
        runs.append((info["scene"], np.stack(frames), np.stack(poses)))
        env.close()
    assert runs[0][0] == runs[1][0]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    np.testing.assert_array_equal(runs[0][2], runs[1][2])


@pytest.mark.parametrize("scene", ["freedoom2:MAP01", "freedoom2:MAP16", "freedoom2:MAP21"])
def test_random_starts_are_reachable(env_factory, scene):
    geo = load_geometry(scene)
    env = env_factory(scenes=scene)
    rng = np.random.default_rng(2)
    for i in range(60):
        _, info = env.reset(seed=int(rng.integers(1 << 30)))
        x, y, _ = info["pose"]
        sec = geo.sector_at(x, y)[0]
        assert sec >= 0 and geo.reachable[sec], (x, y)
        assert geo.is_free(x, y)[0]
        # The engine agrees on where the player stands: on that sector's floor, or on a
        # step at most 24 units up that its box overlaps (Doom stands the player on the
        # highest floor under its box); and it renders the level (the void renders as
        # all-wall labels with zero depth).
        ex, ey, ez, _ = (env._game.get_game_variable(v) for v in env._gv_all)
        assert (ex, ey) == (round(x), round(y))
        assert geo.floors[sec] - 1e-6 <= ez <= geo.floors[sec] + 24.0
        st = env._game.get_state()
        assert st.depth_buffer.max() > 0


def test_depth_constant_against_ray_casts(env_factory):
    """Centre-column depth of a wall straight ahead matches the map distance."""
    geo = load_geometry("freedoom2:MAP01")
    env = env_factory(scenes="freedoom2:MAP01")
    rng = np.random.default_rng(4)
    ratios = []
    walls = geo.seg[geo.back < 0]
    for _ in range(60):
        x, y, h = geo.sample_pose(rng)
        obs, info = env.reset(options={"pose": (x, y, h)})
        ex, ey = round(x), round(y)
        d = np.array([np.cos(np.deg2rad(h)), np.sin(np.deg2rad(h))])
        # Ray vs every wall: nearest hit distance.
        p, r = walls[:, :2], walls[:, 2:] - walls[:, :2]
        den = d[0] * r[:, 1] - d[1] * r[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((p[:, 0] - ex) * r[:, 1] - (p[:, 1] - ey) * r[:, 0]) / den
            u = ((p[:, 0] - ex) * d[1] - (p[:, 1] - ey) * d[0]) / den
        ok = (t > 0) & (u >= 0) & (u <= 1)
        if not ok.any():
            continue
        dist = t[ok].min()
        h_img, w_img = info["depth"].shape
        centre = info["depth"][h_img // 2 - 2:h_img // 2 + 2, w_img // 2 - 1:w_img // 2 + 1]
        if (centre <= 0).any() or info["instances"][h_img // 2, w_img // 2] != 0 or dist > 600:
            continue  # an object or an opening in front, or beyond the buffer's range
        ratios.append(float(np.median(centre)) * MAP_UNITS_PER_METRE / dist)
    assert len(ratios) >= 10
    # Only one-sided walls are ray-cast; a step riser or window frame (two-sided lines)
    # in front makes the buffer read nearer, never farther, so the ratios have a long low
    # tail and a sharp cluster at the truth: judge the upper quantile. The uint8 buffer
    # also truncates by up to one unit (0.22 m).
    q = float(np.quantile(ratios, 0.8))
    assert q == pytest.approx(1.0, abs=0.08), f"80th percentile ratio {q:.3f}"
    assert max(ratios) < 1.1


def test_masks_boxes_and_drop_rule(env_factory):
    env = env_factory(scenes="test")
    rng = np.random.default_rng(0)
    kept = dropped = 0
    for ep in range(6):
        env.reset(seed=ep)
        for _ in range(60):
            _, _, _, _, info = env.step(int(rng.integers(3)))
            ids = set(np.unique(info["instances"])) - {0}
            assert ids == {o["object_id"] + 1 for o in info["objects"]}
            for o in info["objects"]:
                mask = info["instances"] == o["object_id"] + 1
                assert tuple(o["bbox"]) == tight_box(mask)
                assert keep_mask(mask, tuple(o["bbox"]))
                kept += 1
            st = env._game.get_state()
            named = [lab for lab in st.labels if category_of(lab.object_name)]
            dropped += len(named) - len(info["objects"])
    assert kept > 20 and dropped > 0


def test_drop_rule_known_answers():
    m = np.zeros((120, 160), bool)
    m[10:20, 10:20] = True  # 10 px: over 5% of both sides (8 and 6)
    assert keep_mask(m, tight_box(m))
    m2 = np.zeros_like(m)
    m2[10:20, 10:17] = True  # 7 px wide < 8 = 5% of 160
    assert not keep_mask(m2, tight_box(m2))
    m3 = np.zeros_like(m)
    m3[10:40, 10] = m3[10, 10:40] = True  # an L: 59 of 900 box pixels
    assert not keep_mask(m3, tight_box(m3))
    assert tight_box(m) == (10, 10, 10, 10)


def test_category_counts_match_protocol():
    for split, col in (("train", 0), ("test", 1)):
        counts = collections.Counter()
        for scene in SPLITS[split]:
            for name, _, _ in load_geometry(scene).objects:
                cid = category_of(name)
                if cid:
                    counts[CATEGORY_NAMES[cid]] += 1
        assert dict(counts) == {k: v[col] for k, v in PROTOCOL_COUNTS.items()}, split


def test_test_maps_hold_all_categories():
    for scene in SPLITS["test"]:
        cats = {category_of(n) for n, _, _ in load_geometry(scene).objects} - {None}
        assert cats == set(CATEGORY_NAMES), scene


def test_unknown_scene_errors_are_one_line():
    for bad in ["MAP99", "nowad:MAP01"]:  # the bad part must be named
        with pytest.raises(UserError) as e:
            resolve_scene(bad)
        msg = str(e.value)
        assert "\n" not in msg and "valid:" in msg
        assert (bad.split(":")[0] if ":" in bad else bad) in msg


def test_unknown_env_key(env_factory):
    from alp.envs.doom_env import make_env

    with pytest.raises(UserError, match="unknown env key.*resolutoin"):
        make_env({"resolutoin": "160x120"})
    with pytest.raises(UserError, match="unknown resolution '100x100'"):
        make_env({"resolution": "100x100", "scenes": "freedoom2:MAP01"}, seed=0)


@pytest.mark.parametrize("scene", ["freedoom2:MAP01", "freedoom2:MAP21"])
def test_fast_move_equals_vectorised_reference(scene):
    """The per-step collision loop agrees with the numpy free-space test sampled along the path."""
    geo = load_geometry(scene)
    rng = np.random.default_rng(0)
    blocked = compared = 0
    for _ in range(200):
        x, y, h = geo.sample_pose(rng)
        nx, ny, b = geo.move(x, y, h, 48.0)
        t = np.arange(4.0, 48.01, 4.0)
        px, py = x + t * np.cos(np.deg2rad(h)), y + t * np.sin(np.deg2rad(h))
        secs = geo.sector_at(px, py)
        # The reference knows one height per sector and no teleports: paths that meet a
        # lift or floor mover, or a teleport line, are left to the tests of those.
        near = {int(v) for dx in (-17, 0, 17) for dy in (-17, 0, 17)
                for v in geo.sector_at(np.append(px, x) + dx, np.append(py, y) + dy)}
        if geo.last_teleport is not None or near & set(geo.movers):
            continue
        compared += 1
        blocked += b
        # The player stands on the highest floor under its box at the previous point.
        z = geo.floor_under_box(np.concatenate([[x], px[:-1]]), np.concatenate([[y], py[:-1]]))
        ok = (secs >= 0) & geo.is_free(px, py, z)
        first = int(np.argmin(ok)) if not ok.all() else len(t)
        ref = (x, y) if first == 0 else (px[first - 1], py[first - 1])
        assert (nx, ny) == pytest.approx(ref, abs=1e-9)
        assert b == (first < len(t))
    assert compared >= 150 and 10 < blocked < compared - 10  # both outcomes were exercised


def test_solid_things_block_moves_and_starts():
    geo = load_geometry("freedoom2:MAP01")
    barrels = [(x, y) for n, x, y in geo.objects if n == "ExplosiveBarrel"]
    assert barrels
    approached = 0
    for bx, by in barrels:
        assert not geo.is_free(bx + 20, by)[0]  # inside 16 + 10 of the barrel's centre
        start = (bx - 80.0, by)
        if not geo.is_free(*start)[0]:
            continue
        x, y, blocked = geo.move(*start, 0.0, 80.0)
        if x < bx - 40:  # a wall on the way: not this barrel's doing
            continue
        # Stopped by the barrel: the boxes may not overlap (16 + 10 units).
        assert blocked and x <= bx - 26.0 + 1e-9
        approached += 1
    assert approached >= 1


def test_step_info_decodes_labels_on_demand(env_factory):
    import pickle

    from alp.envs.labels import depth_metres, instance_labels

    env = env_factory(scenes="freedoom2:MAP07")
    env.reset(seed=5)
    _, _, _, _, info = env.step(1)
    st = env._game.get_state()  # the same frame: nothing moved since
    assert "depth" in info and set(info) >= {"depth", "instances", "objects", "pose"}
    np.testing.assert_array_equal(info["depth"], depth_metres(st.depth_buffer, st.labels_buffer))
    inst, objs = instance_labels(st.labels_buffer, st.labels)
    np.testing.assert_array_equal(info["instances"], inst)
    assert info["objects"] == objs
    plain = pickle.loads(pickle.dumps(info))
    assert type(plain) is dict and set(plain) == set(info)


def test_episode_draws_depend_only_on_seed_and_index(env_factory):
    """A restarted worker can carry on the episode sequence: episode e of seed s is the same
    whether reached by e resets or asked for directly."""
    env = env_factory(scenes="train", labels=False)
    starts = []
    for e in range(3):
        _, info = env.reset(seed=11) if e == 0 else env.reset()
        starts.append((info["scene"], info["pose"].tolist(), info["episode_id"]))
    other = env_factory(scenes="train", labels=False)
    obs, info = other.reset(seed=11, options={"episode": 2})
    assert (info["scene"], info["pose"].tolist(), info["episode_id"]) == starts[2]
    _, info = other.reset()  # and goes on from there
    _, ref = env.reset()
    assert (info["scene"], info["pose"].tolist()) == (ref["scene"], ref["pose"].tolist())


def test_start_rule_puts_an_object_in_view_and_leaves_uniform_starts_alone(env_factory):
    """env.start_min_instances=1 (the smoke scale's): every episode starts with a labelled
    instance in view, redrawn from the episode's own seeded stream. 0 (the default) keeps the
    uniform start, the pose drawn first from that stream."""
    ruled = env_factory(scenes=["MAP01", "MAP02", "MAP03"], start_min_instances=1)
    plain = env_factory(scenes=["MAP01", "MAP02", "MAP03"])
    seen_empty = 0
    for seed in range(6):
        _, info = ruled.reset(seed=seed)
        assert len(info["objects"]) >= 1, seed
        _, p = plain.reset(seed=seed)
        seen_empty += len(p["objects"]) == 0
        rng = np.random.default_rng([seed, 0])
        rng.integers(3), rng.integers(2**31)  # the scene and the engine seed come first
        assert np.allclose(p["pose"], load_geometry(p["scene"]).sample_pose(rng)), seed
    assert seen_empty >= 1  # uniform starts do face empty views: the rule is what made the difference
    with pytest.raises(UserError, match="start_min_instances"):
        env_factory(scenes=["MAP01"], labels=False, start_min_instances=1)


def test_resolutions_are_parsed_by_one_function():
    """``env.resolution`` and ``env.obs_size`` (WxH) go through ``parse_wxh``; the engine's list
    of screen sizes sorts by it."""
    from alp.envs.vizdoom_game import parse_wxh, resolutions

    assert parse_wxh("160x120") == (160, 120) and parse_wxh("128X72") == (128, 72)
    for bad in ("160", "1x2x3", "wide x tall"):
        with pytest.raises(ValueError):
            parse_wxh(bad)
    names = sorted(resolutions(), key=parse_wxh)
    assert "160x120" in names and [parse_wxh(n) for n in names] == sorted(parse_wxh(n) for n in names)
