"""oca_bench.viz: valid PNGs, colours at known pixels, NaN / empty inputs, atomic writes."""

from __future__ import annotations

import math

import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure

from oca_bench import viz

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def read_png(path) -> np.ndarray:
    """(H, W, 3) float in [0, 1], after checking the file really is a PNG."""
    with open(path, "rb") as f:
        assert f.read(8) == PNG_SIGNATURE, f"{path} is not a PNG"
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[2] in (3, 4)
    assert img.shape[0] > 50 and img.shape[1] > 50
    return img[..., :3].astype(np.float64)


def only_file(folder, name):
    """The folder holds exactly ``name``: no temporary files left behind."""
    assert sorted(p.name for p in folder.iterdir()) == [name]


def count_near(img: np.ndarray, rgb, tol=0.04) -> int:
    return int((np.abs(img - np.asarray(rgb)[None, None, :]).max(axis=2) < tol).sum())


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
    p1 = viz.plot_ablation(ours, "T", paper=PAPER_T, path=tmp_path / "a" / "with.png")
    p2 = viz.plot_ablation(ours, "T", path=tmp_path / "b" / "without.png")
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
    img = read_png(viz.plot_ablation(ours, "T", paper=PAPER_T, path=tmp_path / "f.png"))
    assert count_near(img, MISSING) > 350  # two crosses (~150 px each), labels, legend


def test_ablation_all_nan_missing_metric_and_index(tmp_path):
    # every cell failed, a metric column absent, param as the index, a paper with other values
    ours = pd.DataFrame({"tau": [0.05, 0.1], "IR": [np.nan, np.nan]}).set_index("tau")
    paper = pd.DataFrame(
        {"tau": [0.05, 0.1, 0.15], "IR": [0.56, 0.5, 0.44], "RR": [0.5, 0.55, 0.54]}
    )
    img = read_png(viz.plot_ablation(ours, "tau", paper=paper, path=tmp_path / "n.png"))
    assert count_near(img, MISSING) > 50
    # repeated seeds and a non-numeric parameter
    seeds = pd.DataFrame(
        {"form": ["paper", "paper", "reference"], "IR": [0.4, 0.5, 0.3], "RR": [0.1, 0.2, 0.3]}
    )
    read_png(viz.plot_ablation(seeds, "form", path=tmp_path / "s.png"))
    # no rows at all
    empty = pd.DataFrame({"T": [], "IR": [], "RR": []})
    read_png(viz.plot_ablation(empty, "T", path=tmp_path / "e.png"))


def test_ablation_bad_input(tmp_path):
    with pytest.raises(ValueError, match="'gamma'"):
        viz.plot_ablation(PAPER_T, "gamma", path=tmp_path / "x.png")
    with pytest.raises(TypeError, match="DataFrame"):
        viz.plot_ablation({"T": [1]}, "T", path=tmp_path / "x.png")
    with pytest.raises(TypeError, match="path is required"):
        viz.plot_ablation(PAPER_T, "T")
    assert not any(tmp_path.iterdir())


def _spy_collections(monkeypatch):
    """Record, per saved figure, whether each axes holds a filled band (a PolyCollection)."""
    from matplotlib.collections import PolyCollection

    seen = []
    save = viz._save

    def spy(fig, path, **kwargs):
        seen.append([any(isinstance(c, PolyCollection) for c in ax.collections) for ax in fig.axes])
        return save(fig, path, **kwargs)

    monkeypatch.setattr(viz, "_save", spy)
    return seen


BAND_FILL = tuple(1 - viz.BAND_ALPHA * (1 - c) for c in (0x1F / 255, 0x77 / 255, 0xB4 / 255))


def test_ablation_ci_band(tmp_path, monkeypatch):
    seen = _spy_collections(monkeypatch)
    ours = pd.DataFrame(
        {"T": [1, 2, 3, 4, 5], "IR": [0.5, 0.45, 0.42, 0.4, 0.3], "RR": [0.4, 0.5, 0.52, 0.55, 0.5]}
    )
    banded = ours.assign(
        **{"IR lo": ours["IR"] - 0.05, "IR hi": ours["IR"] + 0.05}  # RR without an interval
    )
    plain = read_png(viz.plot_ablation(ours, "T", paper=PAPER_T, path=tmp_path / "p.png"))
    band = read_png(viz.plot_ablation(banded, "T", paper=PAPER_T, path=tmp_path / "b.png"))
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
    read_png(viz.plot_ablation(odd, "T", path=tmp_path / "o.png"))
    all_nan = pd.DataFrame({"T": [1, 2], "IR": [np.nan] * 2, "IR lo": [0.1, 0.2], "IR hi": 0.3})
    read_png(viz.plot_ablation(all_nan, "T", ["IR"], path=tmp_path / "n.png"))
    assert seen[2:] == [[True, True], [False]]  # no curve -> no band


