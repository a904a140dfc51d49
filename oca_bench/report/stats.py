"""Statistics behind the tables that decide: scene-macro means, their intervals, paired tests.

A table cell is one (baseline, variant, target) evaluated on N test pairs grouped in scenes,
possibly for S training seeds that all evaluate the same N pairs. Per-pair values come in as
``values`` (N,) or (S, N) float arrays (IR in [0, 1]; FMR, RR in {0, 1}) with ``scenes`` (N,)
labels (compared as ``str``, as ``metrics.aggregate`` does) and optional ``clusters`` (N,)
fragment labels (:func:`fragment_of` of the pair ids; None = each pair its own cluster).
Clusters are nested in scenes: a label is compared as ``str`` within its scene.

**Estimate.** The cell's metric is the **scene-macro mean** (``scene_macro``), NaN-ignoring
exactly as ``metrics.aggregate`` does for IR / FMR / RR: a pair whose value is NaN is left out of
its scene's mean, a scene without any finite value is left out of the macro mean (NaN when no
scene is left). With seeds: the mean over seeds of each seed's scene-macro mean (a seed without
any finite value is left out; NaN when none is left). +-inf is an error. A gain is
``scene_macro(b) - scene_macro(a)`` on the same pairs and seeds.

**Model.** The uncertainty comes from crossed random effects of training seed s and fragment
cluster k (pairs of one fragment share a cloud and overlapping frame windows), scenes fixed:
for a gain, d(s, i) = b(s, i) - a(s, i) = mu + A_s + U_k(i) + V_{s, k(i)} + (pair terms folded
into U and V), with A the seed effect (variance sA2, a seed x scene effect included), U the
cluster effect (pairs of a cluster correlated in any way, clusters independent) and V the
seed x cluster interaction (variance sV2 summed over clusters). The estimate's variance is
    Var = sA2 / S + sU2 + sV2 / S    (sU2 = sum over clusters of Var(U_k) under the weights).
It is estimated by the method of moments from each seed's linearised cluster contributions.
For seed s with n_sc finite values in scene c (mean m_sc) and C_s scenes with any:
    T_sk = sum_{i in k, finite} x_si / (n_sc C_s)            (sum_k T_sk = seed s's macro mean)
    E_sk = sum_{i in k, finite} (x_si - m_sc) / (n_sc C_s)   (its within-scene residual)
(for a gain T = T(b) - T(a), E = E(b) - E(a); seeds where a or b has no finite value are left
out of the variance). With m_c clusters in scene c, f_c = m_c / (m_c - 1) (scenes with one
cluster add nothing), G_s = sum_k T_sk, E_k = mean_s E_sk:
    V_S  = var_s(G_s, ddof=1) / S                          nu_S  = S - 1
    V_K  = sum_c f_c sum_{k in c} E_k^2                     nu_K  = sum_c (m_c - 1)
    V_SK = sum_c f_c sum_{k in c} sum_s (E_sk - E_k)^2 / (S (S - 1))   nu_SK = (S - 1) nu_K
with E[V_S] = (sA2 + sV2) / S, E[V_K] = sU2 + sV2 / S, E[V_SK] = sV2 / S, so
    Var^ = V_SK + max(0, V_S - V_SK) + max(0, V_K - V_SK)
(the seed and cluster components truncated at 0; each kept term enters with its sign) and the
interval is est +- t_{df, (1 + level) / 2} * se, se = sqrt(Var^), with Satterthwaite's
df = Var^2 / sum_j (V_j^2 / nu_j) over the kept terms (V_S, V_K, V_SK if both components are
kept; V_S alone, V_K alone or V_SK alone otherwise). ``method`` "crossed_t". With one seed
(S = 1) only V_K is estimable: Var^ = V_K, df = nu_K (``method`` "cluster_t"), an interval for
**the one trained model** (training variance not included). No scene with two clusters
(nu_K = 0): no interval (NaN).

**p-values** come from the same t: ``p`` = 2 P(T_df > |t|), ``p_greater`` = P(T_df > t) (H1:
gain > 0), ``p_less`` = P(T_df < t), t = est / se; :func:`p_one_sided` picks the paper's side.
se = 0: p = 1 for a zero estimate, else 0 (lo = hi = est). The pooled McNemar p of earlier
versions (which treated every (seed, pair) as independent) is no longer used by ``compare``:
by simulation (fragments of 4, S = 1) the cluster t holds its level for RR as well, while
McNemar ignores the fragments and weighs pairs instead of scenes. ``mcnemar_exact`` stays
available. ``n_boot`` and ``seed`` are accepted and ignored (the model is analytic).

**Boundaries** (``metric`` given: RR, FMR binary; IR, PIR in [0, 1]; any other name, or None,
keeps the model's interval). Where the model's variance is 0 (se < 1e-9: every (seed, scene)
of the cell constant and the seeds agree; e.g. RR 0/102), its zero-width interval would claim
certainty. The cell's interval is then exact: with n the **Kish effective number of fragment
clusters** under the scene-macro weights, n = 1 / sum_k W_k^2, W_k the weight of cluster k in
a seed's scene-macro mean (the least over seeds; = N pairs for one scene and clusters None,
the number of clusters for equal fragments), the rate of pairs unlike their scene's constant
has the Clopper-Pearson upper bound u = 1 - ((1 - level) / 2)^(1 / n) (0 such pairs of n), and
    [lo, hi] = [m - m u, m + (1 - m) u]        ``method`` "clopper_pearson"
which at m = 0 is Clopper-Pearson's [0, u] of 0 / n (0/102: [0, 0.0355]) and at m = 1 its
[1 - u, 1]. It holds for any metric in [0, 1] (P(X != c) bounds how far the mean can be from
c); for IR and PIR it is applied at 0 and 1 only (every value 0, or every one 1), where IR's
t interval says 0 +- 0 as RR's does (a constant IR inside (0, 1) keeps the model's). It counts
clusters, not pairs or seeds: pairs of a fragment may fail together and seeds may
agree, so neither is counted as independent (conservative). A binary cell whose t interval
leaves [0, 1] (var > 0, a mean near 0 or 1, e.g. RR 1/102) gets the Korn-Graubard interval
(Clopper-Pearson on the model's effective n): n* = m (1 - m) / Var^ times
(t_{n_p - 1} / t_df)^2 (where that is < 1), at most n_p (the Kish effective number of pairs,
1 / sum_i w_i^2), x = m n*, [beta.ppf(a/2, x, n* - x + 1), beta.ppf(1 - a/2, x + 1, n* - x)],
``method`` "korn_graubard". A paired gain of 0 whose variance is 0 with no discordant pair
(binary: b = a on every pair both have, as when both cells sit at the same boundary or their
outcomes agree pair by pair, where a Newcombe-style interval of paired proportions is not
[0, 0] either; in [0, 1]: both cells at the same boundary, every value 0, or every one 1)
gets [-u, u] (``method`` "clopper_pearson", u on the smaller n of the two cells): |gain| is
at most the rate of pairs where b != a, whose exact bound is u; its p stays 1 (McNemar's
exact p without a discordant pair). Kept as the model gives them: an IR gain of 0 from
bitwise-equal values inside (0, 1) on every pair (the same model on these pairs, e.g. a
zero-initialised OCA, not a sampling accident), a constant non-zero difference on every pair,
an IR cell inside (0, 1) whose t interval passes 0 or 1, and a cell or gain without an
interval (NaN). These intervals have se = df = NaN (no t; ``n_eff`` is the n used), so an MDE
is read from their width.

Calibration (tests/test_stats_calibration.py: simulated seed, fragment, pair and interaction
effects, fragments of 1-4 pairs, 1-3 scenes, S = 1, 3, 5, RR and IR, seed gain SD 3 points):
coverage of the 95% interval 0.933-0.966 and p < 0.05 under the null 0.045-0.069 in every
(S, metric) cell at 2000 draws; the test asserts 93-97% and 3-7% per S. The weakest cell is
S = 3 with a dominant seed term (nu_S = 2): Satterthwaite's df is then slightly optimistic
(null rejection about 6.5-7%), as in Welch's test.
"""

