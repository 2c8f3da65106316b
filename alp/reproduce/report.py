"""``report.md`` (and ``report.html``) from the small results of a grid.

Everything here reads the results directory only (``docs/results-SCALE/``): ``plan.json``
(tables, rows and their status, nodes), ``nodes/*.json`` (each finished node's result),
``figures/`` and ``paper_results.csv``. So ``alp reproduce --report-only`` rebuilds the same
report from committed files, without the cache. The part above "Time and machine" depends
on the numbers only; that section says how long each node took, where, and what the last
run did.
"""
from __future__ import annotations

import csv
import json
import os
import shutil
import sys
from pathlib import Path

from alp.fileio import atomic_write_text
from alp.reproduce import tables as T
from alp.reproduce.stats import mean_std

TIMING_HEADING = "## Time and machine"
APPENDIX_CSV = Path(__file__).parent / "paper_appendix.csv"
# A copy of ../shared/paper/results.csv for installs without the project's shared/ folder.
PACKAGED_CSV = Path(__file__).parent / "paper_results.csv"
PAPER_CSV_NAME = "paper_results.csv"


def flat(name: str) -> str:
    return name.replace("/", "__").replace("@", "_on_")


# ----------------------------------------------------------------------------- results dir


def find_paper_csv() -> Path | None:
    """``$ALP_PAPER_RESULTS``, or the project's ``../shared/paper/results.csv`` beside the checkout."""
    env = os.environ.get("ALP_PAPER_RESULTS")
    if env:
        return Path(env)
    p = Path(__file__).resolve().parents[3] / "shared" / "paper" / "results.csv"
    return p if p.is_file() else None


def sync_node(name: str, node: dict, cache: Path, results: Path, keep_published: bool = False) -> bool:
    """Copy one finished node's result and files from the cache into ``results``; False if unfinished.

    ``keep_published``: a node that ``results`` already holds under the same key stays as it is.
    The same key can give other numbers on another machine (docs/results-cpu.md), and rows of the
    published seed were fine-tuned on the published node, not on this cache's rerun of it."""
    from alp.reproduce.node import read_result, write_json

    published = results / "nodes" / f"{flat(name)}.json"
    if keep_published and published.is_file():  # checked first: a kept node needs no cache read
        try:
            pub = json.loads(published.read_text())
        except (OSError, ValueError):
            pub = None  # unreadable: replace it
        if isinstance(pub, dict) and pub.get("key") == node["key"]:
            note_rerun(name, pub, read_result(cache / node["dir"], node["key"]), published)
            return True
    res = read_result(cache / node["dir"], node["key"])
    if res is None:
        return False
    (results / "nodes").mkdir(parents=True, exist_ok=True)
    (results / "figures").mkdir(parents=True, exist_ok=True)
    for f in res.get("files", []):
        src = cache / node["dir"] / f
        if src.is_file():
            shutil.copyfile(src, results / "figures" / f"{flat(name)}-{f}")
    write_json(res, results / "nodes" / f"{flat(name)}.json")
    return True


def note_rerun(name: str, pub: dict, res: dict | None, published: Path) -> None:
    """Record in a kept published node that this cache reran it (a later session needed its files
    for a node not yet published), and whether the rerun's summary matched. A pretraining that
    reruns differently would pair the new fine-tunes with other data than the published ones, so a
    mismatch is also said on stderr, and the rerun's summary is kept in its entry of ``reruns``."""
    from alp.reproduce.node import write_json

    if res is None or res.get("finished") in (pub.get("finished"), *[r.get("finished") for r in pub.get("reruns", [])]):
        return  # not rerun here, or recorded already
    same = res.get("summary") == pub.get("summary")
    entry = {"finished": res.get("finished"), "machine": res.get("machine"), "same_summary": same}
    if not same:  # what the nodes run on the rerun read (its dataset counts, coverage), kept beside the published one
        entry["summary"] = res.get("summary")
    pub.setdefault("reruns", []).append(entry)
    write_json(pub, published)
    if not same:
        print(f"alp reproduce: warning: {name} reran under its published key, but its summary differs from the "
              f"published one; nodes run on the rerun read other files than the published ones did"
              f"{_bf16_difference(pub.get('machine') or {}, res.get('machine') or {})}",
              file=sys.stderr, flush=True)


def _attempts_cell(r: dict) -> str:
    """How many attempts a node's record counts; "—" for a record from before they were counted,
    whose seconds are those of its last attempt only."""
    return str(r["attempts"]) if "attempts" in r else "—"


