"""The paper's claims against our measurements.

A claim is a gain the paper printed (``printed_gains`` of ``experiments/<table>.yaml``: X+OCA or
X+Zero-OCA over X+Ref, in points of a metric) or argued for in words with a sign only
(``argued_gains``: Sec. 4.2's design choices), an ablation's trend in words (``trend_claims``:
the change from one swept value to another, ``kind`` "trend"), or a cost claimed to be at most
a printed ratio (``ratio_claims``: Table 11, ``kind`` "ratio", judged by
:func:`oca_bench.report.verdicts.at_most_verdict`). A gain's verdict comes from our paired interval
of the same gain and its one-sided p in the paper's direction, Holm-adjusted within the table's
family of claims (:func:`oca_bench.report.tables.build_table`, :mod:`oca_bench.report.verdicts`):
**contradicted** (the interval excludes 0 on the other side; checked first), **reproduced** (it
excludes 0 on the paper's side, the Holm-adjusted p < 0.05, and it does not lie wholly below
the printed magnitude), **smaller than printed** (it lies wholly between the other side and the
printed value), **inconclusive** (anything else: it contains both 0 and the printed value, the
exclusion of 0 does not survive Holm, or the cell is missing / failed). Each claim carries the
minimum detectable effect of its test (80% power, two-sided 5%): "cannot resolve the printed
gain" where it exceeds the printed magnitude; a claim resting on one trained model says
"one trained model: training variance not included".

- :func:`table_claims` (table name, built table) -> one dict per printed gain;
- :func:`claims_markdown` renders them (each table run logs ``claims.md`` and ``claims.json``;
  a sweep's table gives each claim once per job, naming it: ``job``);
- :func:`summarise` reads the newest finished table run of every experiment in a store and adds
  Benjamini-Hochberg q-values over all their claims (``python -m oca_bench.tables --claims``).
"""

from __future__ import annotations

import math
from collections import Counter

import pandas as pd

from oca_bench.report import paper as paper_mod
from oca_bench.report import stats
from oca_bench.report import verdicts as verdicts_mod
from oca_bench.tracking.store import (
    ExperimentReader,
    check_run,
    open_store,
    prefer_measurements,
    scale_of,
    store_experiments,
)
from oca_bench.tracking.tracker import TAG

VERDICTS = verdicts_mod.VERDICTS  # reproduced, smaller than printed, contradicted, inconclusive


def printed_gains(spec: dict) -> dict[tuple[str, str, str], float]:
    """The paper's printed gains of a table over each row's reference (X+Ref, or its
    ``gains_over`` entry): (baseline, variant, metric) -> gain as a fraction (``gain_pct``
    points / 100)."""
    return {
        (g["baseline"], g["variant"], g["metric"]): float(g["gain_pct"]) / 100.0
        for g in spec.get("printed_gains") or []
        if g.get("relative_to", "ref")
        == paper_mod.gain_reference_name(spec, g["baseline"], g["variant"])
    }


def argued_gains(spec: dict) -> dict[tuple[str, str, str], float]:
    """The gains a table's paper argues for without a number: (baseline, variant, metric) ->
    +1.0 or -1.0, the sign it argues."""
    return {
        (g["baseline"], g["variant"], g["metric"]): paper_mod.SIGNS[g["sign"]]
        for g in spec.get("argued_gains") or []
    }


def table_claims(name: str, df: pd.DataFrame) -> list[dict]:
    """One dict per printed (or argued) gain of table ``name``, with our gain and the verdict
    the built table ``df`` gave it (``M_verdict``; a missing or failed cell is inconclusive);
    an argued gain has ``paper_gain`` NaN and its ``paper_sign``."""
    spec = paper_mod.load_paper_table(name)
    out = []
    claims = [(k, g, None) for k, g in printed_gains(spec).items()]
    claims += [(k, math.nan, "+" if g > 0 else "-") for k, g in argued_gains(spec).items()]
    for (b, v, m), paper_gain, sign in claims:
        row = df[(df.get("baseline") == b) & (df.get("variant") == v)]
        diff = row[f"{m}_gain_paper"].iloc[0] if len(row) and f"{m}_gain_paper" in row else None
        if sign is None and diff is not None and not stats.is_missing(diff):
            paper_gain = float(diff)  # tables.paper_gain: the printed cells' difference
        item = _item(name, spec, b, v, m, paper_gain)
        item["paper_sign"] = sign
        if len(row):
            _measured(item, row.iloc[0], m)
        out.append(item)
    return out + _trend_claims(name, spec, df) + _ratio_claims(name, spec, df)


