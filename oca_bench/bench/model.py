"""Benchmark the shared skeleton (Matr): training step, inference + PnP, OCA's share.

``python -m oca_bench.bench model [--steps 20] [--pairs 4] [--threads 1,2] [--paper-pairs 2]
[--no-paper] [--scale cpu]``

- scale=cpu, per torch thread count: one training step (forward with GT, losses, backward, the
  LightningModule's optimiser step), median over ``--steps`` steps on two toy pairs; one
  inference (coarse + fine matching, no GT) + PnP-RANSAC (the scale's iteration count) per pair.
- OCA's share of inference (forward only): forward with and without OCA interleaved pair by
  pair, and the OCA layer alone on that pair's coarse features; share = OCA layer / forward
  with OCA. At scale=cpu and at scale=paper (480x640, 30k points, 1008 nodes; a few pairs, the
  last thread count). The OCA paper reports 0.132 s (Matr) vs 0.138 s (Matr+OCA) on an RTX 3080.
- Times are wall-clock medians; ``*_cpu_ms`` is the process CPU time, which shows how much
  other jobs on a shared machine inflated the wall time (see ``load_avg``).
Toy pairs come from ``oca_bench.models.toy`` (the analytic room scene), sized by the scale
configs. Writes ``outputs/bench/model.json``.
"""

from __future__ import annotations

import argparse
import os
import time

import torch

from oca_bench import geometry
from oca_bench.bench import machine_info, median, write_json
from oca_bench.lit import I2PLitModule
from oca_bench.models.toy import scale_config, toy_batch_for_scale
from oca_bench.oca import OCA

PAPER_MATR_S, PAPER_MATR_OCA_S = 0.132, 0.138


def _timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, (time.perf_counter() - w) * 1e3, (time.process_time() - c) * 1e3


def _stats(walls: list[float], cpus: list[float]) -> dict:
    return {
        "median_ms": round(median(walls), 2),
        "min_ms": round(min(walls), 2),
        "median_cpu_ms": round(median(cpus), 2),
        "n": len(walls),
    }


def bench_train(module: I2PLitModule, batches: list[dict], steps: int, warmup: int = 3) -> dict:
    opt = module.configure_optimizers()["optimizer"]
    module.train()

    def step(b):
        out = module.model(b, compute_gt=True, match=False)
        loss = module.model.loss(out, b)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    walls, cpus = [], []
    for i in range(warmup + steps):
        _, w, c = _timed(lambda i=i: step(batches[i % len(batches)]))
        if i >= warmup:
            walls.append(w)
            cpus.append(c)
    return _stats(walls, cpus)


@torch.no_grad()
def bench_inference(module: I2PLitModule, batches: list[dict], iterations: int) -> dict:
    module.eval()
    module.model(batches[0], compute_gt=False, match=True)  # warm-up
    res = {"model": ([], []), "pnp": ([], []), "total": ([], [])}
    n_corr = []
    for b in batches:
        out, wm, cm = _timed(lambda b=b: module.model(b, compute_gt=False, match=True))
        pts, uv = out["corr_points"].cpu().numpy(), out["corr_uv"].cpu().numpy()
        K = b["K"].cpu().double().numpy()
        _, wp, cp = _timed(
            lambda pts=pts, uv=uv, K=K: geometry.pnp_ransac(pts, uv, K, iterations=iterations)
        )
        n_corr.append(len(uv))
        for key, (w, c) in (("model", (wm, cm)), ("pnp", (wp, cp)), ("total", (wm + wp, cm + cp))):
            res[key][0].append(w)
            res[key][1].append(c)
    stats = {k: _stats(*v) for k, v in res.items()}
    stats["n_corr_median"] = median(n_corr)
    return stats


