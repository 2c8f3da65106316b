"""Run one node of the grid in this process: ``python -m alp.reproduce.node CACHE NODE_DIR``.

The node's directory (``CACHE/NODE_DIR``, named by its key) holds ``node.json`` (written by
the launcher), ``log.txt``, the command's outputs and, once it finished, ``result.json``: the
node's small result (numbers, the files to keep) with the time and machine it took. A node
with ``result.json`` is done. Otherwise it is run again: commands that checkpoint continue
(``alp pretrain --resume``, ``alp finetune --resume``, ``alp collect-eval --resume``); partial
outputs without a checkpoint are removed first. A file lock on the directory keeps two
processes (an old run still stopping, a new one) from working in it at once.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import shutil
import socket
import sys
import time
from pathlib import Path

RESULT = "result.json"


def machine() -> dict:
    """Host, CPU model and count, and the GPU if torch sees one."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    gpu = None
    try:
        import torch
        if torch.cuda.is_available():
            gpu = torch.cuda.get_device_name(0)
    except Exception:  # noqa: BLE001 - a broken CUDA set-up must not stop a CPU run
        pass
    return {"host": socket.gethostname(), "cpu": cpu, "cores": os.cpu_count(), "gpu": gpu,
            "python": platform.python_version()}


def write_json(obj, path: Path) -> None:
    from alp.fileio import atomic_write_json

    atomic_write_json(path, obj, indent=1, sort_keys=True, default=str)


def read_result(node_dir: Path, key: str) -> dict | None:
    """The node's result if it finished with this key, else None."""
    p = node_dir / RESULT
    if not p.is_file():
        return None
    try:
        res = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return res if res.get("key") == key else None


def _alp(argv: list[str]) -> None:
    from alp.cli import main

    print(f"$ alp {' '.join(argv)}", flush=True)
    rc = main(argv)
    if rc != 0:
        raise SystemExit(f"alp {argv[0]} failed (exit {rc})")


def _fresh_or_resume(run: Path, checkpoint: Path, done: Path) -> list[str] | None:
    """None: already finished; ["--resume"]: continue; []: start (partial outputs removed)."""
    if done.exists():
        return None
    if checkpoint.exists():
        return ["--resume"]
    if run.exists():
        shutil.rmtree(run)
    return []


def _run_eval(d: Path, s: dict) -> dict:
    data = d / "data"
    status = data / "status.json"
    if not (status.is_file() and json.loads(status.read_text()).get("complete")):
        _alp(["collect-eval", "--split", s["split"], "--scale", s["scale"], "--out", str(data),
              *(["--resume"] if data.exists() else []), *s["overrides"]])
    return _dataset_summary(data)


def _dataset_summary(data: Path) -> dict:
    """Images, labelled objects and objects per image of a COCO dataset dir."""
    ann = json.loads((data / "annotations.json").read_text())
    n_img, n_obj = len(ann["images"]), len(ann["annotations"])
    names = {c["id"]: c["name"] for c in ann.get("categories", [])}
    per_cat: dict[str, int] = {}
    for a in ann["annotations"]:
        k = names.get(a["category_id"], str(a["category_id"]))
        per_cat[k] = per_cat.get(k, 0) + 1
    with_obj = len({a["image_id"] for a in ann["annotations"]})
    return {"images": n_img, "objects": n_obj, "objects_per_image": n_obj / n_img if n_img else None,
            "images_with_objects": with_obj, "objects_per_category": per_cat}


