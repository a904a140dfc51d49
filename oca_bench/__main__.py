"""``python -m oca_bench experiment=NAME [scale=NAME] [overrides]``: the Hydra app.

``experiment=NAME`` and ``+experiment=NAME`` are the same (:func:`oca_bench.preflight.
experiment_spelling`). ``--help`` lists the experiments, scales, recipes and debug options, with
examples and where the outputs go (``hydra.help`` in conf/hydra/default.yaml; ``--hydra-help``
is Hydra's own); ``--cfg job`` prints the composed config; see README.md for the experiments.

Usage errors (an unknown group option, key or choice, a value of the wrong type or out of range,
an override that does not parse) are one line on stderr, ``error: <message>``, and exit status
2, before anything is generated, trained or logged: :func:`oca_bench.preflight.preflight`
composes the config of every job the command would run (each job of a sweep, too) and
validates it (:mod:`oca_bench.validate`) before Hydra starts; each job validates its own config
again.

A user's own configs (a sixth baseline's ``baseline/<name>.yaml``, an experiment) are found with
``hydra.searchpath=[file:///their/conf]``; the adapter itself through the entry point group
``oca_bench.baselines`` (see ``oca_bench.models.baselines.base``).
"""

from __future__ import annotations

import sys
from typing import NoReturn

import hydra
from omegaconf import DictConfig

from oca_bench.options import command_line_search_path, searching
from oca_bench.preflight import experiment_spelling, preflight
from oca_bench.validate import UsageError, available, validate


def _check_experiment_arg(argv: list[str]) -> None:
    """A clear message for ``+experiment=typo`` before Hydra's own composition error; the
    experiments are those of the command line's search path (``hydra.searchpath=[...]``,
    ``--config-dir``)."""
    with searching(command_line_search_path(argv, config_dir=_config_dir(argv))):
        known = None
        for a in argv:
            if a.split("=", 1)[0].lstrip("+~") == "experiment" and "=" in a:
                name = a.split("=", 1)[1]
                if not name or "," in name or "(" in name:
                    continue
                known = known or available("experiment")
                if name not in known:
                    _fail(f"unknown experiment {name!r}; known: {', '.join(known)}")


def _config_dir(argv: list[str]) -> str | None:
    """The value of Hydra's ``--config-dir`` / ``-cd`` flag, if given."""
    for i, a in enumerate(argv):
        if a in ("--config-dir", "-cd") and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--config-dir="):
            return a.split("=", 1)[1]
    return None


def _flags_first(argv: list[str]) -> list[str]:
    """Hydra's argparse cannot take overrides on both sides of ``-m``; move the multirun flag
    to the front so that ``+experiment=ablation -m oca.T=1,2,3`` works as documented."""
    flags = [a for a in argv if a in ("-m", "--multirun")]
    return flags + [a for a in argv if a not in ("-m", "--multirun")]


def _fail(message: object) -> NoReturn:
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


# ---------------------------------------------------------------------------- the app


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig):
    from tqdm.contrib.logging import logging_redirect_tqdm

    try:
        validate(cfg)  # again in the job: it may run elsewhere (launchers), or skip preflight
        from oca_bench.experiment import run_experiment

        # log lines print above the progress bars (pairs, stages, cells), never into them
        with logging_redirect_tqdm():
            summary = run_experiment(cfg)
    except UsageError as e:
        _fail(e)
    failed = [n for n, r in summary["cells"].items() if r["status"] == "failed"]
    return {"failed": failed, "parent_run_id": summary["parent_run_id"]}


if __name__ == "__main__":
    _check_experiment_arg(sys.argv[1:])
    sys.argv[1:] = experiment_spelling(_flags_first(sys.argv[1:]))
    try:
        preflight(sys.argv[1:])
    except UsageError as e:
        _fail(e)
    main()
