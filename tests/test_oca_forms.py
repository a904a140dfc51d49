"""The OCA slot's other forms (Table 6's simple DDPM / FM) and design switches (S1 top-K, S2 raw
features), against literal loops written here in numpy (entry by entry where it matters),
independently of ``oca_bench.oca.forms``; and the trace's Fig. 7 blocks."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from oca_bench.config.schema import OCA_FORMS, OCA_PRUNES
from oca_bench.oca import forms as oca_forms
from oca_bench.oca.layer import FORMS, OCA, PRUNES, build_oca

TOL = 1e-10


# ------------------------------------------------------------------ the literal transcription


def literal_levels(T: int) -> list[float]:
    """ᾱ of the linear schedule 1e-4 .. 0.02 over 1000 steps, at the T DDIM steps, then 1."""
    betas = [1e-4 + (0.02 - 1e-4) * i / 999 for i in range(1000)]
    alpha_bar, prod = [], 1.0
    for b in betas:
        prod *= 1.0 - b
        alpha_bar.append(prod)
    stride = 1000 / T
    return [alpha_bar[int((T - k) * stride + 1e-9) - 1] for k in range(T)] + [1.0]


def noise(n: int, m: int) -> np.ndarray:
    """The fixed draw the module docstring specifies: seed 0, CPU, float64."""
    g = torch.Generator().manual_seed(0)
    return torch.randn(n, m, generator=g, dtype=torch.float64).numpy()


def row_attention(A: np.ndarray, gamma: float, prune: str, K: int) -> np.ndarray:
    """Row by row: softmax(γ a), then (topk) the K largest kept, divided by their sum."""
    out = np.zeros_like(A)
    for i in range(A.shape[0]):
        z = gamma * A[i]
        p = np.exp(z - z.max())
        p = p / p.sum()
        if prune == "topk" and K < len(p):
            keep = np.argsort(-p, kind="stable")[:K]
            q = np.zeros_like(p)
            q[keep] = p[keep]
            p = q / q.sum()
        out[i] = p
    return out


def literal(
    x, y, T, tau, gamma, omega, form, prune="softmax", K=8, normalise=True, eps=None
) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Unbatched, no masks: (x_out, y_out, [ρ(A[0]), ..., ρ(A[T])])."""
    x0, y0 = x.copy(), y.copy()

    def nrm(v):
        return v / np.linalg.norm(v, axis=1, keepdims=True) if normalise else v

    A = nrm(x) @ nrm(y).T
    if form == "simple_ddpm":
        a = literal_levels(T)
        A = math.sqrt(a[0]) * A + math.sqrt(1 - a[0]) * eps
    elif form == "simple_fm":
        A = eps.copy()
    rhos = [row_attention(A, gamma, prune, K)]
    for k in range(T):
        xh, yh = nrm(x), nrm(y)
        if form in ("paper", "reference"):
            X_hat, Y_hat = xh @ xh.T, yh @ yh.T  # materialised
            R = row_attention(A, gamma, prune, K)
            A = A + tau * (R @ Y_hat + X_hat @ R)
        elif form == "simple_ddpm":
            E = xh @ yh.T
            eps_hat = (A - math.sqrt(a[k]) * E) / math.sqrt(1 - a[k])
            A = math.sqrt(a[k + 1]) * E + math.sqrt(1 - a[k + 1]) * eps_hat
        else:  # simple_fm: Euler, step 1/T, velocity (E - A) / (1 - k/T)
            E = xh @ yh.T
            A = A + (1.0 / T) * (E - A) / (1.0 - k / T)
        R_rows = row_attention(A, gamma, prune, K)
        R_cols = row_attention(A.T, gamma, prune, K)  # ρ(Aᵀ): over the rows of each column
        rhos.append(R_rows)
        if form == "reference":
            x, y = x + tau * A @ y, y + tau * A.T @ x
        else:
            x, y = x + tau * R_rows @ y, y + tau * R_cols @ x
    if form == "reference":
        return x0 + omega * x, y0 + omega * y, rhos
    return (1 - omega) * x0 + omega * x, (1 - omega) * y0 + omega * y, rhos


