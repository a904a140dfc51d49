"""Regenerate the paper's tables from MLflow: the per-pair records of the evaluation runs, with
intervals, paired gains, verdicts, beside the published numbers.

``regenerate(tracker, parent_run_id, table_names)`` collects the evaluation runs of a parent run
by job (:func:`cell_runs`: each job of a sweep logs ``cells/<hash>.json`` = ``{"job": {"label",
"swept", "overrides"}, "cells": {name: {run_id, status}}}`` on the parent, listing its runs,
reused ones too; older records and unlisted ``kind=eval`` children form a legacy group) and
their ``records/pairs.json``, the one source of every number: cells are scene-macro means of
the records with bootstrap intervals, gains of X+OCA / X+Zero-OCA over X+Ref are paired
(:mod:`oca_bench.report.stats`) within one job, never across jobs; rows = baseline x variant (the
paper's cells, then measured cells it did not print) or the swept parameter of an ablation,
per job (:func:`build_job_table`: a sweep's table has a ``job`` column). It logs
``tables/<name>.md|.csv|.tex`` (:mod:`oca_bench.report.render`), the table as ``log_table``
JSON (``tables/<name>.json``, one row per cell: a rebuild replaces it), the records as
``tables/<name>_pairs.csv`` (with each record's ``job``), plots (``plots/``,
:mod:`oca_bench.report.plots`: a summary of every cell beside the paper's number and a forest
plot of the gains, or an ablation's curves with interval bands) and ``claims.md`` /
``claims.json`` (:mod:`oca_bench.report.claims`) on the parent run. :func:`build_tables` builds
the same files into a folder without writing to the store; :func:`log_tables` logs such a
folder.

``python -m oca_bench.tables`` rebuilds tables from the store alone, read-only unless asked
(:mod:`oca_bench.report.cli`).
"""

from __future__ import annotations

import json
import logging
import math
import re
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from oca_bench.report import claims as claims_mod
from oca_bench.report import derived, stats
from oca_bench.report import paper as paper_mod
from oca_bench.report import verdicts as verdicts_mod
from oca_bench.tracking.names import parse_overrides, swept_label
from oca_bench.tracking.store import check_of
from oca_bench.tracking.tracker import PARENT_TAG, TAG, Tracker

log = logging.getLogger(__name__)

LOGGED_ARTIFACTS_TAG = "mlflow.loggedArtifacts"  # MLflow's list of table artifacts (log_table)
PROGRESS_ENV = "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"


LEGACY_LABEL = "(no job record)"  # runs of a parent no job's cells/*.json records (older stores)


def read_cells(data) -> tuple[dict | None, dict]:
    """A parent's ``cells/<hash>.json`` as ``(job, cells)``: the format of one job, ``{"job":
    {"label", "swept": {key: value}, "overrides": [...]}, "cells": {name: {run_id, status}}}``,
    or the older one, a dict of cells alone (job None)."""
    data = data if isinstance(data, dict) else {}
    if isinstance(data.get("job"), dict) and isinstance(data.get("cells"), dict):
        return data["job"], data["cells"]
    return None, data


def job_key(job: dict) -> str:
    """What makes one job of a parent: its swept values and its overrides (in any order), as
    canonical JSON; the files of one job (a resumed invocation's) share it."""
    swept = {str(k): str(v) for k, v in (job.get("swept") or {}).items()}
    overrides = sorted(str(o) for o in job.get("overrides") or [])
    return json.dumps({"swept": swept, "overrides": overrides}, sort_keys=True)


def parent_jobs(tracker: Tracker, parent_run_id: str) -> tuple[list[dict], set[str]]:
    """The jobs of a parent run from its ``cells/*.json`` (:func:`read_cells`): ``[{"key",
    "label", "run_ids"}]`` (one per :func:`job_key`, files of one job merged, ordered by label,
    numbers by value), and the run ids listed in files of the older format (no job)."""
    jobs: dict[str, dict] = {}
    legacy: set[str] = set()
    for art in tracker.list_artifacts(parent_run_id, "cells"):
        job, cells = read_cells(tracker.load_dict(parent_run_id, art))
        ids = [v["run_id"] for v in cells.values() if isinstance(v, dict) and v.get("run_id")]
        if job is None:
            legacy.update(ids)
            continue
        key = job_key(job)
        label = str(job.get("label") or "")
        entry = jobs.setdefault(key, {"key": key, "label": label, "run_ids": []})
        entry["run_ids"] += [i for i in ids if i not in entry["run_ids"]]
    ordered = sorted(jobs.values(), key=lambda j: (_natural(j["label"]), j["key"]))
    return ordered, legacy


def _natural(label: str) -> tuple:
    """A sort key that orders ``max_epochs=3`` before ``max_epochs=10``."""
    parts = re.split(r"(-?\d+(?:\.\d+)?(?:e-?\d+)?)", label)
    return tuple((0, float(p), "") if i % 2 else (1, 0.0, p) for i, p in enumerate(parts) if p)


def cell_runs(tracker: Tracker, parent_run_id: str) -> pd.DataFrame:
    """One row per evaluation run of each job of the parent: tags, params (strings cast), test
    metrics, and the job (``job``: its label, ``max_epochs=1``, "" when nothing is swept;
    ``job_key``: :func:`job_key`, "" for the legacy group).

    A job's runs are those its ``cells/*.json`` lists (:func:`parent_jobs`), whoever computed
    them: a run reused by several jobs is a row of each, never placed by its tags. The parent's
    ``kind=eval`` children that no job lists, and the runs of cells files of the older format,
    form one legacy group (label "" when it is the only group, else :data:`LEGACY_LABEL`),
    leaving out a child whose evaluation key a job's listed run has (a superseded attempt,
    e.g. one killed and redone on resume). Within a job, a cell retried after a failure keeps
    its newest FINISHED run."""
    jobs, legacy = parent_jobs(tracker, parent_run_id)
    fetched: dict[str, object] = {}

    def get(rid: str):
        if rid not in fetched:
            fetched[rid] = tracker.client.get_run(rid)
        return fetched[rid]

    listed = {rid for j in jobs for rid in j["run_ids"]}
    done_keys = {get(rid).data.tags.get(TAG + "eval_key") for rid in listed} - {None}
    for r in tracker.search({PARENT_TAG: parent_run_id, TAG + "kind": "eval"}):
        fetched.setdefault(r.info.run_id, r)
        key = r.data.tags.get(TAG + "eval_key")
        if r.info.run_id not in listed and (key is None or key not in done_keys):
            legacy.add(r.info.run_id)
    groups = [(j["label"], j["key"], j["run_ids"]) for j in jobs]
    if legacy:
        groups.append(("" if not jobs else LEGACY_LABEL, "", sorted(legacy)))
    rows = [
        {"job": label, "job_key": key, **_run_row(get(rid))}
        for label, key, ids in groups
        for rid in ids
    ]
    df = pd.DataFrame(rows)
    if df.empty:
        return df
    # A cell retried after a failure keeps its newest FINISHED run, within its job.
    order = {key: i for i, (_, key, _) in enumerate(groups)}
    df["_job"], df["_ok"] = df["job_key"].map(order), df["status"] == "FINISHED"
    keys = ["job_key", "baseline", "variant", "target"]
    keys += sorted(c for c in df if c.startswith("param:oca."))
    keys += [c for c in ("param:seed",) if c in df]  # one run per training seed
    df = df.sort_values(["_job", "_ok", "start_time"], ascending=[True, False, False])
    df = df.drop_duplicates(subset=keys, keep="first").drop(columns=["_ok", "_job"])
    return df.reset_index(drop=True)


