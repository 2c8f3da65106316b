"""``alp reproduce``: the tables' declarations, the graph and its keys, and the smoke grid on the real
simulator (runs, is served from the cache, survives a SIGKILL, redoes exactly what a change touches).

The real-run tests use table T3 restricted to ``scratch`` and ``rnd_alp`` (16 nodes: 2 eval sets,
1 pretraining, 1 policy map, 4 fine-tunes, 8 evaluations) with smaller eval sets and fine-tunes,
and the kill test a 7-node part of it, so the runs fit in a few minutes on 2 cores.
``alp reproduce --scale smoke`` runs every table.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from alp.errors import UserError
from alp.reproduce import tables as T
from alp.reproduce.graph import Planner, parse_overrides
from alp.reproduce.report import APPENDIX_CSV, PACKAGED_CSV, TIMING_HEADING

ROOT = Path(__file__).resolve().parent.parent
GRID = ["--scale", "smoke", "--only", "T3", "--methods", "scratch,rnd_alp", "--jobs", "2"]
SMALL = ["collect_eval.images_per_scene.train=1", "collect_eval.images_per_scene.test=2",
         "finetune.train.max_steps=12"]
T3_NODES = {
    "eval/train", "eval/test", "pretrain/rnd_alp/s0", "policy/rnd_alp/s0",
    *(f"finetune/{t}/{r}@rnd_alp/s0" for t in ("detect", "depth") for r in ("scratch", "rnd_alp")),
    *(f"evaluate/{t}/{r}@rnd_alp/s0/{s}" for t in ("detect", "depth") for r in ("scratch", "rnd_alp")
      for s in ("train", "test")),
}


# ----------------------------------------------------------------------------- declarations and graph


def test_tables_are_consistent_and_find_the_papers_numbers():
    import csv

    T.check()
    paper = {}
    for p in (PACKAGED_CSV, APPENDIX_CSV):
        with open(p, newline="") as f:
            for r in csv.DictReader(f):
                paper[(r["table"], r["representation"], r["downstream_data"], r["split"], r["task"])] = \
                    float(r["value"])
    for t in (t for t in T.TABLES.values() if t.paper):
        for r in t.rows:
            for split in t.splits:
                for c in t.columns:
                    assert (*r.paper, split, T.COLUMNS[c][2]) in paper, (t.id, r.label, split, c)
    # Known answers: the RND-ALP row the paper repeats, and an appendix number.
    row = next(r for r in T.TABLES["T5"].rows if r.label == "PG + IDM")
    assert paper[(*row.paper, "test", "objdet")] == 50.34
    assert paper[("C1", "RND-ALP (CPC)", "RND-ALP (CPC)", "test", "depth")] == 0.308


def test_pipeline_check_table_scores_its_own_longer_finetune_on_its_training_data(tmp_path):
    """CHECK (smoke only): its fine-tune is its own node with the table's overrides, and its
    evaluation reads that fine-tune's training dataset, not an evaluation set."""
    from alp.cli.reproduce import _tables

    assert "CHECK" in _tables(None, "smoke") and "CHECK" not in _tables(None, "cpu")
    assert _tables(["t1"], "smoke") == ["T1"]
    p = Planner("smoke", 1, tmp_path).plan(["CHECK", "T3"])
    ft, shared = p.nodes["finetune/detect/scratch@rnd_alp+CHECK/s0"], p.nodes["finetune/detect/scratch@rnd_alp/s0"]
    assert "train.max_steps=300" in ft.spec["overrides"] and "train.max_steps=300" not in shared.spec["overrides"]
    assert ft.key != shared.key and ft.spec["data"] == shared.spec["data"]
    ev = p.nodes["evaluate/detect/scratch@rnd_alp+CHECK/s0/fit"]
    assert ev.deps == (ft.name,) and ev.spec["data"] == ft.spec["data"] and ev.spec["split"] == "fit"
    assert p.rows["CHECK"][0]["evaluate"] == {"detect/fit/0": ev.name}


def test_plan_statuses_shared_nodes_and_keys(tmp_path):
    p = Planner("smoke", 2, tmp_path).plan(["T1", "T2", "T3"])
    status = {(tid, r["label"]): r["status"] for tid, rows in p.rows.items() for r in rows}
    assert status[("T1", "RND-ALP")] == "ok"
    assert status[("T3", "ImageNet Supervised")].startswith("needs a weights file")
    assert status[("T2", "SimCLR (FrScr)")] == "ok"  # learns from rnd_alp's recorded frames
    assert Planner("smoke", 2, tmp_path).method_status("simclr_imagenet").startswith("needs a weights file")
    # One node per (task, representation, data, seed, split), whichever tables ask for it.
    t1 = next(r for r in p.rows["T1"] if r["label"] == "RND-ALP")["evaluate"]
    t3 = next(r for r in p.rows["T3"] if r["label"] == "RND-ALP")["evaluate"]
    assert t1 == t3 and len(t1) == 2 * 2 * 2  # tasks x splits x seeds
    assert p.nodes["pretrain/rnd_alp/s0"].key != p.nodes["pretrain/rnd_alp/s1"].key
    # Example predictions are drawn for seed 0's Test Split only.
    assert [n for n, v in p.nodes.items() if v.spec.get("predictions")] == \
        [n for n in p.nodes if n.startswith("evaluate/") and n.endswith("/s0/test")]
    # An override changes the keys of exactly the nodes below it.
    q = Planner("smoke", 2, tmp_path, parse_overrides(["rnd.ppo.lr=1e-3"])).plan(["T1", "T2", "T3"])
    changed = {n for n in p.nodes if p.nodes[n].key != q.nodes[n].key}
    assert changed == {n for n in p.nodes if "rnd@" in n or n.endswith("/rnd/s0") or n.endswith("/rnd/s1")}


