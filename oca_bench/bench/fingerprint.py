"""``python -m oca_bench.bench fingerprint [--files N] [--reps R] [--root DIR] [--image-bytes B]
[--cache]``: the cost of a data source's content fingerprint (:mod:`oca_bench.data.fingerprint`),
which every run computes for each real data root.

Without ``--root`` it lays out a 7-Scenes-sized tree of ``--files`` files (default 26,000: 7
scenes x 14 sequences x ~265 frames x colour / depth / pose) in a temporary folder, in 7-Scenes'
layout (``<scene>/seq-XX/frame-NNNNNN.{color.png,depth.png,pose.txt}``): 16-byte poses and
colour / depth files of ``--image-bytes`` (default 16: every file is small, so every file is
read; above 64 KiB they are large). ``--cache`` gives the fingerprint a sidecar cache (in a
temporary folder), so large files are hashed on the first walk only (the tree is left
``RACY_S`` = 2 s to age first, as a real dataset has). Reports the median and max
of ``--reps`` walks on a warm file-system cache (the first, cold walk apart).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from statistics import median

from oca_bench.bench import machine_info, write_json
from oca_bench.data.fingerprint import RACY_S, fingerprint


def make_tree(root: Path, files: int, image_bytes: int = 16) -> int:
    """Writes about ``files`` files in 7-Scenes' layout under ``root``; returns how many."""
    n, scene, seq, frame = 0, 0, 0, 0
    while n < files:
        d = root / f"scene{scene}" / f"seq-{seq:02d}"
        d.mkdir(parents=True, exist_ok=True)
        for suffix in ("color.png", "depth.png", "pose.txt"):
            size = 16 if suffix == "pose.txt" else image_bytes
            (d / f"frame-{frame:06d}.{suffix}").write_bytes(b"x" * size)
            n += 1
        frame += 1
        if frame == 265:
            frame, seq = 0, seq + 1
            if seq == 14:
                seq, scene = 0, scene + 1
    return n


def main(argv: list[str]) -> dict:
    ap = argparse.ArgumentParser(prog="python -m oca_bench.bench fingerprint")
    ap.add_argument("--files", type=int, default=26000)
    ap.add_argument("--reps", type=int, default=9)
    ap.add_argument("--root", default=None, help="fingerprint this folder instead")
    ap.add_argument("--image-bytes", type=int, default=16, help="size of colour / depth files")
    ap.add_argument("--cache", action="store_true", help="with the sidecar of large files' hashes")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp, tempfile.TemporaryDirectory() as cache_tmp:
        root = Path(args.root) if args.root else Path(tmp)
        made = None if args.root else make_tree(root, args.files, args.image_bytes)
        cache = cache_tmp if args.cache else None
        if cache and made:  # files changed within RACY_S of a walk are hashed again
            time.sleep(RACY_S)
        t0 = time.perf_counter()
        fp = fingerprint(root, cache)
        cold = time.perf_counter() - t0
        times = []
        for _ in range(args.reps):
            t0 = time.perf_counter()
            again = fingerprint(root, cache)
            times.append(time.perf_counter() - t0)
            assert again["sha256"] == fp["sha256"], "the fingerprint changed between walks"
    out = {
        "machine": machine_info(),
        "root": args.root or f"temporary 7-Scenes layout, {made} files",
        "files": fp["files"],
        "content": fp["content"],
        "image_bytes": None if args.root else args.image_bytes,
        "first_walk_s": round(cold, 4),
        "median_s": round(median(times), 4),
        "max_s": round(max(times), 4),
        "reps": args.reps,
    }
    path = write_json("fingerprint", out)
    print(
        f"fingerprint of {fp['files']} files: median {out['median_s']:.3f} s, "
        f"max {out['max_s']:.3f} s over {args.reps} warm walks (first {cold:.3f} s) -> {path}"
    )
    return out