def _inputs(n=7, m=9, c=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, c, generator=g, dtype=torch.float64)
    y = torch.randn(m, c, generator=g, dtype=torch.float64)
    return x, y


def _run(x, y, **kw):
    out = OCA(**kw).propagate(x, y, return_attention=True)
    return out["x"].numpy(), out["y"].numpy(), out["rho0"].numpy(), out["rhoT"].numpy()


def _close(a, b):
    """Within TOL, relative to the size of the values where they are large (raw features)."""
    a, b = np.asarray(a), np.asarray(b)
    assert np.abs(a - b).max() < TOL * max(1.0, np.abs(b).max())


SETTINGS = [(3, 0.1, 2.0, 0.1), (1, 0.3, 1.0, 0.5), (5, 0.05, 4.0, 0.9), (2, 1.0, 0.5, 1.0)]


@pytest.mark.parametrize("form", ["simple_ddpm", "simple_fm"])
@pytest.mark.parametrize("T, tau, gamma, omega", SETTINGS)
def test_simple_forms_equal_literal(form, T, tau, gamma, omega):
    x, y = _inputs()
    got = _run(x, y, T=T, tau=tau, gamma=gamma, omega=omega, form=form)
    want = literal(x.numpy(), y.numpy(), T, tau, gamma, omega, form, eps=noise(7, 9))
    _close(got[0], want[0]), _close(got[1], want[1])
    _close(got[2], want[2][0]), _close(got[3], want[2][-1])


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize(
    "switches",
    [
        {"prune": "topk", "k": 3},
        {"normalise": False},
        {"prune": "topk", "k": 1, "normalise": False},
        {"prune": "topk", "k": 50},  # K >= M: nothing pruned
    ],
)
def test_switches_equal_literal(form, switches):
    x, y = _inputs(seed=3)
    x, y = 0.3 * x, 0.3 * y  # raw features: keep γA in a sane range
    K = switches.get("k", 8)
    got = _run(x, y, T=3, tau=0.2, gamma=2.0, omega=0.3, form=form, **switches)
    want = literal(
        x.numpy(),
        y.numpy(),
        3,
        0.2,
        2.0,
        0.3,
        form,
        prune=switches.get("prune", "softmax"),
        K=K,
        normalise=switches.get("normalise", True),
        eps=noise(7, 9),
    )
    _close(got[0], want[0]), _close(got[1], want[1]), _close(got[3], want[2][-1])
    if switches.get("prune") == "topk" and K < 9:
        assert ((got[3] > 0).sum(-1) == K).all()  # exactly K survivors per row


def test_topk_rows_sum_to_one_and_k_ge_m_is_softmax():
    x, y = _inputs(seed=4)
    rho = _run(x, y, prune="topk", k=2)[3]
    _close(rho.sum(-1), np.ones(7))
    for form in FORMS:
        a = _run(x, y, form=form, prune="topk", k=9)
        b = _run(x, y, form=form)
        for u, v in zip(a, b):
            _close(u, v)


