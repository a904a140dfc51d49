"""Micro-benchmarks: ``python -m oca_bench.bench <name> [args]`` runs ``oca_bench.bench.<name>``.

Each benchmark module defines ``main(argv) -> dict``, prints a table and writes
``outputs/bench/<name>.json``. Quote medians and ratios measured side by side in one run.

``scale_config(name)`` is the ``scale`` node of ``config`` composed with ``scale=<name>`` (the
scale's recipe merged in, as an experiment sees it), a plain dict; batches for a scale come
from the data path (:func:`oca_bench.data.sample.sample_batches`).
"""

from __future__ import annotations

import copy
import functools
import json
import os
import platform
import time
from pathlib import Path

import torch

from oca_bench import default_root
from oca_bench.util.atomic import atomic_write_text


def bench_dir() -> Path:
    out = Path(os.environ.get("OCA_BENCH_OUTPUTS", default_root() / "outputs")) / "bench"
    out.mkdir(parents=True, exist_ok=True)
    return out


def sample_cache_dir() -> Path:
    """Where the benchmarks keep the small generated datasets of their batches
    (:func:`oca_bench.data.sample.sample_batches`): ``outputs/cache/samples``."""
    return bench_dir().parent / "cache" / "samples"


def machine_info() -> dict:
    return {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }


def write_json(name: str, payload: dict) -> Path:
    """Atomically write ``outputs/bench/<name>.json``."""
    return atomic_write_text(bench_dir() / f"{name}.json", json.dumps(payload, indent=2))


def scale_config(name: str, overrides: tuple[str, ...] = ()) -> dict:
    """The composed ``scale`` node of ``scale=<name>`` (plus ``overrides``), resolved; a copy
    per call. Composes with Hydra's compose API (it resets Hydra's global state: not for use
    inside a running Hydra app)."""
    return copy.deepcopy(_scale_config(name, tuple(overrides)))


@functools.lru_cache(maxsize=16)
def _scale_config(name: str, overrides: tuple[str, ...]) -> dict:
    from oca_bench.config.compose import compose
    from oca_bench.config.options import plain

    return plain(compose([f"scale={name}", *overrides]).scale)
