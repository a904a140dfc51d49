"""One RGB-D frame of a synthetic scene (:class:`oca_bench.data.synthetic.scenes.Scene`).

``render_frame(scene, K, hw, T_world_cam, rng) -> Frame``, in steps:

- :func:`cast`: Open3D's CPU ray casting of the scene's meshes, one ray per pixel;
- :func:`albedo`: each object's texture looked up by box projection in the object's own
  frame, so a surface point keeps its colour from every view;
- :func:`shading`: Lambertian shading from the scene's ceiling lights;
- :func:`camera_rgb`: the domain's tint, exposure jitter, blur, sensor noise and gamma;
- :func:`sensor_depth`: the rendered z with a Kinect-like noise model (sigma = a + b (z - 0.4)^2),
  holes at grazing angles and depth edges, dropout, a range cut.

The camera then the depth sensor draw from ``rng``, in that order. The scene provides ``dom``
(its :class:`~oca_bench.data.synthetic.domains.Domain`), ``raycast`` (an Open3D
``RaycastingScene``), per object ``R_all`` (n, 3, 3), ``c_all`` (n, 3), ``scale_all`` (n,),
``offset_all`` (n, 2), ``tex_of`` (n,), the texture ``atlas`` (n_textures, TEX, TEX, 3) and
``lights`` (L, 3).
"""

from __future__ import annotations

import cv2
import numpy as np
import open3d as o3d

from oca_bench.data.frames import Frame


def cast(scene, K: np.ndarray, hw: tuple[int, int], T_world_cam: np.ndarray):
    """Ray casting of every pixel: ``(t, ok, gid, nrm, p, d_w)``, each (H*W, ...): ray
    parameter = camera z (0 where nothing is hit), hit mask, object id (0 where no hit),
    primitive normals, world points, world ray directions (unit z in the camera frame)."""
    H, W = hw
    v, u = np.mgrid[0:H, 0:W]
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    d_cam = d_cam.reshape(-1, 3)
    Rwc, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
    d_w = d_cam @ Rwc.T
    rays = np.concatenate([np.broadcast_to(o, d_w.shape), d_w], 1).astype(np.float32)
    hit = scene.raycast.cast_rays(o3d.core.Tensor(rays))
    t = hit["t_hit"].numpy().astype(np.float64)
    gid = hit["geometry_ids"].numpy().astype(np.int64)
    nrm = hit["primitive_normals"].numpy().astype(np.float64)
    ok = np.isfinite(t)
    gid = np.where(ok, gid, 0)
    t = np.where(ok, t, 0.0)
    p = o + d_w * t[:, None]
    return t, ok, gid, nrm, p, d_w


def albedo(scene, p: np.ndarray, nrm: np.ndarray, gid: np.ndarray) -> np.ndarray:
    """(P, 3) texture colours at the world points ``p`` of objects ``gid``: box projection in
    the object's frame (the face's two in-plane axes, in tiles of ``scale_m`` metres)."""
    tex = scene.atlas.shape[1]  # TEX texels per tile side
    Rm, cm = scene.R_all[gid], scene.c_all[gid]
    local = np.einsum("nji,nj->ni", Rm, p - cm)
    nl = np.einsum("nji,nj->ni", Rm, nrm)
    ax = np.argmax(np.abs(nl), 1)
    ia = np.where(ax == 0, 1, 0)
    ib = np.where(ax == 2, 1, 2)
    rows = np.arange(len(p))
    st = np.stack([local[rows, ia], local[rows, ib]], 1) / scene.scale_all[gid, None]
    st = st + scene.offset_all[gid] + 0.31 * ax[:, None]
    tij = np.floor(st * tex).astype(np.int64) % tex
    return scene.atlas[scene.tex_of[gid], tij[:, 1], tij[:, 0]]


