"""MLflow glue: one SQLite store, parent runs per invocation or sweep, child runs per stage/cell.

Layout (docs/design.md "MLflow layout"): the store is ``sqlite:///<outputs>/mlflow.db`` with
artifacts under ``<outputs>/mlartifacts/<experiment>`` (absolute paths, never the file store).
MLflow stores those paths in the database, so a :class:`Tracker` opening a store that was moved
or copied from another outputs folder re-points them at its own ``mlartifacts`` first
(:func:`repoint_moved_store`, a warning says so): old runs' artifacts are read from, and new
ones written into, the folder the store is in, never the one it came from.
One MLflow experiment per paper experiment; one parent run per invocation (or per Hydra sweep,
created by :class:`oca_bench.run.sweep.MultirunCallback` in the launching process before any job
starts); child runs carry ``mlflow.parentRunId`` and the ``oca_bench.*`` tags.

History stays true: an ended run is never reopened, relabelled or given another reason
(:meth:`Tracker.end_run`); a rerun of a failed or killed invocation gets a new parent tagged
``oca_bench.resumes`` (:meth:`Tracker.parent_for_invocation`); a command closes the runs that
killed processes left RUNNING in every experiment of its store (:meth:`Tracker.close_stale_runs`).

What the MLflow UI reads (checked against the bundled 3.18 UI):

- experiment tags: ``mlflow.experimentKind = custom_model_development`` (the experiment holds
  training runs, not GenAI traces; 3.18's bundle reads it only with its workflow switch off) and
  ``mlflow.note.content`` (its description), set when the experiment is created or found with
  a ``description`` (:class:`Tracker`). MLflow 3.18 has that switch always on, so its GenAI /
  "Model training" switch decides (``?workflowType=machine_learning``, else the browser's last
  choice, GenAI at first), and nothing a server or a store holds sets it, so the URLs we print
  carry the parameter and the README names the one click (:mod:`oca_bench.tracking.console`);
- a run's metrics are listed, and compared, in the order they were logged:
  :meth:`Tracker.log_metrics` logs :data:`oca_bench.tracking.console.LEAD_METRICS` (test/RR,
  paper/RR, ...) first, so the compare page opens on test/RR;
- every run created here carries MLflow's source fields (:func:`source_tags`:
  ``mlflow.source.type = LOCAL``, ``mlflow.source.name = oca_bench``,
  ``mlflow.source.git.commit``, ``mlflow.user``) and short column aliases of its long tags
  (:data:`SHORT_TAGS`: ``oca_bench.method`` is also tagged ``method``, ...);
- a run's description is its ``mlflow.note.content`` tag (:meth:`Tracker.set_description`);
- a saved view of the runs page is the experiment tag ``mlflow.sharedViewState.<id>``
  (:meth:`Tracker.save_view`), opened by ``#/experiments/<id>/runs?viewStateShareKey=<id>``.
"""

from __future__ import annotations

import contextlib
import functools
import getpass
import json
import logging
import os
import socket
import sqlite3
import subprocess
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any
from urllib.parse import urlparse
from urllib.request import url2pathname

import mlflow
from filelock import FileLock
from mlflow.tracking import MlflowClient

from oca_bench import REPO_ROOT
from oca_bench.tracking.console import LEAD_METRICS
from oca_bench.util import interrupts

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
ARTIFACTS_DIR = "mlartifacts"  # the default artifact root's folder, beside mlflow.db
RESUMES_TAG = TAG + "resumes"  # on a parent: the earlier parent (FAILED / KILLED) it carries on
STALE_REASON = "process died before the run ended"
ENDED = ("FINISHED", "FAILED", "KILLED")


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


# ---------------------------------------------------------------------------- moved stores

# the store's artifact locations: (table, key column, location column); each row has experiment_id
LOCATION_COLUMNS = (
    ("experiments", "experiment_id", "artifact_location"),
    ("runs", "run_uuid", "artifact_uri"),
    ("logged_models", "model_id", "artifact_location"),
)


def _local_path(location: str) -> Path | None:
    """The absolute local path of an artifact location (``file:///a/b`` or ``/a/b``); None for
    any other scheme (``s3://``, ``mlflow-artifacts:``, ...)."""
    if location.startswith("file:"):
        return Path(url2pathname(urlparse(location).path))
    return Path(location) if location.startswith("/") else None


