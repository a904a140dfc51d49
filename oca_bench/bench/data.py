"""Benchmark the data layer: the synthetic generator and the collate.

``python -m oca_bench.bench data [--frames 1000] [--hw 120x160] [--samples 15] [--keep DIR]``

1. generator: ``synthetic.generate`` writing ``--frames`` frames (5 scenes x 2 sequences) at
   ``--hw`` in 7-Scenes format (budget: 1000 frames at 120x160 in <= 60 s);
2. pair index: fragments of 25 frames at 1 cm voxels over that data;
3. per sample, on one core: ``PairDataset[i]`` (image + depth + cloud + GT correspondences)
   and ``PyramidCollate`` at paper settings (30k points, 0.025 m base voxel, radius factor 2.5,
   calibrated limits; budget: collate <= 150 ms, wall-clock median), and the same at the cpu
   scale (4096 points). Besides the collate's wall and CPU time, each sample's pyramid is built
   again three times, interleaved (order rotating): by ``build_pyramid`` with its per-part CPU
   times (its backend, normally the compiled kernel), by ``build_pyramid`` on its numpy /
   scipy / Open3D path (what runs where the kernel is not built), and by the reference below
   (the scipy-only implementation that preceded both), so that a run on a busy machine still
   gives like-for-like ratios and the breakdowns.

Writes ``outputs/bench/data.json``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path
from statistics import median

import numpy as np

from oca_bench.bench import machine_info, write_json

GEN_BUDGET_S = 60.0
COLLATE_BUDGET_MS = 150.0


def _reference_grid(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """The grid subsample as it was (np.unique on the voxel keys), kept as is for the timing:
    ``grid_subsample`` now counts keys instead, with the same output."""
    p = points.astype(np.float64)
    origin = np.floor(p.min(0) / voxel_m) * voxel_m
    keys = np.floor((p - origin) / voxel_m).astype(np.int64)
    dims = keys.max(0) + 1
    flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    _, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    out = np.zeros((len(counts), 3), np.float64)
    for d in range(3):
        out[:, d] = np.bincount(inverse, weights=p[:, d], minlength=len(counts))
    return (out / counts[:, None]).astype(np.float32)


def reference_pyramid(points, num_stages, base_voxel_m, radius_factor, limits, timings=None):
    """The scipy-only pyramid that ``oca_bench.data.point_pyramid.build_pyramid`` replaced (one
    ``cKDTree.query(k=limit, distance_upper_bound=r)`` per list, one tree per level), for the
    side-by-side timing; the same lists up to the order of equidistant neighbours."""
    from scipy.spatial import cKDTree

    from oca_bench.data.point_pyramid import CpuClock

    clock = CpuClock({} if timings is None else timings)

    def query(tree, q, r, k):
        return np.asarray(tree.query(q, k=k, distance_upper_bound=r)[1], np.int64).reshape(-1, k)

    pts = [np.ascontiguousarray(points, np.float32)]
    for i in range(1, num_stages):
        pts.append(clock(f"grid_{i}", _reference_grid, pts[-1], base_voxel_m * 2**i))
    trees = [clock(f"neighbors_{i}", cKDTree, p) for i, p in enumerate(pts)]
    out = {"neighbors_list": [], "subsampling_list": [], "upsampling_list": []}
    for i in range(num_stages):
        r = base_voxel_m * radius_factor * 2**i
        out["neighbors_list"].append(clock(f"neighbors_{i}", query, trees[i], pts[i], r, limits[i]))
        if i < num_stages - 1:
            out["subsampling_list"].append(
                clock(f"subsampling_{i}", query, trees[i], pts[i + 1], r, limits[i])
            )
            out["upsampling_list"].append(
                clock(f"upsampling_{i}", query, trees[i + 1], pts[i], 2 * r, limits[i + 1])
            )
    return {"points_list": pts, **out}


def _numpy_pyramid(*args, **kwargs):
    """``build_pyramid`` on its numpy / scipy / Open3D path (the kernel switched off)."""
    from oca_bench.data import point_pyramid as pyramid

    kernel, pyramid._radius = pyramid._radius, None
    try:
        return pyramid.build_pyramid(*args, **kwargs)
    finally:
        pyramid._radius = kernel


def _time_samples(ds, collate, n: int) -> dict:
    from oca_bench.data.point_pyramid import build_pyramid

    get_ms, col_ms, col_cpu_ms, sizes = [], [], [], []
    parts = {"new": [], "numpy": [], "ref": []}
    totals = {"new": [], "numpy": [], "ref": []}
    kw = (collate.num_stages, collate.base_voxel_m, collate.radius_factor)
    runs = [("new", build_pyramid), ("numpy", _numpy_pyramid), ("ref", reference_pyramid)]
    for i in range(min(n, len(ds))):
        t0 = time.perf_counter()
        s = ds[i]
        t1 = time.perf_counter()
        c1 = time.process_time()
        b = collate([s])
        t2 = time.perf_counter()
        c2 = time.process_time()
        get_ms.append(1e3 * (t1 - t0))
        col_ms.append(1e3 * (t2 - t1))
        col_cpu_ms.append(1e3 * (c2 - c1))
        sizes.append([len(p) for p in b["points_list"]])
        for name, fn in runs[i % 3 :] + runs[: i % 3]:
            t: dict[str, float] = {}
            c0 = time.process_time()
            fn(s["points"], *kw, collate.neighbor_limits, timings=t)
            totals[name].append(1e3 * (time.process_time() - c0))
            parts[name].append(t)

    def part_medians(rows):
        return {k: round(median([r.get(k, 0.0) for r in rows]), 2) for k in rows[0]}

    def ratio(a, b):
        return median([x / y for x, y in zip(totals[a], totals[b])])

    return {
        "samples": len(col_ms),
        "getitem_ms_median": median(get_ms),
        "collate_ms_median": median(col_ms),
        "collate_ms_max": max(col_ms),
        "collate_cpu_ms_median": median(col_cpu_ms),
        "pyramid_cpu_ms_median": median(totals["new"]),
        "numpy_pyramid_cpu_ms_median": median(totals["numpy"]),
        "reference_pyramid_cpu_ms_median": median(totals["ref"]),
        "pyramid_over_numpy_median": ratio("new", "numpy"),
        "pyramid_over_reference_median": ratio("new", "ref"),
        "pyramid_parts_cpu_ms_median": part_medians(parts["new"]),
        "numpy_parts_cpu_ms_median": part_medians(parts["numpy"]),
        "reference_parts_cpu_ms_median": part_medians(parts["ref"]),
        "points_per_stage_median": [median([s[k] for s in sizes]) for k in range(len(sizes[0]))],
    }


def _need_pairs(ap: argparse.ArgumentParser, ds: dict, label: str, frames: int) -> None:
    """A one-line usage error (exit 2) where the generated data gave the ``label`` settings no
    training or test pair to time (too few ``--frames`` for their fragments)."""
    empty = [split for split in ("train", "test") if not len(ds[split])]
    if empty:
        ap.error(
            f"--frames {frames}: the {label}-scale settings found no {' or '.join(empty)} "
            "pairs in the generated data; use more frames (the default is 1000)"
        )


def main(argv: list[str]) -> dict:
    ap = argparse.ArgumentParser(prog="python -m oca_bench.bench data")
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--hw", default="120x160")
    ap.add_argument("--samples", type=int, default=15)
    ap.add_argument("--domain", default="seven_scenes_like")
    ap.add_argument("--keep", default=None, help="generate into DIR and keep it")
    args = ap.parse_args(argv)
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    import torch

    torch.set_num_threads(1)
    from oca_bench.data import point_pyramid as pyramid
    from oca_bench.data.build import build_pair_datasets
    from oca_bench.data.collate import PyramidCollate, calibrate_neighbors
    from oca_bench.data.synthetic import generator as synthetic

    h, w = (int(v) for v in args.hw.split("x"))
    scenes, seqs = 5, 2
    per_seq = max(1, args.frames // (scenes * seqs))
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="oca_bench_data_"))
    root = work / "synthetic"
    shutil.rmtree(root, ignore_errors=True)
    try:
        gen = synthetic.generate(
            root,
            "seven_scenes",
            domain=args.domain,
            scenes=scenes,
            frames=per_seq,
            seed=0,
            image_hw=(h, w),
            sequences_per_scene=seqs,
        )
        t0 = time.perf_counter()
        paper = build_pair_datasets(
            "seven_scenes",
            root,
            image_hw=(h, w),
            max_points=30000,
            fragment_frames=25,
            fragment_voxel_m=0.01,
            image_stride=5,
            max_image_offset=25,
            overlap_threshold=0.3,
            cache_dir=work / "cache",
            corr_radius_3d_m=0.0375,
            corr_radius_2d_px=8.0 * w / 640,
        )
        pairs_s = time.perf_counter() - t0
        _need_pairs(ap, paper, "paper", args.frames)
        kw = dict(num_stages=4, base_voxel_m=0.025, radius_factor=2.5)
        lim = calibrate_neighbors(paper["train"], kw, max_samples=20)
        paper_t = _time_samples(
            paper["test"], PyramidCollate(**kw, neighbor_limits=lim), args.samples
        )
        paper_t["neighbor_limits"] = lim
        cpu = build_pair_datasets(
            "seven_scenes",
            root,
            image_hw=(h, w),
            max_points=4096,
            fragment_frames=10,
            fragment_voxel_m=0.02,
            image_stride=3,
            max_image_offset=15,
            overlap_threshold=0.4,
            cache_dir=work / "cache",
            corr_radius_3d_m=0.075,
            corr_radius_2d_px=4.0,
        )
        _need_pairs(ap, cpu, "cpu", args.frames)
        kw_cpu = dict(num_stages=4, base_voxel_m=0.05, radius_factor=2.5)
        lim_cpu = calibrate_neighbors(cpu["train"], kw_cpu, max_samples=40)
        cpu_t = _time_samples(
            cpu["test"], PyramidCollate(**kw_cpu, neighbor_limits=lim_cpu), args.samples
        )
        cpu_t["neighbor_limits"] = lim_cpu
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    result = {
        "machine": machine_info(),
        "generator": {
            "frames": gen["frames"],
            "image_hw": [h, w],
            "domain": args.domain,
            "seconds": gen["seconds"],
            "frames_per_s": gen["frames"] / gen["seconds"],
            "budget_s_per_1000": GEN_BUDGET_S,
            "seconds_per_1000": 1000 * gen["seconds"] / gen["frames"],
        },
        "pyramid_backend": pyramid.backend(),
        "pair_index_paper_params_s": pairs_s,
        "pairs": {s: len(paper[s]) for s in paper},
        "collate_paper_30k": {**paper_t, "budget_ms": COLLATE_BUDGET_MS},
        "collate_cpu_4096": cpu_t,
    }
    g = result["generator"]
    print("| what | value | budget |\n|---|---|---|")
    print(
        f"| generator, {g['frames']} frames {h}x{w} | {g['seconds']:.1f} s "
        f"({g['frames_per_s']:.0f} frames/s) | {GEN_BUDGET_S:.0f} s per 1000 |"
    )
    print(f"| pair index (F=25, 1 cm) | {pairs_s:.1f} s | |")
    for name, t in (("paper 30k", paper_t), ("cpu 4096", cpu_t)):
        print(f"| getitem, {name} | {t['getitem_ms_median']:.1f} ms | |")
        budget = f"{COLLATE_BUDGET_MS:.0f} ms" if name.startswith("paper") else ""
        print(
            f"| collate, {name} (median / max) | {t['collate_ms_median']:.1f} / "
            f"{t['collate_ms_max']:.1f} ms | {budget} |"
        )
        print(f"| collate CPU time, {name} | {t['collate_cpu_ms_median']:.1f} ms | |")
        print(
            f"| pyramid CPU time, {name}: {result['pyramid_backend']} / numpy path / reference "
            f"(ratios to the first) | {t['pyramid_cpu_ms_median']:.1f} / "
            f"{t['numpy_pyramid_cpu_ms_median']:.1f} / {t['reference_pyramid_cpu_ms_median']:.1f}"
            f" ms ({t['pyramid_over_numpy_median']:.2f}, "
            f"{t['pyramid_over_reference_median']:.2f}) | |"
        )
        print(f"| points per stage, {name} | {t['points_per_stage_median']} | |")
        print(f"| neighbour limits, {name} | {t['neighbor_limits']} | |")
    for name, t in (("paper 30k", paper_t), ("cpu 4096", cpu_t)):
        cols = [
            t["pyramid_parts_cpu_ms_median"],
            t["numpy_parts_cpu_ms_median"],
            t["reference_parts_cpu_ms_median"],
        ]
        print(
            f"\n| part, {name} (CPU ms, median) | {result['pyramid_backend']} | numpy path "
            "| reference |\n|---|---|---|---|"
        )
        for k in sorted(set().union(*cols), key=lambda k: (k.split("_")[1], k)):
            print(f"| {k} | " + " | ".join(f"{c.get(k, 0.0):.1f}" for c in cols) + " |")
    path = write_json("data", result)
    print(f"wrote {path}")
    return result
