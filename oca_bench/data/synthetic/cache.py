"""The on-disk cache of generated datasets: :func:`ensure_synthetic` generates a dataset once
per parameter set (the generator's identity, the format, domain, sizes and seed): into a
temporary folder renamed into place, with a completion marker (:data:`MARKER`) holding the
parameters; a dataset of other parameters at the same place is replaced."""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path

from oca_bench.data.synthetic import generator

log = logging.getLogger("oca_bench.data")

MARKER = ".oca_bench_synthetic.json"


def ensure_synthetic(
    root: str | Path,
    fmt: str,
    domain: str = "seven_scenes_like",
    scenes: int = 2,
    frames: int = 100,
    seed: int = 0,
    image_hw: tuple[int, int] = (120, 160),
    sequences_per_scene: int = 2,
    processes: int = 1,
) -> Path:
    """Generate the dataset at ``root`` unless a completion marker with the same parameters is
    there. Generation goes to a temporary sibling folder, renamed into place when complete; a
    dataset with other parameters at ``root`` is replaced (under a file lock). ``processes``:
    how many processes write its scenes (the same files either way). Returns ``root``."""
    from filelock import FileLock

    root = Path(root)
    params = {
        **generator.generator_identity(domain),  # "version", "domain_params"
        "format": fmt,
        "domain": domain,
        "scenes": int(scenes),
        "frames": int(frames),
        "seed": int(seed),
        "image_hw": [int(image_hw[0]), int(image_hw[1])],
        "sequences_per_scene": int(sequences_per_scene),
    }

    def current() -> dict | None:
        try:
            return json.loads((root / MARKER).read_text())["params"]
        except (OSError, ValueError, KeyError, TypeError):
            return None

    if current() == json.loads(json.dumps(params)):
        return root
    root.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(root) + ".lock"):
        if current() == json.loads(json.dumps(params)):
            return root
        tmp = root.parent / f".{root.name}.tmp-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        log.info("generating synthetic %s data (%s) at %s", domain, fmt, root)
        summary = generator.generate(
            tmp, fmt, domain, scenes, frames, seed, image_hw, sequences_per_scene, processes
        )
        (tmp / MARKER).write_text(json.dumps({"params": params, "seconds": summary["seconds"]}))
        if root.exists():
            stale = root.parent / f".{root.name}.stale-{os.getpid()}"
            os.rename(root, stale)
            os.rename(tmp, root)
            shutil.rmtree(stale, ignore_errors=True)
        else:
            os.rename(tmp, root)
    return root
