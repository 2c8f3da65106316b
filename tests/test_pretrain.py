"""Stage 1 on the real simulator: resume exactness, learning, random, collection, DD-PPO."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from alp.config import load_config
from alp.rl.trainer import pretrain

LOSS_KEYS = ("ppo/total_loss", "ppo/value_loss", "idm/loss", "reward/loss", "reward/intrinsic_raw")


def _cfg(name, *over):
    return load_config(name, "smoke", ["log.progress=false", *over])


@pytest.mark.parametrize("groups", [1, 2])
def test_resume_reproduces_the_losses_of_an_uninterrupted_run(tmp_path, groups):
    """With env_groups=2 the envs are stepped in two staggered halves; the resume replays
    the logged actions with plain full steps, so it also checks that the pipelined rollout
    stored each env's own frames, actions and episode ends."""
    over = ("total_frames=512", "log.checkpoint_every=100", f"env_groups={groups}")
    _, full = pretrain(_cfg("rnd_alp", *over), tmp_path / "full", max_updates=4, log=False)
    code, first = pretrain(_cfg("rnd_alp", *over), tmp_path / "split", max_updates=2, log=False)
    assert code == 0 and (tmp_path / "split" / "checkpoint.pt").exists()
    saved = torch.load(tmp_path / "split" / "checkpoint.pt", weights_only=False)["config"]
    assert type(saved) is dict and saved == first.cfg.to_dict()  # plain data: the typed config's dump
    _, second = pretrain(_cfg("rnd_alp", *over), tmp_path / "split", resume=True, max_updates=2, log=False)
    assert second.update == 4
    for a, b in zip(full.history[2:], second.history):
        for k in LOSS_KEYS:
            assert a[k] == pytest.approx(b[k], rel=1e-5, abs=1e-7), (k, a["update"])
    # the weights end the same too
    sa = full.nets.actor_critic.state_dict()
    sb = second.nets.actor_critic.state_dict()
    assert all(torch.allclose(sa[k].float(), sb[k].float(), atol=1e-6) for k in sa)


def test_resume_after_a_worker_restart_reproduces_the_run(tmp_path):
    """ViZDoom can segfault: the dead worker is replaced, the restart is logged, and a
    resume replays it (killing the worker at the same step), so the losses match."""
    from alp.rl.trainer import Pretrainer

    cfg = _cfg("rnd_alp", "total_frames=512", "log.checkpoint_every=100", "collect.enabled=false")
    tr = Pretrainer(cfg, tmp_path / "run", log=False)
    try:
        tr.train_update()
        tr.envs.kill_worker(1)
        tr.train_update()  # its first step finds worker 1 dead
        assert tr.episodes.worker_restarts == 1 and tr.episodes.restart_log == [(tr.T, 1)]
        tr.save_checkpoint()
        after = tr.train_update()
    finally:
        tr.close()
    again = Pretrainer(cfg, tmp_path / "run", resume=True, log=False)
    try:
        assert again.episodes.worker_restarts == 1 and again.episodes.restart_log == [(again.T, 1)]
        replayed = again.train_update()
    finally:
        again.close()
    for k in LOSS_KEYS:
        assert after[k] == pytest.approx(replayed[k], rel=1e-5, abs=1e-7), k


@pytest.mark.slow
def test_smoke_learning_idm_accuracy_rises_above_chance(tmp_path):
    cfg = _cfg("rnd_alp", "total_frames=3072", "collect.enabled=false", "ppo.lr=0.001", "ppo.lr_anneal=false")
    code, tr = pretrain(cfg, tmp_path / "run", log=False)
    assert code == 0
    acc = [m["idm/accuracy"] for m in tr.history]
    assert np.mean(acc[:3]) < 0.45
    assert np.mean(acc[-4:]) > 0.5, acc


