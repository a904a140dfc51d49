"""A typo in ``source.pairs`` or ``scale.data`` is an error naming the key, never ignored."""

import pytest
from toy_batch import scale_config

from oca_bench.data.build import (
    DATA_LAYER_KEYS,
    PAIR_SETTINGS,
    build_source_datasets,
    check_data_settings,
)

SOURCE = {"format": "seven_scenes", "root": "/nonexistent", "synthetic": False, "pairs": {}}


def test_unknown_pair_setting_names_the_key_and_the_valid_ones(tmp_path):
    source = {**SOURCE, "pairs": {"fragment_frame": 3}}
    with pytest.raises(ValueError) as e:
        build_source_datasets(source, {}, cache_dir=tmp_path)  # before any data is read
    msg = str(e.value)
    assert msg.startswith("source.pairs.fragment_frame: unknown pair setting (valid: ")
    assert "fragment_frames" in msg and "\n" not in msg


def test_settings_the_caller_owns_are_not_pair_settings():
    # they were silently overwritten (source.split_protocol, the run's seed, ...)
    for key in ("seed", "split_protocol", "on_bad_frame", "root"):
        with pytest.raises(ValueError, match=rf"^source\.pairs\.{key}: unknown pair setting"):
            check_data_settings({**SOURCE, "pairs": {key: 1}}, {})


def test_unknown_scale_data_key_is_an_error(tmp_path):
    with pytest.raises(ValueError, match=r"^scale\.data\.synthetic_scene: unknown data setting"):
        build_source_datasets(SOURCE, {"synthetic_scene": 2}, cache_dir=tmp_path)


def test_a_missing_source_key_is_an_error_naming_it(tmp_path):
    """No default in code: a data config names every key the data layer reads."""
    with pytest.raises(ValueError) as e:
        build_source_datasets(SOURCE, {}, cache_dir=tmp_path, name="targets.tum")
    assert str(e.value).startswith("targets.tum: no split_protocol, on_bad_frame (a data config")
    synthetic = {**SOURCE, "synthetic": True, "split_protocol": "official", "on_bad_frame": "skip"}
    with pytest.raises(ValueError, match=r"^source: no domain, scenes, frames, sequences_per_"):
        build_source_datasets(synthetic, {}, cache_dir=tmp_path)


def test_target_sources_are_named_in_the_message():
    with pytest.raises(ValueError, match=r"^targets\.scannet\.pairs\.overlap: unknown"):
        check_data_settings({"pairs": {"overlap": 0.3}}, {}, name="targets.scannet")


@pytest.mark.parametrize("scale", ["smoke", "cpu", "paper"])
def test_every_shipped_scale_and_the_known_data_layer_keys_pass(scale):
    data = scale_config(scale)["data"]
    check_data_settings({"pairs": {"overlap_threshold": None, "augment_train": False}}, data)
    fractions = {"temporal_train_fraction": 0.7, "temporal_test_fraction": 0.3}  # checked values
    every = {**dict.fromkeys(PAIR_SETTINGS), **fractions}
    check_data_settings({"pairs": every}, dict.fromkeys(DATA_LAYER_KEYS))