@pytest.mark.parametrize("form", ["paper", "reference"])
def test_the_plain_loop_equals_the_fast_path_at_the_defaults(form):
    x, y = _inputs(seed=5)
    xm = torch.tensor([True, False, True, True, True, False, True])
    ym = torch.tensor([True, True, False, True, True, True, True, False, True])
    layer = OCA(T=4, tau=0.2, gamma=3.0, omega=0.4, form=form, trace=True)
    assert layer.fast
    fast = layer.propagate(x, y, xm, ym, return_attention=True)
    slow = oca_forms.propagate(
        x, y, xm, ym, T=4, tau=0.2, gamma=3.0, omega=0.4, form=form, trace=True,
        return_attention=True,
    )  # fmt: skip
    for key in ("x", "y", "rho0", "rhoT"):
        assert (fast[key] - slow[key]).abs().max() < 1e-12
    for a, b in zip(fast["trace"], slow["trace"]):
        assert a.keys() == b.keys()
        _close(np.array(a["rho_block"]), np.array(b["rho_block"]))
        assert a["entropy"] == pytest.approx(b["entropy"], abs=1e-12)


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("switches", [{}, {"prune": "topk", "k": 2}, {"normalise": False}])
def test_masks_equal_running_on_the_valid_subset(form, switches):
    """Invalid nodes are left out (the noise restricted to the valid block) and unchanged."""
    x, y = _inputs(n=8, m=10, seed=6)
    x, y = 0.3 * x, 0.3 * y  # raw features: keep γA in a sane range
    xm = torch.tensor([1, 1, 0, 1, 1, 0, 1, 1], dtype=torch.bool)
    ym = torch.tensor([1, 0, 1, 1, 1, 1, 0, 1, 1, 1], dtype=torch.bool)
    out = OCA(T=3, tau=0.2, gamma=2.0, omega=0.3, form=form, **switches).propagate(x, y, xm, ym)
    ix, iy = xm.numpy(), ym.numpy()
    want = literal(
        x.numpy()[ix],
        y.numpy()[iy],
        3,
        0.2,
        2.0,
        0.3,
        form,
        prune=switches.get("prune", "softmax"),
        K=switches.get("k", 8),
        normalise=switches.get("normalise", True),
        eps=noise(8, 10)[np.ix_(ix, iy)],
    )
    _close(out["x"].numpy()[ix], want[0]), _close(out["y"].numpy()[iy], want[1])
    assert torch.equal(out["x"][~xm], x[~xm]) and torch.equal(out["y"][~ym], y[~ym])


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("switches", [{}, {"prune": "topk", "k": 2}, {"normalise": False}])
def test_tau_zero_and_T_zero_are_the_identity(form, switches):
    x, y = _inputs()
    for kw in ({"tau": 0.0}, {"T": 0}):
        layer = OCA(form=form, **switches, **kw)
        assert layer.is_identity
        ox, oy = layer(x, y)
        assert ox is x and oy is y
        traced = OCA(form=form, trace=True, **switches, **kw).propagate(x, y)
        assert traced["x"] is x and traced["y"] is y and len(traced["trace"]) == 1


@pytest.mark.parametrize("form", FORMS)
def test_shapes_batched_equals_looped_and_determinism(form):
    g = torch.Generator().manual_seed(7)
    x = torch.randn(3, 6, 4, generator=g, dtype=torch.float64)
    y = torch.randn(3, 8, 4, generator=g, dtype=torch.float64)
    xm, ym = torch.rand(3, 6, generator=g) > 0.2, torch.rand(3, 8, generator=g) > 0.2
    layer = OCA(form=form, prune="topk", k=3)
    bx, by = layer(x, y, xm, ym)
    assert bx.shape == x.shape and by.shape == y.shape
    for b in range(3):
        lx, ly = layer(x[b], y[b], xm[b], ym[b])
        assert (bx[b] - lx).abs().max() < 1e-12 and (by[b] - ly).abs().max() < 1e-12
    torch.manual_seed(123)  # the global RNG plays no part
    again = layer(x, y, xm, ym)
    assert torch.equal(again[0], bx) and torch.equal(again[1], by)


def test_simple_forms_differ_from_oca_and_from_each_other():
    x, y = _inputs()
    outs = {f: _run(x, y, form=f, tau=0.3)[0] for f in FORMS}
    for a in FORMS:
        for b in FORMS:
            if a < b:
                assert np.abs(outs[a] - outs[b]).max() > 1e-4, (a, b)


def test_ddpm_levels_as_documented():
    assert oca_forms.ddpm_levels(3) == pytest.approx([4.0358e-5, 0.011133, 0.320785, 1.0], 1e-3)
    for T in (1, 2, 3, 7, 1000):
        assert oca_forms.ddpm_levels(T) == pytest.approx(literal_levels(T), abs=1e-14)
    with pytest.raises(ValueError, match="T <= 1000"):
        OCA(T=1001, form="simple_ddpm")(*_inputs())
    # both simple forms end on the estimate, A[T] = E[T-1]: with T = 1, ρ(A[1]) = ρ(x̂ŷᵀ)
    x, y = _inputs()
    E = torch.nn.functional.normalize(x, dim=-1) @ torch.nn.functional.normalize(y, dim=-1).T
    for form in ("simple_ddpm", "simple_fm"):
        _close(_run(x, y, T=1, form=form)[3], torch.softmax(2.0 * E, -1).numpy())


