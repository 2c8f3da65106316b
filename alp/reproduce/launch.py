"""Run a plan's nodes: each in its own process, in dependency order, ``jobs`` at a time.

Two launchers, both existing libraries rather than a scheduler of our own:

- ``local``: the standard library's ``graphlib.TopologicalSorter`` hands out the nodes whose
  inputs are done; a ``concurrent.futures`` thread pool starts each as a process and waits for
  it. A node's process is forked from a server that imported torch, torchvision and alp's
  commands once (the standard library's ``forkserver`` start method, ``PRELOAD`` below): a fresh
  interpreter spends ~3-5 CPU-s importing them, as much as a smoke-scale node's own work
  (docs/benchmarks.md). Under the default ``"auto"``, pretraining nodes whose update runs on more
  than one torch thread (the cpu scale's 2) are the exception: they start as ``python -P -m
  alp.reproduce.node``, a precaution: in two of three side-by-side runs such learners used
  1.16-1.25x the CPU forked when two runs shared the cores (in the third, the same; with one thread,
  no difference), and a run that long spends < 1 % of itself on imports.
  ``"forkserver"`` forks every node, ``"fresh"`` starts every node anew.
- ``ray``: one Ray task per node, given its inputs' task refs, so Ray's own scheduler orders
  them and spreads them over the machines of a Ray cluster (``ray start --head`` on one,
  ``ray start --address ...`` on the others, ``RAY_ADDRESS`` set; a local one is started when
  none is). Optional: ``pip install 'alp[ray]'``.

A node that fails does not stop the others; the nodes below it are skipped.
"""
from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import graphlib
import json
import multiprocessing as mp
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from alp.errors import UserError
from alp.reproduce.graph import Plan
from alp.reproduce.node import (SERVED, adopt_outputs, node_seed, read_result, run_forked, served_result,
                                write_json)

LAUNCHERS = ("local", "ray")
NODE_STARTS = ("auto", "forkserver", "fresh")
FRESH_KINDS = ("pretrain",)  # node kinds that "auto" starts fresh when multi-threaded (module docstring)
# What the fork server imports before it forks any node. Importing runs no torch kernel, so no
# OpenMP or MKL thread pool exists yet to be broken by fork(); CUDA is not initialised either.
PRELOAD = ("alp.reproduce.node", "torch", "torchvision", "alp.cli", "alp.cli.downstream", "alp.cli.pretrain",
           "alp.downstream.api", "alp.downstream.detection", "alp.downstream.depth", "alp.rl.trainer",
           "alp.rl.evaluate", "alp.rl.run_files", "alp.data.collect_eval", "torch.utils.tensorboard", "matplotlib")
_forkserver_lock = threading.Lock()
# run_node_process's message for a node that another process finished while this one waited for it.
SERVED_MSG = "finished meanwhile by another process"


@dataclass
class RunSummary:
    executed: list[str] = field(default_factory=list)
    cached: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)
    seconds: float = 0.0
    on_done: object = None  # called with a node's name as it finishes

    def to_json(self) -> dict:
        return {"executed": self.executed, "cached": self.cached, "failed": self.failed, "skipped": self.skipped,
                "seconds": round(self.seconds, 1)}


def forkserver_context() -> mp.context.BaseContext | None:
    """multiprocessing's forkserver context with ``PRELOAD`` imported in its server (started on
    the first call); None where the platform has no forkserver (Windows)."""
    if "forkserver" not in mp.get_all_start_methods():
        return None
    from multiprocessing import forkserver

    ctx = mp.get_context("forkserver")
    with _forkserver_lock:
        ctx.set_forkserver_preload(list(PRELOAD))
        # The server is `python -c ...`, whose sys.path would start with the working directory: an
        # `alp` folder there (another checkout) would shadow the one this launcher runs.
        # PYTHONSAFEPATH=1 is `python -P` for it; run_forked checks that the modules match.
        old = os.environ.get("PYTHONSAFEPATH")
        os.environ["PYTHONSAFEPATH"] = "1"
        try:
            forkserver.ensure_running()
        finally:
            if old is None:
                del os.environ["PYTHONSAFEPATH"]
            else:
                os.environ["PYTHONSAFEPATH"] = old
    return ctx


def node_start_for(node, node_start: str) -> str:
    """How ``node`` (a ``graph.Node``) starts under ``node_start``: "forkserver" or "fresh"."""
    if node_start == "auto":
        multi = node.spec.get("threads", 1) != 1  # 0: torch's default, all cores
        return "fresh" if node.kind in FRESH_KINDS and multi else "forkserver"
    return node_start


