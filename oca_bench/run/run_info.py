"""What a parent run says about itself: its description, its params, the values a job swept.

- ``experiment_description(cfg, sweep=None) -> str``: the MLflow experiment's description (the
  paper tables it regenerates, what it runs, a sweep's grid).
- ``parent_settings(cfg) -> dict``: the main resolved settings, as the parent run's params.
- ``swept_values(cfg, overrides, swept_keys) -> ((key, value), ...)``: the swept values of one
  job of a sweep (they go into run names, never into keys).
- ``finish_parent(tracker, parent, text, end=True) -> str``: the regenerated table as the parent's
  description; ends the run; returns the closing lines the console prints, after a warning
  naming the evaluation runs without ``records/pairs.json`` (:func:`missing_records`).
- ``publish_tables(tracker, parent, tables, end=True, metrics=(), p_values=False) -> str``:
  regenerate, print and :func:`finish_parent`: how every parent run ends (experiment, sweep,
  evaluate); ``table_options(cfg)``: its ``metrics`` / ``p_values`` from ``tracking.table_metrics``
  / ``tracking.table_p_values``.
"""

from __future__ import annotations

import logging

from omegaconf import DictConfig

from oca_bench.config.options import load_option
from oca_bench.run.chain import OCA_KEYS
from oca_bench.tracking.console import (
    EVAL_VIEW_ID,
    EVAL_VIEW_NAME,
    eval_view_state,
    parent_description,
    runs_view_url,
    where_to_look,
)
from oca_bench.tracking.tracker import TAG, Tracker

log = logging.getLogger(__name__)


RECORDS = "records/pairs.json"  # an evaluation run's per-pair records, every table number's source


def missing_records(tracker: Tracker, parent: str, runs=None) -> str:
    """A warning naming the parent's FINISHED evaluation runs that have no
    ``records/pairs.json`` (lost, or at a place the store no longer reaches): their cells have
    no pairs, intervals or verdicts. "" when every one has its records. ``runs``: the parent's
    :func:`~oca_bench.report.tables.cell_runs`, where the caller has just read them."""
    from oca_bench.report.tables import cell_runs

    if runs is None:
        runs = cell_runs(tracker, parent)
    if runs.empty:
        return ""
    done = list(runs.loc[runs["status"] == "FINISHED", "run_id"])
    lost = sorted(tracker.runs_without(done, RECORDS))
    if not lost:
        return ""
    return (
        f"warning: {len(lost)} evaluation run(s) have no {RECORDS}, so their cells have no "
        f"pairs, intervals or verdicts: {', '.join(lost)}"
    )


def finish_parent(tracker: Tracker, parent: str, text: str, end: bool = True, runs=None) -> str:
    """Close a parent run once its tables are built: its description is their markdown
    (``text``, what the run prints) after its measured rows at a glance
    (:func:`oca_bench.tracking.console.parent_description`), the experiment's view of the
    evaluation runs is saved and its URL tagged ``oca_bench.runs_url``; ``end``: the run ends
    FINISHED. Returns what the run prints last
    (:func:`oca_bench.tracking.console.where_to_look`), after a warning naming the evaluation
    runs whose records are missing (:func:`missing_records`; also logged and in the
    description): a table whose cells lost their records never prints silently. ``runs``:
    :func:`missing_records`'."""
    if not text:
        text = "No paper table regenerated (`experiment.tables` is empty): see the evaluation runs."
    lost = missing_records(tracker, parent, runs)
    if lost:
        log.warning("parent run %s: %s", parent, lost)
        text = f"{text}\n\n**{lost}**"
    tracker.set_description(parent, parent_description(text))  # the measured rows first
    tracker.save_view(EVAL_VIEW_ID, EVAL_VIEW_NAME, eval_view_state())
    url = runs_view_url(tracker.experiment_id)
    tracker.client.set_tag(parent, TAG + "runs_url", url)
    if end:
        tracker.end_run(parent, "FINISHED")
    where = where_to_look(tracker.uri, tracker.experiment_name, tracker.experiment_id, parent, url)
    return f"{lost}\n{where}" if lost else where


def table_options(cfg: DictConfig) -> dict:
    """``publish_tables``' options from the config: the printed extras ``metrics``
    (``tracking.table_metrics``, the "Other metrics" table) and ``p_values``
    (``tracking.table_p_values``), and ``plots`` (``tracking.table_plots``); the defaults
    where the config has no such keys."""
    from omegaconf import OmegaConf

    metrics = OmegaConf.select(cfg, "tracking.table_metrics", default=None) or []
    p_values = OmegaConf.select(cfg, "tracking.table_p_values", default=False)
    plots = OmegaConf.select(cfg, "tracking.table_plots", default=True)
    return {"metrics": [str(m) for m in metrics], "p_values": bool(p_values), "plots": bool(plots)}


