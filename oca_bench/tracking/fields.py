"""MLflow's own fields on our client-made runs: dataset inputs, system metrics, paper metrics.

Runs are created with ``MlflowClient`` (:class:`oca_bench.tracking.tracker.Tracker`), never with
``mlflow.start_run``, so everything here takes a client (or a tracking URI) and a run id.

- ``dataset_input(name, split, identity, context, root=None, ...) -> DatasetInput``: a data
  role's split as an ``mlflow.data`` dataset (a :class:`PairsDataset`, i.e. a ``MetaDataset``
  with a profile): name ``<name>/<split>`` (``scannet/test``, ``seven_scenes/train``); source
  the data root (``LocalArtifactDatasetSource``, source type ``local``) for real data, the
  generator's identity (``CodeDatasetSource``, source type ``code``) for synthetic data;
  digest :func:`data_digest`; input tags ``mlflow.data.context`` (``training`` | ``testing``)
  and ``oca_bench.*`` (role, split protocol, synthetic, data_key). ``log_datasets(client,
  run_id, inputs)`` logs them (``MlflowClient.log_inputs``); a failure is a warning. They show
  as the run's "Datasets used" (``client.get_run(id).inputs.dataset_inputs``).
- ``data_digest(identity) -> str``: real data: the root's content fingerprint
  (:mod:`oca_bench.data.fingerprint`, SHA-256) cut to MLflow's 36 characters; synthetic data:
  the SHA-256 of what the generator writes (its version and domain parameters, format, scenes,
  sequences, frames, seed, image size), cut the same way.
- ``system_metrics(run_id, uri, interval_s)``: a context manager running MLflow's
  ``SystemMetricsMonitor`` (``system/cpu_utilization_percentage``, ``system/system_memory_*``,
  ``system/disk_*``, ``system/network_*``, ``system/gpu_*`` where a GPU is seen) for its body,
  plus one last sample when it ends (so a stage shorter than the interval has one too);
  ``interval_s=None`` = off. It never fails its body: problems are warnings.
- ``paper_metrics(tables, baseline, variant, target, config) -> {"paper/<M>": value}``: the
  paper's numbers for one cell from the tables an experiment regenerates
  (:func:`oca_bench.report.paper.paper_values`, fractions), the swept parameter of an ablation table
  read from ``config`` at its ``config_key``; ``{}`` where the paper printed nothing.
"""

from __future__ import annotations

import contextlib
import json
import logging
from collections.abc import Iterator

from oca_bench.util.keys import content_key, json_sha256

log = logging.getLogger(__name__)

MAX_DIGEST = 36  # mlflow.utils.validation.MAX_DATASET_DIGEST_SIZE
CONTEXT_TAG = "mlflow.data.context"  # mlflow.utils.mlflow_tags.MLFLOW_DATASET_CONTEXT
TRAINING, TESTING = "training", "testing"
GENERATOR = "oca_bench.data.synthetic"
# what a synthetic data config holds that decides the files the generator writes
GENERATION_KEYS = ("format", "domain", "scenes", "sequences_per_scene", "frames", "seed")


def synthetic_generation(identity: dict) -> dict:
    """What decides the files of a synthetic data role (from its data identity,
    :meth:`oca_bench.run.data_roles.DataRoles.identity`)."""
    data = identity["data"]
    return {
        "generator": identity["generator"],  # version and domain parameters
        **{k: data.get(k) for k in GENERATION_KEYS},
        "image_hw": identity.get("scale_data", {}).get("image_hw"),
    }


def data_digest(identity: dict) -> str:
    """The dataset digest MLflow shows: the content fingerprint of a real root, or the hash of
    what the generator writes, cut to :data:`MAX_DIGEST` hex characters."""
    if "fingerprint" in identity:
        return str(identity["fingerprint"])[:MAX_DIGEST]
    return json_sha256(synthetic_generation(identity))[:MAX_DIGEST]


def _pairs_dataset_class():
    from mlflow.data.meta_dataset import MetaDataset

    class PairsDataset(MetaDataset):
        """Image / point-cloud pairs, logged by metadata only (the data stay where they are);
        ``profile``: pair count and, for real data, the root's file and byte counts."""

        def __init__(self, source, name: str, digest: str, profile: dict | None = None):
            self._profile = profile or None
            super().__init__(source=source, name=name, digest=digest)

        @property
        def profile(self) -> dict | None:
            return self._profile

        def to_dict(self) -> dict[str, str]:
            d = super().to_dict()
            if self._profile:
                d["profile"] = json.dumps(self._profile, sort_keys=True)
            return d

    return PairsDataset


