"""Faults and bad input (issue 9, part A), on the real simulator.

Each test names the item it covers. The kill tests run the command under a small harness
process that is a *child subreaper* (``prctl(PR_SET_CHILD_SUBREAPER)``): a process orphaned
by the command's death is handed to the harness instead of init, so the harness can count
the ViZDoom engines that outlived their owner (and then kills them, so no test leaks one).
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from alp.cli import main

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ["--scale", "smoke"]

# Run argv[1:] as a child; once `engines` ViZDoom engines run below it (and the file
# `wait_file` has `wait_lines` lines), send `signal` (0: let it end by itself); then wait
# `grace` seconds and report, as JSON, the engines seen before and those still alive.
HARNESS = r"""
import ctypes, json, os, signal, subprocess, sys, time
from pathlib import Path
import vizdoom
ENGINE = os.path.realpath(os.path.join(os.path.dirname(vizdoom.__file__), "vizdoom"))

def descendants(pid):
    # living (not zombie) processes below pid, from /proc
    children = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] != "Z":
            children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out

def engine_processes(pids):
    out = []
    for p in pids:
        try:
            if os.path.realpath(os.readlink(f"/proc/{p}/exe")) == ENGINE:
                out.append(p)
        except OSError:
            pass
    return out

ctypes.CDLL(None).prctl(36, 1, 0, 0, 0)  # PR_SET_CHILD_SUBREAPER: orphans come to us
spec = json.loads(sys.argv[1])
# stderr to a file, not a pipe: an orphaned engine holds the pipe open, which would hang a reader
errfile = open(spec["errfile"], "w+")
proc = subprocess.Popen(spec["cmd"], stdout=subprocess.DEVNULL, stderr=errfile)
seen, t0 = set(), time.monotonic()
def lines():  # lines of wait_file; -1 while it does not exist
    if not spec.get("wait_file"):
        return 0
    try:
        return open(spec["wait_file"], "rb").read().count(b"\n")
    except OSError:
        return -1
while time.monotonic() - t0 < spec["timeout"] and proc.poll() is None:
    seen.update(engine_processes(descendants(os.getpid())))
    if len(seen) >= spec["engines"] and lines() >= spec.get("wait_lines", 0):
        break
    time.sleep(0.05)
started = time.monotonic() - t0
if spec["signal"] and proc.poll() is None:
    os.kill(proc.pid, spec["signal"])
try:
    proc.wait(timeout=spec["timeout"])
except subprocess.TimeoutExpired:
    proc.kill()
    proc.wait()
t1 = time.monotonic()
alive = engine_processes(descendants(os.getpid()))
while alive and time.monotonic() - t1 < spec["grace"]:
    time.sleep(0.1)
    alive = engine_processes(descendants(os.getpid()))
for p in descendants(os.getpid()):  # leave nothing behind, whatever the result
    try:
        os.kill(p, signal.SIGKILL)
    except ProcessLookupError:
        pass
errfile.seek(0)
print(json.dumps({"seen": sorted(seen), "alive": alive, "rc": proc.returncode, "stderr": errfile.read(),
                  "started_s": started, "gone_s": time.monotonic() - t1}))
