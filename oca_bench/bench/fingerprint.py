"""``python -m oca_bench.bench fingerprint [--files N] [--reps R] [--root DIR]``: the cost of a
data source's content fingerprint (:mod:`oca_bench.data.fingerprint`), which every run computes
for each real data root.

Without ``--root`` it lays out a 7-Scenes-sized tree of ``--files`` empty-content files (default
26,000: 7 scenes x 14 sequences x ~265 frames x colour / depth / pose) in a temporary folder, in
7-Scenes' layout (``<scene>/seq-XX/frame-NNNNNN.{color.png,depth.png,pose.txt}``). Reports the
median and max of ``--reps`` walks on a warm file-system cache (the first, cold walk apart).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from oca_bench.bench import machine_info, median, write_json
from oca_bench.data.fingerprint import fingerprint


def make_tree(root: Path, files: int) -> int:
    n, scene, seq, frame = 0, 0, 0, 0
    while n < files:
        d = root / f"scene{scene}" / f"seq-{seq:02d}"
        d.mkdir(parents=True, exist_ok=True)
        for suffix in ("color.png", "depth.png", "pose.txt"):
            (d / f"frame-{frame:06d}.{suffix}").write_bytes(b"x" * 16)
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
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.root) if args.root else Path(tmp)
        made = None if args.root else make_tree(root, args.files)
        t0 = time.perf_counter()
        fp = fingerprint(root)
        cold = time.perf_counter() - t0
        times = []
        for _ in range(args.reps):
            t0 = time.perf_counter()
            fingerprint(root)
            times.append(time.perf_counter() - t0)
    out = {
        "machine": machine_info(),
        "root": args.root or f"temporary 7-Scenes layout, {made} files",
        "files": fp["files"],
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