def _bf16_words(flags: tuple | None) -> str:
    """A machine's native bf16 flags for the report's "Machines" line (``None``: a record from
    before ``machine()`` listed them)."""
    if flags is None:
        return "bf16 flags not recorded"
    return f"native bf16: {', '.join(flags)}" if flags else "no native bf16 (speed.bf16 runs fp32)"


def _bf16_difference(published: dict, rerun: dict) -> str:
    """A clause naming the likely cause of a differing rerun when the two machines' native bf16
    flags differ (``speed.bf16`` then ran one update in bf16 and the other in fp32); else empty.
    Records from before the flags were recorded say nothing."""
    if "bf16" not in published or "bf16" not in rerun or published["bf16"] == rerun["bf16"]:
        return ""
    flags = lambda m: ", ".join(m["bf16"]) or "none"  # noqa: E731
    return (f" (the published machine's native bf16 flags: {flags(published)}; this one's: {flags(rerun)}; "
            "with speed.bf16 one update ran in bf16 and the other in fp32)")


def merge_plans(results: Path, new: dict) -> dict:
    """The plan to publish under ``--keep-published``: ``new``, plus the tables, rows, probes, methods
    and nodes of the plan published in ``results`` that ``new`` does not hold, so that running one row (``--only
    T1 --methods rnd``) does not drop the other published rows from the report. ``new`` wins where
    both hold an entry. A published plan of another scale or seed count is not merged: its rows'
    per-seed entries would not match."""
    published = _read_json(results / "plan.json")
    if not isinstance(published, dict) or (published.get("scale"), published.get("seeds")) != (new["scale"], new["seeds"]):
        return new

    def by_label(old: list, fresh: list) -> list:  # the published order, new rows replacing theirs
        fresh_by = {r["label"]: r for r in fresh}
        out = [fresh_by.pop(r["label"], r) for r in old if isinstance(r, dict) and "label" in r]
        return out + list(fresh_by.values())

    order = list(T.TABLES)
    tables = sorted({*published.get("tables", []), *new["tables"]},
                    key=lambda t: order.index(t) if t in order else len(order))
    rows = {t: by_label(published.get("rows", {}).get(t, []), new["rows"].get(t, [])) for t in tables}
    return {**new, "tables": tables, "rows": rows, "probes": by_label(published.get("probes", []), new["probes"]),
            "methods": {**published.get("methods", {}), **new["methods"]},
            "nodes": {**published.get("nodes", {}), **new["nodes"]}}


def sync_results(plan_json: dict, cache: Path, results: Path, run: dict | None = None,
                 keep_published: bool = False) -> None:
    """Copy each finished node's result into ``results``, with the plan (and the last run's summary)."""
    from alp.reproduce.node import write_json

    results.mkdir(parents=True, exist_ok=True)
    for name, n in plan_json["nodes"].items():
        sync_node(name, n, cache, results, keep_published)
    write_json(plan_json, results / "plan.json")
    if run is not None:
        write_json(run, results / "run.json")
    src = find_paper_csv()
    shutil.copyfile(src if src is not None and src.is_file() else PACKAGED_CSV, results / PAPER_CSV_NAME)


def load_paper(results: Path) -> dict:
    """(table, representation, data, split, csv task) -> value, from the paper's CSVs."""
    out = {}
    for p in (results / PAPER_CSV_NAME, find_paper_csv(), PACKAGED_CSV, APPENDIX_CSV):
        if p is None or not Path(p).is_file():
            continue
        with open(p, newline="") as f:
            for r in csv.DictReader(f):
                k = (r["table"], r["representation"], r["downstream_data"], r["split"], r["task"])
                out.setdefault(k, float(r["value"]))
    return out


def _read_json(path: Path) -> dict | None:
    """A results file's JSON object, or None if it is absent or damaged."""
    try:
        obj = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return obj if isinstance(obj, dict) else None


