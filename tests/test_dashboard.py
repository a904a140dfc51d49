"""The MLflow dashboard: what the UI shows of our experiments and runs (experiment kind and
description, parent descriptions and params, run names, source fields, the evaluation runs'
view and its URL), on a smoke ablation sweep, a smoke zero-shot invocation and a bare Tracker."""

import json
import re
import subprocess
from urllib.parse import parse_qs, urlsplit

import pytest
from e2e_utils import FAST, compose_cfg, runs_of
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig

from oca_bench import CONF_DIR, REPO_ROOT
from oca_bench.run.experiment import run_experiment
from oca_bench.tracking.console import (
    EVAL_FILTER,
    EVAL_VIEW_ID,
    LEAD_METRICS,
    eval_view_state,
    glance,
    parent_description,
    runs_view_url,
    where_to_look,
)
from oca_bench.tracking.names import parent_run_name, short_key, swept_label
from oca_bench.tracking.tracker import NOTE_TAG, VIEW_TAG, Tracker, note

KIND = "mlflow.experimentKind"
HEAD = subprocess.run(
    ["git", "-C", str(REPO_ROOT), "rev-parse", "HEAD"], capture_output=True, text=True
).stdout.strip()


def _source_fields(run):
    t = run.data.tags
    assert t["mlflow.source.type"] == "LOCAL", t
    assert t["mlflow.source.name"] == "oca_bench"
    assert t.get("mlflow.user")
    if HEAD:  # a git checkout
        assert t["mlflow.source.git.commit"] == HEAD


def _view(client, experiment_id: str, url: str) -> dict:
    """The saved view the URL opens, checked against the UI's URL format."""
    parts = urlsplit(url)
    assert parts.scheme == "http" and parts.netloc == "127.0.0.1:5000"
    path, _, query = parts.fragment.partition("?")
    assert path == f"/experiments/{experiment_id}/runs"
    q = parse_qs(query)
    assert q["workflowType"] == ["machine_learning"] and q["viewStateShareKey"] == [EVAL_VIEW_ID]
    envelope = json.loads(client.get_experiment(experiment_id).tags[VIEW_TAG + EVAL_VIEW_ID])
    assert isinstance(envelope["name"], str) and isinstance(envelope["createdAt"], int)
    return json.loads(envelope["state"])


@pytest.fixture(scope="module")
def sweep(ablation_sweep):
    """``+experiment=ablation -m oca.T=1,2`` (conftest.py),
    shared with tests/test_experiment.py."""
    return ablation_sweep


def test_sweep_experiment_parent_and_names(sweep):
    out, r = sweep
    client, runs = runs_of(out, "ablation")
    exp = client.get_experiment_by_name("ablation")
    assert exp.tags[KIND] == "custom_model_development"
    desc = exp.tags[NOTE_TAG]
    assert "Table 7" in desc and "iteration number T" in desc and "oca.T over 1,2" in desc
    assert "protocol: standard" in desc and "Matr" in desc and "X+OCA" in desc
    (parent,) = [x for x in runs if x.data.tags["oca_bench.kind"] == "table"]
    name = parent.data.tags["mlflow.runName"]
    assert re.fullmatch(r"ablation sweep scale=smoke seed=\d+ T=1,2", name), name
    table = parent.data.tags[NOTE_TAG]
    first, _, printed = table.partition("\n\n")  # the glance, then the printed markdown
    assert first.startswith("| Table 7 (ablation_T): T | IR |") and "Table 7" in printed
    assert "Table 7 (ablation_T)" in r.stdout and first not in r.stdout  # the console's short form
    p = parent.data.params
    assert p["override.oca.T"] == "1,2" and "override.experiment.tables" not in p  # not given
    assert p["override.scale"] == "smoke" and p["scale"] == "smoke"
    assert p["oca.T"] == "1,2" and p["oca.tau"] == "0.1" and p["protocol"] == "standard"
    assert p["baselines"] == "matr" and p["variants"] == "oca" and p["recipe"] == "matr_usac"
    evals = [x for x in runs if x.data.tags["oca_bench.kind"] == "eval"]
    names = sorted(x.data.tags["mlflow.runName"] for x in evals)
    assert names == ["eval matr+oca T=1 @seven_scenes", "eval matr+oca T=2 @seven_scenes"]
    for x in evals:  # the short column aliases beside the contract's tags
        t = x.data.tags
        assert t["swept"] == f"T={x.data.params['oca.T']}" and t["method"] == "Matr+OCA"
        assert t["target"] == t["oca_bench.target"] == "seven_scenes"
        assert t["oca_bench.variant"] == "oca" and t["oca_bench.baseline"] == "matr"
    trains = sorted(
        x.data.tags["mlflow.runName"] for x in runs if x.data.tags["oca_bench.kind"] == "train"
    )
    assert trains == [
        "train matr+oca/continue T=1",
        "train matr+oca/continue T=2",
        "train matr/pretrain",
    ]
    for x in runs:
        _source_fields(x)


