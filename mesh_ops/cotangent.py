"""Cotangent edge weights (raw, as libigl, and the positive map used by the deformation representation)."""

from __future__ import annotations

import numpy as np

# Corner k of a face is opposite the edge (k+1, k+2).
_OPP = ((1, 2), (2, 0), (0, 1))


def cotangent_weights(vertices: np.ndarray, faces: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Per-edge cotangent weights ``0.5 * (cot a + cot b)`` (one term on boundary edges).

    This equals the off-diagonal of libigl's ``cotmatrix`` (tested).

    Args:
        vertices: (n, 3) float64; faces: (m, 3) int64; edges: (E, 2) sorted unique edges, ``i < j``.
    Returns:
        (E,) float64, may be negative for obtuse configurations.
    """
    n = len(vertices)
    cot_sum = np.zeros(len(edges))
    key = edges[:, 0] * n + edges[:, 1]
    for k, (a, b) in enumerate(_OPP):
        u = vertices[faces[:, a]] - vertices[faces[:, k]]
        v = vertices[faces[:, b]] - vertices[faces[:, k]]
        cot = np.einsum("ij,ij->i", u, v) / np.linalg.norm(np.cross(u, v), axis=1)
        i = np.minimum(faces[:, a], faces[:, b])
        j = np.maximum(faces[:, a], faces[:, b])
        idx = np.searchsorted(key, i * n + j)
        np.add.at(cot_sum, idx, 0.5 * cot)
    return cot_sum


def positive_weights(w: np.ndarray) -> np.ndarray:
    """Map raw cotangent weights to positive ones: ``exp(w)`` for ``w <= 0``, ``1 + w`` otherwise.

    The map is continuous with slope 1 at 0 and keeps every weight strictly positive, so the rebuild
    system is a positive-definite graph Laplacian.
    """
    return np.where(w > 0, 1.0 + w, np.exp(np.minimum(w, 0.0)))
