"""oca_bench.report.stats against literal implementations, hand computations and statistical
properties."""

import math
from collections import defaultdict

import numpy as np
import pytest

from oca_bench import metrics
from oca_bench.report import stats

MINUS = "\u2212"


def _finite_by_scene(row, scenes) -> dict:
    """scene -> the finite values of one seed's ``row`` in that scene, in order."""
    by_scene = defaultdict(list)
    for v, s in zip(row.tolist(), list(scenes)):
        if not math.isnan(v):
            by_scene[str(s)].append(v)
    return by_scene


def literal_macro(values, scenes) -> float:
    """Scene-macro mean written out: per seed, per scene the mean of the finite values, then the
    mean over scenes that have one, then the mean over seeds that have one."""
    rows = np.atleast_2d(np.asarray(values, dtype=float))
    seed_means = []
    for row in rows:
        by_scene = _finite_by_scene(row, scenes)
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


# --------------------------------------------------------------------------- the crossed model


def literal_contributions(values, scenes, clusters):
    """Per seed, per (scene, cluster): T = sum of finite x / (n_sc C_s) and E = sum of finite
    (x - m_sc) / (n_sc C_s), written out with dicts; seeds without a finite value -> None."""
    rows = np.atleast_2d(np.asarray(values, dtype=float))
    out = []
    for row in rows:
        by_scene = _finite_by_scene(row, scenes)
        if not by_scene:
            out.append(None)
            continue
        n_scenes = len(by_scene)
        T, E = defaultdict(float), defaultdict(float)
        for v, s, k in zip(row.tolist(), list(scenes), list(clusters)):
            key = (str(s), str(k))
            T[key] += 0.0
            E[key] += 0.0
            if not math.isnan(v):
                n, m = len(by_scene[str(s)]), sum(by_scene[str(s)]) / len(by_scene[str(s)])
                T[key] += v / (n * n_scenes)
                E[key] += (v - m) / (n * n_scenes)
        out.append((T, E))
    return out


def literal_model(b, a, scenes, clusters=None, level=0.95):
    """The module docstring's model with plain Python and scipy: gain (or mean when a is None),
    lo, hi, se, df, p, p_greater, p_less."""
    from scipy import stats as sps

    n = len(scenes)
    clusters = list(range(n)) if clusters is None else list(clusters)
    cb = literal_contributions(b, scenes, clusters)
    ca = literal_contributions(a, scenes, clusters) if a is not None else [None] * len(cb)
    est = literal_macro(b, scenes) - (literal_macro(a, scenes) if a is not None else 0.0)
    keys = sorted({(str(s), str(k)) for s, k in zip(scenes, clusters)})
    T, E = [], []
    for tb, ta in zip(cb, ca):
        if tb is None or (a is not None and ta is None):
            continue
        T.append([tb[0][q] - (ta[0][q] if ta else 0.0) for q in keys])
        E.append([tb[1][q] - (ta[1][q] if ta else 0.0) for q in keys])
    T, E = np.array(T), np.array(E)
    S = len(T)
    m_c = defaultdict(int)
    for s, _ in keys:
        m_c[s] += 1
    f = np.array([m_c[s] / (m_c[s] - 1) if m_c[s] > 1 else 0.0 for s, _ in keys])
    nu_K = sum(m - 1 for m in m_c.values())
    E_k = E.mean(axis=0)
    V_K = float(sum(f * E_k**2))
    if S == 1:
        var, terms = V_K, [(V_K, nu_K)]
    else:
        G = T.sum(axis=1)
        V_S = sum((g - G.mean()) ** 2 for g in G) / (S - 1) / S
        V_SK = float(sum(f * ((E - E_k) ** 2).sum(axis=0))) / (S * (S - 1))
        if V_S > V_SK and V_K > V_SK:
            terms = [(V_S, S - 1), (V_K, nu_K), (-V_SK, (S - 1) * nu_K)]
        elif V_S > V_SK:
            terms = [(V_S, S - 1)]
        elif V_K > V_SK:
            terms = [(V_K, nu_K)]
        else:
            terms = [(V_SK, (S - 1) * nu_K)]
        var = sum(v for v, _ in terms)
    df = var**2 / sum(v**2 / nu for v, nu in terms)
    se = math.sqrt(var)
    q = sps.t.ppf((1 + level) / 2, df)
    t = est / se
    return {
        "est": est,
        "lo": est - q * se,
        "hi": est + q * se,
        "se": se,
        "df": df,
        "p": 2 * sps.t.sf(abs(t), df),
        "p_greater": sps.t.sf(t, df),
        "p_less": sps.t.cdf(t, df),
        "seeds": S,
        "clusters": len(keys),
    }


