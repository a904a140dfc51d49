"""Tables of a parent run with several jobs (a sweep's) on real small MLflow stores: each job's
``cells/<hash>.json`` (``{"job": {...}, "cells": {...}}``) says which evaluation runs are its
own, so a table never mixes jobs, never drops one, pairs gains within a job, and reads the
older format (one dict of cells) and unlisted children as a legacy group. No training; one
end-to-end smoke sweep."""

import json
from pathlib import Path

import pandas as pd
import pytest
from test_tables_cli import records  # the same synthetic per-pair records

from oca_bench.report import cli as tables_cli
from oca_bench.report import tables
from oca_bench.report.paper import load_paper_table
from oca_bench.report.render import csv_frame, to_markdown
from oca_bench.tracking.names import swept_label
from oca_bench.tracking.tracker import PARENT_TAG, TAG, Tracker

N_BOOT = 100


@pytest.fixture(autouse=True)
def _no_progress_bars(monkeypatch):
    monkeypatch.setenv(tables.PROGRESS_ENV, "false")


T0 = 1_700_000_000_000  # start times (ms) set explicitly: ordering never rests on the clock


@pytest.fixture(scope="module")
def db(tmp_path_factory) -> Path:
    """One sqlite store for the module (made once: a new one takes seconds); each test has
    experiments of its own in it."""
    return tmp_path_factory.mktemp("store")


class Store:
    """An MLflow experiment ``experiment`` in the store ``db`` with one parent (table) run."""

    def __init__(self, db: Path, experiment: str):
        self.t = Tracker(f"sqlite:///{db}/mlflow.db", db / "mlartifacts", experiment)
        tags = {TAG + "kind": "table", TAG + "experiment": experiment}
        run = self.t.client.create_run(self.t.experiment_id, start_time=T0, tags=tags)
        self.parent = run.info.run_id
        self.clock = 0

    def eval_run(
        self,
        variant: str,
        rr: float,
        n: int = 20,
        parent: str | None = None,
        status: str = "FINISHED",
        eval_key: str | None = None,
        tags: dict | None = None,
        **params,
    ) -> str:
        """A matr evaluation run on seven_scenes with its per-pair records; a child of
        ``parent`` (default: the store's parent)."""
        parent = parent or self.parent
        self.clock += 10
        all_tags = {
            TAG + "kind": "eval",
            TAG + "baseline": "matr",
            TAG + "variant": variant,
            TAG + "target": "seven_scenes",
            TAG + "eval_key": eval_key or f"k{self.clock}",
            PARENT_TAG: parent,
            **(tags or {}),
        }
        run = self.t.client.create_run(
            self.t.experiment_id, start_time=T0 + self.clock, tags=all_tags
        )
        rid = run.info.run_id
        self.t.log_params(rid, {"seed": 0, "oca.T": 3, **params})
        self.t.log_metrics(rid, {"test/RR": rr, "test/IR": 0.2, "test/FMR": 1.0})
        if status == "FINISHED":
            self.t.log_dict(rid, records(rr, n), "records/pairs.json")
        self.t.client.set_terminated(rid, status=status, end_time=T0 + self.clock + 1)
        return rid

    def job(self, swept: dict, cells: dict, overrides=None, name: str | None = None) -> None:
        """A job's record on the parent, in the format ``Experiment._run`` logs."""
        label = swept_label(swept.items())
        overrides = overrides if overrides is not None else [f"{k}={v}" for k, v in swept.items()]
        job = {"label": label, "swept": swept, "overrides": ["scale=smoke", *overrides]}
        body = {
            "job": job,
            "cells": {c: {"run_id": r, "status": "finished"} for c, r in cells.items()},
        }
        self.t.log_dict(self.parent, body, f"cells/{name or label or 'none'}.json")

    def old_cells(self, cells: dict, name: str = "old") -> None:
        """A cells record of the older format: the dict of cells alone."""
        body = {c: {"run_id": r, "status": "finished"} for c, r in cells.items()}
        self.t.log_dict(self.parent, body, f"cells/{name}.json")