def _trend_claims(name: str, spec: dict, df: pd.DataFrame) -> list[dict]:
    """The ``trend_claims`` of an ablation table: one dict per claim, measured on the row of
    its ``to`` value (the paired gain over the row at ``from``, :func:`oca_bench.report.tables.
    build_table`), with ``kind`` "trend", the parameter, ``from``, ``to`` and the quote."""
    out = []
    p = (spec.get("param") or {}).get("name")
    b, v = spec["rows"]["baselines"][0], spec["rows"]["variants"][0]
    for t in spec.get("trend_claims") or []:
        m = t["metric"]
        item = _item(name, spec, b, v, m, float(t["gain_pct"]) / 100.0)
        item.update(kind="trend", param=p, quote=t["quote"], **{"from": t["from"], "to": t["to"]})
        item["method"] += f", {p} {t['from']} \u2192 {t['to']}"
        if p in df and len(df):
            row = df[df[p].astype(float) == float(t["to"])]
            if len(row):
                _measured(item, row.iloc[0], m)
        out.append(item)
    return out


def _ratio_claims(name: str, spec: dict, df: pd.DataFrame) -> list[dict]:
    """The ``ratio_claims`` of a table (Table 11): our ratio and interval as ``gain`` / ``lo``
    / ``hi``, the printed ratio as ``paper_gain``, ``kind`` "ratio" and ``bound``; no MDE."""
    out = []
    for r in spec.get("ratio_claims") or []:
        b, v, m = r["baseline"], r["variant"], r["metric"]
        item = _item(name, spec, b, v, m, float(r["ratio"]))
        item.update(kind="ratio", bound=r["bound"], relative_to=r["relative_to"], quote=r["quote"])
        item["method"] += f" / {paper_mod.method_label(b, r['relative_to'])}"
        row = df[(df.get("baseline") == b) & (df.get("variant") == v)] if len(df) else df
        if len(row):
            _measured(item, row.iloc[0], m, kind="_ratio")
            if not math.isnan(item["lo"]):
                item["test"] = "crossed_t on log time"
        out.append(item)
    return out


NOT_RUN = "not run"  # a claim whose cell the run did not evaluate (no verdict can be read)
COUNTED = (*verdicts_mod.VERDICTS, NOT_RUN)


def _item(name: str, spec: dict, b: str, v: str, m: str, paper_gain: float) -> dict:
    """A claim before it is measured: missing, not run."""
    return {
        "table": name,
        "paper_label": spec["paper_label"],
        "method": paper_mod.method_label(b, v),
        "baseline": b,
        "variant": v,
        "metric": m,
        "kind": "gain",
        "paper_gain": paper_gain,
        "paper_sign": None,
        "gain": math.nan,
        "lo": math.nan,
        "hi": math.nan,
        "p": math.nan,
        "p_one_sided": math.nan,
        "p_holm": math.nan,
        "mde": math.nan,
        "resolves": None,
        "test": None,  # no cell: no test ran
        "pairs": 0,
        "seeds": 0,
        "status": "missing",
        "verdict": NOT_RUN,
        "note": None,
    }


_COLUMNS = (  # claim key -> the table column's suffix after "<metric>_gain" (or "_ratio")
    ("gain", ""),
    ("lo", "_lo"),
    ("hi", "_hi"),
    ("p", "_p"),
    ("p_one_sided", "_p_one_sided"),
    ("p_holm", "_p_holm"),
    ("mde", "_mde"),
)


def _measured(item: dict, r: pd.Series, m: str, kind: str = "_gain") -> None:
    """In place: a claim's numbers from its row ``r`` of the built table, metric ``m``, from
    the columns ``<m><kind>...`` (``_gain``; a cost ratio's ``_ratio``: a column the table
    lacks is NaN)."""
    item.update(status=r["status"], pairs=int(r["pairs"]), seeds=int(r["seeds"]))
    for k, col in _COLUMNS:
        item[k] = _float(r.get(f"{m}{kind}{col}"))
    test = r.get(f"{m}{kind}_test")
    if isinstance(test, str) and test:
        item["test"] = test
    verdict = r.get(f"{m}_verdict")  # None or NaN (pandas' missing string) without one
    item["verdict"] = verdict_of(item["status"], verdict)
    note = r.get("verdict_note")
    item["note"] = note if isinstance(note, str) and note else None
    item["resolves"] = verdicts_mod.resolves(item["mde"], item["paper_gain"])


