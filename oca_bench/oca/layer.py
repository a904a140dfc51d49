"""ODE-driven cross-attention (OCA): a non-parametric refinement of coarse I2P features.

Paper form (``form="paper"``; OCA paper Eqs. 6-9; docs/reference.md M6.4):

    x̂, ŷ = row-normalised x, y
    A[0] = x̂[0] ŷ[0]ᵀ                                   (N, M)
    ρ(A) = row softmax of γ·A                            ρ(Aᵀ) = row softmax of γ·Aᵀ
    for k = 0 .. T-1:
        A[k+1] = A[k] + τ (ρ(A[k]) Ŷ[k] + X̂[k] ρ(A[k]))     X̂[k] = x̂[k]x̂[k]ᵀ, Ŷ[k] = ŷ[k]ŷ[k]ᵀ
        x[k+1] = x[k] + τ ρ(A[k+1]) y[k]
        y[k+1] = y[k] + τ ρ(A[k+1]ᵀ) x[k]
    out = (1-ω) x[0] + ω x[T],  (1-ω) y[0] + ω y[T]

Fast path (these two forms with the paper's design; the block comment above ``_FastOCA``):
X̂ is never formed (``X̂ ρ = x̂ (x̂ᵀ ρ)``, O(NMc) instead of O(N²M + N²c)), nor Ŷ unless M is
small next to c (``use_gram``: ``ρ Ŷ = (ρ ŷ) ŷᵀ`` or ``ρ (ŷ ŷᵀ)``, whichever takes fewer
multiply-adds); each level takes one exponential, shared by ρ(A[k]) and ρ(A[k]ᵀ), and ρ(A[k+1])
is reused as the next step's ρ(A[k]). With autograd on, ``_FastOCA`` runs it with an explicit
backward (the per-level ρ's kept, everything else thin), matching autograd through the
equations to rounding (float64 1e-14 in the tests).

Reference form (``form="reference"``; the authors' released layer, docs/reference.md M6.3-M6.4):
the feature updates aggregate with the raw A[k+1] (not its softmax), the x update of y uses the
raw A[k+1]ᵀ, and the output is ``x[0] + ω x[T]``. Both forms recompute X̂, Ŷ from the updated,
row-normalised features at every step.

Masks: ``x_mask`` (N,) / ``y_mask`` (M,) bool; invalid nodes are excluded from both softmaxes
and from every aggregation, and their features are returned unchanged. ``tau = 0`` (or ``T = 0``)
returns the inputs themselves (the identity), which is how stage 1 of the two-stage recipe trains.

Shapes: (N, c) and (M, c), or batched (B, N, c) and (B, M, c) with masks (B, N) / (B, M).

Other forms and design switches (``oca_bench.oca.forms``, a plain loop; this module's fast path
runs only the two forms above with the paper's design): ``form="simple_ddpm" | "simple_fm"``,
our reconstructions of the paper's Table 6 "simple" DDPM and flow-matching propagations of A;
``prune="topk"`` with ``k`` (S1: ρ_sparse = the K largest of each row of ρ(A), renormalised;
default ``"softmax"``, the paper's choice) and ``normalise=False`` (S2: A from the raw features;
default True, the paper's row-normalised x̂, ŷ). The exact updates are in :mod:`oca_bench.oca.forms`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

from oca_bench.oca.attention import attention_stats, masked_softmax
from oca_bench.oca.settings import FAST_FORMS, FORMS, PRUNES, SETTINGS_KEYS

COLUMN_CHUNK = 512  # columns of A per block for an explicit ρ(Aᵀ) x without autograd
BIG_ATTENTION = 1 << 20  # N * M from which that explicit ρ(Aᵀ) x goes by column blocks


def column_attend(
    A: Tensor,
    g: float,
    x: Tensor,
    x_mask: Tensor | None,
    y_mask: Tensor | None,
    chunk: int | None = None,
) -> Tensor:
    """ρ(Aᵀ) x (M, c): ρ(Aᵀ) = (softmax of γA over the rows of each column)ᵀ, never transposed
    in memory; with ``chunk`` computed ``chunk`` columns at a time (no full M x N buffer)."""
    if chunk is None or A.shape[-1] <= chunk:
        rho_col = masked_softmax(g * A, x_mask, y_mask, dim=-2, inplace=chunk is not None)
        return rho_col.transpose(-1, -2) @ x
    parts = []
    for j in range(0, A.shape[-1], chunk):
        ym = None if y_mask is None else y_mask[..., j : j + chunk]
        p = masked_softmax(g * A[..., j : j + chunk], x_mask, ym, dim=-2, inplace=True)
        parts.append(p.transpose(-1, -2) @ x)
    return torch.cat(parts, dim=-2)


def _addmm(C: Tensor, a: Tensor, b: Tensor, alpha: float, inplace: bool) -> Tensor:
    """C + alpha * a @ b (batched or not) as one GEMM; in place when ``inplace``."""
    if C.dim() == 2:
        return C.addmm_(a, b, alpha=alpha) if inplace else torch.addmm(C, a, b, alpha=alpha)
    return C.baddbmm_(a, b, alpha=alpha) if inplace else torch.baddbmm(C, a, b, alpha=alpha)


# ------------------------------------------------------------------------------------------
# The fast path (paper and reference forms, the paper's design): one fused forward and an
# explicit backward (``_FastOCA``), instead of autograd through a loop of small ops.
#
# Per level ℓ = 0..T one exponential: R = ρ(A[ℓ]) = exp(γA - r) / rs row by row (r the row
# maximum, rs the row sum). The column softmax of the same level reuses it: with the row
# log-sum-exp L = r + log rs and w = exp(L - max L), ρ(Aᵀ)ᵀ = diag(w) R diag(1/D), D = Rᵀw
# (exactly softmax(γA) over each column's rows); that needs every valid column sum D_j above a
# floor (``_shared_floor``: entries that underflowed in R are then below the precision of
# the sum), else that level falls back to an explicit column softmax. Masked entries are 0 in
# R (and in ρ(Aᵀ)), so invalid nodes drop out of every product without further masking.
#
# A[k+1] = A[k] + τ [(R ŷ) ŷᵀ + x̂ (Rᵀ x̂)ᵀ]: two GEMMs into A (in place without autograd), no
# N x N matrix; with ``use_gram`` the first is R (ŷ ŷᵀ) (M x M), cheaper when M << c.
#
# The backward (``_fast_backward``) recomputes nothing: it keeps R (and ρ(Aᵀ)'s factors or the
# explicit fallback) per level and the thin N x c / M x c products, and carries Ā = ∂L/∂A down
# the levels with GEMMs of inner dimension c (or M with the Gram form):
#   A[k+1] = A[k] + τ (R Ŷ + X̂ R)  ->  ∂L/∂R[k] = τ (Ā Ŷ + X̂ Ā),  ∂L/∂x̂ = τ (Ā Rᵀx̂ + R Āᵀx̂),
#                                      ∂L/∂ŷ = τ (Āᵀ R ŷ + Rᵀ Ā ŷ)
#   x[k+1] = x[k] + τ R y[k]        ->  ∂L/∂R += τ x̄ yᵀ,  ȳ += τ Rᵀ x̄   (ρ(Aᵀ) alike)
#   R = row softmax of γA            ->  Ā += γ R ⊙ (∂L/∂R - rowsum(R ⊙ ∂L/∂R)) (column alike)
# The softmax sums are taken over the N x M gradient itself, as autograd does, so that they
# cancel to the same precision when rows are nearly one-hot (large γ).
# ------------------------------------------------------------------------------------------

NORM_EPS = 1e-12  # F.normalize's eps
SHARED_MARGIN = 4.0  # nats of slack in the shared-exponential floor


class _Settings(NamedTuple):
    T: int
    tau: float
    gamma: float
    omega: float
    paper: bool  # paper form (else reference)


class _Masks(NamedTuple):
    x_mask: Tensor | None  # (..., N) as given
    y_mask: Tensor | None  # (..., M)
    fx: Tensor | None  # (..., N, 1) 1.0 valid / 0.0 invalid, features' dtype
    fy: Tensor | None  # (..., M, 1)
    drop: Tensor  # (..., N, M) (or broadcastable) True where an entry of A is masked out
    live: Tensor  # (..., M, 1) valid columns with at least one valid row


def _masks(x: Tensor, y: Tensor, x_mask: Tensor | None, y_mask: Tensor | None) -> _Masks | None:
    if x_mask is None and y_mask is None:
        return None
    xm = None if x_mask is None else x_mask.unsqueeze(-1)  # (..., N, 1)
    ym = None if y_mask is None else y_mask.unsqueeze(-1)  # (..., M, 1)
    if xm is not None and ym is not None:
        keep = xm & ym.transpose(-1, -2)
    else:
        keep = xm if ym is None else ym.transpose(-1, -2)
    live = torch.ones_like(y[..., :1], dtype=torch.bool) if ym is None else ym
    if xm is not None:
        live = live & xm.any(-2, keepdim=True)
    return _Masks(
        x_mask,
        y_mask,
        None if xm is None else xm.to(x.dtype),
        None if ym is None else ym.to(y.dtype),
        ~keep,
        live,
    )


def _shared_floor(dtype: torch.dtype, n: int) -> float:
    """Smallest column sum D_j for which the shared exponential gives the column softmax to
    the dtype's precision: entries of R below ``tiny`` (lost) add < N·tiny/D_j < eps·e^-4."""
    fi = torch.finfo(dtype)
    theta = -math.log(fi.tiny) + math.log(fi.eps) - math.log(max(n, 1)) - SHARED_MARGIN
    return math.exp(-theta)


