"""Pose sampling for synthetic humans on the Anny skeleton: parametric pose templates and global orientations.

Owns the pose categories (``POSE_CATEGORIES``: standing ... kung-fu), their parametric templates written in
anatomical angles, ``sample_pose`` (template + per-joint variation, clipped to the joint limits, resampled while the
self-intersection estimate is too deep) and ``sample_global``. The skeleton knowledge it builds on (directions,
anatomical frames, joint limits) lives in ``mgt.body.skeleton``, the self-intersection estimate in
``mgt.body.collision``; phenotypes are sampled by ``mgt.data.phenotypes``, estimator errors by ``mgt.data.estimator``.

Public API: ``sample_pose(body, rng, category=None, *, phenotype=None)`` -> ((J, 3) bone rotations, category), one
of ``POSE_CATEGORIES``; ``sample_global(rng, yaw_range)`` -> (3,) global orientation.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from mgt.body.base import BodyModel
from mgt.body.collision import SELF_INTERSECTION_TOLERANCE, pose_batch, posed_intersection_depth
from mgt.body.skeleton import (
    _ARM_DOWN,
    _CENTRAL_MIRROR,
    _Y,
    JOINT_FRAMES,
    REST_ELBOW_FLEXION_DEG,
    REST_KNEE_FLEXION_DEG,
    _Skeleton,
    _skeleton,
    _unit,
    bone_stem,
    check_phenotype,
)

POSE_CATEGORIES = (
    "standing",
    "walking",
    "running",
    "sitting",
    "crouching",
    "arms_raised",
    "arms_crossed",
    "kungfu",
)

# ----------------------------------------------------------------------------------------------------------------
# Templates.

_SPINE_BONES = ("spine05", "spine04", "spine03", "spine02", "spine01")
_SPINE_WEIGHTS = np.array([0.22, 0.2, 0.2, 0.2, 0.18])
_NECK_BONES = ("neck01", "neck02", "neck03", "head")
_NECK_WEIGHTS = np.array([0.22, 0.2, 0.2, 0.38])


def _arm_dir(elevation: float, plane: float) -> np.ndarray:
    """Left upper-arm direction (torso axes): raised ``elevation`` deg from hanging, in a vertical plane ``plane``
    deg from the frontal plane toward the front (0 = sideways, 90 = forward, >90 across the body, <0 behind)."""
    e, p = np.radians(elevation), np.radians(plane)
    return np.array([np.sin(e) * np.cos(p), -np.sin(e) * np.sin(p), -np.cos(e)])


def _swing_dir(forward: float, abduction: float) -> np.ndarray:
    """Left limb direction swung ``forward`` deg in the sagittal plane, then ``abduction`` deg outward."""
    f, a = np.radians(forward), np.radians(abduction)
    d = np.array([0.0, -np.sin(f), -np.cos(f)])
    return Rotation.from_rotvec(-_Y * a).apply(d)


def _aim(rest: np.ndarray, target: np.ndarray, twist_deg: float) -> np.ndarray:
    """Rotation vector taking ``rest`` to ``target`` by the shortest arc, then twisting about the target by
    ``twist_deg`` (positive = internal rotation for a left limb)."""
    rest, target = _unit(rest), _unit(target)
    axis = np.cross(rest, target)
    s, c = np.linalg.norm(axis), float(rest @ target)
    swing = Rotation.from_rotvec(axis / max(s, 1e-12) * np.arctan2(s, c))
    twist = Rotation.from_rotvec(target * np.radians(twist_deg))
    return (twist * swing).as_rotvec()


class _Pose:
    """Anatomical components (degrees, relative to rest) per bone, written with sides 'a' / 'b'."""

    def __init__(self):
        self.a: dict[str, np.ndarray] = {}
        self.tilt = 0.0  # forward pelvis tilt (root) so far; call ``pelvis`` before ``leg``
        self.variant = ""  # the template's sub-variant (for inspection)

    def add(self, bone: str, a0=0.0, a1=0.0, a2=0.0):
        self.a[bone] = self.a.get(bone, np.zeros(3)) + np.array([a0, a1, a2], dtype=np.float64)

    def spine(self, flex=0.0, bend=0.0, twist=0.0):
        for b, w in zip(_SPINE_BONES, _SPINE_WEIGHTS, strict=False):
            self.add(b, flex * w, bend * w, twist * w)

    def neck(self, flex=0.0, bend=0.0, twist=0.0):
        for b, w in zip(_NECK_BONES, _NECK_WEIGHTS, strict=False):
            self.add(b, flex * w, bend * w, twist * w)

    def pelvis(self, tilt=0.0, bend=0.0, twist=0.0):
        """Whole-body lean about the pelvis (root bone); the thighs are counter-rotated so leg angles stay put."""
        self.add("root", tilt, bend, twist)
        self.tilt += tilt

    def arm(self, s, direction, rot=0.0, elbow=20.0, pron=0.0, wrist=(0.0, 0.0), shrug=None, protract=0.0):
        """Upper-arm ``direction`` (left-side torso axes), internal rotation ``rot``, absolute elbow flexion."""
        direction = _unit(direction)
        elevation = np.degrees(np.arccos(np.clip(-direction[2], -1, 1)))
        if shrug is None:
            shrug = 0.3 * max(0.0, elevation - 80.0)
        # the girdle lifts the shoulder: aim the humerus relative to the lifted girdle
        lift = Rotation.from_rotvec(-_Y * np.radians(shrug * 0.8))
        d = lift.inv().apply(direction)
        self.add(f"clavicle.{s}", shrug * 0.6, protract * 0.6)
        self.add(f"shoulder01.{s}", shrug * 0.4, protract * 0.4)
        r = _aim(_ARM_DOWN, d, rot)
        comps = np.degrees(JOINT_FRAMES["arm"] @ r)
        self.add(f"upperarm01.{s}", *comps)
        self.add(f"lowerarm01.{s}", elbow - REST_ELBOW_FLEXION_DEG, 0.0, pron * 0.3)
        self.add(f"lowerarm02.{s}", 0.0, 0.0, pron * 0.7)
        self.add(f"wrist.{s}", wrist[0], wrist[1])

    def leg(self, s, flex=0.0, abd=4.0, rot=0.0, knee=10.0, ankle=None, inversion=0.0, toe_out=0.0):
        """Hip ``flex`` (thigh angle from vertical in the world when the pelvis is upright), abduction, external
        rotation, absolute knee flexion; ``ankle`` dorsiflexion (None: keep the sole level)."""
        tilt = self.tilt
        if ankle is None:
            ankle = knee - REST_KNEE_FLEXION_DEG - flex  # shin and foot follow the thigh; this levels the sole
        self.add(f"upperleg01.{s}", flex + tilt, abd, rot)
        self.add(f"lowerleg01.{s}", knee - REST_KNEE_FLEXION_DEG)
        self.add(f"foot.{s}", ankle, inversion, toe_out)

    def hand(self, s, curl, spread=0.0):
        for k in range(2, 6):
            for i, w in ((1, 0.8), (2, 1.0), (3, 0.7)):
                self.add(f"finger{k}-{i}.{s}", curl * w, spread * (k - 3.5) / 1.5 if i == 1 else 0.0)

    def resolve(self, sk: _Skeleton, mirror: bool) -> np.ndarray:
        """(J, 3) anatomical radians with a -> L, b -> R (or swapped when ``mirror``)."""
        out = np.zeros((len(sk.labels), 3))
        sa, sb = ("R", "L") if mirror else ("L", "R")
        for bone, val in self.a.items():
            if bone.endswith(".a"):
                bone = bone[:-1] + sa
            elif bone.endswith(".b"):
                bone = bone[:-1] + sb
            elif mirror:
                val = val * _CENTRAL_MIRROR
            if bone in sk.index:
                out[sk.index[bone]] += np.radians(val)
        return out


def _u(rng, lo, hi):
    return float(rng.uniform(lo, hi))


def _base(p: _Pose, rng, curl=(5.0, 35.0)):
    """Relaxed head, hands and feet."""
    p.neck(_u(rng, -8, 12), _u(rng, -6, 6), _u(rng, -15, 15))
    for s in "ab":
        p.hand(s, _u(rng, *curl), _u(rng, -4, 4))
        p.add(f"foot.{s}", 0, 0, _u(rng, -5, 10))


def _relaxed_arm(p: _Pose, rng, s):
    p.arm(s, _swing_dir(_u(rng, -8, 18), _u(rng, 10, 22)), rot=_u(rng, -10, 20), elbow=_u(rng, 8, 35),
          pron=_u(rng, -10, 30), wrist=(_u(rng, -10, 15), _u(rng, -10, 5)))  # fmt: skip


def _standing_legs(p: _Pose, rng):
    p.leg("a", _u(rng, -3, 6), _u(rng, -3, 4), _u(rng, 0, 15), _u(rng, 5, 12))  # the standing leg
    p.leg("b", _u(rng, 0, 12), _u(rng, -3, 5), _u(rng, 0, 20), _u(rng, 8, 25))  # the relaxed one
    p.pelvis(0.0, _u(rng, -4, 4), _u(rng, -6, 6))


def _t_standing(p: _Pose, rng):
    _base(p, rng)
    p.spine(_u(rng, -3, 8), _u(rng, -5, 5), _u(rng, -8, 8))
    _standing_legs(p, rng)
    v = p.variant = str(rng.choice(["relaxed", "relaxed", "hips", "front", "tpose", "pocket"]))
    if v == "relaxed":
        _relaxed_arm(p, rng, "a")
        _relaxed_arm(p, rng, "b")
    elif v == "hips":  # hand(s) on the hips
        p.arm("a", _arm_dir(_u(rng, 35, 45), _u(rng, -25, -10)), rot=_u(rng, 25, 40), elbow=_u(rng, 95, 110),
              pron=_u(rng, 20, 40), wrist=(_u(rng, -20, 0), 0))  # fmt: skip
        if rng.random() < 0.6:
            p.arm("b", _arm_dir(_u(rng, 35, 45), _u(rng, -25, -10)), rot=_u(rng, 25, 40), elbow=_u(rng, 95, 110),
                  pron=_u(rng, 20, 40), wrist=(_u(rng, -20, 0), 0))  # fmt: skip
        else:
            _relaxed_arm(p, rng, "b")
    elif v == "front":  # hands together in front of the belly
        for s in "ab":
            p.arm(s, _arm_dir(_u(rng, 18, 28), _u(rng, 70, 85)), rot=_u(rng, 35, 50), elbow=_u(rng, 60, 80),
                  pron=_u(rng, 10, 30), wrist=(_u(rng, 0, 20), 0))  # fmt: skip
    elif v == "tpose":
        for s in "ab":
            p.arm(s, _arm_dir(_u(rng, 80, 95), _u(rng, -5, 15)), rot=_u(rng, -10, 10), elbow=_u(rng, 2, 15),
                  shrug=0.0)  # fmt: skip
    else:  # one hand in a pocket / at the thigh
        p.arm("a", _arm_dir(_u(rng, 8, 15), _u(rng, 0, 40)), rot=_u(rng, 0, 20), elbow=_u(rng, 10, 25))
        _relaxed_arm(p, rng, "b")


def _gait(p: _Pose, rng, run: bool):
    """One instant of a gait cycle: hip flexion = off + amp * sin(phase) per leg (the legs half a cycle apart), the
    knee flexing most in early swing (phase ~ 0 walking, ~ 0.25 running), the opposite arm swinging with the leg."""
    stride = _u(rng, 0.85, 1.0)
    if run:  # the whole cycle, flight phases included
        phase = _u(rng, -np.pi, np.pi)
        amp, off, kmin, kmax, lean = _u(rng, 30, 42) * stride, 12.0, 18.0, _u(rng, 90, 120), _u(rng, 5, 14)
        arm_amp, elbow, ank = _u(rng, 30, 50) * stride, _u(rng, 75, 100), 15.0
        p.spine(_u(rng, 5, 15), _u(rng, -3, 3), -10 * np.sin(phase))
        p.pelvis(lean, 0, 6 * np.sin(phase))
        _base(p, rng, curl=(35, 70))
    else:  # away from mid-stance, so that one foot is clearly in front
        phase = _u(rng, 0.28, 0.72) * np.pi * rng.choice([1, -1])
        amp, off, kmin, kmax, lean = _u(rng, 24, 32) * stride, 4.0, 9.0, _u(rng, 45, 62), 0.0
        arm_amp, elbow, ank = _u(rng, 15, 30) * stride, _u(rng, 10, 35), 6.0
        p.spine(_u(rng, -2, 6), _u(rng, -3, 3), -5 * np.sin(phase))
        p.pelvis(0, 0, 4 * np.sin(phase))
        _base(p, rng)
    for s, ph in (("a", phase), ("b", phase + np.pi)):
        hip = off + amp * np.sin(ph)
        if run:
            swing = ((1 + np.cos(ph - 0.25)) / 2) ** 2.5
            stance = 15.0 * np.exp(-(np.angle(np.exp(1j * (ph - np.pi))) ** 2) / 0.4)  # mid-stance knee bend
            knee = kmin + (kmax - kmin) * swing + stance
        else:
            knee = kmin + (kmax - kmin) * ((1 + np.cos(ph + 0.2)) / 2) ** 3
        p.leg(s, hip, _u(rng, -3, 3) if not run else _u(rng, -2, 4), _u(rng, 0, 12), knee, ankle=ank * np.sin(ph))
        arm_fwd = -arm_amp * np.sin(ph) + (10 if run else 3)
        p.arm(s, _swing_dir(arm_fwd, _u(rng, 13, 20)), rot=_u(rng, 0, 20),
              elbow=elbow + (15 if run else 20) * max(0.0, -np.sin(ph)), pron=_u(rng, 0, 30))  # fmt: skip


def _t_walking(p, rng):
    _gait(p, rng, run=False)


def _t_running(p, rng):
    _gait(p, rng, run=True)


def _t_sitting(p: _Pose, rng):
    _base(p, rng)
    tilt = _u(rng, -5, 8)
    p.pelvis(tilt)
    p.spine(_u(rng, 0, 20) - tilt, _u(rng, -4, 4), _u(rng, -8, 8))
    thigh = _u(rng, 82, 98)
    v = str(rng.choice(["both", "both", "extended", "wide"]))
    for s in "ab":
        knee = _u(rng, 80, 105)
        abd = _u(rng, 10, 22) if v == "wide" else _u(rng, -3, 6)
        if v == "extended" and s == "a":
            knee = _u(rng, 30, 55)
        p.leg(s, thigh + _u(rng, -4, 4), abd, _u(rng, 0, 20), knee, ankle=None)
    va = str(rng.choice(["thighs", "lap", "sides"]))
    p.variant = f"{v}/{va}"
    for s in "ab":
        if va == "thighs":  # hands resting on the thighs
            p.arm(s, _arm_dir(_u(rng, 24, 30), _u(rng, 42, 60)), rot=_u(rng, -5, 15), elbow=_u(rng, 62, 75),
                  pron=_u(rng, 30, 50), wrist=(_u(rng, -30, -5), 0))  # fmt: skip
        elif va == "lap":  # hands in the lap, side by side
            p.arm(s, _arm_dir(_u(rng, 24, 30), _u(rng, 55, 65)), rot=_u(rng, 0, 20), elbow=_u(rng, 65, 85),
                  pron=_u(rng, 10, 30), wrist=(_u(rng, 0, 20), 0))  # fmt: skip
        else:
            p.arm(s, _arm_dir(_u(rng, 15, 25), _u(rng, -15, 15)), rot=_u(rng, 0, 20), elbow=_u(rng, 5, 25),
                  wrist=(_u(rng, -40, -20), 0))  # fmt: skip


def _t_crouching(p: _Pose, rng):
    _base(p, rng)
    tilt = _u(rng, 10, 30)
    p.pelvis(tilt)
    p.spine(_u(rng, 10, 35), _u(rng, -4, 4), _u(rng, -8, 8))
    p.neck(-_u(rng, 5, 20))  # look ahead
    thigh = _u(rng, 85, 100)
    v = p.variant = str(rng.choice(["forward", "knees", "ground"]))
    wide = (12, 28) if v == "forward" else (22, 32)
    for s in "ab":
        knee = _u(rng, 115, 140)
        ankle = min(knee - REST_KNEE_FLEXION_DEG - thigh, 32.0)
        p.leg(s, thigh + _u(rng, -5, 5), _u(rng, *wide), _u(rng, 10, 30), knee, ankle=ankle)
    for s in "ab":
        if v == "forward":  # arms forward for balance
            p.arm(s, _arm_dir(_u(rng, 55, 85), _u(rng, 70, 95)), rot=_u(rng, 0, 20), elbow=_u(rng, 10, 40))
        elif v == "knees":  # forearms toward the knees, hands hanging in front
            p.arm(s, _arm_dir(_u(rng, 50, 65), _u(rng, 80, 95)), rot=_u(rng, 0, 20), elbow=_u(rng, 30, 60),
                  pron=_u(rng, 20, 40))  # fmt: skip
        else:  # hands down between the knees, toward the ground
            p.arm(s, _arm_dir(_u(rng, 58, 68), _u(rng, 85, 95)), rot=_u(rng, 0, 20), elbow=_u(rng, 5, 30))


def _t_arms_raised(p: _Pose, rng):
    _base(p, rng)
    p.spine(_u(rng, -8, 4), _u(rng, -5, 5), _u(rng, -8, 8))
    _standing_legs(p, rng)
    v = p.variant = str(rng.choice(["both", "both", "one", "cactus", "forward"]))
    if v == "both":
        for s in "ab":
            p.arm(s, _arm_dir(_u(rng, 140, 175), _u(rng, -10, 40)), rot=_u(rng, -20, 20), elbow=_u(rng, 3, 30))
        p.neck(-_u(rng, 0, 20))
    elif v == "one":
        p.arm("a", _arm_dir(_u(rng, 120, 170), _u(rng, -5, 60)), rot=_u(rng, -20, 20), elbow=_u(rng, 5, 70))
        _relaxed_arm(p, rng, "b")
    elif v == "cactus":  # upper arms sideways, forearms up ('hands up')
        for s in "ab":
            p.arm(s, _arm_dir(_u(rng, 80, 100), _u(rng, -5, 25)), rot=-_u(rng, 75, 90), elbow=_u(rng, 80, 100),
                  shrug=_u(rng, 0, 8))  # fmt: skip
    else:  # reaching forward-up
        for s in "ab":
            p.arm(s, _arm_dir(_u(rng, 120, 165), _u(rng, 60, 90)), rot=_u(rng, -20, 20), elbow=_u(rng, 3, 25))


def _t_arms_crossed(p: _Pose, rng):
    _base(p, rng)
    p.spine(_u(rng, -4, 6), _u(rng, -4, 4), _u(rng, -6, 6))
    _standing_legs(p, rng)
    # forearms stacked across the chest, the 'a' forearm in front of / above the 'b' one, hands by the elbows
    elev, plane, rot, elbow = _u(rng, 28, 34), _u(rng, 70, 80), _u(rng, 52, 62), _u(rng, 92, 96)
    p.arm("a", _arm_dir(elev + _u(rng, 32, 40), plane + _u(rng, 0, 6)), rot=rot, elbow=elbow, pron=_u(rng, 5, 15))
    p.arm("b", _arm_dir(elev, plane), rot=rot + _u(rng, -3, 3), elbow=elbow, pron=_u(rng, 5, 15))


def _guard(p: _Pose, rng, s):
    p.arm(s, _arm_dir(_u(rng, 35, 60), _u(rng, 60, 90)), rot=_u(rng, 0, 30), elbow=_u(rng, 95, 125),
          pron=_u(rng, 20, 50))  # fmt: skip


def _punch(p: _Pose, rng, s):
    p.arm(s, _arm_dir(_u(rng, 80, 95), _u(rng, 78, 92)), rot=_u(rng, 10, 30), elbow=_u(rng, 2, 12),
          pron=_u(rng, 40, 60), shrug=_u(rng, 0, 5), protract=_u(rng, 8, 18))  # fmt: skip


def _chamber(p: _Pose, rng, s):  # fist pulled back at the hip
    p.arm(s, _arm_dir(_u(rng, 20, 30), _u(rng, -70, -45)), rot=_u(rng, 0, 20), elbow=_u(rng, 100, 120),
          pron=_u(rng, -20, 0), protract=-_u(rng, 5, 15))  # fmt: skip


def _t_kungfu(p: _Pose, rng):
    _base(p, rng, curl=(40, 75))
    v = p.variant = str(rng.choice(["front_kick", "side_kick", "horse", "bow", "crane", "punch"]))
    if v == "front_kick":
        chambered = rng.random() < 0.4
        hip = _u(rng, 80, 100) if chambered else _u(rng, 65, 105)
        p.pelvis(-_u(rng, 0, 10))
        p.spine(-_u(rng, 0, 10))
        p.leg("a", hip, _u(rng, 0, 12), _u(rng, -5, 10), _u(rng, 90, 120) if chambered else _u(rng, 2, 25),
              ankle=-_u(rng, 10, 40))  # fmt: skip
        p.leg("b", _u(rng, 5, 15), _u(rng, 3, 8), _u(rng, 10, 25), _u(rng, 10, 25))
        _guard(p, rng, "a")
        _guard(p, rng, "b")
    elif v == "side_kick":
        p.spine(_u(rng, -5, 10), -_u(rng, 15, 30), _u(rng, -10, 10))
        p.pelvis(0, -_u(rng, 5, 10))
        p.leg("a", _u(rng, 10, 35), _u(rng, 55, 80), -_u(rng, 0, 20), _u(rng, 3, 25), ankle=_u(rng, 0, 20))
        p.leg("b", _u(rng, 5, 15), _u(rng, 2, 8), _u(rng, 5, 20), _u(rng, 10, 25))
        if rng.random() < 0.5:
            _guard(p, rng, "a")
        else:
            p.arm("a", _arm_dir(_u(rng, 70, 95), _u(rng, -10, 20)), rot=_u(rng, -10, 10), elbow=_u(rng, 5, 25))
        _guard(p, rng, "b")
    elif v == "horse":
        p.spine(_u(rng, -3, 8), _u(rng, -3, 3), _u(rng, -10, 10))
        thigh = _u(rng, 50, 75)
        for s in "ab":
            knee = _u(rng, 65, 95)
            p.leg(s, thigh, _u(rng, 30, 45), _u(rng, 20, 35), knee, toe_out=_u(rng, 0, 10))
        if rng.random() < 0.6:
            _punch(p, rng, "a")
            _chamber(p, rng, "b")
            p.spine(0, 0, -_u(rng, 5, 15))
        else:
            _chamber(p, rng, "a")
            _chamber(p, rng, "b")
    elif v == "bow":
        p.spine(_u(rng, -3, 8), _u(rng, -3, 3), -_u(rng, 5, 20))
        p.leg("a", _u(rng, 50, 70), _u(rng, 12, 22), _u(rng, 0, 15), _u(rng, 60, 90))
        p.leg("b", -_u(rng, 12, 22), _u(rng, 15, 25), _u(rng, 25, 40), _u(rng, 0, 10), ankle=_u(rng, 10, 25))
        _punch(p, rng, "b")
        _chamber(p, rng, "a")
    elif v == "crane":  # one-leg balance
        p.leg("a", _u(rng, 75, 100), _u(rng, 0, 15), _u(rng, 0, 20), _u(rng, 95, 130), ankle=-_u(rng, 20, 40))
        p.leg("b", _u(rng, 2, 10), _u(rng, 2, 6), _u(rng, 5, 15), _u(rng, 5, 18))
        p.spine(_u(rng, -5, 5), _u(rng, -5, 5), _u(rng, -8, 8))
        for s in "ab":
            p.arm(s, _arm_dir(_u(rng, 95, 130), _u(rng, -10, 30)), rot=_u(rng, -10, 10), elbow=_u(rng, 10, 40),
                  wrist=(_u(rng, 40, 65), 0))  # fmt: skip
    else:  # lunge with a straight punch
        p.spine(_u(rng, 0, 10), _u(rng, -3, 3), -_u(rng, 10, 25))
        p.leg("a", _u(rng, 35, 55), _u(rng, 8, 15), _u(rng, 0, 15), _u(rng, 40, 70))
        p.leg("b", -_u(rng, 10, 20), _u(rng, 8, 15), _u(rng, 15, 30), _u(rng, 3, 15))
        _punch(p, rng, "b")
        _guard(p, rng, "a") if rng.random() < 0.5 else _chamber(p, rng, "a")


_TEMPLATES = {
    "standing": _t_standing,
    "walking": _t_walking,
    "running": _t_running,
    "sitting": _t_sitting,
    "crouching": _t_crouching,
    "arms_raised": _t_arms_raised,
    "arms_crossed": _t_arms_crossed,
    "kungfu": _t_kungfu,
}


def _noise_sigma_deg(labels) -> np.ndarray:
    """(J, 3) per-bone standard deviations (degrees) of the random variation added to templates."""
    table = {
        "root": (1.5, 1.0, 2.0), "spine": (1.5, 1.2, 1.5), "neck": (3.0, 2.0, 4.0), "head": (5.0, 4.0, 6.0),
        "clavicle": (3.0, 3.0, 1.0), "shoulder": (2.0, 2.0, 1.0), "upperarm01": (7.0, 7.0, 9.0),
        "upperarm02": (1.0, 1.0, 4.0), "lowerarm01": (7.0, 1.0, 4.0), "lowerarm02": (1.0, 1.0, 8.0),
        "wrist": (8.0, 5.0, 2.0), "finger": (5.0, 2.0, 1.0), "metacarpal": (1.0, 1.0, 1.0),
        "upperleg01": (4.0, 3.0, 5.0), "upperleg02": (1.0, 1.0, 3.0), "lowerleg01": (5.0, 1.0, 2.0),
        "lowerleg02": (1.0, 1.0, 2.0), "foot": (4.0, 3.0, 3.0), "toe": (4.0, 1.0, 1.0),
    }  # fmt: skip
    out = np.zeros((len(labels), 3))
    for i, b in enumerate(labels):
        name = b.split(".")[0]
        key = name if name in table else bone_stem(b)
        if key in table:
            out[i] = table[key]
    return out


def sample_pose(
    body: BodyModel,
    rng: np.random.Generator,
    category: str | None = None,
    *,
    phenotype=None,
    max_tries: int = 4,
    batch: int = 4,
) -> tuple[np.ndarray, str]:
    """Sample an anatomically plausible pose of a category.

    The category's parametric template (random parameters, left/right mirrored at random) gets per-joint Gaussian
    variation, is clipped to the joint limits (``JOINT_LIMITS_DEG``) and posed; candidates whose
    ``self_intersection_depth`` exceeds ``SELF_INTERSECTION_TOLERANCE`` are resampled (``batch`` candidates per
    try, up to ``max_tries`` tries with shrinking variation); if none passes, the least penetrating one is returned.

    Args:
        body: the body model (Anny skeleton).
        rng: numpy random generator (the only source of randomness).
        category: one of ``POSE_CATEGORIES``; None picks one uniformly.
        phenotype: optional (P,) phenotype the intersection check poses with (default: the average body).

    Returns:
        (bone_rotations (J, 3) float64 local axis-angle, category).
    """
    sk = _skeleton(body)
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    if category is None:
        category = str(rng.choice(POSE_CATEGORIES))
    if category not in POSE_CATEGORIES:
        raise ValueError(f"category: unknown pose category {category!r}; expected one of {POSE_CATEGORIES}")
    if phenotype is not None:
        phenotype = check_phenotype(phenotype, len(body.phenotype_labels), "phenotype")
        if phenotype.ndim != 1:
            raise ValueError(f"phenotype: expected shape ({len(body.phenotype_labels)},), got {phenotype.shape}")
    if int(max_tries) < 1 or int(batch) < 1:
        raise ValueError("max_tries, batch: must be >= 1")
    sigma = np.radians(_noise_sigma_deg(sk.labels))
    best, best_depth = None, np.inf
    for attempt in range(int(max_tries)):
        scale = max(0.0, 1.0 - attempt / max(1, int(max_tries) - 1))
        cands = []
        for _ in range(int(batch)):
            p = _Pose()
            _TEMPLATES[category](p, rng)
            anat = p.resolve(sk, mirror=bool(rng.random() < 0.5))
            anat = anat + rng.standard_normal(anat.shape) * sigma * scale
            cands.append(sk.to_local(np.clip(anat, sk.lo, sk.hi)))
        cands = np.stack(cands)
        verts, joints = pose_batch(body, cands, phenotype)
        for cand, v, j in zip(cands, verts, joints, strict=False):
            depth = posed_intersection_depth(body, v, j)
            if depth <= SELF_INTERSECTION_TOLERANCE:
                return cand, category
            if depth < best_depth:
                best, best_depth = cand, depth
    return best, category


# ----------------------------------------------------------------------------------------------------------------
# Global orientation and shape.


def sample_global(rng: np.random.Generator, yaw_range=(-np.pi, np.pi), tilt_sigma_deg: float = 3.0) -> np.ndarray:
    """Global orientation: a yaw about the vertical (Z) axis, uniform in ``yaw_range`` (radians), times a small
    tilt (pitch and roll ~ N(0, tilt_sigma_deg), truncated at 2.5 sigma). Yaw 0 faces -Y.

    Returns:
        (3,) float64 axis-angle (``BodyParams.global_orient``).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    try:
        lo, hi = (float(v) for v in yaw_range)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"yaw_range: expected (low, high) in radians, got {yaw_range!r}") from exc
    if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
        raise ValueError(f"yaw_range: expected finite low <= high, got {yaw_range!r}")
    if not (np.isfinite(tilt_sigma_deg) and tilt_sigma_deg >= 0):
        raise ValueError(f"tilt_sigma_deg: expected >= 0, got {tilt_sigma_deg!r}")
    yaw = rng.uniform(lo, hi)
    tilt = np.clip(rng.standard_normal(2), -2.5, 2.5) * np.radians(tilt_sigma_deg)
    rot = Rotation.from_rotvec([0.0, 0.0, yaw]) * Rotation.from_rotvec([tilt[0], tilt[1], 0.0])
    return rot.as_rotvec()


__all__ = ["POSE_CATEGORIES", "sample_global", "sample_pose"]
