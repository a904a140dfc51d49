"""The OCA paper's published numbers, as data.

Every table of the OCA paper (An et al., "OCA: ODE-Driven Cross-Attention for Image-to-Point-Cloud
Registration") is one YAML file `experiments/<name>.yaml`
at the repository root. A file says which oca_bench experiment regenerates the table, with which
command, protocol, source and target datasets, which metric columns it has (unit, direction) and
the published cells, copied as printed (IR / RR are fractions in [0, 1] in Tables 1-12 and
percent in Table 13: see each file's `units`).

    list_paper_tables() -> ["ablation_T", ..., "zero_shot"]
    load_paper_table("zero_shot") -> dict        # the validated YAML content
    paper_values("zero_shot") -> pandas.DataFrame  # long format, one row per published number
    paper_tables_for("fine_tuning") -> ["fine_tuning_rgbd_v2", "fine_tuning_scannet", ...]

A table file (keys; `?` = optional):

    name            str, equal to the file stem
    caption         str, short
    paper_label     str, "Table 5" (a figure's printed numbers: "Fig. 8")
    tex_label?      str, the \\label in the tex
    experiment      one of EXPERIMENTS, or null when oca_bench does not regenerate the table
    command         str containing "+experiment=<experiment>", or null with experiment null
    alt_commands?   list of str
    protocol        standard | fine_tuning | zero_shot
    source, target  dataset names (oca_bench.data.names.DATASETS: which dataset, as the runs'
                    oca_bench.source / oca_bench.target tags, whatever format it was read in,
                    e.g. 2D3D-MATR's matr_pkl; or extra_names.datasets)
    metrics         list of {name (METRICS), unit, better: higher | lower, description?}
    units           {metric: unit}, the same units as `metrics`
    param?          {name, config_key, default, values}: the swept parameter of an ablation
    rows            {baselines: [...], variants: [...]}: the table's row keys
    cells?          ["baseline/variant", ...]: the table's rows where they are not the whole
                    baselines x variants grid (Table 6: Matr+OCA, Matr+Simple DDPM, ...,
                    Diff-Reg); a regenerated table then needs a record for each of these only
    gains_over?     {variant: reference variant}: the gains a built table reports (paired
                    intervals), default {oca: ref, zero_oca: ref}; a key and its value may
                    also be cells, "baseline/variant", for a gain across baselines on the
                    same test pairs (Table 6: {"diff_reg/base": "matr/oca"})
    published?      false: the paper prints no numbers for this table (values is []), e.g.
                    the design ablation of Sec. 4.2 that oca_bench adds; default true
    extra_names?    {baselines, variants, datasets}: names outside ours, only for tables with
                    experiment null (Top-I2P, Diff-Reg, GeoTransformer, 3DMatch, ...)
    values          list of records {baseline, variant, [<param name>], [scene], [method],
                    <metric>: number, ...}; scene absent = the paper's mean over scenes
    printed_gains?  list of {baseline, variant, metric, relative_to, gain_pct, [quote]}: the
                    paper's blue superscripts (percentage points over `relative_to`: a
                    variant, or a cell "baseline/variant"; the row's gains_over reference),
                    and the gains it claims without a superscript as the difference of its
                    printed values, rounded to 0.1 point, with `quote`, the words that claim
                    them (Tables 1-4's IR gains, Table 5's IR decreases, Table 6); one entry
                    per (baseline, variant, metric)
    argued_gains?   list of {baseline, variant, metric, relative_to, sign, quote}: a gain the
                    paper argues for in words without printing it (sign "+" or "-"; quote: its
                    words), judged like a printed one (Sec. 4.2's design choices)
    trend_claims?   an ablation's claims in words about its swept parameter (Tables 7-10:
                    "when T is increasing from 1 to 4 ... the inlier ratio drops"): a list of
                    {metric, from, to, gain_pct, quote}, the change of the table's row from
                    param value `from` to `to` (values of param.values), in points, the
                    difference of the printed values rounded to 0.1; at most one per
                    (to, metric); judged as a paired gain between the two rows
    ratio_claims?   claims that a cost is at most the printed one (Table 11: "only costs
                    6ms"): a list of {baseline, variant, metric, relative_to, ratio, bound,
                    quote}, the printed ratio metric(variant) / metric(relative_to) of the
                    same baseline, rounded to 0.001, bound "at_most"; for a metric with
                    better: lower
    notes?          str: ambiguities and typos of the paper

Any problem (unparsable YAML, a missing or unknown key, an unknown baseline / variant / dataset /
metric name, a missing grid cell, a non-numeric value) raises `PaperTableError` naming the file.
Baselines are checked against the adapter registry (`oca_bench.models.baselines`), variants
against the paper's four (VARIANTS) and the options of `conf/variant/`, datasets against
`oca_bench.data.names.DATASETS`. Derived from them, for reading:

    BASELINES        the baselines of the regenerated tables, in the paper's order
    BASELINE_LABELS  name -> label of every registered adapter (the paper's five first)
    DATASETS         the dataset names (seven_scenes, tum, scannet, rgbd_v2)
"""