def _row_softmax(A: Tensor, g: float, m: _Masks | None, out: Tensor | None = None):
    """ρ(A) = masked row softmax of γA (into ``out`` when given), its row max r and sum rs."""
    R = torch.mul(A, g, out=out) if out is not None else A * g
    if m is not None:
        R.masked_fill_(m.drop, -math.inf)
    r = R.amax(-1, keepdim=True)
    if m is not None:
        r.clamp_min_(torch.finfo(R.dtype).min)  # a row with no valid entry: all zero
    R.sub_(r).exp_()
    rs = R.sum(-1, keepdim=True)
    if m is not None:
        rs.clamp_min_(1.0)  # >= 1 wherever the row has a valid entry (its max gives exp 0)
    return R.div_(rs), r, rs


def _column_factors(R: Tensor, r: Tensor, rs: Tensor, m: _Masks | None):
    """(w, 1/D) with ρ(Aᵀ)ᵀ = diag(w) R diag(1/D), or None where the floor is not met."""
    L = r + rs.log()  # row log-sum-exp of γA
    w = (L - L.amax(-2, keepdim=True)).exp_()
    D = R.transpose(-1, -2) @ w  # (..., M, 1)
    if m is not None:
        D = D.masked_fill(~m.live, 1.0)  # columns with no valid entry (zero in R)
    if bool((D < _shared_floor(R.dtype, R.shape[-2])).any()):
        return None
    return w, D.reciprocal_()


