"""The typed configuration (augment.config.Config): sections as dataclasses, the TOML's shape
from to_dict, and load_config returning the typed object with the schema's checks."""

import dataclasses

import pytest

from augment.config import DEFAULTS, SECTIONS, Config, ConfigError, config_hash, load_config


def test_every_section_and_key_is_typed_and_round_trips():
    cfg = load_config(None)
    assert isinstance(cfg, Config)
    for name, cls in SECTIONS.items():
        sec = getattr(cfg, name)
        assert isinstance(sec, cls)
        for f in dataclasses.fields(cls):
            v = getattr(sec, f.name)
            expected = {"str": str, "int": int, "float": (int, float), "bool": bool, "list": list}[f.type]
            assert isinstance(v, expected), (name, f.name, v)
    again = Config.from_dict(cfg.to_dict(), cfg.origin)
    assert again.to_dict() == cfg.to_dict() and config_hash(again) == config_hash(cfg)
    assert set(DEFAULTS) == set(SECTIONS) and DEFAULTS["shards"]["format"] == "flac24"


def test_to_dict_is_a_copy_and_replace_keeps_the_original():
    cfg = load_config(None)
    d = cfg.to_dict()
    d["mix"]["test_snrs_db"].append(99)
    assert 99 not in cfg.mix.test_snrs_db
    sub = cfg.replace(estimate={"talkers": 2})
    assert sub.estimate.talkers == 2 and cfg.estimate.talkers == 0
    assert config_hash(sub) != config_hash(cfg)


def test_from_dict_rejects_unknown_sections_and_keys():
    with pytest.raises(ConfigError, match="unknown sections"):
        Config.from_dict({"mixx": {}})
    with pytest.raises(ConfigError, match="snr_minimum"):
        Config.from_dict({"mix": {"snr_minimum": 1}}, "x.toml")


def test_load_config_still_checks_ranges(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[mix]\nsnr_min_db = 30\nsnr_max_db = 10\n")
    with pytest.raises(ConfigError, match=r"bad.toml: \[mix\] snr_min_db = 30 is above snr_max_db"):
        load_config(p)


@pytest.mark.parametrize("name", ["..", ".", ".hidden"])
def test_a_pipeline_name_that_would_leave_the_output_folders_is_refused(tmp_path, name):
    """[pipeline] name = ".." made work/../ and shards/../<technique>/: the user's project folder."""
    p = tmp_path / "dots.toml"
    p.write_text(f'[pipeline]\nname = "{name}"\n')
    with pytest.raises(ConfigError, match=r"dots.toml: \[pipeline\] name = .*not starting with '\.'"):
        load_config(p)
    p.write_text('[pipeline]\nname = "my.device_2"\n')
    assert load_config(p).pipeline.name == "my.device_2"


def test_a_misspelt_section_is_named_as_a_section(tmp_path):
    p = tmp_path / "sec.toml"
    p.write_text("[shard]\nmax_count = 3\n")
    with pytest.raises(ConfigError, match=r"sec.toml: unknown section \[shard\] \(did you mean \[shards\]\?\)"):
        load_config(p)