from __future__ import annotations

import contextlib
import copy
import functools
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

import pandas as pd
import yaml
from pydantic import ConfigDict, Field, ValidationError, ValidationInfo, model_validator

from oca_bench import PAPER_DIR
from oca_bench.config.schema import (
    PROTOCOLS,
    Closed,
    Items,
    Num,
    Problem,
    choice,
    problem,
    usage_message,
)

VARIANTS = ("base", "ref", "oca", "zero_oca")
EXPERIMENTS = (
    "standard",
    "fine_tuning",
    "zero_shot",
    "ablation_T",
    "ablation_tau",
    "ablation_gamma",
    "ablation_omega",
    "runtime",
    "propagation_methods",
    "ablation_design",
    "failure_textureless",
)
METRICS = ("IR", "RR", "RRE", "RTE", "PIR", "FMR", "time_s")
DIRECTIONS = ("higher", "lower")
VARIANT_SUFFIXES = {"base": "", "ref": "+Ref", "oca": "+OCA", "zero_oca": "+Zero-OCA"}

REQUIRED_KEYS = (
    "name",
    "caption",
    "paper_label",
    "experiment",
    "command",
    "protocol",
    "source",
    "target",
    "metrics",
    "units",
    "rows",
    "values",
)
OPTIONAL_KEYS = (
    "tex_label",
    "alt_commands",
    "param",
    "extra_names",
    "printed_gains",
    "argued_gains",
    "notes",
    "cells",
    "gains_over",
    "published",
    "trend_claims",
    "ratio_claims",
)
GAINS_OVER = {"oca": "ref", "zero_oca": "ref"}  # the gains a table reports by default
PARAM_KEYS = ("name", "config_key", "default", "values")
EXTRA_NAME_KEYS = ("baselines", "variants", "datasets")
GAIN_KEYS = ("baseline", "variant", "metric", "relative_to", "gain_pct")
GAIN_OPTIONAL_KEYS = ("quote",)  # a printed gain read off the values: the words claiming it
ARGUED_KEYS = ("baseline", "variant", "metric", "relative_to", "sign", "quote")
SIGNS = {"+": 1.0, "-": -1.0}
TREND_KEYS = ("metric", "from", "to", "gain_pct", "quote")
RATIO_KEYS = ("baseline", "variant", "metric", "relative_to", "ratio", "bound", "quote")
BOUNDS = ("at_most",)
LONG_COLUMNS = [
    "baseline",
    "variant",
    "param",
    "scene",
    "metric",
    "value",
    "unit",
    "param_name",
    "method",
    "table",
    "paper_label",
    "experiment",
    "protocol",
    "source",
    "target",
]


class PaperTableError(ValueError):
    """A paper table file that cannot be read or does not validate (the message names the file)."""


def experiments_dir(root: str | Path | None = None) -> Path:
    """The folder holding the paper tables: `<root>/experiments` (default: the package's own)."""
    return PAPER_DIR if root is None else Path(root) / "experiments"


def list_paper_tables(root: str | Path | None = None) -> list[str]:
    """Names (file stems) of all `experiments/*.yaml`, sorted."""
    return sorted(p.stem for p in experiments_dir(root).glob("*.yaml"))


def table_path(name: str, root: str | Path | None = None) -> Path:
    """Path of the table file `name`; FileNotFoundError listing the known tables if absent."""
    path = experiments_dir(root) / f"{name}.yaml"
    if not path.is_file():
        raise FileNotFoundError(
            f"no paper table {name!r}: {path} does not exist "
            f"(known: {', '.join(list_paper_tables(root)) or 'none'})"
        )
    return path


_EXTRA_TABLES: dict[str, dict] = {}  # name -> a validated table spec built at run time


