"""scripts/seed_makespan.py: list scheduling and the filling of unfinished nodes, by known answers."""
import importlib.util
from pathlib import Path

spec = importlib.util.spec_from_file_location("seed_makespan", Path(__file__).parents[1] / "scripts" / "seed_makespan.py")
sm = importlib.util.module_from_spec(spec)
spec.loader.exec_module(sm)


def test_makespan_schedules_ready_nodes_on_free_workers():
    plan = {"eval/test": {"deps": []}, "pretrain/a/s0": {"deps": []},
            "finetune/detect/a@a/s0": {"deps": ["pretrain/a/s0"]}}
    cpu = {"eval/test": 60.0, "pretrain/a/s0": 60.0, "finetune/detect/a@a/s0": 30.0}
    assert sm.makespan(plan, cpu, 2) == (150.0, 90.0)  # both start at 0; the fine-tune waits for its run
    assert sm.makespan(plan, cpu, 1) == (150.0, 150.0)


def test_fill_missing_takes_the_median_of_the_same_kind_and_never_fills_pretraining():
    cpu = {"finetune/detect/a@a/s0": 10.0, "finetune/detect/b@b/s0": 20.0, "finetune/detect/c@c/s0": 40.0,
           "finetune/depth/a@a/s0": 7.0, "pretrain/a/s0": 100.0}
    missing = ["finetune/detect/d@d/s0", "finetune/depth/b@b/s0", "pretrain/d/s0", "evaluate/detect/a@a/s0/test"]
    assert sm.fill_missing(cpu, missing) == ["finetune/detect/d@d/s0", "finetune/depth/b@b/s0"]
    assert cpu["finetune/detect/d@d/s0"] == 20.0 and cpu["finetune/depth/b@b/s0"] == 7.0
    assert "pretrain/d/s0" not in cpu and "evaluate/detect/a@a/s0/test" not in cpu


def test_fill_from_takes_the_same_named_node_of_another_run(tmp_path):
    import json
    import pytest
    (tmp_path / "nodes").mkdir()
    (tmp_path / "nodes" / sm.node_file("finetune/detect/a@a/s0")).write_text(json.dumps({"cpu_seconds": 33.0}))
    cpu = {"pretrain/a/s0": 100.0}
    missing = ["finetune/detect/a@a/s0", "finetune/depth/a@a/s0"]
    assert sm.fill_from(cpu, missing, tmp_path) == ["finetune/detect/a@a/s0"]
    assert cpu == {"pretrain/a/s0": 100.0, "finetune/detect/a@a/s0": 33.0}
    with pytest.raises(SystemExit, match="no nodes/ folder"):
        sm.fill_from(cpu, missing, tmp_path / "nowhere")
