"""Verdicts on the paper's claims: sign and magnitude, the minimum detectable effect, and
multiplicity control.

A claim is a gain the paper printed (``paper_gain``, a fraction: +0.03 = 3 points) or argued
for with a sign only. Our evidence is the 95% interval ``[lo, hi]`` of the same gain and, where
the table supplies it, the one-sided p in the paper's direction adjusted for the table's
family of claims (Holm). Write ``P = |paper_gain|`` and read the interval in the paper's
direction, ``[L, H] = [lo, hi]`` for a positive printed gain and ``[-hi, -lo]`` for a negative
one (so the printed value sits at +P). The verdicts, checked in this order:

1. **contradicted**: the interval excludes 0 on the other side (``H < 0``);
2. **reproduced**: it excludes 0 on the paper's side (``L > 0``; where an adjusted one-sided p
   is given, also ``p_adjusted < alpha``) and does not lie wholly below the printed magnitude
   (``H >= P``): a gain larger than printed is reproduced;
3. **smaller than printed**: it lies wholly between the other side and the printed value,
   ``0 <= H < P``: it excludes the printed value, whether or not it contains 0;
4. **inconclusive**: anything else: the interval contains both 0 and the printed value
   (``L <= 0 <= P <= H``), or it excludes 0 on the paper's side but that does not survive the
   multiplicity adjustment (``p_adjusted >= alpha``), or it is NaN (no finite data).

An endpoint equal to 0 or to the printed value counts as containing it. The interval and the
adjusted p combine by conjunction: the interval alone decides "contradicted" and "smaller than
printed" (statements about where the gain is not), the adjusted p only withholds
"reproduced" (a claim of an effect: both the unadjusted interval and the family-adjusted test
must exclude 0). A printed gain of 0 (no difference claimed): "contradicted" when the interval
excludes 0 on either side, else "inconclusive" (an interval cannot show equality). An argued
gain (``sign_only``) has no magnitude: "reproduced" / "contradicted" / "inconclusive" by the
sign rules alone.

The **minimum detectable effect** (:func:`mde`) is the true gain a two-sided test at ``alpha``
detects with probability ``power`` given the standard error measured:
``(z_{1-alpha/2} + z_{power}) * se`` (t quantiles with ``df`` degrees of freedom when given).
Where it exceeds the printed magnitude the data "cannot resolve the printed gain"
(:func:`resolves`): an inconclusive verdict there says little about the paper.

Multiplicity: :func:`holm` (step-down, family-wise error) within a table's family of claims,
:func:`benjamini_hochberg` (false discovery rate, q-values) across every claim of a store. Both
take one-sided p-values in the paper's direction (:func:`one_sided`), leave NaN where the p is
NaN, and count only the finite p-values in the family size (R's ``p.adjust`` convention).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats as sps

VERDICTS = ("reproduced", "smaller than printed", "contradicted", "inconclusive")
ONE_SEED = "one trained model: training variance not included"
CANNOT_RESOLVE = "cannot resolve the printed gain"
Z95 = float(sps.norm.ppf(0.975))  # 1.959964...: half-width of a 95% normal interval in se
RULES = (
    "Verdicts, read in the paper's direction (the printed gain at +P, our 95% interval [L, H]): "
    "**contradicted**: the interval excludes 0 on the other side (H < 0; checked first); "
    "**reproduced**: it excludes 0 on the paper's side (L > 0) with the one-sided p in the "
    "paper's direction, Holm-adjusted within the table's family of claims, below 0.05, and it "
    "does not lie wholly below the printed magnitude (H >= P); **smaller than printed**: it "
    "lies wholly between the other side and the printed value (0 <= H < P: it excludes the "
    "printed value, whether or not it contains 0); **inconclusive**: anything else (it contains "
    "both 0 and the printed value, its exclusion of 0 does not survive Holm, or no interval). "
    "An endpoint at 0 or at P counts as containing it; an argued claim (a sign, no number) is "
    "reproduced / contradicted / inconclusive by sign alone. MDE: the minimum detectable effect "
    "of the test at 80% power, two-sided 5%, from the measured standard error; where it exceeds "
    "the printed magnitude the test cannot resolve the printed gain."
)
TREND_RULES = (
    "A trend (an ablation's claim in words, e.g. Table 7's \"the inlier ratio drops\" from "
    "T = 1 to 4) is the paired gain of the row at `to` over the row at `from` (the same test "
    "pairs and seeds), the printed change its P, judged by the rules above; Holm's family is "
    "the table's trends."
)
RATIO_RULES = (
    'A cost claimed to be at most a printed ratio (Table 11\'s "only costs 6ms": 0.138 / 0.132 s) '
    "is judged on our ratio's 95% interval [L, H] (geometric mean over the same test pairs, "
    "seed x fragment model on log times): **contradicted** when L > the printed ratio (it costs "
    "more), **reproduced** when H < it and the one-sided p of ratio < printed, Holm-adjusted, "
    "is below 0.05, **inconclusive** otherwise. Times are of the machine that ran them; the "
    "ratio, not the seconds, is compared."
)


def _missing(x) -> bool:
    if x is None:
        return True
    try:
        return math.isnan(float(x))
    except (TypeError, ValueError):
        return True


def verdict(
    lo: float,
    hi: float,
    paper_gain: float | None,
    p_adjusted: float | None = None,
    alpha: float = 0.05,
    sign_only: bool = False,
) -> str | None:
    """The verdict on one claim (module docstring: the rules, exactly).

    Args:
        lo, hi: our interval of the gain (NaN: no finite data).
        paper_gain: the printed gain (a fraction), or the argued sign (+-1) with ``sign_only``;
            None / NaN: no claim.
        p_adjusted: the family-adjusted one-sided p in the paper's direction, or None (the
            interval alone decides). A NaN p_adjusted withholds "reproduced".
        alpha: the error rate the adjusted p is held to.
        sign_only: an argued claim: no magnitude axis ("smaller than printed" never given).
    Returns:
        one of :data:`VERDICTS`, or None without a claim.
    """
    if _missing(paper_gain):
        return None
    if _missing(lo) or _missing(hi):
        return "inconclusive"
    lo, hi, paper_gain = float(lo), float(hi), float(paper_gain)
    if lo > hi:
        raise ValueError(f"verdicts: interval [{lo}, {hi}] has lo > hi")
    if paper_gain == 0.0:
        return "inconclusive" if lo <= 0.0 <= hi else "contradicted"
    s = 1.0 if paper_gain > 0 else -1.0
    L, H = (lo, hi) if s > 0 else (-hi, -lo)
    P = abs(paper_gain)
    if H < 0.0:
        return "contradicted"
    survives = p_adjusted is None or (not _missing(p_adjusted) and float(p_adjusted) < alpha)
    if L > 0.0 and survives and (sign_only or H >= P):
        return "reproduced"
    if not sign_only and H < P:
        return "smaller than printed"
    return "inconclusive"


def at_most_verdict(
    lo: float, hi: float, bound: float, p_adjusted: float | None = None, alpha: float = 0.05
) -> str:
    """The verdict on a claim that a ratio (a cost) is at most ``bound`` (Table 11's "only
    costs 6ms", as the printed ratio), from our interval [lo, hi] of the ratio:
    **contradicted** when it lies wholly above the bound (lo > bound: it costs more than
    printed), **reproduced** when wholly below it (hi < bound) and the adjusted one-sided p of
    H1 ratio < bound is below ``alpha`` (None: the interval alone), **inconclusive** otherwise
    (it contains the bound, or no interval). An endpoint at the bound counts as containing it;
    "smaller than printed" does not apply (a smaller cost is what the claim says)."""
    if _missing(lo) or _missing(hi) or _missing(bound):
        return "inconclusive"
    lo, hi, bound = float(lo), float(hi), float(bound)
    if lo > hi:
        raise ValueError(f"verdicts: interval [{lo}, {hi}] has lo > hi")
    if lo > bound:
        return "contradicted"
    survives = p_adjusted is None or (not _missing(p_adjusted) and float(p_adjusted) < alpha)
    if hi < bound and survives:
        return "reproduced"
    return "inconclusive"


def se_of(c: dict) -> float:
    """The standard error of a compared gain (a ``stats.compare`` dict): its ``se`` where it
    has one, else the 95% interval's width over 2 * 1.96 (NaN without an interval)."""
    se = c.get("se")
    if not _missing(se):
        return float(se)
    lo, hi = c.get("lo"), c.get("hi")
    if _missing(lo) or _missing(hi):
        return math.nan
    return (float(hi) - float(lo)) / (2.0 * Z95)


def mde(se: float, alpha: float = 0.05, power: float = 0.8, df: float | None = None) -> float:
    """Minimum detectable effect: the true gain a two-sided level-``alpha`` test detects with
    probability ``power``, ``(q(1 - alpha / 2) + q(power)) * se`` with q the standard normal
    quantile, or Student's t with ``df`` degrees of freedom when df is given (None, NaN or inf:
    normal; df <= 0: NaN). NaN se -> NaN. (Rejections on the wrong side are neglected.)"""
    if not 0.0 < alpha < 1.0 or not 0.0 < power < 1.0:
        raise ValueError(f"verdicts: mde needs alpha, power in (0, 1), got {alpha}, {power}")
    if _missing(se):
        return math.nan
    if se < 0:
        raise ValueError(f"verdicts: mde: se must be >= 0, got {se}")
    if df is None or _missing(df) or math.isinf(float(df)):
        q = sps.norm.ppf
    elif float(df) <= 0:  # no degrees of freedom: nothing is detectable
        return math.nan
    else:
        q = lambda x: sps.t.ppf(x, float(df))  # noqa: E731
    return float((q(1.0 - alpha / 2.0) + q(power)) * float(se))


def resolves(mde_value: float, paper_gain: float | None) -> bool | None:
    """Whether a test of this minimum detectable effect resolves the printed gain
    (``mde <= |paper_gain|``); None when either is missing (no printed magnitude, no se)."""
    if _missing(mde_value) or _missing(paper_gain):
        return None
    return bool(float(mde_value) <= abs(float(paper_gain)))


def one_sided(p_two_sided: float, gain: float, paper_gain: float | None) -> float:
    """The one-sided p in the paper's direction from a symmetric two-sided p: ``p / 2`` when
    our gain lies on the paper's side of 0, ``1 - p / 2`` when on the other side or exactly 0.
    A printed gain of 0 (no direction) or a missing one: the two-sided p. NaN p or gain -> NaN.
    (For the discrete McNemar test ``p / 2`` is the exact one-sided tail; ``1 - p / 2`` a
    slight underestimate of the opposite tail, which never reaches alpha.)"""
    if _missing(p_two_sided) or _missing(gain):
        return math.nan
    p = min(1.0, max(0.0, float(p_two_sided)))
    if _missing(paper_gain) or float(paper_gain) == 0.0:
        return p
    if float(gain) * float(paper_gain) > 0:
        return p / 2.0
    return 1.0 - p / 2.0


def one_sided_of(c: dict, paper_gain: float | None) -> float:
    """The one-sided p in the paper's direction of a ``stats.compare`` dict: its own one-sided
    p where the model gives it (``p_greater`` / ``p_less``: H1 gain > 0 / gain < 0), else
    :func:`one_sided` of its two-sided ``p``."""
    if not _missing(paper_gain) and float(paper_gain) != 0.0:
        key = "p_greater" if float(paper_gain) > 0 else "p_less"
        if not _missing(c.get(key)):
            return float(c[key])
    return one_sided(c.get("p", math.nan), c.get("gain", math.nan), paper_gain)


def _finite(pvalues) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(pvalues, dtype=np.float64).reshape(-1)
    ok = np.isfinite(p)
    if ((p[ok] < 0) | (p[ok] > 1)).any():
        raise ValueError("verdicts: p-values must lie in [0, 1]")
    return p, ok


def holm(pvalues) -> np.ndarray:
    """Holm's step-down adjusted p-values.

    Args:
        pvalues: (m,) p-values, NaN = no test (left NaN, not counted in m).
    Returns:
        (m,) float: with the k finite p sorted ascending, p_(1) <= ... <= p_(k),
        adj_(i) = max_{j <= i} min(1, (k - j + 1) * p_(j)), in the input order. Rejecting
        where adj < alpha holds the family-wise error at alpha; monotone in p.
    """
    p, out, order = _ascending(pvalues)
    k = len(order)
    if k:
        adj = np.minimum(1.0, (k - np.arange(k)) * p[order])
        out[order] = np.maximum.accumulate(adj)
    return out


def benjamini_hochberg(pvalues) -> np.ndarray:
    """Benjamini-Hochberg q-values.

    Args:
        pvalues: (m,) p-values, NaN = no test (left NaN, not counted in m).
    Returns:
        (m,) float: with the k finite p sorted ascending, q_(i) = min_{j >= i} min(1,
        k * p_(j) / j), in the input order. Rejecting where q < alpha holds the false
        discovery rate at alpha (independent or positively dependent tests).
    """
    p, out, order = _ascending(pvalues)
    k = len(order)
    if k:
        q = np.minimum(1.0, k * p[order] / np.arange(1, k + 1))
        out[order] = np.minimum.accumulate(q[::-1])[::-1]
    return out


def _ascending(pvalues) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(p, out, order)``: the p-values as floats, an all-NaN output of their shape, and the
    indices of the finite ones in ascending order of p (stable)."""
    p, ok = _finite(pvalues)
    idx = np.flatnonzero(ok)
    return p, np.full(p.shape, np.nan), idx[np.argsort(p[idx], kind="stable")]


def mde_label(mde_value: float, paper_gain: float | None, digits: int = 3) -> str:
    """An MDE cell: "0.085", with " (cannot resolve the printed gain)" where it exceeds the
    printed magnitude; "—" without an se."""
    if _missing(mde_value):
        return "\u2014"
    s = f"{float(mde_value):.{digits}f}"
    return s + (f" ({CANNOT_RESOLVE})" if resolves(mde_value, paper_gain) is False else "")
