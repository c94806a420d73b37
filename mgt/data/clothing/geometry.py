"""Rest-pose geometry a garment is placed on: per-body and per-phenotype data, computed once and cached.

``_BodyCache`` holds what depends on the body model only (skinning-weight groups of the arms, hands, head and
neck, the edge graph and its Laplacian smoothing operator, the canonical template); ``_Geometry`` what depends
on one phenotype (rest vertices and joints, smoothed normals, the torso / limb / head coordinates, crotch height,
skirt axis, concavity depth, shoe fill and the free space along each normal, found by ray casting with trimesh).
``_body_cache`` and ``_geometry`` return cached instances (a small LRU cache of phenotypes).
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import scipy.sparse as sp
import torch

from mesh_ops.normals import face_normals, vertex_face_incidence, vertex_normals
from mesh_ops.topology import adjacency, unique_edges
from mgt.data.clothing.config import ClothingConfig

_ADULT_HEIGHT = 1.6  # metres; shorter bodies get proportionally thinner garments

_ARM_PREFIX = ("shoulder", "upperarm", "lowerarm", "wrist", "finger", "metacarpal", "thumb")
_HAND_PREFIX = ("wrist", "finger", "metacarpal", "thumb")
_HEAD_PREFIX = ("head", "eye", "jaw", "tongue")


def _bone_mask(labels, prefixes) -> np.ndarray:
    return np.array([b.split(".")[0].rstrip("0123456789-") in prefixes for b in labels])


class _BodyCache:
    """Phenotype-independent data: skinning-weight groups, graph operators, fold coordinates."""

    def __init__(self, body):
        self.n = body.n_vertices
        self.faces = np.asarray(body.faces, dtype=np.int64)
        labels = [str(b) for b in body.bone_labels]
        self.bone_index = {b: i for i, b in enumerate(labels)}
        w = body.skinning_weights()

        def group(prefixes):  # summed weight, snapped to exactly 0 / 1 within round-off
            s = np.clip(w[:, _bone_mask(labels, prefixes)].sum(1), 0.0, 1.0)
            return np.where(s < 1e-9, 0.0, np.where(s > 1.0 - 1e-9, 1.0, s))

        self.w_arm = group(_ARM_PREFIX)
        self.w_hand = group(_HAND_PREFIX)
        self.w_head = group(_HEAD_PREFIX)
        self.w_neck = group(("neck",))
        self.edges = unique_edges(self.faces)
        adj = adjacency(self.n, self.edges).tocsr()
        adj.sort_indices()
        self.adj = adj
        deg = np.asarray(adj.sum(1)).ravel()
        # One Laplacian smoothing step x <- (x + mean of neighbours) / 2, as a sparse operator.
        self.smooth = (0.5 * sp.identity(self.n) + 0.5 * sp.diags(1.0 / deg) @ adj).tocsr()
        self.vf = vertex_face_incidence(self.n, self.faces)
        self.rows = np.repeat(np.arange(self.n), np.diff(adj.indptr))  # row of each CSR entry
        self.canonical = np.asarray(body.template_vertices, dtype=np.float64)


class _Geometry:
    """Rest-pose geometry of one phenotype: vertices, joints, smoothed normals, body coordinates, clearance."""

    def __init__(self, body, bc: _BodyCache, phenotype: torch.Tensor, cfg: ClothingConfig):
        params = body.default_params(1)
        params.phenotype = phenotype.reshape(1, -1).to(torch.float64)
        with torch.no_grad():
            v, j = body.pose_with_joints(params)
        self.v = v[0].numpy().astype(np.float64)
        self.j = j[0].numpy().astype(np.float64)
        bi = bc.bone_index
        jp = lambda name: self.j[bi[name]]  # noqa: E731
        x, y, z = self.v.T
        self.side = np.where(x >= 0, 1.0, -1.0)  # +1: left (+X), -1: right
        # Torso coordinate.
        self.z_hip = 0.5 * (jp("upperleg01.L")[2] + jp("upperleg01.R")[2])
        self.z_neck = jp("neck01")[2]
        self.tau = (z - self.z_hip) / (self.z_neck - self.z_hip)
        self.size = float(min(1.0, np.ptp(z) / _ADULT_HEIGHT))  # garment thickness scale
        # Limb coordinates (left chain for x >= 0, right chain otherwise).
        self.arm = np.empty(bc.n)
        self.leg = np.empty(bc.n)
        self.leg_chain = {}
        for s, sfx in ((1.0, "L"), (-1.0, "R")):
            m = self.side == s
            arm = np.stack([jp(f"upperarm01.{sfx}"), jp(f"lowerarm01.{sfx}"), jp(f"wrist.{sfx}")])
            leg = np.stack([jp(f"upperleg01.{sfx}"), jp(f"lowerleg01.{sfx}"), jp(f"foot.{sfx}")])
            self.arm[m] = _chain_coordinate(self.v[m], arm)
            self.leg[m] = _chain_coordinate(self.v[m], leg)
            self.leg_chain[s] = leg
        self.leg_z = 0.5 * (self.leg_chain[1.0][:, 2] + self.leg_chain[-1.0][:, 2])  # hip, knee, ankle heights
        # Smoothed normals; the feet (a fine mesh with toes) get more steps so shoes enclose the toes.
        nrm = vertex_normals(self.v, bc.faces, bc.vf)
        for _ in range(cfg.normal_smoothing):
            nrm = bc.smooth @ nrm
            nrm /= np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-12
        feet = (self.leg > 1.85)[:, None]
        for _ in range(3 * cfg.normal_smoothing):
            nrm = np.where(feet, bc.smooth @ nrm, nrm)
            nrm /= np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-12
        self.normals = nrm
        # Head coordinates: u (0 at the head joint, 1 at the top), frontness f (+1 at the face, -1 at the back).
        head = bc.w_head > 0.5
        hj = jp("head")
        top = self.v[head, 2].max()
        self.head_u = (z - hj[2]) / (top - hj[2])
        upper = head & (self.head_u > 0.2)
        ymin, ymax = self.v[upper, 1].min(), self.v[upper, 1].max()
        self.head_cy = 0.5 * (ymin + ymax)
        self.head_f = -(y - self.head_cy) / (0.5 * (ymax - ymin))
        self.head_half_width = np.abs(self.v[upper, 0] - hj[0]).max()
        self.head_x = hj[0]
        # Neck base: the height of the neck01 joint, centred on the neck's cross-section there (the joint itself
        # sits near the back of the neck).
        self.neck_base = jp("neck01").copy()
        neck = (bc.w_neck > 0.5) & (np.abs(z - self.neck_base[2]) < 0.03)
        if neck.sum() >= 8:
            lo, hi = self.v[neck, :2].min(0), self.v[neck, :2].max(0)
            self.neck_base[:2] = 0.5 * (lo + hi)
            self.neck_radius = float(np.median(np.linalg.norm(self.v[neck, :2] - self.neck_base[:2], axis=1)))
        else:  # pragma: no cover - every Anny phenotype has a neck
            self.neck_radius = 0.055
        # Crotch height: the lowest mesh edge that crosses the mid-plane (where the legs part in the topology,
        # whether or not the thighs touch).
        trunk = (bc.w_arm < 0.5) & (bc.w_head + bc.w_neck < 0.5)
        e = bc.edges
        cross = (x[e[:, 0]] * x[e[:, 1]] <= 0) & trunk[e[:, 0]] & trunk[e[:, 1]]
        cross &= (z[e[:, 0]] < self.z_hip + 0.1) & (np.abs(x[e[:, 0]]) < 0.05)
        self.z_crotch = float(z[e[cross]].min()) if cross.any() else self.z_hip - 0.08
        self.trunk = trunk
        # Body vertical axis for skirts (centre of the hip cross-section).
        band = trunk & (z > self.z_crotch + 0.02) & (z < self.z_hip + 0.1)
        self.axis = np.array([0.5 * (x[band].min() + x[band].max()), 0.5 * (y[band].min() + y[band].max())])
        # Depth of concavities (cleavage, small of the back, gluteal cleft): how far a smoothed surface lies
        # outside the body along the normal; loose layers bridge them.
        sm = self.v
        for _ in range(12):
            sm = bc.smooth @ sm
        self.concavity = np.maximum(np.einsum("ij,ij->i", sm - self.v, self.normals), 0.0)
        # Shoe shape: the convex hull of each foot (toes merged, arch filled): distance along the normal to it.
        self.shoe_fill = np.zeros(bc.n)
        for s_ in (1.0, -1.0):
            feet = np.flatnonzero((self.leg > 1.9) & (self.side == s_) & (bc.w_arm < 0.5))
            if len(feet) >= 4:
                self.shoe_fill[feet] = _hull_depth(self.v[feet], self.normals[feet])
        # Free space in front of each vertex along its smoothed normal (inf where the ray leaves the body).
        self.clearance = _clearance(self.v, bc.faces, self.normals)
        fn = face_normals(self.v, bc.faces)
        self.face_normals = fn / (np.linalg.norm(fn, axis=1, keepdims=True) + 1e-300)
        # Per-edge lengths in CSR order (for the slope limiter).
        self.edge_len = np.linalg.norm(self.v[bc.adj.indices] - self.v[bc.rows], axis=1)


def _chain_coordinate(p: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """Position of points along a joint chain: k + t on segment k (t in [0, 1]), extrapolated before the first and
    after the last joint; the segment is the nearest one.

    Args:
        p: (m, 3) points; joints: (k+1, 3) joint positions along the chain.
    Returns:
        (m,) coordinates (0 at the first joint, k at the last).
    """
    best = np.full(len(p), np.inf)
    coord = np.zeros(len(p))
    k = len(joints) - 1
    for s in range(k):
        a, b = joints[s], joints[s + 1]
        ab = b - a
        t = (p - a) @ ab / (ab @ ab)
        tc = np.clip(t, 0.0, 1.0)
        dist = np.linalg.norm(p - (a + tc[:, None] * ab), axis=1)
        lo = -np.inf if s == 0 else 0.0
        hi = np.inf if s == k - 1 else 1.0
        better = dist < best - 1e-9
        best = np.where(better, dist, best)
        coord = np.where(better, s + np.clip(t, lo, hi), coord)
    return coord


def _hull_depth(p: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Distance (m,) from points inside their convex hull along their normals to the hull's surface."""
    import trimesh

    hull = trimesh.Trimesh(p, process=False).convex_hull
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        rmi = RayMeshIntersector(hull)
    except Exception:  # pragma: no cover
        rmi = hull.ray
    origins = p - 1e-4 * normals
    _, ray, loc = rmi.intersects_id(origins, normals, multiple_hits=False, return_locations=True)
    out = np.zeros(len(p))
    out[ray] = np.maximum(np.linalg.norm(loc - origins[ray], axis=1) - 1e-4, 0.0)
    return out