def test_random_collects_labelled_frames_and_exports_repr(tmp_path):
    cfg = _cfg("random", "total_frames=256", "collect.images_per_scene=1", "collect.events=2",
               "env.scenes=[MAP01,MAP02]", "record_frames.enabled=true", "record_frames.chunk_size=64")
    code, tr = pretrain(cfg, tmp_path / "run")
    assert code == 0
    out = tmp_path / "run"
    blob = torch.load(out / "repr.pt", weights_only=False)
    assert blob["arch"] == "resnet18" and "conv1.weight" in blob["state_dict"]
    assert blob["code_version"]["alp"] and "git_commit" in blob["code_version"]
    ann = json.loads((out / "dataset" / "annotations.json").read_text())
    assert 1 <= len(ann["images"]) <= 2
    frames = sorted((out / "frames").glob("chunk_*.npz"))
    total = sum(len(np.load(p)["action"]) for p in frames)
    assert total == 256
    assert (out / "config.yaml").exists() and any((out / "tb").iterdir())


def test_snapshot_frames_export_the_representation_as_the_run_passes_them(tmp_path):
    """log.snapshot_frames: 64 frames per update (2 envs x 32 steps); the last snapshot is the
    final repr.pt exactly, an earlier one is the backbone of that moment, not of the end."""
    cfg = _cfg("rnd_alp", "total_frames=256", "collect.enabled=false", "log.snapshot_frames=[100,256]")
    code, _ = pretrain(cfg, tmp_path / "run", log=False)
    assert code == 0
    snaps = sorted(p.name for p in (tmp_path / "run" / "snapshots").iterdir())
    assert snaps == ["repr-100.pt", "repr-256.pt"]
    early = torch.load(tmp_path / "run" / "snapshots" / "repr-100.pt", weights_only=False)
    last = torch.load(tmp_path / "run" / "snapshots" / "repr-256.pt", weights_only=False)
    final = torch.load(tmp_path / "run" / "repr.pt", weights_only=False)
    assert early["frames"] == 128 and last["frames"] == 256  # the first update at or past 100
    assert all(torch.equal(last["state_dict"][k], final["state_dict"][k]) for k in final["state_dict"])
    assert not torch.equal(early["state_dict"]["conv1.weight"], final["state_dict"]["conv1.weight"])


def test_non_finite_loss_stops_and_keeps_last_good_checkpoint(tmp_path, monkeypatch):
    from alp.rl import ppo as ppo_mod
    cfg = _cfg("rnd_alp", "total_frames=512", "log.checkpoint_every=1", "collect.enabled=false")
    orig = ppo_mod.PPO.minibatch_loss
    calls = {"n": 0}

    def bad(self, batch, clip):
        loss, m = orig(self, batch, clip)
        calls["n"] += 1
        return (loss * float("nan") if calls["n"] > 8 else loss), m  # update 2 diverges

    monkeypatch.setattr(ppo_mod.PPO, "minibatch_loss", bad)
    code, tr = pretrain(cfg, tmp_path / "run", log=False)
    assert code == 3
    ckpt = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    assert ckpt["update"] == 1
    assert all(torch.isfinite(v).all() for v in ckpt["models"]["actor_critic"].values() if v.is_floating_point())


@pytest.mark.slow
def test_ddppo_two_ranks_keep_identical_weights(tmp_path):
    script = tmp_path / "rank.py"
    script.write_text(
        "import sys, torch\n"
        "from alp.config import load_config\n"
        "from alp.rl.trainer import pretrain\n"
        "if __name__ == '__main__':\n"
        "    cfg = load_config('rnd_alp', 'smoke', ['log.progress=false', 'collect.enabled=false',\n"
        "                      'num_envs=2', 'total_frames=256', 'device=cpu'])\n"
        "    code, tr = pretrain(cfg, sys.argv[1], log=False)\n"
        "    import torch.distributed as dist\n"
        "    sd = tr.nets.actor_critic.state_dict()\n"
        "    flat = torch.cat([v.float().flatten() for v in sd.values()])\n"
        "    torch.save(flat, f'{sys.argv[1]}/weights_rank{tr.rank}.pt')\n")
    import socket
    with socket.socket() as sock:  # a free port for the rendezvous
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", f"--master_port={port}",
                    str(script), str(tmp_path / "run")], check=True, env=env, timeout=600)
    w0 = torch.load(tmp_path / "run" / "weights_rank0.pt")
    w1 = torch.load(tmp_path / "run" / "weights_rank1.pt")
    init = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    assert torch.equal(w0, w1)
    assert init["update"] == 2


