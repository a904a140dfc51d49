"""``python -m oca_bench --help`` names every experiment and every experiment has a README row."""

from __future__ import annotations

import re
from pathlib import Path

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
