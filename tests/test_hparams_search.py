"""hparams_search=oca_zero_shot (conf/hparams_search/, lightning-hydra-template's convention):
Hydra's Optuna sweeper tunes OCA's tau / gamma / omega on the source's validation pairs; each
trial is a job of one sweep whose runs are children of its parent; the job returns the
objective; the parent gets the best trial. A search never reads a test pair (issue 29 item 7.2).
"""

import math

import pytest
import yaml
from e2e_utils import cli_inproc, runs_of
from omegaconf import OmegaConf

from oca_bench.config import preflight
from oca_bench.config.preflight import check_command_line
from oca_bench.config.schema import UsageError
from oca_bench.run.sweep import BEST, OBJECTIVE, TRIAL_TAG, publish_search, trial_objective
from oca_bench.tracking.tracker import TAG, Tracker

SEARCH = ["hparams_search=oca_zero_shot", "scale=smoke"]


def _optuna():
    pytest.importorskip("optuna")
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")


def test_a_search_is_checked_at_the_ends_of_its_intervals():
    """Preflight validates each swept key at both ends of its interval (the trials are drawn
    while the search runs): gamma = 0 or omega = 2 fail before anything runs."""
    _optuna()
    assert check_command_line(SEARCH) == 4  # the first ends, then each key at its other end
    with pytest.raises(UsageError, match=r"^oca.gamma=0.0: expected a number > 0 \(sweep job"):
        check_command_line([*SEARCH, "oca.gamma=interval(0, 4)"])
    with pytest.raises(UsageError, match=r"^oca.omega=2.0: expected a number in \[0, 1\]"):
        check_command_line([*SEARCH, "oca.omega=interval(0.5, 2)"])


def test_a_search_never_evaluates_test_pairs():
    _optuna()
    with pytest.raises(UsageError, match="never reads test pairs; set scale.eval.split=val"):
        check_command_line([*SEARCH, "scale.eval.split=test"])
    with pytest.raises(UsageError, match=r"optimized_metric='test/RR': expected one of val/IR"):
        check_command_line([*SEARCH, "optimized_metric=test/RR"])
    check_command_line([*SEARCH, "optimized_metric=val/RR", "variant=oca"])


def test_without_the_optuna_sweeper_a_search_is_one_line(monkeypatch):
    monkeypatch.setattr(preflight, "search_plugin_missing", lambda: ["optuna"])
    with pytest.raises(UsageError) as e:
        check_command_line(SEARCH)
    msg = str(e.value)
    assert msg.startswith("hparams_search=oca_zero_shot: needs Hydra's Optuna sweeper"), msg
    assert "pip install -e '.[search]'" in msg and "\n" not in msg
    check_command_line(["experiment=ablation", "scale=smoke"])  # no search: nothing needed


def _store(tmp_path):
    cfg = OmegaConf.create(
        {
            "tracking": {"uri": f"sqlite:///{tmp_path}/mlflow.db", "artifact_root": str(tmp_path)},
            "experiment": {"name": "search"},
            "optimized_metric": "val/IR",
            "tags": [],
        }
    )
    t = Tracker(cfg.tracking.uri, tmp_path / "mlartifacts", "search")
    return cfg, t


def test_a_trial_returns_the_mean_objective_of_its_cells_and_logs_it(tmp_path):
    cfg, t = _store(tmp_path)
    parent = t.create_run("p", {TAG + "kind": "table"})
    a = t.create_run("a", {TAG + "kind": "eval"}, parent)
    b = t.create_run("b", {TAG + "kind": "eval"}, parent)
    t.log_metrics(a, {"val/IR": 0.2})
    t.log_metrics(b, {"val/IR": 0.4})
    cells = {"x": {"run_id": a, "status": "finished"}, "y": {"run_id": b, "status": "reused"}}
    summary = {"parent_run_id": parent, "cells": cells}
    assert trial_objective(cfg, summary) == pytest.approx(0.3)
    for r in (a, b):
        run = t.client.get_run(r)
        assert run.data.tags[TRIAL_TAG] == "0" and OBJECTIVE in run.data.metrics
    assert t.client.get_run(parent).data.metrics[OBJECTIVE] == pytest.approx(0.3)
    failed = {"parent_run_id": parent, "cells": {"z": {"run_id": None, "status": "failed"}}}
    assert math.isnan(trial_objective(cfg, failed))  # the sweeper counts the trial failed


