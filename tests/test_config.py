"""Configs: scales, overrides, strict keys, saved resolved config."""
import pytest
import yaml

from alp.config import ConfigError, load_config, parse_overrides, save_config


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
