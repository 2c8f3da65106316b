"""``alp bench pretrain``: agent steps per second of Stage 1 and where the time goes.

Runs each method config for a few updates at a scale (default cpu) with collection and
logging off, drops the first (warm-up) update, and reports steps/s with the time shares
of env stepping, acting (policy forward), reward computation, the update (PPO + IDM +
reward model) and collection. Writes ``bench_pretrain.json``, ``.md`` and a bar chart.
With ``ppo.overlap`` the update (reward, update) runs beside the rollout (env, act), so the
shares add up to more than 100 %; ``wait`` is the main thread's wait for the update, and
``other`` is what the main thread's own shares leave.
"""
from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

DEFAULT_CONFIGS = ("random", "rnd", "rnd_alp", "ppo_sf")
PARTS = ("env", "act", "reward", "update", "collect")


def split_variant(label: str) -> tuple[str, list[str], dict[str, str]]:
    """``NAME:key=value,KEY=value`` -> (config name, config overrides, environment variables).

    Keys in capitals are environment variables of the process that runs the config (for
    example ``OMP_WAIT_POLICY=default``, which is read when torch loads); the others are
    config overrides."""
    name, _, variant = label.partition(":")
    overrides, env = [], {}
    for kv in (kv for kv in variant.split(",") if kv):
        key, sep, val = kv.partition("=")
        if not sep:
            from alp.errors import UserError
            raise UserError(f"config variant {label!r}: {kv!r} is not key=value")
        if key.isupper():
            env[key] = val
        else:
            overrides.append(kv)
    return name, overrides, env


