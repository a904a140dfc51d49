"""Issue 27 item 8: exact intervals at proportion boundaries (oca_bench/report/stats.py, the
"Boundaries" paragraph). A cell at 0 or 1 (RR 0/102) gets Clopper-Pearson's exact bound, not
the model's 0 +- 0; a binary cell whose t interval leaves [0, 1] gets Korn-Graubard's; a gain of
two cells at the same boundary gets [-u, u]; every other interval is the model's, unchanged.
The expected bounds are computed here from the binomial distribution (math.comb, bisection),
never by the code under test."""

import math

import numpy as np
import pandas as pd
import pytest

from oca_bench.report import stats
from oca_bench.report.render import csv_frame, to_markdown
from oca_bench.report.tables import build_table

# --------------------------------------------------------------------------- literal binomial


def _binom_cdf(k: int, n: int, p: float) -> float:
    """P(X <= k), X ~ Binomial(n, p), summed term by term."""
    return sum(math.comb(n, i) * p**i * (1.0 - p) ** (n - i) for i in range(k + 1))


def _bisect(f, lo: float = 0.0, hi: float = 1.0) -> float:
    """The root of an increasing f on [lo, hi]."""
    for _ in range(200):
        mid = (lo + hi) / 2.0
        lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
    return (lo + hi) / 2.0


def cp_upper(x: int, n: int, alpha: float = 0.05) -> float:
    """The p where P(X <= x; n, p) = alpha / 2 (1 at x = n)."""
    if x == n:
        return 1.0
    return _bisect(lambda p: alpha / 2.0 - _binom_cdf(x, n, p))


def cp_lower(x: int, n: int, alpha: float = 0.05) -> float:
    """The p where P(X >= x; n, p) = alpha / 2 (0 at x = 0)."""
    if x == 0:
        return 0.0
    return _bisect(lambda p: (1.0 - _binom_cdf(x - 1, n, p)) - alpha / 2.0)


def test_the_literal_binomial_bounds_are_the_known_values():
    """The test's own yardstick: 0/102 -> 0.0355, 102/102 -> 0.9645 (tables of exact bounds:
    the rule of three's 3/n is its one-sided 5% cousin)."""
    assert cp_upper(0, 102) == pytest.approx(0.0355, abs=5e-5)
    assert cp_lower(102, 102) == pytest.approx(0.9645, abs=5e-5)
    assert cp_upper(0, 102) == pytest.approx(1 - 0.025 ** (1 / 102), abs=1e-12)


@pytest.mark.parametrize("x, n", [(0, 102), (102, 102), (3, 50), (1, 102), (17, 20), (0, 7)])
def test_clopper_pearson_matches_the_binomial(x, n):
    lo, hi = stats.clopper_pearson(x, n)
    assert lo == pytest.approx(cp_lower(x, n), abs=1e-9)
    assert hi == pytest.approx(cp_upper(x, n), abs=1e-9)


@pytest.mark.parametrize("x, n", [(-1, 10), (11, 10), (0, 0)])
def test_clopper_pearson_rejects_impossible_counts(x, n):
    with pytest.raises(ValueError, match="clopper_pearson needs 0 <= x <= n"):
        stats.clopper_pearson(x, n)


# --------------------------------------------------------------------------- cells


def test_rr_at_zero_and_one_gets_the_exact_bound():
    scenes = ["a"] * 102
    at0 = stats.bootstrap_ci(np.zeros(102), scenes, metric="RR")
    assert at0["mean"] == 0.0 and at0["lo"] == 0.0
    assert at0["hi"] == pytest.approx(cp_upper(0, 102), abs=1e-9)
    assert at0["method"] == "clopper_pearson" and at0["n_eff"] == pytest.approx(102)
    assert math.isnan(at0["se"]) and math.isnan(at0["df"])
    at1 = stats.bootstrap_ci(np.ones(102), scenes, metric="FMR")
    assert at1["lo"] == pytest.approx(cp_lower(102, 102), abs=1e-9) and at1["hi"] == 1.0
    assert at1["method"] == "clopper_pearson"
    # no metric (a cost, or an old caller): the model's interval, 0 +- 0, as before
    old = stats.bootstrap_ci(np.zeros(102), scenes)
    assert old["lo"] == old["hi"] == 0.0 and old["method"] == "cluster_t" and "n_eff" not in old


