"""Configs: scales, overrides, strict keys, saved resolved config."""
import pytest
import yaml

from alp.config import CONFIG_DIR, SCALES, ConfigError, load_config, parse_overrides, save_config


def test_scale_and_overrides_apply_in_order():
    cfg = load_config("collect_eval", "smoke", ["env.resolution=256x192", "images_per_scene.test=9"])
    assert cfg["images_per_scene"] == {"train": 2, "test": 9}
    assert cfg["env"]["resolution"] == "256x192" and cfg["env"]["max_steps"] == 512
    assert cfg["scale"] == "smoke" and cfg["name"] == "collect_eval"
    assert load_config("collect_eval", "paper")["images_per_scene"] == {"train": 200, "test": 1000}


def test_unknown_key_is_one_line_error_listing_valid_keys():
    with pytest.raises(ConfigError) as e:
        load_config("collect_eval", "smoke", ["env.resolutoin=1"])
    msg = str(e.value)
    assert "env.resolutoin" in msg and "resolution" in msg and "\n" not in msg


def test_unknown_config_and_scale():
    with pytest.raises(ConfigError, match="unknown config 'nope'.*collect_eval"):
        load_config("nope")
    with pytest.raises(ConfigError, match="unknown scale 'huge'"):
        load_config("collect_eval", "huge")
    with pytest.raises(ConfigError, match="key=value"):
        parse_overrides(["justakey"])


def test_values_are_yaml_typed_and_resolved_config_round_trips(tmp_path):
    assert parse_overrides(["a.b=3", "c=[1, 2]", "d=true", "e=1e-4"]) == {"a": {"b": 3}, "c": [1, 2], "d": True,
                                                                          "e": 1e-4}
    cfg = load_config("collect_eval", "cpu")
    save_config(cfg, tmp_path / "config.yaml")
    assert yaml.safe_load((tmp_path / "config.yaml").read_text()) == cfg


def _child(tmp_path, text: str, name: str = "child") -> str:
    path = tmp_path / f"{name}.yaml"
    path.write_text(text)
    return str(path)


def test_child_top_level_value_beats_parent_scale_value(tmp_path):
    """Precedence: parent base < parent scale < child base < child scale < overrides."""
    child = _child(tmp_path, "base: _pretrain\nmodel: {hidden_size: 128}\nppo: {epochs: 3}\n"
                             "scales:\n  cpu: {ppo: {epochs: 2}}\n")
    # _pretrain's smoke scale sets hidden_size 64 and its cpu scale 256; the child's 128 wins at both
    for scale in ("smoke", "cpu", "paper", None):
        assert load_config(child, scale)["model"]["hidden_size"] == 128, scale
    smoke = load_config(child, "smoke")
    assert smoke["model"]["backbone"]["width"] == 0.125  # what the child does not set stays the parent scale's
    assert smoke["ppo"]["epochs"] == 3 and load_config(child, "cpu")["ppo"]["epochs"] == 2  # child scale > child base
    assert load_config(child, "cpu", ["ppo.epochs=5", "model.hidden_size=32"])["ppo"]["epochs"] == 5
    assert load_config(child, "cpu", ["model.hidden_size=32"])["model"]["hidden_size"] == 32


def test_ppo_sf_keeps_its_encoder_at_every_scale_without_repeating_it():
    scales = yaml.safe_load((CONFIG_DIR / "ppo_sf.yaml").read_text()).get("scales", {})
    assert all("model" not in block for block in scales.values())
    for scale in ("smoke", "cpu", "paper"):
        m = load_config("ppo_sf", scale)["model"]
        assert (m["backbone"]["arch"], m["hidden_size"], m["core"]) == ("sf_conv", 512, "gru"), scale
    # as many envs as alp/bench/sample_factory.sh gives Sample Factory (2 workers x 8) at the 2-core scale
    assert load_config("ppo_sf", "cpu").num_envs == 16 and load_config("ppo_sf", "smoke").num_envs == 2


def test_bad_scales_block_and_inheritance_cycle_are_one_line_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"scales \['smok'\]; valid: .*smoke, cpu, cpu-long, paper"):
        load_config(_child(tmp_path, "base: _pretrain\nscales: {smok: {seed: 1}}\n"), "smoke")
    with pytest.raises(ConfigError, match="scales.smoke.sed"):
        load_config(_child(tmp_path, "base: _pretrain\nscales: {smoke: {sed: 1}}\n"), "smoke")
    # a key the schema knows as optional (unset in the shipped config) may be set by a scale block
    cfg = load_config(_child(tmp_path, "base: _pretrain\nscales: {smoke: {log: {snapshot_frames: [256]}}}\n"),
                      "smoke")
    assert cfg["log"]["snapshot_frames"] == [256] and "snapshot_frames" not in load_config("_pretrain", "smoke").log
    with pytest.raises(ConfigError, match="scales.smoke.speed.bf61"):
        load_config(_child(tmp_path, "base: _pretrain\nscales: {smoke: {speed: {bf61: true}}}\n"), "smoke")
    _child(tmp_path, "base: b.yaml\n", "a")
    with pytest.raises(ConfigError, match="inherits itself"):
        load_config(_child(tmp_path, "base: a.yaml\n", "b"))