@pytest.mark.parametrize("form", ["simple_ddpm", "simple_fm"])
@pytest.mark.parametrize("switches", [{}, {"normalise": False}])
def test_gradcheck(form, switches):
    x, y = _inputs(n=4, m=5, c=3, seed=8)
    x.requires_grad_(True), y.requires_grad_(True)
    layer = OCA(T=2, tau=0.3, gamma=2.0, omega=0.5, form=form, **switches)
    assert torch.autograd.gradcheck(lambda a, b: layer(a, b), (x, y))


def test_topk_passes_gradients_to_the_kept_entries():
    x, y = _inputs(seed=9)
    x.requires_grad_(True)
    OCA(prune="topk", k=2)(x, y)[0].sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


def test_settings_validation_and_build():
    assert OCA_FORMS == FORMS and OCA_PRUNES == PRUNES  # validate.py keeps its own copies
    layer = build_oca({"T": 2, "form": "simple_fm", "prune": "topk", "k": 4, "normalise": False})
    assert (layer.form, layer.prune, layer.k, layer.normalise, layer.fast) == (
        "simple_fm",
        "topk",
        4,
        False,
        False,
    )
    assert "prune=topk, k=4" in repr(layer) and "normalise=False" in repr(layer)
    assert build_oca({"T": 3}).fast
    for bad, match in (
        ({"prune": "top"}, "prune"),
        ({"k": 0}, "k >= 1"),
        ({"k": 2.5}, "k >= 1"),
        ({"normalise": "yes"}, "normalise"),
        ({"form": "ddpm"}, "form"),
    ):
        with pytest.raises(ValueError, match=match):
            OCA(**bad)


# ------------------------------------------------------------------ the trace's Fig. 7 blocks


@pytest.mark.parametrize("form", ["paper", "simple_fm"])
def test_trace_carries_the_blocks_of_y_hat_and_rho(form):
    g = torch.Generator().manual_seed(10)
    x = torch.randn(30, 6, generator=g, dtype=torch.float64)
    y = torch.randn(40, 6, generator=g, dtype=torch.float64)
    xm, ym = torch.ones(30, dtype=torch.bool), torch.ones(40, dtype=torch.bool)
    xm[[0, 3]] = False
    ym[[1, 2, 5]] = False
    out = OCA(T=3, form=form, trace=True).propagate(x, y, xm, ym, return_attention=True)
    trace = out["trace"]
    assert len(trace) == 4
    rows = torch.nonzero(xm).flatten()[:16]
    cols = torch.nonzero(ym).flatten()[:16]
    for step in trace:
        yb, rb = np.array(step["y_block"]), np.array(step["rho_block"])
        assert yb.shape == (16, 16) and rb.shape == (16, 16)
        assert np.allclose(np.diag(yb), 1.0)  # ŷ is unit norm
    rho0, rhoT = out["rho0"][rows][:, cols].numpy(), out["rhoT"][rows][:, cols].numpy()
    _close(trace[0]["rho_block"], rho0), _close(trace[-1]["rho_block"], rhoT)
    yh = torch.nn.functional.normalize(y[cols], dim=-1)
    _close(trace[0]["y_block"], (yh @ yh.T).numpy())


def test_attention_maps_figure_is_written(tmp_path):
    from matplotlib.image import imread

    from oca_bench.viz import oca_maps as viz_oca

    x, y = _inputs(n=20, m=24, c=4, seed=11)
    trace = OCA(T=3, trace=True).propagate(x.float(), y.float())["trace"]
    assert viz_oca.has_blocks(trace) and not viz_oca.has_blocks([{"entropy": 1.0}])
    assert not viz_oca.has_blocks([{"y_block": [], "rho_block": []}])  # no valid node
    path = viz_oca.plot_attention_maps(trace, tmp_path / "sub" / "maps.png", title="t")
    img = imread(path)
    assert path.is_file() and img.ndim == 3 and img.shape[1] > img.shape[0]  # T+1 columns
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["maps.png"]  # no temp left
    with pytest.raises(ValueError, match="y_block"):
        viz_oca.plot_attention_maps([{"entropy": 1.0}], tmp_path / "x.png")
