"""The point backbone's neighbour operations: KPConv's kernel influences and influence-weighted
neighbour sums, the strided blocks' max-pool and the decoder's inverse-distance interpolation.

Each runs as a compiled kernel (``_point_ops.cpp``, one thread, built by ``pip install``) where
it was built, and as its torch formulation (``torch_*`` here) where not or when
``OCA_BENCH_POINT_OPS=torch``. Both compute the same sums up to float rounding: the kernels skip
the padding entries and zero influences that the torch forms add as exact zeros, sum in
neighbour order (the torch interpolation sums in column order), and take a kernel point's
distance as ||(s - q) - k|| rather than from |s - q|^2 + |k|^2 - 2 (s - q).k
(tests/models/test_point_ops.py bounds the differences, forward and backward). The compiled
forms exist for speed: at scale=cpu widths (C = 1..64 per KPConv) the torch forms are a few
dispatches each of skinny gathers, batched 15 x H products and sparse-matrix conversions, and
the kernels do the same arithmetic in one pass without the (Nq, H, C) intermediates.

Shapes: points (N, 3); features (N, C) rows; neighbour lists (Nq, H) int64 indices into the
support, padded with the support size Ns (padding: coordinate ``PAD_COORD``, zero feature row).
"""

from __future__ import annotations

import os
import warnings

import torch
import torch.nn.functional as F

try:  # the compiled kernels (_point_ops.cpp), built by `pip install`; optional
    from oca_bench.models import _point_ops
except ImportError:  # pragma: no cover - exercised where no compiler built it
    _point_ops = None

PAD_COORD = 1e6
MAX_KERNEL_POINTS = 64  # the kernels' stack buffers (_point_ops.cpp: kMaxKernel, kMaxNeighbors)
MAX_NEIGHBORS = 256


# read once, at import: the code identity (oca_bench/run/code_identity.py) records the same
_TURNED_OFF = os.environ.get("OCA_BENCH_POINT_OPS", "") == "torch"


def compiled() -> bool:
    """Whether the compiled kernels run (built, and not turned off: ``OCA_BENCH_POINT_OPS=torch``
    in the environment at import)."""
    return _point_ops is not None and not _TURNED_OFF


def pad_rows(x: torch.Tensor, value: float) -> torch.Tensor:
    """Append one row filled with ``value`` (the padding index N points at it)."""
    return torch.cat([x, x.new_full((1, x.shape[1]), value)], dim=0)


