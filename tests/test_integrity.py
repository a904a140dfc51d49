"""Trustworthy numbers: data fingerprints in the keys, eval-only settings, one evaluation per
cell, MLflow history never rewritten, every run ended, safe checkpoints. Smoke scale, tiny
synthetic data; each test reproduces a fault that main had."""

import copy
import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from e2e_utils import (
    ENV,
    FAST,
    blank_store,
    cli_inproc,
    compose_cfg,
    default_signals,
    runs_of,
    shared_data,
)

from oca_bench import REPO_ROOT
from oca_bench.run.evaluation import Evaluator
from oca_bench.run.experiment import Experiment, run_experiment
from oca_bench.tracking.tracker import HOST, PID_TAG, Tracker
from oca_bench.util.keys import content_key

TINY = ["+experiment=standard", *FAST, "experiment.baselines=[matr]"]


def keys(overrides) -> dict:
    """(stage key, eval key) of every cell, without training anything."""
    exp = Experiment(compose_cfg([*TINY, "experiment.variants=[base,oca]", *overrides]))
    out = {}
    for c in exp.cells:
        last = exp.plan.chain(c)
        out[c.variant] = (last.key, content_key(exp.plan.eval_identity(c, last)))
    return out


@pytest.fixture(scope="module")
def raw_root(tmp_path_factory):
    from oca_bench.data.synthetic.generator import generate

    root = tmp_path_factory.mktemp("raw") / "7scenes"
    generate(
        root, "seven_scenes", domain="seven_scenes_like", scenes=1, frames=12, image_hw=(48, 64)
    )
    return root


# ---------------------------------------------------------------------------- keys


def test_keys_follow_data_content_not_paths(tmp_path, raw_root):
    real = ["data@source=seven_scenes"]
    a = keys([*real, f"source.root={raw_root}", f"paths.outputs={tmp_path / 'a'}"])
    b = keys([*real, f"source.root={raw_root}", f"paths.outputs={tmp_path / 'b'}"])
    assert a == b  # another outputs folder: same stages, same evaluations
    moved = tmp_path / "moved"
    os.rename(raw_root, moved)  # a moved dataset keeps its mtimes and its keys
    try:
        c = keys([*real, f"source.root={moved}", f"paths.outputs={tmp_path / 'a'}"])
        assert c == a
        pose = sorted(moved.rglob("*.pose.txt"))[3]
        pose.write_text(pose.read_text().replace("0.", "0.0", 1))  # fixed in place
        d = keys([*real, f"source.root={moved}", f"paths.outputs={tmp_path / 'a'}"])
    finally:
        os.rename(moved, raw_root)
    assert all(d[v][0] != a[v][0] and d[v][1] != a[v][1] for v in a)
    # synthetic data: identified by its generator, wherever the outputs live
    assert keys([f"paths.outputs={tmp_path / 'a'}"]) == keys([f"paths.outputs={tmp_path / 'c'}"])


EVAL_OVERRIDES = [
    "scale.eval.pnp_iterations=77",
    "scale.eval.pnp_reprojection_px=3.5",
    "scale.eval.coarse_threshold=0.5",
    "scale.eval.coarse_topk=2",
    "scale.eval.num_correspondences=50",
    "scale.eval.fine_topk=2",
    "scale.eval.fine_threshold=0.5",
    "scale.eval.max_test_pairs=2",
]


def test_eval_settings_enter_only_eval_keys(tmp_path):
    base = keys([f"paths.outputs={tmp_path}"])
    for override in EVAL_OVERRIDES:
        new = keys([f"paths.outputs={tmp_path}", override])
        for v in base:
            assert new[v][0] == base[v][0], f"{override} changed a stage key"
            assert new[v][1] != base[v][1], f"{override} left the eval key unchanged"


def test_model_settings_enter_stage_keys(tmp_path):
    base = keys([f"paths.outputs={tmp_path}"])
    new = keys([f"paths.outputs={tmp_path}", "scale.model.fine_dim=8"])
    assert all(new[v][0] != base[v][0] for v in base)


# ---------------------------------------------------------------------------- one tiny store


@pytest.fixture(scope="module")
def store(tmp_path_factory, standard_matr_base):
    """A copy of the session's ``[*TINY, "experiment.variants=[base]"]`` outputs (conftest.py),
    this module's own to change."""
    trained, summary = standard_matr_base
    out = shutil.copytree(trained, tmp_path_factory.mktemp("store") / "out", symlinks=True)
    assert summary["cells"]["matr@seven_scenes"]["status"] == "finished"
    return out, copy.deepcopy(summary)


def rerun(out, *extra):
    return run_experiment(
        compose_cfg([*TINY, "experiment.variants=[base]", f"paths.outputs={out}", *extra])
    )


def statuses(out, kind):
    _, runs = runs_of(out, "standard", kind)
    return {r.info.run_id: r.info.status for r in runs}