def test_n_is_the_effective_number_of_fragments_not_pairs_or_seeds():
    """Pairs of a fragment may fail together, seeds may agree: 102 pairs in 34 fragments of 3
    under 3 seeds rest on n = 34; unequal scenes on Kish's 1 / sum w^2."""
    scenes = ["a"] * 102
    frags = [f"f{i // 3}" for i in range(102)]
    r = stats.bootstrap_ci(np.zeros((3, 102)), scenes, clusters=frags, metric="RR")
    assert r["method"] == "clopper_pearson" and r["n_eff"] == pytest.approx(34)
    assert r["hi"] == pytest.approx(cp_upper(0, 34), abs=1e-9)
    # scenes of 2 and 100 pairs: weights 1/4 and 1/200, n = 1 / (2/16 + 100/40000)
    uneven = ["a"] * 2 + ["b"] * 100
    r = stats.bootstrap_ci(np.zeros(102), uneven, metric="RR")
    n = 1.0 / (2 / 16 + 100 / 40000)
    assert r["n_eff"] == pytest.approx(n) and r["hi"] == pytest.approx(1 - 0.025 ** (1 / n))


def test_a_zero_variance_cell_inside_0_1_is_widened_toward_both_ends():
    """Scene a all registered, scene b none: the model's variance is 0 at a macro mean of 0.5;
    the rate of pairs unlike their scene is bounded by u, so the mean by 0.5 -+ 0.5 u."""
    scenes = ["a"] * 50 + ["b"] * 50
    r = stats.bootstrap_ci(np.r_[np.ones(50), np.zeros(50)], scenes, metric="RR")
    u = cp_upper(0, 100)
    assert r["mean"] == 0.5 and r["method"] == "clopper_pearson"
    assert r["lo"] == pytest.approx(0.5 - 0.5 * u) and r["hi"] == pytest.approx(0.5 + 0.5 * u)


def test_ir_at_zero_gets_the_bound_and_a_constant_ir_inside_keeps_the_models():
    """IR in [0, 1] with every pair 0: P(IR > 0) >= mean IR, so the binomial bound holds."""
    scenes = ["a"] * 40
    r = stats.bootstrap_ci(np.zeros(40), scenes, metric="IR")
    assert r["lo"] == 0.0 and r["hi"] == pytest.approx(cp_upper(0, 40), abs=1e-9)
    assert r["method"] == "clopper_pearson"
    inside = stats.bootstrap_ci(np.full(40, 0.3), scenes, metric="IR")
    assert inside == stats.bootstrap_ci(np.full(40, 0.3), scenes)
    assert inside["method"] == "cluster_t"


def test_a_binary_t_interval_past_0_gets_korn_graubard():
    """RR 1/102: the t interval goes below 0 and its top understates the exact one."""
    x = np.zeros(102)
    x[7] = 1.0
    t = stats.bootstrap_ci(x, ["a"] * 102)
    assert t["lo"] < 0.0  # the case the rule exists for
    r = stats.bootstrap_ci(x, ["a"] * 102, metric="RR")
    assert r["method"] == "korn_graubard" and r["mean"] == t["mean"]
    assert 0.0 < r["lo"] < r["mean"] < r["hi"] < 1.0
    # clusters None: the model's effective n is about the 102 pairs: nearly exact CP 1/102
    assert r["lo"] == pytest.approx(cp_lower(1, 102), abs=2e-5)
    assert r["hi"] == pytest.approx(cp_upper(1, 102), abs=1e-3)
    assert r["hi"] > t["hi"]


@pytest.mark.parametrize("metric", ["RR", "FMR", "IR"])
def test_interior_cells_are_unchanged(metric):
    rng = np.random.default_rng(3)
    scenes = np.repeat(["a", "b", "c"], 30)
    frags = [f"f{i // 3}" for i in range(90)]
    for S in (1, 3):
        if metric == "IR":
            v = rng.uniform(0.1, 0.9, (S, 90))
        else:
            v = (rng.uniform(size=(S, 90)) < 0.4).astype(float)
        v[0, 5] = np.nan
        got = stats.bootstrap_ci(v, scenes, clusters=frags, metric=metric)
        assert got == stats.bootstrap_ci(v, scenes, clusters=frags)
        assert got["method"] == ("cluster_t" if S == 1 else "crossed_t")


# --------------------------------------------------------------------------- gains


@pytest.mark.parametrize("metric, value", [("RR", 0.0), ("RR", 1.0), ("IR", 0.0)])
def test_a_gain_of_two_cells_at_the_same_boundary_is_not_0_pm_0(metric, value):
    scenes = ["a"] * 60 + ["b"] * 42
    v = np.full((2, 102), value)
    c = stats.compare(v, v.copy(), scenes, metric)
    n = 1.0 / (60 * (1 / 120) ** 2 + 42 * (1 / 84) ** 2)
    u = 1 - 0.025 ** (1 / n)
    assert c["gain"] == 0.0 and c["lo"] == pytest.approx(-u) and c["hi"] == pytest.approx(u)
    assert c["method"] == c["test"] == "clopper_pearson" and c["n_eff"] == pytest.approx(n)
    assert c["p"] == 1.0 and c["p_greater"] == 1.0 and c["p_less"] == 1.0


