"""A built table (:func:`oca_bench.report.tables.build_table`) as markdown, LaTeX and the
machine-readable CSV.

- markdown / LaTeX: one row per cell; per printed metric ours as ``0.553 ± 0.041`` (the 95%
  interval's larger half-width), the paper's number, and for X+OCA / X+Zero-OCA the gain over
  X+Ref as ``+0.034 [−0.012, +0.080]`` (`` *`` when p < 0.05) beside the paper's gain and the
  gain's minimum detectable effect (``M MDE``, "(cannot resolve)" where it exceeds a claimed
  printed gain), then the verdict on the paper's printed gain (:mod:`oca_bench.report.verdicts`).
  The footer says what the numbers rest on: test pairs per cell, seeds, how intervals and p-values
  are made, the verdict rules and their multiplicity control, the one-seed label
  ("one trained model: training variance not included") where a verdict rests on one seed,
  the exact command, and the ``note`` of each baseline's adapter (LDF-I2P's: a documented
  proxy).
- With several jobs (a sweep's, :func:`oca_bench.report.tables.build_job_table`) a first column
  ``job`` names the job of each row (its swept values, ``max_epochs=1``) and the footer says
  so; with one job the column is left out of the markdown and LaTeX.
- Opt-in (``metrics``, ``p_values`` of :func:`to_markdown`; ``tracking.table_metrics`` /
  ``tracking.table_p_values`` of the experiment, ``--metrics`` / ``--p-values`` of
  ``python -m oca_bench.tables``): the metrics of ``metrics`` the table does not print (of
  :data:`TABLE_METRICS`: FMR, RRE, RTE, ...) in a second compact table "Other metrics" under
  the main one (:func:`other_frame`: each cell ``0.553 ± 0.041``, with its unit and ↑ / ↓ for
  the better direction; RRE / RTE over registered pairs only; the gains the table has, FMR's);
  ``p_values`` adds p columns beside the gains (``M p``: two-sided, unadjusted; ``M p (Holm)``
  where the table judges claims). Off, the printed table is as before.
- CSV (:func:`csv_frame`): rows keyed by ``job`` (where the table has it; "" = nothing swept),
  ``baseline``, ``variant``, ``target`` (and the swept parameter of an ablation); per metric
  M in IR, RR, FMR the columns ``M``, ``M_lo``, ``M_hi``, ``M_ci_method`` (what made the
  interval: "cluster_t", "crossed_t", or the boundary rule's "clopper_pearson" /
  "korn_graubard", :mod:`oca_bench.report.stats`), ``M_paper``, ``M_gain``, ``M_gain_lo``,
  ``M_gain_hi``, ``M_gain_p``, ``M_gain_paper``,
  ``M_gain_mde`` (80% power), ``M_gain_test``, and for claims ``M_gain_p_one_sided`` (in the
  paper's direction), ``M_gain_p_holm`` (Holm within the table), ``M_gain_q`` (Benjamini-
  Hochberg over every claim of the tables the run builds), ``M_verdict``; ``verdict`` and
  ``verdict_note`` (the one-seed label) where the paper printed a gain; ``seeds``, ``pairs``,
  ``status``, ``run_id``. An ablation's trends (``trend_claims``) put their gain on the row at
  ``to`` with ``M_gain_over`` naming the row it is over ("T=1"; markdown: ``M change``); a
  cost ratio (``ratio_claims``, Table 11) has ``M_ratio``, ``M_ratio_lo``, ``M_ratio_hi``,
  ``M_ratio_paper``, ``M_ratio_p_one_sided``, ``M_ratio_p_holm``, ``M_ratio_q``.
"""

from __future__ import annotations

import pandas as pd

from oca_bench.report import paper as paper_mod
from oca_bench.report import stats
from oca_bench.report import verdicts as verdicts_mod
from oca_bench.util.errors import UsageError

CSV_METRICS = ("IR", "RR", "FMR")
# every metric a table can print: metric -> (unit, better); the per-pair records hold them all
# (time_s as time_model_s). RRE / RTE are means over the registered pairs only (NaN otherwise).
TABLE_METRICS = {
    "IR": ("fraction", "higher"),
    "RR": ("fraction", "higher"),
    "FMR": ("fraction", "higher"),
    "PIR": ("fraction", "higher"),
    "RRE": ("deg", "lower"),
    "RTE": ("m", "lower"),
    "time_s": ("s", "lower"),
}
REGISTERED_ONLY = ("RRE", "RTE")
ARROWS = {"higher": "\u2191", "lower": "\u2193"}


