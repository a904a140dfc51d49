"""``python -m oca_bench.tables``: rebuild tables from an MLflow store alone, read-only.

In: ``--experiment NAME`` (any experiment of the main command, ``+experiment=NAME``, mapped to
its MLflow experiment and tables through the composed config, or an MLflow experiment name),
optionally ``--run-id``, ``--tables``, ``--metrics``, ``--p-values``, ``--all-rows``,
``--markdown``, ``--out DIR``, ``--log``, ``--outputs``, ``--uri``; the
store is the main command's (``paths.outputs``, ``$OCA_BENCH_ROOT``, ``$MLFLOW_TRACKING_URI``).
Out: the tables of the experiment's newest FINISHED parent run with evaluations printed
(``--run-id`` picks any), written into ``--out DIR`` and logged on that parent only with
``--log`` (:func:`oca_bench.report.tables.build_tables` /
:func:`~oca_bench.report.tables.log_tables`). ``--metrics IR,RR,FMR,RRE,RTE``: the listed
metrics a table does not print go into a second table "Other metrics" under it; ``--p-values``:
p columns beside the gains (:func:`oca_bench.report.render.to_markdown`; the CSV is the same).
The tables list the rows the parent's command asked for (:func:`oca_bench.report.tables.
requested_rows`); ``--all-rows``: every row of the paper's tables, the paper's numbers of the
rows not run too. On a terminal it prints each table's narrow console form (as the main
command does, :func:`oca_bench.report.render.to_console`), else (or with ``--markdown``) the
markdown the parent logs.
``--claims`` summarises the verdicts on the paper's claims over every experiment in the store,
with Benjamini-Hochberg q-values across all of them (``--out DIR``: also ``claims.md|json|csv``).
``--power`` (with ``--experiment`` or ``--run-id``) reads the same parent run and prints, for
every printed gain of its tables, the power its measured variance components give the test now
and the seeds x pairs it needs for 80% power (:func:`power_text`, :mod:`oca_bench.report.power`).
Nothing is created when reading: an unknown experiment, run, table or store is a one-line
error (exit code 2).
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import sys
import tempfile
from pathlib import Path

import pandas as pd

from oca_bench.report import claims as claims_mod
from oca_bench.report import derived, stats
from oca_bench.report import paper as paper_mod
from oca_bench.report import power as power_mod
from oca_bench.report import tables as tables_mod
from oca_bench.report.render import TABLE_METRICS, check_metrics
from oca_bench.report.tables import (
    PROGRESS_ENV,
    build_tables,
    cell_runs,
    log_tables,
)
from oca_bench.tracking.console import parent_description
from oca_bench.tracking.store import (
    ExperimentReader,
    StoreError,
    check_run,
    open_experiment,
    open_store,
    pick_parent,
)
from oca_bench.tracking.tracker import NAME_TAG, TAG
from oca_bench.util.errors import UsageError

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------- reading a store


def swept_tables(runs: pd.DataFrame) -> list[str]:
    """The paper's ablation tables whose swept parameter (``param.config_key``) takes several
    values among the runs; when none does, those whose parameter the runs logged at all
    (``+experiment=ablation`` run once, or swept with ``-m oca.T=1,2,3`` -> ``ablation_T``)."""
    varied, logged = [], []
    for name in paper_mod.list_paper_tables():
        spec = paper_mod.load_paper_table(name)
        key = (spec.get("param") or {}).get("config_key")
        if spec["experiment"] is None or not key or f"param:{key}" not in runs:
            continue
        b, v = spec["rows"]["baselines"][0], spec["rows"]["variants"][0]
        mine = runs[(runs["baseline"] == b) & (runs["variant"] == v)][f"param:{key}"].dropna()
        if len(mine):
            logged.append(name)
        if mine.astype(str).nunique() > 1:
            varied.append(name)
    return varied or logged


def _compose(experiment: str | None):
    """The main command's config (``+experiment=NAME`` when NAME is one of its experiments),
    composed by :func:`oca_bench.config.compose.compose` (unresolved; None when
    NAME does not compose)."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from oca_bench.config.compose import compose

    overrides = [f"+experiment={experiment}"] if experiment else []
    try:  # inside a Hydra app: its search path
        return compose(overrides, app_search_path=True)
    except (HydraException, OmegaConfBaseException) as e:
        log.warning(
            "+experiment=%s does not compose (%s); reading it as an MLflow name", experiment, e
        )
        return None