def build(store: Store, name: str, tmp: Path) -> tuple[pd.DataFrame, str, pd.DataFrame]:
    """Build table ``name`` of the store's parent into ``tmp``: (its CSV, markdown, pairs CSV)."""
    tables.build_tables(store.t, store.parent, [name], tmp, n_boot=N_BOOT, plots=False)
    csv = pd.read_csv(tmp / "tables" / f"{name}.csv")
    pairs_path = tmp / "tables" / f"{name}_pairs.csv"
    pairs = pd.read_csv(pairs_path) if pairs_path.is_file() else None
    csv["job"] = csv["job"].fillna("")  # "": the job of an unswept command
    if pairs is not None:
        pairs["job"] = pairs["job"].fillna("")
    return csv, (tmp / "tables" / f"{name}.md").read_text(), pairs


def test_a_sweep_over_max_epochs_pairs_gains_within_each_job(db, tmp_path, capsys):
    """Issue 23.2: `-m trainer.max_epochs=1,3`: the base cell of job 1 is the newest, Ref and
    OCA of job 3 are: the old table took Matr from job 1 and Ref / OCA from job 3."""
    s = Store(db, "max_epochs")
    ids = {}
    for epochs, rr in ((3, {"ref": 0.5, "oca": 0.5}), (1, {"ref": 0.25, "oca": 0.55})):
        cells = {}
        for v in ("base", "ref", "oca"):
            ids[epochs, v] = cells[f"matr+{v}"] = s.eval_run(v, rr.get(v, 0.2))
        s.job({"trainer.max_epochs": str(epochs)}, cells)
    s.clock += 100  # job 1's base evaluated last (a parallel sweep)
    base1 = s.eval_run("base", 0.2)
    s.job({"trainer.max_epochs": "1"}, {"matr+base": base1}, name="again")  # same job, resumed
    csv, md, pairs = build(s, "standard", tmp_path / "out")
    assert set(csv["job"]) == {"max_epochs=1", "max_epochs=3"}
    assert len(csv) == 6  # matr's three cells per job; rows no job measured are left out
    by = csv.set_index(["job", "variant"])
    assert by.loc[("max_epochs=1", "oca"), "RR_gain"] == pytest.approx(0.30)
    assert by.loc[("max_epochs=3", "oca"), "RR_gain"] == pytest.approx(0.0)
    assert by.loc[("max_epochs=1", "ref"), "run_id"] == ids[1, "ref"]
    assert by.loc[("max_epochs=1", "base"), "run_id"] == base1  # the resumed job's newest
    assert by.loc[("max_epochs=3", "base"), "run_id"] == ids[3, "base"]
    # the per-pair records name their job, and each job's rows are its own runs only
    assert set(pairs["job"]) == {"max_epochs=1", "max_epochs=3"}
    for (job, run_id), _ in pairs.groupby(["job", "run_id"]):
        assert run_id in by.loc[job, "run_id"].tolist()
    assert "| job |" in md and "| max_epochs=1 |" in md and "2 jobs" in md
    # claims once per job, naming it
    claims = json.loads((tmp_path / "out" / "claims.json").read_text())
    assert {c.get("job") for c in claims} == {"max_epochs=1", "max_epochs=3", None}
    assert len(claims) == 2 * 2 + 8  # matr's IR and RR per job; the four unmeasured baselines' once
    assert "Table 1 (max_epochs=1)" in (tmp_path / "out" / "claims.md").read_text()
    # the tables CLI rebuilding from the store alone gives the same
    code = tables_cli.main(
        ["--uri", s.t.uri, "--run-id", s.parent, "--tables", "standard", "--n-boot", "100"]
    )
    assert code == 0 and "| max_epochs=3 |" in capsys.readouterr().out


def test_an_eval_only_sweep_keeps_every_job(db, tmp_path):
    """Issue 23.2: `-m scale.eval.max_test_pairs=1,3` showed the last job only."""
    s = Store(db, "max_test_pairs")
    for n in (1, 3):
        cells = {f"matr+{v}": s.eval_run(v, 1.0, n=n) for v in ("base", "ref", "oca")}
        s.job({"scale.eval.max_test_pairs": str(n)}, cells)
    csv, md, pairs = build(s, "standard", tmp_path / "out")
    one, three = "eval.max_test_pairs=1", "eval.max_test_pairs=3"
    assert sorted(zip(csv["job"], csv["pairs"])) == [(one, 1)] * 3 + [(three, 3)] * 3
    assert pairs.groupby("job").size().to_dict() == {one: 3, three: 9}
    assert f"| {one} |" in md and f"| {three} |" in md