def _normalize(t: Tensor) -> tuple[Tensor, Tensor]:
    """F.normalize(t, dim=-1) and the clamped norms it divided by."""
    nc = torch.linalg.vector_norm(t, dim=-1, keepdim=True).clamp_min(NORM_EPS)
    return t / nc, nc


def _normalize_backward_(acc: Tensor, gh: Tensor, h: Tensor, nc: Tensor, scale: float) -> Tensor:
    """acc += scale · (the gradient of F.normalize at h = t / nc for the output gradient gh)."""
    coef = scale / nc
    dot = _rowdot(h, gh).mul_(coef)
    return acc.addcmul_(gh, coef).addcmul_(h, dot, value=-1.0)


def _rowdot(a: Tensor, b: Tensor) -> Tensor:
    return (a * b).sum(-1, keepdim=True)


def _scale(t: Tensor, s: Tensor | None) -> Tensor:
    return t if s is None else t * s


def _mT(t: Tensor) -> Tensor:
    return t.transpose(-1, -2)


def _mm(a: Tensor, b: Tensor, alpha: float = 1.0) -> Tensor:
    """alpha a @ b as one GEMM."""
    if alpha == 1.0:
        return a @ b
    z = a.new_empty(())
    if a.dim() == 2:
        return torch.addmm(z, a, b, beta=0, alpha=alpha)
    return torch.baddbmm(z, a, b, beta=0, alpha=alpha)


def _acc(W: Tensor | None, a: Tensor, b: Tensor, alpha: float = 1.0) -> Tensor:
    """W + alpha a bᵀ in place (a new tensor when W is None)."""
    if W is None:
        return _mm(a, _mT(b), alpha)
    return _addmm(W, a, _mT(b), alpha, True)