def test_sweep_prints_the_evaluation_runs_url(sweep):
    out, r = sweep
    client, runs = runs_of(out, "ablation")
    exp = client.get_experiment_by_name("ablation")
    lines = r.stdout.strip().splitlines()
    assert lines[-1].startswith("results: MLflow sqlite:///")
    url = re.findall(r"http://127\.0\.0\.1:\d+/\S+", r.stdout)[-1]  # the last one printed
    assert lines[-1].split(" -> ", 1)[1].startswith(url) and "/runs/" in lines[-2]
    (parent,) = [x for x in runs if x.data.tags["oca_bench.kind"] == "table"]
    assert parent.data.tags["oca_bench.runs_url"] == url
    state = _view(client, exp.experiment_id, url)
    assert state["searchFilter"] == EVAL_FILTER == "tags.\"oca_bench.kind\" = 'eval'"
    assert state["orderByKey"] == "metrics.`test/RR`" and state["orderByAsc"] is False
    assert {"metrics.`test/RR`", "metrics.`test/IR`", "tags.`method`"} <= set(
        state["selectedColumns"]
    )
    # what the UI sends: the filter and sort select exactly the evaluation runs
    got = client.search_runs(
        [exp.experiment_id], state["searchFilter"], order_by=["metrics.`test/RR` DESC"]
    )
    assert len(got) == 2 and {x.data.tags["oca_bench.kind"] for x in got} == {"eval"}


def test_invocation_parent_name_params_and_description(tmp_path, capsys):
    overrides = [
        "+experiment=zero_shot",
        f"paths.outputs={tmp_path}",
        *FAST,
        "experiment.baselines=[matr]",
        "experiment.variants=[ref]",
    ]
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        hydra_cfg = compose("config", overrides=overrides, return_hydra_config=True)
    HydraConfig.instance().set_config(hydra_cfg)  # as `python -m oca_bench ...` runs it
    try:
        summary = run_experiment(compose_cfg(overrides))
    finally:
        HydraConfig.instance().cfg = None
    printed = capsys.readouterr().out
    client, runs = runs_of(tmp_path, "zero_shot")
    exp = client.get_experiment_by_name("zero_shot")
    assert exp.tags[KIND] == "custom_model_development"
    assert "Table 5" in exp.tags[NOTE_TAG] and "tested on scannet" in exp.tags[NOTE_TAG]
    parent = client.get_run(summary["parent_run_id"])
    name = parent.data.tags["mlflow.runName"]
    assert re.fullmatch(r"zero_shot scale=smoke seed=\d+ baselines=\[matr\] variants=\[ref\]", name)
    assert parent.data.tags[NOTE_TAG] == parent_description(summary["table"])
    assert parent.data.tags[NOTE_TAG].startswith("| Table 5 (zero_shot): method |")
    p = parent.data.params
    assert p["override.experiment.baselines"] == "[matr]" and p["override.scale"] == "smoke"
    assert p["override.experiment"] == "zero_shot"  # +experiment=zero_shot
    assert p["baselines"] == "matr" and p["targets"] == "scannet" and p["oca.form"] == "paper"
    assert "data.source.fingerprint" in p  # still there
    names = {x.data.tags["mlflow.runName"] for x in runs}
    assert {"eval matr+ref@scannet", "train matr/pretrain", "train matr+ref/continue"} <= names
    for x in runs:
        _source_fields(x)
    url = parent.data.tags["oca_bench.runs_url"]
    last = printed.strip().splitlines()[-1]
    assert url == runs_view_url(exp.experiment_id) and f" -> {url} " in last
    assert last.startswith("results: MLflow sqlite:///")


