"""Benchmark the PnP estimators of :func:`oca_bench.geometry.pnp_ransac`: time and success.

``python -m oca_bench.bench pnp [--trials 200] [--ratios 0.05,0.1,0.2,0.4] [--methods ...]
[--iterations 5000] [--threshold 4] [--noise 1.5] [--score-dprime 1.0] [--real PAIRS.npz]``

Synthetic correspondences at scale=cpu's sizes, with a known pose: a 120x160 image, fx = fy =
146 px (principal point at the centre), 96 correspondences, of which round(96 * ratio) inliers
(a pixel uniform in the image, its depth uniform in 0.5-3 m, the 3D point put into the cloud
frame by a random rigid T_cam_cloud, the pixel then perturbed by Gaussian noise of ``--noise``
px per axis) and outliers (a pixel uniform in the image paired with the 3D point of another
such draw, i.e. a point of the same scene at the wrong place). Each correspondence has a score
for PROSAC: N(dprime, 1) for inliers, N(0, 1) for outliers (``--score-dprime 0``: scores carry
no information). Success: RMSE of the estimated pose over the inlier 3D points < 0.1 m
(``metrics.rmse_m``, the RR threshold); a failed estimate (None) is a failure.

Method specs: ``name[+lm][@iterations]``, ``name`` one of ``geometry.PNP_METHODS``; ``+lm``
adds the Levenberg-Marquardt refinement on the inliers (``refine=True``); ``@N`` overrides
``--iterations``. Every trial runs every method on the same correspondences with the same seed
(the trial's index), in an order rotated trial by trial (interleaved, so machine load hits all
methods alike). Reported per inlier ratio and method: median wall time per call, success rate,
median RMSE of the successes, the median and mean time ratios to the first method (the
current default; the mean is what an evaluation's total time follows), and the successes
gained / lost against the first method on the same trials.

``--real PAIRS.npz``: the same on correspondences dumped from a trained model (``--dump OUT.npz
--dump-from OUTPUTS [--dump-role source|target] [--dump-experiment zero_shot]
[--dump-variant ref] [--dump-limit N]``: ``dump_from_outputs``, the test pairs of a finished
run's stage, e.g. ``make run``'s ``outputs``); keys
``pts_<i>``, ``uv_<i>``, ``scores_<i>``, ``K_<i>``, ``T_gt_<i>``, ``cloud_<i>`` for i < ``n``;
success is then the evaluation's RR (RMSE over the pair's whole cloud < 0.1 m).
Writes ``outputs/bench/pnp.json``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from statistics import median

import numpy as np

from oca_bench import geometry, metrics
from oca_bench.bench import machine_info, write_json

H, W, F = 120, 160, 146.0
K_CPU = np.array([[F, 0.0, (W - 1) / 2], [0.0, F, (H - 1) / 2], [0.0, 0.0, 1.0]])
DEFAULT_METHODS = (
    "ransac",
    "ransac+lm",
    "usac",
    "usac+lm",
    "usac_lo",
    "magsac",
    "prosac+lm",
    "usac+lm@2000",
    "usac+lm@1000",
)


def parse_method(spec: str, iterations: int) -> dict:
    """``name[+lm][@iterations]`` -> pnp_ransac keyword arguments."""
    name, _, iters = spec.partition("@")
    name, _, extra = name.partition("+")
    if name not in geometry.PNP_METHODS or extra not in ("", "lm"):
        raise SystemExit(
            f"unknown method spec {spec!r}: name[+lm][@iterations], name in {geometry.PNP_METHODS}"
        )
    return {"method": name, "refine": extra == "lm", "iterations": int(iters or iterations)}


def synthetic_pair(
    rng: np.random.Generator,
    ratio: float,
    n: int = 96,
    noise_px: float = 1.5,
    score_dprime: float = 1.0,
    K: np.ndarray = K_CPU,
) -> dict:
    """One synthetic set of 2D-3D correspondences with a known ``T_cam_cloud`` (module doc)."""
    q = rng.normal(size=4)
    T = geometry.make_T(geometry.quat_to_R(q), rng.uniform(-2.0, 2.0, 3))
    T_cloud_cam = geometry.invert_T(T)

    def draw(m):
        pix = rng.uniform([0.0, 0.0], [W - 1.0, H - 1.0], (m, 2))
        z = rng.uniform(0.5, 3.0, m)
        cam = np.stack(
            [(pix[:, 0] - K[0, 2]) * z / K[0, 0], (pix[:, 1] - K[1, 2]) * z / K[1, 1], z], axis=1
        )
        return pix, geometry.transform(T_cloud_cam, cam)

    n_in = int(round(n * ratio))
    uv_in, p_in = draw(n_in)
    uv_in = uv_in + rng.normal(0.0, noise_px, uv_in.shape)
    uv_out, _ = draw(n - n_in)
    _, p_out = draw(n - n_in)
    scores = np.concatenate([rng.normal(score_dprime, 1.0, n_in), rng.normal(0.0, 1.0, n - n_in)])
    perm = rng.permutation(n)
    return {
        "pts": np.concatenate([p_in, p_out])[perm],
        "uv": np.concatenate([uv_in, uv_out])[perm],
        "scores": scores[perm],
        "K": K,
        "T_gt": T,
        "cloud": p_in,  # success: RMSE over the inlier points
    }


def run_trials(
    pairs: list[dict],
    specs: list[str],
    iterations: int,
    threshold: float,
    confidence: float,
    seed: int = 0,
) -> dict:
    kwargs = {s: parse_method(s, iterations) for s in specs}
    times: dict[str, list[float]] = {s: [] for s in specs}
    rmses: dict[str, list[float]] = {s: [] for s in specs}
    for i, pair in enumerate(pairs):
        r = i % len(specs)
        for s in specs[r:] + specs[:r]:
            t0 = time.perf_counter()
            T = geometry.pnp_ransac(
                pair["pts"],
                pair["uv"],
                pair["K"],
                reprojection_px=threshold,
                confidence=confidence,
                seed=10007 * seed + i,
                scores=pair["scores"],
                **kwargs[s],
            )
            times[s].append(time.perf_counter() - t0)
            rmses[s].append(
                float("inf") if T is None else metrics.rmse_m(pair["cloud"], pair["T_gt"], T)
            )
    base, base_mean = median(times[specs[0]]), float(np.mean(times[specs[0]]))
    ok0 = np.array(rmses[specs[0]]) < metrics.RR_THRESHOLD_M
    out = {}
    for s in specs:
        ok = [e for e in rmses[s] if e < metrics.RR_THRESHOLD_M]
        oks = np.array(rmses[s]) < metrics.RR_THRESHOLD_M
        out[s] = {
            "median_ms": round(1e3 * median(times[s]), 3),
            "mean_ms": round(1e3 * float(np.mean(times[s])), 3),
            "time_ratio_vs_first": round(median(times[s]) / base, 3),
            "mean_time_ratio_vs_first": round(float(np.mean(times[s])) / base_mean, 3),
            "gained_vs_first": int((oks & ~ok0).sum()),
            "lost_vs_first": int((~oks & ok0).sum()),
            "success": round(len(ok) / len(pairs), 4),
            "n_success": len(ok),
            "median_rmse_success_m": round(median(ok), 4) if ok else None,
            "n": len(pairs),
        }
    return out


def load_real(path: str | Path) -> list[dict]:
    z = np.load(path)
    return [
        {k: z[f"{k}_{i}"] for k in ("pts", "uv", "scores", "K", "T_gt", "cloud")}
        for i in range(int(z["n"]))
    ]


def dump_pairs(path: str | Path, pairs: list[dict]) -> Path:
    """Write the pairs (dicts with pts, uv, scores, K, T_gt, cloud; numpy) for ``--real``
    (and the per-pair ``IR`` / ``RR`` of the evaluation when the dicts have them)."""
    arrays = {"n": np.array(len(pairs))}
    for i, p in enumerate(pairs):
        for k in ("pts", "uv", "scores", "K", "T_gt", "cloud"):
            arrays[f"{k}_{i}"] = np.asarray(p[k], dtype=np.float64)
    for k in ("IR", "RR"):
        if pairs and all(k in p for p in pairs):
            arrays[k] = np.array([float(p[k]) for p in pairs])
    np.savez_compressed(path, **arrays)
    return Path(path)


def load_trained(
    outputs: str | Path,
    experiment: str = "zero_shot",
    role: str = "source",
    baseline: str = "matr",
    variant: str = "ref",
    limit: int | None = None,
    store: str | Path | None = None,
    overrides: tuple[str, ...] = (),
):
    """A trained stage of a finished run and a test loader: ``(module, loader, stage_spec)``.

    Composes ``+experiment=<experiment> paths.outputs=<outputs>`` (plus ``overrides``), takes
    the first cell of ``baseline`` / ``variant`` whose chain's last stage is finished in that
    outputs folder's stage cache, builds its module as the evaluation does (``scale.eval`` of
    the config, OCA on for the variants that evaluate with it) and the test loader of ``role``
    ("source", or "target" for the cell's target; ``limit`` evenly spaced pairs). Reads the
    stages and data there (synthetic data missing there would be generated); MLflow goes to
    the throw-away ``store`` folder, never to the outputs folder's store.
    """
    import tempfile

    from oca_bench.config.compose import compose
    from oca_bench.run.experiment import Experiment
    from oca_bench.run.stage_cache import StageCache

    store = Path(store or tempfile.mkdtemp(prefix="oca_bench_pnp_")).resolve()
    cfg = compose(
        [
            f"+experiment={experiment}",
            f"paths.outputs={Path(outputs).resolve()}",
            f"tracking.uri=sqlite:///{store}/mlflow.db",
            f"tracking.artifact_root={store}/art",
            *overrides,
        ]
    )
    exp = Experiment(cfg)
    cache = StageCache(exp.cache_dir / "stages")
    for cell in exp.cells:
        if cell.baseline != baseline or cell.variant != variant:
            continue
        last = exp.plan.chain(cell)
        if cache.done(last.key):
            break
    else:
        raise SystemExit(f"no finished {baseline}/{variant} stage of {experiment} in {outputs}")
    # built with the evaluation's OCA setting (on for the variants evaluated with it), as the
    # evaluation does; OCA has no weights, so the stage's state dict fits either way
    eval_oca = exp.variants[cell.variant]["eval_oca"]
    module = exp.make_module(last.config, exp.plan.oca_settings() if eval_oca else None)
    module.load_state_dict(cache.load(last.key)["state_dict"])
    module.eval()
    r = cell.target if role == "target" else role
    return module, exp.data.loader(r, exp.data.split_protocol(r), "test", False, limit), last


def dump_from_outputs(
    outputs: str | Path,
    path: str | Path,
    experiment: str = "zero_shot",
    role: str = "source",
    baseline: str = "matr",
    variant: str = "ref",
    limit: int | None = None,
) -> Path:
    """Dump the test correspondences of a trained stage (``load_trained``) for ``--real``:
    ``lit._evaluate`` on every test pair; records pts / uv / corr_scores / K / T_gt and the
    pair's whole cloud (so ``--real``'s success is the evaluation's RR), plus the evaluation's
    own IR and RR per pair (``IR``, ``RR`` arrays)."""
    import torch

    path = Path(path).resolve()
    module, loader, last = load_trained(
        outputs, experiment, role, baseline, variant, limit, store=str(path) + ".mlflow"
    )
    pairs = []
    with torch.no_grad():
        for batch in loader:
            rec, ctx, _ = module._evaluate(batch, with_loss=False)
            pairs.append(
                {
                    "pts": ctx["pts"],
                    "uv": ctx["uv"],
                    "K": ctx["K"],
                    "T_gt": ctx["T_gt"],
                    "scores": ctx["out"]["corr_scores"].cpu().numpy(),
                    "cloud": batch["points"].cpu().numpy(),
                    "IR": rec["IR"],
                    "RR": rec["RR"],
                }
            )
    dump_pairs(path, pairs)
    rr = float(np.mean([p["RR"] for p in pairs])) if pairs else float("nan")
    print(
        f"dumped {len(pairs)} {role} test pairs of stage {last.key} ({last.name}), "
        f"evaluation RR {rr:.3f}, to {path}"
    )
    return path


def _print_table(title: str, rows: dict) -> None:
    print(title)
    print(
        f"  {'method':<16} {'median ms':>9} {'x first':>7} {'mean ms':>8} {'x first':>7} "
        f"{'success':>7} {'+/-':>7} {'rmse m':>7}"
    )
    for s, r in rows.items():
        rm = r["median_rmse_success_m"]
        pm = f"+{r['gained_vs_first']}/-{r['lost_vs_first']}"
        print(
            f"  {s:<16} {r['median_ms']:>9.2f} {r['time_ratio_vs_first']:>7.3f} "
            f"{r['mean_ms']:>8.2f} {r['mean_time_ratio_vs_first']:>7.3f} {r['success']:>7.3f} "
            f"{pm:>7} {'-' if rm is None else f'{rm:.4f}':>7}"
        )


def main(argv: list[str]) -> dict:
    ap = argparse.ArgumentParser(prog="python -m oca_bench.bench pnp")
    ap.add_argument("--trials", type=int, default=200, help="synthetic trials per inlier ratio")
    ap.add_argument("--ratios", default="0.05,0.1,0.2,0.4")
    ap.add_argument(
        "--methods",
        default=",".join(DEFAULT_METHODS),
        help="comma-separated name[+lm][@iterations]; the first is the baseline",
    )
    ap.add_argument("--iterations", type=int, default=5000, help="scale=cpu's pnp_iterations")
    ap.add_argument("--threshold", type=float, default=4.0, help="scale=cpu's pnp_reprojection_px")
    ap.add_argument("--confidence", type=float, default=0.99)
    ap.add_argument("--noise", type=float, default=1.5, help="inlier pixel noise (px, per axis)")
    ap.add_argument(
        "--score-dprime",
        type=float,
        default=0.35,
        help="inlier vs outlier score separation for PROSAC (0: uninformative; "
        "0.35: AUC 0.6, as corr_scores of a trained cpu-scale Matr)",
    )
    ap.add_argument("--n", type=int, default=96, help="correspondences per pair")
    ap.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seeds the synthetic pairs; PnP of trial i gets seed 10007 * seed + i",
    )
    ap.add_argument("--real", default=None, help="an .npz of dumped pairs (see dump_pairs)")
    ap.add_argument("--name", default="pnp", help="the JSON's name under outputs/bench/")
    ap.add_argument(
        "--dump",
        default=None,
        metavar="OUT.npz",
        help="only dump test correspondences of a trained stage (dump_from_outputs)",
    )
    ap.add_argument(
        "--dump-from",
        default=None,
        metavar="OUTPUTS",
        help="the paths.outputs folder of a finished run",
    )
    ap.add_argument("--dump-experiment", default="zero_shot")
    ap.add_argument("--dump-role", default="source", choices=("source", "target"))
    ap.add_argument("--dump-baseline", default="matr")
    ap.add_argument("--dump-variant", default="ref")
    ap.add_argument("--dump-limit", type=int, default=0, help="test pairs (0: all)")
    args = ap.parse_args(argv)
    if args.dump:
        if not args.dump_from:
            raise SystemExit("--dump needs --dump-from OUTPUTS")
        dump_from_outputs(
            args.dump_from,
            args.dump,
            args.dump_experiment,
            args.dump_role,
            args.dump_baseline,
            args.dump_variant,
            args.dump_limit or None,
        )
        return {"dump": args.dump}
    specs = [s for s in args.methods.split(",") if s]
    for s in specs:
        parse_method(s, args.iterations)
    results: dict = {
        "machine": machine_info(),
        "load_avg_start": os.getloadavg(),
        "settings": {k: v for k, v in vars(args).items()},
        "K": K_CPU.tolist(),
        "synthetic": {},
    }
    if args.real:
        pairs = load_real(args.real)
        res = run_trials(pairs, specs, args.iterations, args.threshold, args.confidence, args.seed)
        results["real"] = {"path": str(args.real), "pairs": len(pairs), "methods": res}
        _print_table(f"real pairs ({len(pairs)} from {args.real}): success = RR", res)
    ratios = [float(r) for r in args.ratios.split(",") if r]
    for ratio in ratios:
        rng = np.random.default_rng([args.seed, int(round(ratio * 1e4))])
        pairs = [
            synthetic_pair(rng, ratio, args.n, args.noise, args.score_dprime)
            for _ in range(args.trials)
        ]
        res = run_trials(pairs, specs, args.iterations, args.threshold, args.confidence, args.seed)
        results["synthetic"][str(ratio)] = res
        _print_table(
            f"inlier ratio {ratio} ({int(round(args.n * ratio))} of {args.n}), "
            f"{args.trials} trials",
            res,
        )
    results["load_avg_end"] = os.getloadavg()
    path = write_json(args.name, results)
    print(f"load average {results['load_avg_start']} -> {results['load_avg_end']}; wrote {path}")
    return results
