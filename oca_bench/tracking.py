"""MLflow glue: one SQLite store, parent runs per invocation or sweep, child runs per stage/cell.

Layout (DESIGN.md "MLflow layout"): the store is ``sqlite:///<outputs>/mlflow.db`` with
artifacts under ``<outputs>/mlartifacts/<experiment>`` (absolute paths, never the file store).
One MLflow experiment per paper experiment; one parent run per invocation (or per Hydra sweep,
created by :class:`oca_bench.sweep.MultirunCallback` in the launching process before any job
starts); child runs carry ``mlflow.parentRunId`` and the ``oca_bench.*`` tags.

What the MLflow UI reads (checked against the bundled 3.18 UI):

- experiment tags: ``mlflow.experimentKind = custom_model_development`` (the experiment holds
  training runs, not GenAI traces) and ``mlflow.note.content`` (its description), set when the
  experiment is created or found with a ``description`` (:class:`Tracker`). MLflow 3.18's UI
  lets its GenAI / "Model training" switch (``?workflowType=machine_learning``, else the
  browser's last choice, GenAI at first) decide an experiment's page over that tag, so the URLs
  we print carry the parameter (:mod:`oca_bench.console`);
- every run created here carries MLflow's source fields (:func:`source_tags`:
  ``mlflow.source.type = LOCAL``, ``mlflow.source.name = oca_bench``,
  ``mlflow.source.git.commit``, ``mlflow.user``) and short column aliases of its long tags
  (:data:`SHORT_TAGS`: ``oca_bench.method`` is also tagged ``method``, ...);
- a run's description is its ``mlflow.note.content`` tag (:meth:`Tracker.set_description`);
- a saved view of the runs page is the experiment tag ``mlflow.sharedViewState.<id>``
  (:meth:`Tracker.save_view`), opened by ``#/experiments/<id>/runs?viewStateShareKey=<id>``.
"""

from __future__ import annotations

import functools
import getpass
import json
import logging
import os
import socket
import subprocess
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import mlflow
from filelock import FileLock
from mlflow.tracking import MlflowClient

from oca_bench import REPO_ROOT

log = logging.getLogger(__name__)

TAG = "oca_bench."
PARENT_TAG = "mlflow.parentRunId"
NAME_TAG = "mlflow.runName"
HOST_TAG = TAG + "host"
PID_TAG = TAG + "pid"
HOST = socket.gethostname()
NOTE_TAG = "mlflow.note.content"  # a run's or an experiment's description (markdown)
EXPERIMENT_KIND_TAG = "mlflow.experimentKind"
EXPERIMENT_KIND = "custom_model_development"  # runs, not GenAI traces (see the docstring)
VIEW_TAG = "mlflow.sharedViewState."  # + view id: a saved view of the experiment's runs page
SOURCE_NAME = "oca_bench"
MAX_NOTE = 8000  # MLflow's run tag value limit (longer values are cut by the store)
# Short column aliases: ``oca_bench.<k>`` is also tagged ``<k>`` (the UI heads a tag column
# with its full key); the ``oca_bench.*`` tags stay (filters and outside checks use them).
SHORT_TAGS = ("kind", "method", "target", "seed", "swept", "stage", "scale")


def process_gone(run) -> bool:
    """Whether the process that created ``run`` (tags ``oca_bench.host`` / ``.pid``) is known to
    be dead: it ran on this host and its pid no longer exists. A run of another host, or one
    without those tags, is not known to be dead."""
    tags = run.data.tags
    if tags.get(HOST_TAG) != HOST or not str(tags.get(PID_TAG, "")).isdigit():
        return False
    pid = int(tags[PID_TAG])
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:  # exists, another user's
        return False
    return False


def git_revision() -> str:
    """HEAD's commit, with ``-dirty`` where tracked files have changes; "unknown" outside git."""
    rev = _git("rev-parse", "HEAD") or "unknown"
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    return rev + ("-dirty" if dirty else "")


