"""The paper's tables as data: which representation is fine-tuned on which method's labelled data.

Everything the grid runs comes from the three declarations below, so a table is changed here
and nowhere else:

- ``METHODS``: pretraining runs (``alp pretrain --config CONFIG`` plus overrides). A method whose
  config file does not exist (yet) is "not available" and its rows show so, rather than failing;
  a method that needs a weights file nobody passed (ImageNet) is "needs a weights file".
- ``REPRESENTATIONS`` beyond the methods: ``scratch`` and ImageNet weights given as files.
- ``TABLES``: rows ``(label, representation, data)``, the tasks, the paper's row names in
  ``results.csv`` (or in ``paper_appendix.csv`` for the appendix tables that file lacks), and the
  comparisons the paper makes (which row it says is better than which).
"""
from __future__ import annotations

from dataclasses import dataclass

# Metric columns of the paper's tables: (column, task, key in our eval JSON's "metrics",
# results.csv task name, higher is better).
COLUMNS = {
    "ObjDet": ("detect", "box_ap50", "objdet", True),
    "InstSeg": ("detect", "mask_ap50", "instseg", True),
    "DepEst": ("depth", "rmse", "depth", False),
}
TASK_COLUMNS = {"detect": ("ObjDet", "InstSeg"), "depth": ("DepEst",)}
SPLITS = ("train", "test")
# "fit": a fine-tune scored on its own training images, not held out (the smoke pipeline check).
SPLIT_LABELS = {"train": "Train", "test": "Test", "fit": "Fit"}


@dataclass(frozen=True)
class Method:
    """One pretraining run per seed: ``alp pretrain --config CONFIG [OVERRIDES] seed=S``.

    ``frames_from``: the method learns from the recorded frames of another method's run (SimCLR,
    CPC on ``rnd_alp``'s frames); that run records them and its frame dir is passed as
    ``FRAMES_KEY=DIR``. ``weights``: a weights file the method starts from (``--weights NAME=PATH``),
    passed as ``WEIGHTS_KEY=PATH``. ``representation``/``data``: whether its ``repr.pt`` / labelled
    dataset exist (a map-based explorer has no learned representation).
    """
    name: str
    config: str
    label: str
    overrides: tuple[str, ...] = ()
    frames_from: str | None = None
    weights: str | None = None
    representation: bool = True
    data: bool = True


# The override keys of the methods that other issues add. Their configs decide the names; if
# one differs, change it here (a wrong key is reported as "config error", nothing crashes).
FRAMES_KEY = "data.frames"  # alp/configs/_ssl.yaml
WEIGHTS_KEY = "ssl.init_file"

METHODS = {m.name: m for m in (
    Method("rnd_alp", "rnd_alp", "RND-ALP"),
    Method("crl_alp", "crl_alp", "CRL-ALP"),
    Method("rnd", "rnd", "RND"),
    Method("crl", "crl", "CRL"),
    Method("random", "random", "Random"),
    Method("rnd_alp_pg", "rnd_alp_pg", "RND-ALP PG only"),
    Method("rnd_alp_idm", "rnd_alp_idm", "RND-ALP IDM only"),
    Method("rnd_alp_k4", "rnd_alp", "RND-ALP k=4", overrides=("idm.k=4",)),
    Method("rnd_alp_k16", "rnd_alp", "RND-ALP k=16", overrides=("idm.k=16",)),
    Method("simclr", "simclr", "SimCLR (FrScr)", frames_from="rnd_alp", data=False),
    Method("simclr_imagenet", "simclr", "SimCLR (FrImgNet)", frames_from="rnd_alp", weights="imagenet",
           data=False, overrides=("ssl.init=imagenet",)),
    Method("cpc", "cpc", "CPC", frames_from="rnd_alp", data=False),
    Method("map_explorer", "map_explorer", "ANS-like map explorer", representation=False),
    Method("rnd_alp_cpc", "rnd_alp_cpc", "RND-ALP (with CPC)"),
    Method("crl_alp_simclr", "crl_alp_simclr", "CRL-ALP (with SimCLR)"),
)}

# Representations that are not pretraining runs: ``init`` value for `alp finetune`, and the
# weights file they need (None: nothing).
FIXED_REPRESENTATIONS = {
    "scratch": ("scratch", None, "From Scratch"),
    "imagenet": ("imagenet", "imagenet", "ImageNet Supervised"),
    "imagenet_simclr": ("imagenet", "imagenet_simclr", "ImageNet SimCLR"),
}
# What each weights name means, for the "needs a weights file" line.
WEIGHTS = {
    "imagenet": "torchvision ImageNet-supervised ResNet state dict of the scale's backbone",
    "imagenet_simclr": "ImageNet SimCLR ResNet state dict of the scale's backbone",
}


@dataclass(frozen=True)
class Row:
    """``representation`` (a method name or a FIXED_REPRESENTATIONS key) fine-tuned on ``data``
    (a method name); ``paper``: (table, representation, downstream data) in the paper's CSVs."""
    label: str
    representation: str
    data: str
    paper: tuple[str, str, str]


