"""Self-intersection estimate of posed bodies on the Anny skeleton: a cheap proxy of how deep limbs sink into the body.

Owns ``self_intersection_depth`` (``SELF_INTERSECTION_TOLERANCE``) and its probe sets: sparse vertex samples of the
distal limb parts tested against the nearest vertex of the other body parts (cKDTree), plus minimum clearances
between the joint centres of the two arms / legs. ``pose_batch`` and ``posed_intersection_depth`` let a caller that
poses candidates itself (``mgt.data.poses.sample_pose``) reuse the posed arrays.
"""

from __future__ import annotations

import weakref

import numpy as np
import torch
from scipy.spatial import cKDTree

from mesh_ops.normals import vertex_face_incidence, vertex_normals
from mgt.body.base import BodyModel
from mgt.body.skeleton import _check_rotations, _skeleton, bone_stem, check_phenotype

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


def _make_probes(body: BodyModel, labels) -> dict:
    """Probe / obstacle vertex sets, radii, joint-clearance pairs and the vertex-face incidence of a body."""
    w = body.skinning_weights()
    dominant = np.asarray(labels, dtype=object)[w.argmax(axis=1)]
    stems = np.array([bone_stem(b) for b in dominant])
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
    incidence = vertex_face_incidence(body.n_vertices, np.asarray(body.faces))
    return {"checks": checks, "obstacles": obstacles, "radii": np.array(radii), "joints": joints, "thigh": thigh,
            "incidence": incidence}  # fmt: skip


_PROBES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _probes(body: BodyModel) -> dict:
    """The cached ``_make_probes`` of a body model."""
    probes = _PROBES.get(body)
    if probes is None:
        probes = _PROBES[body] = _make_probes(body, _skeleton(body).labels)
    return probes


def pose_batch(body: BodyModel, rot: np.ndarray, phenotype=None) -> tuple[np.ndarray, np.ndarray]:
    """Pose local rotations (B, J, 3) float64 with an identity global transform (phenotype: optional (P,) or (B, P),
    default the average body).

    Returns:
        vertices (B, n, 3) and joints (B, J, 3), float64 numpy.
    """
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
        phenotype = check_phenotype(phenotype, len(body.phenotype_labels), "phenotype")
        if phenotype.ndim == 2 and phenotype.shape[0] not in (1, rot.shape[0]):
            raise ValueError(f"phenotype: batch {phenotype.shape[0]} does not match bone_rotations ({rot.shape[0]})")
    verts, joints = pose_batch(body, rot, phenotype)
    return np.array([posed_intersection_depth(body, v, j) for v, j in zip(verts, joints, strict=False)])


def posed_intersection_depth(body: BodyModel, v: np.ndarray, jnt: np.ndarray) -> float:
    """Self-intersection proxy of one posed body (``self_intersection_depth`` without posing).

    Args:
        body: the body model (Anny skeleton).
        v: (n, 3) posed vertices, jnt: (J, 3) posed joints (``pose_batch``, identity global transform).
    Returns:
        metres (0 where nothing penetrates).
    """
    probes = _probes(body)
    normals = vertex_normals(v, body.faces, probes["incidence"])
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


__all__ = ["SELF_INTERSECTION_TOLERANCE", "pose_batch", "posed_intersection_depth", "self_intersection_depth"]
