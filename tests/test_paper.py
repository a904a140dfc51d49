"""The paper's published numbers (experiments/*.yaml) against the paper's tex, and the loader's
validation. The tex is parsed here with its own regexes, independently of the YAML files."""

from __future__ import annotations

import itertools
import re
import shutil
from pathlib import Path

import pandas as pd
import pytest

from oca_bench import PAPER_DIR, REPO_ROOT
from oca_bench.data.frames import FORMATS
from oca_bench.models.baselines import adapter_class, available_adapters
from oca_bench.report import paper
from oca_bench.report.paper import (
    BASELINES,
    EXPERIMENTS,
    LONG_COLUMNS,
    PaperTableError,
    list_paper_tables,
    load_paper_table,
    paper_tables_for,
    paper_values,
)

TEX_CANDIDATES = [
    REPO_ROOT.parent / "shared" / "reference" / "oca_paper.tex",
    REPO_ROOT / "shared" / "reference" / "oca_paper.tex",
    REPO_ROOT / "reference" / "oca_paper.tex",
]
LABEL_TO_KEY = {
    "Matr": "matr",
    "Flow-I2P": "flow_i2p",
    "Bridge": "bridge",
    "CA-I2P": "ca_i2p",
    "LDF-I2P": "ldf_i2p",
}


@pytest.fixture(scope="module")
def tex() -> str:
    for path in TEX_CANDIDATES:
        if path.is_file():
            return path.read_text()
    pytest.skip("the paper's LaTeX source (../shared/reference/oca_paper.tex) not found")


def tabular_before(tex: str, label: str) -> str:
    """The tabular body of the table whose \\label is `label`."""
    end = tex.index(f"\\label{{{label}}}")
    start = tex.rindex("\\begin{tabular}", 0, end)
    return tex[start : tex.index("\\end{tabular}", start)]


def cell(table: dict, metric: str, **keys) -> float:
    hits = [
        r[metric]
        for r in table["values"]
        if all(r.get(k) == v for k, v in keys.items()) and metric in r
    ]
    assert len(hits) == 1, (table["name"], metric, keys, hits)
    return hits[0]


# ------------------------------------------------------------------ every file parses


def test_every_table_loads_and_validates():
    names = list_paper_tables()
    expected = {
        "standard",
        "fine_tuning_rgbd_v2",
        "fine_tuning_tum",
        "fine_tuning_scannet",
        "zero_shot",
        "propagation_methods",
        "ablation_T",
        "ablation_tau",
        "ablation_gamma",
        "ablation_omega",
        "runtime",
        "prior_knowledge",
        "geotransformer_3dmatch",
    }
    assert expected <= set(names)
    labels = set()
    for name in names:
        table = load_paper_table(name)
        assert table["name"] == name
        df = paper_values(name)
        assert list(df.columns) == LONG_COLUMNS
        if not table.get("published", True):  # a table of ours (ablation_design): no numbers
            assert df.empty and table["experiment"] is not None
            continue
        labels.add(table["paper_label"])
        assert len(df) > 0 and df["value"].notna().all()
    # the paper has 13 table environments, each recorded once; figures with printed numbers too
    assert {x for x in labels if x.startswith("Table")} == {f"Table {i}" for i in range(1, 14)}
    assert {x for x in labels if not x.startswith("Table")} == {"Fig. 8"}
    # every experiment the paper has a table for is mapped
    for experiment in EXPERIMENTS:
        assert paper_tables_for(experiment), experiment
    assert paper_tables_for("fine_tuning") == [
        "fine_tuning_rgbd_v2",
        "fine_tuning_scannet",
        "fine_tuning_tum",
    ]


def test_zero_shot_grid():
    table = load_paper_table("zero_shot")
    assert table["experiment"] == "zero_shot"
    assert (table["source"], table["target"]) == ("seven_scenes", "scannet")
    df = paper_values("zero_shot")
    cells = set(zip(df["baseline"], df["variant"]))
    want = set(
        itertools.product(["matr", "flow_i2p", "bridge", "ldf_i2p"], ["ref", "oca", "zero_oca"])
    )
    assert cells == want
    assert sorted(df["metric"].unique()) == ["IR", "RR"]
    assert len(df) == 4 * 3 * 2


