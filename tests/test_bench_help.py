"""``python -m oca_bench.bench --help`` lists every benchmark with what it measures."""

from oca_bench.bench.__main__ import available, main, summary


def test_help_lists_every_benchmark_with_its_summary(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    names = available()
    assert {"model", "evaluate", "oca", "pnp", "data"} <= set(names)
    for name in names:
        line = next(ln for ln in out.splitlines() if ln.strip().startswith(name + " "))
        text = line.split(None, 1)[1]
        assert text == summary(name) and len(text) > 20, line
        assert "``" not in text and ":mod:" not in text and ":func:" not in text
    assert main([]) == 2 and main(["nope"]) == 2
