"""What a run prints and what its tables list (issue 29 item 5): only the rows the command asked
for (a requested row that did not run says why), a console table within 100 columns, no
progress-bar or Lightning lines left behind, data generation timed apart from training, debug
runs on small data, plurals and an ablation footer that explains only the columns it has."""

import json
import re
from pathlib import Path

import pandas as pd
import pytest
from e2e_utils import cli_inproc, compose_cfg, runs_of
from test_tables_cli import add_parent, records, uri_of

from oca_bench.report import cli as tables_cli
from oca_bench.report import render, tables
from oca_bench.tracking.tracker import PARENT_TAG, TAG, Tracker

WIDTH = render.CONSOLE_WIDTH
BASELINES = ("matr", "flow_i2p", "bridge", "ldf_i2p")  # Table 5's rows
RR = {"ref": 0.25, "oca": 0.55, "zero_oca": 0.3}


@pytest.fixture(autouse=True)
def _no_tracking_env(monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.delenv("OCA_BENCH_ROOT", raising=False)


def _eval(t: Tracker, parent: str, baseline: str, variant: str, rr: float, n: int = 20) -> None:
    tags = {
        TAG + "kind": "eval",
        TAG + "baseline": baseline,
        TAG + "variant": variant,
        TAG + "target": "scannet",
        PARENT_TAG: parent,
    }
    rid = t.create_run(f"{baseline}+{variant}@scannet", tags, parent_id=parent)
    t.log_params(rid, {"seed": 0})
    t.log_metrics(rid, {"test/RR": rr, "test/IR": 0.2, "test/FMR": 1.0})
    t.log_dict(rid, records(rr, n=n), "records/pairs.json")
    t.end_run(rid)


def _store(out: Path, asked: dict | None, cells, status="FINISHED", n: int = 20):
    """A zero_shot store: one parent (``asked``: its baselines / variants params, as the main
    command logs them; None: none, an older store) with an evaluation run per cell."""
    t = Tracker(uri_of(out), out / "mlartifacts", "zero_shot")
    parent = add_parent(t, 0, status=status)
    if asked:
        t.log_params(parent, asked)
    for b, v in cells:
        _eval(t, parent, b, v, RR[v], n=n)
    return t, parent


def _width(text: str) -> int:
    return max(len(x) for x in text.splitlines())


def _rows(console: str) -> dict[str, str]:
    """The console table's rows by label (the lines after the header ``method ...``)."""
    lines = console.splitlines()
    start = next(i for i, x in enumerate(lines) if x.startswith("method "))
    out = {}
    for x in lines[start + 1 :]:
        if not x.strip():
            break
        out[re.split(r"\s{2,}", x)[0]] = x
    return out


# ---------------------------------------------------------------------------- 1, 2: rows, width


def test_tables_list_the_requested_rows_and_say_why_one_did_not_run(tmp_path, capsys, monkeypatch):
    """``experiment.baselines=[matr]``: Matr's three rows, not the nine of the baselines it
    left out; the Zero-OCA cell it asked for but never evaluated says why. The CSV / JSON keep
    every paper row, ``--all-rows`` prints them."""
    asked = {"baselines": "matr", "variants": "ref,oca,zero_oca"}
    t, parent = _store(tmp_path / "out", asked, [("matr", "ref"), ("matr", "oca")])
    consoles: list[str] = []
    md = tables.regenerate(t, parent, ["zero_shot"], n_boot=100, consoles=consoles)
    [console] = consoles
    rows = _rows(console)
    assert list(rows) == ["Matr+Ref", "Matr+OCA", "Matr+Zero-OCA"], console
    assert "not run: no evaluation run of this parent holds it" in rows["Matr+Zero-OCA"]
    assert "Flow-I2P" not in console and "missing" not in console
    assert "| Matr+Zero-OCA | not run" in md and "Flow-I2P" not in md.split("Note:")[0]
    assert _width(console) <= WIDTH < _width(md)  # the wide markdown stays the logged .md
    data = json.loads(
        Path(
            t.client.download_artifacts(parent, "tables/zero_shot.json", str(tmp_path))
        ).read_text()
    )
    assert len(data["data"]) == 12  # the machine-readable table: every paper row
    capsys.readouterr()
    argv = ["--run-id", parent, "--outputs", str(tmp_path / "out"), "--n-boot", "100"]
    assert tables_cli.main([*argv, "--all-rows"]) == 0
    assert "| Flow-I2P+Ref | missing |" in capsys.readouterr().out
    assert tables_cli.main(argv) == 0
    assert "Flow-I2P+Ref" not in capsys.readouterr().out
    import sys

    monkeypatch.setattr(sys.stdout, "isatty", lambda: True)  # a terminal: the console form
    assert tables_cli.main(argv) == 0
    assert _rows(capsys.readouterr().out) == rows
    assert tables_cli.main([*argv, "--markdown"]) == 0
    assert "| Matr+Zero-OCA | not run" in capsys.readouterr().out


def test_an_interrupted_command_names_its_rows_not_run(tmp_path):
    asked = {"baselines": "matr", "variants": "ref,oca"}
    t, parent = _store(tmp_path / "out", asked, [("matr", "ref")], status="KILLED")
    consoles: list[str] = []
    tables.regenerate(t, parent, ["zero_shot"], n_boot=100, consoles=consoles)
    rows = _rows(consoles[0])
    assert list(rows) == ["Matr+Ref", "Matr+OCA"]
    assert "not run: the command was interrupted (parent run KILLED)" in rows["Matr+OCA"]


def test_a_store_without_the_asked_params_keeps_every_row(tmp_path):
    t, parent = _store(tmp_path / "out", None, [("matr", "ref")])
    consoles: list[str] = []
    tables.regenerate(t, parent, ["zero_shot"], n_boot=100, consoles=consoles)
    assert len(_rows(consoles[0])) == 12 and "Flow-I2P+Ref" in consoles[0]


def test_the_full_console_table_fits_100_columns(tmp_path):
    """Table 5 with every row measured, gains, intervals and verdicts, the longest labels
    (``LDF-I2P (proxy)+Zero-OCA``) and three-digit pair counts: still within 100 columns."""
    cells = [(b, v) for b in BASELINES for v in RR]
    asked = {"baselines": ",".join(BASELINES), "variants": ",".join(RR)}
    t, parent = _store(tmp_path / "out", asked, cells, n=240)
    consoles: list[str] = []
    md = tables.regenerate(t, parent, ["zero_shot"], n_boot=100, consoles=consoles)
    console = consoles[0]
    assert _width(console) <= WIDTH, console
    rows = _rows(console)
    assert len(rows) == 12 and re.search(r"\+\d+\.\d±\d+\.\d\*", rows["Matr+OCA"]), console
    assert "S" in rows["Matr+Zero-OCA"].split()[-3:] or "?" in rows["Matr+Zero-OCA"]
    assert _width(md) > 2 * WIDTH  # the markdown: every column, in the .md


# ---------------------------------------------------------------------------- 6: footer


def _footer_df(pairs: int, seeds: int) -> pd.DataFrame:
    return pd.DataFrame({"status": ["ok"], "pairs": [pairs], "seeds": [seeds]})


def test_footer_counts_in_the_singular_and_plural():
    assert render.footer(_footer_df(1, 1))[0].startswith(
        "Cells rest on 1 test pair and 1 training seed each."
    )
    assert render.footer(_footer_df(3, 2))[0].startswith(
        "Cells rest on 3 test pairs and 2 training seeds each."
    )
    assert render.counted([1, 3], "test pair") == "1–3 test pairs"


def test_the_ablation_footer_explains_only_its_columns(tmp_path):
    """Table 7 of a sweep over T=1,2: no gain column (its trends start at T=1 and end at T=4
    or 5, rows not run), so no sentence on gains, changes or MDE; Table 5 keeps them."""
    t = Tracker(uri_of(tmp_path / "out"), tmp_path / "out" / "mlartifacts", "ablation")
    parent = add_parent(t, 0)
    t.log_params(parent, {"baselines": "matr", "variants": "oca", "oca.T": "1,2"})
    for T in (1, 2):
        tags = {
            TAG + "kind": "eval",
            TAG + "baseline": "matr",
            TAG + "variant": "oca",
            TAG + "target": "seven_scenes",
            PARENT_TAG: parent,
        }
        rid = t.create_run(f"matr+oca T={T}", tags, parent_id=parent)
        t.log_params(rid, {"seed": 0, "oca.T": T})
        t.log_dict(rid, records(0.5), "records/pairs.json")
        t.end_run(rid)
    consoles: list[str] = []
    md = tables.regenerate(t, parent, ["ablation_T"], n_boot=100, consoles=consoles)
    rows = [x.split("|")[1].strip() for x in md.splitlines() if re.match(r"\| \d ", x)]
    assert rows == ["1", "2"], md  # the swept values, not the paper's five
    for absent in ("Gains vs", "Changes", "MDE", " change"):
        assert absent not in md, absent
    header = next(x for x in consoles[0].splitlines() if x.startswith("T "))
    assert header.split() == ["T", "n", "IR", "%", "paper", "RR", "%", "paper"], header
    assert "gain:" not in consoles[0] and "change:" not in consoles[0]  # nor in its legend
    t2, p2 = _store(tmp_path / "o3", None, [("matr", "ref"), ("matr", "oca")])
    md5 = tables.regenerate(t2, p2, ["zero_shot"], n_boot=100)
    assert "Gains vs X+Ref" in md5 and "MDE (cannot resolve)" in md5


# ---------------------------------------------------------------------------- 5: debug data


def test_a_debug_run_generates_small_data_only(tmp_path, monkeypatch):
    """``debug=fdr`` at scale=cpu (the default): the synthetic data it would generate is 2
    scenes x 2 sequences x 40 frames (the smoke sizes at cpu's image size) in a folder of its
    own, never scale=cpu's 2 x 3 x 150 frames; a real run's stays as it was. The generator is
    replaced by a recorder: nothing is generated."""
    from oca_bench.data.synthetic import cache
    from oca_bench.run.experiment import Experiment

    calls = []

    def record(root, fmt, **kw):
        calls.append({"root": str(root), **kw})
        return root

    monkeypatch.setattr(cache, "ensure_synthetic", record)
    out = tmp_path / "out"
    base = ["+experiment=standard", "experiment.baselines=[matr]", f"paths.outputs={out}"]
    debug = Experiment(compose_cfg([*base, "debug=fdr"]))
    real = Experiment(compose_cfg(base))
    debug.data.generate("source")
    real.data.generate("source")
    small, full = calls
    assert (small["scenes"], small["sequences_per_scene"], small["frames"]) == (2, 2, 40)
    assert small["root"].endswith("seven_scenes_like-seven_scenes-cpu-2x2x40")
    assert small["image_hw"] == (120, 160)  # the scale's images, fewer of them
    assert (full["scenes"], full["sequences_per_scene"], full["frames"]) == (2, 3, 150)
    assert full["root"].endswith("seven_scenes_like-seven_scenes-cpu")
    assert debug.data.identity("source") != real.data.identity("source")  # keys apart
    smoke = Experiment(compose_cfg([*base, "debug=fdr", "scale=smoke"]))
    assert smoke.data.config("source")["root"].endswith("-smoke")  # no smaller: as it was


# ---------------------------------------------------------------------------- 3, 4, 5 end to end


def test_debug_run_console_generation_and_small_data_end_to_end(tmp_path):
    """``debug=fdr`` with its data capped below the smoke size (20 frames a sequence) and the
    progress bar forced on in captured output: nothing like "Testing DataLoader 0" / "Testing
    ━━━" or Lightning's tips left on stdout / stderr; the generated data is the capped one
    only (its marker); generation has its own log line and parent metric; each stage's
    "trained in" line comes after it."""
    from oca_bench.data.synthetic.cache import MARKER

    out = tmp_path / "out"
    args = [
        "+experiment=standard",
        "debug=fdr",
        "debug.synthetic.frames=20",
        "experiment.baselines=[matr]",
        "experiment.variants=[base]",
        "scale=smoke",
        "trainer.enable_progress_bar=true",
    ]
    r = cli_inproc(args, out, fast=False)
    assert r.returncode == 0, r.stderr[-3000:]
    console = r.stdout + r.stderr
    noises = ("Testing", "DataLoader 0", "Epoch 0/0", "Tip:", "LeafSpec", "litlogger", "GPU avail")
    for noise in noises:
        assert noise not in console, noise
    table = r.stdout.split("\nTable 1 (standard)")[1].split("\nstandard: ")[0]  # the console table
    assert _width(table) <= WIDTH and "debug=fdr: a debug run" in table  # its note too
    markers = [json.loads(p.read_text())["params"] for p in (out / "data").glob(f"*/{MARKER}")]
    assert [(m["scenes"], m["sequences_per_scene"], m["frames"]) for m in markers] == [(2, 2, 20)]
    lines = console.splitlines()
    gen = next(i for i, x in enumerate(lines) if "data source: generated 2 scenes" in x)
    assert all(i > gen for i, x in enumerate(lines) if " trained in " in x)
    _, [parent] = runs_of(out, "standard", kind="table")
    assert parent.data.metrics["data/generation_time_s"] > 0
    assert "data/generation_time_s/source" in parent.data.metrics
