"""The occupancy-map frontier explorer (map_explorer) on the real simulator."""
import numpy as np
import pytest

from alp.config import load_config, save_config
from alp.explore.map_explorer import FREE, OCCUPIED, FrontierExplorer, OccupancyMap
from alp.rl.evaluate import evaluate_policy, paired
from alp.rl.trainer import pretrain

SCENES = "freedoom2:MAP01,freedoom2:MAP03,freedoom2:MAP04"


def _segment_distance(pts: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Distance of points [N, 2] to the nearest of segments [S, 4] (x0, y0, x1, y1)."""
    a, b = seg[None, :, :2], seg[None, :, 2:]
    d = b - a
    t = np.clip(((pts[:, None] - a) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-9), 0, 1)
    return np.linalg.norm(pts[:, None] - (a + t[..., None] * d), axis=-1).min(1)


def test_mark_counts_each_cell_once_per_frame():
    """Known answer: points that share a cell add ``weight`` to it once; the grid grows (with
    a margin) to take points outside it, and the counts stay with their places."""
    m = OccupancyMap(cell=10.0, centre=(0.0, 0.0), size=8)  # cells of 10 map units
    at = lambda x, y: tuple(m.to_cell(np.array([x, y])))  # noqa: E731  the cell of a place, now
    assert at(1.0, 1.0) == (4, 4) and at(15.0, 1.0) == (4, 5)
    m.mark(np.array([[1.0, 1.0], [9.0, 2.0], [5.0, 5.0], [15.0, 1.0]]), OCCUPIED)  # 3 points in one cell
    m.mark(np.array([[1.0, 1.0], [1.5, 1.5]]), OCCUPIED, weight=3)
    assert m.hits[at(1.0, 1.0)] == 4 and m.hits[at(15.0, 1.0)] == 1 and m.hits.sum() == 5
    m.mark(np.array([[-35.0, -35.0], [-35.0, -35.0], [400.0, 1.0]]), FREE)  # both sides: the grid grows
    assert m.hits.shape[0] > 8 and m.hits.shape[1] > 40 and m.hits.shape == m.frees.shape
    assert m.frees[at(-35.0, -35.0)] == 1 and m.frees[at(400.0, 1.0)] == 1 and m.frees.sum() == 2
    assert m.hits[at(1.0, 1.0)] == 4 and m.hits[at(15.0, 1.0)] == 1 and m.hits.sum() == 5


def test_occupied_cells_lie_on_the_true_walls(env_factory):
    """The depth projection (pinhole, 90 degree field of view, eye height) puts obstacles
    where the map's lines are: most occupied cells are within a cell diagonal of a line."""
    from alp.envs.geometry_cache import load_geometry

    geo = load_geometry("freedoom2:MAP01")
    env = env_factory(scenes="freedoom2:MAP01")
    rng = np.random.default_rng(3)
    near = []
    for _ in range(5):
        obs, info = env.reset(options={"pose": geo.sample_pose(rng)})
        ex = FrontierExplorer()
        for _ in range(12):  # look all around
            ex.observe(info["depth"], info["pose"])
            obs, _, _, _, info = env.step(1)
        occ = np.argwhere(ex.map.grid == OCCUPIED)
        d = _segment_distance(ex.map.cell_centre(occ), geo.seg)
        near.append(float(np.mean(d < 24.0)))
    assert np.mean(near) > 0.8, near


class FullSearchExplorer(FrontierExplorer):
    """The explorer as it was before the search stopped at a kept goal: always Dijkstra to
    every cell."""

    @staticmethod
    def _search(cost, start, end=None):
        return FrontierExplorer._search(cost, start)


def test_a_kept_goal_search_stops_early_and_acts_as_the_full_search(env_factory):
    """Exact: on a real walk of 300 steps, stopping Dijkstra once the kept goal is settled
    gives the full search's action at every step (and keeps goals on most of them)."""
    env = env_factory(scenes="freedoom2:MAP01")
    obs, info = env.reset(seed=5)
    depth = info["depth"]  # what the explorer projects: metres per pixel of the frame (0 = invalid)
    assert depth.dtype == np.float32 and depth.shape == obs["rgb"].shape[:2] and (depth > 0).mean() > 0.5
    fast, full = FrontierExplorer(), FullSearchExplorer()
    early = []
    stopped = FrontierExplorer._search
    calls = {"end": 0}

    def counting(cost, start, end=None):
        calls["end"] += end is not None
        return stopped(cost, start, end)

    fast._search = counting
    for t in range(300):
        for ex in (fast, full):
            ex.observe(info["depth"], info["pose"], bool(info.get("blocked", False)))
        a, b = fast.act(), full.act()
        assert a == b and fast.goal == full.goal, (t, a, b, fast.goal, full.goal)
        obs, _, _, _, info = env.step(a)
    moved = np.linalg.norm(np.asarray(fast.path_xy[-1]) - np.asarray(fast.path_xy[0]))
    assert moved > 100.0  # it went somewhere (map units)
    assert calls["end"] > 150, calls  # most steps kept their goal: the early stop was exercised


def _run_dir(tmp_path, name):
    cfg = load_config(name, "smoke")
    save_config(cfg, tmp_path / name / "config.yaml")
    return tmp_path / name


def test_coverage_beats_random_on_fixed_episodes(tmp_path):
    kw = dict(split=SCENES, episodes_per_scene=1, max_steps=160, progress=False)
    ex = evaluate_policy(_run_dir(tmp_path, "map_explorer"), **kw)
    rnd = evaluate_policy(_run_dir(tmp_path, "random"), **kw)
    p = paired(ex, rnd)
    assert p["pairs"] == 3 and p["a_better"] >= 2, (ex["episodes"], rnd["episodes"])
    # Relative: coverage is a share of the whole reachable floor, which the prepared maps
    # (protocol v2) made several times larger than 160 steps can cover.
    assert ex["mean"] > 1.5 * rnd["mean"], (ex["mean"], rnd["mean"])
    assert set(ex["occupancy"]) == set(SCENES.split(","))
    # the uniform random policy repeats its previous action a third of the time (477 transitions)
    assert abs(rnd["repeat_rate"] - 1 / 3) < 0.1 and abs(rnd["repeat_rate_if_independent"] - 1 / 3) < 0.05


def test_pretrain_collects_a_dataset_and_resumes_exactly(tmp_path):
    # Uniform picks (collect.min_instances=0) from whole-run episodes (env.max_steps=512: each env stays
    # on its scene), so the quota of 2 scenes x 2 images is met whatever the frames hold
    over = ["log.progress=false", "total_frames=256", "log.checkpoint_every=100", "collect.images_per_scene=2",
            "collect.events=2", "collect.min_instances=0", "env.max_steps=512",
            "env.scenes=[freedoom2:MAP01,freedoom2:MAP03]"]
    _, full = pretrain(load_config("map_explorer", "smoke", over), tmp_path / "full", log=False)
    assert (tmp_path / "full" / "dataset" / "annotations.json").exists()
    assert not (tmp_path / "full" / "repr.pt").exists()  # no representation is learned
    assert full.collector.writer.num_written == 4
    _, first = pretrain(load_config("map_explorer", "smoke", over), tmp_path / "split", max_updates=2, log=False)
    _, second = pretrain(load_config("map_explorer", "smoke", over), tmp_path / "split", resume=True, log=False)
    assert second.update == full.update == 4
    np.testing.assert_array_equal(np.concatenate(full.sampler.action_log), np.concatenate(second.sampler.action_log))
    moves = np.concatenate(full.sampler.action_log)
    assert 0.2 < np.mean(moves == 0) < 0.95  # it walks and turns, not one action only
