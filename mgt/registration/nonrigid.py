"""Non-rigid registration of the template (posed by the body fit) to a scan: Laplacian-regularized offsets.

Each iteration solves one sparse linear least-squares problem in the vertex positions ``V`` (n, 3)::

    sum_i a_i |v_i - c_i|^2                       template -> scan: closest point on the scan surface, moved onto
                                                  the scan's tangent plane mix (point-to-plane as a target)
  + sum_j b_j |v_k(j) - s_j|^2                    scan -> template: each scan sample pulls its nearest vertex
  + sum_i alpha_i |(L V)_i - (L R_i V0)_i|^2      uniform Laplacian; V0 the fitted body; R_i per-vertex rotations
                                                  of an ARAP-style local step (best rotation of each one-ring)
  + sum_i gamma_i |v_i - v0_i|^2                  a weak pull to the body (stronger on face and hands)

with ``alpha`` annealed from stiff to soft (coarse to fine). Correspondences are gated by distance (annealed) and
by normal agreement (template and scan normals at an angle below ``max_normal_deg``). The normal equations are
factored by ``mesh_ops.sparse_solve.SparseCholesky`` once per iteration (3 right-hand sides). Face and hands keep
a stiffer Laplacian weight, so they move as a whole with the scan instead of being torn by noisy matches.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


@dataclass
class NonrigidConfig:
    """Settings of ``register_nonrigid`` (defaults: about 15 iterations, a few seconds)."""

    alphas: tuple = (30.0, 10.0, 3.0, 1.0, 0.5)  # Laplacian weight per level (coarse -> fine)
    iters_per_level: int = 3
    gates_m: tuple = (0.15, 0.08, 0.05, 0.03, 0.03)  # correspondence distance gate per level
    max_normal_deg: float = 75.0
    w_back: float = 1.0  # scan -> template weight (relative, normalised by sample counts)
    w_plane: float = 0.8  # template -> scan: share of the point-to-plane target
    gamma: float = 1e-3  # pull to the body, all vertices
    gamma_rigid: float = 0.05  # pull to the body on face and hands (their correspondences are few and noisy)
    rigid_alpha_gain: float = 10.0  # Laplacian weight multiplier on face and hands
    arap: bool = True  # rotate the Laplacian coordinates with the one-rings (ARAP-style local step)


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    from mesh_ops.normals import vertex_normals

    return vertex_normals(v, f)


def _ring_rotations(adj: sp.csr_matrix, v0: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n, 3, 3) best rotations taking each one-ring's edges in ``v0`` to those in ``v`` (Kabsch per vertex)."""
    rows, cols = adj.nonzero()
    e0 = v0[cols] - v0[rows]  # (E, 3)
    e1 = v[cols] - v[rows]
    cov = np.zeros((len(v0), 3, 3))
    np.add.at(cov, rows, e0[:, :, None] * e1[:, None, :])
    u, _, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(np.einsum("nij,njk->nik", u, vt)))
    u[:, :, 2] *= d[:, None]
    return np.einsum("nij,njk->nki", u, vt)  # R = (u vt)^T ... applied as R @ e0


class ScanSurface:
    """A scan mesh with a closest-point query (libigl AABB) and face normals; samples for the scan -> template term.

    Args:
        vertices: (m, 3) metres; faces: (k, 3); samples: how many area-uniform samples; seed: their seed.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, samples: int = 20000, seed: int = 0):
        import trimesh

        self.v = np.ascontiguousarray(vertices, dtype=np.float64)
        self.f = np.ascontiguousarray(faces, dtype=np.int64)
        mesh = trimesh.Trimesh(self.v, self.f, process=False)
        self.face_normals = np.asarray(mesh.face_normals, dtype=np.float64)
        pts, fid = trimesh.sample.sample_surface(mesh, samples, seed=seed)
        self.samples = np.asarray(pts, dtype=np.float64)
        self.sample_normals = self.face_normals[np.asarray(fid, dtype=np.int64)]

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(distances (k,), closest points (k, 3), face normals there (k, 3)) of ``points`` (k, 3)."""
        import igl

        d2, fi, c = igl.point_mesh_squared_distance(np.ascontiguousarray(points, dtype=np.float64), self.v, self.f)
        return np.sqrt(np.maximum(d2, 0.0)), c, self.face_normals[fi]


