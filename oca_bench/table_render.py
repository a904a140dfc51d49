"""A built table (:func:`oca_bench.tables.build_table`) as markdown, LaTeX and the
machine-readable CSV.

- markdown / LaTeX: one row per cell; per printed metric ours as ``0.553 ± 0.041`` (the 95%
  interval's larger half-width), the paper's number, and for X+OCA / X+Zero-OCA the gain over
  X+Ref as ``+0.034 [−0.012, +0.080]`` (`` *`` when p < 0.05) beside the paper's gain, then the
  verdict on the paper's printed gain. The footer says what the numbers rest on: test pairs per
  cell, seeds, how intervals and p-values are made, the exact command, and the ``note`` of each
  baseline's adapter (LDF-I2P's: a documented proxy).
- With several jobs (a sweep's, :func:`oca_bench.tables.build_job_table`) a first column
  ``job`` names the job of each row (its swept values, ``max_epochs=1``) and the footer says
  so; with one job the column is left out of the markdown and LaTeX.
- CSV (:func:`csv_frame`): rows keyed by ``job`` (where the table has it; "" = nothing swept),
  ``baseline``, ``variant``, ``target`` (and the swept parameter of an ablation); per metric
  M in IR, RR, FMR the columns ``M``, ``M_lo``, ``M_hi``,
  ``M_paper``, ``M_gain``, ``M_gain_lo``, ``M_gain_hi``, ``M_gain_p``, ``M_gain_paper``;
  ``verdict`` where the paper printed a gain; ``seeds``, ``pairs``, ``status``, ``run_id``.
"""

from __future__ import annotations

import pandas as pd

from oca_bench import paper as paper_mod
from oca_bench import stats

CSV_METRICS = ("IR", "RR", "FMR")


def _num(v, digits: int = 3) -> str:
    if stats.is_missing(v):
        return stats.DASH
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _metrics(spec: dict) -> list[str]:
    return [m["name"] for m in spec["metrics"]]


def display_frame(name: str, df: pd.DataFrame) -> pd.DataFrame:
    """The table as the strings a reader sees (the columns of the markdown and LaTeX)."""
    spec = paper_mod.load_paper_table(name)
    param = spec.get("param")
    head = param["name"] if param else "method"
    gains = not param and any(f"{m}_gain" in df for m in _metrics(spec))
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
        if gains:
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
    if "verdict" in df and df["verdict"].notna().any():
        out["verdict"] = df["verdict"].fillna("")
    return out


def several_jobs(df: pd.DataFrame) -> bool:
    """Whether a built table holds the rows of more than one job (a sweep's)."""
    return "job" in df and df["job"].nunique() > 1


def footer(df: pd.DataFrame, command: str | None = None, n_boot: int = 2000) -> list[str]:
    """What the numbers rest on, as markdown lines."""
    ok = df[df["status"] == "ok"]
    pairs = sorted({int(p) for p in ok["pairs"] if p}) if len(ok) else []
    seeds = sorted({int(s) for s in ok["seeds"] if s}) if len(ok) else []
    span = lambda xs: "—" if not xs else (str(xs[0]) if len(xs) == 1 else f"{xs[0]}–{xs[-1]}")  # noqa: E731
    return [
        f"Cells rest on {span(pairs)} test pairs and {span(seeds)} training seed(s) each. "
        f"± = 95% interval (stratified bootstrap over test pairs within scenes"
        f"{' and over seeds' if seeds and seeds[-1] > 1 else ''}, {n_boot} replicates, "
        "larger half-width shown). Gains vs X+Ref (or what a gain column names): the "
        "same pairs for both, paired bootstrap "
        "interval; p from an exact McNemar test (RR, FMR) or the paired bootstrap (IR); "
        "* = p < 0.05. Verdict on the paper's printed (or argued) gain: reproduced (our "
        "interval excludes 0 on the paper's side), contradicted (on the other side), "
        "inconclusive (contains 0).",
        _jobs_line(df),
        f"Regenerate: `{command}`." if command else "",
    ]


def _jobs_line(df: pd.DataFrame) -> str:
    """With several jobs, what the ``job`` column means; "" otherwise."""
    if not several_jobs(df):
        return ""
    return (
        f"{df['job'].nunique()} jobs (a sweep's, named by their swept values): each row rests on "
        "the evaluation runs its job's record lists (a run one job reused counts for it), gains "
        "pair cells of the same job only; rows no job measured are left out."
    )


def to_markdown(name: str, df: pd.DataFrame, command: str | None = None, n_boot: int = 2000) -> str:
    spec = paper_mod.load_paper_table(name)
    shown = display_frame(name, df)
    cols = list(shown.columns)
    lines = [
        f"### {spec['paper_label']} ({name}): {spec['caption']}",
        "",
        "| " + " | ".join(cols) + " |",
        "|" + "|".join("---" for _ in cols) + "|",
    ]
    for _, r in shown.iterrows():
        lines.append("| " + " | ".join(str(r[c]) for c in cols) + " |")
    lines.append("")
    lines += [x for x in footer(df, command or spec["command"], n_boot=n_boot) if x]
    lines.append("'—' = no value; paper: the published number.")
    lines += [f"Note: {label}: {note}" for label, note in baseline_notes(df)]
    return "\n".join(lines) + "\n"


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


def to_latex(name: str, df: pd.DataFrame) -> str:
    spec = paper_mod.load_paper_table(name)
    shown = display_frame(name, df)
    cols = list(shown.columns)

    def esc(s: str) -> str:
        for a, b in (
            ("\\", r"\textbackslash{}"),
            ("&", r"\&"),
            ("%", r"\%"),
            ("_", r"\_"),
            ("#", r"\#"),
            ("±", r"$\pm$"),
            ("\u2212", "$-$"),
            ("—", "--"),
            ("–", "--"),
        ):
            s = s.replace(a, b)
        return s

    body = [" & ".join(esc(c) for c in cols) + r" \\", r"\midrule"]
    for _, r in shown.iterrows():
        body.append(" & ".join(esc(str(r[c])) for c in cols) + r" \\")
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


def csv_frame(name: str, df: pd.DataFrame) -> pd.DataFrame:
    """The machine-readable table (DESIGN.md "Table CSV")."""
    spec = paper_mod.load_paper_table(name)
    param = spec.get("param")
    keys = (["job"] if "job" in df else []) + ["baseline", "variant", "target"]
    keys += [param["name"]] if param else []
    cols = keys + (["method"] if "method" in df else []) + ["status", "seeds", "pairs"]
    metrics = list(dict.fromkeys(_metrics(spec) + list(CSV_METRICS)))
    for m in metrics:
        cols += [c for c in (m, f"{m}_lo", f"{m}_hi", f"{m}_paper", f"{m}_delta") if c in df]
        cols += [c for c in df if c.startswith(f"{m}_seed_")]
        cols += [c for c in df if c.startswith(f"{m}_gain")]
        cols += [c for c in (f"{m}_verdict",) if c in df]
    cols += [c for c in ("verdict", "run_id") if c in df]
    out = df.reindex(columns=cols).copy()
    out["target"] = out["target"].fillna(spec.get("target") or "")
    return out
