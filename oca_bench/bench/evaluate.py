"""Seconds per test pair of a whole evaluation at scale=paper, base and Zero-OCA, on this CPU.

``python -m oca_bench.bench evaluate [--pairs 3] [--reps 2] [--threads 1] [--scale paper]
[--override KEY=VALUE ...] [--ckpt PATH [--ckpt-format matr_official]] [--as-configured]``

Per test pair, as ``python -m oca_bench.evaluate`` spends it (``lit._evaluate``): model
forward with GT node pairs, matching, PnP with the scale's method and settings, the per-pair
metrics (:func:`oca_bench.bench.model.bench_eval_breakdown`), and the whole pair
(``total``, the tensor copies included). The config is ``scale=<--scale>`` with the overrides
(default ``recipe=matr scale.model.grayscale=true``: the model that 2D3D-MATR's released
weights fit, ``oca_bench.models.importers``; at scale=paper MATR's full widths, 480x640 grey
images, up to 30 000 points, 1008 image nodes, PnP-RANSAC with 50 000 iterations and 8 px).
Two modules: ``base`` and ``zero_oca`` (the same weights, OCA inserted at test time with the
paper's defaults, as ``bench model``'s ``with_oca``), run back to back on each pair (which
goes first alternates pair by pair), after one warm-up forward each;
``zero_oca_over_base_total_paired_median`` is the median of those back-to-back ratios.

Weights are random (seed 0) unless ``--ckpt`` loads a state dict (``model.pt`` of a stage, or
with ``--ckpt-format matr_official`` the authors' released checkpoint). With random weights no
fine similarity passes the scale's fine threshold (0.75) and no pair would reach PnP, so the
bench then adds ``scale.eval.fine_threshold=0`` (``--as-configured``: not): the coarse
matching's fallback node pairs (the ``num_correspondences`` nearest) and every mutual fine
pair inside them, ~all outliers (``gt_inlier_ratio_px``: the share within the PnP threshold
under the GT pose), so RANSAC runs its full iteration count: PnP's worst case; trained weights
keep fewer, better correspondences and let it stop early. The paper (OCA) reports 0.132 s
(Matr) and 0.138 s (Matr+OCA) per pair on an RTX 3080.

Pairs are generated synthetic test pairs of the scale (:func:`oca_bench.data.sample.
sample_batches`, cached under ``outputs/cache/samples``), not pairs of a real dataset. Medians
over pairs x passes, wall clock (``*_s``) and process CPU time (``*_cpu_s``: above wall =
more than one busy thread; below = the process waited, e.g. for other jobs, see the load
averages). Writes ``outputs/bench/evaluate.json``.
"""

from __future__ import annotations

import argparse
import os
from statistics import median

import cv2
import torch

from oca_bench.bench import machine_info, sample_cache_dir, scale_config, write_json
from oca_bench.bench.model import (
    OCA_ON,
    PAPER_MATR_OCA_S,
    PAPER_MATR_S,
    _module,
    bench_eval_breakdown,
    with_oca,
)
from oca_bench.data.sample import sample_batches

DEFAULT_OVERRIDES = ("recipe=matr", "scale.model.grayscale=true")
# random weights: no fine similarity passes the scale's threshold (0.75), so no pair would
# reach PnP; threshold 0 keeps every mutual top-k pixel-point pair of the matched patch pairs
WORST_CASE = ("scale.eval.fine_threshold=0",)
PARTS = ("forward", "matching", "pnp", "metrics", "total")
NOTE = (
    "random-init weights, fine_threshold=0: the scale's coarse matching (its fallback to the "
    "num_correspondences nearest node pairs) and every mutual fine pair in them, ~all outliers "
    "(gt_inlier_ratio_px), so PnP-RANSAC runs its full iteration count: the worst case; "
    "trained weights keep fewer, better correspondences and stop it earlier"
)


def _summary(records: list[dict], pnp_key: str) -> dict:
    """Medians (seconds) per part over ``records`` (``bench_eval_breakdown``'s)."""
    src = {"forward": "forward", "matching": "match", "pnp": pnp_key, "metrics": "metrics"}
    src["total"] = "total"

    def med(key: str) -> float:
        return round(median(r[key] for r in records) / 1e3, 5)

    wall = {p: med(f"{src[p]}_ms") for p in PARTS}
    return {
        "per_pair_median_s": wall,
        "per_pair_median_cpu_s": {p: med(f"{src[p]}_cpu_ms") for p in PARTS},
        "sum_of_part_medians_s": round(sum(wall[p] for p in PARTS if p != "total"), 5),
        "n_corr_median": median(r["n_corr"] for r in records),
        "gt_inlier_ratio_px_median": round(median(r["gt_inlier_ratio_px"] for r in records), 4),
        "IR_median": round(median(r["IR"] for r in records), 4),
        "registered": sum(r["registered"] for r in records),
        "n": len(records),
        "records": [
            {k: round(v, 3) if isinstance(v, float) else v for k, v in r.items()} for r in records
        ],  # fmt: skip
    }


def _load(module, path: str, fmt: str | None) -> None:
    if fmt:
        from oca_bench.models.importers import load_foreign_checkpoint

        load_foreign_checkpoint(path, fmt, module.model)
    else:
        state = torch.load(path, map_location="cpu", weights_only=True)
        module.load_state_dict(state.get("state_dict", state))