@contextlib.contextmanager
def extra_tables(specs: dict[str, dict]) -> Iterator[None]:
    """Within the block, :func:`load_paper_table` (and so the tables, claims and
    ``paper/<metric>`` built from it) also knows the table specs ``specs`` (name -> spec, each
    validated here like a file; no file is written): ``python -m oca_bench.evaluate``'s table
    of the cells it evaluated."""
    checked = {n: validate_paper_table(s, where=f"<table {n}>", stem=n) for n, s in specs.items()}
    before = dict(_EXTRA_TABLES)
    _EXTRA_TABLES.update(checked)
    try:
        yield
    finally:
        _EXTRA_TABLES.clear()
        _EXTRA_TABLES.update(before)


def load_paper_table(name: str, root: str | Path | None = None) -> dict:
    """Read and validate `experiments/<name>.yaml`; returns its content as a dict (a spec of
    :func:`extra_tables`, where one of that name is active and ``root`` is not given)."""
    if root is None and name in _EXTRA_TABLES:
        return copy.deepcopy(_EXTRA_TABLES[name])
    path = table_path(name, root)
    stat = path.stat()
    return copy.deepcopy(_read_paper_table(str(path), stat.st_mtime_ns, stat.st_size))


@functools.lru_cache(maxsize=256)
def _read_paper_table(path: str, mtime_ns: int, size: int) -> dict:
    """The validated content of the table file ``path``; cached per file version (path, mtime,
    size), so an edited file is read again. Callers get a deep copy: the cache is never mutated."""
    del mtime_ns, size  # the cache key only
    try:
        table = yaml.safe_load(Path(path).read_text())
    except yaml.YAMLError as err:
        raise PaperTableError(f"{path}: malformed YAML: {err}") from err
    return validate_paper_table(table, where=path, stem=Path(path).stem)


def paper_tables_for(experiment: str, root: str | Path | None = None) -> list[str]:
    """Names of the tables regenerated by `experiment` (e.g. fine_tuning -> its 3 tables)."""
    if experiment not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {experiment!r} (known: {', '.join(EXPERIMENTS)})")
    return [
        name
        for name in list_paper_tables(root)
        if load_paper_table(name, root)["experiment"] == experiment
    ]


def tables_sweeping(keys, root: str | Path | None = None) -> list[str]:
    """Names of the ablation tables whose swept parameter (``param.config_key``, e.g.
    ``oca.T`` -> ``ablation_T``) is one of ``keys``: the tables a sweep by hand over those keys
    regenerates."""
    keys = set(keys)
    return [
        name
        for name in list_paper_tables(root)
        if ((load_paper_table(name, root).get("param") or {}).get("config_key")) in keys
    ]


def baseline_label(baseline: str, default: str | None = None) -> str:
    """A baseline's label, from its adapter class ("ldf_i2p" -> "LDF-I2P (proxy)"); for a name
    no adapter is registered under, ``default`` or the name itself."""
    from oca_bench.models.baselines import adapter_class

    try:
        return adapter_class(baseline).label
    except KeyError:
        return default or baseline


def variant_suffix(variant: str) -> str:
    """A variant's row suffix: the paper's four (VARIANT_SUFFIXES), else its
    ``conf/variant/<name>.yaml`` ``suffix``, else ``+<name>``."""
    if variant in VARIANT_SUFFIXES:
        return VARIANT_SUFFIXES[variant]
    from oca_bench.config.options import load_option
    from oca_bench.util.errors import UsageError

    try:
        return str(load_option("variant", variant).get("suffix", f"+{variant}"))
    except UsageError:
        return f"+{variant}"


def method_label(baseline: str, variant: str, default: str | None = None) -> str:
    """A table row's label, e.g. ("flow_i2p", "zero_oca") -> "Flow-I2P+Zero-OCA"."""
    return baseline_label(baseline, default) + variant_suffix(variant)


def table_cells(table: dict) -> list[tuple[str, str]]:
    """A table's (baseline, variant) rows: its ``cells``, else baselines x variants."""
    if table.get("cells"):
        return [tuple(c.split("/", 1)) for c in table["cells"]]
    return [(b, v) for b in table["rows"]["baselines"] for v in table["rows"]["variants"]]


def gains_over(table: dict) -> dict[str, str]:
    """variant (or cell) -> the variant (or cell) its gain is measured over (``gains_over``,
    default GAINS_OVER)."""
    return dict(table.get("gains_over") or GAINS_OVER)


