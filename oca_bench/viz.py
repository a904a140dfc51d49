"""Pictures for the dashboard: ablation curves, correspondence overlays, OCA attention evolution.

Every function here is pure: explicit arguments in (numpy arrays, pandas frames, plain dicts),
one PNG file out, written atomically (temporary file in the target folder, then ``os.replace``),
so a reader never sees a half-written picture and a crash leaves no temporary file behind.

Figures are built with ``matplotlib.figure.Figure`` and rendered by the Agg canvas directly:
no pyplot state, no screen, no global backend switch; the figure is dropped after saving.

- ``plot_ablation(df, param, metrics=("IR", "RR"), paper=None, path=...)``: one panel per metric
  against the swept parameter; the paper's published values as a dashed line beside ours;
  missing / failed cells (NaN) marked with a cross at the panel's bottom edge.
- ``plot_correspondences(image, corr_uv, inlier, path, points_uv=None, title=None)``: the image
  with its 2D-3D correspondence pixels, inliers green, outliers red (as the paper's figures), and
  optionally a line from each correspondence to the ground-truth projection of its 3D point.
  The image is drawn at an integer upscale ``s = out_width // W``, so image pixel (u, v)
  (column, row; pixel centres at integers, as OpenCV) lands on output pixel
  ``((u + 0.5) s, (v + 0.5) s)``.
- ``plot_attention_evolution(trace, path, title=None)``: per-step entropy, top-1 mass and Ŷ
  sparsity of OCA (the paper's Fig. 7 shows Ŷ[k] getting sparser over the steps); a list of
  traces is drawn as mean ± std over the pairs.
- ``plot_table_heatmap(df, path, paper=None, title=None)``: a cells heatmap of our values (or,
  with ``paper``, our-minus-paper deltas), missing cells grey and labelled "n/a".
- ``plot_forest(rows, path, title=None, metric_label=None)``: a forest plot of paired gains
  (X+OCA / X+Zero-OCA over X+Ref): one panel per metric, a point and 95 % interval per row,
  the paper's gain as a red diamond, filled points for p < 0.05, verdicts as colour and mark.
- ``plot_summary(rows, path, title=None, metric_label=None)``: a table at a glance: one panel
  per metric, every cell's value with its 95 % interval, the paper's number as a red diamond,
  missing / failed cells said in grey.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from oca_bench.atomic import atomic_open

__all__ = [
    "plot_ablation",
    "plot_correspondences",
    "plot_attention_evolution",
    "plot_table_heatmap",
    "plot_forest",
    "plot_summary",
    "TRACE_KEYS",
]

INLIER_RGB = (0.0, 0.85, 0.0)  # green
OUTLIER_RGB = (0.95, 0.0, 0.0)  # red
OURS_RGB = "#1f77b4"
PAPER_RGB = "#7f7f7f"
MISSING_RGB = "#d62728"
BAND_ALPHA = 0.2  # the shaded confidence band around our ablation curve

#: per-step quantities of an OCA trace, with their axis labels
TRACE_KEYS = {
    "entropy": "mean row entropy of ρ(A[k]) (nats)",
    "top1": "mean top-1 mass of ρ(A[k])",
    "y_sparsity": "sparsity of Ŷ[k]",
}


# ----------------------------------------------------------------------------- saving


def _save(fig: Figure, path: str | os.PathLike, dpi: float | None = None, tight: bool = True):
    """Render ``fig`` as PNG to ``path`` atomically; returns the ``Path``."""
    path = Path(path)
    kwargs = {"format": "png", "dpi": dpi if dpi is not None else fig.dpi}
    if tight:
        kwargs["bbox_inches"] = "tight"
        kwargs["pad_inches"] = 0.1
    try:
        with atomic_open(path, "wb") as f:
            fig.savefig(f, **kwargs)
    finally:
        fig.clear()  # drop artists; the Figure is not registered with pyplot
    return path


def _as_float(v) -> float:
    """A scalar (python, numpy, 0-d torch tensor) or None as float; None -> NaN."""
    if v is None:
        return math.nan
    if hasattr(v, "detach"):  # torch tensor without importing torch
        v = v.detach().cpu()
    try:
        arr = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"expected a number, got {type(v).__name__}: {v!r}") from e
    if arr.size != 1:
        raise ValueError(f"expected a scalar, got an array of shape {arr.shape}")
    return float(arr.reshape(()))


# ----------------------------------------------------------------------------- ablation


def _band_columns(columns, m: str) -> tuple[str, str] | None:
    """The (lo, hi) interval columns of metric ``m`` in ``columns``, or None.

    The metric's own column is ``m`` (e.g. "IR"), so its band is "IR lo" / "IR hi"; the
    regenerated tables' spelling "IR ours lo" / "IR ours hi" is accepted too.
    """
    for lo, hi in ((f"{m} lo", f"{m} hi"), (f"{m} ours lo", f"{m} ours hi")):
        if lo in columns and hi in columns:
            return lo, hi
    return None


def _param_table(
    df: pd.DataFrame, param: str, metrics: Sequence[str], what: str, bands: bool = False
) -> pd.DataFrame:
    """``df`` as columns [param, *metrics, status]; param from a column or the index.

    With ``bands``, each metric whose interval columns exist (``_band_columns``) adds the
    columns "<m> lo" and "<m> hi".
    """
    if not isinstance(df, pd.DataFrame):
        raise TypeError(f"{what}: expected a pandas DataFrame, got {type(df).__name__}")
    if param not in df.columns:
        if df.index.name == param or (
            isinstance(df.index, pd.MultiIndex) and param in (df.index.names or [])
        ):
            df = df.reset_index()
        else:
            raise ValueError(
                f"{what}: swept parameter {param!r} is neither a column nor the index "
                f"(columns: {list(df.columns)})"
            )
    out = pd.DataFrame({param: df[param].to_numpy()})
    for m in metrics:
        if m in df.columns:
            out[m] = pd.to_numeric(df[m], errors="coerce").to_numpy(dtype=np.float64)
        else:
            out[m] = np.nan
        cols = _band_columns(df.columns, m) if bands else None
        if cols is not None:
            for c, side in zip(cols, ("lo", "hi")):
                out[f"{m} {side}"] = pd.to_numeric(df[c], errors="coerce").to_numpy(
                    dtype=np.float64
                )
    if "status" in df.columns:
        out["status"] = df["status"].astype("string").fillna("").to_numpy()
    else:
        out["status"] = ""
    return out


def _x_positions(values: list) -> tuple[dict, bool]:
    """Map each parameter value to an x position; numeric values keep their value."""
    num = pd.to_numeric(pd.Series(values, dtype=object), errors="coerce")
    if len(values) and num.notna().all():
        return {v: float(n) for v, n in zip(values, num)}, True
    return {v: float(i) for i, v in enumerate(values)}, False


def _draw_band(ax, xs: np.ndarray, lo: np.ndarray, hi: np.ndarray, ok: np.ndarray) -> bool:
    """Shade [lo, hi] over ``xs`` (sorted) where ``ok`` and both bounds are finite.

    Each run of consecutive such points is one filled polygon; a lone point gets a narrow
    bar (a band through one x has no area). Returns whether anything was drawn.
    """
    good = ok & np.isfinite(lo) & np.isfinite(hi)
    if not good.any():
        return False
    span = float(xs.max() - xs.min()) if len(xs) > 1 else 0.0
    half = 0.03 * span if span > 0 else 0.08
    lo2, hi2 = np.minimum(lo, hi), np.maximum(lo, hi)
    idx = np.flatnonzero(good)
    runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
    kw = {"color": OURS_RGB, "alpha": BAND_ALPHA, "lw": 0, "zorder": 1}
    for r in runs:
        if len(r) > 1:
            ax.fill_between(xs[r], lo2[r], hi2[r], **kw)
        else:
            i = r[0]
            ax.fill_between([xs[i] - half, xs[i] + half], lo2[i], hi2[i], **kw)
    return True


def plot_ablation(
    df: pd.DataFrame,
    param: str,
    metrics: Sequence[str] = ("IR", "RR"),
    paper: pd.DataFrame | None = None,
    path: str | os.PathLike | None = None,
    title: str | None = None,
) -> Path:
    """Our metrics against the swept parameter, the paper's values beside them.

    df:     one row per cell, a column (or the index) named ``param`` and one column per metric;
            NaN = no value; an optional ``status`` column ("failed", "missing", ...) names why.
            Repeated parameter values (seeds) are averaged, their std drawn as error bars.
            Optional interval columns "<metric> lo" / "<metric> hi" (e.g. "IR lo", "IR hi";
            "IR ours lo" / "IR ours hi" are accepted too), e.g. a 95 % bootstrap CI, are drawn
            as a shaded band around our curve (averaged over repeated parameter values; a
            value whose neighbours have no interval gets a short shaded bar); without them
            nothing changes.
    paper:  same layout, the published numbers (dashed grey, hollow markers), or None.
    path:   the PNG to write (required; after ``paper`` only to keep the documented order).
    Returns ``Path(path)``.
    """
    if path is None:
        raise TypeError("plot_ablation: path is required")
    metrics = list(metrics)
    if not metrics:
        raise ValueError("plot_ablation: metrics is empty")
    ours = _param_table(df, param, metrics, "plot_ablation(df)", bands=True)
    pap = _param_table(paper, param, metrics, "plot_ablation(paper)") if paper is not None else None

    values: list = []
    for t in (ours, pap):
        if t is not None:
            for v in t[param].tolist():
                if v not in values and not (isinstance(v, float) and math.isnan(v)):
                    values.append(v)
    pos, numeric = _x_positions(values)

    n = len(metrics)
    fig = Figure(figsize=(4.2 * n, 3.4), dpi=100)
    axes = fig.subplots(1, n, squeeze=False)[0]
    for ax, m in zip(axes, metrics):
        handles = []
        if len(ours):
            valid = ours[ours[param].isin(pos.keys())]
            g = valid.groupby(param, sort=False)[m]
            mean, std, cnt = g.mean(), g.std(), g.count()
            xs = np.array([pos[v] for v in mean.index])
            order = np.argsort(xs)
            xs, ys = xs[order], mean.to_numpy()[order]
            es = np.nan_to_num(std.to_numpy()[order])
            ok = np.isfinite(ys)
            banded = False
            if f"{m} lo" in valid.columns and ok.any():
                lo = valid.groupby(param, sort=False)[f"{m} lo"].mean()
                hi = valid.groupby(param, sort=False)[f"{m} hi"].mean()
                lo = lo.reindex(mean.index).to_numpy()[order]
                hi = hi.reindex(mean.index).to_numpy()[order]
                banded = _draw_band(ax, xs, lo, hi, ok)
            if ok.any():
                ax.errorbar(
                    xs[ok],
                    ys[ok],
                    yerr=es[ok] if (cnt > 1).any() else None,
                    color=OURS_RGB,
                    marker="o",
                    lw=1.8,
                    capsize=3,
                )
            handles.append(Line2D([], [], color=OURS_RGB, marker="o", lw=1.8, label="ours"))
            if banded:
                handles.append(Patch(facecolor=OURS_RGB, alpha=BAND_ALPHA, label="ours 95 % CI"))
            bad = ~ok
            if bad.any():
                st = valid.groupby(param, sort=False)["status"].agg(
                    lambda s: next((x for x in s if x), "")
                )
                st = st.reindex(mean.index).to_numpy()[order]
                ax.plot(
                    xs[bad],
                    np.zeros(bad.sum()),
                    linestyle="none",
                    marker="X",
                    ms=11,
                    color=MISSING_RGB,
                    transform=ax.get_xaxis_transform(),
                    clip_on=False,
                )
                for x, s in zip(xs[bad], st[bad]):
                    ax.annotate(
                        s or "missing",
                        (x, 0.0),
                        xycoords=ax.get_xaxis_transform(),
                        xytext=(0, 9),
                        textcoords="offset points",
                        ha="center",
                        fontsize=7,
                        color=MISSING_RGB,
                    )
                handles.append(
                    Line2D(
                        [],
                        [],
                        linestyle="none",
                        marker="X",
                        ms=9,
                        color=MISSING_RGB,
                        label="failed / missing",
                    )
                )
        if pap is not None and len(pap):
            pv = pap[pap[param].isin(pos.keys())].groupby(param, sort=False)[m].mean()
            xs = np.array([pos[v] for v in pv.index])
            order = np.argsort(xs)
            xs, ys = xs[order], pv.to_numpy()[order]
            ok = np.isfinite(ys)
            if ok.any():
                ax.plot(
                    xs[ok],
                    ys[ok],
                    color=PAPER_RGB,
                    linestyle="--",
                    marker="s",
                    ms=7,
                    mfc="none",
                    lw=1.4,
                )
                handles.append(
                    Line2D(
                        [],
                        [],
                        color=PAPER_RGB,
                        linestyle="--",
                        marker="s",
                        mfc="none",
                        label="paper",
                    )
                )
        if not values:
            ax.text(0.5, 0.5, "no cells", transform=ax.transAxes, ha="center", va="center")
        if not numeric and values:
            ax.set_xticks([pos[v] for v in values], [str(v) for v in values])
        elif values:
            ax.set_xticks(sorted(pos.values()))
        ax.set_xlabel(param)
        ax.set_ylabel(m)
        ax.set_title(m)
        ax.grid(alpha=0.3)
        if handles:
            ax.legend(handles=handles, fontsize=8, loc="best")
    fig.suptitle(title or f"ablation of {param}")
    fig.tight_layout()
    return _save(fig, path)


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
    return _save(fig, path, dpi=dpi, tight=False)


# ----------------------------------------------------------------------------- attention


def _trace_array(trace: Sequence[Mapping], key: str, where: str) -> np.ndarray:
    """(K,) values of ``key`` over the steps of one trace; missing/None -> NaN."""
    out = np.full(len(trace), np.nan)
    for i, step in enumerate(trace):
        if not isinstance(step, Mapping):
            raise TypeError(f"{where}: step {i} must be a dict, got {type(step).__name__}")
        try:
            out[i] = _as_float(step.get(key))
        except ValueError as e:
            raise ValueError(f"{where}: step {i} key {key!r}: {e}") from None
    return out


def _steps(trace: Sequence[Mapping]) -> np.ndarray:
    if all(isinstance(s, Mapping) and s.get("k") is not None for s in trace):
        return np.array([_as_float(s["k"]) for s in trace])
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
    fig = Figure(figsize=(4.0 * n, 3.4 * (2 if y_hats else 1)), dpi=100, layout="constrained")
    if y_hats:
        top, bottom = fig.subfigures(2, 1, height_ratios=(1.3, 1.0))
    else:
        top, bottom = fig, None
    axes = top.subplots(1, n, squeeze=False)[0]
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
        maps = bottom.subplots(1, len(y_hats), squeeze=False)[0]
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
    fig.suptitle(head)
    return _save(fig, path)


# ----------------------------------------------------------------------------- tables


def plot_table_heatmap(
    df: pd.DataFrame,
    path: str | os.PathLike,
    paper: pd.DataFrame | None = None,
    title: str | None = None,
    fmt: str = "{:+.3f}",
) -> Path:
    """A heatmap of a table's cells: our values, or with ``paper`` our-minus-paper deltas.

    df, paper: rows x columns of numbers (e.g. rows "matr+oca", columns "IR", "RR"); ``paper`` is
               aligned to ``df`` by labels; a cell missing on either side is grey with "n/a".
    Deltas use a diverging map centred on 0 (green = above the paper), values a sequential one.
    Returns ``Path(path)``.
    """
    if not isinstance(df, pd.DataFrame):
        raise TypeError(f"plot_table_heatmap: expected a DataFrame, got {type(df).__name__}")
    ours = df.apply(pd.to_numeric, errors="coerce").astype(np.float64)
    if paper is not None:
        pap = paper.apply(pd.to_numeric, errors="coerce").astype(np.float64)
        vals = ours - pap.reindex(index=ours.index, columns=ours.columns)
    else:
        vals = ours
    a = vals.to_numpy(dtype=np.float64)
    R, Cn = a.shape
    fig = Figure(figsize=(1.2 + 1.1 * max(Cn, 1), 1.0 + 0.45 * max(R, 1)), dpi=100)
    ax = fig.add_subplot()
    finite = np.isfinite(a)
    if paper is not None:
        lim = float(np.abs(a[finite]).max()) if finite.any() else 1.0
        lim = lim or 1.0
        cmap, vmin, vmax = "RdYlGn", -lim, lim
    else:
        cmap = "viridis"
        vmin = float(a[finite].min()) if finite.any() else 0.0
        vmax = float(a[finite].max()) if finite.any() else 1.0
        fmt = fmt if fmt != "{:+.3f}" else "{:.3f}"
    if R and Cn:
        import matplotlib as mpl

        cm = mpl.colormaps[cmap].with_extremes(bad="0.8")
        im = ax.imshow(np.ma.masked_invalid(a), cmap=cm, vmin=vmin, vmax=vmax, aspect="auto")
        fig.colorbar(im, ax=ax, fraction=0.05, label="ours − paper" if paper is not None else "")
        for i in range(R):
            for j in range(Cn):
                txt = fmt.format(a[i, j]) if finite[i, j] else "n/a"
                r, g, b, _ = im.cmap(im.norm(a[i, j])) if finite[i, j] else (0.8, 0.8, 0.8, 1)
                dark = 0.299 * r + 0.587 * g + 0.114 * b < 0.45
                ax.text(
                    j,
                    i,
                    txt,
                    ha="center",
                    va="center",
                    fontsize=8,
                    color="white" if dark else "black",
                )
        ax.set_xticks(range(Cn), [str(c) for c in vals.columns], rotation=30, ha="right")
        ax.set_yticks(range(R), [str(r) for r in vals.index])
    else:
        ax.text(0.5, 0.5, "empty table", transform=ax.transAxes, ha="center", va="center")
        ax.set_axis_off()
    ax.set_title(title or ("ours − paper" if paper is not None else "ours"))
    fig.tight_layout()
    return _save(fig, path)


# ----------------------------------------------------------------------------- paired gains

#: metrics in the order the paper's tables print them; others follow in order of appearance
METRIC_ORDER = ("IR", "RR", "FMR")
#: verdict -> (colour of our point and interval, mark at the panel's right edge)
VERDICTS = {
    "reproduced": ("#2ca02c", "✓"),
    "contradicted": ("#9467bd", "✗"),
    "smaller than printed": ("#1f77b4", "↓"),
    "inconclusive": ("#ff7f0e", "?"),
    None: (OURS_RGB, ""),
}
NO_VALUE_RGB = "#8c8c8c"
SIGNIFICANCE = 0.05


def _is_missing(v) -> bool:
    """None, NaN, pd.NA or NaT (a scalar only; arrays are left to ``_as_float`` to refuse)."""
    if v is None:
        return True
    try:
        return bool(np.ndim(v) == 0 and pd.isna(v))
    except (TypeError, ValueError):
        return False


def _rows(rows, fn: str, numbers: tuple[str, ...]) -> list[tuple[int, Mapping, dict]]:
    """Check a plot's rows: a list of dicts, each with a ``label`` and a ``metric``; returns
    (index, row as given, {label, metric, each of ``numbers`` as a float, NaN when missing})."""
    if isinstance(rows, (str, bytes, Mapping)) or not isinstance(rows, Sequence):
        raise TypeError(f"{fn}: rows must be a list of dicts, got {type(rows).__name__}")
    out = []
    for i, r in enumerate(rows):
        if not isinstance(r, Mapping):
            raise TypeError(f"{fn}: row {i} must be a dict, got {type(r).__name__}")
        for k in ("label", "metric"):
            if k not in r or r[k] is None:
                raise ValueError(f"{fn}: row {i} has no {k!r}")
        row = {"label": str(r["label"]), "metric": str(r["metric"])}
        for k in numbers:
            v = r.get(k)
            try:
                row[k] = math.nan if _is_missing(v) else _as_float(v)
            except ValueError as e:
                raise ValueError(f"{fn}: row {i} key {k!r}: {e}") from None
        out.append((i, r, row))
    return out


def _forest_rows(rows) -> list[dict]:
    """Validate ``plot_forest``'s rows into dicts with float gain / lo / hi / paper / p."""
    out = []
    for i, r, row in _rows(rows, "plot_forest", ("gain", "lo", "hi", "paper", "p")):
        v = r.get("verdict")
        if _is_missing(v):
            v = None
        if v is not None:
            v = str(v).strip().lower() or None
        if v not in VERDICTS:
            raise ValueError(
                f"plot_forest: row {i} verdict {r.get('verdict')!r} is not one of "
                f"{[k for k in VERDICTS if k]} or None"
            )
        row["verdict"] = v
        out.append(row)
    return out


