"""Verdicts with a magnitude axis, the minimum detectable effect, Holm and Benjamini-Hochberg
(oca_bench/verdicts.py), each against a literal implementation written out here, and their
wiring into a table's claims (tables._judge)."""

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from oca_bench.report import tables
from oca_bench.report import verdicts as V

NAN = math.nan

# --------------------------------------------------------------------------- the rules


@pytest.mark.parametrize(
    "lo, hi, paper, want",
    [
        # Table 6: the paper's -0.245 lies outside our [-0.067, +0.018] (sign-only: inconclusive)
        (-0.067, 0.018, -0.245, "smaller than printed"),
        # excludes 0 on the paper's side, but also the printed -0.2 (sign-only: reproduced)
        (-0.1, -0.01, -0.2, "smaller than printed"),
        (0.01, 0.05, 0.03, "reproduced"),  # contains the printed value, excludes 0
        (0.05, 0.20, 0.03, "reproduced"),  # larger than printed: reproduced
        (-0.05, -0.01, -0.02, "reproduced"),
        (0.01, 0.02, 0.03, "smaller than printed"),  # excludes 0 and the printed value
        (-0.01, 0.02, 0.03, "smaller than printed"),  # contains 0, excludes the printed value
        (-0.01, 0.05, 0.03, "inconclusive"),  # contains both
        (-0.05, 0.01, -0.02, "inconclusive"),
        (-0.05, -0.01, 0.03, "contradicted"),  # checked first
        (0.01, 0.05, -0.02, "contradicted"),
        (-0.05, -0.01, 0.001, "contradicted"),  # wholly below the printed value too
        (0.0, 0.05, 0.03, "inconclusive"),  # an endpoint at 0 contains it
        (-0.02, 0.0, 0.03, "smaller than printed"),  # H = 0 is not on the other side
        (0.01, 0.03, 0.03, "reproduced"),  # an endpoint at the printed value contains it
        (-0.03, -0.01, -0.03, "reproduced"),
        # a printed gain of 0: contradicted whenever 0 is excluded, else inconclusive
        (-0.01, 0.01, 0.0, "inconclusive"),
        (0.01, 0.05, 0.0, "contradicted"),
        (-0.05, -0.01, 0.0, "contradicted"),
        # no finite data; no claim
        (NAN, NAN, 0.03, "inconclusive"),
        (NAN, 0.05, 0.03, "inconclusive"),
        (0.01, 0.05, None, None),
        (0.01, 0.05, NAN, None),
    ],
)
def test_verdict_rules(lo, hi, paper, want):
    assert V.verdict(lo, hi, paper) == want


def test_verdict_with_the_adjusted_p_withholds_only_reproduced():
    # an interval excluding 0 on the paper's side needs p_adjusted < alpha as well
    assert V.verdict(0.01, 0.05, 0.03, p_adjusted=0.01) == "reproduced"
    assert V.verdict(0.01, 0.05, 0.03, p_adjusted=0.08) == "inconclusive"
    assert V.verdict(0.01, 0.05, 0.03, p_adjusted=0.08, alpha=0.1) == "reproduced"
    assert V.verdict(0.01, 0.05, 0.03, p_adjusted=0.05) == "inconclusive"  # strict
    assert V.verdict(0.01, 0.05, 0.03, p_adjusted=NAN) == "inconclusive"
    # the interval alone decides where the gain is not
    assert V.verdict(0.01, 0.02, 0.03, p_adjusted=0.9) == "smaller than printed"
    assert V.verdict(-0.05, -0.01, 0.03, p_adjusted=1.0) == "contradicted"
    # a small adjusted p does not make a reproduction of an interval containing 0
    assert V.verdict(-0.01, 0.05, 0.03, p_adjusted=0.001) == "inconclusive"


def test_argued_claims_have_no_magnitude():
    assert V.verdict(0.001, 0.002, 1.0, sign_only=True) == "reproduced"
    assert V.verdict(-0.002, -0.001, 1.0, sign_only=True) == "contradicted"
    assert V.verdict(-0.002, 0.001, -1.0, sign_only=True) == "inconclusive"
    assert V.verdict(-0.002, -0.001, -1.0, p_adjusted=0.2, sign_only=True) == "inconclusive"


def test_verdict_rejects_a_reversed_interval():
    with pytest.raises(ValueError, match="lo > hi"):
        V.verdict(0.05, 0.01, 0.03)


# --------------------------------------------------------------------------- MDE


