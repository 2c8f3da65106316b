"""Run one node of the grid in this process: ``python -m alp.reproduce.node CACHE NODE_DIR``.

The node's directory (``CACHE/NODE_DIR``, named by its key) holds ``node.json`` (written by
the launcher), ``log.txt``, the command's outputs and, once it finished, ``result.json``: the
node's small result (numbers, the files to keep) with the time and machine it took. A node
with ``result.json`` is done. Otherwise it is run again: commands that checkpoint continue
(``alp pretrain --resume``, ``alp finetune --resume``, ``alp collect-eval --resume``); partial
outputs without a checkpoint are removed first. A file lock on the directory keeps two
processes (an old run still stopping, a new one) from working in it at once.

The cache checks what it serves. At finish, ``outputs.json`` records the size, modification
time and SHA-256 of every file the node made; a finished node is served only while each file
has its size and, if its time changed, its hash (:func:`check_outputs`: a ``stat`` per file in
the usual case). A node that fails the check, or an unfinished one whose checkpoint or model
file cannot be read (a zip CRC check of torch files: :func:`unreadable`), is started over; the
damaged files are kept aside in ``damaged-TIME/`` under the node's directory, and one line
(``result["notes"]``, printed by the launcher) says so. Nodes finished before outputs.json
existed get the same read-back check of their torch and JSON files instead, once: their
outputs.json is written then.

A node cut short (a session's end, a kill) and finished by a later attempt costs the time of
every attempt. ``attempts.json`` keeps each attempt's wall and CPU seconds and its machine,
rewritten every ``ALP_NODE_HEARTBEAT_S`` seconds (60 by default) while the attempt runs, so
a SIGKILL loses at most that much of the count; the result record adds them up.
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import platform
import re
import shutil
import socket
import sys
import threading
import time
import zipfile
from pathlib import Path

RESULT = "result.json"
OUTPUTS = "outputs.json"
ATTEMPTS = "attempts.json"
# Files of a node dir that are not its outputs: the launcher's and the node's own bookkeeping.
BOOKKEEPING = frozenset({"node.json", RESULT, OUTPUTS, ATTEMPTS, "log.txt", ".lock"})
DAMAGED = "damaged-"  # prefix of the folders that keep damaged files aside
# The folder each kind's command writes into (removed when the node starts over); the other
# kinds write single files into the node dir, which a rerun replaces.
WORK_DIRS = {"eval": "data", "pretrain": "run", "finetune": "run"}
# Exit status of a node process that found its node finished by another process meanwhile.
SERVED = 3


def node_seed(name: str) -> int:
    """The seed in a node's name (``finetune/detect/rnd_alp@rnd/s1`` -> 1); -1 for shared nodes (eval sets)."""
    m = re.search(r"/s(\d+)(?:/|$)", name)
    return int(m.group(1)) if m else -1


def machine() -> dict:
    """Host, CPU model and count, the CPU's native bf16 flags, and the GPU if torch sees one.

    ``bf16`` (a list of ``alp.models.precision.BF16_FLAGS``): with ``speed.bf16`` the update runs
    in bf16 where it is non-empty and in fp32 elsewhere, so two hosts of one CPU family (an AVX2
    "AMD EPYC" and a Zen 4 one) rerun a pretraining to different numbers."""
    from alp.models.precision import cpu_bf16_flags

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
            "bf16": cpu_bf16_flags(), "python": platform.python_version()}


def write_json(obj, path: Path) -> None:
    """``obj`` as sorted JSON, atomically. The temporary name carries the pid: two ``alp
    reproduce`` runs may share a cache (and write ``last_run.json``) or a results folder at
    once, and with one shared ``NAME.tmp`` the second rename finds it gone (ENOENT)."""
    from alp.fileio import atomic_write_json

    atomic_write_json(path, obj, indent=1, sort_keys=True, default=str, unique=True)