def _run_row(r) -> dict:
    """An evaluation run as a row: its id, status, start time, the cell's tags, its params
    (``param:<name>``, numbers cast) and test metrics (``test/`` dropped)."""
    t, p = r.data.tags, r.data.params
    row = {
        "run_id": r.info.run_id,
        "status": r.info.status,
        "start_time": r.info.start_time,
        "baseline": t.get(TAG + "baseline"),
        "label": t.get(TAG + "baseline_label", t.get(TAG + "baseline")),
        "variant": t.get(TAG + "variant"),
        "target": t.get(TAG + "target"),
        "protocol": t.get(TAG + "protocol"),
        "source": t.get(TAG + "source"),
        "reason": t.get(TAG + "failure_reason", ""),
    }
    for k, v in p.items():
        row[f"param:{k}"] = _num(v)
    for k, v in r.data.metrics.items():
        if k.startswith("test/"):
            row[k[len("test/") :]] = v
    return row


def job_groups(runs: pd.DataFrame, pooled: str | None = None) -> list[tuple[str, pd.DataFrame]]:
    """The runs of :func:`cell_runs` by job, ``[(label, runs)]`` in job order (one group
    ``("", runs)`` for runs without job columns). ``pooled``: a config key (an ablation
    table's parameter, ``oca.T``) whose values are the table's rows, not jobs: jobs that
    differ only in it form one group, labelled by their other swept values, a run listed by
    several of them counted once."""
    if runs.empty or "job_key" not in runs:
        return [("", runs)]
    keys, labels = runs["job_key"], runs["job"]
    if pooled:
        keys, labels = zip(*(_without(k, lab, pooled) for k, lab in zip(runs["job_key"], labels)))
        runs = runs.assign(job=list(labels), job_key=list(keys))
    out, seen = [], set()
    for key in dict.fromkeys(runs["job_key"]):
        sub = runs[runs["job_key"] == key].drop_duplicates("run_id").reset_index(drop=True)
        label = base = str(sub["job"].iloc[0])
        n = 2
        while label in seen:  # two jobs of one label (other overrides): told apart
            label, n = f"{base} #{n}", n + 1
        seen.add(label)
        out.append((label, sub.assign(job=label)))
    return out


def _without(key: str, label: str, pooled: str) -> tuple[str, str]:
    """A job's key and label with the config key ``pooled`` left out of its swept values and
    overrides; the legacy group's ("" key) unchanged."""
    if not key:
        return key, label

    job = json.loads(key)
    swept = {k: v for k, v in job["swept"].items() if k != pooled}
    lines = job["overrides"]
    overrides = [o for o, (k, _, _) in zip(lines, parse_overrides(lines)) if k != pooled]
    return job_key({"swept": swept, "overrides": overrides}), swept_label(swept.items())


def _num(v: str):
    try:
        f = float(v)
    except (TypeError, ValueError):
        return v
    return int(f) if f.is_integer() and "." not in str(v) else f


SMOKE_NOTE = (
    "scale=smoke: tiny models trained for a few steps on a few pairs; these numbers check the "
    "pipeline only, they measure nothing."
)
STAT_METRICS = ("IR", "RR", "FMR")  # every cell gets intervals for these, printed or not
RECORD_COLUMNS = {"time_s": "time_model_s"}  # a table metric -> its per-pair record column


def load_records(tracker: Tracker, run_ids) -> dict[str, pd.DataFrame]:
    """``records/pairs.json`` of each evaluation run (one row per test pair), by run id; runs
    without records (older stores) are left out."""
    out = {}
    for rid in run_ids:
        recs = tracker.load_dict(rid, "records/pairs.json")
        if recs:
            out[rid] = pd.DataFrame(recs)
    return out


def build_table(
    name: str,
    runs: pd.DataFrame,
    records: dict[str, pd.DataFrame] | None = None,
    n_boot: int = 2000,
    extra_metrics=(),
) -> pd.DataFrame:
    """One paper table, one row per cell.

    For each metric M: ours ``M`` with its 95% interval ``M_lo`` / ``M_hi`` (the seed x
    fragment-cluster model of :mod:`oca_bench.report.stats` over the cell's test pairs, and over
    seeds when it has several, from the per-pair ``records`` of its runs, with its boundary
    rule: exact bounds where the model's variance is 0, e.g. RR 0/N) and ``M_ci_method``, what
    made it ("cluster_t", "crossed_t", "clopper_pearson", "korn_graubard"; None without an
    interval), ``M_seed_min`` / ``_max`` / ``_sd`` with several seeds), the
    paper's ``M_paper`` and ``M_delta`` = ours - paper; for X+OCA / X+Zero-OCA the gain over
    X+Ref of the same baseline on the same pairs and seeds (``M_gain``, ``M_gain_lo``,
    ``M_gain_hi``, ``M_gain_p``, the paper's ``M_gain_paper``) and, where the paper printed that
    gain, ``M_verdict`` and ``verdict``. ``seeds`` and ``pairs`` count what a cell rests on.
    Rows: the paper's cells, then measured cells the paper did not print. A cell without
    records (an older store) takes its runs' logged metrics, without intervals.
    ``extra_metrics`` (names of a per-pair record column, :data:`RECORD_COLUMNS`: RRE, RTE,
    PIR, ...): cells of them too, ``M``, ``M_lo``, ``M_hi`` (NaN-ignoring: RRE / RTE over the
    registered pairs), for a printed "Other metrics" table; no gains."""
    spec = paper_mod.load_paper_table(name)
    paper = paper_mod.paper_values(name, as_fraction=True)
    metrics = list(dict.fromkeys([m["name"] for m in spec["metrics"]] + list(STAT_METRICS)))
    cell_metrics = list(dict.fromkeys(metrics + list(extra_metrics)))
    records = records or {}
    param = spec.get("param")
    sel = runs
    if not sel.empty and spec.get("target") and "target" in sel:
        sel = sel[derived.holds(spec, sel)]  # its target, protocol and source
    cells: list[tuple[dict, pd.DataFrame, pd.DataFrame]] = []
    if param:
        key = f"param:{param['config_key']}"
        b, v = spec["rows"]["baselines"][0], spec["rows"]["variants"][0]
        if sel.empty or key not in sel:
            sel = pd.DataFrame(columns=["baseline", "variant", "status", key])
        mine_all = sel[(sel["baseline"] == b) & (sel["variant"] == v)]
        values = list(param["values"])
        values += [x for x in mine_all[key].dropna().unique() if float(x) not in map(float, values)]
        for val in sorted(values, key=float):
            mine = mine_all[mine_all[key].astype(float) == float(val)]
            pv = paper[paper["param"].astype(float) == float(val)]
            cells.append(({param["name"]: val, "baseline": b, "variant": v}, mine, pv))
    else:
        pairs = paper_mod.table_cells(spec)  # the grid, or the table's own cells
        pairs += _unprinted_cells(sel, spec, pairs)
        mine_of, paper_of = _by_cell(sel), _by_cell(paper)
        for b, v in pairs:
            mine = mine_of.get((b, v), sel.iloc[0:0]) if not sel.empty else sel
            pv = paper_of.get((b, v), paper.iloc[0:0])
            label = paper_mod.method_label(b, v, default=_logged_label(mine))
            cells.append(({"method": label, "baseline": b, "variant": v}, mine, pv))
    rows, stacks = [], []
    for head, mine, pv in cells:
        row, stack = _cell(head, mine, pv, cell_metrics, records, n_boot)
        rows.append(row)
        stacks.append(stack)
    df = pd.DataFrame(rows)
    if param:
        _trends(df, stacks, metrics, spec, n_boot)
    else:
        _gains(df, stacks, metrics, spec, n_boot)
        _ratios(df, stacks, metrics, spec)
    return df


