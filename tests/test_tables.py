"""Tables from per-pair records: cells with intervals, paired gains with exact McNemar p-values,
verdicts on the paper's printed gains, failed / missing / unprinted cells, the CSV contract."""

import math

import numpy as np
import pandas as pd
import pytest

from oca_bench.report.claims import claims_markdown, table_claims
from oca_bench.report.paper import paper_values
from oca_bench.report.render import csv_frame, to_latex, to_markdown
from oca_bench.report.tables import build_table


def _run(baseline, variant, target, status="FINISHED", run_id=None, **metrics):
    return {
        "run_id": run_id or f"{baseline}-{variant}",
        "status": status,
        "start_time": 0,
        "baseline": baseline,
        "variant": variant,
        "target": target,
        "reason": "" if status == "FINISHED" else "stage matr+oca/continue failed: non-finite loss",
        **metrics,
    }


def _records(rr, ir, scenes):
    return pd.DataFrame(
        {
            "pair_id": [f"p{i}" for i in range(len(rr))],
            "scene": scenes,
            "RR": np.asarray(rr, float),
            "registered": np.asarray(rr, bool),
            "IR": np.asarray(ir, float),
            "FMR": (np.asarray(ir) >= 0.1).astype(float),
        }
    )


def test_zero_shot_table_from_metrics_deltas_failed_and_missing():
    """Runs without records (older stores): their logged metrics, no intervals."""
    runs = pd.DataFrame(
        [
            _run("matr", "ref", "scannet", IR=0.20, RR=0.10, FMR=0.5),
            _run("matr", "zero_oca", "scannet", IR=0.15, RR=0.25, FMR=0.5),
            _run("matr", "oca", "scannet", status="FAILED"),
            _run("bridge", "ref", "seven_scenes", IR=0.9, RR=0.9),  # other target: ignored
        ]
    )
    df = build_table("zero_shot", runs).set_index("method")
    paper = paper_values("zero_shot").set_index(["baseline", "variant", "metric"])["value"]
    r = df.loc["Matr+Zero-OCA"]
    assert r["status"] == "ok" and r["RR"] == 0.25 and math.isnan(r["RR_lo"])
    assert r["RR_paper"] == paper["matr", "zero_oca", "RR"]
    assert r["RR_delta"] == pytest.approx(0.25 - paper["matr", "zero_oca", "RR"])
    assert r["RR_gain"] == pytest.approx(0.25 - 0.10) and math.isnan(r["RR_gain_lo"])
    paper_gain = paper["matr", "zero_oca", "RR"] - paper["matr", "ref", "RR"]
    assert r["RR_gain_paper"] == pytest.approx(paper_gain)
    # no interval, no verdict either way (Table 5's IR decrease and RR gain)
    assert r["verdict"] == "IR: inconclusive; RR: inconclusive"
    assert df.loc["Matr+OCA", "status"].startswith("failed") and math.isnan(
        df.loc["Matr+OCA", "IR"]
    )
    assert df.loc["Bridge+Ref", "status"] == "missing"
    assert "LDF-I2P (proxy)+OCA" in df.index
    md = to_markdown("zero_shot", df.reset_index())
    assert "Table 5" in md and "failed" in md and "proxy" in md
    assert r"\begin{tabular}" in to_latex("zero_shot", df.reset_index())


