"""The MLflow dashboard in a real browser: `mlflow server` on a smoke store, driven by Chromium.

Slow (`make test-full`); needs Playwright (`pip install -e ".[browser]"`) and a Chromium
(`apt-get install chromium`), else skipped. The store: the standard table at smoke scale, Matr
with X, X+Ref, X+OCA and 4 seeds, so 12 evaluation runs (more than the 10 the UI charts by
default). Checks what a user sees at 1600 px (issue 29, item 3):

1. the printed links open the runs ("Model training") side, and after one click on "Model
   training" the experiment list and the compare page stay there (MLflow 3.18 reads no
   experiment tag or server flag for it: tracking/console.py);
2. the evaluation runs' view shows method, target, seed, test/RR, paper/RR, test/IR,
   paper/IR, test/FMR first, in that order, without scrolling;
3. its charts plot all 12 evaluation runs;
4. the parent run's page opens on its measured rows with intervals and verdicts, inside the
   collapsed description;
5. the compare page plots test/RR first;

and an evaluation run shows its params, its metrics beside the paper's and its plots. With
``OCA_BENCH_SCREENSHOTS=DIR`` the pages are saved there (docs/screenshots/*.png).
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
from oca_bench.tracking.console import LEAD_METRICS, eval_view_state

pytestmark = pytest.mark.slow
sync_api = pytest.importorskip("playwright.sync_api")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
if CHROMIUM is None:
    pytest.skip("no chromium on this machine", allow_module_level=True)

ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
ML = "?workflowType=machine_learning"  # MLflow 3.18's "Model training" side of the UI
ENV.pop("MLFLOW_TRACKING_URI", None)
SEEDS = 4  # x 3 variants: 12 evaluation runs
SCREEN = {"width": 1600, "height": 950}
GENAI_ONLY = "Observability"  # a sidebar heading of the GenAI side only
FIRST = [c.split("`")[1] for c in eval_view_state()["columnOrder"][1:9]]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    out = tmp_path_factory.mktemp("browser") / "out"
    seeds = ",".join(str(s) for s in range(SEEDS))
    cmd = [
        sys.executable, "-m", "oca_bench", "+experiment=standard", "scale=smoke",
        "experiment.baselines=[matr]", "experiment.variants=[base,ref,oca]",
        f"experiment.seeds=[{seeds}]", f"paths.outputs={out}",
    ]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, env=ENV, cwd=REPO_ROOT, timeout=900)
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
         "--port", str(port), "--workers", "1"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV,
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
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
    assert len(evals) == 3 * SEEDS
    return exp, parent, evals


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        yield b
        b.close()


@pytest.fixture
def page(browser):
    """A fresh browser profile (nothing remembered) at 1600 x 950."""
    context = browser.new_context(viewport=SCREEN)
    yield context.new_page()
    context.close()


@pytest.fixture(scope="module")
def runs_url(store, server):
    """The last URL the run printed (the evaluation runs' view), pointed at this server."""
    _, stdout = store
    printed = re.findall(r"http://127\.0\.0\.1:\d+/\S+", stdout)
    assert printed, stdout[-2000:]
    return re.sub(r"^http://127\.0\.0\.1:\d+", server, printed[-1])


def _close_assistant(page) -> None:
    """The assistant panel opens by itself on a fresh profile and covers a third of the page."""
    close = page.locator('[data-component-id="mlflow.assistant.chat_panel.close"]')
    if close.count():
        close.first.click()
        page.wait_for_timeout(700)


def _shoot(page, name: str) -> None:
    folder = os.environ.get("OCA_BENCH_SCREENSHOTS")
    if folder:
        Path(folder).mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(Path(folder) / f"{name}.png"), full_page=False)


def _wait(page, expect, what: str, timeout_s: float = 60.0) -> str:
    """Wait until ``expect(text of the page)`` holds; returns the text."""
    deadline = time.monotonic() + timeout_s
    text = ""
    while time.monotonic() < deadline:
        text = page.inner_text("body")
        if expect(text):
            return text
        page.wait_for_timeout(500)
    raise AssertionError(f"{page.url}: {what} not on the page; it shows:\n{text[:2000]}")


def _open(page, url: str, expect: str, timeout_s: float = 60.0) -> str:
    """Go to ``url`` and wait until the page's text holds ``expect``; returns the text."""
    page.goto(url, wait_until="load")
    return _wait(page, lambda t: expect in t, repr(expect), timeout_s)


