"""Cotangent edge weights and vertex normals."""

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


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted face normals (cross products, length = 2 x area).

    Args:
        vertices: (..., n, 3); faces: (m, 3).
    Returns:
        (..., m, 3).
    """
    a = vertices[..., faces[:, 0], :]
    return np.cross(vertices[..., faces[:, 1], :] - a, vertices[..., faces[:, 2], :] - a)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray, vf: object | None = None) -> np.ndarray:
    """Unit vertex normals, the area-weighted mean of the incident face normals.

    Args:
        vertices: (..., n, 3) float64; faces: (m, 3) int64.
        vf: optional precomputed (n, m) sparse vertex-face incidence (``vertex_face_incidence``).
    Returns:
        (..., n, 3) float64 unit vectors (zero where all incident faces are degenerate).
    """
    fn = face_normals(vertices, faces)  # (..., m, 3)
    if vf is None:
        vf = vertex_face_incidence(vertices.shape[-2], faces)
    batch = fn.shape[:-2]
    m = fn.shape[-2]
    flat = np.moveaxis(fn.reshape(-1, m, 3), 0, 1).reshape(m, -1)  # (m, B*3)
    vn = (vf @ flat).reshape(vertices.shape[-2], -1, 3)
    vn = np.moveaxis(vn, 1, 0).reshape(*batch, vertices.shape[-2], 3)
    length = np.linalg.norm(vn, axis=-1, keepdims=True)
    return vn / np.where(length > 0, length, 1.0)


def vertex_face_incidence(n: int, faces: np.ndarray):
    """Sparse (n, m) 0/1 matrix with a 1 where vertex i is a corner of face f."""
    import scipy.sparse as sp

    m = len(faces)
    rows = faces.reshape(-1)
    cols = np.repeat(np.arange(m), 3)
    return sp.csr_matrix((np.ones(3 * m), (rows, cols)), shape=(n, m))