def dataset_source(identity: dict, root: str | None):
    """The ``mlflow.data`` source of a data role: its root (real data) or the generator's
    identity (synthetic data; the root it was written to is one of its tags)."""
    if "generator" in identity:
        from mlflow.data.code_dataset_source import CodeDatasetSource

        gen = synthetic_generation(identity)
        tags = {
            "generator": GENERATOR,
            "version": gen["generator"].get("version"),
            **{k: gen[k] for k in (*GENERATION_KEYS, "image_hw")},
            "domain_params_sha256": json_sha256(gen["generator"].get("domain_params"))[:16],
        }
        if root:
            tags["root"] = str(root)
        return CodeDatasetSource(tags={k: v for k, v in tags.items() if v is not None})
    from mlflow.data.dataset_source_registry import resolve_dataset_source

    return resolve_dataset_source(str(root) if root else "unknown-root")


def dataset_input(
    name: str,
    split: str,
    identity: dict,
    context: str,
    *,
    root: str | None = None,
    role: str | None = None,
    num_pairs: int | None = None,
    extra: dict | None = None,
):
    """One ``DatasetInput``: the ``split`` (train | test) of a data role named ``name`` (the
    dataset name the runs' ``oca_bench.target`` tag uses), described by its data ``identity``
    (:meth:`~oca_bench.run.data_roles.DataRoles.identity`), used in ``context`` (training |
    testing). ``extra``: more of the profile (file and byte counts of a real root)."""
    from mlflow.entities import DatasetInput, InputTag

    profile = {"pairs": num_pairs, **(extra or {})}
    ds = _pairs_dataset_class()(
        dataset_source(identity, root),
        name=f"{name}/{split}",
        digest=data_digest(identity),
        profile={k: v for k, v in profile.items() if v is not None},
    )
    tags = {
        CONTEXT_TAG: context,
        "oca_bench.split": split,
        "oca_bench.split_protocol": identity.get("split"),
        "oca_bench.role": role,
        "oca_bench.synthetic": str("generator" in identity).lower(),
        "oca_bench.data_key": content_key(identity),  # the identity's key in stage / eval keys
    }
    input_tags = [InputTag(k, str(v)[:500]) for k, v in tags.items() if v is not None]
    return DatasetInput(ds._to_mlflow_entity(), tags=input_tags)


def log_datasets(client, run_id: str, inputs: list) -> None:
    """``client.log_inputs(run_id, datasets=inputs)``; a failure is a warning, never an error
    of the run."""
    try:
        client.log_inputs(run_id, datasets=list(inputs))
    except Exception as e:  # noqa: BLE001 - the run goes on without its dataset inputs
        why = f"{type(e).__name__}: {e}"
        log.warning("run %s: logging its dataset inputs failed: %s", run_id, why)


# ---------------------------------------------------------------------------- system metrics


@contextlib.contextmanager
def system_metrics(run_id: str, uri: str, interval_s: float | None) -> Iterator[object | None]:
    """MLflow's ``SystemMetricsMonitor`` on ``run_id`` (logging through a client of ``uri``,
    one sample every ``interval_s`` seconds; ``MLFLOW_SYSTEM_METRICS_SAMPLING_INTERVAL`` in the
    environment overrides it) while the body runs, and a last sample at its end. The run must
    be RUNNING (the monitor stops when it is not). ``interval_s=None``: nothing. Starting,
    sampling or stopping problems are warnings: the body is never failed by them."""
    monitor = None
    if interval_s is not None:
        try:
            import psutil
            from mlflow.system_metrics.system_metrics_monitor import SystemMetricsMonitor

            # its start / stop / "no GPU" lines at INFO, four per stage, are noise on our console
            quiet = logging.getLogger("mlflow.system_metrics")
            if quiet.level == logging.NOTSET:
                quiet.setLevel(logging.WARNING)
            psutil.cpu_percent()  # the first reading since this call, not psutil's 0.0
            monitor = SystemMetricsMonitor(
                run_id, sampling_interval=float(interval_s), tracking_uri=uri
            )
            monitor.start()
        except Exception as e:  # noqa: BLE001 - psutil missing, ...
            log.warning("run %s: system metrics off: %s: %s", run_id, type(e).__name__, e)
            monitor = None
    try:
        yield monitor
    finally:
        if monitor is not None:
            _stop(monitor, run_id)


def _stop(monitor, run_id: str) -> None:
    try:
        monitor.finish()
        # the loop leaves its last sample (taken before the wait it was woken from) unlogged
        if any(getattr(m, "_metrics", None) for m in monitor.monitors):
            monitor.publish_metrics(monitor.aggregate_metrics())
        monitor.mlflow_logger.flush()
    except Exception as e:  # noqa: BLE001
        log.warning("run %s: stopping system metrics failed: %s: %s", run_id, type(e).__name__, e)


# ---------------------------------------------------------------------------- paper metrics


__all__ = [
    "CONTEXT_TAG",
    "TESTING",
    "TRAINING",
    "data_digest",
    "dataset_input",
    "dataset_source",
    "log_datasets",
    "synthetic_generation",
    "system_metrics",
]
