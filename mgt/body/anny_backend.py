"""Anny body model (Apache-2.0; model data ships inside the ``anny`` wheel).

Owns ``AnnyBody``: the body-surface template, skinning weights, posing, and the COCO-17 keypoints
(``keypoint_regressor`` / ``keypoint_kinematics``, built in ``mgt.body.anny_keypoints``).
"""

from __future__ import annotations

import logging

import numpy as np
import torch

from mesh_ops.topology import largest_component
from mgt.body.anny_keypoints import AnnyKeypoints, coco17_regressor, pose_inputs
from mgt.body.base import BodyModel, BodyParams

log = logging.getLogger(__name__)


def _import_anny():
    try:
        import warp

        warp.config.log_level = 40  # keep Warp's start-up banner off stdout
    except ImportError:  # pragma: no cover - anny depends on warp
        pass
    import anny

    return anny


TEMPLATE_DECIMALS = 6  # template vertex precision (metres), see AnnyBody.__init__


class AnnyBody(BodyModel):
    """Anny restricted to its body surface: the largest connected component (13348 vertices).

    Anny's eyes and mouth parts are separate components and are dropped; ``index_map`` maps template
    vertex k to Anny vertex ``index_map[k]``. Z is up, units are metres. The first construction on a
    machine compiles Anny's kernels (about a minute); later ones take well under a second.
    """

    name = "anny"

    def __init__(self):
        anny = _import_anny()
        log.info("building the Anny body model (the first run on a machine compiles kernels)")
        self._model = anny.Anny()
        full_faces = self._model.get_triangular_faces().cpu().numpy().astype(np.int64)
        full_verts = self._model.template_vertices.detach().cpu().numpy().astype(np.float64)
        _, faces, index_map = largest_component(full_verts, full_faces)
        self.faces = faces
        self.index_map = index_map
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

    def _pose_subset(self, params: BodyParams, index: torch.Tensor) -> torch.Tensor | None:
        """``_pose``'s vertices at template rows ``index`` (k,) only, or None where Anny's set-up is not the one
        this mirrors (then the caller poses every vertex).

        The same steps as ``_pose`` (Anny's blend shapes, its cached-orientation rest bone poses, its forward
        kinematics and linear blend skinning with its sparse weights), with the blend shapes and the skinning
        restricted to the k vertices: the fit's silhouette and keypoint vertices are a fifth of the mesh.
        """
        import roma
        from anny.skinning.skinning import apply_linear_blendshape

        m = self._model
        if getattr(m, "bone_orientation", None) != "cached" or getattr(m, "rest_orientation_refiner", None) is not None:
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
            # Anny's _get_cached_rest_model without its rest vertices
            heads = apply_linear_blendshape(m.template_bone_heads, m.bone_heads_blendshapes, coeffs)
            M = m.bone_template_orientation_matrices[None] + torch.einsum("ba,akij->bkij", coeffs,
                                                                         m.bone_orientation_blendshapes)
            rest_poses = roma.Rigid(linear=roma.special_procrustes(M), translation=heads).to_homogeneous()
            if m.root_identity_orientation:
                rest_poses[:, 0, :3, :3] = torch.eye(3, dtype=rest_poses.dtype)
            rest = apply_linear_blendshape(template, shapes, coeffs.to(torch.float64))  # (B', k, 3)
            self._subset_rest = None if ph_key is None else (ph_key, rest_poses, rest)
        bone_transforms, _ = m.get_bone_transforms(pose, rest_poses)
        t = bone_transforms.to(torch.float64)[:, :, :3, :]  # (B, J, 3, 4)
        blend = torch.einsum("kj,bjc->bkc", weights, t.reshape(*t.shape[:2], 12)).reshape(t.shape[0], -1, 3, 4)
        return (blend[..., :3] @ rest.unsqueeze(-1)).squeeze(-1) + blend[..., 3]

    def _pose(self, params: BodyParams, rest_offsets: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        m = self._model
        # The steps of anny.Anny.forward, with the rest vertices exposed so offsets can be skinned too.
        pose, phenotype, local, facial = m.get_tensor_inputs(pose_inputs(params.bone_rotations), params.phenotype,
                                                             None, None)
        rest = m.get_rest_model(m._get_phenotype_blendshape_coefficients(phenotype, local, facial))
        bone_transforms, bone_poses = m.get_bone_transforms(pose, rest["rest_bone_poses"])
        rest_vertices = rest["rest_vertices"].expand(bone_transforms.shape[0], -1, -1)
        if rest_offsets is not None:
            rest_vertices = rest_vertices.index_add(1, self._index, rest_offsets.to(rest_vertices.dtype))
        verts = m.get_skinned_vertices(rest_vertices=rest_vertices, bone_transforms=bone_transforms)
        return verts[:, self._index], bone_poses[:, :, :3, 3]