def test_mde_normal_and_t_against_the_quantiles():
    z = sps.norm.ppf(0.975) + sps.norm.ppf(0.8)  # 1.95996 + 0.84162
    assert V.mde(0.01) == pytest.approx(z * 0.01, rel=1e-12)
    assert V.mde(0.01) == pytest.approx(0.0280159, rel=1e-5)
    assert V.mde(0.02, alpha=0.01, power=0.9) == pytest.approx(
        (sps.norm.ppf(0.995) + sps.norm.ppf(0.9)) * 0.02, rel=1e-12
    )
    t = sps.t.ppf(0.975, 4) + sps.t.ppf(0.8, 4)
    assert V.mde(0.01, df=4) == pytest.approx(t * 0.01, rel=1e-12)
    assert V.mde(0.01, df=4) > V.mde(0.01)  # few degrees of freedom: a larger MDE
    assert V.mde(0.01, df=math.inf) == V.mde(0.01)
    assert math.isnan(V.mde(NAN)) and V.mde(0.0) == 0.0
    assert math.isnan(V.mde(0.01, df=0))  # no degrees of freedom (no interval)
    with pytest.raises(ValueError):
        V.mde(-1.0)
    with pytest.raises(ValueError):
        V.mde(0.01, power=1.0)


def test_mde_has_its_power():
    """A true gain equal to the MDE is detected about 80% of the time: normal (exact, up to the
    neglected wrong-side rejections) and t with 10 df (noncentral t, the usual approximation)."""
    se = 0.013
    m = V.mde(se)
    power = sps.norm.sf(1.959964 - m / se) + sps.norm.cdf(-1.959964 - m / se)
    assert power == pytest.approx(0.80, abs=1e-3)
    m = V.mde(se, df=10)
    crit = sps.t.ppf(0.975, 10)
    power_t = sps.nct.sf(crit, 10, m / se) + sps.nct.cdf(-crit, 10, m / se)
    assert 0.77 < power_t < 0.83


def test_resolves_and_its_label():
    assert V.resolves(0.02, 0.03) is True and V.resolves(0.04, -0.03) is False
    assert V.resolves(0.03, 0.03) is True
    assert V.resolves(NAN, 0.03) is None and V.resolves(0.02, None) is None
    assert V.resolves(0.01, 0.0) is False  # nothing printed to resolve
    assert V.mde_label(0.04, 0.03) == "0.040 (cannot resolve the printed gain)"
    assert V.mde_label(0.02, 0.03) == "0.020" and V.mde_label(0.02, None) == "0.020"
    assert V.mde_label(NAN, 0.03) == "\u2014"


def test_se_of_a_compare_dict():
    assert V.se_of({"se": 0.01, "lo": -1.0, "hi": 1.0}) == 0.01
    assert V.se_of({"lo": -0.0392, "hi": 0.0392}) == pytest.approx(0.0392 / 1.959964, rel=1e-5)
    assert V.se_of({"se": NAN, "lo": 0.0, "hi": 0.0392}) == pytest.approx(0.01, rel=1e-4)
    assert math.isnan(V.se_of({"lo": NAN, "hi": NAN})) and math.isnan(V.se_of({}))


# --------------------------------------------------------------------------- one-sided p


def test_one_sided_from_a_symmetric_two_sided_p():
    assert V.one_sided(0.04, 0.02, 0.03) == pytest.approx(0.02)
    assert V.one_sided(0.04, -0.02, 0.03) == pytest.approx(0.98)
    assert V.one_sided(0.04, -0.02, -0.03) == pytest.approx(0.02)
    assert V.one_sided(1.0, 0.0, 0.03) == pytest.approx(0.5)  # no gain: no evidence
    assert V.one_sided(0.04, 0.02, 0.0) == 0.04  # no direction: two-sided
    assert V.one_sided(0.04, 0.02, None) == 0.04
    assert math.isnan(V.one_sided(NAN, 0.02, 0.03)) and math.isnan(V.one_sided(0.1, NAN, 0.03))
    # a normal z statistic: p / 2 is the one-sided tail exactly
    z = 2.1
    p2 = 2 * sps.norm.sf(z)
    assert V.one_sided(p2, 1.0, 1.0) == pytest.approx(sps.norm.sf(z), rel=1e-12)
    assert V.one_sided(p2, -1.0, 1.0) == pytest.approx(sps.norm.cdf(z), rel=1e-12)


@pytest.mark.parametrize("b01, b10", [(12, 0), (9, 3), (20, 11), (5, 5)])
def test_one_sided_matches_the_exact_mcnemar_tail(b01, b10):
    """McNemar's exact test (b01 discordant pairs for the new variant, b10 against): the
    one-sided p in the paper's (positive) direction is the binomial upper tail."""
    n = b01 + b10
    p2 = sps.binomtest(b10, n, 0.5, alternative="two-sided").pvalue
    tail = sps.binomtest(b01, n, 0.5, alternative="greater").pvalue
    got = V.one_sided(p2, (b01 - b10) / 40, 0.03)
    if b01 > b10:
        assert got == pytest.approx(tail, rel=1e-12)
    else:  # no gain: 1 - p / 2, at most the true tail (never significant)
        assert got <= tail + 1e-12 and got >= 0.5