def shading(scene, p: np.ndarray, nrm: np.ndarray, dn: np.ndarray):
    """Normals turned towards the camera (``dn``: unit ray directions) and the (P,) light at
    ``p``: the domain's ambient plus each light's Lambertian term, attenuated by distance."""
    dom = scene.dom
    flip = np.sum(nrm * dn, 1) > 0
    nrm = np.where(flip[:, None], -nrm, nrm)
    light = np.full(len(p), dom.ambient)
    for L in scene.lights:
        vec = L - p
        dist = np.linalg.norm(vec, axis=1) + 1e-9
        lam = np.clip(np.sum(nrm * vec, 1) / dist, 0, None)
        light += dom.light * lam / (1.0 + 0.08 * dist**2)
    return nrm, light


def camera_rgb(dom, colour: np.ndarray, light: np.ndarray, hw: tuple[int, int], rng):
    """(H, W, 3) uint8 image: tint, exposure jitter, optional motion blur, noise, gamma."""
    H, W = hw
    exposure = 1.0 + rng.normal(0, dom.exposure_jitter)
    rgb = colour * light[:, None] * np.asarray(dom.tint) * exposure
    rgb = rgb.reshape(H, W, 3)
    if dom.blur_prob > 0 and rng.random() < dom.blur_prob:
        k = int(rng.integers(2, 4))
        rgb = cv2.blur(rgb, (k, 1) if rng.random() < 0.5 else (1, k))
    rgb = rgb + rng.normal(0, dom.image_noise, rgb.shape)
    return (np.clip(rgb, 0, 1) ** (1 / 1.1) * 255 + 0.5).astype(np.uint8)


def sensor_depth(
    dom,
    t: np.ndarray,
    ok: np.ndarray,
    nrm: np.ndarray,
    dn: np.ndarray,
    hw: tuple[int, int],
    rng,
) -> np.ndarray:
    """(H, W) float32 depth in metres, 0 = invalid: noise, then the holes (no hit, grazing
    angle, random dropout, depth edges, dropped blocks, out of range)."""
    H, W = hw
    # depth: z = t since the ray directions have unit z in the camera frame
    z = t.copy()
    cosg = np.abs(np.sum(nrm * dn, 1))
    sigma = dom.depth_noise[0] + dom.depth_noise[1] * (z - 0.4) ** 2
    z = z + rng.normal(0, 1, z.shape) * sigma
    drop = ~ok | (cosg < dom.grazing_cos) | (rng.random(z.shape) < dom.depth_dropout)
    z = z.reshape(H, W)
    drop = drop.reshape(H, W)
    zp = np.pad(t.reshape(H, W), 1, mode="edge")
    jump = np.maximum.reduce(
        [
            np.abs(zp[1:-1, 1:-1] - zp[:-2, 1:-1]),
            np.abs(zp[1:-1, 1:-1] - zp[2:, 1:-1]),
            np.abs(zp[1:-1, 1:-1] - zp[1:-1, :-2]),
            np.abs(zp[1:-1, 1:-1] - zp[1:-1, 2:]),
        ]
    )
    edge = jump > 0.06 * np.maximum(zp[1:-1, 1:-1], 0.1)
    drop |= edge & (rng.random((H, W)) < dom.edge_drop)
    if dom.depth_block_dropout > 0:
        bh, bw = max(1, H // 8), max(1, W // 8)
        blocks = rng.random((bh, bw)) < dom.depth_block_dropout
        drop |= cv2.resize(blocks.astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST) > 0
    drop |= (z > dom.depth_max_m) | (z <= 0.1)
    return np.where(drop, 0.0, z).astype(np.float32)


def render_frame(scene, K: np.ndarray, hw: tuple[int, int], T_world_cam: np.ndarray, rng) -> Frame:
    """The RGB-D frame of ``scene`` seen from ``T_world_cam`` with intrinsics ``K`` at ``hw``
    (module doc); ``frame_id`` is left empty."""
    t, ok, gid, nrm, p, d_w = cast(scene, K, hw, T_world_cam)
    colour = albedo(scene, p, nrm, gid)
    dn = d_w / np.linalg.norm(d_w, axis=1, keepdims=True)
    nrm, light = shading(scene, p, nrm, dn)
    rgb8 = camera_rgb(scene.dom, colour, light, hw, rng)
    depth = sensor_depth(scene.dom, t, ok, nrm, dn, hw, rng)
    return Frame(rgb=rgb8, depth_m=depth, K=K, T_world_cam=T_world_cam, frame_id="")