def test_spot_values_literal():
    """A few cells as read from the tex by hand."""
    assert cell(load_paper_table("standard"), "RR", baseline="matr", variant="oca") == 0.552
    zs = load_paper_table("zero_shot")
    assert cell(zs, "RR", baseline="flow_i2p", variant="zero_oca") == 0.414
    assert cell(load_paper_table("ablation_T"), "RR", T=4) == 0.575
    assert cell(load_paper_table("runtime"), "time_s", variant="oca") == 0.138


# ------------------------------------------------------------------ against the tex


ROW_RE = re.compile(
    r"^(Matr|Flow-I2P|Bridge|CA-I2P|LDF-I2P)\\cite\{[^}]*\}(\+\\texttt\{Ref\}|\+OCA)?\s*&"
    r"\s*(?:\\textbf\{)?([0-9.]+)\}?\s*&\s*(?:\\textbf\{)?([0-9.]+)",
    re.M,
)


@pytest.mark.parametrize(
    "name, label",
    [
        ("standard", "table:exp_1"),
        ("fine_tuning_rgbd_v2", "table:exp_2"),
        ("fine_tuning_tum", "table:exp_3"),
        ("fine_tuning_scannet", "table:exp_4"),
    ],
)
def test_row_tables_match_tex(tex, name, label):
    rows = ROW_RE.findall(tabular_before(tex, label))
    assert len(rows) == 15
    table = load_paper_table(name)
    assert table["tex_label"] == label
    suffix_to_variant = {"": "base", "+\\texttt{Ref}": "ref", "+OCA": "oca"}
    for base_label, suffix, ir, rr in rows:
        keys = {"baseline": LABEL_TO_KEY[base_label], "variant": suffix_to_variant[suffix]}
        assert cell(table, "IR", **keys) == float(ir), keys
        assert cell(table, "RR", **keys) == float(rr), keys
    assert len(table["values"]) == 15


@pytest.mark.parametrize(
    "name, label, symbol",
    [
        ("ablation_T", "table:exp_ab_1", r"$T$"),
        ("ablation_tau", "table:exp_ab_2", r"$\tau$"),
        ("ablation_gamma", "table:exp_ab_3", r"$\gamma$"),
        ("ablation_omega", "table:exp_ab_4", r"$\omega$"),
    ],
)
def test_ablation_tables_match_tex(tex, name, label, symbol):
    body = tabular_before(tex, label)

    def numbers(head: str) -> list[float]:
        line = next(ln for ln in body.splitlines() if ln.strip().startswith(head))
        return [float(x) for x in re.findall(r"[0-9]+(?:\.[0-9]+)?", line.split("&", 1)[1])]

    grid, ir, rr = numbers(symbol), numbers("IR"), numbers("RR")
    table = load_paper_table(name)
    param = table["param"]
    assert param["values"] == grid
    for value, ir_v, rr_v in zip(grid, ir, rr):
        assert cell(table, "IR", **{param["name"]: value}) == ir_v
        assert cell(table, "RR", **{param["name"]: value}) == rr_v
    assert len(table["values"]) == len(grid)
    # the shaded default column is the Matr+OCA cell of Table 1
    std = load_paper_table("standard")
    for metric in ("IR", "RR"):
        assert cell(table, metric, **{param["name"]: param["default"]}) == cell(
            std, metric, baseline="matr", variant="oca"
        )


def test_zero_shot_matches_tex(tex):
    body = tabular_before(tex, "table:exp_5")
    lines = [ln for ln in body.splitlines() if re.match(r"^(IR|RR) &", ln.strip())]
    assert len(lines) == 4  # two blocks, each with an IR and an "RR" row
    table = load_paper_table("zero_shot")
    blocks = [("matr", "flow_i2p"), ("bridge", "ldf_i2p")]
    for (ir_line, rr_line), (left, right) in zip([lines[0:2], lines[2:4]], blocks):
        for line, metric in ((ir_line, "IR"), (rr_line, "RR")):
            # drop the gain superscripts ($^\mathbf{+3\%}$), keep the cells
            cells = re.sub(r"\$\^\\mathbf\{\+[0-9]+\\%\}\$", "", line)
            nums = [float(x) for x in re.findall(r"0\.[0-9]+", cells)]
            assert len(nums) == 6
            for baseline, chunk in ((left, nums[:3]), (right, nums[3:])):
                for variant, value in zip(["ref", "oca", "zero_oca"], chunk):
                    assert cell(table, metric, baseline=baseline, variant=variant) == value
    # the typo: the LDF-I2P block's second row is labelled IR in the tex
    assert lines[3].split("&")[4].strip() == "IR"
    assert "IR" in table["notes"] and "typo" in table["notes"].lower()