def gain_reference_name(table: dict, baseline: str, variant: str) -> str | None:
    """The ``gains_over`` entry of a row: its cell's (``"baseline/variant"``) else its
    variant's; None where the row reports no gain."""
    over = gains_over(table)
    return over.get(f"{baseline}/{variant}", over.get(variant))


def gain_reference(table: dict, baseline: str, variant: str) -> tuple[str, str] | None:
    """(baseline, variant) of the row a row's gain is over (:func:`gain_reference_name`; a
    variant names a row of the same baseline), or None."""
    ref = gain_reference_name(table, baseline, variant)
    if ref is None:
        return None
    b, sep, v = ref.partition("/")
    return (b, v) if sep else (baseline, ref)


def reference_label(ref: str) -> str:
    """How a table names a gains_over reference: a variant by its suffix ("Ref", "OCA"), a
    cell by its row label ("Matr+OCA")."""
    b, sep, v = ref.partition("/")
    return method_label(b, v, b) if sep else (variant_suffix(ref).lstrip("+") or ref)


@functools.cache
def _paper_baselines() -> tuple[str, ...]:
    """The baselines of the regenerated tables, in the paper's order (as its tables list them,
    Table 1 first)."""
    tables = [load_paper_table(name) for name in list_paper_tables()]
    tables = [t for t in tables if t["experiment"] is not None]
    tables.sort(key=lambda t: int("".join(c for c in t["paper_label"] if c.isdigit()) or 0))
    names: dict[str, None] = {}
    for table in tables:
        names.update(dict.fromkeys(table["rows"]["baselines"]))
    return tuple(names)


def _registered_variants() -> tuple[str, ...]:
    from oca_bench.config.options import available

    return tuple(available("variant"))


def _registered_baselines() -> tuple[str, ...]:
    from oca_bench.models.baselines import available_adapters

    return tuple(available_adapters())


def _datasets() -> tuple[str, ...]:
    from oca_bench.data.names import DATASETS

    return tuple(DATASETS)


def __getattr__(name: str):
    """``BASELINES``, ``BASELINE_LABELS`` and ``DATASETS``, derived on first use (they import the
    adapters and the readers)."""
    if name == "BASELINES":
        return _paper_baselines()
    if name == "BASELINE_LABELS":
        paper = _paper_baselines()
        names = list(paper) + [b for b in _registered_baselines() if b not in paper]
        return {b: baseline_label(b) for b in names}
    if name == "DATASETS":
        return _datasets()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def paper_values(name: str, root: str | Path | None = None, as_fraction: bool = False):
    """The published numbers of table `name` in long format.

    Returns a pandas.DataFrame, one row per number, columns `LONG_COLUMNS`: baseline, variant,
    param (the swept value, None outside ablations), scene (None = mean over scenes), metric,
    value, unit, param_name, method (the record's own `method`, else our row label:
    :func:`method_label`), table, paper_label, experiment,
    protocol, source, target. `as_fraction=True` divides percent values by 100 (unit fraction).
    """
    table = load_paper_table(name, root)
    param = table.get("param")
    param_name = param["name"] if param else None
    units = table["units"]
    rows = []
    for record in table["values"]:
        for metric in (m["name"] for m in table["metrics"]):
            if metric not in record:
                continue
            value, unit = float(record[metric]), units[metric]
            if as_fraction and unit == "percent":
                value, unit = value / 100.0, "fraction"
            rows.append(
                {
                    "baseline": record["baseline"],
                    "variant": record["variant"],
                    "param": record.get(param_name) if param_name else None,
                    "scene": record.get("scene"),
                    "metric": metric,
                    "value": value,
                    "unit": unit,
                    "param_name": param_name,
                    "method": record.get("method")
                    or method_label(record["baseline"], record["variant"]),
                    "table": table["name"],
                    "paper_label": table["paper_label"],
                    "experiment": table["experiment"],
                    "protocol": table["protocol"],
                    "source": table["source"],
                    "target": table["target"],
                }
            )
    return pd.DataFrame(rows, columns=LONG_COLUMNS)


# ----------------------------------------------------------------------------- validation


def _fail(where: str, message: str) -> None:
    """A cross-field problem of a table file (``where``: the file, prefixed by
    :func:`validate_paper_table`)."""
    raise Problem("", None, message, show_value=False)