def use_gram(n: int, m: int, c: int, backward: bool) -> bool:
    """Whether ρŶ is cheaper with Ŷ = ŷŷᵀ (M x M) formed than as (ρŷ)ŷᵀ: multiply-adds per
    step, forward M²c + NM² vs 2NMc, forward + backward 2M²c + 3NM² vs 6NMc (small M, large c;
    X̂ρ always goes low-rank: the sizes here have N >= M)."""
    if backward:
        return 2 * m * c + 3 * n * m < 6 * n * c
    return m * c + n * m < 2 * n * c


def _fast_forward(
    x: Tensor,
    y: Tensor,
    m: _Masks | None,
    s: _Settings,
    st: dict | None,
    want_attention: bool,
    trace: list | None,
):
    """The layer (module docstring). With ``st`` (a dict) it keeps what the backward needs;
    without, the N x M matrices are updated in place (A and one ρ buffer, unless ρ(A[0]) is
    returned) and ρ(Aᵀ) x is chunked (``COLUMN_CHUNK``) where the shared exponential cannot
    serve and N·M >= ``BIG_ATTENTION``. Returns (x_out, y_out, ρ(A[0]), ρ(A[T]))."""
    T, tau, g, omega, paper = s
    keep = st is not None
    xm, ym = (None, None) if m is None else (m.x_mask, m.y_mask)
    fx, fy = (None, None) if m is None else (m.fx, m.fy)
    n, mm, c = x.shape[-2], y.shape[-2], x.shape[-1]
    big = not keep and n * mm >= BIG_ATTENTION
    gram = use_gram(n, mm, c, keep)
    xh, nx = _normalize(x)
    yh, ny = _normalize(y)
    A = xh @ _mT(yh)
    R, r, rs = _row_softmax(A, g, m)
    rho0 = R
    if trace is not None:
        trace.append(attention_stats(R, yh, xm, ym))
    if keep:
        st["gram"] = gram
        for key in ("x", "y", "xh", "yh", "nx", "ny", "xv", "yv", "P", "Qt"):
            st[key] = []
        for key in ("R", "K", "w", "dinv", "A"):
            st[key] = [None] * (T + 1)
        st["R"][0] = R
    xk, yk = x, y
    for k in range(T):
        xv, yv = _scale(xh, fx), _scale(yh, fy)
        # A += τ (ρŶ + X̂ρ); X̂ρ = x̂(ρᵀx̂)ᵀ, ρŶ = (ρŷ)ŷᵀ or ρ(ŷŷᵀ) (``use_gram``); no N x N matrix
        Qt = _mT(R) @ xv
        inplace = not (keep and not paper)  # the reference form's backward keeps every A[k]
        if gram:
            P = yv @ _mT(yv)  # Ŷ (M x M)
            A = _addmm(A, R, P, tau, inplace)
        else:
            P = R @ yv
            A = _addmm(A, P, _mT(yv), tau, inplace)
        A = _addmm(A, xv, _mT(Qt), tau, True)
        if keep:
            for key, t in zip(("x", "y", "xh", "yh", "nx", "ny"), (xk, yk, xh, yh, nx, ny)):
                st[key].append(t)
            for key, t in zip(("xv", "yv", "P", "Qt"), (xv, yv, P, Qt)):
                st[key].append(t)
        if paper or k < T - 1 or want_attention or trace is not None:
            reuse = not keep and not (want_attention and k == 0)
            R, r, rs = _row_softmax(A, g, m, out=R if reuse else None)
            if keep:
                st["R"][k + 1] = R
        if paper:  # x + τ R y and y + τ ρ(Aᵀ) x, the adds fused into the GEMMs
            cf = _column_factors(R, r, rs, m)
            x_new = _addmm(xk, R, yk, tau, False)
            if cf is not None:
                K, (w, dinv) = R, cf
                y_new = torch.addcmul(yk, _mT(R) @ (xk * w), dinv, value=tau)
            elif keep:
                K, w, dinv = masked_softmax(g * A, xm, ym, dim=-2), None, None
                y_new = _addmm(yk, _mT(K), xk, tau, False)
            else:
                chunk = COLUMN_CHUNK if big else None
                y_new = torch.add(yk, column_attend(A, g, xk, xm, ym, chunk), alpha=tau)
            if keep:
                st["K"][k + 1], st["w"][k + 1], st["dinv"][k + 1] = K, w, dinv
        else:
            # raw A[k+1]; invalid partners are zeroed so they add nothing, invalid nodes kept
            yz, xz = _scale(yk, fy), _scale(xk, fx)
            if fx is None:
                x_new = _addmm(xk, A, yz, tau, False)
            else:
                x_new = torch.addcmul(xk, A @ yz, fx, value=tau)
            if fy is None:
                y_new = _addmm(yk, _mT(A), xz, tau, False)
            else:
                y_new = torch.addcmul(yk, _mT(A) @ xz, fy, value=tau)
            if keep:
                st["A"][k + 1] = A
        xk, yk = x_new, y_new
        xh, nx = _normalize(xk)
        yh, ny = _normalize(yk)
        if trace is not None:
            trace.append(attention_stats(R, yh, xm, ym))
    if paper:
        x_out, y_out = torch.lerp(x, xk, omega), torch.lerp(y, yk, omega)
    else:
        x_out, y_out = torch.add(x, xk, alpha=omega), torch.add(y, yk, alpha=omega)
    if xm is not None:
        x_out = torch.where(xm.unsqueeze(-1), x_out, x)
    if ym is not None:
        y_out = torch.where(ym.unsqueeze(-1), y_out, y)
    return x_out, y_out, rho0, R, st