def main(argv: list[str]) -> dict:
    ap = argparse.ArgumentParser(prog="python -m oca_bench.bench evaluate")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--reps", type=int, default=2, help="passes over the pairs per module")
    ap.add_argument("--threads", type=int, default=1, help="torch thread count")
    ap.add_argument("--scale", default="paper")
    ap.add_argument(
        "--override",
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help=f"a Hydra override of the composed config (repeatable; default: "
        f"{' '.join(DEFAULT_OVERRIDES)})",
    )
    ap.add_argument("--ckpt", default=None, help="load these weights instead of random ones")
    ap.add_argument("--ckpt-format", default=None, help="e.g. matr_official (the importers')")
    ap.add_argument(
        "--as-configured",
        action="store_true",
        help="keep the scale's fine threshold with random weights too (default without --ckpt: "
        f"{' '.join(WORST_CASE)}, PnP's worst case)",
    )
    args = ap.parse_args(argv)
    if args.pairs < 1 or args.reps < 1 or args.threads < 1:
        ap.error("--pairs, --reps and --threads must be >= 1")
    overrides = tuple(DEFAULT_OVERRIDES if args.override is None else args.override)
    worst_case = not (args.ckpt or args.as_configured)
    if worst_case:
        overrides += WORST_CASE
    load_first = os.getloadavg()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = scale_config(args.scale, overrides)
    ev, data = cfg["eval"], cfg["data"]
    method = f"{ev['pnp_method']}{'+lm' if ev['pnp_refine'] else ''}"
    batches = sample_batches(cfg, args.pairs, seed=0, cache_dir=sample_cache_dir())
    load_start = os.getloadavg()  # after the pairs are generated: before the timed part
    base = _module(cfg)
    if args.ckpt:
        _load(base, args.ckpt, args.ckpt_format)
    modules = {"base": base, "zero_oca": with_oca(base, OCA_ON)}
    for m in modules.values():  # warm-up: one forward + matching each
        m.eval()
        with torch.no_grad():
            m.model.match(m.model(batches[0], compute_gt=True, match=False))
    records: dict[str, list[dict]] = {k: [] for k in modules}
    names = list(modules)
    for rep in range(args.reps):
        for i, b in enumerate(batches):
            for name in names if (rep + i) % 2 == 0 else names[::-1]:
                bench_eval_breakdown(
                    modules[name],
                    [b],
                    ev["pnp_iterations"],
                    ev["pnp_reprojection_px"],
                    [method],
                    warmup=False,
                    records=records[name],
                )
                records[name][-1].update(pair=i, rep=rep)
    paired = [z["total_ms"] / b["total_ms"] for b, z in zip(records["base"], records["zero_oca"])]
    variants = {k: _summary(v, f"pnp[{method}]") for k, v in records.items()}
    model = cfg["model"]
    results = {
        "machine": machine_info(),
        "scale": args.scale,
        "overrides": list(overrides),
        "settings": {
            "image_hw": data["image_hw"],
            "max_points": data["max_points"],
            "image_channels": model["image_channels"],
            "transformer_dim": model["transformer_dim"],
            "coarse_grid": model["coarse_grid"],
            "num_levels": model["num_levels"],
            "grayscale": model["grayscale"],
            "pnp_method": method,
            "pnp_iterations": ev["pnp_iterations"],
            "pnp_reprojection_px": ev["pnp_reprojection_px"],
            "oca": OCA_ON,
        },
        "weights": args.ckpt or "random init (torch seed 0)",
        "pairs": len(batches),
        "pairs_source": "generated synthetic test pairs (oca_bench.data.sample.sample_batches)",
        "points": [int(b["points"].shape[0]) for b in batches],
        "reps": args.reps,
        "threads": args.threads,
        "opencv_threads": cv2.getNumThreads(),
        "load_avg_before_samples": load_first,
        "load_avg_start": load_start,
        "variants": variants,
        "zero_oca_over_base_total": round(
            variants["zero_oca"]["per_pair_median_s"]["total"]
            / variants["base"]["per_pair_median_s"]["total"],
            4,
        ),
        # the same pair and pass, run back to back: less exposed to a drifting machine
        "zero_oca_over_base_total_paired_median": round(median(paired), 4),
        "paper_reference_s": {
            "matr": PAPER_MATR_S,
            "matr_oca": PAPER_MATR_OCA_S,
            "device": "RTX 3080",
        },  # fmt: skip
        "worst_case": worst_case,
        "note": NOTE
        if worst_case
        else "as configured: PnP stops before its full count where it finds enough inliers "
        "(and does not run with fewer than 4 correspondences)",
        "load_avg_end": os.getloadavg(),
    }
    path = write_json("evaluate", results)

    def line(name: str) -> str:
        s, c = (variants[name][k] for k in ("per_pair_median_s", "per_pair_median_cpu_s"))
        return (
            f"{name} {s['total']:.3f} s (forward {s['forward']:.3f}, matching "
            f"{s['matching']:.3f}, PnP {s['pnp']:.3f}, metrics {s['metrics']:.3f}; "
            f"cpu {c['total']:.3f})"
        )

    b = variants["base"]
    print(
        f"scale={args.scale} per pair: {line('base')}, {line('zero_oca')} "
        f"(paper: {PAPER_MATR_S} s / {PAPER_MATR_OCA_S} s on an RTX 3080)"
    )
    print(
        f"  {len(batches)} pairs x {args.reps} reps, {args.threads} thread(s), {method} "
        f"{ev['pnp_iterations']} it / {ev['pnp_reprojection_px']} px, {b['n_corr_median']} corr, "
        f"GT inliers {100 * b['gt_inlier_ratio_px_median']:.1f}%"
        + (" (random weights, fine threshold 0: PnP's worst case)" if worst_case else "")
        + f"; load average {load_start} -> {results['load_avg_end']}; wrote {path}"
    )
    return results