def _by_cell(df: pd.DataFrame) -> dict[tuple, pd.DataFrame]:
    """``df``'s rows by (baseline, variant), each group in ``df``'s order with its index: what
    ``df[(df["baseline"] == b) & (df["variant"] == v)]`` selects, in one pass instead of a
    pass per cell (rows with a missing baseline or variant are in no group)."""
    if df.empty or "baseline" not in df or "variant" not in df:
        return {}
    return dict(tuple(df.groupby(["baseline", "variant"], sort=False, dropna=True)))


def _unprinted_cells(sel: pd.DataFrame, spec: dict, printed: list) -> list[tuple[str, str]]:
    """Measured (baseline, variant) cells the paper did not print (a variant it left out, a
    baseline of our own): the table's baselines first, then the others by name; variants in
    the order base, ref, oca, zero_oca."""
    if sel.empty:
        return []
    measured = sel[["baseline", "variant"]].dropna().drop_duplicates().itertuples(index=False)
    extra = {(b, v) for b, v in measured if b and v and (b, v) not in printed}
    rows, variants = spec["rows"]["baselines"], list(paper_mod.VARIANTS)

    def order(cell: tuple[str, str]) -> tuple:
        b, v = cell
        in_paper = b in rows
        return (not in_paper, rows.index(b) if in_paper else 0, b, _rank(variants, v), v)

    return sorted(extra, key=order)


def _rank(names: list[str], name: str) -> int:
    return names.index(name) if name in names else len(names)


def _logged_label(mine: pd.DataFrame) -> str | None:
    """The baseline label the cell's runs were logged with (tag ``oca_bench.baseline_label``):
    a table rebuilt where that baseline's adapter is not installed still shows it."""
    if mine is None or mine.empty or "label" not in mine:
        return None
    labels = [x for x in mine["label"] if isinstance(x, str) and x]
    return labels[0] if labels else None


def _cell(head, mine, paper, metrics, records, n_boot) -> tuple[dict, dict | None]:
    """A table row, and the cell's per-pair values when every seed's records are there."""
    row = {**head, "target": None, "status": "missing", "seeds": 0, "pairs": 0}
    stack = None
    if mine is not None and len(mine):
        ok = mine[mine["status"] == "FINISHED"]
        bad = mine[mine["status"] != "FINISHED"]
        row["target"] = mine.iloc[0].get("target")
        if len(bad) or not len(ok):
            reason = str(bad.iloc[0].get("reason", "")) if len(bad) else ""
            row["status"] = f"failed: {reason[:80]}"
        else:
            row["status"] = "ok"
            row["run_id"] = ",".join(ok["run_id"])
            row["seeds"] = len(ok)
            stack = _stack(ok, records, metrics)
    published: dict = {}  # metric -> the paper's first value of it for this cell
    for metric, value in zip(paper["metric"], paper["value"], strict=True):
        published.setdefault(metric, value)
    for m in metrics:
        ref = float(published[m]) if m in published else math.nan
        ours = lo = hi = math.nan
        method = None  # what made the interval: the model's t, or the boundary rule's bound
        if row["status"] == "ok":
            if stack is not None and m in stack:
                ci = stats.bootstrap_ci(
                    stack[m], stack["scenes"], n_boot=n_boot, clusters=stack["clusters"], metric=m
                )
                ours, lo, hi, method = ci["mean"], ci["lo"], ci["hi"], ci["method"]
                if row["seeds"] > 1:
                    spread = stats.seed_spread(stack[m], stack["scenes"])
                    row[f"{m}_seed_min"], row[f"{m}_seed_max"] = spread["min"], spread["max"]
                    row[f"{m}_seed_sd"] = spread["sd"]
            elif m in mine:
                ours = float(ok[m].astype(float).mean())
        row[m], row[f"{m}_lo"], row[f"{m}_hi"] = ours, lo, hi
        row[f"{m}_ci_method"] = method if not stats.is_missing(lo) else None
        row[f"{m}_paper"], row[f"{m}_delta"] = ref, ours - ref
    if stack is not None:
        row["pairs"] = len(stack["pair_ids"])
    return row, stack


def _stack(ok: pd.DataFrame, records: dict, metrics) -> dict | None:
    """The per-pair values of a cell's seeds aligned on pair ids: {"pair_ids", "seeds",
    "scenes" (N,), "clusters" (N,) (``stats.fragment_of`` of the ids), M: (S, N)}; None when a
    seed has no records."""
    ok = ok.sort_values("param:seed") if "param:seed" in ok else ok
    recs = [records.get(rid) for rid in ok["run_id"]]
    if any(r is None or r.empty or "pair_id" not in r for r in recs):
        return None
    recs = [r.assign(pair_id=r["pair_id"].astype(str)) for r in recs]
    ids = list(recs[0]["pair_id"])
    if any(list(r["pair_id"]) != ids for r in recs[1:]):
        common = set(ids).intersection(*(set(r["pair_id"]) for r in recs[1:]))
        log.warning(
            "cell %s: its seeds evaluated different pairs; using the %d common ones",
            ok.iloc[0]["run_id"],
            len(common),
        )
        ids = [i for i in ids if i in common]
    recs = [r.drop_duplicates("pair_id").set_index("pair_id").loc[ids] for r in recs]
    seeds = list(ok["param:seed"]) if "param:seed" in ok else [None] * len(recs)
    out = {"pair_ids": ids, "seeds": seeds, "scenes": recs[0]["scene"].astype(str).to_numpy()}
    out["clusters"] = stats.fragments_of(ids)  # (N,) fragment of each pair: stats' clusters
    for m in metrics:
        col = RECORD_COLUMNS.get(m, m)
        if all(col in r for r in recs):
            out[m] = np.stack([r[col].astype(float).to_numpy() for r in recs])
    return out if all(m in out for m in STAT_METRICS) else None


