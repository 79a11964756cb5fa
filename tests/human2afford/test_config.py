import pytest

from human2afford.config import ConfigError, PipelineConfig, load_config
from human2afford.dag import stage_keys, validate_backends


def test_defaults_validate_and_hash_is_stable():
    a, b = PipelineConfig(), PipelineConfig()
    assert a.config_hash() == b.config_hash()


def test_toml_file_and_overrides(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[track]\nnum_points = 120\n[run]\nshard_size = 2\n")
    cfg = load_config(f, ["keyframes.max_gap_s=1.5", "mask.backend=depth-grabcut"], executor="serial")
    assert cfg.track.num_points == 120 and cfg.run.shard_size == 2 and cfg.run.executor == "serial"
    assert cfg.keyframes.max_gap_s == 1.5 and cfg.mask.backend == "depth-grabcut"


@pytest.mark.parametrize("override", ["track.num_points=2", "nosuch.key=1", "track.bogus=3", "no_equals_sign"])
def test_bad_overrides_are_config_errors(override):
    with pytest.raises(ConfigError):
        load_config(None, [override])


def test_unknown_backend_lists_the_known_ones():
    cfg = load_config(None, ["depth.backend=metric3d-typo"])
    with pytest.raises(ConfigError, match="known: auto, sidecar"):
        validate_backends(cfg)


def test_run_section_does_not_change_results_hash():
    assert load_config(None, [], executor="serial").config_hash() == load_config(None, [], shard_size=9).config_hash()


def test_stage_keys_change_from_the_changed_stage_on():
    base = stage_keys(PipelineConfig())
    changed = stage_keys(load_config(None, ["track.num_points=123"]))
    order = list(base)
    i = order.index("track")
    assert all(base[s] == changed[s] for s in order[:i])
    assert all(base[s] != changed[s] for s in order[i:])