def test_one_sided_of_prefers_the_models_own_one_sided_p():
    c = {"gain": 0.02, "p": 0.04, "p_greater": 0.013, "p_less": 0.987}
    assert V.one_sided_of(c, 0.03) == 0.013 and V.one_sided_of(c, -0.03) == 0.987
    assert V.one_sided_of({"gain": 0.02, "p": 0.04}, 0.03) == pytest.approx(0.02)
    assert V.one_sided_of({"gain": 0.02, "p": 0.04, "p_greater": 0.01}, 0.0) == 0.04


# --------------------------------------------------------------------------- Holm, BH


def _holm_literal(p):
    """Holm written out: sort the finite p, multiply the i-th smallest (1-based) by m - i + 1,
    cap at 1, carry the running maximum."""
    p = list(p)
    idx = [i for i, x in enumerate(p) if not math.isnan(x)]
    m = len(idx)
    order = sorted(idx, key=lambda i: (p[i], i))
    out = [math.nan] * len(p)
    running = 0.0
    for rank, i in enumerate(order, start=1):
        running = max(running, min(1.0, (m - rank + 1) * p[i]))
        out[i] = running
    return out


def _bh_literal(p):
    """Benjamini-Hochberg written out: q_(i) = min over j >= i of min(1, m p_(j) / j)."""
    p = list(p)
    idx = [i for i, x in enumerate(p) if not math.isnan(x)]
    m = len(idx)
    order = sorted(idx, key=lambda i: (p[i], i))
    out = [math.nan] * len(p)
    for r in range(m):
        out[order[r]] = min(min(1.0, m * p[order[j]] / (j + 1)) for j in range(r, m))
    return out


def test_holm_and_bh_on_a_textbook_example():
    p = [0.01, 0.02, 0.03, 0.04, 0.05]
    np.testing.assert_allclose(V.holm(p), [0.05, 0.08, 0.09, 0.09, 0.09], rtol=1e-12)
    np.testing.assert_allclose(V.benjamini_hochberg(p), [0.05] * 5, rtol=1e-12)
    np.testing.assert_allclose(V.holm([0.5, 0.001]), [0.5, 0.002], rtol=1e-12)
    assert V.holm([]).shape == (0,) and V.benjamini_hochberg([]).shape == (0,)
    assert np.isnan(V.holm([NAN, NAN])).all()


def test_holm_and_bh_against_literal_versions():
    rng = np.random.default_rng(7)
    for _ in range(300):
        m = int(rng.integers(1, 40))
        p = rng.uniform(0, 1, m) ** rng.uniform(0.3, 3)  # some small p
        p[rng.uniform(size=m) < 0.15] = NAN
        if m > 3:
            p[1] = p[2]  # a tie
        np.testing.assert_allclose(V.holm(p), _holm_literal(p), rtol=1e-12, atol=0)
        np.testing.assert_allclose(V.benjamini_hochberg(p), _bh_literal(p), rtol=1e-12)
        adj, q = V.holm(p), V.benjamini_hochberg(p)
        ok = ~np.isnan(p)
        assert np.array_equal(np.isnan(adj), ~ok) and np.array_equal(np.isnan(q), ~ok)
        o = np.argsort(p[ok], kind="stable")  # monotone in p, never below p, q <= Holm
        assert (np.diff(adj[ok][o]) >= 0).all() and (np.diff(q[ok][o]) >= 0).all()
        tol = 1e-12  # k * p / k may round one ulp below p
        assert (adj[ok] >= p[ok]).all() and (q[ok] >= p[ok] - tol).all()
        assert (q[ok] <= adj[ok] + tol).all()
        assert (adj[ok] <= 1).all()
    with pytest.raises(ValueError):
        V.holm([0.1, 1.5])


def test_holm_holds_the_family_wise_error_of_38_claims():
    """38 true nulls (independent uniform one-sided p): P(any p < 0.05) is 1 - 0.95^38 = 0.86;
    after Holm it is at most 0.05; BH's false discovery rate under the global null too."""
    rng = np.random.default_rng(3)
    draws, m = 4000, 38
    p = rng.uniform(size=(draws, m))
    raw = (p < 0.05).any(axis=1).mean()
    holm = np.mean([(V.holm(row) < 0.05).any() for row in p])
    bh = np.mean([(V.benjamini_hochberg(row) < 0.05).any() for row in p])
    assert raw == pytest.approx(1 - 0.95**m, abs=0.02)
    assert holm <= 0.05 + 0.01 and bh <= 0.05 + 0.01  # 3 binomial SE of slack at 4000 draws


