"""A factor-once sparse SPD solver and a differentiable solve / sparse product for torch."""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp
import torch
from torch.autograd.function import once_differentiable


def torch_sparse_coo(m: sp.spmatrix, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """A scipy sparse matrix as a coalesced torch sparse COO tensor of ``dtype`` (for ``torch.sparse.mm``)."""
    m = m.tocoo()
    idx = torch.from_numpy(np.vstack([m.row, m.col]).astype(np.int64))
    return torch.sparse_coo_tensor(idx, torch.from_numpy(m.data).to(dtype), m.shape, check_invariants=False).coalesce()


class SparseCholesky:
    """Sparse Cholesky factorization of a symmetric positive-definite matrix, factored once.

    Backed by ``cholespy`` (CHOLMOD, supernodal: many right-hand sides are solved with dense
    kernels, about 4x faster than SuperLU for 48 columns on the body mesh).

    Args:
        a: (n, n) scipy sparse SPD matrix.
    Raises:
        ValueError: if ``a`` is not square, not symmetric, or not positive definite.
    """

    def __init__(self, a: sp.spmatrix):
        from cholespy import CholeskySolverD, MatrixType

        a = sp.coo_matrix(a)
        if a.shape[0] != a.shape[1]:
            raise ValueError(f"SparseCholesky: matrix must be square, got {a.shape}")
        if abs(a - a.T).max() > 1e-12 * max(abs(a).max(), 1e-300):
            raise ValueError("SparseCholesky: matrix is not symmetric")
        self.n = a.shape[0]
        self._a = a.tocsr()
        self._solver = CholeskySolverD(
            self.n,
            torch.from_numpy(a.row.astype(np.int32)),
            torch.from_numpy(a.col.astype(np.int32)),
            torch.from_numpy(a.data.astype(np.float64)),
            MatrixType.COO,
        )
        probe = np.linspace(1.0, 2.0, self.n)
        x = self.solve(probe[:, None])
        if not np.all(np.isfinite(x)) or np.abs(self._a @ x[:, 0] - probe).max() > 1e-6 * np.abs(probe).max():
            raise ValueError("SparseCholesky: matrix is singular or not positive definite")

    def solve(self, b: np.ndarray) -> np.ndarray:
        """Solve ``A x = b`` for b (n,) or (n, k) float64; returns the same shape."""
        bt = torch.from_numpy(np.ascontiguousarray(b, dtype=np.float64))
        x = torch.empty_like(bt)
        self._solver.solve(bt, x)
        return x.numpy()


class _SolveFn(torch.autograd.Function):
    """x = A^{-1} b for a fixed SPD A; backward is the adjoint solve A^{-1} g (A is symmetric)."""

    @staticmethod
    def forward(ctx, b: torch.Tensor, solver: SparseCholesky) -> torch.Tensor:
        ctx.solver = solver
        return torch.from_numpy(solver.solve(b.detach().cpu().numpy())).to(b.device)

    @staticmethod
    @once_differentiable
    def backward(ctx, g: torch.Tensor):
        return torch.from_numpy(ctx.solver.solve(g.cpu().numpy())).to(g.device), None


def solve(solver: SparseCholesky, b: torch.Tensor) -> torch.Tensor:
    """Differentiable ``A^{-1} b``; b (n, k) float64 tensor."""
    return _SolveFn.apply(b, solver)


class SparseMatrix:
    """A fixed sparse matrix usable in differentiable products with dense torch tensors.

    Args:
        a: (r, c) scipy sparse matrix (stored as float64 CSR together with its transpose).
    """

    def __init__(self, a: sp.spmatrix):
        a = sp.csr_matrix(a, dtype=np.float64)
        self.shape = a.shape
        self.scipy = a
        self._fwd = _to_torch_csr(a)
        self._bwd = _to_torch_csr(a.T.tocsr())

    def __matmul__(self, x: torch.Tensor) -> torch.Tensor:
        """(r, c) @ (c, k) -> (r, k), differentiable in ``x``."""
        return _SpMMFn.apply(x, self)


def _to_torch_csr(a: sp.csr_matrix) -> torch.Tensor:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
        return torch.sparse_csr_tensor(
            torch.from_numpy(a.indptr.astype(np.int64)),
            torch.from_numpy(a.indices.astype(np.int64)),
            torch.from_numpy(a.data),
            size=a.shape,
            check_invariants=False,
        )


class _SpMMFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, mat: SparseMatrix) -> torch.Tensor:
        ctx.mat = mat
        return mat._fwd @ x

    @staticmethod
    @once_differentiable
    def backward(ctx, g: torch.Tensor):
        return ctx.mat._bwd @ g, None
