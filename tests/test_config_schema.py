"""The typed config (alp.config_schema): every key's type and range, the rules between keys, one-line errors."""
import pytest

from alp.config import ConfigError, check_config, load_config
from alp.errors import UserError


def _error(name: str, *overrides: str, scale: str = "smoke") -> str:
    with pytest.raises(ConfigError) as e:
        load_config(name, scale, list(overrides))
    msg = str(e.value)
    assert "\n" not in msg, msg
    return msg


@pytest.mark.parametrize("name, override, expect", [
    ("rnd_alp", "ppo.lr=abc", "ppo.lr='abc'; valid: a number >= 0 (default 0.00025)"),
    ("rnd_alp", "seed=1.5", "seed=1.5; valid: an integer >= 0"),
    ("rnd_alp", "num_envs=0", "num_envs=0; valid: an integer >= 1 (default 2)"),
    ("rnd_alp", "num_envs=true", "num_envs=True; valid: an integer >= 1"),
    ("rnd_alp", "collect.enabled=1", "collect.enabled=1; valid: true or false"),
    ("rnd_alp", "model.core=rnn", "model.core='rnn'; valid: one of lstm, gru"),
    ("rnd_alp", "model.backbone.arch=resnet101", "valid: one of resnet18, resnet34, resnet50, vit_b_16, sf_conv"),
    ("rnd_alp", "ppo.normalize_rewards=0", "valid: one of rewards, returns, centered, false"),  # 0 is not false
    ("rnd_alp", "ppo.gamma=1.5", "ppo.gamma=1.5; valid: a number >= 0 and <= 1"),
    ("rnd_alp", "device=gpu", "device='gpu'; valid: auto, cpu, cuda or cuda:N"),
    ("rnd_alp", "env.resolution=big", "env.resolution='big'; valid: WxH"),
    ("rnd_alp", "env.scenes=[]", "env.scenes=[]; valid: a split name (train, test) or a list of wad:MAP"),
    ("detect", "train.lr=abc", "train.lr='abc'; valid: a number > 0 (default 0.01)"),
    ("detect", "model.anchor_sizes=[8,16]", "model.anchor_sizes=[8, 16]; valid: a list of 5 anchor sizes"),
    ("detect", "eval.backend=cocoapi", "valid: one of pycocotools, faster_coco_eval"),
    ("depth", "train.loss=huber", "train.loss='huber'; valid: one of l1, l2, silog"),
    ("depth", "train.milestones=[0.5,1.5]", "valid: a list of fractions of max_steps strictly between 0 and 1"),
    ("simclr", "optim.batch_size=1", "optim.batch_size=1; valid: an integer >= 2"),
    ("simclr", "data.holdout=1", "data.holdout=1; valid: a number > 0 and < 1"),
    ("collect_eval", "images_per_scene.test=0", "images_per_scene.test=0; valid: an integer >= 1"),
])
def test_a_bad_value_names_key_value_and_what_is_valid(name, override, expect):
    assert expect in _error(name, override)


def test_values_are_coerced_to_their_key_type():
    cfg = load_config("rnd_alp", "smoke", ["total_frames=1e6", "ppo.lr=1", "idm.coef=2"])
    assert cfg["total_frames"] == 1_000_000 and type(cfg["total_frames"]) is int
    assert type(cfg["ppo"]["lr"]) is float and type(cfg["idm"]["coef"]) is float
    assert load_config("depth", "smoke", ["train.max_steps=null", "image_size=null"])["image_size"] is None
    assert load_config("detect", "smoke", ["train.val_max_images=null"])["train"]["val_max_images"] is None
    assert load_config("rnd_alp", "smoke", ["ppo.normalize_rewards=false"])["ppo"]["normalize_rewards"] is False