def test_result_version_not_source_decides_the_keys(tmp_path, monkeypatch):
    """Bumping a kind's declared result version redoes that kind and what depends on it; a
    source edit alone (a refactor) keeps every key, and is only recorded in the node's spec."""
    from alp import provenance
    from alp.reproduce import graph

    p = Planner("smoke", 1, tmp_path).plan(["T3"])
    monkeypatch.setitem(provenance.RESULT_VERSIONS, "finetune", provenance.RESULT_VERSIONS["finetune"] + 1)
    q = Planner("smoke", 1, tmp_path).plan(["T3"])
    changed = {n for n in p.nodes if p.nodes[n].key != q.nodes[n].key}
    assert changed == {n for n in p.nodes if n.startswith(("finetune/", "evaluate/"))}
    monkeypatch.undo()
    monkeypatch.setattr(graph, "source_hash", lambda kind: "edited")
    r = Planner("smoke", 1, tmp_path).plan(["T3"])
    assert all(r.nodes[n].key == p.nodes[n].key for n in p.nodes)
    assert {v.spec["source"] for v in r.nodes.values()} == {"edited"}
    assert all(len(v.spec["source"]) == 16 for v in p.nodes.values())


def test_key_version_is_in_every_node_key(tmp_path, monkeypatch):
    """KEY_VERSION (2 since issue 31: the configs carry their defaults explicitly) is hashed into
    every node's key, of every kind: bumping it leaves no cached node of before served."""
    from alp.reproduce import keys

    p = Planner("smoke", 1, tmp_path).plan(["T3", "P"])
    assert keys.KEY_VERSION == 2 and {v.kind for v in p.nodes.values()} >= \
        {"eval", "pretrain", "policy", "finetune", "evaluate", "probe"}
    monkeypatch.setattr(keys, "KEY_VERSION", keys.KEY_VERSION + 1)
    q = Planner("smoke", 1, tmp_path).plan(["T3", "P"])
    assert q.nodes.keys() == p.nodes.keys()
    assert [n for n in p.nodes if p.nodes[n].key == q.nodes[n].key] == []


def test_a_scheduling_key_leaves_every_key_as_it_was_and_a_computing_key_changes_them(tmp_path):
    """``overlap_worker_nice`` (a priority: SCHEDULING_KEYS) is left out of the keys, so a cache
    stays valid across it; ``ppo.lr`` beside it changes every pretraining key and its dependents'."""
    base = Planner("smoke", 1, tmp_path).plan(["T3"])
    nice = Planner("smoke", 1, tmp_path, parse_overrides(["pretrain.overlap_worker_nice=3"])).plan(["T3"])
    lr = Planner("smoke", 1, tmp_path, parse_overrides(["pretrain.ppo.lr=1e-3"])).plan(["T3"])
    assert {n: v.key for n, v in nice.nodes.items()} == {n: v.key for n, v in base.nodes.items()}
    pre = [n for n, v in base.nodes.items() if v.kind == "pretrain"]
    assert pre and all(lr.nodes[n].key != base.nodes[n].key for n in pre)


def test_bad_overrides_and_weights_are_one_line_errors(tmp_path):
    with pytest.raises(UserError, match="unknown target 'detcet'"):
        parse_overrides(["detcet.train.lr=1"])
    with pytest.raises(UserError, match="TARGET.key=value"):
        parse_overrides(["lr=1"])
    with pytest.raises(UserError, match="unknown config key 'train.max_stepz'"):
        Planner("smoke", 1, tmp_path, parse_overrides(["detect.train.max_stepz=3"]))
    with pytest.raises(UserError, match="no such file"):
        Planner("smoke", 1, tmp_path, weights={"imagenet": str(tmp_path / "none.pth")})


def test_dry_run_lists_the_nodes_and_writes_nothing(tmp_path):
    cache = tmp_path / "cache"
    r = _alp(*GRID, "--cache", str(cache), "--results", str(tmp_path / "results"), *SMALL, "--dry-run")
    listed = {ln.split()[2] for ln in r.stdout.splitlines() if ln.startswith("  to run ")}
    assert listed == T3_NODES
    assert not cache.exists() and not (tmp_path / "results").exists()


# ----------------------------------------------------------------------------- the real grid


def _alp(*argv, check=True, timeout=1800):  # ~2 min each on 2 idle cores; a shared machine can be 5x slower
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-m", "alp.cli", "reproduce", *argv], capture_output=True, text=True,
                       env=env, timeout=timeout)
    if check:
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r


def _numbers(report: Path) -> str:
    """The report without its time section (which differs between runs)."""
    return report.read_text().split(TIMING_HEADING)[0]


def _last_run(cache: Path) -> dict:
    return json.loads((cache / "last_run.json").read_text())


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    """The T3 grid run once, uninterrupted: (cache, results, the command's output, its run record).

    The run record is read here, not by the tests: the other tests of this cache run more
    commands on it, each writing ``last_run.json``, in whatever order the tests run."""
    base = tmp_path_factory.mktemp("grid")
    cache, results = base / "cache", base / "results"
    r = _alp(*GRID, "--cache", str(cache), "--results", str(results), *SMALL)
    assert "Report: " in r.stdout
    return cache, results, r.stdout + r.stderr, _last_run(cache)


def test_grid_runs_then_is_served_from_the_cache(grid):
    cache, results, first, run = grid
    n = len(T3_NODES)
    assert f"{n} nodes, 0 from the cache, {n} to run" in first
    assert set(run["executed"]) == T3_NODES and not run["failed"] and not run["cached"]
    report = (results / "report.md").read_text()
    row = next(ln for ln in report.splitlines() if ln.startswith("| RND-ALP |"))
    assert "—" not in row.split("|")[2:-2:2]  # every column of ours has a number
    assert "Paper's ordering" in report and "| 87.95 |" in report  # the paper's train ObjDet of RND-ALP
    assert (results / "figures" / "policy__rnd_alp__s0-policy.png").is_file()
    assert (results / "report.html").read_text().count("<table>") >= 2

    r = _alp(*GRID, "--cache", str(cache), "--results", str(results), *SMALL)
    run = _last_run(cache)
    assert run["executed"] == [] and set(run["cached"]) == T3_NODES
    assert f"{n} nodes, {n} from the cache, 0 to run" in r.stdout + r.stderr  # the count, not a wall time
    # --report-only rebuilds the same report from the results dir alone.
    before = (results / "report.md").read_text()
    (results / "report.md").unlink()
    _alp("--scale", "smoke", "--results", str(results), "--report-only", "--cache", str(cache / "none"))
    assert (results / "report.md").read_text() == before
    # --publish-only copies the cache's finished nodes into a fresh results dir and runs nothing.
    published = results.parent / "published"
    _alp(*GRID, "--cache", str(cache), "--results", str(published), *SMALL, "--publish-only")
    assert _last_run(cache)["executed"] == [] and _numbers(published / "report.md") == _numbers(results / "report.md")
    # --keep-published leaves a node published under the same key (another machine's numbers) alone.
    node = published / "nodes" / "evaluate__depth__rnd_alp_on_rnd_alp__s0__test.json"
    other = json.loads(node.read_text())
    other["summary"]["metrics"]["rmse"] = 9.876
    node.write_text(json.dumps(other))
    _alp(*GRID, "--cache", str(cache), "--results", str(published), *SMALL, "--publish-only", "--keep-published")
    assert json.loads(node.read_text())["summary"]["metrics"]["rmse"] == 9.876
    assert "9.876" in (published / "report.md").read_text()
    _alp(*GRID, "--cache", str(cache), "--results", str(published), *SMALL, "--publish-only")
    assert json.loads(node.read_text())["summary"]["metrics"]["rmse"] != 9.876


