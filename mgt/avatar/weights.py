"""Skinning weights for every vertex of a clothed mesh in the template topology.

Body vertices keep the body model's weights. Clothing (vertices far from the body surface they came from) take
the body's weights **diffused over the surface and across nearby clothing** so that a garment spanning two limbs
(a skirt between the legs, a coat's hem) moves with their blend instead of tearing where one limb's weights meet
the other's:

1. **mobility** ``a_i`` in [0, 1] (``mobility``): a smoothstep of the offset ``|v_i - b_i|`` between the clothed
   vertex and its body vertex, 0 below ``start_m`` (skin-tight), 1 above ``full_m``, floored at ``min_mobility``
   (default 0; ``mgt.avatar.build.SMOOTH_WEIGHTS`` uses 0.1: a light smoothing of the body's own weights, which
   softens the sharp weight boundaries that stretch skinning in extreme poses);
2. a **graph** over the clothed mesh: its edges plus, between mobile vertices of the legs and pelvis
   (``link_mask``; sleeves are left to their arms), the ``k`` nearest neighbours within
   ``radius_m`` (found in the mesh unposed with the body's own weights, ``link_vertices``): in the template
   topology a skirt is two inflated leg tubes that touch, and these links join them; each link weighs
   ``exp(-(d / radius)^2)``;
3. **implicit diffusion** with the random-walk Laplacian ``L = I - D^-1 A``:
   ``(I + tau diag(a) L) W = W0``: a vertex of mobility 0 keeps its weights exactly, a mobile one is pulled
   toward its neighbours' (``tau``: diffusion time in link steps). The matrix is an M-matrix with unit row sums,
   so every row of ``W`` stays non-negative and sums to 1;
4. at most ``K = 4`` influences per vertex (``top_influences``): the largest weights, renormalised to sum 1.
"""

from __future__ import annotations

import numpy as np

MAX_INFLUENCES = 4


