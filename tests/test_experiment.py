"""End to end at scale=smoke into temporary MLflow stores: the zero-shot table, an ablation
multirun, resume after a kill, a NaN injected into one stage, and the table CLI."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from e2e_utils import (
    ENV,
    FAST,
    NO_OVERLAYS,
    blank_store,
    cli_inproc,
    compose_cfg,
    runs_of,
    shared_data,
)
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from oca_bench import CONF_DIR, REPO_ROOT
from oca_bench.run.experiment import run_experiment

ONE_OVERLAY = ["tracking.overlay_pairs=1", "tracking.table_plots=true"]


@pytest.fixture(scope="module")
def zero_shot(tmp_path_factory):
    # the one default end-to-end run that draws its plots (e2e_utils.NO_OVERLAYS)
    out = tmp_path_factory.mktemp("zero_shot")
    t0 = time.time()
    summary = run_experiment(
        compose_cfg(["+experiment=zero_shot", f"paths.outputs={out}", *FAST, *ONE_OVERLAY])
    )
    summary["elapsed_s"] = time.time() - t0
    return out, summary


def test_zero_shot_runs_tags_and_table(zero_shot):
    out, summary = zero_shot
    assert all(r["status"] == "finished" for r in summary["cells"].values()), summary["cells"]
    assert set(summary["cells"]) == {
        f"{b}{v}@scannet"
        for b in ("matr", "flow_i2p", "bridge", "ldf_i2p")
        for v in ("+ref", "+oca", "+zero-oca")
    }
    client, evals = runs_of(out, "zero_shot", "eval")
    assert len(evals) == 12
    for r in evals:
        t = r.data.tags
        assert t["oca_bench.protocol"] == "zero_shot" and t["oca_bench.target"] == "scannet"
        assert t["oca_bench.variant"] in ("ref", "oca", "zero_oca")
        suffix = {"ref": "+ref", "oca": "+oca", "zero_oca": "+zero-oca"}[t["oca_bench.variant"]]
        assert t["mlflow.runName"] == f"eval {t['oca_bench.baseline']}{suffix}@scannet"
        assert t["mlflow.parentRunId"] == summary["parent_run_id"]
        for m in ("IR", "RR", "PIR", "FMR"):
            assert 0.0 <= r.data.metrics[f"test/{m}"] <= 1.0
        assert r.data.metrics["test/time_s"] > 0
    # Zero-OCA evaluates the X+Ref weights with OCA: same stage key, different evaluation.
    by = {(r.data.tags["oca_bench.baseline"], r.data.tags["oca_bench.variant"]): r for r in evals}
    assert (
        by["matr", "ref"].data.tags["oca_bench.stage_key"]
        == by["matr", "zero_oca"].data.tags["oca_bench.stage_key"]
    )
    assert (
        by["matr", "ref"].data.tags["oca_bench.stage_key"]
        != by["matr", "oca"].data.tags["oca_bench.stage_key"]
    )
    arts = [a.path for a in client.list_artifacts(by["matr", "oca"].info.run_id, "plots")]
    assert any("oca_attention" in a for a in arts) and any("corr_" in a for a in arts)
    _, trains = runs_of(out, "zero_shot", "train")
    # matr, bridge, flow and ldf stage 2 (flow and ldf start from matr's), 8 continues
    assert len(trains) == 12 and all(r.info.status == "FINISHED" for r in trains)
    assert len({r.data.tags["oca_bench.stage_key"] for r in trains}) == 12
    for r in trains:  # loss curve, epoch time and learning rate of every stage
        assert {"train/loss_epoch", "train/epoch_time_s"} <= set(r.data.metrics)
        assert any(k.startswith("lr") for k in r.data.metrics), r.data.metrics
    # the table on the parent run, with the paper's numbers beside ours
    table = summary["table"]
    assert "Table 5" in table and "Matr+Zero-OCA" in table and "LDF-I2P (proxy)" in table
    assert "0.276" in table  # the paper's Matr+Zero-OCA RR
    parent = client.get_run(summary["parent_run_id"])
    assert parent.data.tags["oca_bench.kind"] == "table" and parent.info.status == "FINISHED"
    arts = {a.path for a in client.list_artifacts(parent.info.run_id, "tables")}
    assert {
        "tables/zero_shot.md",
        "tables/zero_shot.csv",
        "tables/zero_shot.tex",
        "tables/zero_shot.json",
        "tables/zero_shot_pairs.csv",
    } <= arts
    assert "claims.md" in {a.path for a in client.list_artifacts(parent.info.run_id)}
    # X+Ref, X+OCA and X+Zero-OCA of one baseline evaluate the identical list of pairs
    for b in ("matr", "flow_i2p", "bridge", "ldf_i2p"):
        ids = []
        for v in ("ref", "oca", "zero_oca"):
            path = client.download_artifacts(
                by[b, v].info.run_id, "records/pairs.json", str(out / "dl" / b / v)
            )
            ids.append([r["pair_id"] for r in json.loads(Path(path).read_text())])
        assert ids[0] and ids[0] == ids[1] == ids[2], b
    csv = client.download_artifacts(parent.info.run_id, "tables/zero_shot.csv", str(out / "dl"))
    df = pd.read_csv(csv)
    for m in ("IR", "RR", "FMR"):
        assert {m, f"{m}_lo", f"{m}_hi", f"{m}_gain", f"{m}_gain_lo", f"{m}_gain_p"} <= set(df)
    assert {"baseline", "variant", "target", "verdict"} <= set(df)
    assert (df.loc[df["status"] == "ok", "pairs"] == 3).all()  # smoke: 3 test pairs


def test_rerun_reuses_everything_and_tables_cli_rebuilds(zero_shot):
    out, first = zero_shot
    again = run_experiment(compose_cfg(["+experiment=zero_shot", f"paths.outputs={out}", *FAST]))
    assert again["stages_trained"] == []
    assert all(r["status"] == "reused" for r in again["cells"].values())
    client, evals = runs_of(out, "zero_shot", "eval")
    assert len(evals) == 12  # nothing duplicated
    # the first parent drew the tables' plots (tracking.table_plots=true); this rerun has the
    # tables without them (FAST: tracking.table_plots=false)
    plots = {a.path for a in client.list_artifacts(first["parent_run_id"], "plots")}
    assert {"plots/zero_shot_summary.png", "plots/zero_shot_gains.png"} <= plots, plots
    assert client.list_artifacts(again["parent_run_id"], "plots") == []
    tabs = {a.path for a in client.list_artifacts(again["parent_run_id"], "tables")}
    assert "tables/zero_shot.md" in tabs, tabs
    tables = ["--experiment", "zero_shot", "--outputs", str(out)]
    r = cli_inproc(tables, None, module="oca_bench.tables", fast=False)
    assert r.returncode == 0, r.stderr
    assert "Table 5" in r.stdout and "Matr+OCA" in r.stdout and "missing" not in r.stdout
    claims = ["--claims", "--outputs", str(out)]
    c = cli_inproc(claims, None, module="oca_bench.tables", fast=False)
    assert c.returncode == 0, c.stderr
    assert "of 16 printed gains" in c.stdout and "Matr+Zero-OCA" in c.stdout  # Table 5's


def test_nan_in_one_stage_fails_that_cell_only(tmp_path):
    cfg = compose_cfg(
        [
            "+experiment=zero_shot",
            f"paths.outputs={tmp_path}",
            *FAST,
            "experiment.baselines=[matr]",
            "debug.nan_stage=matr+oca/continue",
        ]
    )
    summary = run_experiment(cfg)
    status = {k: v["status"] for k, v in summary["cells"].items()}
    assert status == {
        "matr+ref@scannet": "finished",
        "matr+oca@scannet": "failed",
        "matr+zero-oca@scannet": "finished",
    }
    client, trains = runs_of(tmp_path, "zero_shot", "train")
    failed = [r for r in trains if r.info.status == "FAILED"]
    assert len(failed) == 1 and failed[0].data.tags["oca_bench.stage"] == "matr+oca/continue"
    assert "non-finite" in failed[0].data.tags["oca_bench.failure_reason"]
    assert "matr+oca" in summary["cells"]["matr+oca@scannet"]["reason"]
    row = [line for line in summary["table"].splitlines() if line.startswith("| Matr+OCA ")][0]
    assert "failed" in row


def test_ablation_multirun_trains_the_shared_pretraining_once(ablation_sweep):
    # `+experiment=ablation -m oca.T=1,2` (conftest.py): a sweep by hand gets Table 7
    tmp_path, r = ablation_sweep
    client, trains = runs_of(tmp_path, "ablation", "train")
    kinds = sorted(x.data.tags["oca_bench.stage_kind"] for x in trains)
    assert kinds == ["continue", "continue", "pretrain"], kinds
    _, evals = runs_of(tmp_path, "ablation", "eval")
    assert sorted(int(x.data.params["oca.T"]) for x in evals) == [1, 2]
    _, parents = runs_of(tmp_path, "ablation", "table")
    assert len(parents) == 1 and parents[0].info.status == "FINISHED"
    assert {e.data.tags["mlflow.parentRunId"] for e in evals} == {parents[0].info.run_id}
    assert "Table 7" in r.stdout
    arts = {a.path for a in client.list_artifacts(parents[0].info.run_id, "plots")}
    assert "plots/ablation_T.png" in arts


def test_resume_after_kill_finishes_without_duplicates(tmp_path):
    args = [
        "+experiment=zero_shot",
        "experiment.baselines=[matr]",
        *shared_data(),  # the session's generated data: the kill is what this test is about
        f"paths.outputs={tmp_path}",
        *FAST,
    ]
    cmd = [sys.executable, "-m", "oca_bench", *NO_OVERLAYS, *args]  # as cli_inproc's rerun
    blank_store(tmp_path)
    p = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV, cwd=REPO_ROOT
    )
    stages = tmp_path / "cache" / "stages"
    deadline = time.time() + 600
    try:
        while time.time() < deadline and p.poll() is None:
            if len(list(stages.glob("*/model.pt"))) >= 2:  # pretrain + one continue stage done
                break
            time.sleep(0.2)
        assert p.poll() is None, "the run ended before it could be killed"
        p.send_signal(signal.SIGKILL)
    finally:
        p.wait(timeout=60)
    # the rerun in this process (the kill above is what needs a process of its own)
    r = cli_inproc(
        ["+experiment=zero_shot", "experiment.baselines=[matr]", *shared_data()], tmp_path
    )
    assert r.returncode == 0, r.stderr[-3000:]
    # a quiet console: no per-Trainer boilerplate; the table, then where the results are
    console = r.stdout + r.stderr
    for noise in ("GPU available", "litlogger", "LeafSpec", "Downloading artifacts"):
        assert noise not in console, noise
    assert "check the pipeline only" in " ".join(r.stdout.split())  # the console wraps its notes
    assert r.stdout.strip().splitlines()[-1].startswith("results: MLflow sqlite:///")
    client, trains = runs_of(tmp_path, "zero_shot", "train")
    finished = [x.data.tags["oca_bench.stage_key"] for x in trains if x.info.status == "FINISHED"]
    assert len(finished) == len(set(finished)) == 3  # pretrain, ref, oca: each trained once
    assert all(x.info.status in ("FINISHED", "KILLED") for x in trains)
    _, evals = runs_of(tmp_path, "zero_shot", "eval")
    done = [x.data.tags["oca_bench.eval_key"] for x in evals if x.info.status == "FINISHED"]
    assert len(done) == len(set(done)) == 3
    _, parents = runs_of(tmp_path, "zero_shot", "table")
    # history stays true: the killed parent stays KILLED; the rerun is a new parent resuming it
    killed, resumed = sorted(parents, key=lambda x: x.info.start_time)
    assert killed.info.status == "KILLED" and resumed.info.status == "FINISHED"
    assert killed.data.tags["oca_bench.failure_reason"] == "process died before the run ended"
    assert resumed.data.tags["oca_bench.resumes"] == killed.info.run_id


def test_roots_point_the_same_command_at_raw_datasets(tmp_path):
    """`source.root=` / `targets.<name>.root=` read raw datasets in place (here: small datasets
    written in the 7-Scenes and ScanNet formats beforehand), never generating into them."""
    from oca_bench.data.synthetic.generator import generate

    src, tgt = tmp_path / "7scenes", tmp_path / "scannet"
    generate(
        src, "seven_scenes", domain="seven_scenes_like", scenes=2, frames=40, image_hw=(48, 64)
    )
    generate(tgt, "scannet", domain="scannet_like", scenes=1, frames=40, image_hw=(48, 64))
    before = sorted(p.name for p in tgt.rglob("*"))
    out = tmp_path / "out"
    summary = run_experiment(
        compose_cfg(
            [
                "+experiment=zero_shot",
                f"paths.outputs={out}",
                *FAST,
                "experiment.baselines=[matr]",
                "experiment.variants=[ref]",
                "data@source=seven_scenes",
                f"source.root={src}",
                f"targets.scannet.root={tgt}",
            ]
        )
    )
    assert summary["cells"]["matr+ref@scannet"]["status"] == "finished"
    assert not (out / "data").exists()  # nothing generated
    assert sorted(p.name for p in tgt.rglob("*")) == before  # the raw dataset is untouched
    client, evals = runs_of(out, "zero_shot", "eval")
    sources = client.download_artifacts(
        evals[0].info.run_id, "config/data_sources.json", str(tmp_path)
    )
    logged = json.loads(Path(sources).read_text())
    assert logged["scannet"]["root"] == str(tgt) and len(logged["scannet"]["sha256"]) == 64
    assert logged["source"]["files"] > 0


def test_sweep_jobs_find_the_parent_in_the_sweep_dir(tmp_path, monkeypatch):
    """Remote launchers may not carry the environment: jobs read <sweep dir>/parent_run.json."""
    import json

    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    from oca_bench.run.sweep import PARENT_ENV, sweep_parent_run

    monkeypatch.delenv(PARENT_ENV, raising=False)
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=[f"hydra.sweep.dir={tmp_path}"], return_hydra_config=True)
    cfg.hydra.mode = RunMode.MULTIRUN
    HydraConfig.instance().set_config(cfg)
    try:
        assert sweep_parent_run() is None
        (tmp_path / "parent_run.json").write_text(json.dumps({"run_id": "abc123"}))
        assert sweep_parent_run() == "abc123"
        monkeypatch.setenv(PARENT_ENV, "fromenv")
        assert sweep_parent_run() == "fromenv"
    finally:
        HydraConfig.instance().cfg = None