def test_changed_config_redoes_exactly_its_dependents(grid, tmp_path):
    cache, _, _, _ = grid
    _alp(*GRID, "--cache", str(cache), "--results", str(tmp_path / "results"), *SMALL, "depth.train.lr=0.003")
    run = _last_run(cache)
    assert set(run["executed"]) == {n for n in T3_NODES if n.startswith(("finetune/depth", "evaluate/depth"))}
    assert set(run["cached"]) == T3_NODES - set(run["executed"])


# Table T4 cut to its RND-ALP row: 7 of the T3 grid's nodes, so the uninterrupted reference
# comes from the module's cache and only the killed run is new.
ONE_ROW = ["--scale", "smoke", "--only", "T4", "--methods", "rnd_alp", "--jobs", "2"]


@pytest.mark.parametrize("node_start", ["fresh", "forkserver"])  # auto starts pretraining fresh
def test_sigkill_midway_then_restart_gives_the_same_report(grid, tmp_path, node_start):
    """SIGKILL the launcher while its pretraining node runs (the node stops with it, by the kernel's
    parent-death signal when fresh, by a pidfd watch when forked), then rerun: the same report."""
    cache_ref, _, _, _ = grid
    _alp(*ONE_ROW, "--cache", str(cache_ref), "--results", str(tmp_path / "reference"), *SMALL)
    assert _last_run(cache_ref)["executed"] == []  # all 7 nodes were in the T3 grid
    results_ref = tmp_path / "reference"
    cache, results = tmp_path / "cache", tmp_path / "results"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "alp.cli", "reproduce", *ONE_ROW, "--node-start", node_start,
                             "--cache", str(cache), "--results", str(results), *SMALL],
                            env={**env, "ALP_NODE_HEARTBEAT_S": "0.2"},  # the killed attempt's time is counted
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 1200
    while not list(cache.glob("pretrain/*/run/checkpoint.pt")):  # pretraining is half way (update 4 of 8)
        assert proc.poll() is None and time.time() < deadline, "the run ended before it could be killed"
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    pre = next(cache.glob("pretrain/*"))
    assert not (pre / "result.json").exists()  # killed midway: the pretraining node had not finished

    _alp(*ONE_ROW, "--cache", str(cache), "--results", str(results), *SMALL)
    assert "--resume" in (pre / "log.txt").read_text()  # it continued from its checkpoint
    run = _last_run(cache)
    assert "pretrain/rnd_alp/s0" in run["executed"] and len(run["executed"]) + len(run["cached"]) == 7
    assert "| RND-ALP |" in _numbers(results / "report.md")
    assert _numbers(results / "report.md") == _numbers(results_ref / "report.md")
    # The node's record counts both attempts: the killed one (up to its last heartbeat) and the one that finished.
    rec = json.loads((pre / "result.json").read_text())
    assert rec["attempts"] == 2 and len(rec["earlier_attempts"]) == 1
    killed = rec["earlier_attempts"][0]
    assert killed["seconds"] > 0 and killed["cpu_seconds"] > 0 and killed["pid"] != os.getpid()
    assert rec["seconds_all_attempts"] == round(rec["seconds"] + killed["seconds"], 1)
    assert rec["cpu_seconds_all_attempts"] == round(rec["cpu_seconds"] + killed["cpu_seconds"], 1)


def _attempt_killed_midway(d: str) -> None:
    """In a spawned process: an attempt that burns CPU until its ledger shows 0.3 s, then dies
    without closing it (os._exit, as under SIGKILL)."""
    import json as _json
    from pathlib import Path as _Path

    from alp.reproduce.node import ATTEMPTS, AttemptLedger

    AttemptLedger(_Path(d), heartbeat=0.05)
    while True:
        sum(i * i for i in range(20_000))
        try:
            if _json.loads((_Path(d) / ATTEMPTS).read_text())["attempts"][-1]["seconds"] >= 0.3:
                os._exit(0)
        except (OSError, ValueError):
            pass


def test_attempt_ledger_counts_a_killed_attempt_and_the_one_that_finishes(tmp_path):
    """attempts.json keeps a killed attempt's time up to its last heartbeat; the next attempt's
    record adds it to its own, exactly; a damaged ledger counts from the attempt that finds it."""
    import multiprocessing as mp

    from alp.reproduce.node import ATTEMPTS, BOOKKEEPING, AttemptLedger, _add_earlier_attempts

    assert ATTEMPTS in BOOKKEEPING  # not an output: a resumed node's outputs check ignores it
    p = mp.get_context("spawn").Process(target=_attempt_killed_midway, args=(str(tmp_path),))
    p.start()
    p.join(120)
    assert p.exitcode == 0
    (killed,) = json.loads((tmp_path / ATTEMPTS).read_text())["attempts"]
    assert killed["seconds"] >= 0.3 and killed["cpu_seconds"] > 0 and killed["pid"] == p.pid

    ledger = AttemptLedger(tmp_path, heartbeat=3600)
    earlier = ledger.close()
    assert earlier == [killed]
    assert json.loads((tmp_path / ATTEMPTS).read_text())["attempts"][0] == killed
    res = {"seconds": 2.5, "cpu_seconds": 1.25}
    _add_earlier_attempts(res, earlier)
    assert res["attempts"] == 2 and res["earlier_attempts"] == [killed]
    assert res["seconds_all_attempts"] == round(2.5 + killed["seconds"], 1)
    assert res["cpu_seconds_all_attempts"] == round(1.25 + killed["cpu_seconds"], 1)

    (tmp_path / ATTEMPTS).write_text("{not json")
    assert AttemptLedger(tmp_path, heartbeat=3600).close() == []
    res = {"seconds": 2.5, "cpu_seconds": 1.25}
    _add_earlier_attempts(res, [])
    assert res == {"seconds": 2.5, "cpu_seconds": 1.25, "attempts": 1}


