"""A few real batches for a scale, through the data path (benchmarks, quick checks).

``sample_batches(scale_cfg, n, seed=0) -> list[dict]`` generates a tiny synthetic 7-Scenes-like
dataset (:func:`oca_bench.data.synthetic.cache.ensure_synthetic`: one room, two sequences, about
enough frames for ``n`` test pairs at the scale's fragment settings, :func:`frames_for`),
builds its pairs (:func:`oca_bench.data.build.build_source_datasets`, the scale's ``data``
section, no augmentation), calibrates the neighbour limits on its training split
(:func:`~oca_bench.data.collate.calibrate_neighbors`) and collates ``n`` evenly spaced test
pairs with :class:`~oca_bench.data.collate.PyramidCollate`: the batches an evaluation of that
scale sees (with GT pixel-point pairs). ``sample_batch(scale_cfg, seed)`` is the first of them.

``scale_cfg`` is a composed ``scale`` node as a plain dict (its ``data`` section is read;
:func:`oca_bench.bench.scale_config` composes one by name). The data goes to ``cache_dir``
when given (kept, reused by a later call with the same settings), else to a temporary folder
removed before returning. Deterministic for a seed.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

DOMAIN = "seven_scenes_like"
MAX_ATTEMPTS = 4  # frames per sequence doubled at most 3 times


def frames_for(data: Mapping, n: int) -> int:
    """Frames per sequence for about ``n`` test pairs: fragments of ``fragment_frames``
    frames with up to ``max_pairs_per_fragment`` images each, the images up to
    ``max_image_offset`` frames after the fragment (a first guess: :func:`sample_batches`
    doubles it while the test split has fewer than ``n`` pairs)."""
    per_fragment = max(1, int(data.get("max_pairs_per_fragment", 4)))
    fragments = math.ceil(n / per_fragment)
    return int(data["fragment_frames"]) * fragments + int(data.get("max_image_offset", 0))


def sample_batches(
    scale_cfg: Mapping,
    n: int = 1,
    seed: int = 0,
    *,
    cache_dir: str | Path | None = None,
    domain: str = DOMAIN,
    calibration_samples: int = 20,
) -> list[dict]:
    """``n`` collated test pairs of a generated dataset sized by ``scale_cfg`` (module doc)."""
    if n < 1:
        raise ValueError(f"sample_batches: n must be >= 1, got {n}")
    if cache_dir is None:
        with tempfile.TemporaryDirectory(prefix="oca_bench_sample_") as tmp:
            return _sample(scale_cfg, n, seed, Path(tmp), domain, calibration_samples)
    return _sample(scale_cfg, n, seed, Path(cache_dir), domain, calibration_samples)


def sample_batch(scale_cfg: Mapping, seed: int = 0, **kw) -> dict:
    """One collated test pair (:func:`sample_batches` with ``n=1``)."""
    return sample_batches(scale_cfg, 1, seed, **kw)[0]


def _sample(
    scale_cfg: Mapping, n: int, seed: int, work: Path, domain: str, calibration_samples: int
) -> list[dict]:
    from oca_bench.data.build import build_source_datasets
    from oca_bench.data.collate import PyramidCollate, calibrate_neighbors

    data = dict(scale_cfg["data"])
    h, w = (int(v) for v in data["image_hw"])
    frames = frames_for(data, n)
    for attempt in range(MAX_ATTEMPTS):
        source = {
            "format": "seven_scenes",
            "root": str(work / f"{domain}-{h}x{w}-{frames}f-seed{seed}"),
            "synthetic": True,
            "domain": domain,
            "scenes": 1,
            "frames": frames,
            "sequences_per_scene": 2,  # seq-01: train (calibration), seq-02: test
            "seed": int(seed),
            "split_protocol": "official",  # 7-Scenes' split files
            "on_bad_frame": "skip",  # as conf/data/synthetic.yaml
            "pairs": {"augment_train": False},
        }
        ds = build_source_datasets(source, data, cache_dir=work / "pairs", seed=int(seed))
        test = ds["test"]
        if len(test) >= n:
            break
        if attempt + 1 == MAX_ATTEMPTS:
            raise RuntimeError(
                f"sample_batches: {len(test)} test pairs at scale {scale_cfg.get('name')!r} "
                f"with {frames} frames per sequence, {n} wanted"
            )
        frames *= 2
    kw = {k: data[k] for k in ("num_stages", "base_voxel_m", "radius_factor")}
    calib = ds["train"] if len(ds["train"]) else test
    limits = data.get("neighbor_limits") or calibrate_neighbors(
        calib, kw, max_samples=calibration_samples
    )
    collate = PyramidCollate(neighbor_limits=limits, **kw)
    picks = np.linspace(0, len(test) - 1, n).round().astype(int)
    return [collate([test[int(i)]]) for i in picks]


__all__ = ["frames_for", "sample_batch", "sample_batches"]
