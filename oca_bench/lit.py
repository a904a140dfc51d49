"""The LightningModule: training, validation and test of one I2P model (baseline [+ OCA]).

``I2PLitModule(model={skeleton kwargs}, baseline="matr", baseline_kwargs={}, oca={T, tau, gamma,
omega, form, enabled, trace} | None, lr=1e-4, weight_decay=1e-6, lr_decay=0.95,
pnp_iterations=50000, ..., rng_seed=0)``; skeleton kwargs may also be given as plain keyword
arguments.

- optimiser: Adam(lr, weight_decay) (L2 via Adam, as 2D3D-MATR), StepLR x lr_decay every epoch.
- training_step: skeleton forward with GT, loss terms logged as ``train/<term>``; a NaN/inf term
  raises ``NonFiniteLossError`` (a RuntimeError naming the step and the term).
- validation_step / test_step: inference (coarse + fine matching) + PnP-RANSAC + per-pair
  metrics (``metrics.pair_metrics``); loss terms logged as ``val/<term>``; aggregated metrics
  (``metrics.aggregate``) logged as ``val/IR`` ... and ``test/IR`` ..., per scene
  ``test/<scene>/IR``.
- after ``trainer.test``: ``test_records`` (list of per-pair dicts: scene, pair_id, IR, FMR, RR,
  RRE, RTE, PIR, n_corr, rmse, registered, time_model_s, time_pnp_s), ``test_metrics`` (the
  aggregate) and ``test_examples`` (first ``num_examples`` pairs: "image" (H, W, 3) uint8,
  "corr_uv" (C, 2), "inliers" (C,) bool, "oca_trace" if the OCA layer traces, ids and poses).
- ``rng_seed`` decides every random draw (:mod:`oca_bench.determinism`), never process history:
  the initial weights (as after ``torch.manual_seed(rng_seed)``), each training step's draws
  (loss subsets, the baselines' dropout and noise: the step's generator and global RNG are
  seeded by (rng_seed, rank, epoch, batch index)), each evaluated pair's (by its pair id); the
  training datasets' augmentation is re-keyed by epoch (``set_epoch``) at each training epoch's
  start. ``rng_seed=None``: the initial weights and the root of those seeds come from torch's
  global RNG. (Not named ``seed``: the stage runs' MLflow params already hold the stage config's
  ``seed``, and Lightning logs these hyperparameters into the same run.)
- OCA has no parameters, so one state dict serves both: ``set_oca({...} | None)`` switches it
  (Zero-OCA = a checkpoint trained without OCA, evaluated with it), and
  ``load_from_checkpoint(path, oca=...)`` overrides the saved setting.
Only this module (of the model side) accepts OmegaConf containers; they become plain dicts.
"""

from __future__ import annotations

import math
import time

import lightning as L
import numpy as np
import torch

from . import determinism, geometry, metrics
from .models.skeleton import I2PSkeleton


class NonFiniteLossError(RuntimeError):
    """The loss became NaN or inf; the message names the step and the loss term."""