def _paper_marker(ax, value: float, y: float) -> None:
    """The paper's number at (value, y): a grey diamond with a white rim."""
    ax.plot(
        [value], [y], linestyle="none", marker="D", ms=6, color=MISSING_RGB, mec="white",
        mew=0.6, zorder=4,
    )  # fmt: skip


def _no_value_label(ax, x_axes: float, y: float, text: str, ha: str) -> None:
    """A grey italic note at ``x_axes`` (axes fraction) on row ``y`` where a cell has no value."""
    ax.text(
        x_axes, y, text, transform=ax.get_yaxis_transform(), ha=ha, va="center", fontsize=7,
        color=NO_VALUE_RGB, style="italic", zorder=3,
        bbox={"facecolor": "white", "edgecolor": "none", "pad": 1.0, "alpha": 0.85},
    )  # fmt: skip


def _row_labels(ax, slots: list[str], has_value: list[bool], empty: str) -> None:
    """One row per slot, top down; rows without a value greyed and marked "—"; ``empty`` when
    there are no rows."""
    n = len(slots)
    if n:
        ax.set_yticks(range(n), [lab if ok else f"{lab} —" for lab, ok in zip(slots, has_value)])
        for tick, ok in zip(ax.get_yticklabels(), has_value):
            if not ok:
                tick.set_color(NO_VALUE_RGB)
        ax.set_ylim(n - 0.5, -0.5)
    else:
        ax.text(0.5, 0.5, empty, transform=ax.transAxes, ha="center", va="center")
        ax.set_yticks([])
        ax.set_xticks([])


