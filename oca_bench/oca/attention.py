"""What the OCA layer and its other forms share: the masked softmax ρ over rows or columns of
an attention matrix, and the per-step trace statistics (entropy, sparsity, Fig. 7 blocks of
Ŷ[k] and ρ(A[k])) a traced layer records."""

from __future__ import annotations

import torch
from torch import Tensor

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
