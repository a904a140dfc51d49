"""Benchmark the shared skeleton (Matr): training step, inference + PnP, OCA's share.

``python -m oca_bench.bench model [--steps 20] [--pairs 4] [--threads 1,2] [--paper-pairs 2]
[--no-paper] [--scale cpu] [--pnp-methods ransac,usac+lm] [--breakdown-reps 3] [--ckpt MODEL.pt]
[--real-from OUTPUTS] [--quick]``

``--quick``: the training step and inference only, on 1 thread, no paper part, no evaluation
breakdown, no OCA share (``--steps 10`` unless given): the model's speed in about a minute.

- scale=cpu, per torch thread count: one training step (forward with GT, losses, backward, the
  LightningModule's optimiser step), median over ``--steps`` steps on two pairs; one
  inference (coarse + fine matching, no GT) + PnP-RANSAC (the scale's iteration count and
  reprojection threshold) per pair.
- Evaluation breakdown per test pair (``eval_breakdown``), as ``lit._evaluate`` spends it:
  model forward (backbones + transformer + GT node pairs, ``model(batch, compute_gt=True,
  match=False)``), matching (coarse + fine, ``model.match(out)``), PnP with each of
  ``--pnp-methods`` (``bench.pnp`` method specs, the first = the configs' current default) on
  the same correspondences, and the per-pair metrics; medians (and means: a throughput
  follows the sum of means), PnP's share of the total, pairs/s, the speed-up of the whole
  evaluation per method, RR per method. With a random-init model the pairs'
  correspondences are ~all outliers, the worst case for PnP (every method runs its full
  iteration count); ``--ckpt`` loads trained weights (a stage cache's ``model.pt``, same scale
  and baseline) instead, and ``--real-from OUTPUTS`` adds the same breakdown on real test
  pairs with a trained stage of a finished run (``bench.pnp.load_trained``; options
  ``--real-experiment``, ``--real-role``, ``--real-variant``, ``--real-pairs``).
- OCA's share of inference (forward only): forward without OCA and with it (a second module
  built with OCA on, the same weights loaded) interleaved pair by pair, and the OCA layer alone
  on that pair's coarse features; share = OCA layer / forward with OCA. At scale=cpu and at
  scale=paper (480x640, 30k points, 1008 nodes; a few pairs, the last thread count). The OCA
  paper reports 0.132 s (Matr) vs 0.138 s (Matr+OCA) on an RTX 3080.
- The machine's yardstick, per thread count: a 1024^3 float32 GEMM (``gemm_1024``), timed once
  before every timed training step and every timed inference (interleaved, so the load of a
  shared machine hits both alike): its median ms and GFLOP/s. The model's FLOPs per phase
  (``torch.utils.flop_counter.FlopCounterMode``, one call on the first pair): ``flops`` =
  {"train_step_gflop" (forward with GT + loss + backward; the optimiser step counts none),
  "inference_gflop" (``model(batch, compute_gt=False, match=True)``)}; ``gemm_units`` =
  {"train_step_gemm_ratio" (training step median / GEMM median), "inference_gemm_ratio"
  (inference + matching median / GEMM median), the same two in process CPU time
  ("..._cpu": less inflated on a shared machine), "train_gflops" / "inference_gflops" (achieved
  GFLOP/s), "fraction_of_gemm_rate" (the training step's GFLOP/s / the GEMM's),
  "inference_fraction_of_gemm_rate"}.
- Inference, the evaluation breakdown and OCA's share run under ``torch.inference_mode``, as
  Lightning's test loop runs every evaluation (at scale=cpu within noise of ``no_grad``).
- Times are wall-clock medians; ``*_cpu_ms`` is the process CPU time, which shows how much
  other jobs on a shared machine inflated the wall time (see ``load_avg``).

Pairs are real test pairs of a small generated synthetic dataset of the scale
(:func:`oca_bench.data.sample.sample_batches`: generated, paired, calibrated and collated by the
data layer; kept under ``outputs/cache/samples`` for the next run). The scale's config is the
composed one (``oca_bench.bench.scale_config``). Writes ``outputs/bench/model.json``.
"""

from __future__ import annotations

import argparse
import os
import time
from functools import partial
from statistics import median

import numpy as np
import torch

from oca_bench import geometry, metrics
from oca_bench.bench import machine_info, sample_cache_dir, scale_config, write_json
from oca_bench.bench.pnp import parse_method
from oca_bench.data.sample import sample_batches
from oca_bench.models.lit import I2PLitModule

