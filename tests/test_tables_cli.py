"""``python -m oca_bench.tables`` on small MLflow stores of synthetic evaluation runs (no
training): read-only by default, ``--log`` replaces, the newest FINISHED parent with evaluations,
every experiment name of the main command, unknown names create nothing, the main command's
outputs folder, and the summary plot on the table run."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mlflow.entities import ViewType
from mlflow.tracking import MlflowClient

from oca_bench.report import cli as tables_cli
from oca_bench.report import tables
from oca_bench.tracking.tracker import PARENT_TAG, TAG, Tracker

N_BOOT = ["--n-boot", "100"]
CELLS = {"ref": 0.25, "oca": 0.55, "zero_oca": 0.25}  # matr's RR per variant (scene-macro)
T0 = 1_700_000_000_000  # start times (ms) set explicitly: ordering never rests on the clock


def uri_of(out: Path) -> str:
    return f"sqlite:///{out}/mlflow.db"


def records(rr: float, n: int = 20, ir: float = 0.1) -> list[dict]:
    """``n`` test pairs over two scenes, a fraction ``rr`` of them registered."""
    k = round(rr * n)
    return [
        {
            "pair_id": f"p{i}",
            "scene": "a" if i % 2 else "b",
            "RR": float(i < k),
            "registered": i < k,
            "IR": ir + 0.01 * i,
            "FMR": 1.0,
        }
        for i in range(n)
    ]


def add_parent(t: Tracker, when: int, status="FINISHED", **tags) -> str:
    tags = {TAG + "kind": "table", TAG + "experiment": t.experiment_name, **tags}
    run = t.client.create_run(t.experiment_id, start_time=T0 + when, tags=tags)
    if status != "RUNNING":
        t.client.set_terminated(run.info.run_id, status=status, end_time=T0 + when + 1)
    return run.info.run_id


def add_eval(t: Tracker, parent: str, variant: str, target: str, rr: float, **params) -> str:
    tags = {
        TAG + "kind": "eval",
        TAG + "baseline": "matr",
        TAG + "variant": variant,
        TAG + "target": target,
        PARENT_TAG: parent,
    }
    rid = t.create_run(f"matr+{variant}@{target}", tags, parent_id=parent)
    t.log_params(rid, {"seed": 0, **params})
    t.log_metrics(rid, {"test/RR": rr, "test/IR": 0.2, "test/FMR": 1.0})
    t.log_dict(rid, records(rr), "records/pairs.json")
    t.end_run(rid)
    return rid


def store(out: Path, experiment="zero_shot", target="scannet", when=0) -> tuple[Tracker, str]:
    """A store with one FINISHED parent run of ``experiment`` and matr's three cells."""
    t = Tracker(uri_of(out), out / "mlartifacts", experiment)
    parent = add_parent(t, when)
    for v, rr in CELLS.items():
        add_eval(t, parent, v, target, rr)
    return t, parent


def cli(capsys, *argv) -> tuple[int, str, str]:
    capsys.readouterr()  # what making the store printed
    code = tables_cli.main([*argv, *N_BOOT])
    got = capsys.readouterr()
    return code, got.out, got.err


def snapshot(out: Path) -> tuple:
    """Everything a read could change: experiments, runs (status, tags, params, metrics) and
    every file under the outputs folder (name, size, mtime), the database included."""
    client = MlflowClient(tracking_uri=uri_of(out))
    exps = client.search_experiments(view_type=ViewType.ALL)
    runs = client.search_runs([e.experiment_id for e in exps], run_view_type=ViewType.ALL)
    files = sorted(
        (str(p.relative_to(out)), p.stat().st_size, p.stat().st_mtime_ns)
        for p in out.rglob("*")
        if p.is_file()
    )
    return (
        sorted((e.experiment_id, e.name, e.lifecycle_stage) for e in exps),
        sorted(
            (r.info.run_id, r.info.status, r.info.end_time, sorted(r.data.tags.items()))
            + (sorted(r.data.params.items()), sorted(r.data.metrics.items()))
            for r in runs
        ),
        files,
    )


def artifacts(client: MlflowClient, run_id: str, path: str | None = None) -> set[str]:
    out = set()
    for a in client.list_artifacts(run_id, path):
        out |= artifacts(client, run_id, a.path) if a.is_dir else {a.path}
    return out


