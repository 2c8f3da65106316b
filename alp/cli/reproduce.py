"""``alp reproduce``: the paper's tables at a scale, cached node by node, and a report beside the paper's."""
from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
import time
from pathlib import Path

from alp.errors import UserError, check_writable_dir
from alp.protocol import SCALES

DEFAULT_SEEDS = {"smoke": 1, "cpu": 3, "cpu-long": 3, "paper": 3}


def default_cache() -> Path:
    """``$ALP_CACHE``, else ``~/.cache/alp/reproduce``: outside the work tree, kept across sessions."""
    return Path(os.environ.get("ALP_CACHE") or Path.home() / ".cache" / "alp" / "reproduce")


def _tables(only: list[str] | None, scale: str) -> list[str]:
    """The tables ``--only`` names, else every table that belongs to ``scale`` (``Table.scales``)."""
    from alp.reproduce.tables import TABLES

    if not only:
        return [tid for tid, t in TABLES.items() if t.scales is None or scale in t.scales]
    out = []
    for t in only:
        tid = t.upper()
        if tid not in TABLES:
            raise UserError(f"--only {t}: unknown table; valid: {', '.join(TABLES)}")
        out.append(tid)
    return list(dict.fromkeys(out))


def _weights(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items or []:
        name, sep, path = item.partition("=")
        if not sep or not path:
            raise UserError(f"--weights {item!r} must look like NAME=PATH, e.g. imagenet=resnet18.pth")
        out[name] = path
    return out


def _methods(arg: str | None) -> set[str] | None:
    if not arg:
        return None
    from alp.reproduce.tables import FIXED_REPRESENTATIONS, METHODS

    names = {m.strip() for m in arg.split(",") if m.strip()}
    bad = sorted(names - set(METHODS) - set(FIXED_REPRESENTATIONS))
    if bad:
        raise UserError(f"--methods: unknown {', '.join(bad)}; valid: {', '.join([*METHODS, *FIXED_REPRESENTATIONS])}")
    return names


def _run_seeds(arg: str | None) -> set[int] | None:
    if not arg:
        return None
    try:
        return {int(x) for x in arg.split(",") if x.strip()}
    except ValueError:
        raise UserError(f"--run-seeds {arg!r}; valid: a comma list of seed numbers, e.g. 2 or 1,2") from None


@contextlib.contextmanager
def _say_on_stop(results: Path):
    """While the nodes run, SIGTERM or SIGINT prints one line, then the launcher ends as that signal
    ends it (exit 143 or 130). Its nodes get one SIGTERM from their launcher watch and stop after
    their current step (pretraining saves a checkpoint first).

    SIGINT is handled too, not left to Python: a KeyboardInterrupt would make the launcher wait in
    its thread pool for the running nodes to finish, hours later. The nodes run in sessions of their
    own (``alp.reproduce.launch``), so a terminal's Ctrl-C reaches the launcher alone and a node never
    gets a second signal, which would stop it before its checkpoint."""
    def on_stop(signum, frame):
        name = signal.Signals(signum).name
        print(f"alp reproduce: stopped by {name}; the running nodes stop too (pretraining saves a checkpoint). "
              f"Finished nodes are in the cache and in {results}; run the same command again to go on.",
              file=sys.stderr, flush=True)
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)

    if threading.current_thread() is not threading.main_thread():  # signal handlers: main thread only
        yield
        return
    old = {sig: signal.signal(sig, on_stop) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def run_reproduce(args) -> int:
    from alp.reproduce.graph import Planner, parse_overrides, plan_to_json
    from alp.reproduce.launch import run_plan
    from alp.reproduce.report import build_report, merge_plans, scale_note, sync_node, sync_results

    # `--only T1 T3 detect.train.max_steps=20`: argparse gives the overrides to --only.
    args.overrides = [*[t for t in args.only or [] if "=" in t], *args.overrides]
    args.only = [t for t in args.only or [] if "=" not in t]
    results = Path(args.results or f"docs/results-{args.scale}")
    if args.report_only:
        md, html = build_report(results)
        print(f"alp reproduce: report rebuilt from {results}: {md} ({html})")
        return 0
    seeds = args.seeds if args.seeds is not None else DEFAULT_SEEDS[args.scale]
    if seeds < 1:
        raise UserError(f"--seeds {seeds}; valid: 1 or more")
    cache = Path(args.cache) if args.cache else default_cache()
    planner = Planner(args.scale, seeds, cache.resolve(), parse_overrides(args.overrides), _weights(args.weights))
    plan = planner.plan(_tables(args.only, args.scale), _methods(args.methods))
    run_seeds = _run_seeds(args.run_seeds)
    for tid, rows in plan.rows.items():
        for r in rows:
            if r["status"] != "ok":
                print(f"  {tid} {r['label']}: {r['status']}")
    if run_seeds is not None:  # run only these seeds; the report still covers all `seeds`
        from alp.reproduce.launch import restrict_to_seeds

        to_run = restrict_to_seeds(plan, run_seeds)
    else:
        to_run = plan
    if args.keep_published:  # go on from the published nodes, even with an empty cache
        from alp.reproduce.launch import drop_published

        to_run, dropped = drop_published(to_run, results)
        if dropped and not args.publish_only:
            print(f"alp reproduce: {len(dropped)} node(s) published in {results} under the same key, with every "
                  f"node that reads them, are not rerun (--keep-published)")
    if args.dry_run:
        from alp.reproduce.launch import check_cache

        done, damaged = check_cache(to_run, cache.resolve())
        for name, n in to_run.nodes.items():
            why = f" (to redo: {damaged[name]})" if name in damaged else ""
            print(f"  {'cached ' if done[name] else 'to run '} {name}  [{n.key}]{why}")
        return 0
    # Before anything is written: a read-only or full cache or results dir is one line now,
    # not a traceback after the plan and the paper's CSV were copied.
    if not args.publish_only:  # which only reads the cache
        check_writable_dir(cache, "--cache (or $ALP_CACHE)")
    check_writable_dir(results, "--results")
    t0 = time.time()
    plan_json = plan_to_json(plan)
    keep = args.keep_published
    if keep:  # the published rows this run does not hold stay in the report
        plan_json = merge_plans(results, plan_json)
    # The plan first, then each node's small result as it finishes: an interrupted run's results
    # dir already holds what it finished (`--report-only` reports it).
    sync_results(plan_json, cache.resolve(), results, keep_published=keep)
    if args.publish_only:  # what the cache has finished, into --results, without running anything
        md, html = build_report(results)
        print(f"alp reproduce: the cache's finished nodes of this plan copied to {results}; report: {md} ({html})")
        return 0
    with _say_on_stop(results):
        summary = run_plan(to_run, cache.resolve(), jobs=args.jobs, launcher=args.launcher,
                           node_start=args.node_start,
                           on_done=lambda name: sync_node(name, plan_json["nodes"][name], cache.resolve(), results,
                                                          keep))
    run = {**summary.to_json(), "jobs": args.jobs, "launcher": args.launcher, "node_start": args.node_start,
           "cache": str(cache.resolve())}
    from alp.reproduce.node import write_json

    write_json(run, cache / "last_run.json")
    sync_results(plan_json, cache.resolve(), results, run, keep_published=keep)
    md, html = build_report(results)
    print(f"alp reproduce ({args.scale}, {seeds} seed(s)): {len(summary.executed)} nodes run, "
          f"{len(summary.cached)} from the cache, {len(summary.failed)} failed, {len(summary.skipped)} skipped "
          f"in {time.time() - t0:.0f} s.\nReport: {md.resolve()}\n        {html.resolve()}\n"
          f"{scale_note(args.scale)}")
    return 1 if summary.failed or summary.skipped else 0


def add_commands(sub) -> None:
    from alp.reproduce.graph import OVERRIDE_TARGETS
    from alp.reproduce.launch import LAUNCHERS, NODE_STARTS
    from alp.reproduce.tables import TABLES

    p = sub.add_parser(
        "reproduce", help="the paper's tables: every pretraining, fine-tune and evaluation they need, and a report",
        description="Run the nodes the requested tables need (evaluation sets, pretraining runs, fine-tunes, "
                    "evaluations), each cached under a key of its config, inputs and code, and write report.md "
                    "beside the paper's numbers. A rerun serves finished nodes from the cache and resumes "
                    "interrupted ones. Tables: " + "; ".join(f"{t.id} {t.title}" for t in TABLES.values()),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--scale", choices=list(SCALES), default="smoke")
    p.add_argument("--seeds", type=int, default=None, help="seeds per row (default: 1 at smoke, 3 at cpu/paper)")
    p.add_argument("--run-seeds", default=None, metavar="S,...",
                   help="run only these seeds' nodes (and the shared ones they need); the report covers all "
                        "--seeds from --results, e.g. a seed finished in a later session or on another machine")
    p.add_argument("--only", nargs="+", metavar="TABLE", help=f"tables to run ({', '.join(TABLES)}); default all")
    p.add_argument("--methods", default=None,
                   help="comma list: keep only rows whose representation and data are among these")
    p.add_argument("--cache", default=None, help="cache dir (default $ALP_CACHE or ~/.cache/alp/reproduce)")
    p.add_argument("--results", default=None, help="where the small results and report go "
                                                   "(default docs/results-SCALE)")
    p.add_argument("--report-only", action="store_true", help="rebuild the report from --results alone")
    p.add_argument("--publish-only", action="store_true",
                   help="run nothing: copy the finished nodes of this plan from the cache into --results and "
                        "rebuild the report (e.g. a grid run elsewhere, published into docs/)")
    p.add_argument("--keep-published", action="store_true",
                   help="leave the nodes --results already holds under the same key (a seed published from "
                        "another machine or session) instead of replacing them with this cache's rerun, and do "
                        "not rerun them unless a node that reads their files is not published yet; the "
                        "published plan's other tables and rows stay in the report")
    p.add_argument("--jobs", type=int, default=1,
                   help="cores for the nodes run at once: a node takes one, a pretraining as many as its "
                        "update's threads (2 at the cpu scales), so --jobs 2 runs two fine-tunes or one "
                        "pretraining at a time")
    p.add_argument("--launcher", choices=LAUNCHERS, default="local",
                   help="local processes, or Ray tasks (a Ray cluster from RAY_ADDRESS, else a local one)")
    p.add_argument("--node-start", choices=NODE_STARTS, default="auto",
                   help="local launcher: fork each node from a server that imported torch and alp once "
                        "(saves ~3-5 CPU-s a node), or start a fresh interpreter for each; auto (the "
                        "default) forks all but pretraining nodes with multi-threaded learners, which "
                        "ran slower forked in some runs")
    p.add_argument("--weights", action="append", metavar="NAME=PATH", default=[],
                   help="a weights file, repeatable: imagenet=PATH, imagenet_simclr=PATH (rows that need one "
                        "say so)")
    p.add_argument("--dry-run", action="store_true", help="list the nodes (cached or to run) and stop")
    p.add_argument("overrides", nargs="*", metavar="TARGET.key=value",
                   help=f"config overrides; TARGET: {', '.join(OVERRIDE_TARGETS)} or a method name "
                        "(e.g. detect.train.max_steps=20 rnd_alp.ppo.lr=1e-4)")
    p.set_defaults(func=run_reproduce)