PAPER_MATR_S, PAPER_MATR_OCA_S = 0.132, 0.138


def _timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, (time.perf_counter() - w) * 1e3, (time.process_time() - c) * 1e3


def _stats(walls: list[float], cpus: list[float]) -> dict:
    return {
        "median_ms": round(median(walls), 2),
        "mean_ms": round(sum(walls) / len(walls), 2),
        "min_ms": round(min(walls), 2),
        "median_cpu_ms": round(median(cpus), 2),
        "n": len(walls),
    }


GEMM_N = 1024
GEMM_GFLOP = 2 * GEMM_N**3 / 1e9


class Gemm:
    """The yardstick: a GEMM_N^3 float32 matrix product, timed on demand (``tick``)."""

    def __init__(self, seed: int = 0):
        g = torch.Generator().manual_seed(seed)
        self.a = torch.randn(GEMM_N, GEMM_N, generator=g)
        self.b = torch.randn(GEMM_N, GEMM_N, generator=g)
        self.out = torch.empty(GEMM_N, GEMM_N)
        self.walls: list[float] = []
        self.cpus: list[float] = []
        torch.mm(self.a, self.b, out=self.out)  # warm-up

    def tick(self) -> None:
        _, w, c = _timed(lambda: torch.mm(self.a, self.b, out=self.out))
        self.walls.append(w)
        self.cpus.append(c)

    def stats(self) -> dict:
        ms = median(self.walls)
        return {
            "median_ms": round(ms, 3),
            "min_ms": round(min(self.walls), 3),
            "median_cpu_ms": round(median(self.cpus), 3),
            "gflops": round(GEMM_GFLOP / (ms / 1e3), 2),
            "n": len(self.walls),
        }


def _train_step(module: I2PLitModule, opt, b: dict) -> None:
    out = module.model(b, compute_gt=True, match=False)
    loss = module.model.loss(out, b)["loss"]
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()


def count_flops(module: I2PLitModule, batch: dict) -> dict:
    """GFLOP of one training step (forward with GT + loss + backward) and of one inference with
    matching, by ``FlopCounterMode`` (matrix products and convolutions), on ``batch``. The
    weights are left as they were (the step's gradients are dropped, no optimiser step)."""
    from torch.utils.flop_counter import FlopCounterMode

    was_training = module.training
    module.train()
    with FlopCounterMode(display=False) as fc:
        out = module.model(batch, compute_gt=True, match=False)
        module.model.loss(out, batch)["loss"].backward()
    train = fc.get_total_flops()
    module.zero_grad(set_to_none=True)
    module.eval()
    with torch.no_grad(), FlopCounterMode(display=False) as fc:
        module.model(batch, compute_gt=False, match=True)
    module.train(was_training)
    return {
        "train_step_gflop": round(train / 1e9, 4),
        "inference_gflop": round(fc.get_total_flops() / 1e9, 4),
    }


def gemm_units(train: dict, infer: dict, flops: dict, gemm: dict) -> dict:
    """The model's phases in units of the GEMM measured alongside (module doc)."""
    g = gemm["median_ms"]
    train_gflops = flops["train_step_gflop"] / (train["median_ms"] / 1e3)
    infer_gflops = flops["inference_gflop"] / (infer["median_ms"] / 1e3)
    return {
        "train_step_gemm_ratio": round(train["median_ms"] / g, 3),
        "inference_gemm_ratio": round(infer["median_ms"] / g, 3),
        # the same in process CPU time: less inflated by other jobs on a shared machine
        "train_step_gemm_ratio_cpu": round(train["median_cpu_ms"] / gemm["median_cpu_ms"], 3),
        "inference_gemm_ratio_cpu": round(infer["median_cpu_ms"] / gemm["median_cpu_ms"], 3),
        "train_gflops": round(train_gflops, 2),
        "inference_gflops": round(infer_gflops, 2),
        "fraction_of_gemm_rate": round(train_gflops / gemm["gflops"], 4),
        "inference_fraction_of_gemm_rate": round(infer_gflops / gemm["gflops"], 4),
    }