def _check_name(where: str, what: str, value: Any, allowed: tuple | list | set) -> None:
    if value not in allowed:
        _fail(where, f"unknown {what} {value!r} (known: {', '.join(map(str, allowed))})")


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _str_list(where: str, key: str, value: Any) -> list[str]:
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        _fail(where, f"{key} must be a non-empty list of strings, got {value!r}")
    if len(set(value)) != len(value):
        _fail(where, f"{key} has duplicates: {value!r}")
    return value


# ---------------------------------------------------------------------------- the table model


def _blank(value: str) -> str | None:
    return "a blank string; expected a non-empty string" if not value.strip() else None


Text = Annotated[str, problem(_blank)]  # a non-empty string
Names = Items(str, min_items=1)


class _Entry(Closed):
    model_config = ConfigDict(extra="forbid")


class MetricModel(Closed):
    """An item of ``metrics``."""

    model_config = ConfigDict(extra="allow")
    name: choice(METRICS)
    unit: str
    better: choice(DIRECTIONS)
    description: str = None


class ParamModel(_Entry):
    """``param``: the swept parameter of an ablation."""

    name: str
    config_key: str | None
    default: Any
    values: list[Num()]


class RowsModel(_Entry):
    """``rows``: the table's row keys."""

    baselines: Names
    variants: Names


class ExtraNamesModel(_Entry):
    """``extra_names``: names outside ours (tables oca_bench does not regenerate)."""

    baselines: Names = None
    variants: Names = None
    datasets: Names = None


class PrintedGainModel(_Entry):
    """An item of ``printed_gains``."""

    baseline: str
    variant: str
    metric: str
    relative_to: str
    gain_pct: Num()
    quote: Text = None


class ArguedGainModel(_Entry):
    """An item of ``argued_gains``."""

    baseline: str
    variant: str
    metric: str
    relative_to: str
    sign: choice(SIGNS)
    quote: Text


class TrendModel(_Entry):
    """An item of ``trend_claims``."""

    metric: str
    from_: Num() = Field(alias="from")
    to: Num()
    gain_pct: Num()
    quote: Text


class RatioModel(_Entry):
    """An item of ``ratio_claims``."""

    baseline: str
    variant: str
    metric: str
    relative_to: str
    ratio: Num(gt=0)
    bound: choice(BOUNDS)
    quote: Text


class PaperTableModel(_Entry):
    """A table file ``experiments/<name>.yaml`` (the module docstring); the checks across its
    keys (names, the grid, the claims against the printed values) are its model validator."""

    name: Text
    caption: Text
    paper_label: Text
    tex_label: str = None
    experiment: choice(EXPERIMENTS) | None
    command: str | None
    alt_commands: list[str] = None
    protocol: choice(PROTOCOLS)
    source: str
    target: str
    metrics: Items(MetricModel, min_items=1)
    units: dict[str, str]
    param: ParamModel | None = None
    rows: RowsModel
    cells: list[str] | None = None
    gains_over: dict[str, str] | None = None
    published: bool = True
    extra_names: ExtraNamesModel | None = None
    values: list[dict[str, Any]]
    printed_gains: list[PrintedGainModel] | None = None
    argued_gains: list[ArguedGainModel] | None = None
    trend_claims: list[TrendModel] | None = None
    ratio_claims: list[RatioModel] | None = None
    notes: str = None

    @model_validator(mode="after")
    def _across_keys(self, info: ValidationInfo) -> PaperTableModel:
        ctx = info.context or {}
        _check_table(ctx["table"], ctx.get("stem"))
        return self


def validate_paper_table(table: Any, where: str = "<table>", stem: str | None = None) -> dict:
    """Check a parsed table file against :class:`PaperTableModel` (see the module docstring);
    returns it or raises PaperTableError whose message starts with `where` (the file path)."""
    if not isinstance(table, dict):
        raise PaperTableError(f"{where}: top level must be a mapping, got {type(table).__name__}")
    try:
        PaperTableModel.model_validate(table, strict=True, context={"table": table, "stem": stem})
    except ValidationError as e:
        message = usage_message(e, PaperTableModel, table)
        raise PaperTableError(f"{where}: {message}") from None
    return table