from __future__ import annotations

import math
import re

import numpy as np
from scipy.stats import beta, binomtest
from scipy.stats import t as student_t

BINARY_METRICS = ("RR", "FMR")
CONTINUOUS_METRICS = ("IR", "PIR")
MINUS = "\u2212"  # the Unicode minus sign of formatted numbers
DASH = "\u2014"  # a missing (NaN) cell
_CHUNK_VALUES = 4_000_000  # gathered values per chunk of replicates
ZERO_SE = 1e-9  # a model se below this (on a [0, 1] metric) is a zero variance: exact bounds
BOUND_METHODS = ("clopper_pearson", "korn_graubard")  # intervals of the boundary rule


# --------------------------------------------------------------------------- inputs


def _as_2d(values, name: str = "values") -> np.ndarray:
    """(N,) or (S, N) -> (S, N) float64; +-inf or a bad shape is an error."""
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 1:
        v = v[None, :]
    if v.ndim != 2 or v.shape[0] < 1 or v.shape[1] < 1:
        raise ValueError(f"stats: {name} must be (N,) or (S, N) with N, S >= 1, got {v.shape}")
    if np.isinf(v).any():
        raise ValueError(f"stats: {name} holds +-inf (per-pair values are finite or NaN)")
    return v


def _scene_codes(scenes, n: int) -> tuple[np.ndarray, int]:
    """scenes (N,) labels -> (codes (N,) int64 in [0, C), C); labels compared as str."""
    labels = np.asarray([str(s) for s in np.asarray(scenes, dtype=object).reshape(-1)])
    if labels.shape[0] != n:
        raise ValueError(f"stats: {n} pairs but {labels.shape[0]} scene labels")
    uniq, codes = np.unique(labels, return_inverse=True)
    return codes.astype(np.int64), len(uniq)