def _clustered(scenes):
    """Fragment labels of up to 4 pairs per fragment within each scene, in the pairs' order
    (labels reused across scenes on purpose: clusters are nested in scenes)."""
    seen = defaultdict(int)
    out = []
    for s in scenes:
        out.append(f"frag{seen[s] // 4}")
        seen[s] += 1
    return np.array(out)


@pytest.mark.parametrize("n_seeds", [1, 2, 3, 5])
def test_gain_matches_literal_model(n_seeds):
    rng = np.random.default_rng(10 + n_seeds)
    a, scenes = _data(rng, n_seeds=n_seeds)
    clusters = _clustered(scenes)
    b = a + rng.normal(0.03, 0.1, a.shape) + rng.normal(0, 0.05, (n_seeds, 1))
    b[rng.uniform(size=b.shape) < 0.1] = np.nan  # NaN patterns of a and b differ
    for cl in (clusters, None):
        out = stats.paired_bootstrap(a, b, scenes, clusters=cl)
        lit = literal_model(b, a, scenes, cl)
        assert out["gain"] == pytest.approx(lit["est"], abs=1e-12)
        for k in ("lo", "hi", "se", "df", "p", "p_greater", "p_less"):
            assert out[k] == pytest.approx(lit[k], rel=1e-9, abs=1e-12), k
        assert (out["seeds"], out["clusters"]) == (lit["seeds"], lit["clusters"])
        assert out["method"] == ("cluster_t" if n_seeds == 1 else "crossed_t")
        # compare: the same numbers for every metric, the test named after the model
        c = stats.compare(a, b, scenes, "IR", clusters=cl)
        assert c == {**out, "test": out["method"]}


@pytest.mark.parametrize("n_seeds", [1, 3])
def test_cell_interval_matches_literal_model(n_seeds):
    rng = np.random.default_rng(20 + n_seeds)
    v, scenes = _data(rng, n_seeds=n_seeds)
    clusters = _clustered(scenes)
    ci = stats.bootstrap_ci(v, scenes, clusters=clusters, level=0.9)
    lit = literal_model(v, None, scenes, clusters, level=0.9)
    assert ci["mean"] == pytest.approx(literal_macro(v, scenes), abs=1e-12)
    for k in ("lo", "hi", "se", "df"):
        assert ci[k] == pytest.approx(lit[k], rel=1e-9), k
    assert set(ci) == {"mean", "lo", "hi", "se", "df", "method", "seeds", "clusters"}


def test_hand_example_one_seed():
    # one seed, one scene, 3 clusters {0, 1}, {2, 3}, {4}: d = 0.1, 0.3, 0.0, 0.2, 0.4
    a = np.zeros(5)
    b = np.array([0.1, 0.3, 0.0, 0.2, 0.4])
    out = stats.compare(a, b, ["s"] * 5, "RR", clusters=["x", "x", "y", "y", "z"])
    # mean 0.2; E_k = sum over k of (d - 0.2) / 5: 0.0, -0.04, 0.04; V = 3/2 * 0.0032
    se = math.sqrt(1.5 * 0.0032)
    assert out["gain"] == pytest.approx(0.2) and out["se"] == pytest.approx(se)
    assert out["df"] == 2.0 and out["clusters"] == 3 and out["seeds"] == 1
    assert out["hi"] == pytest.approx(0.2 + 4.302652729911275 * se)
    assert out["p"] == pytest.approx(2 * (1 - __import__("scipy").stats.t.cdf(0.2 / se, 2)))
    assert out["p"] == pytest.approx(2 * min(out["p_greater"], out["p_less"]))
    assert stats.p_one_sided(out, +0.5) == out["p_greater"]
    assert stats.p_one_sided(out, -0.5) == out["p_less"]
    assert stats.p_one_sided(out, 0.0) == out["p"] == stats.p_one_sided(out, math.nan)


def test_two_seeds_hand_example_of_the_seed_term():
    # 2 seeds, 4 pairs each its own cluster, seed gains 0.1 and 0.3 from constant shifts:
    # no within-scene residual (V_K = V_SK = 0), V_S = var([0.1, 0.3]) / 2 = 0.01, df = 1
    a = np.zeros((2, 4))
    b = np.array([[0.1] * 4, [0.3] * 4])
    out = stats.paired_bootstrap(a, b, ["s"] * 4)
    assert out["gain"] == pytest.approx(0.2) and out["se"] == pytest.approx(0.1)
    assert out["df"] == pytest.approx(1.0)
    assert out["lo"] == pytest.approx(0.2 - 12.706204736174698 * 0.1)


