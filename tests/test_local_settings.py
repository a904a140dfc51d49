"""local/ machine settings (lightning-hydra-template's ``optional local: default.yaml``, the file
git-ignored): a ``local/default.yaml`` of the package conf or of a ``hydra.searchpath`` folder is
read after the other groups and before the command line; without one nothing changes
(issue 29 item 7.3)."""

import subprocess

import pytest
from e2e_utils import cli_inproc, compose_cfg

from oca_bench import CONF_DIR, REPO_ROOT
from oca_bench.config.preflight import check_command_line
from oca_bench.config.schema import UsageError

LOCAL = """# @package _global_
paths:
  outputs: {out}
trainer:
  num_threads: 3
"""


def _machine(tmp_path, text: str) -> str:
    (tmp_path / "conf" / "local").mkdir(parents=True)
    (tmp_path / "conf" / "local" / "default.yaml").write_text(text)
    return f"hydra.searchpath=[file://{tmp_path / 'conf'}]"


def test_a_local_file_in_the_search_path_is_picked_up(tmp_path):
    search = _machine(tmp_path, LOCAL.format(out=tmp_path / "here"))
    cfg = compose_cfg(["+experiment=ablation", search])
    assert cfg.trainer.num_threads == 3 and cfg.paths.outputs == str(tmp_path / "here")
    # the command line still wins over the machine's settings
    cfg = compose_cfg(["+experiment=ablation", search, "trainer.num_threads=1"])
    assert cfg.trainer.num_threads == 1
    assert check_command_line(["experiment=ablation", search]) == 1  # and it validates


def test_without_a_local_file_nothing_changes():
    if (CONF_DIR / "local" / "default.yaml").exists():
        pytest.skip("this machine has its own conf/local/default.yaml")
    cfg = compose_cfg(["+experiment=ablation"])
    assert cfg.trainer.num_threads is None and "local" not in cfg
    assert check_command_line(["experiment=ablation"]) == 1


def test_a_bad_local_value_is_the_usual_one_line_error(tmp_path):
    search = _machine(tmp_path, "# @package _global_\ntrainer:\n  num_threads: 0\n")
    with pytest.raises(UsageError, match=r"^trainer.num_threads=0: expected an int >= 1"):
        check_command_line(["experiment=ablation", search])


def test_the_package_local_file_is_git_ignored():
    r = subprocess.run(
        ["git", "check-ignore", "-q", "oca_bench/conf/local/default.yaml"], cwd=REPO_ROOT
    )
    assert r.returncode == 0, "oca_bench/conf/local/default.yaml is not git-ignored"


def test_the_command_shows_the_local_settings(tmp_path):
    search = _machine(tmp_path, LOCAL.format(out=tmp_path / "here"))
    r = cli_inproc(["experiment=ablation", search, "--cfg", "job"], None, fast=False)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "num_threads: 3" in r.stdout and f"outputs: {tmp_path / 'here'}" in r.stdout