def check_metrics(names, where: str) -> list[str]:
    """``names`` (a list, or one comma-separated string) as a list of :data:`TABLE_METRICS`
    names, duplicates dropped; an unknown one is a :class:`UsageError` naming ``where`` (the
    flag or key that gave them)."""
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    out = [str(n) for n in dict.fromkeys(names or [])]
    bad = [n for n in out if n not in TABLE_METRICS]
    if bad:
        raise UsageError(
            f"{where}: unknown metric(s) {', '.join(map(repr, bad))} "
            f"(known: {', '.join(TABLE_METRICS)})"
        )
    return out


def _p(v) -> str:
    """A p-value cell: "" without one, "<0.001" below, else three decimals."""
    if stats.is_missing(v):
        return ""
    return "<0.001" if v < 0.001 else f"{v:.3f}"


def _p_columns(out: pd.DataFrame, df: pd.DataFrame, m: str) -> None:
    """In place: ``M p`` (two-sided, unadjusted) and, where the table judges claims of ``m``,
    ``M p (Holm)`` (one-sided in the paper's direction, Holm within the table)."""
    out[f"{m} p"] = df[f"{m}_gain_p"].map(_p)
    holm = f"{m}_gain_p_holm"
    if holm in df and df[holm].notna().any():
        out[f"{m} p (Holm)"] = df[holm].map(_p)


def _num(v, digits: int = 3) -> str:
    if stats.is_missing(v):
        return stats.DASH
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _metrics(spec: dict) -> list[str]:
    return [m["name"] for m in spec["metrics"]]


def display_frame(name: str, df: pd.DataFrame, p_values: bool = False) -> pd.DataFrame:
    """The table as the strings a reader sees (the columns of the markdown and LaTeX);
    ``p_values``: with p columns beside each gain (:func:`_p_columns`)."""
    spec = paper_mod.load_paper_table(name)
    param = spec.get("param")
    head = param["name"] if param else "method"
    gains = not param and any(f"{m}_gain" in df for m in _metrics(spec))
    # a metric's gain columns where it has a gain or a printed one (Table 11's time: neither)
    shown = {
        m
        for m in _metrics(spec)
        if gains
        and any(
            df.get(c, pd.Series(dtype=float)).notna().any()
            for c in (f"{m}_gain", f"{m}_gain_paper")
        )
    }
    # the variant(s) the gains are over: "Ref", or a table's gains_over (Table 6: "OCA")
    ref = " / ".join(
        paper_mod.reference_label(v) for v in dict.fromkeys(paper_mod.gains_over(spec).values())
    )
    out = pd.DataFrame({head: df[head].map(_num), "status": df["status"]})
    if several_jobs(df):  # the job each row comes from, first
        out.insert(0, "job", [str(j) if j else stats.DASH for j in df["job"]])
    out["pairs x seeds"] = [
        f"{int(p)} x {int(s)}" if s else "—" for p, s in zip(df["pairs"], df["seeds"])
    ]
    for m in _metrics(spec):
        out[m] = [
            stats.format_cell(v, lo, hi) if not stats.is_missing(lo) else _num(v)
            for v, lo, hi in zip(df[m], df[f"{m}_lo"], df[f"{m}_hi"])
        ]
        if f"{m}_seed_min" in df:
            out[f"{m} seeds"] = [
                f"{_num(a)}–{_num(b)}" if not stats.is_missing(a) else "—"
                for a, b in zip(df[f"{m}_seed_min"], df[f"{m}_seed_max"])
            ]
        out[f"{m} paper"] = df[f"{m}_paper"].map(_num)
        if m in shown:
            out[f"{m} gain vs {ref}"] = [
                stats.format_gain(g, lo, hi, p)
                if not stats.is_missing(lo)
                else (stats.format_number(g, plus=True) if not stats.is_missing(g) else "")
                for g, lo, hi, p in zip(
                    df[f"{m}_gain"], df[f"{m}_gain_lo"], df[f"{m}_gain_hi"], df[f"{m}_gain_p"]
                )
            ]
            out[f"{m} gain (paper)"] = [
                stats.format_number(g, plus=True) if not stats.is_missing(g) else ""
                for g in df[f"{m}_gain_paper"]
            ]
            if p_values:
                _p_columns(out, df, m)
            if f"{m}_gain_mde" in df and df[f"{m}_gain_mde"].notna().any():
                out[f"{m} MDE"] = _mde_cells(df, m)
        over = df.get(f"{m}_gain_over", pd.Series(dtype=object))
        if param and any(isinstance(o, str) for o in over):  # an ablation's trends on its rows
            out[f"{m} change"] = [
                f"{stats.format_gain(g, lo, hi, p)} vs {o}" if isinstance(o, str) else ""
                for g, lo, hi, p, o in zip(
                    df[f"{m}_gain"],
                    df[f"{m}_gain_lo"],
                    df[f"{m}_gain_hi"],
                    df[f"{m}_gain_p"],
                    df[f"{m}_gain_over"],
                )
            ]
            out[f"{m} change (paper)"] = [
                stats.format_number(g, plus=True) if isinstance(o, str) else ""
                for g, o in zip(df[f"{m}_gain_paper"], df[f"{m}_gain_over"])
            ]
            if p_values:
                _p_columns(out, df, m)
            out[f"{m} MDE"] = _mde_cells(df, m)
        if f"{m}_ratio_paper" in df:  # a cost ratio (ratio_claims)
            x = lambda v: "" if stats.is_missing(v) else f"\u00d7{v:.3f}"  # noqa: E731
            out[f"{m} ratio vs {ref_cost(spec)}"] = [
                f"{x(r)} [{x(lo)}, {x(hi)}]" if not stats.is_missing(lo) else x(r)
                for r, lo, hi in zip(df[f"{m}_ratio"], df[f"{m}_ratio_lo"], df[f"{m}_ratio_hi"])
            ]
            out[f"{m} ratio (paper)"] = [
                f"at most {x(r)}" if not stats.is_missing(r) else "" for r in df[f"{m}_ratio_paper"]
            ]
    if "verdict" in df and df["verdict"].notna().any():
        out["verdict"] = df["verdict"].fillna("")
    return out