def _start_method_seen(q, restore: str | None) -> None:
    """In a process forked by the fork server: the multiprocessing start method its own children get."""
    import multiprocessing as mp

    from alp.reproduce.node import like_a_fresh_process

    if restore:
        like_a_fresh_process(restore)
    q.put(mp.get_start_method())


def test_forked_nodes_start_their_workers_as_fresh_nodes_do(tmp_path):
    """A process forked by the fork server defaults to "forkserver" for its own children (its
    DataLoader workers became fresh interpreters that outlived a killed node); a node restores the
    launcher's default first. And --node-start auto starts only multi-threaded pretraining nodes fresh."""
    import multiprocessing as mp

    from alp.reproduce.launch import forkserver_context, node_start_for

    ctx = forkserver_context()
    seen = []
    for restore in (None, mp.get_start_method()):
        q = ctx.Queue()
        p = ctx.Process(target=_start_method_seen, args=(q, restore))
        p.start()
        seen.append(q.get(timeout=120))
        p.join()
    assert seen == ["forkserver", mp.get_start_method()] and mp.get_start_method() != "forkserver"
    from alp.reproduce.graph import Node

    def node(kind, threads=None):
        return Node(f"{kind}/x/s0", kind, "0123", (), f"{kind}/x-0123", {} if threads is None else {"threads": threads})

    assert [node_start_for(node("pretrain", t), "auto") for t in (2, 0, 1)] == ["fresh", "fresh", "forkserver"]
    assert {node_start_for(node(k), "auto") for k in ("finetune", "evaluate", "eval", "policy")} == {"forkserver"}
    assert node_start_for(node("pretrain", 2), "forkserver") == "forkserver"
    assert node_start_for(node("finetune"), "fresh") == "fresh"
    for scale, threads in (("cpu", 2), ("smoke", 1)):  # what the scales resolve to
        plan = Planner(scale, 1, tmp_path).plan(["T4"], methods={"rnd_alp"})
        assert plan.nodes["pretrain/rnd_alp/s0"].spec["threads"] == threads


def test_fresh_node_processes_compute_what_forked_ones_do(tmp_path):
    """Nodes forked from the preloaded server (``--node-start forkserver``, every node) and nodes
    started as fresh interpreters (``--node-start fresh``) give the same report and bit-identical
    weights."""
    runs = {}
    for mode in ("forkserver", "fresh"):
        cache = tmp_path / f"cache-{mode}"
        _alp(*ONE_ROW, "--node-start", mode, "--cache", str(cache), "--results", str(tmp_path / mode), *SMALL)
        run = _last_run(cache)
        assert run["node_start"] == mode and len(run["executed"]) == 7 and not run["failed"]
        runs[mode] = cache
    assert _numbers(tmp_path / "fresh" / "report.md") == _numbers(tmp_path / "forkserver" / "report.md")
    import torch
    (fresh,) = runs["fresh"].glob("pretrain/*/run/repr.pt")
    forked = runs["forkserver"] / fresh.relative_to(runs["fresh"])
    a, b = (torch.load(p, weights_only=False)["state_dict"] for p in (fresh, forked))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert "$ alp pretrain" in (fresh.parent.parent / "log.txt").read_text()
    assert "$ alp pretrain" in (forked.parent.parent / "log.txt").read_text()


def test_ray_launcher_runs_the_changed_nodes_on_a_local_cluster(grid, tmp_path):
    pytest.importorskip("ray", reason="optional: pip install -e '.[ray]'")
    cache, _, _, _ = grid
    r = _alp(*ONE_ROW, "--cache", str(cache), "--results", str(tmp_path / "results"), "--launcher", "ray",
             *SMALL[:1], "collect_eval.images_per_scene.test=3", *SMALL[2:])  # argparse takes overrides as one group
    run = _last_run(cache)
    assert run["launcher"] == "ray" and not run["failed"], r.stdout
    # A bigger Test Split redoes its eval set and the evaluation on it, nothing else.
    assert set(run["executed"]) == {"eval/test", "evaluate/detect/rnd_alp@rnd_alp/s0/test"}
    res = json.loads(next((tmp_path / "results" / "nodes").glob("evaluate__detect*test.json")).read_text())
    assert res["summary"]["n_images"] == 3 * 5  # 3 images on each of the 5 test scenes


def test_local_launcher_finishes_seed_by_seed(tmp_path, monkeypatch):
    """With fewer processes than ready nodes, seed 0's fine-tunes start before seed 1's
    pretraining, so a run cut short leaves whole seeds. (Nodes here record their start and
    return at once: a unit test of the scheduling order only; the grid tests run real nodes.)"""
    from alp.reproduce import launch
    from alp.reproduce.graph import Node, Plan

    def node(name, *deps):
        return Node(name, name.split("/")[0], name, tuple(deps), name)

    nodes = [node("eval/train"), node("pretrain/a/s0"), node("pretrain/b/s0"), node("pretrain/a/s1"),
             node("pretrain/b/s1"), node("finetune/a/s0", "pretrain/a/s0", "eval/train"),
             node("finetune/b/s0", "pretrain/b/s0"), node("finetune/a/s1", "pretrain/a/s1"),
             node("finetune/b/s1", "pretrain/b/s1")]
    plan = Plan("smoke", 2, [], {n.name: n for n in nodes}, {}, {})
    started = []
    monkeypatch.setattr(launch, "run_node_process", lambda cache, d, *a: (started.append(d), (True, "", 0.0))[1])
    done = {n.name: False for n in nodes}
    done["pretrain/b/s0"] = True  # served from the cache: its fine-tune is ready at once
    summary = launch.RunSummary()
    launch._run_local(plan, tmp_path, 1, done, summary, log=lambda *a: None)
    assert started == ["eval/train", "pretrain/a/s0", "finetune/a/s0", "finetune/b/s0", "pretrain/a/s1",
                       "pretrain/b/s1", "finetune/a/s1", "finetune/b/s1"]
    assert launch.node_seed("evaluate/detect/rnd_alp@rnd/s12/test") == 12 and launch.node_seed("eval/test") == -1


