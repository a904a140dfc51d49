"""MLflow history that stays true (issue 23, items 3, 7, 9, 10): a moved or copied outputs folder
keeps reading and writing its own artifacts, an ended run is never reopened or relabelled, a
rerun of a failed invocation gets a new parent, stale RUNNING runs are closed by any later
command. Unit tests on a bare store, then one tiny real-data store shared by the end-to-end
tests (one failed run, one trained run, then reruns that reuse everything)."""

import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from e2e_utils import FAST, blank_store, compose_cfg, runs_of

from oca_bench.run.evaluation import Evaluator
from oca_bench.run.experiment import run_experiment
from oca_bench.run.run_info import finish_parent
from oca_bench.tracking.tracker import (
    HOST_TAG,
    PARENT_TAG,
    PID_TAG,
    RESUMES_TAG,
    STALE_REASON,
    TAG,
    Tracker,
)

REASON = TAG + "failure_reason"
RECORDS = "records/pairs.json"


def blank_copy(out: Path) -> str:
    """The URI of ``out/mlflow.db``, a copy of the blank store where there is none yet
    (e2e_utils.blank_store)."""
    blank_store(out)
    return f"sqlite:///{out}/mlflow.db"


def tracker(out: Path, experiment: str = "standard") -> Tracker:
    """A tracker on ``out/mlflow.db`` with the default artifact root ``out/mlartifacts``."""
    return Tracker(blank_copy(out), out / "mlartifacts", experiment)


def dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def files(folder: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``folder``: relative path -> (size, mtime_ns)."""
    return {
        str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in folder.rglob("*")
        if p.is_file()
    }


def local(uri: str) -> Path:
    assert uri.startswith("file://"), uri
    return Path(uri[len("file://") :])


# ---------------------------------------------------------------------------- 3: moved stores


@pytest.fixture
def small_store(tmp_path):
    """``tmp/A``: one experiment, one FINISHED run with records."""
    a = tmp_path / "A"
    t = tracker(a)
    rid = t.create_run("eval x", {TAG + "kind": "eval"})
    t.log_dict(rid, [{"pair_id": "p0", "RR": 1.0}], RECORDS)
    t.end_run(rid)
    return a, rid


def test_moved_store_reads_and_writes_its_own_artifacts(small_store, tmp_path, caplog):
    a, rid = small_store
    b = tmp_path / "B"
    shutil.move(a, b)
    with caplog.at_level(logging.WARNING, logger="oca_bench.tracking.tracker"):
        t = tracker(b)
    assert "re-pointed" in caplog.text and str(a / "mlartifacts") in caplog.text
    assert t.load_dict(rid, RECORDS) == [{"pair_id": "p0", "RR": 1.0}]  # main: None
    exp = t.client.get_experiment(t.experiment_id)
    assert local(exp.artifact_location).parent == b / "mlartifacts"
    new = t.create_run("eval y", {})
    t.log_dict(new, {"a": 1}, "x.json")
    assert local(t.client.get_run(new).info.artifact_uri).is_relative_to(b)
    assert not a.exists()  # main: a recreated A/mlartifacts
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="oca_bench.tracking.tracker"):
        tracker(b)  # opened again: nothing left to re-point
    assert "re-pointed" not in caplog.text


def test_load_dict_in_place_reads_what_the_download_reads(small_store, monkeypatch):
    """A local store's JSON artifacts are read in place (Tracker._local_artifact); the same
    values as MLflow's download, None for a missing artifact or run, and a URI that is no local
    folder goes through the download."""
    a, rid = small_store
    t = tracker(a)
    in_place = t.load_dict(rid, RECORDS)
    assert t._artifact_dirs[rid] == a / "mlartifacts" / "standard" / rid / "artifacts"
    assert t.load_dict(rid, "records/none.json") is None
    assert t.load_dict("0" * 32, RECORDS) is None
    assert t._local_artifact(rid, "../x.json") is None  # never outside the run's folder
    downloads = []

    def download(run_id, path, dst):  # a server's download: the file copied into dst
        downloads.append((run_id, path))
        out = Path(dst) / "got.json"
        out.write_text('{"from": "download"}')
        return str(out)

    monkeypatch.setattr(t.client, "download_artifacts", download)
    t._artifact_dirs.clear()
    info = type(t.client.get_run(rid).info)
    monkeypatch.setattr(info, "artifact_uri", property(lambda s: "mlflow-artifacts:/1/x"))
    assert t.load_dict(rid, RECORDS) == {"from": "download"}
    assert downloads == [(rid, RECORDS)]
    monkeypatch.undo()
    t._artifact_dirs.clear()
    assert in_place == [{"pair_id": "p0", "RR": 1.0}] == t.load_dict(rid, RECORDS)


def test_copied_store_writes_into_the_copy(small_store, tmp_path):
    a, rid = small_store
    before = files(a)
    c = tmp_path / "C"
    shutil.copytree(a, c)
    t = tracker(c)
    assert local(t.client.get_run(rid).info.artifact_uri).is_relative_to(c)
    new = t.create_run("eval y", {})
    t.log_dict(new, {"a": 1}, "x.json")
    t.end_run(new)
    assert local(t.client.get_run(new).info.artifact_uri).is_relative_to(c)
    assert files(a) == before  # the original is never written
    assert tracker(a).client.get_run(rid).info.artifact_uri.startswith(a.as_uri())


def test_artifact_root_set_elsewhere_is_not_repointed(tmp_path):
    """A store whose artifacts were put elsewhere on purpose (``tracking.artifact_root=``) keeps
    its locations when opened with the default root: the artifacts are only there."""
    out, elsewhere = tmp_path / "out", tmp_path / "big" / "mlartifacts"
    t = Tracker(blank_copy(out), elsewhere, "standard")
    rid = t.create_run("r", {})
    t.log_dict(rid, {"a": 1}, "x.json")
    t2 = tracker(out)
    assert local(t2.client.get_run(rid).info.artifact_uri).is_relative_to(elsewhere)
    assert t2.load_dict(rid, "x.json") == {"a": 1}


def test_a_table_whose_records_are_lost_warns_naming_the_runs(tmp_path, caplog):
    t = tracker(tmp_path)
    parent = t.create_run("standard", {TAG + "kind": "table"})
    kept, lost = (
        t.create_run(f"eval {n}", {TAG + "kind": "eval"}, parent) for n in ("kept", "lost")
    )
    t.log_dict(kept, [{"pair_id": "p0"}], RECORDS)
    t.log_dict(lost, [{"pair_id": "p0"}], RECORDS)
    t.end_run(kept)
    t.end_run(lost)
    shutil.rmtree(local(t.client.get_run(lost).info.artifact_uri) / "records")
    with caplog.at_level(logging.WARNING, logger="oca_bench.run.run_info"):
        closing = finish_parent(t, parent, "| table |")
    assert lost in closing and kept not in closing.split("results:")[0]
    assert f"no {RECORDS}" in closing and lost in caplog.text
    assert lost in t.client.get_run(parent).data.tags["mlflow.note.content"]
    assert t.status(parent) == "FINISHED"


# ---------------------------------------------------------------------------- 7, 10: history


def test_an_ended_run_keeps_its_status_and_reason(tmp_path):
    t = tracker(tmp_path)
    rid = t.create_run("r", {})
    assert t.end_run(rid, "FAILED", "the original reason")
    assert not t.end_run(rid, "FINISHED")  # main: flipped to FINISHED
    assert not t.end_run(rid, "KILLED", "interrupted")
    run = t.client.get_run(rid)
    assert run.info.status == "FAILED" and run.data.tags[REASON] == "the original reason"


@pytest.mark.parametrize("status", ["FAILED", "KILLED", "RUNNING"])
def test_a_rerun_of_an_unfinished_parent_gets_a_new_one(tmp_path, status):
    t = tracker(tmp_path)
    old = t.parent_for_invocation("standard", "k1", {TAG + "git": "first"})
    if status == "RUNNING":  # its process died (SIGKILL)
        t.client.set_tag(old, PID_TAG, str(dead_pid()))
    else:
        t.end_run(old, status, "the original reason")
    new = t.parent_for_invocation("standard", "k1", {TAG + "git": "second"})
    assert new != old  # main: the old parent reopened RUNNING
    was, now = t.client.get_run(old), t.client.get_run(new)
    assert was.info.status == ("KILLED" if status == "RUNNING" else status)
    assert was.data.tags[REASON] == (STALE_REASON if status == "RUNNING" else "the original reason")
    assert was.data.tags[TAG + "git"] == "first" and now.data.tags[TAG + "git"] == "second"
    assert now.data.tags[RESUMES_TAG] == old and now.info.status == "RUNNING"


def test_a_finished_or_live_parent_is_not_resumed(tmp_path):
    t = tracker(tmp_path)
    done = t.parent_for_invocation("standard", "k1", {})
    t.end_run(done)
    again = t.parent_for_invocation("standard", "k1", {})
    assert again != done and RESUMES_TAG not in t.client.get_run(again).data.tags
    beside = t.parent_for_invocation("standard", "k1", {})  # `again` is live (this process)
    assert beside != again and t.status(again) == "RUNNING"
    assert t.client.get_run(beside).data.tags.get(RESUMES_TAG) is None


# ---------------------------------------------------------------------------- 9: stale runs


def test_stale_runs_are_closed_in_every_experiment(tmp_path):
    other = tracker(tmp_path, "zero_shot")
    stale = other.create_run("eval x", {TAG + "kind": "eval"})
    other.client.set_tag(stale, PID_TAG, str(dead_pid()))
    elsewhere = other.create_run("eval y", {})
    other.client.set_tag(elsewhere, HOST_TAG, "another-host")
    other.client.set_tag(elsewhere, PID_TAG, str(dead_pid()))
    live = other.create_run("eval z", {})  # this process: alive
    closed = tracker(tmp_path, "standard").close_stale_runs()
    assert closed == [stale]
    run = other.client.get_run(stale)
    assert run.info.status == "KILLED" and run.data.tags[REASON] == STALE_REASON
    assert other.status(elsewhere) == "RUNNING" and other.status(live) == "RUNNING"


# ---------------------------------------------------------------------------- end to end

TINY = ["+experiment=standard", *FAST, "experiment.baselines=[matr]", "experiment.variants=[base]"]


def _boom(*a, **k):
    raise RuntimeError("boom before any cell")


@pytest.fixture(scope="module")
def history(tmp_path_factory):
    """A real (generated) 7-Scenes root; on ``A``: a run that fails before its cells (FAILED
    parent, fingerprint logged), the data fixed in place, the same command again (trains)."""
    from oca_bench.data.synthetic.generator import generate

    base = tmp_path_factory.mktemp("history")
    root = base / "7scenes"
    generate(
        root, "seven_scenes", domain="seven_scenes_like", scenes=1, frames=12, image_hw=(48, 64)
    )
    out = base / "A"
    args = [*TINY, "data@source=seven_scenes", f"source.root={root}"]
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Evaluator, "run_cells", _boom)
        with pytest.raises(RuntimeError, match="boom"):
            run_experiment(compose_cfg([*args, f"paths.outputs={out}"]))
    pose = sorted(root.rglob("*.pose.txt"))[3]
    pose.write_text(pose.read_text().replace("0.", "0.0", 1))  # fixed in place
    summary = run_experiment(compose_cfg([*args, f"paths.outputs={out}"]))  # main: MlflowException
    return base, args, summary


def parents(out: Path) -> list:
    _, runs = runs_of(out, "standard", "table")
    return sorted(runs, key=lambda r: r.info.start_time)


def test_failed_parent_stays_failed_and_its_rerun_is_a_new_parent(history):
    base, _, summary = history
    first, second = parents(base / "A")
    assert first.info.status == "FAILED"  # main: one parent, flipped to FINISHED
    assert "boom before any cell" in first.data.tags[REASON]  # never overwritten
    assert second.info.run_id == summary["parent_run_id"]
    assert second.info.status == "FINISHED" and REASON not in second.data.tags
    assert second.data.tags[RESUMES_TAG] == first.info.run_id
    # each parent keeps the fingerprint of the data it saw (main: "Changing param values")
    fp = "data.source.fingerprint"
    assert first.data.params[fp] != second.data.params[fp]
    assert summary["cells"]["matr@seven_scenes"]["status"] == "finished"


def test_moved_and_copied_outputs_reuse_everything_and_keep_their_records(history):
    base, args, first = history
    a, b, c = base / "A", base / "B", base / "C"
    shutil.copytree(a, c)
    original = files(a)
    copy = run_experiment(compose_cfg([*args, f"paths.outputs={c}"]))
    assert files(a) == original  # nothing written into the original
    client, evals = runs_of(c, "standard", "eval")
    assert all(local(r.info.artifact_uri).is_relative_to(c) for r in evals)
    shutil.move(a, b)
    # a different command killed on B earlier left a run RUNNING in another experiment
    stale = tracker(b, "zero_shot").create_run("eval x", {TAG + "kind": "eval"})
    tracker(b, "zero_shot").client.set_tag(stale, PID_TAG, str(dead_pid()))
    moved = run_experiment(compose_cfg([*args, f"paths.outputs={b}"]))
    assert not a.exists()  # main: a recreated A/mlartifacts
    for summary in (copy, moved):
        assert summary["stages_trained"] == []
        cell = summary["cells"]["matr@seven_scenes"]
        assert cell["status"] == "reused"
        assert cell["run_id"] == first["cells"]["matr@seven_scenes"]["run_id"]
        table = summary["table"]
        assert " 0 x 1 " not in table and "warning" not in table  # main: "0 x 1", no intervals
        assert "±" in table
    killed = tracker(b, "zero_shot").client.get_run(stale)
    assert killed.info.status == "KILLED" and killed.data.tags[REASON] == STALE_REASON
    for p in parents(b):
        assert p.data.tags.get(PARENT_TAG) is None
    assert os.path.isfile(b / "mlflow.db")


def test_an_interrupted_fit_ends_its_train_run_killed(tmp_path, monkeypatch):
    """Ctrl-C / SIGTERM inside ``trainer.fit``: Lightning's MLflow logger marks the train run
    FAILED first; the stage runner's KILLED ("interrupted") replaces that end, never a reason
    of ours."""
    import lightning as L

    from oca_bench.run import callbacks

    class Interrupt(L.Callback):
        def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
            raise KeyboardInterrupt

    real = callbacks._callbacks  # stages._train imports it when a stage trains
    monkeypatch.setattr(callbacks, "_callbacks", lambda *a: [*real(*a), Interrupt()])
    out = tmp_path / "out"
    with pytest.raises((KeyboardInterrupt, SystemExit)):
        run_experiment(compose_cfg([*TINY, f"paths.outputs={out}"]))
    _, trains = runs_of(out, "standard", "train")
    (run,) = trains
    assert run.info.status == "KILLED", run.info.status
    assert run.data.tags["oca_bench.failure_reason"] == "interrupted"
    _, parents_ = runs_of(out, "standard", "table")
    assert [p.info.status for p in parents_] == ["KILLED"]


def test_a_swallowed_signal_still_ends_the_run_killed(tmp_path, monkeypatch):
    """A SIGTERM recorded by sigterm_interrupts whose exception some code swallowed (an
    ``__del__``: "Exception ignored") does not let the run end FINISHED: the lifecycle raises
    Terminated again, the run ends KILLED, the command would exit 1."""
    from oca_bench.util import interrupts

    t = tracker(tmp_path / "out")
    done = t.create_run("train x", {TAG + "kind": "train"})
    with t.lifecycle(done):
        pass
    monkeypatch.setattr(interrupts, "_received", ["SIGTERM"])
    run_id = t.create_run("train y", {TAG + "kind": "train"})
    with pytest.raises(interrupts.Terminated), t.lifecycle(run_id):
        pass  # the body ran to its end: the signal's exception never came out of it
    assert t.client.get_run(run_id).info.status == "KILLED"
    assert t.client.get_run(run_id).data.tags[REASON] == "interrupted"
    assert t.client.get_run(done).info.status == "FINISHED"


def test_a_second_sigterm_while_the_end_is_written_still_ends_the_run_killed(tmp_path):
    """Interrupted, the lifecycle writes KILLED; a second SIGTERM arriving while it writes (a
    worker pool terminating its processes) waits until the end is written, then raises, so
    the run never stays RUNNING."""
    import os
    import signal

    from oca_bench.util import interrupts

    t = tracker(tmp_path / "out")
    run_id = t.create_run("train z", {TAG + "kind": "train"})
    real_end = t.end_run
    seen = []

    def end_with_a_signal(rid, status, *a, **k):
        os.kill(os.getpid(), signal.SIGTERM)  # held: nothing is raised here
        seen.append(status)
        return real_end(rid, status, *a, **k)

    t.end_run = end_with_a_signal
    with interrupts.sigterm_interrupts(), pytest.raises(interrupts.Terminated):
        with t.lifecycle(run_id):
            raise interrupts.Terminated("received signal SIGTERM")
    assert seen == ["KILLED"]
    assert t.client.get_run(run_id).info.status == "KILLED"
    interrupts._received.clear()  # a new command: no signal recorded
    # a body that ended: the run is FINISHED first, the signal comes after
    done = t.create_run("train w", {TAG + "kind": "train"})
    with interrupts.sigterm_interrupts(), pytest.raises(interrupts.Terminated):
        with t.lifecycle(done):
            pass
    assert t.client.get_run(done).info.status == "FINISHED"
    interrupts._received.clear()


def test_deferred_delivers_each_held_signal_once_to_the_handler_it_found():
    import os
    import signal

    from oca_bench.util import interrupts

    got = []
    previous = signal.signal(signal.SIGTERM, lambda s, f: got.append(s))
    try:
        with interrupts.deferred():
            os.kill(os.getpid(), signal.SIGTERM)
            os.kill(os.getpid(), signal.SIGTERM)
            assert got == []
        assert got == [signal.SIGTERM]
        with interrupts.deferred():
            pass
        assert got == [signal.SIGTERM]  # nothing held, nothing delivered
    finally:
        signal.signal(signal.SIGTERM, previous)