def bench_train(
    module: I2PLitModule,
    batches: list[dict],
    steps: int,
    warmup: int = 3,
    gemm: Gemm | None = None,
) -> dict:
    """Median training step (forward with GT, loss, backward, optimiser step) over ``steps``
    steps cycling through ``batches``; ``gemm``: its GEMM is timed before each timed step."""
    opt = module.configure_optimizers()["optimizer"]
    module.train()
    walls, cpus = [], []
    for i in range(warmup + steps):
        if gemm is not None and i >= warmup:
            gemm.tick()
        _, w, c = _timed(lambda i=i: _train_step(module, opt, batches[i % len(batches)]))
        if i >= warmup:
            walls.append(w)
            cpus.append(c)
    return _stats(walls, cpus)


@torch.inference_mode()  # as the evaluation runs (Lightning's test loop)
def bench_inference(
    module: I2PLitModule,
    batches: list[dict],
    iterations: int,
    reprojection_px: float = 8.0,
    gemm: Gemm | None = None,
    reps: int = 1,
) -> dict:
    """Per pair (``reps`` passes): inference with matching ("model") + PnP-RANSAC ("pnp");
    ``gemm``: its GEMM is timed before each pair's inference."""
    module.eval()
    module.model(batches[0], compute_gt=False, match=True)  # warm-up
    res = {"model": ([], []), "pnp": ([], []), "total": ([], [])}
    n_corr = []
    for b in [b for _ in range(reps) for b in batches]:
        if gemm is not None:
            gemm.tick()
        out, wm, cm = _timed(lambda b=b: module.model(b, compute_gt=False, match=True))
        pts, uv = out["corr_points"].cpu().numpy(), out["corr_uv"].cpu().numpy()
        K = b["K"].cpu().double().numpy()
        _, wp, cp = _timed(
            lambda pts=pts, uv=uv, K=K: geometry.pnp_ransac(
                pts, uv, K, iterations=iterations, reprojection_px=reprojection_px
            )
        )
        n_corr.append(len(uv))
        for key, (w, c) in (("model", (wm, cm)), ("pnp", (wp, cp)), ("total", (wm + wp, cm + cp))):
            res[key][0].append(w)
            res[key][1].append(c)
    stats = {k: _stats(*v) for k, v in res.items()}
    stats["n_corr_median"] = median(n_corr)
    return stats