def ref_cost(spec: dict) -> str:
    """The row label a table's cost ratios are over ("Matr")."""
    r = (spec.get("ratio_claims") or [{}])[0]
    return paper_mod.method_label(r.get("baseline", ""), r.get("relative_to", "base"))


def _mde_cells(df: pd.DataFrame, m: str) -> list[str]:
    """The minimum detectable effect of each gain of metric ``m`` ("" without one), with
    "(cannot resolve)" where it exceeds a claimed printed gain (rows with ``M_verdict``)."""
    judged = df[f"{m}_verdict"] if f"{m}_verdict" in df else [None] * len(df)
    out = []
    for v, g, j in zip(df[f"{m}_gain_mde"], df[f"{m}_gain_paper"], judged):
        if stats.is_missing(v):
            out.append("")
            continue
        claimed = isinstance(j, str) and not stats.is_missing(g)
        unresolved = claimed and verdicts_mod.resolves(v, g) is False
        out.append(f"{v:.3f}" + (" (cannot resolve)" if unresolved else ""))
    return out


def several_jobs(df: pd.DataFrame) -> bool:
    """Whether a built table holds the rows of more than one job (a sweep's)."""
    return "job" in df and df["job"].nunique() > 1


def counted(values, word: str) -> str:
    """``3 test pairs``, ``1 test pair``, ``3–5 test pairs``, ``— test pairs`` (none): the
    span of ``values`` (ints) with ``word`` in the singular only for exactly one."""
    xs = sorted(set(values))
    if not xs:
        return f"{stats.DASH} {word}s"
    span = str(xs[0]) if len(xs) == 1 else f"{xs[0]}–{xs[-1]}"
    return f"{span} {word}" + ("" if xs == [1] else "s")


def _has_columns(shown, *suffixes: str) -> bool:
    """Whether the printed columns ``shown`` (None: unknown, assume yes) hold one ending in
    any of ``suffixes`` or containing `` gain vs ``."""
    if shown is None:
        return True
    return any(str(c).endswith(suffixes) or " gain vs " in str(c) for c in shown)


def footer(
    df: pd.DataFrame, command: str | None = None, n_boot: int = 2000, shown=None
) -> list[str]:
    """What the numbers rest on, as markdown lines; ``shown``: the printed columns (of
    :func:`display_frame`): the gains' sentence only where the table prints a gain or an
    ablation's change, the MDE's only where it prints one (None: as if it printed all)."""
    ok = df[df["status"] == "ok"]
    pairs = [int(p) for p in ok["pairs"] if p] if len(ok) else []
    seeds = [int(s) for s in ok["seeds"] if s] if len(ok) else []
    several = bool(seeds) and max(seeds) > 1
    gains = ""
    if _has_columns(shown, " gain (paper)"):
        gains = (
            " Gains vs X+Ref (or what a gain column names): the same pairs for both, "
            f"{_tests_phrase(df)}; * = p < 0.05 (two-sided, unadjusted)."
        )
    elif _has_columns(shown, " change"):
        gains = (
            " Changes (M change): a row's gain over the row it names (T=1), the same pairs "
            f"for both, {_tests_phrase(df)}; * = p < 0.05 (two-sided, unadjusted)."
        )
    return [
        f"Cells rest on {counted(pairs, 'test pair')} and {counted(seeds, 'training seed')} "
        "each. ± = 95% interval (t interval of the seed x fragment-cluster model, "
        f"oca_bench/stats.py{'; seeds are a random effect' if several else ''}"
        f"{_bounds_phrase(df)}; larger half-width shown).{gains}",
        _verdict_line(df, mde=_has_columns(shown, " MDE")),
        _one_seed_line(df),
        _jobs_line(df),
        f"Regenerate: `{command}`." if command else "",
    ]