# ----------------------------------------------------------------------------- what a node serves


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def output_files(d: Path) -> list[str]:
    """Every file the node in ``d`` made, relative to ``d`` (sorted): bookkeeping, damaged files
    kept aside and leftover ``.tmp`` files are not outputs."""
    out = []
    for p in d.rglob("*"):
        rel = p.relative_to(d)
        if rel.parts[0] in BOOKKEEPING or rel.parts[0].startswith(DAMAGED) or p.name.endswith(".tmp"):
            continue
        if p.is_file() and not p.is_symlink():
            out.append(rel.as_posix())
    return sorted(out)


def record_outputs(d: Path) -> dict:
    """Write ``d/outputs.json``: size, mtime and SHA-256 of each output file; returns
    ``{"files": n, "bytes": total}`` for the result record."""
    files = {}
    for rel in output_files(d):
        st = (d / rel).stat()
        files[rel] = {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256": _sha256(d / rel)}
    write_json({"format": 1, "files": files}, d / OUTPUTS)
    return {"files": len(files), "bytes": sum(f["size"] for f in files.values())}


def unreadable(path: Path) -> str | None:
    """Why ``path`` cannot be read back, or None. Torch files (zip archives since torch 1.6) are
    checked by their CRCs, JSON files parsed; other files only need to exist."""
    try:
        if path.suffix == ".pt":
            if not zipfile.is_zipfile(path):
                return "is not a whole torch file (truncated or overwritten)"
            with zipfile.ZipFile(path) as z:
                bad = z.testzip()
            return f"is damaged (its part {bad} fails its CRC)" if bad else None
        if path.suffix == ".json":
            json.loads(path.read_text())
        elif not path.is_file():
            return "is missing"
    except FileNotFoundError:
        return "is missing"
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        return f"cannot be read ({type(e).__name__}: {str(e)[:100]})"
    return None


def check_outputs(d: Path) -> tuple[str | None, str | None]:
    """(file, what is wrong with it), or (None, None) when the node's outputs read back.

    Against ``outputs.json``: each file exists with its recorded size, and a file whose
    mtime changed still has its hash. Without ``outputs.json`` (a node finished by an older
    alp): :func:`unreadable` on every output file."""
    manifest = d / OUTPUTS
    if not manifest.is_file():
        for rel in output_files(d):
            why = unreadable(d / rel)
            if why:
                return rel, why
        return None, None
    try:
        files = json.loads(manifest.read_text())["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return OUTPUTS, "cannot be read"
    for rel, rec in files.items():
        try:
            st = (d / rel).stat()
        except FileNotFoundError:
            return rel, "is missing"
        except OSError as e:
            return rel, f"cannot be read ({e.strerror})"
        if st.st_size != rec["size"]:
            return rel, f"is {st.st_size} bytes, {rec['size']} when the node finished"
        if st.st_mtime_ns != rec["mtime_ns"]:
            try:
                same = _sha256(d / rel) == rec["sha256"]
            except OSError as e:
                return rel, f"cannot be read ({e.strerror})"
            if not same:
                return rel, "changed since the node finished (its SHA-256 differs)"
    return None, None


def served_result(d: Path, key: str) -> tuple[dict | None, tuple[str, str] | None]:
    """(result, None) if the node in ``d`` finished with ``key`` and its outputs read back;
    (None, (file, what is wrong)) if it finished but fails the check; (None, None) if it has
    not finished."""
    res = read_result(d, key)
    if res is None:
        return None, None
    rel, why = check_outputs(d)
    return (res, None) if rel is None else (None, (rel, why))


def adopt_outputs(d: Path, key: str) -> None:
    """A node finished by an alp without outputs.json, checked by :func:`check_outputs`: record
    its outputs now (under its lock, skipped if a node process holds it), so later runs only stat."""
    from filelock import FileLock, Timeout

    if (d / OUTPUTS).is_file():
        return
    try:
        with FileLock(str(d / ".lock"), timeout=0):
            if read_result(d, key) is not None and not (d / OUTPUTS).is_file():
                record_outputs(d)
    except (Timeout, OSError):
        pass  # busy or read-only: checked the same way next time


def set_aside(d: Path, rels: list[str]) -> Path:
    """Move the files ``rels`` (relative to ``d``) into a new ``d/damaged-TIME/``, keeping their
    paths; returns that folder."""
    stamp = _dt.datetime.now().strftime("%Y%m%dT%H%M%S")
    dest = d / f"{DAMAGED}{stamp}"
    n = 1
    while dest.exists():
        n += 1
        dest = d / f"{DAMAGED}{stamp}-{n}"
    for rel in rels:
        src = d / rel
        if src.exists():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dest / rel)
    dest.mkdir(parents=True, exist_ok=True)
    return dest


def start_over(d: Path, kind: str, damaged: list[str], why: str) -> str:
    """Keep ``damaged`` files (and the node's result, if any) aside, remove the rest of the
    node's work folder, and return the line that says so."""
    keep = [r for r in (*damaged, RESULT, OUTPUTS) if (d / r).exists()]
    dest = set_aside(d, list(dict.fromkeys(keep)))
    work = WORK_DIRS.get(kind)
    if work and (d / work).exists():
        shutil.rmtree(d / work)
    return f"started over: {why} (kept in {dest})"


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


def _fresh_or_resume(d: Path, kind: str, run: Path, checkpoint: Path, notes: list[str],
                     also: tuple[Path, ...] = ()) -> list[str]:
    """["--resume"]: continue from ``checkpoint``; []: start (partial outputs removed). A
    checkpoint, or a file of ``also`` (a model the command wrote), that does not read back is
    kept aside and the node starts over (a line in ``notes``)."""
    if checkpoint.exists():
        for f in (checkpoint, *also):
            why = unreadable(f) if f.exists() else None
            if why:
                rel = f.relative_to(d).as_posix()
                notes.append(start_over(d, kind, [rel], f"{rel} {why}"))
                return []
        return ["--resume"]
    if run.exists():
        shutil.rmtree(run)
    return []


def _dataset_complete(data: Path) -> bool:
    try:
        return bool(json.loads((data / "status.json").read_text()).get("complete"))
    except (OSError, ValueError, AttributeError):
        return False


def _partial_dataset_problem(data: Path) -> tuple[str, str] | None:
    """(file, what is wrong) when a partial dataset cannot be resumed: a status.json or a journal
    line before the last that does not parse (the last may be torn by a kill: the writer drops it).
    alp.reproduce may not import alp.data (docs/architecture.md), hence this small mirror of the
    reader's rule in ``alp.data.coco.journal.read_journal``."""
    try:
        if (data / "status.json").exists():
            json.loads((data / "status.json").read_text())
        if (data / "journal.jsonl").exists():
            # As CocoWriter reads it: after the last newline a torn write, and the last complete
            # line may be torn too; any other line must parse.
            lines = (data / "journal.jsonl").read_bytes().split(b"\n")[:-1]
            for n, line in enumerate(lines[:-1], 1):
                try:
                    json.loads(line)
                except ValueError:
                    return "data/journal.jsonl", f"line {n} does not read back"
    except (OSError, ValueError) as e:
        return "data/status.json", f"cannot be read ({type(e).__name__})"
    return None


def _run_eval(d: Path, s: dict, notes: list[str]) -> dict:
    data = d / "data"
    bad = _partial_dataset_problem(data) if data.exists() and not _dataset_complete(data) else None
    if bad:  # a journal that cannot be resumed: collect again, the damaged one kept aside
        notes.append(start_over(d, "eval", [bad[0]], f"{bad[0]} {bad[1]}"))
    if not _dataset_complete(data):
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


def _run_pretrain(d: Path, s: dict, notes: list[str]) -> dict:
    from alp.rl.run_files import coverage_summary, plot_learning

    run = d / "run"
    ckpt, rep = run / "checkpoint.pt", run / "repr.pt"
    # Finished: its repr.pt (a method without a representation, a map explorer: its dataset's
    # status) and a complete dataset, both written after the last checkpoint (Pretrainer.finish).
    done = (rep.exists() if s.get("representation", True) else (run / "dataset" / "status.json").exists()) \
        and (not (run / "dataset").exists() or _dataset_complete(run / "dataset"))
    # A finished run's checkpoint serves eval-policy and its repr.pt fine-tunes: both must read back.
    flag = _fresh_or_resume(d, "pretrain", run, ckpt, notes, (rep,))
    if done and flag == ["--resume"]:
        flag = None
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


def _run_policy(d: Path, s: dict, notes: list[str]) -> dict:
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


def _run_finetune(d: Path, s: dict, notes: list[str]) -> dict:
    run = d / "run"
    # model.pt is written at every better validation, mid-run too, so it does not mean finished:
    # with a checkpoint the run is resumed (a finished one's resume trains nothing).
    flag = _fresh_or_resume(d, "finetune", run, run / "checkpoints" / "last.pt", notes, (run / "model.pt",))
    _alp(["finetune", s["task"], "--data", s["data"], "--init", s["init"], "--out", str(run), "--scale",
          s["scale"], "--no-progress", *flag, *s["overrides"]])
    return {"task": s["task"]}


def _run_evaluate(d: Path, s: dict, notes: list[str]) -> dict:
    _alp(["evaluate", s["model"], "--split", s["split"], "--data", s["data"], "--out", str(d / "eval.json"),
          "--no-progress"])
    rec = json.loads((d / "eval.json").read_text())
    m = rec["metrics"]
    keep = ("box_ap50", "mask_ap50", "box_ap50_per_category", "bootstrap") if s["task"] == "detect" else \
        ("rmse", "rmse_mean_baseline")
    out = {"task": s["task"], "split": s["split"], "n_images": rec["n_images"],
           "metrics": {k: m.get(k) for k in keep}, "files": []}
    if s["predictions"]:
        _alp(["show-predictions", s["model"], s["data"], "--out", str(d / "predictions.png")])
        out["files"].append("predictions.png")
    return out


def _run_probe(d: Path, s: dict, notes: list[str]) -> dict:
    from alp.reproduce.probes import run_probe_node

    return run_probe_node(d, s, _alp)


RUNNERS = {"eval": _run_eval, "pretrain": _run_pretrain, "policy": _run_policy, "finetune": _run_finetune,
           "evaluate": _run_evaluate, "probe": _run_probe}


def _cpu_seconds() -> float:
    import resource

    return sum(r.ru_utime + r.ru_stime for r in (resource.getrusage(resource.RUSAGE_SELF),
                                                 resource.getrusage(resource.RUSAGE_CHILDREN)))


class AttemptLedger:
    """This attempt at a node, and the attempts before it, in ``d/attempts.json``.

    Each entry: ``started`` (UTC), ``pid``, ``host``, ``bf16`` (the machine's native bf16 flags:
    an attempt resumed on another CPU shows here), ``seconds`` and ``cpu_seconds`` so far. A
    daemon thread rewrites the file every ``heartbeat`` seconds and :meth:`close` once more at
    the end, so an attempt killed with SIGKILL is counted up to its last heartbeat. The ledger
    is bookkeeping, not a result: a write that fails (a full disk) is skipped, never fatal."""

    def __init__(self, d: Path, heartbeat: float | None = None):
        self.path = d / ATTEMPTS
        self.heartbeat = float(os.environ.get("ALP_NODE_HEARTBEAT_S", 60)) if heartbeat is None else heartbeat
        try:
            earlier = json.loads(self.path.read_text())["attempts"]
            self.earlier = [a for a in earlier if isinstance(a, dict)]
        except (OSError, ValueError, KeyError, TypeError):  # none yet, or damaged: count from here
            self.earlier = []
        mc = machine()
        self.me = {"started": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                   "pid": os.getpid(), "host": mc["host"], "bf16": mc["bf16"], "seconds": 0.0, "cpu_seconds": 0.0}
        self.t0, self.c0 = time.time(), _cpu_seconds()
        self._stop = threading.Event()
        self._write()
        self._thread = threading.Thread(target=self._beat, name="alp-attempt-ledger", daemon=True)
        self._thread.start()

    def _write(self) -> None:
        self.me["seconds"] = round(time.time() - self.t0, 1)
        self.me["cpu_seconds"] = round(_cpu_seconds() - self.c0, 1)
        try:
            write_json({"attempts": [*self.earlier, self.me]}, self.path)
        except OSError:
            pass

    def _beat(self) -> None:
        while not self._stop.wait(self.heartbeat):
            self._write()

    def close(self) -> list[dict]:
        """Stop the heartbeat, write the last count; returns the attempts before this one."""
        self._stop.set()
        self._thread.join()
        self._write()
        return self.earlier


def _add_earlier_attempts(res: dict, earlier: list[dict]) -> None:
    """Put the attempts before this one in the result record, and the totals over all of them."""
    res["attempts"] = 1 + len(earlier)
    if earlier:
        res["earlier_attempts"] = earlier
        for k in ("seconds", "cpu_seconds"):
            res[f"{k}_all_attempts"] = round(res[k] + sum(float(a.get(k, 0.0)) for a in earlier), 1)


def run_node(cache: Path, node_dir: str) -> tuple[dict, bool]:
    """Run (or finish) the node in ``cache/node_dir``; returns (its result record, whether this
    call ran it: False when it was finished, and read back, already)."""
    from filelock import FileLock  # a torch dependency: always installed

    d = Path(cache) / node_dir
    node = json.loads((d / "node.json").read_text())
    with FileLock(str(d / ".lock")):
        done, damaged = served_result(d, node["key"])
        if done is not None:
            return done, False
        notes = []
        if damaged:  # a finished node whose files do not read back: redone from the start
            rel, why = damaged
            notes.append(start_over(d, node["kind"], [rel], f"its {rel} {why}"))
            print(f"node {node['name']}: {notes[-1]}", flush=True)
        started = _dt.datetime.now(_dt.timezone.utc)
        t0, c0 = time.time(), _cpu_seconds()
        ledger = AttemptLedger(d)
        try:
            summary = RUNNERS[node["kind"]](d, node["spec"], notes)
        finally:  # a failure or a signal's exit still counts this attempt's time
            earlier = ledger.close()
        files = summary.pop("files", [])
        outputs = record_outputs(d)
        # Pictures of seed 0 only go to the results dir (the report shows those); the rest stay in the cache.
        res = {"name": node["name"], "kind": node["kind"], "key": node["key"], "summary": summary,
               "files": files if node["spec"].get("keep_files", True) else [], "seconds": round(time.time() - t0, 1),
               # CPU time of this process and its reaped children (env workers): what the node costs
               # on an idle machine of the same kind, whatever else shared the cores meanwhile.
               "cpu_seconds": round(_cpu_seconds() - c0, 1),
               "started": started.isoformat(timespec="seconds"),
               "finished": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), "machine": machine(),
               "outputs": outputs}
        _add_earlier_attempts(res, earlier)
        if notes:
            res["notes"] = notes
        write_json(res, d / RESULT)
        return res, True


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
    os.setsid()  # as a fresh node's session: a terminal's Ctrl-C goes to the launcher alone, whose end stops it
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
    res, ran = run_node(Path(argv[0]), argv[1])
    if not ran:
        print(f"node {res['name']}: finished by another process meanwhile", flush=True)
        return SERVED
    print(f"node {res['name']} done ({res['seconds']} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
