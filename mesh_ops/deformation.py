"""The 9D deformation representation (DR) of a mesh relative to a reference, and its inverse.

Definitions (reference vertices ``q``, deformed vertices ``p``, undirected edges ``(i, j)``,
``e_ij = q_i - q_j``, positive cotangent-style weights ``c_ij = sexp(0.5 (cot a + cot b))``):

* Deformation gradient of vertex i: ``T_i = argmin sum_j c_ij |e'_ij - T e_ij|^2 + |n'_i - T n_i|^2``
  where ``n_i`` is the reference unit normal scaled by ``NORMAL_ROW_SCALE`` x the mean 1-ring edge length
  (and ``n'_i`` the same on the deformed mesh). The normal row makes the 3x3 system full rank.
* With ``exact=True`` (default) ``T`` gets the smallest (Frobenius) correction that makes the rebuild
  below reproduce ``p`` exactly (up to translation); ``exact=False`` keeps the plain local fit.
* Polar decomposition ``T_i = R_i S_i`` (``det R_i = +1``); ``log R_i`` as a rotation vector
  ``axis * angle``, with the axis sign and the branch ``angle + 2 pi k`` chosen consistently: breadth-first
  from a root vertex (per connected component), each vertex takes the equivalent rotation vector whose axis
  points like its parent's and whose angle is nearest to its parent's; or nearest to a given ``guide``.
* Packing: 3 entries of ``log R`` then the 6 upper-triangle entries of ``S`` (order ``SYM_INDEX``).
  The reference itself encodes to ``[0, 0, 0, 1, 0, 0, 1, 0, 1]`` at every vertex.
* Rebuild: ``p = argmin sum_(i,j) c_ij |(p_i - p_j) - (T_i + T_j) / 2 e_ij|^2`` with ``T = exp(log R) S``;
  the system matrix is the weighted graph Laplacian, factored once.
* Translation rule: a single-component mesh is placed with its vertex centroid at ``translation``
  (default: the reference centroid). Meshes with several components need one anchor vertex per
  component: each component is placed so its anchor sits at ``anchor_positions`` (default: the anchors'
  reference positions); a given ``translation`` then moves the whole result to that centroid.
"""

from __future__ import annotations

import warnings
from collections import OrderedDict

import numpy as np
import scipy.sparse as sp
import torch

from mesh_ops import checks
from mesh_ops.cotangent import cotangent_weights, positive_weights
from mesh_ops.normals import vertex_face_incidence, vertex_normals
from mesh_ops.rotations import SYM_INDEX, exp_so3_entries, log_so3, polar, sym_pack
from mesh_ops.sparse_solve import SparseCholesky, SparseMatrix, solve
from mesh_ops.topology import array_hash, bfs_levels, connected_components, unique_edges

NORMAL_ROW_SCALE = 0.3
IDENTITY_DR = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 1.0])
_TWO_PI = 2.0 * np.pi
_AXIS_EPS = 1e-9


def identity_dr(n: int, batch: tuple[int, ...] = ()) -> np.ndarray:
    """DR of an undeformed mesh: (*batch, n, 9) float64."""
    return np.broadcast_to(IDENTITY_DR, (*batch, n, 9)).copy()


