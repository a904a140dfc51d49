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


def test_bench_data_with_too_few_frames_is_a_one_line_usage_error(capsys):
    """Too few --frames for the paper-scale fragments: exit 2 naming the option, no traceback
    (it was statistics.StatisticsError from a median of no samples)."""
    import pytest

    from oca_bench.bench import data

    with pytest.raises(SystemExit) as e:
        data.main(["--frames", "20", "--hw", "24x32", "--samples", "1"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--frames 20" in err and "paper-scale" in err and "no train or test pairs" in err, err
