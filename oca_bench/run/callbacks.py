"""The Lightning callbacks every training stage runs with: the epoch clock
(``train/epoch_time_s``), the loss guard (a non-finite or exploding loss fails the stage), the
progress lines that stand in for the progress bar where it is off (:class:`ProgressLog`) and
the weight poisoning that tests of failure handling ask for (``debug.nan_stage``); and the
progress bar of a stage or an evaluation where the Trainer shows one (:func:`progress_bars`):
Lightning's own, but one that leaves no line behind when it ends (Lightning's test bar stays:
one "Testing DataLoader 0: 100%" / "Testing ━━━ 3/3" line per evaluation; Rich's training bar
its last frame, the epoch and losses, per stage; the stage's "trained in" line is its record)."""

from __future__ import annotations

import logging
import math
import time

import torch

from oca_bench.run.stage_cache import StageFailed

try:
    import lightning as L

    _Callback = L.Callback
except ImportError:  # pragma: no cover
    _Callback = object

log = logging.getLogger(__name__)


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


def duration(seconds: float) -> str:
    """``42 s``, ``5 min 08 s``, ``2 h 03 min`` (an ETA); ``?`` where unknown."""
    if not math.isfinite(seconds) or seconds < 0:
        return "?"
    s = round(seconds)
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


class ProgressLog(_Callback):
    """Where the Trainer shows no progress bar (stdout not a terminal, or
    ``trainer.enable_progress_bar=false``), one ``INFO`` line of the ``oca_bench`` logger every
    ``every_n_steps`` optimiser steps or ``every_s`` seconds, whichever comes first (None: not
    by that one), and one at each epoch's end::

        stage matr/pretrain: epoch 3/20, step 150/1000, loss 1.2345, 2.50 steps/s, ETA 5 min 40 s
        stage matr/pretrain: epoch 3/20 done, step 150/1000, loss 1.3012 (epoch mean), ...

    ``loss`` is the mean training loss since the previous line (at an epoch's end: over the
    epoch), ``steps/s`` the rate since the previous line (over the epoch), the ETA the stage's
    remaining steps at its mean rate so far. Only the first process (global rank 0) logs.
    Nothing here changes what is trained."""

    def __init__(
        self,
        stage: str,
        every_n_steps: int | None = None,
        every_s: float | None = None,
        clock=time.perf_counter,
    ):
        self.stage = stage
        self.every_n_steps = int(every_n_steps) if every_n_steps else None
        self.every_s = float(every_s) if every_s else None
        self.clock = clock
        self.active = False

    def on_train_start(self, trainer, pl_module):
        self.active = trainer.progress_bar_callback is None and trainer.is_global_zero
        if not self.active:
            return
        try:
            self.total = float(trainer.estimated_stepping_batches)
        except Exception:  # noqa: BLE001 - a loader of unknown length: no total, no ETA
            self.total = math.inf
        self.epochs = trainer.max_epochs if (trainer.max_epochs or -1) > 0 else None
        self.t_start = self.t_last = self.t_epoch = self.clock()
        self.step_start = self.step_last = self.step_epoch = trainer.global_step
        self.loss_sum, self.loss_n, self.epoch_sum, self.epoch_n = 0.0, 0, 0.0, 0

    def on_train_epoch_start(self, trainer, pl_module):
        if self.active:
            self.t_epoch, self.step_epoch = self.clock(), trainer.global_step
            self.epoch_sum, self.epoch_n = 0.0, 0

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if not self.active:
            return
        loss = outputs["loss"] if isinstance(outputs, dict) else outputs
        if loss is not None:
            v = float(loss.detach())
            self.loss_sum, self.loss_n = self.loss_sum + v, self.loss_n + 1
            self.epoch_sum, self.epoch_n = self.epoch_sum + v, self.epoch_n + 1
        now, step = self.clock(), trainer.global_step
        by_steps = self.every_n_steps is not None and step - self.step_last >= self.every_n_steps
        by_time = self.every_s is not None and now - self.t_last >= self.every_s
        if step > self.step_last and (by_steps or by_time):
            rate = (step - self.step_last) / max(now - self.t_last, 1e-9)
            mean = self.loss_sum / self.loss_n if self.loss_n else math.nan
            self._line(trainer, "", f"loss {mean:.4f}", rate, now)
            self.t_last, self.step_last = now, step
            self.loss_sum, self.loss_n = 0.0, 0

    def on_train_epoch_end(self, trainer, pl_module):
        if not self.active:
            return
        now, step = self.clock(), trainer.global_step
        rate = (step - self.step_epoch) / max(now - self.t_epoch, 1e-9)
        mean = self.epoch_sum / self.epoch_n if self.epoch_n else math.nan
        self._line(trainer, " done", f"loss {mean:.4f} (epoch mean)", rate, now)

    def _line(self, trainer, done: str, loss: str, rate: float, now: float) -> None:
        step = trainer.global_step
        epochs = f"/{self.epochs}" if self.epochs else ""
        total = f"/{int(self.total)}" if math.isfinite(self.total) else ""
        mean_rate = (step - self.step_start) / max(now - self.t_start, 1e-9)
        eta = (self.total - step) / mean_rate if mean_rate > 0 else math.inf
        log.info(
            "stage %s: epoch %d%s%s, step %d%s, %s, %.2f steps/s, ETA %s",
            self.stage,
            trainer.current_epoch + 1,
            epochs,
            done,
            step,
            total,
            loss,
            rate,
            duration(eta),
        )


def _callbacks(nan_at_step: int | None, max_loss: float, progress: ProgressLog | None = None):
    from lightning.pytorch.callbacks import LearningRateMonitor

    cbs = [EpochClock(), LossGuard(max_loss), LearningRateMonitor("epoch")]
    if progress is not None:
        cbs.append(progress)
    if nan_at_step is not None:
        cbs.append(PoisonWeights(nan_at_step))
    return cbs


def progress_bars(trainer_kwargs: dict) -> list:
    """``[bar]`` for a Trainer that shows a progress bar (``enable_progress_bar`` true in
    ``trainer_kwargs``, :func:`oca_bench.config.trainer.trainer_kwargs`): the bar Lightning
    would pick (Rich's where ``rich`` is installed, else tqdm's), made to clear itself when it
    stops, its test bar included; a disabled bar where stdout is not a terminal; ``[]`` where
    the bar is off (Lightning refuses a bar callback then)."""
    if not trainer_kwargs.get("enable_progress_bar"):
        return []
    import sys

    from lightning.pytorch.callbacks import RichProgressBar, TQDMProgressBar
    from lightning.pytorch.callbacks.progress.rich_progress import _RICH_AVAILABLE

    if not (hasattr(sys.stdout, "isatty") and sys.stdout.isatty()):
        # the bars write to stdout; not a terminal there (a log file, a pipe): tqdm would write
        # every frame into it; a disabled bar writes nothing (Rich draws nothing there either).
        # The same test as trainer.enable_progress_bar: null (config/trainer.py)
        return [TQDMProgressBar(refresh_rate=0)]

    if _RICH_AVAILABLE:

        class TransientRich(RichProgressBar):
            def _init_progress(self, trainer):
                super()._init_progress(trainer)
                if self.progress is not None:  # rich's Live: cleared, not left, when it stops
                    self.progress.live.transient = True

        return [TransientRich()]

    class TransientTQDM(TQDMProgressBar):
        def init_test_tqdm(self):
            bar = super().init_test_tqdm()
            bar.leave = False  # Lightning's: leave=True, one line per evaluation left behind
            return bar

    return [TransientTQDM()]
