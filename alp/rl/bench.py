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
    # -P: without it `-m` puts the working directory first on sys.path, so a variant's
    # PYTHONPATH=OTHER_CHECKOUT would import the checkout the bench is run from, not OTHER's code
    proc = subprocess.run([sys.executable, "-P", "-m", "alp.rl.bench", args], env={**os.environ, **env},
                          capture_output=True, text=True)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("BENCH_ROW ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"alp bench pretrain: {label} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    return json.loads(lines[-1][len("BENCH_ROW "):])


def sample_factory_steps(seconds: int) -> dict:
    """One run of ``benchmarks/sample_factory.sh``: Sample Factory's agent steps/s."""
    import os
    import subprocess
    import sys

    from alp.errors import UserError

    script = Path(__file__).resolve().parents[2] / "benchmarks" / "sample_factory.sh"
    if not script.exists():
        raise UserError(f"--reference sample-factory needs {script} (a source checkout of alp)")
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
    row["overlap"] = bool(cfg["ppo"].get("overlap")) and tr.learner is not None
    # the main thread's timeline: everything, or with overlap only its own parts (the update runs beside it)
    main_thread = ("env", "act", "collect", "wait") if row["overlap"] else PARTS
    row["share_other"] = round(1 - sum(row[f"share_{p}"] for p in main_thread), 3)
    return row


def bench_pretrain(args) -> int:
    configs = getattr(args, "configs", None) or list(DEFAULT_CONFIGS)
    scale = getattr(args, "scale", None) or "cpu"
    updates = int(getattr(args, "updates", None) or 4)
    out = Path(getattr(args, "out", None) or "runs/bench/pretrain")
    overrides = getattr(args, "overrides", None) or []
    out.mkdir(parents=True, exist_ok=True)
    repeats = max(1, int(getattr(args, "repeats", None) or 1))
    reference = getattr(args, "reference", None)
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
            ref_runs.append(sample_factory_steps(int(getattr(args, "reference_seconds", 150))))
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


def read_scalars(run_dir: str | Path, tag: str) -> tuple[list[float], list[float]]:
    """(frames, values) of one TensorBoard scalar of a pretraining run."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(Path(run_dir) / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    if tag not in acc.Tags().get("scalars", []):
        return [], []
    ev = acc.Scalars(tag)
    return [e.step for e in ev], [e.value for e in ev]


def plot_curves(runs: dict[str, str | Path], tag: str, out_png: str | Path, smooth: int = 5) -> dict[str, float]:
    """One line per run of ``tag`` against frames (moving average over ``smooth`` points);
    returns each run's mean over its last quarter."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(6, 3.5))
    summary = {}
    for name, d in runs.items():
        x, y = read_scalars(d, tag)
        if not y:
            continue
        y = np.asarray(y)
        k = max(1, min(smooth, len(y)))
        ys = np.convolve(y, np.ones(k) / k, mode="valid")
        ax.plot(np.asarray(x)[k - 1:], ys, label=name)
        summary[name] = float(y[-max(1, len(y) // 4):].mean())
    ax.set_xlabel("agent steps")
    ax.set_ylabel(tag)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
    return summary


def read_episodes(run_dir: str | Path) -> list[dict]:
    """The finished episodes of a pretraining run (``episodes.jsonl``: env, scene, coverage,
    length, update, frames at the end of the update the episode ended in)."""
    p = Path(run_dir) / "episodes.jsonl"
    if not p.exists():
        return []
    return [json.loads(line) for line in p.read_text().splitlines() if line.strip()]


def coverage_summary(run_dir: str | Path, first: float = 0.1, last: float = 0.1) -> dict:
    """Mean episode coverage over all episodes, the first and the last ``first``/``last`` share
    of them (by end frame), and per scene."""
    import numpy as np

    eps = sorted(read_episodes(run_dir), key=lambda e: (e["frames"], e["env"]))
    if not eps:
        return {}
    cov = np.array([e["coverage"] for e in eps])
    n_first, n_last = max(1, round(first * len(eps))), max(1, round(last * len(eps)))
    scenes: dict[str, list[float]] = {}
    for e in eps:
        scenes.setdefault(e["scene"], []).append(e["coverage"])
    return {"episodes": len(eps), "frames": eps[-1]["frames"], "mean": float(cov.mean()),
            "first": float(cov[:n_first].mean()), "last": float(cov[-n_last:].mean()),
            "n_first": n_first, "n_last": n_last,
            "per_scene": {s: {"n": len(v), "mean": float(np.mean(v))} for s, v in sorted(scenes.items())}}


def paired_coverage(run_a: str | Path, run_b: str | Path) -> dict:
    """Episodes of two runs matched by (env, episode index within the env). With the same seed
    the envs draw the same scenes and start poses whatever the actions, so matched episodes
    share scene and start; returns the mean difference a - b with its standard error."""
    import numpy as np

    def by_env(run):
        d: dict[int, list[dict]] = {}
        for e in sorted(read_episodes(run), key=lambda e: (e["frames"], e["env"])):
            d.setdefault(e["env"], []).append(e)
        return d

    a, b = by_env(run_a), by_env(run_b)
    diffs, same_scene, pairs = [], 0, 0
    for env in sorted(set(a) & set(b)):
        for ea, eb in zip(a[env], b[env]):
            pairs += 1
            same_scene += ea["scene"] == eb["scene"]
            diffs.append(ea["coverage"] - eb["coverage"])
    if not diffs:
        return {}
    d = np.asarray(diffs)
    return {"pairs": pairs, "same_scene": same_scene, "mean_diff": float(d.mean()),
            "se": float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("nan"),
            "a_better": int((d > 0).sum())}


def plot_episode_coverage(runs: dict[str, str | Path], out_png: str | Path, window: int = 3) -> None:
    """Per-update mean episode coverage (dots) and its moving average over ``window`` logged
    points (line) against frames, one colour per run."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for (name, d), c in zip(runs.items(), plt.rcParams["axes.prop_cycle"].by_key()["color"]):
        eps = read_episodes(d)
        if not eps:
            continue
        by_frame: dict[int, list[float]] = {}
        for e in eps:
            by_frame.setdefault(e["frames"], []).append(e["coverage"])
        x = np.array(sorted(by_frame))
        y = np.array([np.mean(by_frame[f]) for f in x])
        ax.scatter(x, y, s=10, color=c, alpha=0.5)
        k = max(1, min(window, len(y)))
        ax.plot(x[k - 1:], np.convolve(y, np.ones(k) / k, mode="valid"), color=c,
                label=f"{name} (mean {np.mean([e['coverage'] for e in eps]):.3f})")
    ax.set_xlabel("agent steps")
    ax.set_ylabel("episode coverage")
    ax.set_title("mean coverage of the episodes ending in each update")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out_png, dpi=100)
    plt.close(fig)


def plot_learning(run_dir: str | Path, out_png: str | Path, smooth: int = 5,
                  extra: tuple[tuple[str, float, str], ...] = ()) -> None:
    """IDM accuracy (against chance, 1/3) and policy entropy (against uniform, ln 3) of one
    run, against frames; ``extra`` adds panels ``(tag, reference value, its label)``, e.g.
    ``("reward/loss", math.log(511), "chance ln 511")`` for an InfoNCE loss."""
    import math

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    panels = (("idm/accuracy", 1 / 3, "chance 1/3"), ("ppo/entropy", math.log(3), "uniform ln 3"), *extra)
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.5))
    for ax, (tag, ref, ref_label) in zip(axes, panels):
        x, y = read_scalars(run_dir, tag)
        if y:
            k = max(1, min(smooth, len(y)))
            ax.plot(np.asarray(x), y, color="tab:blue", alpha=0.3, lw=0.8)
            ax.plot(np.asarray(x)[k - 1:], np.convolve(y, np.ones(k) / k, mode="valid"), color="tab:blue",
                    label=f"{Path(run_dir).name} ({smooth}-update mean)")
        ax.axhline(ref, color="grey", ls="--", label=ref_label)
        ax.set_xlabel("agent steps")
        ax.set_ylabel(tag)
        ax.legend(fontsize=8)
    for ax in axes[1:]:
        ax.ticklabel_format(axis="y", useOffset=False)
    fig.tight_layout()
    fig.savefig(out_png, dpi=100)
    plt.close(fig)


if __name__ == "__main__":  # one measurement in a fresh process: ``bench_one_process``
    import sys

    _a = json.loads(sys.argv[1])
    print("BENCH_ROW " + json.dumps(bench_one(_a["label"], _a["scale"], _a["updates"], _a["overrides"])), flush=True)
