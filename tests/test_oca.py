"""OCA layer: exact equality with literal transcriptions, gradients, masks, batching, behaviour."""

import pytest
import torch

from oca_bench.oca.layer import OCA, build_oca

torch.set_default_dtype(torch.float32)


# --- independent literal transcriptions (materialise every matrix, loop over entries where cheap)


def _rownorm(t):
    return t / torch.sqrt((t * t).sum(1, keepdim=True))


def _softmax_rows(m):
    e = torch.exp(m - m.max(1, keepdim=True).values)
    return e / e.sum(1, keepdim=True)


def literal_paper(x, y, T, tau, gamma, omega):
    """OCA paper Eqs. (mat_a_new), (att_prop_1), (att_prop_2) and the weighted output."""
    x0, y0 = x.clone(), y.clone()
    A = _rownorm(x) @ _rownorm(y).T
    for _k in range(T):
        Xn = _rownorm(x) @ _rownorm(x).T  # X_norm[k], N x N
        Yn = _rownorm(y) @ _rownorm(y).T  # Y_norm[k], M x M
        R = _softmax_rows(gamma * A)
        A_next = A + tau * (R @ Yn + Xn @ R)
        x_next = x + tau * _softmax_rows(gamma * A_next) @ y
        y_next = y + tau * _softmax_rows(gamma * A_next.T) @ x
        A, x, y = A_next, x_next, y_next
    return (1 - omega) * x0 + omega * x, (1 - omega) * y0 + omega * y


def literal_reference(X, Y, T, tau, gamma, omega):
    """docs/reference.md M6.3 as written (the authors' released layer)."""
    X0, Y0 = X.clone(), Y.clone()
    Xn, Yn = _rownorm(X), _rownorm(Y)
    SX, SY, A = Xn @ Xn.T, Yn @ Yn.T, Xn @ Yn.T
    R = _softmax_rows(A / (1.0 / gamma))
    for _ in range(T):
        A_new = A + tau * (SX @ R + R @ SY)
        X_new = X + tau * (A_new @ Y)
        Y_new = Y + tau * (A_new.T @ X)
        SX = _rownorm(X_new) @ _rownorm(X_new).T
        SY = _rownorm(Y_new) @ _rownorm(Y_new).T
        R = _softmax_rows(A_new / (1.0 / gamma))
        A, X, Y = A_new, X_new, Y_new
    return X0 + omega * X, Y0 + omega * Y


def _inputs(n=7, m=5, c=4, seed=0, batch=None):
    g = torch.Generator().manual_seed(seed)
    shape_x = (n, c) if batch is None else (batch, n, c)
    shape_y = (m, c) if batch is None else (batch, m, c)
    return (
        torch.randn(*shape_x, generator=g, dtype=torch.float64),
        torch.randn(*shape_y, generator=g, dtype=torch.float64),
    )


PARAMS = [(3, 0.1, 2.0, 0.1), (1, 0.5, 1.0, 0.3), (5, 0.2, 4.0, 0.9)]


@pytest.mark.parametrize("T,tau,gamma,omega", PARAMS)
def test_paper_form_equals_literal(T, tau, gamma, omega):
    x, y = _inputs(11, 6, 8)
    got = OCA(T, tau, gamma, omega)(x, y)
    want = literal_paper(x, y, T, tau, gamma, omega)
    for g_, w_ in zip(got, want):
        assert torch.allclose(g_, w_, atol=1e-10, rtol=0)


@pytest.mark.parametrize("T,tau,gamma,omega", PARAMS)
def test_reference_form_equals_literal(T, tau, gamma, omega):
    x, y = _inputs(9, 13, 5, seed=1)
    got = OCA(T, tau, gamma, omega, form="reference")(x, y)
    want = literal_reference(x, y, T, tau, gamma, omega)
    for g_, w_ in zip(got, want):
        assert torch.allclose(g_, w_, atol=1e-10, rtol=1e-12)


def test_forms_differ_and_unknown_form_rejected():
    x, y = _inputs()
    a = OCA()(x, y)[0]
    b = OCA(form="reference")(x, y)[0]
    assert not torch.allclose(a, b)
    with pytest.raises(ValueError, match="form"):
        OCA(form="sparse")


def test_tau_zero_is_identity_and_no_parameters():
    x, y = _inputs()
    layer = OCA(tau=0.0)
    xo, yo = layer(x, y)
    assert torch.equal(xo, x) and torch.equal(yo, y)
    assert list(OCA().parameters()) == []
    assert OCA(T=0).is_identity


