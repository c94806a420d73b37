"""The Anny skeleton's anatomical knowledge: body directions, anatomical frames and joint limits.

Owns the joint-limit tables (``JOINT_FRAMES``, ``JOINT_AXES``, ``JOINT_LIMITS_DEG``, the ``REST_*`` offsets) and the
per-body arrays built from them (``_Skeleton`` / ``_skeleton``), with the helpers ``joint_limits``,
``anatomical_angles``, ``clip_to_limits`` and ``within_limits``. Joint limits belong to the body: the pose sampler
(``mgt.data.poses``), the self-intersection proxy (``mgt.body.collision``) and the fitter's pose prior
(``mgt.fitting``) all read them from here.

Conventions (found empirically on Anny, ``mgt.body.anny_backend``):

* The world is Z up, metres; the body **faces -Y**; its left side is +X (``.L`` bones have x > 0); the pelvis (the
  ``root`` / ``spine05`` / ``pelvis.*`` heads) is at the model origin and the soles are about 0.87 m below it for
  the default adult.
* ``bone_rotations[j]`` is an axis-angle vector expressed in **world-aligned rest axes** carried by the parent
  (Anny's ``local-ref`` parameterisation: a bone's world rotation is the product of its ancestors' deltas and its
  own, each about the rest-pose X/Y/Z axes). A rotation by +0.5 rad moves the child joint as follows:

  ======================  ===========================  =============================  ==========================
  bone                    +x                           +y                             +z
  ======================  ===========================  =============================  ==========================
  spine*, neck*, head     bends forward (flexion)      bends to the body's left       turns to the body's left
  upperleg01.L (hip)      thigh backward (extension)   knee inward (adduction)        toes outward (ext. rot.)
  lowerleg01 (knee)       shin backward (flexion)      (varus/valgus, ~0)             (tibial twist)
  foot (ankle)            toes down (plantarflexion)   sole turns outward (eversion)  toes outward (left foot)
  clavicle.L              (axial)                      shoulder drops                 shoulder moves backward
  upperarm01.L            arm backward                 arm down / inward              arm backward (A-pose)
  ======================  ===========================  =============================  ==========================

  For right-side bones the y and z effects mirror (a left-side vector ``(x, y, z)`` corresponds to the right-side
  vector ``(x, -y, -z)``).
* The rest pose is an A-pose: the upper arm hangs 42 degrees away from the torso, the elbow is flexed 42 degrees
  (forearm forward), the knee 9 degrees. Because of the A-pose the arm's and hand's anatomical axes are tilted
  from the local ones (``JOINT_FRAMES['arm' | 'elbow' | 'hand']``, built from the measured rest directions).

Joint limits are boxes on the components of each bone's rotation vector in an **anatomical frame**: three
orthonormal axes given in the local (rest) axes above, left side; the right side uses the mirrored axes, so the same
limits and template angles apply to both sides (``JOINT_FRAMES``, ``JOINT_AXES``, ``JOINT_LIMITS_DEG``; the limits
are relative to the rest pose, e.g. the elbow's flexion range -40..100 is 2..142 degrees absolute).
"""

from __future__ import annotations

import weakref

import numpy as np

from mesh_ops.checks import to_float_array
from mgt.body.base import BodyModel

# Anny's major bones: what COCO-17 keypoints can tell (no hands, feet, twists or fingers); the body fit moves these
# by default and its pose prior covers them.
MAJOR_BONES = (
    "spine05", "spine04", "spine03", "spine02", "spine01", "neck01", "neck02", "neck03", "head",
    "clavicle.L", "clavicle.R", "upperarm01.L", "upperarm01.R", "lowerarm01.L", "lowerarm01.R",
    "upperleg01.L", "upperleg01.R", "lowerleg01.L", "lowerleg01.R",
)  # fmt: skip

FORWARD = np.array([0.0, -1.0, 0.0])  # the direction the body faces
LEFT = np.array([1.0, 0.0, 0.0])  # the body's left
UP = np.array([0.0, 0.0, 1.0])

