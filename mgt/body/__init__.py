"""Body models behind one interface. ``get_body_model(name)`` returns a cached instance.

Backends: ``anny`` (default, open) and ``smpl`` (SMPL from a user-supplied ``.pkl`` / ``.npz`` model file at
``$MGT_SMPL_PATH``, never shipped; see ``mgt.body.smpl``). Callers only use the ``BodyModel`` interface
(posing, skinning weights, regions, the COCO-17 ``keypoint_regressor``).

Body knowledge beside the backends: ``mgt.body.skeleton`` (Anny's anatomical frames and joint limits:
``joint_limits``, ``anatomical_angles``, ``clip_to_limits``, ``within_limits``), ``mgt.body.collision`` (the
self-intersection estimate ``self_intersection_depth``), ``mgt.body.pose_prior`` (the fit's pose prior over the
major bones' anatomical angles, ``load_pose_prior``), ``mgt.body.anny_keypoints`` (Anny's COCO-17 regressor and
its forward-kinematics fast path) and ``mgt.body.labels``. May import mesh_ops and third-party packages only.
"""

from __future__ import annotations

from mgt.body.base import BodyModel, BodyParams


def _anny() -> BodyModel:
    from mgt.body.anny_backend import AnnyBody

    return AnnyBody()


def _smpl() -> BodyModel:
    from mgt.body.smpl import SMPLBody

    return SMPLBody()  # reads $MGT_SMPL_PATH; a clear FileNotFoundError says how to provide the file


_BACKENDS = {"anny": _anny, "smpl": _smpl}
_CACHE: dict[str, BodyModel] = {}


def get_body_model(name: str = "anny") -> BodyModel:
    """The body model ``name`` (built once per process)."""
    if name not in _BACKENDS:
        raise ValueError(f"unknown body model {name!r}; available: {sorted(_BACKENDS)}")
    if name not in _CACHE:
        _CACHE[name] = _BACKENDS[name]()
    return _CACHE[name]


__all__ = ["BodyModel", "BodyParams", "get_body_model"]
