"""What a run prints: our own log lines, the progress bars and the table, not the libraries'
boilerplate.

:func:`quiet_libraries` silences, for this process, what Lightning, PyTorch and MLflow print on
every ``Trainer`` / artifact call and that says nothing about the run: Lightning's "GPU
available" / "TPU available" lines and its litlogger tip, "`Trainer.fit` stopped", the warnings
that there is no validation loader or fewer batches than the logging interval, torch's
``LeafSpec`` deprecation, and MLflow's "Downloading artifacts" progress bars. Warnings and errors
of those libraries still show. :func:`where_to_look` is the close of a run: the parent run's page,
then the store, the experiment, the parent run, the command that opens the dashboard and, last,
the URL of the evaluation runs' view.

The dashboard's URLs (MLflow 3.18's UI, a hash router; checked in its bundled JS,
``mlflow/server/js/build/static/js``):

- ``#/experiments/<id>/runs`` is the runs page; ``?workflowType=machine_learning`` shows it as
  "Model training" (the UI's workflow switch defaults to GenAI and, in 3.18, decides an
  experiment's kind over its ``mlflow.experimentKind`` tag);
- search facets travel as query parameters (``searchFilter``, ``orderByKey``, ``orderByAsc``,
  ``startTime``, ``lifecycleFilter``, ``modelVersionFilter``, ``datasetsFilter``); the shown
  columns (``selectedColumns``) do not: they are UI state, kept by the browser or by a saved
  view, the experiment tag ``mlflow.sharedViewState.<id>`` = ``{name, createdAt, updatedAt,
  state: JSON of facets + UI state}``, opened with ``?viewStateShareKey=<id>`` (ignored when a
  facet parameter is in the URL too). :func:`eval_view_state` is the view of our evaluation
  runs, :func:`runs_view_url` the URL that opens it.
- Column keys are ``attributes.`Run Name```, ``metrics.`test/RR```, ``tags.`method```, ...
"""

from __future__ import annotations

import logging
import os
import warnings
from urllib.parse import urlencode

# INFO of these loggers is per-Trainer boilerplate; their warnings still show
_INFO_LOGGERS = (
    "lightning.pytorch.utilities.rank_zero",
    "lightning.fabric.utilities.rank_zero",
    "lightning.pytorch.accelerators.cuda",
)
_WARNINGS = (
    r".*`isinstance\(treespec, LeafSpec\)` is deprecated.*",
    r"You defined a `validation_step` but have no `val_dataloader`.*",
    r"The number of training batches \(\d+\) is smaller than the logging interval.*",
    r".*does not have many workers which may be a bottleneck.*",
    r"You requested to overfit but enabled train dataloader shuffling.*",  # debug=overfit
    # a data root (a local path) is also a valid URI of other sources; ours are local
    r"The specified dataset source can be interpreted in multiple ways.*",
)


def quiet_libraries() -> None:
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    for name in _INFO_LOGGERS:
        logging.getLogger(name).setLevel(logging.WARNING)
    for pattern in _WARNINGS:
        warnings.filterwarnings("ignore", message=pattern)


# the dashboard `make ui` serves: port OCA_BENCH_UI_PORT (default 5000; `make ui` reads it too)
UI_PORT = os.environ.get("OCA_BENCH_UI_PORT") or "5000"
UI = f"http://127.0.0.1:{UI_PORT}"
WORKFLOW = {"workflowType": "machine_learning"}
EVAL_FILTER = "tags.\"oca_bench.kind\" = 'eval'"
EVAL_ORDER = "metrics.`test/RR`"
EVAL_VIEW_ID = "oca_bench-evals"
EVAL_VIEW_NAME = "oca_bench: evaluation runs"
EVAL_METRICS = ("IR", "RR", "FMR", "RRE", "RTE", "PIR", "time_s")
EVAL_TAGS = ("method", "target", "swept", "seed", "scale")
RUN_NAME_COLUMN = "attributes.`Run Name`"


def eval_view_state() -> dict:
    """The runs page's state for our evaluation runs: filtered to ``oca_bench.kind = eval``,
    sorted by RR (best first), with the columns method, target, swept values, seed, scale,
    the test metrics, the dataset and the git commit."""
    return {
        "searchFilter": EVAL_FILTER,
        "orderByKey": EVAL_ORDER,
        "orderByAsc": False,
        "startTime": "ALL",
        "lifecycleFilter": "Active",
        "modelVersionFilter": "All Runs",
        "datasetsFilter": [],
        "selectedColumns": [
            *(f"tags.`{t}`" for t in EVAL_TAGS),
            *(f"metrics.`test/{m}`" for m in EVAL_METRICS),
            "attributes.`Dataset`",
            "attributes.`Version`",
        ],
        # widths apply to the columns listed in columnOrder: the run name, wide enough to read
        "columnOrder": [RUN_NAME_COLUMN],
        "columnWidths": {RUN_NAME_COLUMN: 340},
    }


def runs_view_url(experiment_id: str, view_id: str = EVAL_VIEW_ID, ui: str = UI) -> str:
    """The runs page of ``experiment_id`` opened on its saved view ``view_id``."""
    query = urlencode({"viewStateShareKey": view_id, **WORKFLOW})
    return f"{ui}/#/experiments/{experiment_id}/runs?{query}"


def run_url(experiment_id: str, run_id: str, ui: str = UI) -> str:
    return f"{ui}/#/experiments/{experiment_id}/runs/{run_id}?{urlencode(WORKFLOW)}"


def where_to_look(
    uri: str,
    experiment: str,
    experiment_id: str,
    parent_run_id: str,
    runs_url: str | None = None,
) -> str:
    """Where the results are and how to open them. The last line is the store, the experiment,
    the parent run and the `make ui` command, then the URL to open: ``runs_url`` (the
    evaluation runs' view) where given, with a line before it for the parent run's page; else
    the parent run's page."""
    outputs = ""
    if uri.startswith("sqlite:///"):
        outputs = f" OUT={os.path.dirname(uri[len('sqlite:///') :])}"
    parent = run_url(experiment_id, parent_run_id)
    last = (
        f"results: MLflow {uri}, experiment {experiment!r}, parent run {parent_run_id}; "
        f"open with `make ui{outputs}` -> "
    )
    if runs_url is None:
        return last + parent
    return (
        f"parent run (the tables, the settings): {parent}\n"
        f"{last}{runs_url} (evaluation runs, {EVAL_FILTER}, metric columns)"
    )
