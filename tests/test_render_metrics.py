"""The printed tables' opt-in extras: a second table "Other metrics" (FMR, RRE, RTE, ...: RRE /
RTE over registered pairs only, lower is better) and p columns beside the gains, from
``render.to_markdown``, ``python -m oca_bench.tables --metrics/--p-values`` and the experiment's
``tracking.table_metrics`` / ``tracking.table_p_values``; off, the printed table is as before."""

import math
import typing

import numpy as np
import pandas as pd
import pytest

from oca_bench.config.schema import TrackingModel
from oca_bench.report import cli as tables_cli
from oca_bench.report import render
from oca_bench.report.tables import build_table
from oca_bench.run.run_info import publish_tables, table_options
from oca_bench.tracking.tracker import PARENT_TAG, TAG, Tracker
from oca_bench.util.errors import UsageError
from tests.e2e_utils import cli as run_cli
from tests.e2e_utils import compose_cfg

SCENES = ["a"] * 20 + ["b"] * 20
REF_RR = [0] * 20 + [1] * 10 + [0] * 10  # scene a registers none
OCA_RR = [1] * 12 + [0] * 8 + [1] * 10 + [0] * 10
RRE = np.linspace(1.0, 5.0, 40)


def _records(rr, ir, scale=1.0) -> pd.DataFrame:
    reg = np.asarray(rr, float)
    return pd.DataFrame(
        {
            "pair_id": [f"p{i}" for i in range(len(rr))],
            "scene": SCENES,
            "RR": reg,
            "registered": reg.astype(bool),
            "IR": ir,
            "FMR": (np.asarray(ir) >= 0.1).astype(float),
            "PIR": ir,
            # NaN unless registered, as metrics.pair_metrics writes them
            "RRE": np.where(reg > 0, RRE * scale, np.nan),
            "RTE": np.where(reg > 0, RRE * scale / 10, np.nan),
        }
    )


def _run(variant: str) -> dict:
    return {
        "run_id": variant,
        "status": "FINISHED",
        "start_time": 0,
        "baseline": "matr",
        "variant": variant,
        "target": "scannet",
        "reason": "",
    }


@pytest.fixture(scope="module")
def table():
    ir = np.linspace(0.0, 0.4, 40)
    recs = {"ref": _records(REF_RR, ir), "oca": _records(OCA_RR, ir + 0.05, scale=2.0)}
    runs = pd.DataFrame([_run("ref"), _run("oca")])
    return build_table("zero_shot", runs, recs, extra_metrics=["RRE", "RTE", "PIR"])


def _rows(md: str, after: str) -> dict[str, dict[str, str]]:
    """The rows (by first column) of the first markdown table after the line ``after``."""
    lines = md.splitlines()
    start = next(i for i, x in enumerate(lines) if x.startswith(after))
    table = []
    for x in lines[start + 1 :]:
        if x.startswith("|"):
            table.append([c.strip() for c in x.strip("|").split("|")])
        elif table:
            break
    head, body = table[0], table[2:]
    return {r[0]: dict(zip(head, r)) for r in body}


def test_rre_rte_are_scene_means_over_registered_pairs(table):
    df = table.set_index("method")
    # Ref registers pairs 20..29 (scene b) only: scene a has no RRE and is left out
    want = float(np.mean(RRE[20:30]))
    assert df.loc["Matr+Ref", "RRE"] == pytest.approx(want)
    assert df.loc["Matr+Ref", "RTE"] == pytest.approx(want / 10)
    oca = (np.mean(2 * RRE[:12]) + np.mean(2 * RRE[20:30])) / 2  # a scene-macro mean
    assert df.loc["Matr+OCA", "RRE"] == pytest.approx(oca)
    assert df.loc["Matr+Ref", "RRE_lo"] < want < df.loc["Matr+Ref", "RRE_hi"]
    assert "RRE_gain" not in df  # no paired gain: each cell has its own registered pairs
    assert math.isnan(df.loc["Matr+Zero-OCA", "RRE"])  # a missing cell
    assert "RRE" not in render.csv_frame("zero_shot", table)  # the CSV contract is unchanged


