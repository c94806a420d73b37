"""Anny's COCO-17 keypoints: the regressor over the template vertices and a forward-kinematics fast path.

Owns what needs Anny's internals (``AnnyBody._model``): ``coco17_regressor`` (Anny's ``KeypointsRegressor.coco``
moved onto the template vertices, the eyes refitted off the eyeballs), ``anny_full_vertices`` (all of Anny's
vertices, eyeballs included) and ``AnnyKeypoints`` (keypoints of a fixed phenotype by forward kinematics only).
Callers use the public ``AnnyBody.keypoint_regressor()`` / ``AnnyBody.keypoint_kinematics()``; rows are in
``mgt.body.base.COCO17_NAMES`` order.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from mgt.body.base import COCO17_NAMES

if TYPE_CHECKING:
    from mgt.body.anny_backend import AnnyBody

_EYE_RADIUS = 0.03  # metres: template vertices around an eye that may carry its refitted regression weights


def anny_full_vertices(model, phenotype: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """All of Anny's vertices (eyeballs included): (B, V_full, 3) for phenotypes (B, P) and bone rotations (B, J, 3)."""
    from roma import rotvec_to_rotmat

    b, j = rotations.shape[:2]
    transforms = torch.eye(4, dtype=torch.float64).repeat(b, j, 1, 1)
    transforms[:, :, :3, :3] = rotvec_to_rotmat(torch.as_tensor(rotations).reshape(-1, 3)).reshape(b, j, 3, 3)
    with torch.no_grad():
        out = model(pose_parameters=transforms, phenotype_kwargs=torch.as_tensor(phenotype, dtype=torch.float64))
    return out["vertices"].detach().double().cpu().numpy()


def coco17_regressor(body: AnnyBody) -> np.ndarray:
    """Anny's COCO regressor moved onto the template vertices (Anny's own vertex set includes the eyeballs): (17, n).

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
        verts = anny_full_vertices(model, phen, rot)  # (S, V_full, 3)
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
            w = np.linalg.lstsq(a, y, rcond=None)[0]
            out[k] = 0.0
            out[k, cand] = w
    return out


class AnnyKeypoints:
    """Anny's COCO keypoints without skinning every vertex (for stages with a fixed phenotype and no mask).

    Skinning is linear in the rest vertices and the keypoints are linear in the skinned vertices, so
    ``kp_k = sum_j T_j @ Q_kj`` with the bone transforms ``T_j`` (4 x 4) and ``Q_kj = sum_i W_ki w_ij [r_i; 1]``
    (``W`` the regressor, ``w`` the skinning weights, ``r`` the rest vertices of the phenotype). ``Q`` is computed once
    per phenotype; an evaluation then only runs Anny's forward kinematics (about 5x faster than posing the mesh).
    Uses the same Anny steps as ``mgt.body.anny_backend.AnnyBody._pose``; ``tests/test_fit.py`` checks the equality.

    Args:
        body: the ``AnnyBody``; w: (17, n) regressor over its template vertices (``coco17_regressor``).
    """

    def __init__(self, body: AnnyBody, w: np.ndarray):
        self.m = body._model
        self.index = torch.as_tensor(np.asarray(body.index_map))
        used = np.nonzero(np.abs(w).sum(axis=0) > 0)[0]
        self.used = torch.as_tensor(used)
        self.w = torch.as_tensor(w[:, used])  # (17, U)
        self.skin = torch.as_tensor(body.skinning_weights()[used])  # (U, J)
        self.n_bones = len(body.bone_labels)
        self._key, self._cache = None, None

    def _transforms(self, rotations: torch.Tensor) -> torch.Tensor:
        from roma import rotvec_to_rotmat

        b, j = rotations.shape[:2]
        t = torch.eye(4, dtype=torch.float64).repeat(b, j, 1, 1)
        t[:, :, :3, :3] = rotvec_to_rotmat(rotations.reshape(-1, 3)).reshape(b, j, 3, 3)
        return t

    def prepare(self, phenotype: torch.Tensor):
        """(Q (B, 17, J, 4), rest bone poses) for phenotypes (B, P), cached for the last phenotype."""
        key = phenotype.detach().cpu().numpy().tobytes()
        if key != self._key:
            m = self.m
            with torch.no_grad():
                eye = self._transforms(torch.zeros(phenotype.shape[0], self.n_bones, 3, dtype=torch.float64))
                _, phen, local, facial = m.get_tensor_inputs(eye, phenotype.detach(), None, None)
                rest = m.get_rest_model(m._get_phenotype_blendshape_coefficients(phen, local, facial))
                r = rest["rest_vertices"].to(torch.float64)[:, self.index][:, self.used]  # (B', U, 3)
                rh = torch.cat([r, torch.ones_like(r[..., :1])], dim=-1)
                q = torch.einsum("ku,uj,bud->bkjd", self.w, self.skin, rh)
            self._key, self._cache = key, (q, rest["rest_bone_poses"])
        return self._cache

    def keypoints(self, rotations: torch.Tensor, phenotype: torch.Tensor) -> torch.Tensor:
        """Model-space keypoints (B, 17, 3) for bone rotations (B, J, 3) and a fixed phenotype (B, P)."""
        q, rest_bone_poses = self.prepare(phenotype)
        m = self.m
        pose, _, _, _ = m.get_tensor_inputs(self._transforms(rotations), phenotype.detach(), None, None)
        bone_transforms, _ = m.get_bone_transforms(pose, rest_bone_poses)
        q = q.expand(rotations.shape[0], -1, -1, -1)
        return torch.einsum("bjxy,bkjy->bkx", bone_transforms[:, :, :3, :].to(torch.float64), q)


__all__ = ["AnnyKeypoints", "anny_full_vertices", "coco17_regressor"]
