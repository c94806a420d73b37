"""Anny's COCO-17 keypoints: the regressor over the template vertices and a forward-kinematics fast path.

Owns what needs Anny's internals (``AnnyBody._model``): ``coco17_regressor`` (Anny's ``KeypointsRegressor.coco``
moved onto the template vertices, the eyes refitted off the eyeballs), ``anny_full_vertices`` (all of Anny's
vertices, eyeballs included) and ``AnnyKeypoints`` (keypoints of a fixed phenotype by forward kinematics only).
Callers use the public ``AnnyBody.keypoint_regressor()`` / ``AnnyBody.keypoint_kinematics()``; rows are in
``mgt.keypoint_layouts.COCO17_NAMES`` order.

``mgt.body.anny_backend`` imports this module, never the other way round: the functions here take the body (an
``AnnyBody``, typed as its ``BodyModel`` interface) as an argument.
"""

from __future__ import annotations

import numpy as np
import torch

from mesh_ops.cache import cached_arrays
from mesh_ops.topology import array_hash
from mgt.body.base import BodyModel
from mgt.keypoint_layouts import COCO17_NAMES

_EYE_RADIUS = 0.03  # metres: template vertices around an eye that may carry its refitted regression weights


def anny_full_vertices(model, phenotype: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """All of Anny's vertices (eyeballs included): (B, V_full, 3) for phenotypes (B, P) and bone rotations (B, J, 3)."""
    transforms = pose_inputs(torch.as_tensor(rotations))
    with torch.no_grad():
        out = model(pose_parameters=transforms, phenotype_kwargs=torch.as_tensor(phenotype, dtype=torch.float64))
    return out["vertices"].detach().double().cpu().numpy()


_REGRESSOR_VERSION = 1  # bump when coco17_regressor's construction changes: older cache files are then unused


def coco17_regressor(body: BodyModel, cache_dir=None) -> np.ndarray:
    """Anny's COCO regressor moved onto the template vertices (Anny's own vertex set includes the eyeballs): (17, n).

    Built once per Anny data set and kept in the cache folder (``cache_dir``, default ``mesh_ops.cache``:
    ``$MGT_CACHE_DIR`` or ``~/.cache/mgt``), keyed by a hash of Anny's version and regressor, the template and this
    construction's version; an unwritable folder only costs the rebuild (~0.1-0.2 s) next time.

    Anny ships ``data/keypoints/coco.pth`` (``anny.KeypointsRegressor.coco``): per COCO joint, weights over its
    vertices that sum to 1. All of them lie on the body surface (the template) except for the two eyes, whose weights
    are 70 % on the eyeballs. For those, affine weights (summing to 1) over the template vertices within 3 cm of the
    eye are solved by least squares so that they reproduce Anny's eye keypoint over random phenotypes and head poses
    (residual below 1 mm; affine weights follow any rigid motion of the head exactly).
    """
    import anny

    model = body._model
    reg = anny.KeypointsRegressor.coco(model)
    labels = list(reg.labels)
    missing = [n for n in COCO17_NAMES if n not in labels]
    if missing:
        raise ValueError(f"body: Anny's COCO regressor lacks {missing}")
    full = reg.regression_weights.detach().double().cpu().numpy()[[labels.index(n) for n in COCO17_NAMES]]
    index_map = np.asarray(body.index_map)
    rows = (len(COCO17_NAMES), len(index_map))
    return cached_arrays("anny/coco17_regressor", _regressor_key(body, full, index_map),
                         lambda: {"weights": _build_regressor(body, full, index_map)},
                         lambda a: _is_regressor(a.get("weights"), rows), cache_dir)["weights"]


def anny_cache_key(*arrays: np.ndarray) -> str:
    """A cache key (``mesh_ops.topology.array_hash``) of what Anny-derived data depend on: the installed Anny's
    version and ``arrays`` (its data, a construction version)."""
    import anny

    version = np.frombuffer(str(getattr(anny, "__version__", "?")).encode(), np.uint8)
    return array_hash(version, *(np.ascontiguousarray(a) for a in arrays))


def _regressor_key(body: BodyModel, full: np.ndarray, index_map: np.ndarray) -> str:
    """Cache key of the regressor: Anny's version, its regressor, the template and this construction's version."""
    return anny_cache_key(np.array([_REGRESSOR_VERSION], np.int64), full, np.asarray(index_map, np.int64),
                          np.asarray(body.template_vertices, np.float64), np.array([_EYE_RADIUS]))


def _is_regressor(arr, shape: tuple[int, int]) -> bool:
    """A finite float64 array of ``shape`` whose rows sum to 1."""
    return (arr is not None and arr.shape == shape and arr.dtype == np.float64 and bool(np.isfinite(arr).all())
            and bool(np.allclose(arr.sum(axis=1), 1.0, atol=1e-6)))


def _build_regressor(body: BodyModel, full: np.ndarray, index_map: np.ndarray) -> np.ndarray:
    out = full[:, index_map].copy()
    off_template = np.abs(out.sum(axis=1) - 1.0) > 1e-3
    if off_template.any():
        rng = np.random.default_rng(0)
        n_samples = 12
        phen = np.concatenate([np.full((1, len(body.phenotype_labels)), 0.5),
                               rng.uniform(0.0, 1.0, (n_samples - 1, len(body.phenotype_labels)))])
        rot = np.zeros((n_samples, len(body.bone_labels), 3))
        head = [i for i, b in enumerate(body.bone_labels) if b.startswith(("neck", "head"))]
        rot[1:, head] = rng.uniform(-0.3, 0.3, (n_samples - 1, len(head), 3))
        params = body.default_params(n_samples)
        params.phenotype, params.bone_rotations = torch.as_tensor(phen), torch.as_tensor(rot)
        with torch.no_grad():
            verts = body.pose_all_vertices(params)[0].numpy()  # (S, V_full, 3)
        target = np.einsum("kv,svd->skd", full, verts)  # (S, 17, 3)
        tv = verts[:, index_map]  # (S, n, 3)
        for k in np.nonzero(off_template)[0]:
            w0 = out[k] / out[k].sum()
            cand = np.union1d(np.nonzero(out[k])[0], np.nonzero(np.linalg.norm(tv[0] - target[0, k], axis=1)
                                                                < _EYE_RADIUS)[0])
            a = np.concatenate([tv[:, cand, c] for c in range(3)])  # (3S, C)
            y = np.concatenate([target[:, k, c] for c in range(3)])
            ridge = 1e-2
            a = np.vstack([a, 100.0 * np.ones((1, len(cand))), ridge * np.eye(len(cand))])
            y = np.concatenate([y, [100.0], ridge * w0[cand]])
            # the ridge rows make the problem well posed: its normal equations (C x C) instead of an SVD of the
            # (3S + 1 + C) x C matrix (~40x faster, the same weights to ~1e-12)
            w = np.linalg.solve(a.T @ a, a.T @ y)
            out[k] = 0.0
            out[k, cand] = w
    return out


class AnnyKeypoints:
    """Anny's COCO keypoints without skinning every vertex (for stages with a fixed phenotype and no mask).

    Skinning is linear in the rest vertices and the keypoints are linear in the skinned vertices, so
    ``kp_k = sum_j T_j Q_kj`` with the bone transforms ``T_j = W_j P_j^-1`` (posed pose times inverse rest pose,
    4 x 4) and ``Q_kj = sum_i W_ki w_ij [r_i; 1]`` (``W`` the regressor, ``w`` the skinning weights, ``r`` the rest
    vertices of the phenotype). Per phenotype, ``Q'_kj = P_j^-1 Q_kj`` and the constant parts of the chain are
    computed once; an evaluation then runs only the forward kinematics, written here for Anny's ``local-ref``
    parameterisation (bone rotations about world-aligned rest axes, no bone translations):

        W_0 = [U_0^T D_0 U_0 | 0],   W_c = W_p K_c,   K_c = [U_p^T D_c U_c | U_p^T A_p (h_c - h_p)],

    with ``D`` the bones' rotation matrices, ``U`` Anny's reference orientations, ``h`` the rest bone heads and
    ``A_p = U_p R_p^T`` (``A_0 = I``), one batched 4 x 4 product per depth level of the skeleton, and
    ``kp = sum_j W_j Q'_kj`` as one matrix product. The same algebra as Anny's own ``forward_kinematic`` with far
    fewer, larger operations (about 4x faster forward and backward for one body); ``tests/test_fit.py`` checks it
    against posing the mesh.

    Args:
        body: the ``AnnyBody``; w: (17, n) regressor over its template vertices (``coco17_regressor``).
    """

    def __init__(self, body: BodyModel, w: np.ndarray):
        self.body, self.m = body, body._model
        if getattr(self.m, "pose_parameterization", "local-ref") != "local-ref":
            raise ValueError(f"AnnyKeypoints: expected Anny's 'local-ref' pose parameterization, got "
                             f"{self.m.pose_parameterization!r}")
        self.index = torch.as_tensor(np.asarray(body.index_map))
        used = np.nonzero(np.abs(w).sum(axis=0) > 0)[0]
        self.used = torch.as_tensor(used)
        self.w = torch.as_tensor(w[:, used])  # (17, U)
        self.skin = torch.as_tensor(body.skinning_weights()[used])  # (U, J)
        self.n_bones = len(body.bone_labels)
        levels, (local, order, _, parent) = self.m.kinematic_chain_levels, self.m.kinematic_chain_indices
        self.levels = [(int(a), int(b)) for a, b in levels]
        self.local, self.order = local.to(torch.int64), order.to(torch.int64)
        self.parent = parent.to(torch.int64)
        ref = self.m.reference_bone_orientations
        self.ref = None if ref is None else ref.detach().to(torch.float64).cpu()
        self._key, self._cache = None, None

    def prepare(self, phenotype: torch.Tensor) -> dict:
        """The per-phenotype constants of :meth:`keypoints` for phenotypes (B', P), cached for the last phenotype.

        Returns a dict: ``Qp`` (B', J 4, 17) the ``Q'`` in the chain's depth order, ``Ut``
        (B', J, 3, 3) ``U_p^T`` per bone (the root's ``U_0^T``), ``U`` (B', J, 3, 3), ``kt`` (B', J, 3) the
        translations of ``K`` (root: 0), all in the depth order.
        """
        key = phenotype.detach().cpu().numpy().tobytes()
        if key != self._key:
            m = self.m
            with torch.no_grad():
                eye = pose_inputs(torch.zeros(phenotype.shape[0], self.n_bones, 3, dtype=torch.float64))
                _, phen, local, facial = m.get_tensor_inputs(eye, phenotype.detach(), None, None)
                P, r = self.body.rest_model(m._get_phenotype_blendshape_coefficients(phen, local, facial))
                P = P.to(torch.float64)  # (B', J, 4, 4)
                r = r.to(torch.float64)[:, self.index][:, self.used]  # (B', U, 3)
                rh = torch.cat([r, torch.ones_like(r[..., :1])], dim=-1)
                # q_kj = sum_u w_ku skin_uj rh_u, as one matrix product over u (a three-operand einsum is ~20x slower)
                q = torch.einsum("bkud,uj->bkjd", self.w[None, :, :, None] * rh[:, None], self.skin)  # (B', 17, J, 4)
                R, h = P[..., :3, :3], P[..., :3, 3]
                U = R if self.ref is None else self.ref.expand_as(R)
                A = U @ R.transpose(-1, -2)
                A[:, 0] = torch.eye(3, dtype=torch.float64)
                par = self.parent
                q_off = (A[:, par] @ (h - h[:, par]).unsqueeze(-1)).squeeze(-1)  # (B', J, 3)
                Ut = U[:, par].transpose(-1, -2).clone()
                Ut[:, 0] = U[:, 0].transpose(-1, -2)
                kt = (Ut @ q_off.unsqueeze(-1)).squeeze(-1)
                kt[:, 0] = 0.0
                # Q'_kj = P_j^-1 Q_kj = [R_j^T (q_xyz - h_j q_w); q_w]
                qx = torch.einsum("bjdc,bkjd->bkjc", R, q[..., :3] - h.unsqueeze(1) * q[..., 3:])
                qp = torch.cat([qx, q[..., 3:]], dim=-1)  # (B', 17, J, 4)
                o = self.order
                b = qp.shape[0]
                cache = {"Qp": qp[:, :, o].reshape(b, 17, -1).transpose(1, 2).contiguous(),
                         "Ut": Ut[:, o].contiguous(), "U": U[:, o].contiguous(), "kt": kt[:, o].contiguous()}
            self._key, self._cache = key, cache
        return self._cache

    def _constant_transforms(self, c: dict, rotations: torch.Tensor) -> torch.Tensor:
        """K (B, J, 4, 4) of every bone in the depth order (the root's is W_0) for rotations (B, J, 3), float64."""
        b, j = rotations.shape[:2]
        D = _rotation_matrices(rotations.to(torch.float64)[:, self.order])
        kr = c["Ut"] @ D @ c["U"]
        k = torch.cat([kr, c["kt"].expand(b, -1, -1).unsqueeze(-1)], dim=-1)  # (B, J, 3, 4)
        bottom = torch.zeros(b, j, 1, 4, dtype=torch.float64)
        bottom[..., 3] = 1.0
        return torch.cat([k, bottom], dim=-2)

    def keypoints(self, rotations: torch.Tensor, phenotype: torch.Tensor, active=None) -> torch.Tensor:
        """Model-space keypoints (B, 17, 3) for bone rotations (B, J, 3) and a fixed phenotype (B, P).

        Args:
            active: optional bone indices (A,) that may change between calls and carry gradients; the other bones'
                rotations are then constants (cached with the phenotype) and the chain runs over the active bones
                only (:class:`_ReducedChain`; the fit moves 19 of Anny's 104 bones). Without it every bone is
                differentiable (also when the root bone is among ``active``).
        """
        c = self.prepare(phenotype)
        if active is not None and int(self.order[0]) not in {int(a) for a in np.asarray(active).reshape(-1)}:
            return self._reduced(c, rotations, active).keypoints(rotations[:, torch.as_tensor(active)])
        b, j = rotations.shape[:2]
        k = self._constant_transforms(c, rotations)
        xs = [k[:, :1]]
        for first, last in self.levels[1:]:
            xs.append(xs[-1][:, self.local[first:last]] @ k[:, first:last])
        w = torch.cat(xs, dim=1)[:, :, :3, :]  # (B, J, 3, 4) posed poses, depth order
        flat = w.transpose(1, 2).reshape(b, 3, j * 4)
        return (flat @ c["Qp"]).transpose(1, 2)  # (B, 17, 3)

    def _reduced(self, c: dict, rotations: torch.Tensor, active) -> _ReducedChain:
        active = [int(a) for a in np.asarray(active).reshape(-1)]
        rest = rotations.detach().to(torch.float64).clone()
        rest[:, active] = 0.0
        key = (self._key, tuple(active), rest.numpy().tobytes())
        if getattr(self, "_reduced_key", None) != key:
            self._reduced_key, self._reduced_chain = key, _ReducedChain(self, c, rest, active)
        return self._reduced_chain


def _rotation_matrices(rotvec: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) of axis-angle vectors (..., 3) (roma's, which Anny uses)."""
    from roma import rotvec_to_rotmat

    return rotvec_to_rotmat(rotvec.reshape(-1, 3)).reshape(*rotvec.shape[:-1], 3, 3)


def pose_inputs(rotations: torch.Tensor) -> torch.Tensor:
    """Anny's pose input: (B, J, 4, 4) float64 homogeneous rotations of bone rotation vectors (B, J, 3)."""
    b, j = rotations.shape[:2]
    t = torch.eye(4, dtype=torch.float64).repeat(b, j, 1, 1)
    t[:, :, :3, :3] = _rotation_matrices(rotations.to(torch.float64))
    return t


class _ReducedChain:
    """The keypoint chain over a few active bones, the others' rotations fixed.

    Every bone c hangs off its nearest active-or-root ancestor-or-self a(c) by a constant transform
    ``C_c`` (the product of the fixed K's between them), so ``W_c = W_a(c) C_c`` and the keypoints are
    ``sum_a W_a Q''_a`` with ``Q''_a = sum_{c: a(c) = a} C_c Q'_c``; an active bone's pose is
    ``W_a = W_a' C_p(a) K_a(D_a)`` with a' = a(parent(a)). One evaluation is then a chain over the active bones
    only (fewer and shorter levels: Anny's 17 levels of 104 bones become about 10 of 19 for the fit).

    Args:
        kin: the ``AnnyKeypoints``; c: its ``prepare`` dict; rest: (B0, J, 3) rotations with the active ones zeroed;
            active: the active bone indices (Anny's order).
    """

    def __init__(self, kin: AnnyKeypoints, c: dict, rest: torch.Tensor, active: list[int]):
        with torch.no_grad():
            k = kin._constant_transforms(c, rest)  # (B0, J, 4, 4), depth order
            order = kin.order.tolist()
            pos = {bone: i for i, bone in enumerate(order)}  # Anny index -> depth position
            parent = kin.parent.tolist()
            act = set(active)
            nodes = [order[0]] + [b for b in order[1:] if b in act]  # root first, then depth order
            node_of = {}  # Anny bone -> its node (a(c))
            C = {}  # Anny bone -> C_c (B0, 4, 4)
            eye = torch.eye(4, dtype=torch.float64).expand(k.shape[0], 4, 4)
            for bone in order:
                if bone == order[0] or bone in act:
                    node_of[bone], C[bone] = bone, eye
                else:
                    p = parent[bone]
                    node_of[bone], C[bone] = node_of[p], C[p] @ k[:, pos[bone]]
            b0, j4, nk = c["Qp"].shape
            qp = c["Qp"].reshape(b0, j4 // 4, 4, nk)  # (B0, J, 4, 17), depth order
            q2 = torch.zeros(max(b0, k.shape[0]), len(nodes), 4, nk, dtype=torch.float64)
            idx = {bone: i for i, bone in enumerate(nodes)}
            for bone in order:
                q2[:, idx[node_of[bone]]] += C[bone] @ qp[:, pos[bone]]
            self.Qpp = q2.reshape(q2.shape[0], len(nodes) * 4, nk)
            self.w_root = k[:, 0]  # W_0 with the root's fixed rotation (B0, 4, 4)
            # the active nodes (depth order) and their constants: K'_a = [L_a D_a U_a | t_a]
            self.active_pos = [active.index(bone) for bone in nodes[1:]]  # column of each node in ``active``
            pre = torch.stack([C[parent[bone]] for bone in nodes[1:]], dim=1)  # (B0, A, 4, 4)
            ut = c["Ut"][:, [pos[bone] for bone in nodes[1:]]]
            self.U = c["U"][:, [pos[bone] for bone in nodes[1:]]]
            self.L = pre[..., :3, :3] @ ut
            kt = c["kt"][:, [pos[bone] for bone in nodes[1:]]]
            self.t = (pre[..., :3, :3] @ kt.unsqueeze(-1)).squeeze(-1) + pre[..., :3, 3]
            # levels of the reduced tree: depth of each node, each node's parent's position in the level before
            depth, up = {nodes[0]: 0}, {}
            for bone in nodes[1:]:
                a = node_of[parent[bone]]
                up[bone], depth[bone] = a, depth[a] + 1
            self.levels, self.local = [], []
            level_nodes = [[nodes[0]]]
            while True:
                nxt = [bone for bone in nodes[1:] if depth[bone] == len(level_nodes)]
                if not nxt:
                    break
                prev = {bone: i for i, bone in enumerate(level_nodes[-1])}
                self.local.append(torch.as_tensor([prev[up[bone]] for bone in nxt]))
                self.levels.append([nodes.index(bone) - 1 for bone in nxt])  # rows of K' (node order minus root)
                level_nodes.append(nxt)
            # level order -> node order
            self.unlevel = torch.argsort(torch.as_tensor([nodes.index(bone) for lv in level_nodes for bone in lv]))
            self.n_nodes = len(nodes)

    def keypoints(self, theta: torch.Tensor) -> torch.Tensor:
        """(B, 17, 3) keypoints for the active bones' rotations theta (B, A, 3) (in the order of ``active``)."""
        b = theta.shape[0]
        D = _rotation_matrices(theta.to(torch.float64)[:, self.active_pos])  # (B, A, 3, 3), node order
        kr = self.L @ D @ self.U
        k = torch.cat([kr, self.t.expand(b, -1, -1).unsqueeze(-1)], dim=-1)  # (B, A, 3, 4)
        bottom = torch.zeros(b, k.shape[1], 1, 4, dtype=torch.float64)
        bottom[..., 3] = 1.0
        k = torch.cat([k, bottom], dim=-2)
        xs = [self.w_root.expand(b, 4, 4).unsqueeze(1)]
        for rows, local in zip(self.levels, self.local, strict=True):
            xs.append(xs[-1][:, local] @ k[:, rows])
        w = torch.cat(xs, dim=1)  # (B, nodes, 4, 4) in level order
        w = w[:, self.unlevel, :3, :]  # node order
        flat = w.transpose(1, 2).reshape(b, 3, self.n_nodes * 4)
        return (flat @ self.Qpp).transpose(1, 2)


__all__ = ["AnnyKeypoints", "anny_full_vertices", "coco17_regressor"]