def _paired(a: dict | None, b: dict | None, m: str):
    """Two cells' values of metric ``m`` on their common seeds and pairs, in one order:
    (a (S, N), b (S, N), scenes (N,), clusters (N,) fragment labels); None when there is
    nothing in common."""
    if a is None or b is None or m not in a or m not in b:
        return None
    seeds = [s for s in a["seeds"] if s in b["seeds"]]
    in_b = set(b["pair_ids"])
    ids = [i for i in a["pair_ids"] if i in in_b]
    if not seeds or not ids:
        return None
    ia = {p: k for k, p in enumerate(a["pair_ids"])}
    ib = {p: k for k, p in enumerate(b["pair_ids"])}
    sa, sb = [a["seeds"].index(s) for s in seeds], [b["seeds"].index(s) for s in seeds]
    pa, pb = [ia[i] for i in ids], [ib[i] for i in ids]
    return a[m][np.ix_(sa, pa)], b[m][np.ix_(sb, pb)], a["scenes"][pa], a["clusters"][pa]


def _gains(df: pd.DataFrame, stacks: list, metrics, spec: dict, n_boot: int) -> None:
    """In place: X+OCA / X+Zero-OCA gains over X+Ref of the same baseline (or those of the
    table's ``gains_over``) with paired intervals and p-values and, for the paper's printed
    gains, verdicts."""
    printed = {**claims_mod.argued_gains(spec), **claims_mod.printed_gains(spec)}
    cols = {c: [math.nan] * len(df) for m in metrics for c in _gain_cols(m)}
    found: dict[tuple[int, str], tuple[dict, int]] = {}  # (row, metric) -> (compare, seeds)
    for i, r in df.iterrows():
        over = paper_mod.gain_reference(spec, r["baseline"], r["variant"])
        if over is None:
            continue
        ref = df.index[(df["baseline"] == over[0]) & (df["variant"] == over[1])]
        if not len(ref):
            continue
        j = ref[0]
        for m in metrics:
            cols[f"{m}_gain_paper"][i] = r[f"{m}_paper"] - df.at[j, f"{m}_paper"]
            if r["status"] != "ok" or df.at[j, "status"] != "ok":
                continue
            pair = _paired(stacks[j], stacks[i], m)
            if pair is not None:
                c = stats.compare(pair[0], pair[1], pair[2], m, n_boot=n_boot, clusters=pair[3])
                g, lo, hi, p = c["gain"], c["lo"], c["hi"], c["p"]
            else:
                g, lo, hi, p = r[m] - df.at[j, m], math.nan, math.nan, math.nan
            cols[f"{m}_gain"][i], cols[f"{m}_gain_lo"][i] = g, lo
            cols[f"{m}_gain_hi"][i], cols[f"{m}_gain_p"][i] = hi, p
            cmp = c if pair is not None else {"gain": g, "lo": lo, "hi": hi, "p": p}
            found[i, m] = cmp, (pair[0].shape[0] if pair is not None else int(r["seeds"]))
    for c, v in cols.items():
        df[c] = v
    argued = set(claims_mod.argued_gains(spec)) - set(claims_mod.printed_gains(spec))
    key = lambda i, m: (df.at[i, "baseline"], df.at[i, "variant"], m)  # noqa: E731
    # the paper's gain P of a claim: the difference of its two printed cells (the column
    # M_gain_paper) where both are printed; the printed superscript (rounded) otherwise
    claims = {
        (i, m): paper_gain(printed[key(i, m)], df.at[i, f"{m}_gain_paper"], key(i, m) in argued)
        for i, m in found
        if key(i, m) in printed
    }
    signs = {(i, m) for i, m in claims if key(i, m) in argued}
    _set_verdicts(df, _judge(df, found, claims, signs, metrics), metrics)


def paper_gain(printed: float, cells_diff: float, argued: bool) -> float:
    """The one definition of a claim's paper gain, for the tables and the claims alike: the
    difference of the two printed cells (``cells_diff``, e.g. Matr+OCA's RR 0.217 - Matr+Ref's
    0.184 = +0.033) where both are printed, else the ``printed`` superscript (+3 % = 0.030: the
    same difference rounded); an argued claim keeps its sign (+1 / -1)."""
    if argued or stats.is_missing(cells_diff):
        return float(printed)
    return float(cells_diff)


def _set_verdicts(df: pd.DataFrame, verdicts: dict, metrics) -> None:
    """In place: ``M_verdict`` for each metric with a verdict, and ``verdict`` per row."""
    for m in metrics:
        if any(v is not None for v in verdicts[m]):
            df[f"{m}_verdict"] = verdicts[m]
    df["verdict"] = [
        "; ".join(f"{m}: {verdicts[m][i]}" for m in metrics if verdicts[m][i]) or None
        for i in range(len(df))
    ]


def _trends(df: pd.DataFrame, stacks: list, metrics, spec: dict, n_boot: int) -> None:
    """In place, for an ablation with ``trend_claims``: on the row of each claim's ``to``
    value, the paired gain of that row over the row at ``from`` (the same pairs and seeds:
    ``M_gain``, ``_lo``, ``_hi``, ``_p``; ``M_gain_paper`` the printed change,
    ``M_gain_over`` which row it is over, "T=1"), then :func:`_judge`'s columns and the
    verdicts, Holm's family being the table's trends."""
    trends = spec.get("trend_claims") or []
    if not trends or df.empty:
        return
    name, n = spec["param"]["name"], len(df)
    cols = {c: [math.nan] * n for m in metrics for c in _gain_cols(m)}
    over: dict[str, list] = {f"{m}_gain_over": [None] * n for m in metrics}
    rows = {float(v): i for i, v in enumerate(df[name])}
    found, claims = {}, {}
    for t in trends:
        m, i, j = t["metric"], rows.get(float(t["to"])), rows.get(float(t["from"]))
        if i is None or j is None:
            continue
        cols[f"{m}_gain_paper"][i] = claims[i, m] = float(t["gain_pct"]) / 100.0
        over[f"{m}_gain_over"][i] = f"{name}={t['from']}"
        if df.at[i, "status"] != "ok" or df.at[j, "status"] != "ok":
            continue
        pair = _paired(stacks[j], stacks[i], m)
        if pair is None:
            continue
        c = stats.compare(pair[0], pair[1], pair[2], m, n_boot=n_boot, clusters=pair[3])
        for suffix, k in (("", "gain"), ("_lo", "lo"), ("_hi", "hi"), ("_p", "p")):
            cols[f"{m}_gain{suffix}"][i] = c[k]
        found[i, m] = c, pair[0].shape[0]
    for c, v in {**cols, **over}.items():
        if c.endswith("_gain_over") and not any(v):
            continue
        df[c] = v
    _set_verdicts(df, _judge(df, found, claims, set(), metrics), metrics)


