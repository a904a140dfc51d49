"""The claims the paper makes in words about its ablations (Tables 7-10: "when T is increasing
from 1 to 4 ... the inlier ratio drops") and its runtime (Table 11: "only costs 6ms"): each is
judged from the per-pair records, a trend as the paired gain between two swept rows, the cost
as a ratio with an "at most" verdict. Numbers are checked against literal numpy / scipy."""

import math

import numpy as np
import pandas as pd
import pytest
import yaml
from scipy import stats as sps

from oca_bench.report import verdicts as V
from oca_bench.report.claims import _claim_count, claims_markdown, table_claims
from oca_bench.report.paper import PaperTableError, load_paper_table, validate_paper_table
from oca_bench.report.render import csv_frame, to_markdown
from oca_bench.report.stats import compare_ratio
from oca_bench.report.tables import build_table

N = 60  # test pairs, one scene, each its own fragment


def _run(variant: str, run_id: str, **extra) -> dict:
    return {
        "run_id": run_id,
        "status": "FINISHED",
        "start_time": 0,
        "baseline": "matr",
        "variant": variant,
        "target": "seven_scenes",
        "reason": "",
        **extra,
    }


def _records(rng, rr_rate: float, ir_mean: float, times=None) -> pd.DataFrame:
    ir = np.clip(ir_mean + 0.05 * rng.standard_normal(N), 0, 1)
    rec = {
        "pair_id": [f"p{i}" for i in range(N)],
        "scene": ["s"] * N,
        "RR": (rng.random(N) < rr_rate).astype(float),
        "IR": ir,
        "FMR": (ir >= 0.1).astype(float),
    }
    if times is not None:
        rec["time_model_s"] = times
    return pd.DataFrame(rec)


def _ablation(rng, rr: dict, ir: dict):
    runs = pd.DataFrame([_run("oca", f"T{t}", **{"param:oca.T": t}) for t in rr])
    records = {f"T{t}": _records(rng, rr[t], ir[t]) for t in rr}
    return runs, records


def test_a_trend_is_the_paired_gain_between_two_swept_rows():
    rng = np.random.default_rng(0)
    rr = {1: 0.2, 2: 0.4, 3: 0.5, 4: 0.9, 5: 0.3}
    ir = {1: 0.6, 2: 0.55, 3: 0.5, 4: 0.3, 5: 0.25}
    runs, records = _ablation(rng, rr, ir)
    df = build_table("ablation_T", runs, records)
    row4 = df[df["T"] == 4].iloc[0]
    # literal: one scene, every pair its own cluster, one seed: a paired t interval
    for m in ("IR", "RR"):
        d = records["T4"][m].to_numpy() - records["T1"][m].to_numpy()
        se = d.std(ddof=1) / math.sqrt(N)
        q = sps.t.ppf(0.975, N - 1)
        assert row4[f"{m}_gain"] == pytest.approx(d.mean())
        assert row4[f"{m}_gain_lo"] == pytest.approx(d.mean() - q * se, rel=1e-6)
        assert row4[f"{m}_gain_hi"] == pytest.approx(d.mean() + q * se, rel=1e-6)
        assert row4[f"{m}_gain_over"] == "T=1"
    assert row4["IR_gain_paper"] == pytest.approx(-0.138)
    assert row4["RR_gain_paper"] == pytest.approx(0.086)
    # T=5 is over T=4 (the "both drops" claim); T=2 and T=3 carry no trend
    row5 = df[df["T"] == 5].iloc[0]
    d = records["T5"]["RR"].to_numpy() - records["T4"]["RR"].to_numpy()
    assert row5["RR_gain"] == pytest.approx(d.mean()) and row5["RR_gain_over"] == "T=4"
    assert df[df["T"].isin([2, 3])]["RR_gain_over"].isna().all()
    # RR rose by about +0.7 (printed +0.086): reproduced; RR fell by about 0.6 from 4 to 5
    # (printed -0.036): reproduced; IR dropped by about 0.3 (printed -0.138): reproduced
    assert row4["RR_verdict"] == "reproduced" and row4["IR_verdict"] == "reproduced"
    assert row5["RR_verdict"] == "reproduced"
    # Holm over the table's four trends (one-sided p in the printed direction)
    p1 = [
        df.at[i, f"{m}_gain_p_one_sided"]
        for i in df.index[df["T"].isin([4, 5])]
        for m in "IR RR".split()
    ]
    assert all(0 <= p <= 1 for p in p1)
    assert (df["RR_gain_p_holm"].dropna() >= df["RR_gain_p_one_sided"].dropna()).all()
    assert row4["verdict_note"] == V.ONE_SEED


