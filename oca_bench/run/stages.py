"""Training stages: content-addressed specs, an atomic checkpoint cache, file locks, training.

A variant is a chain of stages (docs/design.md "Flow of one experiment"); each :class:`StageSpec`
is keyed by a hash of its own config and its parent's key, so shared prefixes (the tau = 0
pretraining of X, X+Ref, X+OCA and every ablation job) are trained once and reused across
cells, sweeps and invocations. :class:`StageRunner.ensure` trains a stage unless its checkpoint
exists; a per-stage file lock makes parallel jobs that need the same stage wait for the one
that trains it. Checkpoints are written to a temp file and renamed, so a killed stage leaves no
checkpoint and is retrained on the next run; its dangling MLflow run is marked KILLED (only
RUNNING train runs of the same stage; a FINISHED run is never changed). Each checkpoint's
SHA-256 sits in its ``meta.json``; a checkpoint that does not match it or does not load as plain
tensors (``weights_only=True``) is moved aside to ``quarantine/`` and its stage retrained.

Each train run also carries MLflow's own fields (the ``tracking`` settings, conf/tracking, never
part of a stage key): its training data as a dataset input (context ``training``), MLflow's
system metrics (``system/*``) sampled during the fit, and its checkpoint: tags
``oca_bench.checkpoint`` (the cached ``model.pt``'s absolute path) and
``oca_bench.checkpoint_sha256``, the artifact ``checkpoint/meta.json`` (the cache's meta, the
module's constructor arguments, how to load it) and, with ``tracking.log_checkpoints``, the
checkpoint itself (``checkpoint/model.pt``). :func:`load_stage_module` rebuilds a trained
stage's ``I2PLitModule`` from a stage key, a train run id or a checkpoint path.

Library code: everything arrives as explicit arguments and plain dicts.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from oca_bench.data.names import dataset_name
from oca_bench.models.lit_eval import NonFiniteLossError
from oca_bench.run.chain import StageSpec
from oca_bench.run.stage_cache import (
    CHECKPOINT_SHA_TAG,
    CHECKPOINT_TAG,
    THREADS_TAG,
    WEIGHTS_SHA_TAG,
    CheckpointError,
    StageCache,
    StageFailed,
    checkpoint_card,
)
from oca_bench.tracking.fields import TRAINING, dataset_input, log_datasets, system_metrics
from oca_bench.tracking.names import train_run_name
from oca_bench.tracking.tracker import TAG, Tracker
from oca_bench.util.determinism import environment, seed_all, state_dict_sha256
from oca_bench.util.errors import UsageError

if TYPE_CHECKING:  # Lightning's callbacks: imported where a stage trains
    from oca_bench.run.callbacks import ProgressLog

log = logging.getLogger(__name__)

ADAPTER_PREFIX = "model.adapter."  # the baseline's own parameters in the Lightning state dict
TRACKING_KEYS = (
    "system_metrics",
    "system_metrics_interval_s",
    "log_checkpoints",
    "progress_every_n_steps",
    "progress_every_s",
)
TRACKING_URI_ENV = "MLFLOW_TRACKING_URI"  # conf/tracking/mlflow.yaml's uri reads it


@contextlib.contextmanager
def env_kept(name: str) -> Iterator[None]:
    """The environment variable ``name`` as it was before the body, after it. Lightning's
    ``MLFlowLogger`` calls ``mlflow.set_tracking_uri``, which exports ``MLFLOW_TRACKING_URI``
    into this process's environment: left there, every config composed later in the process
    (the next job of a basic-launcher sweep, a test) would take the first stage's store."""
    before = os.environ.get(name)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = before


def load_parent_weights(module: torch.nn.Module, state: dict, stage: str) -> list[str]:
    """Load a parent stage's ``state`` into ``module``; returns the keys left at initialisation.

    A stage may start from a parent of another baseline (a two-stage baseline's stage 2 starts
    from the plain Matr stage): then only the baseline's own parameters (``model.adapter.*``)
    may be missing, and nothing may be left over. Anything else is a :class:`StageFailed`."""
    missing, unexpected = module.load_state_dict(state, strict=False)
    foreign = [k for k in missing if not k.startswith(ADAPTER_PREFIX)]
    if foreign or unexpected:
        raise StageFailed(
            stage,
            f"parent checkpoint does not fit: missing {foreign[:3]}, unexpected {unexpected[:3]}",
        )
    return list(missing)


