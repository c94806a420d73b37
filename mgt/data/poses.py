"""Pose, shape and estimator-error sampling for synthetic humans on the Anny skeleton.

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

Public API:

* ``sample_pose(body, rng, category=None, *, phenotype=None)`` -> ((J, 3) bone rotations, category), one of
  ``POSE_CATEGORIES``; ``sample_global(rng, yaw_range)`` -> (3,) global orientation; ``sample_phenotype(rng)`` ->
  (6,) phenotype; ``estimator_error(body, params, rng, cfg, camera_center)`` -> perturbed ``BodyParams``
  (``EstimatorErrorConfig``).
* Joint-limit helpers: ``joint_limits``, ``anatomical_angles``, ``clip_to_limits``, ``within_limits``; the
  self-intersection proxy ``self_intersection_depth`` (``SELF_INTERSECTION_TOLERANCE``); ``age_value`` /
  ``age_years`` (Anny's age calibration).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
import torch
from scipy import sparse
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from mesh_ops.checks import to_float_array
from mgt.body.base import BodyModel, BodyParams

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
    """Per-body arrays: anatomical frames (J, 3, 3), limits (J, 3) radians, intersection-probe sets."""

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
        self._probes = None

    def to_local(self, anat: np.ndarray) -> np.ndarray:
        """Anatomical components (..., J, 3) radians -> local rotation vectors (..., J, 3)."""
        return np.einsum("jab,...ja->...jb", self.frames, anat)

    def to_anatomical(self, rot: np.ndarray) -> np.ndarray:
        return np.einsum("jab,...jb->...ja", self.frames, rot)

    def probes(self, body: BodyModel):
        if self._probes is None:
            self._probes = _make_probes(body, self.labels)
        return self._probes


_SKELETONS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _skeleton(body) -> _Skeleton:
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


# ----------------------------------------------------------------------------------------------------------------
# Self-intersection proxy.

# Parts by dominant bone stem (name without side suffix and digits).
_PART_STEMS = {
    "torso": ("root", "spine", "clavicle", "pelvis", "breast"),
    "head": ("head", "neck", "eye", "jaw"),
    "upper_arm": ("shoulder", "upperarm"),
    "forearm": ("lowerarm",),
    "hand": ("wrist", "finger", "metacarpal"),
    "thigh": ("upperleg",),
    "shin": ("lowerleg",),
    "foot": ("foot", "toe"),
}
# Probe parts (points that must not sink into an obstacle) -> obstacle parts ("X" same side, "Y" other side).
_ARM_OBSTACLES = ("torso", "head", "thigh.X", "thigh.Y", "shin.X", "shin.Y", "upper_arm.Y", "forearm.Y")
_LEG_OBSTACLES = ("torso_upper", "thigh.Y", "shin.Y", "foot.Y")  # not the hip region the thighs fold against
_PROBE_PAIRS = {
    "hand": _ARM_OBSTACLES,
    "forearm": _ARM_OBSTACLES,
    "upper_arm_distal": ("torso", "head", "thigh.X", "thigh.Y", "upper_arm.Y", "forearm.Y"),
    "thigh_distal": _LEG_OBSTACLES,
    "shin": _LEG_OBSTACLES + ("head",),
    "foot": _LEG_OBSTACLES + ("head",),
}
_PROBES_PER_PART = 120
_OBSTACLE_POINTS = 1500
# Minimum distances (metres, for the average adult; scaled by thigh length) between joint centres of the two sides.
_JOINT_CLEARANCE = {
    ("wrist.L", "wrist.R"): 0.05,
    ("lowerarm01.L", "lowerarm01.R"): 0.07,
    ("lowerleg01.L", "lowerleg01.R"): 0.09,
    ("foot.L", "foot.R"): 0.07,
    ("lowerleg02.L", "lowerleg02.R"): 0.07,
}
_REF_THIGH = 0.39  # hip-knee distance of the average body the clearances are given for
# A point inside a part is at most about the part's radius from its nearest surface vertex: probes farther than this
# (metres, average adult, scaled by thigh length) are outside, which also keeps a part's open ends from reading as
# 'behind the surface' for points beyond them.
_PART_RADIUS = {"torso": 0.14, "torso_upper": 0.14, "head": 0.1, "thigh": 0.1, "upper_arm": 0.07, "shin": 0.07,
                "forearm": 0.06, "foot": 0.05}  # fmt: skip
_INSIDE_COS = 0.5  # inside: the offset from the nearest vertex points against its normal (cosine below -0.5)
SELF_INTERSECTION_TOLERANCE = 0.02  # metres of estimated penetration accepted (soft tissue contact)


def _stem(bone: str) -> str:
    return bone.split(".")[0].split("-")[0].rstrip("0123456789")


def _make_probes(body: BodyModel, labels) -> dict:
    w = body.skinning_weights()
    dominant = np.asarray(labels, dtype=object)[w.argmax(axis=1)]
    stems = np.array([_stem(b) for b in dominant])
    sides = np.array([b[-1] if b[-2:] in (".L", ".R") else "" for b in dominant])
    parts = {}
    for part, prefixes in _PART_STEMS.items():
        base = np.isin(stems, prefixes)
        if part in ("torso", "head"):
            parts[part] = np.flatnonzero(base)
            if part == "torso":
                hips = np.isin(dominant, ("root", "spine05", "pelvis.L", "pelvis.R"))
                parts["torso_upper"] = np.flatnonzero(base & ~hips)
        else:
            for s in "LR":
                parts[f"{part}.{s}"] = np.flatnonzero(base & (sides == s))
    # distal halves of the upper arm and thigh (skinning folds at the armpit and groin are not collisions)
    with torch.no_grad():
        _, rest_joints = body.pose_with_joints(body.default_params(1))
    rest_joints = rest_joints[0].numpy()
    verts = np.asarray(body.template_vertices)
    for s in "LR":
        for name, part, (head, tail) in (
            ("upper_arm_distal", "upper_arm", ("upperarm01", "lowerarm01")),
            ("thigh_distal", "thigh", ("upperleg01", "lowerleg01")),
        ):
            h, t = rest_joints[labels.index(f"{head}.{s}")], rest_joints[labels.index(f"{tail}.{s}")]
            along = (verts - h) @ (t - h) / np.sum((t - h) ** 2)
            idx = parts[f"{part}.{s}"]
            parts[f"{name}.{s}"] = idx[along[idx] > 0.5]

    def subsample(idx, k):
        return idx if len(idx) <= k else idx[np.linspace(0, len(idx) - 1, k).round().astype(int)]

    names, obstacles, radii, checks = {}, [], [], []
    for probe, obst in _PROBE_PAIRS.items():
        for s, o in (("L", "R"), ("R", "L")):
            pidx = subsample(parts[f"{probe}.{s}"], _PROBES_PER_PART)
            for name in obst:
                name = name.replace(".X", "." + s).replace(".Y", "." + o)
                if name not in names:
                    names[name] = len(obstacles)
                    obstacles.append(subsample(parts[name], _OBSTACLE_POINTS))
                    radii.append(_PART_RADIUS[name.split(".")[0]])
                checks.append((pidx, names[name]))
    joints = [(labels.index(a), labels.index(b), d) for (a, b), d in _JOINT_CLEARANCE.items() if a in labels]
    thigh = (labels.index("upperleg01.L"), labels.index("lowerleg01.L"))
    faces = np.asarray(body.faces)
    m = len(faces)
    incidence = sparse.csr_matrix(
        (np.ones(3 * m), (faces.T.ravel(), np.tile(np.arange(m), 3))), shape=(body.n_vertices, m)
    )
    return {"checks": checks, "obstacles": obstacles, "radii": np.array(radii), "joints": joints, "thigh": thigh,
            "incidence": incidence}  # fmt: skip


def _vertex_normals(verts: np.ndarray, faces: np.ndarray, incidence=None) -> np.ndarray:
    """Area-weighted unit vertex normals (n, 3); ``incidence`` is an optional sparse (n, m) vertex-face matrix."""
    tri = verts[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    if incidence is None:
        vn = np.zeros_like(verts)
        for k in range(3):
            np.add.at(vn, faces[:, k], fn)
    else:
        vn = incidence @ fn
    return vn / (np.linalg.norm(vn, axis=1, keepdims=True) + 1e-12)


def _pose_batch(body: BodyModel, rot: np.ndarray, phenotype=None) -> tuple[np.ndarray, np.ndarray]:
    """Pose (B, J, 3) local rotations (identity global transform): vertices (B, n, 3) and joints (B, J, 3)."""
    b = rot.shape[0]
    params = body.default_params(b)
    if phenotype is not None:
        ph = np.asarray(phenotype, dtype=np.float64)
        params.phenotype = torch.as_tensor(np.broadcast_to(ph, (b, ph.shape[-1])).copy(), dtype=torch.float64)
    params.bone_rotations = torch.as_tensor(rot, dtype=torch.float64)
    with torch.no_grad():
        verts, joints = body.pose_with_joints(params)
    return verts.numpy(), joints.numpy()


def self_intersection_depth(body: BodyModel, bone_rotations, phenotype=None) -> np.ndarray:
    """Estimated worst self-penetration of posed bodies (a cheap proxy), in metres.

    For sparse vertex samples of the distal limb parts (hands, forearms, lower upper arms, lower thighs, shins,
    feet) the nearest vertex of each other body part (torso, head, the other limbs; cKDTree) is found; a probe
    within the part's radius of it and behind its normal is inside that part, by the distance behind the normal. Joint
    centres of the two arms / legs must also keep a minimum clearance (a shortfall counts as penetration).

    Args:
        body: the body model (Anny skeleton).
        bone_rotations: (J, 3) or (B, J, 3) local rotation vectors.
        phenotype: optional (P,) or (B, P) phenotype to pose with (default: the average body).

    Returns:
        (B,) float64 metres (0 where nothing penetrates); compare with ``SELF_INTERSECTION_TOLERANCE``.
    """
    sk = _skeleton(body)
    rot = _check_rotations(bone_rotations, len(sk.labels), "bone_rotations")
    rot = rot.reshape(-1, len(sk.labels), 3)
    if phenotype is not None:
        phenotype = _as_phenotype(phenotype, len(body.phenotype_labels), "phenotype")
        if phenotype.ndim == 2 and phenotype.shape[0] not in (1, rot.shape[0]):
            raise ValueError(f"phenotype: batch {phenotype.shape[0]} does not match bone_rotations ({rot.shape[0]})")
    verts, joints = _pose_batch(body, rot, phenotype)
    return np.array([_depth(body, sk, v, j) for v, j in zip(verts, joints, strict=False)])


def _depth(body, sk: _Skeleton, v: np.ndarray, jnt: np.ndarray) -> float:
    """Self-intersection proxy of one posed body: vertices (n, 3), joints (J, 3) -> metres."""
    probes = sk.probes(body)
    normals = _vertex_normals(v, body.faces, probes["incidence"])
    trees = [cKDTree(v[oidx]) for oidx in probes["obstacles"]]
    scale = np.linalg.norm(jnt[probes["thigh"][0]] - jnt[probes["thigh"][1]]) / _REF_THIGH
    radii = probes["radii"] * scale
    worst = 0.0
    for pidx, k in probes["checks"]:
        dist, nn = trees[k].query(v[pidx], distance_upper_bound=radii[k])
        hit = np.isfinite(dist)
        if not hit.any():
            continue
        q = probes["obstacles"][k][nn[hit]]
        depth = -np.einsum("ij,ij->i", v[pidx[hit]] - v[q], normals[q])
        # behind the nearest surface vertex, against its normal: inside that part
        inside = depth > _INSIDE_COS * dist[hit]
        if inside.any():
            worst = max(worst, float(depth[inside].max()))
    for a, c, d in probes["joints"]:
        worst = max(worst, d * scale - float(np.linalg.norm(jnt[a] - jnt[c])))
    return max(worst, 0.0)


def _as_phenotype(x, n: int, name: str) -> np.ndarray:
    x = to_float_array(x, name)
    if x.ndim not in (1, 2) or x.shape[-1] != n:
        raise ValueError(f"{name}: expected shape ({n},) or (B, {n}), got {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{name}: contains NaN or inf")
    return x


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
        key = name if name in table else _stem(b)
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
        phenotype = _as_phenotype(phenotype, len(body.phenotype_labels), "phenotype")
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
        verts, joints = _pose_batch(body, cands, phenotype)
        for cand, v, j in zip(cands, verts, joints, strict=False):
            depth = _depth(body, sk, v, j)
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


# Anny's shape calibration (anny/data/shape_calibration, fitted to WHO height-for-age data): age in years <-> Anny's
# 'age' value, and Beta(alpha, beta) distributions of the 'height' value given the age value.
_AGE_YEARS = np.array([0.0, 1.0, 4.0, 11.0, 16.0, 18.0, 64.0, 110.0])
_AGE_VALUE = np.array([0.0, 0.05, 0.215, 0.415, 0.67, 0.77, 0.83, 1.0])
_HEIGHT_AGE = np.array([0.0, 0.05, 0.215, 0.415, 0.67])
_HEIGHT_BETA = {  # gender <= 0.5 (male) / > 0.5 (female): (alpha anchors, beta anchors)
    "male": (np.array([21.596, 51.978, 22.147, 13.405, 16.496]), np.array([58.601, 57.360, 45.859, 22.105, 25.656])),
    "female": (np.array([29.521, 66.282, 31.816, 21.264, 13.684]), np.array([96.722, 74.540, 59.491, 23.975, 25.748])),
}
# (probability, youngest, oldest years): children, teenagers, adults, elderly
PHENOTYPE_AGE_GROUPS = ((0.2, 3.0, 12.0), (0.1, 12.0, 18.0), (0.55, 18.0, 64.0), (0.15, 64.0, 90.0))


def age_value(years) -> np.ndarray:
    """Anny 'age' phenotype value for an age in years (Anny's calibration; 1 y -> 0.05, 18 y -> 0.77)."""
    return np.interp(np.asarray(years, dtype=np.float64), _AGE_YEARS, _AGE_VALUE)


def age_years(value) -> np.ndarray:
    """Inverse of ``age_value``."""
    return np.interp(np.asarray(value, dtype=np.float64), _AGE_VALUE, _AGE_YEARS)


def sample_phenotype(rng: np.random.Generator) -> np.ndarray:
    """Random plausible phenotype, (6,) float64 in [0, 1]: [gender, age, muscle, weight, height, proportions].

    * age: years from ``PHENOTYPE_AGE_GROUPS`` (20% children 3-12 y, 10% teenagers, 55% adults 18-64, 15% elderly
      64-90), mapped with Anny's calibration (3 y -> 0.16, 12 y -> 0.46, 18 y -> 0.77, 90 y -> 0.93). Values below
      ~0.15 are babies / toddlers and are not produced.
    * gender: 0 = male, 1 = female; 45% near 0 (0-0.25), 45% near 1 (0.75-1), 10% in between.
    * height: Anny's age- and sex-conditional Beta distribution (adult means ~0.39 male -> 1.75 m, ~0.35 female ->
      1.61 m; one unit of 'height' is ~1 m at adult size), clipped to [0.1, 0.75].
    * weight, muscle: Beta(2, 2) (0.5 average; the extremes look thin / heavy but not pathological);
      proportions: Beta(1.5, 1.5).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    probs = np.array([g[0] for g in PHENOTYPE_AGE_GROUPS])
    g = PHENOTYPE_AGE_GROUPS[int(rng.choice(len(probs), p=probs / probs.sum()))]
    age = float(age_value(rng.uniform(g[1], g[2])))
    u = rng.random()
    gender = rng.uniform(0.0, 0.25) if u < 0.45 else rng.uniform(0.75, 1.0) if u < 0.9 else rng.uniform(0.25, 0.75)
    a_anchors, b_anchors = _HEIGHT_BETA["male" if gender <= 0.5 else "female"]
    a = np.interp(age, _HEIGHT_AGE, a_anchors)
    b = np.interp(age, _HEIGHT_AGE, b_anchors)
    height = float(np.clip(rng.beta(a, b), 0.1, 0.75))
    muscle = rng.beta(2.0, 2.0)
    weight = rng.beta(2.0, 2.0)
    proportions = rng.beta(1.5, 1.5)
    return np.array([gender, age, muscle, weight, height, proportions], dtype=np.float64)


# ----------------------------------------------------------------------------------------------------------------
# Estimator errors.


@dataclass
class EstimatorErrorConfig:
    """Error model of an HMR-style body estimator (all sigmas are per axis; noise is truncated at ``truncate``
    sigmas).

    Attributes:
        trunk_sigma_deg: each spine and neck bone, clavicles, shoulder girdle (the 5-bone spine chain and the
            3-bone neck add up to ~sqrt(5) and ~sqrt(3) times more).
        limb_sigma_deg: shoulders (upperarm01), elbows (lowerarm01), hips (upperleg01), knees (lowerleg01); the
            angle error norm is ~1.6 sigma on average, up to ~15 degrees at 3 sigma.
        twist_sigma_deg: the mid-limb twist bones (upperarm02, lowerarm02, upperleg02, lowerleg02).
        extremity_sigma_deg: wrists, ankles, head.
        digit_sigma_deg: fingers, metacarpals, toes.
        global_tilt_sigma_deg, global_yaw_sigma_deg: error of the global orientation (world X / Y, and Z).
        phenotype_sigma: (6,) per phenotype value ([gender, age, muscle, weight, height, proportions]).
        depth_range: (lo, hi) relative depth error: the body moves along the camera ray by a factor 1 +- U(lo, hi).
        depth_compensation: fraction of the depth factor turned into a height change (1: the 2D projection keeps its
            size; 0: the body only moves).
    """

    trunk_sigma_deg: float = 1.2
    limb_sigma_deg: float = 4.0
    twist_sigma_deg: float = 1.5
    extremity_sigma_deg: float = 6.0
    digit_sigma_deg: float = 3.0
    global_tilt_sigma_deg: float = 1.5
    global_yaw_sigma_deg: float = 3.0
    phenotype_sigma: tuple = (0.03, 0.02, 0.07, 0.07, 0.03, 0.05)
    depth_range: tuple = (0.05, 0.15)
    depth_compensation: float = 0.3
    truncate: float = 2.5

    def bone_sigmas(self, bone_labels) -> np.ndarray:
        """(J,) per-bone sigma in radians (0 for the root, pelvis bones and eyes)."""
        out = np.zeros(len(bone_labels))
        for i, b in enumerate(bone_labels):
            st, name = _stem(b), b.split(".")[0]
            if st in ("wrist", "foot", "head"):
                out[i] = self.extremity_sigma_deg
            elif name in ("upperarm01", "lowerarm01", "upperleg01", "lowerleg01"):
                out[i] = self.limb_sigma_deg
            elif name in ("upperarm02", "lowerarm02", "upperleg02", "lowerleg02"):
                out[i] = self.twist_sigma_deg
            elif st in ("spine", "neck", "clavicle", "shoulder"):
                out[i] = self.trunk_sigma_deg
            elif st in ("finger", "metacarpal", "toe"):
                out[i] = self.digit_sigma_deg
        return np.radians(out)

    def validate(self, n_phenotype: int) -> None:
        for name in ("trunk_sigma_deg", "limb_sigma_deg", "twist_sigma_deg", "extremity_sigma_deg", "digit_sigma_deg",
                     "global_tilt_sigma_deg", "global_yaw_sigma_deg", "truncate"):  # fmt: skip
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"cfg.{name}: expected a finite number >= 0, got {v!r}")
        ps = np.asarray(self.phenotype_sigma, dtype=np.float64)
        if ps.shape != (n_phenotype,) or not np.isfinite(ps).all() or (ps < 0).any():
            raise ValueError(f"cfg.phenotype_sigma: expected {n_phenotype} values >= 0, got {self.phenotype_sigma!r}")
        dr = np.asarray(self.depth_range, dtype=np.float64)
        if dr.shape != (2,) or not np.isfinite(dr).all() or dr[0] < 0 or dr[0] > dr[1] or dr[1] >= 1:
            raise ValueError(f"cfg.depth_range: expected 0 <= lo <= hi < 1, got {self.depth_range!r}")
        if not (0.0 <= float(self.depth_compensation) <= 1.0):
            raise ValueError(f"cfg.depth_compensation: expected a value in [0, 1], got {self.depth_compensation!r}")


def _truncated_normal(rng, shape, truncate):
    x = rng.standard_normal(shape)
    return np.clip(x, -truncate, truncate) if truncate > 0 else x


def estimator_error(
    body: BodyModel,
    params: BodyParams,
    rng: np.random.Generator,
    cfg: EstimatorErrorConfig | None = None,
    camera_center=None,
) -> BodyParams:
    """Simulate the errors of an HMR-style estimator on ground-truth body parameters.

    * bone rotations: each bone's rotation is composed with an independent axis-angle noise (in its own frame,
      per-axis sigma ``cfg.bone_sigmas``), so the angle between the true and the estimated local rotation is the
      noise's norm;
    * global orientation: world-frame tilt (X, Y) and yaw (Z) errors composed on the left;
    * phenotype: independent perturbations (``cfg.phenotype_sigma``), clipped to [0, 1];
    * depth / scale (only with ``camera_center``): the body's centre (its mean vertex) is moved along the ray from
      the camera by a factor 1 +- U(depth_range) and its height value is changed so that its metric height scales
      by that factor to the power ``depth_compensation`` (the 2D projection keeps a similar size).

    Args:
        body: the body model.
        params: ground-truth ``BodyParams`` (batch B); not modified.
        rng: numpy random generator.
        cfg: ``EstimatorErrorConfig`` (default values when None).
        camera_center: optional (3,) camera centre in world coordinates.

    Returns:
        New ``BodyParams`` of batch B (float64).
    """
    if not isinstance(body, BodyModel):
        raise ValueError(f"body: expected a BodyModel, got {type(body).__name__}")
    if not isinstance(params, BodyParams):
        raise ValueError(f"params: expected BodyParams, got {type(params).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    cfg = EstimatorErrorConfig() if cfg is None else cfg
    if not isinstance(cfg, EstimatorErrorConfig):
        raise ValueError(f"cfg: expected an EstimatorErrorConfig, got {type(cfg).__name__}")
    try:
        body.check_params(params)
    except ValueError as exc:
        raise ValueError(f"params: {exc}") from exc
    n_ph = len(body.phenotype_labels)
    cfg.validate(n_ph)
    cam = None
    if camera_center is not None:
        cam = np.asarray(camera_center.detach().cpu() if isinstance(camera_center, torch.Tensor) else camera_center,
                         dtype=np.float64)  # fmt: skip
        if cam.shape != (3,) or not np.isfinite(cam).all():
            raise ValueError(f"camera_center: expected a finite (3,) point, got shape {cam.shape}")

    p = params.to(torch.float64)
    b, nj = p.batch_size, len(body.bone_labels)
    rot = p.bone_rotations.detach().cpu().numpy().reshape(-1, 3)
    sig = cfg.bone_sigmas(body.bone_labels)
    noise = _truncated_normal(rng, (b, nj, 3), cfg.truncate) * sig[None, :, None]
    est_rot = (Rotation.from_rotvec(rot) * Rotation.from_rotvec(noise.reshape(-1, 3))).as_rotvec().reshape(b, nj, 3)

    g_noise = _truncated_normal(rng, (b, 3), cfg.truncate) * np.radians(
        [cfg.global_tilt_sigma_deg, cfg.global_tilt_sigma_deg, cfg.global_yaw_sigma_deg]
    )
    g_err = Rotation.from_rotvec(g_noise * [0, 0, 1]) * Rotation.from_rotvec(g_noise * [1, 1, 0])
    est_glob = (g_err * Rotation.from_rotvec(p.global_orient.detach().cpu().numpy())).as_rotvec()

    ph = p.phenotype.detach().cpu().numpy()
    est_ph = np.clip(ph + _truncated_normal(rng, ph.shape, cfg.truncate) * np.asarray(cfg.phenotype_sigma), 0, 1)
    est_t = p.translation.detach().cpu().numpy().copy()

    out = BodyParams(
        phenotype=torch.as_tensor(est_ph, dtype=torch.float64),
        bone_rotations=torch.as_tensor(est_rot, dtype=torch.float64),
        global_orient=torch.as_tensor(est_glob, dtype=torch.float64),
        translation=torch.as_tensor(est_t, dtype=torch.float64),
    )
    if cam is not None:
        lo, hi = cfg.depth_range
        factor = 1.0 + rng.uniform(lo, hi, b) * rng.choice([-1.0, 1.0], b)
        with torch.no_grad():
            centre = body.pose(params.to(torch.float64)).mean(dim=1).numpy()  # (B, 3)
        est_t = est_t + (factor[:, None] - 1.0) * (centre - cam[None])
        out.translation = torch.as_tensor(est_t, dtype=torch.float64)
        if cfg.depth_compensation > 0:
            out.phenotype = torch.as_tensor(_rescale_height(body, est_ph, factor**cfg.depth_compensation))
    return out


def _rescale_height(body: BodyModel, phenotype: np.ndarray, factor: np.ndarray) -> np.ndarray:
    """Change the 'height' value of phenotypes (B, P) so that the rest height scales by ``factor`` (B,)."""
    k = list(body.phenotype_labels).index("height") if "height" in body.phenotype_labels else None
    if k is None:
        return phenotype
    b = len(phenotype)
    step = 0.05
    probe = np.concatenate([phenotype, phenotype])
    probe[b:, k] = np.where(phenotype[:, k] + step <= 1, phenotype[:, k] + step, phenotype[:, k] - step)
    params = body.default_params(2 * b)
    params.phenotype = torch.as_tensor(probe, dtype=torch.float64)
    with torch.no_grad():
        z = body.pose(params)[..., 2].numpy()
    h = np.ptp(z, axis=1)
    slope = (h[b:] - h[:b]) / (probe[b:, k] - probe[:b, k])  # metres per unit of 'height'
    out = phenotype.copy()
    out[:, k] = np.clip(phenotype[:, k] + (factor - 1.0) * h[:b] / np.maximum(slope, 1e-3), 0.0, 1.0)
    return out


__all__ = [
    "FORWARD",
    "LEFT",
    "UP",
    "PHENOTYPE_AGE_GROUPS",
    "POSE_CATEGORIES",
    "REST_ELBOW_FLEXION_DEG",
    "REST_KNEE_FLEXION_DEG",
    "REST_ARM_ABDUCTION_DEG",
    "JOINT_FRAMES",
    "JOINT_AXES",
    "JOINT_LIMITS_DEG",
    "SELF_INTERSECTION_TOLERANCE",
    "EstimatorErrorConfig",
    "age_value",
    "age_years",
    "anatomical_angles",
    "clip_to_limits",
    "estimator_error",
    "joint_limits",
    "sample_global",
    "sample_phenotype",
    "sample_pose",
    "self_intersection_depth",
    "within_limits",
]