def test_episode_log_pairs_runs_by_env_and_scene(tmp_path):
    """episodes.jsonl gets one line per finished episode; with one seed two methods draw the
    same scenes per env, so their episodes pair up (alp.rl.run_files.paired_coverage)."""
    from alp.rl.run_files import coverage_summary, paired_coverage, read_episodes

    over = ("total_frames=256", "env.max_steps=32", "collect.enabled=false", "log.map_every=0")
    for name in ("random", "rnd_alp"):
        code, _ = pretrain(_cfg(name, *over), tmp_path / name)
        assert code == 0
    eps = read_episodes(tmp_path / "random")
    assert len(eps) == 8 and {e["env"] for e in eps} == {0, 1}
    assert all(0.0 < e["coverage"] <= 1.0 and e["length"] >= 32 for e in eps)
    s = coverage_summary(tmp_path / "random")
    assert s["episodes"] == 8 and s["frames"] == 256
    p = paired_coverage(tmp_path / "rnd_alp", tmp_path / "random")
    assert p["pairs"] == 8 and p["same_scene"] == 8


def test_ppo_sf_runs_gru_conv_encoder_on_resized_frames_in_two_env_groups(tmp_path):
    """The Sample-Factory-shaped throughput config: 128x72 frames resized in the workers,
    conv encoder, GRU state [N, 1, 512], two env groups stepped in turn."""
    from alp.rl.trainer import Pretrainer

    tr = Pretrainer(_cfg("ppo_sf", "log.checkpoint_every=0"), tmp_path / "run", log=False)
    try:
        assert tr.envs.single_observation_space["rgb"].shape == (72, 128, 3)
        assert tr.nets.actor_critic.core_type == "gru" and tr.storage.state.shape == (2, 1, 512)
        assert len(tr.sampler.env_slices) == 2
        before = {k: v.clone() for k, v in tr.nets.actor_critic.state_dict().items()}
        m = [tr.train_update() for _ in range(2)][-1]
        assert np.isfinite(m["ppo/total_loss"]) and tr.storage.obs.shape[2:] == (72, 128, 3)
        after = tr.nets.actor_critic.state_dict()
        assert any(not torch.equal(before[k], after[k]) for k in before)
        assert tr.sampler.action_log[-1].shape == (32, 2)
    finally:
        tr.close()


def test_bench_variant_pythonpath_runs_that_code_not_the_working_directorys(tmp_path, monkeypatch):
    """`alp bench pretrain --configs NAME:PYTHONPATH=OLD_CHECKOUT` times OLD's code side by side:
    its child must import alp from that path even when the bench runs from inside a checkout
    (``python -m`` would put the working directory first). A stand-in package answers here, so
    the test shows which alp the child imported."""
    from alp.bench.pretrain import bench_one_process
    monkeypatch.chdir(Path(__file__).resolve().parents[1])  # the repository root, which holds alp/
    # a checkout of now (alp/bench/pretrain.py) and one from before issue 31 (alp/rl/bench.py)
    for checkout, module in (("new", "bench/pretrain.py"), ("old", "rl/bench.py")):
        fake = tmp_path / checkout / "alp" / module
        fake.parent.mkdir(parents=True)
        (tmp_path / checkout / "alp" / "__init__.py").write_text("")
        (fake.parent / "__init__.py").write_text("")
        fake.write_text('import json, sys\nprint("BENCH_ROW " + json.dumps({"file": __file__, "args": sys.argv[1:]}))\n')
        row = bench_one_process(f"random:PYTHONPATH={tmp_path / checkout}", "smoke", 1)
        assert row["file"] == str(fake) and len(row["args"]) == 1 and '"scale": "smoke"' in row["args"][0]