OLD_TESTS = {"mcnemar_exact", "paired_bootstrap"}


def _bounds_phrase(df: pd.DataFrame) -> str:
    """Where cells' intervals come from the boundary rule (``M_ci_method``), how: "" where none
    does."""
    used = {v for c in df if c.endswith("_ci_method") for v in df[c] if isinstance(v, str)}
    out = ""
    if "clopper_pearson" in used:
        out += (
            "; where its variance is 0 (a cell at 0 or 1, e.g. RR 0/N) exact Clopper-Pearson "
            "bounds on the cell's fragment clusters"
        )
    if "korn_graubard" in used:
        out += "; where its t interval leaves [0, 1] Korn-Graubard's (RR, FMR)"
    return out


def _tests_phrase(df: pd.DataFrame) -> str:
    """How the gains' intervals and p-values were made, from the tests the table names
    (``M_gain_test``): the paired bootstrap with McNemar's p, or the model's names by metric."""
    used: dict[str, list[str]] = {}
    for c in df.columns:
        if c.endswith("_gain_test"):
            names = [t for t in dict.fromkeys(df[c]) if isinstance(t, str) and t]
            if names:
                used[c[: -len("_gain_test")]] = names
    if not used:  # no gain was tested
        return "interval and p from one model (oca_bench/stats.py)"
    if set().union(*used.values()) <= OLD_TESTS:
        return (
            "paired bootstrap interval; p from an exact McNemar test (RR, FMR) or the paired "
            "bootstrap (IR)"
        )
    tests = "; ".join(f"{m}: {', '.join(t)}" for m, t in used.items())
    return f"interval and p from one model (oca_bench/stats.py; {tests})"


def _verdict_line(df: pd.DataFrame, mde: bool = True) -> str:
    """The verdict rules and the multiplicity control, where the table judges claims; ``mde``:
    with what "MDE (cannot resolve)" means (where the table prints an MDE column)."""
    if "verdict" not in df or not df["verdict"].notna().any():
        return ""
    extra = ""
    if any(c.endswith("_gain_over") for c in df):
        extra += " " + verdicts_mod.TREND_RULES
    if any(c.endswith("_ratio_paper") for c in df):
        extra += " " + verdicts_mod.RATIO_RULES
    return (
        verdicts_mod.RULES
        + extra
        + " Holm's family: every claim of this table (printed or argued gains; trends; cost "
        "ratios: each kind its own family)"
        + (" within one job" if several_jobs(df) else "")
        + " (CSV: M_gain_p_one_sided, M_gain_p_holm, M_gain_mde)."
        + (
            " MDE (cannot resolve): the minimum detectable effect exceeds the printed gain."
            if mde
            else ""
        )
    )


def _one_seed_line(df: pd.DataFrame) -> str:
    """The one-seed label, where a verdict of the table rests on one trained model."""
    notes = list(df["verdict_note"]) if "verdict_note" in df else []
    one = sum(1 for n in notes if n == verdicts_mod.ONE_SEED)
    if not one:
        return ""
    judged = int(df["verdict"].notna().sum()) if "verdict" in df else one
    who = "Every verdict here" if one >= judged else f"The verdicts of {one} of {judged} rows"
    return (
        f"{who}: {verdicts_mod.ONE_SEED} (the gain rests on one trained model, so its interval "
        "holds test-pair variance only; `experiment.seeds=[0,1,2]` adds training variance)."
    )


def _jobs_line(df: pd.DataFrame) -> str:
    """With several jobs, what the ``job`` column means; "" otherwise."""
    if not several_jobs(df):
        return ""
    return (
        f"{df['job'].nunique()} jobs (a sweep's, named by their swept values): each row rests on "
        "the evaluation runs its job's record lists (a run one job reused counts for it), gains "
        "pair cells of the same job only; rows no job measured are left out."
    )


def other_metrics(name: str, metrics) -> list[str]:
    """The metrics of ``metrics`` that table ``name`` does not print (its "Other metrics")."""
    printed = set(_metrics(paper_mod.load_paper_table(name)))
    return [m for m in check_metrics(metrics, "metrics") if m not in printed]