def moved_location(location: str, experiment: str, root: Path) -> tuple[Path, str] | None:
    """``(old, new)`` for an artifact location (an experiment's, run's or logged model's) made
    under ``<old>/mlartifacts/<experiment>/...`` where ``<old>/mlartifacts`` is not ``root``
    (this store's ``mlartifacts``; the store was moved or copied from there): ``new`` is the
    same place under ``root``, as a ``file://`` URI. None when the location already lies under
    ``root``, is not of that form, or its artifacts exist only at the old place (an artifact
    root that was set elsewhere on purpose)."""
    path = _local_path(location)
    if path is None:
        return None
    name = Path(experiment).parts
    parts = path.parts
    for i in range(len(parts) - len(name) - 1, -1, -1):  # the last "mlartifacts/<name>"
        if parts[i] == ARTIFACTS_DIR and parts[i + 1 : i + 1 + len(name)] == name:
            old, rest = Path(*parts[: i + 1]), parts[i + 1 :]
            break
    else:
        return None
    if old == root:
        return None
    new = root.joinpath(*rest)
    if new.exists() or not path.exists():
        return old, new.as_uri()
    return None


def repoint_moved_store(db: Path, root: Path) -> dict[str, int]:
    """Re-point the artifact locations of the SQLite store ``db`` that lie under another
    outputs folder's ``mlartifacts`` (the folder was moved or copied; MLflow keeps absolute
    locations and has no API to change them) to ``root``, this store's ``mlartifacts``: the
    rows of ``experiments``, ``runs`` and ``logged_models`` (:func:`moved_location`), in one
    transaction. Returns how many rows of each table changed ({} when none or no ``db``)."""
    if not db.is_file():
        return {}
    changed: dict[str, int] = {}
    olds: set[str] = set()
    con = sqlite3.connect(str(db), timeout=60)
    try:
        with con:  # one transaction: all rows or none
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master")}
            if "experiments" not in tables:
                return {}
            names = dict(con.execute("SELECT experiment_id, name FROM experiments"))
            for table, key, column in LOCATION_COLUMNS:
                if table not in tables:
                    continue
                sql = f"SELECT {key}, experiment_id, {column} FROM {table}"
                for row_id, exp_id, location in con.execute(sql).fetchall():
                    name = names.get(exp_id)
                    moved = moved_location(location or "", name, root) if name else None
                    if moved is None or moved[1] == location:
                        continue
                    update = f"UPDATE {table} SET {column} = ? WHERE {key} = ?"
                    con.execute(update, (moved[1], row_id))
                    changed[table] = changed.get(table, 0) + 1
                    olds.add(str(moved[0]))
    except sqlite3.DatabaseError as e:
        log.warning("store %s: artifact locations not checked (%s)", db, e)
        return {}
    finally:
        con.close()
    if changed:
        counts = ", ".join(f"{n} {t}" for t, n in changed.items())
        log.warning(
            "store %s was moved or copied from %s: artifact locations of %s re-pointed to %s",
            db,
            ", ".join(sorted(olds)),
            counts,
            root,
        )
    return changed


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
        self.extra_tags: dict[str, str] = {}  # on every run this tracker creates (tags=[...])
        self._artifact_dirs: dict[str, Path] = {}  # run id -> its local artifact folder
        self.artifact_root = Path(artifact_root).resolve()
        self.experiment_name = experiment_name
        db = sqlite_path(uri)
        if db is not None:
            db.parent.mkdir(parents=True, exist_ok=True)
            # Schema creation/migration must never run in two processes at once.
            with FileLock(str(db) + ".init.lock"):
                if self.artifact_root == db.resolve().parent / ARTIFACTS_DIR:  # the default
                    repoint_moved_store(db, self.artifact_root)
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

    def label_runs(self, labels) -> None:
        """Every run this tracker creates from now on gets ``oca_bench.tags`` = the
        comma-joined ``labels`` (the config's ``tags``; none: no tag)."""
        labels = [str(x) for x in labels or []]
        self.extra_tags = {TAG + "tags": ",".join(labels)} if labels else {}

    def create_run(self, name: str, tags: dict[str, Any], parent_id: str | None = None) -> str:
        """A new run named ``name`` with ``tags`` (None values dropped), MLflow's source fields
        (:func:`source_tags`), the short aliases of its long tags (:data:`SHORT_TAGS`), this
        process's host and pid, and ``mlflow.parentRunId`` where ``parent_id`` is given."""
        tags = {k: str(v) for k, v in {**self.extra_tags, **tags}.items() if v is not None}
        tags = {**source_tags(), **short_aliases(tags), **tags}
        tags[NAME_TAG] = name
        tags[HOST_TAG], tags[PID_TAG] = HOST, str(os.getpid())
        if parent_id:
            tags[PARENT_TAG] = parent_id
        run = self.client.create_run(self.experiment_id, tags=tags, run_name=name)
        return run.info.run_id

    def end_run(
        self,
        run_id: str,
        status: str = "FINISHED",
        reason: str | None = None,
        unexplained_failure: bool = False,
    ) -> bool:
        """End ``run_id`` with ``status``, ``reason`` (where given) as its
        ``oca_bench.failure_reason`` tag. A run that already ended keeps its status and its
        reason (history stays true: a FAILED run never becomes FINISHED or gets another
        reason): returns False then, True when this call ended it. With
        ``unexplained_failure``, a run FAILED without a reason of ours (Lightning's MLflow
        logger marks its run FAILED when a fit is interrupted) takes ``status`` and ``reason``."""
        run = self.client.get_run(run_id)
        now = run.info.status
        ours = TAG + "failure_reason" in run.data.tags
        if now == "FAILED" and unexplained_failure and not ours and status != "FINISHED":
            now = "RUNNING"  # Lightning's end, not a decision of ours: ours replaces it
        if now in ENDED:
            if now != status:
                log.warning("run %s already ended %s: kept (not marked %s)", run_id, now, status)
            return False
        if reason:
            self.client.set_tag(run_id, TAG + "failure_reason", reason[:5000])
        self.client.set_terminated(run_id, status=status)
        return True

    @contextmanager
    def lifecycle(
        self,
        run_id: str,
        failure: str = "",
        finish: bool = True,
        logger_ends: bool = False,
        name_interrupt: bool = False,
    ) -> Iterator[str]:
        """The one way our runs end (train, eval and parent runs): by how the body ends.

        Returns: FINISHED (with ``finish=False`` the run is left as it is, for the caller or a
        later step to end). Raises an exception: FAILED, the reason the exception's own
        ``reason`` where it has one (a stage that failed), else ``<failure><Type>: <message>``.
        Interrupted (Ctrl-C, SIGTERM): KILLED, reason ``interrupted`` (``interrupted (<Type>)``
        with ``name_interrupt``). The exception goes on either way. ``logger_ends``: Lightning's
        MLflow logger may end the run itself, FAILED without a reason of ours when a fit is
        interrupted; our end replaces that one (:meth:`end_run`'s ``unexplained_failure``).
        A SIGTERM or Ctrl-C while the end is written is held until it is
        (:func:`oca_bench.util.interrupts.deferred`)."""
        try:
            yield run_id
            interrupts.raise_if_swallowed()
        except Exception as e:
            own = getattr(e, "reason", None)
            reason = own if isinstance(own, str) and own else f"{failure}{type(e).__name__}: {e}"
            with interrupts.deferred():  # a signal now comes after the run's end is written
                self.end_run(run_id, "FAILED", reason, unexplained_failure=logger_ends)
            raise
        except BaseException as e:
            reason = f"interrupted ({type(e).__name__})" if name_interrupt else "interrupted"
            with interrupts.deferred():
                self.end_run(run_id, "KILLED", reason, unexplained_failure=logger_ends)
            raise
        if finish:
            with interrupts.deferred():
                self.end_run(run_id, "FINISHED")

    @contextmanager
    def started(
        self, name: str, tags: dict[str, Any], parent_id: str | None = None, **lifecycle
    ) -> Iterator[str]:
        """:meth:`create_run` and then its :meth:`lifecycle` (``lifecycle``: its keyword
        arguments), with no signal between the two: a SIGTERM or Ctrl-C while the run is being
        created waits (:func:`oca_bench.util.interrupts.deferred`) until the lifecycle holds
        the run, which it then ends KILLED, instead of leaving a RUNNING run no one ends."""
        with contextlib.ExitStack() as stack:
            with interrupts.deferred():
                run_id = self.create_run(name, tags, parent_id)
                stack.enter_context(self.lifecycle(run_id, **lifecycle))
            yield run_id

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
                n += self.end_run(r.info.run_id, "KILLED", STALE_REASON)
        return n

    def close_stale_runs(self) -> list[str]:
        """Mark KILLED (reason :data:`STALE_REASON`) every RUNNING run of the store, in every
        experiment, whose process is known to be dead (:func:`process_gone`: this host, its pid
        gone): what a killed command left behind, whatever command comes next. Runs of other
        hosts and of live processes are left alone. Returns the ids of the runs it closed."""
        from mlflow.entities import ViewType

        ids = [e.experiment_id for e in self.client.search_experiments(ViewType.ACTIVE_ONLY)]
        closed, token = [], None
        while ids:
            page = self.client.search_runs(
                ids, "attributes.status = 'RUNNING'", max_results=1000, page_token=token
            )
            for r in page:
                if process_gone(r) and self.end_run(r.info.run_id, "KILLED", STALE_REASON):
                    closed.append(r.info.run_id)
            token = page.token
            if not token:
                break
        if closed:
            log.warning(
                "%d run(s) left RUNNING by a process that is gone marked KILLED: %s",
                len(closed),
                ", ".join(closed),
            )
        return closed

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
        """Log ``metrics`` (None and NaN values left out), the keys of :data:`LEAD_METRICS`
        first, in that order, then the others in the order given: the UI lists a run's metrics,
        and its compare page picks its first plotted metric, in the order they were logged."""
        import math

        from mlflow.entities import Metric

        ts = int(time.time() * 1000)
        order = [k for k in LEAD_METRICS if k in metrics]
        order += [k for k in metrics if k not in LEAD_METRICS]
        items = [
            Metric(k, float(metrics[k]), ts, step)
            for k in order
            if metrics[k] is not None
            and not (isinstance(metrics[k], float) and math.isnan(metrics[k]))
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
        """The JSON artifact ``artifact_file`` of the run, None where it has none. A run whose
        artifacts are a local folder (this module's stores) is read in place: MLflow's
        download through a ``runs:/`` URI looks the run up three more times and its logged
        models once (~30 ms a file, ~2 s of a smoke experiment's tables); else downloaded."""
        local = self._local_artifact(run_id, artifact_file)
        if local is not None:
            try:
                return json.loads(local.read_text())
            except (FileNotFoundError, NotADirectoryError, IsADirectoryError):
                return None
        with tempfile.TemporaryDirectory() as tmp:
            try:
                p = self.client.download_artifacts(run_id, artifact_file, tmp)
            except Exception:  # noqa: BLE001 - missing artifact
                return None
            return json.loads(Path(p).read_text())

    def _local_artifact(self, run_id: str, artifact_file: str) -> Path | None:
        """``artifact_file`` under the run's artifact folder when its artifact URI is a local
        path (``file:`` or a plain path) and the name a relative path inside it; else None
        (a server's ``mlflow-artifacts:`` URI, an unknown run, a name leaving the folder)."""
        root = self._artifact_dirs.get(run_id)
        if root is None:
            try:
                uri = self.client.get_run(run_id).info.artifact_uri or ""
            except Exception:  # noqa: BLE001 - an unknown run: the download path says so
                return None
            parsed = urlparse(uri)
            if parsed.scheme not in ("", "file") or parsed.netloc not in ("", "localhost"):
                return None
            root = self._artifact_dirs[run_id] = Path(url2pathname(parsed.path))
        rel = Path(artifact_file)
        if rel.is_absolute() or ".." in rel.parts:
            return None
        return root / rel

    def list_artifacts(self, run_id: str, path: str) -> list[str]:
        try:
            return [a.path for a in self.client.list_artifacts(run_id, path)]
        except Exception:  # noqa: BLE001
            return []

    def runs_without(self, run_ids, artifact_file: str) -> list[str]:
        """The runs of ``run_ids`` that have no artifact ``artifact_file`` (``records/pairs.json``):
        lost, or at a place the store no longer reaches."""
        folder = str(Path(artifact_file).parent)
        return [r for r in run_ids if artifact_file not in self.list_artifacts(r, folder)]

    # ------------------------------------------------------------------ parents

    def parent_for_invocation(self, name: str, invocation_key: str, tags: dict) -> str:
        """A new parent run for this invocation (tags ``oca_bench.kind = table`` and
        ``oca_bench.invocation_key``). Where the newest earlier parent of the same key did not
        finish (FAILED, KILLED, or RUNNING with its process gone: closed KILLED here), the new
        one is tagged ``oca_bench.resumes`` = its id; the earlier one keeps its status, reason
        and tags (its finished history stays true), and the caches give the new one every
        stage and evaluation that finished. A parent still running beside this one (an
        identical command) is neither taken over nor resumed."""
        tags = {**tags, TAG + "kind": "table", TAG + "invocation_key": invocation_key}
        for r in self.search({TAG + "invocation_key": invocation_key, TAG + "kind": "table"}):
            status = r.info.status
            if status == "RUNNING" and process_gone(r):
                self.end_run(r.info.run_id, "KILLED", STALE_REASON)
                status = "KILLED"
            if status == "RUNNING":
                continue  # a live identical command: not ours to resume
            if status in ("FAILED", "KILLED"):
                tags[RESUMES_TAG] = r.info.run_id
                log.info("parent %s ended %s: a new parent resumes it", r.info.run_id, status)
            break
        return self.create_run(name, tags)

    def status(self, run_id: str) -> str:
        return self.client.get_run(run_id).info.status
