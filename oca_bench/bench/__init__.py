"""Micro-benchmarks: ``python -m oca_bench.bench <name> [args]`` runs ``oca_bench.bench.<name>``.

Each benchmark module defines ``main(argv) -> dict``, prints a table and writes
``outputs/bench/<name>.json``. Quote medians and ratios measured side by side in one run.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import torch

from oca_bench import default_root
from oca_bench.atomic import atomic_write_text


def bench_dir() -> Path:
    out = Path(os.environ.get("OCA_BENCH_OUTPUTS", default_root() / "outputs")) / "bench"
    out.mkdir(parents=True, exist_ok=True)
    return out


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


def median(xs: list[float]) -> float:
    s = sorted(xs)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])