def table_json(client: MlflowClient, run_id: str, name: str, dst: Path) -> dict:
    return json.loads(
        Path(client.download_artifacts(run_id, f"tables/{name}.json", dst)).read_text()
    )


@pytest.fixture(scope="module")
def shared(tmp_path_factory) -> tuple[Path, str]:
    """One store for the tests that only read (they check that they did)."""
    out = tmp_path_factory.mktemp("shared") / "out"
    return out, store(out)[1]


@pytest.fixture(autouse=True)
def _no_tracking_env(monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.delenv("OCA_BENCH_ROOT", raising=False)


def test_rebuild_replaces_the_table_json_one_row_per_cell(tmp_path, capsys):
    out = tmp_path / "out"
    t, parent = store(out)
    for _ in range(2):
        tables.regenerate(t, parent, ["zero_shot"], n_boot=100)
    rows = table_json(t.client, parent, "zero_shot", tmp_path / "a")
    cells = 12  # Table 5: 4 baselines x (Ref, OCA, Zero-OCA)
    assert len(rows["data"]) == cells, len(rows["data"])
    assert {"baseline", "variant", "target", "RR", "RR_lo", "verdict"} <= set(rows["columns"])
    loaded = t.client.load_table(t.experiment_id, "tables/zero_shot.json", run_ids=[parent])
    assert len(loaded) == cells  # MLflow reads it back as a table
    logged = json.loads(t.client.get_run(parent).data.tags["mlflow.loggedArtifacts"])
    assert logged == [{"path": "tables/zero_shot.json", "type": "table"}]
    # and once more through the CLI's --log
    code, stdout, _ = cli(capsys, "--experiment", "zero_shot", "--outputs", str(out), "--log")
    assert code == 0 and "Table 5" in stdout
    assert len(table_json(t.client, parent, "zero_shot", tmp_path / "b")["data"]) == cells
    logged = json.loads(t.client.get_run(parent).data.tags["mlflow.loggedArtifacts"])
    assert logged == [{"path": "tables/zero_shot.json", "type": "table"}]


def test_summary_plot_on_the_table_run_of_a_standard_table(tmp_path):
    t, parent = store(tmp_path, "standard", "seven_scenes")
    text = tables.regenerate(t, parent, ["standard"], n_boot=100)
    assert "Table 1" in text
    arts = artifacts(t.client, parent)
    assert {"plots/standard_summary.png", "plots/standard_gains.png"} <= arts, arts
    png = t.client.download_artifacts(parent, "plots/standard_summary.png", str(tmp_path / "d"))
    assert Path(png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert {"tables/standard.md", "tables/standard.csv", "tables/standard.json"} <= arts


def test_read_only_by_default_out_writes_files_log_writes_the_parent(tmp_path, capsys):
    out = tmp_path / "out"
    t, parent = store(out)
    before = snapshot(out)
    code, stdout, stderr = cli(capsys, "--experiment", "zero_shot", "--outputs", str(out))
    assert code == 0, stderr
    assert "Table 5" in stdout and "| Matr+OCA | ok |" in stdout
    assert snapshot(out) == before  # no run, tag, artifact or experiment made; the db untouched
    folder = tmp_path / "tables_out"
    code, _, stderr = cli(
        capsys, "--experiment", "zero_shot", "--outputs", str(out), "--out", str(folder)
    )
    assert code == 0, stderr
    for ext in ("md", "csv", "tex", "json"):
        assert (folder / "tables" / f"zero_shot.{ext}").is_file(), ext
    assert (folder / "plots" / "zero_shot_summary.png").is_file()
    assert (folder / "claims.md").is_file()
    assert snapshot(out) == before
    assert not any(a.startswith("tables/") for a in artifacts(t.client, parent))
    code, _, stderr = cli(capsys, "--experiment", "zero_shot", "--outputs", str(out), "--log")
    assert code == 0, stderr
    arts = artifacts(t.client, parent)
    assert {"tables/zero_shot.md", "tables/zero_shot.json", "plots/zero_shot_summary.png"} <= arts
    assert "claims.md" in arts
    tags = t.client.get_run(parent).data.tags
    assert tags[TAG + "tables"] == "zero_shot"
    desc = tags["mlflow.note.content"]  # the parent's description: the glance, then the tables
    assert desc.startswith("| Table 5 (zero_shot): method |") and "\n### Table 5" in desc
    assert len(snapshot(out)[1]) == len(before[1])  # into the parent it read: no new run


def test_newest_finished_parent_with_evaluations_is_picked(tmp_path, capsys):
    out = tmp_path / "out"
    t, good = store(out, when=0)
    add_parent(t, 10, status="FINISHED")  # finished, no evaluations (nor cells/*.json)
    failed = add_parent(t, 20, status="FAILED")
    add_eval(t, failed, "ref", "scannet", 0.1)
    running = add_parent(t, 30, status="RUNNING")  # the newest: running and empty
    code, stdout, stderr = cli(capsys, "--experiment", "zero_shot", "--outputs", str(out))
    assert code == 0, stderr
    lines = [x for x in stderr.splitlines() if x.startswith("reading parent run")]
    assert len(lines) == 1 and good in lines[0] and "FINISHED" in lines[0], stderr
    assert "| Matr+OCA | ok |" in stdout
    # --run-id still reads any parent, the running one too
    code, stdout, stderr = cli(capsys, "--run-id", running, "--outputs", str(out))
    assert code == 0, stderr
    assert running in stderr and "RUNNING" in stderr
    assert "| Matr+OCA | missing |" in stdout
    # a parent whose evaluations were all reused (listed in cells/*.json) counts
    reuse = add_parent(t, 40)
    t.log_dict(reuse, {"matr+ref@scannet": {"run_id": good, "status": "reused"}}, "cells/x.json")
    _, _, stderr = cli(capsys, "--experiment", "zero_shot", "--outputs", str(out))
    assert reuse in stderr


def test_no_finished_parent_is_a_one_line_error(tmp_path, capsys):
    out = tmp_path / "out"
    t = Tracker(uri_of(out), out / "mlartifacts", "zero_shot")
    add_parent(t, 0, status="RUNNING")
    code, stdout, stderr = cli(capsys, "--experiment", "zero_shot", "--outputs", str(out))
    assert code == 2 and stdout == ""
    assert stderr.count("\n") == 1 and "1 RUNNING" in stderr and "--run-id" in stderr


def test_ablation_experiments_map_to_their_mlflow_experiment_and_tables(tmp_path, capsys):
    """``+experiment=ablation -m oca.T=1,2`` logs into MLflow experiment ``ablation`` with no
    tables listed (experiment.tables: []): the CLI reads the swept parameter's table."""
    out = tmp_path / "out"
    t = Tracker(uri_of(out), out / "mlartifacts", "ablation")
    parent = add_parent(t, 0)
    for T, rr in ((1, 0.3), (2, 0.6)):
        add_eval(t, parent, "oca", "seven_scenes", rr, **{"oca.T": T, "oca.tau": 0.1})
    assert tables.regenerate(t, parent, []) == ""  # what the sweep's end does: no tables
    folder = tmp_path / "t"
    code, stdout, stderr = cli(
        capsys, "--experiment", "ablation", "--outputs", str(out), "--out", str(folder)
    )
    assert code == 0, stderr
    assert "Table 7" in stdout and "tables: ablation_T" in stderr
    assert (folder / "plots" / "ablation_T.png").is_file()  # the curves with interval bands
    assert "ablation_tau" not in stderr  # tau did not vary
    # the paper's grids: their own MLflow experiment and table
    t2 = Tracker(uri_of(out), out / "mlartifacts", "ablation_gamma")
    p2 = add_parent(t2, 0)
    for g in (1.0, 2.0):
        add_eval(t2, p2, "oca", "seven_scenes", 0.5, **{"oca.gamma": g, "oca.T": 3})
    code, stdout, stderr = cli(capsys, "--experiment", "ablation_gamma", "--outputs", str(out))
    assert code == 0, stderr
    assert "ablation_gamma" in stdout and "tables: ablation_gamma" in stderr
    assert p2 in stderr


@pytest.mark.parametrize("name", ["nosuch", "standard"])  # not an experiment / none in the store
def test_unknown_experiment_exits_2_and_creates_nothing(shared, capsys, name):
    out = shared[0]
    client = MlflowClient(tracking_uri=uri_of(out))
    before = snapshot(out)
    code, stdout, stderr = cli(capsys, "--experiment", name, "--outputs", str(out))
    assert code == 2 and stdout == ""
    assert stderr.count("\n") == 1, stderr
    assert repr(name) in stderr and "zero_shot" in stderr  # lists the store's experiments
    assert client.get_experiment_by_name(name) is None
    assert snapshot(out) == before


def test_missing_store_exits_2_and_creates_nothing(tmp_path, capsys):
    code, _, stderr = cli(capsys, "--experiment", "zero_shot", "--outputs", str(tmp_path / "x"))
    assert code == 2 and "no MLflow store" in stderr
    assert not (tmp_path / "x").exists()


def test_outputs_default_to_the_main_commands(tmp_path, capsys, monkeypatch):
    root = tmp_path / "root"
    store(root / "outputs")  # paths.outputs = ${paths.root}/outputs, root = $OCA_BENCH_ROOT
    monkeypatch.setenv("OCA_BENCH_ROOT", str(root))
    code, stdout, stderr = cli(capsys, "--experiment", "zero_shot")
    assert code == 0, stderr
    assert uri_of((root / "outputs").resolve()) in stderr and "Table 5" in stdout
    code, _, stderr = cli(capsys, "--claims")
    assert code == 0, stderr
    # MLFLOW_TRACKING_URI replaces the store, as for the main command
    other = tmp_path / "other"
    _, p = store(other, when=5)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri_of(other))
    code, _, stderr = cli(capsys, "--experiment", "zero_shot")
    assert code == 0 and p in stderr and uri_of(other) in stderr
    where = tables_cli.locate("zero_shot", None, None)
    assert where["uri"] == uri_of(other) and where["outputs"] == (root / "outputs").resolve()


def test_bad_tables_and_run_ids_are_one_line_errors(shared, capsys):
    out, parent = shared
    before = snapshot(out)
    code, _, stderr = cli(
        capsys, "--experiment", "zero_shot", "--outputs", str(out), "--tables", "x"
    )
    assert code == 2 and "unknown table" in stderr and stderr.count("\n") == 1
    code, _, stderr = cli(capsys, "--run-id", "0" * 32, "--outputs", str(out))
    assert code == 2 and stderr.count("\n") == 1
    code, _, stderr = cli(
        capsys, "--experiment", "ablation", "--run-id", parent, "--outputs", str(out)
    )
    assert code == 2 and "belongs to experiment 'zero_shot'" in stderr
    with pytest.raises(SystemExit) as e:
        tables_cli.main([])
    assert e.value.code == 2
    assert snapshot(out) == before


def test_swept_tables():
    runs = pd.DataFrame(
        {
            "baseline": ["matr"] * 3,
            "variant": ["oca"] * 3,
            "param:oca.T": [1, 2, 3],
            "param:oca.tau": [0.1] * 3,
        }
    )
    assert tables_cli.swept_tables(runs) == ["ablation_T"]
    assert tables_cli.swept_tables(runs.iloc[:1]) == ["ablation_T", "ablation_tau"]  # one cell
    assert tables_cli.swept_tables(runs.assign(variant="ref")) == []


def test_claims_carry_verdicts_mde_and_bh_q_values_over_the_store(tmp_path, capsys):
    """``--claims``: every claim with its verdict and MDE, Benjamini-Hochberg q over the store's
    one-sided p-values, one line on how many claims and which multiplicity control; with
    ``--out`` also claims.md|json|csv."""
    out = tmp_path / "out"
    t, parent = store(out)
    tables.regenerate(t, parent, ["zero_shot"], n_boot=100)
    code, stdout, stderr = cli(capsys, "--claims", "--outputs", str(out), "--out", str(tmp_path))
    assert code == 0, stderr
    first = stdout.splitlines()[0]
    assert first.startswith("16 claims judged (4 with a p-value) in 1 table(s)")
    assert "Holm" in first and "Benjamini-Hochberg" in first
    assert "| q (BH) |" in stdout and "MDE (80% power)" in stdout
    assert "smaller than printed" in stdout  # Matr+Zero-OCA: no gain, the paper's +0.09
    assert "(one trained model: training variance not included)" in stdout
    got = pd.read_csv(tmp_path / "claims.csv")
    assert len(got) == 16 and {"q", "p_holm", "mde", "verdict"} <= set(got)
    p1 = got["p_one_sided"].dropna().sort_values().to_numpy()
    q = got.loc[got["p_one_sided"].dropna().sort_values().index, "q"].to_numpy()
    m = len(p1)  # BH of four p-values (Matr's IR and RR, OCA and Zero-OCA), by hand
    assert m == 4
    for k in range(m):
        want = min(min(1.0, m * p1[j] / (j + 1)) for j in range(k, m))
        assert q[k] == pytest.approx(want)
    assert (tmp_path / "claims.md").read_text() == stdout.rstrip("\n") + "\n"
    # the table's CSV carries the same q per claim (one table in this store: the same family)
    csv = t.client.download_artifacts(parent, "tables/zero_shot.csv", str(tmp_path / "dl"))
    table = pd.read_csv(csv)
    for _, c in got.dropna(subset=["q"]).iterrows():
        row = table[(table["baseline"] == c["baseline"]) & (table["variant"] == c["variant"])]
        assert row[f"{c['metric']}_gain_q"].iloc[0] == pytest.approx(c["q"])
    assert table.loc[table["variant"] == "ref", "RR_gain_q"].isna().all()  # no claim there


# ---------------------------------------------------------------------------- --power


def seeded_records(rng, shift: float) -> list[dict]:
    """Records of one seed on 2 scenes x 12 fragments x 3 pairs, pair ids in our pair index's
    format (fragments in the id); RR and IR drawn with a per-variant shift."""
    out = []
    frag = np.random.default_rng(99).normal(0, 0.1, 24)  # fragment effects, shared by all
    for c in range(2):
        for f in range(12):
            for j in range(3):
                ir = float(np.clip(0.3 + shift + frag[12 * c + f] + rng.normal(0, 0.1), 0, 1))
                out.append(
                    {
                        "pair_id": f"scene{c}-seq-01_{30 * f + 5 + j:06d}_{30 * f:06d}",
                        "scene": f"scene{c}",
                        "RR": float(rng.uniform() < 0.3 + 2 * shift),
                        "registered": True,
                        "IR": ir,
                        "FMR": 1.0,
                    }
                )
    return out


def test_power_prints_the_seeds_and_pairs_each_printed_gain_needs(tmp_path, capsys):
    """``--power``: per printed gain of the parent's tables, our gain and se (the tables' own,
    from the cells' per-pair records on their common seeds and pairs), S, clusters, pairs, the
    power now and the plan (:func:`oca_bench.report.power.plan`); read-only."""
    from oca_bench.report import claims, paper, power, stats

    out = tmp_path / "out"
    t = Tracker(uri_of(out), out / "mlartifacts", "zero_shot")
    parent = add_parent(t, 0)
    values = {}
    for v, shift in {"ref": 0.0, "oca": 0.05}.items():  # no Zero-OCA cell: "missing"
        for s in range(3):
            tags = {TAG + "kind": "eval", TAG + "baseline": "matr", TAG + "variant": v}
            tags |= {TAG + "target": "scannet", PARENT_TAG: parent}
            rid = t.create_run(f"matr+{v}@scannet/{s}", tags, parent_id=parent)
            t.log_params(rid, {"seed": s})
            recs = seeded_records(np.random.default_rng(100 * s + (v == "oca")), shift)
            t.log_metrics(rid, {"test/RR": 0.3, "test/IR": 0.3, "test/FMR": 1.0})
            t.log_dict(rid, recs, "records/pairs.json")
            t.end_run(rid)
            values[v, s] = pd.DataFrame(recs)
    before = snapshot(out)
    code, stdout, stderr = cli(
        capsys, "--power", "--experiment", "zero_shot", "--outputs", str(out)
    )
    assert code == 0, stderr
    assert snapshot(out) == before  # read-only
    assert "### Power to detect the printed gains: Table 5 (zero_shot)" in stdout
    assert "| claim | printed gain | our gain | se | S | clusters | pairs | power now |" in stdout
    printed = claims.printed_gains(paper.load_paper_table("zero_shot"))
    rows = {line.split(" | ")[0][2:]: line.split(" | ") for line in stdout.splitlines()}
    for (b, v, m), gain in printed.items():
        got = rows[f"Table 5: {paper.method_label(b, v)} {m}"]
        if b != "matr" or v != "oca":
            assert got[2] == "missing", got
            continue
        a_ = np.stack([values["ref", s][m].to_numpy() for s in range(3)])
        b_ = np.stack([values[v, s][m].to_numpy() for s in range(3)])
        ids = values["ref", 0]["pair_id"]
        scenes = values["ref", 0]["scene"].to_numpy()
        ref = stats.compare(a_, b_, scenes, m, clusters=stats.fragments_of(ids))
        assert got[1] == stats.format_number(gain, plus=True)
        assert got[2] == stats.format_number(ref["gain"], plus=True)
        assert got[3] == f"{ref['se']:.3f}"
        assert got[4:7] == ["3", "24", "72"]  # seeds, fragments, pairs
        comp = stats.variance_components(a_, b_, scenes, stats.fragments_of(ids))
        now = power.power(comp, gain, 3, 24)
        assert got[7] == f"{100 * now:.0f}%"
        assert got[8].rstrip(" |") == power.needed_label(power.plan(comp, gain))
    assert "S = 1" not in stdout  # three seeds: no one-model note


def test_power_plans_the_trends_of_an_ablation(tmp_path, capsys):
    """An ablation's trends (Table 7: T 1 -> 4, 4 -> 5) are planned like printed gains, the
    gain of the row at ``to`` over the row at ``from`` on their common seeds and pairs."""
    from oca_bench.report import stats

    out = tmp_path / "out"
    t = Tracker(uri_of(out), out / "mlartifacts", "ablation_T")
    parent = add_parent(t, 0)
    values = {}
    for T, shift in {1: 0.0, 4: 0.1}.items():  # no T = 5 cell: its trends are "missing"
        for s in range(3):
            tags = {TAG + "kind": "eval", TAG + "baseline": "matr", TAG + "variant": "oca"}
            tags |= {TAG + "target": "seven_scenes", PARENT_TAG: parent}
            rid = t.create_run(f"matr+oca@seven_scenes/T{T}/{s}", tags, parent_id=parent)
            t.log_params(rid, {"seed": s, "oca.T": T})
            recs = seeded_records(np.random.default_rng(10 * s + T), shift)
            t.log_metrics(rid, {"test/RR": 0.3, "test/IR": 0.3, "test/FMR": 1.0})
            t.log_dict(rid, recs, "records/pairs.json")
            t.end_run(rid)
            values[T, s] = pd.DataFrame(recs)
    code, stdout, stderr = cli(
        capsys, "--power", "--experiment", "ablation_T", "--outputs", str(out)
    )
    assert code == 0, stderr
    rows = {line.split(" | ")[0][2:]: line.split(" | ") for line in stdout.splitlines()}
    got = rows["Table 7: Matr+OCA, T 1 \u2192 4 RR"]
    a_ = np.stack([values[1, s]["RR"].to_numpy() for s in range(3)])
    b_ = np.stack([values[4, s]["RR"].to_numpy() for s in range(3)])
    ids, scenes = values[1, 0]["pair_id"], values[1, 0]["scene"].to_numpy()
    ref = stats.compare(a_, b_, scenes, "RR", clusters=stats.fragments_of(ids))
    assert got[1] == "+0.086" and got[2] == stats.format_number(ref["gain"], plus=True)
    assert got[4:7] == ["3", "24", "72"]
    assert rows["Table 7: Matr+OCA, T 4 \u2192 5 IR"][2] == "missing"


def test_power_one_seed_note_and_errors(shared, capsys):
    out, parent = shared
    before = snapshot(out)
    code, stdout, stderr = cli(
        capsys, "--power", "--experiment", "zero_shot", "--outputs", str(out)
    )
    assert code == 0, stderr
    assert "| Table 5: Matr+OCA RR | " in stdout and "one trained model" in stdout
    code, stdout, stderr = cli(capsys, "--power", "--experiment", "nosuch", "--outputs", str(out))
    assert code == 2 and stdout == "" and stderr.count("\n") == 1
    code, stdout, _ = cli(
        capsys,
        "--power",
        "--experiment",
        "zero_shot",
        "--tables",
        "failure_textureless",
        "--outputs",
        str(out),
    )
    assert code == 0 and stdout.startswith("no printed gains in table(s) failure_textureless")
    for extra in (["--claims"], ["--log"]):
        with pytest.raises(SystemExit) as e:
            tables_cli.main(["--power", "--experiment", "zero_shot", *extra])
        assert e.value.code == 2
    assert snapshot(out) == before
