"""What a run prints: our own log lines, the progress bars and the table, not the libraries'
boilerplate.

:func:`quiet_libraries` silences, for this process, what Lightning, PyTorch and MLflow print on
every ``Trainer`` / artifact call and that says nothing about the run: Lightning's "GPU
available" / "TPU available" lines and its litlogger tip, "`Trainer.fit` stopped", the warnings
that there is no validation loader or fewer batches than the logging interval, torch's
``LeafSpec`` deprecation, and MLflow's "Downloading artifacts" progress bars. Warnings and errors
of those libraries still show. :func:`where_to_look` is the closing line of a run: the store, the
experiment, the parent run and the command that opens the dashboard on it.
"""

from __future__ import annotations

import logging
import os
import warnings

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
)


def quiet_libraries() -> None:
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    for name in _INFO_LOGGERS:
        logging.getLogger(name).setLevel(logging.WARNING)
    for pattern in _WARNINGS:
        warnings.filterwarnings("ignore", message=pattern)


def where_to_look(uri: str, experiment: str, experiment_id: str, parent_run_id: str) -> str:
    """One line: where the results are and how to open them."""
    outputs = ""
    if uri.startswith("sqlite:///"):
        outputs = f" OUT={os.path.dirname(uri[len('sqlite:///') :])}"
    return (
        f"results: MLflow {uri}, experiment {experiment!r}, parent run {parent_run_id}; "
        f"open with `make ui{outputs}` -> "
        f"http://127.0.0.1:5000/#/experiments/{experiment_id}/runs/{parent_run_id}"
    )
