"""`+experiment=failure_textureless` (the paper's Fig. 8): the composed plan, then one run end
to end at scale=smoke with its table and its correspondence overlays."""

from __future__ import annotations

import pandas as pd
import pytest
from e2e_utils import FAST, compose_cfg, runs_of

from oca_bench.report.paper import load_paper_table
from oca_bench.run.experiment import Experiment, run_experiment

NAME = "failure_textureless"
CELLS = {"matr@seven_scenes", "matr+ref@seven_scenes", "matr+oca@seven_scenes"}


def test_the_plan_tests_the_sources_chains_on_the_textureless_twin(tmp_path):
    cfg = compose_cfg([f"+experiment={NAME}", "scale=smoke", f"paths.outputs={tmp_path}"])
    exp = Experiment(cfg)
    assert {exp.plan.cell_name(c) for c in exp.cells} == CELLS
    assert cfg.targets.textureless.domain == "textureless" and cfg.tracking.overlay_pairs >= 2
    assert cfg.baseline.name == "matr"  # one baseline: its overrides apply to it
    # trained on the source: the standard experiment's very stages (trained once for both)
    std = Experiment(
        compose_cfg(["+experiment=standard", "scale=smoke", f"paths.outputs={tmp_path}"])
    )
    std_keys = {std.plan.cell_name(c): std.plan.chain(c).key for c in std.cells}
    for c in exp.cells:
        assert exp.plan.chain(c).key == std_keys[exp.plan.cell_name(c)]
        test = exp.plan.eval_identity(c, exp.plan.chain(c))["test"]
        assert test["generator"]["domain_params"]["extra"]["twin_of"] == "seven_scenes_like"
    table = load_paper_table(NAME)
    assert table["experiment"] == NAME and table["paper_label"] == "Fig. 8"
    assert table["values"] == [{"baseline": "matr", "variant": "oca", "IR": 0.076}]


def test_paper_value_matches_the_caption():
    from test_paper import TEX_CANDIDATES

    tex = next((p.read_text() for p in TEX_CANDIDATES if p.is_file()), None)
    if tex is None:
        pytest.skip("the paper's LaTeX source (../shared/reference/oca_paper.tex) not found")
    caption = tex[: tex.index("\\label{fig:vis_app_failure}")].rsplit("\\caption{", 1)[1]
    assert "texture-less" in caption and "IR of Matr+OCA decreases to $7.6\\%$" in caption


def test_failure_textureless_end_to_end(tmp_path):
    summary = run_experiment(
        compose_cfg(
            [f"+experiment={NAME}", f"paths.outputs={tmp_path}", *FAST, "tracking.overlay_pairs=4"]
        )
    )
    assert set(summary["cells"]) == CELLS
    assert all(r["status"] == "finished" for r in summary["cells"].values()), summary["cells"]
    assert summary["data_sources"]["textureless"]["domain"] == "textureless"
    client, evals = runs_of(tmp_path, NAME, "eval")
    assert len(evals) == 3
    pair_ids = {}
    for r in evals:
        t = r.data.tags
        assert t["oca_bench.protocol"] == "zero_shot" and t["oca_bench.target"] == "seven_scenes"
        plots = [a.path for a in client.list_artifacts(r.info.run_id, "plots")]
        corr = sorted(p for p in plots if p.startswith("plots/corr_"))
        assert len(corr) == 3, plots  # min(overlay_pairs, test pairs) overlays per cell
        pair_ids[t["oca_bench.variant"]] = [p.split("_", 2)[2] for p in corr]
        if t["oca_bench.variant"] == "oca":
            assert "plots/oca_attention.png" in plots
            assert r.data.metrics["paper/IR"] == pytest.approx(0.076)
    assert pair_ids["base"] == pair_ids["oca"] == pair_ids["ref"]  # the same pairs, side by side
    _, (parent,) = runs_of(tmp_path, NAME, "table")
    csv = client.download_artifacts(parent.info.run_id, f"tables/{NAME}.csv", str(tmp_path / "dl"))
    df = pd.read_csv(csv)
    assert set(zip(df["baseline"], df["variant"])) == {("matr", v) for v in ("base", "ref", "oca")}
    assert df["IR"].notna().all() and df["RR"].notna().all()
    assert "Fig. 8" in summary["table"] and "| Matr+OCA |" in summary["table"]
