"""Motions for the avatar: the project's own (procedural cycles and the pose categories) and BVH files.

A motion is a sequence of Anny bone rotations (T, J, 3) (``BodyParams.bone_rotations`` per frame) at ``fps``:

* ``walk``: a gait cycle (1.1 s, twice): hip flexion ``5 + 25 sin(phase)`` per leg, the legs half a cycle apart,
  the knee flexing most in early swing, the ankle following, the opposite arm swinging ``+-20`` degrees;
* ``wave``: the right arm raised sideways (abduction +95 degrees from the A-pose, elbow at 100 degrees) waving
  at 1.5 Hz by rotating the upper arm about its axis;
* ``squat``: down and up in 2 s (hips to 95 degrees, knees to 110, ankles 25, trunk leaning 15, arms forward);
* every pose category of ``mgt.data.poses`` (``standing`` ... ``kungfu``): from the rest pose through two poses
  sampled from that category (seeded) and back, one second per leg of the way, eased (smoothstep) and
  interpolated per bone along the shortest rotation.

All angles are anatomical (``mgt.body.skeleton``: the joint frames and limits) and clipped to the joint limits.
``motion_world`` turns rotations into joint world transforms with the avatar's phenotype (Anny's forward
kinematics) and keeps the feet on the ground: each frame is moved vertically so that the lowest foot joint stays
where it is at rest. BVH files: ``mgt.avatar.bvh``.
"""

from __future__ import annotations

import numpy as np

PROCEDURAL = ("walk", "wave", "squat")


def motion_names() -> tuple[str, ...]:
    """The named motions: the procedural cycles and the pose categories."""
    from mgt.data.poses import POSE_CATEGORIES

    return PROCEDURAL + tuple(POSE_CATEGORIES)


class _Anat:
    """Anatomical angles (degrees, relative to the rest pose) per bone, for T frames."""

    def __init__(self, body, frames: int):
        from mgt.body.skeleton import _skeleton

        self.sk = _skeleton(body)
        self.a = np.zeros((frames, len(self.sk.labels), 3))

    def add(self, bone: str, comp: int, deg) -> None:
        if bone in self.sk.index:
            self.a[:, self.sk.index[bone], comp] += deg

    def rotations(self) -> np.ndarray:
        """(T, J, 3) local rotation vectors, clipped to the joint limits."""
        return self.sk.to_local(np.clip(np.radians(self.a), self.sk.lo, self.sk.hi))


def _times(fps: float, seconds: float) -> np.ndarray:
    return np.arange(int(round(seconds * fps)) + 1) / fps


def _walk(body, fps: float) -> np.ndarray:
    t = _times(fps, 2.2)
    phase = 2 * np.pi * t / 1.1
    p = _Anat(body, len(t))
    for side, ph in (("L", phase), ("R", phase + np.pi)):
        p.add(f"upperleg01.{side}", 0, 5 + 25 * np.sin(ph))  # hip flexion
        p.add(f"lowerleg01.{side}", 0, 5 + 50 * ((1 + np.cos(ph - 0.9)) / 2) ** 3)  # knee: most in early swing
        p.add(f"foot.{side}", 0, 8 * np.sin(ph))  # ankle
        other = ph + np.pi  # the arm swings with the opposite leg
        p.add(f"upperarm01.{side}", 0, 20 * np.sin(other))
        p.add(f"lowerarm01.{side}", 0, 10 + 10 * np.maximum(0.0, np.sin(other)))
    p.add("spine03", 2, 4 * np.sin(phase))
    return p.rotations()