def _interval(ax, lo: float, hi: float, y: float, color, used: set) -> list[float]:
    """An interval [lo, hi] on row ``y`` with end caps (one-sided: the cap only); adds "ci" to
    ``used`` when both ends exist. Returns the finite ends."""
    caps = [x for x in (lo, hi) if np.isfinite(x)]
    if len(caps) == 2:
        ax.plot(caps, [y, y], color=color, lw=1.8, zorder=2, solid_capstyle="butt")
        used.add("ci")
    if caps:
        ax.plot(
            caps, [y] * len(caps), linestyle="none", marker="|", ms=8, mew=1.6, color=color,
            zorder=2,
        )  # fmt: skip
    return caps


def plot_forest(
    rows: Sequence[Mapping],
    path: str | os.PathLike,
    title: str | None = None,
    metric_label: str | Mapping[str, str] | None = None,
) -> Path:
    """A forest plot of paired gains (e.g. X+OCA − X+Ref) with their intervals.

    rows: one dict per gain, with keys
          ``label``   str, the row's name, e.g. "Matr+OCA @ scannet";
          ``metric``  str, "IR" | "RR" | "FMR" (any other name gets a panel too);
          ``gain``, ``lo``, ``hi``  floats, our gain and its 95 % interval (NaN / None = none);
          ``paper``   float or None / NaN, the paper's printed gain;
          ``p``       float or NaN, the p-value of the gain;
          ``verdict`` None | "reproduced" | "contradicted" | "inconclusive".
          Only ``label`` and ``metric`` are required.
    One panel per metric (IR, RR, FMR first, side by side), rows sharing the y axis: a label
    is one row, in order of first appearance (a label repeated within a metric gets a row of its
    own). Each gain is a point with a horizontal line over [lo, hi] (caps at the ends, so
    lo == hi still shows), filled when p < 0.05 and hollow otherwise; the paper's gain is a red
    diamond; the verdict colours the point and interval (green reproduced, purple contradicted,
    orange inconclusive, blue none) and puts ✓ / ✗ / ? at the panel's right edge. A gain with
    no value says "no value" in grey; a label with no value in any panel is grey with " —".
    metric_label: the x-axis label, one string or a dict metric -> string
          (default "<metric> gain over X+Ref").
    Returns ``Path(path)``.
    """
    rows = _forest_rows(rows)
    metrics = _panel_metrics(rows)

    # y slots: one per label, in order; a (label, metric) seen again opens a new slot
    slots, where = _label_slots(rows)
    n = len(slots)
    has_value = [False] * n
    for r, y in zip(rows, where):
        if any(np.isfinite(r[k]) for k in ("gain", "lo", "hi")):
            has_value[y] = True

    npan = max(len(metrics), 1)
    fig = Figure(figsize=(1.0 + 3.4 * npan, 1.6 + 0.3 * max(n, 1)), dpi=100)
    axes = fig.subplots(1, npan, squeeze=False, sharey=True)[0]
    used = set()  # which legend entries apply
    for ax, m in zip(axes, metrics):
        mine = [(r, y) for r, y in zip(rows, where) if r["metric"] == m]
        vals = [
            v for r, _ in mine for v in (r["gain"], r["lo"], r["hi"], r["paper"]) if np.isfinite(v)
        ]
        lo_x, hi_x = min(vals + [0.0]), max(vals + [0.0])
        pad = 0.08 * (hi_x - lo_x) or 0.05 * max(abs(lo_x), abs(hi_x)) or 0.05
        # room at the right edge for the verdict marks
        right = (
            hi_x
            + pad
            + (0.1 * (hi_x - lo_x + 2 * pad) if any(r["verdict"] for r, _ in mine) else 0)
        )
        ax.set_xlim(lo_x - pad, right)
        ax.axvline(0.0, color="black", lw=0.9, zorder=1)
        for y in range(1, n, 2):  # zebra stripes guide the eye across panels
            ax.axhspan(y - 0.5, y + 0.5, color="0.95", lw=0, zorder=0)
        for r, y in mine:
            col, mark = VERDICTS[r["verdict"]]
            used.add(("verdict", r["verdict"]))
            g, lo, hi = r["gain"], r["lo"], r["hi"]
            _interval(ax, lo, hi, y, col, used)
            if np.isfinite(g):
                sig = np.isfinite(r["p"]) and r["p"] < SIGNIFICANCE
                ax.plot(
                    [g],
                    [y],
                    linestyle="none",
                    marker="o",
                    ms=7,
                    mew=1.6,
                    color=col,
                    mfc=col if sig else "white",
                    zorder=3,
                )
                used.add("sig" if sig else "nonsig")
            elif not (np.isfinite(lo) or np.isfinite(hi)):
                _no_value_label(ax, 0.5, y, "no value", "center")
            if np.isfinite(r["paper"]):
                _paper_marker(ax, r["paper"], y)
                used.add("paper")
            if mark:
                ax.text(
                    0.985,
                    y,
                    mark,
                    transform=ax.get_yaxis_transform(),
                    ha="right",
                    va="center",
                    fontsize=10,
                    color=col,
                    fontweight="bold",
                )
        if isinstance(metric_label, Mapping):
            xl = metric_label.get(m, f"{m} gain over X+Ref")
        else:
            xl = metric_label or f"{m} gain over X+Ref"
        ax.set_xlabel(xl)
        ax.set_title(m)
        ax.grid(axis="x", alpha=0.3)
    _row_labels(axes[0], slots, has_value, "no gains")

    handles = []
    verdicts_used = [v for v in VERDICTS if ("verdict", v) in used]
    # the marker shapes in the legend: our blue, or neutral when the verdicts colour the points
    shape = OURS_RGB if verdicts_used in ([], [None]) else "0.25"
    if "sig" in used:
        handles.append(
            Line2D([], [], linestyle="none", marker="o", color=shape, label="gain, p < 0.05")
        )
    if "nonsig" in used:
        handles.append(
            Line2D(
                [],
                [],
                linestyle="none",
                marker="o",
                color=shape,
                mfc="white",
                label="gain, p ≥ 0.05 or n/a",
            )
        )
    if "ci" in used:
        handles.append(Line2D([], [], color=shape, lw=1.8, marker="|", label="95 % CI"))
    if "paper" in used:
        handles.append(
            Line2D([], [], linestyle="none", marker="D", color=MISSING_RGB, label="paper's gain")
        )
    if verdicts_used not in ([], [None]):
        for v in verdicts_used:
            col, mark = VERDICTS[v]
            handles.append(Patch(facecolor=col, label=f"{mark} {v}" if v else "no verdict"))
    fig.suptitle(title or "paired gains over X+Ref (95 % CI)")
    fig.tight_layout()
    if handles:
        fig.legend(
            handles=handles,
            loc="upper center",
            bbox_to_anchor=(0.5, 0.0),
            ncol=min(len(handles), 4),
            fontsize=8,
            frameon=False,
        )
    return _save(fig, path)


