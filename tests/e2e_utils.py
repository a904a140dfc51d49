"""Helpers for the end-to-end tests: compose a config, run the CLI, read the MLflow store."""

import os
import signal
import subprocess
import sys
from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from mlflow.tracking import MlflowClient

from oca_bench import CONF_DIR, REPO_ROOT

# one thread per process: smoke-scale tensors gain nothing from more, and parallel jobs
# (joblib) would oversubscribe the cores
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
FAST = ["scale=smoke", "trainer.enable_progress_bar=false"]


def compose_cfg(overrides):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("config", overrides=overrides)


def runs_of(out: Path, experiment: str, kind: str | None = None):
    client = MlflowClient(tracking_uri=f"sqlite:///{out}/mlflow.db")
    exp = client.get_experiment_by_name(experiment)
    assert exp is not None, f"no MLflow experiment {experiment}"
    flt = f"tags.`oca_bench.kind` = '{kind}'" if kind else ""
    return client, client.search_runs([exp.experiment_id], filter_string=flt, max_results=10000)


def cli(args, out, timeout=900, **kw):
    cmd = [sys.executable, "-m", "oca_bench", *args, f"paths.outputs={out}", *FAST]
    return subprocess.run(
        cmd, capture_output=True, text=True, timeout=timeout, env=ENV, cwd=REPO_ROOT, **kw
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