def _ratios(df: pd.DataFrame, stacks: list, metrics, spec: dict) -> None:
    """In place, for a table with ``ratio_claims`` (Table 11): on the claim's row the ratio of
    its cost to the ``relative_to`` row's on the same pairs and seeds (``M_ratio``,
    ``M_ratio_lo``, ``M_ratio_hi``: :func:`oca_bench.report.stats.compare_ratio`), the printed ratio
    ``M_ratio_paper``, the one-sided p of ratio < printed (``M_ratio_p_one_sided``),
    Holm-adjusted over the table's ratio claims (``M_ratio_p_holm``), and the "at most"
    verdict (:func:`oca_bench.report.verdicts.at_most_verdict`) in ``M_verdict`` / ``verdict``."""
    claims = spec.get("ratio_claims") or []
    if not claims or df.empty:
        return
    n = len(df)
    new: dict[str, list] = {}
    judged = []  # (row, metric, compare_ratio dict or None, seeds)
    for r in claims:
        m = r["metric"]
        mine = df["baseline"] == r["baseline"]
        i, j = (df.index[mine & (df["variant"] == r[k])] for k in ("variant", "relative_to"))
        if not len(i) or not len(j):
            continue
        i, j = i[0], j[0]
        for k in ("", "_lo", "_hi", "_paper", "_p_one_sided", "_p_holm"):
            new.setdefault(f"{m}_ratio{k}", [math.nan] * n)
        new[f"{m}_ratio_paper"][i] = float(r["ratio"])
        c = None
        if df.at[i, "status"] == "ok" and df.at[j, "status"] == "ok":
            pair = _paired(stacks[j], stacks[i], m)
            if pair is not None:
                c = stats.compare_ratio(*pair[:3], clusters=pair[3], bound=float(r["ratio"]))
                new[f"{m}_ratio"][i], new[f"{m}_ratio_lo"][i] = c["ratio"], c["lo"]
                new[f"{m}_ratio_hi"][i] = c["hi"]
                new[f"{m}_ratio_p_one_sided"][i] = c["p_below"]
        judged.append((i, m, c, pair[0].shape[0] if c is not None else 0))
    holm = verdicts_mod.holm([new[f"{m}_ratio_p_one_sided"][i] for i, m, _, _ in judged])
    verdicts: dict[str, list] = {}
    notes = list(df["verdict_note"]) if "verdict_note" in df else [None] * n
    for (i, m, c, seeds), ph in zip(judged, holm):
        new[f"{m}_ratio_p_holm"][i] = ph
        lo, hi = (c["lo"], c["hi"]) if c is not None else (math.nan, math.nan)
        verdicts.setdefault(m, [None] * n)[i] = verdicts_mod.at_most_verdict(
            lo, hi, new[f"{m}_ratio_paper"][i], ph
        )
        if c is not None and seeds <= 1:
            notes[i] = verdicts_mod.ONE_SEED
    for col, v in new.items():
        df[col] = v
    df["verdict_note"] = notes
    # the gains' verdicts (_gains ran first) and these, in one verdict string per row
    for m, v in verdicts.items():
        if f"{m}_verdict" in df:
            v[:] = [a if a is not None else b for a, b in zip(v, df[f"{m}_verdict"])]
    shown = [m for m in metrics if f"{m}_verdict" in df or m in verdicts]
    _set_verdicts(df, {m: verdicts.get(m) or list(df[f"{m}_verdict"]) for m in shown}, shown)


def _judge(df: pd.DataFrame, found: dict, claims: dict, signs: set, metrics) -> dict:
    """In place: per gain its minimum detectable effect (``M_gain_mde``, 80% power, two-sided
    5%) and the name of its test (``M_gain_test``); per claim (``claims``: (row, metric) ->
    printed gain, or the argued sign where the key is in ``signs``) the one-sided p in the
    paper's direction (``M_gain_p_one_sided``), Holm-adjusted over the table's family of
    claims with a p (``M_gain_p_holm``), and the verdict (:func:`oca_bench.report.verdicts.verdict`
    with that adjusted p); ``verdict_note`` where a claim rests on one trained model.
    ``found``: (row, metric) -> (the ``stats.compare`` dict, seeds it rests on). Returns
    {metric: [verdict or None per row]}."""
    n = len(df)
    new = {f"{m}_gain_{k}": [math.nan] * n for m in metrics for k in ("mde", "p_one_sided")}
    new.update({f"{m}_gain_p_holm": [math.nan] * n for m in metrics})
    tests = {f"{m}_gain_test": [None] * n for m in metrics}  # the model's name for its p
    for (i, m), (c, _) in found.items():
        new[f"{m}_gain_mde"][i] = verdicts_mod.mde(verdicts_mod.se_of(c), df=c.get("df"))
        tests[f"{m}_gain_test"][i] = c.get("method") or c.get("test")
    family = [k for k in found if k in claims]  # (row, metric) of each claim with a test
    one = [verdicts_mod.one_sided_of(found[k][0], claims[k]) for k in family]
    for (i, m), p1, ph in zip(family, one, verdicts_mod.holm(one)):
        new[f"{m}_gain_p_one_sided"][i], new[f"{m}_gain_p_holm"][i] = p1, ph
    for c, v in {**new, **tests}.items():
        df[c] = v
    verdicts: dict[str, list] = {m: [None] * n for m in metrics}
    notes: list = [None] * n
    for i, m in family:
        c, seeds = found[i, m]
        verdicts[m][i] = verdicts_mod.verdict(
            c.get("lo"),
            c.get("hi"),
            claims[i, m],
            new[f"{m}_gain_p_holm"][i],
            sign_only=(i, m) in signs,
        )
        if seeds <= 1:
            notes[i] = verdicts_mod.ONE_SEED
    df["verdict_note"] = notes
    return verdicts


def _over_label(spec: dict) -> str:
    """What a table's gains are over: "X+Ref" (several: "X+Ref / X+OCA"), a cell by its row
    label ("Matr+OCA")."""
    refs = dict.fromkeys(paper_mod.gains_over(spec).values())
    return " / ".join(
        paper_mod.reference_label(v) if "/" in v else f"X+{paper_mod.reference_label(v)}"
        for v in refs
    )


def _gain_cols(m: str) -> list[str]:
    return [f"{m}_gain", f"{m}_gain_lo", f"{m}_gain_hi", f"{m}_gain_p", f"{m}_gain_paper"]


def table_jobs(name: str, runs: pd.DataFrame) -> list[tuple[str, pd.DataFrame]]:
    """The job groups of table ``name`` (:func:`job_groups`): an ablation table's swept
    parameter (``param.config_key``) is its rows, so the jobs that differ only in it are one
    group."""
    param = paper_mod.load_paper_table(name).get("param") or {}
    return job_groups(runs, param.get("config_key"))


