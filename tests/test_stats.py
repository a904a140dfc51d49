"""oca_bench.stats against literal implementations, hand computations and statistical properties."""

import math
from collections import defaultdict

import numpy as np
import pytest

from oca_bench import metrics, stats

MINUS = "\u2212"


def literal_macro(values, scenes) -> float:
    """Scene-macro mean written out: per seed, per scene the mean of the finite values, then the
    mean over scenes that have one, then the mean over seeds that have one."""
    rows = np.atleast_2d(np.asarray(values, dtype=float))
    seed_means = []
    for row in rows:
        by_scene = defaultdict(list)
        for v, s in zip(row.tolist(), list(scenes)):
            if not math.isnan(v):
                by_scene[str(s)].append(v)
        scene_means = [sum(vs) / len(vs) for vs in by_scene.values()]
        if scene_means:
            seed_means.append(sum(scene_means) / len(scene_means))
    return sum(seed_means) / len(seed_means) if seed_means else math.nan


def literal_replicates(values, scenes, seed_idx, pair_idx) -> np.ndarray:
    """One Python iteration per replicate: build the resampled data set, take literal_macro."""
    v = np.atleast_2d(np.asarray(values, dtype=float))
    scenes = np.asarray(scenes)
    out = []
    for si, pi in zip(seed_idx, pair_idx):
        resampled = [[v[s, i] for i in pi] for s in si]
        out.append(literal_macro(resampled, scenes[pi]))
    return np.array(out)


def _codes(scenes):
    return stats._scene_codes(scenes, len(scenes))


def _data(rng, n_per_scene=(7, 5, 9), n_seeds=3, nan_frac=0.15):
    scenes = np.concatenate([[f"s{c}"] * n for c, n in enumerate(n_per_scene)])
    rng.shuffle(scenes)
    v = rng.uniform(0, 1, (n_seeds, len(scenes)))
    v[rng.uniform(size=v.shape) < nan_frac] = np.nan
    return v, scenes


# --------------------------------------------------------------------------- scene_macro


def test_scene_macro_hand_example_matches_aggregate():
    # scene a: IR 0.2, NaN, 0.4 -> 0.3; scene b: all NaN -> left out; scene c: 0.9.
    scenes = ["a", "a", "a", "b", "b", "c"]
    ir = [0.2, math.nan, 0.4, math.nan, math.nan, 0.9]
    rr = [1.0, 0.0, 0.0, 1.0, 1.0, 0.0]  # a: 1/3, b: 1, c: 0 -> 4/9
    fmr = [1.0, math.nan, 0.0, 0.0, math.nan, 1.0]  # a: 1/2, b: 0, c: 1 -> 1/2
    assert stats.scene_macro(ir, scenes) == pytest.approx(0.6, abs=1e-15)
    assert stats.scene_macro(rr, scenes) == pytest.approx(4 / 9, abs=1e-15)
    assert stats.scene_macro(fmr, scenes) == pytest.approx(0.5, abs=1e-15)
    records = [
        {
            "scene": s,
            "IR": i,
            "FMR": f,
            "RR": r,
            "PIR": math.nan,
            "RRE": 1.0 if r else math.nan,
            "RTE": 0.01 if r else math.nan,
            "registered": bool(r),
        }
        for s, i, f, r in zip(scenes, ir, fmr, rr)
    ]
    agg = metrics.aggregate(records)
    for key, vals in (("IR", ir), ("RR", rr), ("FMR", fmr)):
        assert stats.scene_macro(vals, scenes) == pytest.approx(agg[key], abs=1e-12)