def _check_table(table: dict, stem: str | None) -> None:
    """The checks across a table's keys (its shapes are the model's)."""
    where = ""
    if stem is not None and table["name"] != stem:
        _fail(where, f"name {table['name']!r} differs from the file name {stem!r}")
    # experiment, command, extra names
    experiment = table["experiment"]
    if experiment is not None:
        command = table["command"]
        if command is None or f"+experiment={experiment}" not in command.split():
            _fail(where, f"command must be a string with '+experiment={experiment}'")
    elif table["command"] is not None:
        _fail(where, "command must be null when experiment is null")
    extra = {k: v for k, v in (table.get("extra_names") or {}).items() if v is not None}
    if extra and experiment is not None:
        _fail(where, "extra_names is only allowed in tables that oca_bench does not regenerate")
    for key in extra:
        _str_list(where, f"extra_names.{key}", extra[key])
    baselines = _registered_baselines() + tuple(extra.get("baselines", ()))
    variants = VARIANTS + _registered_variants() + tuple(extra.get("variants", ()))
    datasets = _datasets() + tuple(extra.get("datasets", ()))

    _check_name(where, "source dataset", table["source"], datasets)
    _check_name(where, "target dataset", table["target"], datasets)

    # metrics and units
    metrics = table["metrics"]
    metric_names = [m["name"] for m in metrics]
    if len(set(metric_names)) != len(metric_names):
        _fail(where, f"duplicate metrics: {metric_names}")
    units = table["units"]
    expected_units = {m["name"]: m["unit"] for m in metrics}
    if units != expected_units:
        _fail(where, f"units {units!r} disagree with the metrics' units {expected_units!r}")

    # swept parameter
    param = table.get("param")
    param_name = None
    if param is not None:
        param_name = param["name"]
        if param_name in metric_names:
            _fail(where, f"param name {param_name!r} must be a string that is not a metric")
        if param["default"] is not None and param["default"] not in param["values"]:
            _fail(where, f"param default {param['default']!r} is not one of its values")

    # rows
    rows = table["rows"]
    for b in _str_list(where, "rows.baselines", rows["baselines"]):
        _check_name(where, "baseline in rows", b, baselines)
    for v in _str_list(where, "rows.variants", rows["variants"]):
        _check_name(where, "variant in rows", v, variants)

    cells = table.get("cells")
    if cells is not None:
        for c in _str_list(where, "cells", cells):
            b, _, v = c.partition("/")
            if b not in rows["baselines"] or v not in rows["variants"]:
                _fail(where, f"cells: {c!r} is not 'baseline/variant' of rows")
    grid = [f"{b}/{v}" for b, v in table_cells(table)]
    for v, ref in (table.get("gains_over") or {}).items():
        if "/" in v or "/" in ref:
            _check_name(where, "cell in gains_over", v, grid)
            _check_name(where, f"gains_over.{v}", ref, grid)
            continue
        _check_name(where, "variant in gains_over", v, rows["variants"])
        _check_name(where, f"gains_over.{v}", ref, rows["variants"])
    published = table.get("published", True)
    if not isinstance(published, bool):
        _fail(where, f"published must be true or false, got {published!r}")

    # values
    records = table["values"]
    if not published:
        if records != [] or table.get("printed_gains"):
            _fail(where, "published: false: values must be [] and printed_gains absent")
    elif not isinstance(records, list) or not records:
        _fail(where, "values must be a non-empty list of records")
    allowed_keys = {"baseline", "variant", "scene", "method", *metric_names}
    if param_name:
        allowed_keys.add(param_name)
    seen = set()
    for i, record in enumerate(records):
        at = f"values[{i}]"
        if not isinstance(record, dict):
            _fail(where, f"{at} must be a mapping, got {record!r}")
        for key in ("baseline", "variant") + ((param_name,) if param_name else ()):
            if key not in record:
                _fail(where, f"{at} is missing {key!r}")
        extra_keys = set(record) - allowed_keys
        if extra_keys:
            _fail(
                where,
                f"{at} has unknown key(s) {sorted(map(str, extra_keys))} "
                f"(metrics of this table: {', '.join(metric_names)})",
            )
        _check_name(where, f"{at} baseline", record["baseline"], rows["baselines"])
        _check_name(where, f"{at} variant", record["variant"], rows["variants"])
        if cells is not None and f"{record['baseline']}/{record['variant']}" not in cells:
            _fail(where, f"{at}: {record['baseline']}/{record['variant']} is not one of cells")
        if param_name and record[param_name] not in param["values"]:
            _fail(where, f"{at} {param_name}={record[param_name]!r} not in param values")
        present = [m for m in metric_names if m in record]
        if not present:
            _fail(where, f"{at} has no metric value")
        for m in present:
            if not _is_number(record[m]):
                _fail(where, f"{at} {m} must be a finite number, got {record[m]!r}")
        if "scene" in record and not isinstance(record["scene"], str):
            _fail(where, f"{at} scene must be a string")
        key = (record["baseline"], record["variant"], record.get(param_name), record.get("scene"))
        if key in seen:
            _fail(where, f"{at} duplicates the cell {key}")
        seen.add(key)

    # a regenerated table is a full grid: every baseline x variant (or each of its cells)
    # (x param value) appears
    if experiment is not None and published:
        have = {k[:3] for k in seen}
        for b, v in table_cells(table):
            for p in param["values"] if param_name else [None]:
                if (b, v, p) not in have:
                    suffix = f", {param_name}={p}" if param_name else ""
                    _fail(where, f"values has no record for {b}+{v}{suffix}")

    gains = [("printed_gains", GAIN_KEYS, g) for g in table.get("printed_gains") or []]
    gains += [("argued_gains", ARGUED_KEYS, g) for g in table.get("argued_gains") or []]
    counts: dict[str, int] = {}
    claimed: set[tuple] = set()
    for kind, keys, gain in gains:
        at = f"{kind}[{counts.setdefault(kind, 0)}]"
        counts[kind] += 1
        _check_gain_keys(where, at, kind, keys, gain)
        claim = (kind, *(str(gain[k]) for k in ("baseline", "variant", "metric")))
        if claim in claimed:
            _fail(where, f"{at} repeats the claim {'/'.join(claim[1:])} of {kind}")
        claimed.add(claim)
        _check_name(where, f"{at} baseline", gain["baseline"], rows["baselines"])
        _check_name(where, f"{at} variant", gain["variant"], rows["variants"])
        ref = gain_reference_name(table, gain["baseline"], gain["variant"])
        if gain["relative_to"] != ref:
            _fail(
                where,
                f"{at} relative_to: {gain['relative_to']!r} is not the row's gains_over "
                f"reference ({ref!r})",
            )
        _check_name(where, f"{at} metric", gain["metric"], metric_names)
        if kind == "argued_gains":
            if gain["sign"] not in SIGNS or not isinstance(gain["quote"], str):
                _fail(where, f"{at} sign must be '+' or '-' and quote a string")
        elif not _is_number(gain["gain_pct"]):
            _fail(where, f"{at} gain_pct must be a number")
    _check_trends(where, table, param, metric_names)
    _check_ratios(where, table, metric_names)
    if "notes" in table and not isinstance(table["notes"], str):
        _fail(where, "notes must be a string")
    return table


