"""oca_bench.viz.dashboard: valid PNGs, colours at known pixels, NaN / empty inputs, atomic
writes (oca_bench.viz.style.save_png)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib.figure import Figure
from png_utils import PNG_SIGNATURE, count_near, only_file, read_png

from oca_bench.viz import dashboard as viz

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
