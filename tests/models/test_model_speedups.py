"""The speed-ups of the model's parts compute what the plain formulations compute (issue 28):
each is compared with the autograd formulation it replaced, forward and backward."""

from __future__ import annotations

import pytest
import torch

from oca_bench.models.kpconv import gather_rows, max_pool, pad_rows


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
    from oca_bench.models.kpconv import sq_norm3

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