def run_node_process(cache: str, node_dir: str, start: str = "fresh") -> tuple[bool, str, float]:
    """Run one node in a process of its own; (ok, last lines of its log, seconds). ``start``:
    ``"forkserver"`` forks it from the preloaded server, ``"fresh"`` starts a new interpreter.
    Either way the node stops when this process dies (see ``alp.reproduce.node``), so a killed
    run leaves no node running."""
    t0 = time.time()
    d = Path(cache) / node_dir
    ctx = forkserver_context() if start == "forkserver" else None
    with open(d / "log.txt", "a") as log:
        log.write(f"\n==== {time.strftime('%Y-%m-%d %H:%M:%S')} pid {os.getpid()}\n")
        log.flush()
        if ctx is not None:
            import alp

            proc = ctx.Process(target=run_forked, args=(cache, node_dir, alp.__file__, os.getpid(),
                                                        mp.get_start_method()), name=node_dir)
            proc.start()
            proc.join()
            rc = proc.exitcode
        else:
            env = {**os.environ, "ALP_REPRODUCE_PARENT": str(os.getpid()), "PYTHONUNBUFFERED": "1"}
            # a session of its own: a terminal's Ctrl-C goes to the launcher alone, whose end stops the node
            rc = subprocess.call([sys.executable, "-P", "-m", "alp.reproduce.node", cache, node_dir], stdout=log,
                                 stderr=subprocess.STDOUT, env=env, start_new_session=True)
    if rc == 0:
        return True, "", time.time() - t0
    if rc == SERVED:
        return True, SERVED_MSG, time.time() - t0
    try:
        tail = [ln for ln in (d / "log.txt").read_text(errors="replace").splitlines() if ln.strip()][-3:]
    except OSError as e:  # the node's folder was removed while it ran
        tail = [f"its log cannot be read ({e.strerror}: {d / 'log.txt'})"]
    return False, f"exit {rc}: " + " | ".join(tail), time.time() - t0


def check_cache(plan: Plan, cache: Path) -> tuple[dict[str, bool], dict[str, str]]:
    """(which nodes the cache serves, why each finished node that it does not serve fails its
    check: a file that does not read back, see ``node.check_outputs``). Writes nothing."""
    done, damaged = {}, {}
    for name, n in plan.nodes.items():
        d = cache / n.dir
        res, bad = served_result(d, n.key) if d.is_dir() else (None, None)
        done[name] = res is not None
        if bad:
            damaged[name] = f"its {bad[0]} {bad[1]}"
    return done, damaged


def finished(plan: Plan, cache: Path) -> dict[str, bool]:
    """Which nodes the cache serves (finished, and their files read back); writes nothing (``--dry-run``)."""
    return check_cache(plan, cache)[0]


def write_node_json(cache: Path, node) -> None:
    """Make the node's folder and its node.json (again, if it was removed or damaged)."""
    d = cache / node.dir
    d.mkdir(parents=True, exist_ok=True)
    try:
        same = json.loads((d / "node.json").read_text()) == node.to_json()
    except (OSError, ValueError):
        same = False
    if not same:
        write_json(node.to_json(), d / "node.json")


def _prepare(plan: Plan, cache: Path) -> dict[str, bool]:
    """Write each node's node.json; return which nodes are done already (and their files read back)."""
    for n in plan.nodes.values():
        write_node_json(cache, n)
    done, _ = check_cache(plan, cache)
    for name, ok in done.items():
        if ok:  # one finished before outputs.json existed: record it, now that it read back
            adopt_outputs(cache / plan.nodes[name].dir, plan.nodes[name].key)
    return done


def run_plan(plan: Plan, cache: Path, jobs: int = 1, launcher: str = "local", log=print,
             on_done=None, node_start: str = "auto") -> RunSummary:
    """Run the plan's unfinished nodes; ``on_done(name)`` is called as each one finishes.
    ``node_start`` (local launcher): how a node's process starts, see ``NODE_STARTS``."""
    if launcher not in LAUNCHERS:
        raise UserError(f"--launcher {launcher!r}; valid: {', '.join(LAUNCHERS)}")
    if node_start not in NODE_STARTS:
        raise UserError(f"--node-start {node_start!r}; valid: {', '.join(NODE_STARTS)}")
    if jobs < 1:
        raise UserError(f"--jobs {jobs}; valid: 1 or more")
    t0 = time.time()
    cache = Path(cache)
    done = _prepare(plan, cache)
    summary = RunSummary(cached=[n for n, ok in done.items() if ok])
    todo = [n for n, ok in done.items() if not ok]
    log(f"alp reproduce: {len(plan.nodes)} nodes, {len(summary.cached)} from the cache, {len(todo)} to run "
        f"({launcher}, jobs {jobs})")
    if todo:
        summary.on_done = on_done
        if launcher == "ray":
            _run_ray(plan, cache, jobs, done, summary, log)
        else:
            _run_local(plan, cache, jobs, done, summary, log, node_start)
    summary.seconds = time.time() - t0
    return summary