def test_scene_macro_seeds_and_edge_cases():
    scenes = np.array([1, 1, 2, 2])  # labels need not be strings
    v = np.array([[0.0, 1.0, 1.0, 1.0], [0.5, 0.5, 0.0, math.nan]])
    # seed 0: (0.5 + 1) / 2 = 0.75; seed 1: (0.5 + 0) / 2 = 0.25 -> 0.5
    assert stats.scene_macro(v, scenes) == pytest.approx(0.5)
    assert stats.scene_macro(v, scenes) == pytest.approx(literal_macro(v, scenes))
    # a seed without any finite value is left out; nothing finite -> NaN
    v2 = np.vstack([v[:1], np.full((1, 4), np.nan)])
    assert stats.scene_macro(v2, scenes) == pytest.approx(0.75)
    assert math.isnan(stats.scene_macro(np.full(4, np.nan), scenes))
    with pytest.raises(ValueError, match="inf"):
        stats.scene_macro([0.1, math.inf, 0.2, 0.3], scenes)
    with pytest.raises(ValueError, match="scene labels"):
        stats.scene_macro([0.1, 0.2], scenes)
    with pytest.raises(ValueError):
        stats.scene_macro(np.zeros((2, 2, 2)), scenes)


def test_scene_macro_random_against_literal():
    rng = np.random.default_rng(3)
    for _ in range(5):
        v, scenes = _data(rng)
        assert stats.scene_macro(v, scenes) == pytest.approx(literal_macro(v, scenes), abs=1e-12)
        assert stats.scene_macro(v[0], scenes) == pytest.approx(
            literal_macro(v[0], scenes), abs=1e-12
        )


# --------------------------------------------------------------------------- bootstrap


def test_stratified_resample_keeps_each_scenes_count():
    rng = np.random.default_rng(0)
    _, scenes = _data(rng, n_per_scene=(4, 11, 6))
    codes, C = _codes(scenes)
    seed_idx, pair_idx = stats._resample_indices(codes, C, 3, 200, np.random.default_rng(1))
    assert seed_idx.shape == (200, 3) and pair_idx.shape == (200, len(scenes))
    assert seed_idx.min() >= 0 and seed_idx.max() <= 2
    want = np.bincount(codes, minlength=C)
    for row in pair_idx:
        assert np.array_equal(np.bincount(codes[row], minlength=C), want)
    # it does resample: duplicates occur, and not every replicate is the identity
    assert any(len(set(row.tolist())) < len(row) for row in pair_idx)
    one_seed, _ = stats._resample_indices(codes, C, 1, 5, np.random.default_rng(1))
    assert np.array_equal(one_seed, np.zeros((5, 1)))


def test_bootstrap_ci_matches_literal_loop():
    rng = np.random.default_rng(7)
    v, scenes = _data(rng)
    codes, C = _codes(scenes)
    B = 64
    seed_idx, pair_idx = stats._resample_indices(codes, C, v.shape[0], B, np.random.default_rng(11))
    lit = literal_replicates(v, scenes, seed_idx, pair_idx)
    vec = stats._replicates(v, codes, C, seed_idx, pair_idx)
    np.testing.assert_allclose(vec, lit, atol=1e-12)
    ci = stats.bootstrap_ci(v, scenes, n_boot=B, level=0.9, seed=11)
    assert ci["mean"] == pytest.approx(literal_macro(v, scenes), abs=1e-12)
    lo, hi = np.quantile(lit, [0.05, 0.95])
    assert ci["lo"] == pytest.approx(lo, abs=1e-12) and ci["hi"] == pytest.approx(hi, abs=1e-12)
    # one seed: no seed level
    ci1 = stats.bootstrap_ci(v[1], scenes, n_boot=B, seed=11)
    s1, p1 = stats._resample_indices(codes, C, 1, B, np.random.default_rng(11))
    lit1 = literal_replicates(v[1:2], scenes, s1, p1)
    assert ci1["lo"] == pytest.approx(np.quantile(lit1, 0.025), abs=1e-12)
    assert ci1["hi"] == pytest.approx(np.quantile(lit1, 0.975), abs=1e-12)


def test_bootstrap_is_deterministic_and_chunking_free(monkeypatch):
    rng = np.random.default_rng(5)
    v, scenes = _data(rng)
    a = stats.bootstrap_ci(v, scenes, n_boot=300, seed=4)
    assert stats.bootstrap_ci(v, scenes, n_boot=300, seed=4) == a
    assert stats.bootstrap_ci(v, scenes, n_boot=300, seed=5) != a
    monkeypatch.setattr(stats, "_CHUNK_VALUES", 100)  # many small chunks
    assert stats.bootstrap_ci(v, scenes, n_boot=300, seed=4) == pytest.approx(a, abs=1e-14)