def test_other_metrics_table_under_the_main_one(table):
    md = render.to_markdown("zero_shot", table, metrics=["IR", "FMR", "RRE", "RTE"])
    main = _rows(md, "### Table 5")
    other = _rows(md, "Other metrics")
    assert md.index("### Table 5") < md.index("Other metrics") < md.index("Cells rest on")
    assert "over the registered pairs only" in md and "\u2193 lower" in md
    # IR is printed by the main table already: only FMR, RRE, RTE here, with unit and direction
    assert list(other["Matr+Ref"]) == [
        "method",
        "FMR (fraction) \u2191",
        "FMR gain vs Ref",
        "RRE (deg) \u2193",
        "RTE (m) \u2193",
    ]
    df = table.set_index("method")
    for m in ("FMR", "RRE", "RTE"):
        r = df.loc["Matr+OCA"]
        col = next(c for c in other["Matr+OCA"] if c.startswith(f"{m} ("))
        assert other["Matr+OCA"][col] == render.stats.format_cell(r[m], r[f"{m}_lo"], r[f"{m}_hi"])
    g = df.loc["Matr+OCA"]
    assert other["Matr+OCA"]["FMR gain vs Ref"] == render.stats.format_gain(
        g["FMR_gain"], g["FMR_gain_lo"], g["FMR_gain_hi"], g["FMR_gain_p"]
    )
    assert other["Matr+Zero-OCA"]["RRE (deg) \u2193"] == "\u2014"
    assert set(other) == set(main)  # the same rows
    assert "RRE" not in "".join(main["Matr+OCA"])  # the main table is the paper's columns


def test_default_table_is_unchanged(table):
    md = render.to_markdown("zero_shot", table)
    assert md == render.to_markdown("zero_shot", table, metrics=[], p_values=False)
    assert "Other metrics" not in md and " p |" not in md and "p (Holm)" not in md
    # metrics the table prints already make no second table
    assert render.to_markdown("zero_shot", table, metrics=["IR", "RR"]) == md
    head = md.splitlines()[2]
    assert head == "| " + " | ".join(render.display_frame("zero_shot", table).columns) + " |"


def test_p_values_beside_the_gains(table):
    md = render.to_markdown("zero_shot", table, metrics=["FMR"], p_values=True)
    main, other = _rows(md, "### Table 5"), _rows(md, "Other metrics")
    cols = list(main["Matr+OCA"])
    assert cols.index("RR p") == cols.index("RR gain (paper)") + 1
    r = table.set_index("method").loc["Matr+OCA"]
    assert main["Matr+OCA"]["RR p"] == "<0.001"  # 12 more pairs registered in scene a
    assert main["Matr+OCA"]["RR p (Holm)"] == render._p(r["RR_gain_p_holm"])
    assert main["Matr+OCA"]["IR p (Holm)"] == f"{r['IR_gain_p_holm']:.3f}"
    assert main["Matr+Ref"]["RR p"] == ""  # no gain on the reference row
    assert other["Matr+OCA"]["FMR p"] == render._p(r["FMR_gain_p"])
    assert "FMR p (Holm)" not in other["Matr+OCA"]  # FMR claims nothing in Table 5
    assert "M p: the gain's two-sided p, unadjusted" in md


def test_p_values_beside_an_ablations_trends():
    recs, rows = {}, []
    for T, rr in ((1, REF_RR), (4, OCA_RR), (5, OCA_RR)):
        recs[f"T{T}"] = _records(rr, np.linspace(0.0, 0.4, 40))
        rows.append({**_run("oca"), "run_id": f"T{T}", "target": "seven_scenes", "param:oca.T": T})
    df = build_table("ablation_T", pd.DataFrame(rows), recs)
    md = render.to_markdown("ablation_T", df, p_values=True)
    got = _rows(md, "### Table 7")
    cols = list(got["4"])
    assert cols.index("RR p") == cols.index("RR change (paper)") + 1
    assert got["4"]["RR p"] == render._p(df.set_index("T").loc[4, "RR_gain_p"])


def test_unknown_metric_is_a_one_line_usage_error(table):
    with pytest.raises(UsageError, match=r"^metrics: unknown metric\(s\) 'XYZ' \(known: IR, RR"):
        render.to_markdown("zero_shot", table, metrics=["FMR", "XYZ"])
    assert render.check_metrics("FMR, RRE,FMR", "--metrics") == ["FMR", "RRE"]


def test_schema_choices_are_the_render_metrics():
    ann = TrackingModel.model_fields["table_metrics"].annotation
    (item,) = typing.get_args(ann)
    assert list(typing.get_args(item)) == list(render.TABLE_METRICS)


# ----------------------------------------------------------------------- a store of eval runs


def _store(out) -> tuple[Tracker, str]:
    t = Tracker(f"sqlite:///{out}/mlflow.db", out / "mlartifacts", "zero_shot")
    run = t.client.create_run(
        t.experiment_id, tags={TAG + "kind": "table", TAG + "experiment": "zero_shot"}
    )
    parent = run.info.run_id
    ir = np.linspace(0.0, 0.4, 40)
    for v, rr, scale in (("ref", REF_RR, 1.0), ("oca", OCA_RR, 2.0)):
        tags = {TAG + "kind": "eval", TAG + "baseline": "matr", TAG + "variant": v}
        tags |= {TAG + "target": "scannet", PARENT_TAG: parent}
        rid = t.create_run(f"matr+{v}@scannet", tags, parent_id=parent)
        t.log_params(rid, {"seed": 0})
        t.log_metrics(rid, {"test/RR": 0.3, "test/IR": 0.2, "test/FMR": 1.0})
        recs = _records(rr, ir, scale).astype(object)
        t.log_dict(rid, recs.where(recs.notna(), None).to_dict("records"), "records/pairs.json")
        t.end_run(rid)
    return t, parent


