"""Benchmark the OCA layer against the literal (materialising) transcription of the paper, and
OCA's share of a scale's inference and training step.

``python -m oca_bench.bench oca [--reps 9] [--sizes 252x148x64,...] [--c 256] [--no-memory]
[--threads T] [--no-share] [--share-scale cpu] [--share-reps 9] [--share-pairs 4]``

- Layer: forward (no autograd) and forward+backward of ``OCA()`` (the paper form at the
  defaults, T 3, τ 0.1, γ 2, ω 0.1) and of ``oca_literal`` on the same random (N, c) / (M, c)
  inputs, interleaving the two implementations repetition by repetition (so machine noise
  hits both alike); medians and their ratio (``speedup`` = literal / oca). A size is
  ``NxM`` (c from ``--c``) or ``NxMxC``, with ``:fwd`` for the forward only. The defaults:
  252x148x64 (what the skeleton feeds OCA at scale=cpu: a 12x16 grid x 3 levels = 252 image
  nodes, ~148 point nodes on the scale's synthetic pairs, transformer_dim 64), 252x128x256
  (the size and c this benchmark used before), 1008x512x256 (scale=paper: 24x32 x 3 levels,
  transformer_dim 256), 1008x512x64, and 3072x3072x256 forward only. Peak memory is the growth
  of the resident set over one run in a fresh interpreter, sampled by a thread
  (``_peak_mb_fresh``).
- Share (``oca_share``): a random-init module of the scale (``bench.model._module``) and its
  twin with OCA on (the same weights, ``bench.model.with_oca``), on the scale's synthetic test
  pairs (``data.sample.sample_batches``), interleaved repetition by repetition (the order
  alternating): inference = the model forward with matching (no GT, no PnP) without and with
  OCA, and the OCA layer alone on that pair's coarse features; training step = forward with
  GT, losses, backward and the optimiser step without and with OCA, and the OCA layer's
  forward + backward alone on the same features. Share = OCA layer / the with-OCA total;
  ``delta`` = (with - without) / with (noisier: two large numbers).
- Multiply-adds (``count_macs``): every matrix product each implementation runs in one pass
  (forward, or forward + backward), counted exactly from the GEMMs dispatched (a
  ``TorchDispatchMode``; elementwise work left out), in units of N·M·c, and ``mac_ratio`` =
  literal / oca: the speed-up an implementation would get if GEMMs were all its time at equal
  GEMM throughput. ``gemm_gflops`` is what each one achieved (2 x multiply-adds / its median).
- The load average (``os.getloadavg``) is recorded before and after every row: on a shared
  machine quote the ratios, and say when it was loaded.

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
from functools import partial
from statistics import median

import torch
import torch.nn.functional as F
from torch.utils._python_dispatch import TorchDispatchMode

from oca_bench.bench import machine_info, write_json
from oca_bench.oca.layer import OCA, SETTINGS_KEYS

DEFAULT_SIZES = "252x148x64,252x128x256,1008x512x256,1008x512x64,3072x3072x256:fwd"


def parse_size(spec: str, c: int) -> tuple[int, int, int, tuple[bool, ...]]:
    """``NxM[xC][:fwd]`` -> (N, M, C, backward modes to run)."""
    dims, _, mode = spec.strip().lower().partition(":")
    parts = [int(v) for v in dims.split("x")]
    if len(parts) not in (2, 3) or mode not in ("", "fwd"):
        raise ValueError(f"bench oca: a size is NxM[xC][:fwd], got {spec!r}")
    n, m = parts[:2]
    return n, m, parts[2] if len(parts) == 3 else c, (False,) if mode else (False, True)


class _GemmCounter(TorchDispatchMode):
    """Sums the multiply-adds of every (batched) matrix product dispatched inside it."""

    # aten op -> (index of the left operand in args, batched)
    OPS = {"mm": (0, False), "addmm": (1, False), "addmm_": (1, False), "bmm": (0, True),
           "baddbmm": (1, True), "baddbmm_": (1, True)}  # fmt: skip
    UNCOUNTED = ("mv", "addmv", "addmv_", "dot", "vdot", "addr", "addbmm", "_addmm_activation")

    def __init__(self):
        super().__init__()
        self.macs = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = func.overloadpacket.__name__
        if name in self.UNCOUNTED:
            raise NotImplementedError(f"count_macs: aten::{name} is not counted")
        if name in self.OPS:
            i, batched = self.OPS[name]
            a, b = args[i], args[i + 1]
            self.macs += (a.shape[0] if batched else 1) * a.shape[-2] * a.shape[-1] * b.shape[-1]
        return func(*args, **(kwargs or {}))


def count_macs(fn, x, y, backward: bool) -> int:
    """Multiply-adds of the matrix products of one ``_run_once(fn, x, y, backward)``."""
    with _GemmCounter() as counter:
        _run_once(fn, x, y, backward)
    return counter.macs


def oca_literal(x, y, T=3, tau=0.1, gamma=2.0, omega=0.1):
    """The paper's equations transcribed literally, materialising X̂ and Ŷ (the reference
    the layer is timed against).

    Unbatched, no masks. The tests carry their own independent transcription.
    """
    x0, y0 = x, y
    A = F.normalize(x, dim=-1) @ F.normalize(y, dim=-1).T
    for _ in range(T):
        xh, yh = F.normalize(x, dim=-1), F.normalize(y, dim=-1)
        X_hat, Y_hat = xh @ xh.T, yh @ yh.T
        rho = torch.softmax(gamma * A, dim=1)
        A = A + tau * (rho @ Y_hat + X_hat @ rho)
        x, y = (
            x + tau * torch.softmax(gamma * A, dim=1) @ y,
            y + tau * torch.softmax(gamma * A.T, dim=1) @ x,
        )
    return (1 - omega) * x0 + omega * x, (1 - omega) * y0 + omega * y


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


def _load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def _timed_ms(fn) -> tuple[object, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, 1e3 * (time.perf_counter() - t0)


def bench_layer(sizes: list[str], c: int, reps: int, memory: bool) -> list[dict]:
    rows = []
    for size in sizes:
        n, m, cc, modes = parse_size(size, c)
        for backward in modes:
            mode = "fwd+bwd" if backward else "fwd"
            load0 = _load()
            x, y = _inputs(n, m, cc, backward)
            fns = {"oca": _impl("oca"), "literal": _impl("literal")}
            for fn in fns.values():  # warm-up
                _run_once(fn, x, y, backward)
            times = {k: [] for k in fns}
            for _ in range(reps):
                for k, fn in fns.items():
                    times[k].append(_run_once(fn, x, y, backward))
            row = {
                "N": n,
                "M": m,
                "c": cc,
                "mode": mode,
                "oca_ms": 1e3 * median(times["oca"]),
                "literal_ms": 1e3 * median(times["literal"]),
                "times_ms": {k: [1e3 * t for t in v] for k, v in times.items()},
                "load_avg_start": load0,
                "load_avg_end": _load(),
            }
            row["speedup"] = row["literal_ms"] / row["oca_ms"]
            unit = n * m * cc
            macs = {k: count_macs(fn, x, y, backward) for k, fn in fns.items()}
            row["macs_per_NMc"] = {k: round(v / unit, 3) for k, v in macs.items()}
            row["mac_ratio"] = macs["literal"] / macs["oca"]
            row["gemm_gflops"] = {k: round(2 * macs[k] / (row[f"{k}_ms"] * 1e6), 1) for k in fns}
            if memory:
                for k in fns:
                    row[f"{k}_peak_mb"] = _peak_mb_fresh(k, n, m, cc, backward)
            rows.append(row)
            mem = (
                f"  peak MB {row['oca_peak_mb']:8.1f} vs {row['literal_peak_mb']:8.1f}"
                if memory
                else ""
            )
            print(
                f"N={n:5d} M={m:5d} c={cc:4d} {mode:8s} oca {row['oca_ms']:9.2f} ms  "
                f"literal {row['literal_ms']:9.2f} ms  speedup x{row['speedup']:.2f} "
                f"(multiply-adds x{row['mac_ratio']:.2f}){mem}  "
                f"load {load0[0]:.2f}",
                flush=True,
            )
    return rows


def oca_share(scale: str = "cpu", reps: int = 9, pairs: int = 4) -> dict:
    """OCA's share of the scale's inference and training step (module docstring)."""
    from oca_bench.bench import sample_cache_dir, scale_config
    from oca_bench.bench.model import OCA_ON, _module, with_oca
    from oca_bench.data.sample import sample_batches

    load0 = _load()
    torch.manual_seed(0)
    cfg = scale_config(scale)
    batches = sample_batches(cfg, pairs, seed=0, cache_dir=sample_cache_dir())
    off = _module(cfg)
    on = with_oca(off, OCA_ON)
    layer = on.oca

    # inference: forward with matching, no GT
    off.eval()
    on.eval()
    inf = {"off": [], "on": [], "layer": []}
    shapes = []
    with torch.no_grad():
        for mod in (off, on):
            mod.model(batches[0], compute_gt=False, match=True)  # warm-up
        for i in range(reps):
            b = batches[i % len(batches)]
            order = (("off", off), ("on", on)) if i % 2 == 0 else (("on", on), ("off", off))
            for key, mod in order:
                out, ms = _timed_ms(lambda mod=mod, b=b: mod.model(b, compute_gt=False, match=True))
                inf[key].append(ms)
                if key == "off":
                    x, y = out["img_feats_c"], out["pcd_feats_c"]  # OCA's inputs
            layer(x, y)
            inf["layer"].append(median([_timed_ms(partial(layer, x, y))[1] for _ in range(5)]))
            if i < len(batches):
                shapes.append([int(x.shape[-2]), int(y.shape[-2]), int(x.shape[-1])])

    # training step: forward with GT, losses, backward, optimiser step
    off.train()
    on.train()
    opts = {
        "off": off.configure_optimizers()["optimizer"],
        "on": on.configure_optimizers()["optimizer"],
    }
    mods = {"off": off, "on": on}

    def step(key, b):
        mod, opt = mods[key], opts[key]
        out = mod.model(b, compute_gt=True, match=False)
        loss = mod.model.loss(out, b)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    def layer_fwd_bwd(x, y, gx, gy):
        xo, yo = layer(x, y)
        torch.autograd.backward([xo, yo], [gx, gy])
        x.grad = y.grad = None

    tr = {"off": [], "on": [], "layer": []}
    for key in ("off", "on"):  # warm-up
        for b in batches[:2]:
            step(key, b)
    gen = torch.Generator().manual_seed(0)
    for i in range(reps):
        b = batches[i % len(batches)]
        for key in ("off", "on") if i % 2 == 0 else ("on", "off"):
            tr[key].append(_timed_ms(lambda key=key, b=b: step(key, b))[1])
        with torch.no_grad():
            out = off.model(b, compute_gt=True, match=False)
        x = out["img_feats_c"].detach().requires_grad_(True)
        y = out["pcd_feats_c"].detach().requires_grad_(True)
        gx = torch.randn(x.shape, generator=gen)
        gy = torch.randn(y.shape, generator=gen)
        layer_fwd_bwd(x, y, gx, gy)
        tr["layer"].append(
            median([_timed_ms(partial(layer_fwd_bwd, x, y, gx, gy))[1] for _ in range(5)])
        )

    def summary(t: dict, total: str, names: tuple[str, str, str]) -> dict:
        off_ms, on_ms, lay_ms = (median(t[k]) for k in ("off", "on", "layer"))
        return {
            names[0]: round(off_ms, 2),
            names[1]: round(on_ms, 2),
            names[2]: round(lay_ms, 3),
            "oca_share_pct": round(100.0 * lay_ms / on_ms, 3),
            f"{total}_delta_pct": round(100.0 * (on_ms - off_ms) / on_ms, 2),
            "times_ms": {k: [round(v, 3) for v in vs] for k, vs in t.items()},
        }

    return {
        "scale": scale,
        "oca": {k: getattr(layer, k) for k in SETTINGS_KEYS},
        "inference": summary(inf, "forward", ("forward_ms", "forward_oca_ms", "oca_layer_ms")),
        "train_step": summary(tr, "step", ("step_ms", "step_oca_ms", "oca_fwd_bwd_ms")),
        "oca_shapes_N_M_c": shapes,
        "reps": reps,
        "pairs": len(batches),
        "torch_threads": torch.get_num_threads(),
        "load_avg_start": load0,
        "load_avg_end": _load(),
    }


def main(argv: list[str]) -> dict:
    ap = argparse.ArgumentParser(prog="python -m oca_bench.bench oca")
    ap.add_argument("--reps", type=int, default=9)
    ap.add_argument("--sizes", default=DEFAULT_SIZES, help="comma-separated NxM[xC][:fwd]")
    ap.add_argument("--c", type=int, default=256, help="c of a size given as NxM")
    ap.add_argument("--no-memory", action="store_true")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--no-share", action="store_true", help="skip OCA's share of a scale's run")
    ap.add_argument("--share-scale", default="cpu")
    ap.add_argument("--share-reps", type=int, default=9)
    ap.add_argument("--share-pairs", type=int, default=4)
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
        os.environ["OMP_NUM_THREADS"] = str(args.threads)  # the memory subprocesses too

    load0 = _load()
    sizes = [s for s in args.sizes.split(",") if s.strip()]
    rows = bench_layer(sizes, args.c, args.reps, not args.no_memory)
    payload = {
        "benchmark": "oca",
        "reps": args.reps,
        "load_avg_start": load0,
        "machine": machine_info(),
        "rows": rows,
        "speedup": {
            f"{r['N']}x{r['M']}x{r['c']} {r['mode']}": round(r["speedup"], 3) for r in rows
        },
        "mac_ratio": {
            f"{r['N']}x{r['M']}x{r['c']} {r['mode']}": round(r["mac_ratio"], 3) for r in rows
        },
    }
    if not args.no_share:
        share = oca_share(args.share_scale, args.share_reps, args.share_pairs)
        payload["share"] = share
        inf, tr = share["inference"], share["train_step"]
        print(
            f"scale={share['scale']} shapes {share['oca_shapes_N_M_c']}: inference "
            f"{inf['forward_ms']:.1f} ms, with OCA {inf['forward_oca_ms']:.1f} ms, OCA layer "
            f"{inf['oca_layer_ms']:.3f} ms = {inf['oca_share_pct']:.2f}% (delta "
            f"{inf['forward_delta_pct']:.1f}%); training step {tr['step_ms']:.1f} ms, with OCA "
            f"{tr['step_oca_ms']:.1f} ms, OCA fwd+bwd {tr['oca_fwd_bwd_ms']:.3f} ms = "
            f"{tr['oca_share_pct']:.2f}% (delta {tr['step_delta_pct']:.1f}%); load "
            f"{share['load_avg_start']} -> {share['load_avg_end']}",
            flush=True,
        )
    payload["load_avg_end"] = _load()
    path = write_json("oca", payload)
    print(f"load average {payload['load_avg_start']} -> {payload['load_avg_end']}; wrote {path}")
    return payload


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1:])["rows"], indent=1))
