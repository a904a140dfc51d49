"""Reading an MLflow store that already exists, without creating anything: open it
(:func:`open_store`: absent or unreadable SQLite files are a :class:`StoreError`), look up an
experiment (:func:`open_experiment`, :class:`ExperimentReader`) and pick its newest finished
parent run with evaluations (:func:`pick_parent`). :func:`store_problem` says what is wrong with
a store's SQLite file."""

from __future__ import annotations

from collections import Counter

from oca_bench.tracking.sqlite import store_problem
from oca_bench.tracking.tracker import (
    ARTIFACTS_DIR,
    PARENT_TAG,
    TAG,
    Tracker,
    repoint_moved_store,
    sqlite_path,
)


class StoreError(Exception):
    """Nothing to read where the command points (no store, no such experiment or run); ``str()``
    is the one-line message."""


class ExperimentReader(Tracker):
    """A :class:`~oca_bench.tracking.tracker.Tracker` over an MLflow experiment that already exists,
    looked up by name: making one creates nothing (no store, folder, lock file or experiment),
    unlike ``Tracker(...)``, which creates its experiment. Its writing methods still work (the
    table CLI's ``--log``)."""

    def __init__(self, client, uri: str, experiment):  # not Tracker.__init__: it creates
        self.client, self.uri, self.artifact_root = client, uri, None
        self.experiment_name, self.experiment_id = experiment.name, experiment.experiment_id
        self.extra_tags, self._artifact_dirs = {}, {}  # what Tracker.__init__ starts empty


def store_experiments(client) -> list[str]:
    """The names of the (active) experiments in a store, MLflow's own ``Default`` left out."""
    return sorted(e.name for e in client.search_experiments() if e.name != "Default")


def open_store(uri: str):
    """An ``MlflowClient`` on an existing store; :class:`StoreError` when a SQLite store's file
    is absent (reading never creates one) or SQLite cannot read it (a corrupt ``mlflow.db``,
    :func:`oca_bench.tracking.sqlite.store_problem`)."""
    from mlflow.tracking import MlflowClient

    db = sqlite_path(uri)
    if db is not None and not db.is_file():
        raise StoreError(f"no MLflow store at {uri}")
    problem = store_problem(db) if db is not None else None
    if problem:
        raise StoreError(problem)
    if db is not None:  # a moved or copied outputs folder: its runs' artifacts are here
        repoint_moved_store(db, db.resolve().parent / ARTIFACTS_DIR)
    return MlflowClient(tracking_uri=uri)


def open_experiment(client, uri: str, name: str) -> ExperimentReader:
    """The MLflow experiment ``name`` of the store (``get_experiment_by_name``, never created);
    :class:`StoreError` listing the store's experiments when it is not there."""
    exp = client.get_experiment_by_name(name)
    if exp is None or exp.lifecycle_stage != "active":
        there = ", ".join(store_experiments(client)) or "none"
        raise StoreError(f"no MLflow experiment {name!r} in {uri} (experiments there: {there})")
    return ExperimentReader(client, uri, exp)


def check_run(run) -> str | None:
    """What makes a parent run a pipeline check rather than a measurement: ``"debug=<name>"``
    (a ``debug=`` run: shortened training) or ``"scale=smoke"`` (tiny models); None for a
    measurement. Read from its ``oca_bench.debug`` / ``oca_bench.scale`` tags (a sweep's parent:
    its ``scale`` param)."""
    return check_of(run.data.tags, run.data.params)


def check_of(tags: dict, params: dict | None = None) -> str | None:
    """:func:`check_run` from a parent run's ``tags`` (and ``params``)."""
    if tags.get(TAG + "debug"):
        return f"debug={tags[TAG + 'debug']}"
    if scale_of(tags, params) == "smoke":
        return "scale=smoke"
    return None


def scale_of(tags: dict, params: dict | None = None) -> str | None:
    """A parent run's scale: its ``oca_bench.scale`` tag, else its ``scale`` param (sweep
    parents before they were tagged); None where it has neither."""
    return tags.get(TAG + "scale") or (params or {}).get("scale")


def prefer_measurements(runs: list) -> list:
    """``runs`` (newest first) with the measurements first and the pipeline checks
    (:func:`check_run`) after them, each group in its order."""
    return [r for r in runs if check_run(r) is None] + [r for r in runs if check_run(r)]


def pick_parent(reader: ExperimentReader):
    """The newest FINISHED parent (table) run of the experiment that has at least one evaluation
    (a ``kind=eval`` child, or reused evaluations listed in its ``cells/*.json``): a newer
    parent still RUNNING, FAILED or KILLED, or one without evaluations, is passed over; a
    measurement is taken before any newer pipeline check (a ``debug=`` or ``scale=smoke`` run,
    :func:`check_run`), which is picked only where the experiment has nothing else."""
    parents = reader.search({TAG + "kind": "table"})
    with_evals = {r.data.tags.get(PARENT_TAG) for r in reader.search({TAG + "kind": "eval"})}
    for r in prefer_measurements(parents):
        if r.info.status != "FINISHED":
            continue
        if r.info.run_id in with_evals or reader.list_artifacts(r.info.run_id, "cells"):
            return r
    states = Counter(r.info.status for r in parents)
    seen = ", ".join(f"{n} {s}" for s, n in sorted(states.items())) or "none"
    raise StoreError(
        f"experiment {reader.experiment_name!r} in {reader.uri} has no FINISHED parent run with "
        f"evaluations (parent runs: {seen}); pick one with --run-id"
    )