def _softmax_rows_backward_(Abar: Tensor | None, R: Tensor, WR: Tensor, g: float) -> Tensor:
    """Abar + γ R ⊙ (WR - rowsum(R ⊙ WR)) (the row softmax's backward for ∂L/∂R = WR, the row
    sums taken from the same entries, as autograd does); WR is overwritten."""
    T_R = WR.mul_(R)
    T_R.addcmul_(R, T_R.sum(-1, keepdim=True), value=-1.0)
    return T_R.mul_(g) if Abar is None else Abar.add_(T_R, alpha=g)


def _fast_backward(st: dict, s: _Settings, m: _Masks | None, gx, gy, gr0, grT):
    """Gradients of (x_out, y_out, ρ(A[0]), ρ(A[T])) -> (x, y); module comment above.

    Notation: Ā = ∂L/∂A[l+1] at the top of iteration l (``Abar``), x̄ / ȳ = ∂L/∂x[l] / ∂L/∂y[l]
    (``xbar`` / ``ybar``, accumulated in place), WR = ∂L/∂R at level l (R = ρ(A[l])), WC the
    column softmax's gradient there (scaled by its factors when it shares R)."""
    T, tau, g, omega, paper = s
    gram = st["gram"]
    fx, fy = (None, None) if m is None else (m.fx, m.fy)
    x0, y0 = st["x"][0], st["y"][0]
    gx = torch.zeros_like(x0) if gx is None else gx
    gy = torch.zeros_like(y0) if gy is None else gy
    # the output: (1-ω) x[0] + ω x[T] (paper) or x[0] + ω x[T] (reference) on valid nodes
    xbar = gx * omega if fx is None else gx * (fx * omega)
    ybar = gy * omega if fy is None else gy * (fy * omega)
    Abar = None
    xvb0 = yvb0 = None
    for lev in range(T, -1, -1):
        R = st["R"][lev]
        WR = None
        if lev < T:  # A[l+1] = A[l] + τ (R Ŷ + X̂ R) with R = ρ(A[l])
            xv, yv, P, Qt = st["xv"][lev], st["yv"][lev], st["P"][lev], st["Qt"][lev]
            Ax = _mT(Abar) @ xv  # Āᵀ x̂
            xvbar = _addmm(R @ Ax, Abar, Qt, 1.0, True)  # ∂L/∂x̂ / τ = Ā Rᵀx̂ + R Āᵀx̂
            if gram:  # P = Ŷ
                WR = _mm(Abar, P, tau)  # τ Ā Ŷ
                S = _mT(R) @ Abar  # ∂L/∂Ŷ / τ (M x M)
                yvbar = (S + _mT(S)) @ yv
            else:  # P = R ŷ
                Ay = Abar @ yv
                WR = _mm(Ay, _mT(yv), tau)  # τ (Ā ŷ) ŷᵀ = τ Ā Ŷ
                yvbar = _addmm(_mT(R) @ Ay, _mT(Abar), P, 1.0, True)
            WR = _addmm(WR, xv, _mT(Ax), tau, True)  # + τ X̂ Ā
            if lev > 0:
                _normalize_backward_(xbar, xvbar, st["xh"][lev], st["nx"][lev], tau)
                _normalize_backward_(ybar, yvbar, st["yh"][lev], st["ny"][lev], tau)
            else:
                xvb0, yvb0 = xvbar, yvbar
        full = grT if lev == T else None
        if lev == 0 and gr0 is not None:
            full = gr0 if full is None else full + gr0
        if full is not None:
            WR = full.clone() if WR is None else WR.add_(full)
        if lev >= 1:  # the feature update of level l (step l-1); ū = τ x̄, v̄ = τ ȳ
            xp, yp = st["x"][lev - 1], st["y"][lev - 1]
            if paper:  # x[l] = x[l-1] + τ R y[l-1],  y[l] = y[l-1] + τ ρ(Aᵀ) x[l-1]
                K, w, dinv = st["K"][lev], st["w"][lev], st["dinv"][lev]
                WR = _acc(WR, xbar, yp, tau)  # ū y[l-1]ᵀ
                if K is R:  # ρ(Aᵀ)ᵀ = diag(w) R diag(1/D)
                    vd = ybar * (dinv * tau)  # v̄ / D
                    # ∂L/∂ρ(Aᵀ)ᵀ = x v̄ᵀ, scaled: WC = diag(w) x v̄ᵀ diag(1/D)
                    WC = (xp * w) @ _mT(vd)
                    T_C = WC.mul_(R)  # = ρ(Aᵀ)ᵀ ⊙ ∂L/∂ρ(Aᵀ)ᵀ
                    bd = T_C.sum(-2, keepdim=True).mul_(_mT(dinv))  # its column sums / D
                    T_C.addcmul_(R * w, bd, value=-1.0)
                    Kv = R @ vd
                else:  # explicit column softmax K
                    WC = _mm(xp, _mT(ybar), tau)
                    T_C = WC.mul_(K)
                    T_C.addcmul_(K, T_C.sum(-2, keepdim=True), value=-1.0)
                    Kv = _mm(K, ybar, tau)
                ybar = _addmm(ybar, _mT(R), xbar, tau, True)  # ȳ + Rᵀ ū
                xbar = xbar.add_(Kv) if w is None else xbar.addcmul_(Kv, w)  # x̄ + ρ(Aᵀ)ᵀ v̄
                Abar = _softmax_rows_backward_(Abar, R, WR, g)
                Abar.add_(T_C, alpha=g)
                continue
            # reference: x[l] = x[l-1] + τ A[l] y[l-1],  y[l] = y[l-1] + τ A[l]ᵀ x[l-1] (valid)
            if WR is not None:
                Abar = _softmax_rows_backward_(Abar, R, WR, g)
            Al = st["A"][lev]
            xs, ys = _scale(xbar, fx), _scale(ybar, fy)  # ū / τ, v̄ / τ
            Abar = _acc(Abar, xs, _scale(yp, fy), tau)
            Abar = _acc(Abar, _scale(xp, fx), ys, tau)
            dy = _mT(Al) @ xs
            dx = Al @ ys
            xbar = xbar.add_(dx, alpha=tau) if fx is None else xbar.addcmul_(dx, fx, value=tau)
            ybar = ybar.add_(dy, alpha=tau) if fy is None else ybar.addcmul_(dy, fy, value=tau)
        elif WR is not None:
            Abar = _softmax_rows_backward_(Abar, R, WR, g)
    # A[0] = x̂[0] ŷ[0]ᵀ
    xh0, yh0 = st["xh"][0], st["yh"][0]
    xh0bar = _addmm(xvb0.mul_(tau), Abar, yh0, 1.0, True)
    yh0bar = _addmm(yvb0.mul_(tau), _mT(Abar), xh0, 1.0, True)
    _normalize_backward_(xbar, xh0bar, xh0, st["nx"][0], 1.0)
    _normalize_backward_(ybar, yh0bar, yh0, st["ny"][0], 1.0)
    if not paper:  # x[0] + ω x[T]
        return xbar.add_(gx), ybar.add_(gy)
    if fx is None:
        xbar.add_(gx, alpha=1.0 - omega)
    else:
        xbar.addcmul_(gx, 1.0 - omega * fx)
    if fy is None:
        ybar.add_(gy, alpha=1.0 - omega)
    else:
        ybar.addcmul_(gy, 1.0 - omega * fy)
    return xbar, ybar