class DRSystem:
    """Operators derived from one reference mesh, computed once and shared (see ``get_system``).

    Args:
        ref_vertices: (n, 3) reference (canonical) vertices.
        faces: (m, 3) triangles.
        anchors: optional (c,) vertex indices, one per connected component; required when c > 1.
    Raises:
        ValueError: bad shapes, indices, NaN/inf, unreferenced vertices, degenerate faces or 1-rings,
        several components without anchors.
    """

    def __init__(self, ref_vertices, faces, anchors=None):
        ref = checks.check_points(ref_vertices, "ref_vertices", batched=False)
        n = len(ref)
        faces = checks.check_faces(faces, n)
        self.n, self.ref, self.faces = n, ref, faces
        edges = unique_edges(faces)
        self.edges = edges
        degree = np.bincount(edges.ravel(), minlength=n)
        if (degree == 0).any():
            raise ValueError(f"faces: vertex {int(np.flatnonzero(degree == 0)[0])} is in no face")
        self.n_components, self.labels = connected_components(n, faces)
        self.anchors = self._check_anchors(anchors)
        self._check_degenerate()

        i, j = edges[:, 0], edges[:, 1]
        e = ref[i] - ref[j]  # (E, 3)
        self.edge_ref = e
        self.weights = positive_weights(cotangent_weights(ref, faces, edges))  # (E,)
        n_e = len(edges)
        # (n, E) unsigned incidence: sums per-edge quantities onto both endpoints.
        self.incidence = sp.csr_matrix(
            (np.ones(2 * n_e), (np.concatenate([i, j]), np.tile(np.arange(n_e), 2))), shape=(n, n_e)
        )
        self.degree = degree.astype(np.float64)
        self.vf = vertex_face_incidence(n, faces)
        self.normal_rows = self._normal_rows(ref)  # (n, 3)

        outer = self.weights[:, None, None] * e[:, :, None] * e[:, None, :]  # (E, 3, 3)
        a = (self.incidence @ outer.reshape(n_e, 9)).reshape(n, 3, 3)
        a += self.normal_rows[:, :, None] * self.normal_rows[:, None, :]
        cond = np.linalg.cond(a)
        if not np.all(cond < 1e12):
            bad = int(np.argmax(~(cond < 1e12)))
            raise ValueError(f"ref_vertices: degenerate 1-ring at vertex {bad} (condition number {cond[bad]:.3g})")
        self.a_inv = np.linalg.inv(a)  # (n, 3, 3)

        w = self.weights
        lap = sp.coo_matrix((np.concatenate([-w, -w]), (np.concatenate([i, j]), np.concatenate([j, i]))), (n, n))
        lap = (lap + sp.diags(np.asarray(-lap.sum(axis=1)).ravel())).tocsr()
        self.laplacian = lap
        self.free = np.setdiff1d(np.arange(n), self.anchors)
        self.solver = SparseCholesky(lap[self.free][:, self.free])
        self.rhs_op = SparseMatrix(self._rhs_matrix(i, j, e, w))
        self._corr_solver = None
        self._bfs: dict[tuple[int, ...], list[np.ndarray]] = {}

    # -- construction helpers -------------------------------------------------------------------------
    def _check_anchors(self, anchors) -> np.ndarray:
        if anchors is None:
            if self.n_components > 1:
                sizes = np.bincount(self.labels)
                raise ValueError(
                    f"faces: the mesh has {self.n_components} connected components (sizes {sizes.tolist()}); "
                    "pass anchors= with one vertex index per component, or keep one component"
                )
            return np.array([0], dtype=np.int64)
        arr = checks.to_numpy(anchors, "anchors").reshape(-1)
        if not np.issubdtype(arr.dtype, np.integer) or arr.min() < 0 or arr.max() >= self.n:
            raise ValueError(f"anchors: expected vertex indices in [0, {self.n - 1}], got {arr.tolist()}")
        arr = arr.astype(np.int64)
        if sorted(self.labels[arr].tolist()) != list(range(self.n_components)):
            raise ValueError(
                f"anchors: need exactly one vertex in each of the {self.n_components} components, "
                f"got components {self.labels[arr].tolist()}"
            )
        return arr

    def _check_degenerate(self) -> None:
        ref, faces = self.ref, self.faces
        diag = float(np.linalg.norm(ref.max(0) - ref.min(0)))
        if diag <= 0:
            raise ValueError("ref_vertices: all vertices coincide")
        a = ref[faces[:, 0]]
        area2 = np.linalg.norm(np.cross(ref[faces[:, 1]] - a, ref[faces[:, 2]] - a), axis=1)
        if (area2 <= 1e-12 * diag**2).any():
            raise ValueError(f"ref_vertices: face {int(np.argmin(area2))} has (near) zero area")

    def _normal_rows(self, verts: np.ndarray) -> np.ndarray:
        """Scaled normal rows ``unit normal * NORMAL_ROW_SCALE * mean 1-ring edge length``: (..., n, 3)."""
        i, j = self.edges[:, 0], self.edges[:, 1]
        lengths = np.linalg.norm(verts[..., i, :] - verts[..., j, :], axis=-1)  # (..., E)
        flat = lengths.reshape(-1, lengths.shape[-1]).T  # (E, B)
        mean_len = (self.incidence @ flat).T.reshape(*lengths.shape[:-1], self.n) / self.degree
        return vertex_normals(verts, self.faces, self.vf) * (NORMAL_ROW_SCALE * mean_len[..., None])

    def _rhs_matrix(self, i, j, e, w) -> sp.csr_matrix:
        """G (n, 3n): ``b_i = sum_j c_ij (T_i + T_j) / 2 e_ij`` row by row of T (see module docstring).

        Column ``3 v + k`` multiplies entry k of a row of ``T_v``.
        """
        rows = np.concatenate([i, j])
        nbrs = np.concatenate([j, i])
        vec = 0.5 * np.concatenate([w, w])[:, None] * np.concatenate([e, -e])  # (2E, 3): c_ij e_ij / 2
        k = np.arange(3)
        r = np.repeat(rows, 3)
        data = vec.reshape(-1)
        own = (3 * rows[:, None] + k).ravel()  # entry k of T_i's row
        other = (3 * nbrs[:, None] + k).ravel()  # entry k of T_j's row
        g = sp.coo_matrix(
            (np.concatenate([data, data]), (np.concatenate([r, r]), np.concatenate([own, other]))),
            shape=(self.n, 3 * self.n),
        )
        return g.tocsr()

    # -- operations --------------------------------------------------------------------------------------
    def roots(self, root=None) -> tuple[int, ...]:
        """One BFS root per component: given, or the vertex nearest each component's reference centroid."""
        if root is not None:
            arr = checks.to_numpy(root, "root").reshape(-1).astype(np.int64)
            in_range = arr.min() >= 0 and arr.max() < self.n
            if not in_range or sorted(self.labels[arr].tolist()) != list(range(self.n_components)):
                raise ValueError(
                    f"root: need one vertex index per connected component ({self.n_components}), got {arr.tolist()}"
                )
            return tuple(int(r) for r in arr)
        out = []
        for c in range(self.n_components):
            idx = np.flatnonzero(self.labels == c)
            centre = self.ref[idx].mean(0)
            out.append(int(idx[np.argmin(np.linalg.norm(self.ref[idx] - centre, axis=1))]))
        return tuple(out)

    def bfs(self, roots: tuple[int, ...]) -> tuple[list[np.ndarray], np.ndarray]:
        if roots not in self._bfs:
            self._bfs[roots] = bfs_levels(self.n, self.edges, np.array(roots))
        return self._bfs[roots]

    def correction_solver(self) -> SparseCholesky:
        """Factor of ``G G^T`` (anchors removed), used by the exact encoder; built on first use."""
        if self._corr_solver is None:
            g = self.rhs_op.scipy
            ggt = (g @ g.T).tocsr()
            self._corr_solver = SparseCholesky(ggt[self.free][:, self.free])
        return self._corr_solver