def flatten(d: dict) -> dict[str, Any]:
    """Nested dicts -> ``{"a.b.c": value}`` (:func:`pandas.json_normalize`): lists and None are
    values, an empty dict gives no key, every key is a string."""
    import pandas as pd

    return {str(k): v for k, v in pd.json_normalize(d, sep=".").to_dict("records")[0].items()}


def extra_loggers(entries: dict | None, stage: str, run_id: str) -> dict[str, Any]:
    """The Lightning loggers of the ``logger`` node ``entries`` (name -> ``{_target_, ...its
    arguments}``) for one train run, by name: each gets ``name`` = the stage (``/`` as ``-``)
    and ``version`` = the MLflow run id where its class takes them and the entry leaves them
    out, so that a CSV / TensorBoard log sits in ``<save_dir>/<stage>/<run id>/``."""
    import importlib
    import inspect

    out: dict[str, Any] = {}
    for name, entry in (entries or {}).items():
        kwargs = dict(entry)
        module, _, attr = str(kwargs.pop("_target_")).rpartition(".")
        cls = getattr(importlib.import_module(module), attr)
        takes = inspect.signature(cls.__init__).parameters
        defaults = {"name": stage.replace("/", "-"), "version": run_id}
        kwargs.update({k: v for k, v in defaults.items() if k in takes and k not in kwargs})
        out[str(name)] = cls(**kwargs)
    return out


