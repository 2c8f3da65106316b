"""`alp eval-policy`: fixed-episode coverage of a run's policy, on the real simulator."""
import pytest
import torch

from alp.config import load_config
from alp.errors import UserError
from alp.rl.evaluate import evaluate_policy, paired, policy_from_run, run_config
from alp.rl.trainer import Pretrainer, pretrain

SCENES = "freedoom2:MAP01,freedoom2:MAP03"


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("evalpol") / "rnd_alp"
    cfg = load_config("rnd_alp", "smoke", ["log.progress=false", "collect.enabled=false"])
    code, _ = pretrain(cfg, out, max_updates=2, log=False)
    assert code == 0
    return out


def test_start_checkpoint_is_the_trainers_initial_policy(tmp_path, smoke_run):
    cfg = run_config(smoke_run / "config.yaml")
    start = policy_from_run(smoke_run, cfg, "start").state_dict()
    fresh = Pretrainer(cfg, tmp_path / "fresh", log=False)
    try:
        init = fresh.nets.actor_critic.state_dict()
    finally:
        fresh.close()
    assert all(torch.equal(start[k], init[k]) for k in init)
    final = policy_from_run(smoke_run, cfg, "final").state_dict()
    assert any(not torch.equal(final[k], init[k]) for k in init), "two updates changed the weights"


def test_fixed_episodes_are_reproducible_and_pair_up(smoke_run):
    kw = dict(split=SCENES, episodes_per_scene=2, max_steps=40, progress=False)
    a = evaluate_policy(smoke_run, checkpoint="final", **kw)
    b = evaluate_policy(smoke_run, checkpoint="final", **kw)
    assert [e["coverage"] for e in a["episodes"]] == [e["coverage"] for e in b["episodes"]]
    assert len(a["episodes"]) == 4 and all(0 < e["coverage"] <= 1 and e["steps"] == 40 for e in a["episodes"])
    assert {e["scene"] for e in a["episodes"]} == set(SCENES.split(","))
    assert all(sum(e["actions"]) == e["steps"] and 0 <= e["repeats"] <= e["steps"] - 1 for e in a["episodes"])
    assert a["repeat_rate"] == b["repeat_rate"] and sum(a["action_shares"]) == pytest.approx(1, abs=1e-3)
    start = evaluate_policy(smoke_run, checkpoint="start", **kw)
    # same scenes and starts: the first pose of each path is the same for both policies
    for sa, ss in zip(a["trajectories"].values(), start["trajectories"].values()):
        assert all((x[0] == y[0]).all() for x, y in zip(sa, ss))
    p = paired(a, start)  # every episode pairs with the start policy's (same scene, index, start)
    assert p["pairs"] == 4 and 0 <= p["a_better"] <= 4
    diffs = [x["coverage"] - y["coverage"] for x, y in zip(a["episodes"], start["episodes"])]
    assert p["mean_diff"] == pytest.approx(sum(diffs) / 4)


def test_paired_known_answer():
    """Pairs by (scene, index, start), whatever the order; an episode the other lacks is left out."""
    a = {"episodes": [{"scene": "m1", "index": 0, "start": [1, 2], "coverage": 0.5},
                      {"scene": "m1", "index": 1, "start": [3, 4], "coverage": 0.3},
                      {"scene": "m2", "index": 0, "start": [5, 6], "coverage": 0.9}]}
    b = {"episodes": [{"scene": "m1", "index": 1, "start": [3, 4], "coverage": 0.4},
                      {"scene": "m1", "index": 0, "start": [1, 2], "coverage": 0.2},
                      {"scene": "m2", "index": 0, "start": [7, 7], "coverage": 0.1}]}  # other start
    p = paired(a, b)
    assert p["pairs"] == 2 and p["a_better"] == 1
    assert p["mean_diff"] == pytest.approx(0.1) and p["se"] == pytest.approx(0.2)  # diffs 0.3, -0.1


def test_bad_run_dir_is_a_one_line_error(tmp_path):
    with pytest.raises(UserError, match="no config.yaml"):
        evaluate_policy(tmp_path, progress=False)


def test_episodes_with_other_starts_do_not_pair(smoke_run):
    """Starts depend on a scene's place in the list: MAP03 alone is not MAP03 second."""
    kw = dict(episodes_per_scene=1, max_steps=5, progress=False)
    both = evaluate_policy(smoke_run, split=SCENES, **kw)
    alone = evaluate_policy(smoke_run, split="freedoom2:MAP03", **kw)
    with pytest.raises(UserError, match="share no episodes"):
        paired(alone, both)


def test_action_stats_known_answer():
    """Two episodes: F F L R (one repeat) and L L L (two repeats)."""
    from alp.rl.evaluate import action_stats

    eps = [{"actions": [2, 1, 1], "repeats": 1}, {"actions": [0, 3, 0], "repeats": 2}]
    out = action_stats(eps)
    assert out["action_shares"] == [round(2 / 7, 4), round(4 / 7, 4), round(1 / 7, 4)]
    assert out["repeat_rate"] == round(3 / 5, 4)  # 3 transitions + 2 transitions
    assert out["repeat_rate_if_independent"] == round((4 + 16 + 1) / 49, 4)  # the pooled shares squared
    assert out["one_action_episodes"] == 1  # L L L; F F L R's largest share is 1/2
