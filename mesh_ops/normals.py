"""Face and vertex normals of triangle meshes: the one implementation, in numpy and in torch.

Vertex normals are the area-weighted mean of the incident face normals (sum of the un-normalised
cross products), made unit length; a vertex whose incident faces are all degenerate (or that has none)
gets the zero vector.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import torch


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted face normals: the cross products ``(v1 - v0) x (v2 - v0)``, of length 2 x area.

    Args:
        vertices: (..., n, 3) float; faces: (m, 3) int, counter-clockwise triangles (right-hand rule).
    Returns:
        (..., m, 3), not normalised (zero for degenerate faces).
    """
    a = vertices[..., faces[:, 0], :]
    return np.cross(vertices[..., faces[:, 1], :] - a, vertices[..., faces[:, 2], :] - a)


def vertex_face_incidence(n: int, faces: np.ndarray) -> sp.csr_matrix:
    """Sparse (n, m) float64 0/1 CSR matrix with a 1 where vertex i is a corner of face f (topology only)."""
    m = len(faces)
    rows = np.asarray(faces).reshape(-1)
    cols = np.repeat(np.arange(m), 3)
    return sp.csr_matrix((np.ones(3 * m), (rows, cols)), shape=(n, m))


def vertex_normals(vertices: np.ndarray, faces: np.ndarray, vf: object | None = None) -> np.ndarray:
    """Unit vertex normals, the area-weighted mean of the incident face normals.

    Args:
        vertices: (..., n, 3) float64; faces: (m, 3) int64.
        vf: optional precomputed (n, m) sparse vertex-face incidence (``vertex_face_incidence``).
    Returns:
        (..., n, 3) float64 unit vectors (zero where all incident faces are degenerate).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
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


def vertex_normals_torch(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Differentiable unit vertex normals (same definition as ``vertex_normals``).

    Args:
        vertices: (..., n, 3) float tensor; faces: (m, 3) int64 tensor on the same device.
    Returns:
        (..., n, 3) unit vectors, dtype of ``vertices``. Where the summed normal vanishes (all incident faces
        degenerate, or none) the output is zero: the length is clamped at 1e-20, so values and gradients stay
        finite (no NaN), although the gradient there is large.
    """
    a = vertices[..., faces[:, 0], :]
    fn = torch.cross(vertices[..., faces[:, 1], :] - a, vertices[..., faces[:, 2], :] - a, dim=-1)  # (..., m, 3)
    vn = torch.zeros_like(vertices).index_add_(-2, faces.reshape(-1), fn.repeat_interleave(3, dim=-2))
    length = vn.norm(dim=-1, keepdim=True)
    return vn / length.clamp_min(1e-20)
