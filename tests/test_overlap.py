"""Overlapped rollouts (``ppo.overlap``) and bf16 autocast (``speed.bf16``), on the real simulator.

The overlapped loop runs the update in a background thread while the main thread acts with a
copy of the policy; these tests check the lag (each rollout is acted by the weights from one
update back), that a seeded run does not depend on the threads' timing (a run killed with
SIGKILL and resumed ends bit-identical to an uninterrupted one), and the bf16 switch.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from alp.config import load_config
from alp.errors import UserError
from alp.rl.trainer import Pretrainer, pretrain

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ["--scale", "smoke", "log.progress=false", "ppo.overlap=true"]


def _cfg(name, *over):
    return load_config(name, "smoke", ["log.progress=false", "ppo.overlap=true", *over])


def _weights(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("name", ["rnd_alp", "ppo_sf"])
def test_each_rollout_is_acted_by_the_weights_from_one_update_back(tmp_path, name):
    """Rollouts 0 and 1 are acted by the initial weights, rollout r by the weights after r - 1
    updates; after each update the acting copy holds the learner's weights again. ppo_sf runs
    its GRU in two env groups, rnd_alp its LSTM with IDM and an RND reward."""
    cfg = _cfg(name, "collect.enabled=false", "log.checkpoint_every=0")
    tr = Pretrainer(cfg, tmp_path / "run", log=False)
    acted_by: list[dict] = []
    rollout = tr.sampler.rollout

    def recording_rollout(*args, **kw):
        acted_by.append(_weights(tr.sampler.actor.actor_critic))
        return rollout(*args, **kw)

    tr.sampler.rollout = recording_rollout
    try:
        assert tr.sampler.actor.actor_critic is tr.overlap.acting is not tr.nets.actor_critic
        after = [_weights(tr.nets.actor_critic)]  # after[u]: the learner's weights after u updates
        for _ in range(3):
            m = tr.train_update()
            after.append(_weights(tr.nets.actor_critic))
            assert _same(_weights(tr.overlap.acting), after[-1])
            assert m["ppo/approx_kl_first"] == m["ppo/approx_kl_first"]  # a real update ran (not NaN)
    finally:
        tr.close()
    assert len(acted_by) == 4  # rollouts 0..3: the first update also acted rollout 0
    assert not _same(after[0], after[1])  # the updates moved the weights, so the check below can fail
    assert _same(acted_by[0], after[0]) and _same(acted_by[1], after[0])
    assert _same(acted_by[2], after[1]) and _same(acted_by[3], after[2])


def _ckpt(run: Path) -> dict:
    return torch.load(run / "checkpoint.pt", weights_only=False)


def _journal(run: Path) -> list[dict]:
    import json
    return [json.loads(line)["meta"] for line in (run / "dataset" / "journal.jsonl").read_text().splitlines()[1:]]


def test_killed_with_sigkill_and_resumed_ends_as_the_uninterrupted_run(tmp_path):
    """rnd_alp at smoke scale with overlap, 6 updates, collecting labelled frames: killed with
    SIGKILL once its first checkpoint exists (it holds a rollout acted but not learned from),
    then resumed to the end (with ``overlap_worker_nice=0``). Its networks, optimiser, normaliser,
    episode log and dataset equal those of an uninterrupted run, bit for bit; so nothing depends on
    the threads' timing or the workers' priority."""
    over = ["log.checkpoint_every=1", "env.max_steps=48"]  # episodes end: their log is checked
    full, run = tmp_path / "full", tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    alp = [sys.executable, "-m", "alp.cli", "pretrain", "--config", "rnd_alp"]
    subprocess.run([*alp, "--out", str(full), "--max-updates", "6", *SMOKE, *over], env=env, check=True,
                   capture_output=True)
    proc = subprocess.Popen([*alp, "--out", str(run), "--max-updates", "6", *SMOKE, *over], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    t0 = time.monotonic()
    while not (run / "checkpoint.pt").exists() and proc.poll() is None and time.monotonic() - t0 < 300:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    assert proc.wait() == -signal.SIGKILL
    killed_at = _ckpt(run)["update"]
    assert 1 <= killed_at < 6
    assert _ckpt(run)["overlap"]["pending"] is not None  # the in-flight rollout was checkpointed
    # resumed with its workers at this process's priority, not 10 nicer: a priority may change on
    # resume, and the numbers do not depend on it
    subprocess.run([*alp, "--out", str(run), "--resume", "--max-updates", str(6 - killed_at), *SMOKE, *over,
                    "overlap_worker_nice=0"], env=env, check=True, capture_output=True)
    a, b = _ckpt(run), _ckpt(full)
    assert a["update"] == b["update"] == 6
    for net, state in b["models"].items():
        for k, v in state.items():
            assert torch.equal(v, a["models"][net][k]), (net, k)
    for k, v in b["ppo_optimizer"]["state"].items():
        assert all(torch.equal(v[s], a["ppo_optimizer"]["state"][k][s]) for s in v), k
    assert a["normalizer"]["rms"] == b["normalizer"]["rms"]
    episodes = (full / "episodes.jsonl").read_text().splitlines()
    assert len(episodes) >= 4 and (run / "episodes.jsonl").read_text().splitlines() == episodes
    assert _journal(run) == _journal(full) and len(_journal(full)) > 0


def test_split_run_in_process_continues_exactly(tmp_path):
    """2 updates, then a resume for 2 more, as one run of 4: the same losses and weights, and
    the resume restored the pending rollout (its update's losses match)."""
    over = ("collect.enabled=false", "log.checkpoint_every=100")
    _, full = pretrain(_cfg("rnd_alp", *over), tmp_path / "full", max_updates=4, log=False)
    _, first = pretrain(_cfg("rnd_alp", *over), tmp_path / "split", max_updates=2, log=False)
    _, second = pretrain(_cfg("rnd_alp", *over), tmp_path / "split", resume=True, max_updates=2, log=False)
    assert second.update == 4
    for a, b in zip(full.history[2:], second.history):
        for k in ("ppo/total_loss", "idm/loss", "reward/loss", "reward/intrinsic_raw", "policy/action_share_0"):
            assert a[k] == b[k], (k, a["update"])
    assert _same(_weights(full.nets.actor_critic), _weights(second.nets.actor_critic))


def test_with_overlap_the_env_workers_yield_to_the_update_and_without_it_they_do_not(tmp_path):
    """``overlap_worker_nice`` (10 by default) applies with ``ppo.overlap`` alone: the synchronous
    loop's acting is its critical path, so its workers keep this process's priority."""
    import os

    own = os.getpriority(os.PRIO_PROCESS, 0)
    for overlap, want in (("true", min(19, own + 10)), ("false", own)):
        cfg = _cfg("rnd_alp", "collect.enabled=false", "log.checkpoint_every=0", f"ppo.overlap={overlap}")
        tr = Pretrainer(cfg, tmp_path / f"run-{overlap}", log=False)
        try:
            assert [os.getpriority(os.PRIO_PROCESS, p) for p in tr.envs.worker_pids()] == [want] * tr.num_envs
        finally:
            tr.close()


def test_overlap_with_ddppo_is_refused_in_one_line(tmp_path, monkeypatch):
    monkeypatch.setenv("WORLD_SIZE", "2")
    with pytest.raises(UserError, match="ppo.overlap=true with DD-PPO"):
        Pretrainer(_cfg("rnd_alp"), tmp_path / "run", log=False)
    assert not (tmp_path / "run").exists()


# ----------------------------------------------------------------------------- bf16

CPUINFO = "processor\t: 0\nflags\t\t: fpu sse2 avx2 {extra}\n\nprocessor\t: 1\nflags\t\t: fpu sse2 avx2 {extra}\n"


def test_bf16_is_detected_from_the_cpu_flags_and_falls_back_to_fp32_with_a_note(capsys):
    from alp.models.precision import autocast_device, cpu_bf16_flags

    cpu = torch.device("cpu")
    assert cpu_bf16_flags(CPUINFO.format(extra="avx512f avx512_bf16")) == ["avx512_bf16"]
    assert cpu_bf16_flags(CPUINFO.format(extra="amx_bf16 amx_tile avx512_bf16")) == ["amx_bf16", "avx512_bf16"]
    assert autocast_device(cpu, True, CPUINFO.format(extra="amx_bf16")) == "cpu"
    assert autocast_device(cpu, False, CPUINFO.format(extra="amx_bf16")) is None
    assert capsys.readouterr().err == ""
    assert autocast_device(cpu, True, CPUINFO.format(extra="avx512f")) is None  # no native bf16
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "stays fp32" in err[0] and "avx512_bf16" in err[0]


def test_bf16_update_runs_the_backbone_in_bf16_and_the_heads_in_fp32(tmp_path, monkeypatch):
    """With speed.bf16 on a CPU that has it (the flags are faked where it does not: autocast
    itself runs on any CPU), the update's convolutions output bf16 and the policy's heads fp32."""
    import alp.models.precision as precision

    if not precision.cpu_bf16_flags():
        monkeypatch.setattr(precision, "cpu_bf16_flags", lambda cpuinfo=None: ["avx512_bf16"])
    cfg = load_config("rnd_alp", "smoke", ["log.progress=false", "speed.bf16=true", "collect.enabled=false",
                                           "log.checkpoint_every=0"])
    tr = Pretrainer(cfg, tmp_path / "run", log=False)
    seen: dict[str, set] = {"conv": set(), "actor": set()}
    ac = tr.nets.actor_critic
    conv = next(m for m in ac.backbone.modules() if isinstance(m, torch.nn.Conv2d))
    hooks = [conv.register_forward_hook(lambda m, i, o: seen["conv"].add(o.dtype) if torch.is_grad_enabled() else None),
             ac.actor.register_forward_hook(lambda m, i, o: seen["actor"].add(o.dtype) if torch.is_grad_enabled() else None)]
    try:
        m = tr.train_update()
    finally:
        for h in hooks:
            h.remove()
        tr.close()
    assert seen == {"conv": {torch.bfloat16}, "actor": {torch.float32}}
    assert all(p.dtype == torch.float32 for p in ac.parameters())  # the weights stay fp32
    assert 0.0 <= m["idm/accuracy"] <= 1.0 and m["ppo/total_loss"] == m["ppo/total_loss"]


def test_bench_reports_an_overlapped_run_with_its_wait_and_the_variant_ratio(capsys):
    """``alp bench pretrain`` on an overlapped config: the main thread's shares (env, act, wait,
    other) add up to 1, and a variant is printed against its own config round by round."""
    from alp.bench.pretrain import _print_ratio, bench_one

    row = bench_one("rnd_alp:ppo.overlap=true", "smoke", 2)
    assert row["overlap"] is True and row["steps_per_s"] > 0
    main_thread = sum(row[f"share_{p}"] for p in ("env", "act", "collect", "wait", "other"))
    assert main_thread == pytest.approx(1.0, abs=0.01) and 0 <= row["share_other"] < 1
    assert row["share_update"] > 0  # the update ran in its thread
    r = _print_ratio("x / y", [3.0, 6.0, 4.0], [2.0, 4.0, 2.0])
    assert r == {"ratio_of_medians": 2.0, "rounds": [1.5, 1.5, 2.0]}  # medians 4 / 2
    assert "x / y: 2.00x" in capsys.readouterr().out