def test_verdicts_hold_their_error_rate_with_holm():
    """8 claims of +0.05 printed, true gains 0, normal estimates with se 0.02: "reproduced"
    anywhere in the family at most 5% with Holm; with the truth at the printed value "smaller
    than printed" for one claim at most 2.5%."""
    rng = np.random.default_rng(11)
    draws, m, se, P = 3000, 8, 0.02, 0.05
    false_rep = small = 0
    for truth in (0.0, P):
        est = truth + se * rng.standard_normal((draws, m))
        lo, hi = est - V.Z95 * se, est + V.Z95 * se
        p1 = sps.norm.sf(est / se)
        for d in range(draws):
            adj = V.holm(p1[d])
            vs = [V.verdict(lo[d, k], hi[d, k], P, adj[k]) for k in range(m)]
            if truth == 0.0:
                false_rep += "reproduced" in vs
            else:
                small += vs[0] == "smaller than printed"
    assert false_rep / draws <= 0.05 + 0.012
    assert small / draws <= 0.025 + 0.009


# --------------------------------------------------------------------------- wired into a table


def _table(seeds: int):
    df = pd.DataFrame(
        {
            "baseline": ["matr", "matr", "bridge", "bridge"],
            "variant": ["oca", "zero_oca", "oca", "ref"],
        }
    )
    se = 0.01
    found = {  # (row, metric) -> (compare dict, seeds)
        (0, "RR"): ({"gain": 0.03, "lo": 0.0104, "hi": 0.0496, "p": 0.0027, "se": se}, seeds),
        (1, "RR"): ({"gain": 0.025, "lo": 0.005, "hi": 0.045, "p": 0.014}, seeds),
        (2, "RR"): ({"gain": 0.01, "lo": -0.01, "hi": 0.03, "p": 0.32, "df": 4}, seeds),
        (3, "RR"): ({"gain": 0.5, "lo": 0.4, "hi": 0.6, "p": 0.0}, seeds),  # not a claim
    }
    claims = {(0, "RR"): 0.03, (1, "RR"): 0.03, (2, "RR"): 0.02}  # (row, metric) -> printed
    return df, found, claims


def test_a_tables_claims_are_judged_with_holm_adjusted_p():
    df, found, claims = _table(seeds=1)
    verdicts = tables._judge(df, found, claims, set(), ["RR"])
    p1 = [0.0027 / 2, 0.014 / 2, 0.32 / 2]
    np.testing.assert_allclose(df["RR_gain_p_one_sided"][:3], p1)
    np.testing.assert_allclose(df["RR_gain_p_holm"][:3], _holm_literal(p1))
    assert math.isnan(df["RR_gain_p_holm"][3])  # not a claim: outside the family
    # row 1: its interval excludes 0 (one-sided p 0.007) and Holm keeps it (2 x 0.007 = 0.014);
    # row 2's contains 0
    assert verdicts["RR"][:3] == ["reproduced", "reproduced", "inconclusive"]
    assert verdicts["RR"][3] is None
    assert df["RR_gain_mde"][0] == pytest.approx(V.mde(0.01))
    assert df["RR_gain_mde"][1] == pytest.approx(V.mde(0.04 / (2 * V.Z95)))
    assert df["RR_gain_mde"][2] == pytest.approx(V.mde(0.04 / (2 * V.Z95), df=4))
    assert list(df["verdict_note"][:3]) == [V.ONE_SEED] * 3 and pd.isna(df["verdict_note"][3])


def test_holm_withholds_a_reproduction_the_family_does_not_carry():
    df, found, claims = _table(seeds=3)
    found[1, "RR"][0]["p"] = 0.04  # one-sided 0.02, the smallest: Holm 3 x 0.02 = 0.06
    found[0, "RR"][0]["p"] = 0.05  # one-sided 0.025: 2 x 0.025 = 0.05, carried up to 0.06
    verdicts = tables._judge(df, found, claims, set(), ["RR"])
    np.testing.assert_allclose(df["RR_gain_p_holm"][:3], _holm_literal([0.025, 0.02, 0.16]))
    assert verdicts["RR"][:2] == ["inconclusive", "inconclusive"]  # intervals exclude 0
    assert df["verdict_note"].isna().all()  # three seeds: no one-seed label


def test_argued_claims_in_a_table_are_judged_by_sign():
    df, found, claims = _table(seeds=1)
    claims[2, "RR"] = 1.0
    found[2, "RR"] = ({"gain": 0.01, "lo": 0.004, "hi": 0.016, "p": 0.001}, 1)
    verdicts = tables._judge(df, found, claims, {(2, "RR")}, ["RR"])
    assert verdicts["RR"][2] == "reproduced"  # a printed +1.0 would be "smaller than printed"
