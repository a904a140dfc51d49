"""Point pyramid for the KPConv backbone, on CPU (no CUDA).

- :func:`grid_subsample`: voxel barycentres, grid origin ``floor(min / voxel) * voxel``
  (vision3d's grid_subsampling), in voxel-key order.
- :func:`radius_neighbors`: for each query, the indices of support points within ``radius``,
  sorted by distance, padded with ``len(support)`` and truncated to ``limit`` (vision3d's
  radius_neighbors; a neighbour counts when its distance is strictly below the radius, as
  nanoflann and scipy's ``distance_upper_bound``).
- :func:`build_pyramid`: the four lists of 2D3D-MATR's collate (docs/reference.md M2.3).

Two backends give the same lists (:func:`backend` says which one runs):

- ``compiled``: the C++ kernel ``_radius.cpp`` (a grid-bucketed radius search that returns
  each row's nearest ``limit`` as packed keys; numpy then sorts the rows), built by
  ``pip install`` / ``make install``. Every truncated list is one kernel call (``limit=None``,
  calibration, keeps the pair path below). On 30k-point fragments at
  paper settings the pyramid takes about 0.35x the time of the numpy path below
  (``python -m oca_bench.bench data``), which is what brings the collate under its budget of
  150 ms per sample on one core.
- ``numpy``: numpy, scipy and Open3D only, used where the kernel was not built (the build is
  optional, so an install without a C++ compiler still works). The rest of this docstring
  describes it.

How the numpy path computes the lists (``python -m oca_bench.bench data`` times it against
the scipy-only implementation it replaced, ``oca_bench.bench.data.reference_pyramid``):

- per-point searches use Open3D's ``NearestNeighborSearch.hybrid_search`` (batched C++ nanoflann
  radius search, sorted, truncated to the limit; float64, restricted to one thread), about 0.7x
  the time of scipy's ``cKDTree.query(k=limit, distance_upper_bound=r)``;
- ``neighbors`` of a grid-subsampled level (i >= 1): scipy's dual-tree ``cKDTree.query_pairs``
  finds every pair within the radius at once, and :func:`_sorted_rows` sorts them per point
  (grouped by a radix argsort, packed into int64 keys ``(squared distance, index)``, one
  row-wise numpy sort, truncated, padded): about 0.8x the per-point search. Level 0, the input
  cloud, keeps the per-point search: its pairs are not bounded (dense spots), and there the two
  cost about the same;
- ``upsampling[i]`` (level i in level i+1 at r_{i+1} = 2 r_i): the per-point search, which also
  gives the squared distances;
- ``subsampling[i]`` (level i+1 in level i at r_i): no search: the pairs of ``upsampling[i]``
  closer than r_i, transposed and sorted per point (about 0.4-0.6x a search). They are all
  there: a level-i point keeps its ``limit[i+1]`` nearest level-(i+1) points, so it can miss
  one closer than r_i only when all its kept ones are closer than r_i; those points are searched
  again, untruncated.

Distances are float64 throughout (the float32 points converted once per level) and compared
as ``d^2 < r^2`` (the old scipy convention). Neighbours are ordered by squared distance, then
index (Open3D's lists: by distance, equal distances in any order); the packed keys keep the top
52 - ceil(log2(n + 1)) mantissa bits of the squared distance, so two distances equal to ~11
significant digits count as a tie. Ties aside, every list is the literal brute-force one
(tests/data/test_pyramid.py).
"""

from __future__ import annotations

import contextlib
import time

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

try:  # the compiled radius-neighbour kernel (_radius.cpp), built by `pip install`
    from oca_bench.data import _radius
except ImportError:  # not built (no C++ compiler at install time): the numpy / scipy / Open3D path
    _radius = None

# Packed sort keys are non-negative int64 that are sorted as float64 views (numpy's float64 row
# sort is faster than its int64 one), which orders them as integers while every key is a finite,
# normal float64 pattern: the squared-distance bits get one added to the exponent (so no key is
# subnormal, whatever the FPU's denormal mode) and the padding key is the largest finite float64.
_EXPONENT_ONE = 1 << 52
_MAX_FINITE_BITS = 0x7FEFFFFFFFFFFFFF
# grid_subsample counts voxel keys in a dense table while it has at most this many entries per
# point (or 2**16), else it sorts them (np.unique); both give np.unique's keys and inverse
_DENSE_KEYS_PER_POINT = 8