def test_constant_data_gives_zero_width_interval():
    scenes = ["a"] * 10 + ["b"] * 5
    ci = stats.bootstrap_ci(np.full(15, 0.4), scenes, n_boot=200)
    assert ci["mean"] == pytest.approx(0.4) and ci["lo"] == pytest.approx(0.4)
    assert ci["hi"] == pytest.approx(0.4)
    # constant within scenes (different per scene): the stratified resample cannot move it
    ci = stats.bootstrap_ci([0.2] * 10 + [0.8] * 5, scenes, n_boot=200)
    assert ci["lo"] == pytest.approx(0.5) and ci["hi"] == pytest.approx(0.5)
    assert math.isnan(stats.bootstrap_ci(np.full(15, np.nan), scenes, n_boot=20)["lo"])
    with pytest.raises(ValueError):
        stats.bootstrap_ci(np.ones(15), scenes, n_boot=0)
    with pytest.raises(ValueError):
        stats.bootstrap_ci(np.ones(15), scenes, level=1.0)


def test_interval_shrinks_like_one_over_sqrt_n():
    rng = np.random.default_rng(2)

    def width(n_per_scene):
        scenes = np.repeat(["a", "b", "c"], n_per_scene)
        v = rng.uniform(0, 1, len(scenes))
        ci = stats.bootstrap_ci(v, scenes, n_boot=1000, seed=1)
        return ci["hi"] - ci["lo"]

    ratio = np.mean([width(20) for _ in range(4)]) / np.mean([width(80) for _ in range(4)])
    assert 1.7 < ratio < 2.3  # 4x the pairs -> about half the width


def test_coverage_of_a_known_mean_bernoulli():
    rng = np.random.default_rng(0)
    p_true, sims, hits = 0.4, 150, 0
    scenes = np.repeat(["a", "b", "c"], [15, 20, 25])
    for k in range(sims):
        v = (rng.uniform(size=len(scenes)) < p_true).astype(float)
        ci = stats.bootstrap_ci(v, scenes, n_boot=400, seed=k)
        hits += ci["lo"] <= p_true <= ci["hi"]
    assert 0.88 <= hits / sims <= 0.99


def test_multi_seed_offsets_widen_the_interval():
    rng = np.random.default_rng(4)
    scenes = np.repeat(["a", "b", "c", "d"], 15)
    base = rng.uniform(0.3, 0.7, len(scenes))
    offsets = np.array([-0.08, -0.03, 0.02, 0.09])
    multi = base[None, :] + offsets[:, None]
    one = stats.bootstrap_ci(base, scenes, n_boot=1000, seed=0)
    many = stats.bootstrap_ci(multi, scenes, n_boot=1000, seed=0)
    same = stats.bootstrap_ci(np.vstack([base] * 4), scenes, n_boot=1000, seed=0)
    assert many["mean"] == pytest.approx(one["mean"] + offsets.mean())
    assert many["hi"] - many["lo"] > 1.3 * (one["hi"] - one["lo"])
    # identical seeds add nothing: the seed level only moves seeds that differ
    assert same["hi"] - same["lo"] == pytest.approx(one["hi"] - one["lo"], rel=0.15)


# --------------------------------------------------------------------------- paired bootstrap


def test_paired_bootstrap_matches_literal_loop():
    rng = np.random.default_rng(9)
    a, scenes = _data(rng)
    b = np.clip(a + rng.normal(0.03, 0.1, a.shape), 0, 1)
    codes, C = _codes(scenes)
    B = 64
    si, pi = stats._resample_indices(codes, C, a.shape[0], B, np.random.default_rng(2))
    g = literal_replicates(b, scenes, si, pi) - literal_replicates(a, scenes, si, pi)
    out = stats.paired_bootstrap(a, b, scenes, n_boot=B, seed=2)
    assert out["gain"] == pytest.approx(literal_macro(b, scenes) - literal_macro(a, scenes))
    assert out["lo"] == pytest.approx(np.quantile(g, 0.025), abs=1e-12)
    assert out["hi"] == pytest.approx(np.quantile(g, 0.975), abs=1e-12)
    k_le, k_ge = int((g <= 0).sum()), int((g >= 0).sum())
    p = min(1.0, 2 * min((k_le + 1) / (B + 1), (k_ge + 1) / (B + 1)))
    assert out["p"] == pytest.approx(p)