def test_identical_shifted_constant_and_missing():
    rng = np.random.default_rng(1)
    a, scenes = _data(rng, nan_frac=0.1)
    out = stats.paired_bootstrap(a, a.copy(), scenes)
    assert (out["gain"], out["lo"], out["hi"], out["se"], out["p"]) == (0.0, 0.0, 0.0, 0.0, 1.0)
    assert out["p_greater"] == out["p_less"] == 1.0
    out = stats.paired_bootstrap(a[0], a[0] + 0.1, scenes)
    assert out["gain"] == pytest.approx(0.1, abs=1e-12)
    assert out["lo"] == pytest.approx(0.1, abs=1e-12) and out["hi"] == pytest.approx(0.1, abs=1e-12)
    assert out["p"] < 1e-9 and out["p_greater"] < 1e-9
    # constant within scenes: nothing varies within a scene, zero width
    sc = ["a"] * 10 + ["b"] * 5
    ci = stats.bootstrap_ci([0.2] * 10 + [0.8] * 5, sc)
    assert ci["mean"] == pytest.approx(0.5) and ci["se"] == pytest.approx(0.0, abs=1e-15)
    assert ci["lo"] == pytest.approx(0.5) and ci["hi"] == pytest.approx(0.5)
    # nothing finite; no scene with two clusters: no interval
    assert math.isnan(stats.bootstrap_ci(np.full(15, np.nan), sc)["lo"])
    one = stats.bootstrap_ci(rng.uniform(size=15), sc, clusters=sc)
    assert math.isnan(one["lo"]) and math.isnan(one["se"]) and not math.isnan(one["mean"])
    with pytest.raises(ValueError, match="shape"):
        stats.paired_bootstrap(a, a[0], scenes)
    with pytest.raises(ValueError, match="cluster labels"):
        stats.bootstrap_ci(np.ones(15), sc, clusters=["x"] * 3)
    with pytest.raises(ValueError):
        stats.bootstrap_ci(np.ones(15), sc, n_boot=0)
    with pytest.raises(ValueError):
        stats.bootstrap_ci(np.ones(15), sc, level=1.0)


def test_clusters_widen_and_are_nested_in_scenes():
    """Pairs that move together in fragments widen the interval against the each-pair-its-own
    default; the same label in two scenes names two clusters."""
    rng = np.random.default_rng(4)
    scenes = np.repeat(["a", "b"], 40)
    clusters = np.array([f"f{i // 4}" for i in range(40)] * 2)
    frag_effect = np.repeat(rng.normal(0, 0.2, 20), 4)
    d = frag_effect + rng.normal(0, 0.02, 80)
    own = stats.paired_bootstrap(np.zeros(80), d, scenes)
    frag = stats.paired_bootstrap(np.zeros(80), d, scenes, clusters=clusters)
    assert frag["clusters"] == 20 and own["clusters"] == 80 and frag["df"] == 18
    assert frag["se"] > 1.5 * own["se"]


def test_seed_variance_widens_the_interval():
    rng = np.random.default_rng(4)
    scenes = np.repeat(["a", "b", "c", "d"], 15)
    base = rng.uniform(0.3, 0.7, len(scenes))
    offsets = np.array([-0.08, -0.03, 0.02, 0.09])
    multi = base[None, :] + offsets[:, None]
    one = stats.bootstrap_ci(base, scenes)
    many = stats.bootstrap_ci(multi, scenes)
    same = stats.bootstrap_ci(np.vstack([base] * 4), scenes)
    assert many["mean"] == pytest.approx(one["mean"] + offsets.mean())
    assert many["se"] > 1.3 * one["se"] and many["df"] < 10
    # identical seeds add nothing
    assert same["se"] == pytest.approx(one["se"], rel=1e-9)


def test_interval_shrinks_like_one_over_sqrt_n():
    rng = np.random.default_rng(2)

    def width(n_per_scene):
        scenes = np.repeat(["a", "b", "c"], n_per_scene)
        ci = stats.bootstrap_ci(rng.uniform(0, 1, len(scenes)), scenes)
        return ci["hi"] - ci["lo"]

    ratio = np.mean([width(20) for _ in range(8)]) / np.mean([width(80) for _ in range(8)])
    assert 1.8 < ratio < 2.2  # 4x the pairs -> about half the width


# --------------------------------------------------------------------------- fragments