def grid_subsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """(N, 3) -> (M, 3) barycentres of the occupied voxels (float32), in voxel-key order.

    Voxel keys are ``floor((p - origin) / voxel_m)`` per axis, origin = the grid line at or below
    the minimum, flattened row-major; the work is done per coordinate column (numpy's reductions
    over the short axis of an (N, 3) array are slow)."""
    points = np.asarray(points)
    if len(points) == 0:
        return np.zeros((0, 3), np.float32)
    cols = np.ascontiguousarray(points.T, dtype=np.float64)  # (3, N)
    flat, n_keys = None, 1
    for c in cols:
        origin = np.floor(c.min() / voxel_m) * voxel_m
        k = np.floor((c - origin) / voxel_m).astype(np.int64)
        dim = int(k.max()) + 1
        flat = k if flat is None else flat * dim + k
        n_keys *= dim
    n = len(flat)
    if n_keys <= max(_DENSE_KEYS_PER_POINT * n, 1 << 16):
        # the same sorted unique keys and inverse as np.unique, by counting (no sort)
        counts = np.bincount(flat, minlength=n_keys)
        occupied = np.flatnonzero(counts)
        lookup = np.empty(n_keys, np.int64)
        lookup[occupied] = np.arange(len(occupied))
        inverse = lookup[flat]
        counts = counts[occupied]
    else:
        inverse, counts = _sorted_groups(flat, n_keys)
    out = np.empty((len(counts), 3), np.float64)
    for d in range(3):
        out[:, d] = np.bincount(inverse, weights=cols[d], minlength=len(counts))
    return (out / counts[:, None]).astype(np.float32)


def _sorted_groups(flat: np.ndarray, n_keys: int) -> tuple[np.ndarray, np.ndarray]:
    """np.unique's ``inverse`` and ``counts`` of non-negative int64 keys below ``n_keys``: one
    sort of ``key << b | position`` where both fit in 63 bits (a plain sort is faster than an
    argsort), else an argsort."""
    n = len(flat)
    bits = max(1, int(n - 1).bit_length())
    if n_keys < (1 << (63 - bits)):
        packed = np.sort((flat << bits) | np.arange(n, dtype=np.int64))
        order, keys = packed & ((1 << bits) - 1), packed >> bits
    else:
        order = np.argsort(flat)
        keys = flat[order]
    start = np.empty(n, bool)
    start[0] = True
    np.not_equal(keys[1:], keys[:-1], out=start[1:])
    group = np.cumsum(start) - 1
    inverse = np.empty(n, np.int64)
    inverse[order] = group
    return inverse, np.bincount(group)


@contextlib.contextmanager
def _open3d_one_thread():
    """Open3D's TBB pool ignores OMP_NUM_THREADS: bound it to the calling thread (the collate
    runs one sample per DataLoader worker) and restore the previous limit."""
    get = getattr(o3d.utility, "get_max_threads", None)
    set_ = getattr(o3d.utility, "set_max_threads", None)
    if get is None or set_ is None:  # older Open3D: no control
        yield
        return
    prev = get()
    if prev != 1:
        set_(1)
    try:
        yield
    finally:
        if prev != 1:
            set_(prev)


def _group_order(rows: np.ndarray, n_rows: int) -> np.ndarray:
    """A stable argsort of ``rows`` (values < n_rows), by numpy's radix sort on 16-bit digits."""
    if n_rows <= 1 << 16:
        return np.argsort(rows.astype(np.uint16), kind="stable")
    order = np.argsort((rows & 0xFFFF).astype(np.uint16), kind="stable")
    high = (rows[order] >> 16).astype(np.uint16 if n_rows <= 1 << 32 else np.int64)
    return order[np.argsort(high, kind="stable")]