def test_a_reused_run_belongs_to_every_job_that_lists_it(db, tmp_path):
    """`-m oca.T=1,2` on the standard table: Ref (no OCA) is evaluated once, by an earlier
    command (its tags say another parent, another sweep), and listed by both jobs."""
    s = Store(db, "reused")
    # the earlier command's parent, in the same store
    other = s.t.client.create_run(s.t.experiment_id, start_time=T0, tags={TAG + "kind": "table"})
    ref = s.eval_run("ref", 0.25, parent=other.info.run_id, tags={TAG + "swept": "T=9"})
    for t_value, rr in ((1, 0.55), (2, 0.35)):
        oca = s.eval_run("oca", rr, **{"oca.T": t_value})
        s.job({"oca.T": str(t_value)}, {"matr+ref": ref, "matr+oca": oca})
    runs = tables.cell_runs(s.t, s.parent)
    assert sorted(runs.loc[runs["run_id"] == ref, "job"]) == ["T=1", "T=2"]
    csv, _, pairs = build(s, "standard", tmp_path / "out")
    gains = csv[csv["variant"] == "oca"].set_index("job")["RR_gain"]
    assert gains["T=1"] == pytest.approx(0.30) and gains["T=2"] == pytest.approx(0.10)
    assert pairs[pairs["run_id"] == ref].groupby("job").size().to_dict() == {"T=1": 20, "T=2": 20}


def test_old_cells_records_and_unlisted_children_are_a_legacy_group(db, tmp_path):
    """A store from before job records: one table as before (the column left out). Beside a
    job, an unlisted child is its own group, unless a listed run has its evaluation key (an
    attempt killed and redone on resume)."""
    s = Store(db, "legacy")
    ref = s.eval_run("ref", 0.25)
    s.eval_run("oca", 0.55)  # an unlisted child
    s.old_cells({"matr+ref": ref})
    csv, md, pairs = build(s, "standard", tmp_path / "old")
    assert set(csv["job"]) == {""} and "| job |" not in md
    assert csv.set_index(["baseline", "variant"]).loc[("matr", "oca"), "RR_gain"] == pytest.approx(
        0.30
    )
    assert set(pairs["job"]) == {""}

    s = Store(db, "legacy_and_job")
    killed = s.eval_run("oca", 0.0, status="KILLED", eval_key="same")
    redone = s.eval_run("oca", 0.55, eval_key="same")
    ref = s.eval_run("ref", 0.25)
    s.job({}, {"matr+ref": ref, "matr+oca": redone})
    runs = tables.cell_runs(s.t, s.parent)
    assert killed not in set(runs["run_id"]) and set(runs["job"]) == {""}
    stray = s.eval_run("base", 0.1)  # a job that died before its record
    runs = tables.cell_runs(s.t, s.parent)
    assert runs.set_index("run_id").loc[stray, "job"] == tables.LEGACY_LABEL
    csv, md, _ = build(s, "standard", tmp_path / "new" / "out")
    assert set(csv["job"]) == {"", tables.LEGACY_LABEL} and tables.LEGACY_LABEL in md