@pytest.mark.parametrize("form", ["paper", "reference"])
def test_gradcheck(form):
    x, y = _inputs(5, 4, 3, seed=2)
    x.requires_grad_(True)
    y.requires_grad_(True)
    layer = OCA(T=2, tau=0.3, gamma=1.5, omega=0.4, form=form)
    assert torch.autograd.gradcheck(lambda a, b: layer(a, b), (x, y), eps=1e-6, atol=1e-6)


@pytest.mark.parametrize("form", ["paper", "reference"])
def test_masks_equal_running_on_the_valid_subset(form):
    x, y = _inputs(10, 8, 4, seed=3)
    x_mask = torch.tensor([1, 1, 0, 1, 0, 1, 1, 1, 0, 1], dtype=torch.bool)
    y_mask = torch.tensor([0, 1, 1, 1, 0, 1, 1, 1], dtype=torch.bool)
    layer = OCA(T=3, tau=0.2, gamma=3.0, omega=0.5, form=form)
    xo, yo = layer(x, y, x_mask, y_mask)
    xs, ys = layer(x[x_mask], y[y_mask])
    assert torch.allclose(xo[x_mask], xs, atol=1e-10)
    assert torch.allclose(yo[y_mask], ys, atol=1e-10)
    assert torch.equal(xo[~x_mask], x[~x_mask]) and torch.equal(yo[~y_mask], y[~y_mask])


def test_all_invalid_partner_mask_is_finite():
    x, y = _inputs(4, 3, 2)
    xo, yo = OCA()(x, y, None, torch.zeros(3, dtype=torch.bool))
    assert torch.isfinite(xo).all() and torch.equal(yo, y)


@pytest.mark.parametrize("form", ["paper", "reference"])
def test_batched_equals_looped(form):
    x, y = _inputs(6, 9, 5, seed=4, batch=3)
    x_mask = torch.rand(3, 6, generator=torch.Generator().manual_seed(0)) > 0.3
    y_mask = torch.rand(3, 9, generator=torch.Generator().manual_seed(1)) > 0.3
    layer = OCA(T=3, tau=0.15, form=form)
    xb, yb = layer(x, y, x_mask, y_mask)
    for b in range(3):
        xl, yl = layer(x[b], y[b], x_mask[b], y_mask[b])
        assert torch.allclose(xb[b], xl, atol=1e-12) and torch.allclose(yb[b], yl, atol=1e-12)


def test_shape_errors_are_clear():
    with pytest.raises(ValueError, match="OCA expects"):
        OCA()(torch.randn(3, 4), torch.randn(3, 5))


def _pyramid_permutation_case(seed, m=32, c=256, levels=8, sigma=2.0):
    """Point nodes = latent regions; each region is seen by several image nodes (pyramid levels,
    neighbouring cells) with independent noise; point features are a shuffled noisy copy."""
    g = torch.Generator().manual_seed(seed)
    z = torch.randn(m, c, generator=g, dtype=torch.float64)
    perm = torch.randperm(m, generator=g)
    x = torch.cat(
        [z + sigma * torch.randn(m, c, generator=g, dtype=torch.float64) for _ in range(levels)]
    )
    y = z[perm] + sigma * torch.randn(m, c, generator=g, dtype=torch.float64)
    inverse = torch.empty(m, dtype=torch.long)
    inverse[perm] = torch.arange(m)
    return x, y, inverse.repeat(levels)  # gt point index of each image node


def test_attention_sharpens_and_recovers_more_of_the_permutation():
    acc0, accT = [], []
    for seed in range(4):
        x, y, gt = _pyramid_permutation_case(seed)
        out = OCA(T=3, tau=0.1, gamma=10.0, trace=True).propagate(x, y, return_attention=True)
        entropy = [s["entropy"] for s in out["trace"]]
        top1 = [s["top1"] for s in out["trace"]]
        assert len(entropy) == 4
        assert all(a > b for a, b in zip(entropy, entropy[1:])), entropy
        assert top1[-1] > top1[0]
        acc0.append((out["rho0"].argmax(1) == gt).double().mean())
        accT.append((out["rhoT"].argmax(1) == gt).double().mean())
    acc0, accT = torch.stack(acc0), torch.stack(accT)
    assert (accT >= acc0).all()
    assert accT.mean() > acc0.mean() + 0.03, (acc0, accT)