def test_local_launcher_gives_a_two_thread_pretraining_two_of_the_jobs_cores(tmp_path, monkeypatch):
    """``--jobs 2``: a pretraining whose update runs on 2 threads runs alone, and two 1-core
    fine-tunes run together (a barrier that both must reach, so a launcher that ran them one after
    the other fails it). The next node waits for its cores rather than a later one jumping ahead.
    (Nodes here only record themselves: a unit test of the scheduling; the grid tests run real nodes.)"""
    import threading

    from alp.reproduce import launch
    from alp.reproduce.graph import Node, Plan

    def node(name, *deps, threads=None):
        return Node(name, name.split("/")[0], name, tuple(deps), name, {} if threads is None else {"threads": threads})

    nodes = [node("pretrain/a/s0", threads=2), node("pretrain/b/s0", threads=2),
             node("finetune/a/s0", "pretrain/a/s0"), node("finetune/b/s0", "pretrain/b/s0"), node("finetune/c/s0")]
    plan = Plan("cpu", 1, [], {n.name: n for n in nodes}, {}, {})
    lock, running, alone, started = threading.Lock(), set(), {}, []
    together = threading.Barrier(2, timeout=30)

    def run(cache, d, *a):
        with lock:
            alone[d] = not running
            running.add(d)
            started.append(d)
        if d in ("finetune/b/s0", "finetune/c/s0"):
            together.wait()  # raises BrokenBarrierError unless both run at once
        with lock:
            running.discard(d)
        return True, "", 0.0

    monkeypatch.setattr(launch, "run_node_process", run)
    summary = launch.RunSummary()
    launch._run_local(plan, tmp_path, 2, {n.name: False for n in nodes}, summary, log=lambda *a: None)
    assert sorted(summary.executed) == sorted(n.name for n in nodes) and not summary.failed
    assert alone["pretrain/a/s0"] and alone["pretrain/b/s0"]
    # finetune/c (ready from the start) did not jump ahead of pretrain/b, which waited for 2 cores
    assert started[:3] == ["pretrain/a/s0", "pretrain/b/s0", "finetune/a/s0"]
    assert launch.node_cores(nodes[0], 1) == 1 and launch.node_cores(node("pretrain/x/s0", threads=0), 4) == 4


def test_run_seeds_keeps_those_seeds_and_the_shared_nodes_they_need(tmp_path):
    """``--run-seeds 1``: seed 1's nodes and the evaluation sets, nothing of seed 0; the plan (and so
    the report) still covers both seeds."""
    from alp.reproduce.launch import restrict_to_seeds

    p = Planner("smoke", 2, tmp_path).plan(["T3"], {"scratch", "rnd_alp"})
    sub = restrict_to_seeds(p, {1})
    assert set(sub.nodes) == {"eval/train", "eval/test"} | {n for n in p.nodes if "/s1" in n}
    assert sub.seeds == 2 and sub.rows == p.rows
    assert all(set(sub.nodes[n].deps) <= set(sub.nodes) for n in sub.nodes)
    with pytest.raises(UserError, match=r"--run-seeds 2: outside the plan's seeds; valid: 0 to 1"):
        restrict_to_seeds(p, {2})


def test_keep_published_leaves_out_published_nodes_unless_an_unpublished_node_reads_them(tmp_path, capsys,
                                                                                         monkeypatch):
    """A seed cut short in one session goes on in another whose cache is gone: with every node of
    the plan published but one evaluation, only that evaluation and the nodes whose files it reads
    (its fine-tune, that fine-tune's pretraining, the evaluation set) run again. A node published
    under another key is not left out. A rerun is recorded in the kept node, and a rerun whose
    summary differs from the published one is said on stderr."""
    from alp.reproduce.launch import drop_published
    from alp.reproduce.node import write_json
    from alp.reproduce.report import flat, sync_node

    p = Planner("smoke", 1, tmp_path / "cache").plan(["T3"], {"scratch", "rnd_alp"})
    results = tmp_path / "results"
    (results / "nodes").mkdir(parents=True)
    target = next(n for n in p.nodes if n.startswith("evaluate/detect/rnd_alp@rnd_alp/") and n.endswith("/test"))
    for name, n in p.nodes.items():
        if name != target:
            write_json({"key": n.key, "name": name, "summary": {"x": 1}, "finished": "t0"},
                       results / "nodes" / f"{flat(name)}.json")
    sub, dropped = drop_published(p, results)
    need, stack = set(), [target]
    while stack:
        need.add(name := stack.pop())
        stack.extend(p.nodes[name].deps)
    assert set(sub.nodes) == need and set(dropped) == set(p.nodes) - need
    assert {"pretrain/rnd_alp/s0", "eval/test"} <= need and "eval/train" not in need
    assert all(set(sub.nodes[n].deps) <= set(sub.nodes) for n in sub.nodes) and sub.rows == p.rows

    stale = "pretrain/rnd_alp/s0"  # published under an older key: its dependants are not enough to keep it out
    write_json({"key": p.nodes[target].key}, results / "nodes" / f"{flat(target)}.json")
    write_json({"key": "0" * 16}, results / "nodes" / f"{flat(stale)}.json")
    sub, _ = drop_published(p, results)
    assert set(sub.nodes) == {stale}

    node = p.nodes["eval/test"]  # the cache's rerun of a kept node: recorded once, a differing summary said
    import alp.reproduce.node as N

    rerun = {"key": node.key, "summary": {"x": 2}, "finished": "t1", "machine": {}}
    monkeypatch.setattr(N, "read_result", lambda d, key: dict(rerun) if key == node.key else None)
    for _ in range(2):
        assert sync_node("eval/test", {"key": node.key, "dir": node.dir}, tmp_path / "cache", results, True)
    pub = json.loads((results / "nodes" / "eval__test.json").read_text())
    assert pub["summary"] == {"x": 1} and pub["reruns"] == [{"finished": "t1", "machine": {}, "same_summary": False,
                                                          "summary": {"x": 2}}]
    err = capsys.readouterr().err
    assert err.count("eval/test reran under its published key") == 1 and "bf16" not in err

    # a rerun on a host without native bf16 of a node published from one with it: the cause is named
    rerun.update(finished="t2", machine={"bf16": []})
    write_json({**pub, "machine": {"bf16": ["avx512_bf16"]}}, results / "nodes" / "eval__test.json")
    assert sync_node("eval/test", {"key": node.key, "dir": node.dir}, tmp_path / "cache", results, True)
    assert "native bf16 flags: avx512_bf16; this one's: none" in capsys.readouterr().err

    rerun.update(finished="t3", summary={"x": 1})  # a rerun that matched: no copy of the summary, no warning
    assert sync_node("eval/test", {"key": node.key, "dir": node.dir}, tmp_path / "cache", results, True)
    last = json.loads((results / "nodes" / "eval__test.json").read_text())["reruns"][-1]
    assert last == {"finished": "t3", "machine": {"bf16": []}, "same_summary": True}
    assert "reran under" not in capsys.readouterr().err
    from alp.models.precision import cpu_bf16_flags
    assert N.machine()["bf16"] == cpu_bf16_flags()  # what each node's record now says of its host


