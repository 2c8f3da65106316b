"""Vectorised env and evaluation-set collection, on the real simulator."""
import contextlib
import io
import json

import numpy as np
import pytest

from alp.envs import make_vector_env


def test_workers_and_their_engines_run_at_the_nice_increment_a_restarted_one_too():
    """``nice=5``: each worker and the ViZDoom engine it starts run 5 nicer than this process,
    and so does the worker that replaces a killed one; 20 is refused in one line."""
    import os

    own = os.getpriority(os.PRIO_PROCESS, 0)
    venv = make_vector_env({"scenes": "freedoom2:MAP01"}, num_envs=2, seed=3, nice=5)
    try:
        venv.reset()
        venv.kill_worker(0)
        venv.step([0, 0])
        venv.step([0, 0])  # the new worker's engine is known after its first answer
        procs = venv.worker_pids() + [p for e in venv.engine_pids() for p in e]
        assert len(procs) >= 4
        assert [os.getpriority(os.PRIO_PROCESS, p) for p in procs] == [min(19, own + 5)] * len(procs)
    finally:
        venv.close()
    with pytest.raises(ValueError, match="nice=20"):
        make_vector_env({"scenes": "freedoom2:MAP01"}, num_envs=1, nice=20)


def test_killed_worker_is_replaced_others_continue():
    venv = make_vector_env({"scenes": "freedoom2:MAP01,freedoom2:MAP02"}, num_envs=2, seed=3)
    try:
        obs, info = venv.reset()
        assert obs["rgb"].shape == (2, 120, 160, 3)
        for _ in range(5):
            obs, _, _, _, info = venv.step([0, 1])
        before = info["pose"].copy()
        pids = venv.worker_pids()
        engines = venv.engine_pids()
        assert all(engines), "each worker runs a ViZDoom engine process"
        venv.kill_worker(1)
        obs, _, _, trunc, info = venv.step([1, 1])
        assert info["worker_restarted"].tolist() == [False, True]
        assert trunc.tolist() == [False, True] and info["episode_end"][1]
        assert venv.worker_pids()[0] == pids[0] and venv.worker_pids()[1] != pids[1]
        import os
        for pid in engines[1]:  # the dead worker's engine was not left behind
            assert not os.path.exists(f"/proc/{pid}") or open(f"/proc/{pid}/stat").read().split()[2] == "Z"
        # Worker 0 carried on its episode: one left turn from where it was.
        assert info["pose"][0][:2].tolist() == before[0][:2].tolist()
        assert info["step"][0] == 6 and info["step"][1] == 0
        obs, _, _, _, info = venv.step([0, 0])
        assert not info["worker_restarted"].any() and info["step"].tolist() == [7, 1]
        assert info["depth"].shape == (2, 120, 160) and info["instances"].dtype == np.int32
    finally:
        venv.close()


def test_vector_env_matches_single_env_with_same_seed(env_factory):
    venv = make_vector_env({"scenes": "train"}, num_envs=2, seed=21)
    try:
        obs, info = venv.reset()
        env = env_factory(scenes="train")
        o1, i1 = env.reset(seed=22)  # worker 1 is seeded with seed + 1
        np.testing.assert_array_equal(obs["rgb"][1], o1["rgb"])
        for a in [0, 0, 1, 0, 2, 0]:
            obs, _, _, _, info = venv.step([a, a])
            o1, _, _, _, i1 = env.step(a)
        np.testing.assert_array_equal(obs["rgb"][1], o1["rgb"])
        np.testing.assert_array_equal(info["pose"][1], i1["pose"])
    finally:
        venv.close()


def test_collected_set_is_coco_and_self_ap50_is_100(eval_set):
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    from alp.data.coco import load_dataset

    ds = load_dataset(eval_set)
    assert len(ds) == 15
    meta = json.loads((eval_set / "metadata.json").read_text())
    assert {m["scene"] for m in meta} == {f"freedoom2:MAP{m}" for m in ("07", "11", "16", "18", "23")}
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(eval_set / "annotations.json"))
    anns = gt.dataset["annotations"]
    assert len(anns) > 0, "no labelled object in 15 test-split frames"
    for iou in ("bbox", "segm"):
        dets = [{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"],
                 "segmentation": a["segmentation"], "score": 1.0} for a in anns]
        with contextlib.redirect_stdout(io.StringIO()):
            ev = COCOeval(gt, gt.loadRes(dets), iou)
            ev.evaluate(); ev.accumulate(); ev.summarize()
        assert ev.stats[1] == pytest.approx(1.0)  # AP50 = 100
    image, target = ds[0]
    assert image.shape == (3, 120, 160) and target["depth"].shape == (120, 160)