@torch.inference_mode()  # as the evaluation runs (Lightning's test loop)
def bench_eval_breakdown(
    module: I2PLitModule,
    batches: list[dict],
    iterations: int,
    reprojection_px: float,
    pnp_methods: list[str],
    reps: int = 1,
    *,
    warmup: bool = True,
    records: list[dict] | None = None,
) -> dict:
    """Per test pair, as ``lit._evaluate``: forward (with GT) / matching / PnP per method /
    metrics; ``reps`` passes over the batches. Medians over all pairs and passes.

    ``warmup=False`` skips the warm-up pass (a caller that interleaves modules warms them up
    once itself). ``records``, where given, receives one dict per pair and pass: each part's
    wall and CPU ms (``<part>_ms``, ``<part>_cpu_ms``), ``total_ms`` / ``total_cpu_ms`` (the
    whole pair, tensor copies and every PnP method included: >= the sum of its parts),
    ``n_corr`` and the first method's ``pair_metrics`` IR and ``registered``."""
    module.eval()
    model = module.model
    if warmup:
        out = model(batches[0], compute_gt=True, match=False)
        model.match(out)
    kw = {m: parse_method(m, iterations) for m in pnp_methods}
    parts = ["forward", "match", *[f"pnp[{m}]" for m in pnp_methods], "metrics"]
    walls: dict[str, list[float]] = {k: [] for k in parts}
    cpus: dict[str, list[float]] = {k: [] for k in parts}
    n_corr, registered = [], {m: [] for m in pnp_methods}
    for rep in range(reps):
        for i, b in enumerate(batches):
            w0, c0 = time.perf_counter(), time.process_time()
            out, w, c = _timed(lambda b=b: model(b, compute_gt=True, match=False))
            walls["forward"].append(w)
            cpus["forward"].append(c)
            fine, w, c = _timed(lambda out=out: model.match(out))
            walls["match"].append(w)
            cpus["match"].append(c)
            out.update(fine)
            pts, uv = out["corr_points"].cpu().numpy(), out["corr_uv"].cpu().numpy()
            scores = out["corr_scores"].cpu().numpy()
            K = b["K"].cpu().double().numpy()
            T_gt = b["T_cam_cloud"].cpu().double().numpy()
            n_corr.append(len(uv))
            r = (i + rep) % len(pnp_methods)  # interleaved: the order rotates pair by pair
            T_first = None
            for m in pnp_methods[r:] + pnp_methods[:r]:
                T, w, c = _timed(
                    partial(
                        geometry.pnp_ransac,
                        pts,
                        uv,
                        K,
                        reprojection_px=reprojection_px,
                        scores=scores,
                        **kw[m],
                    )
                )
                walls[f"pnp[{m}]"].append(w)
                cpus[f"pnp[{m}]"].append(c)
                rmse = metrics.rmse_m(b["points"].cpu().numpy(), T_gt, T)
                registered[m].append(bool(T is not None and rmse < metrics.RR_THRESHOLD_M))
                if m == pnp_methods[0]:
                    T_first = T
            rec, w, c = _timed(
                partial(
                    metrics.pair_metrics,
                    b["points"].cpu().numpy(),
                    pts,
                    uv,
                    b["depth_m"].cpu().numpy(),
                    K,
                    T_gt,
                    T_first,
                    pred_node_img=out["coarse_img_idx"].cpu().numpy(),
                    pred_node_pcd=out["coarse_pcd_idx"].cpu().numpy(),
                    gt_node_img=out["gt_node_img"].cpu().numpy(),
                    gt_node_pcd=out["gt_node_pcd"].cpu().numpy(),
                )
            )
            walls["metrics"].append(w)
            cpus["metrics"].append(c)
            if records is not None:
                total_ms = (time.perf_counter() - w0) * 1e3
                total_cpu_ms = (time.process_time() - c0) * 1e3
                err = geometry.reprojection_errors(pts, uv, K, T_gt) if len(uv) else np.zeros(0)
                records.append(
                    {
                        **{f"{k}_ms": walls[k][-1] for k in parts},
                        **{f"{k}_cpu_ms": cpus[k][-1] for k in parts},
                        "total_ms": total_ms,
                        "total_cpu_ms": total_cpu_ms,
                        "n_corr": len(uv),
                        # PnP's inliers under the GT pose at its threshold: near 0 = RANSAC
                        # finds no early exit and runs every iteration
                        "gt_inlier_ratio_px": float(np.mean(err < reprojection_px))
                        if len(uv)
                        else 0.0,
                        "IR": float(rec["IR"]),
                        "registered": registered[pnp_methods[0]][-1],
                    }
                )
    stats = {k: _stats(walls[k], cpus[k]) for k in parts}
    totals = {}
    for m in pnp_methods:
        keys = ["forward", "match", f"pnp[{m}]", "metrics"]
        tot = sum(stats[k]["median_ms"] for k in keys)
        tot_mean = sum(stats[k]["mean_ms"] for k in keys)
        totals[m] = {
            "total_ms": round(tot, 2),
            "total_mean_ms": round(tot_mean, 2),
            "pnp_share_pct": round(100 * stats[f"pnp[{m}]"]["median_ms"] / tot, 1),
            "pairs_per_s": round(1e3 / tot_mean, 2),
            "RR": round(sum(registered[m]) / len(registered[m]), 3),
        }
    first, first_mean = (totals[pnp_methods[0]][k] for k in ("total_ms", "total_mean_ms"))
    for m in pnp_methods:
        totals[m]["speedup_vs_first"] = round(first / totals[m]["total_ms"], 3)
        totals[m]["speedup_mean_vs_first"] = round(first_mean / totals[m]["total_mean_ms"], 3)
    return {
        "parts": stats,
        "per_method": totals,
        "n_corr_median": median(n_corr),
        "pairs": len(batches),
        "reps": reps,
    }


@torch.inference_mode()  # as the evaluation runs (Lightning's test loop)
def bench_oca_share(
    module: I2PLitModule, module_oca: I2PLitModule, batches: list[dict], oca_reps: int = 5
) -> dict:
    """Forward (matching, no GT) without OCA (``module``) and with it (``module_oca``: the same
    weights, OCA on), interleaved pair by pair; the OCA layer alone on the coarse features."""
    module.eval()
    module_oca.eval()
    layer = module_oca.oca
    model, model_oca = module.model, module_oca.model
    model(batches[0], compute_gt=False, match=True)  # warm-up
    model_oca(batches[0], compute_gt=False, match=True)
    off, on, alone = [], [], []
    shapes = []
    for b in batches:
        out, w_off, _ = _timed(lambda b=b: model(b, compute_gt=False, match=True))
        _, w_on, _ = _timed(lambda b=b: model_oca(b, compute_gt=False, match=True))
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


