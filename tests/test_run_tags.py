"""tags=[...] (lightning-hydra-template's convention): the command's labels as the MLflow tag
oca_bench.tags on every run it opens; never a param, a run name or a key."""

import pytest
from e2e_utils import compose_cfg

from oca_bench.config.schema import validate
from oca_bench.tracking.names import parent_run_name
from oca_bench.tracking.tracker import TAG, Tracker


def test_every_run_of_a_labelled_tracker_carries_the_labels(tmp_path):
    t = Tracker(f"sqlite:///{tmp_path}/mlflow.db", tmp_path / "mlartifacts", "x")
    plain = t.create_run("before", {TAG + "kind": "eval"})
    t.label_runs(["dev", "first_try"])
    parent = t.create_run("parent", {TAG + "kind": "table"})
    child = t.create_run("child", {TAG + "kind": "train"}, parent_id=parent)
    t.label_runs([])
    after = t.create_run("after", {})
    tags = {r: t.client.get_run(r).data.tags for r in (plain, parent, child, after)}
    assert tags[parent][TAG + "tags"] == tags[child][TAG + "tags"] == "dev,first_try"
    assert TAG + "tags" not in tags[plain] and TAG + "tags" not in tags[after]
    assert t.client.get_run(parent).data.params == {}


def test_tags_validate_and_stay_out_of_run_names():
    cfg = compose_cfg(["+experiment=zero_shot", "scale=smoke", "tags=[dev,first_try]"])
    assert list(cfg.tags) == ["dev", "first_try"]
    validate(cfg)
    name = parent_run_name("zero_shot", "smoke", [0], [("tags", "[dev,first_try]"), ("oca.T", "2")])
    assert "dev" not in name and "T=2" in name
    with pytest.raises(Exception, match="tags"):
        validate(compose_cfg(["+experiment=zero_shot", "scale=smoke", "tags=3"]))


@pytest.mark.slow
def test_a_labelled_experiment_tags_all_its_runs(tmp_path):
    from e2e_utils import cli, runs_of

    r = cli(["+experiment=zero_shot", "experiment.baselines=[matr]", "tags=[dev,a b]"], tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    _, runs = runs_of(tmp_path, "zero_shot")
    assert len(runs) == 7 and {x.data.tags.get(TAG + "tags") for x in runs} == {"dev,a b"}
    assert not any("tags" in k for x in runs for k in x.data.params)
    assert all("dev" not in x.info.run_name for x in runs)