def publish_tables(
    tracker: Tracker,
    parent: str,
    tables,
    end: bool = True,
    metrics=(),
    p_values: bool = False,
    summary=None,
    plots: bool = True,
) -> str:
    """The end of a parent run, for the experiment, the sweep and the evaluate command alike:
    regenerate ``tables`` from its runs' records, print them, then :func:`finish_parent`
    (``end``: the run ends FINISHED) and print where to look. Returns the tables' markdown
    ("" when none was regenerated). ``metrics`` / ``p_values``: the printed extras
    (:func:`oca_bench.report.render.to_markdown`; :func:`table_options`). ``summary``: a
    callable returning a line printed just before where to look (the command's summary with
    its wall time, measured then). ``plots``: the tables' plots too."""
    # the report layer: only when tables are built
    from oca_bench.report.tables import cell_runs, regenerate

    shown: list[str] = []  # the console form of each table (narrow); the markdown is logged
    runs = cell_runs(tracker, parent)  # read once: the tables and the records check use them
    text = regenerate(
        tracker,
        parent,
        list(tables),
        metrics=metrics,
        p_values=p_values,
        consoles=shown,
        plots=plots,
        runs=runs,
    )
    if text:
        print("\n".join(shown))
    where = finish_parent(tracker, parent, text, end=end, runs=runs)
    if summary is not None:
        print(summary())
    print(where)
    return text


def swept_values(cfg: DictConfig, overrides, swept_keys) -> tuple[tuple[str, str], ...]:
    """What sets this job's runs apart, ``((key, value), ...)``: the job's values of the keys
    its sweep varies (``overrides``: :func:`oca_bench.tracking.names.parse_overrides` of the job's),
    then the OCA settings that differ from ``conf/oca/default.yaml``."""
    out = {k: v for k, v, _ in overrides if k in set(swept_keys)}
    default = load_option("oca", "default")
    for k in OCA_KEYS:
        key = f"oca.{k}"
        if key not in out and k in default and cfg.oca.get(k) != default[k]:
            out[key] = str(cfg.oca.get(k))
    return tuple(out.items())


def parent_settings(cfg: DictConfig) -> dict:
    """The main resolved settings of an invocation, as a parent run's params: scale, recipe,
    protocol, seed(s), source, baselines, variants, targets, tables, ``oca.<k>``."""
    exp = cfg.experiment
    seeds = exp.get("seeds") or [cfg.seed]
    out = {
        "scale": cfg.scale.get("name"),
        "recipe": cfg.get("recipe"),
        "protocol": exp.get("protocol"),
        "seed": cfg.get("seed"),
        "seeds": ",".join(str(s) for s in seeds),
        "source": cfg.get("source", {}).get("dataset"),  # which dataset; source_format: its reader
        "source_format": cfg.get("source", {}).get("format"),
        "baselines": ",".join(exp.get("baselines") or []),
        "variants": ",".join(exp.get("variants") or []),
        "targets": ",".join(exp.get("targets") or []),
        "tables": ",".join(exp.get("tables") or []),
        **{f"oca.{k}": cfg.oca.get(k) for k in OCA_KEYS},
    }
    return {k: v for k, v in out.items() if v is not None}


def _read_as(data, default: str | None = None) -> str | None:
    """A data config as the description names it: its dataset (``seven_scenes``), with its
    format where that is not the dataset's own reader (``seven_scenes (matr_pkl)``)."""
    dataset, fmt = data.get("dataset", default), data.get("format")
    return f"{dataset} ({fmt})" if fmt and dataset != fmt else dataset


def experiment_description(cfg: DictConfig, sweep: dict | None = None) -> str:
    """The MLflow experiment's description (markdown): the caption of each paper table it
    regenerates (``experiments/<table>.yaml``), then what it runs: protocol, source and
    targets, baselines, variants, the sweep (``sweep``: key -> values; default: the config's
    ``hydra.sweeper.params`` where there are any) and the command."""
    from oca_bench.report import paper

    exp = cfg.experiment
    name = str(exp.name)
    if sweep is None:
        hydra = cfg.get("hydra") if "hydra" in cfg else None
        grid = (hydra.get("sweeper") or {}).get("params") if hydra is not None else None
        sweep = {str(k): str(v) for k, v in (grid or {}).items()}
    lines = []
    # a sweep by hand of an experiment without tables: those of the parameters it sweeps
    for t in exp.get("tables") or paper.tables_sweeping(sweep):
        spec = paper.load_paper_table(str(t))
        lines.append(f"**{spec['paper_label']}** ({t}): {spec['caption']}")
    if not lines:
        lines.append(f"**{name}**: no table of the paper (`experiment.tables` is empty).")
    source = _read_as(cfg.get("source") or {})
    nodes = cfg.get("targets") or {}
    targets = [
        source if t == "source" else _read_as(nodes.get(t) or {}, str(t))
        for t in exp.get("targets") or []
    ]
    labels = ", ".join(paper.baseline_label(str(b), str(b)) for b in exp.get("baselines") or [])
    variants = ", ".join("X" + paper.variant_suffix(str(v)) for v in exp.variants)
    lines += [
        "",
        f"- protocol: {exp.protocol}; trained on {source}, tested on {', '.join(targets)}",
        f"- baselines: {labels}",
        f"- variants: {variants}",
    ]
    if exp.get("cells"):
        cells = [str(c).split("/", 1) for c in exp.cells]
        lines.append("- cells: " + ", ".join(paper.method_label(b, v, b) for b, v in cells))
    if sweep:
        lines.append("- sweep: " + "; ".join(f"{k} over {v}" for k, v in sweep.items()))
    lines += [
        f"- command: `python -m oca_bench +experiment={name}`",
        "- runs: one parent per invocation or sweep (`oca_bench.kind = table`, the tables in its "
        "description), its `train` and `eval` children",
    ]
    return "\n".join(lines)
