"""Baseline adapters on the shared skeleton: one module per baseline (see base.py).

``build_adapter(name, **kwargs)`` finds the adapter whose class attribute ``name`` matches in the
module ``oca_bench/models/baselines/<name>.py`` (imported on demand) or, for a baseline from
outside the package, an entry point of the group ``oca_bench.baselines``.
"""

from oca_bench.models.baselines.base import (
    ENTRY_POINT_GROUP,
    BaselineAdapter,
    adapter_class,
    available_adapters,
    build_adapter,
    register_adapter,
)

__all__ = [
    "ENTRY_POINT_GROUP",
    "BaselineAdapter",
    "adapter_class",
    "available_adapters",
    "build_adapter",
    "register_adapter",
]