def test_trace_sparsity_matches_materialised_y_hat():
    x, y = _inputs(20, 30, 6, seed=5)
    layer = OCA(T=2, trace=True)
    out = layer.refine(x, y)
    trace = out["trace"]
    assert trace is not None and len(trace) == 3
    yh = _rownorm(y)
    want = float(((yh @ yh.T).abs() < 0.1).double().mean())  # 30 rows < sample size: exact
    assert trace[0]["y_sparsity"] == pytest.approx(want, abs=1e-12)
    # forward is refine without the trace; the layer keeps no state between calls
    xo, yo = layer(x, y)
    assert torch.equal(xo, out["x"]) and torch.equal(yo, out["y"])
    assert not hasattr(layer, "last_trace")
    assert OCA(T=2).refine(x, y)["trace"] is None


@pytest.mark.parametrize("form", ["paper", "reference"])
@pytest.mark.parametrize("big", [False, True])
def test_autograd_path_equals_in_place_path(form, big, monkeypatch):
    """With autograd (``_FastOCA``) the N x M matrices are kept; without it they are updated in
    place and the ρ buffer recycled (and, where the explicit column softmax serves, ρ(Aᵀ) x is
    chunked for big ones): same numbers, with and without masks, batched or not."""
    import oca_bench.oca.layer as oca_mod

    if big:  # the explicit column softmax (the shared exponential's fallback), chunked
        _force_fallback(monkeypatch)
        monkeypatch.setattr(oca_mod, "BIG_ATTENTION", 0)
        monkeypatch.setattr(oca_mod, "COLUMN_CHUNK", 3)
    for batch in (None, 2):
        x, y = _inputs(9, 7, 5, seed=6, batch=batch)
        shape = (9,) if batch is None else (batch, 9)
        x_mask = torch.rand(*shape, generator=torch.Generator().manual_seed(2)) > 0.3
        y_mask = torch.rand(*shape[:-1], 7, generator=torch.Generator().manual_seed(3)) > 0.3
        layer = OCA(T=3, tau=0.2, gamma=3.0, omega=0.3, form=form)
        for masks in ((None, None), (x_mask, y_mask)):
            with torch.no_grad():
                ref = layer.propagate(x, y, *masks, return_attention=True)
            xg, yg = x.clone().requires_grad_(True), y.clone().requires_grad_(True)
            got = layer.propagate(xg, yg, *masks, return_attention=True)
            for key in ("x", "y", "rho0", "rhoT"):
                assert torch.allclose(got[key], ref[key], atol=1e-12), (key, masks[0] is None)


def test_chunked_column_attention_equals_the_full_one():
    from oca_bench.oca.layer import column_attend

    g = torch.Generator().manual_seed(7)
    A = torch.randn(2, 11, 23, generator=g, dtype=torch.float64)
    x = torch.randn(2, 11, 4, generator=g, dtype=torch.float64)
    x_mask = torch.rand(2, 11, generator=g) > 0.3
    y_mask = torch.rand(2, 23, generator=g) > 0.3
    for masks in ((None, None), (x_mask, y_mask)):
        full = column_attend(A, 2.0, x, *masks)
        for chunk in (1, 5, 23, 64):
            assert torch.allclose(
                column_attend(A.clone(), 2.0, x, *masks, chunk=chunk), full, atol=1e-12
            )


def test_build_oca_from_settings():
    settings = {"T": 2, "tau": 0.2, "gamma": 3.0, "omega": 0.5, "form": "reference"}
    layer = build_oca({**settings, "trace": True})
    assert isinstance(layer, OCA) and (layer.T, layer.tau, layer.gamma) == (2, 0.2, 3.0)
    assert (layer.omega, layer.form, layer.trace) == (0.5, "reference", True)
    assert build_oca({**settings, "enabled": True}).trace is False
    assert build_oca(None) is None and build_oca({}) is None
    assert build_oca({**settings, "enabled": False}) is None
    with pytest.raises(ValueError, match="unknown keys.*bogus"):
        build_oca({"T": 3, "bogus": 1})


# --- the fast path's explicit backward (``oca._FastOCA``) against autograd through the equations


def _weights(outs, seed=11):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(o.shape, generator=g, dtype=o.dtype) for o in outs]