@dataclass(frozen=True)
class Table:
    id: str
    title: str
    tasks: tuple[str, ...]
    rows: tuple[Row, ...]
    # (better, worse) row labels: what the paper says its numbers show.
    comparisons: tuple[tuple[str, str], ...] = ()
    note: str = ""
    splits: tuple[str, ...] = SPLITS
    # Overrides of this table's own fine-tunes (their nodes are named ``...+ID``), and the scales
    # the table belongs to when no ``--only`` names it (None: every scale).
    finetune: tuple[str, ...] = ()
    scales: tuple[str, ...] | None = None
    paper: bool = True  # False: alp's own table, with no paper column
    # The frozen-probe table (alp.reproduce.probes): no rows of its own; a probe of every
    # representation the other requested tables use (of every table, when it is asked alone).
    probes: bool = False

    @property
    def columns(self) -> tuple[str, ...]:
        return tuple(c for t in self.tasks for c in TASK_COLUMNS[t])


def _own(method: str, table: str, label: str | None = None, paper: str | None = None) -> Row:
    lab = label or METHODS[method].label
    return Row(lab, method, method, (table, paper or lab, paper or lab))


def _on_rnd_alp(rep: str, table: str, label: str, paper_rep: str | None = None) -> Row:
    return Row(label, rep, "rnd_alp", (table, paper_rep or label, "RND-ALP"))


RND_ALP_T1 = ("T1", "RND-ALP", "RND-ALP")  # the paper repeats this row in Tables 2-6