def test_paired_bootstrap_identical_and_shifted():
    rng = np.random.default_rng(1)
    a, scenes = _data(rng, nan_frac=0.1)
    out = stats.paired_bootstrap(a, a.copy(), scenes, n_boot=500)
    assert out == {"gain": 0.0, "lo": 0.0, "hi": 0.0, "p": 1.0}
    out = stats.paired_bootstrap(a[0], a[0] + 0.1, scenes, n_boot=500)
    assert out["gain"] == pytest.approx(0.1, abs=1e-12)
    assert out["lo"] == pytest.approx(0.1, abs=1e-12) and out["hi"] == pytest.approx(0.1, abs=1e-12)
    assert out["p"] == pytest.approx(2 / 501)  # the +1 correction's floor
    with pytest.raises(ValueError, match="shape"):
        stats.paired_bootstrap(a, a[0], scenes)


# --------------------------------------------------------------------------- McNemar, compare


def test_mcnemar_exact_by_hand():
    a = np.array([1] * 9 + [0] + [1] * 5 + [0] * 3, dtype=bool)
    b = np.array([0] * 9 + [1] + [1] * 5 + [0] * 3, dtype=bool)
    out = stats.mcnemar_exact(a, b)
    # p = 2 * (C(10,0) + C(10,1)) / 2^10
    assert out == {"b01": 1, "b10": 9, "p": pytest.approx(0.021484375, abs=1e-15)}
    assert stats.mcnemar_exact(b, a)["p"] == pytest.approx(0.021484375, abs=1e-15)
    # b01 = 0, b10 = 5: p = 2 / 32
    assert stats.mcnemar_exact([1] * 5 + [0], [0] * 6)["p"] == pytest.approx(0.0625)
    # no discordant pairs, balanced discordance
    assert stats.mcnemar_exact(a, a) == {"b01": 0, "b10": 0, "p": 1.0}
    assert stats.mcnemar_exact([1, 0, 1, 0], [0, 1, 0, 1])["p"] == 1.0
    # seeds: the (seed, pair) outcomes are pooled
    pooled = stats.mcnemar_exact(np.vstack([a, a]), np.vstack([b, b]))
    assert (pooled["b01"], pooled["b10"]) == (2, 18)
    with pytest.raises(ValueError, match="NaN"):
        stats.mcnemar_exact([1.0, math.nan], [0.0, 1.0])
    with pytest.raises(ValueError, match="0/1"):
        stats.mcnemar_exact([0.5, 1.0], [0.0, 1.0])


def test_compare_picks_the_test():
    rng = np.random.default_rng(6)
    scenes = np.repeat(["a", "b", "c"], 20)
    ra = (rng.uniform(size=60) < 0.5).astype(float)
    rb = np.where(rng.uniform(size=60) < 0.3, 1.0, ra)
    out = stats.compare(ra, rb, scenes, "RR", n_boot=300)
    pb = stats.paired_bootstrap(ra, rb, scenes, n_boot=300)
    assert out["test"] == "mcnemar_exact"
    assert out["p"] == stats.mcnemar_exact(ra, rb)["p"]
    assert (out["gain"], out["lo"], out["hi"]) == (pb["gain"], pb["lo"], pb["hi"])
    ia, ib = rng.uniform(size=60), rng.uniform(size=60)
    out = stats.compare(ia, ib, scenes, "IR", n_boot=300)
    assert out == {**stats.paired_bootstrap(ia, ib, scenes, n_boot=300), "test": "paired_bootstrap"}
    # NaN in a binary metric: that pair has no paired outcome and leaves McNemar
    fa, fb = ra.copy(), rb.copy()
    fa[0], fb[1] = np.nan, np.nan
    keep = np.ones(60, dtype=bool)
    keep[:2] = False
    out = stats.compare(fa, fb, scenes, "FMR", n_boot=100)
    assert out["p"] == stats.mcnemar_exact(ra[keep], rb[keep])["p"]
    with pytest.raises(ValueError, match="unknown metric"):
        stats.compare(ia, ib, scenes, "RRE")