def _git(*args: str) -> str:
    try:
        out = subprocess.run(
            ["git", "-C", str(REPO_ROOT), *args], capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


@functools.lru_cache(maxsize=1)
def source_tags() -> dict[str, str]:
    """MLflow's own source fields for every run of this process: ``mlflow.source.type``
    (LOCAL), ``.name`` (oca_bench), ``.git.commit`` (HEAD; absent outside a git checkout; the
    ``oca_bench.git`` tag adds ``-dirty`` where the tree has changes), ``.git.repoURL`` (the
    ``origin`` remote, where there is one) and ``mlflow.user``."""
    tags = {"mlflow.source.type": "LOCAL", "mlflow.source.name": SOURCE_NAME}
    commit = _git("rev-parse", "HEAD")
    if commit:
        tags["mlflow.source.git.commit"] = commit
        remote = _git("config", "--get", "remote.origin.url")
        if remote:
            tags["mlflow.source.git.repoURL"] = remote
    try:
        tags["mlflow.user"] = getpass.getuser()
    except (KeyError, OSError):  # no passwd entry, no USER
        pass
    return tags


def short_aliases(tags: dict[str, str]) -> dict[str, str]:
    """``{k: tags["oca_bench.<k>"]}`` for the keys of :data:`SHORT_TAGS` that ``tags`` has."""
    return {k: tags[TAG + k] for k in SHORT_TAGS if TAG + k in tags}


def note(text: str, limit: int = MAX_NOTE) -> str:
    """``text`` cut to ``limit`` characters at a line end, saying where the rest is."""
    if len(text) <= limit:
        return text
    tail = "\n\n... (cut here: the full text is in the run's artifacts, tables/*.md)"
    cut = text[: limit - len(tail)]
    return cut[: cut.rfind("\n") if "\n" in cut else len(cut)] + tail


def sqlite_path(uri: str) -> Path | None:
    return Path(uri[len("sqlite:///") :]) if uri.startswith("sqlite:///") else None


class Tracker:
    """A thin, explicit wrapper over ``MlflowClient`` for one MLflow experiment.

    Args:
        uri: tracking URI (``sqlite:////abs/path/mlflow.db`` or ``http://host:port``).
        artifact_root: absolute folder for artifacts (used when the experiment is created).
        experiment_name: the MLflow experiment (the paper experiment's name).
        description: the experiment's description (markdown, ``mlflow.note.content``); None
            leaves it as it is. The experiment is tagged ``mlflow.experimentKind =
            custom_model_development`` either way (a UI that reads it opens the runs).
    """

    def __init__(
        self,
        uri: str,
        artifact_root: str | os.PathLike,
        experiment_name: str,
        description: str | None = None,
    ):
        if uri.startswith("file:") or "://" not in uri:
            raise ValueError(
                f"tracking uri {uri!r}: use sqlite:////abs/mlflow.db or a server URL "
                "(MLflow >= 3.13 refuses the file store)"
            )
        self.uri = uri
        self.artifact_root = Path(artifact_root).resolve()
        self.experiment_name = experiment_name
        db = sqlite_path(uri)
        if db is not None:
            db.parent.mkdir(parents=True, exist_ok=True)
            # Schema creation/migration must never run in two processes at once.
            with FileLock(str(db) + ".init.lock"):
                self.client = MlflowClient(tracking_uri=uri)
                self.experiment_id = self._ensure_experiment(description)
        else:
            self.client = MlflowClient(tracking_uri=uri)
            self.experiment_id = self._ensure_experiment(description)

    def _ensure_experiment(self, description: str | None) -> str:
        want = {EXPERIMENT_KIND_TAG: EXPERIMENT_KIND}
        if description is not None:
            want[NOTE_TAG] = description[:20000]  # MLflow's experiment tag value limit
        exp = self.client.get_experiment_by_name(self.experiment_name)
        if exp is None:
            location = (self.artifact_root / self.experiment_name).as_uri()
            try:
                return self.client.create_experiment(
                    self.experiment_name, artifact_location=location, tags=want
                )
            except mlflow.exceptions.MlflowException:  # created concurrently
                exp = self.client.get_experiment_by_name(self.experiment_name)
        for k, v in want.items():  # only what differs: parallel jobs write nothing
            if exp.tags.get(k) != v:
                self.client.set_experiment_tag(exp.experiment_id, k, v)
        return exp.experiment_id

    # ------------------------------------------------------------------ runs

    def create_run(self, name: str, tags: dict[str, Any], parent_id: str | None = None) -> str:
        """A new run named ``name`` with ``tags`` (None values dropped), MLflow's source fields
        (:func:`source_tags`), the short aliases of its long tags (:data:`SHORT_TAGS`), this
        process's host and pid, and ``mlflow.parentRunId`` where ``parent_id`` is given."""
        tags = {k: str(v) for k, v in tags.items() if v is not None}
        tags = {**source_tags(), **short_aliases(tags), **tags}
        tags[NAME_TAG] = name
        tags[HOST_TAG], tags[PID_TAG] = HOST, str(os.getpid())
        if parent_id:
            tags[PARENT_TAG] = parent_id
        run = self.client.create_run(self.experiment_id, tags=tags, run_name=name)
        return run.info.run_id

    def end_run(self, run_id: str, status: str = "FINISHED", reason: str | None = None) -> None:
        if reason:
            self.client.set_tag(run_id, TAG + "failure_reason", reason[:5000])
        self.client.set_terminated(run_id, status=status)

    @contextmanager
    def ends_on_error(self, run_id: str) -> Iterator[str]:
        """Ends ``run_id`` when the body raises: FAILED on an exception (the error is the
        reason), KILLED when interrupted (Ctrl-C, SIGTERM); a body that returns leaves it as
        it is."""
        try:
            yield run_id
        except Exception as e:
            self.end_run(run_id, "FAILED", f"{type(e).__name__}: {e}")
            raise
        except BaseException as e:
            self.end_run(run_id, "KILLED", f"interrupted ({type(e).__name__})")
            raise

    def search(self, filters: dict[str, str], statuses: tuple[str, ...] | None = None) -> list:
        """Runs of this experiment whose tags equal ``filters`` (newest first)."""
        clauses = [f"tags.`{k}` = '{v}'" for k, v in filters.items()]
        runs = self.client.search_runs(
            [self.experiment_id],
            filter_string=" AND ".join(clauses),
            max_results=10000,
            order_by=["attributes.start_time DESC"],
        )
        if statuses:
            runs = [r for r in runs if r.info.status in statuses]
        return runs

    def find_finished(self, tag: str, value: str):
        runs = self.search({tag: value}, statuses=("FINISHED",))
        return runs[0] if runs else None

    def kill_stale(self, filters: dict[str, str]) -> int:
        """Mark RUNNING runs whose tags equal ``filters`` KILLED: the work they stand for was
        never saved. The caller holds the file lock of that work, so no live process anywhere
        is doing it: every RUNNING match is stale unless its process is alive on this host.
        FINISHED and FAILED runs are never changed."""
        n = 0
        for r in self.search(filters, statuses=("RUNNING",)):
            if process_gone(r) or r.data.tags.get(HOST_TAG) != HOST:
                self.end_run(r.info.run_id, "KILLED", "process died before the run ended")
                n += 1
        return n

    def log_params(self, run_id: str, params: dict[str, Any]) -> None:
        from mlflow.entities import Param

        items = [Param(k, str(v)[:6000]) for k, v in params.items()]
        for i in range(0, len(items), 100):
            self.client.log_batch(run_id, params=items[i : i + 100])

    def log_new_params(self, run_id: str, params: dict[str, Any]) -> None:
        """Log the params the run does not have yet (a resumed run keeps its values; MLflow
        refuses to change a param, so a differing value is reported and left)."""
        have = self.client.get_run(run_id).data.params
        new = {k: v for k, v in params.items() if v is not None and k not in have}
        changed = [k for k, v in params.items() if k in have and have[k] != str(v)[:6000]]
        if changed:
            log.warning("run %s keeps its logged params %s", run_id, ", ".join(changed))
        self.log_params(run_id, new)

    def set_description(self, run_id: str, text: str) -> None:
        """The run's description (markdown; MLflow's ``mlflow.note.content`` tag)."""
        self.client.set_tag(run_id, NOTE_TAG, note(text))

    def save_view(self, view_id: str, name: str, state: dict) -> None:
        """A saved view of this experiment's runs page (the UI's "Save view"): the experiment
        tag ``mlflow.sharedViewState.<view_id>`` holding ``{name, createdAt, updatedAt,
        state}`` with ``state`` the view's JSON (search filter, sort, columns); the UI lists it
        among the experiment's views and opens it from ``?viewStateShareKey=<view_id>``."""
        key = VIEW_TAG + view_id
        old = self.client.get_experiment(self.experiment_id).tags.get(key)
        body = json.dumps(state, sort_keys=True)
        try:
            prev = json.loads(old) if old else {}
        except ValueError:
            prev = {}
        if prev.get("state") == body and prev.get("name") == name:
            return
        now = int(time.time() * 1000)
        envelope = {"name": name, "createdAt": prev.get("createdAt", now), "updatedAt": now}
        self.client.set_experiment_tag(
            self.experiment_id, key, json.dumps({**envelope, "state": body})
        )

    def log_metrics(self, run_id: str, metrics: dict[str, float], step: int = 0) -> None:
        import math

        from mlflow.entities import Metric

        ts = int(time.time() * 1000)
        items = [
            Metric(k, float(v), ts, step)
            for k, v in metrics.items()
            if v is not None and not (isinstance(v, float) and math.isnan(v))
        ]
        for i in range(0, len(items), 1000):
            self.client.log_batch(run_id, metrics=items[i : i + 1000])

    def log_dict(self, run_id: str, data: Any, artifact_file: str) -> None:
        self.client.log_dict(run_id, data, artifact_file)

    def log_text(self, run_id: str, text: str, artifact_file: str) -> None:
        self.client.log_text(run_id, text, artifact_file)

    def log_file(self, run_id: str, path: str | os.PathLike, artifact_dir: str | None) -> None:
        self.client.log_artifact(run_id, str(path), artifact_dir)

    def load_dict(self, run_id: str, artifact_file: str) -> Any | None:
        with tempfile.TemporaryDirectory() as tmp:
            try:
                p = self.client.download_artifacts(run_id, artifact_file, tmp)
            except Exception:  # noqa: BLE001 - missing artifact
                return None
            return json.loads(Path(p).read_text())

    def list_artifacts(self, run_id: str, path: str) -> list[str]:
        try:
            return [a.path for a in self.client.list_artifacts(run_id, path)]
        except Exception:  # noqa: BLE001
            return []

    # ------------------------------------------------------------------ parents

    def parent_for_invocation(self, name: str, invocation_key: str, tags: dict) -> str:
        """The parent run of this invocation: the one an interrupted invocation with the same
        key left (its process gone: a rerun finishes it in place), else a new one. A parent
        whose invocation is still running (an identical command started beside this one) is
        never taken over."""
        for r in self.search({TAG + "invocation_key": invocation_key, TAG + "kind": "table"}):
            if r.info.status != "FINISHED" and (r.info.status != "RUNNING" or process_gone(r)):
                self.client.update_run(r.info.run_id, status="RUNNING")
                self.client.set_tag(r.info.run_id, HOST_TAG, HOST)
                self.client.set_tag(r.info.run_id, PID_TAG, str(os.getpid()))
                log.info("resuming parent run %s (%s)", r.info.run_id, name)
                return r.info.run_id
        tags = {**tags, TAG + "kind": "table", TAG + "invocation_key": invocation_key}
        return self.create_run(name, tags)

    def status(self, run_id: str) -> str:
        return self.client.get_run(run_id).info.status
