"""What the plots of the dashboard (:mod:`oca_bench.viz.dashboard`) and of the tables
(:mod:`oca_bench.report.plots`) share: their colours and :func:`save_png`, which renders a
``matplotlib.figure.Figure`` (no pyplot state, no screen, no global backend switch) as a PNG
written atomically (temporary file in the target folder, then ``os.replace``), so a reader never
sees a half-written picture and a crash leaves no temporary file behind; :func:`as_float` reads
one number of a plot's input."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from oca_bench.util.atomic import atomic_open

OURS_RGB = "#1f77b4"  # our values
PAPER_RGB = "#7f7f7f"  # the paper's
MISSING_RGB = "#d62728"  # missing / failed cells, the paper's gain


def save_png(fig: Figure, path: str | os.PathLike, dpi: float | None = None, tight: bool = True):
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


def as_float(v) -> float:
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


__all__ = ["MISSING_RGB", "OURS_RGB", "PAPER_RGB", "as_float", "save_png"]
