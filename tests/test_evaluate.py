"""``python -m oca_bench.evaluate``: one smoke stage trained once (in-process), then evaluated
by stage key, by train run id and by path (the command line, run in this process): records,
tags, the evaluation cache, the paired gain of ``variants=[base,zero_oca]``, and one-line usage
errors (exit 2)."""

import json
import shutil

import pytest
from e2e_utils import FAST, cli_inproc, runs_of


@pytest.fixture(scope="module")
def stage(tmp_path_factory, standard_matr_base):
    """A copy of the session's ``+experiment=standard experiment.baselines=[matr]
    experiment.variants=[base]`` outputs (conftest.py), this module's own to change."""
    trained, summary = standard_matr_base
    out = shutil.copytree(trained, tmp_path_factory.mktemp("evaluate") / "out", symlinks=True)
    client, trains = runs_of(out, "standard", "train")
    (train,) = trains
    return out, train, summary


def evaluate(out, *args):
    """``python -m oca_bench.evaluate *args paths.outputs=out *FAST``, in this process."""
    return cli_inproc(list(args), out, module="oca_bench.evaluate")


def test_evaluate_by_key_run_id_and_path(stage):
    out, train, _ = stage
    key = train.data.tags["oca_bench.stage_key"]
    # by stage key: the experiment's own evaluation of the same stage, code and data is reused
    r = evaluate(out, f"ckpt_path={key}")
    assert r.returncode == 0, r.stderr[-3000:]
    client, evals = runs_of(out, "evaluate", "eval")
    (first,) = evals
    t = first.data.tags
    assert t["oca_bench.kind"] == "eval" and t["oca_bench.experiment"] == "evaluate"
    assert t["oca_bench.baseline"] == "matr" and t["oca_bench.variant"] == "base"
    assert t["oca_bench.target"] == "seven_scenes" and t["oca_bench.stage_key"] == key
    assert t["oca_bench.ckpt_path"] == key and len(t["oca_bench.checkpoint_sha256"]) == 64
    _, std = runs_of(out, "standard", "eval")
    assert t["oca_bench.eval_key"] == std[0].data.tags["oca_bench.eval_key"]
    recs = json.loads(
        open(client.download_artifacts(first.info.run_id, "records/pairs.json", str(out))).read()
    )
    assert recs and {"pair_id", "IR", "RR", "registered"} <= set(recs[0])
    # by run id, two variants: zero_oca evaluated, base reused; a paired gain row
    r = evaluate(out, f"ckpt_path={train.info.run_id}", "variants=[base,zero_oca]")
    assert r.returncode == 0, r.stderr[-3000:]
    _, parents = runs_of(out, "evaluate", "table")
    newest = max(parents, key=lambda p: p.info.start_time)
    assert newest.data.metrics["run/evaluations_computed"] == 1
    assert newest.data.metrics["run/evaluations_reused"] == 1
    path = client.download_artifacts(newest.info.run_id, "tables/evaluate.csv", str(out))
    import pandas as pd

    df = pd.read_csv(path)
    row = df[df["variant"] == "zero_oca"].iloc[0]
    assert pd.notna(row["RR_gain"]) and pd.notna(row["RR_gain_lo"]) and pd.notna(row["IR_lo"])
    # by path: the same evaluation as by key, reused from the cache
    ckpt = out / "cache" / "stages" / key / "model.pt"
    r = evaluate(out, f"ckpt_path={ckpt}")
    assert r.returncode == 0, r.stderr[-3000:]
    _, parents = runs_of(out, "evaluate", "table")
    newest = max(parents, key=lambda p: p.info.start_time)
    assert newest.data.metrics["run/evaluations_reused"] == 1
    assert newest.data.metrics["run/evaluations_computed"] == 0


@pytest.mark.parametrize(
    "args, says",
    [
        (["ckpt_path=no_such_stage"], "ckpt_path='no_such_stage': not a checkpoint file"),
    ],
)
def test_evaluate_usage_errors(stage, args, says):
    out, train, _ = stage
    key = train.data.tags["oca_bench.stage_key"]
    args = [a.replace("KEY", key) for a in args]
    argv = [*args, f"paths.outputs={out}"]
    if "scale=cpu" not in args:
        argv.append("scale=smoke")
    r = cli_inproc(argv, None, module="oca_bench.evaluate", fast=False)
    assert r.returncode == 2, r.stderr[-3000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and says in lines[0], r.stderr


@pytest.mark.parametrize(
    "args, says",
    [
        (["baseline=flow_i2p"], "baseline (checkpoint matr, flow_i2p)"),
        (["scale=cpu"], "does not fit the composed model: scale.model."),
        (["ckpt_format=other"], "ckpt_format='other'"),
        (["variants=[nope]"], "variants[0]='nope'"),
        (["trained_on=seven_scenes"], "trained_on=seven_scenes: only for a foreign checkpoint"),
        (["trained_on=mars"], "trained_on='mars': expected one of"),
    ],
)
def test_evaluate_usage_errors_in_process(stage, args, says):
    from oca_bench.config.compose import compose
    from oca_bench.config.schema import UsageError, validate
    from oca_bench.run.evaluate import run_evaluate

    out, train, _ = stage
    key = train.data.tags["oca_bench.stage_key"]
    fast = [
        a
        for a in FAST
        if not (a.startswith("scale=") and any(x.startswith("scale=") for x in args))
    ]
    cfg = compose([f"ckpt_path={key}", f"paths.outputs={out}", *fast, *args], "evaluate")
    with pytest.raises(UsageError) as e:
        validate(cfg, on_disk=True)
        run_evaluate(cfg)
    assert says in str(e.value) and "\n" not in str(e.value)
