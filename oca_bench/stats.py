"""Statistics behind the tables that decide: scene-macro means, bootstrap intervals, paired tests.

A table cell is one (baseline, variant, target) evaluated on N test pairs grouped in scenes,
possibly for S training seeds that all evaluate the same N pairs. Per-pair values come in as
``values`` (N,) or (S, N) float arrays (IR in [0, 1]; FMR, RR in {0, 1}) with ``scenes`` (N,)
labels (compared as ``str``, as ``metrics.aggregate`` does).

The cell's metric is the **scene-macro mean** (``scene_macro``), NaN-ignoring exactly as
``metrics.aggregate`` does for IR / FMR / RR: a pair whose value is NaN is left out of its scene's
mean, a scene without any finite value is left out of the macro mean (NaN when no scene is left).
With seeds: the mean over seeds of each seed's scene-macro mean (a seed without any finite value
is left out; NaN when none is left). +-inf is an error (never a valid per-pair value).

Intervals are percentile bootstraps, stratified by scene: each replicate resamples, within every
scene, as many pairs as the scene has, with replacement; with S > 1 seeds it also resamples S
seeds with replacement, and the one pair resample applies to every resampled seed (a two-level
bootstrap over seeds and pairs). Replicates whose statistic is NaN (every resampled value of every
scene NaN) are left out of the percentiles. ``paired_bootstrap`` resamples the same (seed, pair)
indices for both variants. Everything is vectorised over replicates (in chunks of a few million
gathered values) and deterministic for a given ``seed`` (``np.random.default_rng(seed)``; all
indices are drawn up front, so the result does not depend on the chunking).

Bootstrap p-value (``paired_bootstrap``): the percentile-inversion p with the +1 correction,
    p = min(1, 2 * min((#{g* <= 0} + 1) / (B + 1), (#{g* >= 0} + 1) / (B + 1)))
over the B finite replicate gains g*. It is the two-sided p of the percentile interval: p < 1 -
level about when the interval excludes 0 (ties at 0 count on both sides, which is conservative
for the discrete gains of binary metrics). Its smallest value is 2 / (B + 1) (~0.001 at B = 2000).

Binary metrics (RR, FMR) take their p from the exact McNemar test (``mcnemar_exact``) on the
paired per-pair outcomes; with seeds the (seed, pair) outcomes are pooled, which treats them as
independent: an approximation (the same pair under two seeds is correlated, so the pooled p is
somewhat optimistic), and McNemar weighs pairs equally while the gain weighs scenes equally.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import binomtest

BINARY_METRICS = ("RR", "FMR")
CONTINUOUS_METRICS = ("IR", "PIR")
MINUS = "\u2212"  # the Unicode minus sign of formatted numbers
DASH = "\u2014"  # a missing (NaN) cell
_CHUNK_VALUES = 4_000_000  # gathered values per chunk of replicates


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


def _check_boot(n_boot: int, level: float) -> None:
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


def _resample_indices(
    codes: np.ndarray, n_scenes: int, n_seeds: int, n_boot: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Stratified two-level resample indices.

    Args:
        codes: (N,) int scene code of each pair, in [0, n_scenes).
        n_seeds: S. rng: the generator (seed indices are drawn first, then the pairs scene by
            scene in code order).
    Returns:
        seed_idx: (B, S) int, seeds drawn with replacement (all 0 when S = 1, nothing drawn).
        pair_idx: (B, N) int, the columns grouped by scene in code order; the columns of scene c
            are n_c pairs of scene c drawn with replacement (so every replicate keeps each
            scene's pair count).
    """
    if n_seeds > 1:
        seed_idx = rng.integers(0, n_seeds, size=(n_boot, n_seeds))
    else:
        seed_idx = np.zeros((n_boot, 1), dtype=np.int64)
    pair_idx = np.empty((n_boot, len(codes)), dtype=np.int64)
    col = 0
    for c in range(n_scenes):
        members = np.flatnonzero(codes == c)
        k = len(members)
        pair_idx[:, col : col + k] = members[rng.integers(0, k, size=(n_boot, k))]
        col += k
    return seed_idx, pair_idx


def _identity(S: int, N: int) -> tuple[np.ndarray, np.ndarray]:
    return np.arange(S)[None, :], np.arange(N)[None, :]


def _interval(reps: np.ndarray, level: float) -> tuple[float, float]:
    reps = reps[np.isfinite(reps)]
    if len(reps) == 0:
        return math.nan, math.nan
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(reps, [a, 1.0 - a])
    return float(lo), float(hi)


def _p_percentile(gains: np.ndarray) -> float:
    """Two-sided percentile-inversion p with the +1 correction (module docstring)."""
    gains = gains[np.isfinite(gains)]
    B = len(gains)
    if B == 0:
        return math.nan
    le = (np.count_nonzero(gains <= 0) + 1) / (B + 1)
    ge = (np.count_nonzero(gains >= 0) + 1) / (B + 1)
    return float(min(1.0, 2.0 * min(le, ge)))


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