@pytest.mark.parametrize("name, overrides, expect", [
    # today a k >= num_steps leaves no k+1-frame window in a rollout: the IDM loss is silently 0
    ("rnd_alp", ["idm.k=32"], "idm.k=32; valid: < ppo.num_steps=32 when idm.enabled"),
    ("rnd_alp", ["ppo.num_steps=8", "idm.k=8"], "idm.k=8; valid: < ppo.num_steps=8"),
    # (the smoke scale's start rule also counts labels: it is switched off where labels are)
    ("rnd_alp", ["env.labels=false", "env.start_min_instances=0"], "collect.enabled=true needs env.labels=true"),
    ("rnd_alp", ["env.labels=false", "collect.enabled=false"], "env.start_min_instances=1 needs env.labels=true"),
    ("rnd_alp", ["num_envs=4", "env_groups=3", "ppo.num_minibatches=1"],
     "env_groups=3; valid: 1, or a divisor of num_envs=4"),
    ("rnd_alp", ["num_envs=3"], "ppo.num_minibatches=2; valid: a divisor of num_envs=3"),
    ("rnd_alp_cpc", ["ppo.num_minibatches=2"], "contrastive.type=cpc needs >= 2 envs per minibatch"),
    ("map_explorer", ["env.labels=false", "collect.enabled=false", "env.start_min_instances=0"],
     "method.policy=map needs env.labels=true"),
    ("rnd_alp", ["env.obs_size=128x72"], "env.obs_size=128x72 needs env.labels=false"),
    ("rnd", ["reward.encoder=policy"], "method.representation=reward needs a reward model with its own backbone"),
    ("rnd_alp", ["method.representation=idm"], "method.representation=idm needs idm.enabled=true and idm.encoder=own"),
    ("rnd_alp", ["reward.encoder=shared"], "reward.encoder=shared is for crl"),
    ("simclr", ["ssl.init=imagenet", "ssl.objective=cpc"], "ssl.init=imagenet is for simclr"),
])
def test_rules_between_keys_are_checked_at_load(name, overrides, expect):
    assert expect in _error(name, *overrides)


def test_rules_pass_where_they_should():
    """Each case sits at a rule's edge, and loads with the values asked for (not silently changed)."""
    cfg = load_config("rnd_alp", "smoke", ["idm.k=31"])                      # k + 1 = 32 frames fit
    assert cfg["idm"]["k"] + 1 == cfg["ppo"]["num_steps"] == 32
    with pytest.raises(ConfigError, match="idm.k=32"):                          # one more does not
        load_config("rnd_alp", "smoke", ["idm.k=32"])
    cfg = load_config("rnd_alp", "smoke", ["idm.enabled=false", "idm.k=64"])  # no IDM, no rule
    assert cfg["idm"]["enabled"] is False and cfg["idm"]["k"] == 64
    cfg = load_config("rnd_alp", "smoke", ["env.labels=false", "collect.enabled=false", "env.start_min_instances=0"])
    assert (cfg["env"]["labels"], cfg["collect"]["enabled"], cfg["env"]["start_min_instances"]) == (False, False, 0)
    cfg = load_config("random", "smoke", ["num_envs=3"])                     # no PPO update, no minibatches
    assert cfg["num_envs"] == 3 and 3 % cfg["ppo"]["num_minibatches"] != 0
    cfg = load_config("ppo_sf", "cpu")                                       # obs_size with labels off
    assert cfg["env"]["obs_size"] and cfg["env"]["labels"] is False


