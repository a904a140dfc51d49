"""``python -m oca_bench.evaluate ckpt_path=PATH|RUN_ID|STAGE_KEY [overrides]``: the eval-only
Hydra app (like lightning-hydra-template's eval.py), composed from ``conf/evaluate.yaml`` (the
groups of ``conf/config.yaml``: scale, recipe, data@target, oca, trainer, tracking, paths,
hydra).

It evaluates one trained checkpoint, trains nothing (:mod:`oca_bench.run.evaluate`): a stage
key of ``<paths.cache>/stages``, an MLflow train run id, a ``model.pt`` path, or a foreign
checkpoint with ``ckpt_format=matr_official``; as ``variants=[...]`` (default: the
checkpoint's own) on ``data@target=OPTION`` (default: the test split of the data it was
trained on). Results land in the MLflow experiment ``evaluate`` (a parent run with the table,
one eval run per variant and target) and the evaluation cache.

Usage errors (a bad value or key, a ``ckpt_path`` that names nothing, a checkpoint that does
not fit the composed model) are one line on stderr, ``error: <message>``, and exit status 2,
as for ``python -m oca_bench`` (:mod:`oca_bench.__main__`, whose helpers this reuses).
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from oca_bench.__main__ import run_command, run_job

CONFIG_NAME = "evaluate"


def _evaluate(cfg: DictConfig) -> dict:
    from oca_bench.run.evaluate import run_evaluate

    return run_evaluate(cfg)


@hydra.main(version_base="1.3", config_path="conf", config_name=CONFIG_NAME)
def main(cfg: DictConfig):
    summary = run_job(cfg, _evaluate)
    failed = [n for n, r in summary["cells"].items() if r["status"] == "failed"]
    if failed:
        sys.exit(1)
    return {"failed": failed, "parent_run_id": summary["parent_run_id"]}


def _command() -> None:
    """Preflight (one line, exit 2, for a usage error), then the Hydra app; Ctrl-C or SIGTERM
    is one line and exit 1 (:func:`oca_bench.__main__.run_command`)."""
    run_command(main, config_name=CONFIG_NAME)


if __name__ == "__main__":
    _command()