def _notes(cache: Path, node) -> list[str]:
    """What the node's run said about itself (``result["notes"]``: it started over, and why)."""
    res = read_result(cache / node.dir, node.key) or {}
    return [str(x) for x in res.get("notes", [])]


def _report(name: str, ok: bool, msg: str, summary: RunSummary, log, seconds: float, count: str,
            notes: list[str] = ()) -> None:
    if ok and msg == SERVED_MSG:  # not run by this process: counted as served from the cache
        summary.cached.append(name)
        log(f"  [{count}] {name}: {SERVED_MSG}")
        if summary.on_done is not None:
            summary.on_done(name)
    elif ok:
        summary.executed.append(name)
        log(f"  [{count}] done {name} ({seconds:.0f} s)" + "".join(f"; {n}" for n in notes))
        if summary.on_done is not None:
            summary.on_done(name)
    else:
        summary.failed[name] = msg
        log(f"  [{count}] FAILED {name}: {msg}")


def node_cores(node, jobs: int) -> int:
    """How many of ``--jobs``'s cores ``node`` (a ``graph.Node``) takes: the torch threads of its
    update (a pretraining's ``spec["threads"]``: 2 at the cpu scales; 0, torch's default, means
    all), 1 for every other node, and at most ``jobs``."""
    threads = int(node.spec.get("threads", 1))
    return jobs if threads == 0 else max(1, min(threads, jobs))


def restrict_to_seeds(plan: Plan, seeds: set[int]) -> Plan:
    """The part of ``plan`` that ``seeds`` need: their nodes and what those depend on (the shared
    evaluation sets). For finishing one seed of a grid whose other seeds ran elsewhere, or in
    another session whose cache is gone: the results folder keeps those seeds' results."""
    bad = sorted(s for s in seeds if not 0 <= s < plan.seeds)
    if bad:
        raise UserError(f"--run-seeds {','.join(map(str, bad))}: outside the plan's seeds; valid: "
                        f"0 to {plan.seeds - 1} (--seeds {plan.seeds})")
    keep: set[str] = set()
    stack = [n for n in plan.nodes if node_seed(n) in seeds]
    while stack:
        name = stack.pop()
        if name not in keep:
            keep.add(name)
            stack.extend(plan.nodes[name].deps)
    return dataclasses.replace(plan, nodes={n: v for n, v in plan.nodes.items() if n in keep})


def published_key(results: Path, name: str) -> str | None:
    """The key under which ``results/nodes/`` holds node ``name``'s result, or None."""
    from alp.reproduce.report import flat

    try:
        return json.loads((Path(results) / "nodes" / f"{flat(name)}.json").read_text()).get("key")
    except (OSError, ValueError, AttributeError):
        return None  # missing or unreadable: not published


def drop_published(plan: Plan, results: Path) -> tuple[Plan, list[str]]:
    """(the part of ``plan`` left to run, the nodes left out): a node is left out when ``results``
    holds its result under the same key and every node of the plan that reads its files is left
    out too. So a seed cut short by a session's end goes on in a session whose cache is gone,
    node by node: a published pretraining reruns only while a fine-tune of it is not published.

    Nodes are visited dependants first (reverse topological order), so a node's dependants are
    decided before it. A node left in keeps every dependency it has."""
    dependants: dict[str, list[str]] = {n: [] for n in plan.nodes}
    for name, n in plan.nodes.items():
        for d in n.deps:
            if d in dependants:
                dependants[d].append(name)
    order = list(graphlib.TopologicalSorter({n: plan.nodes[n].deps for n in plan.nodes}).static_order())
    dropped: set[str] = set()
    for name in reversed(order):
        if name not in plan.nodes:
            continue  # a dependency outside this (restricted) plan
        if published_key(results, name) == plan.nodes[name].key and all(d in dropped for d in dependants[name]):
            dropped.add(name)
    kept = {n: v for n, v in plan.nodes.items() if n not in dropped}
    return dataclasses.replace(plan, nodes=kept), [n for n in plan.nodes if n in dropped]