def _plain(x):
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(x, DictConfig | ListConfig):
            return OmegaConf.to_container(x, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    return x


OCA_KEYS = ("T", "tau", "gamma", "omega", "form", "trace")


def build_oca(oca: dict | None):
    """OCA settings dict -> oca_bench.oca.OCA or None (None / enabled=False / missing)."""
    oca = _plain(oca)
    if not oca or not oca.get("enabled", True):
        return None
    unknown = set(oca) - set(OCA_KEYS) - {"enabled"}
    if unknown:
        raise ValueError(f"OCA settings: unknown keys {sorted(unknown)} (allowed {OCA_KEYS})")
    from .oca import OCA

    return OCA(**{k: oca[k] for k in OCA_KEYS if k in oca})


class I2PLitModule(L.LightningModule):
    def __init__(
        self,
        model: dict | None = None,
        baseline: str = "matr",
        baseline_kwargs: dict | None = None,
        oca: dict | None = None,
        lr: float = 1e-4,
        weight_decay: float = 1e-6,
        lr_decay: float = 0.95,
        pnp_iterations: int = 50000,
        pnp_reprojection_px: float = 8.0,
        pnp_confidence: float = 0.99,
        pnp_method: str = "ransac",
        pnp_refine: bool = False,
        adapter_active: bool = True,
        num_examples: int = 4,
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
        if rng_seed is None:  # the caller's global RNG decides
            self.model = I2PSkeleton(adapter=baseline, adapter_kwargs=baseline_kwargs, **model)
            self._rng_root = int(torch.randint(0, 2**62, ()).item())
        else:
            with determinism.forked_rng(int(rng_seed)):
                self.model = I2PSkeleton(adapter=baseline, adapter_kwargs=baseline_kwargs, **model)
            self._rng_root = int(rng_seed)
        self.model.adapter.set_active(adapter_active)
        self.set_oca(oca)
        self.test_records: list[dict] = []
        self.test_metrics: dict = {}
        self.test_examples: list[dict] = []
        self.val_records: list[dict] = []
        self.val_metrics: dict = {}

    # ------------------------------------------------------------------ switches

    def set_oca(self, oca: dict | None) -> I2PLitModule:
        """Switch OCA on (settings dict) or off (None / enabled=False); weights untouched."""
        self.hparams["oca"] = _plain(oca)
        self.model.set_oca(build_oca(oca))
        return self

    @property
    def oca(self):
        return self.model.oca

    def configure_optimizers(self):
        kw = {"lr": self.hparams.lr, "weight_decay": self.hparams.weight_decay}
        try:  # the fused kernel: same update, ~5x less optimiser time on CPU
            opt = torch.optim.Adam(self.parameters(), fused=True, **kw)
        except (RuntimeError, TypeError, ValueError):
            opt = torch.optim.Adam(self.parameters(), **kw)
        sched = torch.optim.lr_scheduler.StepLR(opt, step_size=1, gamma=self.hparams.lr_decay)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "epoch"}}

    def forward(self, batch: dict, **kw) -> dict:
        return self.model(batch, **kw)

    # ------------------------------------------------------------------ steps

    def _check_finite(self, terms: dict, stage: str, batch: dict) -> None:
        for name, value in terms.items():
            if not bool(torch.isfinite(value.detach()).all()):
                raise NonFiniteLossError(
                    f"{stage}: non-finite loss at step {self.global_step} (epoch "
                    f"{self.current_epoch}, pair {batch.get('pair_id', '?')}): "
                    f"loss term {name!r} = {float(value.detach())}"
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
        rng, gen = self._seeded("eval", str(batch.get("pair_id", "")))
        t0 = time.perf_counter()
        with rng:
            out = self.model(batch, compute_gt=True, match=True, generator=gen)
            t1 = time.perf_counter()
            terms = self.model.loss(out, batch) if with_loss else None
        pts = out["corr_points"].detach().cpu().numpy()
        uv = out["corr_uv"].detach().cpu().numpy()
        K = batch["K"].detach().cpu().double().numpy()
        t2 = time.perf_counter()
        T_est = geometry.pnp_ransac(
            pts,
            uv,
            K,
            iterations=self.hparams.pnp_iterations,
            reprojection_px=self.hparams.pnp_reprojection_px,
            confidence=self.hparams.pnp_confidence,
            method=self.hparams.get("pnp_method", "ransac"),
            refine=bool(self.hparams.get("pnp_refine", False)),
            scores=out["corr_scores"].detach().cpu().numpy()
            if self.hparams.get("pnp_method") == "prosac"
            else None,
        )
        t3 = time.perf_counter()
        T_gt = batch["T_cam_cloud"].detach().cpu().double().numpy()
        depth = batch["depth_m"].detach().cpu().numpy()
        rec = metrics.pair_metrics(
            batch["points"].detach().cpu().numpy(),
            pts,
            uv,
            depth,
            K,
            T_gt,
            T_est,
            pred_node_img=out["coarse_img_idx"].cpu().numpy(),
            pred_node_pcd=out["coarse_pcd_idx"].cpu().numpy(),
            gt_node_img=out["gt_node_img"].cpu().numpy(),
            gt_node_pcd=out["gt_node_pcd"].cpu().numpy(),
        )
        rec.update(
            scene=str(batch.get("scene", "default")),
            pair_id=str(batch.get("pair_id", "")),
            n_coarse=int(len(out["coarse_img_idx"])),
            time_model_s=t1 - t0,
            time_pnp_s=t3 - t2,
            T_est=None if T_est is None else T_est.tolist(),
        )
        ctx = {"out": out, "T_est": T_est, "T_gt": T_gt, "uv": uv, "pts": pts, "K": K}
        return rec, ctx, terms

    # ------------------------------------------------------------------ reproducibility

    def _train_datasets(self) -> list:
        """The training datasets that re-key their augmentation by epoch (``set_epoch``),
        through ``Subset`` / ``ConcatDataset`` wrappers."""
        trainer = self._trainer
        loaders = getattr(trainer, "train_dataloader", None) if trainer is not None else None
        if loaders is None:
            return []
        if isinstance(loaders, dict):
            loaders = list(loaders.values())
        elif not isinstance(loaders, list | tuple):
            loaders = [loaders]
        found, todo = [], [getattr(dl, "dataset", None) for dl in loaders]
        while todo:
            ds = todo.pop()
            if ds is None:
                continue
            if callable(getattr(ds, "set_epoch", None)):
                found.append(ds)
            todo.extend(getattr(ds, "datasets", None) or [getattr(ds, "dataset", None)])
        return found

    def _set_data_epoch(self, epoch: int) -> None:
        for ds in self._train_datasets():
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

    def on_validation_epoch_start(self) -> None:
        self.val_records = []

    def validation_step(self, batch: dict, batch_idx: int):
        rec, _, terms = self._evaluate(batch, with_loss=True)
        self._check_finite(terms, "val", batch)
        self._log_terms(terms, "val", on_step=False)
        self.val_records.append(rec)

    def on_validation_epoch_end(self) -> None:
        if not self.val_records:
            return
        self.val_metrics = metrics.aggregate(self.val_records)
        for k in metrics.METRIC_KEYS:
            v = self.val_metrics[k]
            self.log(
                f"val/{k}",
                float(v) if not math.isnan(v) else float("nan"),
                prog_bar=k in ("IR", "RR"),
                batch_size=1,
            )

    def on_test_epoch_start(self) -> None:
        self.test_records, self.test_examples, self.test_metrics = [], [], {}

    def test_step(self, batch: dict, batch_idx: int):
        rec, ctx, _ = self._evaluate(batch, with_loss=False)
        self.test_records.append(rec)
        if len(self.test_examples) < self.hparams.num_examples:
            img = batch["image"][0].detach().cpu().float().numpy().transpose(1, 2, 0)
            if img.shape[2] == 1:
                img = np.repeat(img, 3, axis=2)
            example = {
                "scene": rec["scene"],
                "pair_id": rec["pair_id"],
                "image": (np.clip(img, 0.0, 1.0) * 255).round().astype(np.uint8),
                "corr_uv": ctx["uv"],
                "inliers": metrics.inlier_mask(
                    ctx["pts"], ctx["uv"], batch["depth_m"].cpu().numpy(), ctx["K"], ctx["T_gt"]
                ),
                "T_gt": ctx["T_gt"],
                "T_est": ctx["T_est"],
                "IR": rec["IR"],
                "RR": rec["RR"],
            }
            if "oca_trace" in ctx["out"]:
                example["oca_trace"] = ctx["out"]["oca_trace"]
            self.test_examples.append(example)

    def on_test_epoch_end(self) -> None:
        self.test_metrics = metrics.aggregate(self.test_records) if self.test_records else {}
        for k, v in self.test_metrics.items():
            if isinstance(v, int | float) and not isinstance(v, bool):
                self.log(f"test/{k}", float(v), batch_size=1)
