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
    from alp.downstream import loader, loop
    from alp.downstream.api import finetune
    from alp.downstream.detection import drop_empty

    cfg, full = ft_full
    tc = cfg["train"]
    train, _ = loader.split_train_val(load_dataset_for(eval_set), float(tc["val_fraction"]), int(tc["seed"]),
                                      tc["val_max_images"])
    per_epoch = len(drop_empty(train)) // int(tc["batch_size"])
    assert per_epoch > 1 and 5 % per_epoch, f"step 5 must fall inside an epoch ({per_epoch} batches per epoch)"

    real = loop.atomic_torch_save

    def save_then_die(obj, path):
        real(obj, path)
        if Path(path).name == "last.pt" and obj["step"] == 5:
            raise _Killed

    monkeypatch.setattr(loop, "atomic_torch_save", save_then_die)
    with pytest.raises(_Killed):
        finetune("detect", cfg, tmp_path / "split", progress=False)
    monkeypatch.setattr(loop, "atomic_torch_save", real)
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


# ============================================================================= issue 30
# A cache that repairs itself, one-line errors at the edges, data and scene checks, nothing
# left by a failed start, truthful messages; then further faults (named F1..F10 in the tests).
# The grid: table T7 restricted to rnd_alp and random (9 nodes: 2 eval sets, 2 pretraining
# runs, 1 fine-tune, 2 evaluations, 2 policy maps) with small eval sets and fine-tunes, run
# once (``grid30``); the cases work on copies of its cache.

R_GRID = ["--scale", "smoke", "--only", "T7", "--methods", "rnd_alp,random"]
R_SMALL = ["collect_eval.images_per_scene.train=1", "collect_eval.images_per_scene.test=2",
           "finetune.train.max_steps=12"]
FT30 = "finetune/detect/rnd_alp@random/s0"
GRID30_NODES = {"eval/train", "eval/test", "pretrain/random/s0", "pretrain/rnd_alp/s0", FT30,
                "evaluate/detect/rnd_alp@random/s0/train", "evaluate/detect/rnd_alp@random/s0/test",
                "policy/random/s0", "policy/rnd_alp/s0"}


def _reproduce_cmd(cache: Path, results: Path, *extra: str) -> list[str]:
    return _alp("reproduce", *R_GRID, "--cache", str(cache), "--results", str(results), *R_SMALL, *extra)


def _reproduce(cache: Path, results: Path, *extra: str, timeout: float = 1800) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(_reproduce_cmd(cache, results, *extra), capture_output=True, text=True, env=env,
                          timeout=timeout)


def _numbers30(results: Path) -> str:
    """The report without its time section (which differs between runs)."""
    from alp.reproduce.report import TIMING_HEADING

    return (results / "report.md").read_text().split(TIMING_HEADING)[0]


def _node_dirs(cache: Path) -> dict[str, Path]:
    return {json.loads(p.read_text())["name"]: p.parent for p in cache.glob("*/*/node.json")}


@pytest.fixture(scope="module")
def grid30(tmp_path_factory):
    """The small T7 grid run once, uninterrupted: its cache, results, report numbers and node dirs."""
    base = tmp_path_factory.mktemp("grid30")
    cache, results = base / "cache", base / "results"
    r = _reproduce(cache, results)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    dirs = _node_dirs(cache)
    assert set(dirs) == GRID30_NODES
    return {"cache": cache, "results": results, "numbers": _numbers30(results), "dirs": dirs}


def _copy_cache(grid30, dst: Path) -> dict[str, Path]:
    shutil.copytree(grid30["cache"], dst, symlinks=True)  # copy2: mtimes kept, as a cache at rest has them
    return {name: dst / d.relative_to(grid30["cache"]) for name, d in grid30["dirs"].items()}


