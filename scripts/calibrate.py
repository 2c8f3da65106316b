"""Stage 2 calibration (issue 28): from-scratch learning curves of detection and depth.

Each *point* is one ``alp finetune`` from scratch on one fixed, policy-free training set,
then ``alp evaluate`` on the Train Split and Test Split evaluation sets. A point's small
result (metrics, CPU-seconds, validation curve, overrides) is written to
``--results/NAME.json`` as soon as it exists; a rerun skips finished points and resumes
an interrupted fine-tune from its checkpoint, so the study runs across sessions.

    python scripts/calibrate.py run --data D --eval-train E1 --eval-test E2 --work W [--only NAME,...]
    python scripts/calibrate.py list                     # the points and which are done
    python scripts/calibrate.py table --results docs/calibration   # markdown table + learning-curve figure

The recipe is picked by the Train Split and the held-out slice of the training data
(validation), never by the Test Split (``table`` sorts and marks by validation only).
CPU-seconds are the fine-tune process's own user+system time (``os.wait4``), which a
loaded machine inflates less than wall time does.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# name -> (task, overrides on top of the cpu scale). The first block is the step budget at
# the cpu recipe; the others vary one thing at a time against "d-s4000".
BASE = ["torch_threads=1", "train.workers=0"]
POINTS: dict[str, tuple[str, list[str]]] = {
    "d-s800": ("detect", ["train.max_steps=800"]),
    "d-s2000": ("detect", ["train.max_steps=2000", "train.val_every=500"]),
    "d-s4000": ("detect", ["train.max_steps=4000", "train.val_every=1000"]),
    "d-s8000": ("detect", ["train.max_steps=8000", "train.val_every=1000"]),
    "d-s4000-w0.25": ("detect", ["train.max_steps=4000", "train.val_every=1000", "model.width=0.25"]),
    "d-s4000-lr0.04": ("detect", ["train.max_steps=4000", "train.val_every=1000", "train.lr=0.04"]),
    "d-s4000-gn": ("detect", ["train.max_steps=4000", "train.val_every=1000", "model.norm=gn"]),
    "d-s4000-anchors4": ("detect", ["train.max_steps=4000", "train.val_every=1000",
                                    "model.anchor_sizes=[4,8,16,32,64]"]),
    "d-s2000-b8": ("detect", ["train.max_steps=2000", "train.val_every=500", "train.batch_size=8"]),
    "d-s16000": ("detect", ["train.max_steps=16000", "train.val_every=2000"]),
    # fewer RPN proposals and sampled RoIs while training: the RPN is ~half a step's forward
    "d-s4000-lean": ("detect", ["train.max_steps=4000", "train.val_every=1000", "model.rpn_pre_nms_top_n_train=600",
                                "model.rpn_post_nms_top_n_train=300", "model.box_batch_size_per_image=128"]),
    "d-s8000-lean": ("detect", ["train.max_steps=8000", "train.val_every=1000", "model.rpn_pre_nms_top_n_train=600",
                                "model.rpn_post_nms_top_n_train=300", "model.box_batch_size_per_image=128"]),
    # 2x upscaled input (sprites 10-60 px instead of 5-30), anchors scaled with it: the small-object trick
    "d-s4000-up2": ("detect", ["train.max_steps=4000", "train.val_every=1000", "model.min_size=240",
                               "model.max_size=320", "model.anchor_sizes=[16,32,64,128,256]"]),
    # bf16 autocast of the training step (1.32x CPU time per step measured side by side, 1 thread)
    "d-s4000-bf16": ("detect", ["train.max_steps=4000", "train.val_every=1000", "train.bf16=true"]),
    # the number of labelled images: a fixed subset of the training set (SUBSETS), the same steps
    "d-s4000-n1000": ("detect", ["train.max_steps=4000", "train.val_every=1000"]),
    "d-s4000-n2000": ("detect", ["train.max_steps=4000", "train.val_every=1000"]),
    # d-s8000 on 3,325 uniform views (133 per train scene: the size of cpu-long seed 0's 3,316 agent
    # frames), scored on the cpu-long evaluation sets (2,500 images each) against that seed's From
    # Scratch row: the same size and recipe, another domain of training frames
    "d-s8000-n3325": ("detect", ["train.max_steps=8000", "train.val_every=1000"]),
    "depth-s1500": ("depth", ["train.max_steps=1500"]),
    "depth-s6000": ("depth", ["train.max_steps=6000", "train.val_every=1000"]),
    "depth-s6000-silog": ("depth", ["train.max_steps=6000", "train.val_every=1000", "train.loss=silog"]),
    # the squared error, which is what RMSE scores (the recipe trains on l1)
    "depth-s6000-l2": ("depth", ["train.max_steps=6000", "train.val_every=1000", "train.loss=l2"]),
}
# point -> images of the training set it fine-tunes on (every k-th image: the set is ordered by
# scene, 160 per scene, so each scene keeps the same share); the others use all of it
SUBSETS = {"d-s4000-n1000": 1000, "d-s4000-n2000": 2000}
ORDER = ["d-s2000", "d-s4000-lean", "depth-s1500", "d-s8000", "d-s4000", "depth-s6000", "d-s4000-w0.25",
         "d-s4000-anchors4", "d-s8000-lean", "d-s4000-lr0.04", "d-s800", "d-s4000-gn", "d-s2000-b8",
         "depth-s6000-silog", "d-s16000", "d-s4000-up2", "d-s4000-bf16", "d-s4000-n1000",
         "d-s4000-n2000", "depth-s6000-l2", "d-s8000-n3325"]
assert sorted(ORDER) == sorted(POINTS)


def alp(*args: str) -> list[str]:
    return [sys.executable, "-m", "alp.cli", *args]


def _proc_cpu_s(pid: int) -> float:
    """CPU-seconds (user + system, waited-for children included) of a running process, from /proc."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return sum(int(x) for x in fields[11:15]) / os.sysconf("SC_CLK_TCK")  # utime stime cutime cstime