def test_names_carry_what_differs():
    assert short_key("oca.T") == "T" and short_key("+experiment.baselines") == "baselines"
    assert short_key("scale.train.lr") == "lr" and short_key("data@source") == "source"
    assert short_key("scale.eval.max_test_pairs") == "eval.max_test_pairs"
    assert swept_label([("oca.T", "1"), ("oca.tau", "0.05")]) == "T=1 tau=0.05"
    over = [("experiment", "zero_shot"), ("scale", "cpu"), ("paths.outputs", "/x")]
    assert parent_run_name("zero_shot", "cpu", [0], over) == "zero_shot scale=cpu seed=0"
    over = [("oca.T", "1,2"), ("trainer.enable_progress_bar", "false"), ("seed", "0,1")]
    assert parent_run_name("ablation", "smoke", [7], over, sweep=True) == (
        "ablation sweep scale=smoke seed=0,1 T=1,2"
    )
    assert parent_run_name("standard", "cpu", [0, 1, 2]) == "standard scale=cpu seeds=0,1,2"


def test_plan_names_swept_values_only_where_they_act(tmp_path):
    cfg = compose_cfg(
        ["+experiment=zero_shot", "scale=smoke", "oca.T=5", f"paths.outputs={tmp_path}"]
    )
    from oca_bench.run.experiment import Experiment

    plan = Experiment(cfg).plan
    names = {c.variant: plan.eval_run_name(c) for c in plan.cells if c.baseline == "matr"}
    assert names == {
        "ref": "eval matr+ref@scannet",  # no OCA: T does not act on it
        "oca": "eval matr+oca T=5 @scannet",
        "zero_oca": "eval matr+zero-oca T=5 @scannet",
    }
    from oca_bench.tracking.names import train_run_name

    oca = next(c for c in plan.cells if c.baseline == "matr" and c.variant == "oca")
    chain = [train_run_name(s) for s in plan.chain(oca).chain()]
    assert chain == ["train matr/pretrain", "train matr+oca/continue T=5"]


def test_tracker_experiment_tags_source_fields_and_view(tmp_path):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    t = Tracker(uri, tmp_path / "art", "demo", description="**Table 0**: a caption")
    exp = t.client.get_experiment(t.experiment_id)
    assert exp.tags[KIND] == "custom_model_development" and exp.tags[NOTE_TAG].startswith("**")
    again = Tracker(uri, tmp_path / "art", "demo")  # found, description left as it is
    assert again.client.get_experiment(t.experiment_id).tags[NOTE_TAG] == "**Table 0**: a caption"
    rid = t.create_run("eval x", {"oca_bench.kind": "eval", "oca_bench.method": "Matr+OCA"})
    run = t.client.get_run(rid)
    _source_fields(run)
    assert run.data.tags["kind"] == "eval" and run.data.tags["method"] == "Matr+OCA"
    t.set_description(rid, "| a | b |\n" * 2000)  # over MLflow's 8000 characters
    text = t.client.get_run(rid).data.tags[NOTE_TAG]
    assert len(text) <= 8000 and text.endswith("tables/*.md)") and note("short") == "short"
    t.log_new_params(rid, {"a": 1})
    t.log_new_params(rid, {"a": 2, "b": 3})  # a is kept, b is added
    assert t.client.get_run(rid).data.params == {"a": "1", "b": "3"}
    t.save_view(EVAL_VIEW_ID, "v", {"searchFilter": EVAL_FILTER})
    url = runs_view_url(t.experiment_id)
    assert _view(t.client, t.experiment_id, url)["searchFilter"] == EVAL_FILTER
    lines = where_to_look(uri, "demo", t.experiment_id, rid, url).splitlines()
    assert lines[0].endswith(f"/runs/{rid}?workflowType=machine_learning")
    assert lines[1].startswith("results:") and f" -> {url} " in lines[1]


# ------------------------------------------------------------------ the dashboard's view (no store)

FIRST_EIGHT = [
    "tags.`method`",
    "tags.`target`",
    "tags.`seed`",
    "metrics.`test/RR`",
    "metrics.`paper/RR`",
    "metrics.`test/IR`",
    "metrics.`paper/IR`",
    "metrics.`test/FMR`",
]


def test_view_columns_in_order_all_runs_charted():
    """Item 2: method, target, seed, test/RR, paper/RR, test/IR, paper/IR, test/FMR lead, in
    that order, in what is shown and in the order applied; dataset and commit last, and they
    fit 1600 px at the widths set; item 3: no run hidden from the charts."""
    state = eval_view_state()
    name = "attributes.`Run Name`"
    assert state["selectedColumns"][:8] == FIRST_EIGHT
    assert state["columnOrder"][:9] == [name, *FIRST_EIGHT]
    assert set(state["selectedColumns"]) <= set(state["columnOrder"])
    order = state["columnOrder"]
    for late in ("attributes.`Dataset`", "attributes.`Version`", "duration"):
        assert order.index(late) > order.index("metrics.`test/FMR`"), late
    assert {"metrics.`test/PIR`", "tags.`swept`"} <= set(state["selectedColumns"][8:])
    # the UI's px: sidebar 222, checkbox column 73, "Created" 150, 100 a column unless set
    widths = state["columnWidths"]
    assert set(widths) <= set(order)
    right = 222 + 73 + 150 + sum(widths.get(c, 100) for c in [name, *FIRST_EIGHT])
    assert right <= 1570, right  # the table's right edge at 1600 px
    assert state["runsHiddenMode"] == "SHOW_ALL"  # the UI's default: FIRST_10_RUNS
    assert state["orderByKey"] == "metrics.`test/RR`" and state["orderByAsc"] is False


