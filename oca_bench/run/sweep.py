"""Hydra sweeps and MLflow: the sweep's parent run, made once, found by every job.

- :class:`MultirunCallback` (``conf/hydra/default.yaml``, ``hydra.callbacks.mlflow_parent``): in
  the launching process, before any job starts, creates the store, the MLflow experiment and the
  sweep's parent run (tags ``oca_bench.kind = table``, ``.experiment``, ``.sweep_dir``,
  ``.overrides``, ``.command``, ``.git``, ``.recipe`` where the config sets ``recipe``); a failed
  job fails it; at the end it regenerates the sweep's tables
  (:func:`oca_bench.report.tables.regenerate`)
  on it and ends it: each job's runs, as its ``cells/<hash>.json`` record lists them, are a
  row group of their own (the ``job`` column, named by the job's swept values).
- The parent's id travels to the jobs in :data:`PARENT_ENV` (never ``MLFLOW_RUN_ID``, which would
  hijack fluent calls) and in ``<sweep dir>/`` :data:`PARENT_FILE` (``{"run_id", "uri"}``) for
  remote launchers, where the environment does not travel: :func:`sweep_parent_run` reads it
  back in a job (None outside a sweep).
- :func:`command_line`: the command that runs this job (``python -m oca_bench`` + overrides);
  :func:`job_overrides`: its overrides; :func:`parse_overrides`: ``(key, value, is_sweep)``.
- The keys a sweep varies (:func:`sweep_keys`: its command line's sweep overrides and
  ``hydra.sweeper.params``) travel to the jobs in ``parent_run.json`` (``"swept"``) and in
  :data:`SWEPT_ENV`; jobs name their runs by them (``eval matr+oca T=1 @seven_scenes``).
- The sweep's parent run is named ``<experiment> sweep scale=.. seed=.. <swept>``, holds the
  overrides (``override.<key>``), the sweeper's grid (``sweep.<key>``) and the main settings as
  params, and, when the sweep ends, the regenerated tables as its description.

- A search (``hparams_search=NAME``, conf/hparams_search/: Hydra's Optuna sweeper and the config's
  ``optimized_metric``): each trial is a job of the sweep; :func:`trial_objective` is what the
  job returns to the sweeper (the mean of ``optimized_metric`` over the job's eval runs, also
  logged on them as ``search/objective`` with the tag ``oca_bench.trial``), and at the end
  :meth:`MultirunCallback.on_multirun_end` gives the parent the best trial instead of tables
  (:func:`publish_search`).

In: the composed config (a DictConfig with its ``hydra`` node, as Hydra hands it to callbacks).
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

from oca_bench.tracking.names import parent_run_name, parse_overrides
from oca_bench.tracking.tracker import TAG, Tracker, git_revision

log = logging.getLogger(__name__)

PARENT_ENV = "OCA_BENCH_PARENT_RUN_ID"
SWEPT_ENV = "OCA_BENCH_SWEPT_KEYS"  # JSON list of the keys the sweep varies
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


def _hydra_config():
    try:
        from hydra.core.hydra_config import HydraConfig

        return HydraConfig.get()
    except (ImportError, ValueError):
        return None


def sweep_keys() -> list[str]:
    """The keys this job's sweep varies (``oca.T``, ...; as :func:`parse_overrides` names
    them): from ``<sweep dir>/parent_run.json`` or, failing that, the environment; [] outside a
    sweep."""
    hc = _hydra_config()
    if hc is not None and str(hc.mode) == "RunMode.MULTIRUN":
        path = Path(hc.sweep.dir) / PARENT_FILE
        if path.is_file():
            return list(json.loads(path.read_text()).get("swept", []))
    return list(json.loads(os.environ.get(SWEPT_ENV) or "[]"))


def job_overrides() -> list[str]:
    """This job's task overrides as Hydra hands them over (``["oca.T=1", ...]``; [] when the
    config was composed in-process)."""
    hc = _hydra_config()
    return [] if hc is None else [str(o) for o in hc.overrides.task]


def command_line(module: str = "oca_bench") -> str | None:
    """The command that runs this job: ``python -m <module>``, its overrides and the
    ``hydra.searchpath`` it needs (from Hydra; None when composed in-process)."""
    try:
        from hydra.core.hydra_config import HydraConfig

        overrides = HydraConfig.get().overrides
        task = list(overrides.task)
        search = [o for o in overrides.hydra if str(o).startswith("hydra.searchpath=")]
    except (ImportError, ValueError):
        return None
    return " ".join([f"python -m {module}", *task, *search])


def _tracker(config, description: str | None = None) -> Tracker:
    tracker = Tracker(
        config.tracking.uri,
        config.tracking.artifact_root,
        str(config.experiment.name),
        description=description,
    )
    tracker.label_runs(config.get("tags"))
    return tracker


def param_key(key: str) -> str:
    """A config key as an MLflow param name (``data@source`` -> ``data_source``)."""
    return "".join(c if c.isalnum() or c in "_-. /:" else "_" for c in key)


def override_params(overrides) -> dict:
    """``override.<key>`` params of command-line ``(key, value)`` overrides, without ``tags``
    (the runs' labels: a tag, never a param)."""
    return {f"override.{param_key(k)}": v for k, v in overrides if k.lstrip("+~") != "tags"}


OBJECTIVE = "search/objective"  # each trial's eval runs and, by trial, the search's parent
BEST = "search/best_value"  # the parent's: the best trial's objective
TRIAL_TAG = TAG + "trial"  # the trial (the Hydra job number) of an eval run


def _job_number() -> int:
    hc = _hydra_config()
    return int(hc.job.num) if hc is not None and hc.job.get("num") is not None else 0


def trial_objective(config, summary: dict) -> float:
    """What one trial of a search returns to the sweeper: the mean of ``optimized_metric``
    (``val/RR``) over the eval runs of the job's cells (``summary``: the experiment's), nan
    where none has it (a failed cell; the sweeper counts the trial failed). Each eval run gets
    it as :data:`OBJECTIVE` and the tag :data:`TRIAL_TAG`; the sweep's parent gets it at the
    trial's step."""
    import math

    metric, trial = str(config.optimized_metric), _job_number()
    tracker = _tracker(config)
    values = []
    for name, cell in summary["cells"].items():
        run_id = cell.get("run_id")
        value = tracker.client.get_run(run_id).data.metrics.get(metric) if run_id else None
        if value is None:
            log.warning("trial %d: cell %s has no %s (%s)", trial, name, metric, cell["status"])
            continue
        values.append(float(value))
        tracker.client.set_tag(run_id, TRIAL_TAG, str(trial))
        tracker.log_metrics(run_id, {OBJECTIVE: float(value)})
    objective = sum(values) / len(values) if values else math.nan
    if values:
        tracker.log_metrics(summary["parent_run_id"], {OBJECTIVE: objective}, step=trial)
    log.info("trial %d: %s = %s", trial, metric, objective)
    return objective


def publish_search(tracker: Tracker, parent: str, sweep_dir: Path, metric: str) -> str:
    """The end of a search's parent run: the sweeper's best trial
    (``optimization_results.yaml`` of ``sweep_dir``) as params ``best.<key>`` and the metric
    :data:`BEST`, a markdown table of the trials (their eval runs: trial, swept values,
    objective) as its description, printed with the best parameters; returns that text."""
    from omegaconf import OmegaConf

    results = sweep_dir / "optimization_results.yaml"
    best = OmegaConf.to_container(OmegaConf.load(results)) if results.is_file() else {}
    params = best.get("best_params") or {}
    runs = [
        r
        for r in tracker.search({TAG + "kind": "eval", "mlflow.parentRunId": parent})
        if TRIAL_TAG in r.data.tags
    ]
    runs.sort(key=lambda r: int(r.data.tags[TRIAL_TAG]))
    keys = list(params) or sorted({k for r in runs for k in r.data.params if k.startswith("oca.")})
    rows = [
        f"| {r.data.tags[TRIAL_TAG]} | "
        + " | ".join(str(r.data.params.get(k, "")) for k in keys)
        + f" | {r.data.metrics.get(OBJECTIVE, float('nan')):.4f} |"
        for r in runs
    ]
    head = f"| trial | {' | '.join(keys)} | {metric} |"
    table = "\n".join([head, "|" + "---|" * (len(keys) + 2), *rows])
    line = f"best parameters: {params} ({metric} = {best.get('best_value')})"
    if params:
        tracker.log_new_params(parent, {f"best.{param_key(k)}": v for k, v in params.items()})
    if best.get("best_value") is not None:
        tracker.log_metrics(parent, {BEST: float(best["best_value"])})
        tracker.log_dict(parent, best, "search/optimization_results.json")
    text = f"**Search**: {len(runs)} trial(s), maximising {metric}; {line}\n\n{table}"
    log.info("search: %s", line)
    print(text)
    return text


class MultirunCallback(Callback):
    """Creates the store, the experiment and the sweep's parent run once, in the launching
    process, before any job starts; regenerates the sweep's tables when it ends."""

    def on_multirun_start(self, config, **kwargs) -> None:
        from omegaconf import OmegaConf

        from oca_bench.run.run_info import experiment_description, parent_settings

        if config.get("experiment") is None:
            return
        name = str(config.experiment.name)
        sweep_dir = Path(config.hydra.sweep.dir)
        overrides = list(config.hydra.overrides.task)
        grid = {str(k): str(v) for k, v in (config.hydra.sweeper.get("params") or {}).items()}
        given = parse_overrides(overrides)
        from_file = parse_overrides(f"{k}={v}" for k, v in grid.items())
        swept = {k: v for k, v, sweeps in [*from_file, *given] if sweeps}  # command line wins
        tracker = _tracker(config, experiment_description(config, swept))
        tracker.close_stale_runs()  # what a killed earlier command left RUNNING
        seeds = config.experiment.get("seeds") or [config.seed]
        named = {k: v for k, v, _ in from_file} | {k: v for k, v, _ in given}
        run_name = parent_run_name(name, str(config.scale.name), seeds, named.items(), sweep=True)
        parent = tracker.create_run(
            run_name,
            {
                TAG + "kind": "table",
                TAG + "experiment": name,
                TAG + "sweep_dir": str(sweep_dir),
                TAG + "overrides": " ".join(overrides)[:5000],
                TAG + "command": " ".join(["python -m oca_bench -m", *overrides])[:5000],
                TAG + "git": git_revision(),
                TAG + "scale": str(config.scale.name),
                TAG + "recipe": config.get("recipe"),  # None: no tag
                TAG + "debug": config.debug.get("name"),
                TAG + "debug_note": config.debug.get("note"),
            },
        )
        os.environ[PARENT_ENV] = parent
        os.environ[SWEPT_ENV] = json.dumps(list(swept))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        (sweep_dir / PARENT_FILE).write_text(
            json.dumps({"run_id": parent, "uri": tracker.uri, "swept": list(swept)})
        )
        params = override_params((k, v) for k, v, _ in given)
        params.update({f"sweep.{param_key(k)}": v for k, v, _ in from_file})
        settings = parent_settings(config)
        settings.update({k: v for k, v in swept.items() if k in settings})  # the grid, not 3
        tracker.log_new_params(parent, {**params, **settings})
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
        swept = json.loads(os.environ.pop(SWEPT_ENV, None) or "[]")
        if not parent or config.get("experiment") is None:
            return
        from oca_bench.report.paper import tables_sweeping
        from oca_bench.run.run_info import finish_parent, publish_tables, table_options

        if config.get("optimized_metric") is not None:  # a search: its best trial, no table
            tracker = _tracker(config)
            with tracker.lifecycle(parent, failure="search summary failed: ", finish=False):
                running = tracker.status(parent) == "RUNNING"  # a failed job already ended it
                text = publish_search(
                    tracker, parent, Path(config.hydra.sweep.dir), str(config.optimized_metric)
                )
                print(finish_parent(tracker, parent, text, end=running))
            return
        # an experiment without tables of its own (ablation) swept by hand: the ablation
        # tables of the parameters it swept (-m oca.T=1,3 -> ablation_T)
        tables = list(config.experiment.tables) or tables_sweeping(swept)
        tracker = _tracker(config)
        with tracker.lifecycle(parent, failure="table regeneration failed: ", finish=False):
            running = tracker.status(parent) == "RUNNING"  # a failed job already ended it
            publish_tables(
                tracker,
                parent,
                tables,
                end=running,
                **table_options(config),
            )


__all__ = [
    "PARENT_ENV",
    "PARENT_FILE",
    "publish_search",
    "trial_objective",
    "SWEPT_ENV",
    "MultirunCallback",
    "command_line",
    "job_overrides",
    "override_params",
    "parse_overrides",
    "sweep_keys",
    "sweep_parent_run",
]
