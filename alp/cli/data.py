"""``alp check DATASET``."""
from __future__ import annotations

import sys


def _check(args) -> int:
    from alp.data.check import check_dataset

    res = check_dataset(args.dataset, progress=not args.no_progress)
    for p in res["problems"]:
        print(p)
    n = len(res["problems"])
    if n:
        print(f"alp check: {args.dataset}: {n} problem(s) in {res['images']} images, {res['annotations']} "
              f"annotations", file=sys.stderr)
        return 1
    print(f"alp check: {args.dataset}: ok, {res['images']} images and {res['annotations']} annotations read")
    return 0


def add_commands(sub) -> None:
    p = sub.add_parser("check", help="read every image, depth map, mask and box of a dataset",
                       description="Verify a dataset dir: every PNG decodes at its size, every mask decodes, is "
                                   "non-empty and matches its bbox and area. Prints one line per problem; exit "
                                   "status 1 if there is any.")
    p.add_argument("dataset", help="dataset dir (COCO + depth, as collectors write)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_check)