def locate(experiment: str | None, outputs: str | None, uri: str | None) -> dict:
    """Where the main command would log ``+experiment=NAME``: {"outputs", "uri", "experiment"
    (the MLflow experiment), "tables" (its ``experiment.tables``; [] = none listed)}.

    ``outputs``: ``paths.outputs`` (default: the composed one, ``$OCA_BENCH_ROOT/outputs`` or
    ``<checkout>/outputs``); ``uri``: the given one, else ``$MLFLOW_TRACKING_URI``, else the
    composed ``tracking.uri`` (``sqlite:///<outputs>/mlflow.db``). A NAME that is not one of
    the main command's experiments (:func:`oca_bench.config.options.available`) is taken as an
    MLflow experiment name, with no tables listed."""
    from omegaconf import OmegaConf

    from oca_bench.config.options import available

    is_option = experiment is not None and experiment in available("experiment")
    cfg = _compose(experiment) if is_option else None
    if cfg is None:
        cfg = _compose(None)
    if cfg is None:  # the package's own config does not compose: its default paths
        from oca_bench import default_root

        cfg = OmegaConf.create({"paths": {"outputs": str(default_root() / "outputs")}})
        cfg.tracking = {"uri": "sqlite:///${paths.outputs}/mlflow.db"}
    if outputs is not None:
        OmegaConf.update(cfg, "paths.outputs", str(Path(outputs).resolve()), force_add=True)
    found = {
        "outputs": Path(str(cfg.paths.outputs)).resolve(),
        "uri": uri or os.environ.get("MLFLOW_TRACKING_URI") or str(cfg.tracking.uri),
        "experiment": experiment,
        "tables": [],
    }
    exp = OmegaConf.select(cfg, "experiment") if is_option else None
    if exp is not None:
        found["experiment"] = str(exp.name)
        found["tables"] = [str(t) for t in exp.get("tables") or []]
    return found


def _describe(run, reader: ExperimentReader, tables: list[str]) -> str:
    import datetime as dt

    started = dt.datetime.fromtimestamp(run.info.start_time / 1000).strftime("%Y-%m-%d %H:%M")
    name = run.data.tags.get(NAME_TAG, "")
    check = check_run(run)
    note = (
        f"\nnote: run {run.info.run_id} is a pipeline check ({check}): its numbers measure "
        "nothing; the experiment has no finished measurement (pick one with --run-id)"
        if check
        else ""
    )
    return (
        f"reading parent run {run.info.run_id} ({name!r}, {run.info.status}, started {started}) "
        f"of experiment {reader.experiment_name!r} in {reader.uri}; tables: "
        + (", ".join(tables) or "none")
        + note
    )


USAGE = """\
examples:
  python -m oca_bench.tables --experiment zero_shot          # print Table 5 (read-only)
  python -m oca_bench.tables --experiment ablation_T --out t # also write t/tables/*.md|csv|tex
  python -m oca_bench.tables --experiment standard --log     # log the rebuild on its parent run
  python -m oca_bench.tables --run-id RUN_ID                 # any parent run, any status
  python -m oca_bench.tables --experiment standard --metrics FMR,RRE,RTE --p-values
                                      # + an "Other metrics" table, p columns beside the gains
  python -m oca_bench.tables --experiment standard --all-rows # every paper row, run or not
  python -m oca_bench.tables --claims                        # the paper's claims, every table
  python -m oca_bench.tables --power --experiment zero_shot  # seeds x pairs for 80% power
"""