_SYSTEMS: OrderedDict[str, DRSystem] = OrderedDict()
_MAX_SYSTEMS = 8


def get_system(ref_vertices, faces, anchors=None) -> DRSystem:
    """Cached ``DRSystem`` keyed by a hash of (reference vertices, faces, anchors)."""
    ref = checks.check_points(ref_vertices, "ref_vertices", batched=False)
    f = checks.check_faces(faces, len(ref))
    anc = None if anchors is None else checks.to_numpy(anchors, "anchors").reshape(-1)
    key = array_hash(ref, f, np.zeros(0) if anc is None else anc)
    system = _SYSTEMS.get(key)
    if system is None:
        system = DRSystem(ref, f, anc)
        _SYSTEMS[key] = system
        if len(_SYSTEMS) > _MAX_SYSTEMS:
            _SYSTEMS.popitem(last=False)
    else:
        _SYSTEMS.move_to_end(key)
    return system


# ---------------------------------------------------------------------------------------------------
# encode
# ---------------------------------------------------------------------------------------------------
def _t_to_cols(t: np.ndarray) -> np.ndarray:
    """(B, n, 3, 3) -> (3n, 3B) with ``X[3v + k, 3b + c] = T[b, v, c, k]``."""
    b, n = t.shape[:2]
    return np.swapaxes(t, -1, -2).reshape(b, 3 * n, 3).transpose(1, 0, 2).reshape(3 * n, 3 * b)


def _cols_to_t(x: np.ndarray, b: int) -> np.ndarray:
    """Inverse of ``_t_to_cols``."""
    n = x.shape[0] // 3
    return np.swapaxes(x.reshape(3 * n, b, 3).transpose(1, 0, 2).reshape(b, n, 3, 3), -1, -2)