# ----------------------------------------------------------------------------- table summary


def _summary_rows(rows) -> list[dict]:
    """Validate ``plot_summary``'s rows into dicts with float value / lo / hi / paper."""
    out = []
    for _, r, row in _rows(rows, "plot_summary", ("value", "lo", "hi", "paper")):
        status, group = r.get("status"), r.get("group")
        row["status"] = None if _is_missing(status) else str(status)
        row["group"] = None if _is_missing(group) else str(group)
        out.append(row)
    return out


def _panel_metrics(rows: list[dict]) -> list[str]:
    """The metrics of ``rows`` in panel order: those of :data:`METRIC_ORDER` first, then the
    others in order of first appearance."""
    metrics = [m for m in METRIC_ORDER if any(r["metric"] == m for r in rows)]
    return metrics + list(dict.fromkeys(r["metric"] for r in rows if r["metric"] not in metrics))


def _label_slots(rows: list[dict]) -> tuple[list[str], list[int]]:
    """One y slot per label in order of first appearance; a (label, metric) seen again opens a
    slot of its own. Returns (slot labels, each row's slot)."""
    slots: list[str] = []
    taken: list[set] = []
    where: list[int] = []
    for r in rows:
        y = next(
            (
                j
                for j, (lab, t) in enumerate(zip(slots, taken))
                if lab == r["label"] and r["metric"] not in t
            ),
            None,
        )
        if y is None:
            slots.append(r["label"])
            taken.append(set())
            y = len(slots) - 1
        taken[y].add(r["metric"])
        where.append(y)
    return slots, where


