"""``python -m oca_bench --help`` names every experiment, scale, recipe, debug and trainer option
(each scale with the recipe it picks) and every experiment has a README row."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from oca_bench import CONF_DIR

REPO = Path(__file__).resolve().parents[1]
EXPERIMENTS = sorted(p.stem for p in (CONF_DIR / "experiment").glob("*.yaml"))


def _experiment_paragraph() -> str:
    raw = OmegaConf.to_container(OmegaConf.load(CONF_DIR / "hydra" / "default.yaml"))
    template = raw["help"]["template"]
    m = re.search(r"\nexperiment  (.*?)\nscale ", template, re.S)
    assert m, "conf/hydra/default.yaml: no 'experiment' paragraph in hydra.help.template"
    return m.group(1)


def test_help_names_every_experiment():
    text = _experiment_paragraph()
    named = {e for e in EXPERIMENTS if re.search(rf"\b{e}\b", text)}
    # "ablation_T / _tau / _gamma": the grid ablations share a prefix
    named |= {e for e in EXPERIMENTS if e.startswith("ablation_") and f"_{e[9:]}" in text}
    assert named == set(EXPERIMENTS), f"--help leaves out {sorted(set(EXPERIMENTS) - named)}"


def test_readme_lists_every_experiment():
    readme = (REPO / "README.md").read_text()
    missing = [e for e in EXPERIMENTS if f"`{e}`" not in readme]
    assert not missing, f"README.md's experiments table leaves out {missing}"


def _paragraph(group: str) -> str:
    """The hand-written paragraph of ``group`` in hydra.help.template (up to the next one)."""
    raw = OmegaConf.to_container(OmegaConf.load(CONF_DIR / "hydra" / "default.yaml"))
    template = raw["help"]["template"]
    m = re.search(rf"\n{group} +(.*?)\n(?=\S)", template, re.S)
    assert m, f"conf/hydra/default.yaml: no {group!r} paragraph in hydra.help.template"
    return m.group(1)


def _options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


@pytest.mark.parametrize("group", ["scale", "recipe", "debug", "trainer"])
def test_help_names_every_option(group):
    """Every option of the groups the help describes by hand is named there (cpu_real was not)."""
    text = _paragraph(group)
    missing = [o for o in _options(group) if not re.search(rf"(?<![\w/]){o}(?![\w/])", text)]
    assert not missing, f"--help's {group} paragraph leaves out {missing}"


def test_help_names_each_scales_recipe():
    """The recipe paragraph says which recipe each scale picks, as conf/scale/*.yaml do."""
    text = " ".join(_paragraph("recipe").split())
    for scale in _options("scale"):
        raw = (CONF_DIR / "scale" / f"{scale}.yaml").read_text()
        m = re.search(r"override /recipe@_global_\.recipe: (\w+)", raw)
        assert m, f"conf/scale/{scale}.yaml picks no recipe"
        assert f"{scale}: {m.group(1)}" in text, f"--help: scale {scale} picks {m.group(1)}"


def test_rendered_help_lists_cpu_real():
    """``python -m oca_bench --help`` itself: the scale paragraph names cpu_real."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    r = subprocess.run(
        [sys.executable, "-m", "oca_bench", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        cwd=REPO,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    scale = re.search(r"\nscale +(.*?)\n(?=\S)", r.stdout, re.S)
    assert scale and "cpu_real" in scale.group(1), r.stdout
    assert "scale: cpu, cpu_real, paper, smoke" in r.stdout  # Hydra's generated list
