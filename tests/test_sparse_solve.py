import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as sla
import torch

from mesh_ops.sparse_solve import SparseCholesky, SparseMatrix, solve


def _spd(n, rng):
    a = sp.random(n, n, density=0.1, random_state=rng.integers(1 << 30))
    return (a @ a.T + sp.eye(n)).tocsr()


def test_solve_matches_scipy(rng):
    a = _spd(40, rng)
    b = rng.normal(size=(40, 5))
    np.testing.assert_allclose(SparseCholesky(a).solve(b), sla.spsolve(a.tocsc(), b), atol=1e-10)
    np.testing.assert_allclose(SparseCholesky(a).solve(b[:, 0]), sla.spsolve(a.tocsc(), b[:, 0]), atol=1e-10)


def test_rejects_non_symmetric_and_singular(rng):
    with pytest.raises(ValueError, match="not symmetric"):
        SparseCholesky(sp.csr_matrix(np.array([[2.0, 1.0], [0.0, 2.0]])))
    with pytest.raises(ValueError, match="singular|positive definite"):
        SparseCholesky(sp.csr_matrix(np.array([[1.0, 1.0], [1.0, 1.0]])))
    with pytest.raises(ValueError, match="square"):
        SparseCholesky(sp.csr_matrix(np.ones((2, 3))))


def test_differentiable_solve_and_product_gradcheck(rng):
    a = _spd(12, rng)
    s = SparseCholesky(a)
    m = SparseMatrix(sp.random(7, 12, density=0.3, random_state=3))
    b = torch.from_numpy(rng.normal(size=(12, 2))).requires_grad_()
    assert torch.autograd.gradcheck(lambda x: solve(s, x), (b,))
    assert torch.autograd.gradcheck(lambda x: m @ x, (b,))
