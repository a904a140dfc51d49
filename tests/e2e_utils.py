"""Helpers for the end-to-end tests: compose a config, run the CLI, read the MLflow store."""

import contextlib
import io
import logging
import os
import runpy
import signal
import subprocess
import sys
import traceback
import warnings
from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from mlflow.tracking import MlflowClient

from oca_bench import CONF_DIR, REPO_ROOT

# one thread per process: smoke-scale tensors gain nothing from more, and parallel jobs
# (joblib) would oversubscribe the cores
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
FAST = ["scale=smoke", "trainer.enable_progress_bar=false"]
# Put before a fast run's own overrides (so a test that checks plots passes
# tracking.overlay_pairs=N or tracking.table_plots=true after it): no correspondence overlays
# and so no attention plots, about a quarter of a smoke experiment's time, and no table plots
# (~1 s a run); nothing a key or a number depends on
NO_OVERLAYS = ["tracking.overlay_pairs=0", "tracking.table_plots=false"]


def _fast_run(overrides) -> list:
    """``overrides`` of a fast end-to-end run (all of :data:`FAST` in it) after
    :data:`NO_OVERLAYS`; other overrides as they are."""
    overrides = list(overrides)
    return [*NO_OVERLAYS, *overrides] if all(f in overrides for f in FAST) else overrides


_BLANK: list[Path] = []  # an empty migrated store, made once per process
SHARED_DATA: list[Path] = []  # this process's folder of generated data (tests/conftest.py)


def blank_store(out: Path) -> None:
    """``out/mlflow.db``, where there is none yet, a copy of an empty store migrated once per
    process (MLflow migrates a new SQLite store in 3-6 s): for a run in a process of its own,
    which the in-process template of tests/conftest.py does not reach."""
    import shutil
    import tempfile

    if (out / "mlflow.db").exists():
        return
    if not _BLANK:
        import atexit

        folder = tempfile.mkdtemp(prefix="oca_blank_store_")
        atexit.register(shutil.rmtree, folder, ignore_errors=True)  # not left in /tmp
        db = Path(folder) / "mlflow.db"
        MlflowClient(f"sqlite:///{db}").search_experiments()
        _BLANK.append(db)
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(_BLANK[0], out / "mlflow.db")


def shared_data() -> list[str]:
    """``paths.data`` at this process's shared folder of generated data, for runs in processes
    of their own that test nothing about generation: the first generates (under the
    generator's file lock), the others read it; keys follow data content, not paths."""
    return [f"paths.data={SHARED_DATA[0]}"] if SHARED_DATA else []


def compose_cfg(overrides):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("config", overrides=_fast_run(overrides))


def runs_of(out: Path, experiment: str, kind: str | None = None):
    client = MlflowClient(tracking_uri=f"sqlite:///{out}/mlflow.db")
    exp = client.get_experiment_by_name(experiment)
    assert exp is not None, f"no MLflow experiment {experiment}"
    flt = f"tags.`oca_bench.kind` = '{kind}'" if kind else ""
    return client, client.search_runs([exp.experiment_id], filter_string=flt, max_results=10000)


def cli(args, out, timeout=900, **kw):
    blank_store(Path(out))
    cmd = [sys.executable, "-m", "oca_bench", *_fast_run([*args, f"paths.outputs={out}", *FAST])]
    return subprocess.run(
        cmd, capture_output=True, text=True, timeout=timeout, env=ENV, cwd=REPO_ROOT, **kw
    )


