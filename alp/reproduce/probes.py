"""The frozen-probe table of ``alp reproduce``: alp's addition, not the paper's.

For each representation that the requested tables use, and each seed, a node
``probe/REPR/sS`` runs ``alp probe`` (``alp.downstream.probe``): the representation's
backbone frozen, linear heads for depth, object presence and a coarse semantic map fitted
on its features. Every representation is probed on the same labelled images:

- fitted on ``eval/probe``, a collect-eval set of the train scenes drawn with its own seed
  (``PROBE_DATA_SEED``) and as many images per scene as the Train Split evaluation set, less
  the held-out share of ``probe.yaml`` (``data.holdout``);
- scored on the Train Split and Test Split evaluation sets (``eval/train``, ``eval/test``),
  which no probe is fitted on, and on that held-out share.

A table of ``tables.TABLES`` with ``probes=True`` (``P``) asks for these nodes; the report
shows them as its own table (:func:`probe_section`). The random initialisation (``scratch``,
drawn from the seed) is the floor every learned representation is read against.
"""
from __future__ import annotations

import json
from pathlib import Path

from alp.config import load_config
from alp.reproduce import tables as T
from alp.reproduce.keys import Node, code_version, file_hash, make_key
from alp.reproduce.stats import mean_std

PROBE_DATA_SEED = 1009  # collect-eval's seed for eval/probe (the evaluation sets use collect_eval.yaml's 20221)
SPLITS = ("train", "test")  # the evaluation sets each probe is scored on, as the report's columns
# (metrics key in a probe node's summary, column title, in percent, higher is better)
COLUMNS = (("depth_rmse", "depth RMSE (m)", False, False), ("presence_map", "presence mAP", True, True),
           ("semantic_miou", "semantic mIoU", True, True))
TITLE = "Frozen probes (alp's addition, not the paper's)"


# ----------------------------------------------------------------------------- planning


def representations(planner, table_ids: list[str], methods: set[str] | None) -> list[str]:
    """The representations of the requested tables' rows (scratch first, then in order of
    appearance); of every table of the scale when only probe tables are requested."""
    tids = [t for t in table_ids if not T.TABLES[t].probes] or \
        [tid for tid, t in T.TABLES.items() if not t.probes and (t.scales is None or planner.scale in t.scales)]
    reps: list[str] = []
    for tid in tids:
        for r in T.TABLES[tid].rows:
            if (methods is None or {r.representation, r.data} <= methods) and r.representation not in reps:
                reps.append(r.representation)
    return sorted(reps, key=lambda r: r != "scratch")  # the random initialisation first: the floor


def probe_data_node(planner):
    """``eval/probe``: the labelled set every probe is fitted on (an ``eval`` node, collect-eval)."""
    overrides = [*planner.ov.get("collect_eval", []), f"seed={PROBE_DATA_SEED}"]
    cfg = load_config("collect_eval", planner.scale, overrides).to_dict()  # a plain dict: edited and hashed
    cfg["images_per_scene"] = cfg["images_per_scene"]["train"]
    key = make_key({"kind": "eval", "split": "train", "purpose": "probe", "config": cfg, "code": code_version("eval")})
    name = "eval/probe"
    return planner._add(Node(name, "eval", key, (), planner._dir("eval", name, key),
                             {"split": "train", "scale": planner.scale, "overrides": overrides}))