def _half(path: Path) -> int:
    size = path.stat().st_size
    os.truncate(path, size // 2)
    return size // 2


def _done_lines(out: str) -> dict[str, str]:
    """node name -> its "done" line in a reproduce's output (nodes this process ran)."""
    got = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[0].startswith("[") and parts[1] == "done":
            got[parts[2]] = line
    return got


def test_issue30_damaged_cache_is_repaired_to_the_same_report_by_two_runs_at_once(grid30, tmp_path):
    """Item 1 (and item 7's count): in a copy of the finished grid's cache,
    - a finished fine-tune's run/model.pt and a finished pretraining's run/checkpoint.pt are truncated
      (their result.json kept: the recorded sizes catch it),
    - the rnd_alp pretraining's run/repr.pt is truncated and its result.json deleted (the issue's case),
    - every other node loses result.json and outputs.json (a kill after a node's last output, before its
      record).
    Two `alp reproduce` processes then run at once on that cache: each node runs in exactly one of them,
    each counts only the nodes it ran, the three damaged nodes are started over with one line naming the
    node and the file (kept aside in damaged-*/), the eval sets are not collected again, and both reports
    equal the clean one."""
    dirs = _copy_cache(grid30, tmp_path / "cache")
    damaged = {FT30: "run/model.pt", "pretrain/random/s0": "run/checkpoint.pt", "pretrain/rnd_alp/s0": "run/repr.pt"}
    sizes = {name: _half(dirs[name] / rel) for name, rel in damaged.items()}
    for name, d in dirs.items():
        if name not in (FT30, "pretrain/random/s0"):
            (d / "result.json").unlink()
            (d / "outputs.json").unlink()
    eval_files = {p: p.stat().st_mtime_ns for p in dirs["eval/test"].glob("data/rgb/*.png")}
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs = [subprocess.Popen(_reproduce_cmd(tmp_path / "cache", tmp_path / f"results{k}"), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for k in (0, 1)]
    outs = [p.communicate(timeout=1800) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, out[-3000:] + err[-3000:]
        assert "Traceback" not in err, err
    ran = [_done_lines(out) for out, _ in outs]
    assert not set(ran[0]) & set(ran[1]), "a node ran in both processes"
    assert set(ran[0]) | set(ran[1]) == GRID30_NODES
    for k, (out, _) in enumerate(outs):
        assert f"{len(ran[k])} nodes run, {len(GRID30_NODES) - len(ran[k])} from the cache" in out, out
        assert _numbers30(tmp_path / f"results{k}") == grid30["numbers"]
    lines = {**ran[0], **ran[1]}
    for name, line in lines.items():
        if name in damaged:
            assert "started over" in line and damaged[name] in line, line
            kept = list(dirs[name].glob(f"damaged-*/{damaged[name]}"))
            assert len(kept) == 1 and kept[0].stat().st_size == sizes[name]
        else:
            assert "started over" not in line, line
    assert {p: p.stat().st_mtime_ns for p in eval_files} == eval_files, "the eval set was collected again"


def _node_copy(grid30, tmp_path: Path, name: str) -> Path:
    """A copy of one node's dir, in a cache of its own (for a node-level check that runs no command)."""
    d = tmp_path / "cache" / grid30["dirs"][name].relative_to(grid30["cache"])
    shutil.copytree(grid30["dirs"][name], d)
    return d


def _record_alp(monkeypatch) -> list[list[str]]:
    from alp.reproduce import node

    calls: list[list[str]] = []
    monkeypatch.setattr(node, "_alp", lambda argv: calls.append(argv))
    return calls


def test_issue30_unfinished_finetune_with_a_damaged_model_starts_over(grid30, tmp_path, monkeypatch):
    """The issue's case: model.pt truncated and result.json deleted. The node is not served as done:
    its run is kept aside and the fine-tune starts fresh (the command is recorded, not run, here: the
    real rerun of that path is the test above)."""
    from alp.reproduce import node

    d = _node_copy(grid30, tmp_path, FT30)
    (d / "result.json").unlink()
    size = _half(d / "run" / "model.pt")
    calls, notes = _record_alp(monkeypatch), []
    node._run_finetune(d, json.loads((d / "node.json").read_text())["spec"], notes)
    assert len(calls) == 1 and "--resume" not in calls[0] and not (d / "run").exists()
    assert len(notes) == 1 and "run/model.pt" in notes[0] and "started over" in notes[0]
    assert [p.stat().st_size for p in d.glob("damaged-*/run/model.pt")] == [size]


def test_issue30_F10_finetune_with_a_model_but_unfinished_is_resumed_not_served(grid30, tmp_path, monkeypatch):
    """F10, a kill point: model.pt is written at every better validation, mid-run too (cpu scale:
    validation every 400 of 800 steps), so a node killed after one held a model.pt and a checkpoint
    but no result.json, and was served as finished with a half-trained model. Now a node with a
    checkpoint is always resumed (a finished run's resume trains nothing)."""
    from alp.reproduce import node

    d = _node_copy(grid30, tmp_path, FT30)
    (d / "result.json").unlink()
    calls = _record_alp(monkeypatch)
    node._run_finetune(d, json.loads((d / "node.json").read_text())["spec"], [])
    assert len(calls) == 1 and "--resume" in calls[0]


def test_issue30_F10_pretraining_killed_between_repr_and_dataset_close_is_resumed(grid30, tmp_path, monkeypatch):
    """F10, the pretraining kill point: `Pretrainer.finish` writes repr.pt, then closes the dataset. A
    node killed between the two held a repr.pt (its "finished" mark) and a partial dataset, and was
    served with it. Now a node is finished only with a complete dataset too; this one is resumed."""
    from alp.reproduce import node

    d = _node_copy(grid30, tmp_path, "pretrain/random/s0")
    (d / "result.json").unlink()
    status = d / "run" / "dataset" / "status.json"
    status.write_text(json.dumps({**json.loads(status.read_text()), "complete": False}))
    calls = _record_alp(monkeypatch)
    node._run_pretrain(d, json.loads((d / "node.json").read_text())["spec"], [])
    assert len(calls) == 1 and "--resume" in calls[0]
    status.write_text(json.dumps({**json.loads(status.read_text()), "complete": True}))
    calls.clear()
    node._run_pretrain(d, json.loads((d / "node.json").read_text())["spec"], [])
    assert calls == []  # finished: repr.pt, a complete dataset, a checkpoint that reads back


def test_issue30_unfinished_pretraining_with_an_unreadable_checkpoint_starts_over(grid30, tmp_path, monkeypatch):
    """An unfinished node (no result.json, no repr.pt) whose checkpoint cannot be read: started over
    with one note, the damaged checkpoint kept aside (before: `--resume` failed on every rerun)."""
    from alp.reproduce import node

    d = _node_copy(grid30, tmp_path, "pretrain/random/s0")
    (d / "result.json").unlink()
    (d / "run" / "repr.pt").unlink()
    size = _half(d / "run" / "checkpoint.pt")
    calls, notes = _record_alp(monkeypatch), []
    with pytest.raises(Exception):  # the recorded command wrote nothing, so the summary finds no run
        node._run_pretrain(d, json.loads((d / "node.json").read_text())["spec"], notes)
    assert len(calls) == 1 and "--resume" not in calls[0]
    assert len(notes) == 1 and "run/checkpoint.pt" in notes[0]
    assert [p.stat().st_size for p in d.glob("damaged-*/run/checkpoint.pt")] == [size]


def test_issue30_F5_unfinished_eval_set_with_a_damaged_journal_is_collected_again(grid30, tmp_path):
    """F5: an eval set cut short whose journal has a damaged line before the last (not a torn write)
    was refused by `collect-eval --resume` on every rerun; the node now keeps the journal aside and
    collects the set again, to the same images."""
    from alp.reproduce.node import run_node

    d = _node_copy(grid30, tmp_path, "eval/test")
    clean = {p.name: p.read_bytes() for p in (d / "data" / "rgb").glob("*.png")}
    (d / "result.json").unlink()
    status = json.loads((d / "data" / "status.json").read_text())
    (d / "data" / "status.json").write_text(json.dumps({**status, "complete": False}))
    (d / "data" / "journal.jsonl").write_text('{"kind": "header"}\n{"kind": "ima\n{"kind": "image"}\n')
    res, ran = run_node(tmp_path / "cache", str(d.relative_to(tmp_path / "cache")))
    assert ran and len(res["notes"]) == 1 and "journal.jsonl" in res["notes"][0]
    assert {p.name: p.read_bytes() for p in (d / "data" / "rgb").glob("*.png")} == clean
    assert list(d.glob("damaged-*/data/journal.jsonl"))


def test_issue30_F6_a_damaged_outputs_record_fails_the_check(grid30, tmp_path):
    """F6: a torn or edited outputs.json does not let the node be served (it is redone)."""
    from alp.reproduce.node import served_result

    d = _node_copy(grid30, tmp_path, "policy/random/s0")
    key = json.loads((d / "node.json").read_text())["key"]
    assert served_result(d, key)[0] is not None
    (d / "outputs.json").write_text('{"files": {"policy.json"')
    assert served_result(d, key) == (None, ("outputs.json", "cannot be read"))


def test_issue30_F3_a_lock_left_by_a_killed_process_or_with_a_skewed_clock_does_not_block(grid30, tmp_path):
    """F3: the node lock is a kernel lock (fcntl), released when its holder dies, SIGKILL included,
    and blind to file times: a holder killed with -9, then a lock file dated 2100 and 1970, and the
    node is served at once."""
    from alp.reproduce.node import run_node

    d = _node_copy(grid30, tmp_path, "policy/random/s0")
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from filelock import FileLock; "
                               f"FileLock({str(d / '.lock')!r}).acquire(); print('held', flush=True); time.sleep(600)"],
                              stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    holder.kill()
    holder.wait()
    for when in (4102444800, 0):  # 2100-01-01, 1970-01-01
        os.utime(d / ".lock", (when, when))
        t0 = time.monotonic()
        res, ran = run_node(tmp_path / "cache", str(d.relative_to(tmp_path / "cache")))
        assert not ran and res["name"] == "policy/random/s0" and time.monotonic() - t0 < 10


def test_issue30_F2_F4_damaged_bookkeeping_and_a_node_folder_removed_while_reproduce_runs(grid30, tmp_path):
    """F2: a node's node.json and the results' plan.json damaged by hand (a traceback before: JSONDecodeError).
    F4: a node's whole folder removed after reproduce planned it, before its turn (before: the launcher
    crashed opening its log). The rerun writes node.json again and redoes the removed node; the report
    equals the clean one; `--report-only` on a damaged plan.json is one line."""
    dirs = _copy_cache(grid30, tmp_path / "cache")
    (dirs["policy/rnd_alp/s0"] / "node.json").write_text('{"name": "pol')
    for name in ("eval/train", "eval/test", "pretrain/random/s0", "pretrain/rnd_alp/s0"):  # a few cheap nodes first
        (dirs[name] / "result.json").unlink()
    (dirs[FT30] / "result.json").unlink()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(_reproduce_cmd(tmp_path / "cache", tmp_path / "results"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    first = proc.stdout.readline()  # "alp reproduce: 9 nodes, ... to run": planned, node.json files written
    assert "4 from the cache, 5 to run" in first, first
    shutil.rmtree(dirs["policy/random/s0"])  # served from the cache in this run's plan...
    shutil.rmtree(dirs[FT30])  # ...and one still to come (the pretraining nodes run before it)
    out, err = proc.communicate(timeout=1800)
    assert proc.returncode == 0 and "Traceback" not in err, first + out + err
    assert FT30 in _done_lines(out) and (dirs[FT30] / "result.json").is_file()
    assert json.loads((dirs["policy/rnd_alp/s0"] / "node.json").read_text())["name"] == "policy/rnd_alp/s0"
    r = _reproduce(tmp_path / "cache", tmp_path / "results")  # the removed, cached-at-planning node: redone
    assert r.returncode == 0 and set(_done_lines(r.stdout)) == {"policy/random/s0"}, r.stdout + r.stderr
    assert _numbers30(tmp_path / "results") == grid30["numbers"]
    (tmp_path / "results" / "plan.json").write_text("[")
    r = subprocess.run(_alp("reproduce", "--report-only", "--results", str(tmp_path / "results")),
                       capture_output=True, text=True, env=env)
    err = [l for l in r.stderr.splitlines() if l.strip()]
    assert r.returncode == 2 and len(err) == 1 and "plan.json is damaged" in err[0], r.stderr


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_issue30_a_signal_to_reproduce_alone_says_so_and_stops_its_nodes(tmp_path, sig):
    """Item 7: SIGTERM or SIGINT sent to the `alp reproduce` process alone (as `kill -INT PID` does,
    mid eval-set collection) ends it by that signal, with one line saying what happened and what to
    do; no engine outlives it. A SIGINT once left the launcher waiting for its running node to finish."""
    rec = _harness(_reproduce_cmd(tmp_path / "cache", tmp_path / "results"), engines=1, sig=sig,
                   timeout=300)
    assert rec["rc"] == -sig and rec["alive"] == [], rec
    name = signal.Signals(sig).name
    lines = [l for l in rec["stderr"].splitlines() if name in l]
    assert len(lines) == 1 and "run the same command again" in lines[0], rec["stderr"]


# ----------------------------------------------------------------------------- item 2, 3: the edges


def _mount_tmpfs(path: Path, options: str) -> None:
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root; the simulated case below runs instead")
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True, text=True)
    if r.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")


@pytest.fixture
def tmpfs(tmp_path):
    """``mount(options) -> Path``: a tmpfs mounted for this test (root only), unmounted after it."""
    mounted = []

    def mount(options: str, name: str = "fs") -> Path:
        path = tmp_path / name
        _mount_tmpfs(path, options)
        mounted.append(path)
        return path

    yield mount
    for path in mounted:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


@pytest.fixture
def readonly_dir(tmp_path, tmpfs):
    """An empty folder nobody may write: a read-only tmpfs as root (for whom file modes do not
    count), a folder of mode 0555 otherwise."""
    if os.geteuid() == 0:
        return tmpfs("ro,size=64k", "ro")
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    return d


@pytest.mark.parametrize("command", ["collect-eval", "pretrain", "finetune", "reproduce-cache", "reproduce-results"])
def test_issue30_readonly_out_is_one_line_and_leaves_nothing(readonly_dir, eval_set, tmp_path, capsys, command):
    """Items 3: a read-only --out (collect-eval, pretrain, finetune) or read-only cache or --results
    (reproduce, checked before anything is written): exit 2, one line naming the path, nothing left."""
    ro = readonly_dir
    other = tmp_path / "elsewhere"
    argv = {
        "collect-eval": ["collect-eval", "--split", "test", "--out", str(ro / "test"), *SMOKE],
        "pretrain": ["pretrain", "--config", "random", "--out", str(ro / "run"), *SMOKE],
        "finetune": ["finetune", "detect", "--data", str(eval_set), "--init", "scratch", "--out", str(ro / "ft"),
                     *SMOKE, "--no-progress"],
        "reproduce-cache": ["reproduce", *R_GRID, "--cache", str(ro / "cache"), "--results", str(other), *R_SMALL],
        "reproduce-results": ["reproduce", *R_GRID, "--cache", str(other), "--results", str(ro / "results"), *R_SMALL],
    }[command]
    assert main(argv) == 2
    _one_line_error(capsys, str(ro))
    assert list(ro.iterdir()) == [] and not other.exists()


def test_issue30_full_disk_collect_eval_is_one_line_then_resumes_after_space_is_freed(tmpfs, eval_set, capsys):
    """Item 2: collect-eval into a 96 kB tmpfs stops with one line (the file, no space, what to do);
    the partial dataset is whole; after the tmpfs grows, --resume gives the uninterrupted dataset."""
    fs = tmpfs("size=96k")
    args = ["collect-eval", "--split", "test", "--images-per-scene", "3", "--out", str(fs / "test"), *SMOKE,
            "seed=7", "min_instances=0"]
    assert main(args) == 2
    line = _one_line_error(capsys, str(fs / "test"), "no space left", "--resume")
    assert not list((fs / "test").rglob("*.tmp")), line
    subprocess.run(["mount", "-o", "remount,size=32m", str(fs)], check=True)
    assert main([*args, "--resume"]) == 0
    a = json.loads((fs / "test" / "annotations.json").read_text())
    b = json.loads((eval_set / "annotations.json").read_text())
    assert a["images"] == b["images"] and a["annotations"] == b["annotations"]
    for im in a["images"]:
        assert (fs / "test" / im["file_name"]).read_bytes() == (eval_set / im["file_name"]).read_bytes()


@pytest.mark.parametrize("command", ["pretrain", "finetune"])
def test_issue30_full_disk_pretrain_and_finetune_fail_in_one_line_and_leave_nothing(tmpfs, eval_set, capsys,
                                                                                    command):
    """Item 2: pretrain and finetune into a 400 kB tmpfs: the first checkpoint does not fit (torch's
    zip writer says "unexpected pos", without errno: now OSError ENOSPC); one line naming it; and
    nothing in --out, which a rerun without --resume would have refused."""
    fs = tmpfs("size=400k")
    out = fs / "run"
    argv = {"pretrain": ["pretrain", "--config", "rnd_alp", "--out", str(out), *SMOKE, "log.progress=false"],
            "finetune": ["finetune", "detect", "--data", str(eval_set), "--init", "scratch", "--out", str(out),
                         *SMOKE, "--no-progress"]}[command]
    assert main(argv) == 2
    _one_line_error(capsys, str(out), "no space left")
    assert list(fs.iterdir()) == []


def test_issue30_full_cache_is_refused_before_reproduce_writes_anything(tmpfs, tmp_path, capsys):
    """Item 3: a full cache is found by reproduce's write check, before the plan or the paper's CSV
    are copied into --results."""
    fs = tmpfs("size=4k")
    fd = os.open(fs / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        with pytest.raises(OSError):  # fill the tmpfs
            while True:
                os.write(fd, b"\0" * 4096)
    finally:
        os.close(fd)
    assert main(["reproduce", *R_GRID, "--cache", str(fs / "cache"), "--results", str(tmp_path / "r"), *R_SMALL]) == 2
    _one_line_error(capsys, "--cache", "no space left")
    assert not (tmp_path / "r").exists() and not (fs / "cache").exists()


def test_issue30_enospc_simulated_in_torch_save_is_one_line_and_leaves_nothing(eval_set, tmp_path, capsys,
                                                                               monkeypatch):
    """Item 2 without root (SIMULATED ENOSPC): torch.save is made to fail as it does on a full disk (a
    RuntimeError of its zip writer, message as seen on a full tmpfs) and the file system to report no
    free block; the fine-tune's first checkpoint write becomes one line, and --out is left empty."""
    real_save = torch.save

    def full_disk_save(obj, f, *a, **k):
        real_save(obj, f, *a, **k)
        os.truncate(f, 534)
        raise RuntimeError("[enforce fail at inline_container.cc:671] . unexpected pos 576 vs 534")

    class NoSpace:
        f_bavail, f_frsize = 0, 4096

    monkeypatch.setattr(torch, "save", full_disk_save)
    monkeypatch.setattr(os, "statvfs", lambda p: NoSpace())
    out = tmp_path / "run"
    assert main(["finetune", "detect", "--data", str(eval_set), "--init", "scratch", "--out", str(out), *SMOKE,
                 "--no-progress"]) == 2
    _one_line_error(capsys, str(out), "no space left")
    assert not out.exists()


# ----------------------------------------------------------------------------- items 4, 6: fine-tune inputs


def test_issue30_finetune_refuses_a_negative_box_width_naming_image_and_annotation(eval_set, tmp_path, capsys):
    """Item 4: a box of negative width, which `alp check` rejects, stops the fine-tune at its start."""
    shutil.copytree(eval_set, tmp_path / "ds")
    p = tmp_path / "ds" / "annotations.json"
    coco = json.loads(p.read_text())
    ann = coco["annotations"][0]
    ann["bbox"][2] = -ann["bbox"][2]
    p.write_text(json.dumps(coco))
    image = next(i for i in coco["images"] if i["id"] == ann["image_id"])
    out = tmp_path / "run"
    assert main(["finetune", "detect", "--data", str(tmp_path / "ds"), "--init", "scratch", "--out", str(out),
                 *SMOKE, "--no-progress"]) == 2
    _one_line_error(capsys, f"annotation id {ann['id']}", str(tmp_path / "ds" / image["file_name"]),
                    "non-positive width")
    assert not out.exists()


@pytest.mark.parametrize("case", ["init of another width", "a fine-tuned model as init", "truncated images"])
def test_issue30_failed_finetune_starts_leave_nothing(grid30, tiny_detector, eval_set, tmp_path, capsys, case):
    """Item 6: a --init of the wrong width, a fine-tuned (detection) model as a depth fine-tune's --init,
    and truncated images: one line each, and no config.yaml or tb/ left in --out."""
    data = eval_set
    if case == "truncated images":
        data = tmp_path / "ds"
        shutil.copytree(eval_set, data)
        for png in (data / "rgb").glob("*.png"):
            os.truncate(png, 100)
    repr_pt = grid30["dirs"]["pretrain/rnd_alp/s0"] / "run" / "repr.pt"
    task, init, extra, needle = {
        "init of another width": ("detect", repr_pt, ["model.width=0.5"], "width"),
        "a fine-tuned model as init": ("depth", tiny_detector / "model.pt", [], "do not fit"),
        "truncated images": ("detect", "scratch", [], "truncated"),
    }[case]
    out = tmp_path / "run"
    assert main(["finetune", task, "--data", str(data), "--init", str(init), "--out", str(out), *SMOKE,
                 "--no-progress", *extra]) == 2
    _one_line_error(capsys, needle)
    assert not out.exists()


# ----------------------------------------------------------------------------- item 5: scenes


def _two_map_pwad(path: Path) -> Path:
    """A PWAD holding Freedoom 2's MAP01 and MAP02 (omgifol, as map preparation uses)."""
    import omg
    import vizdoom

    src = omg.WAD(str(Path(vizdoom.__file__).parent / "freedoom2.wad"))
    out = omg.WAD()
    for m in ("MAP01", "MAP02"):
        out.maps[m] = src.maps[m]
    out.to_file(str(path))
    return path


@pytest.mark.parametrize("args, needle", [
    (["collect-eval", "--scenes", "freedoom2:MAP01,MAP01"], "listed twice"),
    (["collect-eval", "--split", "test", "env.scenes=freedoom2:MAP99"], "MAP99"),
    (["collect-eval", "--split", "test", "env.scenes=freedoom2:MAP01"], "conflicts with --split test"),
    (["pretrain", "--config", "random", "--scenes", "MAP01", "env.scenes=[MAP02]"], "conflicts with --scenes"),
    (["collect-eval", "--scenes", "/nowhere/x.wad"], "/nowhere/x.wad:MAP01"),
])
def test_issue30_scene_lists_duplicates_and_conflicting_overrides_are_refused(tmp_path, capsys, args, needle):
    """Item 5: a map listed twice is refused (the rule, in README and alp/envs/scenes.py), and so is an
    env.scenes= override naming other maps than --split/--scenes (before: silently ignored, exit 0);
    a .wad path that does not exist shows the PATH:MAP form."""
    out = tmp_path / "out"
    assert main([*args, "--out", str(out), *SMOKE]) == 2
    _one_line_error(capsys, needle)
    assert not out.exists()


def test_issue30_a_bare_pwad_path_means_all_its_maps(tmp_path):
    """Item 5: `--scenes /path/x.wad` collects every map of the PWAD (before: read as a map name of
    freedoom2); and the README's `freedoom1:E1M1,E1M2` names two Freedoom 1 maps (F7: before, E1M2 was
    looked for in freedoom2 and refused)."""
    from alp.envs.scenes import resolve_scenes

    wad = _two_map_pwad(tmp_path / "two.wad")
    assert [s.name for s in resolve_scenes("freedoom1:E1M1,E1M2")] == ["freedoom1:E1M1", "freedoom1:E1M2"]
    assert main(["collect-eval", "--scenes", str(wad), "--images-per-scene", "1", "--out", str(tmp_path / "ds"),
                 *SMOKE]) == 0
    meta = json.loads((tmp_path / "ds" / "metadata.json").read_text())
    assert [m["scene"] for m in meta] == [f"{wad}:MAP01", f"{wad}:MAP02"]


# ----------------------------------------------------------------------------- item 7: messages


def test_issue30_nan_stop_names_no_missing_checkpoint_and_leaves_no_dead_run_dir(tmp_path, capsys):
    """Item 7: ppo.lr=1e10 diverges at the first update: the line names no checkpoint file (none
    exists) and --out is not left half made (F9: before, it held config.yaml, tb/ and dataset/, so
    the same command without --resume was refused and with --resume found no checkpoint)."""
    out = tmp_path / "run"
    assert main(["pretrain", "--config", "rnd_alp", "--out", str(out), *SMOKE, "log.progress=false",
                 "ppo.lr=1e10"]) == 3
    line = [l for l in capsys.readouterr().out.splitlines() if "stopped at update" in l]
    assert len(line) == 1 and "checkpoint.pt" not in line[0] and "no checkpoint was written" in line[0], line
    assert not out.exists()


@pytest.mark.parametrize("typed, needle", [("env.resolution=0x0", "'0x0'"), ("seed=0x10", "'0x10'")])
def test_issue30_overrides_are_echoed_as_typed(tmp_path, capsys, typed, needle):
    """Item 7 (F8): YAML 1.1 reads 0x0 as hexadecimal 0, and the error said "0"; the value typed is kept."""
    assert main(["pretrain", "--config", "random", "--out", str(tmp_path / "run"), *SMOKE, typed]) == 2
    _one_line_error(capsys, needle)


def test_issue30_F8_yaml_number_forms_keep_what_was_typed():
    from alp.config import parse_overrides

    got = parse_overrides(["a=0x0", "b=017", "c=1:30", "d=1_000", "e=-5", "f=0", "g=1e-4"])
    assert got == {"a": "0x0", "b": 17, "c": "1:30", "d": 1000, "e": -5, "f": 0, "g": 1e-4}


# ----------------------------------------------------------------------------- further faults


def test_issue30_F1_a_truncated_prepared_wad_is_rebuilt_not_a_segfault(tmp_path):
    """F1: a truncated prepared copy of freedoom2.wad in the cache made every engine fail ("Failed to
    allocate memory from system heap", SIGSEGV, exit 139) until the cache was deleted by hand. Its
    recorded size and SHA-1 (older entries: its lump directory) are checked, and it is rebuilt."""
    cache = tmp_path / "alp_cache"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "ALP_CACHE": str(cache)}
    args = ["collect-eval", "--scenes", "MAP07", "--images-per-scene", "1", *SMOKE]
    warm = subprocess.run(_alp(*args, "--out", str(tmp_path / "warm")), capture_output=True, text=True, env=env,
                          timeout=600)
    assert warm.returncode == 0, warm.stderr[-2000:]
    wad = next((cache / "prepared").glob("freedoom2-*.wad"))
    whole = wad.read_bytes()
    os.truncate(wad, len(whole) // 100)
    r = subprocess.run(_alp(*args, "--out", str(tmp_path / "ds")), capture_output=True, text=True, env=env,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert wad.read_bytes() == whole
    assert (tmp_path / "ds" / "rgb" / "000000.png").read_bytes() == \
        (tmp_path / "warm" / "rgb" / "000000.png").read_bytes()