def test_a_trend_the_data_do_not_show_is_not_reproduced():
    rng = np.random.default_rng(1)
    flat = {t: 0.5 for t in (1, 2, 3, 4, 5)}
    runs, records = _ablation(rng, flat, {t: 0.5 for t in flat})
    df = build_table("ablation_T", runs, records)
    row4 = df[df["T"] == 4].iloc[0]
    assert row4["RR_verdict"] in ("inconclusive", "smaller than printed")
    assert row4["IR_verdict"] in ("inconclusive", "smaller than printed")  # no drop


def test_trend_claims_carry_the_quote_the_rows_and_a_markdown_column():
    rng = np.random.default_rng(2)
    runs, records = _ablation(rng, {1: 0.2, 4: 0.9, 5: 0.3}, {1: 0.6, 4: 0.3, 5: 0.25})
    df = build_table("ablation_T", runs, records)
    items = [i for i in table_claims("ablation_T", df) if i["kind"] == "trend"]
    assert [(i["metric"], i["from"], i["to"]) for i in items] == [
        ("IR", 1, 4),
        ("RR", 1, 4),
        ("IR", 4, 5),
        ("RR", 4, 5),
    ]
    rr14 = items[1]
    assert rr14["method"] == "Matr+OCA, T 1 \u2192 4" and "registration recall" in rr14["quote"]
    assert rr14["gain"] == pytest.approx(df[df["T"] == 4].iloc[0]["RR_gain"])
    assert rr14["verdict"] == "reproduced" and rr14["pairs"] == N and rr14["seeds"] == 1
    md = to_markdown("ablation_T", df)
    assert "| RR change |" in md and "vs T=1" in md and V.TREND_RULES in md
    assert "RR_gain_over" in csv_frame("ablation_T", df)
    assert "4 trends" in claims_markdown(items) and V.TREND_RULES in claims_markdown(items)
    # without the T=1 row the 1 -> 4 trends are missing, inconclusive, never dropped
    df2 = build_table("ablation_T", runs[runs["param:oca.T"] != 1], records)
    left = [i for i in table_claims("ablation_T", df2) if i["kind"] == "trend"]
    assert len(left) == 4 and left[1]["verdict"] == "inconclusive"
    assert math.isnan(left[1]["gain"])


def test_every_ablation_table_judges_the_trends_of_its_text():
    """Tables 7-10: 4 + 1 + 4 + 1 trends, each the difference of two printed cells."""
    want = {"ablation_T": 4, "ablation_tau": 1, "ablation_gamma": 4, "ablation_omega": 1}
    for name, n in want.items():
        spec = load_paper_table(name)
        assert len(spec["trend_claims"]) == n, name
        items = table_claims(name, build_table(name, pd.DataFrame()))
        assert sum(i["kind"] == "trend" for i in items) == n


# --------------------------------------------------------------------------- Table 11


def _runtime(rng, factor: float, spread: float = 0.02):
    base = 0.1 * np.exp(0.3 * rng.standard_normal(N))  # pairs differ in size
    oca = base * factor * np.exp(spread * rng.standard_normal(N))
    runs = pd.DataFrame([_run("base", "b"), _run("oca", "o")])
    records = {"b": _records(rng, 0.5, 0.3, base), "o": _records(rng, 0.5, 0.3, oca)}
    return runs, records, base, oca


def test_the_runtime_ratio_is_a_geometric_mean_with_an_at_most_verdict():
    rng = np.random.default_rng(3)
    runs, records, base, oca = _runtime(rng, 1.01)
    df = build_table("runtime", runs, records)
    row = df[df["variant"] == "oca"].iloc[0]
    d = np.log(oca) - np.log(base)
    se = d.std(ddof=1) / math.sqrt(N)
    q = sps.t.ppf(0.975, N - 1)
    assert row["time_s_ratio"] == pytest.approx(math.exp(d.mean()))
    assert row["time_s_ratio_lo"] == pytest.approx(math.exp(d.mean() - q * se), rel=1e-6)
    assert row["time_s_ratio_hi"] == pytest.approx(math.exp(d.mean() + q * se), rel=1e-6)
    p_below = sps.t.cdf((d.mean() - math.log(1.045)) / se, N - 1)
    assert row["time_s_ratio_p_one_sided"] == pytest.approx(p_below, rel=1e-6)
    assert row["time_s_ratio_paper"] == 1.045
    assert row["time_s_verdict"] == "reproduced"  # about x1.01, well under x1.045
    # the cell's time is now the scene-macro mean of the per-pair times, with an interval
    assert row["time_s"] == pytest.approx(oca.mean()) and row["time_s_lo"] < row["time_s"]
    items = [i for i in table_claims("runtime", df) if i["kind"] == "ratio"]
    assert len(items) == 1 and items[0]["verdict"] == "reproduced"
    assert items[0]["gain"] == pytest.approx(row["time_s_ratio"])
    md = to_markdown("runtime", df)
    assert "time_s ratio vs Matr" in md and "at most \u00d71.045" in md and V.RATIO_RULES in md
    assert "at most \u00d71.045" in claims_markdown(items)
    assert V.RATIO_RULES in claims_markdown(items)
    assert "time_s_ratio_p_holm" in csv_frame("runtime", df)


