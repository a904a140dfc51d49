"""The LightningModule: training and test of one I2P model (baseline [+ OCA]).

``I2PLitModule(model={skeleton kwargs}, baseline="matr", baseline_kwargs={}, oca={T, tau, gamma,
omega, form, enabled, trace} | None, *, lr, weight_decay, lr_decay, pnp_iterations,
pnp_reprojection_px, pnp_method, pnp_refine, num_examples, pnp_confidence=0.99,
adapter_active=True, rng_seed=0)``; skeleton kwargs may also be given as plain keyword
arguments. The keyword-only settings without a default come from the config (``scale.train``:
lr, weight_decay, lr_decay; ``scale.eval``: pnp_*; ``tracking.overlay_pairs``: num_examples) and
have to be passed; ``pnp_confidence`` defaults to OpenCV's ``solvePnPRansac`` confidence (no
config key sets it).

- optimiser: Adam(lr, weight_decay) (L2 via Adam, as 2D3D-MATR), StepLR x lr_decay every epoch.
- training_step: skeleton forward with GT, loss terms logged as ``train/<term>``; a NaN/inf term
  raises ``NonFiniteLossError`` (a RuntimeError naming the step and the term).
- test_step: inference (coarse + fine matching) + PnP-RANSAC + per-pair metrics
  (``lit_eval.register_pair``); aggregated metrics (``metrics.aggregate``) logged as
  ``test/IR`` ..., per scene ``test/<scene>/IR``. No validation: stages have no validation
  loader.
- after ``trainer.test``: ``test_records`` (list of per-pair dicts: scene, pair_id, IR, FMR, RR,
  RRE, RTE, PIR, n_corr, rmse, registered, time_model_s, time_pnp_s), ``test_metrics`` (the
  aggregate) and ``test_examples`` (first ``num_examples`` pairs, ``lit_eval.overlay_example``:
  "image" (H, W, 3) uint8, "corr_uv" (C, 2), "inliers" (C,) bool, ids and poses, and
  "oca_trace" (the skeleton's ``out["oca_trace"]``) when the OCA layer traces).
- ``test_heads`` (name -> OCA layer or None; set after construction, default None): each test
  pair is encoded once (``skeleton.encode``) and run through one head per entry
  (``skeleton.head(..., oca=layer)``), each from the RNG state the encoding left, so each head's
  records equal those of a module built with that OCA layer; they land in
  ``head_results[name]`` = {"records", "metrics", "examples"} and ``time_model_s`` counts the
  encoding plus that head. Used to evaluate X+Ref and X+Zero-OCA (same weights) in one pass.
- ``rng_seed`` decides every random draw (:mod:`oca_bench.util.determinism`), never process history:
  the initial weights (as after ``torch.manual_seed(rng_seed)``), each training step's draws
  (loss subsets, the baselines' dropout and noise: the step's generator and global RNG are
  seeded by (rng_seed, rank, epoch, batch index)), each evaluated pair's (by its pair id); the
  training datasets' augmentation is re-keyed by epoch (``set_epoch``) at each training epoch's
  start. ``rng_seed=None``: the initial weights and the root of those seeds come from torch's
  global RNG. (Not named ``seed``: the stage runs' MLflow params already hold the stage config's
  ``seed``, and Lightning logs these hyperparameters into the same run.)
- OCA: the layer is built once from ``oca`` (``oca_bench.oca.layer.build_oca``) and given to the
  skeleton. It has no parameters, so one state dict serves both: to evaluate with other OCA
  settings (Zero-OCA = a checkpoint trained without OCA, evaluated with it) build a module with
  those settings and ``load_state_dict``; ``load_from_checkpoint(path, oca=...)`` overrides the
  saved setting.
Only this module (of the model side) accepts OmegaConf containers; they become plain dicts.
"""

from __future__ import annotations

import time

import lightning as L
import torch

from oca_bench import metrics
from oca_bench.models.lit_eval import (
    NonFiniteLossError,
    epoch_keyed_datasets,
    overlay_example,
    raise_if_non_finite,
    register_pair,
)
from oca_bench.models.skeleton import I2PSkeleton
from oca_bench.oca.layer import build_oca
from oca_bench.util import determinism

__all__ = ["I2PLitModule", "NonFiniteLossError", "stage_adam"]