TABLES = {t.id: t for t in (
    Table("T1", "ALP combined with exploration methods (each method's representation on its own data)",
          ("detect", "depth"),
          (_own("crl", "T1"), _own("crl_alp", "T1"), _own("rnd", "T1"), _own("rnd_alp", "T1")),
          (("CRL-ALP", "CRL"), ("RND-ALP", "RND"))),
    Table("T2", "Self-supervised methods on the same (RND-ALP) data", ("detect",),
          (_on_rnd_alp("simclr", "T2", "SimCLR (FrScr)"), _on_rnd_alp("simclr_imagenet", "T2", "SimCLR (FrImgNet)"),
           _on_rnd_alp("cpc", "T2", "CPC"), Row("RND-ALP", "rnd_alp", "rnd_alp", RND_ALP_T1)),
          (("RND-ALP", "SimCLR (FrScr)"), ("RND-ALP", "CPC"))),
    Table("T3", "Every representation on RND-ALP data", ("detect", "depth"),
          (_on_rnd_alp("scratch", "T3", "From Scratch"), _on_rnd_alp("crl", "T3", "CRL"),
           _on_rnd_alp("imagenet_simclr", "T3", "ImageNet SimCLR"), _on_rnd_alp("rnd_alp", "T3", "RND-ALP"),
           _on_rnd_alp("imagenet", "T3", "ImageNet Supervised")),
          (("RND-ALP", "From Scratch"), ("RND-ALP", "CRL"), ("RND-ALP", "ImageNet SimCLR"))),
    # Not the paper's table: T3's main comparison again at a quarter of the fine-tune steps, where a
    # pretrained init's advantage shows most (He, Girshick and Dollar, Rethinking ImageNet
    # Pre-training, 2019). Its fine-tunes are their own nodes (finetune overrides below).
    Table("T3Q", "RND-ALP against scratch on RND-ALP data, at a quarter of the fine-tune steps", ("detect",),
          (_on_rnd_alp("scratch", "T3", "From Scratch"), _on_rnd_alp("rnd_alp", "T3", "RND-ALP")),
          (("RND-ALP", "From Scratch"),),
          note="the paper's T3 numbers are printed for reference; the paper fine-tuned at one budget only",
          scales=("cpu-long",), finetune=("train.max_steps=2000", "train.val_every=500", "train.ckpt_every=500")),
    Table("T4", "The RND-ALP representation on each method's data", ("detect",),
          (Row("RND", "rnd_alp", "rnd", ("T4", "RND-ALP", "RND")),
           Row("CRL", "rnd_alp", "crl", ("T4", "RND-ALP", "CRL")),
           Row("Map explorer (ANS)", "rnd_alp", "map_explorer", ("T4", "RND-ALP", "ANS")),
           Row("RND-ALP", "rnd_alp", "rnd_alp", ("T4", "RND-ALP", "RND-ALP"))),
          (("RND-ALP", "RND"), ("RND-ALP", "CRL"), ("RND-ALP", "Map explorer (ANS)"))),
    # Not a table of the paper, but two of its rows side by side: T1's RND row (RND's representation
    # on RND's data) and T4's RND row (RND-ALP's on the same data). Their fine-tunes share data, seed,
    # order and augmentation draws, so their difference is the representation alone, which T1's
    # comparison mixes with the data each agent collected. No node of its own: both are T1's and T4's.
    Table("T4R", "The representation alone: RND-ALP's and RND's on RND's data (T4's RND row beside T1's)",
          ("detect",),
          (Row("RND", "rnd", "rnd", ("T1", "RND", "RND")), Row("RND-ALP", "rnd_alp", "rnd", ("T4", "RND-ALP", "RND"))),
          (("RND-ALP", "RND"),),
          note="alp's pairing of two of the paper's rows, not a table of the paper; the paper column is its T1 "
               "RND row and its T4 RND row"),
    Table("T5", "Ablation: policy gradient only, IDM only (on RND-ALP data)", ("detect", "depth"),
          (_on_rnd_alp("rnd_alp_pg", "T5", "PG only", "RND-ALP PG only"),
           _on_rnd_alp("rnd_alp_idm", "T5", "IDM only", "RND-ALP IDM only"),
           Row("PG + IDM", "rnd_alp", "rnd_alp", RND_ALP_T1)),
          (("PG + IDM", "PG only"), ("PG + IDM", "IDM only"))),
    Table("T6", "Ablation: IDM steps k (each variant's own data)", ("detect", "depth"),
          (Row("k = 4", "rnd_alp_k4", "rnd_alp_k4", ("T6", "RND-ALP k=4", "RND-ALP")),
           Row("k = 8", "rnd_alp", "rnd_alp", RND_ALP_T1),
           Row("k = 16", "rnd_alp_k16", "rnd_alp_k16", ("T6", "RND-ALP k=16", "RND-ALP"))),
          (("k = 8", "k = 4"), ("k = 8", "k = 16"))),
    Table("T7", "Appendix: data of the random policy", ("detect",),
          (Row("From Scratch", "scratch", "random", ("T7", "From Scratch", "Random")),
           Row("RND-ALP", "rnd_alp", "random", ("T7", "RND-ALP", "Random")),
           Row("CRL-ALP", "crl_alp", "random", ("T7", "CRL-ALP", "Random"))),
          (("RND-ALP", "From Scratch"), ("CRL-ALP", "From Scratch")),
          note="InstSeg numbers from the appendix table (not in results.csv): alp/reproduce/paper_appendix.csv"),
    # Not the paper's: the smoke scale's evidence that Stage 2 learns at all. A longer fine-tune on
    # one run's labelled images (each holds an object at smoke: collect.min_instances), scored on
    # those same images; held-out images need far more data and steps (docs/calibration.md).
    Table("CHECK", "Pipeline check (not the paper's): Mask R-CNN from scratch, fine-tuned 10x longer on RND-ALP's "
          "smoke images and scored on those same images", ("detect",),
          (Row("From Scratch", "scratch", "rnd_alp", ("CHECK", "", "")),),
          note="the training images are not held out: this checks that the detector can learn, not how well "
               "it generalises", splits=("fit",), scales=("smoke",), paper=False,
          finetune=("train.max_steps=300", "train.val_fraction=0", "train.batch_size=4", "train.lr=0.02",
                    "train.warmup_steps=20", "train.ckpt_every=100")),
    Table("C1", "Appendix: contrastive ALP (CPC / SimCLR loss added) with each exploration method",
          ("detect", "depth"),
          (_own("crl", "C1", "CRL"), _own("crl_alp_simclr", "C1", "CRL-ALP (SimCLR)"), _own("rnd", "C1", "RND"),
           _own("rnd_alp_cpc", "C1", "RND-ALP (CPC)")),
          (("CRL-ALP (SimCLR)", "CRL"), ("RND-ALP (CPC)", "RND")),
          note="paper numbers from the appendix table (not in results.csv): alp/reproduce/paper_appendix.csv"),
    # Not the paper's: frozen probes of each representation (alp probe), in minutes each.
    Table("P", "Frozen probes (alp's addition, not the paper's): depth, object presence and a semantic map "
          "read linearly off each frozen representation", (), (), paper=False, probes=True),
)}


def representation_label(rep: str) -> str:
    if rep in FIXED_REPRESENTATIONS:
        return FIXED_REPRESENTATIONS[rep][2]
    return METHODS[rep].label


def frame_sources() -> set[str]:
    """Methods whose runs record their frames because another method learns from them."""
    return {m.frames_from for m in METHODS.values() if m.frames_from}


def check() -> None:
    """Every row names known methods/representations and every comparison names rows (tested)."""
    for t in TABLES.values():
        labels = {r.label for r in t.rows}
        assert len(labels) == len(t.rows), t.id
        for r in t.rows:
            assert r.representation in METHODS or r.representation in FIXED_REPRESENTATIONS, (t.id, r)
            assert r.data in METHODS and METHODS[r.data].data, (t.id, r)
            if r.representation in METHODS:
                assert METHODS[r.representation].representation, (t.id, r)
        for a, b in t.comparisons:
            assert a in labels and b in labels, (t.id, a, b)
    for m in METHODS.values():
        assert m.frames_from is None or m.frames_from in METHODS, m

