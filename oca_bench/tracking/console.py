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

The dashboard (MLflow 3.18's UI, a hash router; checked in its bundled JS,
``mlflow/server/js/build/static/js``):

- ``#/experiments/<id>/runs`` is the runs page; ``?workflowType=machine_learning`` shows it as
  "Model training". Without that parameter the UI takes the browser's last choice of its
  GenAI / "Model training" switch (localStorage ``mlflow.workflowType_v1``, GenAI at first):
  3.18 decides an experiment's kind from that switch (its feature flag for it is always on) and
  never from the ``mlflow.experimentKind`` tag, and has no server flag for it, so no link the UI
  makes itself (the experiment list, the compare page) can be set from here. The URLs we print
  carry the parameter; one click on "Model training" in the sidebar sets the switch for good.
- search facets travel as query parameters (``searchFilter``, ``orderByKey``, ``orderByAsc``,
  ``startTime``, ``lifecycleFilter``, ``modelVersionFilter``, ``datasetsFilter``); the shown
  columns (``selectedColumns``) do not: they are UI state, kept by the browser or by a saved
  view, the experiment tag ``mlflow.sharedViewState.<id>`` = ``{name, createdAt, updatedAt,
  state: JSON of facets + UI state}``, opened with ``?viewStateShareKey=<id>`` (ignored when a
  facet parameter is in the URL too). :func:`eval_view_state` is the view of our evaluation
  runs, :func:`runs_view_url` the URL that opens it.
- Column keys are ``attributes.`Run Name```, ``metrics.`test/RR```, ``tags.`method```, ...;
  the table shows them in the order of the view's ``columnOrder`` (the run name and
  "Created" stay first), widths from ``columnWidths``. Metric cells show the value as logged:
  the runs table has no rounding setting (the compare page rounds to 3 digits).
- Charts plot the runs the view does not hide: ``runsHiddenMode`` ``FIRST_10_RUNS`` (the UI's
  default) hides all but the first 10, ``SHOW_ALL`` none.
- The compare page (``#/compare-runs?runs=...``) plots first the first metric the runs share,
  in the order the metrics were logged: :data:`LEAD_METRICS` are logged first
  (:meth:`oca_bench.tracking.tracker.Tracker.log_metrics`).
- A run's description shows its first 150 px, the rest under "Show more":
  :func:`parent_description` opens a parent's with :func:`glance`, the measured rows of its
  first table in a few columns.
"""

from __future__ import annotations

import logging
import os
import re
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


# The evaluation runs' columns, left to right: the saved view's selectedColumns and columnOrder
# (rule: who / which cell, then ours beside the paper's for RR, IR, then FMR; the rest after, so
# that the first eight fit a 1600 px screen; dataset and commit last)
EVAL_COLUMNS = (
    "tags.`method`",
    "tags.`target`",
    "tags.`seed`",
    "metrics.`test/RR`",
    "metrics.`paper/RR`",
    "metrics.`test/IR`",
    "metrics.`paper/IR`",
    "metrics.`test/FMR`",
    "tags.`swept`",
    "tags.`scale`",
    *(f"metrics.`test/{m}`" for m in EVAL_METRICS if m not in ("IR", "RR", "FMR")),
    "attributes.`Dataset`",
    "attributes.`Version`",
)
# columns the UI shows whatever the selection: after ours ("Created" stays beside the name)
UI_COLUMNS = ("runDateAndNestInfo", "duration")
# px; the rest keep the UI's 100 (rule: the longest label of the column reads whole)
EVAL_WIDTHS = {RUN_NAME_COLUMN: 250, "tags.`method`": 140, "tags.`target`": 110, "tags.`seed`": 70}
# an evaluation run logs these first: the compare page plots the first metric the runs share
LEAD_METRICS = ("test/RR", "paper/RR", "test/IR", "paper/IR", "test/FMR")


def eval_view_state() -> dict:
    """The runs page's state for our evaluation runs: filtered to ``oca_bench.kind = eval``,
    sorted by RR (best first), the columns :data:`EVAL_COLUMNS` in that order (method, target,
    seed, test/RR, paper/RR, test/IR, paper/IR, test/FMR, then swept, scale, the other test
    metrics, dataset, git commit) and every run in the charts (``runsHiddenMode`` SHOW_ALL)."""
    return {
        "searchFilter": EVAL_FILTER,
        "orderByKey": EVAL_ORDER,
        "orderByAsc": False,
        "startTime": "ALL",
        "lifecycleFilter": "Active",
        "modelVersionFilter": "All Runs",
        "datasetsFilter": [],
        "selectedColumns": list(EVAL_COLUMNS),
        "columnOrder": [RUN_NAME_COLUMN, *EVAL_COLUMNS, *UI_COLUMNS],
        "columnWidths": dict(EVAL_WIDTHS),
        "runsHiddenMode": "SHOW_ALL",
    }


# a column of the parent's table that the glance leaves to the full table below it
_FULL_ONLY = re.compile(r"^(status|pairs x seeds)$|paper|seeds$|MDE$| p$|p \(Holm\)$")


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def glance(markdown: str) -> str:
    """The rows that were run of the first table of ``markdown`` (a parent's tables, as
    :func:`oca_bench.report.render.to_markdown` writes them: ``### <label> (<name>): ...``,
    then a pipe table), in a table of their own a run's collapsed description shows: rows with
    a verdict first, the other rows that were run (status not ``missing``) after; the columns
    the label and the row name (``Table 1 (standard)``), ours with interval, the gains with
    interval and the verdict (not: status, pairs, the paper's numbers, seed ranges, MDE, p).
    "" when ``markdown`` has no such table."""
    lines = markdown.splitlines()
    heads = [i for i, x in enumerate(lines) if x.startswith("### ")]
    if not heads:
        return ""
    label = lines[heads[0]][4:].split(":", 1)[0].strip()
    rows = []
    for x in lines[heads[0] + 1 :]:
        if x.startswith("|"):
            rows.append(_cells(x))
        elif rows or x.startswith("### "):
            break
    if len(rows) < 3:
        return ""
    head, body = rows[0], [r for r in rows[2:] if len(r) == len(rows[0])]
    status = head.index("status") if "status" in head else None
    body = [r for r in body if status is None or r[status] != "missing"]
    verdict = head.index("verdict") if "verdict" in head else None
    body.sort(key=lambda r: verdict is None or not r[verdict])  # stable: verdict rows first
    keep = [i for i, h in enumerate(head) if i == 0 or not _FULL_ONLY.search(h)]
    if not body:
        return ""
    out = [[f"{label}: {head[0]}", *(head[i] for i in keep[1:])]]
    out += [[r[i] for i in keep] for r in body]
    md = ["| " + " | ".join(out[0]) + " |", "|" + "---|" * len(keep)]
    md += ["| " + " | ".join(r) + " |" for r in out[1:]]
    return "\n".join(md) + "\n"


def parent_description(text: str) -> str:
    """A parent run's description: :func:`glance` of its tables' markdown ``text`` (what the
    collapsed description shows), then ``text`` whole."""
    first = glance(text)
    return f"{first}\n{text}" if first else text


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