def plot_summary(
    rows: Sequence[Mapping],
    path: str | os.PathLike,
    title: str | None = None,
    metric_label: str | Mapping[str, str] | None = None,
) -> Path:
    """A table at a glance: every cell's value with its 95 % interval beside the paper's number.

    rows: one dict per cell and metric, with keys
          ``label``   str, the cell, e.g. "Matr+OCA";
          ``metric``  str, "IR" | "RR" | "FMR" (any other name gets a panel too);
          ``value``, ``lo``, ``hi``  floats, ours and its 95 % interval (NaN / None = none);
          ``paper``   float or None / NaN, the paper's number;
          ``status``  optional str, "ok" | "missing" | "failed: ..." (said where no value);
          ``group``   optional str, e.g. the baseline: a thin line separates the groups.
          Only ``label`` and ``metric`` are required.
    One panel per metric (IR, RR, FMR first, side by side), rows sharing the y axis, one row per
    label in order of first appearance. Ours is a blue point with a line over [lo, hi] (caps at
    the ends); the paper's number a red diamond. A cell without our value says its status
    ("missing", "failed") in grey at the panel's left edge; a label with no value in any panel
    is grey with " —".
    metric_label: the x-axis label, one string or a dict metric -> string (default the metric).
    Returns ``Path(path)``.
    """
    rows = _summary_rows(rows)
    metrics = _panel_metrics(rows)
    slots, where = _label_slots(rows)
    n = len(slots)
    has_value = [False] * n
    group = [None] * n
    for r, y in zip(rows, where):
        has_value[y] = has_value[y] or any(np.isfinite(r[k]) for k in ("value", "lo", "hi"))
        group[y] = group[y] if group[y] is not None else r["group"]

    npan = max(len(metrics), 1)
    fig = Figure(figsize=(1.4 + 3.2 * npan, 1.6 + 0.3 * max(n, 1)), dpi=100)
    axes = fig.subplots(1, npan, squeeze=False, sharey=True)[0]
    used = set()
    breaks = [y for y in range(1, n) if group[y] != group[y - 1]]
    for ax, m in zip(axes, metrics):
        mine = [(r, y) for r, y in zip(rows, where) if r["metric"] == m]
        vals = [
            v for r, _ in mine for v in (r["value"], r["lo"], r["hi"], r["paper"]) if np.isfinite(v)
        ]
        lo_x, hi_x = min(vals + [0.0]), max(vals + [0.0])
        pad = 0.06 * (hi_x - lo_x) or 0.05 * max(abs(lo_x), abs(hi_x)) or 0.05
        ax.set_xlim(lo_x - (pad if lo_x < 0 else 0.0), hi_x + pad)
        if not breaks:
            for y in range(1, n, 2):  # zebra stripes guide the eye across panels
                ax.axhspan(y - 0.5, y + 0.5, color="0.95", lw=0, zorder=0)
        for y in breaks:
            ax.axhline(y - 0.5, color="0.7", lw=0.7, zorder=1)
        for r, y in mine:
            v, lo, hi = r["value"], r["lo"], r["hi"]
            caps = _interval(ax, lo, hi, y, OURS_RGB, used)
            if np.isfinite(v):
                ax.plot([v], [y], linestyle="none", marker="o", ms=6, color=OURS_RGB, zorder=3)
                used.add("ours")
            elif not caps:
                status = (r["status"] or "no value").split(":")[0]
                _no_value_label(ax, 0.02, y, "no value" if status == "ok" else status, "left")
            if np.isfinite(r["paper"]):
                _paper_marker(ax, r["paper"], y)
                used.add("paper")
        if isinstance(metric_label, Mapping):
            ax.set_xlabel(metric_label.get(m, m))
        else:
            ax.set_xlabel(metric_label or m)
        ax.set_title(m)
        ax.grid(axis="x", alpha=0.3)
    _row_labels(axes[0], slots, has_value, "no cells")
    handles = []
    if "ours" in used or "ci" in used:
        label = "ours, 95 % interval" if "ci" in used else "ours"
        handles.append(Line2D([], [], color=OURS_RGB, lw=1.8, marker="o", label=label))
    if "paper" in used:
        handles.append(
            Line2D([], [], linestyle="none", marker="D", color=MISSING_RGB, label="paper")
        )
    fig.suptitle(title or "ours (95 % interval) and the paper")
    fig.tight_layout()
    if handles:
        fig.legend(
            handles=handles,
            loc="upper center",
            bbox_to_anchor=(0.5, 0.0),
            ncol=len(handles),
            fontsize=8,
            frameon=False,
        )
    return _save(fig, path)