def run_child(cmd: list[str], log: Path, progress: Path | None = None) -> float:
    """Run ``cmd`` with its output appended to ``log``; returns its CPU-seconds (user + system,
    children included); raises if it fails. With ``progress``, the CPU-seconds so far are written
    there every 30 s, so that an attempt killed with this driver (a session's end) still counts."""
    with open(log, "a") as f:
        f.write(f"\n$ {' '.join(cmd)}\n")
        f.flush()
        p = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT)
        while True:
            pid, status, ru = os.wait4(p.pid, os.WNOHANG)
            if pid:
                break
            if progress is not None:
                progress.write_text(json.dumps({"cpu_s": _proc_cpu_s(p.pid)}))
            time.sleep(30)
        p.returncode = os.waitstatus_to_exitcode(status)
    if progress is not None:
        progress.unlink(missing_ok=True)
    if p.returncode != 0:
        raise SystemExit(f"calibrate: `{' '.join(cmd)}` failed (exit {p.returncode}); see {log}")
    return ru.ru_utime + ru.ru_stime


def subset_dataset(data: str, n: int) -> str:
    """``DATA.nN``: every k-th image of the dataset ``data`` (k = its size // n), as a dataset
    dir of its own (annotations filtered, images linked, not copied). Made once."""
    src, dst = Path(data), Path(f"{data}.n{n}")
    if (dst / "status.json").exists():
        return str(dst)
    ann = json.loads((src / "annotations.json").read_text())
    step = len(ann["images"]) // n
    keep = {im["id"] for im in ann["images"][::step][:n]}
    tmp = Path(f"{dst}.tmp")
    if tmp.exists():
        import shutil
        shutil.rmtree(tmp)
    for sub in ("rgb", "depth"):
        (tmp / sub).mkdir(parents=True)
    out = {**ann, "images": [im for im in ann["images"] if im["id"] in keep],
           "annotations": [a for a in ann["annotations"] if a["image_id"] in keep]}
    for im in out["images"]:
        for key in ("file_name", "depth_file"):
            if im.get(key):
                (tmp / im[key]).symlink_to((src / im[key]).resolve())
    meta = [m for m in json.loads((src / "metadata.json").read_text()) if m["image_id"] in keep]
    (tmp / "annotations.json").write_text(json.dumps(out))
    (tmp / "metadata.json").write_text(json.dumps(meta, indent=1))
    (tmp / "config.yaml").write_text((src / "config.yaml").read_text())
    status = json.loads((src / "status.json").read_text())
    (tmp / "status.json").write_text(json.dumps({**status, "images": len(keep), "expected_images": len(keep),
                                                 "subset_of": str(src), "every": step}))
    tmp.rename(dst)
    return str(dst)


