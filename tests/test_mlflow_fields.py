"""MLflow's own fields on our client-made runs: dataset inputs (eval: testing, train: training),
system metrics on train runs, each stage's checkpoint reachable from its train run (tags,
``checkpoint/meta.json``, :func:`oca_bench.stages.load_stage_module`), the paper's numbers as
``paper/<M>`` metrics on eval runs, and ``MLFLOW_TRACKING_URI`` honoured by the config."""

import json
import os
import time
from pathlib import Path

import pytest
import torch
from e2e_utils import FAST, compose_cfg, runs_of

from oca_bench.report.paper import paper_metrics, paper_values
from oca_bench.run.checkpoints import load_stage_module
from oca_bench.run.experiment import Experiment, run_experiment
from oca_bench.run.stage_cache import CHECKPOINT_SHA_TAG, CHECKPOINT_TAG, StageCache
from oca_bench.tracking.fields import CONTEXT_TAG, data_digest, dataset_input, system_metrics
from oca_bench.util.keys import file_sha256

ARGS = ["+experiment=zero_shot", "experiment.baselines=[matr]", *FAST]
EXTRAS = ["tracking.system_metrics_interval_s=1"]


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("mlflow_fields")
    t0 = time.time()
    env = os.environ.get("MLFLOW_TRACKING_URI")
    cfg = compose_cfg([*ARGS, f"paths.outputs={out}", *EXTRAS])
    summary = run_experiment(cfg)
    summary["elapsed_s"] = time.time() - t0
    # Lightning's MLFlowLogger exports the store's URI; the stages put the variable back
    assert os.environ.get("MLFLOW_TRACKING_URI") == env
    assert all(r["status"] == "finished" for r in summary["cells"].values()), summary["cells"]
    return out, cfg, summary


def _inputs(run, context):
    return [d for d in run.inputs.dataset_inputs if {CONTEXT_TAG: context}.items() <= _tags(d)]


def _tags(d) -> dict:
    return {t.key: t.value for t in d.tags}.items()


def test_eval_runs_have_their_test_data_as_dataset_input(smoke):
    out, cfg, _ = smoke
    client, evals = runs_of(out, "zero_shot", "eval")
    assert len(evals) == 3
    ident_digest = data_digest(Experiment(cfg).data.identity("scannet"))
    for r in evals:
        full = client.get_run(r.info.run_id)
        (d,) = _inputs(full, "testing")
        tags = dict(_tags(d))
        assert d.dataset.name == "scannet/test" and d.dataset.digest == ident_digest
        assert len(d.dataset.digest) <= 36 and tags["oca_bench.synthetic"] == "true"
        assert d.dataset.source_type == "code"  # the generator's identity
        src = json.loads(d.dataset.source)["tags"]
        assert src["generator"] == "oca_bench.data.synthetic" and src["domain"] == "scannet_like"
        assert json.loads(d.dataset.profile)["pairs"] == 3  # smoke: 3 test pairs


def test_train_runs_have_training_input_system_metrics_and_checkpoint(smoke):
    out, _, summary = smoke
    client, trains = runs_of(out, "zero_shot", "train")
    assert len(trains) == 3  # matr pretrain, +ref and +oca continue
    cache = StageCache(out / "cache" / "stages")
    uri = f"sqlite:///{out}/mlflow.db"
    for r in trains:
        full = client.get_run(r.info.run_id)
        key = full.data.tags["oca_bench.stage_key"]
        (d,) = _inputs(full, "training")
        assert d.dataset.name == "seven_scenes/train"
        assert d.dataset.digest == data_digest(cache.meta(key)["config"]["data"])
        system = [k for k in full.data.metrics if k.startswith("system/")]
        assert "system/cpu_utilization_percentage" in system, sorted(full.data.metrics)
        # the checkpoint: tags, the card, no copy by default, the load helper
        path = Path(full.data.tags[CHECKPOINT_TAG])
        assert path.is_absolute() and path == cache.ckpt(key).resolve()
        assert file_sha256(path) == full.data.tags[CHECKPOINT_SHA_TAG] == cache.meta(key)["sha256"]
        card = json.loads(
            Path(
                client.download_artifacts(r.info.run_id, "checkpoint/meta.json", str(out / key))
            ).read_text()
        )
        assert card["key"] == key and card["path"] == str(path) and card["module_kwargs"]
        arts = [a.path for a in client.list_artifacts(r.info.run_id, "checkpoint")]
        assert arts == ["checkpoint/meta.json"]
        want = cache.load(key)["state_dict"]
        for module in (
            load_stage_module(r.info.run_id, tracking_uri=uri),
            load_stage_module(key, cache_root=cache.root, scale_eval="smoke", oca=None),
        ):
            got = module.state_dict()
            assert set(got) == set(want) and all(torch.equal(got[k], want[k]) for k in want)


