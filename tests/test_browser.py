"""The MLflow dashboard in a real browser: `mlflow server` on a smoke store, driven by Chromium.

Slow (`make test-full`); needs Playwright (`pip install -e ".[browser]"`) and a Chromium
(`apt-get install chromium`), else skipped. Checks what a user sees: the experiment's runs
view lists our runs, the parent run shows the regenerated table in its description, an
evaluation run shows its params, its metrics beside the paper's and its plots. With
``OCA_BENCH_SCREENSHOTS=DIR`` the pages are saved there (the README's pictures).
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from oca_bench import REPO_ROOT

pytestmark = pytest.mark.slow
sync_api = pytest.importorskip("playwright.sync_api")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
if CHROMIUM is None:
    pytest.skip("no chromium on this machine", allow_module_level=True)

ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
ML = "?workflowType=machine_learning"  # MLflow 3.18's "Model training" side of the UI
ENV.pop("MLFLOW_TRACKING_URI", None)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    out = tmp_path_factory.mktemp("browser") / "out"
    cmd = [
        sys.executable, "-m", "oca_bench", "+experiment=standard", "scale=smoke",
        "experiment.baselines=[matr]", "experiment.variants=[base,ref,oca]",
        f"paths.outputs={out}",
    ]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, env=ENV, cwd=REPO_ROOT, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return out, r.stdout


@pytest.fixture(scope="module")
def server(store):
    out, _ = store
    port = _free_port()
    mlflow = Path(sys.executable).with_name("mlflow")
    proc = subprocess.Popen(
        [str(mlflow), "server", "--backend-store-uri", f"sqlite:///{out}/mlflow.db",
         "--default-artifact-root", f"{out}/mlartifacts", "--host", "127.0.0.1",
         "--port", str(port)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV,
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 90
        while True:
            try:
                if urllib.request.urlopen(f"{url}/health", timeout=2).read() == b"OK":
                    break
            except OSError:
                pass
            assert time.monotonic() < deadline, "mlflow server did not come up"
            time.sleep(0.5)
        yield url
    finally:
        proc.terminate()
        proc.wait(timeout=30)


@pytest.fixture(scope="module")
def runs(store):
    from mlflow import MlflowClient

    out, _ = store
    client = MlflowClient(f"sqlite:///{out}/mlflow.db")
    exp = client.get_experiment_by_name("standard")
    all_runs = client.search_runs([exp.experiment_id], max_results=500)
    kind = {r.info.run_id: r.data.tags.get("oca_bench.kind") for r in all_runs}
    parent = next(r for r in all_runs if kind[r.info.run_id] == "table")
    evals = [r for r in all_runs if kind[r.info.run_id] == "eval"]
    oca = next(r for r in evals if r.data.tags.get("oca_bench.variant") == "oca")
    return exp, parent, oca, all_runs


def _shoot(page, name: str) -> None:
    folder = os.environ.get("OCA_BENCH_SCREENSHOTS")
    if folder:
        close = page.locator('[data-component-id="mlflow.assistant.chat_panel.close"]')
        if close.count():  # the assistant panel covers a third of the page
            close.first.click()
            page.wait_for_timeout(500)
        Path(folder).mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(Path(folder) / f"{name}.png"), full_page=False)


def _open(page, url: str, expect: str, timeout_s: float = 40.0) -> str:
    """Go to ``url`` and wait until the page's text holds ``expect``; returns the text."""
    page.goto(url, wait_until="load")
    deadline = time.monotonic() + timeout_s
    text = ""
    while time.monotonic() < deadline:
        text = page.inner_text("body")
        if expect in text:
            return text
        page.wait_for_timeout(500)
    raise AssertionError(f"{url}: {expect!r} not on the page; it shows:\n{text[:2000]}")


def test_dashboard_shows_runs_tables_and_metrics(store, server, runs):
    _, stdout = store
    exp, parent, oca, all_runs = runs
    # the run ends with a ready URL of the runs view; point it at this server
    printed = re.findall(r"http://127\.0\.0\.1:\d+/\S+", stdout)
    assert printed, stdout[-2000:]
    runs_url = re.sub(r"^http://127\.0\.0\.1:\d+", server, printed[-1])
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1500, "height": 950})

        # the runs view (not the GenAI overview): our evaluation runs are listed
        text = _open(page, runs_url, oca.info.run_name)
        assert "Send your first trace" not in text
        _shoot(page, "runs")

        # the experiment's page in "Model training" mode (the printed links set it: MLflow 3.18
        # opens a fresh browser on its GenAI page whatever the experiment's kind tag says)
        text = _open(
            page,
            f"{server}/#/experiments/{exp.experiment_id}?workflowType=machine_learning",
            "Runs",
        )
        assert "Send your first trace" not in text
        assert "Table 1" in text  # the experiment's description

        # the parent run: the regenerated table in its description, its params
        text = _open(
            page,
            f"{server}/#/experiments/{exp.experiment_id}/runs/{parent.info.run_id}{ML}",
            "Matr+OCA",
        )
        assert "No description" not in text
        assert "Parameters (0)" not in text
        _shoot(page, "parent")

        # an evaluation run: params, our metrics beside the paper's, plots among its artifacts
        base = f"{server}/#/experiments/{exp.experiment_id}/runs/{oca.info.run_id}"
        text = _open(page, base + ML, "test/IR")
        assert "No description" not in text  # ours beside the paper's, the pair count
        for needle in ("paper/IR", "paper/RR", "baseline", "matr", "test pairs of"):
            assert needle in text, needle
        _shoot(page, "eval_run")
        text = _open(page, f"{base}/artifacts{ML}", "plots")
        _shoot(page, "eval_artifacts")
        browser.close()
