"""ODE-driven cross-attention (OCA), the paper's non-parametric refinement layer: the layer and
its fast paths (``layer``), the other propagation forms and design switches (``forms``) and the
masked softmax and attention statistics both use (``attention``).

``OCA(T=3, tau=0.1, gamma=2.0, omega=0.1, form="paper")``: ``forward(x, y) -> (x_out, y_out)``.
"""

from __future__ import annotations

__all__ = ["OCA", "build_oca"]


def __getattr__(name: str):
    """``OCA`` and ``build_oca`` from :mod:`oca_bench.oca.layer`, imported on first use: the
    torch-free :mod:`oca_bench.oca.settings` (read by the config schema) stays light."""
    if name in __all__:
        from oca_bench.oca import layer

        return getattr(layer, name)
    raise AttributeError(f"module 'oca_bench.oca' has no attribute {name!r}")
