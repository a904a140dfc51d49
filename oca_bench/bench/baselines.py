"""Benchmark one training step (forward + loss + backward + fused Adam step, as the stages train) of
every baseline.

``python -m oca_bench.bench baselines [--scale cpu] [--steps 5] [--warmup 1] [--threads 1]
[--baselines matr,flow_i2p,...] [--device cpu|cuda] [--oca] [--grid 12x16]``

Sizes and the skeleton's kwargs come from the composed scale (``oca_bench.bench.scale_config``,
its ``model`` section; ``--grid`` overrides the coarse grid), the baselines (default: every
registered adapter, ``oca_bench.models.baselines.available_adapters()``) and their kwargs from
their configs (``oca_bench.config.options.load_option("baseline", name)``, ``adapter`` section);
``--oca`` builds each model with the OCA layer (``oca_bench.oca.layer.OCA()``, the paper's
defaults). Two-stage baselines are timed in their second (active) stage. The input is one real
test pair of the scale (:func:`oca_bench.data.sample.sample_batch`: a small generated synthetic
dataset, paired, calibrated and collated by the data layer; kept under
``outputs/cache/samples``). Baselines are interleaved step by step so machine noise hits all
alike; medians are reported, with the parameter counts (whole model and adapter) and the
median inference pass (with matching). Writes ``outputs/bench/baselines.json``.
"""

from __future__ import annotations

import argparse
import time
from statistics import median

import torch

from oca_bench.bench import machine_info, sample_cache_dir, scale_config, write_json
from oca_bench.config.options import load_option
from oca_bench.data.sample import sample_batch
from oca_bench.models.baselines import available_adapters
from oca_bench.models.baselines.common import count_parameters
from oca_bench.models.lit import stage_adam
from oca_bench.models.skeleton import I2PSkeleton
from oca_bench.oca.layer import OCA


def _to(batch: dict, device: str) -> dict:
    def move(v):
        if isinstance(v, torch.Tensor):
            return v.to(device)
        if isinstance(v, list):
            return [move(x) for x in v]
        return v

    return {k: move(v) for k, v in batch.items()}


def _build(name: str, model_kw: dict, device: str, with_oca: bool) -> I2PSkeleton:
    adapter_kw = load_option("baseline", name).get("adapter") or {}
    torch.manual_seed(0)
    model = I2PSkeleton(
        adapter=name, adapter_kwargs=adapter_kw, oca=OCA() if with_oca else None, **model_kw
    )
    return model.to(device).train()


def _step(model, opt, batch, sync) -> tuple[float, dict]:
    t0 = time.perf_counter()
    out = model(batch)
    terms = model.loss(out, batch)
    opt.zero_grad(set_to_none=True)
    terms["loss"].backward()
    opt.step()
    sync()
    return time.perf_counter() - t0, {k: float(v.detach()) for k, v in terms.items()}


def main(argv: list[str]) -> dict:
    ap = argparse.ArgumentParser(prog="python -m oca_bench.bench baselines")
    ap.add_argument("--scale", default="cpu")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument(
        "--baselines", default=None, help="comma-separated (default: every registered adapter)"
    )
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--oca", action="store_true", help="time X+OCA instead of X")
    ap.add_argument("--grid", default=None, help="coarse grid GhxGw, overrides the scale config")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = scale_config(args.scale)
    hw = tuple(cfg["data"]["image_hw"])
    model_kw = dict(cfg["model"])
    if args.grid:
        model_kw["coarse_grid"] = [int(v) for v in args.grid.lower().split("x")]
    batch = _to(sample_batch(cfg, seed=0, cache_dir=sample_cache_dir()), args.device)
    cuda = args.device.startswith("cuda")
    sync = torch.cuda.synchronize if cuda else (lambda: None)
    # default: every registered adapter, Matr (the reference of the "x matr" column) first
    names = (
        args.baselines.split(",")
        if args.baselines
        else sorted(available_adapters(), key=lambda n: n != "matr")
    )
    models = {n: _build(n, model_kw, args.device, args.oca) for n in names}
    # the training stages' optimiser (fused Adam where the device has it)
    opts = {n: stage_adam(m.parameters(), lr=1e-4, weight_decay=1e-6) for n, m in models.items()}
    times: dict[str, list[float]] = {n: [] for n in names}
    last: dict[str, dict] = {}
    for i in range(args.warmup + args.steps):
        for n in names:
            dt, terms = _step(models[n], opts[n], batch, sync)
            if i >= args.warmup:
                times[n].append(dt)
            last[n] = terms
    rows = []
    for n in names:
        m = models[n].eval()
        infer = []
        for _ in range(max(1, args.steps)):
            t0 = time.perf_counter()
            with torch.no_grad():
                res = m(batch)
            sync()
            infer.append(time.perf_counter() - t0)
        m.train()
        rows.append(
            {
                "baseline": n,
                "label": m.adapter.label,
                "schedule": m.adapter.schedule,
                "params_total": count_parameters(m),
                "params_adapter": count_parameters(m.adapter),
                "train_step_s_median": median(times[n]),
                "train_step_s_all": times[n],
                "infer_s_median": median(infer),
                "coarse_matches": int(res["coarse_img_idx"].numel()),
                "loss_terms": last[n],
            }
        )
    base = next((r["train_step_s_median"] for r in rows if r["baseline"] == "matr"), None)
    hdr = f"{'baseline':<18}{'params':>12}{'adapter':>11}{'step s':>9}{'x matr':>8}{'infer s':>9}"
    print(
        f"scale={args.scale} image={hw[0]}x{hw[1]} points={len(batch['points'])} "
        f"grid={model_kw.get('coarse_grid')} threads={args.threads} device={args.device} "
        f"oca={args.oca} steps={args.steps}"
    )
    print(hdr)
    for r in rows:
        ratio = f"{r['train_step_s_median'] / base:.2f}" if base else "-"
        print(
            f"{r['label']:<18}{r['params_total']:>12,}{r['params_adapter']:>11,}"
            f"{r['train_step_s_median']:>9.3f}{ratio:>8}{r['infer_s_median']:>9.3f}"
        )
    payload = {
        "args": vars(args),
        "image_hw": list(hw),
        "num_points": int(len(batch["points"])),
        "pair_id": batch["pair_id"],
        "model_kwargs": model_kw,
        "machine": machine_info(),
        "rows": rows,
    }
    path = write_json("baselines", payload)
    print(f"wrote {path}")
    return payload
