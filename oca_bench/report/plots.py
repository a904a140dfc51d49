"""The plots of the tables (``plots/`` of a parent run,
:func:`oca_bench.report.tables.build_tables`): an ablation's curves, a forest plot of paired
gains and a table at a glance.

Every function here is pure: explicit arguments in (pandas frames, plain dicts), one PNG file
out, written atomically (:func:`oca_bench.viz.style.save_png`, which these plots share with the
dashboard's, :mod:`oca_bench.viz.dashboard`).

- ``plot_ablation(df, param, metrics=("IR", "RR"), paper=None, path=...)``: one panel per metric
  against the swept parameter; the paper's published values as a dashed line beside ours;
  missing / failed cells (NaN) marked with a cross at the panel's bottom edge.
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
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from oca_bench.viz.style import MISSING_RGB, OURS_RGB, PAPER_RGB, as_float, save_png

__all__ = ["plot_ablation", "plot_forest", "plot_summary", "VERDICTS"]

BAND_ALPHA = 0.2  # the shaded confidence band around our ablation curve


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
    return save_png(fig, path)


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
                row[k] = math.nan if _is_missing(v) else as_float(v)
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
    return save_png(fig, path)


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
    return save_png(fig, path)