def _headers(page) -> list[dict]:
    """The runs table's header cells: column id, text, left and right edge (px)."""
    return page.evaluate(
        """() => [...document.querySelectorAll('.ag-header-cell[col-id]')].map(e => {
            const r = e.getBoundingClientRect();
            return {id: e.getAttribute('col-id'), text: e.innerText.trim(), left: r.left,
                    right: r.right, width: r.width};
        })"""
    )


def _one_click(page, server: str) -> None:
    """What a user of a fresh browser does once: open the experiment from the experiment list
    (the UI's link carries no workflowType: its GenAI page, "Send your first trace") and click
    "Model training" in the sidebar."""
    _open(page, f"{server}/#/experiments", "standard")
    page.get_by_role("link", name="standard", exact=True).first.click()
    text = _wait(page, lambda t: GENAI_ONLY in t, "the GenAI side")
    assert "/runs" not in page.url, (page.url, text[:1500])
    page.get_by_text("Model training", exact=True).first.click()
    _wait(page, lambda t: GENAI_ONLY not in t and "matching runs" in t, "the runs side")


def _compare(page) -> str:
    """Select every run of the table and open the compare page; returns its text."""
    _wait(page, lambda t: "matching runs" in t, "the runs table")
    page.locator(".ag-header-cell .ag-checkbox-input-wrapper:visible").first.click()
    page.wait_for_timeout(500)
    page.get_by_role("button", name="Compare").first.click()
    return _wait(page, lambda t: "Parallel Coordinates Plot" in t, "the compare page")


def test_one_click_keeps_the_runs_side(page, server, runs, runs_url):
    """Item 1. The printed link opens the runs side on a fresh profile; the experiment list and
    the compare page follow the sidebar's switch (GenAI at first, whatever the experiment's
    ``mlflow.experimentKind`` tag says: the one click the README names), and after one click on
    "Model training" they stay on the runs side."""
    exp, _, _ = runs
    assert exp.tags["mlflow.experimentKind"] == "custom_model_development"
    text = _open(page, runs_url, "eval matr+oca@seven_scenes")
    assert "Send your first trace" not in text and GENAI_ONLY not in text
    _one_click(page, server)
    _open(page, f"{server}/#/experiments", "standard")
    page.get_by_role("link", name="standard", exact=True).first.click()
    text = _wait(page, lambda t: "matching runs" in t, "the runs page")
    assert "/runs" in page.url and "Send your first trace" not in text and GENAI_ONLY not in text
    # the compare page keeps the runs side
    _open(page, runs_url, "eval matr+oca@seven_scenes")
    _close_assistant(page)
    text = _compare(page)
    assert GENAI_ONLY not in text and "Model registry" in text, text[:1500]


def test_runs_view_columns_in_order_without_scrolling(page, runs_url, runs):
    """Item 2. method, target, seed, test/RR, paper/RR, test/IR, paper/IR, test/FMR, in that
    order, right after the run name (and the UI's "Created"), each whole on a 1600 px screen;
    no dataset, duration or version before them; every evaluation run listed."""
    _, _, evals = runs
    text = _open(page, runs_url, f"{len(evals)} matching runs")
    _close_assistant(page)
    page.wait_for_timeout(1000)
    heads = _headers(page)
    ids = [h["text"] for h in heads]
    assert ids[:3] == ["", "Run Name", "Created"], ids
    assert ids[3:11] == FIRST, ids
    right = page.evaluate(
        "() => document.querySelector('.ag-body-viewport, .ag-center-cols-viewport')"
        ".getBoundingClientRect().right"
    )
    for h in heads[:11]:
        assert h["right"] <= right + 1 and h["width"] >= 60, (h, right)
    fmr = heads[10]["right"]
    for h in heads:
        if h["text"] in ("Dataset", "Duration", "Version"):
            assert h["left"] >= fmr, h
    first_row = page.evaluate(
        """() => [...document.querySelectorAll('.ag-row[row-index="0"] .ag-cell')]
            .map(e => [e.getAttribute('col-id'), e.innerText.trim()])"""
    )
    cells = dict(first_row)
    assert cells["tags.`method`"] in {"Matr", "Matr+Ref", "Matr+OCA"}
    assert cells["tags.`target`"] == "seven_scenes"  # whole, not cut
    assert re.fullmatch(r"0\.\d+|0|1", cells["metrics.`paper/RR`"])
    assert "Send your first trace" not in text
    _shoot(page, "runs")