def probe_node(planner, rep: str, seed: int):
    """``probe/REP/sS``: ``alp probe`` of representation ``rep`` (a method's seed-``seed`` repr.pt,
    scratch drawn from ``seed``, or a weights file)."""
    name = f"probe/{rep}/s{seed}"
    if name in planner.nodes:
        return planner.nodes[name]
    overrides = [*planner.ov.get("probe", []), f"seed={seed}"]
    cfg = load_config("probe", planner.scale, overrides).to_dict()  # a plain dict: hashed
    data = probe_data_node(planner)
    evals = {split: planner.eval_node(split) for split in SPLITS}
    deps = [data.name, *(e.name for e in evals.values())]
    if rep in T.FIXED_REPRESENTATIONS:
        init, weights, _ = T.FIXED_REPRESENTATIONS[rep]
        arg = planner.weights[weights] if weights else init
        inputs = {"repr": file_hash(arg) if weights else init}
    else:
        pre = planner.pretrain_node(rep, seed)
        deps.insert(0, pre.name)
        arg, inputs = str(planner.cache / pre.dir / "run" / "repr.pt"), {"repr": pre.key}
    inputs.update(data=data.key, **{f"eval_{s}": e.key for s, e in evals.items()})
    key = make_key({"kind": "probe", "config": cfg, "inputs": inputs, "code": code_version("probe")})
    return planner._add(Node(name, "probe", key, tuple(deps), planner._dir("probe", name, key),
                             {"repr": arg, "scale": planner.scale, "overrides": overrides,
                              "data": str(planner.cache / data.dir / "data"),
                              "evals": {s: str(planner.cache / e.dir / "data") for s, e in evals.items()}}))


def add_probe_nodes(planner, table_ids: list[str], methods: set[str] | None) -> list[dict]:
    """The probe nodes of every representation the plan uses, as the report's rows: ``[{"representation",
    "label", "status", "probe": [node name per seed]}]`` (no nodes where the status is not "ok")."""
    out = []
    for rep in representations(planner, table_ids, methods):
        status = planner.representation_status(rep)
        nodes = [probe_node(planner, rep, s).name for s in range(planner.seeds)] if status == "ok" else []
        out.append({"representation": rep, "label": T.representation_label(rep), "status": status, "probe": nodes})
    return out


# ----------------------------------------------------------------------------- the node


def flat_metrics(m: dict) -> dict:
    """One split's metrics of an ``alp probe`` JSON, flattened to the report's keys (``COLUMNS``)."""
    return {
        "depth_rmse": (m.get("depth") or {}).get("rmse"),
        "depth_rmse_mean_baseline": (m.get("depth") or {}).get("rmse_mean_baseline"),
        "presence_map": (m.get("presence") or {}).get("map"),
        "semantic_miou": (m.get("semantic") or {}).get("miou"),
        "semantic_miou_objects": (m.get("semantic") or {}).get("miou_objects"),
    }


def run_probe_node(d: Path, s: dict, alp) -> dict:
    """Run ``alp probe`` for a probe node (``alp``: ``alp.reproduce.node._alp``); its small result."""
    out = d / "probe.json"
    evals = [a for split, path in s["evals"].items() for a in ("--eval", f"{split}={path}")]
    alp(["probe", s["repr"], "--data", s["data"], *evals, "--out", str(out), "--scale", s["scale"], "--no-progress",
         *s["overrides"]])
    rec = json.loads(out.read_text())
    metrics = {split: flat_metrics(m) for split, m in rec["metrics"].items()}
    b = rec["backbone"]
    return {"backbone": {k: b.get(k) for k in ("arch", "width", "norm", "input_pool", "init", "method", "frames")},
            "n_images": rec["n_images"], "feature_dims": rec["feature_dims"], "metrics": metrics,
            "probe_seconds": rec["seconds"]}


# ----------------------------------------------------------------------------- the report


def _values(res, nodes: list[str], split: str, key: str) -> list[tuple[int, float]]:
    """(seed, value) of the finished probe nodes."""
    out = []
    for seed, name in enumerate(nodes):
        r = res.nodes.get(name)
        v = (r["summary"]["metrics"].get(split) or {}).get(key) if r else None
        if v is not None:
            out.append((seed, float(v)))
    return out