def _run_local(plan: Plan, cache: Path, jobs: int, done: dict[str, bool], summary: RunSummary, log,
               node_start: str = "auto") -> None:
    """Run the plan's nodes on ``jobs`` cores, **seed by seed**: of the nodes whose inputs are
    ready, the lowest seed starts first (then plan order), and only when its cores are free, so a
    run cut short (a session's end) leaves whole seeds finished rather than every seed's
    pretraining and no fine-tunes.

    A node takes ``node_cores`` of them: a pretraining whose update runs on 2 threads takes 2, and
    starts only when 2 are free. Two of them on 2 cores ran at 0.4x of one alone (their 4 OpenMP
    threads thrash). The next node in order waits for its cores; none jumps ahead of it, so the
    order above holds."""
    ts = graphlib.TopologicalSorter({n: plan.nodes[n].deps for n in plan.nodes})
    ts.prepare()
    order = {n: i for i, n in enumerate(plan.nodes)}
    priority = lambda n: (node_seed(n), order[n])  # noqa: E731
    bad: set[str] = set()  # failed or skipped
    total = sum(not v for v in done.values())
    finished_count = 0
    ready: list[str] = []
    running: dict[cf.Future, str] = {}
    busy = 0  # cores taken by the running nodes
    with cf.ThreadPoolExecutor(max_workers=jobs) as pool:
        while ts.is_active():
            while new := ts.get_ready():  # cached and skipped nodes free their dependants at once
                for name in new:
                    if done[name]:
                        ts.done(name)
                    elif bad & set(plan.nodes[name].deps):
                        bad.add(name)
                        summary.skipped.append(name)
                        ts.done(name)
                    else:
                        ready.append(name)
            ready.sort(key=priority)
            while ready and busy + node_cores(plan.nodes[ready[0]], jobs) <= jobs:
                name = ready.pop(0)
                node = plan.nodes[name]
                write_node_json(cache, node)  # its folder may have been removed since the start
                start = node_start_for(node, node_start)
                busy += node_cores(node, jobs)
                running[pool.submit(run_node_process, str(cache), node.dir, start)] = name
            if not running:
                continue  # everything left was cached or skipped
            finished, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
            for fut in finished:
                name = running.pop(fut)
                busy -= node_cores(plan.nodes[name], jobs)
                ok, msg, seconds = fut.result()
                if not ok:
                    bad.add(name)
                finished_count += 1
                _report(name, ok, msg, summary, log, seconds, f"{finished_count}/{total}",
                        _notes(cache, plan.nodes[name]) if ok else [])
                ts.done(name)


def _run_ray(plan: Plan, cache: Path, jobs: int, done: dict[str, bool], summary: RunSummary, log) -> None:
    try:
        import ray
    except ImportError:
        raise UserError("--launcher ray needs Ray: pip install 'alp[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        # RAY_ADDRESS (or `ray start`) selects a cluster; without one Ray starts a local one of `jobs` CPUs.
        # The cache dir must be one path on every machine (a shared file system).
        ray.init(address=os.environ.get("RAY_ADDRESS"), num_cpus=None if os.environ.get("RAY_ADDRESS") else jobs,
                 include_dashboard=False, log_to_driver=False)
    try:
        _submit_and_wait(ray, plan, cache, done, summary, log)
    finally:
        if started_here:
            ray.shutdown()


def _submit_and_wait(ray, plan: Plan, cache: Path, done: dict[str, bool], summary: RunSummary, log) -> None:

    @ray.remote(num_cpus=1, max_retries=0)
    def node_task(cache_s: str, node_dir: str, *inputs: tuple) -> tuple[bool, str, float]:
        if not all(i[0] for i in inputs):
            return False, "skipped", 0.0
        return run_node_process(cache_s, node_dir)

    refs: dict[str, object] = {}
    for name in graphlib.TopologicalSorter({n: plan.nodes[n].deps for n in plan.nodes}).static_order():
        if done[name]:
            continue
        deps = [refs[d] for d in plan.nodes[name].deps if d in refs]
        refs[name] = node_task.remote(str(cache), plan.nodes[name].dir, *deps)
        log(f"  submitted {name}")
    names = {ref: n for n, ref in refs.items()}
    pending = list(refs.values())
    total = len(pending)
    finished_count = 0
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        name = names[ready[0]]
        ok, msg, seconds = ray.get(ready[0])
        finished_count += 1
        if msg == "skipped":
            summary.skipped.append(name)
            continue
        count = f"{finished_count}/{total}"
        _report(name, ok, msg, summary, log, seconds, count, _notes(cache, plan.nodes[name]) if ok else [])
