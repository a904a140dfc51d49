"""trainer.processes: an experiment's cell groups in worker processes give the serial run's
stages and records, and every run under one parent."""

import json

import pytest
from e2e_utils import cli, runs_of

from oca_bench.run.parallel import interleave


def test_interleave_alternates_seeds_and_keeps_each_seeds_order():
    groups = [["a0", 0], ["b0", 0], ["c0", 0], ["a1", 1], ["b1", 1], ["a2", 2]]
    got = interleave(groups, lambda g: g[1])
    assert [g[0] for g in got] == ["a0", "a1", "a2", "b0", "b1", "c0"]
    assert interleave([], lambda g: g) == []


def _records(out):
    got = {}
    for p in (out / "cache" / "evals").glob("*/result.json"):
        r = json.loads(p.read_text())
        key = (r["params"]["baseline"], r["params"]["variant"], r["params"]["seed"])
        got[key] = [{k: v for k, v in x.items() if not k.startswith("time_")} for x in r["records"]]
    return got


def _weights(out):
    metas = (out / "cache" / "stages").glob("*/meta.json")
    return sorted(json.loads(p.read_text())["weights_sha256"] for p in metas)


@pytest.mark.slow
def test_two_processes_give_the_serial_runs_stages_and_records(tmp_path):
    args = [
        "+experiment=zero_shot",
        "experiment.baselines=[matr]",
        "experiment.seeds=[0,1]",
        "trainer.num_threads=1",
    ]
    par = cli([*args, "trainer.processes=2"], tmp_path / "par")
    assert par.returncode == 0, par.stderr[-3000:]
    ser = cli(args, tmp_path / "ser")
    assert ser.returncode == 0, ser.stderr[-3000:]
    recs = _records(tmp_path / "par")
    assert len(recs) == 6 and recs == _records(tmp_path / "ser")
    assert len(_weights(tmp_path / "par")) == 6  # per seed: pretraining, +Ref and +OCA continue
    assert _weights(tmp_path / "par") == _weights(tmp_path / "ser")
    _, runs = runs_of(tmp_path / "par", "zero_shot")
    parents = [r for r in runs if r.data.tags.get("oca_bench.kind") == "table"]
    assert len(parents) == 1 and all(r.info.status == "FINISHED" for r in runs)
    kinds = sorted(r.data.tags.get("oca_bench.kind") for r in runs)
    assert kinds.count("eval") == 6
    pid = parents[0].info.run_id
    assert all(r.data.tags.get("mlflow.parentRunId") == pid for r in runs if r is not parents[0])
    assert "Matr+Zero-OCA" in par.stdout
    last = par.stdout.strip().splitlines()[-3]  # then the parent run, where to look
    assert (
        last.startswith("zero_shot: 6 cells (3 x 2 seed(s)); 6 stages trained")
        and "2 process" in last
    )


@pytest.mark.slow
def test_sigterm_stops_the_workers_and_ends_every_run(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    from e2e_utils import ENV, FAST, default_signals

    from oca_bench import REPO_ROOT

    args = ["+experiment=zero_shot", "experiment.baselines=[matr]", "experiment.seeds=[0,1]"]
    cmd = [sys.executable, "-m", "oca_bench", *args, "trainer.processes=2", *FAST]
    p = subprocess.Popen(
        [*cmd, f"paths.outputs={tmp_path}"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
        cwd=REPO_ROOT,
        preexec_fn=default_signals,
    )
    deadline = time.time() + 300
    try:  # until a worker trains a stage (its lock file appears)
        while time.time() < deadline and p.poll() is None:
            if list((tmp_path / "cache" / "stages").glob("*.lock")):
                break
            time.sleep(0.1)
        assert p.poll() is None, "the run ended before it could be stopped"
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 1 and "interrupted (SIGTERM)" in err, err[-2000:]
    _, runs = runs_of(tmp_path, "zero_shot")
    status = {r.info.status for r in runs}
    assert "RUNNING" not in status and "KILLED" in status, status


def test_summary_line_states_cells_seeds_work_and_time():
    from types import SimpleNamespace

    from oca_bench.run.experiment import Experiment

    fake = SimpleNamespace(
        name="zero_shot",
        processes=2,
        plan=SimpleNamespace(seeds=(0, 1, 2)),
    )
    summary = {
        "cells": {f"c{i}": {} for i in range(36)},
        "stages_trained": ["a"] * 30,
        "stages_reused": [],
        "evaluations_computed": ["e"] * 36,
        "evaluations_reused": [],
    }
    line = Experiment.summary_line(fake, summary, 725.4)
    assert line == (
        "zero_shot: 36 cells (12 x 3 seed(s)); 30 stages trained, 0 reused; "
        "36 evaluations computed, 0 reused; 2 process(es); 12 min 5 s"
    )


def test_pick_starts_no_group_that_would_wait_on_a_running_groups_stage():
    """A free worker takes the first group whose chain shares no unfinished stage with a
    running group's chain; where every group would wait, the first (it waits on the lock)."""
    from oca_bench.run.parallel import pick

    needs = [["p0", "r0"], ["p0", "o0"], ["p1", "r1"], ["q0", "x"]]
    done: set[str] = set()
    # group 0 trains p0: group 1 would wait on it, group 2 needs nothing running
    assert pick([1, 2, 3], needs, [0], done.__contains__) == 2
    assert pick([1, 3], needs, [0, 2], done.__contains__) == 3
    done.add("p0")  # p0 trained: group 1 needs only its own stage now
    assert pick([1, 3], needs, [0], done.__contains__) == 1
    done.discard("p0")
    assert pick([1], needs, [0], done.__contains__) == 1  # nothing else left: the first
    assert pick([2, 1], needs, [], done.__contains__) == 2  # nothing running: the order