def _matr_root(tmp_path):
    """A minimal 2D3D-MATR root: two scenes (7-Scenes- and RGB-D-V2-like names), two images
    sharing one cloud, a third image with its own."""
    import pickle

    entries = []
    for scene, seq in (("chess", "seq-01"), ("rgbd-scenes-v2-scene_01", "seq-01")):
        d = tmp_path / "data" / scene / seq
        d.mkdir(parents=True)
        np.savetxt(tmp_path / "data" / scene / "camera-intrinsics.txt", np.eye(3))
        for c in (0, 1):
            np.save(d / f"cloud_{c:03d}.npy", np.ones((5, 3)))
        for i, c in ((0, 0), (1, 0), (2, 1)):
            for kind in ("color", "depth"):
                (d / f"{kind}_{i:03d}.png").write_bytes(b"")
            entries.append(
                {
                    "scene_name": scene,
                    "image_file": f"{scene}/{seq}/color_{i:03d}.png",
                    "depth_file": f"{scene}/{seq}/depth_{i:03d}.png",
                    "cloud_file": f"{scene}/{seq}/cloud_{c:03d}.npy",
                    "overlap": 0.9,
                    "cloud_to_image": np.eye(4),
                }
            )
    (tmp_path / "metadata").mkdir()
    with open(tmp_path / "metadata" / "test-full.pkl", "wb") as f:
        pickle.dump(entries, f)
    return tmp_path


def test_fragment_of_real_pair_ids_of_every_reader(tmp_path):
    """Pair ids as the readers form them: our index for each format (fragment = the cloud
    file's stem), 2D3D-MATR's metadata (fragment = the cloud's stem), unknown ids."""
    from pathlib import Path

    from oca_bench.data.formats import matr_pkl
    from oca_bench.data.pairs import PairParams, build_pair_index
    from oca_bench.data.synthetic import generator as synthetic

    params = PairParams(
        fragment_frames=4,
        fragment_voxel_m=0.04,
        image_stride=1,
        max_image_offset=3,
        overlap_threshold=0.3,
        max_pairs_per_fragment=3,
        min_fragment_points=50,
    )
    for fmt in ("seven_scenes", "tum", "scannet", "rgbd_v2"):
        root = tmp_path / fmt
        synthetic.generate(
            root,
            fmt,
            domain="seven_scenes_like",
            scenes=1,
            frames=12,
            seed=3,
            image_hw=(24, 32),
            sequences_per_scene=1,
        )
        recs = build_pair_index(fmt, root, params=params, cache_dir=tmp_path / "cache")["records"]
        assert len(recs) >= 4 and len({r["cloud_file"] for r in recs}) < len(recs), fmt
        for r in recs:
            assert stats.fragment_of(r["pair_id"]) == Path(r["cloud_file"]).stem, r["pair_id"]
    recs = matr_pkl.read_records(_matr_root(tmp_path / "matr"), "test")
    got = [stats.fragment_of(r["pair_id"]) for r in recs]
    assert got == ["cloud_000", "cloud_000", "cloud_001"] * 2
    assert recs[3]["pair_id"] == "rgbd-scenes-v2-scene_01_color_000_cloud_000"
    # literal ids of each format (as printed by the readers on synthetic data)
    assert stats.fragment_of("scene00-seq-01_000004_000000") == "scene00-seq-01_000000"
    tum = "rgbd_dataset_freiburg1_desk_1305031453.359684_1305031452.791720"
    assert stats.fragment_of(tum) == "rgbd_dataset_freiburg1_desk_1305031452.791720"
    assert stats.fragment_of("scene0000_00_11_4") == "scene0000_00_4"
    assert stats.fragment_of("scene_01_00008_00004") == "scene_01_00004"
    # unknown formats: each pair its own cluster
    for pid in ("p7", "toy-3", "seqA3-1", "a_b", "_cloud_1", 12):
        assert stats.fragment_of(pid) == str(pid)
    assert list(stats.fragments_of(["x_1_2", "x_3_2", "q"])) == ["x_2", "x_2", "q"]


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


def test_compare_uses_the_model_for_binary_metrics():
    rng = np.random.default_rng(6)
    scenes = np.repeat(["a", "b", "c"], 20)
    ra = (rng.uniform(size=60) < 0.5).astype(float)
    rb = np.where(rng.uniform(size=60) < 0.3, 1.0, ra)
    out = stats.compare(ra, rb, scenes, "RR")
    assert out["test"] == "cluster_t" and out["p"] == stats.paired_bootstrap(ra, rb, scenes)["p"]
    lit = literal_model(rb, ra, scenes)
    assert out["p"] == pytest.approx(lit["p"], rel=1e-9)
    # NaN in a binary metric is left out as the scene-macro mean leaves it out
    fa, fb = ra.copy(), rb.copy()
    fa[0], fb[1] = np.nan, np.nan
    out = stats.compare(fa, fb, scenes, "FMR")
    assert out["gain"] == pytest.approx(literal_macro(fb, scenes) - literal_macro(fa, scenes))
    assert out["se"] == pytest.approx(literal_model(fb, fa, scenes)["se"], rel=1e-9)
    with pytest.raises(ValueError, match="unknown metric"):
        stats.compare(ra, rb, scenes, "RRE")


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