OCA_ON = {
    "enabled": True
}  # oca_bench.oca.layer.OCA's defaults (the paper's, conf/oca/default.yaml)


def _module(cfg: dict, oca: dict | None = None) -> I2PLitModule:
    """A random-init module of the scale ``cfg`` (its model, train and eval sections)."""
    ev = {k: v for k, v in cfg["eval"].items() if k != "max_test_pairs"}
    train = {k: cfg["train"][k] for k in ("lr", "weight_decay", "lr_decay") if k in cfg["train"]}
    return I2PLitModule(model=cfg["model"], oca=oca, num_examples=0, **train, **ev)


def with_oca(module: I2PLitModule, oca: dict | None) -> I2PLitModule:
    """A second module like ``module`` (its hyperparameters) with OCA set by ``oca``, the same
    weights loaded (OCA has no parameters: one state dict serves both)."""
    twin = I2PLitModule(**{**dict(module.hparams), "oca": oca})
    twin.load_state_dict(module.state_dict())
    return twin


def main(argv: list[str]) -> dict:
    ap = argparse.ArgumentParser(prog="python -m oca_bench.bench model")
    ap.add_argument("--steps", type=int, default=None, help="timed training steps (20; quick 10)")
    ap.add_argument("--pairs", type=int, default=4)
    ap.add_argument(
        "--threads", default=None, help="comma-separated torch thread counts (1,2; quick 1)"
    )
    ap.add_argument("--paper-pairs", type=int, default=2)
    ap.add_argument("--no-paper", action="store_true")
    ap.add_argument("--scale", default="cpu", help="the scale of the training/inference part")
    ap.add_argument(
        "--pnp-methods",
        default="ransac,usac+lm",
        help="eval breakdown: bench.pnp method specs, the first = the baseline",
    )
    ap.add_argument("--breakdown-reps", type=int, default=3)
    ap.add_argument("--ckpt", default=None, help="load this state_dict (a stage's model.pt)")
    ap.add_argument(
        "--real-from",
        default=None,
        metavar="OUTPUTS",
        help="also the eval breakdown on real test pairs with a trained stage of the "
        "finished run in OUTPUTS (bench.pnp.load_trained), at the last thread count",
    )
    ap.add_argument("--real-experiment", default="zero_shot")
    ap.add_argument("--real-role", default="source", choices=("source", "target"))
    ap.add_argument("--real-variant", default="ref")
    ap.add_argument("--real-pairs", type=int, default=20)
    ap.add_argument(
        "--quick",
        action="store_true",
        help="training step + inference only (GEMM units, FLOPs), 1 thread, no paper part",
    )
    args = ap.parse_args(argv)
    if args.steps is None:
        args.steps = 10 if args.quick else 20
    if args.threads is None:
        args.threads = "1" if args.quick else "1,2"
    if args.quick:
        args.no_paper = True
    pnp_methods = [m for m in args.pnp_methods.split(",") if m]
    threads = [int(t) for t in args.threads.split(",") if t]
    torch.manual_seed(0)
    cpu_cfg = scale_config(args.scale)
    batches = sample_batches(cpu_cfg, max(2, args.pairs), seed=0, cache_dir=sample_cache_dir())
    results: dict = {
        "machine": machine_info(),
        "scale": args.scale,
        "load_avg_start": os.getloadavg(),
        "cpu": {},
    }
    for t in threads:
        torch.set_num_threads(t)
        module = _module(cpu_cfg)
        if args.ckpt:
            state = torch.load(args.ckpt, map_location="cpu", weights_only=True)
            module.load_state_dict(state.get("state_dict", state))
        ev = cpu_cfg["eval"]
        res: dict = {}
        if not args.quick:
            res["eval_breakdown"] = bench_eval_breakdown(
                module,
                batches[: args.pairs],
                ev["pnp_iterations"],
                ev["pnp_reprojection_px"],
                pnp_methods,
                reps=args.breakdown_reps,
            )
        res["flops"] = count_flops(module, batches[0])
        gemm = Gemm()
        res["train_step"] = bench_train(module, batches[:2], args.steps, gemm=gemm)
        res["inference_pnp"] = bench_inference(
            module,
            batches[: args.pairs],
            ev["pnp_iterations"],
            ev["pnp_reprojection_px"],
            gemm=gemm,
            reps=max(1, -(-args.steps // args.pairs)),  # about as many as training steps
        )
        res["gemm_1024"] = gemm.stats()
        res["gemm_units"] = gemm_units(
            res["train_step"], res["inference_pnp"]["model"], res["flops"], res["gemm_1024"]
        )
        if not args.quick:
            res["oca"] = bench_oca_share(module, with_oca(module, OCA_ON), batches[: args.pairs])
        results["cpu"][f"threads={t}"] = res
    if args.real_from:
        from oca_bench.bench.pnp import load_trained

        module, loader, last = load_trained(
            args.real_from,
            args.real_experiment,
            args.real_role,
            "matr",
            args.real_variant,
            args.real_pairs,
        )
        real = list(loader)
        ev = module.hparams
        results["real"] = {
            f"threads={threads[-1]}": bench_eval_breakdown(
                module,
                real,
                int(ev.pnp_iterations),
                float(ev.pnp_reprojection_px),
                pnp_methods,
                reps=args.breakdown_reps,
            ),
            "stage": last.key,
            "stage_name": last.name,
            "role": args.real_role,
        }
    if not args.no_paper:
        paper_cfg = scale_config("paper")
        paper = sample_batches(paper_cfg, args.paper_pairs, seed=0, cache_dir=sample_cache_dir())
        paper_module = _module(paper_cfg)
        paper_oca = with_oca(paper_module, OCA_ON)
        results["paper"] = {
            f"threads={threads[-1]}": bench_oca_share(paper_module, paper_oca, paper, oca_reps=3),
            "points": [int(b["points"].shape[0]) for b in paper],
        }
    results["paper_reference_s"] = {"matr": PAPER_MATR_S, "matr_oca": PAPER_MATR_OCA_S}
    results["load_avg_end"] = os.getloadavg()
    path = write_json("model", results)

    print(
        f"scale={args.scale} ({cpu_cfg['data']['image_hw']}, <= "
        f"{cpu_cfg['data']['max_points']} points)"
    )
    print(
        f"{'threads':>8} {'train step ms':>22} {'infer+PnP ms':>22} {'OCA share':>10}"
        f" {'GEMM ms':>8} {'train/GEMM':>10} {'infer/GEMM':>10} {'of GEMM rate':>12}"
    )
    for key, r in results["cpu"].items():
        tr, inf, u = r["train_step"], r["inference_pnp"]["total"], r["gemm_units"]
        oca = f"{r['oca']['oca_share_pct']:>9.2f}%" if "oca" in r else f"{'-':>10}"
        print(
            f"{key.split('=')[1]:>8} {tr['median_ms']:>9.1f} (cpu {tr['median_cpu_ms']:6.1f})"
            f" {inf['median_ms']:>9.1f} (cpu {inf['median_cpu_ms']:6.1f}) {oca}"
            f" {r['gemm_1024']['median_ms']:>8.1f} {u['train_step_gemm_ratio']:>10.2f}"
            f" {u['inference_gemm_ratio']:>10.2f} {100 * u['fraction_of_gemm_rate']:>11.1f}%"
        )
        print(
            f"{'':>8} GFLOP: train step {r['flops']['train_step_gflop']:.3f}, inference "
            f"{r['flops']['inference_gflop']:.3f}; achieved {u['train_gflops']:.1f} / "
            f"{u['inference_gflops']:.1f} GFLOP/s vs GEMM {r['gemm_1024']['gflops']:.1f}"
        )
    breakdowns = [
        (f"synthetic {k}", r["eval_breakdown"])
        for k, r in results["cpu"].items()
        if "eval_breakdown" in r
    ]
    if "real" in results:
        breakdowns += [
            (f"real {results['real']['role']} {k}", r)
            for k, r in results["real"].items()
            if k.startswith("threads")
        ]
    for key, eb in breakdowns:
        parts = "  ".join(f"{k} {v['median_ms']:.1f}" for k, v in eb["parts"].items())
        print(f"eval breakdown per pair, {key} (median ms, {eb['n_corr_median']} corr): {parts}")
        for m, tot in eb["per_method"].items():
            print(
                f"  PnP {m:<14} total {tot['total_ms']:7.1f} ms (mean {tot['total_mean_ms']:7.1f}) "
                f"PnP share {tot['pnp_share_pct']:5.1f}%  {tot['pairs_per_s']:6.2f} pairs/s  "
                f"x{tot['speedup_vs_first']:.2f} (mean x{tot['speedup_mean_vs_first']:.2f})  "
                f"RR {tot['RR']:.2f}"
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