"""


def _alp(*args: str) -> list[str]:
    return [sys.executable, "-m", "alp.cli", *args]


def _harness(cmd: list[str], *, engines: int, sig: int = 0, wait_file: Path | None = None, wait_lines: int = 0,
             timeout: float = 120, grace: float = 5) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    errfile = tempfile.NamedTemporaryFile(suffix=".stderr", delete=False)
    errfile.close()
    spec = {"errfile": errfile.name, "cmd": cmd, "engines": engines, "signal": int(sig),
            "wait_file": str(wait_file) if wait_file else None,
            "wait_lines": wait_lines, "timeout": timeout, "grace": grace}
    out = subprocess.run([sys.executable, "-c", HARNESS, json.dumps(spec)], env=env, capture_output=True,
                         text=True, timeout=3 * timeout + 30)
    os.unlink(errfile.name)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def _one_line_error(capsys, *needles: str) -> str:
    lines = capsys.readouterr().err.strip().splitlines()
    assert not any("Traceback" in l for l in lines), lines
    err = [l for l in lines if "error" in l.lower() and "%|" not in l]  # progress bars are not errors
    assert len(err) == 1 and "error:" in err[0], lines
    for n in needles:
        assert n in err[0], err[0]
    return err[0]


# ----------------------------------------------------------------------------- item 4: orphaned engines

@pytest.fixture(scope="module")
def killed_collection(tmp_path_factory):
    """collect-eval killed with SIGKILL after its first image: the harness record and the partial dataset."""
    out = tmp_path_factory.mktemp("killed") / "test"
    rec = _harness(_alp("collect-eval", "--split", "test", "--images-per-scene", "3", "--out", str(out), *SMOKE,
                        "seed=7", "min_instances=0"), engines=1, sig=signal.SIGKILL, wait_file=out / "journal.jsonl", wait_lines=2)
    return rec, out


def test_item4_collect_eval_engine_dies_with_sigkill(killed_collection):
    rec, _ = killed_collection
    assert rec["rc"] == -signal.SIGKILL and len(rec["seen"]) >= 1
    assert rec["alive"] == [], f"engines outlived collect-eval: {rec}"


def test_item4_collect_eval_engine_dies_with_sigterm(tmp_path):
    out = tmp_path / "test"
    rec = _harness(_alp("collect-eval", "--split", "test", "--images-per-scene", "3", "--out", str(out), *SMOKE),
                   engines=1, sig=signal.SIGTERM)
    assert rec["rc"] == -signal.SIGTERM and len(rec["seen"]) >= 1
    assert rec["alive"] == [], f"engines outlived collect-eval: {rec}"


def test_item4_pretrain_engines_die_with_sigkill(tmp_path):
    rec = _harness(_alp("pretrain", "--config", "rnd_alp", "--out", str(tmp_path / "run"), *SMOKE,
                        "log.progress=false", "collect.enabled=false"), engines=2, sig=signal.SIGKILL)
    assert rec["rc"] == -signal.SIGKILL and len(rec["seen"]) == 2
    assert rec["alive"] == [], f"engines outlived pretrain: {rec}"


# ----------------------------------------------------------------------------- a short run, resumed

@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """Smoke rnd_alp (8 updates, collections at updates 0 and 4): run 1 update, keep that
    checkpoint, resume for 4 (a second collection), put the first checkpoint back (a
    crash between a collection and its checkpoint looks the same) and resume for 4 again.
    Also an uninterrupted run of 5 updates to compare with."""
    base = tmp_path_factory.mktemp("chain")
    run, full = base / "run", base / "full"
    over = ["log.progress=false"]
    assert main(["pretrain", "--config", "rnd_alp", "--out", str(run), "--max-updates", "1", *SMOKE, *over]) == 0
    first = base / "checkpoint_update1.pt"
    shutil.copy(run / "checkpoint.pt", first)
    first_images = json.loads((run / "dataset" / "status.json").read_text())["images"]
    assert main(["pretrain", "--config", "rnd_alp", "--out", str(run), "--resume", "--max-updates", "4", *SMOKE,
                 *over]) == 0
    second_images = json.loads((run / "dataset" / "status.json").read_text())["images"]
    shutil.copy(first, run / "checkpoint.pt")
    assert main(["pretrain", "--config", "rnd_alp", "--out", str(run), "--resume", "--max-updates", "4", *SMOKE,
                 *over]) == 0
    assert main(["pretrain", "--config", "rnd_alp", "--out", str(full), "--max-updates", "5", *SMOKE, *over]) == 0
    return {"run": run, "full": full, "first": first, "first_images": first_images,
            "second_images": second_images}


def _journal(ds: Path) -> list[dict]:
    lines = (ds / "journal.jsonl").read_text().splitlines()
    return [json.loads(l) for l in lines[1:]]


def test_item3_no_duplicate_frames_after_restoring_an_earlier_checkpoint(chain):
    run, full = chain["run"], chain["full"]
    assert chain["second_images"] > chain["first_images"] > 0
    got, want = _journal(run / "dataset"), _journal(full / "dataset")
    assert len(got) == chain["second_images"] == len(want)
    assert [r["meta"] for r in got] == [r["meta"] for r in want]
    # No frame was written twice. (Pixels cannot tell: in the static world two poses can
    # render the same view, and the uninterrupted run has such pairs too.)
    import json as _json
    keys = [_json.dumps(r["meta"], sort_keys=True) for r in got]
    assert len(set(keys)) == len(keys), "duplicate frames in the dataset"
    for r in got:
        name = r["image"]["file_name"]
        assert (run / "dataset" / name).read_bytes() == (full / "dataset" / name).read_bytes()


def test_item1_tensorboard_history_survives_a_resume(chain):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    def steps(run):
        acc = EventAccumulator(str(run / "tb"))
        acc.Reload()
        return [e.step for e in acc.Scalars("ppo/lr")]

    per_update = 32 * 2  # smoke: 32 steps x 2 envs
    assert steps(chain["run"]) == [per_update * u for u in range(1, 6)] == steps(chain["full"])


def test_item8_pretrain_resume_refuses_a_changed_config(chain, capsys):
    run = chain["run"]
    before = (run / "config.yaml").read_bytes()
    code = main(["pretrain", "--config", "rnd_alp", "--out", str(run), "--resume", *SMOKE, "log.progress=false",
                 "ppo.lr=0.5"])
    assert code == 2
    _one_line_error(capsys, "ppo.lr", "0.5")
    assert (run / "config.yaml").read_bytes() == before
    code = main(["pretrain", "--config", "rnd_alp", "--out", str(run), "--resume", *SMOKE, "log.progress=false",
                 "model.hidden_size=32"])
    assert code == 2
    _one_line_error(capsys, "model.hidden_size")


def test_item6_item4_resume_with_a_mismatched_model_fails_in_one_line_and_leaves_no_engine(chain, tmp_path):
    """The checkpoint's networks do not fit the config (here: a tensor reshaped by hand);
    the error comes after the env workers started, which must not outlive the command."""
    run = tmp_path / "run"
    shutil.copytree(chain["run"], run)
    ck = torch.load(chain["first"], weights_only=False)
    key = next(k for k in ck["models"]["actor_critic"] if k.endswith("weight"))
    ck["models"]["actor_critic"][key] = torch.zeros(3, 3)
    torch.save(ck, run / "checkpoint.pt")
    rec = _harness(_alp("pretrain", "--config", "rnd_alp", "--out", str(run), "--resume", "--max-updates", "1",
                        *SMOKE, "log.progress=false"), engines=10**6, timeout=120)
    err = [l for l in rec["stderr"].strip().splitlines() if l.strip()]
    assert rec["rc"] == 2 and len(err) == 1 and "do not match" in err[0], rec["stderr"]
    assert rec["alive"] == [], f"engines outlived the failed pretrain: {rec}"


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_pretrain_killed_resumes_to_the_uninterrupted_run(chain, tmp_path, sig):
    """Killed once the first checkpoint is written (SIGKILL: at once; SIGTERM: pretrain saves a
    checkpoint after the update and exits 130), then resumed to update 5: the networks and the
    dataset equal those of the uninterrupted 5-update run."""
    run = tmp_path / "run"
    rec = _harness(_alp("pretrain", "--config", "rnd_alp", "--out", str(run), "--max-updates", "5", *SMOKE,
                        "log.progress=false"), engines=2, sig=sig, wait_file=run / "checkpoint.pt")
    assert rec["rc"] == (-signal.SIGKILL if sig == signal.SIGKILL else 130), rec["stderr"]
    assert rec["alive"] == []
    done = torch.load(run / "checkpoint.pt", weights_only=False)["update"]
    assert 1 <= done < 5
    assert main(["pretrain", "--config", "rnd_alp", "--out", str(run), "--resume", "--max-updates", str(5 - done),
                 *SMOKE, "log.progress=false"]) == 0
    a = torch.load(run / "checkpoint.pt", weights_only=False)
    b = torch.load(chain["full"] / "checkpoint.pt", weights_only=False)
    assert a["update"] == b["update"] == 5
    for net, state in b["models"].items():
        for k, v in state.items():
            assert torch.equal(v, a["models"][net][k]), (net, k)
    assert [r["meta"] for r in _journal(run / "dataset")] == [r["meta"] for r in _journal(chain["full"] / "dataset")]


def test_item4_eval_policy_engine_dies_with_sigkill(chain):
    rec = _harness(_alp("eval-policy", str(chain["full"]), "--checkpoint", "start", "--split", "test",
                        "--episodes-per-scene", "2"), engines=1, sig=signal.SIGKILL)
    assert rec["rc"] == -signal.SIGKILL and len(rec["seen"]) == 1
    assert rec["alive"] == [], f"engines outlived eval-policy: {rec}"


# ----------------------------------------------------------------------------- item 2: collect-eval resume

@pytest.mark.parametrize("change, needle", [
    (["env.resolution=256x192"], "resolution"),
    (["--images-per-scene", "2"], "images per scene"),
    (["seed=8"], "seed"),
    (["env.min_fill=0.5"], "min_fill"),
])
def test_item2_collect_eval_resume_refuses_changed_values(killed_collection, tmp_path, capsys, change, needle):
    _, partial = killed_collection
    out = tmp_path / "test"
    shutil.copytree(partial, out)
    before = sorted(p.name for p in (out / "rgb").iterdir())
    args = ["collect-eval", "--split", "test", "--images-per-scene", "3", "--out", str(out), "--resume", *SMOKE,
            "seed=7", "min_instances=0"]
    if change[0].startswith("--"):
        args[args.index("--images-per-scene") + 1] = change[1]
    else:
        args += change
    assert main(args) == 2
    _one_line_error(capsys, needle)
    assert sorted(p.name for p in (out / "rgb").iterdir()) == before


def test_item2_collect_eval_resume_refuses_another_split(killed_collection, tmp_path, capsys):
    _, partial = killed_collection
    out = tmp_path / "test"
    shutil.copytree(partial, out)
    assert main(["collect-eval", "--split", "train", "--images-per-scene", "3", "--out", str(out), "--resume",
                 *SMOKE, "seed=7", "min_instances=0"]) == 2
    _one_line_error(capsys, "scenes")


def test_item2_collect_eval_resume_with_the_same_values_completes(killed_collection, tmp_path, eval_set):
    """The kill left a partial dataset; resumed with its values, it equals an uninterrupted one
    (``eval_set``: test split, 3 per map, seed 7, from collect_eval directly; here seed 7 too)."""
    _, partial = killed_collection
    out = tmp_path / "test"
    shutil.copytree(partial, out)
    assert main(["collect-eval", "--split", "test", "--images-per-scene", "3", "--out", str(out), "--resume",
                 *SMOKE, "seed=7", "min_instances=0"]) == 0
    a = json.loads((out / "annotations.json").read_text())
    b = json.loads((eval_set / "annotations.json").read_text())
    assert len(a["images"]) == 15 and a["images"] == b["images"] and a["annotations"] == b["annotations"]
    for im in a["images"]:
        assert (out / im["file_name"]).read_bytes() == (eval_set / im["file_name"]).read_bytes()


# ----------------------------------------------------------------------------- item 7: fine-tune resume

class _Killed(Exception):
    pass


FT_OVER = ["train.max_steps=12", "train.ckpt_every=5"]


@pytest.fixture(scope="module")
def ft_full(eval_set, tmp_path_factory):
    """An uninterrupted smoke fine-tune (12 steps, checkpoints at 5 and 10) and its config."""
    from alp.config import load_config
    from alp.downstream.api import finetune

    cfg = load_config("detect", "smoke", [f"data={eval_set}", "init=scratch", *FT_OVER])
    run = tmp_path_factory.mktemp("ft") / "full"
    finetune("detect", cfg, run, progress=False)
    return cfg, run


def _same_weights(a: Path, b: Path) -> None:
    a = torch.load(a / "checkpoints" / "last.pt", weights_only=False)
    b = torch.load(b / "checkpoints" / "last.pt", weights_only=False)
    assert a["step"] == b["step"] == 12
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k


def test_item7_finetune_resume_mid_epoch_is_exact(eval_set, ft_full, tmp_path, monkeypatch):
    """Killed right after the step-5 checkpoint, in the middle of an epoch, the resumed run
    ends with the weights of an uninterrupted one (same batches, same flips, same samplers)."""
    from alp.downstream import engine
    from alp.downstream.api import finetune
    from alp.downstream.detection import drop_empty

    cfg, full = ft_full
    tc = cfg["train"]
    train, _ = engine.split_train_val(load_dataset_for(eval_set), float(tc["val_fraction"]), int(tc["seed"]),
                                      tc["val_max_images"])
    per_epoch = len(drop_empty(train)) // int(tc["batch_size"])
    assert per_epoch > 1 and 5 % per_epoch, f"step 5 must fall inside an epoch ({per_epoch} batches per epoch)"

    real = engine.atomic_torch_save

    def save_then_die(obj, path):
        real(obj, path)
        if Path(path).name == "last.pt" and obj["step"] == 5:
            raise _Killed

    monkeypatch.setattr(engine, "atomic_torch_save", save_then_die)
    with pytest.raises(_Killed):
        finetune("detect", cfg, tmp_path / "split", progress=False)
    monkeypatch.setattr(engine, "atomic_torch_save", real)
    killed_at = torch.load(tmp_path / "split" / "checkpoints" / "last.pt", weights_only=False)
    finetune("detect", cfg, tmp_path / "split", resume=True, progress=False)
    _same_weights(full, tmp_path / "split")
    assert killed_at["step"] == 5 and 0 < killed_at["epoch_batches"] < per_epoch


def test_finetune_killed_with_sigkill_resumes_to_the_uninterrupted_run(eval_set, ft_full, tmp_path):
    """The command itself, killed by SIGKILL once its first checkpoint is on disk, then `--resume`d."""
    _, full = ft_full
    run = tmp_path / "run"
    rec = _harness(_alp("finetune", "detect", "--data", str(eval_set), "--init", "scratch", "--out", str(run),
                        *SMOKE, "--no-progress", *FT_OVER), engines=0, sig=signal.SIGKILL,
                   wait_file=run / "checkpoints" / "last.pt")
    assert rec["rc"] == -signal.SIGKILL, rec["stderr"]
    assert main(["finetune", "detect", "--out", str(run), "--resume", "--no-progress"]) == 0
    _same_weights(full, run)


def load_dataset_for(path):
    from alp.data.coco import CocoDataset

    return CocoDataset(path, load_depth=False)


# ----------------------------------------------------------------------------- item 9: gymnasium

def test_item9_gymnasium_make_check_env_and_render():
    import warnings

    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import alp.envs  # noqa: F401  (registers the env)

    env = gym.make("alp/Doom-v0", scenes="test", render_mode="rgb_array")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env)
        # The only remark allowed: check_env sees gymnasium.make's own wrappers.
        assert all("different from the unwrapped" in str(w.message) for w in caught), [str(w.message) for w in caught]
        obs, _ = env.reset(seed=3)
        frame = env.render()
        assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8 and np.array_equal(frame, obs["rgb"])
        obs, *_ = env.step(1)
        assert np.array_equal(env.render(), obs["rgb"])
    finally:
        env.close()


# ----------------------------------------------------------------------------- item 10: corrupt files

@pytest.fixture(scope="module")
def tiny_detector(eval_set, tmp_path_factory):
    """A Mask R-CNN run dir (smoke, 2 steps): something for `alp evaluate` to load."""
    run = tmp_path_factory.mktemp("det") / "run"
    assert main(["finetune", "detect", "--data", str(eval_set), "--init", "scratch", "--out", str(run), *SMOKE,
                 "--no-progress", "train.max_steps=2"]) == 0
    return run


def _garbage_copy(eval_set: Path, dst: Path, annotated: bool) -> Path:
    """A copy of ``eval_set`` whose first image with (or without) annotations is not a PNG."""
    shutil.copytree(eval_set, dst)
    coco = json.loads((dst / "annotations.json").read_text())
    with_anns = {a["image_id"] for a in coco["annotations"]}
    img = next(i for i in coco["images"] if (i["id"] in with_anns) == annotated)
    (dst / img["file_name"]).write_bytes(b"\x89PNG\r\n\x1a\n this is not an image")
    return dst / img["file_name"]


def test_item10_alp_check_finds_a_garbage_png_and_a_wrong_box(eval_set, tmp_path, capsys):
    assert main(["check", str(eval_set), "--no-progress"]) == 0
    assert "ok, 15 images" in capsys.readouterr().out
    bad = _garbage_copy(eval_set, tmp_path / "ds", annotated=False)
    coco = json.loads((tmp_path / "ds" / "annotations.json").read_text())
    coco["annotations"][0]["bbox"][2] += 3
    (tmp_path / "ds" / "annotations.json").write_text(json.dumps(coco))
    assert main(["check", str(tmp_path / "ds"), "--no-progress"]) == 1
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2, out
    assert any(str(bad) in line and "corrupt" in line for line in out), out
    assert any(f"annotation id {coco['annotations'][0]['id']}" in line and "bbox" in line for line in out), out


def test_item10_evaluate_fails_in_one_line_on_an_unreadable_image(eval_set, tiny_detector, tmp_path, capsys):
    bad = _garbage_copy(eval_set, tmp_path / "ds", annotated=False)
    assert main(["evaluate", str(tiny_detector), "--split", "test", "--data", str(tmp_path / "ds"),
                 "--out", str(tmp_path / "eval.json"), "--no-progress"]) == 2
    _one_line_error(capsys, str(bad))
    assert not (tmp_path / "eval.json").exists()


def test_item10_finetune_with_loader_workers_fails_in_one_line_on_an_unreadable_image(eval_set, tmp_path, capsys):
    bad = _garbage_copy(eval_set, tmp_path / "ds", annotated=True)
    assert main(["finetune", "detect", "--data", str(tmp_path / "ds"), "--init", "scratch", "--out",
                 str(tmp_path / "run"), *SMOKE, "--no-progress", "train.workers=1", "train.val_fraction=0"]) == 2
    _one_line_error(capsys, str(bad))


# ----------------------------------------------------------------------------- item 6: the rest

@pytest.mark.parametrize("args, needle", [
    (["pretrain", "--config", "rnd_alp", "ppo.lr=abc"], "ppo.lr"),
    (["pretrain", "--config", "rnd_alp", "num_envs=0"], "num_envs"),
    (["pretrain", "--config", "rnd_alp", "seed=1.5"], "seed"),
    (["pretrain", "--config", "rnd_alp", "env.resolution=123x45"], "env.resolution"),
    (["finetune", "detect", "--data", "nowhere", "--init", "scratch", "train.lr=abc"], "train.lr"),
])
def test_item6_item5_bad_values_fail_in_one_line_and_create_nothing(tmp_path, capsys, args, needle):
    out = tmp_path / "out"
    assert main([*args, "--out", str(out), *SMOKE]) == 2
    _one_line_error(capsys, needle)
    assert not out.exists()


@pytest.mark.parametrize("scenes, needle", [("[freedoom2:MAP99]", "MAP99"), ("[nowad:MAP01]", "nowad")])
def test_item5_failed_start_leaves_nothing_so_the_fixed_command_runs(tmp_path, capsys, scenes, needle):
    out = tmp_path / "run"
    args = ["pretrain", "--config", "random", "--out", str(out), "--max-updates", "1", *SMOKE, "log.progress=false"]
    assert main([*args, f"env.scenes={scenes}"]) == 2
    _one_line_error(capsys, needle)
    assert not out.exists()
    assert main(args) == 0 and (out / "checkpoint.pt").exists()


def test_item6_evaluate_checks_its_out_before_computing(tmp_path, capsys, monkeypatch):
    from alp.downstream import api

    calls = []
    monkeypatch.setattr(api, "evaluate_model", lambda *a, **k: calls.append(a) or {})
    (tmp_path / "data").mkdir()
    (tmp_path / "a_file").write_text("")
    out = tmp_path / "a_file" / "eval.json"  # its parent is a file: nothing can be written there
    assert main(["evaluate", str(tmp_path / "model.pt"), "--split", "test", "--data", str(tmp_path / "data"),
                 "--out", str(out)]) == 2
    _one_line_error(capsys, "--out")
    assert calls == [], "evaluate computed before checking --out"


def test_item6_override_types_are_checked_and_whole_numbers_coerced():
    from alp.config import ConfigError, load_config

    cfg = load_config("rnd_alp", "smoke", ["total_frames=1e6", "ppo.lr=1"])
    assert cfg["total_frames"] == 1_000_000 and isinstance(cfg["total_frames"], int)
    assert cfg["ppo"]["lr"] == 1.0 and isinstance(cfg["ppo"]["lr"], float)
    for bad, needle in [("seed=1.5", "an integer"), ("ppo.lr=abc", "a number"), ("collect.enabled=1", "true or false"),
                        ("num_envs=true", "an integer")]:
        with pytest.raises(ConfigError, match=needle):
            load_config("rnd_alp", "smoke", [bad])


def test_eval_policy_checks_a_saved_run_config(tmp_path):
    """`alp eval-policy` reads the run's config.yaml: a bad value or a broken file is one line."""
    from alp.config import load_config, save_config
    from alp.errors import UserError
    from alp.rl.evaluate import run_config

    path = tmp_path / "config.yaml"
    save_config(load_config("random", "smoke"), path)
    assert run_config(path)["method"]["policy"] == "random"
    path.write_text(path.read_text().replace("max_steps: ", "max_steps: lots #", 1))
    with pytest.raises(UserError, match=r"env.max_steps='lots'; valid: an integer"):
        run_config(path)
    path.write_text("env: {scenes: [unclosed\n")
    with pytest.raises(UserError, match=r"cannot read .*config.yaml \(\w+Error\); valid: the config.yaml"):
        run_config(path)
    path.write_text("- a list\n")
    with pytest.raises(UserError, match="not a saved run config"):
        run_config(path)


def test_graceful_stop_asks_once_stops_on_the_second_signal_and_restores_handlers():
    from alp.signals import GracefulStop

    before = signal.getsignal(signal.SIGTERM)
    with GracefulStop("step") as stop:
        assert not stop.requested
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.requested  # the job saves after this step and exits 130
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGTERM) is before
    with GracefulStop("update", enabled=False) as rank1:  # a non-main DD-PPO rank installs nothing
        assert signal.getsignal(signal.SIGTERM) is before and not rank1.requested
