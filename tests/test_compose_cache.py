"""oca_bench.config.compose_cache: a kept defaults tree and merge give Hydra's own config."""

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.errors import HydraException
from omegaconf import OmegaConf

from oca_bench import CONF_DIR
from oca_bench.config import compose_cache


def _compose(overrides, config_dir=CONF_DIR):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(config_dir), version_base="1.3"):
        cfg = compose("config", overrides=list(overrides), return_hydra_config=True)
    out = OmegaConf.to_container(cfg, resolve=False)
    out["hydra"]["runtime"].pop("cwd")
    return out


@pytest.fixture
def plain_hydra():
    """Hydra without the cache for the test, the cache back (and empty) after it."""
    compose_cache.uninstall()
    yield
    compose_cache.install()


def _search_dir(tmp_path, value: int):
    extra = tmp_path / "extra" / "scale"
    extra.mkdir(parents=True, exist_ok=True)
    (extra / "mine.yaml").write_text(
        f"# @package _global_\ndefaults:\n  - smoke\n  - _self_\nscale:\n  name: mine{value}\n"
    )
    return tmp_path / "extra"


def _override_sets(tmp_path):
    search = _search_dir(tmp_path, 1)
    return [
        [],
        ["scale=smoke"],
        ["+experiment=zero_shot", f"paths.outputs={tmp_path}/a"],
        ["+experiment=zero_shot", f"paths.outputs={tmp_path}/b", "trainer.processes=2"],
        ["+experiment=zero_shot", "scale=smoke", "scale.eval.max_test_pairs=3"],
        ["recipe=matr", "scale=paper", "scale.model.grayscale=true"],
        ["+experiment=ablation", "oca.T=4", "++extra_key=1"],
        ["+experiment=zero_shot", "~tracking", "+extra_dict={a: 1, b: [2, 3]}"],
        [f"hydra.searchpath=[file://{search}]", "scale=mine"],
        ["hydra.job.chdir=false", "hydra.run.dir=/tmp/x", "scale=smoke"],
    ]


def test_kept_composes_equal_hydra_s_own(tmp_path, plain_hydra):
    sets = _override_sets(tmp_path)
    want = [_compose(s) for s in sets]
    assert compose_cache.install()
    first = [_compose(s) for s in sets]  # kept here
    again = [_compose(s) for s in sets]  # from what was kept
    for s, w, a, b in zip(sets, want, first, again):
        assert a == w, s
        assert b == w, s
    stats = compose_cache.stats()
    assert stats["hits"] >= len(sets) and stats["entries"] >= len(sets) - 2


def test_value_overrides_share_one_tree_and_change_nothing_kept(tmp_path):
    before = compose_cache.stats()["misses"]
    a = _compose(["+experiment=zero_shot", f"paths.outputs={tmp_path}/one", "seed=3"])
    b = _compose(["+experiment=zero_shot", f"paths.outputs={tmp_path}/two"])
    c = _compose(["+experiment=zero_shot", f"paths.outputs={tmp_path}/one", "seed=3"])
    assert compose_cache.stats()["misses"] - before <= 1
    assert a["paths"]["outputs"].endswith("/one") and b["paths"]["outputs"].endswith("/two")
    assert a["seed"] == 3 and b["seed"] != 3 and a == c


def test_a_changed_config_file_is_read_again(tmp_path):
    search = _search_dir(tmp_path, 1)
    ov = [f"hydra.searchpath=[file://{search}]", "scale=mine"]
    assert _compose(ov)["scale"]["name"] == "mine1"
    _search_dir(tmp_path, 22)  # another size (and mtime)
    assert _compose(ov)["scale"]["name"] == "mine22"


def test_a_failing_composition_fails_every_time_and_is_not_kept():
    entries = compose_cache.stats()["entries"]
    for _ in range(2):
        with pytest.raises(HydraException, match="no_such_scale"):
            _compose(["scale=no_such_scale"])
    assert compose_cache.stats()["entries"] == entries


def test_another_form_of_hydra_s_functions_is_left_alone(plain_hydra, monkeypatch):
    # plain_hydra first: torn down after monkeypatch has put Hydra's function back
    from hydra._internal import config_loader_impl as cli

    def create_defaults_list(repo, config_name, overrides_list, prepend_hydra):  # other form
        raise AssertionError("not to be called")

    monkeypatch.setattr(cli, "create_defaults_list", create_defaults_list)
    assert compose_cache.install() is False
    assert cli.create_defaults_list is create_defaults_list


def test_the_cache_is_installed_after_the_tests_that_remove_it():
    """The session's cache (tests/conftest.py) is back after the tests above remove it."""
    assert compose_cache._ORIG, "a test above left Hydra without the cache"


def test_a_search_path_folder_too_large_to_watch_is_composed_and_not_kept(tmp_path, monkeypatch):
    search = _search_dir(tmp_path, 5)
    for i in range(3):
        (search / f"other{i}.txt").write_text("x")
    monkeypatch.setattr(compose_cache, "MAX_FILES", 3)  # the folder holds 4 files
    before = compose_cache.stats()
    ov = [f"hydra.searchpath=[file://{search}]", "scale=mine"]
    assert _compose(ov)["scale"]["name"] == "mine5"
    after = compose_cache.stats()
    assert after["unkept"] == before["unkept"] + 1 and after["entries"] == before["entries"]