def sq_norm3(x: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (...) squared norms, ``(x * x).sum(-1)`` with the same sums (x0 + x1) + x2
    written out: ~5x faster than a reduction over a last dimension of 3."""
    y = x * x
    return y[..., 0] + y[..., 1] + y[..., 2]


def gather_rows(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``x[index]`` for (N, C) x and (Q, H) int64 index -> (Q, H, C); index_select is much
    faster than advanced indexing on CPU, forward and backward."""
    return x.index_select(0, index.reshape(-1)).view(*index.shape, x.shape[1])


def _ready(*tensors: torch.Tensor) -> bool:
    """The kernels take C-contiguous CPU float32/float64 arrays of one dtype (and int64 indices);
    anything else goes the torch way."""
    floats = [t for t in tensors if t.is_floating_point()]
    return (
        compiled()
        and all(t.device.type == "cpu" and t.is_contiguous() for t in tensors)
        and all(t.dtype == floats[0].dtype for t in floats)
        and floats[0].dtype in (torch.float32, torch.float64)
        and all(t.dtype == torch.int64 for t in tensors if not t.is_floating_point())
    )


def _args(*tensors: torch.Tensor) -> tuple:
    return tuple(t.data_ptr() for t in tensors)


# --- KPConv kernel influences -------------------------------------------------------------


def torch_influence(q_points, s_points, neighbor_indices, kernel_points, sigma: float):
    """(Nq, H, K) max(0, 1 - ||(s_h - q) - k_k|| / sigma), no gradient."""
    rel = gather_rows(pad_rows(s_points, PAD_COORD), neighbor_indices) - q_points[:, None, :]
    kp = kernel_points.to(rel.dtype)  # (K, 3)
    Nq, H = neighbor_indices.shape
    rel = rel.reshape(Nq * H, 3)
    # ||rel - k||^2 = |rel|^2 + |k|^2 - 2 rel.k, without an (Nq, H, K, 3) tensor
    sq = rel @ (-2.0 * kp.t())  # (Nq H, K)
    sq.add_(sq_norm3(rel).unsqueeze(-1)).add_((kp * kp).sum(-1))
    w = sq.clamp_(min=0.0).sqrt_().mul_(-1.0 / sigma).add_(1.0).clamp_(min=0.0)
    return w.view(Nq, H, -1)


@torch.no_grad()
def influence(q_points, s_points, neighbor_indices, kernel_points, sigma: float):
    """KPConv's (Nq, H, K) kernel influences of the support neighbours (module doc)."""
    q, s = q_points.contiguous(), s_points.contiguous()
    kp = kernel_points.to(q.dtype).contiguous()
    idx = neighbor_indices.contiguous()
    if not _ready(q, s, kp, idx) or len(kp) > MAX_KERNEL_POINTS:
        return torch_influence(q_points, s_points, neighbor_indices, kernel_points, sigma)
    (Nq, H), K = idx.shape, kp.shape[0]
    out = q.new_empty(Nq, H, K)
    dbl = q.dtype == torch.float64
    _point_ops.influence(dbl, *_args(q, s, idx, kp), Nq, len(s), H, K, float(sigma), *_args(out))
    return out


# --- influence-weighted neighbour sums (KPConv's gather + 15 x H products) ----------------


def torch_aggregate(s_feats, neighbor_indices, influence_w):
    """(Nq, K, C) sum_h w[q, h, k] f[idx[q, h]]: the gather and a batched product."""
    nb_feats = gather_rows(pad_rows(s_feats, 0.0), neighbor_indices)  # (Nq, H, C)
    return torch.bmm(influence_w.transpose(1, 2), nb_feats)


class _Aggregate(torch.autograd.Function):
    @staticmethod
    def forward(ctx, s_feats, neighbor_indices, w):
        (Nq, H), K, C = neighbor_indices.shape, w.shape[2], s_feats.shape[1]
        out = s_feats.new_empty(Nq, K, C)
        dbl = s_feats.dtype == torch.float64
        args = _args(s_feats, neighbor_indices, w)
        _point_ops.aggregate(dbl, False, *args, Nq, len(s_feats), H, K, C, *_args(out))
        ctx.save_for_backward(neighbor_indices, w)
        ctx.num_rows = len(s_feats)
        return out

    @staticmethod
    def backward(ctx, grad):
        idx, w = ctx.saved_tensors
        grad = grad.contiguous()
        (Nq, H), K, C = idx.shape, w.shape[2], grad.shape[2]
        out = grad.new_empty(ctx.num_rows, C)
        dbl = grad.dtype == torch.float64
        args = _args(grad, idx, w)
        _point_ops.aggregate(dbl, True, *args, Nq, ctx.num_rows, H, K, C, *_args(out))
        return out, None, None


def aggregate(s_feats, neighbor_indices, influence_w):
    """(Ns, C) features, (Nq, H) neighbours, (Nq, H, K) influences (no gradient) -> (Nq, K, C)
    influence-weighted neighbour sums; differentiable in the features."""
    f, idx, w = s_feats.contiguous(), neighbor_indices.contiguous(), influence_w.contiguous()
    if not _ready(f, idx, w) or w.requires_grad or idx.shape[1] > MAX_NEIGHBORS:
        return torch_aggregate(s_feats, neighbor_indices, influence_w)
    return _Aggregate.apply(f, idx, w)


@torch.no_grad()
def torch_active_count(s_feats, neighbor_indices):
    active = torch.cat([s_feats.sum(-1) > 0, s_feats.new_zeros(1, dtype=torch.bool)])
    return active[neighbor_indices].sum(-1).clamp(min=1).to(s_feats.dtype)


@torch.no_grad()
def active_count(s_feats, neighbor_indices):
    """KPConv's (Nq,) normalisation: max(1, the neighbours whose feature sum is > 0); padding
    never counts."""
    f, idx = s_feats.contiguous(), neighbor_indices.contiguous()
    if not _ready(f, idx):
        return torch_active_count(s_feats, neighbor_indices)
    (Nq, H), C = idx.shape, f.shape[1]
    count = f.new_empty(Nq)
    _point_ops.active_count(
        f.dtype == torch.float64, *_args(f, idx), Nq, len(f), H, C, *_args(count)
    )
    return count


# --- max-pool over the neighbours (the strided blocks' shortcut) --------------------------


class _TorchMaxPool(torch.autograd.Function):
    """Max over gathered neighbours whose backward scatters (Nq, C) gradients straight to the
    winning support rows: the same gradient as autograd's max + gather backward (each output
    entry's gradient goes to its argmax neighbour, summed in the same query order), without
    the (Nq, H, C) zero-filled intermediate and its scatter."""

    @staticmethod
    def forward(ctx, s_feats: torch.Tensor, neighbor_indices: torch.Tensor) -> torch.Tensor:
        values, arg = gather_rows(pad_rows(s_feats, 0.0), neighbor_indices).max(dim=1)
        ctx.save_for_backward(neighbor_indices.gather(1, arg))  # (Nq, C) winning rows
        ctx.num_rows = s_feats.shape[0]
        return values

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        (rows,) = ctx.saved_tensors
        out = grad.new_zeros(ctx.num_rows + 1, grad.shape[1])
        out.scatter_add_(0, rows, grad)
        return out[: ctx.num_rows], None


class _MaxPool(torch.autograd.Function):
    """The compiled max-pool: the same values and winners as ``_TorchMaxPool`` (the first
    maximal neighbour, torch's rule), the same scatter of the gradient in query order."""

    @staticmethod
    def forward(ctx, s_feats, neighbor_indices):
        (Nq, H), C = neighbor_indices.shape, s_feats.shape[1]
        out = s_feats.new_empty(Nq, C)
        rows = torch.empty(Nq, C, dtype=torch.int64)
        dbl = s_feats.dtype == torch.float64
        args = _args(s_feats, neighbor_indices)
        _point_ops.max_pool(dbl, *args, Nq, len(s_feats), H, C, *_args(out, rows))
        ctx.save_for_backward(rows)
        ctx.num_rows = len(s_feats)
        return out

    @staticmethod
    def backward(ctx, grad):
        (rows,) = ctx.saved_tensors
        grad = grad.contiguous()
        Nq, C = grad.shape
        out = grad.new_empty(ctx.num_rows + 1, C)
        dbl = grad.dtype == torch.float64
        _point_ops.scatter_rows(dbl, *_args(grad, rows), Nq, ctx.num_rows, C, *_args(out))
        return out[: ctx.num_rows], None


def torch_max_pool(s_feats: torch.Tensor, neighbor_indices: torch.Tensor) -> torch.Tensor:
    if not (torch.is_grad_enabled() and s_feats.requires_grad):
        # amax: the same values, ~20x faster than max(dim=1) over this middle dimension
        return gather_rows(pad_rows(s_feats, 0.0), neighbor_indices).amax(dim=1)
    return _TorchMaxPool.apply(s_feats, neighbor_indices)


def max_pool(s_feats: torch.Tensor, neighbor_indices: torch.Tensor) -> torch.Tensor:
    """(Ns, C), (Nq, H) padded with Ns -> (Nq, C) max over the neighbours (padding = 0)."""
    f, idx = s_feats.contiguous(), neighbor_indices.contiguous()
    if not _ready(f, idx):
        return torch_max_pool(s_feats, neighbor_indices)
    return _MaxPool.apply(f, idx)


# --- inverse squared-distance interpolation (the decoder's upsampling) --------------------


def torch_knn_interpolate(s_feats, q_points, s_points, neighbor_indices, eps: float = 1e-8):
    """Weights 1 / (d^2 + eps) over every listed neighbour, normalised (padding sits at 1e6 and
    gets a ~0 weight and zero features), applied as a sparse (Nq, Ns + 1) CSR matrix product with
    the features padded by a zero row; every row keeps all k entries, its padding columns (Ns,
    sorted last) adding exact zeros."""
    Nq, k = neighbor_indices.shape
    Ns = s_points.shape[0]
    with torch.no_grad():
        nb_points = gather_rows(pad_rows(s_points, PAD_COORD), neighbor_indices)  # (Nq, k, 3)
        w = 1.0 / (sq_norm3(nb_points - q_points[:, None, :]) + eps)  # (Nq, k)
        w = w / w.sum(-1, keepdim=True)
        cols, order = neighbor_indices.sort(dim=1)  # CSR wants sorted columns; padding last
        w = w.gather(1, order)
        crow = torch.arange(0, Nq * k + 1, k, dtype=torch.int64, device=cols.device)
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*[Ss]parse.*")
            A = torch.sparse_csr_tensor(
                crow,
                cols.reshape(-1),
                w.reshape(-1).to(s_feats.dtype),
                (Nq, Ns + 1),
                device=cols.device,
            )
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*[Ss]parse.*")
        return A @ pad_rows(s_feats, 0.0)


class _Interpolate(torch.autograd.Function):
    @staticmethod
    def forward(ctx, s_feats, q_points, s_points, neighbor_indices, eps):
        (Nq, H), C = neighbor_indices.shape, s_feats.shape[1]
        out = s_feats.new_empty(Nq, C)
        w = s_feats.new_empty(Nq, H)
        dbl = s_feats.dtype == torch.float64
        args = _args(s_feats, q_points, s_points, neighbor_indices)
        _point_ops.interpolate(dbl, *args, Nq, len(s_points), H, C, float(eps), *_args(out, w))
        ctx.save_for_backward(neighbor_indices, w)
        ctx.num_rows = len(s_feats)
        return out

    @staticmethod
    def backward(ctx, grad):
        idx, w = ctx.saved_tensors
        grad = grad.contiguous()
        (Nq, H), C = idx.shape, grad.shape[1]
        out = grad.new_empty(ctx.num_rows, C)
        dbl = grad.dtype == torch.float64
        _point_ops.interpolate_grad(dbl, *_args(grad, idx, w), Nq, ctx.num_rows, H, C, *_args(out))
        return out, None, None, None, None


def knn_interpolate(s_feats, q_points, s_points, neighbor_indices, eps: float = 1e-8):
    """Inverse squared-distance interpolation of (Ns, C) features at (Nq, 3) queries over the
    (Nq, k) neighbour lists padded with Ns: weights 1 / (d^2 + eps), normalised."""
    f, q, s = s_feats.contiguous(), q_points.contiguous(), s_points.contiguous()
    idx = neighbor_indices.contiguous()
    if (
        not _ready(f, q, s, idx)
        or q.requires_grad
        or s.requires_grad
        or idx.shape[1] > MAX_NEIGHBORS
    ):
        return torch_knn_interpolate(s_feats, q_points, s_points, neighbor_indices, eps)
    return _Interpolate.apply(f, q, s, idx, eps)


# --- GroupNorm over the points (PointGroupNorm) ----------------------------------------------


def torch_group_norm(x, num_groups: int, weight, bias, eps: float):
    """GroupNorm of (N, C) point features, all N points the 'spatial' dimension: as
    ``F.group_norm`` on the (1, C, N) transpose."""
    return F.group_norm(x.t().unsqueeze(0), num_groups, weight, bias, eps).squeeze(0).t()


class _GroupNorm(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, weight, bias, num_groups, eps):
        N, C = x.shape
        y = torch.empty_like(x)
        mean, rstd = x.new_empty(num_groups), x.new_empty(num_groups)
        dbl = x.dtype == torch.float64
        args = _args(x, weight, bias)
        _point_ops.group_norm(dbl, *args, N, C, num_groups, float(eps), *_args(y, mean, rstd))
        ctx.save_for_backward(x, weight, mean, rstd)
        ctx.num_groups = num_groups
        return y

    @staticmethod
    def backward(ctx, grad):
        x, weight, mean, rstd = ctx.saved_tensors
        grad = grad.contiguous()
        N, C = x.shape
        dx, dw, db = torch.empty_like(x), torch.empty_like(weight), torch.empty_like(weight)
        dbl = x.dtype == torch.float64
        args = _args(grad, x, weight, mean, rstd)
        _point_ops.group_norm_grad(dbl, *args, N, C, ctx.num_groups, *_args(dx, dw, db))
        return dx, dw, db, None, None


def group_norm(x, num_groups: int, weight, bias, eps: float = 1e-5):
    """(N, C) -> (N, C) GroupNorm over all points (``num_groups`` groups of C / G channels,
    biased variance, affine ``weight``/``bias``), without the (1, C, N) transposed copies."""
    f = x.contiguous()
    w, b = weight.contiguous(), bias.contiguous()
    if not _ready(f, w, b) or x.shape[1] % num_groups:
        return torch_group_norm(x, num_groups, weight, bias, eps)
    return _GroupNorm.apply(f, w, b, int(num_groups), float(eps))
