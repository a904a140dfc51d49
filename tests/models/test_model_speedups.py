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
