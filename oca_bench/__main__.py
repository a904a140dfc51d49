"""``python -m oca_bench experiment=NAME [scale=NAME] [overrides]``: the Hydra app.

``experiment=NAME`` and ``+experiment=NAME`` are the same (:func:`oca_bench.config.preflight.
experiment_spelling`). ``--help`` lists the experiments, scales, recipes and debug options, with
examples and where the outputs go (``hydra.help`` in conf/hydra/default.yaml; ``--hydra-help``
is Hydra's own); ``--cfg job`` prints the composed config; see README.md for the experiments.

Usage errors (an unknown group option, key or choice, a value of the wrong type or out of range,
an override that does not parse) are one line on stderr, ``error: <message>``, and exit status
2, before anything is generated, trained or logged: :func:`oca_bench.config.preflight.preflight`
composes the config of every job the command would run (each job of a sweep, too) and
validates it (:mod:`oca_bench.config.schema`) before Hydra starts; each job validates its own config
again. The same check finds a data root that is not a folder and an MLflow store (``mlflow.db``)
SQLite cannot read (``validate(cfg, on_disk=True)``); a store found corrupt later in the run is
the same one-line error, naming the file.

Ctrl-C and SIGTERM are one line on stderr, ``interrupted (SIGTERM): the runs in progress are
marked KILLED; rerun the same command to resume``, and exit status 1
(:mod:`oca_bench.util.interrupts`). Each job first removes what killed runs left half-written in the
caches (``.tmp`` files and folders of processes that are gone, :func:`oca_bench.util.atomic.
sweep_stale_temps`), with a log line counting them.

A user's own configs (a sixth baseline's ``baseline/<name>.yaml``, an experiment) are found with
``hydra.searchpath=[file:///their/conf]``; the adapter itself through the entry point group
``oca_bench.baselines`` (see ``oca_bench.models.baselines.base``).
"""

from __future__ import annotations

import difflib
import logging
import sys
from typing import NoReturn

import hydra
from omegaconf import DictConfig

from oca_bench.config import compose_cache
from oca_bench.config.options import command_line_search_path, searching
from oca_bench.config.preflight import experiment_spelling, preflight
from oca_bench.config.schema import UsageError, available, validate
from oca_bench.tracking.sqlite import store_problem
from oca_bench.util.interrupts import interrupted_message, received, sigterm_interrupts

log = logging.getLogger("oca_bench")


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
                    close = difflib.get_close_matches(name, known, n=1)
                    hint = f"did you mean {close[0]!r}? " if close else ""
                    _fail(f"unknown experiment {name!r}; {hint}known: {', '.join(known)}")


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


def _interrupted(exc: BaseException) -> NoReturn:
    """Ctrl-C / SIGTERM: one line and exit status 1 (the runs were ended KILLED on the way)."""
    print(interrupted_message(exc), file=sys.stderr)
    sys.exit(1)


def _corrupt_store(exc: BaseException, uri: str) -> str | None:
    """The one-line message for an exception (or its cause) that is SQLite finding the store
    ``uri`` corrupt (``file is not a database``, ``database disk image is malformed``); None
    for anything else (a locked store, any other error)."""
    import sqlite3

    seen: set[int] = set()
    todo: list[BaseException | None] = [exc]
    while todo:
        e = todo.pop()
        if e is None or id(e) in seen:
            continue
        seen.add(id(e))
        if type(e) is sqlite3.DatabaseError:
            db = uri[len("sqlite:///") :] if uri.startswith("sqlite:///") else uri
            return store_problem(db) or f"{db}: the MLflow store is corrupt (SQLite: {e})"
        todo += [e.__cause__, e.__context__, getattr(e, "orig", None)]
    return None


def _sweep_temps(cfg: DictConfig) -> None:
    """Remove the stale temporary files and folders of killed runs in the caches."""
    from oca_bench.util.atomic import sweep_stale_temps

    folders = [cfg.paths.cache, cfg.paths.data]
    n = sweep_stale_temps(folders)
    if n:
        log.info(
            "removed %d stale temporary file(s) / folder(s) of killed runs under %s",
            n,
            ", ".join(str(f) for f in folders),
        )


# ---------------------------------------------------------------------------- the app


def run_job(cfg: DictConfig, run) -> dict:
    """One job of an app (this one or ``python -m oca_bench.evaluate``): validate its config
    (again in the job: it may run elsewhere, or skip preflight), clear what killed runs left
    half-written, and return ``run(cfg)`` with log lines printed above the progress bars, never
    into them. A usage error or a corrupt store is one line and exit 2."""
    from tqdm.contrib.logging import logging_redirect_tqdm

    try:
        validate(cfg, on_disk=True)
        _sweep_temps(cfg)
        with logging_redirect_tqdm():
            return run(cfg)
    except UsageError as e:
        _fail(e)
    except Exception as e:
        corrupt = _corrupt_store(e, str(cfg.tracking.uri))
        if corrupt is None:
            raise
        _fail(corrupt)


def run_command(main, config_name: str = "config", spelling=lambda argv: argv) -> None:
    """A command line: ``spelling`` of its arguments, preflight (one line, exit 2, for a usage
    error), then the Hydra app ``main``; Ctrl-C or SIGTERM anywhere in it is one line and exit
    1 (:func:`_interrupted`)."""
    compose_cache.install()  # preflight and Hydra compose the same defaults tree again
    try:
        with sigterm_interrupts():
            sys.argv[1:] = spelling(sys.argv[1:])
            try:
                preflight(sys.argv[1:], config_name=config_name)
            except UsageError as e:
                _fail(e)
            main()
    except KeyboardInterrupt as e:  # Ctrl-C, SIGTERM (oca_bench.util.interrupts)
        _interrupted(e)
    except SystemExit as e:
        # Lightning ends fit / test after an interrupt with SystemExit (1, or None for its
        # SIGTERMException): the interrupt still; a usage error (2) stays what it is
        if received() is not None and e.code != 2:
            _interrupted(e)
        raise


def _experiment(cfg: DictConfig) -> dict:
    from oca_bench.run.experiment import run_experiment

    summary = run_experiment(cfg)
    if cfg.get("optimized_metric") is not None:  # a trial of a search (conf/hparams_search/)
        from oca_bench.run.sweep import trial_objective

        summary["objective"] = trial_objective(cfg, summary)
    return summary


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig):
    """One job. A trial of a search (``optimized_metric`` set, ``hparams_search=NAME``)
    returns its objective, the float Hydra's Optuna sweeper maximises
    (:func:`oca_bench.run.sweep.trial_objective`); any other job its failed cells and parent
    run."""
    summary = run_job(cfg, _experiment)
    if "objective" in summary:
        return summary["objective"]
    failed = [n for n, r in summary["cells"].items() if r["status"] == "failed"]
    return {"failed": failed, "parent_run_id": summary["parent_run_id"]}


def _spelling(argv: list[str]) -> list[str]:
    _check_experiment_arg(argv)
    return experiment_spelling(_flags_first(argv))


def _command() -> None:
    """The command line (:func:`run_command` with this app and its spellings)."""
    run_command(main, spelling=_spelling)


if __name__ == "__main__":
    _command()