def test_runtime_and_appendix_match_tex(tex):
    body = tabular_before(tex, "table:exp_ab_5")
    times = dict(re.findall(r"^(Matr\S*)\s*&\s*([0-9.]+)", body, re.M))
    runtime = load_paper_table("runtime")
    assert cell(runtime, "time_s", variant="base") == float(times["Matr\\cite{2d3d-matr}"])
    assert cell(runtime, "time_s", variant="oca") == float(times["Matr+OCA"])

    body = tabular_before(tex, "tab:ape_1")
    pct = [
        [float(x) for x in re.findall(r"([0-9]+\.[0-9])\}?\\%", ln)]
        for ln in body.splitlines()
        if "GeoTransformer" in ln
    ]
    geo = load_paper_table("geotransformer_3dmatch")
    grid = geo["param"]["values"]
    for (metric, variant), row in zip(
        [("IR", "base"), ("IR", "oca"), ("RR", "base"), ("RR", "oca")], pct
    ):
        assert [cell(geo, metric, variant=variant, num_points=n) for n in grid] == row

    for name, label in (
        ("propagation_methods", "table:exp_6"),
        ("prior_knowledge", "table:exp_extend_1"),
    ):
        body = tabular_before(tex, label)
        table = load_paper_table(name)
        for metric in ("IR", "RR"):
            line = next(ln for ln in body.splitlines() if ln.strip().startswith(metric))
            nums = [float(x) for x in re.findall(r"0\.[0-9]+", line)]
            assert [r[metric] for r in table["values"]] == nums


def test_printed_gains_are_ocas_margin_over_ref():
    """Every blue superscript is RR(variant) - RR(ref) in points, except the one the notes flag
    (Table 6's gains over Matr+OCA, read off its values, too)."""
    mismatches = []
    for name in list_paper_tables():
        table = load_paper_table(name)
        for g in table.get("printed_gains") or []:
            new = cell(table, g["metric"], baseline=g["baseline"], variant=g["variant"])
            rb, sep, rv = g["relative_to"].partition("/")  # a cell "baseline/variant" or a variant
            rb, rv = (rb, rv) if sep else (g["baseline"], g["relative_to"])
            old = cell(table, g["metric"], baseline=rb, variant=rv)
            if abs(100 * (new - old) - g["gain_pct"]) > 0.7:
                mismatches.append((name, g["baseline"]))
    assert mismatches == [("fine_tuning_tum", "matr")]
    assert "8" in load_paper_table("fine_tuning_tum")["notes"]


SUPERSCRIPT_RE = re.compile(r"\$\^\\mathbf\{([+-][0-9]+)\\%\}\$")
GRID_ROW_RE = re.compile(
    r"^(Matr|Flow-I2P|Bridge|CA-I2P|LDF-I2P)\\cite\{[^}]*\}(\+\\texttt\{Ref\}|\+OCA)?\s*&(.*)$",
    re.M,
)


def plain_text(tex: str) -> str:
    """The tex's words: citations dropped, \\texttt{X} -> X, braces and line breaks gone."""
    text = re.sub(r"\s*~?\\cite\s*\{[^}]*\}", "", tex)
    text = re.sub(r"\\texttt\{([^}]*)\}", r"\1", text)
    return re.sub(r"\s+", " ", text.replace("{", "").replace("}", ""))


def tex_grid(tex: str, label: str) -> dict:
    """Tables 1-4 as printed: (baseline, variant) -> (IR, RR, RR superscript in points or None)."""
    variants = {"": "base", "+\\texttt{Ref}": "ref", "+OCA": "oca"}
    out = {}
    for label_, suffix, rest in GRID_ROW_RE.findall(tabular_before(tex, label)):
        sup = SUPERSCRIPT_RE.findall(rest)
        ir, rr = (float(x) for x in re.findall(r"0\.[0-9]+", SUPERSCRIPT_RE.sub("", rest))[:2])
        out[LABEL_TO_KEY[label_], variants[suffix]] = (ir, rr, int(sup[0]) if sup else None)
    return out


