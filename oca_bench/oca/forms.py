"""The OCA slot's other forms and design switches: a plain, readable propagation loop.

:class:`oca_bench.oca.layer.OCA` runs its fast path (``oca.py``) for ``form = paper | reference``
with the paper's design (``prune = softmax``, ``normalise = true``); every other setting runs
:func:`propagate` below: the paper's Table 6 "simple" DDPM and flow-matching forms, and the
design switches of Sec. 4.2 (S1: top-K pruning; S2: A from raw features). All take the same
inputs and return the same outputs as the paper form (features (N, c) / (M, c) or batched, node
masks, T steps, τ, γ, ω), and all are non-parametric.

Notation (k = 0 .. T-1; ``valid`` = the nodes the masks keep):

    x̂, ŷ = row-normalised x, y      (normalise = true, the paper's Eq. 8, strategy S2)
    x̂, ŷ = x, y                     (normalise = false: the raw features of Eq. 4)
    E[k] = x̂[k] ŷ[k]ᵀ                (N, M): the data-driven estimate of the attention
    ρ(A)  = row softmax of γA over the valid columns (invalid entries 0)
            prune = topk: ρ_sparse(A) = norm_row(prune(ρ(A), K)): the K largest entries of each
            row of ρ(A) are kept (ties at the K-th value too), the others set to 0, and each row
            divided by its sum (the paper's Eq. 7, left side, with the layer's γ; γ = 1 is the
            literal equation); K >= M keeps everything
    ρ(Aᵀ) = the same over the valid rows of each column (its transpose is what multiplies x)

Feature updates and output, every form but ``reference`` (the paper's Eqs. 9 and 10):

    x[k+1] = x[k] + τ ρ(A[k+1]) y[k]        y[k+1] = y[k] + τ ρ(A[k+1]ᵀ) x[k]
    out    = (1-ω) x[0] + ω x[T],  (1-ω) y[0] + ω y[T]

(``reference``: the authors' released layer, see ``oca.py``: raw A[k+1] in the feature updates,
out = x[0] + ω x[T].) Invalid nodes add nothing to any aggregation and are returned unchanged.
τ = 0 or T = 0 returns the inputs themselves. Only the propagation of A differs:

``paper`` / ``reference`` (the equations of ``oca.py``; here with the switches):
    A[0] = E[0];   A[k+1] = A[k] + τ (ρ(A[k]) Ŷ[k] + X̂[k] ρ(A[k])),  X̂ = x̂x̂ᵀ, Ŷ = ŷŷᵀ (valid)

``simple_ddpm``: OUR RECONSTRUCTION of the paper's "simple DDPM" (the paper gives no equations:
"as OCA is non-parametric we implemented simple versions"). A deterministic DDIM (η = 0)
reverse process on A over T steps, whose denoiser's x0-prediction is the estimate E[k]:

    β_i = linspace(1e-4, 0.02, L = 1000)[i],  ᾱ_i = ∏_{j<=i} (1 - β_j)   (Ho et al. 2020)
    a_k = ᾱ_{⌊(T-k) L / T⌋ - 1} for k < T (T uniformly spaced DDIM steps), a_T = 1 (clean)
    ε   ~ N(0, 1)^{N x M}: a fixed draw (torch.Generator seeded with NOISE_SEED on the CPU in
          float64, then cast), the same for every call and every batch element
    A[0]   = √a_0 E[0] + √(1 - a_0) ε            (the estimate diffused to the first level)
    ε̂[k]   = (A[k] - √a_k E[k]) / √(1 - a_k)
    A[k+1] = √a_{k+1} E[k] + √(1 - a_{k+1}) ε̂[k]

  e.g. T = 3: a = (4.0e-5, 0.0111, 0.321, 1). Needs T <= L. A[T] = E[T-1].

``simple_fm``: OUR RECONSTRUCTION of the paper's "simple FM". Flow matching / rectified flow
with the straight (optimal-transport, σ_min = 0) path from noise to the estimate, integrated by
T Euler steps of size 1/T over s in [0, 1], the velocity of the straight line from the current
A to the current estimate standing in for the learned velocity field:

    A[0]   = ε                                    (the same fixed draw as simple_ddpm)
    s_k    = k / T,   v[k] = (E[k] - A[k]) / (1 - s_k)
    A[k+1] = A[k] + (1/T) v[k] = A[k] + (E[k] - A[k]) / (T - k)

  A[T] = E[T-1]. Neither simple form has a mechanism that keeps A sparse or close to the
  data (the paper's Appendix E): the noise ε enters every ρ(A[k+1]) but the last.

Trace (``trace`` on): ``oca.attention_stats`` of ρ(A[k]) for k = 0..T (k = 0: ρ of the start
A[0]), with Ŷ always from the row-normalised features (the paper's Fig. 7 shows Ŷ_norm).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from oca_bench.oca.attention import attention_stats, masked_softmax

DDPM_STEPS = 1000  # L: the length of the fixed linear β schedule
DDPM_BETAS = (1e-4, 0.02)  # β_1, β_L (Ho et al. 2020)
NOISE_SEED = 0  # the seed of the simple forms' fixed noise draw ε


def ddpm_levels(T: int) -> list[float]:
    """a_0 .. a_T of the simple DDPM (ᾱ at T uniformly spaced steps, a_T = 1), in float64."""
    if not 1 <= T <= DDPM_STEPS:
        raise ValueError(f"simple_ddpm needs 1 <= T <= {DDPM_STEPS}, got T={T}")
    betas = torch.linspace(*DDPM_BETAS, DDPM_STEPS, dtype=torch.float64)
    alpha_bar = torch.cumprod(1.0 - betas, 0)
    return [float(alpha_bar[(T - k) * DDPM_STEPS // T - 1]) for k in range(T)] + [1.0]


def start_noise(n: int, m: int, like: Tensor) -> Tensor:
    """The fixed draw ε (n, m) ~ N(0, 1): CPU float64 generator seeded with NOISE_SEED, cast to
    ``like``'s dtype and device (the same numbers on every device)."""
    g = torch.Generator(device="cpu").manual_seed(NOISE_SEED)
    eps = torch.randn(n, m, generator=g, dtype=torch.float64)
    return eps.to(device=like.device, dtype=like.dtype)