def test_the_search_parent_gets_the_best_trial(tmp_path, capsys):
    _, t = _store(tmp_path)
    parent = t.create_run("p", {TAG + "kind": "table"})
    for trial, (tau, value) in enumerate([(0.1, 0.2), (0.2, 0.5)]):
        run = t.create_run(f"e{trial}", {TAG + "kind": "eval", TRIAL_TAG: str(trial)}, parent)
        t.log_params(run, {"oca.tau": tau})
        t.log_metrics(run, {OBJECTIVE: value})
    best = {"name": "optuna", "best_params": {"oca.tau": 0.2}, "best_value": 0.5}
    (tmp_path / "optimization_results.yaml").write_text(yaml.safe_dump(best))
    text = publish_search(t, parent, tmp_path, "val/IR")
    run = t.client.get_run(parent)
    assert run.data.params["best.oca.tau"] == "0.2" and run.data.metrics[BEST] == 0.5
    assert "| 0 | 0.1 | 0.2000 |" in text and "| 1 | 0.2 | 0.5000 |" in text
    assert "best parameters: {'oca.tau': 0.2} (val/IR = 0.5)" in capsys.readouterr().out


@pytest.mark.slow  # about 70 s: three trials, the first trains two smoke stages
def test_three_trials_are_child_runs_of_one_sweep_parent_and_never_read_test_pairs(
    tmp_path, monkeypatch
):
    _optuna()
    from oca_bench.run.data_roles import DataRoles

    splits = []
    loader = DataRoles.loader

    def spy(self, role, split_protocol, split, *args, **kwargs):
        splits.append(split)
        return loader(self, role, split_protocol, split, *args, **kwargs)

    monkeypatch.setattr(DataRoles, "loader", spy)
    r = cli_inproc([*SEARCH, "hydra.sweeper.n_trials=3"], tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "test" not in splits and "val" in splits, splits  # never a test pair
    client, parents = runs_of(tmp_path, "oca_zero_shot_search", "table")
    assert len(parents) == 1
    parent = parents[0]
    _, evals = runs_of(tmp_path, "oca_zero_shot_search", "eval")
    assert len(evals) == 3
    assert {e.data.tags["mlflow.parentRunId"] for e in evals} == {parent.info.run_id}
    assert sorted(e.data.tags[TRIAL_TAG] for e in evals) == ["0", "1", "2"]
    for e in evals:
        assert {"oca.tau", "oca.gamma", "oca.omega"} <= set(e.data.params)
        assert e.data.params["eval.split"] == "val"
        assert e.data.metrics[OBJECTIVE] == e.data.metrics["val/IR"]
        assert not [m for m in e.data.metrics if m.startswith("test/")]
    assert len({e.data.params["oca.tau"] for e in evals}) == 3  # three different trials
    top = max(e.data.metrics[OBJECTIVE] for e in evals)
    p = parent.data.params
    best = [e for e in evals if e.data.params["oca.tau"] == p["best.oca.tau"]]  # a tie: any
    assert len(best) == 1 and best[0].data.metrics[OBJECTIVE] == top == parent.data.metrics[BEST]
    for k in ("oca.gamma", "oca.omega"):
        assert p[f"best.{k}"] == best[0].data.params[k]
    assert parent.info.status == "FINISHED" and "hparams_search" not in parent.info.run_name
    assert "best parameters: {'oca.tau'" in r.stdout


def test_the_evaluated_split_enters_the_evaluation_key_only(tmp_path):
    """scale.eval.split=val gives other evaluation keys (a validation result never stands for
    a test one) and the same stage keys; absent, the keys are those of before."""
    from e2e_utils import compose_cfg

    from oca_bench.run.experiment import Experiment
    from oca_bench.util.keys import content_key

    def keys(*extra):
        cfg = compose_cfg(
            ["+experiment=ablation", "scale=smoke", f"paths.outputs={tmp_path}", *extra]
        )
        exp = Experiment(cfg, {"overrides": [], "sweep_keys": [], "sweep_parent": None})
        (cell,) = exp.cells
        last = exp.plan.chain(cell)
        return last.key, content_key(exp.plan.eval_identity(cell, last))

    stage, test = keys()
    stage_val, val = keys("+scale.eval.split=val")
    assert stage == stage_val and test != val