def build_job_table(
    name: str,
    groups: list[tuple[str, pd.DataFrame]],
    records: dict[str, pd.DataFrame] | None = None,
    n_boot: int = 2000,
    extra_metrics=(),
) -> pd.DataFrame:
    """:func:`build_table` of each job group (:func:`table_jobs`), one after the other, with
    the job's label in a first column ``job``: every cell and every paired gain rests on the
    runs of one job only. With several jobs, the (baseline, variant) rows no job measured are
    left out (an ablation keeps its parameter's rows)."""
    frames = []
    for label, sub in groups or [("", pd.DataFrame())]:
        df = build_table(name, sub, records, n_boot=n_boot, extra_metrics=extra_metrics)
        df.insert(0, "job", label)
        frames.append(df)
    df = pd.concat(frames, ignore_index=True)
    if len(frames) > 1 and not paper_mod.load_paper_table(name).get("param"):
        cell = list(zip(df["baseline"], df["variant"]))
        measured = {c for c, st in zip(cell, df["status"]) if st != "missing"}
        df = df[[c in measured for c in cell]].reset_index(drop=True)
    return df


def pair_frame(runs: pd.DataFrame, records: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """Every per-pair record behind a table, long format (one row per job, run and test pair,
    with the job's label (``job``, where ``runs`` has it) and the run's baseline, variant,
    target, seed and swept parameters): ``tables/<name>_pairs.csv``, readable with
    ``pandas.read_csv``."""
    frames = []
    keys = ["job"] if "job" in runs else []
    keys += ["run_id", "baseline", "variant", "target"]
    keys += [c for c in ("protocol", "source") if c in runs]
    keys += [c for c in runs if c.startswith("param:")]
    for _, r in runs.iterrows():
        rec = records.get(r["run_id"])
        if rec is None or rec.empty:
            continue
        rec = rec.drop(columns=[c for c in rec if c.startswith("T_")], errors="ignore").copy()
        head = {}
        for k in keys:
            name = k.replace("param:", "")
            if name not in head and name not in rec:
                head[name] = r.get(k)
        frames.append(pd.concat([pd.DataFrame(head, index=rec.index), rec], axis=1))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def asked_for(params: dict) -> dict | None:
    """What a parent run's command asked for, from its params (:func:`oca_bench.run.run_info.
    parent_settings` and the overrides): ``{"baselines", "variants": sets of names, "cells":
    set of (baseline, variant) or None (the whole grid: ``override.experiment.cells`` unset),
    "params": params}``; None where the parent names no baselines (older stores, a run of
    another command): then every row of a table is shown."""
    names = lambda v: {x.strip() for x in str(v).strip("[]").split(",") if x.strip()}  # noqa: E731
    if not params.get("baselines") or not params.get("variants"):
        return None
    cells = params.get("override.experiment.cells")
    return {
        "baselines": names(params["baselines"]),
        "variants": names(params["variants"]),
        "cells": {tuple(c.split("/", 1)) for c in names(cells) if "/" in c} if cells else None,
        "params": params,
    }


def _values(text) -> set[float] | None:
    """A swept param's values (``"1,2"``, ``"3"``) as floats; None where one is not a number."""
    try:
        return {float(x) for x in str(text).strip("[]").split(",") if x.strip()}
    except ValueError:
        return None


def not_run_reason(run) -> str:
    """The status of a row the command asked for that has no evaluation run: why, from its
    parent run's status (interrupted, failed with its reason, still running)."""
    status = run.info.status
    if status == "KILLED":
        return "not run: the command was interrupted (parent run KILLED)"
    if status == "FAILED":
        reason = run.data.tags.get(TAG + "failure_reason", "")
        return "not run: the command failed" + (f" ({reason[:60]})" if reason else "")
    if status == "RUNNING":
        return "not run (yet: the parent run is RUNNING)"
    return "not run: no evaluation run of this parent holds it"


def requested_rows(name: str, df: pd.DataFrame, asked: dict | None, why: str) -> pd.DataFrame:
    """The rows of a built table that its command asked for (``asked``: :func:`asked_for`;
    None: all of them): every row with runs (ok, failed), and the paper's rows of the baselines
    x variants asked for (an ablation's: of the values asked for, ``oca.T=1,2``), those without
    runs with the status ``why`` (:func:`not_run_reason`). The paper's other rows stay in the
    CSV, the JSON table, the claims and the plots; ``python -m oca_bench.tables --all-rows``
    prints them."""
    if asked is None or df.empty:
        return df
    param = paper_mod.load_paper_table(name).get("param")
    measured = df["status"] != "missing"
    if param:
        given = asked["params"].get(param["config_key"])  # unlogged: what was asked is unknown
        values = None if given is None else _values(given)
        if values is None:
            return df
        wanted = [_values(v) is not None and float(v) in values for v in df[param["name"]]]
    else:
        cells = asked["cells"]
        wanted = [
            b in asked["baselines"] and v in asked["variants"] and (not cells or (b, v) in cells)
            for b, v in zip(df["baseline"], df["variant"])
        ]
    out = df[measured | pd.Series(wanted, index=df.index)].copy()
    out.loc[out["status"] == "missing", "status"] = why
    return out.reset_index(drop=True)


def provenance_notes(parent_tags: dict, runs: pd.DataFrame) -> list[str]:
    """Footer lines on what else made the numbers: evaluations or stages reused from other code
    (``cache.code_identity=false``, the parent's ``oca_bench.reused_across_code`` tag) and the
    thread counts the cells' checkpoints trained with (``train.torch_threads`` of each
    evaluation; several counts: weights that differ in the last bits, amplified by training)."""
    out = []
    across = parent_tags.get(TAG + "reused_across_code")
    if across:
        out.append(
            f"cache.code_identity=false: {across} were reused from other code versions; "
            "their numbers were made by that code, not this commit's."
        )
    col = "param:train.torch_threads"
    if col in runs:
        counts = sorted({str(c) for v in runs[col].dropna() for c in str(v).split(",")})
        if counts:
            many = len(counts) > 1
            out.append(
                f"Checkpoints trained with {', '.join(counts)} torch thread(s)"
                + (
                    ": thread counts differ, so cells may differ in the last bits of their "
                    "weights, which training amplifies."
                    if many
                    else "."
                )
            )
    return out


def console_notes(parent_tags: dict, runs: pd.DataFrame) -> list[str]:
    """The notes under a table's console form: the smoke / debug notes the markdown ends with,
    and its :func:`provenance_notes`."""
    notes = [SMOKE_NOTE] if parent_tags.get(TAG + "scale") == "smoke" else []
    if parent_tags.get(TAG + "debug_note"):  # debug=fdr|limit|overfit
        notes.append(parent_tags[TAG + "debug_note"])
    return notes + provenance_notes(parent_tags, runs)


def build_tables(
    tracker: Tracker,
    parent_run_id: str,
    table_names: list[str],
    dest: str | Path,
    n_boot: int = 2000,
    plots: bool = True,
    runs: pd.DataFrame | None = None,
    metrics=(),
    p_values: bool = False,
    consoles: list[str] | None = None,
    all_rows: bool = False,
) -> list[str]:
    """Build every table from the per-pair records of the parent's evaluation runs and write it
    into the folder ``dest``, in the layout it has on the parent run: ``tables/<name>.md|.csv|
    .tex``, ``tables/<name>.json`` (``log_table``'s split JSON, one row per cell),
    ``tables/<name>_pairs.csv``, ``plots/*.png`` (with ``plots``) and ``claims.md`` /
    ``claims.json``. Only reads the store. Returns the markdown of each table. ``metrics`` /
    ``p_values``: the printed extras of :func:`oca_bench.report.render.to_markdown` (the
    "Other metrics" table, p columns), in the markdown only: the CSV, JSON and plots are the
    same either way. The markdown (and LaTeX) list the rows the parent's command asked for
    (:func:`requested_rows`; ``all_rows``: every row of the paper's table); the CSV, JSON,
    claims and plots every row. ``consoles``: where given, each table's console form is
    appended to it (:func:`oca_bench.report.render.to_console`: narrow, within 100 columns)."""
    from oca_bench.report import plots as plots_mod
    from oca_bench.report import render

    dest = Path(dest)
    (dest / "tables").mkdir(parents=True, exist_ok=True)
    if runs is None:
        runs = cell_runs(tracker, parent_run_id)
    records = load_records(tracker, runs["run_id"].unique()) if not runs.empty else {}
    if not runs.empty:
        lost = sorted(set(runs.loc[runs["status"] == "FINISHED", "run_id"]) - set(records))
        if lost:  # a store moved without its artifacts, or records deleted: never silent
            log.warning(
                "%d finished evaluation run(s) have no records/pairs.json (lost, or where the "
                "store no longer reaches): %s; their cells have no intervals",
                len(lost),
                ", ".join(lost),
            )
    parent_run = tracker.client.get_run(parent_run_id)
    parent_tags = parent_run.data.tags
    command = parent_tags.get(TAG + "command")
    asked = None if all_rows else asked_for(parent_run.data.params)
    why = not_run_reason(parent_run)
    texts, all_claims, built = [], [], []
    for name in table_names:
        groups = table_jobs(name, runs)
        extra = render.other_metrics(name, metrics)
        df = build_job_table(name, groups, records, n_boot=n_boot, extra_metrics=extra)
        items = job_claims(name, df)
        all_claims += items
        built.append((name, groups, df, items))
    claims_mod.add_q_values(all_claims)  # BH over every claim of these tables
    for name, groups, df, items in built:
        spec = paper_mod.load_paper_table(name)
        add_q_columns(df, items, spec)
        pairs = pair_frame(pd.concat([g for _, g in groups], ignore_index=True), records)
        shown = requested_rows(name, df, asked, why)
        md = render.to_markdown(
            name, shown, command=command, n_boot=n_boot, metrics=metrics, p_values=p_values
        )
        if parent_tags.get(TAG + "scale") == "smoke":
            md += SMOKE_NOTE + "\n"
        if parent_tags.get(TAG + "debug_note"):  # debug=fdr|limit|overfit
            md += parent_tags[TAG + "debug_note"] + "\n"
        md += "".join(line + "\n" for line in provenance_notes(parent_tags, runs))
        texts.append(md)
        if consoles is not None:
            notes = console_notes(parent_tags, runs)
            where = f"Every column and the rules: tables/{name}.md of parent run {parent_run_id}."
            consoles.append(render.to_console(name, shown, notes, metrics, where=where))
        (dest / "tables" / f"{name}.md").write_text(md)
        csv = render.csv_frame(name, df)
        (dest / "tables" / f"{name}.csv").write_text(csv.to_csv(index=False))
        tex = render.to_latex(name, shown, check=check_of(parent_tags))
        (dest / "tables" / f"{name}.tex").write_text(tex)
        _table_json(csv, dest / "tables" / f"{name}.json")
        if not pairs.empty:
            sel = pairs[derived.holds(spec, pairs)] if spec.get("target") else pairs
            (dest / "tables" / f"{name}_pairs.csv").write_text(sel.to_csv(index=False))
        if plots:
            (dest / "plots").mkdir(exist_ok=True)
            _plots(name, spec, df, items, dest / "plots", plots_mod)
    if all_claims:
        (dest / "claims.json").write_text(json.dumps(all_claims, indent=2, default=_json_default))
        title = f"Claims of {tracker.experiment_name}"
        (dest / "claims.md").write_text(claims_mod.claims_markdown(all_claims, title))
    return texts


def add_q_columns(df: pd.DataFrame, items: list[dict], spec: dict) -> None:
    """In place: ``M_gain_q`` (``M_ratio_q`` for a cost ratio), the Benjamini-Hochberg q-value
    of each claim's row (``items``: its claims with ``q``, :func:`oca_bench.report.claims.
    add_q_values`), NaN on rows without a claim."""
    p = (spec.get("param") or {}).get("name")
    n = len(df)
    for i in items:
        if stats.is_missing(i.get("q")):
            continue
        at = (df["baseline"] == i["baseline"]) & (df["variant"] == i["variant"])
        if i.get("job") is not None and "job" in df:
            at &= df["job"] == i["job"]
        if i.get("kind") == "trend":
            at &= df[p].astype(float) == float(i["to"])
        col = f"{i['metric']}_{'ratio' if i.get('kind') == 'ratio' else 'gain'}_q"
        if col not in df:
            df[col] = [math.nan] * n
        df.loc[at, col] = float(i["q"])


def job_claims(name: str, df: pd.DataFrame) -> list[dict]:
    """The claims of a built table (:func:`oca_bench.report.claims.table_claims`), once per job
    where it has several (each claim then names its ``job``); a claim on a cell no job measured
    (no row in the table) once, naming none."""
    if "job" not in df or df["job"].nunique() < 2:
        return claims_mod.table_claims(name, df)
    out, unmeasured = [], {}
    for label in dict.fromkeys(df["job"]):
        sub = df[df["job"] == label]
        rows = set(zip(sub["baseline"], sub["variant"]))
        for c in claims_mod.table_claims(name, sub):
            if (c["baseline"], c["variant"]) in rows:
                out.append({**c, "job": label})
            else:
                unmeasured.setdefault((c["baseline"], c["variant"], c["metric"]), c)
    return out + list(unmeasured.values())


def _json_default(v):
    """numpy scalars in ``claims.json`` (as MLflow's ``log_dict`` writes them)."""
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"{type(v).__name__} is not JSON serializable")