def other_frame(name: str, df: pd.DataFrame, metrics, p_values: bool = False) -> pd.DataFrame:
    """The "Other metrics" table: the rows of the main one (its first column, and ``job``
    with several jobs), per metric of :func:`other_metrics` its cell (``M (unit) ↑``:
    ``0.553 ± 0.041``, "—" where the built table has no value: RRE / RTE of a cell that
    registered no pair, or a metric :func:`oca_bench.report.tables.build_table` was not asked
    for) and, where the table has gains of it (FMR's), the gain over the row's reference
    (with ``p_values`` its p)."""
    spec = paper_mod.load_paper_table(name)
    param = spec.get("param")
    head = param["name"] if param else "method"
    ref = " / ".join(
        paper_mod.reference_label(v) for v in dict.fromkeys(paper_mod.gains_over(spec).values())
    )
    out = pd.DataFrame({head: df[head].map(_num)})
    if several_jobs(df):
        out.insert(0, "job", [str(j) if j else stats.DASH for j in df["job"]])
    nan = pd.Series([float("nan")] * len(df), index=df.index)
    for m in other_metrics(name, metrics):
        unit, better = TABLE_METRICS[m]
        v, lo, hi = (df.get(c, nan) for c in (m, f"{m}_lo", f"{m}_hi"))
        out[f"{m} ({unit}) {ARROWS[better]}"] = [
            stats.format_cell(a, b, c) if not stats.is_missing(b) else _num(a)
            for a, b, c in zip(v, lo, hi)
        ]
        gain = f"{m}_gain"
        if not param and gain in df and df[gain].notna().any():
            out[f"{m} gain vs {ref}"] = [
                stats.format_gain(g, a, b, p) if not stats.is_missing(g) else ""
                for g, a, b, p in zip(
                    df[gain], df[f"{m}_gain_lo"], df[f"{m}_gain_hi"], df[f"{m}_gain_p"]
                )
            ]
            if p_values:
                _p_columns(out, df, m)
    return out