# ----------------------------------------------------------------------------------------------------------------
# Anatomical frames (rows: the three anatomical axes in local rest axes, left side).


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _frame(first, third) -> np.ndarray:
    """Orthonormal rows (a0, a1, a2) with a0 along ``first``, a2 along ``third`` made orthogonal, a1 = a2 x a0."""
    a0 = _unit(first)
    a2 = _unit(np.asarray(third, float) - a0 * (a0 @ np.asarray(third, float)))
    return np.stack([a0, np.cross(a2, a0), a2])


# Rest directions of the left arm in Anny's A-pose (default phenotype; they vary by a few degrees with shape).
_ARM_DOWN = _unit([0.669, -0.020, -0.743])  # shoulder (upperarm01) -> elbow (lowerarm01)
_FOREARM = _unit([0.506, -0.684, -0.524])  # elbow -> wrist
_HAND = _unit([0.422, -0.754, -0.503])  # wrist -> middle-finger base
_KNUCKLES = _unit([0.385, 0.823, -0.418])  # index-finger base -> little-finger base
_ARM_FLEX = _unit(np.cross(_ARM_DOWN, FORWARD))  # hinge axis that swings the arm / forearm forward

_X, _Y, _Z = np.eye(3)
JOINT_FRAMES: dict[str, np.ndarray] = {
    # name: rows = (axis of component 0, 1, 2), positive = the anatomical motion named in JOINT_AXES
    "central": np.stack([_X, _Y, _Z]),
    "hip": np.stack([-_X, -_Y, _Z]),
    "knee": np.stack([_X, -_Y, _Z]),
    "ankle": np.stack([-_X, -_Y, _Z]),
    "toe": np.stack([_X, -_Y, _Z]),
    "girdle": np.stack([-_Y, -_Z, _X]),
    "arm": np.stack([_ARM_FLEX, -_Y, np.cross(_ARM_FLEX, -_Y)]),
    "elbow": _frame(_ARM_FLEX, _FOREARM),
    "hand": _frame(_KNUCKLES, _HAND),
}
JOINT_AXES = {
    "central": ("flexion (forward)", "lateral bend (to the left)", "twist (to the left)"),
    "hip": ("flexion", "abduction", "external rotation"),
    "knee": ("flexion", "valgus", "external rotation"),
    "ankle": ("dorsiflexion", "inversion", "toe-out"),
    "toe": ("curl", "spread", "twist"),
    "girdle": ("elevation", "protraction", "axial rotation"),
    "arm": ("flexion (forward)", "abduction", "external rotation"),
    "elbow": ("flexion", "deviation", "pronation"),
    "hand": ("flexion (to the palm)", "ulnar deviation", "pronation"),
}
_CENTRAL_MIRROR = np.array([1.0, -1.0, -1.0])  # a central bone's components under left/right mirroring

# Rest-pose anatomical offsets (degrees): the template helpers speak absolute angles, the table stores deltas.
REST_ELBOW_FLEXION_DEG = 42.0
REST_KNEE_FLEXION_DEG = 8.6
REST_ARM_ABDUCTION_DEG = 42.0

