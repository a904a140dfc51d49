"""Tables and claims read measurements before pipeline checks (debug=, scale=smoke runs), say
so where only a check exists, and a claim whose cell was not run is "not run": the verdict
counts add up."""

import re

from test_tables_cli import CELLS, add_eval, add_parent, cli, store

from oca_bench.report import tables
from oca_bench.tracking.tracker import TAG


def _checked_parent(t, when, **tags):
    parent = add_parent(t, when, **tags)
    for v, rr in CELLS.items():
        add_eval(t, parent, v, "scannet", rr)
    return parent


def _counts_add_up(stdout: str) -> None:
    line = next(x for x in stdout.splitlines() if " of " in x and "reproduced" in x)
    counts = [
        int(n)
        for n in re.findall(
            r"(\d+) (?:reproduced|smaller than printed|"
            r"contradicted|inconclusive|not run)",
            line,
        )
    ]
    total = int(re.search(r" of (\d+)", line).group(1))
    assert sum(counts) == total, line


def test_a_newer_smoke_or_debug_run_does_not_replace_the_measurement(tmp_path, capsys):
    out = tmp_path / "out"
    t, measured = store(out, when=0)
    t.client.set_tag(measured, TAG + "scale", "cpu")
    tables.regenerate(t, measured, ["zero_shot"], n_boot=100)
    smoke = _checked_parent(t, 10, **{TAG + "scale": "smoke"})
    tables.regenerate(t, smoke, ["zero_shot"], n_boot=100)
    debug = _checked_parent(t, 20, **{TAG + "scale": "cpu", TAG + "debug": "fdr"})
    tables.regenerate(t, debug, ["zero_shot"], n_boot=100)
    code, stdout, stderr = cli(capsys, "--experiment", "zero_shot", "--outputs", str(out))
    assert code == 0 and measured in stderr and "pipeline check" not in stderr, stderr
    code, stdout, stderr = cli(capsys, "--claims", "--outputs", str(out))
    assert code == 0 and f"run {measured} (scale=cpu)" in stdout, stdout[-600:]
    assert "checks the pipeline only" not in stdout and "pipeline checks" not in stdout
    _counts_add_up(stdout)


def test_only_a_debug_run_is_used_and_said_on_every_claim(tmp_path, capsys):
    out = tmp_path / "out"
    t, _ = store(out, when=0)
    t.client.delete_run(_)  # no measurement left
    debug = _checked_parent(t, 5, **{TAG + "scale": "cpu", TAG + "debug": "fdr"})
    tables.regenerate(t, debug, ["zero_shot"], n_boot=100)
    code, stdout, stderr = cli(capsys, "--experiment", "zero_shot", "--outputs", str(out))
    assert code == 0 and debug in stderr
    assert "is a pipeline check (debug=fdr)" in stderr
    code, stdout, stderr = cli(capsys, "--claims", "--outputs", str(out))
    assert code == 0
    rows = [x for x in stdout.splitlines() if x.startswith("| Table 5")]
    assert rows and all("[debug=fdr run: checks the pipeline only]" in r for r in rows)
    assert f"of {len(rows)} claims rest on pipeline checks" in stdout
    assert f"run {debug} (scale=cpu, a pipeline check (debug=fdr))" in stdout
    # the store holds Matr only: the other baselines' claims were not run, never nan
    assert "**nan**" not in stdout and "**not run**" in stdout
    assert "not run" in next(x for x in stdout.splitlines() if "reproduced" in x)
    _counts_add_up(stdout)


def test_table_and_claims_use_one_paper_gain(tmp_path, capsys):
    """The paper's gain of a claim is the difference of its printed cells wherever both are
    printed (Matr+OCA's RR: 0.217 - 0.184 = +0.033, superscript +3 %), in the table's column,
    the verdict and the claims alike."""
    from oca_bench.report.claims import printed_gains
    from oca_bench.report.paper import load_paper_table

    out = tmp_path / "out"
    t, parent = store(out)
    tables.regenerate(t, parent, ["zero_shot"], n_boot=100)
    code, stdout, _ = cli(capsys, "--claims", "--outputs", str(out), "--out", str(tmp_path))
    assert code == 0
    import pandas as pd

    got = pd.read_csv(tmp_path / "claims.csv")
    rr = got[(got["variant"] == "oca") & (got["metric"] == "RR") & (got["baseline"] == "matr")]
    assert abs(rr["paper_gain"].iloc[0] - 0.033) < 1e-9  # not the superscript 0.030
    assert printed_gains(load_paper_table("zero_shot"))["matr", "oca", "RR"] == 0.03
    csv = t.client.download_artifacts(parent, "tables/zero_shot.csv", str(tmp_path / "dl"))
    table = pd.read_csv(csv)
    row = table[(table["baseline"] == "matr") & (table["variant"] == "oca")]
    assert abs(row["RR_gain_paper"].iloc[0] - 0.033) < 1e-9
    assert "| Table 5 | Matr+OCA | RR | +0.033 |" in stdout
