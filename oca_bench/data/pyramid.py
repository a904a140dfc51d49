"""Point pyramid for the KPConv backbone, on CPU with numpy and scipy (no compiled extensions).

- :func:`grid_subsample`: voxel barycentres, grid origin ``floor(min / voxel) * voxel``
  (vision3d's grid_subsampling).
- :func:`radius_neighbors`: for each query, the indices of support points within ``radius``,
  sorted by distance, padded with ``len(support)`` and truncated to ``limit`` (vision3d's
  radius_neighbors; a neighbour counts when its distance is strictly below the radius, as
  nanoflann and scipy's ``distance_upper_bound``).
- :func:`build_pyramid`: the four lists of 2D3D-MATR's collate (reference/matr.md 2.3).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def grid_subsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """(N, 3) -> (M, 3) barycentres of the occupied voxels (float32), in voxel-key order."""
    points = np.asarray(points)
    if len(points) == 0:
        return np.zeros((0, 3), np.float32)
    p = points.astype(np.float64)
    origin = np.floor(p.min(0) / voxel_m) * voxel_m
    keys = np.floor((p - origin) / voxel_m).astype(np.int64)
    dims = keys.max(0) + 1
    flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    _, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    out = np.zeros((len(counts), 3), np.float64)
    for d in range(3):
        out[:, d] = np.bincount(inverse, weights=p[:, d], minlength=len(counts))
    return (out / counts[:, None]).astype(np.float32)


def radius_neighbors(
    queries: np.ndarray,
    support: np.ndarray,
    radius: float,
    limit: int | None,
    tree: cKDTree | None = None,
) -> np.ndarray:
    """(Q, 3), (S, 3) -> (Q, k) int64 sorted neighbour indices, padded with S.

    ``limit=None`` keeps every neighbour (k = the largest count, at least 1).
    """
    S = len(support)
    Q = len(queries)
    if Q == 0:
        return np.zeros((0, limit or 1), np.int64)
    if S == 0:
        return np.zeros((Q, limit or 1), np.int64)
    tree = tree if tree is not None else cKDTree(support)
    if limit is None:
        lists = tree.query_ball_point(queries, np.nextafter(radius, 0))
        k = max(1, max(len(x) for x in lists))
        out = np.full((Q, k), S, np.int64)
        for i, idx in enumerate(lists):
            if idx:
                idx = np.asarray(idx, np.int64)
                d = np.sum((support[idx] - queries[i]) ** 2, 1)
                idx = idx[np.argsort(d, kind="stable")]
                out[i, : len(idx)] = idx
        return out
    k = int(limit)
    if k <= 0:
        return np.zeros((Q, 0), np.int64)
    _, idx = tree.query(queries, k=k, distance_upper_bound=radius)
    return np.asarray(idx, np.int64).reshape(Q, k)


def neighbor_counts(queries: np.ndarray, support: np.ndarray, radius: float) -> np.ndarray:
    """(Q,) number of support points within ``radius`` of each query."""
    if len(queries) == 0 or len(support) == 0:
        return np.zeros(len(queries), np.int64)
    r = np.nextafter(radius, 0)  # query_ball_point counts d <= r; we count d < radius
    return np.asarray(cKDTree(support).query_ball_point(queries, r, return_length=True))


def build_pyramid(
    points: np.ndarray,
    num_stages: int,
    base_voxel_m: float,
    radius_factor: float,
    neighbor_limits: list[int] | None,
) -> dict[str, list[np.ndarray]]:
    """2D3D-MATR's graph pyramid (reference/matr.md 2.3).

    Returns ``points_list`` [num_stages x (N_i, 3)] (level 0 = ``points``, level i >= 1 = grid
    subsampling of level i-1 at ``base_voxel_m * 2**i``), ``neighbors_list`` [num_stages x
    (N_i, k_i)] (level i in level i at r_i = base_voxel_m * radius_factor * 2**i),
    ``subsampling_list`` [num_stages-1 x (N_{i+1}, k_i)] (level i+1 in level i at r_i) and
    ``upsampling_list`` [num_stages-1 x (N_i, k_{i+1})] (level i in level i+1 at 2 r_i).
    ``neighbor_limits=None`` keeps all neighbours (used by calibration).
    """
    limits = list(neighbor_limits) if neighbor_limits is not None else [None] * num_stages
    if len(limits) != num_stages:
        raise ValueError(f"neighbor_limits has {len(limits)} entries, expected {num_stages}")
    pts = [np.ascontiguousarray(points, np.float32)]
    for i in range(1, num_stages):
        pts.append(grid_subsample(pts[-1], base_voxel_m * 2**i))
    trees = [cKDTree(p) if len(p) else None for p in pts]
    neighbors, subsampling, upsampling = [], [], []
    for i in range(num_stages):
        r = base_voxel_m * radius_factor * 2**i
        neighbors.append(radius_neighbors(pts[i], pts[i], r, limits[i], trees[i]))
        if i < num_stages - 1:
            subsampling.append(radius_neighbors(pts[i + 1], pts[i], r, limits[i], trees[i]))
            upsampling.append(
                radius_neighbors(pts[i], pts[i + 1], 2 * r, limits[i + 1], trees[i + 1])
            )
    return {
        "points_list": pts,
        "neighbors_list": neighbors,
        "subsampling_list": subsampling,
        "upsampling_list": upsampling,
    }