# ----------------------------------------------------------------------------- correspondences


def out_px(u, v, s):
    """Output pixel (row, col) of image pixel (u, v) at upscale s."""
    return int((v + 0.5) * s), int((u + 0.5) * s)


def test_correspondence_colours_at_known_pixels(tmp_path):
    H, W = 40, 60
    image = np.full((H, W, 3), 128, np.uint8)
    uv = np.array([[10.0, 10.0], [45.0, 30.0], [50.0, 5.0]])
    inlier = np.array([True, False, True])
    path = viz.plot_correspondences(
        image, uv, inlier, tmp_path / "c.png", marker_px=24, title="pair 0"
    )
    img = read_png(path)
    only_file(tmp_path, "c.png")
    s = math.ceil(640 / W)
    assert img.shape[:2] == (H * s, W * s)
    r, g, b = img[out_px(10, 10, s)]
    assert g > 0.6 and r < 0.3 and b < 0.3, (r, g, b)
    r, g, b = img[out_px(45, 30, s)]
    assert r > 0.6 and g < 0.3 and b < 0.3, (r, g, b)
    # far from any marker (and from the legend in the lower right): the image's grey
    assert np.allclose(img[out_px(30, 20, s)], 128 / 255, atol=0.01)


def test_correspondence_lines_to_gt(tmp_path):
    H, W = 40, 60
    image = np.full((H, W, 3), 128, np.uint8)
    uv = np.array([[10.0, 5.0]])
    gt = np.array([[10.0, 35.0]])
    s = math.ceil(640 / W)
    plain = read_png(viz.plot_correspondences(image, uv, [True], tmp_path / "p.png", marker_px=8))
    lined = read_png(
        viz.plot_correspondences(image, uv, [True], tmp_path / "l.png", points_uv=gt, marker_px=8)
    )
    mid = out_px(10, 20, s)
    assert np.allclose(plain[mid], 128 / 255, atol=0.01)
    window = lined[mid[0] - 2 : mid[0] + 3, mid[1] - 2 : mid[1] + 3]  # the line is antialiased
    greenness = (window[..., 1] - np.maximum(window[..., 0], window[..., 2])).max()
    assert greenness > 0.3, window  # a green line through the midpoint


def test_correspondence_empty_and_inputs(tmp_path):
    image = (np.random.default_rng(0).random((30, 40, 3)) * 255).astype(np.uint8)
    img = read_png(
        viz.plot_correspondences(image, np.zeros((0, 2)), np.zeros(0, bool), tmp_path / "e.png")
    )
    assert img.shape[:2] == (30 * 16, 40 * 16)
    # float image in [0, 1] and grey images are accepted; 0/1 ints as inlier flags
    read_png(viz.plot_correspondences(image / 255.0, [[3.0, 4.0]], [1], tmp_path / "f.png"))
    read_png(viz.plot_correspondences(image[..., 0], [[3.0, 4.0]], [0], tmp_path / "g.png"))
    # points outside the image are simply not visible
    read_png(viz.plot_correspondences(image, [[-50.0, 400.0]], [True], tmp_path / "o.png"))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"corr_uv": np.zeros((3, 3)), "inlier": np.ones(3, bool)}, "corr_uv must be"),
        ({"corr_uv": np.zeros((3, 2)), "inlier": np.ones(2, bool)}, "inlier must be"),
        ({"corr_uv": np.zeros((3, 2)), "inlier": np.array([0, 2, 1])}, "boolean"),
        ({"corr_uv": np.array([[np.nan, 1.0]]), "inlier": [True]}, "non-finite"),
        (
            {"corr_uv": np.zeros((2, 2)), "inlier": [1, 0], "points_uv": np.zeros((3, 2))},
            "points_uv",
        ),
        (
            {"image": np.zeros((4, 5, 2)), "corr_uv": np.zeros((0, 2)), "inlier": []},
            "image must be",
        ),
    ],
)
def test_correspondence_bad_input(tmp_path, kwargs, match):
    kwargs = {"image": np.zeros((10, 10, 3), np.uint8), **kwargs}
    with pytest.raises(ValueError, match=match):
        viz.plot_correspondences(path=tmp_path / "x.png", **kwargs)
    assert not any(tmp_path.iterdir())