def test_keep_published_keeps_the_published_rows_a_smaller_run_does_not_hold(tmp_path):
    """Going on with one row (`--only T1 P --methods rnd --keep-published`) must not drop the published
    T3 rows from the report: the published plan's tables, rows, probes, methods and nodes stay, in
    their order, and the new run's entries replace their own. Another seed count is not merged."""
    from alp.reproduce.graph import plan_to_json
    from alp.reproduce.node import write_json
    from alp.reproduce.report import merge_plans

    planner = Planner("smoke", 2, tmp_path / "cache")
    full = plan_to_json(planner.plan(["T1", "T3", "P"], {"rnd", "rnd_alp", "scratch"}))
    part = plan_to_json(planner.plan(["T1", "P"], {"rnd"}))
    assert [r["label"] for r in part["rows"]["T1"]] == ["RND"] and "T3" not in part["tables"]
    results = tmp_path / "results"
    results.mkdir()
    assert merge_plans(results, part) == part  # nothing published yet
    write_json(full, results / "plan.json")
    merged = merge_plans(results, part)
    assert merged["tables"] == full["tables"] == ["T1", "T3", "P"]
    assert {t: [r["label"] for r in rs] for t, rs in merged["rows"].items()} == \
        {t: [r["label"] for r in rs] for t, rs in full["rows"].items()}
    assert [p["label"] for p in merged["probes"]] == [p["label"] for p in full["probes"]]
    assert set(merged["nodes"]) == set(full["nodes"]) and set(merged["methods"]) == set(full["methods"])
    assert merged == full  # the same planner: every entry the run holds equals the published one
    moved = json.loads(json.dumps(part))  # the new run's own entries win over the published ones
    moved["rows"]["T1"][0]["status"] = "new"
    moved["nodes"]["pretrain/rnd/s0"]["key"] = "f" * 16
    merged = merge_plans(results, moved)
    assert merged["rows"]["T1"][0] == moved["rows"]["T1"][0] and merged["rows"]["T1"][1] == full["rows"]["T1"][1]
    assert merged["nodes"]["pretrain/rnd/s0"]["key"] == "f" * 16
    other = plan_to_json(Planner("smoke", 3, tmp_path / "cache").plan(["T1", "P"], {"rnd"}))
    assert merge_plans(results, other) == other


def test_paired_differences_known_answer():
    from alp.reproduce.report import paired

    r = paired({0: 3.0, 1: 5.0, 2: 4.0}, {0: 1.0, 1: 4.0, 3: 9.0}, sign=1)  # seeds 0 and 1 pair; 2 and 3 do not
    assert r["seeds"] == [0, 1] and r["diffs"] == [2.0, 1.0]
    assert r["mean"] == 1.5 and abs(r["std"] - 0.5 ** 0.5) < 1e-12
    assert paired({0: 3.0}, {0: 1.0}, sign=-1)["diffs"] == [-2.0] and paired({0: 1.0}, {1: 1.0}, 1) is None


def test_report_breaks_a_detection_comparison_down_by_category(tmp_path):
    """The per-category section from made-up node results (a unit test of the report's arithmetic):
    each category's AP50 means, its difference paired by seed with its std, and the evaluation
    sets' instance counts; a seed that only one row finished is left out of both means."""
    from alp.reproduce.graph import plan_to_json
    from alp.reproduce.node import write_json
    from alp.reproduce.report import build_report, flat

    plan = Planner("smoke", 3, tmp_path / "cache").plan(["T3"], {"scratch", "rnd_alp"})
    results = tmp_path / "results"
    (results / "nodes").mkdir(parents=True)
    write_json(plan_to_json(plan), results / "plan.json")

    def put(name: str, summary: dict) -> None:
        write_json({"name": name, "kind": name.split("/")[0], "key": plan.nodes[name].key, "summary": summary,
                    "seconds": 1.0, "cpu_seconds": 1.0, "finished": "now", "machine": {"host": "h", "cores": 2}},
                   results / "nodes" / f"{flat(name)}.json")

    for split, n in (("train", 7), ("test", 9)):
        put(f"eval/{split}", {"images": 10, "objects_per_category": {"imp": n}})
    imp = {("rnd_alp", 0): 50.0, ("rnd_alp", 1): 40.0, ("rnd_alp", 2): 99.0, ("scratch", 0): 30.0,
           ("scratch", 1): 36.0}  # scratch's seed 2 did not finish
    for (rep, seed), ap in imp.items():
        for split in ("train", "test"):
            put(f"evaluate/detect/{rep}@rnd_alp/s{seed}/{split}",
                {"metrics": {"box_ap50": ap, "mask_ap50": ap, "box_ap50_per_category": {"imp": ap}}})
    text = build_report(results)[0].read_text()
    assert "## Per category: where each comparison's detection difference comes from" in text
    assert "**T3: RND-ALP against From Scratch**" in text
    row = next(ln for ln in text.splitlines() if ln.startswith("| imp |"))
    # means over seeds 0 and 1: 45.0 and 33.0; differences 20 and 4: +12.0 ± 11.3 (std of [20, 4])
    assert row == "| imp | 7 | 45.0 | 33.0 | +12.0 ± 11.3 (2 seeds) | 9 | 45.0 | 33.0 | +12.0 ± 11.3 (2 seeds) |"