def _table_json(csv: pd.DataFrame, path: Path) -> None:
    """The table as ``MlflowClient.log_table`` writes it (pandas' ``split`` orientation, missing
    values as null), written here so that a rebuild replaces the file: ``log_table`` appends
    to an existing table artifact."""
    data = csv.astype(object).where(csv.notna(), None)
    data.to_json(path, orient="split", index=False, date_format="iso")


def log_tables(tracker: Tracker, parent_run_id: str, folder: str | Path, table_names) -> None:
    """Log a folder :func:`build_tables` wrote on the parent run, file by file, replacing what
    an earlier build logged under the same paths; each ``tables/<name>.json`` is registered as
    an MLflow table (the ``mlflow.loggedArtifacts`` tag, once, as ``log_table`` does) and the
    tag ``oca_bench.tables`` lists the tables."""
    folder = Path(folder)
    for p in sorted(x for x in folder.rglob("*") if x.is_file()):
        sub = p.parent.relative_to(folder).as_posix()
        tracker.log_file(parent_run_id, p, None if sub == "." else sub)
    tags = tracker.client.get_run(parent_run_id).data.tags
    logged = json.loads(tags.get(LOGGED_ARTIFACTS_TAG, "[]"))
    new = [{"path": f"tables/{n}.json", "type": "table"} for n in table_names]
    new = [x for x in new if x not in logged and (folder / x["path"]).is_file()]
    if new:
        tracker.client.set_tag(parent_run_id, LOGGED_ARTIFACTS_TAG, json.dumps(logged + new))
    tracker.client.set_tag(parent_run_id, TAG + "tables", ",".join(table_names))