def _sorted_rows(
    rows: np.ndarray, cols: np.ndarray, d2: np.ndarray, n_rows: int, limit: int | None, pad: int
) -> np.ndarray:
    """Entries (rows, cols, squared distances) -> (n_rows, k) int64: each row's cols sorted by
    (d2, col), truncated to ``limit`` (None: k = the largest row, at least 1), padded with ``pad``
    (> every col)."""
    bits = max(int(pad).bit_length(), 1)
    mask = (1 << bits) - 1
    fill = ((_MAX_FINITE_BITS >> bits) << bits) | pad
    counts = np.bincount(rows, minlength=n_rows)
    width = int(counts.max()) if len(rows) else 0
    k = max(width, 1) if limit is None else int(limit)
    if k <= 0:
        return np.zeros((n_rows, 0), np.int64)
    keys = ((np.ascontiguousarray(d2, np.float64).view(np.int64) >> bits) << bits) | cols
    keys += _EXPONENT_ONE
    keys = keys[_group_order(rows, n_rows)]
    starts = np.cumsum(counts) - counts
    # one dense (n_rows, width) block sorted row-wise; rows far longer than the average (dense
    # spots of a raw cloud) are cut to `width` here and redone one by one below
    width = max(min(width, 4 * -(-len(keys) // max(n_rows, 1)), 256), k)
    long_rows = np.flatnonzero(counts > width)
    # entry e of row r goes to r * width + (its rank in the row): contiguous, in row order
    slots = np.repeat(np.arange(n_rows, dtype=np.int64) * width - starts, counts)
    slots += np.arange(len(keys), dtype=np.int64)
    dense = np.full(n_rows * width, fill, np.int64)
    if len(long_rows):
        rank = slots - np.repeat(np.arange(n_rows, dtype=np.int64) * width, counts)
        short = rank < width
        dense[slots[short]] = keys[short]
    else:
        dense[slots] = keys
    dense = dense.reshape(n_rows, width)
    dense.view(np.float64).sort(axis=1)  # as integers (see _EXPONENT_ONE)
    out = dense[:, :k] & mask
    for r in long_rows:
        seg = keys[starts[r] : starts[r] + counts[r]]
        seg = np.sort(np.partition(seg, k - 1)[:k]) if len(seg) > k else np.sort(seg)
        out[r] = seg & mask
    return out


def _pair_neighbors(points: np.ndarray, radius: float, limit: int | None) -> np.ndarray:
    """(N, 3) float64 -> (N, k) neighbours of each point among the points (itself included)."""
    n = len(points)
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
    pairs = tree.query_pairs(radius, output_type="ndarray")  # i < j, d <= radius
    i, j = pairs[:, 0], pairs[:, 1]
    x, y, z = (np.ascontiguousarray(points[:, d]) for d in range(3))
    d2 = (x[i] - x[j]) ** 2 + (y[i] - y[j]) ** 2 + (z[i] - z[j]) ** 2
    inside = d2 < radius * radius
    if not inside.all():
        i, j, d2 = i[inside], j[inside], d2[inside]
    own = np.arange(n, dtype=np.int64)
    return _sorted_rows(
        np.concatenate([i, j, own]),
        np.concatenate([j, i, own]),
        np.concatenate([d2, d2, np.zeros(n)]),
        n,
        limit,
        n,
    )


def _hybrid(
    queries: np.ndarray, support: np.ndarray, radius: float, limit: int
) -> tuple[np.ndarray, np.ndarray]:
    """(Q, 3), (S, 3) float64 -> (Q, limit) int64 sorted neighbour indices padded with S, and
    their squared distances (inf at the padding); Open3D's hybrid search on one thread."""
    S = len(support)
    core = o3d.core
    with _open3d_one_thread():
        nns = core.nns.NearestNeighborSearch(core.Tensor.from_numpy(support), core.int64)
        nns.hybrid_index(radius)
        idx, d2, _ = nns.hybrid_search(core.Tensor.from_numpy(queries), radius, limit)
    idx, d2 = idx.numpy(), d2.numpy()
    padded = idx < 0
    np.putmask(idx, padded, S)
    np.putmask(d2, padded, np.inf)
    return idx, d2


def backend() -> str:
    """Which implementation builds the neighbour lists: ``"compiled"`` (the C++ kernel) or
    ``"numpy"`` (numpy, scipy and Open3D; used when the kernel was not built)."""
    return "compiled" if _radius is not None else "numpy"


def _kernel(queries: np.ndarray, support: np.ndarray, radius: float, limit: int) -> np.ndarray:
    """(Q, 3), (S, 3) float64 -> (Q, limit) int64 by the compiled kernel: each row's support
    points with d^2 < radius^2, sorted by (d^2, index) (ties as in :func:`_sorted_rows`),
    truncated to ``limit`` and padded with S. The kernel returns each row's nearest ``limit``
    as packed keys; numpy sorts the rows (its vectorised sort, faster on short rows than a
    per-row sort in C++)."""
    Q, S = len(queries), len(support)
    bits = max(int(S).bit_length(), 1)
    keys = np.empty((Q, limit), np.int64)
    _radius.search(
        np.ascontiguousarray(queries, np.float64),
        np.ascontiguousarray(support, np.float64),
        float(radius),
        int(limit),
        bits,
        keys,
    )
    keys.view(np.float64).sort(axis=1)  # as integers (see _EXPONENT_ONE)
    keys &= (1 << bits) - 1
    return keys


def _ball_pairs(
    tree: cKDTree, support: np.ndarray, queries: np.ndarray, rows: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every (query row, support col, squared distance) with distance strictly below ``radius``
    for the queries ``queries[rows]`` (``tree`` is built on ``support``; its ball query counts
    d <= radius, so the boundary is filtered here)."""
    lists = tree.query_ball_point(queries[rows], radius)
    lengths = np.fromiter((len(x) for x in lists), np.int64, len(rows))
    r = np.repeat(np.asarray(rows, np.int64), lengths)
    c = np.fromiter((j for x in lists for j in x), np.int64, int(lengths.sum()))
    d2 = ((support[c] - queries[r]) ** 2).sum(1)
    inside = d2 < radius * radius
    return r[inside], c[inside], d2[inside]


def _radius_lists(
    queries: np.ndarray, support: np.ndarray, radius: float, limit: int | None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Dispatch of :func:`radius_neighbors` (float64 inputs); also the squared distances when
    ``limit`` is given."""
    Q, S = len(queries), len(support)
    if limit is not None and int(limit) <= 0:
        return np.zeros((Q, 0), np.int64), np.zeros((Q, 0))
    k = int(limit) if limit is not None else 1
    if Q == 0 or S == 0:
        return np.full((Q, k), S, np.int64), np.full((Q, k), np.inf)
    if limit is None:  # all neighbours (calibration-style use): the pairs, sorted per query
        tree = cKDTree(support, balanced_tree=False, compact_nodes=False)
        rows, cols, d2 = _ball_pairs(tree, support, queries, np.arange(Q), radius)
        return _sorted_rows(rows, cols, d2, Q, None, S), None
    if _radius is not None:
        if not radius > 0:
            return np.full((Q, k), S, np.int64), None
        return _kernel(queries, support, radius, k), None
    return _hybrid(queries, support, radius, k)


def _searched_neighbors(points: np.ndarray, radius: float, limit: int | None) -> np.ndarray:
    return _radius_lists(points, points, radius, limit)[0]


def radius_neighbors(
    queries: np.ndarray, support: np.ndarray, radius: float, limit: int | None
) -> np.ndarray:
    """(Q, 3), (S, 3) -> (Q, k) int64 sorted neighbour indices, padded with S.

    ``limit=None`` keeps every neighbour (k = the largest count, at least 1).
    """
    q = np.ascontiguousarray(queries, np.float64).reshape(-1, 3)
    s = np.ascontiguousarray(support, np.float64).reshape(-1, 3)
    return _radius_lists(q, s, float(radius), limit)[0]


def neighbor_counts(queries: np.ndarray, support: np.ndarray, radius: float) -> np.ndarray:
    """(Q,) number of support points within ``radius`` of each query."""
    if len(queries) == 0 or len(support) == 0:
        return np.zeros(len(queries), np.int64)
    r = np.nextafter(radius, 0)  # query_ball_point counts d <= r; we count d < radius
    return np.asarray(cKDTree(support).query_ball_point(queries, r, return_length=True))


def _subsampling_from_upsampling(
    coarse: np.ndarray,
    fine: np.ndarray,
    up_idx: np.ndarray,
    up_d2: np.ndarray,
    radius: float,
    limit: int | None,
) -> np.ndarray:
    """``subsampling[i]`` (coarse points in the fine ones at ``radius`` = r_i) from
    ``upsampling[i]`` (fine in coarse at 2 r_i, with squared distances): module doc."""
    n_fine, n_coarse = len(fine), len(coarse)
    r2 = radius * radius
    near = up_d2 < r2  # a prefix of each (sorted) row
    cols_c, d2 = up_idx[near], up_d2[near]
    rows_f = np.repeat(np.arange(n_fine, dtype=np.int64), np.count_nonzero(near, axis=1))
    if up_idx.shape[1]:  # fine points whose kept list may have cut a neighbour closer than r_i
        full = np.flatnonzero(near[:, -1])
        if len(full):
            keep = ~np.isin(rows_f, full)
            extra_f, extra_c, extra_d2 = _ball_pairs(cKDTree(coarse), coarse, fine, full, radius)
            rows_f = np.concatenate([rows_f[keep], extra_f])
            cols_c = np.concatenate([cols_c[keep], extra_c])
            d2 = np.concatenate([d2[keep], extra_d2])
    return _sorted_rows(cols_c, rows_f, d2, n_coarse, limit, n_fine)


def build_pyramid(
    points: np.ndarray,
    num_stages: int,
    base_voxel_m: float,
    radius_factor: float,
    neighbor_limits: list[int] | None,
    timings: dict[str, float] | None = None,
) -> dict[str, list[np.ndarray]]:
    """2D3D-MATR's graph pyramid (docs/reference.md M2.3).

    Returns ``points_list`` [num_stages x (N_i, 3)] (level 0 = ``points``, level i >= 1 = grid
    subsampling of level i-1 at ``base_voxel_m * 2**i``), ``neighbors_list`` [num_stages x
    (N_i, k_i)] (level i in level i at r_i = base_voxel_m * radius_factor * 2**i),
    ``subsampling_list`` [num_stages-1 x (N_{i+1}, k_i)] (level i+1 in level i at r_i) and
    ``upsampling_list`` [num_stages-1 x (N_i, k_{i+1})] (level i in level i+1 at 2 r_i); int64,
    sorted by distance, padded with the support size. ``neighbor_limits=None`` keeps all
    neighbours (used by calibration). ``timings``, if given, receives the CPU milliseconds of
    each part (``grid_i``, ``neighbors_i``, ``upsampling_i``, ``subsampling_i``).
    """
    limits = list(neighbor_limits) if neighbor_limits is not None else [None] * num_stages
    if len(limits) != num_stages:
        raise ValueError(f"neighbor_limits has {len(limits)} entries, expected {num_stages}")
    clock = CpuClock(timings)
    pts = [np.ascontiguousarray(points, np.float32)]
    for i in range(1, num_stages):
        pts.append(clock(f"grid_{i}", grid_subsample, pts[-1], base_voxel_m * 2**i))
    p64 = [p.astype(np.float64) for p in pts]
    radii = [base_voxel_m * radius_factor * 2**i for i in range(num_stages)]
    neighbors, subsampling, upsampling = [], [], []
    for i in range(num_stages):
        # without the kernel: the pairs of a grid subsample are bounded (at most one point per
        # voxel); those of the input cloud are not (dense spots), so level 0 keeps the
        # per-point, truncated search
        dual = _radius is None and i > 0 and limits[i] is not None and limits[i] > 0
        pairs = len(p64[i]) and (limits[i] is None or dual)
        fn = _pair_neighbors if pairs else _searched_neighbors
        neighbors.append(clock(f"neighbors_{i}", fn, p64[i], radii[i], limits[i]))
    for i in range(num_stages - 1):
        fine, coarse, r = p64[i], p64[i + 1], radii[i]
        up, up_d2 = clock(f"upsampling_{i}", _radius_lists, fine, coarse, 2 * r, limits[i + 1])
        upsampling.append(up)
        if up_d2 is None or up_d2.shape[1] == 0 or not len(fine) or not len(coarse):
            sub = clock(f"subsampling_{i}", _radius_lists, coarse, fine, r, limits[i])[0]
        else:
            sub = clock(
                f"subsampling_{i}",
                _subsampling_from_upsampling,
                coarse,
                fine,
                up,
                up_d2,
                r,
                limits[i],
            )
        subsampling.append(sub)
    return {
        "points_list": pts,
        "neighbors_list": neighbors,
        "subsampling_list": subsampling,
        "upsampling_list": upsampling,
    }


class CpuClock:
    """Calls ``fn(*args)``, adding its CPU milliseconds to ``timings[name]`` when timings is
    a dict."""

    def __init__(self, timings: dict[str, float] | None):
        self.timings = timings

    def __call__(self, name: str, fn, *args):
        if self.timings is None:
            return fn(*args)
        t0 = time.process_time()
        out = fn(*args)
        self.timings[name] = self.timings.get(name, 0.0) + 1e3 * (time.process_time() - t0)
        return out