def _clearance(v: np.ndarray, faces: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Distance (n,) from each vertex along its normal to the body surface (inf when the ray escapes)."""
    import trimesh

    mesh = trimesh.Trimesh(v, faces, process=False)
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        rmi = RayMeshIntersector(mesh)
    except Exception:  # pragma: no cover - embreex is a dependency; fall back to the slow pure-numpy caster
        rmi = mesh.ray
    eps = 1e-3
    origins = v + eps * normals
    tri, ray, loc = rmi.intersects_id(origins, normals, multiple_hits=False, return_locations=True)
    out = np.full(len(v), np.inf)
    out[ray] = np.linalg.norm(loc - origins[ray], axis=1) + eps
    return out


_BODY_CACHE: dict = {}
_GEOM_CACHE: OrderedDict = OrderedDict()
_GEOM_CACHE_SIZE = 8


def _body_cache(body) -> _BodyCache:
    entry = _BODY_CACHE.get(id(body))
    if entry is None or entry[0] is not body:  # the entry keeps the body alive, so its id is not reused
        entry = (body, _BodyCache(body))
        _BODY_CACHE[id(body)] = entry
    return entry[1]


def _geometry(body, bc: _BodyCache, phenotype: torch.Tensor, cfg: ClothingConfig) -> _Geometry:
    key = (id(bc), phenotype.numpy().tobytes(), cfg.normal_smoothing)
    if key in _GEOM_CACHE:
        _GEOM_CACHE.move_to_end(key)
        return _GEOM_CACHE[key]
    g = _Geometry(body, bc, phenotype, cfg)
    _GEOM_CACHE[key] = g
    while len(_GEOM_CACHE) > _GEOM_CACHE_SIZE:
        _GEOM_CACHE.popitem(last=False)
    return g