def test_eval_only_change_trains_nothing_and_reevaluates(store):
    out, first = store
    again = rerun(out, "scale.eval.pnp_iterations=200")
    assert again["stages_trained"] == []
    assert again["cells"]["matr@seven_scenes"]["status"] == "finished"
    same = rerun(out)  # the first evaluation is read back, not recomputed
    cell = same["cells"]["matr@seven_scenes"]
    assert {k: cell[k] for k in ("run_id", "status")} == {
        "run_id": first["cells"]["matr@seven_scenes"]["run_id"],
        "status": "reused",
    }
    assert cell["weights"] == first["cells"]["matr@seven_scenes"]["weights"]


def test_planted_pickle_is_never_run_and_its_stage_retrained(store, tmp_path):
    out, first = store
    before = {**statuses(out, "train"), **statuses(out, "eval")}
    (key,) = first["stages_trained"]
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    ckpt = out / "cache" / "stages" / key / "model.pt"
    ckpt.write_bytes(pickle.dumps({"state_dict": Payload()}))
    summary = rerun(out, "scale.eval.pnp_iterations=300")  # a new evaluation needs the stage
    assert not marker.exists()
    assert summary["checkpoints_quarantined"] == [key] and summary["stages_trained"] == [key]
    assert summary["cells"]["matr@seven_scenes"]["status"] == "finished"
    kept = list((out / "cache" / "stages" / "quarantine").glob(f"{key}-*/model.pt"))
    assert len(kept) == 1 and b"pwned" in kept[0].read_bytes()
    # finished runs of earlier invocations are never relabelled (main: "process died")
    after = {**statuses(out, "train"), **statuses(out, "eval")}
    assert all(after[r] == s for r, s in before.items()), (before, after)


