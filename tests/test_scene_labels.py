"""Long ``--scenes`` lists: progress bars, summary lines and titles name the set shortly
(``alp.envs.scenes.scene_label``); the full list goes only into the JSON.

Three maps spelled out (``freedoom2:MAP01,freedoom2:MAP02,freedoom2:MAP03``, 47 characters)
are already "long", so each command runs on the real simulator and maps in seconds.
"""
from __future__ import annotations

import json

from alp.cli import main
from alp.envs.scenes import SPLITS, scene_label

LONG = "freedoom2:MAP01,freedoom2:MAP02,freedoom2:MAP03"
NAMES = LONG.split(",")


def test_scene_label_names_splits_short_lists_and_counts():
    assert scene_label("train") == "train" and scene_label("test") == "test"
    assert scene_label(SPLITS["test"]) == "test"  # a list that is exactly a split
    assert scene_label(",".join(m.split(":")[1].lower() for m in SPLITS["test"])) == "test"  # MAP07 = freedoom2:MAP07
    assert scene_label("MAP01,MAP03") == "MAP01,MAP03"
    assert scene_label(LONG) == "3 scenes" and scene_label(NAMES) == "3 scenes"
    many = ",".join(SPLITS["train"] + SPLITS["test"] + SPLITS["train"][:6])
    assert scene_label(many) == "36 scenes"
    assert scene_label(["a-very-long-path/to/a/custom/map.wad:MAP01"]) == "1 scene"


def _assert_short(text: str, label: str = "3 scenes") -> None:
    assert label in text, text[-2000:]
    assert LONG not in text and NAMES[1] not in text, text[-2000:]


def test_pretrain_and_eval_policy_label_the_scene_set(tmp_path, capsys):
    """``alp pretrain --scenes LONG`` of the random policy (one update, no dataset), then
    ``alp eval-policy --scenes LONG`` on it: bars and summary lines say "3 scenes"."""
    run = tmp_path / "random"
    assert main(["pretrain", "--config", "random", "--scale", "smoke", "--max-updates", "1", "--out", str(run),
                 "--scenes", LONG, "log.progress=true", "collect.enabled=false"]) == 0
    out = capsys.readouterr()
    _assert_short(out.err)
    assert "pretrain random 3 scenes" in out.err

    assert main(["eval-policy", str(run), "--scenes", LONG, "--episodes-per-scene", "1", "--max-steps", "3"]) == 0
    out = capsys.readouterr()
    _assert_short(out.out + out.err)  # the progress bar (stderr) and the summary line
    assert "episodes of 3 scenes" in out.out
    res = json.loads((run / "eval_policy_scenes_final.json").read_text())
    assert res["split"] == "3 scenes" and res["scenes"] == NAMES
    assert [e["scene"] for e in res["episodes"]] == NAMES


def test_collect_eval_scenes_stats_and_show_map_label_the_scene_set(tmp_path, capsys):
    assert main(["collect-eval", "--scenes", LONG, "--images-per-scene", "1", "--out", str(tmp_path / "ev")]) == 0
    out = capsys.readouterr()
    _assert_short(out.out + out.err)
    info = json.loads((tmp_path / "ev" / "annotations.json").read_text())["info"]
    assert info["scenes_used"] == NAMES and "3 scenes" in info["description"]

    assert main(["scenes", "stats", "--scenes", LONG, "--json", str(tmp_path / "stats.json")]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[-1].startswith("3 scenes: 3 maps")
    assert [r["scene"] for r in json.loads((tmp_path / "stats.json").read_text())] == NAMES

    assert main(["show-map", "--scenes", LONG, "--samples", "2", "--out", str(tmp_path / "m.png")]) == 0
    out = capsys.readouterr()
    _assert_short(out.out + out.err)
    assert (tmp_path / "m.png").stat().st_size > 0
