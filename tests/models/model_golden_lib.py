"""The model golden (tests/fixtures/model_golden/golden.json): what the skeleton computes at
scale=cpu from a seeded random init on two seeded toy pairs, so that speed work cannot move
the numbers by accident.

Recipe (nothing stored but the outputs): ``I2PLitModule`` of the composed scale=cpu config
(``oca_bench.bench.model._module``: rng_seed=0, so the weights are deterministic), the toy
batches ``toy_batch_for_scale("cpu", seed)`` for seeds 0 and 1 (tests/toy_batch.py, the data
layer's collate), torch on 1 thread.

- eval, per pair, as ``lit._evaluate`` (seeded by the pair id; forward with GT + matching + loss
  + PnP + ``metrics.pair_metrics``): GT node pairs, coarse node pairs and scores, fine
  correspondences (corr_point_idx, corr_uv, corr_scores), the loss terms, feature checksums, the
  record's IR / FMR / n_corr / n_coarse;
- train, per pair, as ``lit.training_step`` (seeded by (rng_seed, rank 0, epoch 0, batch i)):
  forward with GT + loss + backward from the initial weights: the loss terms and the gradient
  norm of each top-level submodule and of all parameters.

``compute()`` returns that dict; ``scripts/make_model_golden.py`` writes it,
``tests/models/test_model_golden.py`` compares.
"""

from __future__ import annotations

import torch

SCALE = "cpu"
PAIR_SEEDS = (0, 1)
RNG_SEED = 0
PATH_PARTS = ("fixtures", "model_golden", "golden.json")
SUBMODULES = ("image_backbone", "point_backbone", "transformer", "pyramid", "adapter")
FEATURES = ("img_feats_f", "pcd_feats_f", "img_feats_c", "pcd_feats_c", "coarse_dist")


def build():
    """(module, batches): the seeded scale=cpu module and the two toy batches."""
    from toy_batch import toy_batch_for_scale

    from oca_bench.bench import scale_config
    from oca_bench.bench.model import _module

    module = _module(scale_config(SCALE))
    assert module.hparams.rng_seed == RNG_SEED
    return module, [toy_batch_for_scale(SCALE, s) for s in PAIR_SEEDS]


def _f(x) -> float:
    return float(x.detach().double()) if isinstance(x, torch.Tensor) else float(x)


def _ints(x: torch.Tensor) -> list:
    return x.detach().cpu().tolist()


def _checksum(x: torch.Tensor) -> list[float]:
    """[sum, sum of |x|, sum of x^2] in float64: a feature tensor's fingerprint."""
    d = x.detach().double()
    return [float(d.sum()), float(d.abs().sum()), float((d * d).sum())]


def compute() -> dict:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        module, batches = build()
        res = {
            "recipe": {"scale": SCALE, "pair_seeds": list(PAIR_SEEDS), "rng_seed": RNG_SEED},
            "weights": {
                name: _checksum(torch.cat([p.reshape(-1) for p in sub.parameters()]))
                for name in SUBMODULES
                if list((sub := getattr(module.model, name)).parameters())
            },
            "eval": [],
            "train": [],
        }
        module.eval()
        for b in batches:
            rec, ctx, terms = module._evaluate(b, with_loss=True)
            out = ctx["out"]
            res["eval"].append(
                {
                    "pair_id": b["pair_id"] if isinstance(b["pair_id"], str) else b["pair_id"][0],
                    "gt_node_img": _ints(out["gt_node_img"]),
                    "gt_node_pcd": _ints(out["gt_node_pcd"]),
                    "coarse_img_idx": _ints(out["coarse_img_idx"]),
                    "coarse_pcd_idx": _ints(out["coarse_pcd_idx"]),
                    "coarse_scores": _ints(out["coarse_scores"].double()),
                    "corr_point_idx": _ints(out["corr_point_idx"]),
                    "corr_uv": _ints(out["corr_uv"]),
                    "corr_scores": _ints(out["corr_scores"].double()),
                    "features": {k: _checksum(out[k]) for k in FEATURES},
                    "loss": {k: _f(v) for k, v in terms.items()},
                    "record": {k: _f(rec[k]) for k in ("IR", "FMR", "n_corr", "n_coarse")},
                }
            )
        module.train()
        for i, b in enumerate(batches):
            module.zero_grad(set_to_none=True)
            rng, gen = module._seeded("train", 0, 0, i)
            with rng:
                out = module.model(b, compute_gt=True, match=False, generator=gen)
                terms = module.model.loss(out, b)
            terms["loss"].backward()
            norms = {}
            for name in SUBMODULES:
                grads = [p.grad.reshape(-1) for p in getattr(module.model, name).parameters()]
                grads = [g for g in grads if g is not None]
                if grads:
                    norms[name] = float(torch.cat(grads).double().norm())
            every = [p.grad.reshape(-1) for p in module.parameters() if p.grad is not None]
            norms["all"] = float(torch.cat(every).double().norm())
            res["train"].append({"loss": {k: _f(v) for k, v in terms.items()}, "grad_norm": norms})
        return res
    finally:
        torch.set_num_threads(threads)