def _run_pretrain(d: Path, s: dict) -> dict:
    from alp.rl.bench import coverage_summary, plot_learning

    run = d / "run"
    # A method without a representation (a map explorer) finishes with its dataset's status.
    done = run / "repr.pt" if s.get("representation", True) else run / "dataset" / "status.json"
    flag = _fresh_or_resume(run, run / "checkpoint.pt", done)
    if flag is not None:
        _alp(["pretrain", "--config", s["config"], "--scale", s["scale"], "--out", str(run), *flag, *s["overrides"]])
    out = {"method": s["method"], "training_coverage": coverage_summary(run) or None}
    if (run / "dataset" / "annotations.json").is_file():
        out["dataset"] = _dataset_summary(run / "dataset")
    if (run / "repr.pt").is_file():
        import torch
        meta = torch.load(run / "repr.pt", map_location="cpu", weights_only=False)
        out["frames"], out["updates"] = meta.get("frames"), meta.get("update")
    files = []
    plot_learning(run, d / "learning.png")
    files.append("learning.png")
    maps = sorted((run / "maps").glob("*.png"))
    if maps:
        shutil.copyfile(maps[-1], d / "trajectories_training.png")
        files.append("trajectories_training.png")
    out["files"] = files
    return out


def _run_policy(d: Path, s: dict) -> dict:
    run = Path(s["run"])
    stem = f"eval_policy_{s['split']}_final"
    argv = ["eval-policy", str(run), "--split", s["split"], "--episodes-per-scene", str(s["episodes_per_scene"])]
    if s["max_steps"]:
        argv += ["--max-steps", str(s["max_steps"])]
    _alp(argv)
    for ext in ("json", "png"):  # eval-policy writes into the run dir; the result belongs to this node
        shutil.move(run / f"{stem}.{ext}", d / f"policy.{ext}")
    res = json.loads((d / "policy.json").read_text())
    return {"coverage_mean": res["mean"], "coverage_sem": res.get("sem"), "episodes": len(res["episodes"]),
            "split": s["split"], "files": ["policy.png"]}


def _run_finetune(d: Path, s: dict) -> dict:
    run = d / "run"
    flag = _fresh_or_resume(run, run / "checkpoints" / "last.pt", run / "model.pt")
    if flag is not None:
        _alp(["finetune", s["task"], "--data", s["data"], "--init", s["init"], "--out", str(run), "--scale",
              s["scale"], "--no-progress", *flag, *s["overrides"]])
    return {"task": s["task"]}


def _run_evaluate(d: Path, s: dict) -> dict:
    _alp(["evaluate", s["model"], "--split", s["split"], "--data", s["data"], "--out", str(d / "eval.json"),
          "--no-progress"])
    rec = json.loads((d / "eval.json").read_text())
    m = rec["metrics"]
    keep = ("box_ap50", "mask_ap50", "box_ap50_per_category") if s["task"] == "detect" else \
        ("rmse", "rmse_mean_baseline")
    out = {"task": s["task"], "split": s["split"], "n_images": rec["n_images"],
           "metrics": {k: m.get(k) for k in keep}, "files": []}
    if s["predictions"]:
        _alp(["show-predictions", s["model"], s["data"], "--out", str(d / "predictions.png")])
        out["files"].append("predictions.png")
    return out


RUNNERS = {"eval": _run_eval, "pretrain": _run_pretrain, "policy": _run_policy, "finetune": _run_finetune,
           "evaluate": _run_evaluate}


def _cpu_seconds() -> float:
    import resource

    return sum(r.ru_utime + r.ru_stime for r in (resource.getrusage(resource.RUSAGE_SELF),
                                                 resource.getrusage(resource.RUSAGE_CHILDREN)))


def run_node(cache: Path, node_dir: str) -> dict:
    """Run (or finish) the node in ``cache/node_dir``; returns its result record."""
    from filelock import FileLock  # a torch dependency: always installed

    d = Path(cache) / node_dir
    node = json.loads((d / "node.json").read_text())
    with FileLock(str(d / ".lock")):
        done = read_result(d, node["key"])
        if done is not None:
            return done
        started = _dt.datetime.now(_dt.timezone.utc)
        t0, c0 = time.time(), _cpu_seconds()
        summary = RUNNERS[node["kind"]](d, node["spec"])
        files = summary.pop("files", [])
        # Pictures of seed 0 only go to the results dir (the report shows those); the rest stay in the cache.
        res = {"name": node["name"], "kind": node["kind"], "key": node["key"], "summary": summary,
               "files": files if node["spec"].get("keep_files", True) else [], "seconds": round(time.time() - t0, 1),
               # CPU time of this process and its reaped children (env workers): what the node costs
               # on an idle machine of the same kind, whatever else shared the cores meanwhile.
               "cpu_seconds": round(_cpu_seconds() - c0, 1),
               "started": started.isoformat(timespec="seconds"),
               "finished": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), "machine": machine()}
        write_json(res, d / RESULT)
        return res