def tex_zero_shot(tex: str) -> dict:
    """Table 5 as printed: (baseline, variant) -> (IR, RR, RR superscript or None); the LDF-I2P
    block's RR row is labelled IR in the tex, so rows go by position (IR, RR per block)."""
    body = tabular_before(tex, "table:exp_5")
    lines = [ln for ln in body.splitlines() if re.match(r"^(IR|RR) &", ln.strip())]
    out: dict = {}
    for (ir_line, rr_line), pair in zip(
        [lines[0:2], lines[2:4]], [("matr", "flow_i2p"), ("bridge", "ldf_i2p")]
    ):
        irs = [float(x) for x in re.findall(r"0\.[0-9]+", ir_line)]
        cells = [c for c in rr_line.split("&") if re.search(r"0\.[0-9]+", c)]
        for k, (baseline, variant) in enumerate(
            itertools.product(pair, ["ref", "oca", "zero_oca"])
        ):
            sup = SUPERSCRIPT_RE.findall(cells[k])
            rr = float(re.findall(r"0\.[0-9]+", SUPERSCRIPT_RE.sub("", cells[k]))[0])
            out[baseline, variant] = (irs[k], rr, int(sup[0]) if sup else None)
    return out


GRID_TABLES = [
    ("standard", "table:exp_1"),
    ("fine_tuning_rgbd_v2", "table:exp_2"),
    ("fine_tuning_tum", "table:exp_3"),
    ("fine_tuning_scannet", "table:exp_4"),
    ("zero_shot", "table:exp_5"),
]


@pytest.mark.parametrize("name, label", GRID_TABLES)
def test_every_gain_of_tables_1_to_5_is_the_tex_s(tex, name, label):
    """Read off the tex, independently of the YAML: each RR superscript is a printed RR gain
    (no quote), and each X+OCA / X+Zero-OCA IR over X+Ref of the same baseline is a printed IR
    gain = the difference of the tex's cells in points, rounded to 0.1 (Tables 1-4: gains;
    Table 5: decreases), with a quote that is the tex's words. Nothing else is claimed."""
    grid = tex_zero_shot(tex) if name == "zero_shot" else tex_grid(tex, label)
    want = {}
    for (b, v), (ir, _rr, sup) in grid.items():
        if v in ("oca", "zero_oca"):
            want[b, v, "IR"] = round(100 * (ir - grid[b, "ref"][0]), 1)
            assert sup is not None, (b, v)  # every X+OCA / X+Zero-OCA RR cell has one
            want[b, v, "RR"] = sup
    table = load_paper_table(name)
    got = {(g["baseline"], g["variant"], g["metric"]): g for g in table["printed_gains"]}
    assert len(got) == len(table["printed_gains"])
    assert {k: got[k]["gain_pct"] for k in got} == want
    words = plain_text(tex)
    for (b, v, m), g in got.items():
        assert g["relative_to"] == "ref"
        assert ("quote" in g) == (m == "IR"), (b, v, m)  # a superscript needs no quote
        if m == "IR":
            assert g["quote"] in words, g["quote"]
            assert (g["gain_pct"] < 0) == (name == "zero_shot"), (b, v)
    # hand-read spot checks: Table 1 Flow-I2P 0.530 - 0.459, Table 5 Flow-I2P Zero-OCA
    # 0.210 - 0.310, Table 3 Matr 0.703 - 0.629
    spot = {"standard": ("flow_i2p", "oca", 7.1), "zero_shot": ("flow_i2p", "zero_oca", -10.0)}
    spot["fine_tuning_tum"] = ("matr", "oca", 7.4)
    if name in spot:
        b, v, gain = spot[name]
        assert got[b, v, "IR"]["gain_pct"] == gain