def main(argv: list[str] | None = None) -> int:
    from oca_bench.config.options import available

    ap = argparse.ArgumentParser(
        prog="python -m oca_bench.tables",
        description="Rebuild the paper's tables from MLflow alone (the per-pair records of the\n"
        "evaluation runs): prints the tables of an experiment's newest FINISHED parent run.\n"
        "Read-only unless --log; --out DIR writes them into a folder.",
        epilog=USAGE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--experiment",
        help="an experiment of the main command (+experiment=NAME: "
        + ", ".join(available("experiment"))
        + ") or an MLflow experiment name in the store",
    )
    ap.add_argument(
        "--run-id",
        help="the parent run to read, whatever its status (default: the experiment's newest "
        "FINISHED parent run with evaluations)",
    )
    ap.add_argument("--tables", help="comma-separated table names (default: the parent's)")
    ap.add_argument(
        "--metrics",
        default="",
        help="comma-separated metrics to print, of "
        + ", ".join(TABLE_METRICS)
        + ": those a table does not print go into a second table 'Other metrics' under it "
        "(RRE, RTE: over registered pairs only, lower is better; default: none)",
    )
    ap.add_argument(
        "--p-values",
        action="store_true",
        help="print p columns beside the gains (two-sided, unadjusted; Holm-adjusted one-sided "
        "where the table judges claims)",
    )
    ap.add_argument(
        "--all-rows",
        action="store_true",
        help="every row of the paper's tables (default: the rows the parent's command asked "
        "for, and every row with runs)",
    )
    ap.add_argument(
        "--markdown",
        action="store_true",
        help="print the markdown the parent logs (default on a terminal: the narrow console form)",
    )
    ap.add_argument(
        "--outputs",
        help="paths.outputs of the runs (default: the main command's, $OCA_BENCH_ROOT/outputs "
        "or <checkout>/outputs)",
    )
    ap.add_argument(
        "--uri",
        help="tracking URI (default: $MLFLOW_TRACKING_URI, else sqlite:///<outputs>/mlflow.db)",
    )
    ap.add_argument("--out", metavar="DIR", help="also write the tables, plots and claims into DIR")
    ap.add_argument(
        "--log",
        action="store_true",
        help="log the rebuilt tables on the parent run read (and make them its description), "
        "replacing the earlier ones",
    )
    ap.add_argument(
        "--claims",
        action="store_true",
        help="summarise the paper's claims over every experiment in the store (verdicts, MDE, "
        "Benjamini-Hochberg q across them; with --out also claims.md|json|csv)",
    )
    ap.add_argument(
        "--power",
        action="store_true",
        help="for every printed gain of the parent's tables: the power of its test now and the "
        "seeds x pairs it needs for 80%% power, from the measured variance components",
    )
    ap.add_argument(
        "--n-boot", type=int, default=2000, help="kept for old scripts; the model resamples nothing"
    )
    args = ap.parse_args(argv)
    if not (args.claims or args.experiment or args.run_id):
        ap.error("--experiment or --run-id is required (or --claims)")
    if args.power and args.claims:
        ap.error("--power reads one parent run: give it --experiment or --run-id, not --claims")
    if args.power and (args.out or args.log):
        ap.error("--power only prints (no --out, no --log)")
    if (args.claims or args.power) and (args.metrics or args.p_values):
        ap.error("--metrics / --p-values choose what the tables print: not with --claims / --power")
    try:
        args.metrics = check_metrics(args.metrics, "--metrics")
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    # stderr carries our own lines only: no progress bar per downloaded artifact
    quiet = os.environ.get(PROGRESS_ENV)
    os.environ[PROGRESS_ENV] = "false"
    try:
        return _main(args)
    except StoreError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        if quiet is None:
            os.environ.pop(PROGRESS_ENV, None)
        else:
            os.environ[PROGRESS_ENV] = quiet