class Results:
    def __init__(self, results: Path):
        self.dir = Path(results)
        if not (self.dir / "plan.json").is_file():
            from alp.errors import UserError
            raise UserError(f"{self.dir} holds no plan.json: run `alp reproduce` first (it writes the results there)")
        try:
            self.plan = json.loads((self.dir / "plan.json").read_text())
            self.plan["nodes"]
        except (ValueError, KeyError, TypeError) as e:
            from alp.errors import UserError
            raise UserError(f"{self.dir / 'plan.json'} is damaged ({type(e).__name__}); rerun `alp reproduce` "
                            "without --report-only to write it again") from None
        self.nodes: dict[str, dict] = {}
        for name in self.plan["nodes"]:
            res = _read_json(self.dir / "nodes" / f"{flat(name)}.json")  # a damaged one counts as absent
            if res and res.get("key") == self.plan["nodes"][name]["key"]:
                self.nodes[name] = res
        self.run = _read_json(self.dir / "run.json") or {}
        self.paper = load_paper(self.dir)

    def figure(self, name: str, file: str) -> str | None:
        rel = f"figures/{flat(name)}-{file}"
        return rel if name in self.nodes and (self.dir / rel).is_file() else None

    def values(self, row: dict, column: str, splits: tuple[str, ...] = T.SPLITS) -> dict[str, list[float]]:
        """split -> our values over seeds of one row and column."""
        task, key, _, _ = T.COLUMNS[column]
        out: dict[str, list[float]] = {s: [] for s in splits}
        for s in range(self.plan["seeds"]):
            for split in splits:
                res = self.nodes.get(row["evaluate"].get(f"{task}/{split}/{s}", ""))
                v = res["summary"]["metrics"].get(key) if res else None
                if v is not None:
                    out[split].append(float(v))
        return out


    def by_seed(self, row: dict, column: str, split: str) -> dict[int, float]:
        """seed -> our value of one row, column and split (seeds that finished only)."""
        task, key, _, _ = T.COLUMNS[column]
        out = {}
        for s in range(self.plan["seeds"]):
            res = self.nodes.get(row["evaluate"].get(f"{task}/{split}/{s}", ""))
            v = res["summary"]["metrics"].get(key) if res else None
            if v is not None:
                out[s] = float(v)
        return out

    def per_category(self, row: dict, split: str) -> dict[int, dict[str, float]]:
        """seed -> {category: box AP50} of one detection row and split (seeds that finished only)."""
        out = {}
        for s in range(self.plan["seeds"]):
            res = self.nodes.get(row["evaluate"].get(f"detect/{split}/{s}", ""))
            cats = (res or {}).get("summary", {}).get("metrics", {}).get("box_ap50_per_category")
            if cats:
                out[s] = {k: float(v) for k, v in cats.items() if v is not None}
        return out

    def interval(self, row: dict, column: str, split: str) -> tuple[float, float] | None:
        """Seed 0's per-image bootstrap 95 % interval of this cell, where its evaluation recorded one."""
        task, key, _, _ = T.COLUMNS[column]
        res = self.nodes.get(row["evaluate"].get(f"{task}/{split}/0", ""))
        ci = (res or {}).get("summary", {}).get("metrics", {}).get("bootstrap", {}).get(key)
        return (float(ci[0]), float(ci[1])) if ci else None


# ----------------------------------------------------------------------------- numbers


def paired(a: dict[int, float], b: dict[int, float], sign: int) -> dict | None:
    """Paired differences ``sign * (a_s - b_s)`` over the seeds both finished: their mean, std
    (None for one seed) and the seeds. Seed s of two rows shares its data, fine-tune seed, data
    order and augmentation draws (only the initial weights differ), so the pair is the unit."""
    seeds = sorted(set(a) & set(b))
    if not seeds:
        return None
    d = [sign * (a[s] - b[s]) for s in seeds]
    m, sd = mean_std(d)
    return {"mean": m, "std": sd, "diffs": d, "seeds": seeds}


def _fmt(v: float | None, column: str, paper: bool = False) -> str:
    """Ours to 0.1 AP50 / 1 mm; the paper's as printed there (0.01 AP50)."""
    if v is None:
        return "—"
    return f"{v:.3f}" if column == "DepEst" else f"{v:.2f}" if paper else f"{v:.1f}"


def _cell(v: list[float], column: str, seeds: int) -> str:
    m, sd = mean_std(v)
    if m is None:
        return "—"
    s = _fmt(m, column) + (f" ± {_fmt(sd, column)}" if sd is not None else "")
    return s + (f" ({len(v)}/{seeds})" if len(v) < seeds else "")


def _paper_value(res: Results, table: T.Table, row: T.Row, split: str, column: str) -> float | None:
    t, rep, data = row.paper
    return res.paper.get((t, rep, data, split, T.COLUMNS[column][2]))


