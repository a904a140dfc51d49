"""oca_bench.report.plots, the tables' plots: ablation curves with interval bands, forest plots of
paired gains, table summaries: valid PNGs, colours at known pixels, NaN / empty inputs."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from matplotlib.colors import to_rgb
from png_utils import count_near, only_file, read_png

from oca_bench.report import plots

# ----------------------------------------------------------------------------- ablation

PAPER_T = pd.DataFrame(
    {
        "T": [1, 2, 3, 4, 5],
        "IR": [0.571, 0.52, 0.501, 0.433, 0.41],
        "RR": [0.489, 0.53, 0.552, 0.575, 0.54],
    }
)
MISSING = (0xD6 / 255, 0x27 / 255, 0x28 / 255)


def test_ablation_png_and_paper_line(tmp_path):
    ours = pd.DataFrame(
        {"T": [1, 2, 3, 4, 5], "IR": [0.5, 0.45, 0.42, 0.4, 0.3], "RR": [0.4, 0.5, 0.52, 0.55, 0.5]}
    )
    p1 = plots.plot_ablation(ours, "T", paper=PAPER_T, path=tmp_path / "a" / "with.png")
    p2 = plots.plot_ablation(ours, "T", path=tmp_path / "b" / "without.png")
    assert p1 == tmp_path / "a" / "with.png"
    with_paper, without = read_png(p1), read_png(p2)
    only_file(tmp_path / "a", "with.png")
    grey = (0x7F / 255,) * 3  # the paper's dashed line
    assert count_near(with_paper, grey, 0.02) > count_near(without, grey, 0.02) + 100
    # no failed cell -> no failure marker
    assert count_near(without, MISSING) == 0


def test_ablation_marks_failed_cells(tmp_path):
    ours = pd.DataFrame(
        {
            "T": [1, 2, 3, 4, 5],
            "IR": [0.5, 0.45, np.nan, 0.4, 0.3],
            "RR": [0.4, 0.5, np.nan, 0.55, 0.5],
            "status": ["", "", "failed", "", ""],
        }
    )
    img = read_png(plots.plot_ablation(ours, "T", paper=PAPER_T, path=tmp_path / "f.png"))
    assert count_near(img, MISSING) > 350  # two crosses (~150 px each), labels, legend


def test_ablation_all_nan_missing_metric_and_index(tmp_path):
    # every cell failed, a metric column absent, param as the index, a paper with other values
    ours = pd.DataFrame({"tau": [0.05, 0.1], "IR": [np.nan, np.nan]}).set_index("tau")
    paper = pd.DataFrame(
        {"tau": [0.05, 0.1, 0.15], "IR": [0.56, 0.5, 0.44], "RR": [0.5, 0.55, 0.54]}
    )
    img = read_png(plots.plot_ablation(ours, "tau", paper=paper, path=tmp_path / "n.png"))
    assert count_near(img, MISSING) > 50
    # repeated seeds and a non-numeric parameter
    seeds = pd.DataFrame(
        {"form": ["paper", "paper", "reference"], "IR": [0.4, 0.5, 0.3], "RR": [0.1, 0.2, 0.3]}
    )
    read_png(plots.plot_ablation(seeds, "form", path=tmp_path / "s.png"))
    # no rows at all
    empty = pd.DataFrame({"T": [], "IR": [], "RR": []})
    read_png(plots.plot_ablation(empty, "T", path=tmp_path / "e.png"))


def test_ablation_bad_input(tmp_path):
    with pytest.raises(ValueError, match="'gamma'"):
        plots.plot_ablation(PAPER_T, "gamma", path=tmp_path / "x.png")
    with pytest.raises(TypeError, match="DataFrame"):
        plots.plot_ablation({"T": [1]}, "T", path=tmp_path / "x.png")
    with pytest.raises(TypeError, match="path is required"):
        plots.plot_ablation(PAPER_T, "T")
    assert not any(tmp_path.iterdir())


def _spy_collections(monkeypatch):
    """Record, per saved figure, whether each axes holds a filled band (a PolyCollection)."""
    from matplotlib.collections import PolyCollection

    seen = []
    save = plots.save_png

    def spy(fig, path, **kwargs):
        seen.append([any(isinstance(c, PolyCollection) for c in ax.collections) for ax in fig.axes])
        return save(fig, path, **kwargs)

    monkeypatch.setattr(plots, "save_png", spy)
    return seen


BAND_FILL = tuple(1 - plots.BAND_ALPHA * (1 - c) for c in (0x1F / 255, 0x77 / 255, 0xB4 / 255))


def test_ablation_ci_band(tmp_path, monkeypatch):
    seen = _spy_collections(monkeypatch)
    ours = pd.DataFrame(
        {"T": [1, 2, 3, 4, 5], "IR": [0.5, 0.45, 0.42, 0.4, 0.3], "RR": [0.4, 0.5, 0.52, 0.55, 0.5]}
    )
    banded = ours.assign(
        **{"IR lo": ours["IR"] - 0.05, "IR hi": ours["IR"] + 0.05}  # RR without an interval
    )
    plain = read_png(plots.plot_ablation(ours, "T", paper=PAPER_T, path=tmp_path / "p.png"))
    band = read_png(plots.plot_ablation(banded, "T", paper=PAPER_T, path=tmp_path / "b.png"))
    assert seen == [[False, False], [True, False]]  # the band only where its columns exist
    assert count_near(band, BAND_FILL, 0.02) > count_near(plain, BAND_FILL, 0.02) + 2000
    # the regenerated tables' spelling, NaN bounds, a failed cell, a lone interval, lo == hi,
    # and param as the index: bands where bounds exist, nothing crashes
    odd = pd.DataFrame(
        {
            "T": [1, 2, 3, 4, 5],
            "IR": [0.5, 0.45, np.nan, 0.4, 0.3],
            "IR ours lo": [0.45, 0.4, np.nan, np.nan, 0.3],
            "IR ours hi": [0.55, 0.5, np.nan, np.nan, 0.3],
            "RR": [0.4, 0.5, 0.52, 0.55, 0.5],
            "RR lo": [np.nan, np.nan, 0.5, np.nan, np.nan],
            "RR hi": [np.nan, np.nan, 0.56, np.nan, np.nan],
            "status": ["", "", "failed", "", ""],
        }
    ).set_index("T")
    read_png(plots.plot_ablation(odd, "T", path=tmp_path / "o.png"))
    all_nan = pd.DataFrame({"T": [1, 2], "IR": [np.nan] * 2, "IR lo": [0.1, 0.2], "IR hi": 0.3})
    read_png(plots.plot_ablation(all_nan, "T", ["IR"], path=tmp_path / "n.png"))
    assert seen[2:] == [[True, True], [False]]  # no curve -> no band


# ----------------------------------------------------------------------------- forest

NAN = float("nan")
PAPER_RED = MISSING  # the paper's gain: a red diamond
VERDICT_RGB = {
    v: to_rgb(plots.VERDICTS[v][0]) for v in ("reproduced", "contradicted", "inconclusive")
}


def forest_rows():
    rows = []
    verdicts = ["reproduced", "contradicted", "inconclusive", None]
    for i, label in enumerate(["Matr+OCA @ 7scenes", "Matr+Zero-OCA @ scannet", "Flow+OCA @ tum"]):
        for j, m in enumerate(["IR", "RR", "FMR"]):
            g = 0.01 * (i - j)
            rows.append(
                {
                    "label": label,
                    "metric": m,
                    "gain": g,
                    "lo": g - 0.02,
                    "hi": g + 0.02,
                    "paper": 0.03,
                    "p": 0.01 if j else 0.4,
                    "verdict": verdicts[(i + j) % 4],
                }
            )
    return rows


def test_forest_png(tmp_path):
    rows = forest_rows() + [
        {
            "label": "LDF+OCA @ rgbd",
            "metric": "RR",
            "gain": NAN,
            "lo": NAN,
            "hi": NAN,
            "paper": 0.05,
            "p": NAN,
            "verdict": None,
        },
    ]
    path = plots.plot_forest(rows, tmp_path / "f" / "forest.png", title="Table 5", metric_label="Δ")
    assert path == tmp_path / "f" / "forest.png"
    img = read_png(path)
    only_file(tmp_path / "f", "forest.png")
    assert count_near(img, PAPER_RED, 0.04) > 200  # 10 diamonds and the legend's
    for v, rgb in VERDICT_RGB.items():
        assert count_near(img, rgb, 0.04) > 100, v
    # no paper values: no red diamond at all
    bare = [{**r, "paper": None} for r in forest_rows()]
    assert count_near(read_png(plots.plot_forest(bare, tmp_path / "b.png")), PAPER_RED, 0.1) == 0


def test_forest_filled_when_significant(tmp_path):
    row = {"label": "Matr+OCA @ 7scenes", "metric": "IR", "gain": 0.02, "lo": 0.01, "hi": 0.03}
    filled = read_png(plots.plot_forest([{**row, "p": 0.001}], tmp_path / "s.png"))
    hollow = read_png(plots.plot_forest([{**row, "p": 0.3}], tmp_path / "n.png"))
    blue = (0x1F / 255, 0x77 / 255, 0xB4 / 255)
    assert count_near(filled, blue, 0.04) > count_near(hollow, blue, 0.04) + 30


def test_forest_edge_cases(tmp_path):
    all_nan = [
        {
            "label": f"row {i}",
            "metric": m,
            "gain": NAN,
            "lo": NAN,
            "hi": NAN,
            "paper": NAN,
            "p": NAN,
            "verdict": None,
        }
        for i, m in enumerate(["IR", "RR"])
    ]
    read_png(plots.plot_forest(all_nan, tmp_path / "nan.png"))
    one = [
        {
            "label": "Matr+OCA @ 7scenes",
            "metric": "FMR",
            "gain": 0.02,
            "lo": 0.02,
            "hi": 0.02,
            "p": 0.01,
        }
    ]  # lo == hi, only the required keys and a few
    read_png(plots.plot_forest(one, tmp_path / "one.png"))
    minimal = [
        {"label": "x", "metric": "IR"},
        {"label": "x", "metric": "IR", "gain": 0.1, "lo": pd.NA, "paper": np.nan, "verdict": NAN},
    ]
    read_png(plots.plot_forest(minimal, tmp_path / "dup.png"))  # repeated label: its own row
    many = [
        {
            "label": f"cell {i}",
            "metric": "IR",
            "gain": 0.001 * i,
            "lo": 0.001 * i - 0.01,
            "hi": np.float32(0.001 * i + 0.01),
            "paper": 0.02 if i % 3 else None,
            "p": 0.04 if i % 2 else NAN,
            "verdict": ["reproduced", "Contradicted", None][i % 3],
        }
        for i in range(40)
    ]
    tall = read_png(plots.plot_forest(many, tmp_path / "many.png"))
    assert tall.shape[0] > 1000  # one line per row, readable
    read_png(plots.plot_forest([], tmp_path / "empty.png"))
    assert len(list(tmp_path.iterdir())) == 5


@pytest.mark.parametrize(
    "rows, exc, match",
    [
        ({"label": "a", "metric": "IR"}, TypeError, "list of dicts"),
        (["a"], TypeError, "row 0 must be a dict"),
        ([{"metric": "IR"}], ValueError, "row 0 has no 'label'"),
        ([{"label": "a", "metric": "IR", "gain": "high"}], ValueError, "row 0 key 'gain'"),
        ([{"label": "a", "metric": "IR", "verdict": "maybe"}], ValueError, "verdict 'maybe'"),
    ],
)
def test_forest_bad_input(tmp_path, rows, exc, match):
    with pytest.raises(exc, match=match):
        plots.plot_forest(rows, tmp_path / "x.png")
    assert not any(tmp_path.iterdir())


# ----------------------------------------------------------------------------- table summary


def summary_rows():
    rows = []
    for b in ("Matr", "Flow"):
        for k, v in enumerate(("+Ref", "+OCA")):
            for m, ours in (("IR", 0.2), ("RR", 0.5)):
                x = ours + 0.05 * k
                rows.append(
                    {
                        "label": b + v,
                        "metric": m,
                        "value": x,
                        "lo": x - 0.04,
                        "hi": x + 0.04,
                        "paper": ours + 0.1,
                        "status": "ok",
                        "group": b,
                    }
                )
    rows.append(
        {"label": "LDF+OCA", "metric": "RR", "value": NAN, "paper": 0.6, "status": "missing"}
    )
    rows.append({"label": "LDF+OCA", "metric": "IR", "status": "failed: non-finite loss"})
    return rows


def test_summary_png_ours_and_paper(tmp_path):
    path = plots.plot_summary(summary_rows(), tmp_path / "s" / "summary.png", title="Table 5")
    assert path == tmp_path / "s" / "summary.png"
    img = read_png(path)
    only_file(tmp_path / "s", "summary.png")
    blue = (0x1F / 255, 0x77 / 255, 0xB4 / 255)
    assert count_near(img, blue, 0.04) > 300  # 8 points with their intervals, the legend's
    assert count_near(img, PAPER_RED, 0.04) > 150  # 9 diamonds and the legend's
    bare = [{**r, "paper": None} for r in summary_rows()]
    no_paper = read_png(plots.plot_summary(bare, tmp_path / "b.png"))
    assert count_near(no_paper, PAPER_RED, 0.1) == 0
    # a cell's interval is drawn: without it, fewer blue pixels
    points = [{**r, "lo": None, "hi": None} for r in summary_rows()]
    assert count_near(read_png(plots.plot_summary(points, tmp_path / "p.png")), blue, 0.04) < (
        count_near(img, blue, 0.04)
    )


def test_summary_edge_cases(tmp_path):
    read_png(plots.plot_summary([], tmp_path / "empty.png"))
    read_png(plots.plot_summary([{"label": "x", "metric": "time_s"}], tmp_path / "one.png"))
    dup = [{"label": "x", "metric": "IR", "value": 0.1}, {"label": "x", "metric": "IR"}]
    read_png(plots.plot_summary(dup, tmp_path / "dup.png"))
    neg = [{"label": "x", "metric": "IR", "value": -0.1, "lo": -0.2, "hi": np.float32(0.0)}]
    read_png(plots.plot_summary(neg, tmp_path / "neg.png", metric_label={"IR": "inlier ratio"}))
    assert len(list(tmp_path.iterdir())) == 4


@pytest.mark.parametrize(
    "rows, exc, match",
    [
        ({"label": "a", "metric": "IR"}, TypeError, "list of dicts"),
        (["a"], TypeError, "row 0 must be a dict"),
        ([{"label": "a"}], ValueError, "row 0 has no 'metric'"),
        ([{"label": "a", "metric": "IR", "value": "high"}], ValueError, "row 0 key 'value'"),
    ],
)
def test_summary_bad_input(tmp_path, rows, exc, match):
    with pytest.raises(exc, match=match):
        plots.plot_summary(rows, tmp_path / "x.png")
    assert not any(tmp_path.iterdir())