def verdict_of(status, verdict) -> str:
    """A claim's verdict: ``verdict`` where it is one of :data:`COUNTED`; otherwise "not run"
    for a cell the run did not evaluate (status "missing"), else "inconclusive" (no verdict
    could be read: a store from before the verdicts held NaN there)."""
    if isinstance(verdict, str) and verdict in COUNTED:
        return verdict
    return NOT_RUN if status == "missing" else "inconclusive"


def _float(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _claim_count(items: list[dict]) -> str:
    """How many claims: "8 printed gains"; of several kinds "6 claims (4 printed gains, 2
    argued)", "14 claims (4 printed gains, 10 trends)", or "4 claims argued in words"."""
    kinds = Counter("argued" if i.get("paper_sign") else i.get("kind") or "gain" for i in items)
    if set(kinds) == {"gain"}:
        return f"{len(items)} printed gains"
    if set(kinds) == {"argued"}:
        return f"{len(items)} claims argued in words"
    names = {"gain": "printed gains", "argued": "argued", "trend": "trends", "ratio": "cost ratio"}
    parts = [f"{kinds[k]} {names[k]}" for k in names if kinds.get(k)]
    return f"{len(items)} claims ({', '.join(parts)})"


def _p(x) -> str:
    return "—" if stats.is_missing(x) else f"{float(x):.3g}"


def _num(i: dict, key: str) -> float:
    """``i[key]`` as a float, NaN where absent (a claims.json of an older store)."""
    return _float(i.get(key))


def claims_markdown(items: list[dict], title: str = "Claims") -> str:
    """Claims (:func:`table_claims` dicts; with ``q`` where :func:`summarise` added it) as a
    markdown section: the verdict counts, one row per claim (our gain and interval, the test's
    two-sided p, the one-sided p in the paper's direction after Holm within its table, the
    q-value where given, the MDE, what it rests on, the verdict with its one-seed label), then
    the verdict rules (:data:`oca_bench.report.verdicts.RULES`)."""
    counts = Counter(i["verdict"] for i in items)
    with_q = any("q" in i for i in items)
    unresolved = sum(1 for i in items if i.get("resolves") is False)
    head = ["table", "method", "metric", "paper gain", "our gain [95% interval]", "p (test)"]
    head += ["p one-sided, Holm"] + (["q (BH)"] if with_q else [])
    head += ["MDE (80% power)", "pairs x seeds", "verdict"]
    lines = [
        f"### {title}",
        "",
        ", ".join(f"{counts.get(v, 0)} {v}" for v in COUNTED if v != NOT_RUN or counts.get(v))
        + f" of {_claim_count(items)}"
        + (f"; {unresolved} where the test {verdicts_mod.CANNOT_RESOLVE}." if unresolved else "."),
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for i in items:
        lines.append("| " + " | ".join(_claim_cells(i, with_q)) + " |")
    lines += ["", verdicts_mod.RULES]
    kinds = {i.get("kind") for i in items}
    lines += [verdicts_mod.TREND_RULES] if "trend" in kinds else []
    lines += [verdicts_mod.RATIO_RULES] if "ratio" in kinds else []
    return "\n".join(lines) + "\n"


def _claim_cells(i: dict, with_q: bool) -> list[str]:
    """One claim's row of :func:`claims_markdown`."""
    lo, hi, p = _num(i, "lo"), _num(i, "hi"), _num(i, "p")
    ours = stats.format_gain(_num(i, "gain"), lo, hi, p) if not math.isnan(lo) else i["status"]
    paper = stats.format_number(_num(i, "paper_gain"), plus=True)
    if i.get("paper_sign"):
        paper = f"{i['paper_sign']} (argued)"
    if i.get("kind") == "ratio":  # a cost ratio: "x1.021 [x0.990, x1.050]", "at most x1.045"
        x = lambda k: f"\u00d7{_num(i, k):.3f}"  # noqa: E731
        ours = f"{x('gain')} [{x('lo')}, {x('hi')}]" if not math.isnan(lo) else i["status"]
        paper = f"at most {x('paper_gain')}"
    table = i["paper_label"] + (f" ({i['job']})" if i.get("job") else "")  # a sweep's job
    verdict = f"**{i['verdict']}**" + (f" ({i['note']})" if i.get("note") else "")
    if i.get("check_run"):  # the claim rests on a pipeline check, not a measurement
        verdict += f" [{i['check_run']} run: checks the pipeline only]"
    cells = [table, i["method"], i["metric"], paper, ours]
    cells += ["—" if math.isnan(p) else f"{p:.3g} ({i['test']})", _p(i.get("p_holm"))]
    cells += [_p(i.get("q"))] if with_q else []
    mde = verdicts_mod.mde_label(_num(i, "mde"), None if i.get("paper_sign") else i["paper_gain"])
    return cells + [mde, f"{i['pairs']} x {i['seeds']}", verdict]


def add_q_values(items: list[dict]) -> int:
    """In place: each claim's Benjamini-Hochberg ``q`` over the one-sided p-values of all
    ``items`` (a claim without one, NaN; a claims.json without ``p_one_sided`` has it made from
    its two-sided p, :func:`oca_bench.report.verdicts.one_sided`). Returns how many had a p."""
    one = []
    for i in items:
        p1 = _num(i, "p_one_sided")
        if math.isnan(p1):
            direction = {"+": 1.0, "-": -1.0}.get(i.get("paper_sign") or "", _num(i, "paper_gain"))
            p1 = verdicts_mod.one_sided(_num(i, "p"), _num(i, "gain"), direction)
        one.append(p1)
    for i, q in zip(items, verdicts_mod.benjamini_hochberg(one)):
        i["q"] = float(q)
    return sum(1 for x in one if not math.isnan(x))


def multiplicity_line(items: list[dict], tested: int) -> str:
    """One line: how many claims were judged and what multiplicity control is used."""
    tables = len({(i["table"], i.get("job")) for i in items})
    return (
        f"{len(items)} claims judged ({tested} with a p-value) in {tables} table(s): verdicts use "
        "the one-sided p in the paper's direction, Holm-adjusted within each table's family of "
        "claims (family-wise error 5% per table); q = Benjamini-Hochberg over the "
        f"{tested} one-sided p-values of the whole store (false discovery rate)."
    )


def summarise(uri: str, artifact_root=None) -> str:
    """The claims of the newest finished table run of every experiment in the store (read-only:
    ``artifact_root`` is not used; each experiment keeps its own artifact location), with
    Benjamini-Hochberg q-values across all of them (:func:`add_q_values`) and one line on the
    multiplicity control (:func:`multiplicity_line`)."""
    items, sources = store_claims(uri)
    return summary_text(items, sources)


def summary_text(items: list[dict], sources: list[str]) -> str:
    """:func:`summarise`'s text from :func:`store_claims`' answer; adds ``q`` to ``items``."""
    if not sources:
        return "no finished table run with claims in this store\n"
    tested = add_q_values(items)
    text = multiplicity_line(items, tested) + "\n\n"
    scales = sorted({i["scale"] for i in items if i.get("scale")})
    if len(scales) > 1:  # never mixed silently
        text += f"**The experiments ran at different scales ({', '.join(scales)})**: "
        text += "each claim's run and scale are in the sources below.\n\n"
    checks = sum(1 for i in items if i.get("check_run"))
    if checks:
        text += f"**{checks} of {len(items)} claims rest on pipeline checks** (debug or smoke "
        text += "runs, marked in their verdict): no finished measurement of their experiment.\n\n"
    text += claims_markdown(items, "The paper's claims, measured")
    return text + "\nFrom " + "; ".join(sources) + ".\n"


def store_claims(uri: str) -> tuple[list[dict], list[str]]:
    """The claims (``claims.json``) of the newest finished table run of every experiment in
    the store, and where each experiment's came from ("name: run ID")."""
    client = open_store(uri)
    items: list[dict] = []
    sources = []
    for name in store_experiments(client):
        reader = ExperimentReader(client, uri, client.get_experiment_by_name(name))
        parents = reader.search({TAG + "kind": "table"}, statuses=("FINISHED",))
        for r in prefer_measurements(parents):
            got = reader.load_dict(r.info.run_id, "claims.json")
            if got is not None:
                check = check_run(r)
                scale = scale_of(r.data.tags, r.data.params) or "?"
                for i in got:
                    i["verdict"] = verdict_of(i.get("status"), i.get("verdict"))
                    i["scale"], i["run_id"] = scale, r.info.run_id
                    if check:
                        i["check_run"] = check
                items += got
                what = f", a pipeline check ({check})" if check else ""
                sources.append(f"{name}: run {r.info.run_id} (scale={scale}{what})")
                break
    return items, sources