def _fmt(v: float | None, percent: bool, sign: bool = False) -> str:
    if v is None:
        return "—"
    v = 100 * v if percent else v
    return f"{v:+.1f}" if percent and sign else f"{v:.1f}" if percent else f"{v:+.3f}" if sign else f"{v:.3f}"


def probe_section(res) -> list[str]:
    """The report's frozen-probe table: one row per representation, mean ± std over seeds of each
    probe on the Train and Test Split evaluation sets, and each one's paired difference to the
    random initialisation."""
    probes = {p["representation"]: p for p in res.plan.get("probes") or []}
    seeds = res.plan["seeds"]
    lines = [f"## P: {TITLE}", "",
             "*These probes are alp's addition, not the paper's: the paper only fine-tunes. Each representation's "
             "backbone is frozen and linear heads are fitted on its features (`alp probe`, docs/stage2.md): "
             "per-pixel depth, per-category object presence and a coarse semantic map (background and the 8 "
             "categories). Every representation's heads are fitted on the same images, `eval/probe` (a "
             f"collect-eval set of the train scenes, seed {PROBE_DATA_SEED}), and scored on the Train Split and "
             "Test Split evaluation sets, which they never see. Depth RMSE in metres (lower is better); presence "
             "mean AP and semantic mIoU in percent (higher is better). From Scratch is a random initialisation "
             "drawn from the seed.*", ""]
    if not probes:
        return lines + ["(no representation to probe in these tables)", ""]
    head = ["Representation", *(f"{split.title()} {title}" for split in SPLITS for _, title, _, _ in COLUMNS), "note"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for rep, p in probes.items():
        cells = [p["label"]]
        for split in SPLITS:
            for key, _, percent, _ in COLUMNS:
                vals = [v for _, v in _values(res, p["probe"], split, key)]
                m, sd = mean_std(vals)
                cell = _fmt(m, percent) + (f" ± {_fmt(sd, percent)}" if sd is not None else "")
                cells.append(cell + (f" ({len(vals)}/{seeds})" if vals and len(vals) < seeds else ""))
        note = "" if p["status"] == "ok" else p["status"]
        if p["status"] == "ok" and not any(n in res.nodes for n in p["probe"]):
            note = "not run yet (or failed: see the time section)"
        lines.append("| " + " | ".join(cells + [note.replace("|", "/")]) + " |")
    base = []
    for split in SPLITS:
        vals = [v for p in probes.values() for _, v in _values(res, p["probe"], split, "depth_rmse_mean_baseline")]
        if vals:
            base.append(f"{split.title()} Split {sum(vals) / len(vals):.3f} m")
    if base:
        lines += ["", "Predicting the fit set's mean depth everywhere: " + ", ".join(base) + "."]
    lines += ["", *_against_scratch(res, probes), ""]
    return lines


def _against_scratch(res, probes: dict) -> list[str]:
    """Each representation minus the random initialisation, seed by seed (+ = better)."""
    if "scratch" not in probes:
        return []
    out = []
    for rep, p in probes.items():
        if rep == "scratch":
            continue
        parts = []
        for split in SPLITS:
            for key, title, percent, higher in COLUMNS:
                mine = dict(_values(res, p["probe"], split, key))
                ref = dict(_values(res, probes["scratch"]["probe"], split, key))
                diffs = [(mine[s] - ref[s]) * (1 if higher else -1) for s in sorted(set(mine) & set(ref))]
                if not diffs:
                    continue
                m, sd = mean_std(diffs)
                parts.append(f"{split} {title.split(' (')[0]} {_fmt(m, percent, sign=True)}"
                             + (f" ± {_fmt(sd, percent)}" if sd is not None else "")
                             + f" ({sum(d > 0 for d in diffs)}/{len(diffs)} seeds better)")
        if parts:
            out.append(f"  - {p['label']} vs From Scratch (+ = {p['label']} better): " + "; ".join(parts))
    return ["**Against the random initialisation** (paired by seed; mean ± std of the differences):", "", *out] \
        if out else []
