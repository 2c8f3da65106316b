"""``alp probe``: frozen probes of a representation (alp's addition, not the paper's).

    alp probe REPR --data DIR [--eval [NAME=]DIR ...] [--out JSON] [--scale smoke|cpu|paper] [key=value ...]

REPR is a ``repr.pt`` (``alp pretrain``, an SSL export) or a torchvision ResNet state dict, or
``scratch`` / ``random`` (a random initialisation of ``model.*``, drawn from ``seed``). The work
is done by :func:`alp.downstream.probe.run_probe`; this handler checks the arguments, picks the
default output path and prints one summary line.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from alp.cli.args import add_scale_args
from alp.errors import UserError


def _tag(repr_: str) -> str:
    p = Path(repr_)
    if repr_ in ("scratch", "random"):
        return repr_
    return p.parent.name if p.stem in ("repr", "model") and p.parent.name else p.stem


def parse_evals(items: list[str]) -> dict[str, str]:
    """``["test=data/eval/test", "data/eval/train"]`` -> ``{"test": ..., "train": ...}`` (a bare
    DIR is named by its folder)."""
    out: dict[str, str] = {}
    for item in items or []:
        name, sep, path = item.partition("=")
        if not sep:
            name, path = Path(item).name, item
        if not name or not path:
            raise UserError(f"--eval {item!r} must look like NAME=DIR or DIR")
        if name in out:
            raise UserError(f"--eval name {name!r} is given twice; name them: --eval NAME=DIR")
        out[name] = path
    return out


class _IntermixedParser(argparse.ArgumentParser):
    """``alp probe REPR --data DIR key=value``: REPR and the overrides are two positionals on either
    side of the options, which argparse's default parsing cannot split (it hands out the
    positionals at their first run of strings; the overrides then are "unrecognized"). Its
    intermixed parsing can; it calls ``parse_known_args`` itself, hence the guard."""

    _inside = False

    def parse_known_args(self, args=None, namespace=None):
        if self._inside:
            return super().parse_known_args(args, namespace)
        self._inside = True
        try:
            return self.parse_known_intermixed_args(args, namespace)
        finally:
            self._inside = False


def _cmd_probe(args) -> int:
    from alp.config import load_config, parse_overrides
    from alp.downstream.api import check_writable, write_json_atomic
    from alp.downstream.probe import run_probe, summary_line

    if not args.repr:
        raise UserError("probe needs REPR: a repr.pt, scratch or random (alp probe REPR --data DIR)")
    evals = parse_evals(args.eval)
    for name, path in {"--data": args.data, **{f"--eval {k}": v for k, v in evals.items()}}.items():
        if not Path(path).is_dir():
            raise UserError(f"{name} {path} is not a dataset dir (write one with `alp collect-eval`)")
    cfg = load_config("probe", args.scale, args.overrides)
    explicit = set(parse_overrides(args.overrides).get("model", {}))
    out = Path(args.out or f"runs/probe/{_tag(args.repr)}-{args.scale}.json")
    check_writable(out, "--out")  # before the work, not after
    rec = run_probe(cfg, args.repr, args.data, evals, explicit=explicit, progress=not args.no_progress)
    write_json_atomic(rec, out)
    b = rec["backbone"]
    print(f"alp probe: {b['arch']} width {b['width']} ({b['init']}), fit on {rec['n_images']['fit']} images in "
          f"{rec['seconds']['total']:.0f} s; {summary_line(rec)}; written {out}")
    return 0


def add_commands(sub) -> None:
    p = sub.add_parser("probe", help="frozen probes of a representation: depth, object presence, semantic map",
                       description="Freeze a backbone (a repr.pt, or scratch/random) and fit linear heads on its "
                                   "features: per-pixel depth (RMSE, metres), per-category presence (mean AP) and "
                                   "a coarse semantic map (mIoU). Fitted on --data less a held-out share, scored on "
                                   "that share and on each --eval set. alp's addition, not the paper's.")
    p.add_argument("repr", metavar="REPR", nargs="?",
                   help="repr.pt (or a torchvision ResNet state dict), scratch or random")
    p.add_argument("--data", required=True, help="labelled dataset dir to fit on (as collect-eval writes)")
    p.add_argument("--eval", action="append", default=[], metavar="[NAME=]DIR",
                   help="a dataset dir to score on, repeatable (e.g. train=data/eval/train test=data/eval/test)")
    p.add_argument("--out", help="JSON to write (default runs/probe/REPR-SCALE.json)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_scale_args(p)
    p.set_defaults(func=_cmd_probe)
    p.__class__ = _IntermixedParser  # subparsers build ArgumentParsers; this one parses intermixed