def test_cells_intervals_gains_and_verdicts_from_records():
    scenes = ["a"] * 20 + ["b"] * 20
    ref_rr = [0] * 20 + [1] * 10 + [0] * 10  # scene a 0.0, scene b 0.5: macro 0.25
    oca_rr = [1] * 12 + [0] * 8 + [1] * 10 + [0] * 10  # scene a 0.6: macro 0.55
    ir = np.linspace(0.0, 0.4, 40)
    records = {
        "ref": _records(ref_rr, ir, scenes),
        "oca": _records(oca_rr, ir + 0.05, scenes),
        "zero": _records(ref_rr, ir, scenes),  # identical to ref: no gain
    }
    runs = pd.DataFrame(
        [
            _run("matr", "ref", "scannet", run_id="ref", IR=0, RR=0),
            _run("matr", "oca", "scannet", run_id="oca", IR=0, RR=0),
            _run("matr", "zero_oca", "scannet", run_id="zero", IR=0, RR=0),
            _run("ca_i2p", "ref", "scannet", run_id="ca", IR=0, RR=0),  # not printed in Table 5
        ]
    )
    records["ca"] = _records(ref_rr, ir, scenes)
    df = build_table("zero_shot", runs, records, n_boot=500).set_index("method")
    ref, oca, zero = df.loc["Matr+Ref"], df.loc["Matr+OCA"], df.loc["Matr+Zero-OCA"]
    # cells are scene-macro means of the records, not the logged metrics
    assert ref["RR"] == pytest.approx(0.25) and oca["RR"] == pytest.approx(0.55)
    assert ref["pairs"] == 40 and ref["seeds"] == 1
    assert ref["RR_lo"] < 0.25 < ref["RR_hi"]
    # scene a: 12 pairs registered by OCA only, none by Ref only: the seed x fragment model's p
    # (oca_bench/stats.py) on exactly these per-pair values
    assert oca["RR_gain"] == pytest.approx(0.30)
    assert oca["RR_gain_p"] < 1e-3
    assert oca["RR_gain_lo"] > 0 and oca["RR_verdict"] == "reproduced"  # the paper printed +3
    assert oca["IR_gain"] == pytest.approx(0.05) and oca["IR_gain_lo"] == pytest.approx(0.05)
    assert zero["RR_gain"] == 0 and zero["RR_gain_p"] == 1.0
    # identical to Ref: [0, 0] excludes the printed +0.09 (the old sign-only rule: inconclusive)
    assert zero["RR_verdict"] == "smaller than printed"
    # Holm over the table's four measured claims, the RR gains and IR decreases of Matr+OCA and
    # Matr+Zero-OCA (one-sided p in the paper's direction), by hand
    assert oca["RR_gain_p_one_sided"] == pytest.approx(oca["RR_gain_p"] / 2)
    family = [(r, m) for r in (oca, zero) for m in ("IR", "RR")]
    p1 = [r[f"{m}_gain_p_one_sided"] for r, m in family]
    order = sorted(range(4), key=lambda k: p1[k])
    holm, running = [0.0] * 4, 0.0
    for rank, k in enumerate(order):
        running = max(running, min(1.0, (4 - rank) * p1[k]))
        holm[k] = running
    for (r, m), want in zip(family, holm):
        assert r[f"{m}_gain_p_holm"] == pytest.approx(want)
    # OCA's IR rises by 0.05 where the paper's fell 0.6 points: the other side
    assert oca["IR_gain_lo"] > 0 and oca["IR_verdict"] == "contradicted"
    assert oca["RR_gain_mde"] > 0
    assert oca["verdict_note"] == "one trained model: training variance not included"
    assert "CA-I2P+Ref" in df.index and math.isnan(df.loc["CA-I2P+Ref", "RR_paper"])
    md = to_markdown("zero_shot", df.reset_index())
    assert "0.550 ±" in md and "+0.300 [" in md and " *" in md and "reproduced" in md
    assert "40 test pairs and 1 training seed" in md
    assert "Every verdict here: one trained model: training variance not included" in md
    assert "smaller than printed" in md and "RR MDE" in md
    csv = csv_frame("zero_shot", df.reset_index())
    for m in ("IR", "RR", "FMR"):
        assert {m, f"{m}_lo", f"{m}_hi", f"{m}_gain", f"{m}_gain_lo", f"{m}_gain_hi"} <= set(csv)
        assert f"{m}_gain_p" in csv
    assert {"baseline", "variant", "target", "verdict"} <= set(csv)
    assert {"RR_gain_p_holm", "RR_gain_mde", "verdict_note"} <= set(csv)
    claims = table_claims("zero_shot", df.reset_index())
    assert len(claims) == 16  # Table 5's printed RR gains and IR decreases
    by = {(c["baseline"], c["variant"], c["metric"]): c for c in claims}
    assert by["matr", "oca", "RR"]["verdict"] == "reproduced"
    assert by["bridge", "oca", "RR"]["status"] == "missing"
    assert by["matr", "zero_oca", "RR"]["verdict"] == "smaller than printed"
    assert by["matr", "oca", "IR"]["verdict"] == "contradicted"
    assert by["matr", "oca", "RR"]["note"] == "one trained model: training variance not included"
    assert by["matr", "oca", "RR"]["p_holm"] == pytest.approx(oca["RR_gain_p_holm"])
    assert by["matr", "oca", "IR"]["paper_gain"] == pytest.approx(-0.006)
    text = claims_markdown(claims)
    # the 12 claims of the baselines this store lacks are "not run": the counts add up to 16
    counts = (
        "1 reproduced, 2 smaller than printed, 1 contradicted, 0 inconclusive, 12 not run of 16"
    )
    assert counts in text
    assert "**reproduced** (one trained model: training variance not included)" in text