def test_eval_runs_carry_the_papers_numbers(smoke):
    out, _, _ = smoke
    _, evals = runs_of(out, "zero_shot", "eval")
    paper = paper_values("zero_shot", as_fraction=True)
    for r in evals:
        v = r.data.tags["oca_bench.variant"]
        cell = paper[(paper["baseline"] == "matr") & (paper["variant"] == v)]
        want = {f"paper/{m}": x for m, x in zip(cell["metric"], cell["value"])}
        assert set(want) == {"paper/IR", "paper/RR"}
        assert {k: r.data.metrics[k] for k in want} == pytest.approx(want)
        # the run's description: ours beside the paper's, with the pair count
        note = r.data.tags["mlflow.note.content"]
        n = int(r.data.params["num_test_pairs"])
        assert f"{n} test pairs" in note
        assert f"| RR | {r.data.metrics['test/RR']:.3f} | {want['paper/RR']:.3f} |" in note
    # none where the paper printed nothing: Matr (base) is not in Table 5, nor any other target
    assert paper_metrics(["zero_shot"], "matr", "base", "scannet", {}) == {}
    assert paper_metrics(["zero_shot"], "matr", "oca", "seven_scenes", {}) == {}
    # an ablation's cell is its swept value
    t2 = paper_metrics(["ablation_T"], "matr", "oca", "seven_scenes", {"oca": {"T": 2}})
    assert t2 == pytest.approx({"paper/IR": 0.554, "paper/RR": 0.510})


def test_tracking_settings_enter_no_stage_or_eval_key(smoke, tmp_path):
    out, cfg, _ = smoke
    other = compose_cfg(
        [
            *ARGS,
            f"paths.outputs={out}",
            "tracking.system_metrics=false",
            "tracking.log_checkpoints=true",
        ]
    )
    a, b = Experiment(cfg), Experiment(other)
    for cell in a.cells:
        assert a.plan.chain(cell).key == b.plan.chain(cell).key
        ident = a.plan.eval_identity(cell, a.plan.chain(cell))
        assert ident == b.plan.eval_identity(cell, b.plan.chain(cell))


def test_log_checkpoints_copies_the_file(smoke):
    out, cfg, _ = smoke
    from oca_bench.run.stages import StageRunner

    exp = Experiment(cfg)
    cache = StageCache(out / "cache" / "stages")
    cell = exp.cells[0]
    spec = exp.plan.chain(cell)
    tracking = {**exp.config["tracking"], "log_checkpoints": True}
    runner = StageRunner(cache, exp.tracker, None, None, None, tracking=tracking)
    run_id = exp.tracker.create_run("copy", {"oca_bench.kind": "test"})
    module = load_stage_module(spec.key, cache_root=cache.root, scale_eval="smoke")
    runner.log_checkpoint(run_id, spec, module)
    arts = {a.path for a in exp.tracker.client.list_artifacts(run_id, "checkpoint")}
    assert arts == {"checkpoint/meta.json", "checkpoint/model.pt"}


def test_real_data_digest_is_the_fingerprint_and_source_the_root(tmp_path):
    fp = "ab" * 32
    ident = {"data": {"format": "seven_scenes"}, "split": "official", "fingerprint": fp}
    d = dataset_input("seven_scenes", "test", ident, "testing", root=str(tmp_path), num_pairs=5)
    assert d.dataset.digest == fp[:36] and d.dataset.source_type == "local"
    assert json.loads(d.dataset.source)["uri"] == str(tmp_path)
    assert {t.key: t.value for t in d.tags}[CONTEXT_TAG] == "testing"


def test_system_metrics_off_and_never_failing():
    with system_metrics("no-such-run", "sqlite:///nowhere/x.db", None) as monitor:
        assert monitor is None
    # a broken store: warnings only, the body runs to its end
    done = []
    with system_metrics("no-such-run", "sqlite:////nonexistent/dir/x.db", 0.1):
        done.append(1)
    assert done == [1]


def test_mlflow_tracking_uri_env_replaces_the_store(monkeypatch, tmp_path):
    from oca_bench.config.preflight import check_command_line
    from oca_bench.config.schema import validate

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    cfg = compose_cfg([*ARGS, f"paths.outputs={tmp_path}"])
    assert cfg.tracking.uri == f"sqlite:///{tmp_path}/mlflow.db"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:5000")
    cfg = compose_cfg([*ARGS, f"paths.outputs={tmp_path}"])
    assert cfg.tracking.uri == "http://127.0.0.1:5000"
    validate(cfg)  # a server URL is a valid store (no server is started)
    assert check_command_line([*ARGS, f"paths.outputs={tmp_path}"]) >= 1


def test_restored_eval_runs_get_them_too(smoke):
    """A new store over the same caches: evaluations restored from the cache, stages reused;
    the restored eval runs carry the dataset input and the paper's numbers as well."""
    out, _, _ = smoke
    uri = f"sqlite:///{out}/restored.db"
    cfg = compose_cfg([*ARGS, f"paths.outputs={out}", *EXTRAS, f"tracking.uri={uri}"])
    again = run_experiment(cfg)
    assert again["stages_trained"] == [] and all(
        r["status"] == "reused" for r in again["cells"].values()
    )
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("zero_shot")
    evals = client.search_runs([exp.experiment_id], "tags.`oca_bench.kind` = 'eval'")
    assert len(evals) == 3
    for r in evals:
        assert r.data.tags.get("oca_bench.restored_from")
        assert {"paper/IR", "paper/RR"} <= set(r.data.metrics)
        (d,) = _inputs(client.get_run(r.info.run_id), "testing")
        assert d.dataset.name == "scannet/test"