class _FastOCA(torch.autograd.Function):
    """The fast path with its explicit backward (``_fast_forward`` / ``_fast_backward``)."""

    @staticmethod
    def forward(ctx, x, y, x_mask, y_mask, s, want_attention, trace):
        m = _masks(x, y, x_mask, y_mask)
        st: dict = {}
        x_out, y_out, rho0, rhoT, st = _fast_forward(x, y, m, s, st, want_attention, trace)
        shared = [K is not None and K is R for K, R in zip(st["K"], st["R"])]
        st["K"] = [None if sh else K for K, sh in zip(st["K"], shared)]  # saved once, as R
        ctx.gram = st.pop("gram")
        keys, flat = [], []
        for key, seq in st.items():
            keys.append((key, len(seq)))
            flat.extend(seq)
        ctx.save_for_backward(*flat, x_mask, y_mask)
        ctx.layout, ctx.shared, ctx.s = keys, shared, s
        ctx.set_materialize_grads(False)
        if want_attention:
            return x_out, y_out, rho0, rhoT
        return x_out, y_out

    @staticmethod
    @once_differentiable
    def backward(ctx, gx, gy, gr0=None, grT=None):
        saved = ctx.saved_tensors
        st, i = {}, 0
        for key, n in ctx.layout:
            st[key] = list(saved[i : i + n])
            i += n
        st["K"] = [R if sh else K for K, R, sh in zip(st["K"], st["R"], ctx.shared)]
        st["gram"] = ctx.gram
        x_mask, y_mask = saved[i], saved[i + 1]
        m = _masks(st["x"][0], st["y"][0], x_mask, y_mask)
        gxi, gyi = _fast_backward(st, ctx.s, m, gx, gy, gr0, grT)
        return gxi, gyi, None, None, None, None, None


