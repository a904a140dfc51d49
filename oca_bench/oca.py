"""ODE-driven cross-attention (OCA): a non-parametric refinement of coarse I2P features.

Paper form (``form="paper"``; OCA paper Eqs. 6-9, DESIGN.md):

    x̂, ŷ = row-normalised x, y
    A[0] = x̂[0] ŷ[0]ᵀ                                   (N, M)
    ρ(A) = row softmax of γ·A                            ρ(Aᵀ) = row softmax of γ·Aᵀ
    for k = 0 .. T-1:
        A[k+1] = A[k] + τ (ρ(A[k]) Ŷ[k] + X̂[k] ρ(A[k]))     X̂[k] = x̂[k]x̂[k]ᵀ, Ŷ[k] = ŷ[k]ŷ[k]ᵀ
        x[k+1] = x[k] + τ ρ(A[k+1]) y[k]
        y[k+1] = y[k] + τ ρ(A[k+1]ᵀ) x[k]
    out = (1-ω) x[0] + ω x[T],  (1-ω) y[0] + ω y[T]

X̂ and Ŷ are never formed: ``ρ Ŷ = (ρ ŷ) ŷᵀ`` and ``X̂ ρ = x̂ (x̂ᵀ ρ)`` cost O(NMc) instead of
O(N²M + NM²), and ρ(A[k+1]) is computed once and reused as the next step's ρ(A[k]).

Reference form (``form="reference"``; the authors' released layer, reference/matr.md §6.3-6.4):
the feature updates aggregate with the raw A[k+1] (not its softmax), the x update of y uses the
raw A[k+1]ᵀ, and the output is ``x[0] + ω x[T]``. Both forms recompute X̂, Ŷ from the updated,
row-normalised features at every step.

Masks: ``x_mask`` (N,) / ``y_mask`` (M,) bool; invalid nodes are excluded from both softmaxes
and from every aggregation, and their features are returned unchanged. ``tau = 0`` (or ``T = 0``)
returns the inputs themselves (the identity), which is how stage 1 of the two-stage recipe trains.

Shapes: (N, c) and (M, c), or batched (B, N, c) and (B, M, c) with masks (B, N) / (B, M).

Other forms and design switches (``oca_bench.oca_forms``, a plain loop; this module's fast path
runs only the two forms above with the paper's design): ``form="simple_ddpm" | "simple_fm"``,
our reconstructions of the paper's Table 6 "simple" DDPM and flow-matching propagations of A;
``prune="topk"`` with ``k`` (S1: ρ_sparse = the K largest of each row of ρ(A), renormalised;
default ``"softmax"``, the paper's choice) and ``normalise=False`` (S2: A from the raw features;
default True, the paper's row-normalised x̂, ŷ). The exact updates are in ``oca_forms``.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

FORMS = ("paper", "reference", "simple_ddpm", "simple_fm")
FAST_FORMS = ("paper", "reference")  # the forms this module's fast path runs
PRUNES = ("softmax", "topk")  # ρ(A): softmax(γA) (the paper's) or its top-K, renormalised
TRACE_BLOCK = 16  # side of the Ŷ[k] / ρ(A[k]) blocks the trace records (Fig. 7)


def masked_softmax(
    logits: Tensor,
    row_mask: Tensor | None,
    col_mask: Tensor | None,
    dim: int = -1,
    inplace: bool = False,
) -> Tensor:
    """Softmax of (..., R, C) logits along ``dim`` (-1: over the columns of each row, -2: over
    the rows of each column) restricted to valid entries; invalid entries come out zero.
    ``inplace`` overwrites ``logits`` (a scratch buffer, no autograd) instead of allocating."""
    other = -2 if dim == -1 else -1
    over = col_mask if dim == -1 else row_mask  # the masked axis being normalised
    keep = row_mask if dim == -1 else col_mask  # the axis whose invalid slices are zeroed
    if over is not None:
        over = over.unsqueeze(other)
    if inplace:
        if over is not None:
            logits.masked_fill_(~over, torch.finfo(logits.dtype).min)
        logits.sub_(logits.amax(dim, keepdim=True)).exp_()
        prob = logits.div_(logits.sum(dim, keepdim=True))
        if over is not None:
            prob.mul_(over)
        if keep is not None:
            prob.mul_(keep.unsqueeze(dim))
        return prob
    if over is not None:
        logits = logits.masked_fill(~over, torch.finfo(logits.dtype).min)
    prob = torch.softmax(logits, dim=dim)
    if over is not None:
        prob = prob * over  # slices with no valid entry become zero
    if keep is not None:
        prob = prob * keep.unsqueeze(dim)
    return prob


COLUMN_CHUNK = 512  # columns of A per block for ρ(Aᵀ) x without autograd
BIG_ATTENTION = 1 << 20  # N * M from which buffers are reused in place (no autograd)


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


def _zero_invalid(t: Tensor, mask: Tensor | None) -> Tensor:
    return t if mask is None else t * mask.unsqueeze(-1)


@torch.no_grad()
def attention_stats(
    rho: Tensor,
    y_hat: Tensor,
    x_mask: Tensor | None = None,
    y_mask: Tensor | None = None,
    sample_rows: int = 64,
    sparsity_eps: float = 0.1,
    block: int = TRACE_BLOCK,
) -> dict:
    """Per-step trace numbers (the paper's Fig. 7 kind of plot).

    Returns:
        entropy: mean row entropy of ρ(A[k]) over valid rows (nats);
        top1: mean top-1 mass of those rows;
        y_sparsity: fraction of entries of Ŷ[k] = ŷŷᵀ with |value| < sparsity_eps, estimated on
            up to ``sample_rows`` evenly spaced valid rows (Ŷ is never materialised);
        y_block: Ŷ[k] on the first ``block`` valid point nodes (rows and columns), a list of
            lists (at most block x block; batched input: its first element);
        rho_block: ρ(A[k]) on the first ``block`` valid image nodes (rows) and the same point
            nodes as ``y_block`` (columns), a list of lists.
    The blocks' nodes depend on the masks only, so they are the same at every step k.
    """
    rho2 = rho.reshape(-1, rho.shape[-1])
    valid = (rho2.sum(-1) > 0) if x_mask is None else x_mask.reshape(-1)
    p = rho2[valid]
    ent = -(p * torch.log(p.clamp_min(1e-30))).sum(-1)
    y2 = y_hat.reshape(-1, y_hat.shape[-2], y_hat.shape[-1])[0]
    ym = None if y_mask is None else y_mask.reshape(-1, y_hat.shape[-2])[0]
    rows = y2 if ym is None else y2[ym]
    cols = rows
    if len(rows) > sample_rows:
        idx = torch.linspace(0, len(rows) - 1, sample_rows, device=rows.device).long()
        rows = rows[idx]
    sampled = rows @ cols.T  # (s, M) rows of Ŷ
    first = cols[:block]
    rho0 = rho.reshape(-1, rho.shape[-2], rho.shape[-1])[0]
    xm = None if x_mask is None else x_mask.reshape(-1, rho.shape[-2])[0]
    x_idx = torch.nonzero(rho0.sum(-1) > 0 if xm is None else xm).flatten()[:block]
    y_idx = torch.arange(y2.shape[0], device=y2.device) if ym is None else torch.nonzero(ym)
    rho_blk = rho0[x_idx][:, y_idx.flatten()[:block]]
    return {
        "entropy": float(ent.mean()) if len(p) else float("nan"),
        "top1": float(p.max(-1).values.mean()) if len(p) else float("nan"),
        "y_sparsity": float((sampled.abs() < sparsity_eps).double().mean())
        if len(cols)
        else float("nan"),
        "y_block": (first @ first.T).double().cpu().tolist(),
        "rho_block": rho_blk.double().cpu().tolist(),
    }


class OCA(nn.Module):
    """ODE-driven cross-attention; no learnable parameters.

    Args:
        T: number of Euler steps.
        tau: step size (0 = identity).
        gamma: softmax sharpness, ρ(A) = softmax(γA) (the released code's temperature 0.5 = γ 2).
        omega: output weight of the propagated features.
        form: "paper" (the equations), "reference" (the authors' released layer),
            "simple_ddpm" or "simple_fm" (Table 6's propagations of A, ``oca_forms``).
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
        """Whether this module's fast path runs the layer (else ``oca_forms.propagate``)."""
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
            from oca_bench import oca_forms

            settings = {k: getattr(self, k) for k in SETTINGS_KEYS}
            return oca_forms.propagate(
                x, y, x_mask, y_mask, **settings, return_attention=return_attention
            )

        g, tau = self.gamma, self.tau
        # Without autograd the N x M matrices are updated in place (a few buffers in all).
        inplace = not (torch.is_grad_enabled() and (x.requires_grad or y.requires_grad))
        # Small matrices: fused softmax kernels beat buffer reuse (which only saves memory).
        big = inplace and x.shape[-2] * y.shape[-2] >= BIG_ATTENTION
        xk, yk = x, y
        xh, yh = F.normalize(xk, dim=-1), F.normalize(yk, dim=-1)
        A = xh @ yh.transpose(-1, -2)  # (N, M)
        rho = masked_softmax(g * A, x_mask, y_mask, inplace=big)
        trace = [attention_stats(rho, yh, x_mask, y_mask)] if want_trace else None
        out = {"rho0": rho} if return_attention else {}

        for k in range(self.T if not self.is_identity else 0):
            xh_v, yh_v = _zero_invalid(xh, x_mask), _zero_invalid(yh, y_mask)
            # A += τ (ρŶ + X̂ρ) with ρŶ = (ρŷ)ŷᵀ and X̂ρ = x̂(x̂ᵀρ): two GEMMs into A, no N x N,
            # M x M or extra N x M temporaries.
            A = _addmm(A, rho @ yh_v, yh_v.transpose(-1, -2), tau, inplace)
            A = _addmm(A, xh_v, xh_v.transpose(-1, -2) @ rho, tau, True)
            # ρ(A[k+1]), reused as the next step's ρ(A[k]); its buffer is recycled without autograd
            reuse = big and not (return_attention and k == 0)
            buf = torch.mul(A, g, out=rho) if reuse else g * A
            rho = masked_softmax(buf, x_mask, y_mask, inplace=big)
            if self.form == "paper":
                x_new = xk + tau * (rho @ yk)
                y_new = yk + tau * column_attend(
                    A, g, xk, x_mask, y_mask, chunk=COLUMN_CHUNK if big else None
                )
            else:
                # raw A[k+1]; invalid partners are zeroed so they add nothing
                x_new = xk + tau * (A @ _zero_invalid(yk, y_mask))
                y_new = yk + tau * (A.transpose(-1, -2) @ _zero_invalid(xk, x_mask))
            if x_mask is not None:
                x_new = torch.where(x_mask.unsqueeze(-1), x_new, xk)
            if y_mask is not None:
                y_new = torch.where(y_mask.unsqueeze(-1), y_new, yk)
            xk, yk = x_new, y_new
            xh, yh = F.normalize(xk, dim=-1), F.normalize(yk, dim=-1)
            if want_trace:
                trace.append(attention_stats(rho, yh, x_mask, y_mask))

        if self.is_identity:
            x_out, y_out = x, y
        elif self.form == "paper":
            w = self.omega
            x_out, y_out = (1 - w) * x + w * xk, (1 - w) * y + w * yk
        else:
            x_out, y_out = x + self.omega * xk, y + self.omega * yk
        if x_mask is not None:
            x_out = torch.where(x_mask.unsqueeze(-1), x_out, x)
        if y_mask is not None:
            y_out = torch.where(y_mask.unsqueeze(-1), y_out, y)
        out.update({"x": x_out, "y": y_out})
        if return_attention:
            out["rhoT"] = rho
        if trace is not None:
            out["trace"] = trace
        return out


SETTINGS_KEYS = ("T", "tau", "gamma", "omega", "form", "trace", "prune", "k", "normalise")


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


def oca_literal(x, y, T=3, tau=0.1, gamma=2.0, omega=0.1):
    """The paper's equations transcribed literally, materialising X̂ and Ŷ (benchmarks only).

    Unbatched, no masks. The tests carry their own independent transcription.
    """
    x0, y0 = x, y
    A = F.normalize(x, dim=-1) @ F.normalize(y, dim=-1).T
    for _ in range(T):
        xh, yh = F.normalize(x, dim=-1), F.normalize(y, dim=-1)
        X_hat, Y_hat = xh @ xh.T, yh @ yh.T
        rho = torch.softmax(gamma * A, dim=1)
        A = A + tau * (rho @ Y_hat + X_hat @ rho)
        x, y = (
            x + tau * torch.softmax(gamma * A, dim=1) @ y,
            y + tau * torch.softmax(gamma * A.T, dim=1) @ x,
        )
    return (1 - omega) * x0 + omega * x, (1 - omega) * y0 + omega * y