def top_influences(weights, k: int = MAX_INFLUENCES) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest weights per vertex, renormalised.

    Args:
        weights: (n, J) non-negative dense weights, every row with a positive sum.
        k: influences kept per vertex (1 <= k).
    Returns:
        joints (n, k) int64 (largest weight first; unused slots: joint 0 with weight 0, as glTF wants) and
        weights (n, k) float64 summing to 1 per row.
    """
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] == 0:
        raise ValueError(f"weights: expected (n, J), got {w.shape}")
    if not np.isfinite(w).all() or (w < 0).any():
        raise ValueError("weights: expected finite non-negative values")
    if k < 1:
        raise ValueError(f"k: expected >= 1, got {k}")
    k_eff = min(k, w.shape[1])
    idx = np.argsort(-w, axis=1, kind="stable")[:, :k_eff]  # (n, k)
    top = np.take_along_axis(w, idx, axis=1)
    total = top.sum(axis=1, keepdims=True)
    if (total <= 0).any():
        raise ValueError(f"weights: {int((total <= 0).sum())} vertices have no positive weight")
    top = top / total
    idx = np.where(top > 0, idx, 0)  # zero-weight slots: joint 0 (the glTF validator warns otherwise)
    if k_eff < k:
        idx = np.concatenate([idx, np.zeros((len(idx), k - k_eff), idx.dtype)], axis=1)
        top = np.concatenate([top, np.zeros((len(top), k - k_eff))], axis=1)
    return idx.astype(np.int64), top


def dense_weights(joints, weights, n_joints: int) -> np.ndarray:
    """Sparse influences (n, K) back to dense (n, J) weights."""
    j = np.asarray(joints, dtype=np.int64)
    w = np.asarray(weights, dtype=np.float64)
    out = np.zeros((len(j), n_joints))
    np.add.at(out, (np.repeat(np.arange(len(j)), j.shape[1]), j.ravel()), w.ravel())
    return out


def mobility(offsets_m, start_m: float = 0.03, full_m: float = 0.08) -> np.ndarray:
    """(n,) in [0, 1]: smoothstep of the offset lengths ``offsets_m`` (n,) from ``start_m`` to ``full_m``."""
    d = np.asarray(offsets_m, dtype=np.float64)
    x = np.clip((d - start_m) / max(full_m - start_m, 1e-12), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def clothing_weights(weights, vertices, body_vertices, faces, tau: float = 50.0, radius_m: float = 0.08,
                     neighbours: int = 8, start_m: float = 0.03, full_m: float = 0.08,
                     link_vertices=None, link_mask=None, min_mobility: float = 0.0) -> np.ndarray:
    """Dense weights (n, J) for a clothed mesh: the body's where skin-tight, diffused where clothing is loose.

    Args:
        weights: (n, J) the body model's weights of the template vertices (rows sum to 1).
        vertices: (n, 3) the clothed mesh; body_vertices: (n, 3) the body it was reconstructed from (same pose).
        faces: (m, 3) template faces.
        tau: diffusion time (link steps); radius_m / neighbours: the proximity links between mobile vertices.
        start_m / full_m: offsets where mobility starts / is full (``mobility``).
        link_vertices: (n, 3) where to look for the proximity links (default ``vertices``); ``build_avatar``
            passes the mesh unposed with the body's weights, so that limbs touching only in this pose (a thigh
            against the belly when crouching) are not linked, while a skirt's halves (touching at rest) are.
        link_mask: optional (n,) bool: only these vertices get proximity links (``build_avatar``: the legs and
            pelvis, where garments span two limbs; a sleeve linked to the jacket's side would follow the torso).
        min_mobility: in [0, 1], a floor on every vertex's mobility: > 0 smooths the body's own weights a little
            everywhere (diffusion time ``tau * min_mobility`` where skin-tight), which softens the sharp weight
            boundaries that stretch linear blend skinning in extreme poses (the groin, the armpits).
    Returns:
        (n, J) float64 non-negative weights, rows summing to 1 (equal to ``weights`` where mobility is 0).
    """
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu
    from scipy.spatial import cKDTree

    from mesh_ops.topology import unique_edges

    w0 = np.asarray(weights, dtype=np.float64)
    v = np.asarray(vertices, dtype=np.float64)
    b = np.asarray(body_vertices, dtype=np.float64)
    n = len(v)
    if w0.ndim != 2 or len(w0) != n or v.shape != (n, 3) or b.shape != (n, 3):
        raise ValueError(f"weights / vertices / body_vertices: expected (n, J), (n, 3), (n, 3); got {w0.shape}, "
                         f"{v.shape}, {b.shape}")
    if not 0.0 <= min_mobility <= 1.0:
        raise ValueError(f"min_mobility: expected a value in [0, 1], got {min_mobility}")
    offset_mobility = mobility(np.linalg.norm(v - b, axis=1), start_m, full_m)
    a = np.maximum(offset_mobility, min_mobility)
    mobile = np.flatnonzero(offset_mobility > 0)  # the proximity links join loose clothing only
    if not (a > 0).any():
        return w0.copy()
    linkable = mobile if link_mask is None else mobile[np.asarray(link_mask, dtype=bool)[mobile]]
    edges = unique_edges(np.asarray(faces, dtype=np.int64))
    length = np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1)
    mean_edge = max(float(length.mean()), 1e-9)
    rows, cols, vals = [edges[:, 0]], [edges[:, 1]], [np.exp(-(length / (2.0 * mean_edge)) ** 2)]
    pts = v if link_vertices is None else np.asarray(link_vertices, dtype=np.float64)
    if pts.shape != v.shape:
        raise ValueError(f"link_vertices: expected {v.shape}, got {pts.shape}")
    if len(linkable) > 1 and neighbours > 0:
        tree = cKDTree(pts[linkable])
        k = min(neighbours + 1, len(linkable))
        dist, nb = tree.query(pts[linkable], k=k, distance_upper_bound=radius_m)
        ok = np.isfinite(dist) & (nb < len(linkable))
        src = np.repeat(linkable, k).reshape(-1, k)[ok]
        dst = linkable[np.minimum(nb, len(linkable) - 1)][ok]
        keep = src != dst
        rows.append(src[keep])
        cols.append(dst[keep])
        vals.append(np.exp(-(dist[ok][keep] / radius_m) ** 2))
    r, c, x = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    adj = sp.coo_matrix((np.concatenate([x, x]), (np.concatenate([r, c]), np.concatenate([c, r]))), shape=(n, n))
    adj = adj.tocsr()
    adj.sum_duplicates()
    deg = np.asarray(adj.sum(axis=1)).ravel()
    deg[deg == 0] = 1.0
    walk = sp.diags(1.0 / deg) @ adj  # D^-1 A, rows sum to 1 (vertices with links)
    lap = sp.identity(n, format="csr") - walk
    system = (sp.identity(n, format="csc") + tau * sp.diags(a) @ lap).tocsc()
    used = np.flatnonzero(w0.max(axis=0) > 0)
    out = np.zeros_like(w0)
    out[:, used] = splu(system).solve(np.asfortranarray(w0[:, used]))
    out = np.clip(out, 0.0, None)  # round-off only: the exact solution is non-negative
    return out / out.sum(axis=1, keepdims=True)


__all__ = ["MAX_INFLUENCES", "clothing_weights", "dense_weights", "mobility", "top_influences"]
