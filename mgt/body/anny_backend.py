"""Anny body model (Apache-2.0; model data ships inside the ``anny`` wheel).

Owns ``AnnyBody``: the body-surface template, skinning weights, posing, and the COCO-17 keypoints
(``keypoint_regressor`` / ``keypoint_kinematics``, built in ``mgt.body.anny_keypoints``).
"""

from __future__ import annotations

import logging

import numpy as np
import torch

from mesh_ops.topology import largest_component
from mgt.body.anny_keypoints import AnnyKeypoints, anny_cache_key, coco17_regressor, pose_inputs
from mgt.body.base import BodyModel, BodyParams

log = logging.getLogger(__name__)


def _import_anny():
    import anny

    return anny


TEMPLATE_DECIMALS = 6  # template vertex precision (metres), see AnnyBody.__init__


def _template_topology(model) -> dict:
    """The template's triangles and vertex map: Anny's mesh triangulated (its quads split as Anny splits them), its
    largest component kept (the body without the eyeballs). Kept in the cache folder, keyed by Anny's version, faces
    and vertices: Anny's triangulation runs in Python lists (~0.1 s of every start)."""
    from mesh_ops.cache import cached_arrays

    verts = model.template_vertices.detach().cpu().numpy().astype(np.float64)
    quads = model.faces.detach().cpu().numpy()
    n = len(verts)

    def build() -> dict:
        full = model.get_triangular_faces().cpu().numpy().astype(np.int64)
        _, faces, index_map = largest_component(verts, full)
        return {"faces": faces, "index_map": index_map}

    def usable(a: dict) -> bool:
        f, m = a.get("faces"), a.get("index_map")
        return (f is not None and m is not None and f.ndim == 2 and f.shape[1] == 3 and f.dtype == np.int64
                and m.ndim == 1 and m.dtype == np.int64 and len(f) > 0 and 0 <= f.min() and f.max() < len(m)
                and len(m) > 0 and 0 <= m.min() and m.max() < n and bool((np.diff(m) > 0).all()))

    return cached_arrays("anny/template", anny_cache_key(np.array([1], np.int64), quads, verts), build, usable)