def _plain(x):
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(x, DictConfig | ListConfig):
            return OmegaConf.to_container(x, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    return x


def stage_adam(params, lr: float, weight_decay: float) -> torch.optim.Adam:
    """The stages' optimiser: Adam with the fused kernel (the same update, ~5x less optimiser
    time on CPU), the plain one where this device or build has no fused kernel."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, weight_decay=weight_decay, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr, weight_decay=weight_decay)


class I2PLitModule(L.LightningModule):
    def __init__(
        self,
        model: dict | None = None,
        baseline: str = "matr",
        baseline_kwargs: dict | None = None,
        oca: dict | None = None,
        *,
        lr: float,
        weight_decay: float,
        lr_decay: float,
        pnp_iterations: int,
        pnp_reprojection_px: float,
        pnp_method: str,
        pnp_refine: bool,
        num_examples: int,
        pnp_confidence: float = 0.99,  # OpenCV solvePnPRansac's default; no config key
        adapter_active: bool = True,
        rng_seed: int | None = 0,
        **model_kwargs,
    ):
        super().__init__()
        model = dict(_plain(model) or {})
        clash = set(model) & set(model_kwargs)
        if clash:
            raise ValueError(f"I2PLitModule: {sorted(clash)} given in model= and as kwargs")
        model.update({k: _plain(v) for k, v in model_kwargs.items()})
        baseline_kwargs = dict(_plain(baseline_kwargs) or {})
        oca = _plain(oca)
        self.save_hyperparameters(
            {
                "model": model,
                "baseline": baseline,
                "baseline_kwargs": baseline_kwargs,
                "oca": oca,
                "lr": lr,
                "weight_decay": weight_decay,
                "lr_decay": lr_decay,
                "pnp_iterations": pnp_iterations,
                "pnp_reprojection_px": pnp_reprojection_px,
                "pnp_confidence": pnp_confidence,
                "pnp_method": pnp_method,
                "pnp_refine": pnp_refine,
                "adapter_active": adapter_active,
                "num_examples": num_examples,
                "rng_seed": rng_seed,
            }
        )
        skeleton = {"adapter": baseline, "adapter_kwargs": baseline_kwargs, "oca": build_oca(oca)}
        if rng_seed is None:  # the caller's global RNG decides
            self.model = I2PSkeleton(**skeleton, **model)
            self._rng_root = int(torch.randint(0, 2**62, ()).item())
        else:
            with determinism.forked_rng(int(rng_seed)):
                self.model = I2PSkeleton(**skeleton, **model)
            self._rng_root = int(rng_seed)
        self.model.adapter.set_active(adapter_active)
        self.test_records: list[dict] = []
        self.test_metrics: dict = {}
        self.test_examples: list[dict] = []
        self.test_heads: dict[str, torch.nn.Module | None] | None = None
        self.head_results: dict[str, dict] = {}

    @property
    def oca(self):
        """The skeleton's OCA layer (``oca_bench.oca.layer.OCA``) or None."""
        return self.model.oca

    def configure_optimizers(self):
        opt = stage_adam(self.parameters(), self.hparams.lr, self.hparams.weight_decay)
        sched = torch.optim.lr_scheduler.StepLR(opt, step_size=1, gamma=self.hparams.lr_decay)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "epoch"}}

    def forward(self, batch: dict, **kw) -> dict:
        return self.model(batch, **kw)

    # ------------------------------------------------------------------ steps

    def _check_finite(self, terms: dict, stage: str, batch: dict) -> None:
        raise_if_non_finite(
            terms, stage, self.global_step, self.current_epoch, batch.get("pair_id", "?")
        )

    def _log_terms(self, terms: dict, prefix: str, on_step: bool) -> None:
        for name, value in terms.items():
            self.log(
                f"{prefix}/{name}",
                value.detach(),
                batch_size=1,
                on_step=on_step,
                on_epoch=True,
                prog_bar=(name == "loss"),
            )

    def _seeded(self, *key):
        """(context with the global RNG seeded by ``key``, a generator seeded by ``key``)."""
        s = determinism.derive_seed(self._rng_root, *key)
        gen = determinism.generator(determinism.derive_seed(s, "generator"))
        return determinism.forked_rng(s, self.device), gen

    def training_step(self, batch: dict, batch_idx: int):
        rng, gen = self._seeded("train", self.global_rank, self.current_epoch, batch_idx)
        with rng:
            out = self.model(batch, compute_gt=True, match=False, generator=gen)
            terms = self.model.loss(out, batch)
        self._check_finite(terms, "train", batch)
        self._log_terms(terms, "train", on_step=True)
        return terms["loss"]

    def _evaluate(self, batch: dict, with_loss: bool) -> tuple[dict, dict, dict | None]:
        """One pair, seeded by its id: (record, context, loss terms or None); record and
        context as ``lit_eval.register_pair``."""
        rng, gen = self._seeded("eval", str(batch.get("pair_id", "")))
        t0 = time.perf_counter()
        with rng:
            out = self.model(batch, compute_gt=True, match=True, generator=gen)
            t1 = time.perf_counter()
            terms = self.model.loss(out, batch) if with_loss else None
        rec, ctx = register_pair(out, batch, self._pnp_settings(), time_model_s=t1 - t0)
        return rec, ctx, terms

    def _pnp_settings(self) -> dict:
        hp = self.hparams
        return {
            "iterations": hp.pnp_iterations,
            "reprojection_px": hp.pnp_reprojection_px,
            "confidence": hp.pnp_confidence,
            "method": hp.pnp_method,
            "refine": hp.pnp_refine,
        }

    def _evaluate_heads(self, batch: dict) -> dict[str, tuple[dict, dict]]:
        """One pair, seeded by its id, encoded once: name -> (record, context) per entry of
        ``test_heads``, each head started from the RNG state the encoding left."""
        rng, gen = self._seeded("eval", str(batch.get("pair_id", "")))
        res = {}
        with rng:
            t0 = time.perf_counter()
            enc = self.model.encode(batch, compute_gt=True, generator=gen)
            t_enc = time.perf_counter() - t0
            state = determinism.rng_state(gen, self.device)
            for name, oca in self.test_heads.items():
                determinism.set_rng_state(state, gen, self.device)
                t1 = time.perf_counter()
                out = self.model.head(dict(enc), match=True, oca=oca)
                t_model = t_enc + time.perf_counter() - t1
                res[name] = register_pair(out, batch, self._pnp_settings(), t_model)
        return res

    # ------------------------------------------------------------------ reproducibility

    def _set_data_epoch(self, epoch: int) -> None:
        for ds in epoch_keyed_datasets(self._trainer):
            ds.set_epoch(epoch)

    def on_fit_start(self) -> None:
        # what still decides the numbers besides the seed (threads, versions, device)
        if self.logger is not None and self.global_rank == 0:
            self.logger.log_hyperparams({"env": determinism.environment()})

    def on_train_epoch_start(self) -> None:
        self._set_data_epoch(self.current_epoch)

    def on_train_end(self) -> None:
        # a dataset shared by several stages starts every stage at epoch 0: loader workers
        # copy it before on_train_epoch_start of a fit's first epoch runs
        self._set_data_epoch(0)

    def on_test_epoch_start(self) -> None:
        self.test_records, self.test_examples, self.test_metrics = [], [], {}
        self.head_results = {
            name: {"records": [], "examples": [], "metrics": {}} for name in self.test_heads or {}
        }

    def test_step(self, batch: dict, batch_idx: int):
        if self.test_heads:
            for name, (rec, ctx) in self._evaluate_heads(batch).items():
                r = self.head_results[name]
                r["records"].append(rec)
                if len(r["examples"]) < self.hparams.num_examples:
                    r["examples"].append(overlay_example(batch, rec, ctx))
            return
        rec, ctx, _ = self._evaluate(batch, with_loss=False)
        self.test_records.append(rec)
        if len(self.test_examples) < self.hparams.num_examples:
            self.test_examples.append(overlay_example(batch, rec, ctx))

    def on_test_epoch_end(self) -> None:
        for r in self.head_results.values():
            r["metrics"] = metrics.aggregate(r["records"]) if r["records"] else {}
        self.test_metrics = metrics.aggregate(self.test_records) if self.test_records else {}
        for k, v in self.test_metrics.items():
            if isinstance(v, int | float) and not isinstance(v, bool):
                self.log(f"test/{k}", float(v), batch_size=1)