def table_section(res: Results, table: T.Table) -> list[str]:
    rows = res.plan["rows"].get(table.id, [])
    seeds = res.plan["seeds"]
    head = ["Method"]
    for split in table.splits:
        for c in table.columns:
            head += [f"{T.SPLIT_LABELS[split]} {c}", "paper"] if table.paper else [f"{T.SPLIT_LABELS[split]} {c}"]
    lines = [f"## {table.id}: {table.title}", ""]
    if table.note:
        lines += [f"*{table.note}*", ""]
    lines += ["| " + " | ".join(head + ["note"]) + " |", "|" + "---|" * (len(head) + 1)]
    by_label = {r.label: r for r in table.rows}
    for entry in rows:
        row = by_label[entry["label"]]
        cells = [entry["label"]]
        vals = {c: res.values(entry, c, table.splits) for c in table.columns}
        for split in table.splits:
            for c in table.columns:
                ci = res.interval(entry, c, split)
                dec = 3 if c == "DepEst" else 1
                # the interval is seed 0's alone: beside a mean over seeds it says whose it is
                tag = "seed 0 " if len(vals[c][split]) > 1 else ""
                cells.append(_cell(vals[c][split], c, seeds)
                             + (f" {tag}[{ci[0]:.{dec}f}, {ci[1]:.{dec}f}]" if ci else ""))
                if table.paper:
                    cells.append(_fmt(_paper_value(res, table, row, split, c), c, paper=True))
        note = "" if entry["status"] == "ok" else entry["status"]
        if entry["status"] == "ok" and not any(vals[c][s] for c in table.columns for s in table.splits):
            note = "not run yet (or failed: see the time section)"
        cells.append(note.replace("|", "/"))
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", *ordering_lines(res, table, rows), ""] if table.comparisons else [""]
    return lines


def category_section(res: Results) -> list[str]:
    """Box AP50 per category for every comparison of the detection tables (after the tables, so
    that they stay short)."""
    body = []
    for tid in res.plan["tables"]:
        table = T.TABLES[tid]
        if "ObjDet" in table.columns and table.comparisons:
            body += category_lines(res, table, res.plan["rows"].get(tid, []))
    if not body:
        return []
    return ["## Per category: where each comparison's detection difference comes from", "",
            "*Box AP50 of each category, mean over the seeds that both rows finished; the difference is paired "
            "by seed, ± its std over seeds. A category's AP50 rests on its own instances only (the evaluation "
            "sets' counts are shown), so a rare category's difference is noisier than the table's.*", "", *body]


