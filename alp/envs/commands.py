"""``alp collect-eval``, ``alp show`` and ``alp show-map``."""
from __future__ import annotations

import argparse
from pathlib import Path

from alp.errors import UserError


def _collect_eval(args) -> int:
    from alp.config import load_config, save_config
    from alp.data.collect_eval import collect_eval

    cfg = load_config(args.config, args.scale, args.overrides)
    n = args.images_per_scene if args.images_per_scene is not None else cfg["images_per_scene"][args.split]
    if n < 1:
        raise UserError(f"--images-per-scene must be at least 1, got {n}")
    out = Path(args.out or f"data/eval/{args.split}")
    cfg.update(split=args.split, images_per_scene_used=n)
    path = collect_eval(cfg["env"], args.split, n, out, seed=int(cfg["seed"]), resume=args.resume,
                        info={"description": f"alp evaluation set, {args.split} split", "config": cfg})
    save_config(cfg, path / "config.yaml")
    print(f"dataset written: {path} ({n} images per scene)")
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

    from alp.envs.scenes import resolve_scenes
    from alp.eval.maps import render_scene_maps
    from alp.envs.geometry import load_geometry

    specs = resolve_scenes(args.scenes)
    poses = {}
    for s in specs:
        geo = load_geometry(s.name)
        rng = np.random.default_rng(args.seed)
        poses[s.name] = np.array([geo.sample_pose(rng) for _ in range(args.samples)])
    p = render_scene_maps(poses, args.out, title="random reachable starts")
    print(f"picture: {p}")
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    from alp.cli import add_scale_args

    p = sub.add_parser("collect-eval", help="collect an evaluation set (Train/Test Split) as a COCO dataset")
    p.add_argument("--split", choices=["train", "test"], required=True)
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
    p.add_argument("scenes", help="split name or comma-separated wad:MAP list")
    p.add_argument("--samples", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="out/maps.png")
    p.set_defaults(func=_show_map)
