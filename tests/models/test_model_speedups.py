"""The speed-ups of the model's parts compute what the plain formulations compute (issue 28):
each is compared with the autograd formulation it replaced, forward and backward."""

from __future__ import annotations

import pytest
import torch

from oca_bench.models.point_ops import gather_rows, max_pool, pad_rows


@pytest.mark.parametrize("ties", [False, True])
def test_max_pool_gradient_is_autograds(ties):
    g = torch.Generator().manual_seed(0)
    Ns, Nq, H, C = 200, 90, 12, 8
    x = torch.zeros(Ns, C) if ties else torch.randn(Ns, C, generator=g)
    x.requires_grad_(True)
    idx = torch.randint(0, Ns + 1, (Nq, H), generator=g)  # Ns = padding
    idx[:, 0] = torch.randint(0, Ns, (Nq,), generator=g)
    go = torch.randn(Nq, C, generator=g)
    ref = gather_rows(pad_rows(x, 0.0), idx).max(dim=1).values
    (g_ref,) = torch.autograd.grad(ref, x, go)
    out = max_pool(x, idx)
    (g_out,) = torch.autograd.grad(out, x, go)
    assert out.grad_fn is not None and type(out.grad_fn).__name__ != "MaxBackward0"
    assert torch.equal(out, ref) and torch.equal(g_out, g_ref)
    with torch.no_grad():
        assert torch.equal(max_pool(x, idx), ref)


def test_conv1x1_is_the_convolution():
    from oca_bench.models.image_backbone import conv1x1

    g = torch.Generator().manual_seed(0)
    conv = torch.nn.Conv2d(16, 32, 1)
    x = torch.randn(1, 16, 24, 32, generator=g).contiguous(memory_format=torch.channels_last)
    x.requires_grad_(True)
    go = torch.randn(1, 32, 24, 32, generator=g)  # a contiguous incoming gradient
    ref, out = conv(x), conv1x1(conv, x)
    assert out.is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(out, ref, rtol=1e-6, atol=1e-6)
    params = [x, conv.weight, conv.bias]
    for a, b in zip(torch.autograd.grad(out, params, go), torch.autograd.grad(ref, params, go)):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


def test_sq_norm3_is_the_reduction():
    from oca_bench.models.point_ops import sq_norm3

    x = torch.randn(300, 7, 3, generator=torch.Generator().manual_seed(1))
    assert torch.equal(sq_norm3(x), (x * x).sum(-1))
    assert torch.equal(sq_norm3(x), (x**2).sum(-1))


@pytest.mark.parametrize("channels_last", [True, False])
def test_pixel_rows_are_the_flattened_map(channels_last):
    from oca_bench.models.image_backbone import pixel_rows

    x = torch.randn(1, 5, 6, 7, generator=torch.Generator().manual_seed(2))
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    rows = pixel_rows(x)
    assert torch.equal(rows, x[0].reshape(5, 42).t())
    assert rows.data_ptr() == x.data_ptr()  # a view, no copy
    assert rows.is_contiguous() == channels_last


def _knn_interpolate_masked(s_feats, q_points, s_points, idx, eps=1e-8):
    """knn_interpolate as it was: the padding entries masked out of the CSR matrix."""
    from oca_bench.models.point_ops import PAD_COORD

    Nq, Ns = idx.shape[0], s_points.shape[0]
    with torch.no_grad():
        nb = gather_rows(pad_rows(s_points, PAD_COORD), idx)
        w = 1.0 / (((nb - q_points[:, None, :]) ** 2).sum(-1) + eps)
        w = w / w.sum(-1, keepdim=True)
        cols, order = idx.sort(dim=1)
        w = w.gather(1, order)
        valid = cols < Ns
        crow = torch.zeros(Nq + 1, dtype=torch.int64)
        crow[1:] = valid.sum(1).cumsum(0)
        A = torch.sparse_csr_tensor(crow, cols[valid], w[valid], (Nq, Ns))
    return A @ s_feats


@pytest.mark.filterwarnings("ignore:.*[Ss]parse")
def test_knn_interpolate_is_the_masked_product():
    """The torch form (tests/models/test_point_ops.py compares the compiled one with it)."""
    from oca_bench.models.point_ops import torch_knn_interpolate as knn_interpolate

    g = torch.Generator().manual_seed(3)
    Ns, Nq, k, C = 120, 300, 6, 16
    s_points, q_points = torch.rand(Ns, 3, generator=g), torch.rand(Nq, 3, generator=g)
    idx = torch.randint(0, Ns, (Nq, k), generator=g)
    idx[::3, -2:] = Ns  # padding, some rows with two
    x = torch.randn(Ns, C, generator=g, requires_grad=True)
    go = torch.randn(Nq, C, generator=g)
    ref = _knn_interpolate_masked(x, q_points, s_points, idx)
    out = knn_interpolate(x, q_points, s_points, idx)
    assert torch.equal(out, ref)
    (g_ref,) = torch.autograd.grad(ref, x, go)
    (g_out,) = torch.autograd.grad(out, x, go)
    assert torch.equal(g_out, g_ref)


def _info_nce_torch(logits, pos_mask, neg_mask):
    """info_nce as it was, on torch.logsumexp."""
    keep = pos_mask | neg_mask
    masked = logits.masked_fill(~keep, float("-inf"))
    pos_only = logits.masked_fill(~pos_mask, float("-inf"))
    terms = []
    for dim in (-1, -2):
        valid = pos_mask.any(dim) & neg_mask.any(dim)
        row = torch.logsumexp(masked, dim=dim) - torch.logsumexp(pos_only, dim=dim)
        terms.append(row[valid].mean())
    return (terms[0] + terms[1]) / 2 + logits.sum() * 0.0


@pytest.mark.parametrize("temperature", [0.05, 0.01])
def test_info_nce_is_torch_logsumexps(temperature):
    from oca_bench.models.losses import info_nce, masked_logsumexp

    g = torch.Generator().manual_seed(4)
    cos = (torch.rand(16, 25, 32, generator=g) * 2 - 1).requires_grad_(True)
    pos = torch.rand(16, 25, 32, generator=g) < 0.05
    neg = (torch.rand(16, 25, 32, generator=g) < 0.6) & ~pos
    pos[0], neg[0] = False, False  # a matrix without positives or negatives: rows of -inf
    ref = _info_nce_torch(cos / temperature, pos, neg)
    out = info_nce(cos / temperature, pos, neg)
    assert torch.equal(out, ref)
    (g_ref,) = torch.autograd.grad(ref, cos)
    (g_out,) = torch.autograd.grad(out, cos)
    torch.testing.assert_close(g_out, g_ref, rtol=0, atol=1e-30)  # equal up to ~1e-38 terms
    x = torch.randn(5, 7, generator=g)
    x[1] = float("-inf")
    x[2, :3] = float("-inf")
    for dim in (0, 1):
        want = torch.logsumexp(x, dim)
        got = masked_logsumexp(x, dim)
        finite = torch.isfinite(want)
        assert torch.equal(got[finite], want[finite]) and (got[~finite] < -80).all()