def _grads(fn, x, y, seed=11):
    """(outputs, ∂L/∂x, ∂L/∂y) for L = Σ w ⊙ outputs with fixed random weights."""
    xg, yg = x.clone().requires_grad_(True), y.clone().requires_grad_(True)
    outs = fn(xg, yg)
    loss = sum((w * o).sum() for w, o in zip(_weights(outs, seed), outs))
    gx, gy = torch.autograd.grad(loss, (xg, yg))
    return [o.detach() for o in outs], gx, gy


def _force_fallback(monkeypatch):
    """Every level takes the explicit column softmax instead of the shared exponential."""
    import oca_bench.oca.layer as oca_mod

    monkeypatch.setattr(oca_mod, "_shared_floor", lambda dtype, n: float("inf"))


def _force_gram(monkeypatch, gram):
    """The ρŶ form: with Ŷ formed (True), low rank (False) or as ``use_gram`` decides (None)."""
    import oca_bench.oca.layer as oca_mod

    if gram is not None:
        monkeypatch.setattr(oca_mod, "use_gram", lambda n, m, c, backward: gram)


@pytest.mark.parametrize("form", ["paper", "reference"])
@pytest.mark.parametrize("gram", [None, True, False])
@pytest.mark.parametrize("T,tau,gamma,omega", PARAMS)
def test_fast_backward_equals_autograd_through_the_literal(
    form, gram, T, tau, gamma, omega, monkeypatch
):

    _force_gram(monkeypatch, gram)
    x, y = _inputs(11, 6, 8, seed=12)
    literal = literal_paper if form == "paper" else literal_reference
    layer = OCA(T, tau, gamma, omega, form=form)
    got = _grads(lambda a, b: layer(a, b), x, y)
    want = _grads(lambda a, b: literal(a, b, T, tau, gamma, omega), x, y)
    for g_, w_ in zip([*got[0], *got[1:]], [*want[0], *want[1:]]):
        assert torch.allclose(g_, w_, atol=1e-10, rtol=1e-10)


@pytest.mark.parametrize("form", ["paper", "reference"])
@pytest.mark.parametrize("gram", [True, False])
@pytest.mark.parametrize("fallback", [False, True])
@pytest.mark.parametrize("batch", [None, 3])
def test_fast_backward_with_masks_batches_and_attention(form, gram, fallback, batch, monkeypatch):
    """Against autograd through the plain loop (``oca_forms.propagate``), with the outputs
    ρ(A[0]) and ρ(A[T]) in the loss too; one image row and one point column invalid
    everywhere, and (batched) an element with no valid point node."""
    from oca_bench.oca import forms as oca_forms

    _force_gram(monkeypatch, gram)
    if fallback:
        _force_fallback(monkeypatch)
    x, y = _inputs(9, 7, 5, seed=13, batch=batch)
    shape = (9,) if batch is None else (batch, 9)
    gen = torch.Generator().manual_seed(4)
    x_mask = torch.rand(*shape, generator=gen) > 0.3
    y_mask = torch.rand(*shape[:-1], 7, generator=gen) > 0.3
    x_mask[..., 0], y_mask[..., 1] = False, False
    if batch is not None:
        y_mask[1] = False
    kw = {"T": 3, "tau": 0.3, "gamma": 2.5, "omega": 0.4, "form": form}
    layer = OCA(**kw)
    keys = ("x", "y", "rho0", "rhoT")
    for masks in ((None, None), (x_mask, y_mask)):

        def fast(a, b, masks=masks):
            out = layer.propagate(a, b, *masks, return_attention=True)
            return [out[k] for k in keys]

        def plain(a, b, masks=masks):
            out = oca_forms.propagate(a, b, *masks, **kw, return_attention=True)
            return [out[k] for k in keys]

        got, want = _grads(fast, x, y), _grads(plain, x, y)
        for g_, w_ in zip([*got[0], *got[1:]], [*want[0], *want[1:]]):
            assert torch.allclose(g_, w_, atol=1e-10, rtol=1e-10), masks[0] is None
        if masks[0] is not None:  # invalid nodes: output = input, gradient passed through
            w = _weights(got[0])
            assert torch.equal(got[1][~x_mask], w[0][~x_mask])
            assert torch.equal(got[2][~y_mask], w[1][~y_mask])


