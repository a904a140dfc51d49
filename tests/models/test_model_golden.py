"""The skeleton reproduces its golden outputs (tests/fixtures/model_golden/golden.json,
recipe in model_golden_lib.py; regenerate with scripts/make_model_golden.py only on purpose).

Tolerances: float results (losses, gradient norms, scores, feature checksums) within 1e-5
relative (a reordered float32 sum moves them by ~1e-7..1e-6); a checksum's plain sum, which
may be near 0, within 1e-5 of the sum of |x|. Integer results (GT node pairs, coarse node
pairs, fine correspondences, n_corr) exactly: on these pairs no score sits within float
noise of a threshold or a tie (a legitimate change that flips one has to be explained and
the golden regenerated).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from model_golden_lib import PATH_PARTS, compute

RTOL = 1e-5
GOLDEN = Path(__file__).resolve().parents[1].joinpath(*PATH_PARTS)


@pytest.fixture(scope="module")
def got():
    return compute()


@pytest.fixture(scope="module")
def want():
    return json.loads(GOLDEN.read_text())


def close(a: float, b: float, rtol: float = RTOL, atol: float = 0.0) -> bool:
    return abs(a - b) <= max(rtol * abs(b), atol)


def checksum_close(a: list[float], b: list[float]) -> bool:
    """[sum, sum |x|, sum x^2]: the sum to 1e-5 of sum |x|, the others to 1e-5 relative."""
    return close(a[0], b[0], atol=RTOL * b[1]) and close(a[1], b[1]) and close(a[2], b[2])


def test_golden_is_small():
    assert GOLDEN.stat().st_size < 1_000_000


def test_weights_and_recipe(got, want):
    assert got["recipe"] == want["recipe"]
    assert got["weights"].keys() == want["weights"].keys()
    for name, cs in want["weights"].items():
        assert checksum_close(got["weights"][name], cs), name


INT_KEYS = (
    "gt_node_img",
    "gt_node_pcd",
    "coarse_img_idx",
    "coarse_pcd_idx",
    "corr_point_idx",
    "corr_uv",
)


@pytest.mark.parametrize("pair", [0, 1])
def test_eval_outputs(got, want, pair):
    g, w = got["eval"][pair], want["eval"][pair]
    assert g["pair_id"] == w["pair_id"]
    for k in INT_KEYS:
        assert g[k] == w[k], f"{w['pair_id']}: {k} differs"
    for k in ("coarse_scores", "corr_scores"):
        assert len(g[k]) == len(w[k]) and all(map(close, g[k], w[k])), k
    for k, cs in w["features"].items():
        assert checksum_close(g["features"][k], cs), k
    assert g["loss"].keys() == w["loss"].keys()
    for k, v in w["loss"].items():
        assert close(g["loss"][k], v), (k, g["loss"][k], v)
    assert g["record"] == w["record"]


@pytest.mark.parametrize("pair", [0, 1])
def test_train_step(got, want, pair):
    g, w = got["train"][pair], want["train"][pair]
    for k, v in w["loss"].items():
        assert close(g["loss"][k], v), (k, g["loss"][k], v)
    assert g["grad_norm"].keys() == w["grad_norm"].keys()
    for k, v in w["grad_norm"].items():
        assert close(g["grad_norm"][k], v), (k, g["grad_norm"][k], v)
