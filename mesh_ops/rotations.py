"""Batched 3x3 algebra: polar decomposition, SO(3) log / exp, symmetric packing."""

from __future__ import annotations

import numpy as np
import torch

# Upper-triangle order of the 6 stretch entries in the 9D representation.
SYM_INDEX = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
_SYM_ROWS = [i for i, _ in SYM_INDEX]
_SYM_COLS = [j for _, j in SYM_INDEX]
# (row, col) -> position in the packed 6-vector, symmetric.
_UNPACK = [0, 1, 2, 1, 3, 4, 2, 4, 5]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of (N, 3) arrays, faster than ``np.cross`` on small last axes."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )


def polar(t: np.ndarray, tol: float = 1e-13, max_iter: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Polar decomposition ``T = R S`` with ``det R = +1`` and ``S`` symmetric.

    Scaled Newton iteration ``X <- (g X + X^-T / g) / 2`` (vectorized, quadratic convergence) for
    matrices with a clearly positive determinant; the rest (inverted or near-singular) go through
    an SVD with the sign fix ``R = U diag(1, 1, det(U V^T)) V^T``, so ``S`` may then have a negative
    eigenvalue. Both paths give the same answer where both apply (tested against SVD).

    Args:
        t: (N, 3, 3) float64.
    Returns:
        (R (N, 3, 3), S (N, 3, 3)).
    """
    t = np.asarray(t, dtype=np.float64)
    n = len(t)
    r = np.empty_like(t)
    scale = np.abs(t).reshape(n, -1).max(axis=1)
    scale = np.where(scale > 0, scale, 1.0)
    x = t / scale[:, None, None]
    det = np.einsum("ni,ni->n", x[:, :, 0], _cross(x[:, :, 1], x[:, :, 2]))
    fro = np.linalg.norm(x, axis=(1, 2))
    newton = det > 1e-6 * fro**3  # cheap conditioning proxy; the rest goes through the SVD
    idx = np.flatnonzero(newton)
    xn = x[idx]
    for _ in range(max_iter):
        if len(xn) == 0:
            break
        c0, c1, c2 = (_cross(xn[:, :, 1], xn[:, :, 2]), _cross(xn[:, :, 2], xn[:, :, 0]),
                      _cross(xn[:, :, 0], xn[:, :, 1]))
        d = np.einsum("ni,ni->n", xn[:, :, 0], c0)
        inv_t = np.stack([c0, c1, c2], axis=2) / d[:, None, None]  # X^{-T}
        g = (np.abs(d) ** (-1.0 / 3.0))[:, None, None]
        nxt = 0.5 * (g * xn + inv_t / g)
        delta = np.abs(nxt - xn).reshape(len(xn), -1).max(axis=1)
        xn = nxt
        r[idx] = xn
        done = delta < tol
        idx, xn = idx[~done], xn[~done]
    if len(idx):  # did not converge: leave them to the SVD path
        newton[idx] = False
    bad = np.flatnonzero(~newton)
    if len(bad):
        u, _, vt = np.linalg.svd(t[bad])
        sign = np.sign(np.linalg.det(u @ vt))
        u[:, :, 2] *= sign[:, None]
        r[bad] = u @ vt
    s = np.einsum("nji,njk->nik", r, t)
    s = 0.5 * (s + np.swapaxes(s, 1, 2))
    return r, s


def log_so3(r: np.ndarray) -> np.ndarray:
    """Principal rotation vectors (axis x angle, angle in [0, pi]) of rotation matrices.

    Args:
        r: (N, 3, 3) float64 rotations.
    Returns:
        (N, 3) float64.
    """
    from scipy.spatial.transform import Rotation  # here: scipy.spatial costs 0.15 s of import, few callers need it

    return Rotation.from_matrix(r, assume_valid=True).as_rotvec()


def exp_so3_entries(x: torch.Tensor, y: torch.Tensor, z: torch.Tensor) -> list[torch.Tensor]:
    """Row-major entries of ``exp([v]x)`` for ``v = (x, y, z)`` given as separate (contiguous) tensors.

    Rodrigues' formula ``(1 - b theta^2) I + a [v]x + b v v^T`` with ``a = sin(theta) / theta`` and
    ``b = (1 - cos(theta)) / theta^2`` (Taylor series near 0, so it is differentiable everywhere).
    Working on separate components avoids torch's slow reductions over a last axis of size 3.
    """
    theta2 = x * x + y * y + z * z
    small = theta2 < 1e-8
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    theta = safe2.sqrt()
    a = torch.where(small, 1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0, (1.0 - torch.cos(theta)) / safe2)
    c = 1.0 - b * theta2
    bx, by, bz = b * x, b * y, b * z
    ax, ay, az = a * x, a * y, a * z
    bxy, bxz, byz = bx * y, bx * z, by * z
    return [c + bx * x, bxy - az, bxz + ay,
            bxy + az, c + by * y, byz - ax,
            bxz - ay, byz + ax, c + bz * z]


def exp_so3(v: torch.Tensor) -> torch.Tensor:
    """Rotation matrices from rotation vectors, differentiable everywhere.

    Args:
        v: (..., 3) rotation vectors.
    Returns:
        (..., 3, 3) rotation matrices, same dtype.
    """
    comps = v.movedim(-1, 0).contiguous()
    entries = exp_so3_entries(comps[0], comps[1], comps[2])
    return torch.stack(entries, dim=-1).reshape(*v.shape[:-1], 3, 3)


def sym_pack(s):
    """Pack symmetric (..., 3, 3) matrices (numpy or torch) into (..., 6) upper-triangle vectors."""
    return s[..., _SYM_ROWS, _SYM_COLS]


def sym_unpack(p):
    """Inverse of ``sym_pack``: (..., 6) -> symmetric (..., 3, 3) (numpy or torch)."""
    full = p[..., _UNPACK]
    return full.reshape(*p.shape[:-1], 3, 3)