def _md_rows(shown: pd.DataFrame) -> list[str]:
    cols = list(shown.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for _, r in shown.iterrows():
        lines.append("| " + " | ".join(str(r[c]) for c in cols) + " |")
    return lines


def to_markdown(
    name: str,
    df: pd.DataFrame,
    command: str | None = None,
    n_boot: int = 2000,
    metrics=(),
    p_values: bool = False,
) -> str:
    """The table as markdown: heading, rows, footer. ``metrics`` (:data:`TABLE_METRICS`
    names): those the table does not print form a second table "Other metrics" under it
    (:func:`other_frame`); ``p_values``: p columns beside the gains. Neither: as before."""
    spec = paper_mod.load_paper_table(name)
    shown = display_frame(name, df, p_values=p_values)
    lines = [f"### {spec['paper_label']} ({name}): {spec['caption']}", ""]
    lines += _md_rows(shown)
    lines.append("")
    others = other_metrics(name, metrics)
    if others:
        lines.append(
            f"Other metrics ({ARROWS['higher']} higher is better, {ARROWS['lower']} lower"
            + (
                "; RRE / RTE: means over the registered pairs only (— where a cell registered "
                "none), so no paired gain"
                if set(others) & set(REGISTERED_ONLY)
                else ""
            )
            + "):"
        )
        lines.append("")
        lines += _md_rows(other_frame(name, df, others, p_values=p_values))
        lines.append("")
    lines += [x for x in footer(df, command or spec["command"], n_boot, shown.columns) if x]
    if p_values:
        lines.append(_P_LINE)
    lines.append("'—' = no value; paper: the published number.")
    lines += [f"Note: {label}: {note}" for label, note in baseline_notes(df)]
    return "\n".join(lines) + "\n"


_P_LINE = (
    "M p: the gain's two-sided p, unadjusted; M p (Holm): a claim's one-sided p in the paper's "
    "direction, Holm-adjusted within the table (CSV: M_gain_p, M_gain_p_holm)."
)


def baseline_notes(df: pd.DataFrame) -> list[tuple[str, str]]:
    """(label, note) of each baseline in the table whose adapter carries a ``note`` (the
    registry's; LDF-I2P's says it is a proxy), in row order."""
    from oca_bench.models.baselines import adapter_class

    out = []
    for name in dict.fromkeys(df["baseline"]) if "baseline" in df else []:
        try:
            cls = adapter_class(name)
        except KeyError:  # a table rebuilt where that adapter is not installed
            continue
        if cls.note:
            out.append((cls.label, cls.note))
    return out


# ---------------------------------------------------------------------------- the console
CONSOLE_WIDTH = 100  # the console table and its lines fit this many columns
_GAP = "  "  # between two console columns


def _pct(unit: str) -> bool:
    return unit == "fraction"


def _short(v, unit: str, plus: bool = False) -> str:
    """A console number: a fraction in percent with one decimal (as the paper prints it), any
    other unit with three significant digits; "—" where missing."""
    if stats.is_missing(v):
        return stats.DASH
    if _pct(unit):
        return stats.format_number(100.0 * float(v), 1, plus=plus)
    s = f"{float(v):.3g}"
    return ("+" + s if plus and float(v) >= 0 else s).replace("-", stats.MINUS)


def _short_interval(v, lo, hi, unit: str, plus: bool = False, p=None) -> str:
    """``55.3±4.1`` (the interval's larger half-width, as the markdown's cells), a gain
    ``+3.4±4.6*`` (``*``: p < 0.05); the value alone without an interval; "" without a value
    where ``plus`` (a gain), "—" otherwise."""
    if stats.is_missing(v):
        return "" if plus else stats.DASH
    s = _short(v, unit, plus=plus)
    if not (stats.is_missing(lo) or stats.is_missing(hi)):
        half = max(0.0, float(v) - float(lo), float(hi) - float(v))
        s += "±" + (f"{100.0 * half:.1f}" if _pct(unit) else f"{half:.2g}")
    if p is not None and not stats.is_missing(p) and p < 0.05:
        s += "*"
    return s


def _console_columns(name: str, df: pd.DataFrame) -> list[tuple[str, list[str]]]:
    """The console table's columns ``(header, cells)``: the row label (and ``job`` with several
    jobs), ``n`` (test pairs x training seeds), per printed metric ours, the paper's and, where
    the table has them, the gain (an ablation's change, a cost ratio), then the verdict marks
    (:data:`VERDICT_MARKS`)."""
    spec = paper_mod.load_paper_table(name)
    param = spec.get("param")
    head = param["name"] if param else "method"
    cols: list[tuple[str, list[str]]] = []
    if several_jobs(df):
        cols.append(("job", [str(j) if j else stats.DASH for j in df["job"]]))
    cols.append((head, [_num(v) for v in df[head]]))
    cols.append(
        (
            "n",
            [f"{int(p)} x {int(s)}" if s else stats.DASH for p, s in zip(df["pairs"], df["seeds"])],
        )
    )
    nan = pd.Series([float("nan")] * len(df), index=df.index)
    col = lambda c: df[c] if c in df else nan  # noqa: E731
    for m in _metrics(spec):
        unit = TABLE_METRICS.get(m, ("fraction", ""))[0]
        cols.append(
            (
                f"{m} %" if _pct(unit) else f"{m} {unit}",
                [
                    _short_interval(v, lo, hi, unit)
                    for v, lo, hi in zip(col(m), col(f"{m}_lo"), col(f"{m}_hi"))
                ],
            )
        )
        cols.append(("paper", [_short(v, unit) for v in col(f"{m}_paper")]))
        gain = col(f"{m}_gain")
        if gain.notna().any():
            label = "change" if param else "gain"
            cols.append(
                (
                    label,
                    [
                        _short_interval(g, lo, hi, unit, plus=True, p=p)
                        for g, lo, hi, p in zip(
                            gain, col(f"{m}_gain_lo"), col(f"{m}_gain_hi"), col(f"{m}_gain_p")
                        )
                    ],
                )
            )
        ratio = col(f"{m}_ratio")
        if ratio.notna().any():
            x = lambda r, lo, hi: (  # noqa: E731
                ""
                if stats.is_missing(r)
                else f"\u00d7{r:.2f}"
                + ("" if stats.is_missing(lo) else f"±{max(r - lo, hi - r):.2f}")
            )
            cols.append(
                ("ratio", [x(*t) for t in zip(ratio, col(f"{m}_ratio_lo"), col(f"{m}_ratio_hi"))])
            )
    if "verdict" in df and df["verdict"].notna().any():
        cols.append(
            ("verdict", [_verdict_marks(v) if isinstance(v, str) else "" for v in df["verdict"]])
        )
    return cols


def _console_lines(
    cols: list[tuple[str, list[str]]], status: list[str], first: int, width: int
) -> list[str]:
    """The aligned rows of ``cols``; a row whose ``status`` is not "ok" shows it from column
    ``first`` on instead of its cells, cut to end within ``width``."""
    ok = [s == "ok" for s in status]
    widths = [
        max([len(h)] + [len(c) for c, good in zip(cells, ok) if good or i < first])
        for i, (h, cells) in enumerate(cols)
    ]
    lead = sum(w + len(_GAP) for w in widths[:first])
    out = [_GAP.join(h.ljust(w) for (h, _), w in zip(cols, widths)).rstrip()]
    for i, st in enumerate(status):
        head = _GAP.join(cols[k][1][i].ljust(widths[k]) for k in range(first))
        if st == "ok":
            tail = _GAP.join(cols[k][1][i].ljust(widths[k]) for k in range(first, len(cols)))
        else:
            room = max(width - lead, 20)
            tail = st if len(st) <= room else st[: room - 1] + "…"
        out.append((head.ljust(lead - len(_GAP)) + _GAP + tail).rstrip())
    return out


def _wrap(text: str, width: int) -> list[str]:
    import textwrap

    return textwrap.wrap(text, width, break_on_hyphens=False, break_long_words=False) or [""]


def to_console(
    name: str,
    df: pd.DataFrame,
    notes=(),
    metrics=(),
    where: str | None = None,
    width: int = CONSOLE_WIDTH,
) -> str:
    """The table as a console prints it, every line within ``width`` columns: the heading,
    aligned rows of short columns (:func:`_console_columns`: fractions in percent, ``±`` the
    95% interval's larger half-width, gains with ``*`` at p < 0.05, the verdicts as marks), the
    row's status in place of its cells where it did not run or failed, the requested extra
    ``metrics`` it does not print in a second short table, a short legend, ``notes`` (the
    smoke / debug notes) and ``where`` the full table is (the markdown: intervals, the paper's
    gains, MDE, p-values, the verdict rules). Where the rows would be wider than ``width``,
    ``n`` (when every row has the same) moves into the legend, then labels lose " (proxy)"."""
    spec = paper_mod.load_paper_table(name)
    status = [str(s) for s in df["status"]]
    cols = _console_columns(name, df)
    first = 2 if several_jobs(df) else 1
    lines = _console_lines(cols, status, first, width)
    legend_n = "n = test pairs x training seeds"
    if max(map(len, lines)) > width:
        ns = {c for c, s in zip(cols[first][1], status) if s == "ok"}
        if len(ns) <= 1:
            legend_n = f"every row: {next(iter(ns), stats.DASH)} (test pairs x training seeds)"
            cols = cols[:first] + cols[first + 1 :]
            lines = _console_lines(cols, status, first, width)
    if max(map(len, lines)) > width:
        h, cells = cols[first - 1]
        cols[first - 1] = (h, [c.replace(" (proxy)", "") for c in cells])
        lines = _console_lines(cols, status, first, width)
    out = _wrap(f"{spec['paper_label']} ({name}): {spec['caption']}", width) + [""] + lines
    others = other_metrics(name, metrics)
    if others:
        extra = [(cols[k][0], cols[k][1]) for k in range(first)]
        nan = pd.Series([float("nan")] * len(df), index=df.index)
        for m in others:
            unit = TABLE_METRICS[m][0]
            v, lo, hi = (df.get(c, nan) for c in (m, f"{m}_lo", f"{m}_hi"))
            head = f"{m} %" if _pct(unit) else f"{m} {unit}"
            extra.append((head, [_short_interval(*t, unit) for t in zip(v, lo, hi)]))
        out += ["", "Other metrics:"] + _console_lines(extra, status, first, width)
    has = {h for h, _ in cols}
    legend = [
        f"{legend_n}; % = ours, ± the 95% interval's larger half-width; paper: the published number"
    ]
    over = " / ".join(  # a variant ("X+Ref") or a cell by its row label ("Matr+OCA")
        paper_mod.reference_label(v) if "/" in v else f"X+{paper_mod.reference_label(v)}"
        for v in dict.fromkeys(paper_mod.gains_over(spec).values())
    )
    if "gain" in has:
        legend.append(f"gain: vs {over} on the same pairs, * p < 0.05")
    if "change" in has:
        legend.append("change: vs the row its claim starts from, * p < 0.05")
    if "ratio" in has:
        legend.append(f"ratio: cost vs {ref_cost(spec)}")
    if "verdict" in has:
        marks = ", ".join(f"{m} {v}" for v, m in VERDICT_MARKS.items() if v != "not run")
        one = "verdict_note" in df and (df["verdict_note"] == verdicts_mod.ONE_SEED).any()
        legend.append(f"verdict: {marks}" + (f" ({verdicts_mod.ONE_SEED})" if one else ""))
    out += [""] + _wrap("; ".join(legend) + ".", width)
    for note in [*notes, *(f"{label}: {note}" for label, note in baseline_notes(df))]:
        out += _wrap(note, width)
    if where:
        out += _wrap(where, width)
    return "\n".join(out) + "\n"


LATEX_DROP = ("status", "pairs x seeds")  # in the caption instead
LATEX_DROP_SUFFIX = (" MDE", " gain (paper)", " change (paper)", " ratio (paper)", " seeds", " p")
VERDICT_MARKS = {  # the verdict column's marks, explained in the caption
    "reproduced": "R",
    "smaller than printed": "S",
    "contradicted": "C",
    "inconclusive": "?",
    "not run": "--",
}
_TEX = (
    ("\\", r"\textbackslash{}"),
    ("{", r"\{"),
    ("}", r"\}"),
    ("&", r"\&"),
    ("%", r"\%"),
    ("_", r"\_"),
    ("#", r"\#"),
    ("$", r"\$"),
    ("^", r"\^{}"),
    ("~", r"\~{}"),
    ("±", r"$\pm$"),
    ("\u2212", "$-$"),
    ("\u00d7", r"$\times$"),
    ("—", "--"),
    ("–", "--"),
)


def latex_escape(s: str) -> str:
    """``s`` as LaTeX text: its special characters escaped (braces included), the table's
    symbols (±, −, ×, dashes) as LaTeX."""
    out = []
    for ch in str(s):
        out.append(next((b for a, b in _TEX if a == ch), ch))
    return "".join(out)


def latex_columns(shown: pd.DataFrame) -> list[str]:
    """The columns a paper prints: the row label, ours with its interval, the paper's number,
    the paired gain with its interval, the verdict mark; not the bookkeeping (status, pairs x
    seeds: in the caption), the MDE, the paper's gain (its two cells are printed) or p."""
    return [
        c
        for c in shown.columns
        if c not in LATEX_DROP and not any(str(c).endswith(x) for x in LATEX_DROP_SUFFIX)
    ]


def _verdict_marks(text: str) -> str:
    """ "IR: inconclusive; RR: reproduced" -> "IR ?, RR R"."""
    parts = []
    for item in str(text).split(";"):
        if ":" in item:
            m, v = (x.strip() for x in item.split(":", 1))
            parts.append(f"{m} {VERDICT_MARKS.get(v, v)}")
    return ", ".join(parts)


def to_latex(name: str, df: pd.DataFrame, check: str | None = None) -> str:
    """The table ready to paste into a paper (needs ``\\usepackage{booktabs}``, and
    ``graphicx`` for the ``\\resizebox`` of a wide table): ``table*`` when it has more than 7
    columns, numeric columns right-aligned, ``\\label{tab:oca_bench_<name>}``, the pairs and
    seeds and the verdict marks in the caption. ``check``: the pipeline check the numbers come
    from ("scale=smoke", "debug=fdr"), marked in bold at the caption's start."""
    spec = paper_mod.load_paper_table(name)
    shown = display_frame(name, df)
    cols = latex_columns(shown)
    wide = len(cols) > 7
    align = "".join(
        "l" if i == 0 or c == "job" else ("c" if c == "verdict" else "r")
        for i, c in enumerate(cols)
    )
    rows = []
    for _, r in shown.iterrows():
        cells = [_verdict_marks(r[c]) if c == "verdict" else r[c] for c in cols]
        rows.append(" & ".join(latex_escape(x) for x in cells) + r" \\")
    sizes = sorted(set(str(x) for x in shown.get("pairs x seeds", []) if str(x) != "—"))
    rest = f" Test pairs x training seeds per cell: {', '.join(sizes)}." if sizes else ""
    marks = ", ".join(f"{m} {v}" for v, m in VERDICT_MARKS.items())
    caption = (
        (
            f"\\textbf{{Pipeline check ({latex_escape(check)}): these numbers measure nothing.}} "
            if check
            else ""
        )
        + latex_escape(
            f"{spec['caption']} Regenerated by oca_bench ({spec['paper_label']}); "
            f"± = 95% interval, gains paired over the same test pairs.{rest}"
        )
        + (f" Verdicts: {latex_escape(marks)}." if "verdict" in cols else "")
    )
    env = "table*" if wide else "table"
    tabular = [
        r"\begin{tabular}{" + align + "}",
        r"\toprule",
        " & ".join(latex_escape(c) for c in cols) + r" \\",
        r"\midrule",
        *rows,
        r"\bottomrule",
        r"\end{tabular}",
    ]
    if wide:
        tabular = [r"\resizebox{\linewidth}{!}{%", *tabular, "}"]
    return "\n".join(
        [
            "% oca_bench table: needs \\usepackage{booktabs} (and graphicx for \\resizebox)",
            rf"\begin{{{env}}}[t]",
            r"\centering",
            rf"\caption{{{caption}}}",
            rf"\label{{tab:oca_bench_{name}}}",
            *tabular,
            rf"\end{{{env}}}",
            "",
        ]
    )


def csv_frame(name: str, df: pd.DataFrame) -> pd.DataFrame:
    """The machine-readable table (docs/design.md "Public names", Table CSV)."""
    spec = paper_mod.load_paper_table(name)
    param = spec.get("param")
    keys = (["job"] if "job" in df else []) + ["baseline", "variant", "target"]
    keys += [param["name"]] if param else []
    cols = keys + (["method"] if "method" in df else []) + ["status", "seeds", "pairs"]
    metrics = list(dict.fromkeys(_metrics(spec) + list(CSV_METRICS)))
    for m in metrics:
        cols += [c for c in (m, f"{m}_lo", f"{m}_hi", f"{m}_ci_method") if c in df]
        cols += [c for c in (f"{m}_paper", f"{m}_delta") if c in df]
        cols += [c for c in df if c.startswith(f"{m}_seed_")]
        cols += [c for c in df if c.startswith(f"{m}_gain") or c.startswith(f"{m}_ratio")]
        cols += [c for c in (f"{m}_verdict",) if c in df]
    cols += [c for c in ("verdict", "verdict_note", "run_id") if c in df]
    out = df.reindex(columns=cols).copy()
    out["target"] = out["target"].fillna(spec.get("target") or "")
    return out
