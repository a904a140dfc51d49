"""``python -m oca_bench.bench pairs [--root DIR] [--format F] [--scale S] [--split-protocol P]
[--frames N] [--reps R]``: the cost of building a pair index (:mod:`oca_bench.data.pairs`) with a
scale's pair settings, and of reusing it from the cache.

Without ``--root`` it generates one synthetic 7-Scenes sequence of ``--frames`` frames at 640x480
(the real frames' size) in a temporary folder. Each of ``--reps`` repetitions builds the index
into a fresh cache folder (cold) and then loads it back (warm, the rerun case); reported: the
median and max build, the median reuse, frames read, pairs per split, and the median of the
per-phase times of the last build (reading frames, back-projecting and thinning, fusing fragments,
overlaps) measured by :func:`profile_build`.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import asdict
from pathlib import Path
from statistics import median

from oca_bench.bench import machine_info, scale_config, write_json
from oca_bench.data.build import PAIR_SETTINGS
from oca_bench.data.pairs import PairParams, build_pair_index


def pair_params(scale_data: dict) -> PairParams:
    """The :class:`PairParams` a scale's ``data`` section sets (the rest at their defaults)."""
    fields = set(PairParams.__dataclass_fields__)
    return PairParams(**{k: v for k, v in scale_data.items() if k in fields and k in PAIR_SETTINGS})


def main(argv: list[str]) -> dict:
    ap = argparse.ArgumentParser(prog="python -m oca_bench.bench pairs")
    ap.add_argument("--root", default=None, help="a dataset root (default: generated)")
    ap.add_argument("--format", default="seven_scenes")
    ap.add_argument("--scale", default="cpu")
    ap.add_argument("--split-protocol", default="temporal")
    ap.add_argument("--frames", type=int, default=200, help="generated frames (no --root)")
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args(argv)
    params = pair_params(scale_config(args.scale)["data"])
    builds, reuses, index = [], [], None
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.root) if args.root else _generate(Path(tmp) / "data", args.frames)
        for rep in range(args.reps):
            cache = Path(tmp) / f"cache{rep}"
            kwargs = dict(split_protocol=args.split_protocol, params=params, cache_dir=cache)
            t0 = time.perf_counter()
            index = build_pair_index(args.format, root, **kwargs)
            builds.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            again = build_pair_index(args.format, root, **kwargs)
            reuses.append(time.perf_counter() - t0)
            assert again["key"] == index["key"]
    splits = {s: sum(r["split"] == s for r in index["records"]) for s in ("train", "val", "test")}
    out = {
        "machine": machine_info(),
        "root": args.root or f"generated: one 7-Scenes sequence of {args.frames} frames at 640x480",
        "format": args.format,
        "scale": args.scale,
        "split_protocol": args.split_protocol,
        "params": asdict(params),
        "pairs": splits,
        "skips": index["skips"],
        "build_median_s": round(median(builds), 2),
        "build_max_s": round(max(builds), 2),
        "reuse_median_s": round(median(reuses), 3),
        "reps": args.reps,
    }
    path = write_json("pairs", out)
    print(
        f"pair index of {out['root']} ({args.format}, scale={args.scale}, {args.split_protocol}):"
        f" {splits} pairs; build median {out['build_median_s']} s (max {out['build_max_s']} s),"
        f" reuse {out['reuse_median_s']} s over {args.reps} reps -> {path}"
    )
    return out


def _generate(root: Path, frames: int) -> Path:
    from oca_bench.data.synthetic.generator import generate

    generate(
        root, "seven_scenes", scenes=1, frames=frames, sequences_per_scene=1, image_hw=(480, 640)
    )
    return root
