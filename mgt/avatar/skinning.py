"""Linear blend skinning with sparse influences, forward and inverse (pure numpy).

A vertex ``r`` with influences (joint indices ``j_k``, weights ``w_k``, k < K, weights summing to 1) goes to
``M r`` with the blended transform ``M = sum_k w_k S_{j_k}`` of the skinning transforms ``S`` (J, 4, 4)
(``blend``, ``skin``). The inverse (``unskin``) solves ``M r = p`` per vertex: ``r = A^-1 (p - b)`` with
``M = [A | b]``; ``A`` is a convex combination of rotations, invertible unless the blended bones turn against
each other by nearly 180 degrees (then ``ValueError``).
"""

from __future__ import annotations

import numpy as np

MIN_DETERMINANT = 1e-6  # a blended 3x3 part with a smaller determinant cannot be inverted reliably


def _check(joints, weights, transforms, n: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    j = np.asarray(joints)
    w = np.asarray(weights, dtype=np.float64)
    t = np.asarray(transforms, dtype=np.float64)
    if t.ndim != 3 or t.shape[1:] != (4, 4):
        raise ValueError(f"transforms: expected (J, 4, 4), got {t.shape}")
    if j.ndim != 2 or w.shape != j.shape or (n is not None and len(j) != n):
        raise ValueError(f"joints / weights: expected matching (n, K) arrays for {n} vertices, got {j.shape} and "
                         f"{w.shape}")
    if not np.issubdtype(j.dtype, np.integer) or (j.size and (j.min() < 0 or j.max() >= len(t))):
        raise ValueError(f"joints: expected integer indices in [0, {len(t)})")
    if not (np.isfinite(w).all() and np.isfinite(t).all()):
        raise ValueError("weights / transforms: contain NaN or inf")
    return j.astype(np.int64), w, t


def blend(joints, weights, transforms) -> np.ndarray:
    """Blended transforms (n, 4, 4) ``sum_k weights[:, k] transforms[joints[:, k]]``.

    Args:
        joints: (n, K) int joint indices; weights: (n, K) float; transforms: (J, 4, 4).
    """
    j, w, t = _check(joints, weights, transforms)
    return np.einsum("nk,nkab->nab", w, t[j])


def skin(vertices, joints, weights, transforms) -> np.ndarray:
    """Skinned positions (n, 3) float64 of ``vertices`` (n, 3) (see ``blend``)."""
    v = np.asarray(vertices, dtype=np.float64)
    m = blend(joints, weights, transforms)
    if v.shape != (len(m), 3):
        raise ValueError(f"vertices: expected ({len(m)}, 3), got {v.shape}")
    return np.einsum("nab,nb->na", m[:, :3, :3], v) + m[:, :3, 3]


def unskin(vertices, joints, weights, transforms) -> np.ndarray:
    """Inverse skinning: the positions ``r`` (n, 3) with ``skin(r, ...) == vertices`` (n, 3).

    Raises:
        ValueError: where a vertex's blended 3x3 part is (nearly) singular (determinant below ``MIN_DETERMINANT``).
    """
    v = np.asarray(vertices, dtype=np.float64)
    m = blend(joints, weights, transforms)
    if v.shape != (len(m), 3):
        raise ValueError(f"vertices: expected ({len(m)}, 3), got {v.shape}")
    return _unblend(m, v)


def _unblend(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The positions ``r`` (n, 3) with ``m r = v`` for blended transforms ``m`` (n, 4, 4) and positions ``v`` (n, 3);
    ValueError where a blended 3x3 part is (nearly) singular."""
    a = m[:, :3, :3]
    bad = np.flatnonzero(np.abs(np.linalg.det(a)) < MIN_DETERMINANT)
    if len(bad):
        raise ValueError(f"unskin: {len(bad)} vertices (e.g. {bad[0]}) have a singular blended transform "
                         "(their bones turn against each other)")
    return np.linalg.solve(a, (v - m[:, :3, 3])[..., None])[..., 0]


def unskin_dense(vertices, weights, transforms) -> np.ndarray:
    """``unskin`` with dense weights (n, J) (a sparse product, no (n, J, 4, 4) array): positions (n, 3).

    Raises:
        ValueError: shapes, or a (nearly) singular blended 3x3 part (as ``unskin``).
    """
    import scipy.sparse as sp

    v = np.asarray(vertices, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    t = np.asarray(transforms, dtype=np.float64)
    if t.ndim != 3 or t.shape[1:] != (4, 4) or w.ndim != 2 or w.shape[1] != len(t) or v.shape != (len(w), 3):
        raise ValueError(f"vertices / weights / transforms: expected (n, 3), (n, J), (J, 4, 4); got {v.shape}, "
                         f"{w.shape}, {t.shape}")
    return _unblend(np.asarray(sp.csr_matrix(w) @ t.reshape(len(t), 16)).reshape(-1, 4, 4), v)


__all__ = ["MIN_DETERMINANT", "blend", "skin", "unskin", "unskin_dense"]