@pytest.mark.parametrize("form", ["paper", "reference"])
@pytest.mark.parametrize("gram", [True, False])
def test_gradcheck_masks_batched_attention(form, gram, monkeypatch):

    _force_gram(monkeypatch, gram)
    x, y = _inputs(5, 4, 3, seed=14, batch=2)
    x_mask = torch.tensor([[1, 1, 0, 1, 1], [1, 0, 1, 1, 1]], dtype=torch.bool)
    y_mask = torch.tensor([[1, 0, 1, 1], [1, 1, 1, 0]], dtype=torch.bool)
    layer = OCA(T=2, tau=0.3, gamma=1.5, omega=0.4, form=form)

    def fn(a, b):
        out = layer.propagate(a, b, x_mask, y_mask, return_attention=True)
        return out["x"], out["y"], out["rho0"], out["rhoT"]

    x.requires_grad_(True)
    y.requires_grad_(True)
    assert torch.autograd.gradcheck(fn, (x, y), eps=1e-6, atol=1e-6)


def test_identity_passes_gradients_through():
    x, y = _inputs(6, 5, 4, seed=15)
    for layer in (OCA(tau=0.0), OCA(T=0)):
        got = _grads(lambda a, b, layer=layer: layer(a, b), x, y)
        w = _weights(got[0])
        assert torch.equal(got[1], w[0]) and torch.equal(got[2], w[1])
        xg = x.clone().requires_grad_(True)
        out = OCA(tau=0.0, trace=True).propagate(xg, y, return_attention=True)
        assert out["x"] is xg and len(out["trace"]) == 1
        assert torch.equal(out["rho0"], out["rhoT"]) and out["rho0"].requires_grad


@pytest.mark.parametrize("form", ["paper", "reference"])
@pytest.mark.parametrize("gamma", [2.0, 50.0])
def test_float32_gradients_as_accurate_as_autograd(form, gamma):
    """Near one-hot rows (large γ): the fast path's float32 gradient is within a small factor of
    the float32 error of autograd through the plain loop (both against float64)."""
    from oca_bench.oca import forms as oca_forms

    x, y = _inputs(40, 30, 16, seed=16, batch=2)
    x = 3 * x
    kw = {"T": 3, "tau": 0.5, "gamma": gamma, "omega": 0.5, "form": form}
    layer = OCA(**kw)

    def plain(a, b):
        out = oca_forms.propagate(a, b, **kw)
        return [out["x"], out["y"]]

    exact = _grads(plain, x, y)
    err = {}
    for name, fn in (("fast", lambda a, b: list(layer(a, b))), ("plain", plain)):
        got = _grads(fn, x.float(), y.float())
        err[name] = max(
            float((a.double() - b).abs().max() / b.abs().max()) for a, b in zip(got[1:], exact[1:])
        )
    assert err["fast"] <= 3 * err["plain"] + 1e-6, err


def test_shared_exponential_falls_back_where_it_would_underflow(monkeypatch):
    """γ = 500 in float32: some column sums of the shared exponential fall below the floor, the
    level takes the explicit column softmax, and the result is finite and right."""
    import oca_bench.oca.layer as oca_mod
    from oca_bench.oca import forms as oca_forms

    calls = []
    real = oca_mod._column_factors
    monkeypatch.setattr(
        oca_mod, "_column_factors", lambda *a: calls.append(real(*a) is None) or real(*a)
    )
    x, y = _inputs(40, 30, 16, seed=17)
    kw = {"T": 3, "tau": 0.5, "gamma": 500.0, "omega": 0.5, "form": "paper"}
    want = oca_forms.propagate(x, y, **kw)
    for grad in (False, True):
        xf, yf = x.float().requires_grad_(grad), y.float().requires_grad_(grad)
        xo, yo = OCA(**kw)(xf, yf)
        if grad:
            (xo.sum() + yo.sum()).backward()
            assert torch.isfinite(xf.grad).all() and torch.isfinite(yf.grad).all()
        assert torch.allclose(xo.double(), want["x"], atol=1e-5)
        assert torch.allclose(yo.double(), want["y"], atol=1e-5)
    assert any(calls) and len(calls) == 6
    calls.clear()
    OCA(T=3, gamma=2.0)(x.float(), y.float())  # the default γ: no fallback
    assert calls == [False] * 3


def test_use_gram_picks_the_fewer_multiply_adds():
    from oca_bench.oca.layer import use_gram

    assert use_gram(252, 128, 256, backward=True) and use_gram(252, 128, 256, backward=False)
    for n, m, c in ((252, 148, 64), (1008, 512, 256), (3072, 3072, 256)):
        assert not use_gram(n, m, c, backward=True) and not use_gram(n, m, c, backward=False)
