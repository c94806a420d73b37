"""The body model's skeleton as rigid joint transforms: names, parents, rest and posed bone poses.

A ``Rig`` holds, for J joints (Anny's bones), the **rest** bone poses ``rest`` (J, 4, 4) (model space, rest pose
of the avatar's phenotype) and the **posed** bone poses ``posed`` (J, 4, 4) in world coordinates (the fitted pose,
global orientation and translation included). Both are rigid (rotation + translation). Linear blend skinning
with these: a rest-pose vertex ``r`` goes to ``sum_c w_c S_c r`` with the skinning transforms
``S_c = posed_c rest_c^-1`` (``skinning_transforms``), exactly Anny's own posing (``tests/test_avatar.py`` checks
it against ``BodyModel.pose``).

Only Anny (``mgt.body.anny_backend.AnnyBody``) exposes its bone poses; other body models raise ``ValueError``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Rig:
    """A skeleton at rest and in one pose.

    Attributes:
        names: J joint names (the body model's ``bone_labels``).
        parents: (J,) int64 parent index, -1 for a root; every parent comes before its children.
        rest: (J, 4, 4) float64 rest bone poses (model space, no global transform).
        posed: (J, 4, 4) float64 posed bone poses in world coordinates.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    rest: np.ndarray
    posed: np.ndarray

    @property
    def n_joints(self) -> int:
        return len(self.names)

    def skinning_transforms(self) -> np.ndarray:
        """(J, 4, 4) ``posed_c @ inv(rest_c)``: rest-pose model space -> posed world."""
        return self.posed @ rigid_inverse(self.rest)

    def with_posed(self, posed: np.ndarray) -> Rig:
        """The same skeleton in another pose (``posed`` (J, 4, 4) world bone poses)."""
        return Rig(self.names, self.parents, self.rest, np.asarray(posed, dtype=np.float64))


def rigid_inverse(m: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4): ``[R^T | -R^T t]``."""
    m = np.asarray(m, dtype=np.float64)
    out = np.zeros_like(m)
    rt = np.swapaxes(m[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, m[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def global_transform(global_orient, translation) -> np.ndarray:
    """(4, 4) world transform ``x -> R x + t`` of ``BodyParams.global_orient`` (3,) axis-angle and translation (3,)."""
    from scipy.spatial.transform import Rotation

    g = np.eye(4)
    g[:3, :3] = Rotation.from_rotvec(np.array(global_orient, dtype=np.float64).reshape(3)).as_matrix()
    g[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return g


def _anny(body):
    from mgt.body.anny_backend import AnnyBody

    if not isinstance(body, AnnyBody):
        raise ValueError(f"body: rigging needs the Anny body model (its bone poses); got {type(body).__name__}")
    return body


def bone_poses(body, phenotype, bone_rotations) -> tuple[np.ndarray, np.ndarray]:
    """Anny's rest and posed bone poses (model space, no global transform) for a batch of poses of one phenotype.

    Args:
        body: the ``AnnyBody``; phenotype: (P,) values in [0, 1]; bone_rotations: (T, J, 3) or (J, 3) axis-angle.
    Returns:
        rest (J, 4, 4) and posed (T, J, 4, 4) float64 (posed (J, 4, 4) for a single (J, 3) pose).
    """
    import torch

    from mgt.body.anny_keypoints import pose_inputs

    body = _anny(body)
    rot = np.asarray(bone_rotations, dtype=np.float64)
    single = rot.ndim == 2
    rot = rot[None] if single else rot
    if rot.ndim != 3 or rot.shape[1:] != (len(body.bone_labels), 3):
        raise ValueError(f"bone_rotations: expected (T, {len(body.bone_labels)}, 3), got {rot.shape}")
    if not np.isfinite(rot).all():
        raise ValueError("bone_rotations: contains NaN or inf")
    ph = torch.as_tensor(np.asarray(phenotype, dtype=np.float64).reshape(1, -1))
    m = body._model
    with torch.no_grad():
        pose, phen, local, facial = m.get_tensor_inputs(pose_inputs(torch.as_tensor(rot)), ph.expand(len(rot), -1),
                                                        None, None)
        rest_poses, _ = body.rest_model(m._get_phenotype_blendshape_coefficients(phen[:1], local, facial))
        _, posed = body.bone_transforms(pose, rest_poses)
    rest = rest_poses[0].numpy().astype(np.float64)
    posed = posed.numpy().astype(np.float64)
    return rest, (posed[0] if single else posed)


def body_rig(body, params, extra_translation=None) -> Rig:
    """The ``Rig`` of one body: Anny's bones at rest and in ``params``' pose, in world coordinates.

    Args:
        body: the ``AnnyBody``; params: ``BodyParams`` of batch 1.
        extra_translation: optional (3,) metres added to the world translation (e.g. the fit to the image's
            translation, ``fit_info["translation_m"]``).
    """
    body = _anny(body)
    if params.batch_size != 1:
        raise ValueError(f"params: expected one body (batch 1), got a batch of {params.batch_size}")
    body.check_params(params)
    rest, posed = bone_poses(body, params.phenotype[0].numpy(), params.bone_rotations[0].numpy())
    t = params.translation[0].detach().numpy().astype(np.float64)
    if extra_translation is not None:
        t = t + np.asarray(extra_translation, dtype=np.float64).reshape(3)
    g = global_transform(params.global_orient[0].detach().numpy(), t)
    parents = np.asarray(body._model.bone_parents, dtype=np.int64)
    return Rig(tuple(str(b) for b in body.bone_labels), parents, rest, g @ posed)


def limit_poses(body, count: int = 8, seed: int = 0) -> np.ndarray:
    """Stress poses: ``count`` poses with every joint's anatomical angles drawn uniformly within its joint limits
    (``mgt.body.skeleton.joint_limits``; a fixed seed, so the same poses every call), as (count, J, 3) local
    rotation vectors. Left and right are drawn apart, so the two sides' bones move differently."""
    from mgt.body.skeleton import _skeleton

    if count < 1:
        raise ValueError(f"count: expected >= 1, got {count}")
    sk = _skeleton(_anny(body))
    rng = np.random.default_rng(seed)
    return sk.to_local(rng.uniform(sk.lo, sk.hi, size=(int(count),) + sk.lo.shape))


def joint_weights(body) -> np.ndarray:
    """The body model's dense skinning weights (n, J) float64 over the template vertices (rows sum to 1)."""
    return np.asarray(body.skinning_weights(), dtype=np.float64)


__all__ = ["Rig", "body_rig", "bone_poses", "global_transform", "joint_weights", "limit_poses", "rigid_inverse"]