def bench_one_process(label: str, scale: str, updates: int, overrides=()) -> dict:
    """``bench_one`` in a fresh Python process, with the variant's environment variables set
    (each measurement starts from the same state: no allocator, thread pool or OpenMP
    setting left over from the configs run before it)."""
    import os
    import subprocess
    import sys

    _, _, env = split_variant(label)
    args = json.dumps({"label": label, "scale": scale, "updates": updates, "overrides": list(overrides)})
    # -P: without it the working directory comes first on sys.path, so a variant's
    # PYTHONPATH=OTHER_CHECKOUT would import the checkout the bench is run from, not OTHER's code.
    # A checkout from before issue 31 has this module as alp.rl.bench (looked up in the alp that was
    # imported: an editable install's finder would find this checkout's alp.bench for any alp).
    child = ("import os, runpy, sys, alp; sys.argv[1:] = [" + repr(args) + "]; runpy.run_module("
             "'alp.bench.pretrain' if any(os.path.isdir(os.path.join(d, 'bench')) for d in alp.__path__) "
             "else 'alp.rl.bench', run_name='__main__')")
    proc = subprocess.run([sys.executable, "-P", "-c", child], env={**os.environ, **env},
                          capture_output=True, text=True)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("BENCH_ROW ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"alp bench pretrain: {label} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    return json.loads(lines[-1][len("BENCH_ROW "):])


def sample_factory_steps(seconds: int) -> dict:
    """One run of ``sample_factory.sh`` (beside this module, package data): Sample Factory's agent steps/s."""
    import os
    import subprocess
    import sys

    from alp.errors import UserError

    script = Path(__file__).resolve().with_name("sample_factory.sh")
    if not script.exists():
        raise UserError(f"--reference sample-factory needs {script} (alp's package data; reinstall alp)")
    proc = subprocess.run(["bash", str(script), str(seconds)], env={**os.environ, "ALP_PYTHON": sys.executable},
                          capture_output=True, text=True)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("SF_AGENT_STEPS_PER_S ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"{script.name} failed (exit {proc.returncode}):\n{proc.stdout[-1500:]}\n{proc.stderr[-1500:]}")
    return {"config": "sample-factory 2.1.1", "steps_per_s": float(lines[-1].split()[1]), "seconds": seconds}


def bench_one(name: str, scale: str, updates: int, overrides=()) -> dict:
    from alp.config import load_config
    from alp.rl.trainer import Pretrainer

    label = name
    name, extra, _ = split_variant(label)
    cfg = load_config(name, scale, ["log.progress=false", "collect.enabled=false", "log.checkpoint_every=0",
                                    "log.map_every=0", *overrides, *extra])
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        tr = Pretrainer(cfg, Path(d) / "run", log=False)
        startup = time.perf_counter() - t0
        try:
            hist = [tr.train_update() for _ in range(max(2, updates))]
        finally:
            tr.close()
    timed = hist[1:]
    total = sum(m["perf/seconds_total"] for m in timed)
    steps = len(timed) * tr.T * tr.num_envs
    row = {"config": label, "scale": scale, "num_envs": tr.num_envs, "rollout": tr.T,
           "arch": cfg["model"]["backbone"]["arch"], "width": cfg["model"]["backbone"]["width"],
           "resolution": cfg["env"]["resolution"], "updates_timed": len(timed), "startup_s": round(startup, 1),
           "steps_per_s": round(steps / total, 1)}
    for p in (*PARTS, "wait"):
        row[f"share_{p}"] = round(sum(m.get(f"perf/seconds_{p}", 0.0) for m in timed) / total, 3)
    row["overlap"] = cfg.ppo.overlap and tr.learner is not None
    # the main thread's timeline: everything, or with overlap only its own parts (the update runs beside it)
    main_thread = ("env", "act", "collect", "wait") if row["overlap"] else PARTS
    row["share_other"] = round(1 - sum(row[f"share_{p}"] for p in main_thread), 3)
    return row


def bench_pretrain(configs=DEFAULT_CONFIGS, scale: str = "cpu", updates: int = 4,
                   out: str | Path = "runs/bench/pretrain", overrides=(), repeats: int = 1,
                   reference: str | None = None, reference_seconds: int = 150) -> int:
    """Time each config (``NAME`` or ``NAME:key=value,...``, see ``split_variant``) for ``updates``
    updates at ``scale``, ``repeats`` interleaved rounds, each in a fresh process; with
    ``reference="sample-factory"`` also Sample Factory for ``reference_seconds`` a round.
    Writes ``bench_pretrain.json``, ``.md`` and ``.png`` into ``out``; returns 0."""
    configs, overrides = list(configs), list(overrides)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    repeats = max(1, repeats)
    if reference and "ppo_sf" not in configs:
        configs = [*configs, "ppo_sf"]
    ref_runs: list[dict] = []
    from alp.config import load_config

    for label in configs:  # bad names or keys: one clear error before anything runs
        name, extra, _ = split_variant(label)
        load_config(name, scale, [*overrides, *extra])
    runs: dict[str, list[dict]] = {name: [] for name in configs}
    for r in range(repeats):
        if reference:
            ref_runs.append(sample_factory_steps(reference_seconds))
            print(f"[{r + 1}/{repeats}] {'sample-factory':>12}: {ref_runs[-1]['steps_per_s']:7.1f} agent steps/s", flush=True)
        for name in configs:  # interleaved, so slow drifts in the machine's load hit every config
            row = bench_one_process(name, scale, updates, overrides)
            runs[name].append(row)
            print(f"[{r + 1}/{repeats}] {name:>12}: {row['steps_per_s']:7.1f} agent steps/s  " +
                  "  ".join(f"{p} {row[f'share_{p}']:.0%}" for p in PARTS) +
                  (f"  wait {row['share_wait']:.0%}" if row["overlap"] else ""), flush=True)
    rows = [_median_row(runs[name]) for name in configs]
    summary: dict = {"rows": rows}
    if reference:
        import statistics

        sf = statistics.median(r["steps_per_s"] for r in ref_runs)
        ours = next(r for r in rows if r["config"] == "ppo_sf")["steps_per_s"]
        summary["reference"] = {"name": "sample-factory 2.1.1 (doom_basic APPO, 2 workers x 8 envs, cpu)",
                                "steps_per_s": sf, "steps_per_s_runs": [r["steps_per_s"] for r in ref_runs],
                                "ppo_sf_over_reference": round(ours / sf, 3)}
        print("Sample Factory 2.1.1 rounds " + ", ".join(f"{r['steps_per_s']:.0f}" for r in ref_runs) +
              f" (median {sf:.1f} agent steps/s)")
        for label in (c for c in configs if split_variant(c)[0] == "ppo_sf"):  # ppo_sf and its variants
            summary["reference"][f"{label}_over_reference"] = _print_ratio(
                f"{label} / Sample Factory 2.1.1", [x["steps_per_s"] for x in runs[label]],
                [x["steps_per_s"] for x in ref_runs])
    for label in configs:  # each variant against its own config, when both ran (e.g. rnd_alp:ppo.overlap=true)
        base = split_variant(label)[0]
        if label != base and base in runs:
            summary.setdefault("variants", {})[label] = _print_ratio(
                f"{label} / {base}", [x["steps_per_s"] for x in runs[label]], [x["steps_per_s"] for x in runs[base]])
    (out / "bench_pretrain.json").write_text(json.dumps(summary if reference or "variants" in summary else rows,
                                                        indent=1))
    lines = ["| config | envs | backbone | steps/s | env | act | reward | update | collect | other |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        backbone = r["arch"] if r["arch"] in ("sf_conv", "vit_b_16") else f"{r['arch']} x{r['width']}"
        lines.append(f"| {r['config']} | {r['num_envs']} | {backbone} | {r['steps_per_s']} | " +
                     " | ".join(f"{r[f'share_{p}']:.0%}" for p in (*PARTS, "other")) + " |")
    (out / "bench_pretrain.md").write_text("\n".join(lines) + "\n")
    _figure(rows, out / "bench_pretrain.png")
    print(f"wrote {out / 'bench_pretrain.md'} and {out / 'bench_pretrain.png'}")
    return 0


def _print_ratio(what: str, a: list[float], b: list[float]) -> dict:
    """Print and return the ratio of the medians of ``a`` and ``b`` (steps/s), and round by round
    (the runs of one round were measured one after the other, under about the same load)."""
    import statistics

    ratio = statistics.median(a) / statistics.median(b)
    rounds = [x / y for x, y in zip(a, b)]
    print(f"{what}: {ratio:.2f}x (medians {statistics.median(a):.1f} vs {statistics.median(b):.1f} agent steps/s; "
          f"round by round {', '.join(f'{x:.2f}' for x in rounds)})", flush=True)
    return {"ratio_of_medians": round(ratio, 3), "rounds": [round(x, 3) for x in rounds]}


def _median_row(rows: list[dict]) -> dict:
    """The run with the median steps/s (its shares with it), plus every run's steps/s."""
    import numpy as np

    order = np.argsort([r["steps_per_s"] for r in rows])
    med = dict(rows[int(order[len(rows) // 2])])
    med["steps_per_s_runs"] = [r["steps_per_s"] for r in rows]
    med["steps_per_s"] = float(np.median(med["steps_per_s_runs"]))
    return med


def _figure(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.5))
    names = [r["config"].replace(":", "\n").replace(",", "\n") for r in rows]  # variants one setting a line
    a1.bar(names, [r["steps_per_s"] for r in rows], color="tab:blue")
    a1.set_ylabel("agent steps / s")
    a1.set_title("Stage 1 throughput")
    bottom = [0.0] * len(rows)
    for p in (*PARTS, "other"):
        vals = [max(0.0, r[f"share_{p}"]) for r in rows]
        a2.bar(names, vals, bottom=bottom, label=p)
        bottom = [b + v for b, v in zip(bottom, vals)]
    a2.set_ylabel("share of wall time")
    a2.set_title("where the time goes")
    a2.legend(fontsize=8, loc="upper right", bbox_to_anchor=(1.3, 1))
    for ax in (a1, a2):
        ax.tick_params(axis="x", labelsize=7, labelrotation=45)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":  # one measurement in a fresh process: ``bench_one_process``
    import sys

    _a = json.loads(sys.argv[1])
    print("BENCH_ROW " + json.dumps(bench_one(_a["label"], _a["scale"], _a["updates"], _a["overrides"])), flush=True)