# Per-bone (frame, limits in degrees ((lo0, hi0), (lo1, hi1), (lo2, hi2))) on the components in that frame, relative to
# the rest pose. "{s}" is expanded to L and R. Bones not listed (eyes) stay at rest.
_Z3 = ((0, 0), (0, 0), (0, 0))
_FINGER = ((-10, 80), (-8, 8), (-5, 5))
_THUMB = ((-12, 12), (-12, 12), (-12, 12))
_TOE = ((-25, 25), (-5, 5), (-3, 3))
_SPINE = ((-6, 14), (-6, 6), (-7, 7))
_NECK = ((-15, 12), (-10, 10), (-18, 18))
JOINT_LIMITS_DEG: dict[str, tuple[str, tuple]] = {
    "root": ("central", ((-15, 40), (-10, 10), (-15, 15))),  # pelvis tilt (whole body; the legs compensate)
    **{f"spine0{i}": ("central", _SPINE) for i in range(1, 6)},  # x5: total (-30..70, +-30, +-35)
    **{f"neck0{i}": ("central", _NECK) for i in range(1, 4)},
    "head": ("central", ((-20, 20), (-15, 15), (-25, 25))),
    "clavicle.{s}": ("girdle", ((-10, 30), (-20, 20), (-10, 10))),
    "shoulder01.{s}": ("girdle", ((-10, 20), (-15, 15), (-10, 10))),
    "upperarm01.{s}": ("arm", ((-70, 150), (-45, 135), (-90, 90))),  # glenohumeral, from the A-pose
    "upperarm02.{s}": ("arm", ((-5, 5), (-5, 5), (-30, 30))),  # humeral twist
    "lowerarm01.{s}": ("elbow", ((-40, 100), (-5, 5), (-20, 20))),  # elbow: 2..142 deg absolute flexion
    "lowerarm02.{s}": ("elbow", ((-3, 3), (-3, 3), (-60, 60))),  # forearm pronation / supination
    "wrist.{s}": ("hand", ((-60, 70), (-20, 30), (-10, 10))),
    **{f"finger{k}-{i}.{{s}}": ("hand", _FINGER) for k in range(2, 6) for i in range(1, 4)},
    **{f"finger1-{i}.{{s}}": ("hand", _THUMB) for i in range(1, 4)},
    **{f"metacarpal{k}.{{s}}": ("hand", ((-3, 3), (-3, 3), (-3, 3))) for k in range(1, 5)},
    "pelvis.{s}": ("hip", _Z3),
    "upperleg01.{s}": ("hip", ((-25, 130), (-25, 80), (-35, 45))),
    "upperleg02.{s}": ("hip", ((-5, 5), (-5, 5), (-20, 20))),  # femoral twist
    "lowerleg01.{s}": ("knee", ((-8, 140), (-3, 3), (-10, 10))),  # knee: 0.6..149 deg absolute flexion
    "lowerleg02.{s}": ("knee", ((-3, 3), (-3, 3), (-10, 10))),
    "foot.{s}": ("ankle", ((-45, 35), (-15, 25), (-20, 20))),
    **{f"toe{k}-{i}.{{s}}": ("toe", _TOE) for k in range(1, 6) for i in range(1, 4)},
}
_REQUIRED_BONES = (
    "root", "spine05", "spine01", "neck01", "head", "clavicle.L", "upperarm01.L", "lowerarm01.L", "wrist.L",
    "upperleg01.L", "lowerleg01.L", "foot.L", "upperleg01.R", "lowerleg01.R", "foot.R",
)  # fmt: skip


def _expand_table() -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """bone -> (frame rows (3, 3), lo (3,) rad, hi (3,) rad), both sides."""
    out = {}
    for key, (frame, lim) in JOINT_LIMITS_DEG.items():
        lim = np.radians(np.asarray(lim, dtype=np.float64))
        rows = JOINT_FRAMES[frame]
        if "{s}" in key:
            out[key.format(s="L")] = (rows, lim[:, 0], lim[:, 1])
            out[key.format(s="R")] = (rows * _CENTRAL_MIRROR, lim[:, 0], lim[:, 1])
        else:
            out[key] = (rows, lim[:, 0], lim[:, 1])
    return out


_TABLE = _expand_table()


class _Skeleton:
    """Per-body arrays: anatomical frames (J, 3, 3), limits ``lo`` / ``hi`` (J, 3) radians, bone ``index``."""

    def __init__(self, body: BodyModel):
        labels = tuple(body.bone_labels)
        missing = [b for b in _REQUIRED_BONES if b not in labels]
        if missing:
            raise ValueError(f"body: pose sampling needs the Anny skeleton; missing bones {missing}")
        self.labels = labels
        self.index = {b: i for i, b in enumerate(labels)}
        n = len(labels)
        self.frames = np.tile(np.eye(3), (n, 1, 1))
        self.lo = np.zeros((n, 3))
        self.hi = np.zeros((n, 3))
        for i, b in enumerate(labels):
            if b in _TABLE:
                self.frames[i], self.lo[i], self.hi[i] = _TABLE[b]

    def to_local(self, anat: np.ndarray) -> np.ndarray:
        """Anatomical components (..., J, 3) radians -> local rotation vectors (..., J, 3)."""
        return np.einsum("jab,...ja->...jb", self.frames, anat)

    def to_anatomical(self, rot: np.ndarray) -> np.ndarray:
        """Local rotation vectors (..., J, 3) -> anatomical components (..., J, 3) radians."""
        return np.einsum("jab,...jb->...ja", self.frames, rot)