def _main(args) -> int:
    where = locate(args.experiment, args.outputs, args.uri)
    uri = where["uri"]
    client = open_store(uri)
    if args.claims:
        return _claims(uri, args.out)
    if args.run_id:
        try:
            run = client.get_run(args.run_id)
        except Exception as e:  # noqa: BLE001 - MLflow's "not found"
            raise StoreError(f"no run {args.run_id!r} in {uri}: {e}".splitlines()[0]) from None
        exp = client.get_experiment(run.info.experiment_id)
        if where["experiment"] not in (None, exp.name):
            raise StoreError(
                f"run {args.run_id} belongs to experiment {exp.name!r}, not {where['experiment']!r}"
            )
        if where["experiment"] is None:
            where = {**locate(exp.name, args.outputs, args.uri), "uri": uri}
        reader = ExperimentReader(client, uri, exp)
    else:
        reader = open_experiment(client, uri, where["experiment"])
        run = pick_parent(reader)
    parent = run.info.run_id
    runs = cell_runs(reader, parent)
    names, specs, notes = derived.resolve_tables(_table_names(args.tables, run, where, runs), runs)
    with paper_mod.extra_tables(specs):
        return _print_tables(args, run, reader, names, runs, notes)


def _print_tables(args, run, reader, names: list[str], runs: pd.DataFrame, notes) -> int:
    parent = run.info.run_id
    print(_describe(run, reader, names), file=sys.stderr)
    if args.power:
        print(power_text(reader, parent, names, runs), end="")
        return 0
    # a terminal gets the narrow console form; a pipe or file (or --markdown) the markdown
    consoles = [] if sys.stdout.isatty() and not args.markdown else None
    with tempfile.TemporaryDirectory() as tmp:
        plots = bool(args.out or args.log)
        texts = build_tables(
            reader,
            parent,
            names,
            tmp,
            n_boot=args.n_boot,
            plots=plots,
            runs=runs,
            metrics=args.metrics,
            p_values=args.p_values,
            consoles=consoles,
            all_rows=args.all_rows,
        )
        if args.out:
            shutil.copytree(tmp, args.out, dirs_exist_ok=True)
            print(f"wrote the tables into {Path(args.out).resolve()}", file=sys.stderr)
        if args.log:
            log_tables(reader, parent, tmp, names)
            text = parent_description("\n".join(texts))  # as the main command leaves it
            reader.set_description(parent, text)
            print(f"logged the tables on parent run {parent}", file=sys.stderr)
    print("\n".join((texts if consoles is None else consoles) + list(notes)))
    return 0


def _claims(uri: str, out: str | None) -> int:
    """``--claims``: every claim of the store with verdict, MDE and Benjamini-Hochberg q
    (:func:`oca_bench.report.claims.summary_text`), printed; with ``--out DIR`` also written as
    ``DIR/claims.md``, ``DIR/claims.json`` and ``DIR/claims.csv`` (one row per claim, ``q``
    among its columns)."""
    items, sources = claims_mod.store_claims(uri)
    text = claims_mod.summary_text(items, sources)
    print(text)
    if out and items:
        import json

        folder = Path(out)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "claims.md").write_text(text)
        (folder / "claims.json").write_text(json.dumps(items, indent=2))
        pd.DataFrame(items).to_csv(folder / "claims.csv", index=False)
        print(f"wrote the claims into {folder.resolve()}", file=sys.stderr)
    return 0


def _table_names(given: str | None, run, where: dict, runs: pd.DataFrame) -> list[str]:
    """``--tables``, else what the parent's tables were built as (tag ``oca_bench.tables``),
    else the experiment's ``experiment.tables``, else the tables of the paper experiment of
    that name, else the ablation tables the runs sweep (:func:`swept_tables`)."""
    known = paper_mod.list_paper_tables()
    tag = run.data.tags.get(TAG + "tables")
    name = where["experiment"]
    if given:
        names, what = [n.strip() for n in given.split(",") if n.strip()], "--tables"
    elif tag:
        names, what = tag.split(","), f"tag {TAG}tables of run {run.info.run_id}"
    elif where["tables"]:
        names, what = where["tables"], f"experiment.tables of {name}"
    elif name in paper_mod.EXPERIMENTS:
        names, what = paper_mod.paper_tables_for(name), name
    else:
        names, what = swept_tables(runs), name
    if not names:
        raise StoreError(
            f"parent run {run.info.run_id} of {name!r} lists no tables and its runs sweep no "
            f"ablation parameter; name them with --tables (known: {', '.join(known)})"
        )
    bad = [n for n in names if n not in known and not derived.is_derived_name(n)]
    if bad:
        raise StoreError(f"{what}: unknown table(s) {', '.join(bad)} (known: {', '.join(known)})")
    return names


