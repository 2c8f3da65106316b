"""CocoWriter / CocoDataset round trips, crash-resume, reader errors, COCOeval sanity, grid rendering.

Frames are synthetic (rectangles and discs drawn into an instance map) so these tests
check the format code, not the simulator.
"""
from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest
from PIL import Image
from pycocotools import mask as mask_util

from alp.data.coco import CocoDataset, CocoWriter, collate_fn, load_dataset
from alp.envs.categories import COCO_CATEGORIES
from alp.errors import UserError

H, W = 40, 56
INFO = {"collector": "synthetic", "version": 1}


def make_frame(k: int):
    """Frame k: rgb [H,W,3] uint8, depth [H,W] m, instances [H,W] int32, objects, meta.

    Object 3k+0 is a rectangle, 3k+1 a disc that occludes it, 3k+2 is listed but
    invisible (must be skipped). Given bboxes are deliberately wrong.
    """
    rng = np.random.default_rng(k)
    rgb = rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 30.0, size=(H, W)).astype(np.float32)
    depth[0, 0] = 0.0
    depth[0, 1] = np.nan
    depth[0, 2] = np.inf
    depth[0, 3] = 100.0  # beyond 65.535 m: clipped
    inst = np.zeros((H, W), dtype=np.int32)
    a, b, c = 3 * k, 3 * k + 1, 3 * k + 2
    inst[5 + k:20 + k, 4:30] = a + 1
    yy, xx = np.mgrid[:H, :W]
    inst[(yy - 22) ** 2 + (xx - 35 - k) ** 2 <= 8 ** 2] = b + 1
    objects = [
        {"object_id": a, "category_id": 1 + k % 6, "bbox": [0, 0, 1, 1]},
        {"object_id": b, "category_id": 1 + (k + 3) % 6, "bbox": [0, 0, W, H]},
        {"object_id": c, "category_id": 2, "bbox": [1, 1, 5, 5]},
    ]
    meta = {"scene": f"map{k % 2:02d}", "pose": [np.float32(1.5 * k), 2.0, 90.0], "seed": np.int64(k), "step": k}
    return rgb, depth, inst, objects, meta


def write(dir_, frames, close=True, **kw):
    frames = list(frames)
    w = CocoWriter(dir_, info=INFO, expected_images=len(frames), **kw)
    for k in frames:
        w.add(*make_frame(k))
    if close:
        w.close()
    return w


def tight_box(m):
    ys, xs = np.nonzero(m)
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]


@pytest.fixture
def ds_dir(tmp_path):
    d = tmp_path / "ds"
    with CocoWriter(d, info=INFO, expected_images=3) as w:
        for k in range(3):
            assert w.add(*make_frame(k)) == k
    return d


def test_writer_files_and_masks(ds_dir):
    status = json.loads((ds_dir / "status.json").read_text())
    assert status == {"complete": True, "images": 3, "expected_images": 3, "format": "alp-coco-1"}
    assert not (ds_dir / "journal.jsonl").exists()
    coco = json.loads((ds_dir / "annotations.json").read_text())
    assert coco["categories"] == COCO_CATEGORIES
    assert coco["info"] == INFO
    assert [im["id"] for im in coco["images"]] == [0, 1, 2]
    assert coco["images"][1] == {"id": 1, "file_name": "rgb/000001.png", "width": W, "height": H,
                                 "depth_file": "depth/000001.png"}
    # Two visible objects per frame; the invisible one is skipped. Ids 1.. in order.
    assert [a["id"] for a in coco["annotations"]] == list(range(1, 7))
    for a in coco["annotations"]:
        k = a["image_id"]
        inst = make_frame(k)[2]
        truth = inst == a["object_id"] + 1
        assert isinstance(a["segmentation"]["counts"], str)
        dec = mask_util.decode(a["segmentation"])
        np.testing.assert_array_equal(dec, truth.astype(np.uint8))
        assert a["bbox"] == tight_box(truth)  # from the mask, not the (wrong) given bbox
        assert a["area"] == int(truth.sum())
        assert a["iscrowd"] == 0
        assert a["object_id"] % 3 != 2
    meta = json.loads((ds_dir / "metadata.json").read_text())
    assert meta[2] == {"image_id": 2, "file_name": "rgb/000002.png", "scene": "map00", "pose": [3.0, 2.0, 90.0],
                       "seed": 2, "step": 2}
    with Image.open(ds_dir / "depth/000000.png") as im:
        assert np.asarray(im).dtype == np.uint16


