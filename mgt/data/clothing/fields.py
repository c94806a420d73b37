"""Garment fields on the rest-pose surface: smooth coverage masks and the fold field.

Given a body's ``_Geometry``, each function returns a smooth per-vertex field: the neckline hole, the coverage of
tops / jackets / dress bodices (torso above the hem, arms down to the sleeve end), of trousers and shorts, the
scalp coverage and thickness profile of hair, and the random fold field (sinusoids in canonical coordinates plus
ring folds at the elbows and knees). ``_smoothstep`` is the C1 ramp all of them (and the skirt) are built from.
"""

from __future__ import annotations

import numpy as np

from mgt.data.clothing.geometry import _BodyCache, _Geometry


def _smoothstep(x, e0: float, e1: float):
    """0 at ``e0``, 1 at ``e1`` (either order), C1 in between."""
    t = np.clip((np.asarray(x, dtype=np.float64) - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _neck_hole(g: _Geometry, depth: float, widen: float) -> np.ndarray:
    """Smooth (n,) mask, 1 outside the neckline and 0 inside: an ellipsoid round the neck base, deeper in front."""
    rel = g.v - g.neck_base
    r = g.neck_radius + widen
    front = _smoothstep(-rel[:, 1], 0.0, r)  # 0 at the back, 1 in front
    cz = -0.4 * depth * front
    rz = 0.035 + depth * front
    dz = np.minimum(rel[:, 2] - cz, 0.0)  # open upward: the whole neck is inside the hole
    q = (rel[:, 0] / (r + 0.02)) ** 2 + (rel[:, 1] / (r + 0.015)) ** 2 + (dz / rz) ** 2
    return _smoothstep(q, 0.8, 1.3) * (1.0 - _smoothstep(rel[:, 2], 0.015, 0.04))  # nothing above the neck


def _upper_garment_mask(g: _Geometry, bc: _BodyCache, p: dict, hem_tau: float, widen: float) -> np.ndarray:
    """Coverage (n,) in [0, 1] of a top/jacket/dress bodice: torso above the hem, arms up to the sleeve end."""
    hem = _smoothstep(g.tau, hem_tau - 0.02, hem_tau + 0.04)
    end = float(p["sleeve_end"])
    sleeve = 1.0 - _smoothstep(g.arm, end - 0.06, end)
    hand = 1.0 - _smoothstep(bc.w_hand, 0.05, 0.5)
    not_head = 1.0 - _smoothstep(bc.w_head, 0.2, 0.7)
    torso = (1.0 - bc.w_arm) * hem
    arm = bc.w_arm * sleeve * hand
    return np.clip(torso + arm, 0.0, 1.0) * not_head * _neck_hole(g, float(p["neck_depth"]), widen)


def _lower_garment_mask(g: _Geometry, bc: _BodyCache, waist_tau: float, end_leg: float) -> np.ndarray:
    """Coverage (n,) of trousers/shorts: trunk below the waist and legs down to ``end_leg``."""
    waist = 1.0 - _smoothstep(g.tau, waist_tau - 0.03, waist_tau + 0.02)
    length = 1.0 - _smoothstep(np.maximum(g.leg, 0.0), end_leg - 0.05, end_leg)
    return waist * length * (1.0 - _smoothstep(bc.w_arm, 0.05, 0.5))


def _hair_mask(g: _Geometry, bc: _BodyCache, p: dict) -> tuple[np.ndarray, np.ndarray]:
    """Scalp coverage (n,) and a thickness profile (n,) in [0, 1] (fullest on the crown and at the back).

    The hairline is a height in head units that depends on the frontness: ``front`` above the face (so the
    forehead, eyes and everything below stay skin), 0.45 over the ears, ``back`` at the nape.
    """
    f = g.head_f
    line_side = 0.5
    line = np.where(f > 0, line_side + (float(p["front"]) - line_side) * _smoothstep(f, 0.0, 0.4),
                    line_side + (float(p["back"]) - line_side) * _smoothstep(f, -0.35, -0.75))
    scalp = _smoothstep(g.head_u - line, 0.0, 0.08)
    # Never on the face: in front (f > 0.3) nothing below the forehead line, whatever 'front' says.
    face = _smoothstep(f, 0.2, 0.45) * (1.0 - _smoothstep(g.head_u, 0.5, 0.55))
    ears = _smoothstep(np.abs(g.v[:, 0] - g.head_x) / g.head_half_width, 0.8, 0.9) * (
        1.0 - _smoothstep(g.head_u, 0.42, 0.5))
    mask = scalp * np.clip(bc.w_head + bc.w_neck, 0.0, 1.0) * (1.0 - face) * (1.0 - ears)
    profile = 0.45 + 0.55 * _smoothstep(g.head_u - line, 0.05, 0.35)
    return mask, profile


def _fold_field(g: _Geometry, bc: _BodyCache, folds: dict) -> tuple[np.ndarray, np.ndarray]:
    """Smooth random field (n,) in [-1, 1] (sum of sinusoids in canonical coordinates) and a joint weight (n,)
    in [0, 1] that peaks at the elbows and knees (where ring-shaped compression folds are added)."""
    rng = np.random.default_rng(int(folds["seed"]))
    lam = np.asarray(folds["wavelengths"], dtype=np.float64)
    dirs = rng.normal(size=(len(lam), 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    phase = rng.uniform(0, 2 * np.pi, size=len(lam))
    weights = rng.uniform(0.5, 1.0, size=len(lam))
    field_ = (np.sin(2 * np.pi * (bc.canonical @ dirs.T) / lam + phase) * weights).sum(1) / weights.sum()
    # Joint folds: rings around the limb near the elbow and the knee.
    ring_phase = rng.uniform(0, 2 * np.pi, size=2)
    ring_lam = 0.12  # limb-coordinate units (about 3 cm on a 25 cm segment)
    elbow = np.exp(-(((g.arm - 1.0) / 0.15) ** 2)) * bc.w_arm
    knee = np.exp(-(((g.leg - 1.0) / 0.15) ** 2)) * (1.0 - bc.w_arm)
    rings = elbow * np.sin(2 * np.pi * g.arm / ring_lam + ring_phase[0]) + knee * np.sin(
        2 * np.pi * g.leg / ring_lam + ring_phase[1])
    joint = np.clip(elbow + knee, 0.0, 1.0)
    return np.clip((1.0 - joint) * field_ + rings, -1.0, 1.0), joint