TABLE_MD = """### Table 1 (standard): Standard evaluation, five baselines.

| method | status | pairs x seeds | IR | IR seeds | IR paper | IR gain vs Ref | IR gain (paper) \
| IR MDE | RR | RR p | RR p (Holm) | verdict |
|---|---|---|---|---|---|---|---|---|---|---|---|---|
| Matr | ok | 3 x 2 | 0.100 ± 0.050 | 0.1–0.2 | 0.453 |  |  |  | 0.200 ± 0.100 |  |  |  |
| Matr+Ref | ok | 3 x 2 | 0.110 ± 0.050 | 0.1–0.2 | 0.475 |  |  |  | 0.300 ± 0.100 |  |  |  |
| Matr+OCA | ok | 3 x 2 | 0.120 ± 0.050 | 0.1–0.2 | 0.501 | +0.010 [−0.020, +0.040] | +0.026 \
| 0.071 | 0.400 ± 0.100 | 0.5 | 0.6 | IR: inconclusive |
| Flow-I2P | missing | — | — | — | 0.469 |  |  |  | — |  |  |  |

Cells rest on 3 test pairs.

### Table 6 (another): more

| method | status | IR |
|---|---|---|
| X | ok | 0.5 |
"""  # a line ending in \ goes on on the next


def test_glance_leads_with_the_verdict_rows_of_the_first_table():
    """Item 4: the measured rows with their intervals and verdicts in a few columns: verdict rows
    first, rows not run left out, the paper's numbers, pairs, seed ranges, MDE and p left to the
    full table; only the first table; nothing without a table."""
    got = glance(TABLE_MD).splitlines()
    assert got == [
        "| Table 1 (standard): method | IR | IR gain vs Ref | RR | verdict |",
        "|---|---|---|---|---|",
        "| Matr+OCA | 0.120 ± 0.050 | +0.010 [−0.020, +0.040] | 0.400 ± 0.100 | IR: inconclusive |",
        "| Matr | 0.100 ± 0.050 |  | 0.200 ± 0.100 |  |",
        "| Matr+Ref | 0.110 ± 0.050 |  | 0.300 ± 0.100 |  |",
    ]
    assert glance("No paper table regenerated") == "" and glance("### T (x): y\n\nno rows") == ""
    both = parent_description(TABLE_MD)
    assert both.startswith(got[0]) and both.endswith(TABLE_MD)
    assert parent_description("plain") == "plain"
    # an ablation: its parameter heads the rows, no status column
    abl = "### Table 7 (ablation): T\n\n| T | IR |\n|---|---|\n| 1 | 0.5 |\n"
    assert glance(abl).splitlines()[0] == "| Table 7 (ablation): T | IR |"


def test_lead_metrics_are_logged_first(tmp_path):
    """Item 5: the compare page plots first the first metric the runs share, in the order
    logged: test/RR, then paper/RR, test/IR, paper/IR, test/FMR, then the rest as given."""
    t = Tracker(f"sqlite:///{tmp_path}/mlflow.db", tmp_path / "art", "demo")
    rid = t.create_run("eval x", {"oca_bench.kind": "eval"})
    given = {"test/scene00/IR": 0.1, "test/IR": 0.2, "test/FMR": 0.3, "test/RR": 0.4}
    t.log_metrics(rid, {**given, "paper/IR": 0.5, "paper/RR": 0.6, "x": float("nan"), "y": None})
    got = list(t.client.get_run(rid).data.metrics)  # the order the REST API lists them in
    assert (
        got[:5] == list(LEAD_METRICS) == ["test/RR", "paper/RR", "test/IR", "paper/IR", "test/FMR"]
    )
    assert got[5:] == ["test/scene00/IR"]  # NaN and None left out
    assert t.client.get_run(rid).data.metrics["test/RR"] == 0.4