def test_charts_plot_every_evaluation_run(page, runs_url, runs):
    """Item 3. The view's charts plot all 12 evaluation runs (the UI's default: the first 10):
    every run's eye is open and every bar chart has a bar per run."""
    _, _, evals = runs
    _open(page, runs_url, f"{len(evals)} matching runs")
    _close_assistant(page)
    page.locator('label:has(input[value="CHART"])').click()
    _wait(page, lambda t: "test/RR" in t and "Add chart" in t, "the charts")
    page.wait_for_timeout(3000)
    shown = page.evaluate(
        """() => [...document.querySelectorAll('input.is-visibility-toggle-checkbox')]
            .map(e => e.checked)"""
    )
    assert shown == [True] * len(evals), shown
    bars = page.evaluate(
        """() => [...document.querySelectorAll('.js-plotly-plot')]
            .map(p => p.querySelectorAll('.bars .point').length)"""
    )
    assert bars and set(bars) == {len(evals)}, bars
    _shoot(page, "charts")


def test_parent_opens_on_the_measured_rows_with_intervals_and_verdicts(page, server, runs):
    """Item 4. The first thing of the parent run's page, inside the collapsed description:
    the measured rows (the one with a verdict first), ours with interval, the gain with
    interval, the verdict."""
    exp, parent, _ = runs
    url = f"{server}/#/experiments/{exp.experiment_id}/runs/{parent.info.run_id}{ML}"
    _open(page, url, "Matr+OCA")
    _close_assistant(page)
    page.wait_for_timeout(1000)
    got = page.evaluate(
        """() => {
            const table = document.querySelector('table');
            let clip = table.parentElement;
            while (clip && getComputedStyle(clip).maxHeight === 'none') clip = clip.parentElement;
            const head = [...table.querySelectorAll('thead th, tr:first-child th')]
                .map(e => e.innerText.trim());
            const row = table.querySelector('tbody tr');
            const first = clip ? clip.querySelector('*') : null;
            return {head, row: [...row.querySelectorAll('td')].map(e => e.innerText.trim()),
                    rowBottom: row.getBoundingClientRect().bottom,
                    clipBottom: clip ? clip.getBoundingClientRect().bottom : null,
                    clipTop: clip ? clip.getBoundingClientRect().top : null,
                    tableTop: table.getBoundingClientRect().top,
                    firstIsTable: !!first && (first === table || first.contains(table))};
        }"""
    )
    assert got["head"][0] == "Table 1 (standard): method", got
    assert got["head"][1:] == ["IR", "IR gain vs Ref", "RR", "RR gain vs Ref", "verdict"], got
    row = dict(zip(got["head"], got["row"]))
    assert row["Table 1 (standard): method"] == "Matr+OCA"
    assert "±" in row["IR"] and re.search(r"\[.+, .+\]", row["RR gain vs Ref"])
    assert re.search(r"reproduced|contradicted|smaller than printed|inconclusive", row["verdict"])
    assert got["clipBottom"] is not None and got["firstIsTable"], got  # the description's first
    assert got["rowBottom"] <= got["clipBottom"], got  # shown without "Show more"
    assert got["tableTop"] - got["clipTop"] < 10, got
    _shoot(page, "parent")


def test_compare_page_plots_test_rr_first(page, server, runs_url, runs):
    """Item 5. The compare page's first plot (parallel coordinates) opens on test/RR, the
    first metric an evaluation run logs."""
    _, _, evals = runs
    _one_click(page, server)  # for the screenshot's sidebar
    _open(page, runs_url, f"{len(evals)} matching runs")
    _close_assistant(page)
    text = _compare(page)
    assert LEAD_METRICS[0] == "test/RR"
    after = text.split("Metrics:", 1)[1].strip().splitlines()
    assert after[0] == "test/RR", after[:5]
    _shoot(page, "compare")


def test_evaluation_run_shows_params_metrics_and_plots(page, server, runs):
    exp, _, evals = runs
    oca = next(r for r in evals if r.data.tags.get("oca_bench.variant") == "oca")
    base = f"{server}/#/experiments/{exp.experiment_id}/runs/{oca.info.run_id}"
    text = _open(page, base + ML, "test/IR")
    _close_assistant(page)
    assert "No description" not in text  # ours beside the paper's, the pair count
    for needle in ("paper/IR", "paper/RR", "baseline", "matr", "test pairs of"):
        assert needle in text, needle
    _shoot(page, "eval_run")
    _open(page, f"{base}/artifacts{ML}", "plots")