def test_a_cost_above_the_printed_ratio_is_contradicted():
    rng = np.random.default_rng(4)
    runs, records, _, _ = _runtime(rng, 1.3)
    df = build_table("runtime", runs, records)
    assert df[df["variant"] == "oca"].iloc[0]["time_s_verdict"] == "contradicted"
    # a noisy ratio around the printed one: inconclusive
    runs, records, _, _ = _runtime(np.random.default_rng(5), 1.045, spread=0.3)
    df = build_table("runtime", runs, records)
    assert df[df["variant"] == "oca"].iloc[0]["time_s_verdict"] == "inconclusive"


def test_at_most_verdict_rules():
    assert V.at_most_verdict(1.01, 1.03, 1.045) == "reproduced"
    assert V.at_most_verdict(1.01, 1.03, 1.045, p_adjusted=0.2) == "inconclusive"
    assert V.at_most_verdict(1.01, 1.045, 1.045) == "inconclusive"  # endpoint at the bound
    assert V.at_most_verdict(1.05, 1.2, 1.045) == "contradicted"
    assert V.at_most_verdict(math.nan, 1.2, 1.045) == "inconclusive"
    with pytest.raises(ValueError):
        V.at_most_verdict(1.2, 1.1, 1.045)


def test_compare_ratio_refuses_non_positive_costs():
    with pytest.raises(ValueError, match="positive"):
        compare_ratio([0.1, 0.0], [0.1, 0.2], ["s", "s"])


def test_claim_count_names_each_kind():
    items = [{"kind": "gain"}] * 2 + [{"kind": "trend"}] * 3 + [{"kind": "ratio"}]
    assert _claim_count(items) == "6 claims (2 printed gains, 3 trends, 1 cost ratio)"


# --------------------------------------------------------------------------- validation


def _spec(name: str) -> dict:
    return yaml.safe_load(open(f"experiments/{name}.yaml").read())


@pytest.mark.parametrize(
    "name, key, change, message",
    [
        ("ablation_T", "trend_claims", {"gain_pct": -13.0}, "is not the printed change -13.8"),
        ("ablation_T", "trend_claims", {"to": 9}, "to: 9 is not one of param values"),
        ("ablation_T", "trend_claims", {"from": 4}, "from and to are the same value"),
        (
            "ablation_T",
            "trend_claims",
            {"quote": " "},
            "quote=' ': a blank string; expected a non-empty",
        ),
        ("runtime", "ratio_claims", {"ratio": 1.1}, "is not the printed 0.138 / 0.132"),
        ("runtime", "ratio_claims", {"bound": "at_least"}, "bound"),
    ],
)
def test_bad_trend_and_ratio_claims_name_the_entry(name, key, change, message):
    spec = _spec(name)
    spec[key][0] = {**spec[key][0], **change}
    with pytest.raises(PaperTableError, match=message) as e:
        validate_paper_table(spec, where=f"experiments/{name}.yaml", stem=name)
    assert str(e.value).startswith(f"experiments/{name}.yaml: ") and f"{key}[0]" in str(e.value)


def test_a_trend_needs_a_swept_parameter_and_a_ratio_a_cost():
    spec = _spec("standard")
    spec["trend_claims"] = _spec("ablation_T")["trend_claims"]
    with pytest.raises(PaperTableError, match="trend_claims needs a swept param"):
        validate_paper_table(spec, stem="standard")
    spec = _spec("standard")
    spec["ratio_claims"] = [
        {**_spec("runtime")["ratio_claims"][0], "metric": "RR", "variant": "oca"}
    ]
    with pytest.raises(PaperTableError, match="is not a cost"):
        validate_paper_table(spec, stem="standard")
    spec = _spec("ablation_T")
    spec["trend_claims"].append({**spec["trend_claims"][0], "from": 2})
    with pytest.raises(PaperTableError, match="repeats the claim on IR at T=4"):
        validate_paper_table(spec, stem="ablation_T")
