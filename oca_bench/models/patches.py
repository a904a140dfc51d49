"""Image patches, point patches and GT patch correspondences (docs/reference.md M2.6-M2.7).

- ``image_patches(image_hw, grid_hw, num_levels, stride)``: level l splits the image into a
  (Gh/2^l) x (Gw/2^l) grid of blocks and keeps every ``stride``-th pixel of a block in each
  direction -> per level an int64 (N_l, P_l) tensor of flat pixel ids ``v * W + u``.
- ``image_node_mask(depth_m, patches)``: (N_img_nodes,) bool, a node is valid when one of its
  kept pixels has depth.
- ``point_to_node_partition(points, nodes, points_per_patch)``: nearest-node assignment; each node
  keeps its ``points_per_patch`` nearest assigned points (padding index N, mask False).
- ``gt_node_correspondences(...)``: image/point node pairs whose patches overlap (both ratios > 0)
  with their overlap ratios; computed per image level. A pixel (with depth) overlaps a point
  patch when the patch point nearest to it in 3D is closer than ``radius_3d`` and its projection
  is closer than ``radius_2d`` px; symmetrically for points. Exactly MATR's per-pair test, but
  computed from the sparse set of pixel-point pairs closer than ``radius_3d`` (a pair of patches
  cannot overlap without such a pair), so no dense (pairs x P x 128) tensor is built. The
  counts per (image node, point node) run compiled (``_gt_nodes.cpp``, in the point backbone's
  extension, on and off with it: ``OCA_BENCH_POINT_OPS=torch``) or in numpy (KD-tree pairs);
  the same pairs and overlaps, except that at exact 3D distance ties the compiled form takes
  the patch's first entry / pixel (MATR's argmin) and numpy the KD-tree's pair order.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch
from scipy.spatial import cKDTree

from oca_bench.models import point_ops
from oca_bench.models.image_pyramid import level_grids


@lru_cache(maxsize=16)
def _image_patches_np(
    image_hw: tuple[int, int], grid_hw: tuple[int, int], num_levels: int, stride: int
) -> tuple[np.ndarray, ...]:
    H, W = image_hw
    out = []
    for gh, gw in level_grids(grid_hw, num_levels):
        if H % gh or W % gw:
            raise ValueError(f"image {H}x{W} is not divisible by the patch grid {gh}x{gw}")
        bh, bw = H // gh, W // gw
        dr, dc = np.arange(0, bh, stride), np.arange(0, bw, stride)
        rows = (np.arange(gh) * bh)[:, None, None, None] + dr[None, None, :, None]  # gh,1,r,1
        cols = (np.arange(gw) * bw)[None, :, None, None] + dc[None, None, None, :]  # 1,gw,1,c
        ids = rows * W + cols  # (gh, gw, r, c)
        out.append(ids.reshape(gh * gw, -1).astype(np.int64))
    return tuple(out)


def image_patches(
    image_hw: tuple[int, int],
    grid_hw: tuple[int, int],
    num_levels: int = 3,
    stride: int = 2,
    device: torch.device | str | None = None,
) -> list[torch.Tensor]:
    """Per level an int64 (N_l, P_l) tensor of flat pixel ids (v * W + u), nodes row-major."""
    arrs = _image_patches_np(
        (int(image_hw[0]), int(image_hw[1])),
        (int(grid_hw[0]), int(grid_hw[1])),
        int(num_levels),
        int(stride),
    )
    return [torch.from_numpy(a).to(device) for a in arrs]


def image_node_mask(depth_m: torch.Tensor, patches: list[torch.Tensor]) -> torch.Tensor:
    """(H, W) depth, per-level (N_l, P_l) pixel ids -> (sum N_l,) bool: a kept pixel has depth."""
    valid = depth_m.reshape(-1) > 0
    return torch.cat([valid[p].any(dim=1) for p in patches])


def point_to_node_partition(
    points: torch.Tensor, nodes: torch.Tensor, points_per_patch: int = 128
) -> dict[str, torch.Tensor]:
    """Assign each point to its nearest node; keep each node's nearest ``points_per_patch``.

    Returns {"node_of_point": (N,) int64, "patch_idx": (Nc, k) int64 padded with N,
    "patch_mask": (Nc, k) bool, "node_size": (Nc,) int64 number of assigned points}.
    """
    N, Nc = points.shape[0], nodes.shape[0]
    k = min(int(points_per_patch), N)
    dev = points.device
    with torch.no_grad():
        dist, node_of_point = torch.cdist(points, nodes).min(dim=1)  # (N,), (N,)
        # order points by (node, distance): sort by distance, then stably by node
        by_dist = dist.argsort()
        order = by_dist[node_of_point[by_dist].argsort(stable=True)]
        node_sorted = node_of_point[order]
        node_size = torch.bincount(node_of_point, minlength=Nc)
        start = torch.cumsum(node_size, 0) - node_size  # first sorted position of each node
        rank = torch.arange(N, device=dev) - start[node_sorted]
        keep = rank < k
        idx_k = torch.full((Nc, k), N, dtype=torch.int64, device=dev)
        idx_k[node_sorted[keep], rank[keep]] = order[keep]
        mask = idx_k < N
    return {
        "node_of_point": node_of_point,
        "patch_idx": idx_k,
        "patch_mask": mask,
        "node_size": node_size,
    }


_SCRATCH: dict[torch.dtype, torch.Tensor] = {}  # per-key slots kept between calls
# the largest key range given one slot per key (8 MB per dtype); larger ranges (scale=paper's
# pixel x node keys run to ~1e8) are numbered by np.unique first
DENSE_KEYS_MAX = 1 << 20


def _slots(n: int, dtype: torch.dtype) -> torch.Tensor:
    """``n`` uninitialised slots of a buffer kept between calls: a fresh (n,) tensor per call
    costs the page faults of its first touch, ~1 ms for the ~700k keys of a scale=cpu pair."""
    buf = _SCRATCH.get(dtype)
    if buf is None or buf.numel() < n:
        # a normal tensor even when made under inference mode (Lightning's test loop), so
        # that training may write into it afterwards
        with torch.inference_mode(False):
            buf = _SCRATCH[dtype] = torch.empty(n, dtype=dtype)
    return buf[:n]


def _nearest_per_key(keys: np.ndarray, dist: np.ndarray, num_keys: int) -> np.ndarray:
    """Per distinct key (ints in [0, num_keys)), the index of its entry with the smallest
    ``dist``, ties to the lowest index: what the first entry per key of a stable sort by
    distance is, in O(n) scatter-min passes instead of sorts. Ascending indices."""
    if len(keys) == 0:
        return np.zeros(0, dtype=np.int64)
    if num_keys > DENSE_KEYS_MAX:  # a large range (scale=paper): its distinct keys numbered
        keys = np.unique(keys, return_inverse=True)[1].reshape(-1)
        num_keys = int(keys.max()) + 1
    k, d = torch.from_numpy(keys), torch.from_numpy(dist)
    # one slot per key, only the keys present initialised (every slot read is one written)
    dmin = _slots(num_keys, d.dtype).index_fill_(0, k, float("inf"))
    dmin.scatter_reduce_(0, k, d, "amin")
    pos = torch.arange(len(k))
    cand = d == dmin[k]
    first = _slots(num_keys, torch.int64).index_fill_(0, k, len(k))
    first.scatter_reduce_(0, k[cand], pos[cand], "amin")
    return torch.nonzero(first[k] == pos)[:, 0].numpy()


def _coarsens(fine: np.ndarray, coarse: np.ndarray) -> bool:
    """Whether the level with node ``coarse`` per pixel keeps exactly the pixels of the level
    with ``fine`` (-1 = not kept) and puts all pixels of one fine node into one coarse node."""
    kept = fine >= 0
    if not np.array_equal(kept, coarse >= 0):
        return False
    parent = np.full(int(fine.max(initial=-1)) + 1, -1, dtype=np.int64)
    parent[fine[kept]] = coarse[kept]
    return bool(np.array_equal(parent[fine[kept]], coarse[kept]))


def _use_kernel() -> bool:
    """Whether the compiled overlap counts run: built into the point backbone's extension and
    not turned off with it (``OCA_BENCH_POINT_OPS=torch``: ``point_ops.compiled``)."""
    return point_ops.compiled() and hasattr(point_ops._point_ops, "gt_node_counts")


def _counts_compiled(
    pix_cam, pix_uv, q_cam, q_uv, q_node, Nc, level_nodes, sizes, radius_3d, radius_2d
):
    """:func:`_counts_numpy` by the compiled kernel (``_gt_nodes.cpp``): the same counts, with
    exact 3D distance ties going to the lower entry / pixel index (MATR's argmin over a patch)
    where the numpy form takes the KD-tree's pair order."""
    f64 = [np.ascontiguousarray(a, dtype=np.float64) for a in (pix_cam, pix_uv, q_cam, q_uv)]
    q_node = np.ascontiguousarray(q_node, dtype=np.int64)
    nodes = np.ascontiguousarray(np.stack(level_nodes), dtype=np.int64)  # (L, P)
    n_l = np.array(sizes, dtype=np.int64)
    total = int(n_l.sum()) * Nc
    cnt_i, cnt_p = np.empty(total, np.int64), np.empty(total, np.int64)
    ptr = [a.ctypes.data for a in f64]
    point_ops._point_ops.gt_node_counts(
        ptr[0],
        ptr[1],
        len(pix_cam),
        ptr[2],
        ptr[3],
        q_node.ctypes.data,
        len(q_cam),
        Nc,
        len(level_nodes),
        nodes.ctypes.data,
        n_l.ctypes.data,
        float(radius_3d),
        float(radius_2d),
        cnt_i.ctypes.data,
        cnt_p.ctypes.data,
    )
    bounds = np.concatenate([[0], np.cumsum(n_l * Nc)])
    return [(cnt_i[a:b], cnt_p[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]


def _counts_numpy(
    pix_cam, pix_uv, q_cam, q_uv, q_node, Nc, level_nodes, sizes, radius_3d, radius_2d
):
    """Per level, the dense (n_l * Nc,) overlap counts cnt_i (pixels of image node a whose
    nearest entry of point node b passes both radii) and cnt_p (entries of point node b whose
    nearest pixel of image node a passes both), row-major (a, b); ``level_nodes``: per level the
    image node of each pixel (-1 = not kept), ``sizes`` the levels' node counts n_l. From the
    sparse pixel-entry pairs closer than ``radius_3d`` (a KD-tree), nearest entries by
    :func:`_nearest_per_key`."""

    def zeros(n_l: int) -> tuple[np.ndarray, np.ndarray]:  # a level without pairs
        return np.zeros(n_l * Nc, np.int64), np.zeros(n_l * Nc, np.int64)

    pairs = cKDTree(pix_cam).sparse_distance_matrix(
        cKDTree(q_cam), radius_3d, output_type="ndarray"
    )
    pi_all, qi_all, d_all = pairs["i"], pairs["j"], pairs["v"]
    keep = d_all < radius_3d
    pi_all, qi_all, d_all = pi_all[keep], qi_all[keep], d_all[keep]
    if len(pi_all) == 0:
        return [zeros(n_l) for n_l in sizes]
    diff = pix_uv[pi_all] - q_uv[qi_all]
    d2_all = np.sqrt(diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1])  # = linalg.norm's
    pcd_node_all = q_node[qi_all]
    # pixel side, the same at every level: the nearest point of each point patch for every
    # pixel (a level keeps a pixel or not, so its nearest entry per key is the level's too)
    first = _nearest_per_key(pi_all * Nc + pcd_node_all, d_all, len(pix_cam) * Nc)
    first = first[d2_all[first] < radius_2d]
    ok_pixel, ok_pcd_node = pi_all[first], pcd_node_all[first]
    out = []
    prev = None  # the previous level's node of every valid pixel and its nearest entries
    for node_of_pix, n_l in zip(level_nodes, sizes):
        img_node_all = node_of_pix[pi_all]
        at_level = img_node_all >= 0
        if not at_level.any():
            prev = None
            out.append(zeros(n_l))
            continue
        a_ok = node_of_pix[ok_pixel]
        m = a_ok >= 0
        cnt_i = np.bincount(a_ok[m] * Nc + ok_pcd_node[m], minlength=n_l * Nc)
        # point side: nearest pixel of each image patch for every point. Where this level
        # keeps the previous one's pixels and each of its nodes is a union of previous nodes
        # (the usual pyramid), a point's nearest pixel in a node is the nearest among its
        # nearest pixels in those nodes: only the previous level's winners are candidates
        # (entry indices ascending, so ties still go to the lowest entry)
        if prev is not None and _coarsens(prev[0], node_of_pix):
            cand = prev[1]
        else:
            cand = np.flatnonzero(at_level)
        nearest = cand[
            _nearest_per_key(qi_all[cand] * n_l + img_node_all[cand], d_all[cand], len(q_cam) * n_l)
        ]
        prev = (node_of_pix, nearest)
        sel = nearest[d2_all[nearest] < radius_2d]
        cnt_p = np.bincount(img_node_all[sel] * Nc + pcd_node_all[sel], minlength=n_l * Nc)
        out.append((cnt_i, cnt_p))
    return out


def gt_node_correspondences(
    patches: list[torch.Tensor],
    depth_m: torch.Tensor,
    K: torch.Tensor,
    points: torch.Tensor,
    patch_idx: torch.Tensor,
    patch_mask: torch.Tensor,
    pcd_node_mask: torch.Tensor,
    T_cam_cloud: torch.Tensor,
    radius_3d: float = 0.0375,
    radius_2d: float = 8.0,
) -> dict[str, torch.Tensor]:
    """Ground-truth image-node / point-node pairs with both overlap ratios > 0.

    Args:
        patches: per level (N_l, P_l) flat pixel ids (``image_patches``); global image node ids
            are level offsets + row in the level.
        depth_m: (H, W) metres, 0 = invalid. K: (3, 3). points: (N, 3) cloud frame.
        patch_idx / patch_mask: (Nc, k) point patches; pcd_node_mask: (Nc,) valid point nodes.
        T_cam_cloud: (4, 4) ground truth.
    Returns (device of ``points``): {"img_idx": (G,) int64 global image node ids, "pcd_idx": (G,)
        int64, "overlap_img": (G,), "overlap_pcd": (G,), "overlap_min": (G,), "overlap_max": (G,)}
        sorted by (img_idx, pcd_idx).
    """
    device = points.device
    H, W = depth_m.shape[-2:]
    depth = depth_m.detach().reshape(-1).cpu().double().numpy()
    Kn = K.detach().cpu().double().numpy()
    T = T_cam_cloud.detach().cpu().double().numpy()
    pts = points.detach().cpu().double().numpy()
    pidx = patch_idx.detach().cpu().numpy()
    pmask = patch_mask.detach().cpu().numpy() & pcd_node_mask.detach().cpu().numpy()[:, None]
    Nc = pidx.shape[0]

    # valid patch points in the camera frame with their node and projection
    node_rows, slot = np.nonzero(pmask)
    q_ids = pidx[node_rows, slot]
    q_cam = pts[q_ids] @ T[:3, :3].T + T[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        q_uv = q_cam[:, :2] / q_cam[:, 2:3] * Kn[[0, 1], [0, 1]] + Kn[[0, 1], [2, 2]]
    q_uv[q_cam[:, 2] <= 0] = np.inf
    valid_points_per_node = np.bincount(node_rows, minlength=Nc)

    empty = {
        k: torch.zeros(0, dtype=torch.int64 if k.endswith("idx") else torch.float32, device=device)
        for k in ("img_idx", "pcd_idx", "overlap_img", "overlap_pcd", "overlap_min", "overlap_max")
    }
    if len(q_ids) == 0:
        return empty

    patches_np = [p.detach().cpu().numpy() for p in patches]
    offsets = np.cumsum([0] + [len(p) for p in patches_np])
    # every kept pixel with depth (levels usually keep the same pixels), searched once
    kept = np.zeros(H * W, dtype=bool)  # np.unique of the kept ids, by a mask of the image
    for p in patches_np:
        kept[p.reshape(-1)] = True
    flat = np.flatnonzero(kept)
    z = depth[flat]
    flat, z = flat[z > 0], z[z > 0]
    if len(flat) == 0:
        return empty
    u, v = (flat % W).astype(np.float64), (flat // W).astype(np.float64)
    pix_cam = np.stack([(u - Kn[0, 2]) * z / Kn[0, 0], (v - Kn[1, 2]) * z / Kn[1, 1], z], axis=1)
    pix_uv = np.stack([u, v], axis=1)
    level_nodes = []  # per level: the image node of every valid pixel (-1 = not kept there)
    for pl in patches_np:
        node_lookup = np.full(H * W, -1, dtype=np.int64)
        node_lookup[pl.reshape(-1)] = np.repeat(np.arange(pl.shape[0]), pl.shape[1])
        level_nodes.append(node_lookup[flat])
    count = _counts_compiled if _use_kernel() else _counts_numpy
    sizes = [len(p) for p in patches_np]
    counts = count(
        pix_cam, pix_uv, q_cam, q_uv, node_rows, Nc, level_nodes, sizes, radius_3d, radius_2d
    )
    out_img, out_pcd, out_oi, out_op = [], [], [], []
    for level, (node_of_pix, (cnt_i, cnt_p)) in enumerate(zip(level_nodes, counts)):
        valid = node_of_pix[node_of_pix >= 0]
        valid_pixels_per_node = np.bincount(valid, minlength=sizes[level])
        keys = np.flatnonzero((cnt_i > 0) & (cnt_p > 0))  # ascending, as intersect1d's
        a, b = keys // Nc, keys % Nc
        out_img.append(offsets[level] + a)
        out_pcd.append(b)
        out_oi.append(cnt_i[keys] / valid_pixels_per_node[a])
        out_op.append(cnt_p[keys] / valid_points_per_node[b])
    if not out_img or sum(len(x) for x in out_img) == 0:
        return empty
    oi = torch.from_numpy(np.concatenate(out_oi)).float().to(device)
    op = torch.from_numpy(np.concatenate(out_op)).float().to(device)
    return {
        "img_idx": torch.from_numpy(np.concatenate(out_img).astype(np.int64)).to(device),
        "pcd_idx": torch.from_numpy(np.concatenate(out_pcd).astype(np.int64)).to(device),
        "overlap_img": oi,
        "overlap_pcd": op,
        "overlap_min": torch.minimum(oi, op),
        "overlap_max": torch.maximum(oi, op),
    }