def test_truncated_checkpoint_is_moved_aside_and_retrained(store):
    out, first = store
    (key,) = first["stages_trained"]
    ckpt = out / "cache" / "stages" / key / "model.pt"
    ckpt.write_bytes(ckpt.read_bytes()[: ckpt.stat().st_size // 2])
    summary = rerun(out, "scale.eval.pnp_iterations=400")
    assert summary["checkpoints_quarantined"] == [key] and summary["stages_trained"] == [key]
    assert summary["cells"]["matr@seven_scenes"]["status"] == "finished"
    import torch

    torch.load(ckpt, weights_only=True)  # the retrained one loads as plain tensors


def test_an_exception_fails_the_parent_and_the_eval_run(store, monkeypatch):
    out, _ = store

    def boom(*a, **k):
        raise RuntimeError("boom in log_eval")

    monkeypatch.setattr(Evaluator, "log_eval", boom)
    with pytest.raises(RuntimeError, match="boom"):
        rerun(out, "scale.eval.pnp_iterations=500")
    client, parents = runs_of(out, "standard", "table")
    newest = max(parents, key=lambda r: r.info.start_time)
    assert newest.info.status == "FAILED"
    assert "boom" in newest.data.tags["oca_bench.failure_reason"]
    assert "RUNNING" not in {**statuses(out, "eval"), **statuses(out, "train")}.values()


def test_stale_evaluation_runs_are_killed_on_resume(store):
    out, _ = store
    cfg = compose_cfg(
        [*TINY, "experiment.variants=[base]", f"paths.outputs={out}", "scale.eval.fine_topk=2"]
    )
    exp = Experiment(cfg)
    (cell,) = exp.cells
    last = exp.plan.chain(cell)
    ident = exp.plan.eval_identity(cell, last)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    tracker = Tracker(cfg.tracking.uri, cfg.tracking.artifact_root, "standard")
    stale = tracker.create_run("matr@seven_scenes", exp.evaluator.eval_tags(cell, last, ident))
    tracker.client.set_tag(stale, PID_TAG, str(dead.pid))  # its process is gone
    alive = tracker.create_run("other", {"oca_bench.kind": "eval", "oca_bench.eval_key": "x"})
    summary = rerun(out, "scale.eval.fine_topk=2")
    assert summary["cells"]["matr@seven_scenes"]["status"] == "finished"
    assert tracker.status(stale) == "KILLED"
    assert tracker.status(alive) == "RUNNING"  # another key, a live process: left alone
    tracker.end_run(alive, "FINISHED")


def test_failed_sweep_job_fails_the_sweep_parent(tmp_path, monkeypatch):
    from hydra.core.utils import JobReturn, JobStatus

    from oca_bench.run.sweep import PARENT_ENV, MultirunCallback

    cfg = compose_cfg([*TINY, f"paths.outputs={tmp_path}"])
    tracker = Tracker(cfg.tracking.uri, cfg.tracking.artifact_root, "standard")
    parent = tracker.create_run("standard sweep", {"oca_bench.kind": "table"})
    monkeypatch.setenv(PARENT_ENV, parent)
    ok = JobReturn(status=JobStatus.COMPLETED, _return_value={})
    MultirunCallback().on_job_end(cfg, ok)
    assert tracker.status(parent) == "RUNNING"
    bad = JobReturn(status=JobStatus.FAILED, _return_value=ValueError("job exploded"))
    MultirunCallback().on_job_end(cfg, bad)
    run = tracker.client.get_run(parent)
    assert run.info.status == "FAILED"
    assert "job exploded" in run.data.tags["oca_bench.failure_reason"]


# ---------------------------------------------------------------------------- processes


def _cmd(out, *extra):
    return [
        sys.executable,
        "-m",
        "oca_bench",
        *TINY,
        "experiment.variants=[base]",
        f"paths.outputs={out}",
        *shared_data(),
        *extra,
    ]


def _start(tmp_path, *extra, **popen) -> subprocess.Popen:
    """The standard smoke command of these tests (with ``extra`` overrides), started (stderr
    piped)."""
    blank_store(tmp_path)
    return subprocess.Popen(
        _cmd(tmp_path, *extra),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=ENV,
        cwd=REPO_ROOT,
        **popen,
    )


def test_two_identical_experiments_evaluate_each_cell_once(tmp_path):
    """Two invocations of one command at once: a process of its own and this process, which
    starts once the other holds its stage's lock (or has trained it), so both race for the
    stage and the evaluation. (Two processes of their own: about twice the time, for the same
    locks and the same store.)"""
    longer = "scale.train.epochs_pretrain=5"  # a few seconds inside the stage's lock
    p = _start(tmp_path, longer, text=True)
    stages = tmp_path / "cache" / "stages"
    deadline = time.time() + 300
    while time.time() < deadline and p.poll() is None:
        if list(stages.glob("*.lock")) or list(stages.glob("*/model.pt")):
            break
        time.sleep(0.05)
    # the same arguments, less the overlays (nothing a key depends on)
    mine = cli_inproc(_cmd(tmp_path, longer)[3:], None, fast=False)
    _, err = p.communicate(timeout=600)
    assert p.returncode == 0, err[-3000:]
    assert mine.returncode == 0, mine.stderr[-3000:]
    _, evals = runs_of(tmp_path, "standard", "eval")
    assert [r.data.tags["mlflow.runName"] for r in evals] == ["eval matr@seven_scenes"]
    _, trains = runs_of(tmp_path, "standard", "train")
    assert len(trains) == 1 and trains[0].info.status == "FINISHED"
    _, parents = runs_of(tmp_path, "standard", "table")
    # two invocations, two parents: the second never takes over the first's live parent
    assert len(parents) == 2 and all(r.info.status == "FINISHED" for r in parents)
    client = runs_of(tmp_path, "standard")[0]
    for p in parents:  # each parent's table lists both cells
        (cells,) = [a.path for a in client.list_artifacts(p.info.run_id, "cells")]
        got = json.loads(
            Path(client.download_artifacts(p.info.run_id, cells, str(tmp_path))).read_text()
        )["cells"]  # the job's record: {"job": ..., "cells": ...}
        assert set(got) == {"matr@seven_scenes"}
        assert got["matr@seven_scenes"]["run_id"] == evals[0].info.run_id


def test_sigterm_inside_training_ends_every_run_in_process(tmp_path, monkeypatch):
    """The command line (in this process) gets a real SIGTERM from inside its first training
    step: the handler's exception ends the train run and the parent KILLED, one line, exit 1.
    The same in a process of its own: test_sigterm_ends_every_run (slow)."""
    import lightning as L

    from oca_bench.run import callbacks

    class Sigterm(L.Callback):
        def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)  # the handler raises here, at once

    real = callbacks._callbacks  # stages._train imports it when a stage trains
    monkeypatch.setattr(callbacks, "_callbacks", lambda *a: [*real(*a), Sigterm()])
    r = cli_inproc([*TINY, "experiment.variants=[base]"], tmp_path)
    assert r.returncode == 1, r.stderr[-3000:]
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    assert [x for x in r.stderr.splitlines() if "interrupted" in x] == [
        "interrupted (SIGTERM): the runs in progress are marked KILLED; rerun the same command "
        "to resume"
    ], r.stderr[-3000:]
    _, runs = runs_of(tmp_path, "standard")
    status = {x.data.tags.get("oca_bench.kind"): x.info.status for x in runs}
    assert status == {"table": "KILLED", "train": "KILLED"}, status
    assert all(x.data.tags.get("oca_bench.host") == HOST for x in runs)


@pytest.mark.slow  # a process of its own (about 25 s); by default: the in-process test above
def test_sigterm_ends_every_run(tmp_path):
    # a pretraining of 200 epochs (a smoke one takes well under the second waited below), so
    # that the signal lands inside it however fast the machine
    p = _start(tmp_path, "scale.train.epochs_pretrain=200", preexec_fn=default_signals)
    stages = tmp_path / "cache" / "stages"
    deadline = time.time() + 300
    try:
        while time.time() < deadline and p.poll() is None and not list(stages.glob("*.lock")):
            time.sleep(0.1)
        time.sleep(1.0)  # inside the first stage's training
        assert p.poll() is None, "the run ended before it could be stopped"
        p.send_signal(signal.SIGTERM)
        p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode != 0
    _, runs = runs_of(tmp_path, "standard")
    status = {r.data.tags.get("oca_bench.kind"): r.info.status for r in runs}
    assert status == {"table": "KILLED", "train": "KILLED"}, status
    assert all(r.data.tags.get("oca_bench.host") == HOST for r in runs)