def prune_topk(prob: Tensor, k: int, dim: int = -1) -> Tensor:
    """norm_row(prune(prob, K)) along ``dim``: keep the ``k`` largest entries of each slice (and
    ties at the k-th value), zero the others, divide by the kept sum (an all-zero slice stays
    zero)."""
    if k >= prob.shape[dim]:
        return prob
    kth = prob.topk(k, dim=dim).values.narrow(dim, k - 1, 1)
    kept = prob * (prob >= kth)
    return kept / kept.sum(dim, keepdim=True).clamp_min(torch.finfo(prob.dtype).tiny)


def attention(
    A: Tensor,
    gamma: float,
    x_mask: Tensor | None,
    y_mask: Tensor | None,
    prune: str,
    k: int,
    dim: int = -1,
) -> Tensor:
    """ρ(A) (``dim=-1``, rows) or the column-normalised ρ(Aᵀ)ᵀ (``dim=-2``), (..., N, M)."""
    prob = masked_softmax(gamma * A, x_mask, y_mask, dim=dim)
    return prune_topk(prob, k, dim) if prune == "topk" else prob


def _valid(t: Tensor, mask: Tensor | None) -> Tensor:
    return t if mask is None else t * mask.unsqueeze(-1)


def propagate(
    x: Tensor,
    y: Tensor,
    x_mask: Tensor | None = None,
    y_mask: Tensor | None = None,
    *,
    T: int,
    tau: float,
    gamma: float,
    omega: float,
    form: str,
    prune: str = "softmax",
    k: int = 8,
    normalise: bool = True,
    trace: bool = False,
    return_attention: bool = False,
) -> dict:
    """The propagation of the module docstring; returns what ``OCA.propagate`` returns: "x",
    "y"; with ``return_attention`` "rho0" = ρ(A[0]) and "rhoT" = ρ(A[T]); "trace" when
    tracing."""
    identity = tau == 0.0 or T == 0
    steps = 0 if identity else int(T)
    levels = ddpm_levels(steps) if form == "simple_ddpm" and steps else None

    def feats(t: Tensor) -> Tensor:
        return F.normalize(t, dim=-1) if normalise else t

    def rho_of(A: Tensor, dim: int = -1) -> Tensor:
        return attention(A, gamma, x_mask, y_mask, prune, k, dim)

    xk, yk = x, y
    xh, yh = feats(xk), feats(yk)
    A = xh @ yh.transpose(-1, -2)  # E[0]
    if form in ("simple_ddpm", "simple_fm"):
        eps = start_noise(A.shape[-2], A.shape[-1], A)
        if form == "simple_fm":
            A = eps
        else:  # a_0 = ᾱ_{L-1} whatever T
            a0 = levels[0] if levels else ddpm_levels(1)[0]
            A = math.sqrt(a0) * A + math.sqrt(1.0 - a0) * eps
    elif form not in ("paper", "reference"):
        raise ValueError(f"unknown OCA form {form!r}")
    rho = rho_of(A)
    out: dict = {"rho0": rho} if return_attention else {}
    stats = [attention_stats(rho, F.normalize(yk, dim=-1), x_mask, y_mask)] if trace else None

    for step in range(steps):
        if form in ("paper", "reference"):
            xv, yv = _valid(xh, x_mask), _valid(yh, y_mask)
            A = A + tau * ((rho @ yv) @ yv.transpose(-1, -2) + xv @ (xv.transpose(-1, -2) @ rho))
        elif form == "simple_ddpm":
            E = xh @ yh.transpose(-1, -2)
            a, a_next = levels[step], levels[step + 1]
            eps_hat = (A - math.sqrt(a) * E) / math.sqrt(1.0 - a)
            A = math.sqrt(a_next) * E + math.sqrt(1.0 - a_next) * eps_hat
        else:  # simple_fm
            E = xh @ yh.transpose(-1, -2)
            A = A + (E - A) / (steps - step)
        rho = rho_of(A)
        if form == "reference":
            x_new = xk + tau * (A @ _valid(yk, y_mask))
            y_new = yk + tau * (A.transpose(-1, -2) @ _valid(xk, x_mask))
        else:
            x_new = xk + tau * (rho @ yk)
            y_new = yk + tau * (rho_of(A, dim=-2).transpose(-1, -2) @ xk)
        if x_mask is not None:
            x_new = torch.where(x_mask.unsqueeze(-1), x_new, xk)
        if y_mask is not None:
            y_new = torch.where(y_mask.unsqueeze(-1), y_new, yk)
        xk, yk = x_new, y_new
        xh, yh = feats(xk), feats(yk)
        if trace:
            stats.append(attention_stats(rho, F.normalize(yk, dim=-1), x_mask, y_mask))

    if identity:
        x_out, y_out = x, y
    elif form == "reference":
        x_out, y_out = x + omega * xk, y + omega * yk
    else:
        x_out, y_out = (1 - omega) * x + omega * xk, (1 - omega) * y + omega * yk
    if x_mask is not None:
        x_out = torch.where(x_mask.unsqueeze(-1), x_out, x)
    if y_mask is not None:
        y_out = torch.where(y_mask.unsqueeze(-1), y_out, y)
    out.update({"x": x_out, "y": y_out})
    if return_attention:
        out["rhoT"] = rho
    if stats is not None:
        out["trace"] = stats
    return out


__all__ = [
    "DDPM_BETAS",
    "DDPM_STEPS",
    "NOISE_SEED",
    "attention",
    "ddpm_levels",
    "propagate",
    "prune_topk",
    "start_noise",
]
