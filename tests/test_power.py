"""The power planner (oca_bench.report.power) and the variance components it reads
(stats.variance_components): the components against a literal loop over the module's moment
formulas, the measured design against the tables' own se and df, the components' bias, the
power of one-term designs against a literal integral, and planned designs against the
rejection rate of the tables' test on data simulated from known components.

Simulated data: C = 2 scenes of m fragments of 4 pairs each, S seeds evaluating the same
pairs, paired differences d(s, i) = gain + A_s + U_k + P_i + V_sk + e_si (seed, fragment,
pair, seed x fragment, residual; normal). Their components at K = C m fragments are
seed = sa^2, cluster = (su^2 + sp^2 / 4) / K, seed x cluster = (sv^2 + se^2 / 4) / K."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate
from scipy import stats as sps

from oca_bench.report import power, stats

SD = dict(a=0.02, u=0.08, p=0.05, v=0.05, e=0.10)
C = 2  # scenes


def truth(sd: dict, S: int, K: int) -> dict:
    """The components of the simulated model at S seeds and K fragments (module docstring)."""
    return {
        "seed": sd["a"] ** 2 if S > 1 else math.nan,
        "cluster": (sd["u"] ** 2 + sd["p"] ** 2 / 4) / K
        + (0.0 if S > 1 else (sd["v"] ** 2 + sd["e"] ** 2 / 4) / K),
        "seed_x_cluster": (sd["v"] ** 2 + sd["e"] ** 2 / 4) / K if S > 1 else math.nan,
        "seeds": S,
        "clusters": K,
        "pairs": 4 * K,
        "nu_K": float(K - C),
    }


def draw(rng, S: int, K: int, gain: float, sd: dict = SD, seed_effect: bool = True):
    """(a (S, N), b (S, N), scenes (N,), clusters (N,)): K fragments of 4 pairs in C scenes;
    ``seed_effect`` False: no A_s (one trained model's own gain)."""
    k = np.repeat(np.arange(K), 4)
    N = len(k)
    A = rng.normal(0, sd["a"], (S, 1)) if seed_effect else np.zeros((S, 1))
    d = gain + A + rng.normal(0, sd["u"], K)[k] + rng.normal(0, sd["p"], N)
    d = d + rng.normal(0, sd["v"], (S, K))[:, k] + rng.normal(0, sd["e"], (S, N))
    a = rng.uniform(0.3, 0.6, (S, N))
    return a, a + d, (k % C).astype(str), k.astype(str)


def literal_terms(d: np.ndarray, scenes: np.ndarray, clusters: np.ndarray) -> dict:
    """V_S, V_K, V_SK of stats' module docstring by explicit loops (all values finite)."""
    S = d.shape[0]
    scene_list = sorted(set(scenes))
    keys = sorted(set(zip(scenes, clusters)))
    T, E = np.zeros((S, len(keys))), np.zeros((S, len(keys)))
    for s in range(S):
        for j, (c, k) in enumerate(keys):
            in_c = scenes == c
            m = d[s, in_c].mean()
            for i in np.flatnonzero(in_c & (clusters == k)):
                T[s, j] += d[s, i] / (in_c.sum() * len(scene_list))
                E[s, j] += (d[s, i] - m) / (in_c.sum() * len(scene_list))
    Ek = E.mean(0)
    V_K = V_SK = 0.0
    for c in scene_list:
        js = [j for j, key in enumerate(keys) if key[0] == c]
        f = len(js) / (len(js) - 1)
        V_K += f * sum(Ek[j] ** 2 for j in js)
        if S > 1:
            V_SK += f * sum(((E[:, j] - Ek[j]) ** 2).sum() for j in js) / (S * (S - 1))
    V_S = np.var(T.sum(1), ddof=1) / S if S > 1 else math.nan
    return {"V_S": V_S, "V_K": V_K, "V_SK": V_SK if S > 1 else math.nan}


@pytest.mark.parametrize("S", [1, 3])
def test_components_are_the_moment_terms_and_give_the_tables_se(S):
    rng = np.random.default_rng(S)
    a, b, scenes, clusters = draw(rng, S, 24, 0.02)
    keep = rng.uniform(size=a.shape[1]) > 0.2  # fragments of 1-4 pairs
    a, b, scenes, clusters = a[:, keep], b[:, keep], scenes[keep], clusters[keep]
    c = stats.variance_components(a, b, scenes, clusters)
    lit = literal_terms(b - a, scenes, clusters)
    for key in ("V_S", "V_K", "V_SK"):
        assert c[key] == pytest.approx(lit[key], rel=1e-10, nan_ok=True), key
    r = stats.paired_bootstrap(a, b, scenes, clusters=clusters)
    assert (c["gain"], c["df"], c["seeds"], c["clusters"]) == (r["gain"], r["df"], S, r["clusters"])
    assert c["pairs"] == a.shape[1] and c["nu_K"] == c["clusters"] - C
    if S == 1:
        assert math.isnan(c["seed"]) and math.isnan(c["seed_x_cluster"])
        assert c["cluster"] == pytest.approx(lit["V_K"], rel=1e-12)
    else:
        assert c["seed"] == pytest.approx(S * max(0.0, lit["V_S"] - lit["V_SK"]), rel=1e-10)
        assert c["cluster"] == pytest.approx(max(0.0, lit["V_K"] - lit["V_SK"]), rel=1e-10)
        assert c["seed_x_cluster"] == pytest.approx(S * lit["V_SK"], rel=1e-10)
    var = c["cluster"] + (0.0 if S == 1 else (c["seed"] + c["seed_x_cluster"]) / S)
    assert math.sqrt(var) == pytest.approx(r["se"], rel=1e-12)
    d = power.design(c, c["seeds"], c["clusters"])  # the measured design: the table's se, df
    assert d["se"] == pytest.approx(r["se"], rel=1e-12) and d["df"] == pytest.approx(r["df"])
    assert d["pairs"] == a.shape[1]


def test_measured_design_matches_when_a_component_is_truncated():
    """No seed effect and no fragment effect: the truncated terms drop as in the tables."""
    rng = np.random.default_rng(7)
    sd = dict(a=0.0, u=0.0, p=0.0, v=0.05, e=0.1)
    for _ in range(20):
        a, b, scenes, clusters = draw(rng, 3, 20, 0.0, sd)
        c = stats.variance_components(a, b, scenes, clusters)
        r = stats.paired_bootstrap(a, b, scenes, clusters=clusters)
        d = power.design(c, 3, 20)
        assert d["se"] == pytest.approx(r["se"], rel=1e-12) and d["df"] == pytest.approx(r["df"])


def test_no_estimable_variance_gives_nan_components_and_no_plan():
    a = np.zeros((2, 6))
    b = a + np.arange(6)
    c = stats.variance_components(a, b, ["s"] * 6, [str(i) for i in range(6)])
    assert c["clusters"] == 6 and not math.isnan(c["cluster"])
    one_cluster = stats.variance_components(a, b, list("abcdef"), None)  # 6 scenes of 1
    assert all(math.isnan(one_cluster[k]) for k in ("seed", "cluster", "seed_x_cluster"))
    assert power.plan(one_cluster, 0.05) == [] and power.needed_label([]) == stats.DASH


def test_components_estimate_the_simulated_ones_without_bias():
    rng = np.random.default_rng(11)
    S, K, R = 3, 30, 300
    keys = ("seed", "cluster", "seed_x_cluster")
    comps = [stats.variance_components(*draw(rng, S, K, 0.0)) for _ in range(R)]
    got = np.array([[c[k] for k in keys] for c in comps])
    want = truth(SD, S, K)
    for j, key in enumerate(keys):
        mean, se = got[:, j].mean(), got[:, j].std(ddof=1) / math.sqrt(R)
        # the seed component is truncated at 0 (a small upward bias); 4 SE either side
        assert abs(mean - want[key]) < 4 * se + 0.05 * want[key], (key, mean, want[key], se)


@pytest.mark.parametrize("gain", [0.0, 0.03, 0.06])
def test_one_term_power_matches_a_literal_integral(gain):
    """S' = 1: t = gain^ / se^ with se^2 ~ Var chi2(nu) / nu; power = the integral over chi2 of
    P(|Z + gain / se| > q sqrt(X / nu))."""
    comp = truth(SD, 1, 40)
    d = power.design(comp, 1, 40)
    nu, delta = d["df"], gain / d["se"]
    q = sps.t.ppf(0.975, nu)

    def f(x):
        w = q * math.sqrt(x / nu)
        return sps.chi2.pdf(x, nu) * (sps.norm.cdf(delta - w) + sps.norm.cdf(-delta - w))

    want = integrate.quad(f, 0, np.inf)[0]
    assert nu == pytest.approx(38.0)
    assert power.power_of(d, gain) == pytest.approx(want, abs=0.008)  # 20 000 draws


def _rejection_rate(rng, S: int, K: int, gain: float, draws: int, seed_effect=True) -> float:
    rejected = 0
    for _ in range(draws):
        a, b, scenes, clusters = draw(rng, S, K, gain, seed_effect=seed_effect)
        rejected += stats.paired_bootstrap(a, b, scenes, clusters=clusters)["p"] < 0.05
    return rejected / draws


def test_planned_designs_have_their_power_by_simulation():
    """Plan from the known components of a 3-seed, 40-fragment run, then simulate the tables'
    test at each planned design: the rejection rate (500 draws, binomial SD about 1.8 points
    at 80%) lies within 5 points of the planned power. The design one grid step smaller
    falls short of 80%."""
    rng = np.random.default_rng(3)
    comp, gain = truth(SD, 3, 40), 0.05
    rows = power.plan(comp, gain)
    assert [r["seeds"] for r in rows] == [3, 5, 10, 20]
    reached = [r for r in rows if r["reached"]]
    assert len(reached) >= 3
    grid = sorted({max(2, round(40 * f)) for f in power.SCALES})
    for r in reached[:2]:
        assert r["power"] >= 0.8
        assert r["pairs"] == 4 * r["clusters"]
        smaller = [n for n in grid if n < r["clusters"]]
        if smaller:
            assert power.power(comp, gain, r["seeds"], smaller[-1]) < 0.8
        got = _rejection_rate(rng, r["seeds"], r["clusters"], gain, 500)
        assert abs(got - r["power"]) <= 0.05, (r["seeds"], r["clusters"], got, r["power"])
    # below the plan too: an under-powered design
    low = power.power(comp, gain, 3, 20)
    assert low < 0.6
    assert abs(_rejection_rate(rng, 3, 20, gain, 400) - low) <= 0.06
    # one measured seed: one-seed designs of the one trained model
    one = truth(SD, 1, 40)
    (row,) = power.plan(one, 0.03)
    assert row["seeds"] == 1 and row["reached"]
    got = _rejection_rate(rng, 1, row["clusters"], 0.03, 500, seed_effect=False)
    assert abs(got - row["power"]) <= 0.05, (row["clusters"], got, row["power"])


def test_out_of_reach_and_labels():
    comp = truth(SD, 3, 40)
    rows = power.plan(comp, 0.001)
    assert rows and not any(r["reached"] for r in rows)
    assert power.needed_label(rows) == "> 20 x 1600"  # 20 seeds, 10 x 160 pairs
    assert power.power(comp, 0.0, 5, 40) == pytest.approx(0.05, abs=0.01)  # the test's level
    # 3 seeds, 10 x the pairs: the seed term dominates and the test rejects 7.6% of nulls
    # (7.8% when the test is simulated on data, 1500 draws): not a design that counts
    (three,) = [r for r in power.plan(comp, 0.02) if r["seeds"] == 3]
    assert three["clusters"] == 400 and three["size"] > power.MAX_SIZE and not three["reached"]
    made = [
        {"seeds": 3, "pairs": 400, "reached": True},
        {"seeds": 5, "pairs": 400, "reached": True},
        {"seeds": 10, "pairs": 100, "reached": True},
        {"seeds": 20, "pairs": 80, "reached": False},
    ]
    assert power.needed_label(made) == "3 x 400; 10 x 100"
    assert power.frontier(made) == [made[0], made[2]]
    assert power.plan(truth(SD, 1, 40), 0.05)[0]["seeds"] == 1  # one seed: one-seed plans
    with pytest.raises(ValueError):
        power.design(comp, 0, 40)