def test_cost_per_seed_divides_by_the_seeds_that_ran(tmp_path):
    """With part of seed 0 alone finished in a 3-seed plan, the report prices seed 0 by its own
    nodes, says how many of them have finished, and keeps the shared evaluation sets apart; it
    neither divides by the plan's seeds (the cpu-long report of 2026-12-21 said 172 min for a seed
    of 515 CPU-minutes) nor calls a half-run seed a seed's cost."""
    from alp.reproduce.graph import plan_to_json
    from alp.reproduce.node import write_json
    from alp.reproduce.report import build_report, flat

    plan = Planner("smoke", 3, tmp_path / "cache").plan(["T3"], {"scratch", "rnd_alp"})
    results = tmp_path / "results"
    (results / "nodes").mkdir(parents=True)
    write_json(plan_to_json(plan), results / "plan.json")
    ap = {"metrics": {"box_ap50": 30.0, "mask_ap50": 30.0, "box_ap50_per_category": {"imp": 30.0}}}
    for name, cpu in (("eval/train", 600.0), ("evaluate/detect/rnd_alp@rnd_alp/s0/test", 1800.0),
                      ("evaluate/detect/scratch@rnd_alp/s0/test", 1200.0)):
        summary = ap if name.startswith("evaluate") else {"images": 10, "objects_per_category": {"imp": 3}}
        rec = {"name": name, "kind": name.split("/")[0], "key": plan.nodes[name].key, "summary": summary,
               "seconds": cpu, "cpu_seconds": cpu, "finished": "now", "machine": {"host": "h", "cores": 2}}
        if name.startswith("evaluate/detect/scratch"):  # cut short once: its last attempt cost half of it
            rec.update(seconds=cpu / 2, cpu_seconds=cpu / 2, attempts=2, seconds_all_attempts=cpu,
                       cpu_seconds_all_attempts=cpu, earlier_attempts=[{"seconds": cpu / 2, "cpu_seconds": cpu / 2}])
        write_json(rec, results / "nodes" / f"{flat(name)}.json")
    text = build_report(results)[0].read_text()
    n0 = sum("/s0/" in n or n.endswith("/s0") for n in plan.nodes)
    assert (f"CPU time by seed, all attempts counted: seed 0 50 min (2 of {n0} of its nodes so far). The nodes the "
            "seeds share (the evaluation sets): 10 min. No seed has finished all of its nodes yet.") in text
    assert "| evaluate/detect/scratch@rnd_alp/s0/test | 1200.0 | 2 | now | h |" in text
    assert "| eval/train | 600.0 | — | now | h |" in text
    # every other node of seed 0 finishes, at 60 CPU-s each: now seed 0 is a finished seed's cost
    for name in plan.nodes:
        if ("/s0/" in name or name.endswith("/s0")) and not (results / "nodes" / f"{flat(name)}.json").exists():
            summary = ap if name.startswith("evaluate") else \
                {"coverage_mean": 0.1, "coverage_sem": 0.0, "episodes": 1} if name.startswith("policy") else {}
            write_json({"name": name, "kind": name.split("/")[0], "key": plan.nodes[name].key, "summary": summary,
                        "seconds": 60.0, "cpu_seconds": 60.0, "finished": "now", "machine": {"host": "h", "cores": 2}},
                       results / "nodes" / f"{flat(name)}.json")
    text = build_report(results)[0].read_text()
    total = (3000 + 60 * (n0 - 2)) / 60
    assert (f"seed 0 {total:.0f} min ({n0} of {n0} of its nodes). The nodes the seeds share (the evaluation sets): "
            f"10 min. A finished seed costs {total:.0f} min (mean over 1), i.e. at least {total / 2:.0f} min") in text


def test_the_report_names_the_nodes_that_read_a_rerun_with_another_summary(tmp_path):
    """A published pretraining rerun by a later cache to another summary (cpu-long's pretrain/rnd/s1,
    fp32 then bf16): the report lists it with both hosts, and names the readers that started after
    the rerun (they read its files), not those that started before it; a matching rerun is not listed."""
    from alp.reproduce.graph import plan_to_json
    from alp.reproduce.node import write_json
    from alp.reproduce.report import build_report, flat

    plan = Planner("smoke", 1, tmp_path / "cache").plan(["T3"], {"scratch", "rnd_alp"})
    results = tmp_path / "results"
    (results / "nodes").mkdir(parents=True)
    write_json(plan_to_json(plan), results / "plan.json")
    pre = "pretrain/rnd_alp/s0"
    readers = sorted(n for n, node in plan.nodes.items() if pre in node.deps)
    assert len(readers) >= 2
    early, late = readers[0], readers[1]

    def record(name, started, **extra):
        write_json({"name": name, "kind": name.split("/")[0], "key": plan.nodes[name].key, "summary": {},
                    "seconds": 1.0, "started": started, "finished": started, "machine": {"host": "h", "cores": 2},
                    **extra}, results / "nodes" / f"{flat(name)}.json")

    fp32, bf16 = {"host": "a", "cpu": "EPYC", "bf16": []}, {"host": "b", "cpu": "EPYC", "bf16": ["avx512_bf16"]}
    record(pre, "2026-01-01T00:00:00", machine=fp32, reruns=[
        {"finished": "2026-01-02T00:00:00", "machine": fp32, "same_summary": True},
        {"finished": "2026-01-03T00:00:00", "machine": bf16, "same_summary": False, "summary": {"x": 2}}])
    record(early, "2026-01-02T12:00:00")
    record(late, "2026-01-03T01:00:00")
    text = build_report(results)[0].read_text()
    lines = [x for x in text.splitlines() if x.startswith(f"- {pre}:")]
    assert lines == [f"- {pre}: published from a (EPYC, no native bf16 (speed.bf16 runs fp32)), finished "
                     "2026-01-01T00:00:00; rerun on b (EPYC, native bf16: avx512_bf16), finished 2026-01-03T00:00:00, "
                     f"with another summary. Read the rerun: {late}."]
    # without the differing rerun there is nothing to say
    record(pre, "2026-01-01T00:00:00", machine=fp32, reruns=[
        {"finished": "2026-01-02T00:00:00", "machine": fp32, "same_summary": True}])
    assert "Reruns with another result" not in build_report(results)[0].read_text()


