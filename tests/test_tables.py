"""Table regeneration from evaluation runs: deltas, OCA-vs-Ref gains, failed and missing cells."""

import math

import pandas as pd
import pytest

from oca_bench.paper import paper_values
from oca_bench.tables import build_table, to_latex, to_markdown


def _run(baseline, variant, target, status="FINISHED", **metrics):
    return {
        "run_id": f"{baseline}-{variant}",
        "status": status,
        "start_time": 0,
        "baseline": baseline,
        "variant": variant,
        "target": target,
        "reason": "" if status == "FINISHED" else "stage matr+oca/continue failed: non-finite loss",
        **metrics,
    }


def test_zero_shot_table_deltas_gains_failed_and_missing():
    runs = pd.DataFrame(
        [
            _run("matr", "ref", "scannet", IR=0.20, RR=0.10),
            _run("matr", "zero_oca", "scannet", IR=0.15, RR=0.25),
            _run("matr", "oca", "scannet", status="FAILED"),
            _run("bridge", "ref", "seven_scenes", IR=0.9, RR=0.9),  # other target: ignored
        ]
    )
    df = build_table("zero_shot", runs).set_index("method")
    paper = paper_values("zero_shot").set_index(["baseline", "variant", "metric"])["value"]
    r = df.loc["Matr+Zero-OCA"]
    assert r["status"] == "ok"
    assert r["RR paper"] == paper["matr", "zero_oca", "RR"]
    assert r["RR delta"] == pytest.approx(0.25 - paper["matr", "zero_oca", "RR"])
    assert r["RR gain vs Ref (ours)"] == pytest.approx(0.25 - 0.10)
    paper_gain = paper["matr", "zero_oca", "RR"] - paper["matr", "ref", "RR"]
    assert r["RR gain vs Ref (paper)"] == pytest.approx(paper_gain)
    assert df.loc["Matr+OCA", "status"].startswith("failed") and math.isnan(
        df.loc["Matr+OCA", "IR ours"]
    )
    assert df.loc["Bridge+Ref", "status"] == "missing"
    assert "LDF-I2P (proxy)+OCA" in df.index
    md = to_markdown("zero_shot", df.reset_index())
    assert "Table 5" in md and "failed" in md and "proxy" in md
    assert r"\begin{tabular}" in to_latex("zero_shot", df.reset_index())


def test_ablation_table_rows_follow_the_swept_value():
    runs = pd.DataFrame(
        [
            {**_run("matr", "oca", "seven_scenes", IR=0.3, RR=0.2), "param:oca.T": 2},
            {**_run("matr", "oca", "seven_scenes", IR=0.4, RR=0.5), "param:oca.T": 7},
        ]
    )
    df = build_table("ablation_T", runs)
    assert list(df["T"]) == [1, 2, 3, 4, 5, 7]  # the paper's grid plus our extra value
    row2 = df[df["T"] == 2].iloc[0]
    assert row2["status"] == "ok" and row2["RR ours"] == 0.2 and row2["RR paper"] == 0.510
    assert df[df["T"] == 7].iloc[0]["status"] == "ok"
    assert math.isnan(df[df["T"] == 7].iloc[0]["RR paper"])
    assert (df[df["T"].isin([1, 3, 4, 5])]["status"] == "missing").all()


def test_empty_runs_give_an_all_missing_table():
    df = build_table("standard", pd.DataFrame())
    assert len(df) == 15 and (df["status"] == "missing").all()