def test_table_6s_gains_are_differences_with_the_text_s_words(tex):
    table = load_paper_table("propagation_methods")
    words = plain_text(tex)
    for g in table["printed_gains"]:
        assert g["quote"] in words
    body = tabular_before(tex, "table:exp_6")
    for metric in ("IR", "RR"):
        line = next(ln for ln in body.splitlines() if ln.strip().startswith(metric))
        oca, *others = [float(x) for x in re.findall(r"0\.[0-9]+", line)]
        got = [g["gain_pct"] for g in table["printed_gains"] if g["metric"] == metric]
        assert got == [round(100 * (x - oca), 1) for x in others]


CLAIMS_PER_TABLE = {  # printed + argued claims: the README's count table
    "standard": (10, 0),
    "fine_tuning_rgbd_v2": (10, 0),
    "fine_tuning_tum": (10, 0),
    "fine_tuning_scannet": (10, 0),
    "zero_shot": (16, 0),
    "propagation_methods": (6, 0),
    "ablation_design": (0, 4),
}


def test_claims_per_table():
    """77 claims: 66 gains of a row over its reference (38 before the IR gains of Tables 1-4
    (20) and the IR decreases of Table 5 (8)), 10 trends of the ablations (Tables 7-10) and
    Table 11's cost; the claims the tables give are exactly these."""
    from oca_bench.report.claims import argued_gains, printed_gains, table_claims
    from oca_bench.report.tables import build_table

    got, trends, ratios, total = {}, {}, {}, 0
    for name in list_paper_tables():
        table = load_paper_table(name)
        n = (len(printed_gains(table)), len(argued_gains(table)))
        if n != (0, 0):
            got[name] = n
        if table.get("trend_claims"):
            trends[name] = len(table["trend_claims"])
        if table.get("ratio_claims"):
            ratios[name] = len(table["ratio_claims"])
        if table["experiment"] is not None:
            total += len(table_claims(name, build_table(name, pd.DataFrame())))
    assert got == CLAIMS_PER_TABLE
    assert sum(a + b for a, b in got.values()) == 66
    want = {"ablation_T": 4, "ablation_tau": 1, "ablation_gamma": 4, "ablation_omega": 1}
    assert trends == want and ratios == {"runtime": 1}
    assert total == 77


@pytest.mark.parametrize(
    "old, new, message",
    [
        (
            "gain_pct: 3}",
            "gain_pct: 3, quotes: x}",
            r"printed_gains\[0\]\.quotes: unknown key \(set to 'x'\); "
            r"valid keys of printed_gains\[0\]: .*, quote$",
        ),
        (
            "gain_pct: 3}",
            'gain_pct: 3, quote: " "}',
            r"printed_gains\[0\]\.quote=' ': a blank string; expected a non-empty",
        ),
        (
            "gain_pct: 9}",
            "gain_pct: 3}\n  - {baseline: matr, variant: zero_oca, metric: RR, "
            "relative_to: ref, gain_pct: 9}",
            r"printed_gains\[2\] repeats the claim matr/zero_oca/RR",
        ),
    ],
)
def test_bad_printed_gains_raise(fake_root, old, new, message):
    _edit(fake_root, old, new)
    with pytest.raises(PaperTableError, match=message):
        load_paper_table("zero_shot", root=fake_root)


def test_as_fraction_converts_percent_only():
    geo = paper_values("geotransformer_3dmatch", as_fraction=True)
    assert set(geo["unit"]) == {"fraction"} and geo["value"].max() < 1
    std = paper_values("standard", as_fraction=True)
    assert std["value"].tolist() == paper_values("standard")["value"].tolist()


def test_regenerated_tables_use_our_names():
    for name in list_paper_tables():
        table = load_paper_table(name)
        if table["experiment"] is None:
            continue
        assert table["command"].startswith("python -m oca_bench ")
        assert set(table["rows"]["baselines"]) <= set(available_adapters())
        assert {table["source"], table["target"]} <= set(FORMATS)
        assert "extra_names" not in table


def test_names_derive_from_the_registry_and_the_readers():
    """No name list of its own: the paper's baselines in Table 1's order, labels from the
    adapter classes, datasets = the reader formats."""
    # the paper's five X baselines (Table 1 first), then Table 6's Diff-Reg
    assert BASELINES == ("matr", "flow_i2p", "bridge", "ca_i2p", "ldf_i2p", "diff_reg")
    assert paper.BASELINE_LABELS == {n: adapter_class(n).label for n in BASELINES}
    assert paper.DATASETS == FORMATS
    assert paper.method_label("ldf_i2p", "zero_oca") == "LDF-I2P (proxy)+Zero-OCA"
    assert paper.method_label("not_registered", "ref") == "not_registered+Ref"


