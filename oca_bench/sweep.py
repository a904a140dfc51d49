"""Hydra sweeps and MLflow: the sweep's parent run, made once, found by every job.

- :class:`MultirunCallback` (``conf/hydra/default.yaml``, ``hydra.callbacks.mlflow_parent``): in
  the launching process, before any job starts, creates the store, the MLflow experiment and the
  sweep's parent run (tags ``oca_bench.kind = table``, ``.experiment``, ``.sweep_dir``,
  ``.overrides``, ``.command``, ``.git``, ``.recipe`` where the config sets ``recipe``); a failed
  job fails it; at the end it regenerates the sweep's tables (:func:`oca_bench.tables.regenerate`)
  on it and ends it.
- The parent's id travels to the jobs in :data:`PARENT_ENV` (never ``MLFLOW_RUN_ID``, which would
  hijack fluent calls) and in ``<sweep dir>/`` :data:`PARENT_FILE` (``{"run_id", "uri"}``) for
  remote launchers, where the environment does not travel: :func:`sweep_parent_run` reads it
  back in a job (None outside a sweep).
- :func:`command_line`: the command that runs this job (``python -m oca_bench`` + overrides).

In: the composed config (a DictConfig with its ``hydra`` node, as Hydra hands it to callbacks).
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

from oca_bench.tracking import TAG, Tracker, git_revision

log = logging.getLogger(__name__)

PARENT_ENV = "OCA_BENCH_PARENT_RUN_ID"
PARENT_FILE = "parent_run.json"

try:
    from hydra.experimental.callback import Callback
except ImportError:  # pragma: no cover
    Callback = object


def sweep_parent_run() -> str | None:
    """The sweep's parent run id: from the environment (local launchers) or, where the
    environment does not travel (remote launchers), from ``<sweep dir>/parent_run.json``."""
    if os.environ.get(PARENT_ENV):
        return os.environ[PARENT_ENV]
    try:
        from hydra.core.hydra_config import HydraConfig

        hc = HydraConfig.get()
    except (ImportError, ValueError):
        return None
    if str(hc.mode) != "RunMode.MULTIRUN":
        return None
    path = Path(hc.sweep.dir) / PARENT_FILE
    if path.is_file():
        return json.loads(path.read_text())["run_id"]
    return None


def command_line() -> str | None:
    """The command that runs this job: ``python -m oca_bench``, its overrides and the
    ``hydra.searchpath`` it needs (from Hydra; None when composed in-process)."""
    try:
        from hydra.core.hydra_config import HydraConfig

        overrides = HydraConfig.get().overrides
        task = list(overrides.task)
        search = [o for o in overrides.hydra if str(o).startswith("hydra.searchpath=")]
    except (ImportError, ValueError):
        return None
    return " ".join(["python -m oca_bench", *task, *search])


def _tracker(config) -> Tracker:
    return Tracker(config.tracking.uri, config.tracking.artifact_root, str(config.experiment.name))


class MultirunCallback(Callback):
    """Creates the store, the experiment and the sweep's parent run once, in the launching
    process, before any job starts; regenerates the sweep's tables when it ends."""

    def on_multirun_start(self, config, **kwargs) -> None:
        from omegaconf import OmegaConf

        if config.get("experiment") is None:
            return
        name = str(config.experiment.name)
        tracker = _tracker(config)
        sweep_dir = Path(config.hydra.sweep.dir)
        overrides = list(config.hydra.overrides.task)
        parent = tracker.create_run(
            f"{name} sweep",
            {
                TAG + "kind": "table",
                TAG + "experiment": name,
                TAG + "sweep_dir": str(sweep_dir),
                TAG + "overrides": " ".join(overrides)[:5000],
                TAG + "command": " ".join(["python -m oca_bench -m", *overrides])[:5000],
                TAG + "git": git_revision(),
                TAG + "recipe": config.get("recipe"),  # None: no tag
            },
        )
        os.environ[PARENT_ENV] = parent
        sweep_dir.mkdir(parents=True, exist_ok=True)
        (sweep_dir / PARENT_FILE).write_text(json.dumps({"run_id": parent, "uri": tracker.uri}))
        tracker.log_dict(
            parent,
            OmegaConf.to_container(config.hydra.sweeper, resolve=False) or {},
            "config/sweeper.json",
        )
        log.info("MLflow parent run %s for the sweep of %s", parent, name)

    def on_job_end(self, config, job_return, **kwargs) -> None:
        """A failed sweep job fails the sweep's parent run (with the job and its error as the
        reason): Hydra stops the sweep there, so ``on_multirun_end`` never comes."""
        from hydra.core.utils import JobStatus

        parent = os.environ.get(PARENT_ENV)
        if not parent or config.get("experiment") is None:
            return
        if getattr(job_return, "status", None) != JobStatus.FAILED:
            return
        err = getattr(job_return, "_return_value", None)
        try:
            from hydra.core.hydra_config import HydraConfig

            num = HydraConfig.get().job.num
        except (ImportError, ValueError):
            num = "?"
        tracker = _tracker(config)
        reason = f"sweep job {num} failed: {type(err).__name__}: {err}"
        kind = "KILLED" if isinstance(err, KeyboardInterrupt) else "FAILED"
        if tracker.status(parent) == "RUNNING":
            tracker.end_run(parent, kind, reason)

    def on_multirun_end(self, config, **kwargs) -> None:
        parent = os.environ.pop(PARENT_ENV, None)
        if not parent or config.get("experiment") is None:
            return
        from oca_bench.tables import regenerate

        tracker = _tracker(config)
        try:
            text = regenerate(tracker, parent, list(config.experiment.tables))
            if text:
                print(text)
            if tracker.status(parent) == "RUNNING":  # a failed job already ended it
                tracker.end_run(parent, "FINISHED")
        except Exception as e:  # noqa: BLE001 - report, mark, re-raise
            tracker.end_run(parent, "FAILED", f"table regeneration failed: {e}")
            raise
        except BaseException:
            tracker.end_run(parent, "KILLED", "interrupted")
            raise


__all__ = ["PARENT_ENV", "PARENT_FILE", "MultirunCallback", "command_line", "sweep_parent_run"]