class AnnyBody(BodyModel):
    """Anny restricted to its body surface: the largest connected component (13348 vertices).

    Anny's eyes and mouth parts are separate components and are dropped; ``index_map`` maps template
    vertex k to Anny vertex ``index_map[k]``. Z is up, units are metres.
    """

    name = "anny"

    def __init__(self):
        anny = _import_anny()
        log.info("building the Anny body model")
        # dense linear blend skinning in torch ("lbs"): the same posing as Anny's default Warp kernels (to round-off)
        # without importing Warp (0.5 s of start-up) or compiling its kernels on a new machine
        self._model = anny.Anny(skinning_method="lbs")
        topo = _template_topology(self._model)
        self.faces = topo["faces"]
        self.index_map = index_map = topo["index_map"]
        self._index = torch.from_numpy(index_map)
        self.phenotype_labels = tuple(self._model.phenotype_labels)
        self.bone_labels = tuple(self._model.bone_labels)
        # Rounded to 1 micrometre: the rest pose comes out of torch with thread-count-dependent round-off
        # (~4e-16 m), and the quadric decimation that builds the sampling hierarchy amplifies such
        # differences into another hierarchy. Rounding makes the template, and so the hierarchy, the same
        # on every machine.
        rest = self.rest_vertices(self.default_params().phenotype)[0].numpy()
        self.template_vertices = np.round(rest, TEMPLATE_DECIMALS)

    def skinning_weights(self) -> np.ndarray:
        """Dense (n, J) skinning weights of the template vertices (Anny's sparse 9-bone weights)."""
        if getattr(self, "_weights", None) is None:
            idx = self._model.vertex_bone_indices.detach().cpu().numpy()[self.index_map]
            w = self._model.vertex_bone_weights.detach().cpu().numpy().astype(np.float64)[self.index_map]
            dense = np.zeros((len(idx), len(self.bone_labels)))
            np.add.at(dense, (np.repeat(np.arange(len(idx)), idx.shape[1]), idx.ravel()), w.ravel())
            self._weights = dense / dense.sum(axis=1, keepdims=True)
        return self._weights

    def keypoint_regressor(self) -> np.ndarray:
        """COCO-17 regressor (17, n) over the template vertices (``mgt.body.anny_keypoints.coco17_regressor``)."""
        if getattr(self, "_keypoint_regressor", None) is None:
            self._keypoint_regressor = coco17_regressor(self)
        return self._keypoint_regressor

    def keypoint_kinematics(self) -> AnnyKeypoints:
        """COCO-17 keypoints of a fixed phenotype by forward kinematics (``mgt.body.anny_keypoints.AnnyKeypoints``)."""
        if getattr(self, "_keypoint_kinematics", None) is None:
            self._keypoint_kinematics = AnnyKeypoints(self, self.keypoint_regressor())
        return self._keypoint_kinematics

    def rest_vertices(self, phenotype: torch.Tensor) -> torch.Tensor:
        """Rest-pose vertices for phenotypes (B, P): (B, n, 3) float64."""
        params = self.default_params(int(phenotype.shape[0]))
        params.phenotype = phenotype.to(torch.float64)
        return self.pose(params)

    def _cached_orientations(self) -> bool:
        """Whether Anny's rest bone orientations are the set-up ``rest_model`` mirrors."""
        m = self._model
        return getattr(m, "bone_orientation", None) == "cached" and getattr(m, "rest_orientation_refiner", None) is None

    def rest_model(self, coeffs: torch.Tensor, template: torch.Tensor | None = None,
                   shapes: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Anny's rest model ("cached" bone orientations) for blend-shape coefficients (B, C).

        The steps of Anny's ``_get_cached_rest_model``: bone heads and rest vertices are linear in the coefficients,
        each bone's rest orientation the special Procrustes rotation of its precomputed cross-covariance; the
        homogeneous matrices are assembled here rather than through ``roma.Rigid`` (whose shape broadcasting imports
        torch's symbolic-shape machinery, 0.35 s of start-up).

        Args:
            coeffs: (B, C) blend-shape coefficients (``_get_phenotype_blendshape_coefficients``).
            template / shapes: the rest vertices (k, 3) and their blend shapes (C, k, 3) to use; default: all of
                Anny's vertices.
        Returns:
            rest bone poses (B, J, 4, 4) and rest vertices (B, k, 3).
        """
        m = self._model
        if not self._cached_orientations():
            if template is not None:
                raise ValueError("rest_model: a vertex subset needs Anny's 'cached' bone orientations")
            rest = m.get_rest_model(coeffs)
            return rest["rest_bone_poses"], rest["rest_vertices"]
        import roma

        template = m.template_vertices if template is None else template
        shapes = m.blendshapes if shapes is None else shapes
        rest = template[None] + torch.einsum("cpd,bc->bpd", shapes, coeffs.to(shapes.dtype))
        heads = m.template_bone_heads[None] + torch.einsum("cpd,bc->bpd", m.bone_heads_blendshapes, coeffs)
        M = m.bone_template_orientation_matrices[None] + torch.einsum("ba,akij->bkij", coeffs,
                                                                     m.bone_orientation_blendshapes)
        R = roma.special_procrustes(M)
        if m.root_identity_orientation:
            R = torch.cat([torch.eye(3, dtype=R.dtype).expand_as(R[:, :1]), R[:, 1:]], dim=1)
        bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=R.dtype).expand(*R.shape[:2], 1, 4)
        return torch.cat([torch.cat([R, heads.unsqueeze(-1)], dim=-1), bottom], dim=-2), rest

    def bone_transforms(self, pose: torch.Tensor, rest_poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Anny's forward kinematics in its "local-ref" pose parameterization (else Anny's own).

        With rest poses ``[R_c | h_c]``, reference orientations ``U_c`` (Anny's, or R), delta transforms
        ``[D_c | d_c]`` and parent p: ``W_0 = [U_0^T D_0 U_0 | U_0^T d_0]``, ``W_c = W_p [U_p^T D_c U_c | U_p^T (d_c +
        A_p (h_c - h_p))]`` with ``A_p = U_p R_p^T`` (``A_0 = I``), evaluated one depth level at a time; the skinning
        transforms are ``T_c = W_c [R_c | h_c]^-1``. The same as Anny's ``forward_kinematic`` to round-off, without
        its ``roma.Rigid`` (whose first use imports torch's symbolic-shape machinery, 0.4 s).

        Args:
            pose: (B, J, 4, 4) delta transforms (``pose_inputs``); rest_poses: (B or 1, J, 4, 4).
        Returns:
            transforms T (B, J, 4, 4) and posed bone poses W (B, J, 4, 4).
        """
        m = self._model
        if getattr(m, "pose_parameterization", None) != "local-ref":
            return m.get_bone_transforms(pose, rest_poses)
        levels, (local, order, inverse, parent) = m.kinematic_chain_levels, m.kinematic_chain_indices
        batch = max(pose.shape[0], rest_poses.shape[0])
        pose, rest_poses = pose.expand(batch, -1, -1, -1), rest_poses.expand(batch, -1, -1, -1)
        R, h = rest_poses[..., :3, :3], rest_poses[..., :3, 3:]
        D, d = pose[..., :3, :3], pose[..., :3, 3:]
        ref = m.reference_bone_orientations
        if ref is None:
            U, q = R, h - h[:, parent]
        else:
            U = ref.to(R.dtype).expand_as(R)
            A = U @ R.transpose(-1, -2)
            A = torch.cat([torch.eye(3, dtype=R.dtype).expand_as(A[:, :1]), A[:, 1:]], dim=1)
            q = A[:, parent] @ (h - h[:, parent])
        Upt = U[:, parent].transpose(-1, -2)
        M = D @ U
        K = torch.cat([Upt @ M, Upt @ (d + q)], dim=-1)  # (B, J, 3, 4)
        U0t = U[:, 0].transpose(-1, -2)
        W0 = torch.cat([U0t @ M[:, 0], U0t @ d[:, 0]], dim=-1)  # (B, 3, 4)
        K = K[:, order]
        W = [W0[:, None]]
        for first, last in levels[1:]:
            Wp = W[-1][:, local[first:last]]
            W.append(torch.cat([Wp[..., :3] @ K[:, first:last, :, :3],
                                Wp[..., :3] @ K[:, first:last, :, 3:] + Wp[..., 3:]], dim=-1))
        W = torch.cat(W, dim=1)[:, inverse]
        rot = W[..., :3] @ R.transpose(-1, -2)
        bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=W.dtype).expand(*W.shape[:2], 1, 4)
        T = torch.cat([torch.cat([rot, W[..., 3:] - rot @ h], dim=-1), bottom], dim=-2)
        return T, torch.cat([W, bottom], dim=-2)

    def _pose_subset(self, params: BodyParams, index: torch.Tensor) -> torch.Tensor | None:
        """``_pose``'s vertices at template rows ``index`` (k,) only, or None where Anny's set-up is not the one
        this mirrors (then the caller poses every vertex).

        The same steps as ``_pose`` (Anny's blend shapes, its cached-orientation rest bone poses, its forward
        kinematics and linear blend skinning with its sparse weights), with the blend shapes and the skinning
        restricted to the k vertices: the fit's silhouette and keypoint vertices are a fifth of the mesh.
        """
        m = self._model
        if not self._cached_orientations():
            return None
        key = index.numpy().tobytes()
        if getattr(self, "_subset_key", None) != key:
            full = self._index[index]
            self._subset_key = key
            bones = m.vertex_bone_indices[full].to(torch.int64)
            # Anny's sparse 9-bone weights as a dense (k, J) matrix: skinning is then one matrix product (and its
            # backward another) instead of a gather of k x 9 transforms and its scatter-add
            dense = torch.zeros(len(full), int(m.bone_heads_blendshapes.shape[1]), dtype=torch.float64)
            dense.scatter_add_(1, bones, m.vertex_bone_weights[full].to(torch.float64))
            self._subset = (m.template_vertices[full].to(torch.float64), m.blendshapes[:, full].to(torch.float64),
                            dense)
            self._subset_rest = None
        template, shapes, weights = self._subset
        pose, phenotype, local, facial = m.get_tensor_inputs(pose_inputs(params.bone_rotations), params.phenotype,
                                                             None, None)
        # what depends on the phenotype alone (blend shapes, rest bone poses) is kept while a constant phenotype
        # repeats (the fit's pose stages evaluate one phenotype a hundred times)
        ph_key = None if params.phenotype.requires_grad else params.phenotype.detach().numpy().tobytes()
        cached = getattr(self, "_subset_rest", None)
        if ph_key is not None and cached is not None and cached[0] == ph_key:
            rest_poses, rest = cached[1], cached[2]
        else:
            coeffs = m._get_phenotype_blendshape_coefficients(phenotype, local, facial)
            rest_poses, rest = self.rest_model(coeffs, template, shapes)
            rest = rest.to(torch.float64)  # (B', k, 3)
            self._subset_rest = None if ph_key is None else (ph_key, rest_poses, rest)
        bone_transforms, _ = self.bone_transforms(pose, rest_poses)
        t = bone_transforms.to(torch.float64)[:, :, :3, :]  # (B, J, 3, 4)
        blend = torch.einsum("kj,bjc->bkc", weights, t.reshape(*t.shape[:2], 12)).reshape(t.shape[0], -1, 3, 4)
        # each vertex's (3 x 4) on [r; 1] as one einsum (a batched matmul of k tiny matrices is ~7x slower)
        rest_h = torch.cat([rest, torch.ones_like(rest[..., :1])], dim=-1).expand(blend.shape[0], -1, -1)
        return torch.einsum("bkij,bkj->bki", blend, rest_h)

    def _pose(self, params: BodyParams, rest_offsets: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        verts, heads = self.pose_all_vertices(params, rest_offsets)
        return verts[:, self._index], heads

    def pose_all_vertices(self, params: BodyParams,
                          rest_offsets: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """All of Anny's vertices, eyes and mouth parts included, (B, V_anny, 3), and the posed bone heads (B, J, 3)
        (``rest_offsets`` (B, n, 3) on the template vertices are skinned with them)."""
        m = self._model
        # The steps of anny.Anny.forward, with the rest vertices exposed so offsets can be skinned too.
        pose, phenotype, local, facial = m.get_tensor_inputs(pose_inputs(params.bone_rotations), params.phenotype,
                                                             None, None)
        rest_poses, rest_vertices = self.rest_model(m._get_phenotype_blendshape_coefficients(phenotype, local, facial))
        bone_transforms, bone_poses = self.bone_transforms(pose, rest_poses)
        rest_vertices = rest_vertices.expand(bone_transforms.shape[0], -1, -1)
        if rest_offsets is not None:
            rest_vertices = rest_vertices.index_add(1, self._index, rest_offsets.to(rest_vertices.dtype))
        verts = m.get_skinned_vertices(rest_vertices=rest_vertices, bone_transforms=bone_transforms)
        return verts, bone_poses[:, :, :3, 3]