def test_seeds_stack_and_widen_the_interval():
    scenes = ["a"] * 30
    rr0 = [1] * 15 + [0] * 15
    rr1 = [1] * 25 + [0] * 5
    runs = pd.DataFrame(
        [
            {**_run("matr", "ref", "scannet", run_id="s0"), "param:seed": 0},
            {**_run("matr", "ref", "scannet", run_id="s1"), "param:seed": 1},
        ]
    )
    records = {"s0": _records(rr0, [0.2] * 30, scenes), "s1": _records(rr1, [0.2] * 30, scenes)}
    r = build_table("zero_shot", runs, records, n_boot=500).set_index("method").loc["Matr+Ref"]
    assert r["seeds"] == 2 and r["pairs"] == 30
    assert r["RR"] == pytest.approx((0.5 + 25 / 30) / 2)
    assert r["RR_seed_min"] == pytest.approx(0.5) and r["RR_seed_max"] == pytest.approx(25 / 30)


def test_ablation_table_rows_follow_the_swept_value():
    runs = pd.DataFrame(
        [
            {**_run("matr", "oca", "seven_scenes", IR=0.3, RR=0.2, FMR=0.5), "param:oca.T": 2},
            {**_run("matr", "oca", "seven_scenes", IR=0.4, RR=0.5, FMR=0.5), "param:oca.T": 7},
        ]
    )
    df = build_table("ablation_T", runs)
    assert list(df["T"]) == [1, 2, 3, 4, 5, 7]  # the paper's grid plus our extra value
    row2 = df[df["T"] == 2].iloc[0]
    assert row2["status"] == "ok" and row2["RR"] == 0.2 and row2["RR_paper"] == 0.510
    assert df[df["T"] == 7].iloc[0]["status"] == "ok"
    assert math.isnan(df[df["T"] == 7].iloc[0]["RR_paper"])
    assert (df[df["T"].isin([1, 3, 4, 5])]["status"] == "missing").all()
    assert "T" in csv_frame("ablation_T", df)


def test_empty_runs_give_an_all_missing_table():
    df = build_table("standard", pd.DataFrame())
    assert len(df) == 15 and (df["status"] == "missing").all()
    assert "—" in to_markdown("standard", df)