# ----------------------------------------------------------------------------- attention

BAND = tuple(1 - 0.25 * (1 - c) for c in (0x1F / 255, 0x77 / 255, 0xB4 / 255))  # mean ± std fill


def make_trace(T=3, seed=0, y_hat=False):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(T + 1):
        step = {
            "entropy": 3.0 - 0.5 * k + 0.2 * rng.standard_normal(),
            "top1": 0.2 + 0.1 * k,
            "y_sparsity": 0.3 + 0.1 * k,
        }
        if y_hat:
            step["y_hat"] = rng.random((6, 6)) ** (k + 1)
        out.append(step)
    return out


def test_attention_single_and_many(tmp_path):
    single = read_png(
        viz.plot_attention_evolution(make_trace(), tmp_path / "one.png", title="pair 0")
    )
    many = read_png(
        viz.plot_attention_evolution([make_trace(seed=i) for i in range(6)], tmp_path / "many.png")
    )
    # the mean ± std band (one pair: none; antialiased line edges give a few such pixels)
    assert count_near(many, BAND, 0.02) > count_near(single, BAND, 0.02) + 2000
    # Ŷ[k] heatmaps make the figure taller
    maps = read_png(viz.plot_attention_evolution(make_trace(y_hat=True), tmp_path / "maps.png"))
    assert maps.shape[0] > single.shape[0] * 1.5