def category_lines(res: Results, table: T.Table, rows: list[dict]) -> list[str]:
    """Box AP50 per category for each of ``table``'s comparisons: which objects a difference comes from."""
    entries = {e["label"]: e for e in rows}
    counts = {split: ((res.nodes.get(f"eval/{split}") or {}).get("summary", {}).get("objects_per_category") or {})
              for split in table.splits}
    out: list[str] = []
    for a, b in table.comparisons:
        if a not in entries or b not in entries:
            continue
        per = {split: (res.per_category(entries[a], split), res.per_category(entries[b], split))
               for split in table.splits}
        cats = sorted({c for pa, pb in per.values() for d in (*pa.values(), *pb.values()) for c in d})
        if not cats or not any(set(pa) & set(pb) for pa, pb in per.values()):
            continue
        head = ["category"]
        for split in table.splits:
            lab = T.SPLIT_LABELS[split]
            head += [f"{lab} instances", f"{lab} {a}", f"{lab} {b}", f"{lab} {a} − {b}"]
        out += [f"**{table.id}: {a} against {b}**", "",
                "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for c in cats:
            cells = [c]
            for split in table.splits:
                pa, pb = per[split]
                both = {s for s, d in pa.items() if c in d} & {s for s, d in pb.items() if c in d}
                va, vb = {s: pa[s][c] for s in both}, {s: pb[s][c] for s in both}
                pr = paired(va, vb, 1)
                ma, mb = mean_std(list(va.values()))[0], mean_std(list(vb.values()))[0]
                diff = "—" if pr is None else f"{pr['mean'] if abs(pr['mean']) >= 0.05 else 0.0:+.1f}" + (f" ± {pr['std']:.1f}" if pr["std"] else "") + \
                    (f" ({len(pr['seeds'])} seeds)" if len(pr["seeds"]) > 1 else "")
                cells += [str(counts[split].get(c, "—")), _fmt(ma, "ObjDet"), _fmt(mb, "ObjDet"), diff]
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    return out


def ordering_lines(res: Results, table: T.Table, rows: list[dict]) -> list[str]:
    """Whether each of the paper's comparisons held here, per column, against the seed spread."""
    by_label = {r.label: r for r in table.rows}
    entries = {e["label"]: e for e in rows}
    held = total = beyond = ties = 0
    details = []
    comparisons: list[dict] = []
    for a, b in table.comparisons:
        if a not in entries or b not in entries:
            continue
        parts = []
        for split in table.splits:
            for c in table.columns:
                sign = 1 if T.COLUMNS[c][3] else -1
                pa, pb = (_paper_value(res, table, by_label[x], split, c) for x in (a, b))
                va, vb = res.values(entries[a], c, table.splits)[split], res.values(entries[b], c, table.splits)[split]
                ma, sa = mean_std(va)
                mb, sb = mean_std(vb)
                pr = paired(res.by_seed(entries[a], c, split), res.by_seed(entries[b], c, split), sign)
                if pa is None or pb is None or ma is None or mb is None or pr is None:
                    continue
                # Over the seeds both rows finished: while seeds land one by one, a difference of the
                # rows' own means would set one seed of a row against two of the other.
                d_ours, d_paper = pr["mean"], sign * (pa - pb)
                total += 1
                ok = (d_ours > 0) == (d_paper > 0) and d_ours != 0
                held += ok
                ties += d_ours == 0
                spread = pr["std"] if pr and pr["std"] else None  # the paired differences' spread over seeds
                if spread and abs(pr["mean"]) > 2 * spread:
                    beyond += 1
                dec = 3 if c == "DepEst" else 1
                if len(pr["seeds"]) > 1:
                    same = sum((x > 0) == (d_paper > 0) and x != 0 for x in pr["diffs"])
                    sp = (f" ± {pr['std']:.{dec}f} paired over {len(pr['seeds'])} seeds, the paper's sign in "
                          f"{same}/{len(pr['seeds'])}")
                elif max(len(va), len(vb)) > 1:  # one row is ahead: say which seed the difference is
                    sp = f" (seed {pr['seeds'][0]} only, the one both rows finished)"
                else:
                    sp = ""
                comparisons.append({"a": a, "b": b, "split": split, "column": c, "ours": d_ours, "paper": d_paper,
                                    "std": spread, "diffs": pr["diffs"]})
                parts.append(f"{split} {c} {d_ours:+.{dec}f}{sp} "
                             f"(paper {d_paper:+.{dec}f})"
                             f"{'' if ok else ' =' if d_ours == 0 else ' ✗'}")
        if parts:
            details.append(f"  - {a} vs {b} (+ = {a} better): " + "; ".join(parts))
    if not total:
        return ["**Paper's ordering:** nothing to compare yet (rows missing on this scale)."]
    spread_note = (f"{beyond} of {total} mean paired differences exceed 2 std of the paired differences"
                   if res.plan["seeds"] > 1 else "one seed: no spread to judge the margins by")
    tie_note = f", {ties} tied (=)" if ties else ""
    fig = comparison_figure(res, table, comparisons)
    return [f"**Paper's ordering:** held in {held} of {total} comparisons (column by column{tie_note}, "
            f"✗ reversed; {spread_note}).",
            "", *details, *(["", f"![{table.id}: our paired differences beside the paper's]({fig})"] if fig else [])]


def comparison_figure(res: Results, table: T.Table, comparisons: list[dict]) -> str | None:
    """``figures/compare-TID.png``: each comparison's mean paired difference (error bar: the std
    of the paired differences over seeds; dots: each seed) beside the paper's margin, one panel
    per metric. Returns the path relative to the results dir, or None with nothing to draw."""
    if not comparisons:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = list(dict.fromkeys(c["column"] for c in comparisons))
    fig, axes = plt.subplots(1, len(cols), figsize=(4.2 * len(cols), 0.5 + 0.45 * len(comparisons) / len(cols) + 1.2),
                             squeeze=False)
    for ax, col in zip(axes[0], cols):
        cs = [c for c in comparisons if c["column"] == col]
        ys = range(len(cs))
        for y, c in zip(ys, cs):
            ax.errorbar(c["ours"], y, xerr=c["std"] or 0, fmt="o", color="C0", capsize=3,
                        label="ours (mean ± std of paired diffs)" if y == 0 else None)
            ax.scatter(c["diffs"], [y] * len(c["diffs"]), s=8, color="C0", alpha=0.4)
            ax.scatter([c["paper"]], [y], marker="D", color="C3", label="paper" if y == 0 else None)
        ax.axvline(0, color="k", lw=0.8)
        ax.set_yticks(list(ys), [f"{c['a']} − {c['b']}, {c['split']}" for c in cs], fontsize=7)
        unit = "m, + = better" if col == "DepEst" else "AP50 points"
        ax.set(title=col, xlabel=f"difference ({unit})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, loc="best")
    fig.suptitle(f"{table.id}: the paper's comparisons, ours beside its margins", fontsize=9)
    fig.tight_layout()
    rel = f"figures/compare-{table.id}.png"
    (res.dir / "figures").mkdir(parents=True, exist_ok=True)
    from alp.fileio import atomic_path

    with atomic_path(res.dir / rel, unique=True) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    return rel


# ----------------------------------------------------------------------------- other sections


def methods_section(res: Results) -> list[str]:
    lines = ["## Each method's data and exploration", "",
             "Coverage: share of reachable floor near the path, on fixed test-scene episodes of the final policy "
             "(`alp eval-policy`), and over the training episodes. Objects: labelled instances in the method's "
             "dataset.", "",
             "| Method | test coverage (eval-policy) | training coverage | labelled images | objects per image "
             "| images with objects |", "|---|---|---|---|---|---|"]
    figs = []
    for name, m in res.plan["methods"].items():
        pol = [res.nodes[n]["summary"]["coverage_mean"] for n in m["policy"] if n in res.nodes]
        pre = [res.nodes[n]["summary"] for n in m["pretrain"] if n in res.nodes]
        tr = [p["training_coverage"]["mean"] for p in pre if p.get("training_coverage")]
        ds = [p["dataset"] for p in pre if p.get("dataset")]

        def ms(v, f=".3f"):
            mm, sd = mean_std(v)
            return "—" if mm is None else format(mm, f) + (f" ± {format(sd, f)}" if sd is not None else "")
        lines.append(f"| {m['label']} | {ms(pol)} | {ms(tr)} | {ms([d['images'] for d in ds], '.0f')} | "
                     f"{ms([d['objects_per_image'] for d in ds if d['objects_per_image'] is not None], '.2f')} | "
                     f"{ms([d['images_with_objects'] for d in ds], '.0f')} |")
        # Methods trained on another run's frames (SimCLR, CPC) have no policy node.
        for nodes, file, what in ((m["policy"], "policy.png", "trajectories on test episodes"),
                                  (m["pretrain"], "learning.png", "learning curves"),
                                  (m["pretrain"], "trajectories_training.png", "latest training episodes")):
            f = res.figure(nodes[0], file) if nodes else None
            if f:
                figs.append(f"![{m['label']}: {what}]({f})")
    lines += ["", "### Trajectory maps and learning curves (seed 0)", ""]
    lines += [f"{f}\n" for f in figs] or ["(none yet)"]
    return lines


def predictions_section(res: Results) -> list[str]:
    lines = ["## Example predictions (Test Split, seed 0)", ""]
    seen = set()
    for tid in res.plan["tables"]:
        for entry in res.plan["rows"].get(tid, []):
            for task in ("detect", "depth"):
                node = entry["evaluate"].get(f"{task}/test/0")
                if not node or node in seen:
                    continue
                seen.add(node)
                f = res.figure(node, "predictions.png")
                if f:
                    what = f"{task}: {T.representation_label(entry['representation'])} on " \
                           f"{T.METHODS[entry['data']].label} data"
                    lines.append(f"![{what}]({f})\n")
    return lines if len(lines) > 2 else lines + ["(none yet)"]


def seed_cost_lines(res: Results, cores: int) -> list[str]:
    """What a seed costs in CPU time (all attempts), seed by seed, with how many of its planned
    nodes have finished: while seeds land one by one, a total divided by the seeds with any
    finished node (as this line once did) priced a half-run seed as a whole one."""
    from collections import Counter

    from alp.reproduce.node import node_seed  # -1: a node the seeds share (the evaluation sets)

    planned = Counter(node_seed(n) for n in res.plan["nodes"])
    done = Counter(node_seed(n) for n in res.nodes)
    spent: dict[int, float] = {}
    for name, r in res.nodes.items():
        s = node_seed(name)
        spent[s] = spent.get(s, 0.0) + float(r.get("cpu_seconds_all_attempts", r.get("cpu_seconds")) or 0.0)
    shared = spent.pop(-1, 0.0)
    if not spent:
        return []
    parts = [f"seed {s} {spent[s] / 60:.0f} min ({done[s]} of {planned.get(s, done[s])} of its nodes"
             f"{'' if done[s] >= planned.get(s, 0) else ' so far'})" for s in sorted(spent)]
    line = (f"CPU time by seed, all attempts counted: {'; '.join(parts)}. The nodes the seeds share (the "
            f"evaluation sets): {shared / 60:.0f} min.")
    full = [spent[s] for s in spent if done[s] >= planned.get(s, 0)]
    if full:
        per = sum(full) / len(full)
        line += (f" A finished seed costs {per / 60:.0f} min (mean over {len(full)}), i.e. at least "
                 f"{per / 60 / cores:.0f} min of wall time with all {cores} cores busy (wall times above "
                 "include waiting for cores shared with other jobs).")
    else:
        line += " No seed has finished all of its nodes yet."
    return [line]


def _bf16_flags(mc: dict) -> tuple | None:
    """A node record's machine's native bf16 flags; None for a record from before they were listed."""
    return tuple(mc["bf16"]) if isinstance(mc.get("bf16"), list) else None


def _machine_words(mc: dict) -> str:
    return f"{mc.get('host')} ({mc.get('cpu')}, {_bf16_words(_bf16_flags(mc))})"


def rerun_lines(res: Results) -> list[str]:
    """The published nodes that a later cache reran to another summary (``note_rerun``), and which
    of the nodes that read them started after that rerun, so read its files and not the published
    ones: a row fine-tuned on both pairs two draws of one pretraining (another CPU's bf16, say)."""
    lines = []
    for name, r in res.nodes.items():
        reruns = sorted(r.get("reruns", []), key=lambda e: str(e.get("finished")))
        for i, e in enumerate(reruns):
            if e.get("same_summary", True):
                continue
            until = reruns[i + 1]["finished"] if i + 1 < len(reruns) else None
            readers = [n for n, d in res.plan["nodes"].items() if name in d.get("deps", []) and n in res.nodes
                       and str(res.nodes[n].get("started")) >= str(e["finished"])
                       and (until is None or str(res.nodes[n].get("started")) < str(until))]
            lines.append(f"- {name}: published from {_machine_words(r.get('machine') or {})}, finished "
                         f"{r.get('finished')}; rerun on {_machine_words(e.get('machine') or {})}, finished "
                         f"{e['finished']}, with another summary. Read the rerun: "
                         f"{', '.join(readers) if readers else 'no finished node'}.")
    if not lines:
        return []
    return ["", "Reruns with another result (a session whose cache was gone reran a published node that an "
                "unfinished node needed; the nodes listed read that rerun, the others the published run; "
                "each rerun's summary is in its published file, under `reruns`):", "", *lines]


def timing_section(res: Results) -> list[str]:
    kinds: dict[str, list[float]] = {}
    cpu: dict[str, list[float]] = {}
    machines = {}
    for r in res.nodes.values():
        # A node cut short and resumed costs every attempt (records before the ledger: the last only).
        kinds.setdefault(r["kind"], []).append(r.get("seconds_all_attempts", r["seconds"]))
        if r.get("cpu_seconds") is not None:  # results before this field existed have none
            cpu.setdefault(r["kind"], []).append(r.get("cpu_seconds_all_attempts", r["cpu_seconds"]))
        mc = r.get("machine", {})
        # The bf16 flags are part of a machine's identity here: hosts of one name and CPU model
        # ("AMD EPYC") differ in them, and with speed.bf16 that changes a pretraining's numbers.
        key = (mc.get("host"), mc.get("cpu"), mc.get("cores"), mc.get("gpu"), _bf16_flags(mc))
        machines[key] = machines.get(key, 0) + 1
    lines = [TIMING_HEADING, "", "| part | nodes | wall total (s) | mean wall per node (s) | CPU total (s) |",
             "|---|---|---|---|---|"]
    for k in ("eval", "pretrain", "policy", "finetune", "evaluate", "probe"):
        if k in kinds:
            v, c = kinds[k], cpu.get(k, [])
            lines.append(f"| {k} | {len(v)} | {sum(v):.0f} | {sum(v) / len(v):.1f} | "
                         f"{f'{sum(c):.0f}' if c else '—'} |")
    lines.append(f"| all | {sum(len(v) for v in kinds.values())} | {sum(sum(v) for v in kinds.values()):.0f} | | "
                 f"{sum(sum(v) for v in cpu.values()):.0f} |")
    cores = {c for _, _, c, _, _ in machines if c}
    if cpu and len(cores) == 1:
        lines += ["", *seed_cost_lines(res, min(cores))]
    lines += ["", "Machines: " + "; ".join(f"{h} ({cpu}, {c} cores{', ' + g if g else ''}, {_bf16_words(b)}): "
                                            f"{n} node(s)" for (h, cpu, c, g, b), n in machines.items())
              if machines else "Machines: —"]
    lines += rerun_lines(res)
    if res.run:
        lines += ["", f"Last run: {len(res.run.get('executed', []))} nodes run, {len(res.run.get('cached', []))} "
                      f"from the cache, {len(res.run.get('failed', {}))} failed, {len(res.run.get('skipped', []))} "
                      f"skipped, {res.run.get('seconds', 0):.0f} s wall (jobs {res.run.get('jobs')}, "
                      f"launcher {res.run.get('launcher')})."]
        for n, msg in res.run.get("failed", {}).items():
            lines.append(f"- failed: {n}: {msg}")
    lines += ["", "<details><summary>Every node</summary>", "",
              "| node | seconds (all attempts) | attempts | finished | host |", "|---|---|---|---|---|"]
    for name in res.plan["nodes"]:
        r = res.nodes.get(name)
        lines.append(f"| {name} | {r.get('seconds_all_attempts', r['seconds']):.1f} | {_attempts_cell(r)} | "
                     f"{r['finished']} | {r['machine'].get('host')} |" if r else f"| {name} | not finished | | | |")
    lines += ["", "Attempts: a node cut short (a session's end, a kill) and resumed costs every attempt; "
                  "\"—\" marks a record from before attempts were counted, whose seconds are its last attempt's.",
              "", "</details>", ""]
    return lines


# What each scale's numbers are for, as the report's first lines and ``alp reproduce``'s last ones.
# ANSWER_SCALE names the scale sized to answer the paper's question (docs/calibration.md chose its
# recipe, issue 28); None would mean that no scale is yet.
ANSWER_SCALE: str | None = "cpu-long"
REFERENCE_REPORT = "docs/results-cpu/report.md"  # the committed 3-seed grid until then


def scale_note(scale: str) -> str:
    """One paragraph: what a report at ``scale`` can and cannot say, and where the real numbers are."""
    if ANSWER_SCALE is None:
        where = ("No scale answers the paper's question on 2 CPU cores yet: `docs/calibration.md` is choosing the "
                 f"recipe. The committed 3-seed cpu grid, `{REFERENCE_REPORT}` in the source tree, is the reference "
                 "so far; its detectors sit at 2-4 AP50, too low to tell the representations apart.")
    else:
        where = (f"The scale that answers the paper's question on 2 CPU cores is {ANSWER_SCALE}, with the recipe "
                 f"that `docs/calibration.md` measured (`docs/results-{ANSWER_SCALE}.md`); its committed report, "
                 f"`docs/results-{ANSWER_SCALE}/report.md` in the source tree, fills in as its seeds finish.")
    if scale == "smoke":
        return ("**The smoke scale is a pipeline check, not a result.** Every node ran (evaluation sets, 512-frame "
                "pretraining runs, 30-step fine-tunes of tiny models, evaluations), so the code path works end to "
                "end; detectors this small and this short score near 0 on held-out images, by design. The CHECK "
                "table is the exception: a detector fine-tuned longer on one run's few labelled images and scored "
                "on those same images, which must be well above 0 if Stage 2 learns at all. " + where)
    if scale == ANSWER_SCALE:
        return f"The {scale} scale is the one sized to answer the paper's question on 2 CPU cores (docs/calibration.md)."
    return where


def build_report(results: Path) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` into ``results``; returns their paths."""
    res = Results(results)
    p = res.plan
    done = len(res.nodes)
    lines = [f"# alp reproduce: scale {p['scale']}, {p['seeds']} seed(s)", "", scale_note(p["scale"]), "",
             f"Tables {', '.join(p['tables'])}; {done} of {len(p['nodes'])} nodes finished. Ours: mean ± std over "
             "seeds (a count in brackets when fewer seeds finished); [a, b]: the per-image bootstrap 95 % interval of "
             "seed 0's evaluation, how far the evaluation set's sample alone moves one seed's number (marked "
             "\"seed 0\" beside a mean over seeds); paper: the paper's number. AP50 in percent, "
             "depth RMSE in metres (lower is better).", ""]
    for tid in p["tables"]:
        if T.TABLES[tid].probes:  # alp's frozen probes, not the paper's (alp.reproduce.probes)
            from alp.reproduce.probes import probe_section

            lines += probe_section(res)
        else:
            lines += table_section(res, T.TABLES[tid])
    lines += category_section(res) + methods_section(res) + [""] + predictions_section(res) + [""] + timing_section(res)
    text = "\n".join(lines)
    md = Path(results) / "report.md"
    _write(md, text)
    html = Path(results) / "report.html"
    import markdown  # a dependency of TensorBoard, so always installed with alp

    body = markdown.markdown(text, extensions=["tables", "md_in_html"])
    _write(html, "<!doctype html><meta charset='utf-8'><title>alp reproduce</title>"
                 "<style>body{font-family:sans-serif;max-width:1400px;margin:auto}table{border-collapse:collapse}"
                 "td,th{border:1px solid #ccc;padding:2px 6px}img{max-width:100%}</style>\n" + body)
    return md, html


def _write(path: Path, text: str) -> None:
    atomic_write_text(path, text, unique=True)  # two runs may publish at once (see node.write_json)
