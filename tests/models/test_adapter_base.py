"""BaselineAdapter defaults (= Matr) and the build_adapter registry."""

import pytest
import torch

from oca_bench.models.baselines import BaselineAdapter, build_adapter
from oca_bench.models.baselines.matr import MatrAdapter


def test_build_matr_defaults_change_nothing():
    a = build_adapter("matr", fine_dim=16, coarse_dim=32, coarse_grid=(6, 8), num_levels=3)
    assert isinstance(a, MatrAdapter) and a.name == "matr" and a.label == "Matr"
    assert a.schedule == "one_stage" and a.active
    assert (a.fine_dim, a.coarse_dim, a.coarse_grid, a.num_levels) == (16, 32, (6, 8), 3)
    out = {"img_feats_c": torch.randn(4, 32), "pcd_feats_c": torch.randn(3, 32)}
    assert a.coarse_features(out) is out and a.fine_features(out) is out
    assert a.extra_losses(out, {}) == {}
    assert a.coarse_matcher(torch.zeros(4, 3), None, None, out) is None
    assert list(a.parameters()) == []


def test_default_coarse_distance_is_euclidean_of_normalised():
    a = BaselineAdapter()
    x = torch.nn.functional.normalize(torch.randn(7, 5, dtype=torch.float64), dim=1)
    y = torch.nn.functional.normalize(torch.randn(4, 5, dtype=torch.float64), dim=1)
    d = a.coarse_distance(x, y, {})
    ref = torch.tensor([[((xi - yj) ** 2).sum().item() for yj in y] for xi in x]) + 1e-8
    torch.testing.assert_close(d, ref.sqrt().to(d.dtype))


def test_unknown_adapter_and_bad_kwargs_raise():
    with pytest.raises(KeyError, match="unknown baseline 'nope'"):
        build_adapter("nope")
    with pytest.raises(TypeError, match="matr"):
        build_adapter("matr", not_a_kwarg=1)


def test_bad_schedule_raises():
    class Bad(BaselineAdapter):
        name = "bad_schedule_test"
        schedule = "three_stage"

    with pytest.raises(ValueError, match="schedule"):
        Bad()
