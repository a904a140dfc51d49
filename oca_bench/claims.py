"""The paper's claims against our measurements.

A claim is a gain the paper printed (``printed_gains`` of ``experiments/<table>.yaml``: X+OCA or
X+Zero-OCA over X+Ref, in points of a metric) or argued for in words with a sign only
(``argued_gains``: Sec. 4.2's design choices). Its verdict comes from our paired interval of
the same gain (:func:`oca_bench.tables.build_table`): **reproduced** (it excludes 0 on the
paper's side), **contradicted** (on the other side), **inconclusive** (it contains 0, or the
cell is missing / failed).

- :func:`table_claims` (table name, built table) -> one dict per printed gain;
- :func:`claims_markdown` renders them (each table run logs ``claims.md`` and ``claims.json``;
  a sweep's table gives each claim once per job, naming it: ``job``);
- :func:`summarise` reads the newest finished table run of every experiment in a store
  (``python -m oca_bench.tables --claims``).
"""

from __future__ import annotations

import math
from collections import Counter

import pandas as pd

from oca_bench import paper as paper_mod
from oca_bench import stats

VERDICTS = ("reproduced", "contradicted", "inconclusive")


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
        item = {
            "table": name,
            "paper_label": spec["paper_label"],
            "method": paper_mod.method_label(b, v),
            "baseline": b,
            "variant": v,
            "metric": m,
            "paper_gain": paper_gain,
            "paper_sign": sign,
            "gain": math.nan,
            "lo": math.nan,
            "hi": math.nan,
            "p": math.nan,
            "test": "mcnemar_exact" if m in stats.BINARY_METRICS else "paired_bootstrap",
            "pairs": 0,
            "seeds": 0,
            "status": "missing",
            "verdict": "inconclusive",
        }
        if len(row):
            r = row.iloc[0]
            item.update(status=r["status"], pairs=int(r["pairs"]), seeds=int(r["seeds"]))
            for k, col in (("gain", "_gain"), ("lo", "_gain_lo"), ("hi", "_gain_hi")):
                item[k] = _float(r.get(f"{m}{col}"))
            item["p"] = _float(r.get(f"{m}_gain_p"))
            item["verdict"] = r.get(f"{m}_verdict") or "inconclusive"
        out.append(item)
    return out


def _float(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _claim_count(items: list[dict]) -> str:
    """How many claims: "8 printed gains"; with gains argued in words "6 claims (4 printed
    gains, 2 argued)" or "4 claims argued in words"."""
    argued = sum(1 for i in items if i.get("paper_sign"))
    if not argued:
        return f"{len(items)} printed gains"
    if argued == len(items):
        return f"{argued} claims argued in words"
    return f"{len(items)} claims ({len(items) - argued} printed gains, {argued} argued)"


def claims_markdown(items: list[dict], title: str = "Claims") -> str:
    counts = Counter(i["verdict"] for i in items)
    lines = [
        f"### {title}",
        "",
        ", ".join(f"{counts.get(v, 0)} {v}" for v in VERDICTS) + f" of {_claim_count(items)}.",
        "",
        "| table | method | metric | paper gain | our gain [95% interval] | p (test) "
        "| pairs x seeds | verdict |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for i in items:
        ours = (
            stats.format_gain(i["gain"], i["lo"], i["hi"], i["p"])
            if not math.isnan(i["lo"])
            else i["status"]
        )
        p = "—" if math.isnan(i["p"]) else f"{i['p']:.3g} ({i['test']})"
        paper = stats.format_number(i["paper_gain"], plus=True)
        if i.get("paper_sign"):
            paper = f"{i['paper_sign']} (argued)"
        table = i["paper_label"] + (f" ({i['job']})" if i.get("job") else "")  # a sweep's job
        lines.append(
            f"| {table} | {i['method']} | {i['metric']} | {paper} | {ours} | {p} | "
            f"{i['pairs']} x {i['seeds']} | **{i['verdict']}** |"
        )
    return "\n".join(lines) + "\n"


def summarise(uri: str, artifact_root=None) -> str:
    """The claims of the newest finished table run of every experiment in the store (read-only:
    ``artifact_root`` is not used; each experiment keeps its own artifact location)."""
    from oca_bench.tables_cli import ExperimentReader, open_store, store_experiments
    from oca_bench.tracking import TAG

    client = open_store(uri)
    items: list[dict] = []
    sources = []
    for name in store_experiments(client):
        reader = ExperimentReader(client, uri, client.get_experiment_by_name(name))
        for r in reader.search({TAG + "kind": "table"}, statuses=("FINISHED",)):
            got = reader.load_dict(r.info.run_id, "claims.json")
            if got is not None:
                items += got
                sources.append(f"{name}: run {r.info.run_id}")
                break
    if not sources:
        return "no finished table run with claims in this store\n"
    text = claims_markdown(items, "The paper's claims, measured")
    return text + "\nFrom " + "; ".join(sources) + ".\n"
