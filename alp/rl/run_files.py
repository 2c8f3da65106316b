"""Readers of a Stage 1 run's files, for the reproduce nodes, tests and notebooks: its
TensorBoard scalars, its finished episodes (``episodes.jsonl``), the coverage they add up to,
two runs' episodes paired, and the learning figure (IDM accuracy, policy entropy).
"""
from __future__ import annotations

import json
from pathlib import Path


def read_scalars(run_dir: str | Path, tag: str) -> tuple[list[float], list[float]]:
    """(frames, values) of one TensorBoard scalar of a pretraining run."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(Path(run_dir) / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    if tag not in acc.Tags().get("scalars", []):
        return [], []
    ev = acc.Scalars(tag)
    return [e.step for e in ev], [e.value for e in ev]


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