def _printed(table: dict, baseline: str, variant: str, metric: str, param=None) -> float | None:
    """The printed mean (no scene) of a cell (at param value ``param``), or None."""
    name = (table.get("param") or {}).get("name")
    for r in table["values"]:
        if (r["baseline"], r["variant"]) != (baseline, variant) or r.get("scene") is not None:
            continue
        if name is not None and float(r[name]) != float(param):
            continue
        if metric in r:
            return float(r[metric])
    return None


def _entry(where: str, at: str, keys: tuple, entry: Any) -> None:
    if not isinstance(entry, dict) or set(entry) != set(keys):
        _fail(where, f"{at} must be a mapping with exactly {', '.join(keys)}")
    if not isinstance(entry["quote"], str) or not entry["quote"].strip():
        _fail(where, f"{at} quote must be a non-empty string")


def _check_trends(where: str, table: dict, param: dict | None, metric_names: list) -> None:
    """``trend_claims`` (module docstring): an ablation's, values of its parameter, at most one
    per (to, metric), each the difference of the printed values."""
    trends = table.get("trend_claims") or []
    if trends and not param:
        _fail(where, "trend_claims needs a swept param")
    seen = set()
    for k, t in enumerate(trends):
        at = f"trend_claims[{k}]"
        _entry(where, at, TREND_KEYS, t)
        _check_name(where, f"{at} metric", t["metric"], metric_names)
        for end in ("from", "to"):
            if not _is_number(t[end]) or t[end] not in param["values"]:
                _fail(where, f"{at} {end}: {t[end]!r} is not one of param values")
        if float(t["from"]) == float(t["to"]):
            _fail(where, f"{at}: from and to are the same value {t['to']!r}")
        if (float(t["to"]), t["metric"]) in seen:
            _fail(where, f"{at} repeats the claim on {t['metric']} at {param['name']}={t['to']}")
        seen.add((float(t["to"]), t["metric"]))
        if not _is_number(t["gain_pct"]):
            _fail(where, f"{at} gain_pct must be a number")
        b, v = table["rows"]["baselines"][0], table["rows"]["variants"][0]
        a, z = (_printed(table, b, v, t["metric"], t[e]) for e in ("from", "to"))
        if a is not None and z is not None:
            scale = 100.0 if table["units"][t["metric"]] == "fraction" else 1.0
            if abs(round(scale * (z - a), 1) - float(t["gain_pct"])) > 1e-6:
                _fail(
                    where,
                    f"{at} gain_pct {t['gain_pct']} is not the printed change "
                    f"{round(scale * (z - a), 1)} ({t['metric']} {a} -> {z})",
                )


