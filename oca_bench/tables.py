"""Regenerate the paper's tables from MLflow, our numbers beside the published ones.

``regenerate(tracker, parent_run_id, table_names)`` collects the evaluation runs of a parent run
(its ``kind=eval`` children plus the reused runs listed in its ``cells/*.json`` artifacts), pivots
them into each table (rows = baseline x variant, or the swept parameter of an ablation), adds the
paper's numbers (``experiments/<table>.yaml``), the deltas ours - paper and the OCA-vs-Ref gain,
marks failed or missing cells, and logs ``tables/<name>.md|.csv|.tex``, a ``log_table`` JSON and,
for ablations, ``plots/<name>.png`` on the parent run.

``python -m oca_bench.tables --experiment zero_shot [--run-id ID] [--outputs DIR]`` rebuilds a
table from MLflow alone (the latest parent run of that experiment by default).
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import tempfile
from pathlib import Path

import pandas as pd

from oca_bench import paper as paper_mod
from oca_bench.tracking import PARENT_TAG, TAG, Tracker

log = logging.getLogger(__name__)

PROXY_NOTE = "LDF-I2P (proxy): no public description exists; a documented keypoint-head proxy."


def cell_runs(tracker: Tracker, parent_run_id: str) -> pd.DataFrame:
    """One row per evaluation run of the parent: tags, params (strings cast), test metrics."""
    ids: set[str] = set()
    for art in tracker.list_artifacts(parent_run_id, "cells"):
        d = tracker.load_dict(parent_run_id, art) or {}
        ids |= {v["run_id"] for v in d.values() if v.get("run_id")}
    for r in tracker.search({PARENT_TAG: parent_run_id, TAG + "kind": "eval"}):
        ids.add(r.info.run_id)
    rows = []
    for rid in ids:
        r = tracker.client.get_run(rid)
        t, p = r.data.tags, r.data.params
        row = {
            "run_id": rid,
            "status": r.info.status,
            "start_time": r.info.start_time,
            "baseline": t.get(TAG + "baseline"),
            "label": t.get(TAG + "baseline_label", t.get(TAG + "baseline")),
            "variant": t.get(TAG + "variant"),
            "target": t.get(TAG + "target"),
            "reason": t.get(TAG + "failure_reason", ""),
        }
        for k, v in p.items():
            row[f"param:{k}"] = _num(v)
        for k, v in r.data.metrics.items():
            if k.startswith("test/"):
                row[k[len("test/") :]] = v
        rows.append(row)
    df = pd.DataFrame(rows)
    if df.empty:
        return df
    # A cell retried after a failure keeps its newest FINISHED run.
    df["_ok"] = df["status"] == "FINISHED"
    keys = ["baseline", "variant", "target"] + sorted(c for c in df if c.startswith("param:oca."))
    df = df.sort_values(["_ok", "start_time"], ascending=False)
    df = df.drop_duplicates(subset=keys, keep="first").drop(columns="_ok")
    return df.reset_index(drop=True)


def _num(v: str):
    try:
        f = float(v)
    except (TypeError, ValueError):
        return v
    return int(f) if f.is_integer() and "." not in str(v) else f


def build_table(name: str, runs: pd.DataFrame) -> pd.DataFrame:
    """One paper table: ours, paper, delta per metric; status; OCA-vs-Ref gains."""
    spec = paper_mod.load_paper_table(name)
    paper = paper_mod.paper_values(name, as_fraction=True)
    metrics = [m["name"] for m in spec["metrics"]]
    param = spec.get("param")
    target = spec.get("target")
    sel = runs
    if not sel.empty and target and "target" in sel:
        sel = sel[sel["target"] == target]
    out = []
    if param:
        key = f"param:{param['config_key']}"
        b, v = spec["rows"]["baselines"][0], spec["rows"]["variants"][0]
        if sel.empty or key not in sel:
            sel = pd.DataFrame(columns=["baseline", "variant", key])
        cells = sel[(sel["baseline"] == b) & (sel["variant"] == v)]
        values = list(param["values"])
        values += [x for x in cells[key].dropna().unique() if float(x) not in map(float, values)]
        for val in sorted(values, key=float):
            mine = cells[cells[key].astype(float) == float(val)]
            pv = paper[paper["param"].astype(float) == float(val)]
            out.append(_row({param["name"]: val}, mine, pv, metrics))
    else:
        for b in spec["rows"]["baselines"]:
            for v in spec["rows"]["variants"]:
                mine = sel[(sel["baseline"] == b) & (sel["variant"] == v)] if not sel.empty else sel
                pv = paper[(paper["baseline"] == b) & (paper["variant"] == v)]
                label = paper_mod.method_label(b, v)
                if b == "ldf_i2p":
                    label = label.replace("LDF-I2P", "LDF-I2P (proxy)")
                out.append(_row({"method": label, "baseline": b, "variant": v}, mine, pv, metrics))
    df = pd.DataFrame(out)
    if not param and "variant" in df:
        for m in metrics:
            for src in ("ours", "paper"):
                col = f"{m} {src}"
                gains = {}
                for _, g in df.groupby("baseline"):
                    ref = g.loc[g["variant"] == "ref", col]
                    for i, r in g.iterrows():
                        if r["variant"] in ("oca", "zero_oca") and len(ref):
                            gains[i] = r[col] - ref.iloc[0]
                df[f"{m} gain vs Ref ({src})"] = pd.Series(gains, dtype=float)
    return df


def _row(head: dict, mine: pd.DataFrame, paper: pd.DataFrame, metrics: list[str]) -> dict:
    row = dict(head)
    if mine is None or len(mine) == 0:
        row["status"] = "missing"
    else:
        r = mine.iloc[0]
        row["status"] = (
            "ok" if r["status"] == "FINISHED" else f"failed: {str(r.get('reason', ''))[:80]}"
        )
        row["run_id"] = r["run_id"]
    for m in metrics:
        ours = math.nan
        if row["status"] == "ok" and m in mine:
            ours = float(mine.iloc[0][m])
        pv = paper[paper["metric"] == m]["value"]
        ref = float(pv.iloc[0]) if len(pv) else math.nan
        row[f"{m} ours"], row[f"{m} paper"], row[f"{m} delta"] = ours, ref, ours - ref
    return row


# ---------------------------------------------------------------------------- rendering


def _fmt(v) -> str:
    if isinstance(v, float):
        return "—" if math.isnan(v) else f"{v:.3f}"
    return str(v)


def to_markdown(name: str, df: pd.DataFrame) -> str:
    spec = paper_mod.load_paper_table(name)
    cols = [c for c in df.columns if c not in ("run_id", "baseline", "variant")]
    lines = [
        f"### {spec['paper_label']} ({name}): {spec['caption']}",
        "",
        "| " + " | ".join(cols) + " |",
        "|" + "|".join("---" for _ in cols) + "|",
    ]
    for _, r in df.iterrows():
        lines.append("| " + " | ".join(_fmt(r[c]) for c in cols) + " |")
    lines.append("")
    lines.append(f"Regenerate: `{spec['command']}`. Ours - paper = delta; '—' = no value.")
    if "baseline" in df and (df["baseline"] == "ldf_i2p").any():
        lines.append(f"Note: {PROXY_NOTE}")
    return "\n".join(lines) + "\n"


def to_latex(name: str, df: pd.DataFrame) -> str:
    spec = paper_mod.load_paper_table(name)
    cols = [c for c in df.columns if c not in ("run_id", "baseline", "variant")]

    def esc(s: str) -> str:
        for a, b in (
            ("\\", r"\textbackslash{}"),
            ("&", r"\&"),
            ("%", r"\%"),
            ("_", r"\_"),
            ("#", r"\#"),
        ):
            s = s.replace(a, b)
        return s

    body = [" & ".join(esc(c) for c in cols) + r" \\", r"\midrule"]
    for _, r in df.iterrows():
        body.append(" & ".join(esc(_fmt(r[c])) for c in cols) + r" \\")
    return "\n".join(
        [
            r"\begin{table}[t]",
            r"\centering",
            rf"\caption{{{esc(spec['caption'])} (regenerated by oca\_bench)}}",
            r"\begin{tabular}{" + "l" * len(cols) + "}",
            r"\toprule",
            *body,
            r"\bottomrule",
            r"\end{tabular}",
            r"\end{table}",
            "",
        ]
    )


def regenerate(tracker: Tracker, parent_run_id: str, table_names: list[str]) -> str:
    """Build every table, log it on the parent run, return the markdown of all of them."""
    from oca_bench import viz

    runs = cell_runs(tracker, parent_run_id)
    texts = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in table_names:
            df = build_table(name, runs)
            md = to_markdown(name, df)
            texts.append(md)
            tracker.log_text(parent_run_id, md, f"tables/{name}.md")
            tracker.log_text(parent_run_id, df.to_csv(index=False), f"tables/{name}.csv")
            tracker.log_text(parent_run_id, to_latex(name, df), f"tables/{name}.tex")
            tracker.client.log_table(
                parent_run_id,
                data=df.astype(object).where(df.notna(), None),
                artifact_file=f"tables/{name}.json",
            )
            spec = paper_mod.load_paper_table(name)
            if spec.get("param"):
                pname = spec["param"]["name"]
                metrics = [m["name"] for m in spec["metrics"]]
                ours = df[[pname, "status"] + [f"{m} ours" for m in metrics]].rename(
                    columns={f"{m} ours": m for m in metrics}
                )
                ours["status"] = ours["status"].where(
                    ours["status"] == "ok", ours["status"].str.split(":").str[0]
                )
                pap = df[[pname] + [f"{m} paper" for m in metrics]].rename(
                    columns={f"{m} paper": m for m in metrics}
                )
                p = viz.plot_ablation(
                    ours,
                    pname,
                    metrics,
                    paper=pap,
                    path=Path(tmp) / f"{name}.png",
                    title=f"{spec['paper_label']}: {pname}",
                )
                tracker.log_file(parent_run_id, p, "plots")
        tracker.client.set_tag(parent_run_id, TAG + "tables", ",".join(table_names))
    if runs.empty:
        log.warning("parent run %s has no evaluation runs", parent_run_id)
    return "\n".join(texts)


def latest_parent(tracker: Tracker) -> str:
    runs = tracker.search({TAG + "kind": "table"})
    if not runs:
        raise SystemExit(f"no runs of experiment {tracker.experiment_name!r} in {tracker.uri}")
    return runs[0].info.run_id


def main(argv: list[str] | None = None) -> int:
    from oca_bench import REPO_ROOT

    ap = argparse.ArgumentParser(
        prog="python -m oca_bench.tables", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--experiment", required=True, help="MLflow experiment (paper experiment) name")
    ap.add_argument("--run-id", help="parent run (default: the latest of the experiment)")
    ap.add_argument(
        "--outputs", default=str(REPO_ROOT / "outputs"), help="paths.outputs of the runs"
    )
    ap.add_argument("--uri", help="tracking URI (default sqlite:///<outputs>/mlflow.db)")
    ap.add_argument("--tables", help="comma-separated table names (default: the parent's)")
    args = ap.parse_args(argv)
    outputs = Path(args.outputs).resolve()
    uri = args.uri or f"sqlite:///{outputs}/mlflow.db"
    if uri.startswith("sqlite:///") and not Path(uri[len("sqlite:///") :]).is_file():
        print(f"no MLflow store at {uri}", file=sys.stderr)
        return 2
    tracker = Tracker(uri, outputs / "mlartifacts", args.experiment)
    parent = args.run_id or latest_parent(tracker)
    names = args.tables.split(",") if args.tables else None
    if names is None:
        tag = tracker.client.get_run(parent).data.tags.get(TAG + "tables")
        names = tag.split(",") if tag else paper_mod.paper_tables_for(args.experiment)
    print(regenerate(tracker, parent, names))
    return 0


if __name__ == "__main__":
    sys.exit(main())