def _ease(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    x = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _wave(body, fps: float) -> np.ndarray:
    t = _times(fps, 3.0)
    up = _ease(t, 0.0, 0.5) * (1 - _ease(t, 2.5, 3.0))
    p = _Anat(body, len(t))
    p.add("upperarm01.R", 1, 95 * up)  # abduction: the arm up sideways
    p.add("lowerarm01.R", 0, 58 * up)  # elbow to 100 degrees absolute
    p.add("upperarm01.R", 2, 30 * up * np.sin(2 * np.pi * 1.5 * t))  # the wave: rotation about the arm
    p.add("head", 2, -10 * up)
    return p.rotations()


def _squat(body, fps: float) -> np.ndarray:
    t = _times(fps, 2.0)
    d = np.sin(np.pi * t / 2.0) ** 2  # 0 -> 1 -> 0
    p = _Anat(body, len(t))
    for side in "LR":
        p.add(f"upperleg01.{side}", 0, 95 * d)
        p.add(f"upperleg01.{side}", 1, 10 * d)
        p.add(f"lowerleg01.{side}", 0, 110 * d)
        p.add(f"foot.{side}", 0, -25 * d)  # dorsiflexion (the ankle frame's +x is plantar flexion's opposite)
        p.add(f"upperarm01.{side}", 0, 80 * d)
    p.add("spine03", 0, 15 * d)
    return p.rotations()


def interpolate_poses(keys: np.ndarray, fps: float, seconds_per_key: float = 1.0) -> np.ndarray:
    """Eased per-bone shortest-rotation interpolation through key poses (K, J, 3) -> (T, J, 3)."""
    from scipy.spatial.transform import Rotation

    keys = np.asarray(keys, dtype=np.float64)
    k, j = keys.shape[:2]
    steps = max(1, int(round(seconds_per_key * fps)))
    out = [keys[:1]]
    for a, b in zip(keys[:-1], keys[1:], strict=True):
        ra, rb = Rotation.from_rotvec(a), Rotation.from_rotvec(b)
        rel = (ra.inv() * rb).as_rotvec()  # (J, 3)
        s = _ease(np.arange(1, steps + 1) / steps, 0.0, 1.0)
        seg = [(ra * Rotation.from_rotvec(rel * x)).as_rotvec() for x in s]
        out.append(np.stack(seg))
    return np.concatenate(out).reshape(-1, j, 3)


def motion_rotations(body, name: str, fps: float = 30.0, seed: int = 0) -> np.ndarray:
    """Bone rotations (T, J, 3) of the named motion (``motion_names``) at ``fps``."""
    if name == "walk":
        return _walk(body, fps)
    if name == "wave":
        return _wave(body, fps)
    if name == "squat":
        return _squat(body, fps)
    from mgt.data.poses import POSE_CATEGORIES, sample_pose

    if name not in POSE_CATEGORIES:
        raise ValueError(f"motion: unknown motion {name!r}; expected one of {', '.join(motion_names())} or a .bvh "
                         "file")
    rng = np.random.default_rng(seed)
    zero = np.zeros((len(body.bone_labels), 3))
    keys = [zero] + [sample_pose(body, rng, name)[0] for _ in range(2)] + [zero]
    return interpolate_poses(np.stack(keys), fps)


FOOT_BONES = ("foot.L", "foot.R", "toe1-1.L", "toe1-1.R", "toe5-1.L", "toe5-1.R")


def grounded(world: np.ndarray, rest: np.ndarray, names) -> np.ndarray:
    """Joint world transforms (T, J, 4, 4) moved vertically per frame so that the lowest foot joint (``FOOT_BONES``
    present in ``names``) is as high as the lowest one at ``rest`` (J, 4, 4)."""
    idx = [k for k, b in enumerate(names) if b in FOOT_BONES]
    if not idx:
        return world
    out = np.array(world, dtype=np.float64)
    ground = rest[idx, 2, 3].min()
    out[:, :, 2, 3] += (ground - out[:, idx, 2, 3].min(axis=1))[:, None]
    return out


def motion_world(body, phenotype, rotations, global_orient=None, translation=None,
                 ground: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Joint world transforms of a motion.

    Args:
        body: the ``AnnyBody``; phenotype: (P,); rotations: (T, J, 3) bone rotations.
        global_orient / translation: optional (T, 3) or (3,) per frame (default none); ground: keep the feet on
            the ground (``grounded``; only without a translation).
    Returns:
        rest (J, 4, 4) and world (T, J, 4, 4).
    """
    from mgt.avatar.rig import bone_poses, global_transform

    rot = np.asarray(rotations, dtype=np.float64)
    if rot.ndim != 3:
        raise ValueError(f"rotations: expected (T, J, 3), got {rot.shape}")
    rest, posed = bone_poses(body, phenotype, rot)
    T = len(rot)
    go = np.zeros((T, 3)) if global_orient is None else np.broadcast_to(np.asarray(global_orient, float), (T, 3))
    tr = np.zeros((T, 3)) if translation is None else np.broadcast_to(np.asarray(translation, float), (T, 3))
    g = np.stack([global_transform(go[k], tr[k]) for k in range(T)])
    world = g[:, None] @ posed
    if ground and translation is None:
        world = grounded(world, rest, body.bone_labels)
    return rest, world


__all__ = ["FOOT_BONES", "PROCEDURAL", "grounded", "interpolate_poses", "motion_names", "motion_rotations",
           "motion_world"]