@dataclass
class StageRunner:
    """Trains stages on demand.

    Args:
        cache: the checkpoint cache.
        tracker: MLflow tracker; each trained stage gets a child run of ``parent_run_id``.
        make_module: stage config -> a fresh LightningModule (``I2PLitModule``).
        make_loaders: stage config -> (train DataLoader, val DataLoader | None).
        trainer_kwargs: extra ``lightning.Trainer`` arguments (accelerator, devices, ...).
        nan_stages: stage names whose weights get poisoned (tests of failure handling).
        max_loss: a training loss above this fails the stage as exploding.
        tracking: the ``conf/tracking`` node (``system_metrics``, ``system_metrics_interval_s``,
            ``log_checkpoints``, ``progress_every_n_steps``, ``progress_every_s``; none of them
            enters a stage key); None: no system metrics, no checkpoint copy, progress lines at
            epoch ends only.
        data: the :class:`oca_bench.run.data_roles.DataRoles` the stages read (their roots for the
            dataset inputs); None: the inputs name no root.
        loggers: the ``logger`` node (conf/logger/: name -> ``{_target_: a Lightning logger
            class, its arguments}``): loggers each train run gets beside its MLflow logger
            (:func:`extra_loggers`); they change no key and no number.
        reuse_across_code: ``cache.code_identity=false``: a stage whose key (it holds the
            code's digest) has no checkpoint reuses the newest checkpoint of the same stage
            trained by other code (:attr:`StageSpec.base_key`), listed in
            :attr:`across_code`, instead of retraining.

    After :meth:`ensure`: :attr:`trained`, :attr:`reused` (keys), :attr:`quarantined`,
    :attr:`across_code` (``{stage, key, used}``), :attr:`missing` (stages whose checkpoint
    was gone although a run had trained them); :meth:`resolve` maps a stage key to the key
    whose checkpoint stands for it, :meth:`weights_sha256` gives that checkpoint's weights.
    A trained stage's ``meta.json`` holds ``data_time_s`` (its data part: loaders, neighbour
    calibration, and pairs where the experiment's check before training has not built them) and
    ``train_time_s`` (Lightning's fit only); its train run has them as ``train/data_time_s`` and
    ``train/stage_time_s``.
    """

    cache: StageCache
    tracker: Tracker
    parent_run_id: str | None
    make_module: Callable[[dict], Any]
    make_loaders: Callable[[dict], tuple]
    trainer_kwargs: dict = field(default_factory=dict)
    nan_stages: tuple[str, ...] = ()
    max_loss: float = 1e6
    tracking: dict | None = None
    data: Any = None
    loggers: dict = field(default_factory=dict)
    trained: list[str] = field(default_factory=list)
    reused: list[str] = field(default_factory=list)
    quarantined: list[str] = field(default_factory=list)
    reuse_across_code: bool = False
    across_code: list[dict] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    _verified: set[str] = field(default_factory=set, repr=False)
    _resolved: dict[str, str] = field(default_factory=dict, repr=False)

    def resolve(self, key: str) -> str:
        """The key whose checkpoint stands for stage ``key`` (itself, unless reused across
        code)."""
        return self._resolved.get(key, key)

    def weights_sha256(self, key: str) -> str:
        """SHA-256 of the weights that stand for stage ``key`` (after :meth:`ensure`)."""
        return self.cache.weights_sha256(self.resolve(key))

    def ensure(self, spec: StageSpec) -> Path:
        """Checkpoint path of ``spec``, training it (and its parents) first when needed."""
        if spec.parent is not None:
            self.ensure(spec.parent)
        key = spec.key
        if self._usable(key, repair=False):
            self._reuse(spec)
            return self.cache.ckpt(key)
        if key in self._resolved:  # reused across code already, by an earlier cell
            return self.cache.ckpt(self._resolved[key])
        if self.reuse_across_code:
            other = self._across_code(spec)
            if other is not None:
                return self.cache.ckpt(other)
        with self.cache.lock(key):
            if self._usable(key, repair=True):  # trained meanwhile by a parallel job
                self._reuse(spec)
                return self.cache.ckpt(key)
            self._warn_missing(spec)
            # no checkpoint, so any earlier run of this stage still RUNNING died before saving it
            killed = self.tracker.kill_stale({TAG + "kind": "train", TAG + "stage_key": key})
            if killed:
                log.warning(
                    "stage %s: %d interrupted run(s) marked KILLED; retraining", spec.name, killed
                )
            self._train(spec)
            self.trained.append(key)
            self._verified.add(key)
            return self.cache.ckpt(key)

    def setting(self, key: str):
        """``tracking.<key>`` (:data:`TRACKING_KEYS`); None without tracking settings."""
        if self.tracking is None:
            return None
        if key not in self.tracking:
            raise UsageError(f"tracking.{key}: missing (conf/tracking/mlflow.yaml sets it)")
        return self.tracking[key]

    def progress(self, spec: StageSpec) -> ProgressLog:
        """The stage's progress lines where its progress bar is off (:class:`ProgressLog`):
        every ``tracking.progress_every_n_steps`` steps / ``tracking.progress_every_s`` s;
        without tracking settings at each epoch's end only."""
        from oca_bench.run.callbacks import ProgressLog

        return ProgressLog(
            train_run_name(spec).removeprefix("train "),
            self.setting("progress_every_n_steps"),
            self.setting("progress_every_s"),
        )

    def training_input(self, cfg: dict, num_pairs: int | None):
        """The stage's training data as an MLflow dataset input (context ``training``): name
        ``<dataset>/train`` (the dataset the role reads, :func:`oca_bench.data.names.
        dataset_name`, whatever its format), digest and source from its data identity
        (``cfg["data"]``) and root."""
        role, ident = cfg["train"]["role"], cfg["data"]
        name = dataset_name(ident["data"])
        roles, root, extra = self.data, None, None
        if roles is not None:
            root = roles.config(role)["root"]
            if "fingerprint" in ident:
                fp = roles.fingerprint(role)
                extra = {"files": fp.get("files"), "bytes": fp.get("bytes")}
        return dataset_input(
            name, "train", ident, TRAINING, root=root, role=role, num_pairs=num_pairs, extra=extra
        )

    def log_checkpoint(self, run_id: str, spec: StageSpec, module) -> None:
        """Make the stage's cached checkpoint reachable from its train run: tags
        :data:`CHECKPOINT_TAG` / :data:`CHECKPOINT_SHA_TAG`, ``checkpoint/meta.json`` and, with
        ``tracking.log_checkpoints``, ``checkpoint/model.pt`` (a copy; a failure is a
        warning)."""
        key = spec.key
        path = self.cache.ckpt(key).resolve()
        meta = self.cache.meta(key)
        c = self.tracker.client
        c.set_tag(run_id, CHECKPOINT_TAG, str(path))
        c.set_tag(run_id, CHECKPOINT_SHA_TAG, meta["sha256"])
        c.set_tag(run_id, WEIGHTS_SHA_TAG, meta.get("weights_sha256", ""))
        c.set_tag(run_id, THREADS_TAG, str((meta.get("env") or {}).get("torch_threads", "")))
        hparams = dict(getattr(module, "hparams", {}))
        self.tracker.log_dict(run_id, checkpoint_card(path, meta, hparams), "checkpoint/meta.json")
        if self.setting("log_checkpoints"):
            try:
                self.tracker.log_file(run_id, path, "checkpoint")
            except Exception as e:  # noqa: BLE001 - the cached checkpoint is still there
                log.warning("stage %s: copying its checkpoint to MLflow failed: %s", spec.name, e)

    def _across_code(self, spec: StageSpec) -> str | None:
        """The newest usable checkpoint of the same stage under other code, or None."""
        for other in self.cache.find_base(spec.base_key):
            with self.cache.lock(other):
                if self._usable(other, repair=True):
                    self._resolved[spec.key] = other
                    self.across_code.append({"stage": spec.name, "key": spec.key, "used": other})
                    log.warning(
                        "stage %s (%s): reusing %s, trained by other code "
                        "(cache.code_identity=false)",
                        spec.name,
                        spec.key,
                        other,
                    )
                    return other
        return None

    def _warn_missing(self, spec: StageSpec) -> None:
        """A warning where the stage was trained before (a leftover folder, a FINISHED train
        run) but its checkpoint is gone: the retrained weights may differ (another machine,
        thread count or library), and every evaluation of them is redone (their keys hold the
        weights' checksum)."""
        runs = self.tracker.search(
            {TAG + "kind": "train", TAG + "stage_key": spec.key}, statuses=("FINISHED",)
        )
        run = runs[0] if runs else None
        if run is None and not self.cache.dir(spec.key).exists():
            return
        by = f" (trained by run {run.info.run_id})" if run is not None else ""
        log.warning(
            "stage %s (%s): its checkpoint %s is gone%s; retraining it: the new weights may "
            "differ, so its evaluations are redone",
            spec.name,
            spec.key,
            self.cache.ckpt(spec.key),
            by,
        )
        self.missing.append(spec.key)

    def _reuse(self, spec: StageSpec) -> None:
        if spec.key in self.trained:  # trained by this runner: not a reuse of earlier work
            return
        if spec.key not in self.reused:  # one line per stage and run
            log.info("stage %s (%s) reused", spec.name, spec.key)
        self.reused.append(spec.key)

    def _usable(self, key: str, repair: bool) -> bool:
        """A checkpoint is there and matches its checksum (checked once per runner). With
        ``repair`` (the caller holds the stage's lock) a bad one is quarantined."""
        if key in self._verified and self.cache.done(key):
            return True
        if not self.cache.done(key):
            return False
        try:
            self.cache.verify(key)
        except CheckpointError as e:
            if repair:
                self.cache.quarantine(key, str(e))
                self.quarantined.append(key)
            return False
        self._verified.add(key)
        return True

    def _train(self, spec: StageSpec) -> None:
        import lightning as L
        from lightning.pytorch.loggers import MLFlowLogger

        from oca_bench.run.callbacks import _callbacks, progress_bars

        cfg = spec.config
        tags = {
            TAG + "kind": "train",
            TAG + "stage_key": spec.key,
            TAG + "stage": spec.name,
            TAG + "stage_kind": spec.kind,
            TAG + "parent_stage_key": spec.parent.key if spec.parent else "",
            **{TAG + k: v for k, v in spec.tags.items()},
        }
        try:
            with self.tracker.started(
                train_run_name(spec), tags, self.parent_run_id, logger_ends=True
            ) as run_id:
                self.tracker.log_params(run_id, flatten(cfg))
                seed_all(int(cfg.get("seed", 0)))
                module = self.make_module(cfg)
                n_params = sum(p.numel() for p in module.parameters())
                self.tracker.log_params(run_id, {"n_params": n_params})
                if spec.parent is not None:
                    state = self.cache.load(self.resolve(spec.parent.key))["state_dict"]
                    fresh = load_parent_weights(module, state, spec.name)
                    if fresh:
                        log.info("stage %s: %d new baseline tensors", spec.name, len(fresh))
                # the data part: building or reading the pairs, the loaders, the neighbour
                # calibration (where this stage is the first to need them; ~0 s otherwise)
                t_data = time.perf_counter()
                train_loader, val_loader = self.make_loaders(cfg)
                n_pairs = len(train_loader.dataset) if hasattr(train_loader, "dataset") else None
                data_time = time.perf_counter() - t_data
                log_datasets(self.tracker.client, run_id, [self.training_input(cfg, n_pairs)])
                logger = MLFlowLogger(
                    experiment_name=self.tracker.experiment_name,
                    tracking_uri=self.tracker.uri,
                    run_id=run_id,
                )
                others = extra_loggers(self.loggers, spec.name, run_id)
                for name, other in others.items():
                    folder = getattr(other, "log_dir", None) or getattr(other, "save_dir", None)
                    if folder:
                        self.tracker.client.set_tag(run_id, f"{TAG}logger.{name}", str(folder))
                stage_dir = self.cache.dir(spec.key)
                stage_dir.mkdir(parents=True, exist_ok=True)
                nan_at = 1 if spec.name in self.nan_stages else None
                trainer = L.Trainer(
                    max_epochs=int(cfg["train"]["epochs"]),
                    logger=[logger, *others.values()],
                    callbacks=_callbacks(nan_at, self.max_loss, self.progress(spec))
                    + progress_bars(self.trainer_kwargs),  # a bar that leaves no line behind
                    enable_checkpointing=False,
                    default_root_dir=str(stage_dir),
                    num_sanity_val_steps=0,
                    enable_model_summary=False,
                    **self.trainer_kwargs,
                )
                interval = self.setting("system_metrics_interval_s")
                if not self.setting("system_metrics"):
                    interval = None
                with env_kept(TRACKING_URI_ENV), system_metrics(run_id, self.tracker.uri, interval):
                    t_fit = time.perf_counter()
                    trainer.fit(module, train_loader, val_loader)
                    fit_time = time.perf_counter() - t_fit
                if trainer.interrupted:
                    raise KeyboardInterrupt(f"stage {spec.name} interrupted")
                bad = [
                    n
                    for n, p in module.state_dict().items()
                    if p.is_floating_point() and not torch.isfinite(p).all()
                ]
                if bad:
                    raise StageFailed(spec.name, f"non-finite weights after training: {bad[:3]}")
                meta = {
                    "key": spec.key,
                    "base_key": spec.base_key,
                    "name": spec.name,
                    "kind": spec.kind,
                    "parent": spec.parent.key if spec.parent else None,
                    "parent_used": self.resolve(spec.parent.key) if spec.parent else None,
                    "config": cfg,
                    # what else decides the weights (thread counts, library versions, device): not
                    # in the key, so a retrain elsewhere may give other weights under it (README)
                    "env": json.loads(json.dumps(environment(), default=str)),  # plain values only
                    "run_id": run_id,
                    "data_time_s": data_time,  # the stage's data part (see above)
                    "train_time_s": fit_time,  # Lightning's fit only
                    "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
                    "weights_sha256": state_dict_sha256(module.state_dict()),
                }
                self.cache.save(spec.key, module.state_dict(), meta)
                self.log_checkpoint(run_id, spec, module)
                times = {"train/stage_time_s": fit_time, "train/data_time_s": data_time}
                self.tracker.log_metrics(run_id, times)
        except StageFailed as e:  # the run ended FAILED with its reason
            raise StageFailed(spec.name, e.reason) from None
        except NonFiniteLossError as e:
            raise StageFailed(spec.name, f"{type(e).__name__}: {e}") from e
        log.info(
            "stage %s (%s) trained in %.1f s (data %.1f s)",
            spec.name,
            spec.key,
            meta["train_time_s"],
            meta["data_time_s"],
        )


# ---------------------------------------------------------------------------- loading a stage
