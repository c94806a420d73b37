"""Skinning weights for every vertex of a clothed mesh in the template topology.

Body vertices keep the body model's weights. Clothing (vertices far from the body surface they came from) take
the body's weights **diffused over the surface and across nearby clothing** so that a garment spanning two limbs
(a skirt between the legs, a coat's hem) moves with their blend instead of tearing where one limb's weights meet
the other's:

1. **mobility** ``a_i`` in [0, 1] (``mobility``): a smoothstep of the offset ``|v_i - b_i|`` between the clothed
   vertex and its body vertex, 0 below ``start_m`` (skin-tight), 1 above ``full_m``, floored at ``min_mobility``
   (one value or one per vertex; default 0; ``mgt.avatar.build`` puts 0.1 on the seams ``seam_vertices`` finds: a
   light smoothing of the body's own weights there, which softens the sharp weight boundaries that stretch
   skinning in extreme poses; ``SMOOTH_WEIGHTS`` 0.1 everywhere);
2. a **graph** over the clothed mesh: its edges plus, between mobile vertices of the legs and pelvis
   (``link_mask``; sleeves are left to their arms), the ``k`` nearest neighbours within
   ``radius_m`` (found in the mesh unposed with the body's own weights, ``link_vertices``): in the template
   topology a skirt is two inflated leg tubes that touch, and these links join them; each link weighs
   ``exp(-(d / radius)^2)``;
3. **implicit diffusion** with the random-walk Laplacian ``L = I - D^-1 A``:
   ``(I + tau diag(a) L) W = W0``: a vertex of mobility 0 keeps its weights exactly, a mobile one is pulled
   toward its neighbours' (``tau``: diffusion time in link steps). The matrix is an M-matrix with unit row sums,
   so every row of ``W`` stays non-negative and sums to 1;
4. at most ``K = 4`` influences per vertex (``merge_influences``): where a vertex has more, the bones are merged
   pairwise, each time the one whose merge moves the vertex least over a set of stress poses (its weight times the
   RMS distance between the two bones' motions of the vertex), so that a weight goes to a bone that moves like its
   own (a twist bone to its limb, the pelvis to the spine) instead of being dropped. ``top_influences`` (the
   largest, renormalised) drops the smallest instead, and where several bones tie (a skirt's midline between the
   legs: both thighs, both twist bones, the spine, the pelvis) neighbours keep different sets and the garment
   tears in far poses (docs/avatar.md, "Measured").

``seam_vertices`` is the stress test that finds where the body's own weights stretch: the mesh skinned into the
stress poses, the vertices of faces with an edge stretched more than ``ratio`` against the input pose; a floor on
their mobility (``clothing_weights(min_mobility=...)`` takes one per vertex) smooths the body's weights there only.
"""

from __future__ import annotations

import numpy as np

