"""Test helper: a tiny analytic scene -> one batch in the data->model contract.

The scene is the inside of a textured box room with boxes in it, ray-cast exactly: the image
and its depth come from camera 1, the point cloud is the back-projected depth of a nearby
camera 2 (in camera 2's frame), so ``T_cam_cloud = T_cam1_world @ T_world_cam2``. GT
pixel-point pairs are mutual 3D nearest neighbours (< ``radius_3d`` and < ``radius_2d`` px),
as docs/reference.md M1.3.

The batch is collated by the data layer itself (:class:`oca_bench.data.collate.PyramidCollate`,
i.e. :func:`oca_bench.data.point_pyramid.build_pyramid`); only the neighbour limits are the
toy's own: with one sample there is no dataset to calibrate on, so each level's limit is the
0.8 quantile (ceil) of its radius-neighbour counts (:func:`toy_neighbor_limits`).

- ``toy_batch(seed, image_hw, max_points, ...) -> dict``: torch tensors as PyramidCollate's.
- ``scale_config(name)`` / ``skeleton_kwargs(name)`` / ``toy_batch_for_scale(name, seed)``:
  sized by the composed ``scale=<name>`` (:func:`oca_bench.bench.scale_config`: Hydra's
  compose, so the scale's recipe is merged in as an experiment sees it).

Benchmarks use real synthetic pairs instead (:mod:`oca_bench.data.sample`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from oca_bench.bench import scale_config
from oca_bench.data.collate import PyramidCollate
from oca_bench.data.point_pyramid import grid_subsample, neighbor_counts
from oca_bench.geometry import axis_angle_to_R, back_project, invert_T, make_T

ROOM = (np.array([-2.0, -1.2, -1.5]), np.array([2.0, 1.4, 3.0]))
NUM_STAGES = 4


def _make_boxes(n: int = 70, seed: int = 1234) -> list[tuple[np.ndarray, np.ndarray]]:
    """Two big boxes plus ``n`` small ones on the walls, floor and ceiling (fixed layout), so
    that the geometry is distinctive almost everywhere (constant point features!)."""
    rng = np.random.default_rng(seed)
    boxes = [
        (np.array([-0.7, 0.3, 1.2]), np.array([0.1, 1.4, 1.9])),
        (np.array([0.5, -0.4, 2.0]), np.array([1.3, 0.5, 2.6])),
    ]
    lo, hi = ROOM
    for _ in range(n):
        size = rng.uniform(0.1, 0.4, size=3)
        centre = rng.uniform(lo + 0.2, hi - 0.2)
        axis = rng.choice(3, p=[0.25, 0.25, 0.5])  # stick it to a wall, mostly the far one
        centre[axis] = hi[axis] if axis == 2 or rng.random() < 0.5 else lo[axis]
        boxes.append((centre - size / 2, centre + size / 2))
    return boxes


BOXES = _make_boxes()


def _ray_cast(K: np.ndarray, T_world_cam: np.ndarray, H: int, W: int) -> np.ndarray:
    """(H, W) depth (camera z, metres) of the room + boxes seen from ``T_world_cam``."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    d = d_cam.reshape(-1, 3) @ T_world_cam[:3, :3].T  # t along d = camera depth
    o = T_world_cam[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        lo, hi = (ROOM[0] - o) * inv, (ROOM[1] - o) * inv
        t = np.nanmin(np.maximum(lo, hi), axis=1)  # exit of the room
        for bmin, bmax in BOXES:
            lo, hi = (bmin - o) * inv, (bmax - o) * inv
            t_in = np.max(np.minimum(lo, hi), axis=1)
            t_out = np.min(np.maximum(lo, hi), axis=1)
            hit = (t_in <= t_out) & (t_in > 1e-3)
            t = np.where(hit & (t_in < t), t_in, t)
    t[~np.isfinite(t) | (t <= 0) | (t > 6.0)] = 0.0
    return t.reshape(H, W).astype(np.float32)


def _texture(p_world: np.ndarray) -> np.ndarray:
    """(P, 3) world points -> (P, 3) RGB in [0, 1]: checker + stripes, varies over every face."""
    x, y, z = p_world[:, 0], p_world[:, 1], p_world[:, 2]
    checker = (np.floor(x / 0.35) + np.floor(y / 0.35) + np.floor(z / 0.35)) % 2
    r = 0.35 + 0.4 * checker + 0.2 * np.sin(7.0 * x + 3.0 * z)
    g = 0.5 + 0.35 * np.sin(5.0 * y + 2.0 * x) * np.cos(3.0 * z)
    b = 0.4 + 0.3 * np.cos(4.0 * z - 6.0 * y) + 0.2 * checker
    return np.clip(np.stack([r, g, b], 1), 0.0, 1.0)


def toy_sample(
    seed: int = 0,
    image_hw: tuple[int, int] = (120, 160),
    max_points: int = 4096,
    radius_3d: float = 0.0375,
    radius_2d: float = 8.0,
    baseline_m: float = 0.25,
) -> dict:
    """One pair as PairDataset.__getitem__ returns it (numpy arrays), seeded."""
    rng = np.random.default_rng(seed)
    H, W = image_hw
    f = 585.0 * W / 640.0
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    R1 = axis_angle_to_R(rng.normal(size=3), np.deg2rad(rng.uniform(5, 20)))
    T_world_cam1 = make_T(R1, rng.uniform([-0.6, -0.3, -0.8], [0.6, 0.3, -0.2]))
    R12 = axis_angle_to_R(rng.normal(size=3), np.deg2rad(rng.uniform(5, 15)))
    T_world_cam2 = T_world_cam1 @ make_T(R12, rng.normal(size=3) * baseline_m / np.sqrt(3))
    depth1 = _ray_cast(K, T_world_cam1, H, W)
    pix_cam, pix_uv = back_project(depth1, K, return_pixels=True)
    rgb = np.zeros((H * W, 3))
    pix_world = pix_cam @ T_world_cam1[:3, :3].T + T_world_cam1[:3, 3]
    rgb[pix_uv[:, 1] * W + pix_uv[:, 0]] = _texture(pix_world)
    image = rgb.reshape(H, W, 3).transpose(2, 0, 1).astype(np.float32)

    K2 = K.copy()
    K2[:2] *= 2.0  # the fragment is rendered at twice the resolution
    depth2 = _ray_cast(K2, T_world_cam2, 2 * H, 2 * W)
    cloud = back_project(depth2, K2)
    if len(cloud) > max_points:
        cloud = cloud[rng.choice(len(cloud), max_points, replace=False)]
    cloud = cloud.astype(np.float32)
    T_cam_cloud = invert_T(T_world_cam1) @ T_world_cam2

    # GT pixel-point pairs: mutual nearest neighbours in 3D (camera frame), on the exact depth
    cloud_cam = cloud @ T_cam_cloud[:3, :3].T + T_cam_cloud[:3, 3]
    d_pc, nn_pc = cKDTree(cloud_cam).query(pix_cam)
    _, nn_cp = cKDTree(pix_cam).query(cloud_cam)
    mutual = nn_cp[nn_pc] == np.arange(len(pix_cam))
    proj = cloud_cam[nn_pc, :2] / cloud_cam[nn_pc, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    d2 = np.linalg.norm(pix_uv - proj.astype(np.int64), axis=1)
    keep = mutual & (d_pc < radius_3d) & (d2 < radius_2d)
    return {
        "scene": f"toy{seed % 2}",
        "pair_id": f"toy-{seed}",
        "image": image,
        "depth_m": depth1,
        "K": K.astype(np.float32),
        "points": cloud,
        "feats": np.ones((len(cloud), 1), np.float32),
        "T_cam_cloud": T_cam_cloud.astype(np.float32),
        "gt_corr_uv": pix_uv[keep].astype(np.int64),
        "gt_corr_idx": nn_pc[keep].astype(np.int64),
        "overlap": float(keep.mean()),
    }


def toy_neighbor_limits(
    points: np.ndarray, base_voxel_m: float, radius_factor: float = 2.5
) -> list[int]:
    """Per level of the pyramid: ceil of the 0.8 quantile of the radius-neighbour counts on
    this one sample (80% of the neighbourhoods fit, docs/reference.md M2.3)."""
    pts = [np.asarray(points, np.float32)]
    for i in range(1, NUM_STAGES):
        pts.append(grid_subsample(pts[-1], base_voxel_m * 2**i))
    radii = [base_voxel_m * radius_factor * 2**i for i in range(NUM_STAGES)]
    return [int(np.ceil(np.quantile(neighbor_counts(p, p, r), 0.8))) for p, r in zip(pts, radii)]


def collate_one(
    sample: dict,
    base_voxel_m: float = 0.05,
    radius_factor: float = 2.5,
    neighbor_limits: list[int] | None = None,
) -> dict:
    """A numpy sample -> the batch of the contract, by the data layer's PyramidCollate
    (``neighbor_limits=None``: :func:`toy_neighbor_limits`)."""
    if neighbor_limits is None:
        neighbor_limits = toy_neighbor_limits(sample["points"], base_voxel_m, radius_factor)
    collate = PyramidCollate(NUM_STAGES, base_voxel_m, radius_factor, neighbor_limits)
    return collate([sample])


def toy_batch(
    seed: int = 0,
    image_hw: tuple[int, int] = (120, 160),
    max_points: int = 4096,
    base_voxel_m: float = 0.05,
    radius_factor: float = 2.5,
    neighbor_limits: list[int] | None = None,
    radius_3d: float = 0.0375,
    radius_2d: float = 8.0,
) -> dict:
    """toy_sample + collate_one."""
    return collate_one(
        toy_sample(seed, image_hw, max_points, radius_3d, radius_2d),
        base_voxel_m,
        radius_factor,
        neighbor_limits,
    )


# ----------------------------------------------------------------------------- scale configs

LIT_ONLY_KEYS = ("pnp_iterations", "pnp_reprojection_px", "pnp_confidence", "lr", "weight_decay")


def skeleton_kwargs(name: str) -> dict:
    """The ``model:`` section of a scale config without the LightningModule-only keys."""
    model = dict(scale_config(name)["model"])
    for k in LIT_ONLY_KEYS:
        model.pop(k, None)
    return model


def toy_batch_for_scale(name: str, seed: int = 0) -> dict:
    """A toy batch sized by a scale config (image size, max points, voxel, GT radii)."""
    cfg = scale_config(name)
    model = cfg["model"]
    return toy_batch(
        seed,
        image_hw=tuple(cfg["data"]["image_hw"]),
        max_points=cfg["data"]["max_points"],
        base_voxel_m=model["base_voxel_m"],
        radius_factor=model["radius_factor"],
        radius_3d=model["gt_radius_3d"],
        radius_2d=model["gt_radius_2d"],
    )