def test_tables_cli_metrics_and_p_values(tmp_path, capsys):
    out = tmp_path / "out"
    t, parent = _store(out)
    t.end_run(parent)
    base = ["--experiment", "zero_shot", "--outputs", str(out)]
    capsys.readouterr()
    assert tables_cli.main(base) == 0
    plain = capsys.readouterr().out
    assert "Other metrics" not in plain and "p (Holm)" not in plain
    assert tables_cli.main([*base, "--metrics", "IR,RR,FMR,RRE,RTE", "--p-values"]) == 0
    got = capsys.readouterr().out
    other = _rows(got, "Other metrics")
    assert list(other["Matr+Ref"])[1:] == [
        "FMR (fraction) \u2191",
        "FMR gain vs Ref",
        "FMR p",
        "RRE (deg) \u2193",
        "RTE (m) \u2193",
    ]
    assert other["Matr+Ref"]["RRE (deg) \u2193"].startswith(f"{np.mean(RRE[20:30]):.3f} ± ")
    assert _rows(got, "### Table 5")["Matr+OCA"]["RR p"] == "<0.001"
    assert _rows(got, "### Table 5").keys() == _rows(plain, "### Table 5").keys()
    capsys.readouterr()
    assert tables_cli.main([*base, "--metrics", "FMR,rre"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        "error: --metrics: unknown metric(s) 'rre' (known: IR, RR, FMR, PIR, RRE, RTE, time_s)"
    )


def test_the_experiment_prints_what_tracking_asks(tmp_path, capsys):
    """``publish_tables`` (how every parent run ends) with ``table_options`` of the composed
    config: ``tracking.table_metrics`` / ``tracking.table_p_values``; the defaults print the
    table alone."""
    cfg = compose_cfg(["+experiment=zero_shot"])
    assert table_options(cfg) == {"metrics": [], "p_values": False, "plots": True}
    cfg = compose_cfg(
        [
            "+experiment=zero_shot",
            "tracking.table_metrics=[RRE,RTE]",
            "tracking.table_p_values=true",
            "tracking.table_plots=false",
        ]
    )
    opts = table_options(cfg)
    assert opts == {"metrics": ["RRE", "RTE"], "p_values": True, "plots": False}
    t, parent = _store(tmp_path / "out")
    capsys.readouterr()
    text = publish_tables(t, parent, ["zero_shot"], **opts)
    printed = capsys.readouterr().out
    assert "Other metrics" in text and "RR p (Holm)" in text  # the markdown (logged)
    # the console: the narrow form with the extra metrics' short table (p values: in the .md)
    assert "Other metrics:" in printed and text not in printed
    assert max(len(x) for x in printed.split("\nparent run")[0].splitlines()) <= 100
    assert "RRE (deg) \u2193" in _rows(text, "Other metrics")["Matr+OCA"]
    desc = t.client.get_run(parent).data.tags["mlflow.note.content"]
    assert "Other metrics" in desc  # the parent's description is the printed text
    # tracking.table_plots=false: the tables are logged, their plots are not
    assert t.client.list_artifacts(parent, "plots") == []
    assert "tables/zero_shot.md" in {a.path for a in t.client.list_artifacts(parent, "tables")}


@pytest.mark.slow
def test_smoke_experiment_prints_other_metrics(tmp_path):
    """``python -m oca_bench`` end to end (scale=smoke, one baseline, ~1 min)."""
    r = run_cli(
        [
            "+experiment=standard",
            "experiment.baselines=[matr]",
            "experiment.variants=[ref,oca]",
            "tracking.table_metrics=[FMR,RRE,RTE]",
            "tracking.table_p_values=true",
        ],
        tmp_path / "out",
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Other metrics:" in r.stdout and "RRE deg" in r.stdout  # the console's short form
    from e2e_utils import runs_of

    _, [parent] = runs_of(tmp_path / "out", "standard", kind="table")
    md = parent.data.tags["mlflow.note.content"]  # the markdown, as tables/standard.md
    other = _rows(md, "Other metrics")
    assert {"Matr+Ref", "Matr+OCA"} <= set(other)
    assert (
        "RRE (deg) \u2193" in other["Matr+OCA"] and "RR p" in _rows(md, "### Table 1")["Matr+OCA"]
    )