# ---------------------------------------------------------------------------- --power

POWER_HEAD = (
    "claim",
    "printed gain",
    "our gain",
    "se",
    "S",
    "clusters",
    "pairs",
    "power now",
    "seeds x pairs for 80%",
)


def _cell_stack(sel: pd.DataFrame, cell: tuple[str, str], records: dict, metrics) -> dict | str:
    """The per-pair values of one (baseline, variant) cell of a job's runs
    (``tables._stack``'s dict), or why there are none ("missing", "failed", "no records")."""
    b, v = cell
    mine = sel[(sel["baseline"] == b) & (sel["variant"] == v)] if not sel.empty else sel
    if mine.empty:
        return "missing"
    ok = mine[mine["status"] == "FINISHED"]
    if len(ok) < len(mine) or ok.empty:
        return "failed"
    stack = tables_mod._stack(ok, records, metrics)
    return "no records" if stack is None else stack


def _at_value(sel: pd.DataFrame, config_key: str, value) -> pd.DataFrame:
    """The runs of ``sel`` at swept value ``value`` of ``config_key`` (an ablation's row)."""
    key = f"param:{config_key}"
    if sel.empty or key not in sel:
        return sel.iloc[0:0]
    return sel[pd.to_numeric(sel[key], errors="coerce") == float(value)]


def power_rows(name: str, runs: pd.DataFrame, records: dict) -> list[dict]:
    """One dict per printed gain (an ablation's: per trend, between its two swept rows) of table
    ``name`` and job (:func:`oca_bench.report.tables.table_jobs`):
    {"claim", "paper_gain", "status" ("ok" or why not), and with "ok" the
    :func:`oca_bench.report.stats.variance_components` of the gain on the cells' common seeds and
    pairs (``comp``), "power" (the measured design's, at the printed gain) and the
    :func:`oca_bench.report.power.plan` rows (``plan``)}. Cells are picked as the tables pick them:
    the table's target, FINISHED runs of the job, the gain over the row's reference."""
    spec = paper_mod.load_paper_table(name)
    param = spec.get("param")
    printed = {} if param else claims_mod.printed_gains(spec)
    trends = spec.get("trend_claims") or [] if param else []
    if not printed and not trends:
        return []
    metrics = list(
        dict.fromkeys([m["name"] for m in spec["metrics"]] + list(tables_mod.STAT_METRICS))
    )
    groups = tables_mod.table_jobs(name, runs) if not runs.empty else []
    out = []
    for label, sub in groups or [("", pd.DataFrame())]:
        sel = sub
        if not sel.empty and spec.get("target") and "target" in sel:
            sel = sel[sel["target"] == spec["target"]]
        # (claim label, metric, printed gain, the runs of the reference and of the claimed cell,
        # the cells): a gain over the row's reference, or a trend between two swept rows
        todo = []
        for (b, v, m), paper_gain in printed.items():
            ref = paper_mod.gain_reference(spec, b, v)
            todo.append((paper_mod.method_label(b, v), m, paper_gain, sel, sel, ref, (b, v)))
        for t in trends:
            b, v = spec["rows"]["baselines"][0], spec["rows"]["variants"][0]
            at = [_at_value(sel, param["config_key"], t[k]) for k in ("from", "to")]
            what = f"{paper_mod.method_label(b, v)}, {param['name']} {t['from']} \u2192 {t['to']}"
            todo.append((what, t["metric"], float(t["gain_pct"]) / 100.0, *at, (b, v), (b, v)))
        for what, m, paper_gain, sel_ref, sel_cell, ref, cell in todo:
            claim = f"{spec['paper_label']}: {what} {m}"
            row = {"claim": claim + (f" ({label})" if len(groups) > 1 else ""), "metric": m}
            row["paper_gain"] = paper_gain
            cells = []
            if ref:
                cells = [
                    _cell_stack(x, c, records, metrics)
                    for x, c in ((sel_ref, ref), (sel_cell, cell))
                ]
            why = next((c for c in cells if isinstance(c, str)), None if cells else "no reference")
            pair = None if why else tables_mod._paired(cells[0], cells[1], m)
            if pair is None:
                out.append({**row, "status": why or "nothing in common"})
                continue
            comp = stats.variance_components(*pair)
            now = power_mod.power(comp, paper_gain, comp["seeds"], comp["clusters"])
            plan = power_mod.plan(comp, paper_gain)
            out.append({**row, "status": "ok", "comp": comp, "power": now, "plan": plan})
    return out