def register_nonrigid(v0: np.ndarray, faces: np.ndarray, scan: ScanSurface, rigid_mask: np.ndarray | None = None,
                      cfg: NonrigidConfig | None = None, progress=None) -> tuple[np.ndarray, dict]:
    """Deform the template ``v0`` (n, 3) (faces (m, 3)) onto ``scan``.

    Args:
        v0: (n, 3) float64 the fitted body in the template topology (metres, scan frame).
        faces: (m, 3) int64 template faces; scan: ScanSurface.
        rigid_mask: (n,) bool face and hand vertices (stiffer, pulled to the body).
        cfg: NonrigidConfig; progress: optional callable(level, iteration, figures dict).
    Returns:
        (vertices (n, 3) float64, info: per-iteration mean distance template -> scan ``history_m``, ``seconds``).
    """
    from scipy.spatial import cKDTree

    from mesh_ops.sparse_solve import SparseCholesky
    from mesh_ops.topology import adjacency, uniform_laplacian, unique_edges

    cfg = cfg or NonrigidConfig()
    t0 = time.perf_counter()
    v0 = np.asarray(v0, dtype=np.float64)
    n = len(v0)
    edges = unique_edges(np.asarray(faces, dtype=np.int64))
    L = uniform_laplacian(n, edges)
    adj = adjacency(n, edges)
    rigid = np.zeros(n, bool) if rigid_mask is None else np.asarray(rigid_mask, bool)
    stiff = np.where(rigid, cfg.rigid_alpha_gain, 1.0)
    gamma = np.where(rigid, cfg.gamma_rigid, cfg.gamma)
    delta0 = L @ v0  # (n, 3) Laplacian coordinates of the body
    # Laplacian coordinates as sums over the ring: delta_i = sum_j w_ij (v_i - v_j), w_ij = 1 / deg_i
    deg = np.maximum(np.asarray(adj.sum(1)).ravel(), 1.0)
    rows, cols = adj.nonzero()
    v = v0.copy()
    cos_max = np.cos(np.radians(cfg.max_normal_deg))
    s_pts, s_nrm = scan.samples, scan.sample_normals
    back_scale = cfg.w_back * n / max(len(s_pts), 1)
    history = []
    for level, (alpha, gate) in enumerate(zip(cfg.alphas, cfg.gates_m, strict=False)):
        for it in range(cfg.iters_per_level):
            nv = _vertex_normals(v, faces)
            # template -> scan
            d, c, cn = scan.closest(v)
            ok = (d < gate) & ((nv * cn).sum(1) > cos_max)
            plane = v + cn * ((c - v) * cn).sum(1, keepdims=True)
            target = cfg.w_plane * plane + (1 - cfg.w_plane) * c
            a = ok.astype(np.float64)
            # scan -> template (nearest vertex)
            dk, k = cKDTree(v).query(s_pts, k=1)
            okb = (dk < gate) & ((nv[k] * s_nrm).sum(1) > cos_max)
            b = np.zeros(n)
            bs = np.zeros((n, 3))
            np.add.at(b, k[okb], back_scale)
            np.add.at(bs, k[okb], back_scale * s_pts[okb])
            # Laplacian target: rotated body coordinates
            if cfg.arap and level > 0:
                R = _ring_rotations(adj, v0, v)
                e0 = v0[rows] - v0[cols]  # (E, 3) ring edges of the body
                rot_e = 0.5 * np.einsum("eij,ej->ei", R[rows] + R[cols], e0)
                delta = np.zeros((n, 3))
                np.add.at(delta, rows, rot_e / deg[rows, None])
            else:
                delta = delta0
            W = sp.diags(alpha * stiff)
            A = (L.T @ W @ L + sp.diags(a + b + gamma)).tocsr()
            rhs = L.T @ (alpha * stiff[:, None] * delta) + a[:, None] * target + bs + gamma[:, None] * v0
            v = SparseCholesky(A).solve(rhs)
            mean_d = float(np.mean(np.minimum(d, 0.1)))
            history.append(mean_d)
            if progress is not None:
                progress(level, it, {"mean_m": mean_d, "matched": float(ok.mean()), "matched_back": float(okb.mean())})
    return v, {"history_m": history, "seconds": time.perf_counter() - t0}