# --------------------------------------------------------------------------- verdict, formats


@pytest.mark.parametrize(
    "lo, hi, paper, want",
    [
        (0.01, 0.05, 0.03, "reproduced"),
        (-0.05, -0.01, -0.02, "reproduced"),
        (-0.05, -0.01, 0.03, "contradicted"),
        (0.01, 0.05, -0.02, "contradicted"),
        (-0.01, 0.05, 0.03, "inconclusive"),
        (-0.05, 0.01, -0.02, "inconclusive"),
        (0.0, 0.05, 0.03, "inconclusive"),  # an endpoint at 0 does not exclude it
        (-0.01, 0.01, 0.0, "inconclusive"),
        (0.01, 0.05, 0.0, "contradicted"),
        (-0.05, -0.01, 0.0, "contradicted"),
        (0.01, 0.05, None, None),
        (0.01, 0.05, math.nan, None),
        (math.nan, math.nan, 0.03, "inconclusive"),
    ],
)
def test_verdict_table(lo, hi, paper, want):
    assert stats.verdict(lo, hi, paper) == want


def test_formatting():
    assert stats.format_cell(0.553, 0.512, 0.594) == "0.553 ± 0.041"
    assert stats.format_cell(0.553, 0.530, 0.594) == "0.553 ± 0.041"  # the larger half
    assert stats.format_cell(0.5, 0.45, 0.52, digits=2) == "0.50 ± 0.05"
    assert stats.format_cell(math.nan, 0.1, 0.2) == "—"
    assert stats.format_cell(0.5, math.nan, math.nan) == "0.500"
    assert stats.format_gain(0.034, -0.012, 0.080, 0.2) == f"+0.034 [{MINUS}0.012, +0.080]"
    assert stats.format_gain(0.034, 0.012, 0.080, 0.01) == "+0.034 [+0.012, +0.080] *"
    assert (
        stats.format_gain(-0.05, -0.09, -0.01, 0.049)
        == f"{MINUS}0.050 [{MINUS}0.090, {MINUS}0.010] *"
    )
    assert stats.format_gain(0.034, -0.012, 0.08, 0.05) == f"+0.034 [{MINUS}0.012, +0.080]"
    assert stats.format_gain(0.0, 0.0, 0.0, 1.0) == "+0.000 [+0.000, +0.000]"
    assert stats.format_gain(-0.0001, -0.0004, 0.0, 1.0) == "+0.000 [+0.000, +0.000]"
    assert stats.format_gain(math.nan, 0.0, 0.1, 0.01) == "—"
    assert stats.format_gain(0.1, math.nan, math.nan, math.nan) == "+0.100"
    assert "-" not in stats.format_gain(-0.2, -0.3, -0.1, 0.5)


def test_seed_spread():
    scenes = ["a", "a", "b"]
    v = np.array([[0.2, 0.4, 0.5], [0.6, 0.8, 0.7], [0.0, 0.2, 0.3]])  # 0.4, 0.7, 0.2
    out = stats.seed_spread(v, scenes)
    assert out["min"] == pytest.approx(0.2) and out["max"] == pytest.approx(0.7)
    m = (0.4 + 0.7 + 0.2) / 3
    assert out["sd"] == pytest.approx(
        math.sqrt(((0.4 - m) ** 2 + (0.7 - m) ** 2 + (0.2 - m) ** 2) / 2)
    )
    one = stats.seed_spread(v[0], scenes)
    assert one["min"] == one["max"] == pytest.approx(0.4) and math.isnan(one["sd"])
