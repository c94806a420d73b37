"""Fitting: body-model parameters from image evidence (2D keypoints, silhouettes), and the two stages after the
network that fit its mesh to the image (``image_fit``: mask and keypoints; ``refine``: a normal map), with the
figures of their "never worse" checks (``quality``).

Owns keypoint-file readers, the keypoint / silhouette body fit (problem, optimiser, sequences), the post-network
fits and ``media`` (image / video sizes of fit-body's inputs).
May import mesh_ops, ``mgt.body``, ``mgt.render`` (cameras) and ``mgt.io``; never ``mgt.training``,
``mgt.inference``, ``mgt.evaluation`` or ``mgt.data``.

Modules: ``keypoints`` (readers of OpenPose / COCO / MediaPipe files -> COCO-17 arrays), ``config`` (``FitConfig``),
``problem`` (variables, loss terms, initialisation; the body's COCO-17 keypoints through the public
``BodyModel.keypoint_regressor``), ``optimise`` (``fit_body``, ``fit_sequence``) and ``fit`` (the public facade:
the names below, plus ``params_to_json``). The fit's accuracy benchmark is ``mgt.evaluation.fit_benchmark``.

Public names, importable from here (loaded on first use, so ``import mgt.fitting`` stays light): ``FitConfig``,
``MAJOR_BONES``, ``fit_body``, ``fit_sequence``, ``params_to_json``, ``body_keypoints``, ``keypoint_regressor``,
``project_points``.
"""

from __future__ import annotations

_PUBLIC = ("FitConfig", "MAJOR_BONES", "body_keypoints", "fit_body", "fit_sequence", "keypoint_regressor",
           "params_to_json", "project_points")  # fmt: skip


def __getattr__(name: str):
    if name in _PUBLIC:
        from mgt.fitting import fit

        return getattr(fit, name)
    raise AttributeError(f"module 'mgt.fitting' has no attribute {name!r}")


__all__ = list(_PUBLIC)