def _check_level(n_boot: int, level: float) -> None:
    """n_boot (accepted for callers, unused) must be a positive integer; level in (0, 1)."""
    if int(n_boot) != n_boot or n_boot < 1:
        raise ValueError(f"stats: n_boot must be a positive integer, got {n_boot}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"stats: level must be in (0, 1), got {level}")


# --------------------------------------------------------------------------- core


def _replicates(
    values: np.ndarray,
    codes: np.ndarray,
    n_scenes: int,
    seed_idx: np.ndarray,
    pair_idx: np.ndarray,
) -> np.ndarray:
    """The scene-macro statistic of each resampled data set.

    Args:
        values: (S, N) float, NaN = missing.
        codes: (N,) int scene code of each pair, in [0, n_scenes).
        seed_idx: (B, S') int seed indices of each replicate (S' seeds drawn, usually S' = S).
        pair_idx: (B, N') int pair indices of each replicate (N' pairs drawn, usually N' = N).
    Returns:
        (B,) float: replicate b is the scene-macro mean of values[seed_idx[b]][:, pair_idx[b]]
        with scene labels codes[pair_idx[b]] (mean over its seeds of each seed's scene-macro
        mean, NaN-ignoring as in ``scene_macro``).
    """
    seed_idx = np.asarray(seed_idx, dtype=np.int64)
    pair_idx = np.asarray(pair_idx, dtype=np.int64)
    B, S, N, C = pair_idx.shape[0], seed_idx.shape[1], pair_idx.shape[1], n_scenes
    out = np.empty(B, dtype=np.float64)
    step = max(1, _CHUNK_VALUES // max(1, S * N))
    for b0 in range(0, B, step):
        si, pi = seed_idx[b0 : b0 + step], pair_idx[b0 : b0 + step]
        b = pi.shape[0]
        g = values[si[:, :, None], pi[:, None, :]]  # (b, S, N)
        fin = np.isfinite(g)
        bins = np.arange(b * S).reshape(b, S, 1) * C + codes[pi][:, None, :]  # (b, S, N)
        sums = np.bincount(bins.ravel(), np.where(fin, g, 0.0).ravel(), minlength=b * S * C)
        cnts = np.bincount(bins.ravel(), fin.ravel().astype(np.float64), minlength=b * S * C)
        sums, cnts = sums.reshape(b, S, C), cnts.reshape(b, S, C)
        has = cnts > 0
        scene_mean = np.where(has, sums / np.where(has, cnts, 1.0), 0.0)  # (b, S, C)
        n_sc = has.sum(-1)  # (b, S)
        seed_mean = scene_mean.sum(-1) / np.where(n_sc > 0, n_sc, 1)
        seed_ok = n_sc > 0
        n_ok = seed_ok.sum(-1)  # (b,)
        tot = np.where(seed_ok, seed_mean, 0.0).sum(-1)
        out[b0 : b0 + b] = np.where(n_ok > 0, tot / np.where(n_ok > 0, n_ok, 1), np.nan)
    return out


def _identity(S: int, N: int) -> tuple[np.ndarray, np.ndarray]:
    return np.arange(S)[None, :], np.arange(N)[None, :]


# --------------------------------------------------------------------------- fragments

# our pair index (data/pairs.py): "<sequence>_<image frame>_<fragment's first frame>", sequence
# with "/" -> "-" (it may hold "_"), frame ids digits with an optional ".digits" (TUM stamps)
_OWN_ID = re.compile(r"^(?P<seq>.+)_(?P<image>\d+(?:\.\d+)?)_(?P<first>\d+(?:\.\d+)?)$")
# 2D3D-MATR metadata (data/matr_pkl.py): "<scene>_<image stem>_<cloud stem>", "/" -> "-"
_MATR_CLOUD = re.compile(r"_(?P<cloud>cloud.*)$", re.IGNORECASE)


def fragment_of(pair_id) -> str:
    """The fragment (the point cloud) a pair's id names: a cluster label, unique within a scene.

    Args:
        pair_id: a pair id as the readers form it (converted with ``str``).
    Returns:
        - our pair index (``data/pairs.py``, every reader: 7-Scenes, TUM, ScanNet, RGB-D v2,
          synthetic), ``"<sequence>_<image frame>_<first frame>"`` with numeric frame ids:
          ``"<sequence>_<first frame>"``, the fragment's cloud file stem;
        - 2D3D-MATR's metadata (``data/matr_pkl.py``), ``"<scene>_<image stem>_<cloud stem>"``
          with a cloud stem that starts with "cloud": that cloud stem (from its first "_cloud";
          unique within the scene, which is all a cluster label needs);
        - anything else: the pair id itself (the pair is its own cluster).
    """
    pid = str(pair_id)
    m = _OWN_ID.match(pid)
    if m:
        return f"{m['seq']}_{m['first']}"
    m = _MATR_CLOUD.search(pid)
    if m and m.start() > 0:
        return m["cloud"]
    return pid


def fragments_of(pair_ids) -> np.ndarray:
    """(N,) str: :func:`fragment_of` of each pair id."""
    return np.asarray([fragment_of(p) for p in pair_ids], dtype=object).astype(str)


# --------------------------------------------------------------------------- model


def _cluster_codes(clusters, codes: np.ndarray, n_scenes: int) -> tuple[np.ndarray, np.ndarray]:
    """Cluster codes nested in scenes.

    Args:
        clusters: (N,) labels (compared as str within a scene) or None (each pair its own).
        codes: (N,) int scene code of each pair, in [0, n_scenes).
    Returns:
        k: (N,) int cluster code of each pair, in [0, K); kscene: (K,) int scene of each cluster.
    """
    n = len(codes)
    if clusters is None:
        k = np.arange(n, dtype=np.int64)
    else:
        labels = [str(x) for x in np.asarray(clusters, dtype=object).reshape(-1)]
        if len(labels) != n:
            raise ValueError(f"stats: {n} pairs but {len(labels)} cluster labels")
        keys = [f"{c}\x1f{lab}" for c, lab in zip(codes.tolist(), labels)]
        _, k = np.unique(np.asarray(keys), return_inverse=True)
        k = k.astype(np.int64).reshape(-1)
    kscene = np.zeros(int(k.max()) + 1, dtype=np.int64)
    kscene[k] = codes
    return k, kscene


def _pair_weights(values: np.ndarray, codes: np.ndarray, n_scenes: int):
    """Each finite value's weight in its seed's scene-macro mean.

    Args:
        values: (S, N) float, NaN = missing. codes: (N,) scene codes in [0, n_scenes).
    Returns:
        w: (S, N) weights (0 where NaN; a seed's sum to 1); x: (S, N) values with NaN -> 0;
        m_sc: (S, C) scene means (0 where none); ok: (S,) bool, seeds with a finite value.
    """
    S = values.shape[0]
    fin = np.isfinite(values)
    x = np.where(fin, values, 0.0)
    rows = np.repeat(np.arange(S), values.shape[1])
    sc = np.tile(codes, S)
    n_sc = np.bincount(rows * n_scenes + sc, fin.ravel(), S * n_scenes).reshape(S, n_scenes)
    s_sc = np.bincount(rows * n_scenes + sc, x.ravel(), S * n_scenes).reshape(S, n_scenes)
    has = n_sc > 0
    m_sc = np.where(has, s_sc / np.where(has, n_sc, 1.0), 0.0)
    C_s = has.sum(1)
    ok = C_s > 0
    denom = np.where(has, n_sc, 1.0) * np.where(ok, C_s, 1)[:, None]  # (S, C)
    return fin / denom[:, codes], x, m_sc, ok


def _contributions(values: np.ndarray, codes: np.ndarray, n_scenes: int, k: np.ndarray, K: int):
    """Each seed's linearised cluster contributions to its scene-macro mean (module docstring).

    Args:
        values: (S, N) float, NaN = missing. codes: (N,) scene codes in [0, n_scenes).
        k: (N,) cluster codes in [0, K).
    Returns:
        T: (S, K) float, sum over k of T[s] = seed s's scene-macro mean (0 where it has none);
        E: (S, K) float, the within-scene residuals; ok: (S,) bool, seeds with a finite value.
    """
    S = values.shape[0]
    w, x, m_sc, ok = _pair_weights(values, codes, n_scenes)
    rows = np.repeat(np.arange(S), values.shape[1])
    kk = np.tile(k, S) + rows * K
    T = np.bincount(kk, (w * x).ravel(), S * K).reshape(S, K)
    E = np.bincount(kk, (w * (x - m_sc[:, codes])).ravel(), S * K).reshape(S, K)
    return T, E, ok


def _components(T: np.ndarray, E: np.ndarray, kscene: np.ndarray, n_scenes: int) -> dict:
    """The method-of-moments terms of the module docstring.

    Args:
        T, E: (S, K) contributions and residuals of the S seeds used. kscene: (K,) scenes.
    Returns:
        {"V_S", "V_K", "V_SK" (NaN where not estimable: V_S, V_SK with S = 1; all with
        nu_K = 0), "nu_S", "nu_K", "nu_SK"}.
    """
    S = T.shape[0]
    m_c = np.bincount(kscene, minlength=n_scenes).astype(np.float64)
    f_c = np.where(m_c > 1, m_c / np.where(m_c > 1, m_c - 1, 1.0), 0.0)[kscene]  # (K,)
    nu_K = float(np.maximum(m_c - 1, 0).sum())
    E_k = E.mean(0)
    out = {"V_S": math.nan, "V_K": math.nan, "V_SK": math.nan}
    out.update(nu_S=float(S - 1), nu_K=nu_K, nu_SK=float((S - 1) * nu_K))
    if nu_K > 0:
        out["V_K"] = float(np.sum(f_c * E_k**2))
    if S > 1:
        out["V_S"] = float(np.var(T.sum(1), ddof=1) / S)
        if nu_K > 0:
            out["V_SK"] = float(np.sum(f_c[None, :] * (E - E_k) ** 2) / (S * (S - 1)))
    return out


def _combine(comp: dict, S: int) -> tuple[float, float]:
    """(Var^, Satterthwaite df) from ``_components`` (module docstring); NaN when not estimable."""
    V_S, V_K, V_SK = comp["V_S"], comp["V_K"], comp["V_SK"]
    if S == 1 or math.isnan(V_K):
        terms = [] if math.isnan(V_K) or S > 1 else [(V_K, comp["nu_K"])]
    else:
        seed, cluster = V_S > V_SK, V_K > V_SK
        if seed and cluster:
            terms = [(V_S, comp["nu_S"]), (V_K, comp["nu_K"]), (-V_SK, comp["nu_SK"])]
        elif seed:
            terms = [(V_S, comp["nu_S"])]
        elif cluster:
            terms = [(V_K, comp["nu_K"])]
        else:
            terms = [(V_SK, comp["nu_SK"])]
    if not terms:
        return math.nan, math.nan
    var = max(0.0, sum(v for v, _ in terms))
    den = sum(v * v / nu for v, nu in terms)
    return var, (var * var / den if den > 0 else math.nan)


def _t_summary(est: float, var: float, df: float, level: float) -> dict:
    """{"lo", "hi", "se", "df", "p", "p_greater", "p_less"} of est with variance var on df."""
    nan = {k: math.nan for k in ("lo", "hi", "se", "df", "p", "p_greater", "p_less")}
    if math.isnan(est) or math.isnan(var):
        return nan
    se = math.sqrt(var)
    if se == 0.0:
        return {
            **nan,
            "lo": est,
            "hi": est,
            "se": 0.0,
            "p": 1.0 if est == 0.0 else 0.0,
            "p_greater": 0.0 if est > 0.0 else 1.0,
            "p_less": 0.0 if est < 0.0 else 1.0,
        }
    if math.isnan(df):
        return {**nan, "se": se}
    q = float(student_t.ppf(0.5 + level / 2.0, df))
    t = est / se
    return {
        "lo": est - q * se,
        "hi": est + q * se,
        "se": se,
        "df": float(df),
        "p": float(min(1.0, 2.0 * student_t.sf(abs(t), df))),
        "p_greater": float(student_t.sf(t, df)),
        "p_less": float(student_t.cdf(t, df)),
    }


def _model(b: np.ndarray, a: np.ndarray | None, scenes, clusters, level: float) -> dict:
    """The crossed seed x cluster model of scene_macro(b) (a None) or of the gain b - a.

    Args:
        b, a: (S, N) float (same shape), NaN = missing. scenes, clusters: (N,) labels.
    Returns:
        {"est": the scene-macro mean / gain, the ``_t_summary`` keys, "method", "seeds" (seeds
        used), "clusters" (K), and the ``_components`` terms}.
    """
    codes, C = _scene_codes(scenes, b.shape[1])
    k, kscene = _cluster_codes(clusters, codes, C)
    K = len(kscene)
    T, E, ok = _contributions(b, codes, C, k, K)
    est = float(_replicates(b, codes, C, *_identity(*b.shape))[0])
    if a is not None:
        Ta, Ea, ok_a = _contributions(a, codes, C, k, K)
        T, E, ok = T - Ta, E - Ea, ok & ok_a
        est -= float(_replicates(a, codes, C, *_identity(*a.shape))[0])
    S = int(ok.sum())
    comp = _components(T[ok], E[ok], kscene, C) if S else {}
    var, df = _combine(comp, S) if S else (math.nan, math.nan)
    out = {"est": est, **_t_summary(est, var, df, level)}
    out.update(method="cluster_t" if S <= 1 else "crossed_t", seeds=S, clusters=K, **comp)
    return out


# --------------------------------------------------------------------------- boundaries


def clopper_pearson(x: float, n: float, level: float = 0.95) -> tuple[float, float]:
    """The exact (Clopper-Pearson) interval of a binomial proportion x / n.

    Args:
        x: successes, 0 <= x <= n; n: trials, > 0 (both may be real: Korn-Graubard's
            effective counts). level: the interval's coverage, in (0, 1).
    Returns:
        (lo, hi): lo the (1 - level) / 2 quantile of Beta(x, n - x + 1) (0 at x = 0), hi the
        (1 + level) / 2 quantile of Beta(x + 1, n - x) (1 at x = n). 0/102 at 95%:
        (0, 0.0355); 102/102: (0.9645, 1).
    Raises:
        ValueError: n <= 0, x outside [0, n], or level outside (0, 1).
    """
    x, n = float(x), float(n)
    if not n > 0 or not 0.0 <= x <= n:
        raise ValueError(f"stats: clopper_pearson needs 0 <= x <= n and n > 0, got {x}/{n}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"stats: level must be in (0, 1), got {level}")
    a = 1.0 - level
    lo = 0.0 if x == 0.0 else float(beta.ppf(a / 2.0, x, n - x + 1.0))
    hi = 1.0 if x == n else float(beta.ppf(1.0 - a / 2.0, x + 1.0, n - x))
    return lo, hi


def metric_kind(metric: str | None) -> str | None:
    """How the boundary rule (module docstring) treats a metric: "binary" (RR, FMR: 0/1 per
    pair), "unit" (IR, PIR: in [0, 1]), None (None or any other name, a cost: no rule)."""
    if metric in BINARY_METRICS:
        return "binary"
    if metric in CONTINUOUS_METRICS:
        return "unit"
    return None


def _kish(values: np.ndarray, scenes, clusters) -> tuple[float, float]:
    """(n_clusters, n_pairs): the Kish effective numbers of fragment clusters, 1 / sum_k W_k^2,
    and of pairs, 1 / sum_i w_i^2, under a seed's scene-macro weights, the least over the seeds
    with a finite value (NaN without any). values: (S, N)."""
    codes, C = _scene_codes(scenes, values.shape[1])
    k, kscene = _cluster_codes(clusters, codes, C)
    K = len(kscene)
    w, _, _, ok = _pair_weights(values, codes, C)
    if not ok.any():
        return math.nan, math.nan
    S, N = values.shape
    kk = np.tile(k, S) + np.repeat(np.arange(S), N) * K
    W = np.bincount(kk, w.ravel(), S * K).reshape(S, K)
    n_k = 1.0 / np.sum(W[ok] ** 2, axis=1)
    n_p = 1.0 / np.sum(w[ok] ** 2, axis=1)
    return float(n_k.min()), float(n_p.min())


def _deviation_bound(n: float, level: float) -> float:
    """u = 1 - ((1 - level) / 2)^(1 / n): Clopper-Pearson's upper bound on a rate seen 0 times
    in n (NaN for n NaN)."""
    return 1.0 - ((1.0 - level) / 2.0) ** (1.0 / n) if n > 0 else math.nan


def _zero_se(r: dict) -> bool:
    return not math.isnan(r["est"]) and not math.isnan(r["se"]) and r["se"] < ZERO_SE


def _cell_bound(v: np.ndarray, r: dict, scenes, clusters, metric, level: float) -> dict:
    """What the boundary rule (module docstring) puts in place of the model's interval of a
    cell: {"lo", "hi", "se", "df", "method", "n_eff"}; {} where the model's stays."""
    kind = metric_kind(metric)
    if kind is None or math.isnan(r["est"]) or math.isnan(r["se"]):
        return {}
    m, nan = r["est"], math.nan
    fin = v[np.isfinite(v)]
    at_end = bool(np.all(fin == 0.0) or np.all(fin == 1.0))
    if _zero_se(r) and (kind == "binary" or at_end):
        n = _kish(v, scenes, clusters)[0]
        u = _deviation_bound(n, level)
        lo, hi = max(0.0, m - m * u), min(1.0, m + (1.0 - m) * u)
        return {"lo": lo, "hi": hi, "se": nan, "df": nan, "method": BOUND_METHODS[0], "n_eff": n}
    if kind != "binary" or not 0.0 < m < 1.0 or math.isnan(r["df"]):
        return {}
    if not (r["lo"] < 0.0 or r["hi"] > 1.0):
        return {}
    n_p = _kish(v, scenes, clusters)[1]
    n = m * (1.0 - m) / r["se"] ** 2
    if n_p > 1.0:  # Korn-Graubard's df correction, only where it shrinks n
        q = 0.5 + level / 2.0
        n *= min(1.0, (float(student_t.ppf(q, n_p - 1.0)) / float(student_t.ppf(q, r["df"]))) ** 2)
    n = min(n, n_p)
    lo, hi = clopper_pearson(m * n, n, level)
    return {"lo": lo, "hi": hi, "se": nan, "df": nan, "method": BOUND_METHODS[1], "n_eff": n}


def _gain_bound(a: np.ndarray, b: np.ndarray, r: dict, scenes, clusters, metric, level) -> dict:
    """What the boundary rule puts in place of the model's interval of a gain b - a: [-u, u]
    where the model's variance is 0, the gain 0 and, for a binary metric, b = a wherever both
    are finite, for one in [0, 1] every finite value of both 0 (or every one 1); {} else."""
    kind = metric_kind(metric)
    if kind is None or not _zero_se(r) or r["est"] != 0.0:
        return {}
    both = np.isfinite(a) & np.isfinite(b)
    if not both.any() or not np.array_equal(a[both], b[both]):
        return {}
    ends = np.concatenate([a[np.isfinite(a)], b[np.isfinite(b)]])
    if kind == "unit" and not (np.all(ends == 0.0) or np.all(ends == 1.0)):
        return {}
    n = min(_kish(a, scenes, clusters)[0], _kish(b, scenes, clusters)[0])
    u = min(1.0, _deviation_bound(n, level))
    nan = math.nan
    return {"lo": -u, "hi": u, "se": nan, "df": nan, "method": BOUND_METHODS[0], "n_eff": n}


def p_one_sided(result: dict, direction: float) -> float:
    """The one-sided p of a ``compare`` / ``paired_bootstrap`` result in a direction.

    Args:
        result: a dict with "p_greater" and "p_less" (and "p"). direction: the sign of the
            alternative (the paper's gain): > 0 -> H1 gain > 0, < 0 -> H1 gain < 0; 0 or NaN ->
            the two-sided "p".
    Returns:
        float in [0, 1] (NaN where the result has none).
    """
    if direction is None or math.isnan(float(direction)) or float(direction) == 0.0:
        return float(result.get("p", math.nan))
    return float(result["p_greater" if float(direction) > 0 else "p_less"])


# --------------------------------------------------------------------------- API


def scene_macro(values, scenes) -> float:
    """Scene-macro mean of a cell.

    Args:
        values: (N,) or (S, N) per-pair values, NaN = missing.
        scenes: (N,) scene labels.
    Returns:
        float: the mean over scenes of the per-scene mean over pairs (NaN-ignoring, as
        ``metrics.aggregate``); with (S, N) the mean over seeds of each seed's scene-macro
        mean. NaN when nothing is finite.
    """
    v = _as_2d(values)
    codes, C = _scene_codes(scenes, v.shape[1])
    return float(_replicates(v, codes, C, *_identity(*v.shape))[0])


def seed_macros(values, scenes) -> np.ndarray:
    """(S,) each seed's scene-macro mean of values (N,) or (S, N) (NaN for an all-NaN seed)."""
    v = _as_2d(values)
    codes, C = _scene_codes(scenes, v.shape[1])
    seed_idx = np.arange(v.shape[0])[:, None]  # one replicate per seed
    pair_idx = np.broadcast_to(np.arange(v.shape[1]), (v.shape[0], v.shape[1]))
    return _replicates(v, codes, C, seed_idx, pair_idx)


def bootstrap_ci(
    values,
    scenes,
    n_boot: int = 2000,
    level: float = 0.95,
    seed: int = 0,
    clusters=None,
    metric: str | None = None,
) -> dict:
    """Interval of a cell's scene-macro mean from the crossed seed x cluster model.

    (The name is kept for callers; the interval is no longer a bootstrap: module docstring.)

    Args:
        values: (N,) or (S, N) per-pair values (S seeds evaluating the same N pairs), NaN =
            missing. scenes: (N,) scene labels. clusters: (N,) fragment labels (None = each
            pair its own cluster). level: the interval's coverage. n_boot, seed: ignored.
        metric: the metric's name, for the boundary rule (module docstring): "RR" / "FMR"
            (binary) or "IR" / "PIR" (in [0, 1]); None or another name: the model's interval.
    Returns:
        {"mean": scene_macro(values), "lo", "hi": mean -+ t_{df} * se, "se", "df",
         "method": "cluster_t" (one seed) | "crossed_t", "seeds": seeds with a finite value,
         "clusters": K}; under the boundary rule lo / hi its exact bounds, "method"
        "clopper_pearson" | "korn_graubard", se = df = NaN and "n_eff", the n they rest on.
        NaN lo / hi / se / df where not estimable (nothing finite, no scene with two clusters).
    """
    _check_level(n_boot, level)
    v = _as_2d(values)
    r = _model(v, None, scenes, clusters, level)
    bound = _cell_bound(v, r, scenes, clusters, metric, level)
    keys = ("lo", "hi", "se", "df", "method", "seeds", "clusters")
    return {"mean": r["est"], **{k: r[k] for k in keys}, **bound}


def paired_bootstrap(
    a,
    b,
    scenes,
    n_boot: int = 2000,
    level: float = 0.95,
    seed: int = 0,
    clusters=None,
    metric: str | None = None,
) -> dict:
    """Gain of variant b over variant a on the same pairs (and seeds), crossed model.

    (The name is kept for callers; nothing is resampled any more: module docstring.)

    Args:
        a, b: (N,) or (S, N) per-pair values of the two variants, same shape; a[s] and b[s]
            come from the same seed s, column i from the same pair. NaN = missing.
        scenes: (N,) scene labels. clusters: (N,) fragment labels (None = each pair its own
            cluster). level: the interval's coverage. n_boot, seed: ignored.
        metric: the metric's name, for the boundary rule (module docstring; None: none).
    Returns:
        {"gain": scene_macro(b) - scene_macro(a), "lo", "hi": gain -+ t_{df} * se, "se", "df",
         "p": two-sided t p for gain = 0, "p_greater" / "p_less": one-sided (H1 gain > 0 /
         < 0), "method", "seeds", "clusters"} (module docstring); NaN where not estimable.
        Under the boundary rule (a gain of 0 with no discordant value) lo / hi = -+u,
        "method" "clopper_pearson", se = df = NaN and "n_eff", u's n; the p's unchanged (1).
    """
    _check_level(n_boot, level)
    va, vb = _as_2d(a, "a"), _as_2d(b, "b")
    if va.shape != vb.shape:
        raise ValueError(f"stats: paired variants differ in shape, {va.shape} vs {vb.shape}")
    r = _model(vb, va, scenes, clusters, level)
    bound = _gain_bound(va, vb, r, scenes, clusters, metric, level)
    keys = ("lo", "hi", "p", "p_greater", "p_less", "se", "df", "method", "seeds", "clusters")
    return {"gain": r["est"], **{k: r[k] for k in keys}, **bound}


def compare_ratio(
    a, b, scenes, level: float = 0.95, clusters=None, bound: float | None = None
) -> dict:
    """Ratio of a cost (a time) of variant b to variant a on the same pairs (and seeds).

    The gain model of :func:`paired_bootstrap` on log values: the ratio is exp of the
    scene-macro mean of log(b) - log(a) (a geometric-mean ratio: one slow pair cannot dominate
    it), its interval exp of that gain's t interval.

    Args:
        a, b: (N,) or (S, N) positive per-pair costs (NaN = missing), as for paired_bootstrap.
        scenes, clusters: (N,) labels. level: the interval's coverage.
        bound: a claimed upper bound on the ratio (> 0), or None.
    Returns:
        {"ratio", "lo", "hi", "se" (of the log ratio), "df", "p" (two-sided, ratio = 1),
         "method", "seeds", "clusters"} and, with ``bound``, "p_below": the one-sided t p of
         H1 ratio < bound against H0 ratio >= bound.
    Raises:
        ValueError: a cost <= 0, or a bound <= 0.
    """
    va, vb = _as_2d(a, "a"), _as_2d(b, "b")
    if (va[np.isfinite(va)] <= 0).any() or (vb[np.isfinite(vb)] <= 0).any():
        raise ValueError("stats: compare_ratio needs positive costs")
    g = paired_bootstrap(np.log(va), np.log(vb), scenes, level=level, clusters=clusters)
    out = {
        "ratio": math.exp(g["gain"]) if not math.isnan(g["gain"]) else math.nan,
        "lo": math.exp(g["lo"]) if not math.isnan(g["lo"]) else math.nan,
        "hi": math.exp(g["hi"]) if not math.isnan(g["hi"]) else math.nan,
        **{k: g[k] for k in ("se", "df", "p", "method", "seeds", "clusters")},
    }
    if bound is not None:
        if not bound > 0:
            raise ValueError(f"stats: compare_ratio: bound must be > 0, got {bound}")
        se, df, est = g["se"], g["df"], g["gain"]
        if math.isnan(est) or math.isnan(se):
            out["p_below"] = math.nan
        elif se == 0.0:
            out["p_below"] = 0.0 if est < math.log(bound) else 1.0
        elif math.isnan(df):
            out["p_below"] = math.nan
        else:
            out["p_below"] = float(student_t.cdf((est - math.log(bound)) / se, df))
    return out


def variance_components(a, b, scenes, clusters=None) -> dict:
    """The variance components of a paired gain, from the moment terms ``paired_bootstrap``
    (and so ``compare`` and the tables) uses.

    Args:
        a, b: (N,) or (S, N) per-pair values of the two variants, same shape (as
            ``paired_bootstrap``). scenes: (N,) scene labels. clusters: (N,) fragment labels
            (None = each pair its own cluster).
    Returns:
        {"gain", "se", "df", "method": as ``paired_bootstrap`` gives them;
         "seeds": S (seeds used), "clusters": K, "pairs": N, "nu_K": the cluster term's df;
         "seed": sA2 = S max(0, V_S - V_SK), the variance of one seed's gain (training);
         "cluster": sU2 = max(0, V_K - V_SK), the fragment clusters' variance of the estimate
            at these K clusters;
         "seed_x_cluster": sV2 = S V_SK, the seed x cluster (and residual) variance of one
            seed's gain at these K clusters;
         "V_S", "V_K", "V_SK": the raw moment terms (module docstring)}.
        So se**2 = seed / S + cluster + seed_x_cluster / S exactly (the truncations of
        ``_combine``). One seed: "seed" and "seed_x_cluster" are NaN (not estimable) and
        "cluster" = V_K holds the interaction too (the one trained model's variance). No
        scene with two clusters, or no seed with data: the three components are NaN.
    """
    va, vb = _as_2d(a, "a"), _as_2d(b, "b")
    if va.shape != vb.shape:
        raise ValueError(f"stats: paired variants differ in shape, {va.shape} vs {vb.shape}")
    r = _model(vb, va, scenes, clusters, 0.95)
    S, nan = int(r["seeds"]), math.nan
    V_S, V_K, V_SK = (r.get(k, nan) for k in ("V_S", "V_K", "V_SK"))
    seed = cluster = inter = nan
    if S == 1 and not math.isnan(V_K):
        cluster = V_K
    elif S > 1 and not math.isnan(V_K):
        seed, cluster, inter = S * max(0.0, V_S - V_SK), max(0.0, V_K - V_SK), S * V_SK
    return {
        "gain": r["est"],
        "se": r["se"],
        "df": r["df"],
        "method": r["method"],
        "seeds": S,
        "clusters": int(r["clusters"]),
        "pairs": int(vb.shape[1]),
        "nu_K": float(r.get("nu_K", nan)),
        "seed": seed,
        "cluster": cluster,
        "seed_x_cluster": inter,
        "V_S": V_S,
        "V_K": V_K,
        "V_SK": V_SK,
    }


def _binary(x, name: str) -> np.ndarray:
    v = np.asarray(x)
    if v.dtype == bool:
        return v
    v = v.astype(np.float64)
    if np.isnan(v).any():
        raise ValueError(f"stats: mcnemar_exact: {name} holds NaN (outcomes must be 0/1)")
    if not np.isin(v, (0.0, 1.0)).all():
        raise ValueError(f"stats: mcnemar_exact: {name} holds values other than 0/1")
    return v == 1.0


def mcnemar_exact(a, b) -> dict:
    """Exact two-sided McNemar test on paired binary outcomes.

    Args:
        a, b: bool (or 0/1) arrays of the same shape, (N,) or (S, N); with seeds the (seed, pair)
            outcomes are pooled (treated as independent, which they are not: not used by
            ``compare``, see the module docstring). NaN is an error.
    Returns:
        {"b01": #(a = 0, b = 1), "b10": #(a = 1, b = 0),
         "p": scipy.stats.binomtest(b10, b01 + b10, 0.5) two-sided p; 1.0 without discordant
            pairs}.
    """
    va, vb = _binary(a, "a"), _binary(b, "b")
    if va.shape != vb.shape:
        raise ValueError(f"stats: mcnemar_exact: shapes differ, {va.shape} vs {vb.shape}")
    b01 = int(np.count_nonzero(~va & vb))
    b10 = int(np.count_nonzero(va & ~vb))
    n = b01 + b10
    p = 1.0 if n == 0 else float(binomtest(b10, n, 0.5, alternative="two-sided").pvalue)
    return {"b01": b01, "b10": b10, "p": min(1.0, p)}


def compare(
    a,
    b,
    scenes,
    metric: str,
    n_boot: int = 2000,
    level: float = 0.95,
    seed: int = 0,
    clusters=None,
) -> dict:
    """Gain of variant b over variant a on one metric, with its interval and test.

    Args:
        a, b: (N,) or (S, N) per-pair values of the two variants on the same pairs (and seeds).
        scenes: (N,) scene labels. metric: "RR" | "FMR" (binary) or "IR" | "PIR" (continuous).
        clusters: (N,) fragment labels (None = each pair its own cluster). level: coverage.
            n_boot, seed: ignored (kept for callers).
    Returns:
        ``paired_bootstrap``'s dict (gain, lo, hi, p, p_greater, p_less, se, df, method, seeds,
        clusters; n_eff under the boundary rule) with the boundary rule for ``metric``, and
        "test": the name of the interval's method, = "method" ("cluster_t" | "crossed_t";
        "clopper_pearson" for a gain of 0 with no discordant value) for every metric (the
        pooled McNemar p is gone: module docstring). NaN values are left out as the
        scene-macro mean leaves them out.
    """
    if metric not in BINARY_METRICS + CONTINUOUS_METRICS:
        raise ValueError(
            f"stats: compare: unknown metric {metric!r} "
            f"(one of {', '.join(BINARY_METRICS + CONTINUOUS_METRICS)})"
        )
    out = paired_bootstrap(
        a, b, scenes, n_boot=n_boot, level=level, seed=seed, clusters=clusters, metric=metric
    )
    out["test"] = out["method"]
    return out


def is_missing(x) -> bool:
    """None or NaN (a cell or bound without a value)."""
    return x is None or (isinstance(x, float | int | np.floating | np.integer) and math.isnan(x))


def verdict(lo: float, hi: float, paper_gain: float | None) -> str | None:
    """Does our gain interval [lo, hi] agree with the paper's gain?

    Returns None when paper_gain is None or NaN; else "reproduced" when the interval excludes 0
    on the paper's side (paper_gain > 0 and lo > 0, or paper_gain < 0 and hi < 0),
    "contradicted" when it excludes 0 on the other side (with paper_gain == 0: whenever it
    excludes 0), "inconclusive" when it contains 0 (an endpoint at 0 counts as containing it)
    or is NaN (no finite data).
    """
    if is_missing(paper_gain):
        return None
    if is_missing(lo) or is_missing(hi):
        return "inconclusive"
    if lo > hi:
        raise ValueError(f"stats: verdict: interval [{lo}, {hi}] has lo > hi")
    if lo <= 0.0 <= hi:
        return "inconclusive"
    positive = lo > 0.0
    if paper_gain > 0:
        return "reproduced" if positive else "contradicted"
    if paper_gain < 0:
        return "contradicted" if positive else "reproduced"
    return "contradicted"


def format_number(x: float, digits: int = 3, plus: bool = False) -> str:
    """x with ``digits`` decimals, U+2212 for negatives, "+" for positives when ``plus``; a value
    that rounds to zero prints without a minus ("+0.000" / "0.000", never "−0.000")."""
    s = f"{abs(x):.{digits}f}"
    if float(s) == 0.0:
        return ("+" if plus else "") + s
    if x < 0:
        return MINUS + s
    return ("+" if plus else "") + s


def format_cell(mean: float, lo: float, hi: float, digits: int = 3) -> str:
    """A cell "0.553 ± 0.041": the mean ± the larger half of the interval,
    max(mean - lo, hi - mean) (a percentile interval is asymmetric; the larger half never
    understates it). NaN mean -> "—"; NaN lo or hi -> the mean alone."""
    if is_missing(mean):
        return DASH
    if is_missing(lo) or is_missing(hi):
        return format_number(mean, digits, plus=False)
    half = max(0.0, mean - lo, hi - mean)
    return f"{format_number(mean, digits, plus=False)} ± {half:.{digits}f}"


def format_gain(
    gain: float, lo: float, hi: float, p: float, digits: int = 3, alpha: float = 0.05
) -> str:
    """A gain "+0.034 [−0.012, +0.080]": signed gain and interval (U+2212 for negatives, "+" for
    positives), then " *" when p < alpha. NaN gain -> "—"; NaN lo or hi -> no bracket; NaN p ->
    no star."""
    if is_missing(gain):
        return DASH
    s = format_number(gain, digits, plus=True)
    if not (is_missing(lo) or is_missing(hi)):
        s += f" [{format_number(lo, digits, plus=True)}, {format_number(hi, digits, plus=True)}]"
    if not is_missing(p) and p < alpha:
        s += " *"
    return s


def seed_spread(values, scenes) -> dict:
    """Spread of a cell over training seeds.

    Args:
        values: (S, N) per-pair values of S seeds on the same pairs ((N,) = one seed).
        scenes: (N,) scene labels.
    Returns:
        {"min", "max", "sd"} of the per-seed scene-macro means (seeds without a finite value
        left out): sample sd (ddof = 1), NaN with fewer than two seeds; all NaN without any.
    """
    m = seed_macros(values, scenes)
    m = m[np.isfinite(m)]
    if len(m) == 0:
        return {"min": math.nan, "max": math.nan, "sd": math.nan}
    sd = float(np.std(m, ddof=1)) if len(m) > 1 else math.nan
    return {"min": float(m.min()), "max": float(m.max()), "sd": sd}