def test_collect_is_deterministic_and_resumes_exactly(tmp_path, eval_set):
    from alp.data.collect_eval import collect_eval
    from alp.data.coco import CocoWriter

    # Interrupt after 4 images (simulated: write 4 with the same poses, then abandon).
    out = tmp_path / "partial"
    import alp.data.collect_eval as ce

    real = ce.CocoWriter

    class Interrupting(real):
        def add(self, *a, **k):
            if self.num_written >= 4:
                raise KeyboardInterrupt
            return super().add(*a, **k)

    ce.CocoWriter = Interrupting
    try:
        with pytest.raises(KeyboardInterrupt):
            collect_eval({}, "test", 3, out, seed=7, progress=False, min_instances=0)
    finally:
        ce.CocoWriter = real
    status = json.loads((out / "status.json").read_text())
    assert status["complete"] is False and status["images"] == 4
    from alp.data.coco import load_dataset
    from alp.errors import UserError

    with pytest.raises(UserError, match="partial"):
        load_dataset(out)
    collect_eval({}, "test", 3, out, seed=7, resume=True, progress=False, min_instances=0)
    a = json.loads((out / "annotations.json").read_text())
    b = json.loads((eval_set / "annotations.json").read_text())
    assert a["annotations"] == b["annotations"] and a["images"] == b["images"]
    for i in range(15):
        assert (out / f"rgb/{i:06d}.png").read_bytes() == (eval_set / f"rgb/{i:06d}.png").read_bytes()
    assert isinstance(CocoWriter, type)


def test_cli_collect_and_show(tmp_path):
    from alp.cli import main

    out = tmp_path / "train"
    assert main(["collect-eval", "--split", "train", "--images-per-scene", "1", "--out", str(out), "--show"]) == 0
    assert (out / "figures" / "grid.png").stat().st_size > 10_000
    assert (out / "figures" / "poses_map.png").stat().st_size > 10_000
    assert (out / "config.yaml").exists()
    # The same out dir again: a one-line error, and the dataset is left as it was.
    before = (out / "annotations.json").read_bytes()
    assert main(["collect-eval", "--split", "train", "--images-per-scene", "1", "--out", str(out)]) == 2
    assert (out / "annotations.json").read_bytes() == before
    assert main(["collect-eval", "--split", "train", "--out", str(tmp_path / "x"), "env.resolutoin=1"]) == 2


def test_stepping_env_slices_in_turn_equals_full_steps():
    """env_groups' double-buffered sampling: two halves sent and received in turn give
    the same frames and infos as stepping all envs together."""
    cfg = {"scenes": "train", "labels": False}
    full, halves = make_vector_env(cfg, num_envs=4, seed=5), make_vector_env(cfg, num_envs=4, seed=5)
    try:
        full.reset()
        halves.reset()
        lo, hi = slice(0, 2), slice(2, 4)
        rng = np.random.default_rng(0)
        for _ in range(6):
            a = rng.integers(3, size=4)
            obs, _, _, _, info = full.step(a)
            halves.step_send(a[lo], lo)
            halves.step_send(a[hi], hi)
            obs_hi, _, _, _, info_hi = halves.step_recv(hi)  # out of order on purpose
            obs_lo, _, _, _, info_lo = halves.step_recv(lo)
            assert np.array_equal(obs["rgb"], np.concatenate([obs_lo["rgb"], obs_hi["rgb"]]))
            assert np.array_equal(info["pose"], np.concatenate([info_lo["pose"], info_hi["pose"]]))
        with pytest.raises(RuntimeError, match="no step in flight"):
            halves.step_recv(lo)
    finally:
        full.close()
        halves.close()


def test_vector_labels_are_read_lazily_and_match_the_single_env(env_factory):
    """Labels are decoded by the worker only when read (as in DoomEnv), equal the
    in-process env's, and reading them after those envs stepped again is refused."""
    venv = make_vector_env({"scenes": "train"}, num_envs=1, seed=21)
    try:
        venv.reset()
        env = env_factory(scenes="train")
        env.reset(seed=21)
        for a in [0, 1, 0]:
            _, _, _, _, info = venv.step([a])
            _, _, _, _, i1 = env.step(a)
        np.testing.assert_array_equal(info["depth"][0], i1["depth"])
        np.testing.assert_array_equal(info["instances"][0], i1["instances"])
        assert [o["bbox"] for o in info["objects"][0]] == [list(o["bbox"]) for o in i1["objects"]]
        _, _, _, _, later = venv.step([0])
        stale = venv.step([0])[4]  # `later` now describes an older step
        with pytest.raises(RuntimeError, match="before those envs step again"):
            later["depth"]
        assert stale["depth"].shape == (1, 120, 160)
    finally:
        venv.close()


def test_the_field_of_view_precheck_skips_renders_and_changes_no_image(tmp_path, monkeypatch):
    """``collect_eval``'s precheck leaves out the renders of draws with no labelled thing in view.
    On MAP16 (sparse: ~19 draws per image) it writes the same images, depth maps and annotations
    as rendering every draw, with fewer renders. An exact check, on the real simulator."""
    from alp.data.collect_eval import collect_eval
    from alp.envs.doom_env import DoomEnv

    renders = []
    reset = DoomEnv.reset
    monkeypatch.setattr(DoomEnv, "reset", lambda self, **kw: (renders.append(1), reset(self, **kw))[1])
    out = {}
    for precheck in (False, True):
        renders.clear()
        d = collect_eval({}, ["freedoom2:MAP16"], 4, tmp_path / str(precheck), seed=7, progress=False,
                         precheck=precheck)
        out[precheck] = (len(renders), d)
    (full, a), (fewer, b) = out[False], out[True]
    assert fewer < full
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and p.suffix in (".png", ".npy", ".npz",
                                                                                            ".json", ".jsonl"))
    assert len(files) >= 8 and files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file()
                                               and p.suffix in (".png", ".npy", ".npz", ".json", ".jsonl"))
    differ = [str(f) for f in files if (a / f).read_bytes() != (b / f).read_bytes()]
    assert differ == [], differ
