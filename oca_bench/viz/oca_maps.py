"""The paper's Fig. 7 kind of maps: Ŷ[k] and ρ(A[k]) over OCA's steps, from a layer's trace.

``oca_bench.oca.attention.attention_stats`` records, at every step k = 0..T of a traced layer, a
block of Ŷ[k] = ŷ[k]ŷ[k]ᵀ on the first 16 valid point nodes ("y_block") and of ρ(A[k]) on the
first 16 valid image nodes and the same point nodes ("rho_block"). :func:`plot_attention_maps`
draws them as two rows of heatmaps, one column per step: |Ŷ[k]| on [0, 1] (a sparser Ŷ = more
discriminative point features, the paper's reading of Fig. 7) and ρ(A[k]) on one scale shared by
its steps (a sharper ρ = less attention ambiguity). The evaluation logs it as
``plots/oca_attention_maps.png`` beside the entropy / top-1 curves
(``oca_bench.viz.dashboard.plot_attention_evolution``).

    has_blocks(trace) -> bool
    plot_attention_maps(trace, path, title=None) -> Path     # PNG, matplotlib's Agg backend
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from oca_bench.viz.style import save_png

BLOCK_KEYS = ("y_block", "rho_block")


def has_blocks(trace) -> bool:
    """Whether ``trace`` (a list over steps of dicts) carries non-empty blocks at every step
    (a pair without a valid node has empty ones)."""
    return (
        isinstance(trace, Sequence)
        and len(trace) > 0
        and all(
            isinstance(s, Mapping) and all(_nonempty(s.get(k)) for k in BLOCK_KEYS) for s in trace
        )
    )


def _nonempty(block) -> bool:
    return block is not None and np.asarray(block, dtype=object).size > 0


def _block(step: Mapping, key: str, i: int) -> np.ndarray:
    value = step[key]
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2:
        raise ValueError(f"plot_attention_maps: step {i} {key!r} must be 2-D, got {arr.shape}")
    return arr


def plot_attention_maps(
    trace: Sequence[Mapping], path: str | os.PathLike, title: str | None = None
) -> Path:
    """Two rows of heatmaps over the steps of one trace: |Ŷ[k]| (top) and ρ(A[k]) (bottom).

    trace: list over the steps k = 0..T of dicts with "y_block" and "rho_block" (2-D lists or
        arrays; ``oca_bench.oca.attention.attention_stats``) and optionally "k" (default: the
        position).
    Returns ``Path(path)``, written atomically.
    """
    if not has_blocks(trace):
        raise ValueError("plot_attention_maps: every step needs 'y_block' and 'rho_block'")
    ys = [_block(s, "y_block", i) for i, s in enumerate(trace)]
    rhos = [_block(s, "rho_block", i) for i, s in enumerate(trace)]
    ks = [s.get("k", i) for i, s in enumerate(trace)]
    rho_max = max(1e-12, max(float(r.max()) if r.size else 0.0 for r in rhos))
    n = len(trace)
    # fixed margins, not the constrained layout: its repeated measuring passes were about two
    # thirds of this figure's time (untickmarked square heatmaps need no measuring)
    width = 1.9 * n + 1.4  # inches: margins below in inches, as fractions of it
    fig = Figure(figsize=(width, 4.2), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, n, squeeze=False)
    fig.subplots_adjust(
        left=0.3 / width, right=1 - 0.5 / width, top=0.86, bottom=0.03, wspace=0.1, hspace=0.22
    )
    top = bottom = None
    for j in range(n):
        top = axes[0, j].imshow(
            np.abs(ys[j]), cmap="viridis", vmin=0.0, vmax=1.0, interpolation="nearest"
        )
        bottom = axes[1, j].imshow(
            rhos[j], cmap="magma", vmin=0.0, vmax=rho_max, interpolation="nearest"
        )
        axes[0, j].set_title(f"|Ŷ[{ks[j]}]|", fontsize=9)
        axes[1, j].set_title(f"ρ(A[{ks[j]}])", fontsize=9)
        for ax in axes[:, j]:
            ax.set_xticks([])
            ax.set_yticks([])
    axes[0, 0].set_ylabel(f"points ({ys[0].shape[0]})", fontsize=8)
    axes[1, 0].set_ylabel(f"pixels ({rhos[0].shape[0]})", fontsize=8)
    fig.colorbar(top, ax=axes[0, :].tolist(), shrink=0.8)
    fig.colorbar(bottom, ax=axes[1, :].tolist(), shrink=0.8)
    fig.suptitle(title or "OCA: Ŷ[k] and ρ(A[k]) over the steps", fontsize=10)
    return save_png(fig, path, tight=False)


__all__ = ["BLOCK_KEYS", "has_blocks", "plot_attention_maps"]