def test_a_registered_extra_baseline_may_appear_in_a_table(fake_root, monkeypatch):
    from oca_bench.models.baselines import BaselineAdapter
    from oca_bench.models.baselines import base as registry

    rows = "baselines: [matr, flow_i2p, bridge, ldf_i2p"
    _edit(fake_root, rows, rows + ", toy_p")
    with pytest.raises(PaperTableError, match="unknown baseline in rows 'toy_p'"):
        load_paper_table("zero_shot", root=fake_root)
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    registry.register_adapter(type("T", (BaselineAdapter,), {"name": "toy_p", "label": "P"}))
    # now toy_p is a known name: the error is the missing grid cell, not the name
    with pytest.raises(PaperTableError, match="no record for toy_p"):
        load_paper_table("zero_shot", root=fake_root)
    assert paper.BASELINE_LABELS["toy_p"] == "P"


# ------------------------------------------------------------------ validation errors


@pytest.fixture
def fake_root(tmp_path: Path) -> Path:
    (tmp_path / "experiments").mkdir()
    shutil.copy(PAPER_DIR / "zero_shot.yaml", tmp_path / "experiments")
    return tmp_path


def _edit(root: Path, old: str, new: str) -> None:
    path = root / "experiments" / "zero_shot.yaml"
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("caption:", "captions:", "caption is missing: expected a string"),
        (
            "{baseline: matr, variant: ref,",
            "{baseline: mat, variant: ref,",
            "unknown values[0] baseline 'mat'",
        ),
        (
            "{baseline: matr, variant: ref,",
            "{baseline: matr, variant: reff,",
            "unknown values[0] variant 'reff'",
        ),
        ("RR: 0.184}", "RR: 0.184", "malformed YAML"),
        ("RR: 0.184}", "RR: high}", "RR must be a finite number"),
        ("IR: 0.259,", "IRR: 0.259,", "unknown key(s) ['IRR']"),
        ("target: scannet", "target: scannett", "unknown target dataset 'scannett'"),
        (
            "  - {baseline: matr, variant: zero_oca, IR: 0.215, RR: 0.276}\n",
            "",
            "no record for matr+zero_oca",
        ),
        (
            "experiment: zero_shot",
            "experiment: zeroshot",
            "experiment='zeroshot': expected one of standard, fine_tuning",
        ),
        ("name: zero_shot", "name: zero", "differs from the file name"),
    ],
)
def test_bad_files_raise_naming_the_file(fake_root, old, new, message):
    load_paper_table("zero_shot", root=fake_root)  # the copy itself is valid
    _edit(fake_root, old, new)
    with pytest.raises(PaperTableError) as err:
        load_paper_table("zero_shot", root=fake_root)
    text = str(err.value)
    assert str(fake_root / "experiments" / "zero_shot.yaml") in text
    assert message in text


def test_missing_table_lists_known(fake_root):
    with pytest.raises(FileNotFoundError, match="known: zero_shot"):
        load_paper_table("table_99", root=fake_root)


def test_cell_gains_and_their_printed_gains_are_checked():
    """``gains_over`` may pair cells across baselines (Table 6: Diff-Reg over Matr+OCA), and a
    printed gain must be relative to its row's reference."""
    import copy

    from oca_bench.report.paper import gain_reference, reference_label, validate_paper_table

    table = load_paper_table("propagation_methods")
    assert gain_reference(table, "diff_reg", "base") == ("matr", "oca")
    assert gain_reference(table, "matr", "simple_fm") == ("matr", "oca")
    assert gain_reference(table, "matr", "oca") is None
    assert reference_label("matr/oca") == "Matr+OCA" and reference_label("ref") == "Ref"
    bad = copy.deepcopy(table)
    bad["gains_over"]["diff_reg/base"] = "matr/ref"  # not a cell of the table
    with pytest.raises(PaperTableError, match="gains_over.diff_reg/base"):
        validate_paper_table(bad)
    bad = copy.deepcopy(table)
    bad["printed_gains"][0]["relative_to"] = "oca"
    with pytest.raises(PaperTableError, match="not the row's gains_over reference"):
        validate_paper_table(bad)


