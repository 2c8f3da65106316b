"""``alp scenes stats``, ``alp collect-eval``, ``alp show`` and ``alp show-map``."""
from __future__ import annotations

import argparse
from pathlib import Path

from alp.cli.args import add_scale_args, add_scenes_arg, check_scenes_override
from alp.errors import UserError


def _collect_eval(args) -> int:
    from alp.config import load_config, save_config
    from alp.data.collect_eval import collect_eval

    from alp.envs.scenes import SPLITS, resolve_scenes, scene_label

    if (args.split is None) == (args.scenes is None):
        raise UserError("give exactly one of --split train|test and --scenes LIST (a split name or wad:MAP,...)")
    scenes = args.scenes if args.scenes is not None else args.split
    split = scenes if scenes in SPLITS else "scenes"
    check_scenes_override(args.overrides, scenes, f"--split {args.split}" if args.split else f"--scenes {scenes}")
    cfg = load_config(args.config, args.scale, args.overrides).to_dict()  # a plain dict: edited below, saved
    # The scenes actually collected, resolved: the saved config must say what was used.
    names = [s.name for s in resolve_scenes(scenes)]
    n = args.images_per_scene if args.images_per_scene is not None else \
        cfg["images_per_scene"]["test" if split == "test" else "train"]
    if n < 1:
        raise UserError(f"--images-per-scene must be at least 1, got {n}")
    out = Path(args.out or f"data/eval/{split}")
    # The saved config says what was used and stays a loadable config (`alp collect-eval --config
    # DIR/config.yaml` collects the same set); the resolved map names go in the dataset's info.
    cfg["env"]["scenes"] = scenes if scenes in SPLITS else names
    cfg["images_per_scene"]["test" if split == "test" else "train"] = n
    info = {"description": f"alp evaluation set, {scene_label(scenes)} ({len(names)} maps)", "config": cfg, "split": split,
            "scenes_used": names, "images_per_scene": n}
    path = collect_eval(cfg["env"], names, n, out, seed=cfg["seed"], resume=args.resume, info=info,
                        min_instances=cfg["min_instances"], max_draws=cfg["max_draws"])
    save_config(cfg, path / "config.yaml")
    print(f"dataset written: {path} ({scene_label(scenes)}, {n} images per scene)")
    if args.show:
        for p in _show(path, path / "figures"):
            print(f"picture: {p}")
    return 0


def _show(data: Path, out_dir: Path, n: int = 16) -> list[Path]:
    import numpy as np

    from alp.data.coco import load_dataset
    from alp.eval.maps import render_scene_maps
    from alp.eval.show import render_dataset_grid

    ds = load_dataset(data)
    grid = render_dataset_grid(ds, out_dir / "grid.png", n=n)
    poses: dict[str, list] = {}
    for m in ds.metadata:
        poses.setdefault(m["scene"], []).append(m["pose"])
    # At most 6 scenes on the map sheet, so each panel stays readable.
    keep = dict(list(sorted(poses.items()))[:6])
    maps = render_scene_maps({k: np.array(v) for k, v in keep.items()}, out_dir / "poses_map.png",
                             title=f"{data.name}: sampled poses")
    return [grid, maps]


def _show_cmd(args) -> int:
    data = Path(args.dataset)
    for p in _show(data, Path(args.out_dir) if args.out_dir else data / "figures", n=args.n):
        print(f"picture: {p}")
    return 0


def _show_map(args) -> int:
    import numpy as np

    from alp.envs.scenes import resolve_scenes, scene_label
    from alp.eval.maps import render_scene_maps
    from alp.envs.geometry_cache import load_geometry

    scenes = args.scenes_pos if args.scenes is None else args.scenes
    specs = resolve_scenes(scenes)
    poses = {}
    for s in specs:
        geo = load_geometry(s.name)
        rng = np.random.default_rng(args.seed)
        poses[s.name] = np.array([geo.sample_pose(rng) for _ in range(args.samples)])
    p = render_scene_maps(poses, args.out, title=f"random reachable starts, {scene_label(scenes)}")
    print(f"picture: {p} ({scene_label(scenes)})")
    return 0


def _scenes_stats(args) -> int:
    import json

    from alp.envs.scene_stats import cumulative_shares, format_table, scene_stats
    from alp.eval.maps import render_before_after
    from alp.envs.scenes import resolve_scenes, scene_label

    scenes = args.scenes if args.scenes is not None else args.scenes_pos
    names = [s.name for s in resolve_scenes(scenes)]
    rows = [scene_stats(s) for s in names]
    label = scene_label(scenes)
    print(format_table(rows, label))
    if args.by_obstacle:
        print("\nshare of labelled things on reachable floor as each obstacle kind is handled in turn:")
        for what, share in cumulative_shares(names):
            print(f"  {what}: {100 * share:.1f} %")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(rows, indent=1))
    if args.figure:
        print(f"picture: {render_before_after(names[:4], args.figure)}")
    tot, reach = sum(r["things"] for r in rows), sum(r["reachable_after"] for r in rows)
    print(f"{label}: {len(rows)} maps, {reach}/{tot} labelled things on reachable floor "
          f"({100 * reach / max(tot, 1):.1f} %)")
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scenes", help="scene sets and what the prepared maps change (`alp scenes stats train`)")
    ssub = p.add_subparsers(dest="scenes_command", metavar="SUBCOMMAND", required=True)
    q = ssub.add_parser("stats", help="per map and split: reachable floor before/after preparation, labelled "
                                      "things on it, doors opened, lifts and teleports handled")
    q.add_argument("scenes_pos", nargs="?", default="train", metavar="SCENES",
                   help="train, test, or comma-separated wad:MAP (default train)")
    add_scenes_arg(q, "the same as SCENES")
    q.add_argument("--by-obstacle", action="store_true", help="also the share as each obstacle kind is handled")
    q.add_argument("--figure", default=None, metavar="PNG", help="top-down maps of the first 4 maps, before/after")
    q.add_argument("--json", default=None, metavar="PATH", help="also write the per-map rows as JSON")
    q.set_defaults(func=_scenes_stats)

    p = sub.add_parser("collect-eval", help="collect an evaluation set (Train/Test Split) as a COCO dataset")
    p.add_argument("--split", choices=["train", "test"], default=None, help="the protocol's Train or Test Split")
    add_scenes_arg(p, "maps to collect instead of --split")
    p.add_argument("--images-per-scene", type=int, default=None, help="default: the config's value for the scale")
    p.add_argument("--out", default=None, help="output dir (default data/eval/SPLIT)")
    p.add_argument("--config", default="collect_eval")
    p.add_argument("--resume", action="store_true", help="continue a partial dataset in --out")
    p.add_argument("--show", action="store_true", help="render pictures of the result")
    add_scale_args(p)
    p.set_defaults(func=_collect_eval)

    p = sub.add_parser("show", help="render a dataset: images with masks/boxes/classes, depth, and a pose map")
    p.add_argument("dataset")
    p.add_argument("--out-dir", default=None, help="default DATASET/figures")
    p.add_argument("-n", type=int, default=16, help="images in the grid")
    p.set_defaults(func=_show_cmd)

    p = sub.add_parser("show-map", help="top-down map of scenes with random reachable start poses")
    p.add_argument("scenes_pos", nargs="?", default="train", metavar="SCENES",
                   help="split name or comma-separated wad:MAP list (default train)")
    add_scenes_arg(p, "the same as SCENES")
    p.add_argument("--samples", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="out/maps.png")
    p.set_defaults(func=_show_map)
