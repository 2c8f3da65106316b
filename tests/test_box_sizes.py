"""scripts/box_sizes.py: the box-size shares, median height and category mix, by known answers."""
import importlib.util
from pathlib import Path

spec = importlib.util.spec_from_file_location("box_sizes", Path(__file__).parents[1] / "scripts" / "box_sizes.py")
bs = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bs)


def test_box_sizes_known_answer():
    # areas 2500 (> 48^2 = 2304), 2304 (not larger), 100 and 255 (< 16^2 = 256); heights 50, 48, 10, 15
    boxes = [[0, 0, 50, 50], [0, 0, 48, 48], [0, 0, 10, 10], [0, 0, 17, 15]]
    ann = {"images": [{"id": 1}, {"id": 2}], "categories": [{"id": 1, "name": "imp"}, {"id": 2, "name": "tree"}],
           "annotations": [{"bbox": b, "category_id": 1 + (i == 3)} for i, b in enumerate(boxes)]}
    s = bs.box_sizes(ann)
    assert s["images"] == 2 and s["instances"] == 4 and s["per_image"] == 2.0
    assert s["large_pct"] == 25.0 and s["small_pct"] == 50.0 and s["median_height_px"] == 31.5
    assert s["category_pct"] == {"imp": 75.0, "tree": 25.0}
    assert bs.box_sizes({"images": [{"id": 1}], "categories": [], "annotations": []}) == {"images": 1, "instances": 0}
