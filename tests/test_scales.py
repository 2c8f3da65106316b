"""What the scales promise: the backbone Stage 1 trains is the one Stage 2 fine-tunes, at every
scale, and the cpu-long scale's own tables and budgets (docs/calibration.md) hold together."""
import pytest

from alp.config import SCALES, load_config
from alp.reproduce import tables as T
from alp.reproduce.graph import Planner

RESNET_TASKS = ("detect", "depth", "probe")


@pytest.mark.parametrize("scale", [s for s in SCALES if s != "paper"])  # paper: ViT-B/16 depth, as the paper
def test_stage2_builds_the_backbone_that_stage1_trains(scale):
    b = load_config("rnd_alp", scale)["model"]["backbone"]
    for task in RESNET_TASKS:
        m = load_config(task, scale)["model"]
        assert (m["arch"], m["width"]) == (b["arch"], b["width"]), (scale, task)


def test_cpu_long_budgets_and_tables(tmp_path):
    pre, det = load_config("rnd_alp", "cpu-long"), load_config("detect", "cpu-long")
    cpu = load_config("rnd_alp", "cpu")
    assert pre["total_frames"] == 3 * cpu["total_frames"]  # the budget study's choice
    assert pre["collect"]["events"] == 100 and pre["collect"]["images_per_scene"] * 25 == 4000
    assert all(f < pre["total_frames"] for f in pre["log"]["snapshot_frames"])  # the budget study's points
    assert pre["collect"]["min_instances"] == 1 and pre["speed"] == {"bf16": True}
    # T3Q fine-tunes a quarter of the scale's detection steps; it belongs to cpu-long only
    t3q = dict(o.split("=") for o in T.TABLES["T3Q"].finetune)
    assert 4 * int(t3q["train.max_steps"]) == det["train"]["max_steps"]
    assert T.TABLES["T3Q"].scales == ("cpu-long",)
    plan = Planner("cpu-long", 1, tmp_path).plan(["T3", "T3Q"], methods={"rnd_alp", "scratch"})
    quarter = [n for n in plan.nodes if n.startswith("finetune/detect/") and n.split("/")[2].endswith("+T3Q")]
    assert sorted(quarter) == ["finetune/detect/rnd_alp@rnd_alp+T3Q/s0", "finetune/detect/scratch@rnd_alp+T3Q/s0"]
    # the quarter-budget fine-tunes share the full ones' data and init, not their keys
    full = plan.nodes["finetune/detect/scratch@rnd_alp/s0"]
    short = plan.nodes["finetune/detect/scratch@rnd_alp+T3Q/s0"]
    assert full.deps == short.deps and full.key != short.key


def test_t4r_pairs_t1s_and_t4s_rnd_rows_and_runs_nothing_of_its_own(tmp_path):
    """T4R sets T1's RND row beside T4's: the same nodes (same keys), so it costs nothing, and its
    two fine-tunes read one dataset and differ only in their initial weights."""
    both = Planner("cpu-long", 1, tmp_path).plan(["T1", "T4"], methods={"rnd", "rnd_alp"})
    t4r = Planner("cpu-long", 1, tmp_path).plan(["T4R"], methods={"rnd", "rnd_alp"})
    assert set(t4r.nodes) <= set(both.nodes)
    assert all(t4r.nodes[n].key == both.nodes[n].key for n in t4r.nodes)
    own, other = t4r.nodes["finetune/detect/rnd@rnd/s0"], t4r.nodes["finetune/detect/rnd_alp@rnd/s0"]
    assert own.spec["data"] == other.spec["data"] and own.spec["init"] != other.spec["init"]
    assert {k: v for k, v in own.spec.items() if k != "init"} == {k: v for k, v in other.spec.items() if k != "init"}
