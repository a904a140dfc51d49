"""Training stages: content-addressed specs, an atomic checkpoint cache, file locks, training.

A variant is a chain of stages (DESIGN.md "Variants are stage chains"); each :class:`StageSpec`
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
import hashlib
import json
import logging
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from filelock import FileLock

from oca_bench.atomic import atomic_open, atomic_write_text, move_aside
from oca_bench.data.names import dataset_name
from oca_bench.determinism import environment, seed_all, state_dict_sha256
from oca_bench.mlflow_fields import TRAINING, dataset_input, log_datasets, system_metrics
from oca_bench.options import UsageError
from oca_bench.tracking import TAG, Tracker

log = logging.getLogger(__name__)

STAGE_KINDS = ("pretrain", "continue", "finetune")
ADAPTER_PREFIX = "model.adapter."  # the baseline's own parameters in the Lightning state dict
CHECKPOINT_TAG = TAG + "checkpoint"  # a train run's checkpoint: absolute path of model.pt
CHECKPOINT_SHA_TAG = TAG + "checkpoint_sha256"  # ... and its file's SHA-256
WEIGHTS_SHA_TAG = TAG + "weights_sha256"  # ... and its weights' (determinism.state_dict_sha256)
THREADS_TAG = TAG + "torch_threads"  # the intra-op thread count it trained with
TRACKING_KEYS = ("system_metrics", "system_metrics_interval_s", "log_checkpoints")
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


class StageFailed(RuntimeError):
    """A stage could not be trained (non-finite / exploding loss, ...); carries the reason."""

    def __init__(self, stage: str, reason: str):
        super().__init__(f"stage {stage} failed: {reason}")
        self.stage, self.reason = stage, reason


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


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def content_key(obj: Any, length: int = 16) -> str:
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()[:length]


CODE_FIELD = "code"  # a stage config's / eval identity's code digest (oca_bench.code_identity)


def without_code(cfg: dict) -> dict:
    """``cfg`` without its code digest: what the key would be if the code did not count."""
    return {k: v for k, v in cfg.items() if k != CODE_FIELD}


@dataclass(frozen=True)
class StageSpec:
    """One training stage.

    Attributes:
        name: readable, e.g. ``matr/pretrain`` or ``matr+oca/continue``.
        kind: one of STAGE_KINDS.
        config: everything that determines the weights (JSON-able): model, baseline, adapter,
            training data identity, epochs, optimiser, OCA during training, seed.
        parent: the stage whose weights this one starts from.
        tags: extra MLflow tags (not part of the key).
    """

    name: str
    kind: str
    config: dict
    parent: StageSpec | None = None
    tags: dict = field(default_factory=dict, compare=False, hash=False)

    def __post_init__(self):
        if self.kind not in STAGE_KINDS:
            raise ValueError(f"stage {self.name}: kind {self.kind!r} not in {STAGE_KINDS}")

    @property
    def key(self) -> str:
        parent = self.parent.key if self.parent is not None else None
        return content_key({"kind": self.kind, "config": self.config, "parent": parent})

    @property
    def base_key(self) -> str:
        """The key without the code digests of the chain (``cache.code_identity=false`` finds
        a checkpoint by it: the same stage trained by other code)."""
        parent = self.parent.base_key if self.parent is not None else None
        cfg = without_code(self.config)
        return content_key({"kind": self.kind, "config": cfg, "parent": parent})

    def chain(self) -> list[StageSpec]:
        out, s = [], self
        while s is not None:
            out.append(s)
            s = s.parent
        return out[::-1]


class CheckpointError(RuntimeError):
    """A stage checkpoint that cannot be trusted: unreadable, truncated, not a plain tensor
    dict, or not the file its meta's checksum names."""


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class StageCache:
    """``<root>/<key>/model.pt`` + ``meta.json``; ``<root>/<key>.lock`` guards training.

    ``meta.json`` (written after the checkpoint) holds the checkpoint's SHA-256. A checkpoint
    is loaded with ``torch.load(weights_only=True)`` (tensors and plain containers only, no
    arbitrary pickle) after its checksum matched; one that fails either is a
    :class:`CheckpointError`, and :meth:`quarantine` moves its folder aside to
    ``<root>/quarantine/<key>-<time>/`` (kept for inspection, never deleted)."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)

    def dir(self, key: str) -> Path:
        return self.root / key

    def ckpt(self, key: str) -> Path:
        return self.dir(key) / "model.pt"

    def done(self, key: str) -> bool:
        return self.ckpt(key).is_file() and (self.dir(key) / "meta.json").is_file()

    def lock(self, key: str, timeout: float = -1) -> FileLock:
        return FileLock(str(self.root / f"{key}.lock"), timeout=timeout)

    def save(self, key: str, state_dict: dict, meta: dict) -> Path:
        d = self.dir(key)
        d.mkdir(parents=True, exist_ok=True)
        atomic_torch_save({"state_dict": state_dict, "meta": meta}, self.ckpt(key))
        meta = {**meta, "sha256": file_sha256(self.ckpt(key))}
        atomic_write_text(d / "meta.json", json.dumps(meta, indent=2, default=str))
        return self.ckpt(key)

    def meta(self, key: str) -> dict:
        path = self.dir(key) / "meta.json"
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise CheckpointError(f"stage meta {path} is unreadable: {e}") from e

    def verify(self, key: str) -> None:
        """Raise :class:`CheckpointError` unless the checkpoint matches its meta's checksum,
        loads as plain tensors and holds the weights its meta's ``weights_sha256`` names (a
        file planted together with a matching ``sha256`` in ``meta.json`` fails here too)."""
        meta = self.meta(key)
        self._check_file(key, meta.get("sha256"))
        obj = self.load(key)
        want = meta.get("weights_sha256")
        if want is not None and state_dict_sha256(obj["state_dict"]) != want:
            raise CheckpointError(
                f"stage checkpoint {self.ckpt(key)}: its weights are not the saved "
                f"{want[:12]} named in {self.dir(key) / 'meta.json'}"
            )

    def weights_sha256(self, key: str) -> str:
        """The SHA-256 of the checkpoint's weights (from its meta; computed for an older cache
        that did not record it)."""
        want = self.meta(key).get("weights_sha256")
        return want or state_dict_sha256(self.load(key)["state_dict"])

    def find_base(self, base_key: str) -> list[str]:
        """Keys of finished stages whose ``meta.json`` records ``base_key`` (the same stage
        under other code), newest first."""
        found = []
        for side in self.root.glob("*/meta.json"):
            try:
                meta = json.loads(side.read_text())
            except (OSError, ValueError):
                continue
            if meta.get("base_key") == base_key and self.done(side.parent.name):
                found.append((str(meta.get("finished", "")), side.parent.name))
        return [k for _, k in sorted(found, reverse=True)]

    def _check_file(self, key: str, want: str | None) -> None:
        if want is None:
            return
        try:
            got = file_sha256(self.ckpt(key))
        except OSError as e:
            raise CheckpointError(f"stage checkpoint {self.ckpt(key)} is unreadable: {e}") from e
        if got != want:
            raise CheckpointError(
                f"stage checkpoint {self.ckpt(key)}: SHA-256 {got[:12]} is not the saved "
                f"{want[:12]} (changed or truncated since it was written)"
            )

    def load(self, key: str) -> dict:
        path = self.ckpt(key)
        try:
            obj = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # noqa: BLE001 - name the file
            raise CheckpointError(f"stage checkpoint {path} is unreadable: {e}") from e
        if not isinstance(obj, dict) or not isinstance(obj.get("state_dict"), dict):
            raise CheckpointError(f"stage checkpoint {path} holds no state_dict")
        return obj

    def quarantine(self, key: str, reason: str) -> Path:
        """Move ``<root>/<key>/`` to ``<root>/quarantine/<key>-<time>-<pid>/`` with
        ``reason.txt``."""
        dest = move_aside(self.dir(key), self.root / "quarantine", reason)
        log.warning("stage %s: %s; moved to %s, retraining", key, reason, dest)
        return dest


def atomic_torch_save(obj: Any, path: Path) -> None:
    with atomic_open(path, "wb") as f:
        torch.save(obj, f)


def flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


# ---------------------------------------------------------------------------- Lightning glue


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
            ``log_checkpoints``; none of them enters a stage key); None: no system metrics, no
            checkpoint copy (the evaluator sets the experiment's before training anything).
        data: the :class:`oca_bench.data_roles.DataRoles` the stages read (their roots for the
            dataset inputs); None: the object ``make_loaders`` is a method of, where it is one.
        reuse_across_code: ``cache.code_identity=false``: a stage whose key (it holds the
            code's digest) has no checkpoint reuses the newest checkpoint of the same stage
            trained by other code (:attr:`StageSpec.base_key`), listed in
            :attr:`across_code`, instead of retraining.

    After :meth:`ensure`: :attr:`trained`, :attr:`reused` (keys), :attr:`quarantined`,
    :attr:`across_code` (``{stage, key, used}``), :attr:`missing` (stages whose checkpoint
    was gone although a run had trained them); :meth:`resolve` maps a stage key to the key
    whose checkpoint stands for it, :meth:`weights_sha256` gives that checkpoint's weights.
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

    def _data_roles(self):
        roles = self.data if self.data is not None else getattr(self.make_loaders, "__self__", None)
        return roles if hasattr(roles, "config") and hasattr(roles, "fingerprint") else None

    def training_input(self, cfg: dict, num_pairs: int | None):
        """The stage's training data as an MLflow dataset input (context ``training``): name
        ``<dataset>/train`` (the dataset the role reads, :func:`oca_bench.data.names.
        dataset_name`, whatever its format), digest and source from its data identity
        (``cfg["data"]``) and root."""
        role, ident = cfg["train"]["role"], cfg["data"]
        name = dataset_name(ident["data"])
        roles, root, extra = self._data_roles(), None, None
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

        cfg = spec.config
        tags = {
            TAG + "kind": "train",
            TAG + "stage_key": spec.key,
            TAG + "stage": spec.name,
            TAG + "stage_kind": spec.kind,
            TAG + "parent_stage_key": spec.parent.key if spec.parent else "",
            **{TAG + k: v for k, v in spec.tags.items()},
        }
        from oca_bench.chain import train_run_name  # chain imports this module

        run_id = self.tracker.create_run(train_run_name(spec), tags, self.parent_run_id)
        self.tracker.log_params(run_id, flatten(cfg))
        t0 = time.time()
        try:
            seed_all(int(cfg.get("seed", 0)))
            module = self.make_module(cfg)
            n_params = sum(p.numel() for p in module.parameters())
            self.tracker.log_params(run_id, {"n_params": n_params})
            if spec.parent is not None:
                state = self.cache.load(self.resolve(spec.parent.key))["state_dict"]
                fresh = load_parent_weights(module, state, spec.name)
                if fresh:
                    log.info("stage %s: %d new baseline tensors", spec.name, len(fresh))
            train_loader, val_loader = self.make_loaders(cfg)
            n_pairs = len(train_loader.dataset) if hasattr(train_loader, "dataset") else None
            log_datasets(self.tracker.client, run_id, [self.training_input(cfg, n_pairs)])
            logger = MLFlowLogger(
                experiment_name=self.tracker.experiment_name,
                tracking_uri=self.tracker.uri,
                run_id=run_id,
            )
            stage_dir = self.cache.dir(spec.key)
            stage_dir.mkdir(parents=True, exist_ok=True)
            nan_at = 1 if spec.name in self.nan_stages else None
            trainer = L.Trainer(
                max_epochs=int(cfg["train"]["epochs"]),
                logger=logger,
                callbacks=_callbacks(nan_at, self.max_loss),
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
                trainer.fit(module, train_loader, val_loader)
            if trainer.interrupted:
                raise KeyboardInterrupt(f"stage {spec.name} interrupted")
            bad = [
                n
                for n, p in module.state_dict().items()
                if p.is_floating_point() and not torch.isfinite(p).all()
            ]
            if bad:
                raise StageFailed(spec.name, f"non-finite weights after training: {bad[:3]}")
        except StageFailed as e:  # (Lightning's logger may have ended the run FAILED already)
            self.tracker.end_run(run_id, "FAILED", e.reason, unexplained_failure=True)
            raise StageFailed(spec.name, e.reason) from None
        except Exception as e:
            from oca_bench.lit import NonFiniteLossError

            reason = f"{type(e).__name__}: {e}"
            self.tracker.end_run(run_id, "FAILED", reason, unexplained_failure=True)
            if isinstance(e, NonFiniteLossError):
                raise StageFailed(spec.name, reason) from e
            raise
        except BaseException:
            # an interrupted fit: Lightning's logger has marked the run FAILED; it was killed
            self.tracker.end_run(run_id, "KILLED", "interrupted", unexplained_failure=True)
            raise
        meta = {
            "key": spec.key,
            "base_key": spec.base_key,
            "name": spec.name,
            "kind": spec.kind,
            "parent": spec.parent.key if spec.parent else None,
            "parent_used": self.resolve(spec.parent.key) if spec.parent else None,
            "config": cfg,
            # what else decides the weights (thread counts, library versions, device): not in
            # the key, so a retrain elsewhere may give other weights under it (README)
            "env": json.loads(json.dumps(environment(), default=str)),  # plain values only
            "run_id": run_id,
            "train_time_s": time.time() - t0,
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "weights_sha256": state_dict_sha256(module.state_dict()),
        }
        self.cache.save(spec.key, module.state_dict(), meta)
        self.log_checkpoint(run_id, spec, module)
        self.tracker.log_metrics(run_id, {"train/stage_time_s": meta["train_time_s"]})
        self.tracker.end_run(run_id, "FINISHED")
        log.info("stage %s (%s) trained in %.1f s", spec.name, spec.key, meta["train_time_s"])


# ---------------------------------------------------------------------------- loading a stage

STAGE_OCA = "stage"  # load_stage_module's default: the OCA settings the stage trained with


def checkpoint_card(path: Path, meta: dict, module_kwargs: dict) -> dict:
    """``checkpoint/meta.json`` of a train run: the cache's meta (key, config, SHA-256s, ...),
    the checkpoint's absolute path, the module's class and constructor arguments, and how to
    load it."""
    run = meta.get("run_id")
    return {
        **meta,
        "path": str(path),
        "module_class": "oca_bench.lit.I2PLitModule",
        "module_kwargs": module_kwargs,
        "load": [
            "from oca_bench.stages import load_stage_module",
            f"module = load_stage_module({run!r}, tracking_uri=URI)  # or the stage key "
            f"{meta.get('key')!r} with cache_root=<outputs>/cache/stages, or the path",
            "# by hand: module = I2PLitModule(**module_kwargs); "
            "module.load_state_dict(torch.load(path, weights_only=True)['state_dict'])",
        ],
    }


def _resolve_checkpoint(
    ref: str | os.PathLike, cache_root, tracking_uri
) -> tuple[Path, str | None, dict | None, dict | None]:
    """``(model.pt, its expected SHA-256, the cache meta, the run's checkpoint card)`` of a
    checkpoint path, a stage key (in ``cache_root``) or a train run id (``tracking_uri``)."""
    ref_s = str(ref)
    if Path(ref_s).is_file():
        path = Path(ref_s).resolve()
        side = path.parent / "meta.json"
        meta = json.loads(side.read_text()) if side.is_file() else None
        return path, (meta or {}).get("sha256"), meta, None
    if cache_root is not None and StageCache(cache_root).done(ref_s):
        cache = StageCache(cache_root)
        meta = cache.meta(ref_s)
        card = _card(tracking_uri, meta.get("run_id")) if tracking_uri else None
        return cache.ckpt(ref_s).resolve(), meta.get("sha256"), meta, card
    if tracking_uri is None:
        raise ValueError(
            f"load_stage_module({ref_s!r}): not a checkpoint file, not a stage key in "
            f"cache_root={cache_root!r}; a train run id needs tracking_uri"
        )
    from mlflow.tracking import MlflowClient

    tags = MlflowClient(tracking_uri).get_run(ref_s).data.tags
    if CHECKPOINT_TAG not in tags:
        raise ValueError(f"run {ref_s} has no {CHECKPOINT_TAG} tag (not a trained stage's run)")
    card = _card(tracking_uri, ref_s)
    path = Path(tags[CHECKPOINT_TAG])
    moved = _beside_store(tracking_uri, tags.get(TAG + "stage_key"))
    if not path.is_file() and moved is not None:  # the outputs folder moved with its store
        path = moved
    if not path.is_file():  # the cache moved or is gone: the run's copy, where it has one
        import tempfile

        try:
            got = MlflowClient(tracking_uri).download_artifacts(
                ref_s, "checkpoint/model.pt", tempfile.mkdtemp(prefix="oca_ckpt_")
            )
        except Exception as e:  # noqa: BLE001
            raise CheckpointError(
                f"run {ref_s}: checkpoint {path} is gone and the run has no copy "
                f"(tracking.log_checkpoints=true logs one): {e}"
            ) from e
        path = Path(got)
    return path, tags.get(CHECKPOINT_SHA_TAG), None, card


def _beside_store(tracking_uri: str, stage_key: str | None) -> Path | None:
    """``<outputs>/cache/stages/<stage_key>/model.pt`` of a SQLite store at
    ``<outputs>/mlflow.db`` (where a moved outputs folder keeps it), or None."""
    from oca_bench.tracking import sqlite_path

    db = sqlite_path(tracking_uri)
    if db is None or not stage_key:
        return None
    return db.resolve().parent / "cache" / "stages" / stage_key / "model.pt"


def _card(tracking_uri: str, run_id: str | None) -> dict | None:
    if not run_id:
        return None
    import tempfile

    from mlflow.tracking import MlflowClient

    with tempfile.TemporaryDirectory() as tmp:
        try:
            p = MlflowClient(tracking_uri).download_artifacts(run_id, "checkpoint/meta.json", tmp)
        except Exception:  # noqa: BLE001 - an older run without the card
            return None
        return json.loads(Path(p).read_text())


def _scale_eval(scale: str) -> dict:
    """``scale.eval`` of a scale option (``smoke`` | ``cpu`` | ``paper``) of the package's
    config."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from oca_bench import CONF_DIR
    from oca_bench.options import plain

    if GlobalHydra.instance().is_initialized():
        return plain(compose("config", overrides=[f"scale={scale}"]).scale.eval)
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return plain(compose("config", overrides=[f"scale={scale}"]).scale.eval)


def load_stage_module(
    ref: str | os.PathLike,
    *,
    cache_root: str | os.PathLike | None = None,
    tracking_uri: str | None = None,
    scale_eval: dict | str | None = None,
    oca: dict | str | None = STAGE_OCA,
    num_examples: int = 0,
):
    """A trained stage's ``I2PLitModule`` with its weights, in eval mode.

    ``ref``: a train run id (with ``tracking_uri``; its tag ``oca_bench.checkpoint``, or its
    ``checkpoint/model.pt`` copy when the cache is gone), a stage key (with ``cache_root`` =
    ``<outputs>/cache/stages``) or a ``model.pt`` path. The file must match its recorded
    SHA-256 and loads with ``torch.load(weights_only=True)``. The module is built as the
    evaluation builds it (:func:`oca_bench.runtime.make_module` with the stage config) when
    ``scale_eval`` (a ``scale.eval`` dict, or a scale name such as ``"cpu"``) is given, else from
    the constructor arguments on the run's ``checkpoint/meta.json`` (the test-time settings the
    stage trained under). ``oca``: OCA at test time (default: the stage's training OCA; None:
    off; a ``{T, tau, gamma, omega, form}`` dict, e.g. for Zero-OCA)."""
    from oca_bench.lit import I2PLitModule
    from oca_bench.runtime import make_module

    path, want, meta, card = _resolve_checkpoint(ref, cache_root, tracking_uri)
    file_ok = want is None or file_sha256(path) == want
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - name the file
        raise CheckpointError(f"stage checkpoint {path} is unreadable: {e}") from e
    if not file_ok:
        # the same stage retrained since (same key, a new file): the same weights are fine
        weights = (card or meta or {}).get("weights_sha256")
        state = obj.get("state_dict") if isinstance(obj, dict) else None
        if weights is None or not isinstance(state, dict) or state_dict_sha256(state) != weights:
            raise CheckpointError(
                f"checkpoint {path}: SHA-256 is not the recorded {want[:12]} and its weights "
                "are not the run's (the stage was retrained since, with other weights)"
            )
        log.info("checkpoint %s: rewritten since, with the same weights", path)
    stage_cfg = (obj.get("meta") or meta or card or {}).get("config")
    if not isinstance(stage_cfg, dict):
        raise CheckpointError(f"stage checkpoint {path} names no stage config")
    test_oca = stage_cfg.get("oca") if oca == STAGE_OCA else oca
    if scale_eval is not None:
        ev = _scale_eval(scale_eval) if isinstance(scale_eval, str) else scale_eval
        module = make_module(stage_cfg, test_oca, ev, num_examples)
    elif card is not None and card.get("module_kwargs"):
        kwargs = {**card["module_kwargs"], "oca": test_oca, "num_examples": int(num_examples)}
        module = I2PLitModule(**kwargs)
    else:
        raise ValueError(
            f"load_stage_module({str(ref)!r}): pass scale_eval= (a scale.eval dict or a scale "
            "name such as 'cpu'), or a train run id / stage key with tracking_uri (its "
            "checkpoint/meta.json has the module's arguments)"
        )
    module.load_state_dict(obj["state_dict"])
    return module.eval()