MAX_INFLUENCES = 4
MERGE_MIN_WEIGHT = 0.01  # merge_influences: where more than k, smaller weights are dropped first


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
                     link_vertices=None, link_mask=None, min_mobility=0.0) -> np.ndarray:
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
        min_mobility: in [0, 1], a floor on the vertices' mobility, one value or (n,) per vertex: > 0 smooths the
            body's own weights there (diffusion time ``tau * min_mobility`` where skin-tight), which softens the
            sharp weight boundaries that stretch linear blend skinning in extreme poses (the groin, the armpits);
            ``build_avatar`` sets it on the seams ``seam_vertices`` finds only.
    Returns:
        (n, J) float64 non-negative weights, rows summing to 1 (equal to ``weights`` where mobility is 0).
    """
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu
    from scipy.spatial import cKDTree

    w0 = np.asarray(weights, dtype=np.float64)
    v = np.asarray(vertices, dtype=np.float64)
    b = np.asarray(body_vertices, dtype=np.float64)
    n = len(v)
    if w0.ndim != 2 or len(w0) != n or v.shape != (n, 3) or b.shape != (n, 3):
        raise ValueError(f"weights / vertices / body_vertices: expected (n, J), (n, 3), (n, 3); got {w0.shape}, "
                         f"{v.shape}, {b.shape}")
    floor = np.asarray(min_mobility, dtype=np.float64)
    if floor.shape not in ((), (n,)) or not np.isfinite(floor).all() or (floor < 0).any() or (floor > 1).any():
        raise ValueError(f"min_mobility: expected one value or ({n},) values in [0, 1], got shape {floor.shape}")
    offset_mobility = mobility(np.linalg.norm(v - b, axis=1), start_m, full_m)
    a = np.maximum(offset_mobility, floor)
    mobile = np.flatnonzero(offset_mobility > 0)  # the proximity links join loose clothing only
    if not (a > 0).any():
        return w0.copy()
    linkable = mobile if link_mask is None else mobile[np.asarray(link_mask, dtype=bool)[mobile]]
    from mgt.fitting.quality import mesh_edges

    edges = mesh_edges(faces)[0]  # cached per distinct faces (the template's, every call)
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
    walk = (sp.diags(1.0 / deg) @ adj).tocsr()  # D^-1 A, rows sum to 1 (vertices with links)
    # rows of mobility 0 are identity rows (x_i = w0_i): solve for the mobile rows M only, the others moved to the
    # right-hand side: (I + tau a_M (I - P_MM)) x_M = w0_M + tau a_M P_MF w0_F
    free = np.flatnonzero(a > 0)
    fixed = np.flatnonzero(a == 0)
    ta = tau * a[free]
    walk_m = walk[free]
    system = (sp.diags(1.0 + ta) - sp.diags(ta) @ walk_m[:, free]).tocsc()
    rhs = w0[free] + ta[:, None] * (walk_m[:, fixed] @ w0[fixed])
    used = np.flatnonzero(rhs.max(axis=0) > 0)
    out = w0.copy()
    out[np.ix_(free, used)] = splu(system).solve(np.asfortranarray(rhs[:, used]))
    out[free] = np.clip(out[free], 0.0, None)  # round-off only: the exact solution is non-negative
    out[free] /= out[free].sum(axis=1, keepdims=True)
    return out


def merge_influences(weights, rest_vertices, transforms, k: int = MAX_INFLUENCES, candidates: int = 8,
                     min_weight: float = MERGE_MIN_WEIGHT) -> tuple[np.ndarray, np.ndarray]:
    """At most ``k`` influences per vertex, merging bones that move alike instead of dropping the smallest.

    A vertex with at most ``k`` positive weights keeps them exactly; one with more drops those below
    ``min_weight`` first and, while more than ``k`` are left among its ``candidates`` largest (the others
    dropped), merges the pair ``(a, b)`` with the smallest ``w_a * d_ab`` (``w_b += w_a``): ``d_ab`` is the RMS over
    the poses of the distance between the vertex moved by bone ``a`` alone and by bone ``b`` alone, so merging moves
    the skinned vertex by at most ``w_a * d_ab`` (RMS) in those poses, and bones that move alike there (a twist bone
    and its limb, the pelvis and the lower spine) merge first. Weights stay non-negative and sum to 1 (renormalised).

    Args:
        weights: (n, J) non-negative dense weights, rows with a positive sum.
        rest_vertices: (n, 3) the vertices in the rest pose the transforms apply to.
        transforms: (P, J, 4, 4) skinning transforms (rest -> pose) of the stress poses the merge is judged in.
        k: influences kept (>= 1); candidates: bones considered per vertex (>= k); min_weight: where a vertex has
            more than ``k`` weights, smaller ones are dropped first (renormalised).
    Returns:
        joints (n, k) int64 (largest weight first; unused slots joint 0 with weight 0) and weights (n, k) float64.
    """
    w = np.asarray(weights, dtype=np.float64)
    r = np.asarray(rest_vertices, dtype=np.float64)
    t = np.asarray(transforms, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] == 0 or r.shape != (len(w), 3):
        raise ValueError(f"weights / rest_vertices: expected (n, J) and (n, 3), got {w.shape} and {r.shape}")
    if t.ndim != 4 or t.shape[1:] != (w.shape[1], 4, 4) or len(t) == 0:
        raise ValueError(f"transforms: expected (P, {w.shape[1]}, 4, 4) with P >= 1, got {t.shape}")
    if not (np.isfinite(w).all() and np.isfinite(r).all() and np.isfinite(t).all()) or (w < 0).any():
        raise ValueError("weights / rest_vertices / transforms: expected finite values (weights non-negative)")
    if k < 1 or candidates < k:
        raise ValueError(f"k / candidates: expected 1 <= k <= candidates, got {k}, {candidates}")
    if (w.sum(1) <= 0).any():
        raise ValueError(f"weights: {int((w.sum(1) <= 0).sum())} vertices have no positive weight")
    w = w.copy()
    over = np.flatnonzero((w > 0).sum(1) > k)  # rows with at most k weights are kept as they are
    kept = np.where(w[over] >= min_weight, w[over], 0.0)
    some = kept.sum(1) > 0  # (a row whose weights are all below min_weight keeps them)
    w[over[some]] = kept[some]
    count = (w > 0).sum(1)
    many = np.flatnonzero(count > k)
    if len(many):
        m = int(min(candidates, count[many].max()))
        idx = np.argsort(-w[many], axis=1, kind="stable")[:, :m]  # (v, m) the candidate bones
        ww = np.take_along_axis(w[many], idx, axis=1)  # (v, m)
        # x (v, m, 3P): the vertex moved by each candidate bone alone in each pose (float32: only ranked; one
        # transform column at a time, gathered per bone)
        cols = np.ascontiguousarray(t[:, :, :3, :].transpose(3, 1, 0, 2), dtype=np.float32).reshape(4, w.shape[1], -1)
        rf = r[many].astype(np.float32)
        x = cols[3][idx]
        for c in range(3):
            x += cols[c][idx] * rf[:, None, None, c]
        x -= x.mean(axis=1, keepdims=True)  # distances do not change; the Gram form below cancels less
        sq = (x * x).sum(-1)
        d2 = sq[:, :, None] + sq[:, None, :] - 2.0 * np.matmul(x, x.transpose(0, 2, 1))
        dist = np.sqrt(np.maximum(d2, 0.0) / len(t))  # (v, m, m) RMS distance of the two bones' motions
        dead = ww <= 0
        dist[:, np.arange(m), np.arange(m)] = np.inf  # a bone does not merge into itself, nor into a dead one
        dist[np.broadcast_to(dead[:, None, :], dist.shape)] = np.inf
        todo = np.flatnonzero((~dead).sum(1) > k)
        while len(todo):
            with np.errstate(invalid="ignore"):  # 0 * inf where a dead bone meets a dead one: set below
                cost = ww[todo, :, None] * dist[todo]  # (t, m, m): merge a (row) into b (column)
            cost[np.broadcast_to(dead[todo][:, :, None], cost.shape)] = np.inf
            flat = cost.reshape(len(todo), -1).argmin(axis=1)
            a, b = flat // m, flat % m
            ww[todo, b] += ww[todo, a]
            ww[todo, a] = 0.0
            dead[todo, a] = True
            dist[todo, :, a] = np.inf
            todo = todo[(~dead[todo]).sum(1) > k]
        full = np.zeros((len(many), w.shape[1]))
        np.put_along_axis(full, idx, ww, axis=1)
        w[many] = full
    # every row has at most k positive weights now: those, largest first (ties: the lower joint), the rest joint 0
    rows, cols = np.nonzero(w)  # row by row, columns increasing
    slot = np.arange(len(rows)) - np.searchsorted(rows, rows)
    joints = np.zeros((len(w), k), dtype=np.int64)
    out = np.zeros((len(w), k))
    joints[rows, slot] = cols
    out[rows, slot] = w[rows, cols]
    order = np.argsort(-out, axis=1, kind="stable")
    joints = np.take_along_axis(joints, order, axis=1)
    out = np.take_along_axis(out, order, axis=1)
    return np.where(out > 0, joints, 0), out / out.sum(axis=1, keepdims=True)


def seam_vertices(vertices, faces, rest_vertices, joints, weights, transforms, ratio: float = 2.0,
                  rings: int = 1) -> np.ndarray:
    """The stress test: where skinning with ``joints`` / ``weights`` stretches the mesh in the stress poses.

    Args:
        vertices: (n, 3) the mesh in its input pose (the reference edge lengths); faces: (m, 3).
        rest_vertices: (n, 3) the mesh in the rest pose; joints / weights: (n, K) influences.
        transforms: (P, J, 4, 4) skinning transforms (rest -> pose) of the stress poses.
        ratio: an edge longer than ``ratio`` times its input length in some pose marks its face's vertices.
        rings: the marked set grows by this many rings of mesh neighbours.
    Returns:
        (n,) bool: the vertices of the stretched faces, grown by ``rings``.
    """
    import scipy.sparse as sp

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and (f.min() < 0 or f.max() >= len(v))):
        raise ValueError(f"faces: expected (m, 3) indices into {len(v)} vertices, got {f.shape}")
    if ratio <= 1.0 or rings < 0:
        raise ValueError(f"ratio / rings: expected ratio > 1 and rings >= 0, got {ratio}, {rings}")
    r = np.asarray(rest_vertices, dtype=np.float64)
    j = np.asarray(joints, dtype=np.int64)
    w = np.asarray(weights, dtype=np.float64)
    t = np.asarray(transforms, dtype=np.float64)
    if r.shape != v.shape or j.shape != w.shape or j.ndim != 2 or len(j) != len(v):
        raise ValueError(f"rest_vertices / joints / weights: expected ({len(v)}, 3), (n, K), (n, K); got {r.shape}, "
                         f"{j.shape}, {w.shape}")
    if t.ndim != 4 or t.shape[2:] != (4, 4) or (j.size and (j.min() < 0 or j.max() >= t.shape[1])):
        raise ValueError(f"transforms: expected (P, J, 4, 4) covering the joints, got {t.shape}")
    e0 = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])  # (3m,) edge c of face i at c * m + i
    e1 = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    vt = np.ascontiguousarray(v.T)  # (3, n): coordinate planes gather fastest
    base = np.maximum(sum((vt[a, e0] - vt[a, e1]) ** 2 for a in range(3)), 1e-12)  # (3m,) squared input lengths
    n_j = t.shape[1]
    blend = sp.csr_matrix((w.ravel(), (np.repeat(np.arange(len(j)), j.shape[1]), j.ravel())), shape=(len(j), n_j))
    per_pose = (blend @ t[:, :, :3, :].transpose(1, 0, 2, 3).reshape(n_j, -1)).reshape(len(v), -1, 3, 4)
    posed = np.ascontiguousarray(np.einsum("npab,nb->apn", per_pose[..., :3], r)
                                 + per_pose[..., 3].transpose(2, 1, 0), dtype=np.float32)  # (3, P, n)
    length2 = sum((posed[a][:, e0] - posed[a][:, e1]) ** 2 for a in range(3))  # (P, 3m)
    stretched = (length2 > ratio * ratio * base).any(0).reshape(3, -1).any(0)  # (m,)
    marked = np.zeros(len(v), dtype=bool)
    marked[f[stretched].ravel()] = True
    for _ in range(int(rings)):
        marked[f[marked[f].any(1)].ravel()] = True
    return marked


__all__ = ["MAX_INFLUENCES", "MERGE_MIN_WEIGHT", "clothing_weights", "dense_weights", "merge_influences", "mobility",
           "seam_vertices", "top_influences"]