@torch.no_grad()
def bench_oca_share(module: I2PLitModule, batches: list[dict], oca_reps: int = 5) -> dict:
    """Forward (matching, no GT) with / without OCA, interleaved; OCA layer alone."""
    module.eval()
    layer = OCA()
    model = module.model
    off, on, alone = [], [], []
    model.set_oca(None)
    model(batches[0], compute_gt=False, match=True)  # warm-up
    shapes = []
    for b in batches:
        model.set_oca(None)
        out, w_off, _ = _timed(lambda b=b: model(b, compute_gt=False, match=True))
        model.set_oca(layer)
        _, w_on, _ = _timed(lambda b=b: model(b, compute_gt=False, match=True))
        model.set_oca(None)
        x, y = out["img_feats_c"], out["pcd_feats_c"]  # no OCA: these are its inputs
        layer(x, y)
        t = []
        for _ in range(oca_reps):
            _, w, _ = _timed(lambda x=x, y=y: layer(x, y))
            t.append(w)
        off.append(w_off)
        on.append(w_on)
        alone.append(median(t))
        shapes.append([int(x.shape[0]), int(y.shape[0]), int(x.shape[1])])
    fwd_on = median(on)
    return {
        "forward_ms": round(median(off), 2),
        "forward_oca_ms": round(fwd_on, 2),
        "oca_layer_ms": round(median(alone), 3),
        "oca_share_pct": round(100.0 * median(alone) / fwd_on, 3),
        "forward_delta_pct": round(100.0 * (fwd_on - median(off)) / median(off), 2),
        "oca_shapes_N_M_c": shapes,
        "pairs": len(batches),
    }


def _module(scale: str) -> I2PLitModule:
    cfg = scale_config(scale)
    ev = {k: v for k, v in cfg["eval"].items() if k != "max_test_pairs"}
    return I2PLitModule(**cfg["model"], **ev)


def main(argv: list[str]) -> dict:
    ap = argparse.ArgumentParser(prog="python -m oca_bench.bench model")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--pairs", type=int, default=4)
    ap.add_argument("--threads", default="1,2", help="comma-separated torch thread counts")
    ap.add_argument("--paper-pairs", type=int, default=2)
    ap.add_argument("--no-paper", action="store_true")
    ap.add_argument("--scale", default="cpu", help="the scale of the training/inference part")
    args = ap.parse_args(argv)
    threads = [int(t) for t in args.threads.split(",") if t]
    torch.manual_seed(0)
    cpu_cfg = scale_config(args.scale)
    batches = [toy_batch_for_scale(args.scale, s) for s in range(max(2, args.pairs))]
    results: dict = {
        "machine": machine_info(),
        "scale": args.scale,
        "load_avg_start": os.getloadavg(),
        "cpu": {},
    }
    for t in threads:
        torch.set_num_threads(t)
        module = _module(args.scale)
        results["cpu"][f"threads={t}"] = {
            "train_step": bench_train(module, batches[:2], args.steps),
            "inference_pnp": bench_inference(
                module, batches[: args.pairs], cpu_cfg["eval"]["pnp_iterations"]
            ),
            "oca": bench_oca_share(module, batches[: args.pairs]),
        }
    if not args.no_paper:
        paper = [toy_batch_for_scale("paper", s) for s in range(args.paper_pairs)]
        results["paper"] = {
            f"threads={threads[-1]}": bench_oca_share(_module("paper"), paper, oca_reps=3),
            "points": [int(b["points"].shape[0]) for b in paper],
        }
    results["paper_reference_s"] = {"matr": PAPER_MATR_S, "matr_oca": PAPER_MATR_OCA_S}
    results["load_avg_end"] = os.getloadavg()
    path = write_json("model", results)

    print(
        f"scale={args.scale} ({cpu_cfg['data']['image_hw']}, <= "
        f"{cpu_cfg['data']['max_points']} points)"
    )
    print(f"{'threads':>8} {'train step ms':>22} {'infer+PnP ms':>22} {'OCA share':>10}")
    for key, r in results["cpu"].items():
        tr, inf, oca = r["train_step"], r["inference_pnp"]["total"], r["oca"]
        print(
            f"{key.split('=')[1]:>8} {tr['median_ms']:>9.1f} (cpu {tr['median_cpu_ms']:6.1f})"
            f" {inf['median_ms']:>9.1f} (cpu {inf['median_cpu_ms']:6.1f})"
            f" {oca['oca_share_pct']:>9.2f}%"
        )
    if "paper" in results:
        for key, r in results["paper"].items():
            if key.startswith("threads"):
                print(
                    f"scale=paper {key}: forward {r['forward_ms']:.0f} ms, with OCA "
                    f"{r['forward_oca_ms']:.0f} ms, OCA layer {r['oca_layer_ms']:.2f} ms = "
                    f"{r['oca_share_pct']:.3f}% (paper: {PAPER_MATR_S}s vs {PAPER_MATR_OCA_S}s, "
                    f"{100 * (PAPER_MATR_OCA_S - PAPER_MATR_S) / PAPER_MATR_OCA_S:.1f}%)"
                )
    print(f"load average {results['load_avg_start']} -> {results['load_avg_end']}; wrote {path}")
    return results
