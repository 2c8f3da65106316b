"""Box sizes and category mix of COCO datasets: is a training set's domain the evaluation sets'?

    python scripts/box_sizes.py DATA_DIR_OR_ANNOTATIONS_JSON [...]

For each dataset: images, instances per image, the share of boxes larger than 48×48 px and
smaller than 16×16 px (by box area, in pixels of the stored frame), the median box height (px)
and each category's share of the instances (%). Used for the reading of cpu-long's seed 0
(``docs/results-cpu-long.md``): the agent's frames hold about twice the evaluation sets' share of
large boxes.
"""
from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path


def box_sizes(annotations: dict) -> dict:
    """Summary of one COCO annotation dict (see the module docstring)."""
    anns = annotations["annotations"]
    n, images = len(anns), len(annotations["images"])
    if n == 0:
        return {"images": images, "instances": 0}
    areas = [a["bbox"][2] * a["bbox"][3] for a in anns]
    names = {c["id"]: c["name"] for c in annotations["categories"]}
    mix: dict[str, int] = {}
    for a in anns:
        mix[names[a["category_id"]]] = mix.get(names[a["category_id"]], 0) + 1
    return {"images": images, "instances": n, "per_image": n / max(images, 1),
            "large_pct": 100 * sum(v > 48 * 48 for v in areas) / n,
            "small_pct": 100 * sum(v < 16 * 16 for v in areas) / n,
            "median_height_px": statistics.median(a["bbox"][3] for a in anns),
            "category_pct": {k: 100 * v / n for k, v in sorted(mix.items())}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("datasets", nargs="+", help="a dataset folder (holding annotations.json) or the JSON itself")
    for d in ap.parse_args().datasets:
        p = Path(d) / "annotations.json" if Path(d).is_dir() else Path(d)
        if not p.is_file():
            raise SystemExit(f"box_sizes.py: {p} is not a file; give a dataset folder holding annotations.json "
                             f"or the JSON itself")
        s = box_sizes(json.loads(p.read_text()))
        if not s["instances"]:
            print(f"{d}: {s['images']} images, no instances")
            continue
        print(f"{d}: {s['images']} images, {s['instances']} instances ({s['per_image']:.2f} per image); "
              f"boxes > 48x48 px {s['large_pct']:.1f} %, < 16x16 px {s['small_pct']:.1f} %, median height "
              f"{s['median_height_px']:.0f} px; categories (%) "
              + " ".join(f"{k} {v:.0f}" for k, v in s["category_pct"].items()))


if __name__ == "__main__":
    main()
