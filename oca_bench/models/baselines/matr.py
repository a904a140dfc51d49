"""Matr: 2D3D-MATR itself (Li et al., ICCV 2023), the adapter that changes nothing.

Every hook keeps the `BaselineAdapter` default: no change to the fine or coarse features, the
coarse distance sqrt(2 - 2 cos + 1e-8), the default mutual top-k coarse matcher, no extra loss.
"""

from __future__ import annotations

from oca_bench.models.baselines.base import BaselineAdapter, register_adapter


@register_adapter
class MatrAdapter(BaselineAdapter):
    """2D3D-MATR as published (docs/reference.md M2-M5)."""

    name = "matr"
    label = "Matr"
    schedule = "one_stage"