def bootstrap_ci(values, scenes, n_boot: int = 2000, level: float = 0.95, seed: int = 0) -> dict:
    """Percentile bootstrap interval of the scene-macro mean, stratified by scene.

    Args:
        values: (N,) or (S, N) per-pair values (S seeds evaluating the same N pairs), NaN =
            missing. scenes: (N,) scene labels.
        n_boot: replicates B. level: the interval's coverage. seed: ``np.random.default_rng``.
    Returns:
        {"mean": scene_macro(values) (the point estimate, not the replicates' mean),
         "lo", "hi": the (1 - level) / 2 and (1 + level) / 2 percentiles of the replicates}.
        Each replicate resamples pairs within each scene (same count per scene) and, with S > 1,
        S seeds with replacement (one pair resample for all its seeds). NaN when nothing is
        finite.
    """
    _check_boot(n_boot, level)
    v = _as_2d(values)
    codes, C = _scene_codes(scenes, v.shape[1])
    mean = float(_replicates(v, codes, C, *_identity(*v.shape))[0])
    seed_idx, pair_idx = _resample_indices(
        codes, C, v.shape[0], int(n_boot), np.random.default_rng(seed)
    )
    lo, hi = _interval(_replicates(v, codes, C, seed_idx, pair_idx), level)
    return {"mean": mean, "lo": lo, "hi": hi}


def paired_bootstrap(a, b, scenes, n_boot: int = 2000, level: float = 0.95, seed: int = 0) -> dict:
    """Paired bootstrap of the gain of variant b over variant a on the same pairs (and seeds).

    Args:
        a, b: (N,) or (S, N) per-pair values of the two variants, same shape; a[s] and b[s]
            come from the same seed s, column i from the same pair. NaN = missing.
        scenes: (N,) scene labels. n_boot, level, seed: as ``bootstrap_ci``.
    Returns:
        {"gain": scene_macro(b) - scene_macro(a),
         "lo", "hi": percentile interval of the replicate gains g* = macro(b*) - macro(a*),
            where a* and b* take the same stratified pair indices and the same seed indices,
         "p": two-sided percentile-inversion bootstrap p for gain = 0,
            min(1, 2 * min((#{g* <= 0} + 1) / (B + 1), (#{g* >= 0} + 1) / (B + 1)))}.
        Replicates with a NaN gain are left out (B counts the finite ones); all NaN -> NaN.
    """
    _check_boot(n_boot, level)
    va, vb = _as_2d(a, "a"), _as_2d(b, "b")
    if va.shape != vb.shape:
        raise ValueError(f"stats: paired variants differ in shape, {va.shape} vs {vb.shape}")
    codes, C = _scene_codes(scenes, va.shape[1])
    ident = _identity(*va.shape)
    gain = float(_replicates(vb, codes, C, *ident)[0] - _replicates(va, codes, C, *ident)[0])
    seed_idx, pair_idx = _resample_indices(
        codes, C, va.shape[0], int(n_boot), np.random.default_rng(seed)
    )
    g = _replicates(vb, codes, C, seed_idx, pair_idx)
    g = g - _replicates(va, codes, C, seed_idx, pair_idx)
    lo, hi = _interval(g, level)
    return {"gain": gain, "lo": lo, "hi": hi, "p": _p_percentile(g)}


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
            outcomes are pooled (treated as independent: approximate, see the module docstring).
            NaN is an error.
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
    a, b, scenes, metric: str, n_boot: int = 2000, level: float = 0.95, seed: int = 0
) -> dict:
    """Gain of variant b over variant a on one metric, with its interval and test.

    Args:
        a, b: (N,) or (S, N) per-pair values of the two variants on the same pairs (and seeds).
        scenes: (N,) scene labels. metric: "RR" | "FMR" (binary, 0/1) or "IR" | "PIR"
            (continuous). n_boot, level, seed: as ``paired_bootstrap``.
    Returns:
        {"gain", "lo", "hi": from ``paired_bootstrap`` (scene-macro gain, NaN-ignoring),
         "p": ``mcnemar_exact`` for binary metrics, the paired bootstrap's p otherwise,
         "test": "mcnemar_exact" | "paired_bootstrap"}.
        NaN with a binary metric: a (seed, pair) where a or b is NaN has no paired outcome and is
        left out of McNemar, as the scene-macro gain leaves it out (it is not counted as "not
        registered"); RR is never NaN in our records. Binary values other than 0/1 are an error.
    """
    if metric not in BINARY_METRICS + CONTINUOUS_METRICS:
        raise ValueError(
            f"stats: compare: unknown metric {metric!r} "
            f"(one of {', '.join(BINARY_METRICS + CONTINUOUS_METRICS)})"
        )
    out = paired_bootstrap(a, b, scenes, n_boot=n_boot, level=level, seed=seed)
    if metric in BINARY_METRICS:
        va, vb = _as_2d(a, "a"), _as_2d(b, "b")
        both = np.isfinite(va) & np.isfinite(vb)
        out["p"] = mcnemar_exact(va[both], vb[both])["p"]
        out["test"] = "mcnemar_exact"
    else:
        out["test"] = "paired_bootstrap"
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