def cli_inproc(args, out, module: str = "oca_bench", fast: bool = True, workdir: Path = REPO_ROOT):
    """``cli`` in this process: ``python -m <module> *args paths.outputs=out *FAST`` through
    the same entry (:func:`runpy.run_module` of the module as ``__main__``, as ``-m`` does),
    its stdout and stderr captured and its exit status returned, as a
    :class:`subprocess.CompletedProcess`. It saves the several seconds each new interpreter
    spends importing torch, Lightning and MLflow; keep :func:`cli` where the process boundary
    is what a test checks (signals, exit within seconds, a wheel, another directory).

    Hydra's global state is cleared before and after; the recorded interrupts of
    :mod:`oca_bench.util.interrupts` are cleared before (a fresh process has none); warnings
    are ignored (``PYTHONWARNINGS=ignore`` of :data:`ENV`); log handlers made before the call
    that write to this process's stdout / stderr (Lightning's, made at import) write into the
    captured streams meanwhile, so the console a test reads is the command's whole console;
    the root logger's level and handlers are put back afterwards (the job's file handler
    closed), as a process that ended leaves nothing behind. ``fast=False`` leaves out
    :data:`FAST`; ``out=None`` leaves out ``paths.outputs``; ``workdir``: the working directory it
    runs in (the checkout's root, as :func:`cli`), restored afterwards."""
    from hydra.core.global_hydra import GlobalHydra

    from oca_bench.util import interrupts

    argv = _fast_run(
        [*args, *([f"paths.outputs={out}"] if out is not None else []), *(FAST if fast else [])]
    )
    stdout, stderr = io.StringIO(), io.StringIO()
    swap = {id(s): t for s, t in ((sys.stdout, stdout), (sys.stderr, stderr))}
    swap.update({id(sys.__stdout__): stdout, id(sys.__stderr__): stderr})
    handlers = [
        h
        for lg in [logging.getLogger(), *logging.Logger.manager.loggerDict.values()]
        for h in getattr(lg, "handlers", [])
        if type(h) is logging.StreamHandler and id(h.stream) in swap
    ]
    before = {h: h.stream for h in handlers}
    root = logging.getLogger()
    root_level, root_handlers = root.level, root.handlers[:]
    saved_argv, cwd = sys.argv[:], os.getcwd()
    GlobalHydra.instance().clear()
    interrupts._received.clear()
    code = 0
    try:
        for h in handlers:
            h.setStream(swap[id(h.stream)])
        sys.argv = [module, *argv]
        os.chdir(workdir)
        with (
            contextlib.redirect_stdout(stdout),
            contextlib.redirect_stderr(stderr),
            warnings.catch_warnings(),
        ):
            warnings.simplefilter("ignore")
            try:
                runpy.run_module(module, run_name="__main__", alter_sys=True)
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
                if e.code is not None and not isinstance(e.code, int):
                    print(e.code, file=sys.stderr)
            except Exception:  # what the interpreter does with an uncaught exception
                traceback.print_exc()
                code = 1
    finally:
        for h in root.handlers:  # the job's logging (Hydra's console and file handlers)
            if h not in root_handlers:
                h.close()
        root.handlers[:] = root_handlers
        root.setLevel(root_level)
        for h, s in before.items():
            h.setStream(s)
        sys.argv = saved_argv
        os.chdir(cwd)
        GlobalHydra.instance().clear()
    return subprocess.CompletedProcess(
        [sys.executable, "-m", module, *argv], code, stdout.getvalue(), stderr.getvalue()
    )


def default_signals() -> None:
    """A ``preexec_fn`` for a command a test interrupts: in the child, before exec, SIGINT and
    SIGTERM at their defaults and unblocked, whatever the test process inherited or set (an
    ignored SIGINT survives exec, and Python then installs no KeyboardInterrupt handler)."""
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT, signal.SIGTERM])


def data_roles(cfg, tmp_path: Path, protocol: str | None = None):
    """The composed ``cfg``'s DataRoles (source and targets; its experiment's protocol unless
    given), data and caches under ``tmp_path``: what an experiment builds, without running it."""
    from omegaconf import OmegaConf

    from oca_bench.run.data_roles import DataRoles

    plain = lambda node: OmegaConf.to_container(node, resolve=True)  # noqa: E731
    return DataRoles(
        plain(cfg.source),
        plain(cfg.targets) if cfg.get("targets") else {},
        plain(cfg.scale),
        protocol=protocol or str(cfg.experiment.protocol),
        data_dir=str(tmp_path / "data"),
        cache_dir=str(tmp_path / "cache"),
        seed=0,
        num_workers=0,
    )
