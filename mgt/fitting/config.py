"""Settings of the keypoint / silhouette body fit: ``FitConfig`` and the bone sets it can move (``MAJOR_BONES``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from mgt.body.skeleton import MAJOR_BONES  # the bones the fit moves by default

_NO_FIT_STEMS = ("finger", "metacarpal", "toe", "eye", "root", "pelvis")  # never moved by the "body" bone set


@dataclass
class FitConfig:
    """Settings of ``fit_body`` / ``fit_sequence`` (defaults: a fit of a few seconds on one CPU core)."""

    optimizer: str = "lbfgs"  # "lbfgs" (strong-Wolfe line search) or "adam"
    global_iters: int = 40  # stage 1: rigid fit (cheap: the initial pose's keypoints are fixed)
    pose_iters: int = 100  # stage 2: + bone rotations (cheap: keypoints by forward kinematics only; 150 -> 100:
    # -25 % time, +0.6 % MPJPE on 40 val renders, experiments.md)
    world_pose_iters: int = 60  # stage 2 in fits with world landmarks, whose image-position variables are then
    # preconditioned (_Problem.variable_scales): the loss of 100 plain iterations in 60, MPJPE 11.09 -> 11.04 on 40
    # val renders, -0.25 s (2D-only fits keep the plain variables: preconditioned they found worse minima,
    # docs/experiments.md)
    shape_iters: int = 20  # stage 3: + phenotype (+ silhouette with a mask); poses the whole mesh
    refine_iters: int = 20  # stage 4: the pose again with the final phenotype (40 -> 20: -14 % time with a mask,
    # +0.3 % MPJPE on 40 val renders, docs/experiments.md)
    sequence_iters: int = 60  # later frames of fit_sequence: one stage (pose, orientation, translation)
    adam_lr: float = 0.03  # Adam step on the (well-scaled) variables; Adam runs 4x the iterations above
    sigma_m: float = 0.08  # Geman-McClure scale of the reprojection residual, metres at the body's depth
    global_sigma_m: float = 0.25  # a wider scale for the rigid stage (the initial pose is far from the truth)
    pose_sigma_m: float = 0.2  # the pose stage's scale (annealed to sigma_m in the shape stage)
    w_keypoints: float = 1.0
    w_limits: float = 50.0  # per squared radian outside a joint limit
    w_pose: float = 0.01  # L2 of the anatomical angles divided by the half range of each joint
    w_pose_prior: float = 0.1  # negative log-density of the major bones' angles under the pose prior (a Gaussian
    # mixture fitted to the project's pose sampler, mgt.body.pose_prior), per angle, in fits with world landmarks
    # (3D evidence, the photo chain); 0 = off (chosen on 40 val renders among 0.01-1: 0.3 and above pull poses off
    # their keypoints, docs/experiments.md)
    w_pose_prior_2d: float = 0.0  # the same in fits from 2D keypoints alone: off, as there the prior picked the
    # wrong depth mode as often as the right one and moved the body off its keypoints (docs/experiments.md)
    w_phenotype: float = 0.02  # L2 of the phenotype change from its initial value
    w_unseen_legs: float = 1.0  # a leg with neither knee nor ankle keypoint (cut off by the frame, hidden) stands:
    # thigh and shin within unseen_leg_tol_deg of the image's down direction, squared cosine gap beyond it
    unseen_leg_tol_deg: float = 25.0
    w_silhouette: float = 1.0  # mean squared outside distance of the projected vertices, per (sigma_m)^2
    w_temporal: float = 0.3  # mean squared 3D keypoint velocity (m / frame), per (sigma_m)^2
    w_world: float = 10.0  # Geman-McClure 3D error against a detector's world landmarks (when given)
    world_sigma_m: float = 0.4  # its scale, metres (0.2 -> 0.4 with the pose prior: chosen on 40 val renders among
    # 0.1-0.7, checked on the 200 test renders, docs/experiments.md)
    bones: str | tuple = "major"  # "major" (MAJOR_BONES), "body" (all but fingers / toes / eyes) or bone names
    fit_phenotype: bool = True
    refine_silhouette: bool = True  # stage 4 keeps the mask term (poses the whole mesh: about 2x the fit's time
    # with a mask; without it the body drifts back out of the silhouette; the photo chain turns it off, its fit to
    # the image follows)
    yaw_hypotheses: int = 4  # rigid-stage starts, evenly spaced yaws about the torso axis
    keep_hypotheses: int = 1  # hypotheses carried into the pose stage
    min_confidence: float = 0.05  # keypoints below this count as missing
    min_keypoints: int = 4  # fewer confident keypoints: ValueError (fit_body) / the previous frame (fit_sequence)
    silhouette_vertices: int = 2000  # vertices (evenly spaced indices) checked against the mask

    def validate(self) -> None:
        if self.optimizer not in ("lbfgs", "adam"):
            raise ValueError(f"cfg.optimizer: expected 'lbfgs' or 'adam', got {self.optimizer!r}")
        for key in ("global_iters", "pose_iters", "world_pose_iters", "shape_iters", "refine_iters", "sequence_iters"):
            if int(getattr(self, key)) < 0:
                raise ValueError(f"cfg.{key}: expected >= 0, got {getattr(self, key)}")
        for key in ("sigma_m", "global_sigma_m", "pose_sigma_m", "adam_lr", "world_sigma_m"):
            if not float(getattr(self, key)) > 0:
                raise ValueError(f"cfg.{key}: expected > 0, got {getattr(self, key)}")
        for key in ("w_keypoints", "w_limits", "w_pose", "w_pose_prior", "w_pose_prior_2d", "w_phenotype",
                    "w_unseen_legs", "w_silhouette", "w_temporal", "w_world"):
            v = float(getattr(self, key))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"cfg.{key}: expected a finite value >= 0, got {v}")
        if int(self.yaw_hypotheses) < 1 or int(self.keep_hypotheses) < 1:
            raise ValueError("cfg.yaw_hypotheses and cfg.keep_hypotheses must be >= 1")
        if int(self.min_keypoints) < 2:
            raise ValueError(f"cfg.min_keypoints: expected >= 2, got {self.min_keypoints}")
        if not 0.0 <= float(self.unseen_leg_tol_deg) < 180.0:
            raise ValueError(f"cfg.unseen_leg_tol_deg: expected a value in [0, 180), got {self.unseen_leg_tol_deg}")
        if not 0.0 <= float(self.min_confidence) < 1.0:
            raise ValueError(f"cfg.min_confidence: expected a value in [0, 1), got {self.min_confidence}")


__all__ = ["MAJOR_BONES", "FitConfig"]
