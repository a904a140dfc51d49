"""The compiled neighbour operations (oca_bench/models/_point_ops.cpp) against their torch
formulations and literal loops, forward and backward, float32 and float64."""

from __future__ import annotations

import sys

import pytest
import torch

from oca_bench.models import point_ops as po
from oca_bench.models.kpconv import make_kernel_points

needs_kernels = pytest.mark.skipif(
    po._point_ops is None, reason="the compiled kernels were not built (no C++ compiler)"
)


def _graph(nq, ns, h, seed, dtype, spread=0.2):
    """Random points and (nq, h) neighbour lists with padding (index ns), some rows all but
    one padded, as a radius search leaves them."""
    g = torch.Generator().manual_seed(seed)
    s = torch.rand(ns, 3, generator=g, dtype=dtype) * spread
    q = s[torch.randint(0, ns, (nq,), generator=g)] + 0.01 * torch.randn(
        nq, 3, generator=g, dtype=dtype
    )
    idx = torch.randint(0, ns, (nq, h), generator=g)
    idx[::4, h // 2 :] = ns  # padding at the ends of some rows
    idx[1::7, 1:] = ns
    return q, s, idx, g


def _close(a, b, dtype):
    tol = {"rtol": 1e-5, "atol": 1e-5} if dtype == torch.float32 else {"rtol": 1e-10, "atol": 1e-10}
    torch.testing.assert_close(a, b, **tol)


DTYPES = [torch.float32, torch.float64]


@needs_kernels
@pytest.mark.parametrize("dtype", DTYPES)
def test_influence_is_the_torch_form_and_the_formula(dtype):
    q, s, idx, _ = _graph(300, 200, 17, 0, dtype)
    kp = make_kernel_points(15, 0.1).to(dtype)
    out = po.influence(q, s, idx, kp, 0.08)
    _close(out, po.torch_influence(q, s, idx, kp, 0.08), dtype)
    # the formula itself, on a few entries (padding: no influence)
    for n, j in [(0, 0), (5, 3), (299, 16), (4, 16)]:
        i = int(idx[n, j])
        for k in (0, 7, 14):
            want = 0.0 if i == len(s) else max(0.0, 1 - float((s[i] - q[n] - kp[k]).norm()) / 0.08)
            assert abs(float(out[n, j, k]) - want) < 1e-5
    assert (out[4, 16] == 0).all()  # a padded entry


@needs_kernels
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("channels", [1, 8, 16, 32, 64, 6])  # the fixed widths and a generic one
def test_aggregate_is_the_gather_and_product(dtype, channels):
    q, s, idx, g = _graph(250, 180, 21, 1, dtype)
    kp = make_kernel_points(15, 0.1).to(dtype)
    w = po.influence(q, s, idx, kp, 0.08)
    f = torch.randn(len(s), channels, generator=g, dtype=dtype, requires_grad=True)
    go = torch.randn(len(q), 15, channels, generator=g, dtype=dtype)
    out = po.aggregate(f, idx, w)
    assert out.grad_fn is not None and "Aggregate" in type(out.grad_fn).__name__
    ref = po.torch_aggregate(f, idx, w)
    _close(out, ref, dtype)
    (g_out,) = torch.autograd.grad(out, f, go)
    (g_ref,) = torch.autograd.grad(ref, f, go)
    _close(g_out, g_ref, dtype)


@needs_kernels
@pytest.mark.parametrize("dtype", DTYPES)
def test_active_count_is_the_torch_form(dtype):
    q, s, idx, g = _graph(200, 150, 11, 5, dtype)
    f = torch.randn(len(s), 8, generator=g, dtype=dtype)
    f[::3] = -f[::3].abs()  # rows whose sum is <= 0 do not count
    count = po.active_count(f, idx)
    assert torch.equal(count, po.torch_active_count(f, idx))
    assert count.min() >= 1 and count.max() <= 11
    n = 2
    want = sum(1 for i in idx[n].tolist() if i < len(s) and float(f[i].sum()) > 0)
    assert float(count[n]) == max(1, want)


@needs_kernels
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("ties", [False, True])
def test_max_pool_values_winners_and_gradient_are_torchs(dtype, ties):
    q, s, idx, g = _graph(150, 120, 13, 2, dtype)
    f = torch.zeros(len(s), 8, dtype=dtype) if ties else torch.randn(len(s), 8, generator=g)
    f = f.to(dtype).requires_grad_(True)
    go = torch.randn(len(q), 8, generator=g, dtype=dtype)
    out = po.max_pool(f, idx)
    ref = po.gather_rows(po.pad_rows(f, 0.0), idx).max(dim=1).values  # autograd's own
    assert type(out.grad_fn).__name__ == "_MaxPoolBackward"
    assert torch.equal(out, ref)
    (g_out,) = torch.autograd.grad(out, f, go)
    (g_ref,) = torch.autograd.grad(ref, f, go)
    assert torch.equal(g_out, g_ref)  # the same winners (the first maximal), the same sums


@needs_kernels
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("channels", [64, 5])
def test_knn_interpolate_is_the_sparse_product(dtype, channels):
    q, s, idx, g = _graph(400, 150, 9, 3, dtype)
    f = torch.randn(len(s), channels, generator=g, dtype=dtype, requires_grad=True)
    go = torch.randn(len(q), channels, generator=g, dtype=dtype)
    out = po.knn_interpolate(f, q, s, idx)
    assert "Interpolate" in type(out.grad_fn).__name__
    ref = po.torch_knn_interpolate(f, q, s, idx)
    _close(out, ref, dtype)
    (g_out,) = torch.autograd.grad(out, f, go)
    (g_ref,) = torch.autograd.grad(ref, f, go)
    _close(g_out, g_ref, dtype)
    # a literal weighted mean on one row (padding excluded)
    n = 1
    js = [int(i) for i in idx[n] if int(i) < len(s)]
    wts = torch.stack([1 / (((s[i] - q[n]) ** 2).sum() + 1e-8) for i in js])
    want = (wts[:, None] * f.detach()[js]).sum(0) / wts.sum()
    _close(out[n].detach(), want, dtype)


@needs_kernels
def test_the_environment_turns_them_off_and_odd_inputs_go_the_torch_way(monkeypatch):
    q, s, idx, g = _graph(60, 50, 7, 4, torch.float32)
    f = torch.randn(len(s), 8, generator=g, requires_grad=True)
    assert po.compiled()
    monkeypatch.setattr(po, "_TURNED_OFF", True)  # as OCA_BENCH_POINT_OPS=torch at import
    assert not po.compiled()
    assert type(po.max_pool(f, idx).grad_fn).__name__ == "_TorchMaxPoolBackward"
    monkeypatch.setattr(po, "_TURNED_OFF", False)
    assert type(po.max_pool(f, idx).grad_fn).__name__ == "_MaxPoolBackward"
    # more neighbours than the kernels hold: the torch form
    many = torch.randint(0, len(s), (3, po.MAX_NEIGHBORS + 1))
    w_many = torch.rand(3, po.MAX_NEIGHBORS + 1, 15)
    out = po.aggregate(f, many, w_many)
    assert type(out.grad_fn).__name__ == "BmmBackward0"
    _close(out, po.torch_aggregate(f, many, w_many), torch.float32)
    out = po.knn_interpolate(f, q[:3], s, many)
    assert "Interpolate" not in type(out.grad_fn).__name__
    _close(out, po.torch_knn_interpolate(f, q[:3], s, many), torch.float32)


@needs_kernels
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("channels,groups", [(8, 1), (32, 4), (64, 8), (48, 3)])
def test_group_norm_is_torchs_over_the_points(dtype, channels, groups):
    g = torch.Generator().manual_seed(6)
    x = (torch.randn(500, channels, generator=g, dtype=dtype) * 3 + 1).requires_grad_(True)
    w = torch.randn(channels, generator=g, dtype=dtype).requires_grad_(True)
    b = torch.randn(channels, generator=g, dtype=dtype).requires_grad_(True)
    go = torch.randn(500, channels, generator=g, dtype=dtype)
    out = po.group_norm(x, groups, w, b, 1e-5)
    assert "GroupNorm" in type(out.grad_fn).__name__ and "Native" not in type(out.grad_fn).__name__
    ref = torch.nn.functional.group_norm(x.t().unsqueeze(0), groups, w, b, 1e-5).squeeze(0).t()
    _close(out, ref, dtype)
    for a, r in zip(
        torch.autograd.grad(out, (x, w, b), go), torch.autograd.grad(ref, (x, w, b), go)
    ):
        tol = (
            {"rtol": 1e-4, "atol": 1e-4} if dtype == torch.float32 else {"rtol": 1e-9, "atol": 1e-9}
        )
        torch.testing.assert_close(a, r, **tol)


def test_the_point_backbone_gives_the_same_features_either_way(monkeypatch, smoke_batch):
    """The whole point backbone with the kernels and with the torch forms (both where built)."""
    from oca_bench.models.point_backbone import PointBackbone

    torch.manual_seed(0)
    pb = PointBackbone(input_dim=1, init_dim=8, fine_dim=16)
    b = smoke_batch
    args = (b["feats"], b["points_list"], b["neighbors_list"], b["subsampling_list"])
    args = (*args, b["upsampling_list"])
    out = pb(*args)
    monkeypatch.setattr(po, "_TURNED_OFF", True)
    ref = pb(*args)
    for key in ("fine", "coarse"):
        torch.testing.assert_close(out[key], ref[key], rtol=1e-4, atol=1e-5)


def test_the_code_identity_names_the_form_that_runs(monkeypatch):
    """Compiled and torch forms differ by float rounding: a stage made by one is not the
    other's (the code identity's ``point_ops`` entry, read without importing torch)."""
    from oca_bench.run import code_identity as ci

    built = po._point_ops is not None
    assert ci.library_versions()["point_ops"] == ("compiled" if built else "torch")
    monkeypatch.setenv("OCA_BENCH_POINT_OPS", "torch")
    libs = ci.library_versions()
    assert libs["point_ops"] == "torch"
    other = {**libs, "point_ops": "compiled"}
    assert ci.digests(libraries=libs) != ci.digests(libraries=other)
    # a built extension that does not load is the torch form point_ops falls back to
    monkeypatch.delenv("OCA_BENCH_POINT_OPS")
    monkeypatch.setitem(sys.modules, "oca_bench.models._point_ops", None)  # import fails
    assert ci.library_versions()["point_ops"] == "torch"