@pytest.mark.parametrize("name", sorted(p.stem for p in CONFIG_DIR.glob("*.yaml")))
def test_every_shipped_config_resolves_typed_and_round_trips_at_every_scale(tmp_path, name):
    for scale in (None, *SCALES):
        cfg = load_config(name, scale)
        save_config(cfg, tmp_path / "config.yaml")
        assert yaml.safe_load((tmp_path / "config.yaml").read_text()) == cfg, scale  # plain YAML
        assert load_config(str(tmp_path / "config.yaml")) == cfg, scale               # and valid as a config


def test_paper_scale_renders_the_protocols_256x192_and_the_small_scales_160x120():
    """shared/protocol.md: RGB at 256x192 at the paper scale (ppo_sf keeps Sample Factory's 160x120)."""
    from alp.config import CONFIG_DIR

    envs = [p.stem for p in CONFIG_DIR.glob("*.yaml")
            if "env" in load_config(p.stem, "smoke") and p.stem not in ("_env", "ppo_sf")]
    assert {"rnd_alp", "rnd", "crl", "crl_alp", "random", "map_explorer", "collect_eval"} <= set(envs)
    for name in envs:
        assert load_config(name, "paper")["env"]["resolution"] == "256x192", name
        assert load_config(name, "cpu")["env"]["resolution"] == "160x120", name
    assert load_config("ppo_sf", "paper")["env"]["resolution"] == "160x120"


def _plain(x) -> bool:
    """Only YAML's and json's own types, at every depth."""
    if isinstance(x, dict):
        return all(isinstance(k, str) and _plain(v) for k, v in x.items())
    if isinstance(x, list):
        return all(_plain(v) for v in x)
    return x is None or isinstance(x, (bool, int, float, str))


@pytest.mark.parametrize("name,scale", [("rnd_alp", "smoke"), ("crl_original", "cpu"), ("ppo_sf", "cpu"),
                                        ("detect", "smoke"), ("depth", "paper"), ("probe", "smoke"),
                                        ("simclr", "smoke"), ("collect_eval", "smoke")])
def test_load_config_returns_the_typed_model_and_dumps_the_plain_dict_of_before(tmp_path, name, scale):
    """Issue 31: the validated model is what the code reads, by attribute; it is dumped to the
    plain dict of before (the keys the config sets) only for config.yaml and the cache keys."""
    from alp.config import check_config, to_dict
    from alp.config_schema import CONFIG_SCHEMAS, Section, schema_for
    from alp.reproduce.keys import make_key

    cfg = load_config(name, scale)
    d = cfg.to_dict()
    assert type(cfg) is schema_for(d) and type(cfg) in CONFIG_SCHEMAS.values() and _plain(d)
    assert check_config(d).to_dict() == d and to_dict(d) is d  # the dump is the validated dict, a fixed point
    for key, value in d.items():  # by attribute, and as the mapping of before, the same values
        got = getattr(cfg, key)
        assert (got.to_dict() if isinstance(got, Section) else got) == value == to_dict(cfg[key]), key
    assert list(cfg) == list(d) and {**cfg}.keys() == d.keys() and cfg == d and len(cfg) == len(d)
    save_config(cfg, tmp_path / "config.yaml")  # YAML: the dict, byte for byte as yaml writes it
    assert (tmp_path / "config.yaml").read_text() == yaml.safe_dump(d, sort_keys=False)
    assert make_key({"config": cfg}) == make_key({"config": d})  # a cache key cannot tell them apart


def test_sections_are_read_by_attribute_and_optional_keys_stay_unset():
    from alp.config_schema import PPO, Env, Pretrain

    cfg = load_config("rnd_alp", "smoke", ["ppo.lr=1e-3", "total_frames=1e3"])
    assert isinstance(cfg, Pretrain) and isinstance(cfg.ppo, PPO) and isinstance(cfg.env, Env)
    assert cfg.ppo.lr == 1e-3 and cfg.total_frames == 1000 and type(cfg.total_frames) is int
    assert cfg.env.size == (160, 120) and cfg.env.obs_wh is None  # env.resolution parsed once, at load
    assert load_config("rnd_alp", "paper").env.size == (256, 192)
    assert load_config("ppo_sf", "cpu").env.obs_wh == (128, 72)
    # an optional key the config leaves unset: None by attribute, absent from the mapping and the dump
    assert cfg.reward.momentum is None and "momentum" not in cfg.reward and "momentum" not in cfg.to_dict()["reward"]
    # a default the YAML base sets (issue 31): in the mapping and the dump, as any key
    assert cfg.ppo.overlap is False and cfg.ppo["overlap"] is False and cfg.to_dict()["ppo"]["overlap"] is False
    assert cfg.get("explorer") is None and "contrastive" not in cfg
    assert "size" not in cfg.env.to_dict()  # the parsed size is not a key: config.yaml keeps "160x120"