def test_attention_missing_values_and_types(tmp_path):
    torch = pytest.importorskip("torch")
    trace = [
        {"entropy": torch.tensor(2.0), "top1": np.float32(0.3), "y_sparsity": None},
        {"entropy": 1.5, "top1": torch.tensor([0.4])},  # y_sparsity missing
        {"entropy": float("nan"), "top1": 0.5, "y_sparsity": None, "k": 2},
    ]
    read_png(viz.plot_attention_evolution(trace, tmp_path / "m.png"))
    # traces of different lengths (T differs between cells) and an empty trace
    read_png(viz.plot_attention_evolution([make_trace(2), make_trace(4)], tmp_path / "d.png"))
    read_png(viz.plot_attention_evolution([], tmp_path / "e.png"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.png", "e.png", "m.png"]


def test_attention_bad_input(tmp_path):
    with pytest.raises(TypeError, match="list of per-step dicts"):
        viz.plot_attention_evolution({"entropy": 1.0}, tmp_path / "x.png")
    with pytest.raises(ValueError, match="step 1 key 'top1'"):
        viz.plot_attention_evolution([{"top1": 0.1}, {"top1": "high"}], tmp_path / "x.png")
    with pytest.raises(ValueError, match="scalar"):
        viz.plot_attention_evolution([{"top1": [0.1, 0.2]}], tmp_path / "x.png")
    with pytest.raises(ValueError, match="'y_hat' must be 2-D"):
        viz.plot_attention_evolution([{"top1": 0.1, "y_hat": np.zeros(3)}], tmp_path / "x.png")
    assert not any(tmp_path.iterdir())


# ----------------------------------------------------------------------------- heatmap


def test_table_heatmap_deltas_and_missing(tmp_path):
    ours = pd.DataFrame({"IR": [0.6, np.nan], "RR": [0.7, 0.2]}, index=["matr", "matr+oca"])
    paper = pd.DataFrame({"IR": [0.5], "RR": [0.5]}, index=["matr"])  # no row for matr+oca
    deltas = read_png(viz.plot_table_heatmap(ours, tmp_path / "d.png", paper=paper))
    values = read_png(viz.plot_table_heatmap(ours, tmp_path / "v.png"))
    grey = (0.8, 0.8, 0.8)  # missing cells
    assert count_near(deltas, grey, 0.01) > count_near(values, grey, 0.01) > 100
    read_png(viz.plot_table_heatmap(pd.DataFrame(), tmp_path / "e.png"))


# ----------------------------------------------------------------------------- atomic writes


def test_failed_save_leaves_old_file_and_no_temp(tmp_path, monkeypatch):
    target = tmp_path / "c.png"
    target.write_bytes(b"old picture")

    def broken(self, f, **kwargs):
        f.write(PNG_SIGNATURE + b"half a picture")
        raise OSError("disk full")

    monkeypatch.setattr(Figure, "savefig", broken)
    with pytest.raises(OSError, match="disk full"):
        viz.plot_correspondences(np.zeros((8, 8, 3), np.uint8), [[1.0, 1.0]], [True], target)
    assert target.read_bytes() == b"old picture"
    only_file(tmp_path, "c.png")


def test_overwrite_replaces(tmp_path):
    target = tmp_path / "a.png"
    target.write_bytes(b"old")
    viz.plot_attention_evolution(make_trace(), target)
    read_png(target)
    only_file(tmp_path, "a.png")


# ----------------------------------------------------------------------------- forest

NAN = float("nan")
PAPER_RED = MISSING  # the paper's gain: a red diamond
VERDICT_RGB = {
    v: to_rgb(viz.VERDICTS[v][0]) for v in ("reproduced", "contradicted", "inconclusive")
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
    path = viz.plot_forest(rows, tmp_path / "f" / "forest.png", title="Table 5", metric_label="Δ")
    assert path == tmp_path / "f" / "forest.png"
    img = read_png(path)
    only_file(tmp_path / "f", "forest.png")
    assert count_near(img, PAPER_RED, 0.04) > 200  # 10 diamonds and the legend's
    for v, rgb in VERDICT_RGB.items():
        assert count_near(img, rgb, 0.04) > 100, v
    # no paper values: no red diamond at all
    bare = [{**r, "paper": None} for r in forest_rows()]
    assert count_near(read_png(viz.plot_forest(bare, tmp_path / "b.png")), PAPER_RED, 0.1) == 0


def test_forest_filled_when_significant(tmp_path):
    row = {"label": "Matr+OCA @ 7scenes", "metric": "IR", "gain": 0.02, "lo": 0.01, "hi": 0.03}
    filled = read_png(viz.plot_forest([{**row, "p": 0.001}], tmp_path / "s.png"))
    hollow = read_png(viz.plot_forest([{**row, "p": 0.3}], tmp_path / "n.png"))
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
    read_png(viz.plot_forest(all_nan, tmp_path / "nan.png"))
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
    read_png(viz.plot_forest(one, tmp_path / "one.png"))
    minimal = [
        {"label": "x", "metric": "IR"},
        {"label": "x", "metric": "IR", "gain": 0.1, "lo": pd.NA, "paper": np.nan, "verdict": NAN},
    ]
    read_png(viz.plot_forest(minimal, tmp_path / "dup.png"))  # repeated label: its own row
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
    tall = read_png(viz.plot_forest(many, tmp_path / "many.png"))
    assert tall.shape[0] > 1000  # one line per row, readable
    read_png(viz.plot_forest([], tmp_path / "empty.png"))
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
        viz.plot_forest(rows, tmp_path / "x.png")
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
    path = viz.plot_summary(summary_rows(), tmp_path / "s" / "summary.png", title="Table 5")
    assert path == tmp_path / "s" / "summary.png"
    img = read_png(path)
    only_file(tmp_path / "s", "summary.png")
    blue = (0x1F / 255, 0x77 / 255, 0xB4 / 255)
    assert count_near(img, blue, 0.04) > 300  # 8 points with their intervals, the legend's
    assert count_near(img, PAPER_RED, 0.04) > 150  # 9 diamonds and the legend's
    bare = [{**r, "paper": None} for r in summary_rows()]
    no_paper = read_png(viz.plot_summary(bare, tmp_path / "b.png"))
    assert count_near(no_paper, PAPER_RED, 0.1) == 0
    # a cell's interval is drawn: without it, fewer blue pixels
    points = [{**r, "lo": None, "hi": None} for r in summary_rows()]
    assert count_near(read_png(viz.plot_summary(points, tmp_path / "p.png")), blue, 0.04) < (
        count_near(img, blue, 0.04)
    )


def test_summary_edge_cases(tmp_path):
    read_png(viz.plot_summary([], tmp_path / "empty.png"))
    read_png(viz.plot_summary([{"label": "x", "metric": "time_s"}], tmp_path / "one.png"))
    dup = [{"label": "x", "metric": "IR", "value": 0.1}, {"label": "x", "metric": "IR"}]
    read_png(viz.plot_summary(dup, tmp_path / "dup.png"))
    neg = [{"label": "x", "metric": "IR", "value": -0.1, "lo": -0.2, "hi": np.float32(0.0)}]
    read_png(viz.plot_summary(neg, tmp_path / "neg.png", metric_label={"IR": "inlier ratio"}))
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
        viz.plot_summary(rows, tmp_path / "x.png")
    assert not any(tmp_path.iterdir())