def test_ablation_rows_pool_the_swept_parameter_and_split_other_keys(db, tmp_path):
    """`-m oca.T=1,2,3`: one ablation table with a row per T, as before; with
    `trainer.max_epochs=1,3` swept beside it, one such table per max_epochs."""
    s = Store(db, "ablation_two_keys")
    for epochs in (1, 3):
        for t_value in (1, 2, 3):
            rid = s.eval_run("oca", 0.1 * t_value + 0.1 * epochs, **{"oca.T": t_value})
            swept = {"oca.T": str(t_value), "trainer.max_epochs": str(epochs)}
            s.job(swept, {"matr+oca": rid})
    csv, md, _ = build(s, "ablation_T", tmp_path / "out")
    assert set(csv["job"]) == {"max_epochs=1", "max_epochs=3"}
    ok = csv[csv["status"] == "ok"].set_index(["job", "T"])["RR"]
    assert ok.loc[("max_epochs=1", 2)] == pytest.approx(0.3)
    assert ok.loc[("max_epochs=3", 3)] == pytest.approx(0.6)
    assert len(csv) == 10 and "| max_epochs=1 |" in md  # T = 1..5 per job
    seen = []

    class FakeViz:  # what the plots are asked to draw
        @staticmethod
        def plot_ablation(df, param, metrics, paper, path, title):
            seen.append((path.name, title, len(df)))
            return path

    df = tables.build_job_table(
        "ablation_T", tables.table_jobs("ablation_T", tables.cell_runs(s.t, s.parent)), n_boot=10
    )
    spec = load_paper_table("ablation_T")
    tables._plots("ablation_T", spec, df, [], tmp_path, FakeViz)
    assert [(n, len_) for n, _, len_ in seen] == [
        ("ablation_T_max_epochs-1.png", 5),
        ("ablation_T_max_epochs-3.png", 5),
    ]
    assert "(max_epochs=1)" in seen[0][1]
    runs = tables.cell_runs(s.t, s.parent)
    assert tables_cli.swept_tables(runs)[:1] == ["ablation_T"]

    one = Store(db, "ablation_one_key")
    for t_value in (1, 2, 3):
        rid = one.eval_run("oca", 0.1 * t_value, **{"oca.T": t_value})
        one.job({"oca.T": str(t_value)}, {"matr+oca": rid}, overrides=[f"+oca.T={t_value}"])
    csv, md, _ = build(one, "ablation_T", tmp_path / "one" / "out")
    assert set(csv["job"]) == {""} and "| job |" not in md
    assert (csv["status"] == "ok").sum() == 3
    assert csv[csv["T"] == 3]["RR"].iloc[0] == pytest.approx(0.3)


def test_csv_and_markdown_of_one_job_keep_their_shape(db, tmp_path):
    """One job: the table's markdown has no job column; its CSV names the job ("")."""
    s = Store(db, "one_job")
    s.job({}, {f"matr+{v}": s.eval_run(v, 0.5) for v in ("base", "ref", "oca")})
    runs = tables.cell_runs(s.t, s.parent)
    df = tables.build_job_table("standard", tables.table_jobs("standard", runs), n_boot=N_BOOT)
    assert list(csv_frame("standard", df).columns[:4]) == ["job", "baseline", "variant", "target"]
    assert "| job |" not in to_markdown("standard", df) and len(df) == 15  # the paper's rows


@pytest.mark.slow
def test_smoke_sweep_over_test_pairs_gives_one_row_group_per_job(tmp_path):
    """End to end: `-m scale.eval.max_test_pairs=1,2` (basic launcher): both jobs in the
    sweep's table, each with its own pair count; the jobs' records name their swept value."""
    from e2e_utils import cli, runs_of

    args = ["+experiment=standard", "experiment.baselines=[matr]"]
    r = cli([*args, "-m", "scale.eval.max_test_pairs=1,2"], tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    client, (parent,) = runs_of(tmp_path, "standard", "table")
    pid = parent.info.run_id
    got = [
        json.loads(Path(client.download_artifacts(pid, a.path, str(tmp_path / "dl"))).read_text())
        for a in client.list_artifacts(pid, "cells")
    ]
    assert sorted(g["job"]["label"] for g in got) == [
        "eval.max_test_pairs=1",
        "eval.max_test_pairs=2",
    ]
    assert all(g["job"]["swept"] for g in got) and all(len(g["cells"]) == 3 for g in got)
    dest = tmp_path / "tables"
    path = client.download_artifacts(pid, "tables/standard_pairs.csv", str(dest))
    pairs = pd.read_csv(path)
    sizes = pairs.groupby("job").size().to_dict()
    assert sizes == {"eval.max_test_pairs=1": 3, "eval.max_test_pairs=2": 6}
    md = Path(client.download_artifacts(pid, "tables/standard.md", str(dest))).read_text()
    assert "| eval.max_test_pairs=1 |" in md and "| eval.max_test_pairs=2 |" in md
    assert parent.info.status == "FINISHED" and "eval.max_test_pairs=2" in r.stdout
