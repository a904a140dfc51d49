"""The compiled radius-neighbour kernel (oca_bench/data/_radius.cpp) against a literal
brute force: exact lists, ordered by (squared distance, index)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from oca_bench.data import point_pyramid as pyramid

kernel = pyramid._radius
needs_kernel = pytest.mark.skipif(kernel is None, reason="the compiled kernel is not built")


def literal(q, s, r, limit):
    """Row i: the support indices with d2 < r^2, ordered by (d2, index), first ``limit``, padded
    with len(s); d2 as ((s - q) ** 2).sum(1) in float64."""
    out = np.full((len(q), limit), len(s), np.int64)
    for i, x in enumerate(q):
        d2 = ((s - x) ** 2).sum(1) if len(s) else np.zeros(0)
        order = [j for j in np.lexsort((np.arange(len(s)), d2)) if d2[j] < r * r][:limit]
        out[i, : len(order)] = order
    return out


def kernel_lists(q, s, r, limit):
    return pyramid._kernel(np.asarray(q, np.float64), np.asarray(s, np.float64), r, limit)


@needs_kernel
@pytest.mark.parametrize("seed", range(12))
def test_kernel_matches_literal_on_random_clouds(seed):
    rng = np.random.default_rng(seed)
    extent = rng.random(3) * 3 + 0.01
    s = rng.random((int(rng.integers(1, 500)), 3)) * extent + rng.normal(0, 100, 3)
    # queries inside, around and far outside the support's box
    q = s.min(0) + (rng.random((int(rng.integers(1, 200)), 3)) * 1.4 - 0.2) * extent
    m = min(5, len(q) - 1, len(s))
    q[:m] = s[:m]
    q[-1] = s.max(0) + 50
    r = float(rng.random() * 0.6 + 0.01)
    limit = int(rng.integers(1, 60))
    np.testing.assert_array_equal(kernel_lists(q, s, r, limit), literal(q, s, r, limit))


@needs_kernel
def test_kernel_ties_duplicates_and_boundary():
    """Equal distances are ordered by index; a point exactly at the radius is out."""
    s = np.repeat(np.array([[0.0, 0.0, 0.0], [0.25, 0.0, 0.0], [0.0, 0.5, 0.0]]), 4, axis=0)
    q = np.array([[0.0, 0.0, 0.0], [0.125, 0.0, 0.0], [0.0, 0.0, 0.5]])
    got = kernel_lists(q, s, 0.5, 10)
    np.testing.assert_array_equal(got, literal(q, s, 0.5, 10))
    assert 8 not in got[0]  # (0, 0.5, 0) is at exactly 0.5 from the first query
    np.testing.assert_array_equal(got[1, :8], [0, 1, 2, 3, 4, 5, 6, 7])


@needs_kernel
def test_kernel_sparse_wide_cloud_coarsens_its_grid():
    """Points spread over kilometres: the grid's cells grow beyond the radius to bound the
    table; the lists stay exact."""
    rng = np.random.default_rng(3)
    s = np.vstack([rng.random((300, 3)) * 2000, rng.random((200, 3)) * 0.5])
    q = np.vstack([s[::7], rng.random((50, 3)) * 0.6])
    np.testing.assert_array_equal(kernel_lists(q, s, 0.1, 8), literal(q, s, 0.1, 8))


@needs_kernel
def test_kernel_non_finite_points_are_nobodys_neighbours():
    rng = np.random.default_rng(4)
    s = rng.random((100, 3))
    s[[3, 50]] = np.nan
    s[7, 1] = np.inf
    q = rng.random((40, 3))
    q[5] = np.nan
    got = kernel_lists(q, s, 0.3, 20)
    finite = np.isfinite(s).all(1)
    want = literal(q, np.where(finite[:, None], s, 1e9), 0.3, 20)
    want[5] = len(s)
    np.testing.assert_array_equal(got, want)
    assert not np.isin(got, [3, 7, 50]).any()


@needs_kernel
def test_kernel_empty_inputs_and_bad_buffers():
    s = np.random.default_rng(5).random((10, 3))
    assert kernel_lists(np.zeros((0, 3)), s, 0.2, 4).shape == (0, 4)
    np.testing.assert_array_equal(kernel_lists(s, np.zeros((0, 3)), 0.2, 3), np.zeros((10, 3)))
    out = np.empty((10, 3), np.int64)
    with pytest.raises(ValueError, match="out has"):
        kernel.search(s, s, 0.2, 4, 4, out)
    with pytest.raises(ValueError, match="radius"):
        kernel.search(s, s, -1.0, 3, 4, out)
    with pytest.raises(ValueError, match="2\\*\\*bits"):
        kernel.search(s, s, 0.2, 3, 2, out)  # 10 support points need 4 bits
    wide = np.array([[-1e308, 0.0, 0.0], [1e308, 0.0, 0.0]])
    with pytest.raises(ValueError, match="float64 range"):
        kernel_lists(wide, wide, 0.2, 2)


@needs_kernel
def test_both_backends_build_the_same_pyramid(monkeypatch):
    """A surface-like cloud at paper-like density: the compiled and the numpy lists agree."""
    rng = np.random.default_rng(6)
    u, v = rng.random((2, 6000))
    pts = np.stack([u, v, 0.1 * np.sin(6 * u) + 0.002 * rng.normal(size=u.shape)], 1) * 1.5
    pts = pts.astype(np.float32)
    limits = [60, 30, 30, 30]
    compiled = pyramid.build_pyramid(pts, 4, 0.025, 2.5, limits)
    monkeypatch.setattr(pyramid, "_radius", None)
    numpy_path = pyramid.build_pyramid(pts, 4, 0.025, 2.5, limits)
    for key in compiled:
        for a, b in zip(compiled[key], numpy_path[key]):
            np.testing.assert_array_equal(a, b)


def test_kernel_is_built_where_a_compiler_is():
    """`pip install` builds the kernel (optional, so an install without a C++ compiler still
    succeeds); with a compiler on PATH a missing kernel means a broken build."""
    if not any(shutil.which(c) for c in ("c++", "g++", "clang++")):
        pytest.skip("no C++ compiler on PATH")
    assert kernel is not None, "oca_bench.data._radius is not built: run `make install`"
    assert pyramid.backend() == "compiled"