def val_curve(run_dir: Path) -> list[dict]:
    """The fine-tune's validation history from its TensorBoard events: [{step, metric: value}]."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    rows: dict[int, dict] = {}
    for tag in acc.Tags().get("scalars", []):
        if tag.startswith("val/"):
            for e in acc.Scalars(tag):
                rows.setdefault(int(e.step), {"step": int(e.step)})[tag[4:]] = float(e.value)
    return [rows[s] for s in sorted(rows)]


def run_point(name: str, a) -> dict:
    from alp.fileio import atomic_write_json
    from alp.provenance import code_version

    task, over = POINTS[name]
    out = Path(a.work) / name
    log = Path(a.work) / f"{name}.log"
    res_path = Path(a.results) / f"{name}.json"
    part = Path(a.work) / f"{name}.partial.json"  # CPU-seconds of earlier, interrupted attempts
    done = json.loads(part.read_text()) if part.exists() else {"finetune_cpu_s": 0.0, "attempts": 0}
    running = Path(a.work) / f"{name}.running.json"  # the CPU-seconds of an attempt killed with its driver
    if running.exists():
        done["finetune_cpu_s"] += json.loads(running.read_text())["cpu_s"]
        part.write_text(json.dumps(done))
        running.unlink()
    overrides = [*BASE, *over, *a.set]
    data = subset_dataset(a.data, SUBSETS[name]) if name in SUBSETS else a.data
    t0 = time.time()
    if not (out / "model.pt").exists() or not (out / "train_done").exists():
        if (out / "checkpoints" / "last.pt").exists():  # interrupted: --resume keeps the run's config
            cmd = alp("finetune", task, "--out", str(out), "--resume", "--no-progress")
        else:
            cmd = alp("finetune", task, "--data", data, "--init", "scratch", "--scale", "cpu", "--out", str(out),
                      "--no-progress", *overrides)
        done["attempts"] += 1
        part.write_text(json.dumps(done))
        done["finetune_cpu_s"] += run_child(cmd, log, running)
        part.write_text(json.dumps(done))
        (out / "train_done").touch()
    evals, eval_cpu = {}, 0.0
    for split, eval_dir in (("train", a.eval_train), ("test", a.eval_test)):
        js = out / f"eval_{split}.json"
        if not js.exists():
            eval_cpu += run_child(alp("evaluate", str(out), "--split", split, "--data", eval_dir, "--out", str(js),
                                      "--threads", "1", "--no-progress"), log)
        evals[split] = json.loads(js.read_text())["metrics"]
    model_cfg = json.loads(json.dumps(__import__("yaml").safe_load((out / "config.yaml").read_text())))
    rec = {"name": name, "task": task, "overrides": overrides, "data": data,
           "eval_data": {"train": a.eval_train, "test": a.eval_test},
           "finetune_cpu_s": round(done["finetune_cpu_s"], 1), "eval_cpu_s": round(eval_cpu, 1),
           "attempts": done["attempts"], "steps": model_cfg["train"]["max_steps"],
           "batch_size": model_cfg["train"]["batch_size"], "width": model_cfg["model"]["width"],
           "val_curve": val_curve(out), "config": model_cfg, "code_version": code_version(),
           "finished": time.strftime("%Y-%m-%d %H:%M:%S"), "wall_s_this_attempt": round(time.time() - t0, 1)}
    keep = ("box_ap50", "mask_ap50", "rmse", "rmse_mean_baseline", "n_images", "box_ap50_per_category", "bootstrap")
    for split, m in evals.items():
        rec[split] = {k: m[k] for k in keep if k in m}
    atomic_write_json(res_path, rec, default=str)
    return rec


def _cpu(rec: dict) -> str:
    """A point's fine-tune CPU-seconds; an estimate (its note says how) where an attempt's count was lost."""
    est = rec.get("finetune_cpu_s_estimate")
    return f"~{est:.0f} (est.)" if est else f"{rec['finetune_cpu_s']:.0f}"


def fmt(rec: dict) -> str:
    tr, te = rec["train"], rec["test"]
    if rec["task"] == "detect":
        best_val = max((r.get("box_ap50", float("nan")) for r in rec["val_curve"]), default=float("nan"))
        return (f"| {rec['name']} | {rec['steps']} | {rec['batch_size']} | {rec['width']} | {_cpu(rec)} | "
                f"{best_val:.1f} | {tr['box_ap50']:.1f} / {tr['mask_ap50']:.1f} | {te['box_ap50']:.1f} / {te['mask_ap50']:.1f} |")
    return (f"| {rec['name']} | {rec['steps']} | {rec['batch_size']} | {rec['width']} | {_cpu(rec)} | "
            f"{tr['rmse']:.3f} (mean {tr['rmse_mean_baseline']:.3f}) | {te['rmse']:.3f} (mean {te['rmse_mean_baseline']:.3f}) |")


def table(a) -> None:
    recs = [json.loads(p.read_text()) for p in sorted(Path(a.results).glob("*.json"))]
    det = [r for r in recs if r["task"] == "detect"]
    dep = [r for r in recs if r["task"] == "depth"]
    print("| point | steps | batch | width | fine-tune CPU-s | best val box AP50 | Train Split box / mask AP50 | "
          "Test Split box / mask AP50 |\n|---|---|---|---|---|---|---|---|")
    for r in sorted(det, key=lambda r: (r["width"], r["steps"], r["name"])):
        print(fmt(r))
    print("\n| point | steps | batch | width | fine-tune CPU-s | Train Split RMSE (m) | Test Split RMSE (m) |\n"
          "|---|---|---|---|---|---|---|")
    for r in sorted(dep, key=lambda r: (r["steps"], r["name"])):
        print(fmt(r))
    if a.figure and det:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(11, 4))
        for r in det:
            c = r["val_curve"]
            ax[0].plot([p["step"] for p in c], [p.get("box_ap50", float("nan")) for p in c], marker="o", label=r["name"])
        budget = sorted((r for r in det if r["name"].startswith("d-s") and r["name"].count("-") == 1),
                        key=lambda r: r["finetune_cpu_s"])
        for split, m in (("train", "o-"), ("test", "s--")):
            ax[1].plot([r["finetune_cpu_s"] / 60 for r in budget], [r[split]["box_ap50"] for r in budget], m,
                       label=f"{split.title()} Split box AP50")
        ax[0].set(xlabel="fine-tune step", ylabel="validation box AP50 (held-out training slice)",
                  title="validation during each fine-tune")
        ax[1].set(xlabel="fine-tune CPU-minutes (1 thread)", ylabel="box AP50",
                  title="from scratch, cpu recipe, by step budget")
        for x in ax:
            x.grid(alpha=0.3)
            x.legend(fontsize=7)
        fig.tight_layout()
        Path(a.figure).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(a.figure, dpi=110)
        print(f"\nwritten {a.figure}", file=sys.stderr)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--data", required=True)
    r.add_argument("--eval-train", required=True)
    r.add_argument("--eval-test", required=True)
    r.add_argument("--work", required=True, help="run dirs and logs (large; not committed)")
    r.add_argument("--results", default=str(ROOT / "docs" / "calibration"), help="one small JSON per finished point")
    r.add_argument("--only", default=None, help="comma list of points (default: all, in ORDER)")
    r.add_argument("--set", nargs="*", default=[], help="extra key=value overrides for every point")
    ls = sub.add_parser("list")
    ls.add_argument("--results", default=str(ROOT / "docs" / "calibration"))
    t = sub.add_parser("table")
    t.add_argument("--results", default=str(ROOT / "docs" / "calibration"))
    t.add_argument("--figure", default=None)
    a = p.parse_args(argv)
    if a.cmd == "list":
        for n in ORDER:
            print(f"{n:22s} {'done' if (Path(a.results) / f'{n}.json').exists() else '-'}  {POINTS[n]}")
        return 0
    if a.cmd == "table":
        table(a)
        return 0
    names = a.only.split(",") if a.only else ORDER
    bad = [n for n in names if n not in POINTS]
    if bad:
        raise SystemExit(f"calibrate: unknown point(s) {', '.join(bad)}; known: {', '.join(ORDER)}")
    Path(a.work).mkdir(parents=True, exist_ok=True)
    Path(a.results).mkdir(parents=True, exist_ok=True)
    for n in names:
        if (Path(a.results) / f"{n}.json").exists():
            continue
        rec = run_point(n, a)
        print(fmt(rec), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