def _points_to_cols(p: np.ndarray) -> np.ndarray:
    """(B, n, 3) -> (n, 3B)."""
    return p.transpose(1, 0, 2).reshape(p.shape[1], -1)


def deformation_gradients(system: DRSystem, verts: np.ndarray, exact: bool = True) -> np.ndarray:
    """Per-vertex deformation gradients of ``verts`` (B, n, 3) relative to the reference: (B, n, 3, 3)."""
    bsz, n = verts.shape[0], system.n
    i, j = system.edges[:, 0], system.edges[:, 1]
    e_def = verts[:, i] - verts[:, j]  # (B, E, 3)
    outer = (system.weights[None, :, None, None] * e_def[..., :, None]) * system.edge_ref[None, :, None, :]
    n_e = len(i)
    m = system.incidence @ outer.transpose(1, 0, 2, 3).reshape(n_e, bsz * 9)  # (n, B*9)
    m = m.reshape(n, bsz, 3, 3).transpose(1, 0, 2, 3)
    m = m + system._normal_rows(verts)[..., :, None] * system.normal_rows[None, :, None, :]
    t = m @ system.a_inv[None]
    if exact:
        # Smallest change dT with G dT = L p - G T, so that the rebuild reproduces p exactly.
        resid = system.laplacian @ _points_to_cols(verts) - system.rhs_op.scipy @ _t_to_cols(t)  # (n, 3B)
        y = np.zeros_like(resid)
        y[system.free] = system.correction_solver().solve(resid[system.free])
        t = t + _cols_to_t(system.rhs_op.scipy.T @ y, bsz)
    return t