def _power_line(r: dict) -> str:
    """One row of :func:`power_text`'s table."""
    dash = stats.DASH
    cells = [r["claim"], stats.format_number(r["paper_gain"], plus=True)]
    if r["status"] != "ok":
        return "| " + " | ".join(cells + [r["status"]] + [dash] * 6) + " |"
    c = r["comp"]
    se = dash if stats.is_missing(c["se"]) else f"{c['se']:.3f}"
    pw = dash if stats.is_missing(r["power"]) else f"{100 * r['power']:.0f}%"
    cells += [stats.format_number(c["gain"], plus=True), se, str(c["seeds"]), str(c["clusters"])]
    cells += [str(c["pairs"]), pw, power_mod.needed_label(r["plan"])]
    return "| " + " | ".join(cells) + " |"


def power_text(reader, parent: str, names: list[str], runs: pd.DataFrame) -> str:
    """``--power``: a markdown table per table with printed gains (:func:`power_rows`), one
    row per printed gain, and what the numbers mean; a line saying so where no table has a
    printed gain."""
    records = tables_mod.load_records(reader, runs["run_id"].unique()) if not runs.empty else {}
    parts, one_seed = [], False
    for name in names:
        rows = power_rows(name, runs, records)
        if not rows:
            continue
        one_seed |= any(r["status"] == "ok" and r["comp"]["seeds"] == 1 for r in rows)
        label = paper_mod.load_paper_table(name)["paper_label"]
        lines = [f"### Power to detect the printed gains: {label} ({name}), run {parent}", ""]
        lines += ["| " + " | ".join(POWER_HEAD) + " |", "|" + "---|" * len(POWER_HEAD)]
        lines += [_power_line(r) for r in rows]
        parts.append("\n".join(lines) + "\n")
    if not parts:
        return f"no printed gains in table(s) {', '.join(names)}: nothing to plan\n"
    seeds = ", ".join(str(s) for s in power_mod.SEEDS if s >= 2)
    lo, hi = min(power_mod.SCALES), max(power_mod.SCALES)
    notes = [
        "Power: of the tables' two-sided 5% test (crossed seed x fragment model, Satterthwaite "
        "t) to detect the printed gain, simulated from the gain's measured variance components "
        "(seed, fragment cluster, seed x cluster). Seeds x pairs for 80%: per seed count of the "
        f"grid ({seeds} seeds; {lo:g} to {hi:g} times the pairs, in fragments of the same size "
        "and scenes), the fewest pairs reaching 80% power, more seeds only where they need "
        'fewer pairs; ">" the grid\'s largest design where none does.'
    ]
    if one_seed:
        notes.append(
            "S = 1: one trained model, training variance not included: its seed variance "
            "cannot be measured, so it plans one-seed designs for that model only; plan seeds "
            "from a run with several."
        )
    return "\n".join(parts) + "\n" + "\n\n".join(notes) + "\n"
