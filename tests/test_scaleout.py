"""Scale-out (slow): parallel joblib and submitit_local sweeps into one SQLite store, every
baseline x variant through the standard and zero-shot protocols, and a real `mlflow server`
serving the runs over its REST API."""

import json
import socket
import subprocess
import time
import urllib.request

import pytest
from e2e_utils import ENV, cli, runs_of

from oca_bench import REPO_ROOT

pytestmark = pytest.mark.slow


def _check_sweep(out, n_jobs_values):
    _, trains = runs_of(out, "ablation", "train")
    finished = [r.data.tags["oca_bench.stage_key"] for r in trains if r.info.status == "FINISHED"]
    assert len(finished) == len(set(finished)) == 1 + len(n_jobs_values), finished  # one pretrain
    _, evals = runs_of(out, "ablation", "eval")
    assert sorted(int(r.data.params["oca.T"]) for r in evals) == sorted(n_jobs_values)
    assert all(r.info.status == "FINISHED" for r in evals)
    _, parents = runs_of(out, "ablation", "table")
    assert len(parents) == 1 and parents[0].info.status == "FINISHED"
    assert {r.data.tags["mlflow.parentRunId"] for r in evals} == {parents[0].info.run_id}


def test_joblib_two_parallel_jobs_one_store(tmp_path):
    r = cli(
        [
            "-m",
            "+experiment=ablation",
            "oca.T=1,2,3",
            "hydra/launcher=joblib",
            "hydra.launcher.n_jobs=2",
        ],
        tmp_path,
        timeout=1500,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    _check_sweep(tmp_path, [1, 2, 3])


def test_submitit_local_sweep(tmp_path):
    r = cli(
        [
            "-m",
            "+experiment=ablation",
            "oca.T=1,2",
            "hydra/launcher=submitit_local",
            "hydra.launcher.timeout_min=20",
            "hydra.launcher.cpus_per_task=1",
        ],
        tmp_path,
        timeout=1500,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    _check_sweep(tmp_path, [1, 2])


@pytest.mark.parametrize("experiment", ["standard", "zero_shot"])
def test_every_baseline_and_variant_runs(experiment, tmp_path):
    r = cli(
        [
            f"+experiment={experiment}",
            "experiment.baselines=[matr,flow_i2p,bridge,ca_i2p,ldf_i2p]",
            "experiment.variants=[base,ref,oca,zero_oca]",
        ],
        tmp_path,
        timeout=1500,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    _, evals = runs_of(tmp_path, experiment, "eval")
    assert len(evals) == 20 and all(e.info.status == "FINISHED" for e in evals)
    _, trains = runs_of(tmp_path, experiment, "train")
    for t in trains:
        assert int(t.data.params["n_params"]) > 0


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_mlflow_server_serves_the_runs_over_rest(tmp_path):
    r = cli(["+experiment=zero_shot", "experiment.baselines=[matr]"], tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    port = _free_port()
    server = subprocess.Popen(
        [
            str(REPO_ROOT / ".venv" / "bin" / "mlflow"),
            "server",
            "--backend-store-uri",
            f"sqlite:///{tmp_path}/mlflow.db",
            "--default-artifact-root",
            str(tmp_path / "mlartifacts"),
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=ENV,
    )
    base = f"http://127.0.0.1:{port}/api/2.0/mlflow"
    try:
        for _ in range(120):
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=2)
                break
            except OSError:
                time.sleep(1)
        exp = json.load(
            urllib.request.urlopen(f"{base}/experiments/get-by-name?experiment_name=zero_shot")
        )
        exp_id = exp["experiment"]["experiment_id"]
        req = urllib.request.Request(
            f"{base}/runs/search",
            data=json.dumps(
                {"experiment_ids": [exp_id], "filter": "tags.`oca_bench.kind` = 'eval'"}
            ).encode(),
            headers={"Content-Type": "application/json"},
        )
        runs = json.load(urllib.request.urlopen(req))["runs"]
        assert len(runs) == 3
        names = {
            t["value"] for r in runs for t in r["data"]["tags"] if t["key"] == "mlflow.runName"
        }
        assert names == {
            "eval matr+ref@scannet",
            "eval matr+oca@scannet",
            "eval matr+zero-oca@scannet",
        }
        assert all(any(m["key"] == "test/RR" for m in r["data"]["metrics"]) for r in runs)
    finally:
        server.terminate()
        server.wait(timeout=30)


def test_ddp_spawn_two_cpu_ranks(tmp_path):
    """trainer=ddp (ddp_spawn) with two CPU processes (gloo): stages train, eval in-process."""
    r = cli(
        [
            "+experiment=zero_shot",
            "experiment.baselines=[matr]",
            "experiment.variants=[ref]",
            "trainer=ddp",
            "trainer.accelerator=cpu",
            "trainer.devices=2",
            "trainer.num_workers=0",
        ],
        tmp_path,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    _, evals = runs_of(tmp_path, "zero_shot", "eval")
    assert len(evals) == 1 and evals[0].info.status == "FINISHED"
    assert "test/RR" in evals[0].data.metrics