def test_reader_round_trip(ds_dir):
    ds = load_dataset(ds_dir)
    assert len(ds) == 3
    assert ds.image_sizes() == [(H, W)] * 3
    assert ds.metadata[1]["scene"] == "map01"
    counts = ds.category_counts()
    assert list(counts) == [c["name"] for c in COCO_CATEGORIES] and sum(counts.values()) == 6
    for k in range(3):
        rgb, depth, inst, objects, _ = make_frame(k)
        image, t = ds[k]
        assert image.dtype.is_floating_point and tuple(image.shape) == (3, H, W)
        np.testing.assert_allclose(image.permute(1, 2, 0).numpy(), rgb / 255.0, atol=1e-6)
        assert t["image_id"] == k
        assert t["boxes"].shape == (2, 4) and t["labels"].tolist() == [1 + k % 6, 1 + (k + 3) % 6]
        for j, oid in enumerate(t["object_ids"].tolist()):
            truth = inst == oid + 1
            np.testing.assert_array_equal(t["masks"][j].numpy(), truth.astype(np.uint8))
            x, y, w, h = tight_box(truth)
            assert t["boxes"][j].tolist() == [x, y, x + w, y + h]  # XYXY
            assert t["area"][j].item() == truth.sum()
        d = t["depth"].numpy()
        assert d.dtype == np.float32
        valid = np.isfinite(depth) & (depth > 0) & (depth <= 65.535)
        assert np.abs(d[valid] - depth[valid]).max() <= 0.0005 + 1e-6  # within 1 mm (rounding: half)
        assert d[0, 0] == 0 and d[0, 1] == 0 and d[0, 2] == 0
        assert d[0, 3] == pytest.approx(65.535)
    images, targets = collate_fn([ds[0], ds[1]])
    assert len(images) == 2 and targets[1]["image_id"] == 1
    sub = ds.subset([2])
    assert len(sub) == 1 and sub[0][1]["image_id"] == 2
    no_depth = CocoDataset(ds_dir, load_depth=False)
    assert "depth" not in no_depth[0][1]


