"""The LaTeX export is ready to paste into a paper: booktabs (said), label, escaped text,
right-aligned numbers, only the columns a paper prints, wide tables resized, a pipeline-check
marker; compiled with pdflatex where it exists, parsed otherwise."""

import re
import shutil
import subprocess

import numpy as np
import pandas as pd
import pytest
from test_tables import _records, _run

from oca_bench.report.render import latex_escape, to_latex
from oca_bench.report.tables import build_table


@pytest.fixture(scope="module")
def table():
    scenes = ["a"] * 20 + ["b"] * 20
    ref_rr = [0] * 20 + [1] * 10 + [0] * 10
    oca_rr = [1] * 12 + [0] * 8 + [1] * 10 + [0] * 10
    ir = np.linspace(0.0, 0.4, 40)
    records = {
        "ref": _records(ref_rr, ir, scenes),
        "oca": _records(oca_rr, ir + 0.05, scenes),
        "zero": _records(ref_rr, ir, scenes),
    }
    runs = pd.DataFrame(
        [
            _run("matr", "ref", "scannet", run_id="ref", IR=0, RR=0),
            _run("matr", "oca", "scannet", run_id="oca", IR=0, RR=0),
            _run("matr", "zero_oca", "scannet", run_id="zero", IR=0, RR=0),
        ]
    )
    return build_table("zero_shot", runs, records, n_boot=200)


def _tabular(tex: str) -> tuple[str, list[list[str]]]:
    spec = re.search(r"\\begin\{tabular\}\{([^}]*)\}", tex).group(1)
    body = tex.split(r"\toprule", 1)[1].split(r"\bottomrule", 1)[0]
    rows = [r.strip() for r in body.replace(r"\midrule", "").split(r"\\") if r.strip()]
    return spec, [re.split(r"(?<!\\)&", r) for r in rows]


def test_publication_ready(table):
    tex = to_latex("zero_shot", table)
    assert tex.startswith("% oca_bench table: needs \\usepackage{booktabs}")
    assert r"\label{tab:oca_bench_zero_shot}" in tex
    spec, rows = _tabular(tex)
    head = [c.strip() for c in rows[0]]
    assert head == [
        "method",
        "IR",
        "IR paper",
        "IR gain vs Ref",
        "RR",
        "RR paper",
        "RR gain vs Ref",
        "verdict",
    ]
    assert spec == "l" + "r" * 6 + "c"  # the label left, numbers right, the verdict centred
    assert all(len(r) == len(head) for r in rows)
    assert r"\begin{table*}" in tex and r"\resizebox{\linewidth}{!}{%" in tex  # 8 columns
    assert "Pipeline check" not in tex
    oca = next(r for r in rows if r[0].strip() == "Matr+OCA")
    assert "$\\pm$" in oca[1] and re.search(r"RR [RSC?]", oca[-1])  # a mark, not the words
    assert "reproduced" not in " ".join(r[-1] for r in rows[1:])
    caption = re.search(r"\\caption\{(.*)\}\n\\label", tex, re.S).group(1)
    assert "40 x 1" in caption and "R reproduced" in caption
    # braces in the caption are balanced once escaped characters are skipped
    plain = re.sub(r"\\[{}]", "", caption)
    assert plain.count("{") == plain.count("}")


def test_pipeline_check_marker_and_escapes(table):
    tex = to_latex("zero_shot", table, check="scale=smoke")
    assert r"\textbf{Pipeline check (scale=smoke): these numbers measure nothing.}" in tex
    assert latex_escape("a_b {c} 50% & #1 $x ^~ \\") == (
        r"a\_b \{c\} 50\% \& \#1 \$x \^{}\~{} \textbackslash{}"
    )


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not installed")
def test_compiles_with_pdflatex(table, tmp_path):
    doc = "\n".join(
        [
            r"\documentclass{article}",
            r"\usepackage{booktabs,graphicx}",
            r"\begin{document}",
            to_latex("zero_shot", table, check="debug=fdr"),
            r"\end{document}",
        ]
    )
    (tmp_path / "t.tex").write_text(doc)
    r = subprocess.run(
        ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "t.tex"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stdout[-2000:]
    assert (tmp_path / "t.pdf").is_file()