def choose_branch(rotvec: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Among the rotation vectors equivalent to ``rotvec``, the one that agrees best with ``ref``.

    Equivalent vectors are ``axis * (angle + 2 pi k)`` for integer k (k < 0 covers the flipped axis).
    The axis sign is taken to point like ``ref``'s axis, then k makes the angle nearest to ``|ref|``.
    Where ``rotvec`` is (near) the identity its axis is taken from ``ref`` (so a parent at 2 pi gives 2 pi).

    Args:
        rotvec: (N, 3) principal rotation vectors; ref: (N, 3) reference rotation vectors.
    Returns:
        (N, 3) float64.
    """
    theta = np.linalg.norm(rotvec, axis=1)
    ref_angle = np.linalg.norm(ref, axis=1)
    ref_axis = np.where(ref_angle[:, None] > _AXIS_EPS, ref / np.maximum(ref_angle, _AXIS_EPS)[:, None], 0.0)
    tiny = theta <= _AXIS_EPS
    axis = np.where(tiny[:, None], ref_axis, rotvec / np.maximum(theta, _AXIS_EPS)[:, None])
    theta = np.where(tiny, 0.0, theta)
    sign = np.where(np.einsum("ij,ij->i", axis, ref_axis) < 0, -1.0, 1.0)
    axis = axis * sign[:, None]
    theta = theta * sign
    k = np.round((ref_angle - theta) / _TWO_PI)
    return axis * (theta + _TWO_PI * k)[:, None]


def consistent_log(system: DRSystem, rotvec: np.ndarray, roots: tuple[int, ...]) -> np.ndarray:
    """Propagate branch choices breadth-first from ``roots``: (B, n, 3) principal -> consistent."""
    levels, parent = system.bfs(roots)
    out = rotvec.copy()
    for level in levels[1:]:
        ref = out[:, parent[level]]  # (B, L, 3)
        out[:, level] = choose_branch(rotvec[:, level].reshape(-1, 3), ref.reshape(-1, 3)).reshape(ref.shape)
    return out


def encode(ref_vertices, faces, vertices, *, guide=None, root=None, exact: bool = True, anchors=None):
    """9D deformation representation of ``vertices`` relative to ``ref_vertices``.

    Not differentiable (a data-side transform); the inverse ``DRDecoder.decode`` is.

    Args:
        ref_vertices: (n, 3) reference vertices (numpy or torch).
        faces: (m, 3) triangles shared by both meshes.
        vertices: (..., n, 3) deformed vertices.
        guide: optional (..., n, 3) rotation vectors or (..., n, 9) DRs; each vertex then takes the
            rotation branch nearest the guide's (e.g. encode a clothed mesh consistently with its body).
        root: optional BFS root vertex (one per component) for the propagation; default: the vertex
            nearest each component's reference centroid.
        exact: make ``decode(encode(V))`` reproduce V exactly (see module docstring).
        anchors: one vertex per component for meshes with several components.
    Returns:
        (..., n, 9) float64 numpy array, or a torch tensor (float64) if ``vertices`` is a tensor.
    """
    system = get_system(ref_vertices, faces, anchors)
    verts = checks.check_points(vertices, "vertices", n=system.n)
    batch = verts.shape[:-2]
    flat = verts.reshape(-1, system.n, 3)
    bsz = flat.shape[0]
    t = deformation_gradients(system, flat, exact=exact)
    r, s = polar(t.reshape(-1, 3, 3))
    principal = log_so3(r).reshape(bsz, system.n, 3)
    if guide is not None:
        g = checks.to_numpy(guide, "guide")
        if g.shape[-1] not in (3, 9) or g.shape[:-1] != (*batch, system.n):
            raise ValueError(f"guide: expected shape {(*batch, system.n)} + (3,) or (9,), got {tuple(g.shape)}")
        g = g[..., :3].astype(np.float64).reshape(-1, 3)
        checks.check_finite(g, "guide")
        log_r = choose_branch(principal.reshape(-1, 3), g).reshape(bsz, system.n, 3)
    else:
        log_r = consistent_log(system, principal, system.roots(root))
    dr = np.concatenate([log_r, sym_pack(s).reshape(bsz, system.n, 6)], axis=-1).reshape(*batch, system.n, 9)
    if isinstance(vertices, torch.Tensor):
        return torch.from_numpy(dr).to(vertices.device)
    return dr


# ---------------------------------------------------------------------------------------------------
# decode
# ---------------------------------------------------------------------------------------------------
class DRDecoder:
    """Rebuilds vertices from DRs (DR -> vertices); the system is factored once per reference (shared cache).

    Formerly ``Reconstructor`` (a deprecated alias for one release; ``mgt.Reconstructor`` is the unrelated
    user-facing reconstruction API).

    Args:
        ref_vertices: (n, 3) reference vertices; faces: (m, 3); anchors: see module docstring.
    """

    def __init__(self, ref_vertices, faces, anchors=None):
        self.system = get_system(ref_vertices, faces, anchors)
        s = self.system
        self.n = s.n
        self.faces = s.faces
        self._free = torch.from_numpy(s.free)
        self._labels = torch.from_numpy(s.labels)
        self._ref_centroid = torch.from_numpy(s.ref.mean(0))
        self._ref_anchor_pos = torch.from_numpy(s.ref[s.anchors])
        self._has_anchor_rule = s.n_components > 1 or anchors is not None

    def encode(self, vertices, **kwargs):
        """``encode`` against this reconstructor's reference (same keyword arguments)."""
        return encode(self.system.ref, self.system.faces, vertices,
                      anchors=None if not self._has_anchor_rule else self.system.anchors, **kwargs)

    def decode(self, dr, translation=None, anchor_positions=None):
        """Vertices from DRs; differentiable in ``dr`` (and ``translation``, ``anchor_positions``).

        Args:
            dr: (B, n, 9) or (n, 9), numpy or torch (any float dtype; computed in float64).
            translation: optional (B, 3) or (3,) target vertex centroid.
            anchor_positions: optional (B, c, 3) or (c, 3) positions of the anchor vertices
                (meshes built with ``anchors`` only).
        Returns:
            (B, n, 3) or (n, 3), numpy float64 for numpy input, else a tensor of ``dr``'s dtype.
        """
        as_numpy = not isinstance(dr, torch.Tensor)
        x = _as_tensor(dr, "dr")
        unbatched = x.dim() == 2
        if unbatched:
            x = x[None]
        if x.dim() != 3 or x.shape[1:] != (self.n, 9):
            raise ValueError(f"dr: expected shape (B, {self.n}, 9) or ({self.n}, 9), got {tuple(np.shape(dr))}")
        _check_finite_tensor(x, "dr")
        out_dtype = x.dtype
        x = x.to(torch.float64)
        bsz = x.shape[0]
        cols = _dr_to_cols(x)  # (3n, 3B)
        rhs = self.system.rhs_op @ cols  # (n, 3B)
        sol = solve(self.system.solver, rhs[self._free].contiguous())
        p = torch.zeros(self.n, 3 * bsz, dtype=torch.float64).index_copy(0, self._free, sol)
        p = p.reshape(self.n, bsz, 3).permute(1, 0, 2)  # (B, n, 3), anchors at the origin
        if self._has_anchor_rule:
            pos = self._ref_anchor_pos if anchor_positions is None else _batched_vec(
                anchor_positions, "anchor_positions", bsz, (len(self.system.anchors), 3))
            pos = pos.expand(bsz, -1, -1)
            p = p + pos[:, self._labels]
            if translation is not None:
                p = p - p.mean(1, keepdim=True) + _batched_vec(translation, "translation", bsz, (3,))[:, None]
        else:
            if anchor_positions is not None:
                raise ValueError("anchor_positions: this DRDecoder was built without anchors")
            target = self._ref_centroid if translation is None else _batched_vec(translation, "translation", bsz, (3,))
            p = p - p.mean(1, keepdim=True) + target.reshape(-1, 1, 3)
        if unbatched:
            p = p[0]
        if as_numpy:
            return p.detach().numpy()
        return p.to(out_dtype)


def _dr_to_cols(dr: torch.Tensor) -> torch.Tensor:
    """T = exp(log R) S from DRs (B, n, 9), laid out as ``X[3v + k, 3b + c] = T[b, v, c, k]`` (3n, 3B).

    Works on component planes (9, B, n): element-wise torch ops on contiguous planes are much faster
    on the CPU than batched 3x3 products.
    """
    bsz, n = dr.shape[:2]
    comp = dr.permute(2, 0, 1).contiguous()  # (9, B, n)
    r = exp_so3_entries(comp[0], comp[1], comp[2])  # 9 x (B, n), row-major
    s = [[None] * 3 for _ in range(3)]
    for idx, (a, b) in enumerate(SYM_INDEX):
        s[a][b] = s[b][a] = comp[3 + idx]
    t = [r[3 * c] * s[0][k] + r[3 * c + 1] * s[1][k] + r[3 * c + 2] * s[2][k] for c in range(3) for k in range(3)]
    t = torch.stack(t).reshape(3, 3, bsz, n)  # (c, k, B, n)
    return t.permute(3, 1, 2, 0).reshape(3 * n, 3 * bsz)


def _as_tensor(x, name: str) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        if not torch.is_floating_point(x):
            raise ValueError(f"{name}: expected a floating-point tensor, got {x.dtype}")
        return x
    arr = checks.to_numpy(x, name)
    if not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{name}: expected numbers, got dtype {arr.dtype}")
    return torch.from_numpy(arr.astype(np.float64))


def _check_finite_tensor(x: torch.Tensor, name: str) -> None:
    bad = ~torch.isfinite(x.detach())
    if bad.any():
        first = tuple(int(i) for i in torch.nonzero(bad)[0])
        raise ValueError(f"{name}: contains NaN or inf (first at index {first})")


def _batched_vec(x, name: str, bsz: int, shape: tuple[int, ...]) -> torch.Tensor:
    """Validate (B, *shape) or (*shape) and return float64 (B, *shape)."""
    t = _as_tensor(x, name).to(torch.float64)
    if tuple(t.shape) == shape:
        t = t.expand(bsz, *shape)
    if tuple(t.shape) != (bsz, *shape):
        raise ValueError(f"{name}: expected shape {(bsz, *shape)} or {shape}, got {tuple(t.shape)}")
    _check_finite_tensor(t, name)
    return t


_DEPRECATED = {"Reconstructor": "DRDecoder"}  # old name -> new name, kept for one release


def _deprecated_alias(name: str, stacklevel: int = 3):
    """The object behind a deprecated name of this module (``Reconstructor`` -> ``DRDecoder``), with a
    ``DeprecationWarning``; None for any other name."""
    new = _DEPRECATED.get(name)
    if new is None:
        return None
    warnings.warn(f"mesh_ops: {name} is deprecated, use {new} (the same class); the old name goes in the next "
                  "release", DeprecationWarning, stacklevel=stacklevel)
    return globals()[new]


def __getattr__(name: str):
    obj = _deprecated_alias(name)
    if obj is None:
        raise AttributeError(f"module 'mesh_ops.deformation' has no attribute {name!r}")
    return obj