def test_forest_rows_carry_the_claims_verdicts(tmp_path):
    """The forest plot marks every printed gain's verdict, the proxy's rows too; the summary
    plot has every cell of the table, missing ones with their status, beside the paper."""
    from oca_bench.report import paper as paper_mod
    from oca_bench.report import tables

    scenes = ["a"] * 20
    records = {
        "r": _records([0] * 20, [0.1] * 20, scenes),
        "o": _records([1] * 10 + [0] * 10, [0.1] * 20, scenes),
    }
    runs = pd.DataFrame(
        [
            _run("ldf_i2p", "ref", "scannet", run_id="r"),
            _run("ldf_i2p", "oca", "scannet", run_id="o"),
        ]
    )
    df = build_table("zero_shot", runs, records, n_boot=300)
    seen = {}

    class FakeViz:
        def plot_forest(self, rows, path, title=None, metric_label=None):
            seen["rows"], seen["axes"] = rows, metric_label
            return path

        def plot_summary(self, rows, path, title=None):
            seen["cells"] = rows
            return path

    spec = paper_mod.load_paper_table("zero_shot")
    paths = tables._plots("zero_shot", spec, df, table_claims("zero_shot", df), tmp_path, FakeViz())
    assert [p.name for p in paths] == ["zero_shot_summary.png", "zero_shot_gains.png"]
    (rr,) = [r for r in seen["rows"] if r["label"] == "LDF-I2P (proxy)+OCA" and r["metric"] == "RR"]
    assert rr["verdict"] == "reproduced" and rr["paper"] == pytest.approx(0.04)
    assert seen["axes"] == {"IR": "IR gain over X+Ref", "RR": "RR gain over X+Ref"}
    cells = {(c["label"], c["metric"]): c for c in seen["cells"]}
    assert len(cells) == len(df) * 2  # every cell, IR and RR (Table 5's metrics)
    ldf = cells["LDF-I2P (proxy)+OCA", "RR"]
    assert ldf["value"] == pytest.approx(0.5) and ldf["lo"] < 0.5 < ldf["hi"]
    assert ldf["paper"] == df.set_index("method").loc["LDF-I2P (proxy)+OCA", "RR_paper"]
    assert ldf["status"] == "ok" and ldf["group"] == "ldf_i2p"
    assert cells["Matr+OCA", "RR"]["status"] == "missing"
    # the real plot of the same rows
    from oca_bench.report import plots

    png = plots.plot_summary(seen["cells"], tmp_path / "s.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_unprinted_baselines_are_rows_with_labels_and_notes_from_the_registry(monkeypatch):
    """A baseline of our own (registered), one whose adapter is gone (its logged label) and a
    variant the paper left out come after the paper's cells, in a fixed order; a registered
    adapter's ``note`` is a footer line."""
    from oca_bench.models.baselines import BaselineAdapter
    from oca_bench.models.baselines import base as registry

    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    registry.register_adapter(
        type("Toy", (BaselineAdapter,), {"name": "toy_tab", "label": "Toy", "note": "a toy."})
    )
    runs = pd.DataFrame(
        [
            _run("toy_tab", "oca", "scannet", IR=0.3, RR=0.2, FMR=0.5),
            {**_run("ghost", "ref", "scannet", IR=0.1, RR=0.1, FMR=0.5), "label": "Ghost"},
            _run("toy_tab", "ref", "scannet", IR=0.2, RR=0.1, FMR=0.5),
            _run("matr", "base", "scannet", IR=0.2, RR=0.1, FMR=0.5),  # Table 5 has no X rows
            _run("matr", "ref", "scannet", IR=0.2, RR=0.1, FMR=0.5),
        ]
    )
    df = build_table("zero_shot", runs)
    printed = len(paper_values("zero_shot")[["baseline", "variant"]].drop_duplicates())
    assert list(df["method"][printed:]) == ["Matr", "Ghost+Ref", "Toy+Ref", "Toy+OCA"]
    extra = df.iloc[printed:]
    assert (extra["status"] == "ok").all() and extra["RR_paper"].isna().all()
    toy_oca = df[df["method"] == "Toy+OCA"].iloc[0]
    assert toy_oca["RR_gain"] == pytest.approx(0.1) and math.isnan(toy_oca["RR_gain_paper"])
    md = to_markdown("zero_shot", df)
    assert "Note: Toy: a toy." in md and "Note: LDF-I2P (proxy): " in md
    assert "| Toy+OCA | ok |" in md
    csv = csv_frame("zero_shot", df)
    assert list(csv["baseline"][printed:]) == ["matr", "ghost", "toy_tab", "toy_tab"]
