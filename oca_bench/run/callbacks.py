"""The Lightning callbacks every training stage runs with: the epoch clock
(``train/epoch_time_s``), the loss guard (a non-finite or exploding loss fails the stage) and
the weight poisoning that tests of failure handling ask for (``debug.nan_stage``)."""

from __future__ import annotations

import math
import time

import torch

from oca_bench.run.stage_cache import StageFailed

try:
    import lightning as L

    _Callback = L.Callback
except ImportError:  # pragma: no cover
    _Callback = object


class EpochClock(_Callback):
    """Logs the wall time of every training epoch (``train/epoch_time_s``)."""

    def on_train_epoch_start(self, trainer, pl_module):
        self.t0 = time.perf_counter()

    def on_train_epoch_end(self, trainer, pl_module):
        pl_module.log("train/epoch_time_s", time.perf_counter() - self.t0)


class LossGuard(_Callback):
    """Fails the stage when the loss explodes (non-finite losses raise in the module)."""

    def __init__(self, max_loss: float):
        self.max_loss = float(max_loss)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        loss = outputs["loss"] if isinstance(outputs, dict) else outputs
        if loss is not None:
            v = float(loss.detach())
            if not math.isfinite(v) or abs(v) > self.max_loss:
                why = f"exploding loss {v:.3g} at step {trainer.global_step} (> {self.max_loss:g})"
                raise StageFailed("?", why)


class PoisonWeights(_Callback):
    """Test hook: fills the weights with NaN at a given step (a real non-finite loss)."""

    def __init__(self, step: int):
        self.step = int(step)

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if trainer.global_step == self.step:
            with torch.no_grad():
                for p in pl_module.parameters():
                    p.fill_(float("nan"))


def _callbacks(nan_at_step: int | None, max_loss: float) -> list:
    from lightning.pytorch.callbacks import LearningRateMonitor

    cbs = [EpochClock(), LossGuard(max_loss), LearningRateMonitor("epoch")]
    if nan_at_step is not None:
        cbs.append(PoisonWeights(nan_at_step))
    return cbs
