"""How much texture a frame's surfaces carry: image-gradient energy inside smooth surfaces.

Image gradients have two causes: geometry (object boundaries, depth steps, creases between
faces lit differently) and texture (albedo changing along a surface: print, grain, patterns).
A texture-less scene (white walls, uniform furniture: the OCA paper's failure case, Fig. 8)
keeps the first and lacks the second, so the plain gradient energy of its images says little;
this module measures the second alone, using the depth map to tell the two apart.

``texture_energy(rgb, depth_m)`` (one frame) is the mean squared Sobel gradient magnitude of the
grey image over the pixels whose depth neighbourhood is one smooth surface:

- grey: ``(0.299 R + 0.587 G + 0.114 B) / 255`` in [0, 1]; Sobel 3x3 scaled by 1/8, so that
  ``gx``, ``gy`` are grey-level differences per pixel (a unit step across the 3x3 window gives
  ``gx = 0.5``); energy ``g2 = gx^2 + gy^2`` (dimensionless, grey levels squared per pixel^2);
- smooth surface (:func:`surface_mask`): on a plane the inverse depth ``w = 1 / z`` is affine in
  the pixel coordinates, whatever the plane's orientation, so a least-squares fit
  ``w ~ a + b du + c dv`` over a pixel's 5x5 neighbourhood (:func:`plane_residual`) leaves only
  sensor noise there, and a large residual where the window straddles a depth discontinuity
  (an object boundary) or a normal crease (box edges, wall corners: where shading jumps). A
  pixel is *smooth* when its whole 5x5 neighbourhood has valid depth and the RMS residual is
  at most ``rel_tol`` = 0.5 % of ``a`` (about twice a Kinect's relative depth noise at
  1.5 m); the mask keeps the pixels whose whole Sobel window is smooth (the smooth set eroded
  by ``margin_px`` = 1). Far, noisy depth and small-radius curved surfaces drop out with the
  edges: the measure looks at the near, planar-ish surfaces, which most indoor surfaces are.
  Depth steps below the noise (a 1 cm proud panel at 1.5 m) cannot be told from a surface:
  an albedo change there counts as texture, as it looks like texture to an image matcher.
  Depth maps not registered to the colour image (7-Scenes') shift the boundaries by a few
  pixels: a larger ``margin_px`` keeps their edges out;
- ``texture_energy`` = ``mean(g2[mask])`` (NaN where the mask is empty). Smooth shading (a
  lamp's fall-off along a wall) contributes little, since it varies slowly; sensor noise adds
  a floor of about ``0.375 sigma^2`` (sigma: the grey noise).

``frame_texture(frame)`` returns the energy with its context: ``texture`` (the above), ``total``
(mean ``g2`` over all pixels: geometry and texture), ``coverage`` (the mask's fraction of the
image). ``dataset_texture(fmt, root, ...)`` measures an evenly spaced sample of a dataset's
frames, read by the dataset's own reader (:func:`oca_bench.data.frames.list_sequences`,
:func:`~oca_bench.data.frames.index_sequence`, then the frames loaded as
:func:`~oca_bench.data.frames.read_sequence` loads them), resized to a common ``hw``, by default
:data:`DEFAULT_HW` = 120 x 160 (scale=cpu's images; ``hw=None``: as stored). Compare datasets
at one size: gradients per pixel shrink as the resolution grows while sensor noise does not,
and the plane fit's 5x5 window sees a crease's slope change over fewer metres, so at 640 x 480
faint creases (a 16-sided cylinder's facets, table edges) leak into the measure.

Measured (README; 160 x 120, frames generated at that size, seed 0, 20 frames; a real frame
resized to it): synthetic ``seven_scenes_like`` 8.0e-4, ``textureless`` 7.8e-5 (0.10x; the
``textureless`` domain before it was repainted: 1.4e-4), real 7-Scenes redkitchen (24 frames)
2.3e-3; the noise floor of the synthetic camera is ~1.5e-5.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from oca_bench.data.frames import Frame, index_sequence, iter_frames, list_sequences

REL_TOL = 0.005  # relative RMS residual of the local plane fit above which depth is not smooth
WINDOW = 5  # the plane fit's window (pixels)
MARGIN_PX = 1  # erosion of the smooth set: the Sobel window's half-width
DEFAULT_HW = (120, 160)  # the size datasets are compared at (dataset_texture)


def grey(rgb: np.ndarray) -> np.ndarray:
    """(H, W) float32 luminance in [0, 1] of an (H, W, 3) uint8 RGB image ((H, W) grey and
    float images in [0, 1] are taken as they are)."""
    img = np.asarray(rgb)
    if img.dtype == np.uint8:
        img = img.astype(np.float32) / 255.0
    img = img.astype(np.float32)
    if img.ndim == 3:
        img = img[..., 0] * 0.299 + img[..., 1] * 0.587 + img[..., 2] * 0.114
    if img.ndim != 2:
        raise ValueError(f"texture: image must be (H, W, 3) or (H, W), got shape {img.shape}")
    return img


def gradient_energy(rgb: np.ndarray) -> np.ndarray:
    """(H, W) float32 ``gx^2 + gy^2`` of the grey image (Sobel 3x3 / 8, borders replicated)."""
    g = grey(rgb)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8, borderType=cv2.BORDER_REPLICATE)
    return gx * gx + gy * gy


def plane_residual(depth_m: np.ndarray, window: int = WINDOW) -> tuple[np.ndarray, np.ndarray]:
    """``(residual, valid)``, each (H, W): the RMS residual of the least-squares affine fit
    ``w ~ a + b du + c dv`` of the inverse depth ``w = 1 / z`` over the ``window`` x ``window``
    neighbourhood of each pixel, relative to the neighbourhood's mean ``a``; ``valid``: the
    whole neighbourhood has valid depth (``depth_m`` > 0 and finite; 0 = invalid)."""
    z = np.asarray(depth_m, dtype=np.float64)
    if z.ndim != 2:
        raise ValueError(f"texture: depth must be (H, W), got shape {z.shape}")
    ok = np.isfinite(z) & (z > 0)
    w = np.where(ok, 1.0 / np.where(ok, z, 1.0), 0.0)
    r = int(window) // 2
    d = np.arange(-r, r + 1, dtype=np.float64)
    n = float(len(d) ** 2)
    ramp = np.tile(d, (len(d), 1)) / n  # du / n; its transpose dv / n
    s2 = float((d**2).mean())  # mean du^2 = mean dv^2 over the window
    border = cv2.BORDER_CONSTANT  # outside the image: invalid (w = 0)
    a = cv2.boxFilter(w, -1, (len(d), len(d)), normalize=True, borderType=border)
    b = cv2.filter2D(w, -1, ramp, borderType=border) / s2
    c = cv2.filter2D(w, -1, ramp.T, borderType=border) / s2
    m2 = cv2.boxFilter(w * w, -1, (len(d), len(d)), normalize=True, borderType=border)
    # the regressors 1, du, dv are orthogonal over a full window: residual = E w^2 - fit^2
    res = np.sqrt(np.maximum(m2 - a * a - (b * b + c * c) * s2, 0.0)) / np.maximum(a, 1e-12)
    kernel = np.ones((len(d), len(d)), np.uint8)
    valid = cv2.erode(ok.astype(np.uint8), kernel, borderType=border, borderValue=0) > 0
    return res, valid


def surface_mask(
    depth_m: np.ndarray,
    rel_tol: float = REL_TOL,
    margin_px: int = MARGIN_PX,
    window: int = WINDOW,
) -> np.ndarray:
    """(H, W) bool: pixels whose Sobel window (3x3) lies on smooth, validly measured surface
    (module docstring). ``depth_m``: (H, W) metres, 0 / NaN invalid."""
    res, valid = plane_residual(depth_m, window)
    smooth = valid & (res <= rel_tol)
    r = int(margin_px)
    if r <= 0:
        return smooth
    kernel = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
    return cv2.erode(smooth.astype(np.uint8), kernel, borderValue=0) > 0


def texture_energy(
    rgb: np.ndarray,
    depth_m: np.ndarray,
    rel_tol: float = REL_TOL,
    margin_px: int = MARGIN_PX,
) -> float:
    """Mean ``gx^2 + gy^2`` of the grey image over :func:`surface_mask`'s pixels; NaN where no
    pixel is inside a smooth surface. ``rgb`` (H, W, 3), ``depth_m`` (H, W), the same size."""
    return frame_texture_arrays(rgb, depth_m, rel_tol, margin_px)["texture"]


def frame_texture_arrays(
    rgb: np.ndarray,
    depth_m: np.ndarray,
    rel_tol: float = REL_TOL,
    margin_px: int = MARGIN_PX,
) -> dict:
    """``{texture, total, coverage}`` of one image and its depth map (module docstring)."""
    g2 = gradient_energy(rgb)
    if g2.shape != np.shape(depth_m):
        raise ValueError(f"texture: image {g2.shape} and depth {np.shape(depth_m)} differ in size")
    mask = surface_mask(depth_m, rel_tol, margin_px)
    inside = float(g2[mask].mean()) if mask.any() else math.nan
    return {"texture": inside, "total": float(g2.mean()), "coverage": float(mask.mean())}


def resize_frame(frame: Frame, hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """``(rgb, depth_m)`` of ``frame`` at ``hw``: colour area-averaged, depth nearest (never
    mixed across a depth edge). Depth and colour of different sizes are both brought to ``hw``."""
    H, W = int(hw[0]), int(hw[1])
    rgb, depth = frame.rgb, frame.depth_m
    if rgb.shape[:2] != (H, W):
        rgb = cv2.resize(rgb, (W, H), interpolation=cv2.INTER_AREA)
    if depth.shape != (H, W):
        depth = cv2.resize(depth, (W, H), interpolation=cv2.INTER_NEAREST)
    return rgb, depth


def frame_texture(
    frame: Frame,
    hw: tuple[int, int] | None = None,
    rel_tol: float = REL_TOL,
    margin_px: int = MARGIN_PX,
) -> dict:
    """``{texture, total, coverage}`` of a :class:`~oca_bench.data.frames.Frame`, resized to
    ``hw`` first where given (else colour is brought to the depth map's size if they differ)."""
    rgb, depth = resize_frame(frame, hw or frame.depth_m.shape)
    return frame_texture_arrays(rgb, depth, rel_tol, margin_px)


def sample_frames(
    fmt: str, root: str | Path, max_frames: int = 24, on_bad_frame: str = "skip"
) -> list[Frame]:
    """Up to ``max_frames`` frames of the dataset at ``root`` (format ``fmt``), evenly spaced
    over its sequences in order (each sequence's share by its length); only those are loaded."""
    refs = [r for seq in list_sequences(fmt, root) for r in index_sequence(fmt, root, seq)]
    if not refs:
        raise ValueError(f"texture: no frames in {root} (format {fmt})")
    n = min(int(max_frames), len(refs))
    picks = np.unique(np.linspace(0, len(refs) - 1, n).round().astype(int))
    return [f for _, f in iter_frames([refs[i] for i in picks], on_bad_frame)]


def dataset_texture(
    fmt: str,
    root: str | Path,
    max_frames: int = 24,
    hw: tuple[int, int] | None = DEFAULT_HW,
    rel_tol: float = REL_TOL,
    margin_px: int = MARGIN_PX,
) -> dict:
    """The texture of a dataset: :func:`frame_texture` of :func:`sample_frames` at ``hw``
    (None: the stored size), summarised.

    Returns ``{texture, texture_median, total, coverage, frames, per_frame}``: ``texture`` the
    mean of the frames' inside-surface energies (frames without a smooth pixel left out),
    ``total`` and ``coverage`` their means, ``per_frame`` the list of per-frame dicts."""
    per = [frame_texture(f, hw, rel_tol, margin_px) for f in sample_frames(fmt, root, max_frames)]
    tex = [p["texture"] for p in per if math.isfinite(p["texture"])]
    return {
        "texture": float(np.mean(tex)) if tex else math.nan,
        "texture_median": float(np.median(tex)) if tex else math.nan,
        "total": float(np.mean([p["total"] for p in per])),
        "coverage": float(np.mean([p["coverage"] for p in per])),
        "frames": len(per),
        "per_frame": per,
    }


__all__ = [
    "DEFAULT_HW",
    "MARGIN_PX",
    "REL_TOL",
    "WINDOW",
    "dataset_texture",
    "frame_texture",
    "frame_texture_arrays",
    "gradient_energy",
    "grey",
    "plane_residual",
    "resize_frame",
    "sample_frames",
    "surface_mask",
    "texture_energy",
]
