"""Fitting the body model to 2D keypoints (and optionally a person mask): ``mgt fit-body``.

The fit minimises, over the global orientation, the translation, the rotations of the major bones and the phenotype:

* the confidence-weighted Geman-McClure reprojection error of the body's COCO-17 keypoints (``body_keypoints``,
  regressed from the mesh vertices with Anny's COCO regressor), measured in metres at the body's depth (pixels
  divided by the pixels-per-metre of the initial placement, so the weights do not depend on the image size);
* a pose prior: the joint limits of ``mgt.body.skeleton`` as a soft quadratic penalty outside the limits, plus a
  small L2 on each bone's anatomical angles relative to its range (pulls joints without evidence to the rest pose);
* a weak L2 of the phenotype towards its initial value (the phenotype itself is ``sigmoid(z)``, so it stays in
  [0, 1]);
* with a mask: the squared distance (metres) of the projected vertices outside the mask, read bilinearly from the
  distance transform of the mask's outside. Only the outside is penalised: the mask of a clothed person is larger
  than the body;
* in ``fit_sequence``: the squared velocity of the 3D keypoints from the previous frame.

Stages (L-BFGS with strong-Wolfe line search by default, or Adam): (1) rigid: orientation and translation of the
initial pose, from several yaw hypotheses at once (the body facing the camera, turned by 90, 180, 270 degrees about
the torso axis seen in the image); (2) + the bone rotations, for the best hypotheses; (3) + the phenotype (and the
silhouette) for the best one; (4) the pose again with the final phenotype. Stages without a phenotype gradient or a
mask compute only the keypoints, by forward kinematics over the moving bones (``BodyModel.keypoint_kinematics``);
the others pose only the vertices their terms read (``BodyModel.pose_vertices``).
The translation is parametrised in camera space as the model origin at ``exp(l) * (a, b, 1)``, so the body never
goes behind the camera; its depth starts at ``f * L / l_px`` from the lengths ``L`` of the initial body's torso (or
limb) segments and their pixel lengths ``l_px``.

Public API (re-exported here; the code lives in ``mgt.fitting.config`` (``FitConfig``, ``MAJOR_BONES``),
``mgt.fitting.problem`` (variables, loss terms, initialisation; ``body_keypoints``, ``keypoint_regressor``,
``project_points``) and ``mgt.fitting.optimise`` (``fit_body``, ``fit_sequence``)): ``FitConfig``, ``fit_body``,
``fit_sequence``, ``params_to_json``, ``body_keypoints``, ``keypoint_regressor``, ``project_points``. The accuracy
benchmark (``synthetic_keypoints``, ``body_errors``, ``benchmark_fit``) is ``mgt.evaluation.fit_benchmark``.
Formats and measured accuracy: ``docs/keypoints.md``.
"""

from __future__ import annotations

from mgt.body.base import BodyModel, BodyParams
from mgt.fitting.config import MAJOR_BONES, FitConfig
from mgt.fitting.optimise import fit_body, fit_sequence
from mgt.fitting.problem import body_keypoints, keypoint_regressor, project_points


def params_to_json(params: BodyParams, body_model: BodyModel) -> dict:
    """The body JSON object (``docs/formats.md``) of one body: ``BodyParams.to_dict`` without the batch dimension
    plus ``"body_model"``; ``mgt.inference.inputs.body_vertices`` reads it."""
    if params.batch_size != 1:
        raise ValueError(f"params: expected one body, got a batch of {params.batch_size}")
    d = params.index(0).to_dict()
    return {"body_model": body_model.name, **{k: v[0] for k, v in d.items()}}


__all__ = [
    "MAJOR_BONES",
    "FitConfig",
    "body_keypoints",
    "fit_body",
    "fit_sequence",
    "keypoint_regressor",
    "params_to_json",
    "project_points",
]