def _check_ratios(where: str, table: dict, metric_names: list) -> None:
    """``ratio_claims`` (module docstring): a lower-is-better metric, cells of the table, each
    ratio the quotient of the printed values."""
    better = {m["name"]: m["better"] for m in table["metrics"]}
    rows = table["rows"]
    for k, r in enumerate(table.get("ratio_claims") or []):
        at = f"ratio_claims[{k}]"
        _entry(where, at, RATIO_KEYS, r)
        _check_name(where, f"{at} metric", r["metric"], metric_names)
        if better[r["metric"]] != "lower":
            _fail(where, f"{at} metric {r['metric']} is not a cost (better: lower)")
        _check_name(where, f"{at} baseline", r["baseline"], rows["baselines"])
        for key in ("variant", "relative_to"):
            _check_name(where, f"{at} {key}", r[key], rows["variants"])
        _check_name(where, f"{at} bound", r["bound"], BOUNDS)
        if not _is_number(r["ratio"]) or float(r["ratio"]) <= 0:
            _fail(where, f"{at} ratio must be a positive number")
        z = _printed(table, r["baseline"], r["variant"], r["metric"])
        a = _printed(table, r["baseline"], r["relative_to"], r["metric"])
        if a and z is not None and abs(round(z / a, 3) - float(r["ratio"])) > 1e-9:
            _fail(where, f"{at} ratio {r['ratio']} is not the printed {z} / {a}")


def _check_gain_keys(where: str, at: str, kind: str, keys: tuple, gain: Any) -> None:
    """A ``printed_gains`` / ``argued_gains`` entry ``gain`` (named ``at``) has exactly its
    ``keys`` (a printed one may add a non-empty ``quote``); else PaperTableError."""
    optional = GAIN_OPTIONAL_KEYS if kind == "printed_gains" else ()
    if not isinstance(gain, dict) or not set(keys) <= set(gain) <= set(keys + optional):
        extra = f" (optional: {', '.join(optional)})" if optional else ""
        _fail(where, f"{at} must be a mapping with exactly {', '.join(keys)}{extra}")
    if "quote" in optional and "quote" in gain:
        if not isinstance(gain["quote"], str) or not gain["quote"].strip():
            _fail(where, f"{at} quote must be a non-empty string")


def _at(config: dict, dotted: str):
    node: Any = config
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def _same(a, b) -> bool:
    try:
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    except (TypeError, ValueError):
        return a == b


def paper_metrics(
    tables: list[str], baseline: str, variant: str, target: str, config: dict
) -> dict[str, float]:
    """``{"paper/<metric>": value}`` of the cell (``baseline``, ``variant``, ``target``: the
    dataset name, as the runs' ``oca_bench.target`` tag) in the first of ``tables`` (the
    experiment's ``experiment.tables``) whose target it is and that prints it: the mean over
    scenes, IR / RR / FMR as fractions. An ablation table's cells are matched on its swept
    parameter, read from ``config`` (the resolved config) at the table's ``config_key``."""

    for name in tables or []:
        spec = load_paper_table(name)
        if spec["target"] != target:
            continue
        df = paper_values(name, as_fraction=True)
        sel = df[(df["baseline"] == baseline) & (df["variant"] == variant) & df["scene"].isna()]
        param = spec.get("param")
        if param is not None:
            if not param.get("config_key"):
                continue
            value = _at(config, param["config_key"])
            sel = sel[[_same(p, value) for p in sel["param"]]]
        if len(sel):
            return {f"paper/{m}": float(v) for m, v in zip(sel["metric"], sel["value"])}
    return {}
