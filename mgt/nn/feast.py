"""FeaStConv on a fixed mesh topology with batched vertex features, fast on CPU.

The layer is the (translation-invariant) feature-steered convolution of FeaStNet, exactly as
``torch_geometric.nn.FeaStConv`` defines it with its defaults (``add_self_loops=True``, ``bias=True``):

    y_i = b + 1 / |N(i) + {i}| * sum_{j in N(i) + {i}} sum_m q_m(x_i, x_j) W_m x_j,
    q(x_i, x_j) = softmax_m(u_m . (x_j - x_i) + c_m)          (softmax over the M heads)

Parameters have torch_geometric's names, shapes and initialisation (``lin.weight`` (M*C_out, C_in),
``u.weight`` (M, C_in), ``c`` (M), ``bias`` (C_out)), so ``state_dict``s are interchangeable and
:meth:`FeaStConv.from_torch_geometric` copies a trained torch_geometric layer one-to-one.

Instead of one message per edge, the mesh neighbourhoods are stored once as a padded index (n, K)
(:func:`neighbour_index`, self loop included) and the computation is reordered so that the per-neighbour
tensors stay small:

- the attention logits ``u.(x_j - x_i) + c = (u x_j) - (u x_i) + c`` come from the per-vertex ``s = x U^T``;
  even the exponentials are per vertex: ``exp(logit_ij - A_j - B_i) = a_j * e_i`` with
  ``a = exp(s - max_m s)``, ``e = exp((c - s) - max_m (c - s))``, so a neighbour costs one product per head
  (if some pair's logits spread so far that this underflows, that block falls back to the exact softmax);
- ``sum_j q_jm W_m x_j = W_m (sum_j q_jm x_j)``: the attention-weighted neighbour sums
  ``z_i = sum_j q_j x_j^T`` (M, C_in) are formed first (a tiny batched matmul over the K neighbours), then a
  single GEMM ``(rows, M C_in) @ (M C_in, C_out)`` applies all heads' weights. This gathers ``x`` (C_in values
  per neighbour) rather than ``W x`` (M C_out values per neighbour) and never materialises (B, n, K, M, C_out)
  (which measured 2-3x slower here: the cost is memory traffic, the flop counts are the same);
- the per-neighbour work runs over blocks of about ``chunk_rows`` rows of the flattened (B n) batch, so its
  temporaries stay in cache; a custom autograd function saves only per-vertex tensors and recomputes the
  gathers, the softmax and z block by block in the backward pass, where the gradients of the gathered
  ``x_j`` and ``s_j`` go back to the vertices in a single ``index_add_`` per block.

Padded neighbour slots get zero weight, so they enter neither the weighted sum nor the mean count.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import torch
from torch import nn
from torch.autograd.function import once_differentiable

from mesh_ops.checks import check_tensor
from mesh_ops.topology import unique_pairs

__all__ = ["FeaStConv", "neighbour_index", "feast_conv"]

DEFAULT_CHUNK_ROWS = 4096


def neighbour_index(n: int, edges) -> tuple[torch.Tensor, torch.Tensor]:
    """Padded neighbour lists of an undirected graph, self loop first.

    Args:
        n: number of vertices.
        edges: (E, 2) integer array or tensor of undirected edges (either orientation; duplicates and self
            loops are dropped, so each vertex pair counts once, as in a mesh edge list).
    Returns:
        idx: (n, K) int64, ``idx[i, 0] == i`` then the neighbours of ``i`` in increasing order; padded slots
            repeat ``i``. ``K = 1 + max degree``.
        mask: (n, K) bool, True on real entries (self loop included), False on padding.
    """
    if isinstance(edges, torch.Tensor):
        edges = edges.detach().cpu().numpy()
    e = np.asarray(edges)
    if e.ndim != 2 or e.shape[1] != 2 or not (np.issubdtype(e.dtype, np.integer) or e.size == 0):
        raise ValueError(f"edges must be an integer array of shape (E, 2), got {e.dtype} {e.shape}")
    n = int(n)
    e = e.astype(np.int64).reshape(-1, 2)
    if e.size and (e.min() < 0 or e.max() >= n):
        raise ValueError(f"edges must index vertices in [0, {n}), got range [{e.min()}, {e.max()}]")
    e = e[e[:, 0] != e[:, 1]]
    e = unique_pairs(np.concatenate([e, e[:, ::-1]]), n)  # both directions, sorted by (src, dst)
    deg = np.bincount(e[:, 0], minlength=n)
    k = int(deg.max(initial=0)) + 1
    idx = np.repeat(np.arange(n, dtype=np.int64)[:, None], k, axis=1)
    mask = np.zeros((n, k), dtype=bool)
    mask[:, 0] = True
    start = np.concatenate([[0], np.cumsum(deg)[:-1]])
    slot = np.arange(len(e)) - start[e[:, 0]] + 1
    idx[e[:, 0], slot] = e[:, 1]
    mask[e[:, 0], slot] = True
    return torch.from_numpy(idx), torch.from_numpy(mask)


def _blocks(B: int, n: int, G: int, nv: int) -> Iterator[tuple[int, int, int, int, int]]:
    """Blocks of output rows of the flattened (B n) batch.

    Yields (row0, rows, base, v0, v1): output rows ``row0 .. row0 + rows`` of the (B n) rows, whose
    neighbours are looked up in the window of rows starting at ``base`` with the relative flat index
    ``gidx[v0 K : v1 K]`` and the weights ``gw[v0 : v1]`` (see :func:`_group_index`, :func:`_group_weights`).
    """
    if n == 0:
        return
    if G > 1:  # several whole samples per block
        for g0 in range(0, B, G):
            g = min(G, B - g0)
            yield g0 * n, g * n, g0 * n, 0, g * n
    else:  # vertex ranges of one sample per block
        step = -(-n // nv)
        for b in range(B):
            for v0 in range(0, n, step):
                v1 = min(n, v0 + step)
                yield b * n + v0, v1 - v0, b * n, v0, v1


def _forward_blocks(x, U, c, W2, bias, gidx, gw, K, G, nv):
    """Blocked forward. Returns y (B n, C_out) and the per-vertex terms s, xa, e (see :func:`_vertex_terms`).

    z is only ever held one block at a time (the backward pass recomputes it), so no (B n, M, C_in) tensor is
    allocated.
    """
    B, n, C = x.shape
    M = U.shape[0]
    O = W2.shape[0]
    xf = x.reshape(B * n, C)
    s = xf @ U.t()  # (B n, M)
    xa, e = _vertex_terms(xf, s, c)
    y = x.new_empty(B * n, O)
    zbuf = None
    W2t = W2.t()
    for row0, rows, base, v0, v1 in _blocks(B, n, G, nv):
        r1 = row0 + rows
        ri = gidx[v0 * K : v1 * K]
        g = xa[base:].index_select(0, ri).view(rows, K, C + M)
        _, q = _softmax(g[:, :, C:], e[row0:r1], gw[v0:v1], s, c, base, ri, row0, r1, need_p=False)
        if zbuf is None or zbuf.shape[0] < rows:
            zbuf = x.new_empty(rows, M, C)
        zb = zbuf[:rows]
        torch.bmm(q.transpose(1, 2), g[:, :, :C], out=zb)  # z_i = sum_j q_ij x_j^T: (rows, M, C)
        yb = y[row0:r1]
        if bias is None:
            torch.mm(zb.view(rows, M * C), W2t, out=yb)
        else:
            torch.addmm(bias, zb.view(rows, M * C), W2t, out=yb)
    return y, s, xa, e


class _FeaStFunction(torch.autograd.Function):
    """Blocked FeaSt aggregation ``y = z(x) @ W2^T + bias`` with a block-wise recomputing backward.

    Saves only per-vertex tensors (``s``, ``[x | a]``, ``e``); the per-neighbour gathers, the softmax and z
    are recomputed block by block in the backward pass (cheaper here than storing and re-reading z).
    First-order only (``once_differentiable``).
    """

    @staticmethod
    def forward(ctx, x, U, c, W2, bias, gidx, gw, K, G, nv):
        y, s, xa, e = _forward_blocks(x, U, c, W2, bias, gidx, gw, K, G, nv)
        ctx.save_for_backward(U, c, W2, s, xa, e, gidx, gw)
        ctx.meta = (x.shape[0], x.shape[1], K, G, nv, bias is not None)
        return y.view(x.shape[0], x.shape[1], W2.shape[0])

    @staticmethod
    @once_differentiable
    def backward(ctx, gy):
        U, c, W2, s, xa, e, gidx, gw = ctx.saved_tensors
        B, n, K, G, nv, has_bias = ctx.meta
        M, C = U.shape
        O = W2.shape[0]
        gy = gy.reshape(B * n, O)
        need_x, need_U, need_c, need_W, need_b = ctx.needs_input_grad[:5]
        need_a = need_x or need_U or need_c  # anything upstream of the attention
        gW2 = gy.new_zeros(O, M * C) if need_W else None
        gb = gy.sum(0) if (need_b and has_bias) else None
        if need_a:
            gxs = gy.new_zeros(B * n, C + M)  # w.r.t. the gathered (x_j | logit_j)
            gself = gy.new_empty(B * n, M)  # sum over neighbours of d loss / d logit: the -s_i (and +c) part
        if need_a or need_W:
            for row0, rows, base, v0, v1 in _blocks(B, n, G, nv):
                r1 = row0 + rows
                gyb = gy[row0:r1]
                ri = gidx[v0 * K : v1 * K]
                g = xa[base:].index_select(0, ri).view(rows, K, C + M)
                xg = g[:, :, :C]
                p, q = _softmax(g[:, :, C:], e[row0:r1], gw[v0:v1], s, c, base, ri, row0, r1, need_p=True)
                if need_W:  # recompute this block's z for d loss / d W2 = gy^T z
                    zb = torch.bmm(q.transpose(1, 2), xg)
                    gW2.addmm_(gyb.t(), zb.view(rows, M * C))
                if not need_a:
                    continue
                gz = (gyb @ W2).view(rows, M, C)  # d loss / d z
                gq = torch.bmm(xg, gz.transpose(1, 2))  # (rows, K, M) d loss / d q
                gxg = torch.bmm(q, gz) if need_x else None  # (rows, K, C) d loss / d x_j
                # softmax backward with q = p w (w per pair): d logit = q gq - p sum_m (q gq). g is reused for
                # (d x_j | d logit) and scattered back to the vertices in one index_add_.
                qg = gq.mul_(q)
                torch.addcmul(qg, p, qg.sum(-1, keepdim=True), value=-1.0, out=g[:, :, C:])
                if need_x:
                    xg.copy_(gxg)
                else:
                    xg.zero_()
                gxs[base:].index_add_(0, ri, g.view(rows * K, C + M))
                torch.sum(g[:, :, C:], 1, out=gself[row0:r1])
        gx = gU = gc = None
        if need_a:
            gs = gxs[:, C:].sub_(gself)  # (B n, M) d loss / d s
            if need_c:
                gc = gself.sum(0)
            if need_U:
                gU = gs.t() @ xa[:, :C]
            if need_x:
                gx = gxs[:, :C].addmm(gs, U).view(B, n, C)
        return gx, gU, gc, gW2, gb, None, None, None, None, None


def _vertex_terms(xf, s, c):
    """Per-vertex pieces of the attention: ``xa = [x | a]`` (B n, C + M) with ``a = exp(s - max_m s)``, and
    ``e = exp((c - s) - max_m (c - s))`` (B n, M); both exponentials have maximum 1 per vertex."""
    a = (s - s.amax(-1, keepdim=True)).exp_()
    t = c - s
    e = t.sub_(t.amax(-1, keepdim=True)).exp_()
    return torch.cat([xf, a], 1), e


def _softmax(ag, e_rows, w, s, c, base, ri, row0, r1, need_p):
    """Head softmax of one block of rows, times the neighbour weights.

    Args:
        ag: (rows, K, M) gathered ``a_j``; e_rows: (rows, M) ``e_i`` of the block's rows; w: (rows, K) mask / count.
        s, c, base, ri, row0, r1: for the exact fallback (s (B n, M) logits per vertex, the block's window start,
            relative neighbour rows, and its own rows).
    Returns:
        p: (rows, K, M) softmax over heads (None unless need_p); q: (rows, K, M) ``p * w``.
    """
    num = ag * e_rows.unsqueeze(1)  # softmax numerators, scaled per (i, j) by a factor <= 1
    den = num.sum(-1)  # (rows, K)
    if bool(den.min() < _TINY[num.dtype]):
        # The per-vertex shifts were too coarse for some pair (logit spread of ~70 or more): exact softmax.
        rows, K, M = num.shape
        lg = s[base:].index_select(0, ri).view(rows, K, M)
        lg.sub_((s[row0:r1] - c).unsqueeze(1))
        num = lg.sub_(lg.amax(-1, keepdim=True)).exp_()
        den = num.sum(-1)
    if need_p:
        p = num.mul_(den.reciprocal_().unsqueeze(-1))
        return p, p * w.unsqueeze(-1)
    return None, num.mul_((w / den).unsqueeze(-1))


_TINY = {
    dt: torch.finfo(dt).tiny / torch.finfo(dt).eps
    for dt in (torch.float16, torch.bfloat16, torch.float32, torch.float64)
}


def feast_conv(x, lin_weight, u_weight, c, bias, idx, mask, chunk_rows: int = DEFAULT_CHUNK_ROWS):
    """Functional FeaStConv on a padded neighbour index (see :class:`FeaStConv` for the formula).

    Args:
        x: (B, n, C_in) vertex features.
        lin_weight: (M C_out, C_in), torch_geometric's ``lin.weight`` (rows ``m C_out .. (m+1) C_out`` are W_m).
        u_weight: (M, C_in); c: (M,); bias: (C_out,) or None.
        idx, mask: (n, K) padded neighbour index (self loop included) and its validity mask,
            e.g. from :func:`neighbour_index`.
        chunk_rows: rows of the flattened (B n) batch processed per block.
    Returns:
        (B, n, C_out).
    """
    if idx.ndim != 2 or tuple(mask.shape) != tuple(idx.shape):
        raise ValueError(f"idx and mask must both be (n, K), got {tuple(idx.shape)} and {tuple(mask.shape)}")
    n, K = idx.shape
    if u_weight.ndim != 2:
        raise ValueError(f"u_weight must be (M, C_in), got {tuple(u_weight.shape)}")
    M, C = u_weight.shape
    _check_x(x, n, C)
    if lin_weight.ndim != 2 or lin_weight.shape[1] != C or lin_weight.shape[0] % M:
        raise ValueError(f"lin_weight must be ({M} * C_out, {C}), got {tuple(lin_weight.shape)}")
    if tuple(c.shape) != (M,):
        raise ValueError(f"c must be ({M},), got {tuple(c.shape)}")
    if bias is not None and tuple(bias.shape) != (lin_weight.shape[0] // M,):
        raise ValueError(f"bias must be ({lin_weight.shape[0] // M},), got {tuple(bias.shape)}")
    G, nv = _plan(n, chunk_rows)
    gidx = _group_index(idx.to(x.device), G)
    gw = _group_weights(mask.to(x.device), G).to(x.dtype)
    return _apply(x, lin_weight, u_weight, c, bias, gidx, gw, K, G, nv)


def _check_x(x, n: int, c_in: int) -> None:
    """Raise ValueError unless x is a floating-point tensor of shape (B, n, c_in)."""
    check_tensor(x, "x", ("B", n, c_in), floating=True)


def _plan(n: int, chunk_rows: int) -> tuple[int, int]:
    """(samples per block G, vertex blocks per sample nv) for blocks of about ``chunk_rows`` rows."""
    chunk_rows = max(1, int(chunk_rows))
    if n >= chunk_rows or n == 0:
        return 1, max(1, math.ceil(n / chunk_rows))
    return max(1, chunk_rows // n), 1


def _group_index(idx: torch.Tensor, G: int) -> torch.Tensor:
    """Flat neighbour index for G consecutive samples: (G n K,) int64, ``idx`` offset by ``g n`` for sample g."""
    n, K = idx.shape
    off = torch.arange(G, dtype=torch.int64, device=idx.device).view(G, 1, 1) * n
    return (idx.to(torch.int64).unsqueeze(0) + off).reshape(-1).contiguous()


def _group_weights(mask: torch.Tensor, G: int) -> torch.Tensor:
    """Mean weights for G consecutive samples: (G n, K) float64, ``mask / count`` per row (0 on padding)."""
    m = mask.to(torch.float64)
    w = m / m.sum(1, keepdim=True).clamp(min=1.0)
    return w.repeat(G, 1).contiguous()


def _apply(x, lin_weight, u_weight, c, bias, gidx, gw, K, G, nv):
    M, C = u_weight.shape
    O = lin_weight.shape[0] // M
    # W2[o, m C + c] = W_m[o, c]: all heads side by side, so z (B n, M C) @ W2^T applies them in one GEMM.
    W2 = lin_weight.view(M, O, C).transpose(0, 1).reshape(O, M * C)
    x = x.contiguous()
    args = (x, u_weight, c, W2, bias)
    if torch.is_grad_enabled() and any(t is not None and t.requires_grad for t in args):
        return _FeaStFunction.apply(*args, gidx, gw, K, G, nv)
    y = _forward_blocks(*args, gidx, gw, K, G, nv)[0]
    return y.view(x.shape[0], x.shape[1], W2.shape[0])


class FeaStConv(nn.Module):
    """Feature-steered graph convolution (FeaStNet) on a fixed mesh, batched: (B, n, C_in) -> (B, n, C_out).

    ``y_i = bias + mean_{j in N(i) + {i}} sum_m q_m(x_i, x_j) W_m x_j`` with
    ``q = softmax_m(u_m . (x_j - x_i) + c_m)``, identical to ``torch_geometric.nn.FeaStConv(in_channels,
    out_channels, heads)`` applied to the mesh's undirected edge list (both directions, self loops added).

    Args:
        in_channels: C_in.
        out_channels: C_out.
        heads: number of heads M.
        edges: (E, 2) undirected edges of the mesh (array or tensor); or give ``neighbours`` instead.
        n: number of vertices (required with ``edges``; checked against ``neighbours``).
        neighbours: ``(idx, mask)``, each (n, K), from :func:`neighbour_index` (shareable between the layers
            of one mesh level). Every row must contain its own vertex once (the self loop).
        bias: learn an additive bias (C_out).
        chunk_rows: rows of the flattened (B n) batch per block of the per-neighbour work (speed only).

    Parameters (torch_geometric's names and initialisation):
        lin.weight: (M C_out, C_in), no bias; u.weight: (M, C_in), no bias; c: (M,); bias: (C_out,).
    Buffers (not in the ``state_dict``, so it matches torch_geometric's): ``idx`` (n, K) int64, ``mask``
    (n, K) bool.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        heads: int = 1,
        edges=None,
        n: int | None = None,
        *,
        neighbours: tuple[torch.Tensor, torch.Tensor] | None = None,
        bias: bool = True,
        chunk_rows: int = DEFAULT_CHUNK_ROWS,
    ):
        super().__init__()
        if in_channels < 1 or out_channels < 1 or heads < 1:
            raise ValueError(
                f"in_channels, out_channels and heads must be positive, got {in_channels}, {out_channels}, {heads}"
            )
        self.in_channels = int(in_channels)
        self.out_channels = int(out_channels)
        self.heads = int(heads)
        if (edges is None) == (neighbours is None):
            raise ValueError("give exactly one of edges (with n) or neighbours=(idx, mask)")
        if neighbours is None:
            if n is None:
                raise ValueError("n (the number of vertices) is required with edges")
            idx, mask = neighbour_index(n, edges)
        else:
            idx, mask = neighbours
            idx = torch.as_tensor(idx)
            mask = torch.as_tensor(mask)
            if idx.ndim != 2 or idx.dtype not in (torch.int64, torch.int32) or tuple(mask.shape) != tuple(idx.shape):
                raise ValueError(
                    f"neighbours must be (idx (n, K) int64, mask (n, K) bool), got {idx.dtype} {tuple(idx.shape)} "
                    f"and {mask.dtype} {tuple(mask.shape)}"
                )
            if n is not None and idx.shape[0] != n:
                raise ValueError(f"neighbours have {idx.shape[0]} rows but n = {n}")
            if idx.numel() and (int(idx.min()) < 0 or int(idx.max()) >= idx.shape[0]):
                raise ValueError(f"neighbour indices must lie in [0, {idx.shape[0]})")
            idx = idx.to(torch.int64)
            mask = mask.to(torch.bool)
        self.n = int(idx.shape[0])
        self.chunk_rows = int(chunk_rows)
        self.lin = nn.Linear(self.in_channels, self.heads * self.out_channels, bias=False)
        self.u = nn.Linear(self.in_channels, self.heads, bias=False)
        self.c = nn.Parameter(torch.empty(self.heads))
        if bias:
            self.bias = nn.Parameter(torch.empty(self.out_channels))
        else:
            self.register_parameter("bias", None)
        self.register_buffer("idx", idx.contiguous(), persistent=False)
        self.register_buffer("mask", mask.contiguous(), persistent=False)
        self._G, self._nv = _plan(self.n, self.chunk_rows)
        self.register_buffer("_gidx", _group_index(self.idx, self._G), persistent=False)
        self._gw_cache: dict = {}  # (dtype, device) -> mean weights; from the bool mask, so exact in every dtype
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """torch_geometric's initialisation: U(+-1/sqrt(C_in)) for ``lin`` and ``u``, N(0, 0.1^2) for c, bias."""
        bound = 1.0 / math.sqrt(self.in_channels)
        nn.init.uniform_(self.lin.weight, -bound, bound)
        nn.init.uniform_(self.u.weight, -bound, bound)
        nn.init.normal_(self.c, mean=0.0, std=0.1)
        if self.bias is not None:
            nn.init.normal_(self.bias, mean=0.0, std=0.1)

    @property
    def num_neighbours(self) -> int:
        """K, the padded neighbourhood size (1 + maximum degree)."""
        return int(self.idx.shape[1])

    @classmethod
    def from_torch_geometric(cls, conv, edges=None, n: int | None = None, **kwargs) -> FeaStConv:
        """A layer with the weights of a ``torch_geometric.nn.FeaStConv`` (copied, not shared), on its device
        and in its dtype.

        Args:
            conv: the torch_geometric layer; it must use ``add_self_loops=True`` (its default) and known
                ``in_channels``.
            edges, n, **kwargs: the topology and options, as for the constructor.
        """
        if not getattr(conv, "add_self_loops", True):
            raise ValueError("only torch_geometric FeaStConv with add_self_loops=True is supported")
        if conv.in_channels is None or conv.in_channels < 1:
            raise ValueError("the torch_geometric layer must have a known in_channels (not lazy -1)")
        kwargs.setdefault("bias", conv.bias is not None)
        layer = cls(conv.in_channels, conv.out_channels, conv.heads, edges, n, **kwargs)
        w = conv.lin.weight
        layer.to(device=w.device, dtype=w.dtype)  # copy at the source's precision
        layer.load_torch_geometric(conv)
        return layer

    @torch.no_grad()
    def load_torch_geometric(self, conv) -> None:
        """Copy the parameters of a ``torch_geometric.nn.FeaStConv`` with the same sizes into this layer."""
        sizes = (conv.in_channels, conv.out_channels, conv.heads)
        if sizes != (self.in_channels, self.out_channels, self.heads):
            raise ValueError(f"torch_geometric layer has (in, out, heads) = {sizes}, this one {self._sizes()}")
        if (conv.bias is None) != (self.bias is None):
            raise ValueError("bias presence differs between the torch_geometric layer and this one")
        self.lin.weight.copy_(conv.lin.weight)
        self.u.weight.copy_(conv.u.weight)
        self.c.copy_(conv.c)
        if self.bias is not None:
            self.bias.copy_(conv.bias)

    def _sizes(self) -> tuple[int, int, int]:
        return self.in_channels, self.out_channels, self.heads

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Args:
            x: (B, n, C_in) vertex features (float32 or float64).
        Returns:
            (B, n, C_out).
        """
        _check_x(x, self.n, self.in_channels)
        w = self.lin.weight
        dtype = torch.promote_types(x.dtype, w.dtype)
        x = x.to(dtype)
        gw = self._weights(dtype)
        bias = None if self.bias is None else self.bias.to(dtype)
        return _apply(
            x, w.to(dtype), self.u.weight.to(dtype), self.c.to(dtype), bias, self._gidx, gw,
            self.num_neighbours, self._G, self._nv,
        )  # fmt: skip

    def _weights(self, dtype: torch.dtype) -> torch.Tensor:
        """(G n, K) mean weights ``mask / count`` in ``dtype`` on the mask's device (cached)."""
        key = (dtype, self.mask.device)
        gw = self._gw_cache.get(key)
        if gw is None:
            gw = self._gw_cache[key] = _group_weights(self.mask, self._G).to(dtype)
        return gw

    def extra_repr(self) -> str:
        return f"{self.in_channels}, {self.out_channels}, heads={self.heads}, n={self.n}, K={self.num_neighbours}"
