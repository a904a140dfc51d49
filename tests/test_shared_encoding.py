"""X+Ref and X+Zero-OCA evaluated in one pass (one encoding per pair, one head per OCA layer)
give exactly the records of two separate evaluations: module level for every baseline, and an
experiment's evaluator end to end (slow)."""

import json

import pytest
import torch
from test_lit import LIT, OCA_ON, loader, trainer
from toy_batch import scale_config, toy_batch_for_scale

from oca_bench.models.lit import I2PLitModule
from oca_bench.oca.layer import build_oca

TIMES = ("time_model_s", "time_pnp_s")
BASELINES = ["matr", "flow_i2p", "bridge", "ca_i2p", "ldf_i2p"]


@pytest.fixture(scope="module")
def batches():
    return [toy_batch_for_scale("smoke", s) for s in (0, 1, 2)]


def _test(module, batches):
    trainer().test(module, loader(batches), verbose=False)


def _module(baseline, oca, state=None):
    m = I2PLitModule(**scale_config("smoke")["model"], baseline=baseline, oca=oca, **LIT)
    if state is not None:
        m.load_state_dict(state)
    return m


def _plain(records):
    return [{k: v for k, v in r.items() if k not in TIMES} for r in records]


@pytest.mark.parametrize("baseline", BASELINES)
def test_heads_give_the_records_of_separate_modules(batches, baseline):
    torch.manual_seed(0)
    base = _module(baseline, None)
    # a little training so that the heads match something (a random net's fine pairs are few)
    trainer(max_epochs=2).fit(base, loader(batches))
    state = base.state_dict()
    zero = _module(baseline, {**OCA_ON, "trace": True}, state)
    _test(base, batches)
    _test(zero, batches)
    shared = _module(baseline, None, state)
    shared.test_heads = {"ref": None, "zero_oca": build_oca({**OCA_ON, "trace": True})}
    _test(shared, batches)
    assert shared.test_records == []  # the heads' records go to head_results only
    ref, zoca = shared.head_results["ref"], shared.head_results["zero_oca"]
    assert _plain(ref["records"]) == _plain(base.test_records)
    assert _plain(zoca["records"]) == _plain(zero.test_records)
    assert ref["metrics"] == base.test_metrics and zoca["metrics"] == zero.test_metrics
    # OCA ran in its head and (Matr: measured) changes the matches, so the heads differ
    assert zoca["examples"][0]["oca_trace"] and "oca_trace" not in ref["examples"][0]
    if baseline == "matr":
        assert _plain(ref["records"]) != _plain(zoca["records"])
    assert sum(r["n_corr"] for r in base.test_records) > 0
    for a, b in zip(zoca["examples"], zero.test_examples, strict=True):
        assert (a["corr_uv"] == b["corr_uv"]).all() and a["oca_trace"] == b["oca_trace"]
    assert all(r["time_model_s"] > 0 for r in zoca["records"])


@pytest.mark.slow
def test_experiment_evaluates_ref_and_zero_oca_in_one_pass_with_equal_records(
    tmp_path, monkeypatch
):
    from e2e_utils import compose_cfg

    from oca_bench.run import evaluation
    from oca_bench.run.experiment import run_experiment

    shared_groups, tests = [], []
    orig_shared, orig_test = evaluation.Evaluator.evaluate_shared, evaluation.Evaluator.test

    def spy_shared(self, cells, *a, **kw):
        shared_groups.append(sorted(self.plan.cell_name(c) for c in cells))
        return orig_shared(self, cells, *a, **kw)

    def spy_test(self, *a, **kw):
        tests.append(1)
        return orig_test(self, *a, **kw)

    monkeypatch.setattr(evaluation.Evaluator, "evaluate_shared", spy_shared)
    monkeypatch.setattr(evaluation.Evaluator, "test", spy_test)
    over = ["+experiment=zero_shot", "scale=smoke", "experiment.baselines=[matr]"]
    cfg = compose_cfg([*over, f"paths.outputs={tmp_path / 'a'}"])
    summary = run_experiment(cfg)
    assert len(summary["evaluations_computed"]) == 3
    # matr+ref and matr+zero_oca share one pass; matr+oca (other weights) has its own
    assert shared_groups == [["matr+ref@scannet", "matr+zero-oca@scannet"]], shared_groups
    assert len(tests) == 2

    def records(out):
        got = {}
        for p in (out / "cache" / "evals").glob("*.json"):
            r = json.loads(p.read_text())
            got[(r["params"]["variant"], json.dumps(r["identity"]["oca"]))] = _plain(r["records"])
        return got

    # the same stages evaluated cell by cell (no sharing) in a fresh store
    import shutil

    shutil.copytree(tmp_path / "a" / "cache" / "stages", tmp_path / "b" / "cache" / "stages")
    monkeypatch.setattr(evaluation.Evaluator, "encoding_key", lambda self, cell: id(cell))
    shared_groups.clear()
    cfg = compose_cfg([*over, f"paths.outputs={tmp_path / 'b'}"])
    summary = run_experiment(cfg)
    assert shared_groups == [] and summary["stages_trained"] == []
    assert records(tmp_path / "a") == records(tmp_path / "b")