class OCA(nn.Module):
    """ODE-driven cross-attention; no learnable parameters.

    Args:
        T: number of Euler steps.
        tau: step size (0 = identity).
        gamma: softmax sharpness, ρ(A) = softmax(γA) (the released code's temperature 0.5 = γ 2).
        omega: output weight of the propagated features.
        form: "paper" (the equations), "reference" (the authors' released layer),
            "simple_ddpm" or "simple_fm" (Table 6's propagations of A, ``forms``).
        trace: record per-step attention statistics (``attention_stats``, k = 0..T); ``refine``
            returns them as "trace" (``forward`` drops them, the skeleton puts them in its
            output dict as "oca_trace").
        prune: "softmax" (ρ(A) = softmax(γA), the paper's) or "topk" (its ``k`` largest
            entries per row, renormalised: strategy S1's naive pruning).
        k: K of ``prune="topk"`` (>= 1; unused with softmax).
        normalise: A from row-normalised features (True, the paper's, strategy S2) or from
            the raw ones (False).
    """

    def __init__(
        self,
        T: int = 3,
        tau: float = 0.1,
        gamma: float = 2.0,
        omega: float = 0.1,
        form: str = "paper",
        trace: bool = False,
        prune: str = "softmax",
        k: int = 8,
        normalise: bool = True,
    ):
        super().__init__()
        if form not in FORMS:
            raise ValueError(f"OCA form must be one of {FORMS}, got {form!r}")
        if int(T) < 0 or tau < 0:
            raise ValueError(f"OCA needs T >= 0 and tau >= 0, got T={T}, tau={tau}")
        if prune not in PRUNES:
            raise ValueError(f"OCA prune must be one of {PRUNES}, got {prune!r}")
        if isinstance(k, bool) or int(k) != k or k < 1:
            raise ValueError(f"OCA needs an integer k >= 1, got k={k!r}")
        if not isinstance(normalise, bool):
            raise ValueError(f"OCA normalise must be true or false, got {normalise!r}")
        self.T, self.tau, self.gamma, self.omega = int(T), float(tau), float(gamma), float(omega)
        self.form, self.trace = form, bool(trace)
        self.prune, self.k, self.normalise = prune, int(k), normalise

    def extra_repr(self) -> str:
        return (
            f"T={self.T}, tau={self.tau}, gamma={self.gamma}, omega={self.omega}, form={self.form}"
            + (f", prune=topk, k={self.k}" if self.prune == "topk" else "")
            + ("" if self.normalise else ", normalise=False")
        )

    @property
    def fast(self) -> bool:
        """Whether this module's fast path runs the layer (else ``forms.propagate``)."""
        return self.form in FAST_FORMS and self.prune == "softmax" and self.normalise

    @property
    def is_identity(self) -> bool:
        return self.tau == 0.0 or self.T == 0

    def forward(
        self, x: Tensor, y: Tensor, x_mask: Tensor | None = None, y_mask: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """x (N, c) or (B, N, c), y (M, c) or (B, M, c) -> refined (x_out, y_out), same shapes."""
        out = self.refine(x, y, x_mask, y_mask)
        return out["x"], out["y"]

    def refine(
        self, x: Tensor, y: Tensor, x_mask: Tensor | None = None, y_mask: Tensor | None = None
    ) -> dict:
        """``forward`` as a dict: "x" (N, c) / (B, N, c), "y" (M, c) / (B, M, c) (the refined
        features) and "trace" (list over k = 0..T of ``attention_stats`` dicts with the layer's
        ``trace`` on, else None)."""
        out = self.propagate(x, y, x_mask, y_mask)
        return {"x": out["x"], "y": out["y"], "trace": out.get("trace")}

    def propagate(
        self,
        x: Tensor,
        y: Tensor,
        x_mask: Tensor | None = None,
        y_mask: Tensor | None = None,
        return_attention: bool = False,
    ) -> dict:
        """The integration with its by-products.

        Returns a dict: "x", "y" (the outputs); with ``return_attention`` also "rho0" = ρ(A[0])
        and "rhoT" = ρ(A[T]) (N, M); "trace" (list over k = 0..T) when tracing.

        The fast path (``fast``) runs ``_fast_forward``; where autograd records (grad mode on
        and x or y requiring grad) it goes through ``_FastOCA``, whose explicit backward gives
        the gradients of all the outputs above (first order: no double backward).
        """
        if x.shape[-1] != y.shape[-1] or x.dim() != y.dim() or x.dim() not in (2, 3):
            raise ValueError(
                "OCA expects (N, c)/(M, c) or (B, N, c)/(B, M, c), "
                f"got {tuple(x.shape)}, {tuple(y.shape)}"
            )
        want_trace = self.trace
        if self.is_identity and not (return_attention or want_trace):
            return {"x": x, "y": y}
        if not self.fast:
            from oca_bench.oca import forms as oca_forms

            settings = {k: getattr(self, k) for k in SETTINGS_KEYS}
            return oca_forms.propagate(
                x, y, x_mask, y_mask, **settings, return_attention=return_attention
            )

        if self.is_identity:  # with the trace or the attention: ρ(A[0]), the inputs unchanged
            xh, yh = F.normalize(x, dim=-1), F.normalize(y, dim=-1)
            rho = masked_softmax(self.gamma * (xh @ yh.transpose(-1, -2)), x_mask, y_mask)
            out = {"x": x, "y": y}
            if return_attention:
                out.update(rho0=rho, rhoT=rho)
            if want_trace:
                out["trace"] = [attention_stats(rho, yh, x_mask, y_mask)]
            return out
        s = _Settings(self.T, self.tau, self.gamma, self.omega, self.form == "paper")
        trace = [] if want_trace else None
        if torch.is_grad_enabled() and (x.requires_grad or y.requires_grad):
            res = _FastOCA.apply(x, y, x_mask, y_mask, s, return_attention, trace)
        else:
            m = _masks(x, y, x_mask, y_mask)
            res = _fast_forward(x, y, m, s, None, return_attention, trace)[:4]
        out = {"x": res[0], "y": res[1]}
        if return_attention:
            out.update(rho0=res[2], rhoT=res[3])
        if trace is not None:
            out["trace"] = trace
        return out


def build_oca(settings: Mapping | None) -> OCA | None:
    """OCA settings (conf/oca: "T", "tau", "gamma", "omega", "form", optional "trace", "prune",
    "k", "normalise" and "enabled") -> the layer, or None for no OCA (None, empty, or
    ``enabled`` false). An unknown key is an error that names it; missing keys take ``OCA``'s
    defaults."""
    if not settings or not settings.get("enabled", True):
        return None
    unknown = set(settings) - set(SETTINGS_KEYS) - {"enabled"}
    if unknown:
        raise ValueError(
            f"OCA settings: unknown keys {sorted(unknown)} (allowed {SETTINGS_KEYS} + enabled)"
        )
    return OCA(**{k: settings[k] for k in SETTINGS_KEYS if k in settings})