def regenerate(
    tracker: Tracker,
    parent_run_id: str,
    table_names: list[str],
    n_boot: int = 2000,
    metrics=(),
    p_values: bool = False,
    consoles: list[str] | None = None,
    plots: bool = True,
    runs: pd.DataFrame | None = None,
) -> str:
    """Build every table from the per-pair records of the parent's evaluation runs, log it on
    the parent run (``tables/<name>.md|.csv|.tex|.json``, ``tables/<name>_pairs.csv``, plots,
    ``claims.md`` / ``claims.json``; a rebuild replaces them) and return the markdown of all
    of them; ``metrics`` / ``p_values``: :func:`build_tables`'s. The tables are
    ``table_names`` and a table of its own for the cells of each protocol, source and target
    none of them holds (:func:`oca_bench.report.derived.resolve_tables`); a listed table
    holding none of the run's cells is left out with a note. ``consoles``: where given, each
    table's console form is appended to it, then the notes (:func:`build_tables`).
    ``plots``: the plots too (:func:`build_tables`). ``runs``: the parent's
    :func:`cell_runs`, where the caller has just read them."""
    if runs is None:
        runs = cell_runs(tracker, parent_run_id)
    names, specs, notes = derived.resolve_tables(list(table_names), runs)
    with paper_mod.extra_tables(specs), tempfile.TemporaryDirectory() as tmp:
        texts = build_tables(
            tracker,
            parent_run_id,
            names,
            tmp,
            n_boot=n_boot,
            plots=plots,
            runs=runs,
            metrics=metrics,
            p_values=p_values,
            consoles=consoles,
        )
        log_tables(tracker, parent_run_id, tmp, names)
    if consoles is not None:
        consoles.extend(notes)
    if runs.empty:
        log.warning("parent run %s has no evaluation runs", parent_run_id)
    return "\n".join(texts + notes)


def _plots(
    name: str, spec: dict, df: pd.DataFrame, claims: list[dict], tmp: Path, plots_mod
) -> list:
    """An ablation's curves with interval bands (``<name>.png``; with several jobs one plot per
    job, ``<name>_<job>.png``); a table's summary of every cell beside the paper's number
    (``<name>_summary.png``) and forest plot of its gains (``<name>_gains.png``), rows named
    ``Matr+OCA [<job>]`` with several jobs."""
    metrics = [m["name"] for m in spec["metrics"]]
    jobs = list(dict.fromkeys(df["job"])) if "job" in df else [""]
    several = len(jobs) > 1
    if spec.get("param"):
        out = []
        for job in jobs:
            sub = df[df["job"] == job] if several else df
            path = tmp / (f"{name}_{_slug(job)}.png" if several else f"{name}.png")
            out.append(_ablation_plot(spec, sub, metrics, path, job if several else "", plots_mod))
        return out
    out = []
    if several:
        df = df.assign(method=[f"{m} [{j}]" for m, j in zip(df["method"], df["job"])])
    cells = [
        {
            "label": r["method"],
            "metric": m,
            "value": r[m],
            "lo": r[f"{m}_lo"],
            "hi": r[f"{m}_hi"],
            "paper": r[f"{m}_paper"],
            "status": r["status"],
            "group": r["baseline"],
        }
        for _, r in df.iterrows()
        for m in metrics
    ]
    if cells:
        out.append(
            plots_mod.plot_summary(
                cells,
                tmp / f"{name}_summary.png",
                title=f"{spec['paper_label']} ({name}): ours (95% interval) and the paper",
            )
        )
    rows = []
    for _, r in df.iterrows():
        b, v = r["baseline"], r["variant"]
        if paper_mod.gain_reference(spec, b, v) is None:
            continue
        for m in metrics:
            if f"{m}_gain" not in df:
                continue
            job = r["job"] if several else None
            printed = [
                c
                for c in claims
                if (c["baseline"], c["variant"], c["metric"]) == (b, v, m) and c.get("job") == job
            ]
            rows.append(
                {
                    "label": r["method"],
                    "metric": m,
                    "gain": r[f"{m}_gain"],
                    "lo": r[f"{m}_gain_lo"],
                    "hi": r[f"{m}_gain_hi"],
                    "p": r[f"{m}_gain_p"],
                    "paper": printed[0]["paper_gain"] if printed else r[f"{m}_gain_paper"],
                    # "not run" (no cell): no verdict to colour the row by
                    "verdict": printed[0]["verdict"]
                    if printed and printed[0]["verdict"] in claims_mod.VERDICTS
                    else None,
                }
            )
    if rows:
        out.append(
            plots_mod.plot_forest(
                rows,
                tmp / f"{name}_gains.png",
                title=f"{spec['paper_label']}: gains over {_over_label(spec)}",
                metric_label={m: f"{m} gain over {_over_label(spec)}" for m in metrics},
            )
        )
    return out


def _ablation_plot(spec: dict, df: pd.DataFrame, metrics, path: Path, job: str, plots_mod) -> Path:
    """An ablation's curves (ours with interval bands, the paper's) against its parameter;
    ``job``: the job the rows come from, in the title ("" with one job)."""
    pname = spec["param"]["name"]
    ours = pd.DataFrame({pname: df[pname], "status": df["status"]})
    ours["status"] = ours["status"].where(
        ours["status"] == "ok", ours["status"].str.split(":").str[0]
    )
    for m in metrics:
        ours[m], ours[f"{m} lo"], ours[f"{m} hi"] = df[m], df[f"{m}_lo"], df[f"{m}_hi"]
    pap = pd.DataFrame({pname: df[pname], **{m: df[f"{m}_paper"] for m in metrics}})
    title = f"{spec['paper_label']}: {pname}" + (f" ({job})" if job else "")
    return plots_mod.plot_ablation(ours, pname, metrics, paper=pap, path=path, title=title)


def _slug(label: str) -> str:
    """A job label as a file name part: ``max_epochs=1 T=2`` -> ``max_epochs-1_T-2``."""
    out = re.sub(r"[^A-Za-z0-9.+-]+", "_", label.replace("=", "-")).strip("_")
    return out or "default"
