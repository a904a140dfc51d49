"""Benchmark the OCA layer against the literal (materialising) transcription of the paper.

``python -m oca_bench.bench oca [--reps 7] [--sizes 252x128,1008x512,3072x3072] [--c 256]``

Times forward and forward+backward, interleaving the two implementations repetition by
repetition (so machine noise hits both alike), and reports medians and ratios. Peak memory is
the growth of the resident set over one run in a fresh interpreter, sampled by a thread
(``_peak_mb_fresh``).
Writes ``outputs/bench/oca.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time

import torch

from oca_bench.bench import machine_info, median, write_json
from oca_bench.oca import OCA, oca_literal

DEFAULT_SIZES = "252x128,1008x512,3072x3072"


def _impl(name: str):
    layer = OCA()
    if name == "oca":
        return lambda x, y: layer(x, y)
    return lambda x, y: oca_literal(x, y, layer.T, layer.tau, layer.gamma, layer.omega)


def _inputs(n: int, m: int, c: int, grad: bool):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(n, c, generator=g).requires_grad_(grad)
    y = torch.randn(m, c, generator=g).requires_grad_(grad)
    return x, y


def _run_once(fn, x, y, backward: bool) -> float:
    t0 = time.perf_counter()
    if backward:
        xo, yo = fn(x, y)
        (xo.sum() + yo.sum()).backward()
        x.grad = y.grad = None
    else:
        with torch.no_grad():
            fn(x, y)
    return time.perf_counter() - t0


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _peak_mb(fn, x, y, backward: bool, period_s: float = 2e-4) -> float:
    """Extra peak resident memory (MB) of one run, sampled by a thread every ``period_s``.

    Large tensors are mmapped by the allocator and returned on free, so the resident set
    follows the live tensors; torch releases the GIL inside its kernels, so the sampler runs.
    """
    import gc

    gc.collect()
    peak = [0]
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            peak[0] = max(peak[0], _rss_bytes())
            time.sleep(period_s)

    t = threading.Thread(target=sample, daemon=True)
    t.start()  # the sampler's own stack is resident before the baseline is taken
    time.sleep(0.05)
    base = _rss_bytes()
    peak[0] = base
    _run_once(fn, x, y, backward)
    stop.set()
    t.join()
    return (max(peak[0], _rss_bytes()) - base) / 2**20


def _peak_mb_fresh(impl: str, n: int, m: int, c: int, backward: bool) -> float:
    """``_peak_mb`` in a fresh interpreter (no memory left cached by earlier runs), with glibc
    told to mmap every allocation >= 64 KiB so the resident set follows the live tensors."""
    code = (
        "from oca_bench.bench.oca import _impl, _inputs, _peak_mb, _run_once\n"
        f"x, y = _inputs({n}, {m}, {c}, {backward})\n"
        f"wx, wy = _inputs(8, 8, {c}, {backward})\n"  # warm-up: thread pools, kernels
        f"_run_once(_impl({impl!r}), wx, wy, {backward})\n"
        f"print(_peak_mb(_impl({impl!r}), x, y, {backward}))\n"
    )
    env = {**os.environ, "MALLOC_MMAP_THRESHOLD_": "65536"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env
    )
    return float(out.stdout.strip().splitlines()[-1])


def main(argv: list[str]) -> dict:
    ap = argparse.ArgumentParser(prog="python -m oca_bench.bench oca")
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--sizes", default=DEFAULT_SIZES, help="comma-separated NxM")
    ap.add_argument("--c", type=int, default=256)
    ap.add_argument("--no-memory", action="store_true")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
        os.environ["OMP_NUM_THREADS"] = str(args.threads)  # the memory subprocesses too

    load0 = list(os.getloadavg())
    rows = []
    for size in args.sizes.split(","):
        n, m = (int(v) for v in size.lower().split("x"))
        for backward in (False, True):
            mode = "fwd+bwd" if backward else "fwd"
            x, y = _inputs(n, m, args.c, backward)
            fns = {"oca": _impl("oca"), "literal": _impl("literal")}
            for fn in fns.values():  # warm-up
                _run_once(fn, x, y, backward)
            times = {k: [] for k in fns}
            for _ in range(args.reps):
                for k, fn in fns.items():
                    times[k].append(_run_once(fn, x, y, backward))
            row = {
                "N": n,
                "M": m,
                "c": args.c,
                "mode": mode,
                "oca_ms": 1e3 * median(times["oca"]),
                "literal_ms": 1e3 * median(times["literal"]),
                "times_ms": {k: [1e3 * t for t in v] for k, v in times.items()},
            }
            row["speedup"] = row["literal_ms"] / row["oca_ms"]
            if not args.no_memory:
                for k in fns:
                    row[f"{k}_peak_mb"] = _peak_mb_fresh(k, n, m, args.c, backward)
            rows.append(row)
            mem = (
                ""
                if args.no_memory
                else f"  peak MB {row['oca_peak_mb']:8.1f} vs {row['literal_peak_mb']:8.1f}"
            )
            print(
                f"N={n:5d} M={m:5d} {mode:8s} oca {row['oca_ms']:9.2f} ms  "
                f"literal {row['literal_ms']:9.2f} ms  speedup x{row['speedup']:.2f}{mem}",
                flush=True,
            )
    payload = {
        "benchmark": "oca",
        "reps": args.reps,
        "load_avg_start": load0,
        "load_avg_end": list(os.getloadavg()),
        "machine": machine_info(),
        "rows": rows,
    }
    path = write_json("oca", payload)
    print(f"wrote {path}")
    return payload


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1:])["rows"], indent=1))
