"""Pictures for the dashboard: correspondence overlays and OCA attention evolution.

Every function here is pure: explicit arguments in (numpy arrays, plain dicts), one PNG file out,
written atomically (:func:`oca_bench.viz.style.save_png`). The plots of the tables (ablation
curves, gains, summaries) are :mod:`oca_bench.report.plots`.

- ``plot_correspondences(image, corr_uv, inlier, path, points_uv=None, title=None)``: the image
  with its 2D-3D correspondence pixels, inliers green, outliers red (as the paper's figures), and
  optionally a line from each correspondence to the ground-truth projection of its 3D point.
  The image is drawn at an integer upscale ``s = out_width // W``, so image pixel (u, v)
  (column, row; pixel centres at integers, as OpenCV) lands on output pixel
  ``((u + 0.5) s, (v + 0.5) s)``.
- ``plot_attention_evolution(trace, path, title=None)``: per-step entropy, top-1 mass and Ŷ
  sparsity of OCA (the paper's Fig. 7 shows Ŷ[k] getting sparser over the steps); a list of
  traces is drawn as mean ± std over the pairs.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from oca_bench.viz.style import OURS_RGB, as_float, save_png

__all__ = ["plot_correspondences", "plot_attention_evolution", "TRACE_KEYS"]

INLIER_RGB = (0.0, 0.85, 0.0)  # green
OUTLIER_RGB = (0.95, 0.0, 0.0)  # red

#: per-step quantities of an OCA trace, with their axis labels
TRACE_KEYS = {
    "entropy": "mean row entropy of ρ(A[k]) (nats)",
    "top1": "mean top-1 mass of ρ(A[k])",
    "y_sparsity": "sparsity of Ŷ[k]",
}


# ----------------------------------------------------------------------------- correspondences


def _check_image(image) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4) or img.shape[0] < 1 or img.shape[1] < 1:
        raise ValueError(f"plot_correspondences: image must be (H, W, 3), got shape {img.shape}")
    img = img[..., :3]
    if img.dtype != np.uint8:
        f = img.astype(np.float64)
        if not np.isfinite(f).all():
            raise ValueError("plot_correspondences: image has non-finite values")
        if f.max(initial=0.0) <= 1.0:
            f = f * 255.0
        img = np.clip(np.rint(f), 0, 255).astype(np.uint8)
    return img


def plot_correspondences(
    image: np.ndarray,
    corr_uv: np.ndarray,
    inlier: np.ndarray,
    path: str | os.PathLike,
    points_uv: np.ndarray | None = None,
    title: str | None = None,
    min_width: int = 640,
    marker_px: float | None = None,
) -> Path:
    """The image with correspondence pixels: inliers green, outliers red.

    image:     (H, W, 3) uint8 (float in [0, 1] and (H, W) grey are accepted too)
    corr_uv:   (C, 2) float, the correspondences' pixels (u, v) = (column, row)
    inlier:    (C,) bool
    points_uv: (C, 2) float or None, the ground-truth projections of the correspondences' 3D
               points; drawn as a thin line from each correspondence to its projection
    min_width: the output is the image upscaled by the smallest integer s with W s >= min_width
    marker_px: marker diameter in output pixels (default: about 1 % of the output width)
    The legend states the inlier count and ratio; C = 0 gives a picture saying "no correspondences".
    Returns ``Path(path)``.
    """
    img = _check_image(image)
    H, W = img.shape[:2]
    uv = np.asarray(corr_uv, dtype=np.float64)
    if uv.size == 0:
        uv = uv.reshape(0, 2)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"plot_correspondences: corr_uv must be (C, 2), got shape {uv.shape}")
    C = uv.shape[0]
    inl = np.asarray(inlier)
    if inl.size == 0:
        inl = inl.reshape(0)
    if inl.shape != (C,):
        raise ValueError(
            f"plot_correspondences: inlier must be ({C},) to match corr_uv, got shape {inl.shape}"
        )
    if inl.dtype != np.bool_:
        if not np.isin(inl, (0, 1)).all():
            raise ValueError("plot_correspondences: inlier must be boolean (or 0/1)")
        inl = inl.astype(bool)
    if not np.isfinite(uv).all():
        raise ValueError("plot_correspondences: corr_uv has non-finite entries")
    gt = None
    if points_uv is not None:
        gt = np.asarray(points_uv, dtype=np.float64)
        if gt.size == 0:
            gt = gt.reshape(0, 2)
        if gt.shape != (C, 2):
            raise ValueError(
                f"plot_correspondences: points_uv must be ({C}, 2) to match corr_uv, "
                f"got shape {gt.shape}"
            )

    s = max(1, math.ceil(min_width / W))
    dpi = 100.0
    fig = Figure(figsize=(W * s / dpi, H * s / dpi), dpi=dpi)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.imshow(img, interpolation="nearest", extent=(-0.5, W - 0.5, H - 0.5, -0.5))
    ax.set_xlim(-0.5, W - 0.5)
    ax.set_ylim(H - 0.5, -0.5)
    ax.set_axis_off()

    diam_px = marker_px if marker_px is not None else max(5.0, 0.01 * W * s)
    ms_pt = diam_px * 72.0 / dpi  # marker diameter in points
    if gt is not None and C:
        finite = np.isfinite(gt).all(axis=1)
        for mask, col in ((~inl & finite, OUTLIER_RGB), (inl & finite, INLIER_RGB)):
            if mask.any():
                segs = np.stack([uv[mask], gt[mask]], axis=1)  # (c, 2, 2)
                xs = np.concatenate([segs[:, :, 0], np.full((len(segs), 1), np.nan)], 1).ravel()
                ys = np.concatenate([segs[:, :, 1], np.full((len(segs), 1), np.nan)], 1).ravel()
                ax.plot(xs, ys, color=col, lw=max(1.0, ms_pt / 4), alpha=0.7)
    # outliers first, inliers on top
    for mask, col in ((~inl, OUTLIER_RGB), (inl, INLIER_RGB)):
        if mask.any():
            ax.plot(
                uv[mask, 0],
                uv[mask, 1],
                linestyle="none",
                marker="o",
                ms=ms_pt,
                mfc=col,
                mec="white",
                mew=max(0.5, ms_pt / 12),
                alpha=1.0,
            )

    if C:
        n_in = int(inl.sum())
        handles = [
            Line2D(
                [],
                [],
                linestyle="none",
                marker="o",
                mfc=INLIER_RGB,
                mec="none",
                label=f"inliers {n_in}",
            ),
            Line2D(
                [],
                [],
                linestyle="none",
                marker="o",
                mfc=OUTLIER_RGB,
                mec="none",
                label=f"outliers {C - n_in}",
            ),
        ]
        leg = ax.legend(
            handles=handles,
            loc="lower right",
            fontsize=9,
            title=f"IR = {n_in / C:.3f} ({n_in}/{C})",
            title_fontsize=9,
            framealpha=0.8,
        )
        leg.set_zorder(5)
    else:
        ax.text(
            0.5,
            0.5,
            "no correspondences",
            transform=ax.transAxes,
            ha="center",
            va="center",
            fontsize=14,
            color="white",
            bbox={"facecolor": "black", "alpha": 0.6, "boxstyle": "round"},
        )
    if title:
        ax.text(
            0.01,
            0.99,
            title,
            transform=ax.transAxes,
            ha="left",
            va="top",
            fontsize=10,
            color="white",
            bbox={"facecolor": "black", "alpha": 0.6, "pad": 2},
        )
    return save_png(fig, path, dpi=dpi, tight=False)


# ----------------------------------------------------------------------------- attention


def _trace_array(trace: Sequence[Mapping], key: str, where: str) -> np.ndarray:
    """(K,) values of ``key`` over the steps of one trace; missing/None -> NaN."""
    out = np.full(len(trace), np.nan)
    for i, step in enumerate(trace):
        if not isinstance(step, Mapping):
            raise TypeError(f"{where}: step {i} must be a dict, got {type(step).__name__}")
        try:
            out[i] = as_float(step.get(key))
        except ValueError as e:
            raise ValueError(f"{where}: step {i} key {key!r}: {e}") from None
    return out


def _steps(trace: Sequence[Mapping]) -> np.ndarray:
    if all(isinstance(s, Mapping) and s.get("k") is not None for s in trace):
        return np.array([as_float(s["k"]) for s in trace])
    return np.arange(len(trace), dtype=np.float64)


def plot_attention_evolution(
    trace: Sequence[Mapping] | Sequence[Sequence[Mapping]],
    path: str | os.PathLike,
    title: str | None = None,
) -> Path:
    """OCA's attention over the steps k = 0..T, one panel per quantity of ``TRACE_KEYS``.

    trace: one trace, a list over steps of dicts with keys "entropy", "top1", "y_sparsity"
           (floats, numpy or 0-d torch scalars; a key missing or None is drawn as a gap) and
           optionally "k" (the step index; default the list position) and "y_hat", a small
           (m, m) array of Ŷ[k] drawn as a row of heatmaps under the curves (the paper's Fig. 7);
           or a list of such traces (several pairs): drawn as mean ± std over the pairs at each
           step, with the number of pairs in the title.
    Returns ``Path(path)``.
    """
    if isinstance(trace, Mapping):
        raise TypeError("plot_attention_evolution: trace must be a list of per-step dicts")
    trace = list(trace)
    multi = bool(trace) and all(not isinstance(t, Mapping) for t in trace)
    traces = [list(t) for t in trace] if multi else [trace]
    traces = [t for t in traces if len(t)]

    keys = list(TRACE_KEYS)
    K = max((len(t) for t in traces), default=0)
    vals = {key: np.full((len(traces), K), np.nan) for key in keys}
    steps = np.arange(K, dtype=np.float64)
    for i, t in enumerate(traces):
        where = f"plot_attention_evolution: trace {i}" if multi else "plot_attention_evolution"
        for key in keys:
            vals[key][i, : len(t)] = _trace_array(t, key, where)
        if len(t) == K:
            steps = _steps(t)

    y_hats = []
    if not multi and traces:
        for i, st in enumerate(traces[0]):
            yh = st.get("y_hat")
            if yh is not None:
                if hasattr(yh, "detach"):
                    yh = yh.detach().cpu().numpy()
                yh = np.asarray(yh, dtype=np.float64)
                if yh.ndim != 2:
                    raise ValueError(
                        f"plot_attention_evolution: step {i} 'y_hat' must be 2-D, got {yh.shape}"
                    )
                y_hats.append((steps[i], yh))

    n = len(keys)
    # fixed margins in inches, not the constrained layout and a tight box: their measuring
    # passes were about two thirds of this figure's time
    width, curves_h, maps_h = 4.0 * n, 3.4, 2.9 if y_hats else 0.0
    height = curves_h + maps_h
    fig = Figure(figsize=(width, height), dpi=100)
    gap = 0.55  # between the curve panels: the next panel's tick labels
    panel = (width - 0.6 - 0.2 - (n - 1) * gap) / n
    grid = fig.add_gridspec(
        1,
        n,
        left=0.6 / width,
        right=1 - 0.2 / width,
        top=1 - 0.62 / height,
        bottom=(maps_h + 0.5) / height,
        wspace=gap / panel,
    )
    axes = [fig.add_subplot(grid[0, j]) for j in range(n)]
    for ax, key in zip(axes, keys):
        v = vals[key]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", category=RuntimeWarning)  # all-NaN steps
            mean = np.nanmean(v, axis=0)
            std = np.nanstd(v, axis=0)
        cnt = np.isfinite(v).sum(axis=0)
        ok = np.isfinite(mean)
        if ok.any():
            ax.plot(steps[ok], mean[ok], marker="o", color=OURS_RGB, lw=1.8)
            if multi:
                band = ok & (cnt > 1)
                ax.fill_between(
                    steps[band],
                    (mean - std)[band],
                    (mean + std)[band],
                    color=OURS_RGB,
                    alpha=0.25,
                    lw=0,
                )
        else:
            ax.text(
                0.5,
                0.5,
                "not recorded",
                transform=ax.transAxes,
                ha="center",
                va="center",
                color="0.4",
            )
        if K:
            ax.set_xticks(steps)
        ax.set_xlabel("OCA step k")
        ax.set_title(TRACE_KEYS[key], fontsize=9)
        ax.grid(alpha=0.3)
    if y_hats:
        row = fig.add_gridspec(
            1,
            len(y_hats),
            left=0.1 / width,
            right=1 - 0.1 / width,
            top=(maps_h - 0.3) / height,
            bottom=0.05 / height,
            wspace=0.05,
        )
        maps = [fig.add_subplot(row[0, j]) for j in range(len(y_hats))]
        for ax, (k, yh) in zip(maps, y_hats):
            ax.imshow(
                np.abs(yh),
                cmap="viridis",
                vmin=0.0,
                vmax=max(1e-12, np.abs(yh).max()),
                interpolation="nearest",
            )
            ax.set_title(f"|Ŷ[{k:g}]|", fontsize=9)
            ax.set_axis_off()
    head = title or "OCA attention evolution"
    if multi:
        head += f" (mean ± std over {len(traces)} pairs)"
    if not traces:
        head += " (empty trace)"
    fig.suptitle(head, y=1 - 0.08 / height, va="top")
    return save_png(fig, path, tight=False)