_SKELETONS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _skeleton(body) -> _Skeleton:
    """The cached ``_Skeleton`` of a body model (ValueError for other objects or skeletons without Anny's bones)."""
    if not isinstance(body, BodyModel):
        raise ValueError(f"body: expected a BodyModel, got {type(body).__name__}")
    sk = _SKELETONS.get(body)
    if sk is None:
        sk = _SKELETONS[body] = _Skeleton(body)
    return sk


def joint_limits(body: BodyModel) -> tuple[np.ndarray, np.ndarray]:
    """Per-bone limits on the anatomical components: (lo, hi), each (J, 3) radians, in ``body.bone_labels`` order."""
    sk = _skeleton(body)
    return sk.lo.copy(), sk.hi.copy()


def anatomical_angles(body: BodyModel, bone_rotations) -> np.ndarray:
    """Anatomical components of local rotation vectors: (..., J, 3) -> (..., J, 3) radians (see ``JOINT_FRAMES``)."""
    sk = _skeleton(body)
    rot = _check_rotations(bone_rotations, len(sk.labels), "bone_rotations")
    return sk.to_anatomical(rot)


def clip_to_limits(body: BodyModel, bone_rotations) -> np.ndarray:
    """Clip local rotation vectors (..., J, 3) to the joint limits (component-wise in the anatomical frames)."""
    sk = _skeleton(body)
    rot = _check_rotations(bone_rotations, len(sk.labels), "bone_rotations")
    return sk.to_local(np.clip(sk.to_anatomical(rot), sk.lo, sk.hi))


def within_limits(body: BodyModel, bone_rotations, tol_deg: float = 1e-6) -> np.ndarray:
    """Whether each pose (..., J, 3) respects every joint limit: bool array of shape (...)."""
    sk = _skeleton(body)
    a = sk.to_anatomical(_check_rotations(bone_rotations, len(sk.labels), "bone_rotations"))
    tol = np.radians(tol_deg)
    return np.all((a >= sk.lo - tol) & (a <= sk.hi + tol), axis=(-1, -2))


def _check_rotations(x, n_bones: int, name: str) -> np.ndarray:
    x = to_float_array(x, name)
    if x.ndim < 2 or x.shape[-2:] != (n_bones, 3):
        raise ValueError(f"{name}: expected shape (..., {n_bones}, 3), got {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{name}: contains NaN or inf")
    return x


def bone_stem(bone: str) -> str:
    """A bone name without side suffix, dash part and digits (``"finger2-1.L"`` -> ``"finger"``)."""
    return bone.split(".")[0].split("-")[0].rstrip("0123456789")


def check_phenotype(x, n: int, name: str) -> np.ndarray:
    """Phenotype(s) as float64, (n,) or (B, n), finite; ValueError naming ``name`` otherwise."""
    x = to_float_array(x, name)
    if x.ndim not in (1, 2) or x.shape[-1] != n:
        raise ValueError(f"{name}: expected shape ({n},) or (B, {n}), got {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{name}: contains NaN or inf")
    return x


__all__ = [
    "MAJOR_BONES",
    "FORWARD",
    "LEFT",
    "UP",
    "REST_ELBOW_FLEXION_DEG",
    "REST_KNEE_FLEXION_DEG",
    "REST_ARM_ABDUCTION_DEG",
    "JOINT_FRAMES",
    "JOINT_AXES",
    "JOINT_LIMITS_DEG",
    "anatomical_angles",
    "bone_stem",
    "check_phenotype",
    "clip_to_limits",
    "joint_limits",
    "within_limits",
]