def test_identical_binary_outcomes_are_bounded_identical_ir_inside_is_kept():
    """RR agreeing pair by pair (no discordant pair): |gain| <= the discordance rate <= u.
    IR bitwise equal inside (0, 1): the same model on these pairs, the model's [0, 0]."""
    rng = np.random.default_rng(0)
    scenes = ["a"] * 50
    rr = (rng.uniform(size=50) < 0.5).astype(float)
    c = stats.compare(rr, rr.copy(), scenes, "RR")
    assert c["method"] == "clopper_pearson" and c["hi"] == pytest.approx(cp_upper(0, 50))
    ir = rng.uniform(0.2, 0.8, 50)
    c = stats.compare(ir, ir.copy(), scenes, "IR")
    assert c["method"] == "cluster_t" and c["lo"] == c["hi"] == 0.0


def test_other_gains_are_unchanged():
    rng = np.random.default_rng(1)
    scenes = np.repeat(["a", "b"], 40)
    frags = [f"f{i // 4}" for i in range(80)]
    a = (rng.uniform(size=(3, 80)) < 0.3).astype(float)
    b = (rng.uniform(size=(3, 80)) < 0.5).astype(float)
    for m, (x, y) in {"RR": (a, b), "IR": (a * 0.5 + 0.1, b * 0.4 + 0.2)}.items():
        c = stats.compare(x, y, scenes, m, clusters=frags)
        plain = stats.paired_bootstrap(x, y, scenes, clusters=frags)
        assert {k: c[k] for k in plain} == plain and c["test"] == "crossed_t"
    # a constant shift on every pair keeps the model's zero width (not a boundary)
    c = stats.compare(np.zeros(80), np.ones(80), scenes, "RR")
    assert c["lo"] == c["hi"] == 1.0 and c["method"] == "cluster_t"


# --------------------------------------------------------------------------- tables


def _run(baseline, variant, run_id):
    return {
        "run_id": run_id,
        "status": "FINISHED",
        "start_time": 0,
        "baseline": baseline,
        "variant": variant,
        "target": "scannet",
        "reason": "",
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


def test_a_table_cell_at_rr_0_prints_a_non_zero_interval_and_interior_cells_keep_theirs():
    n = 102
    scenes = ["a"] * 51 + ["b"] * 51
    ir = np.linspace(0.0, 0.4, n)  # FMR: mixed
    mixed = (np.arange(n) % 3 == 0).astype(float)
    records = {
        "ref": _records(np.zeros(n), ir, scenes),  # RR 0/102
        "oca": _records(mixed, ir + 0.05, scenes),
        "zero": _records(np.zeros(n), ir, scenes),  # RR 0/102 too: a gain at the boundary
    }
    runs = pd.DataFrame(
        [_run("matr", "ref", "ref"), _run("matr", "oca", "oca"), _run("matr", "zero_oca", "zero")]
    )
    df = build_table("zero_shot", runs, records).set_index("method")
    ref, oca, zero = df.loc["Matr+Ref"], df.loc["Matr+OCA"], df.loc["Matr+Zero-OCA"]
    # RR 0/102 in pairs that are their own fragments: Clopper-Pearson 0/102
    assert ref["RR"] == 0.0 and ref["RR_lo"] == 0.0
    assert ref["RR_hi"] == pytest.approx(cp_upper(0, n), abs=1e-9)
    assert ref["RR_ci_method"] == "clopper_pearson"
    md = to_markdown("zero_shot", df.reset_index())
    assert "0.000 ± 0.036" in md and "0.000 ± 0.000" not in md
    assert "exact Clopper-Pearson" in md
    # interior cells: the model's interval, exactly as stats gives it without the rule
    for cell, m, rec in ((oca, "RR", "oca"), (oca, "IR", "oca"), (ref, "IR", "ref")):
        plain = stats.bootstrap_ci(
            records[rec][m].to_numpy(), scenes, clusters=stats.fragments_of(records[rec]["pair_id"])
        )
        assert (cell[f"{m}_lo"], cell[f"{m}_hi"]) == (plain["lo"], plain["hi"])
        assert cell[f"{m}_ci_method"] == "cluster_t"
    # Zero-OCA and Ref both at RR 0: the gain's interval is [-u, u], its test named
    u = cp_upper(0, n)
    assert zero["RR_gain"] == 0.0 and zero["RR_gain_test"] == "clopper_pearson"
    assert zero["RR_gain_lo"] == pytest.approx(-u) and zero["RR_gain_hi"] == pytest.approx(u)
    assert zero["RR_gain_mde"] > 0  # read from the interval's width, not from se = 0
    assert oca["RR_gain_test"] == "cluster_t"
    csv = csv_frame("zero_shot", df.reset_index())
    assert {"RR_ci_method", "IR_ci_method", "FMR_ci_method"} <= set(csv)
    assert list(csv.columns).index("RR_ci_method") == list(csv.columns).index("RR_hi") + 1