def test_argued_gains_are_claims_with_a_sign():
    """Sec. 4.2 argues for softmax and normalised features in words: each alternative's gain
    over Matr+OCA is a claim with a sign and no number, and a bad entry is an error."""
    import copy

    from oca_bench.report.claims import argued_gains, printed_gains
    from oca_bench.report.paper import validate_paper_table

    table = load_paper_table("ablation_design")
    assert argued_gains(table) == {
        ("matr", v, m): -1.0 for v in ("oca_topk", "oca_raw") for m in ("IR", "RR")
    }
    assert printed_gains(table) == {} and table["published"] is False
    bad = copy.deepcopy(table)
    bad["argued_gains"][0]["sign"] = "down"
    with pytest.raises(
        PaperTableError, match=r"argued_gains\[0\]\.sign='down': expected one of \+, -"
    ):
        validate_paper_table(bad)
    bad = copy.deepcopy(table)
    bad["argued_gains"][1]["relative_to"] = "ref"
    with pytest.raises(PaperTableError, match=r"argued_gains\[1\] relative_to"):
        validate_paper_table(bad)


# hand-read from the tex's tables and words: (table, metric, from, to) -> printed change, points
TRENDS = {
    ("ablation_T", "IR", 1, 4): -13.8,  # "the inlier ratio drops from 57.1% to 43.3%"
    ("ablation_T", "RR", 1, 4): 8.6,  # "the registration recall is improved from 48.9% to 57.5%"
    ("ablation_T", "IR", 4, 5): -1.8,  # "When T >= 5 ... It causes both drops": 0.433 -> 0.415
    ("ablation_T", "RR", 4, 5): -3.6,  # 0.575 -> 0.539
    (
        "ablation_tau",
        "RR",
        0.10,
        0.25,
    ): -5.8,  # "A large tau causes the instability": 0.552 -> 0.494
    ("ablation_gamma", "IR", 1, 4): -5.9,  # "a decrease in Inlier Ratio": 0.531 -> 0.472
    ("ablation_gamma", "RR", 1, 4): 3.4,  # "an improvement in Registration Recall": 0.527 -> 0.561
    ("ablation_gamma", "IR", 4, 8): -3.7,  # "both IR and RR decline for gamma > 4": 0.472 -> 0.435
    ("ablation_gamma", "RR", 4, 8): -2.9,  # 0.561 -> 0.532
    ("ablation_omega", "RR", 0.10, 0.20): -2.7,  # "performance degrades for omega >= 0.20"
}


def test_the_ablation_trends_and_the_runtime_claim_are_the_tex_s(tex):
    words = plain_text(tex)
    got = {}
    for name in ("ablation_T", "ablation_tau", "ablation_gamma", "ablation_omega"):
        for t in load_paper_table(name)["trend_claims"]:
            assert t["quote"] in words, t["quote"]
            got[name, t["metric"], t["from"], t["to"]] = t["gain_pct"]
    assert got == TRENDS
    (r,) = load_paper_table("runtime")["ratio_claims"]
    assert r["quote"] in words and "only costs 6ms" in r["quote"]
    assert (r["baseline"], r["variant"], r["relative_to"], r["bound"]) == (
        "matr",
        "oca",
        "base",
        "at_most",
    )
    assert r["ratio"] == 1.045  # 0.138 / 0.132 s (Table 11), to 3 decimals


def test_a_table_file_is_read_again_when_it_changes_and_copies_are_independent(fake_root):
    """load_paper_table caches each file version; an edit (same path, new content) is read
    again, and a caller mutating what it got never changes what the next caller gets."""
    first = load_paper_table("zero_shot", root=fake_root)
    first["caption"] = "mutated by a caller"
    assert load_paper_table("zero_shot", root=fake_root)["caption"] != "mutated by a caller"
    caption = load_paper_table("zero_shot", root=fake_root)["caption"]
    _edit(fake_root, "caption:", "caption: 'Edited.' #")
    assert load_paper_table("zero_shot", root=fake_root)["caption"] == "Edited."
    assert caption != "Edited."