def test_unknown_key_in_a_childs_own_section_is_refused(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text("base: _pretrain\nreward: {tempreature: 0.1}\n")
    msg = str(pytest.raises(ConfigError, load_config, str(path), "smoke").value)
    assert "unknown config key 'reward.tempreature'" in msg and "temperature" in msg and "\n" not in msg


def test_a_saved_config_with_the_removed_legacy_update_still_loads():
    """Every run's config.yaml until issue 31 holds ``speed.legacy_update: false``: it loads, without it."""
    cfg = load_config("rnd_alp", "smoke")
    assert "legacy_update" not in cfg["speed"]
    saved = {**cfg, "speed": {**cfg["speed"], "legacy_update": False}}
    assert check_config(saved) == cfg
    msg = str(pytest.raises(ConfigError, check_config, {**cfg, "speed": {"legacy_update": True}}).value)
    assert msg.startswith("speed.legacy_update=true: ") and "valid: false or unset" in msg and "\n" not in msg


# The keys issue 31 wrote out into the YAML bases, with their values; before, they were unset
# and their meaning lived in code.
EXPLICIT_DEFAULTS = {
    "rnd_alp": [("ppo", "normalize_advantages", False), ("ppo", "overlap", False),
                ("reward", "view_stats", "update"), ("reward", "draws", 1), ("speed", "bf16", False)],
    "detect": [("model", "roi_backward", "matmul")],
    "depth": [("model", "channels_last", True)],
}


@pytest.mark.parametrize("name", EXPLICIT_DEFAULTS)
def test_a_saved_config_without_the_explicit_defaults_loads_with_them(name, tmp_path):
    """A run's config.yaml (or checkpoint) saved before issue 31 lacks those keys: it loads with
    the values the shipped config now sets, keeps its own dump (a fine-tune's --resume compares
    it), and a pretraining --resume finds no change from the shipped config."""
    import torch
    import yaml

    cfg = load_config(name, "smoke")
    old = cfg.to_dict()
    for section, key, value in EXPLICIT_DEFAULTS[name]:
        assert old[section][key] == value  # written out by the YAML base
        del old[section][key]
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(old, sort_keys=False))
    saved = load_config(str(path))  # as alp reads a run's saved config.yaml
    for section, key, value in EXPLICIT_DEFAULTS[name]:
        assert getattr(getattr(saved, section), key) == value and key not in saved[section]
    assert saved.to_dict() == old and saved.model_dump() == cfg.model_dump()
    if name == "rnd_alp":
        from alp.rl.checks import check_start

        old["speed"]["legacy_update"] = False  # as every run's config.yaml held until issue 31
        ckpt = tmp_path / "run" / "checkpoint.pt"
        ckpt.parent.mkdir()
        torch.save({"config": old}, ckpt)
        assert check_start(cfg, ckpt.parent, True, ckpt, "cpu")["config"] == old  # no change: resumes
        msg = str(pytest.raises(UserError, check_start, load_config(name, "smoke", ["ppo.overlap=true"]),
                                ckpt.parent, True, ckpt, "cpu").value)
        assert "ppo.overlap: False -> True" in msg and "\n" not in msg


def test_check_config_checks_a_config_resolved_elsewhere():
    cfg = load_config("detect", "smoke").to_dict()  # a plain dict, as a saved config.yaml reads
    cfg["train"]["max_steps"] = 1e3  # e.g. a saved run's config with a new override merged in
    assert check_config(cfg)["train"]["max_steps"] == 1000
    cfg["train"]["max_steps"] = "many"
    with pytest.raises(ConfigError, match="train.max_steps='many'; valid: an integer >= 1"):
        check_config(cfg)
    with pytest.raises(ConfigError, match="cannot tell its kind"):
        check_config({"name": "x", "foo": 1})


def test_schema_choices_agree_with_the_code():
    """The schema names choices without importing torch; these are the code's own lists."""
    import alp.config_schema as S
    from alp.downstream.depth import LOSSES
    from alp.eval.coco_eval import BACKENDS
    from alp.explore.map_explorer import DEFAULTS
    from alp.models.backbone import ARCHS
    from alp.models.policy import ActorCritic
    from alp.ssl.objectives import CPC
    from alp.ssl.trainer import OBJECTIVES

    def choices(model, field):
        with pytest.raises(Exception) as e:
            model.model_fields[field].metadata[0].func("not a choice")
        return e.value.context["valid"]

    assert set(S.BACKBONE_ARCHS) == {*ARCHS, "vit_b_16", "sf_conv"}
    assert choices(S.PolicyModel, "core") == "one of " + ", ".join(ActorCritic.CORES)
    assert choices(S.DepthTrain, "loss") == "one of " + ", ".join(LOSSES)
    assert choices(S.DetectEval, "backend") == "one of " + ", ".join(BACKENDS)
    assert choices(S.SSLObjective, "objective") == "one of " + ", ".join(OBJECTIVES)
    assert choices(S.SSLObjective, "negatives") == "one of " + ", ".join(CPC.NEGATIVES)
    assert set(S.Explorer.model_fields) == set(DEFAULTS)
    typed = S.Explorer.model_validate(DEFAULTS).model_dump()
    assert {k: (type(v), v) for k, v in typed.items()} == {k: (type(v), v) for k, v in DEFAULTS.items()}