def test_a_comparison_pairs_the_seeds_both_rows_finished(tmp_path):
    """While seeds land one by one, scratch has seeds 0 and 1 and RND-ALP seed 0 only: the
    comparison is seed 0's paired difference (+10.0), not RND-ALP's mean against scratch's (+20.0),
    and says which seed it is. The table's cells still show each row's own mean, and the bootstrap
    interval (seed 0's) says whose it is where it stands beside a mean over seeds."""
    from alp.reproduce.graph import plan_to_json
    from alp.reproduce.node import write_json
    from alp.reproduce.report import build_report, flat

    plan = Planner("smoke", 2, tmp_path / "cache").plan(["T3"], {"scratch", "rnd_alp"})
    results = tmp_path / "results"
    (results / "nodes").mkdir(parents=True)
    write_json(plan_to_json(plan), results / "plan.json")
    for name, ap in (("evaluate/detect/rnd_alp@rnd_alp/s0/train", 40.0), ("evaluate/detect/scratch@rnd_alp/s0/train", 30.0),
                     ("evaluate/detect/scratch@rnd_alp/s1/train", 10.0)):
        summary = {"metrics": {"box_ap50": ap, "mask_ap50": ap, "box_ap50_per_category": {"imp": ap},
                               "bootstrap": {"box_ap50": [ap - 2, ap + 2], "mask_ap50": [ap - 3, ap + 3]}}}
        write_json({"name": name, "kind": "evaluate", "key": plan.nodes[name].key, "summary": summary,
                    "seconds": 1.0, "cpu_seconds": 1.0, "finished": "now", "machine": {"host": "h", "cores": 2}},
                   results / "nodes" / f"{flat(name)}.json")
    text = build_report(results)[0].read_text()
    line = next(ln for ln in text.splitlines() if ln.startswith("  - RND-ALP vs From Scratch"))
    assert "train ObjDet +10.0 (seed 0 only, the one both rows finished) (paper +1.0)" in line
    assert "| From Scratch | 20.0 ± 14.1 seed 0 [28.0, 32.0] | 86.99 |" in text
    assert "| RND-ALP | 40.0 (1/2) [38.0, 42.0] | 87.95 |" in text


def test_machines_line_tells_hosts_apart_by_their_bf16_flags(tmp_path):
    """Two 2-core "AMD EPYC" hosts of one name, one with avx512_bf16 and one without, ran a seed's
    nodes to different numbers (speed.bf16); the report's "Machines" line lists them apart, with
    their node counts, and says so of records from before the flags were kept."""
    from alp.reproduce.graph import plan_to_json
    from alp.reproduce.node import write_json
    from alp.reproduce.report import build_report, flat

    plan = Planner("smoke", 1, tmp_path / "cache").plan(["T3"], {"scratch", "rnd_alp"})
    results = tmp_path / "results"
    (results / "nodes").mkdir(parents=True)
    write_json(plan_to_json(plan), results / "plan.json")
    ap = {"metrics": {"box_ap50": 30.0, "mask_ap50": 30.0, "box_ap50_per_category": {"imp": 30.0}}}
    epyc = {"host": "vm", "cpu": "AMD EPYC", "cores": 2, "gpu": None}
    for name, bf16 in (("eval/train", ["avx512_bf16"]), ("eval/test", ["avx512_bf16"]),
                       ("evaluate/detect/rnd_alp@rnd_alp/s0/test", []),
                       ("evaluate/detect/scratch@rnd_alp/s0/test", None)):
        summary = ap if name.startswith("evaluate") else {"images": 10, "objects_per_category": {"imp": 3}}
        mc = dict(epyc) if bf16 is None else {**epyc, "bf16": bf16}
        write_json({"name": name, "kind": name.split("/")[0], "key": plan.nodes[name].key, "summary": summary,
                    "seconds": 60.0, "cpu_seconds": 60.0, "finished": "now", "machine": mc},
                   results / "nodes" / f"{flat(name)}.json")
    line = next(ln for ln in build_report(results)[0].read_text().splitlines() if ln.startswith("Machines:"))
    assert line == ("Machines: vm (AMD EPYC, 2 cores, native bf16: avx512_bf16): 2 node(s); "
                    "vm (AMD EPYC, 2 cores, no native bf16 (speed.bf16 runs fp32)): 1 node(s); "
                    "vm (AMD EPYC, 2 cores, bf16 flags not recorded): 1 node(s)")


def test_report_of_the_published_cpu_seeds_pairs_each_comparison_and_draws_it(tmp_path):
    """--report-only on a copy of the committed docs/results-cpu (3 seeds): every comparison line
    gives its paired difference over 3 seeds, and each table with comparisons has its figure."""
    import shutil

    src = Path(__file__).resolve().parents[1] / "docs" / "results-cpu"
    res = tmp_path / "results"
    shutil.copytree(src, res)
    from alp.reproduce.report import build_report

    md, _ = build_report(res)
    text = md.read_text()
    assert text.count("paired over 3 seeds") >= 12  # T1 alone has 2 comparisons x 6 columns
    for tid in ("T1", "T3", "T4"):
        assert f"(figures/compare-{tid}.png)" in text and (res / "figures" / f"compare-{tid}.png").stat().st_size > 0
    assert "answers the paper's question" in text.splitlines()[2] and "docs/calibration.md" in text.splitlines()[2]


def test_smoke_report_says_what_the_scale_is_for_and_its_check_has_learned(tmp_path):
    """The main job's report (issue 29): its first lines say the smoke scale is a pipeline check,
    and the CHECK table's detector (300 steps on one run's smoke images, scored on them) is well
    above 0. Measured: fit box AP50 31.5, mask 23.4 (2026-12-20); the smoke data hold an object in
    every image by construction, and the fine-tune is seeded."""
    r = _alp("--scale", "smoke", "--only", "CHECK", "--cache", str(tmp_path / "cache"), "--results",
             str(tmp_path / "results"))
    assert "pipeline check" in r.stdout.splitlines()[-1]  # the command's last line says it too
    lines = (tmp_path / "results" / "report.md").read_text().splitlines()
    assert lines[2].startswith("**The smoke scale is a pipeline check, not a result.**")
    row = next(ln for ln in lines if ln.startswith("| From Scratch |"))
    box, mask = (float(c.split()[0]) for c in row.split("|")[2:4])  # "31.5 [24.1, 46.5]": mean [95 % interval]
    assert box > 10 and mask > 5, row