def test_resume_matches_uninterrupted(tmp_path):
    ref = tmp_path / "ref"
    write(ref, range(5))

    part = tmp_path / "part"
    w = CocoWriter(part, info=INFO, expected_images=5)
    for k in range(3):
        w.add(*make_frame(k))
    w.abandon()  # interrupted: no close()
    assert json.loads((part / "status.json").read_text())["complete"] is False
    # A crash while appending leaves half a line, and maybe a PNG with no journal line yet.
    line = (part / "journal.jsonl").read_text().splitlines()[-1]
    with open(part / "journal.jsonl", "a") as f:
        f.write(line[: len(line) // 2])
    (part / "rgb/000003.png").write_bytes(b"garbage")
    with pytest.raises(UserError, match=r"partial.*3 image\(s\) written of 5.*resume"):
        CocoDataset(part)

    w = CocoWriter(part, resume=True)  # info/expected_images come from the first run
    assert w.num_written == 3 and w.remaining == 2 and w.next_image_id == 3
    assert w.add(*make_frame(3)) == 3
    w.abandon()  # interrupted a second time: the torn line must not have glued onto line 4
    w = CocoWriter(part, resume=True)
    assert w.num_written == 4
    w.add(*make_frame(4))
    w.close()

    for name in ("annotations.json", "metadata.json", "status.json", "rgb/000003.png", "depth/000004.png"):
        assert (part / name).read_bytes() == (ref / name).read_bytes(), name
    assert not (part / "journal.jsonl").exists()
    assert len(CocoDataset(part)) == 5


def test_refuses_existing_dirs(tmp_path, ds_dir):
    part = tmp_path / "part"
    write(part, [0], close=False).abandon()
    with pytest.raises(UserError, match="resume") as e:
        CocoWriter(part)
    assert "\n" not in str(e.value)
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("x")
    with pytest.raises(UserError, match="resume"):
        CocoWriter(other)
    with pytest.raises(UserError, match="status.json"):
        CocoWriter(other, resume=True)
    with pytest.raises(UserError, match="already complete"):
        CocoWriter(ds_dir, resume=True)
    # An empty existing dir is fine, and resume=True on a fresh dir just starts.
    (tmp_path / "empty").mkdir()
    CocoWriter(tmp_path / "empty").close()
    CocoWriter(tmp_path / "fresh", resume=True).close()


def _edit_json(path, fn):
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


@pytest.mark.parametrize("case", ["missing_dir", "missing_ann", "corrupt_json", "missing_keys", "deleted_rgb",
                                  "deleted_depth", "unknown_image", "bad_category", "partial", "empty"])
def test_reader_errors(tmp_path, ds_dir, case):
    root, kw, expect = ds_dir, {}, None
    if case == "missing_dir":
        root, expect = tmp_path / "nope", "nope"
    elif case == "missing_ann":
        (ds_dir / "annotations.json").unlink()
        expect = "annotations.json"
    elif case == "corrupt_json":
        (ds_dir / "annotations.json").write_text('{"images": [')
        expect = "annotations.json"
    elif case == "missing_keys":
        (ds_dir / "annotations.json").write_text('{"images": []}')
        expect = "annotations.json"
    elif case == "deleted_rgb":
        (ds_dir / "rgb/000001.png").unlink()
        expect = "000001.png"
    elif case == "deleted_depth":
        (ds_dir / "depth/000002.png").unlink()
        expect = "000002.png"
    elif case == "unknown_image":
        _edit_json(ds_dir / "annotations.json", lambda d: d["annotations"][0].update(image_id=99))
        expect = "annotations.json.*unknown image_id 99"
    elif case == "bad_category":
        _edit_json(ds_dir / "annotations.json", lambda d: d["annotations"][0].update(category_id=99))
        expect = "annotations.json.*category_id 99"
    elif case == "partial":
        _edit_json(ds_dir / "status.json", lambda d: d.update(complete=False))
        expect = "status.json.*partial|partial.*status.json"
    elif case == "empty":
        _edit_json(ds_dir / "annotations.json", lambda d: (d.update(images=[], annotations=[])))
        kw, expect = {"min_images": 1}, "empty dataset"
    with pytest.raises(UserError, match=expect) as e:
        CocoDataset(root, **kw)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("which", ["rgb", "depth"])
def test_corrupt_png_raises_on_load(ds_dir, which):
    data = (ds_dir / f"{which}/000001.png").read_bytes()
    (ds_dir / f"{which}/000001.png").write_bytes(data[: len(data) // 3])  # truncated PNG
    ds = CocoDataset(ds_dir)  # files are read lazily: construction still works
    ds[0]
    with pytest.raises(UserError, match=f"{which}/000001.png"):
        ds[1]
    (ds_dir / f"{which}/000001.png").write_bytes(b"\x89PNG not really")
    with pytest.raises(UserError, match=f"{which}/000001.png"):
        ds[1]


def test_cocoeval_gt_against_itself_is_perfect(ds_dir):
    from pycocotools.cocoeval import COCOeval

    ds = CocoDataset(ds_dir, load_depth=False)
    gt = ds.coco
    dets = [{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"],
             "segmentation": a["segmentation"], "score": 1.0} for a in gt.dataset["annotations"]]
    assert dets
    for iou_type in ("bbox", "segm"):
        with contextlib.redirect_stdout(io.StringIO()):
            dt = gt.loadRes([dict(d) for d in dets])
            ev = COCOeval(gt, dt, iou_type)
            ev.evaluate()
            ev.accumulate()
            ev.summarize()
        assert ev.stats[1] == pytest.approx(1.0), iou_type  # AP50
        assert ev.stats[0] == pytest.approx(1.0), iou_type  # AP50:95 too: identical instances


def test_render_dataset_grid(tmp_path, ds_dir):
    from alp.eval.show import overlay_instances, render_dataset_grid

    out = render_dataset_grid(ds_dir, tmp_path / "viz" / "grid.png", n=4, cols=2, seed=1)
    assert out.stat().st_size > 0 and not out.with_name("grid.png.tmp").exists()
    with Image.open(out) as im:
        im.load()
        assert im.width > 100 and im.height > 50

    # Predictions-style input: float masks [K,1,H,W] and scores, drawn on a bare Figure.
    import torch
    from matplotlib.figure import Figure

    ds = CocoDataset(ds_dir)
    image, t = ds.subset([0])[0]
    fig = Figure()
    ax = fig.add_subplot()
    overlay_instances(ax, image, t["boxes"], t["labels"], t["masks"][:, None].float() * 0.9,
                      scores=torch.tensor([0.9, 0.2]), score_threshold=0.5, title="pred")
    assert len(ax.patches) == 1 and len(ax.texts) == 1 and "0.90" in ax.texts[0].get_text()
