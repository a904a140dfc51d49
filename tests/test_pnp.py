"""geometry.pnp_ransac: every method recovers a pose, is deterministic per seed, fails cleanly."""

import numpy as np
import pytest

from oca_bench import geometry, metrics
from oca_bench.bench.pnp import K_CPU, parse_method, synthetic_pair

SPECS = [(m, r) for m in geometry.PNP_METHODS for r in (False, True)]


def _pair(ratio: float, seed: int = 0, **kw) -> dict:
    return synthetic_pair(np.random.default_rng(seed), ratio, **kw)


def _call(pair: dict, method: str, refine: bool, seed: int = 0, iterations: int = 1000):
    return geometry.pnp_ransac(
        pair["pts"],
        pair["uv"],
        pair["K"],
        iterations=iterations,
        reprojection_px=4.0,
        seed=seed,
        method=method,
        scores=pair["scores"],
        refine=refine,
    )


@pytest.mark.parametrize("method,refine", SPECS)
def test_recovers_pose_at_high_inlier_ratio(method, refine):
    for seed in range(3):
        pair = _pair(0.5, seed)
        T = _call(pair, method, refine)
        assert T is not None and geometry.is_rigid(T)
        assert metrics.rmse_m(pair["cloud"], pair["T_gt"], T) < 0.05
        assert geometry.rre_deg(pair["T_gt"][:3, :3], T[:3, :3]) < 3.0


@pytest.mark.parametrize("method,refine", SPECS)
def test_noise_free_is_exact(method, refine):
    pair = _pair(0.6, 7, noise_px=0.0)
    T = _call(pair, method, refine)
    assert T is not None
    assert metrics.rmse_m(pair["cloud"], pair["T_gt"], T) < 1e-3


@pytest.mark.parametrize("method,refine", SPECS)
def test_deterministic_per_seed(method, refine):
    pair = _pair(0.15, 3)  # low enough that the sample sequence matters
    a = _call(pair, method, refine, seed=5)
    b = _call(pair, method, refine, seed=5)
    assert (a is None and b is None) or np.array_equal(a, b)


@pytest.mark.parametrize("method", geometry.PNP_METHODS)
def test_too_few_or_mismatched_correspondences(method):
    pair = _pair(1.0, 1)
    kw = {"method": method, "scores": pair["scores"][:3]}
    assert geometry.pnp_ransac(pair["pts"][:3], pair["uv"][:3], K_CPU, **kw) is None
    assert (
        geometry.pnp_ransac(
            np.zeros((0, 3)), np.zeros((0, 2)), K_CPU, method=method, scores=np.zeros(0)
        )
        is None
    )
    assert (
        geometry.pnp_ransac(
            pair["pts"][:10], pair["uv"][:9], K_CPU, method=method, scores=pair["scores"][:9]
        )
        is None
    )


@pytest.mark.parametrize("method", geometry.PNP_METHODS)
def test_all_outliers_fail(method):
    """No inliers: like the current function, a method may return a pose fitted to a few
    chance inliers (OpenCV only returns None when no sample gives a model), but never one that
    registers (RMSE over the scene points of the pair >= 0.1 m)."""
    for seed in range(3):
        pair = _pair(0.0, seed)  # outliers: scene points at the wrong pixels
        T = _call(pair, method, True)
        assert T is None or metrics.rmse_m(pair["pts"], pair["T_gt"], T) > 0.1


def test_degenerate_input_returns_none():
    """All points identical: no pose; never an exception, never a non-finite transform."""
    pts = np.ones((20, 3))
    uv = np.full((20, 2), 50.0)
    for method in geometry.PNP_METHODS:
        T = geometry.pnp_ransac(pts, uv, K_CPU, 1000, method=method, scores=np.zeros(20))
        assert T is None or np.all(np.isfinite(T))


def test_argument_errors():
    pair = _pair(0.5)
    with pytest.raises(ValueError, match="unknown method"):
        geometry.pnp_ransac(pair["pts"], pair["uv"], K_CPU, method="lmeds")
    with pytest.raises(ValueError, match="needs scores"):
        geometry.pnp_ransac(pair["pts"], pair["uv"], K_CPU, method="prosac")


def test_default_is_unchanged_opencv_ransac():
    """method='ransac' without refine is the call every config makes today."""
    import cv2

    pair = _pair(0.3, 4)
    cv2.setRNGSeed(0)
    ok, rvec, tvec, _ = cv2.solvePnPRansac(
        pair["pts"],
        pair["uv"],
        K_CPU,
        np.zeros(4),
        iterationsCount=5000,
        reprojectionError=4.0,
        confidence=0.99,
        flags=cv2.SOLVEPNP_P3P,
    )
    assert ok
    T = geometry.pnp_ransac(pair["pts"], pair["uv"], K_CPU, iterations=5000, reprojection_px=4.0)
    np.testing.assert_array_equal(T[:3, 3], tvec.reshape(3))
    np.testing.assert_array_equal(T[:3, :3], cv2.Rodrigues(rvec)[0])


def test_refine_never_raises_the_truncated_cost():
    pair = _pair(0.3, 9)
    T0 = _call(pair, "usac", False)
    T1 = _call(pair, "usac", True)

    def cost(T):
        e = geometry.reprojection_errors(pair["pts"], pair["uv"], K_CPU, T)
        return float(np.sum(np.minimum(e, 4.0) ** 2))

    assert cost(T1) <= cost(T0) + 1e-9


def test_bench_method_specs():
    assert parse_method("usac+lm@2000", 5000) == {
        "method": "usac",
        "refine": True,
        "iterations": 2000,
    }
    assert parse_method("ransac", 5000) == {"method": "ransac", "refine": False, "iterations": 5000}
    with pytest.raises(SystemExit):
        parse_method("usac+foo", 5000)


def test_bench_run_trials_and_real_roundtrip(tmp_path):
    from oca_bench.bench.pnp import dump_pairs, load_real, run_trials

    pairs = [_pair(0.5, s) for s in range(3)]
    path = dump_pairs(tmp_path / "pairs.npz", pairs)
    back = load_real(path)
    assert len(back) == 3 and np.array_equal(back[1]["uv"], pairs[1]["uv"])
    res = run_trials(back, ["ransac", "usac+lm@500"], 500, 4.0, 0.99)
    assert set(res) == {"ransac", "usac+lm@500"}
    assert res["ransac"]["success"] == 1.0 and res["usac+lm@500"]["success"] == 1.0
    assert res["ransac"]["time_ratio_vs_first"] == 1.0
