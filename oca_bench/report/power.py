"""Power planning for the paired gains of the tables: how many seeds and pairs a gain needs.

In: the variance components of a measured gain (:func:`oca_bench.report.stats.variance_components`:
``seed`` sA2, ``cluster`` sU2 and ``seed_x_cluster`` sV2, measured with S seeds on n fragment
clusters of ``pairs`` test pairs, and ``nu_K``, the cluster term's degrees of freedom). Out: the
standard error, Satterthwaite df and power of a design with S' seeds and n' clusters, and the
smallest designs of a grid that reach 80% power for a printed gain (:func:`plan`).

**Scaling.** A design keeps the scenes and the fragment size and changes the number of
fragments: n' clusters hold ``pairs * n' / n`` pairs, every cluster weighs n / n' as much in
the scene-macro mean, so the cluster and seed x cluster components scale by r = n / n' while
the seed component (a whole model's gain) does not. With the moment terms of
:mod:`oca_bench.report.stats` at their expectations,
    V_S' = (sA2 + r sV2) / S'   nu_S' = S' - 1
    V_K' = r sU2 + r sV2 / S'   nu_K' = nu_K / r
    V_SK' = r sV2 / S'          nu_SK' = (S' - 1) nu_K'
    Var' = sA2 / S' + r sU2 + r sV2 / S'
and df' is Satterthwaite's over the terms :func:`oca_bench.report.stats._combine` keeps (the seed
term where sA2 > 0, the cluster term where sU2 > 0), so at the measured design (S' = S,
n' = n) se' and df' are the table's se and df exactly.

**Power** of the two-sided level-alpha test the tables use, simulated from the terms
(:func:`power_of`): each of 20 000 draws takes gain^ ~ N(gain, Var') and each moment term
V_j^ ~ E[V_j'] chi2(nu_j') / nu_j' (independent, as the mean squares of a balanced two-way
layout are), applies ``stats._combine``'s truncation and Satterthwaite df to the drawn terms
and rejects where the t p-value is below alpha; power is the share rejected. A noncentral t on
the expected df is not used: with few seeds the test's df varies from draw to draw (the seed
term's truncation), and by simulation that approximation misses the power of S' = 2 by 15
points. A design with one seed tests with the cluster term alone (the one trained model): its
se^2 leaves out sA2 while gain^ varies with it, Var' = sA2 + E[V_K'].

**Seeds planned.** One measured seed: sA2 cannot be estimated and sV2 is inside sU2
("cluster" = V_K), so the planner plans one-seed designs only, for the one trained model
(training variance not included); plan seeds from a run with several. Several measured seeds:
S' in 3, 5, 10, 20. S' = 1 is left out (its test does not hold its level when sA2 > 0), and so
is S' = 2 (a seed term with one df: with a dominant seed term the test rejects about 8% of
true nulls, which a power would count as detections). The grid's pairs: 0.25 to 10 times the
measured ones.

**Level.** The same simulation at gain 0 gives a design's size, the share of true nulls its
test rejects. With three seeds and a seed term that dominates (many pairs), Satterthwaite's df
is optimistic and the size grows past 5% (7.6% at 3 seeds and 10 times the pairs of the test's
example; 7.8% by simulating the test on data): such power is partly false positives. A design
counts as reaching the target only where its size is at most ``MAX_SIZE`` = 7% (the band the
tables' calibration test holds); the fewest pairs reaching the power have the smallest size of
those that do (the size grows with the pairs), so a design that fails it is not rescued by more
pairs, only by more seeds.

Checked by simulation in tests/test_power.py: data drawn from known components (2 scenes,
fragments of 4 pairs, seed, fragment, pair, seed x fragment and residual effects), planned, and
the rejection rate of ``stats.paired_bootstrap`` on 500 draws at each planned design within 5
points of its planned power (measured: within 2 points at 5, 10 and 20 seeds, at one seed, and
at an under-powered 3-seed design).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import special

from oca_bench.report import stats

ALPHA = 0.05
TARGET = 0.80
SEEDS = (1, 3, 5, 10, 20)  # the seed counts planned (1: only from one measured seed)
DRAWS = 20_000  # simulated tests per design in power_of
MAX_SIZE = 0.07  # a planned design's test rejects at most 7% of true nulls (the calibration band)
SCALES = (0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0)  # n' / n planned


def _nan(x) -> bool:
    return x is None or (isinstance(x, float) and math.isnan(x))


def one_model(components: dict) -> bool:
    """True where the components come from one seed (no seed component: the one model)."""
    return components.get("seeds", 0) == 1 or _nan(components.get("seed"))


def design_terms(components: dict, seeds: int, clusters: float) -> dict:
    """The expected moment terms of a design (module docstring).

    Args:
        components: :func:`oca_bench.report.stats.variance_components`' dict. seeds: S' >= 1.
            clusters: n' > 0 fragment clusters.
    Returns:
        {"V_S", "V_K", "V_SK", "nu_S", "nu_K", "nu_SK"} (``stats._combine``'s input; V_S and
        V_SK NaN for S' = 1) and "var_true": Var' of the design's gain estimate (with sA2 for
        S' = 1, where the test leaves it out; sA2 taken as 0 where it is unknown).
    """
    if seeds < 1 or not clusters > 0:
        raise ValueError(
            f"power: a design needs seeds >= 1 and clusters > 0, got {seeds}, {clusters}"
        )
    r = components["clusters"] / float(clusters)
    sA2 = 0.0 if _nan(components.get("seed")) else float(components["seed"])
    sU2 = float(components["cluster"])
    sV2 = 0.0 if _nan(components.get("seed_x_cluster")) else float(components["seed_x_cluster"])
    nu_K = float(components["nu_K"]) / r
    out = {"nu_S": float(seeds - 1), "nu_K": nu_K, "nu_SK": float((seeds - 1) * nu_K)}
    if seeds == 1:
        out.update(V_S=math.nan, V_K=r * (sU2 + sV2), V_SK=math.nan)
        out["var_true"] = sA2 + out["V_K"]
    else:
        out.update(V_S=(sA2 + r * sV2) / seeds, V_K=r * sU2 + r * sV2 / seeds, V_SK=r * sV2 / seeds)
        out["var_true"] = sA2 / seeds + r * sU2 + r * sV2 / seeds
    return out


def design(components: dict, seeds: int, clusters: float) -> dict:
    """se and df of a design (S' seeds, n' clusters).

    Returns:
        {"seeds", "clusters", "pairs" (pairs scaled with the clusters, rounded), "se": the
        standard error of the design's gain, "se_test": the one its test estimates (= se for
        S' >= 2; without sA2 for S' = 1), "df": Satterthwaite's}; NaN se / df where the
        components are NaN.
    """
    pairs = round(components["pairs"] * float(clusters) / components["clusters"])
    out = {"seeds": int(seeds), "clusters": clusters, "pairs": int(pairs)}
    if _nan(components.get("cluster")) or not components.get("nu_K", 0) > 0:
        return {**out, "se": math.nan, "se_test": math.nan, "df": math.nan}
    terms = design_terms(components, seeds, clusters)
    var_test, df = stats._combine(terms, int(seeds))
    out.update(se=math.sqrt(terms["var_true"]), se_test=math.sqrt(var_test), df=df, terms=terms)
    return out


def power_of(d: dict, gain: float, alpha: float = ALPHA, draws: int = DRAWS) -> float:
    """Power of a :func:`design` to detect ``gain`` with the tables' two-sided level-``alpha``
    test (module docstring: the moment terms drawn as scaled chi-squares, gain^ as a normal,
    ``stats._combine``'s rule and t test applied to each of ``draws`` draws); NaN where se
    or df is NaN."""
    se = d["se"]
    if _nan(se) or _nan(gain):
        return math.nan
    if se == 0.0:
        return 1.0 if gain != 0.0 else 0.0
    if _nan(d["df"]):
        return math.nan
    t = d["terms"]
    rng = np.random.default_rng(0)  # the same draws on every call: a deterministic power
    est = float(gain) + se * rng.standard_normal(draws)
    nu = {k: t[f"nu_{k}"] for k in ("S", "K", "SK")}
    got = {}
    for k in ("S", "K", "SK"):  # V_k^ ~ E[V_k] chi2(nu_k) / nu_k
        mean, chi = t[f"V_{k}"], 2.0 * rng.standard_gamma(max(nu[k], 1e-9) / 2.0, draws)
        got[k] = mean * chi / nu[k] if nu[k] > 0 and mean > 0 else np.zeros(draws)
    if d["seeds"] == 1:
        var, den = got["K"], got["K"] ** 2 / nu["K"]
    else:
        VS, VK, VSK = got["S"], got["K"], got["SK"]
        seed, clus = VS > VSK, VK > VSK
        both = seed & clus
        var = np.where(both, VS + VK - VSK, np.where(seed, VS, np.where(clus, VK, VSK)))
        with np.errstate(divide="ignore", invalid="ignore"):
            terms = [VS**2 / nu["S"], VK**2 / nu["K"], VSK**2 / nu["SK"]]
        den = np.where(both, terms[0] + terms[1] + terms[2], np.where(seed, terms[0], 0.0))
        den = np.where(~seed & clus, terms[1], np.where(~seed & ~clus, terms[2], den))
    with np.errstate(divide="ignore", invalid="ignore"):
        df = var**2 / den
        tval = np.abs(est) / np.sqrt(var)
    p = 2.0 * special.stdtr(np.where(den > 0, df, 1.0), -tval)
    reject = np.where(var > 0, p < alpha, est != 0)
    return float(np.mean(reject))


def power(
    components: dict, gain: float, seeds: int, clusters: float, alpha: float = ALPHA
) -> float:
    """Power of the design (``seeds``, ``clusters``) to detect ``gain`` (two-sided ``alpha``)."""
    return power_of(design(components, seeds, clusters), gain, alpha)


def plan(
    components: dict,
    gain: float,
    target: float = TARGET,
    alpha: float = ALPHA,
    seeds=SEEDS,
    scales=SCALES,
    max_size: float = MAX_SIZE,
) -> list[dict]:
    """The smallest designs of a grid that detect ``gain`` with power >= ``target`` with a
    test that holds its level.

    Args:
        components: :func:`oca_bench.report.stats.variance_components`' dict. gain: the gain to
            detect (the printed one; its sign does not matter). seeds: the S' planned where
            the components have several seeds (those >= 2; one measured seed plans S' = 1
            only, module docstring). scales: the n' / n planned (n' = round(n * scale), at
            least 2). max_size: the largest rejection rate under gain = 0 a design may have.
    Returns:
        One row per planned S', ascending: :func:`design`'s dict with "power", "size" (the
        test's rejection rate at gain 0, :func:`power_of`) and "reached" (power >= target and
        size <= max_size) for the fewest clusters of the grid whose power reaches ``target``;
        where none does, the grid's largest (reached False). [] where the components are NaN.
    """
    if _nan(components.get("cluster")) or _nan(gain):
        return []
    single = one_model(components)
    planned = [1] if single else [s for s in sorted(set(seeds)) if s >= 2]
    grid = sorted({max(2, round(components["clusters"] * f)) for f in scales})
    rows = [_fewest(components, gain, s, grid, target, alpha) for s in planned]
    for r in rows:
        r["size"] = power_of(r, 0.0, alpha)
        r["reached"] = bool(r["power"] >= target and r["size"] <= max_size)
    return rows


def _fewest(components: dict, gain: float, seeds: int, grid: list, target: float, alpha: float):
    """:func:`plan`'s row for S' = ``seeds``: the fewest clusters of ``grid`` (ascending) whose
    power reaches ``target`` (bisection: power rises with the clusters), else the largest."""

    def row(n):
        d = design(components, seeds, n)
        return {**d, "power": power_of(d, gain, alpha)}

    best = row(grid[-1])
    if not best["power"] >= target:
        return best
    lo, hi = 0, len(grid) - 1  # grid[hi] reaches the target
    while lo < hi:
        mid = (lo + hi) // 2
        r = row(grid[mid])
        if r["power"] >= target:
            hi, best = mid, r
        else:
            lo = mid + 1
    return best


def frontier(rows: list[dict]) -> list[dict]:
    """The reached rows of :func:`plan` that need fewer pairs than every row with fewer seeds
    (each more seed buys fewer pairs)."""
    out = []
    for r in rows:
        if r["reached"] and (not out or r["pairs"] < out[-1]["pairs"]):
            out.append(r)
    return out


def needed_label(rows: list[dict], most: int = 3) -> str:
    """What :func:`plan`'s rows need, for a table cell: "3 x 468; 5 x 234" (seeds x pairs of
    the first ``most`` :func:`frontier` rows), "> 20 x 2340" (the grid's largest design) where
    no row reaches the target, "—" without rows."""
    if not rows:
        return stats.DASH
    front = frontier(rows)
    if not front:
        last = max(rows, key=lambda r: (r["seeds"], r["pairs"]))
        return f"> {last['seeds']} x {last['pairs']}"
    return "; ".join(f"{r['seeds']} x {r['pairs']}" for r in front[:most])