def _stop_with_parent() -> None:
    """Linux: get SIGTERM when the launching ``alp reproduce`` dies, even by SIGKILL, so no
    orphan keeps working in the cache (pretraining checkpoints on SIGTERM, then exits)."""
    parent = os.environ.get("ALP_REPRODUCE_PARENT")
    if not parent or not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != int(parent):  # it died before the call above
        os.kill(os.getpid(), signal.SIGTERM)


def _stop_with(pid: int) -> None:
    """Send this process SIGTERM when process ``pid`` ends: a thread waits on a pidfd (Linux),
    elsewhere it polls. For a node forked by the fork server, whose parent (the server) lives
    as long as any node does, so the kernel's parent-death signal cannot tie it to the launcher."""
    import select
    import signal
    import threading

    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:  # the launcher is gone already
        os.kill(os.getpid(), signal.SIGTERM)
        return
    except (AttributeError, OSError):
        fd = None

    def watch() -> None:
        if fd is not None:
            select.select([fd], [], [])
        else:
            while True:
                time.sleep(1.0)
                try:
                    os.kill(pid, 0)
                except ProcessLookupError:
                    break
                except PermissionError:
                    pass
        os.kill(os.getpid(), signal.SIGTERM)  # pretraining checkpoints on it, then exits

    threading.Thread(target=watch, name="stop-with-launcher", daemon=True).start()


def like_a_fresh_process(start_method: str) -> None:
    """Make a node forked from the fork server start its own processes as a fresh one would.

    A process forked by multiprocessing's forkserver gets "forkserver" as its default start
    method. A node's DataLoader workers then came from a fork server of the node's own: fresh
    interpreters that imported torch again for every loader (each epoch, each validation), and that
    outlived a killed node, because their parent was that server, not the node."""
    import multiprocessing as mp

    mp.set_start_method(start_method, force=True)


def run_forked(cache: str, node_dir: str, alp_file: str, launcher_pid: int, start_method: str = "fork") -> None:
    """``main`` for a node forked from ``alp.reproduce.launch``'s fork server, which imported torch
    and alp already. Its output is appended to the node's log, as a fresh process's would be, and
    it gets SIGTERM when the launcher (``launcher_pid``) ends. ``alp_file``: the launcher's
    ``alp.__file__``, so that a server that imported another copy of alp refuses to run nodes.
    ``start_method``: the launcher's multiprocessing default, which a fresh node would have."""
    import alp

    like_a_fresh_process(start_method)
    fd = os.open(Path(cache) / node_dir / "log.txt", os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    for stream in (sys.stdout, sys.stderr):
        stream.reconfigure(line_buffering=True, write_through=True)  # as PYTHONUNBUFFERED for a fresh one
    if os.path.realpath(alp.__file__) != os.path.realpath(alp_file):
        raise SystemExit(f"the fork server imported alp from {alp.__file__}, the launcher from {alp_file}; "
                         f"run alp reproduce with --node-start fresh")
    os.environ.pop("ALP_REPRODUCE_PARENT", None)  # for fresh processes only (_stop_with_parent)
    _stop_with(int(launcher_pid))
    sys.argv = ["alp"]
    raise SystemExit(main([cache, node_dir]))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    _stop_with_parent()
    if len(argv) != 2:
        print("usage: python -m alp.reproduce.node CACHE NODE_DIR", file=sys.stderr)
        return 2
    res = run_node(Path(argv[0]), argv[1])
    print(f"node {res['name']} done ({res['seconds']} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
