"""BVH motion capture files mapped onto the Anny skeleton.

**Reading** (``read_bvh``; the format: a ``HIERARCHY`` of ``ROOT`` / ``JOINT`` blocks with ``OFFSET`` and
``CHANNELS``, ``End Site`` leaves, then ``MOTION`` with ``Frames:``, ``Frame Time:`` and one line of channel values
per frame): each joint's local transform is ``T(offset + position channels) R``, with ``R`` the product of its
rotation channels in the order listed (degrees, ``Zrotation Xrotation Yrotation`` -> ``Rz Rx Ry``); world =
parent world x local. The rest pose is every channel at 0. BVH is Y-up with the character facing +Z; it is turned
into the project's Z-up world facing -Y by ``(x, y, z) -> (x, -z, y)``.

**Retargeting** (``bvh_motion_world``): BVH joints are matched to Anny bones by name (``BONE_MAP``: the common
CMU / Mixamo / Daz names, case-insensitive, any ``prefix:`` dropped). For a matched bone ``c`` with BVH joint
``b``: the rest directions ``d_A`` (Anny, zero pose: from the bone's head to the mean of its children's heads, or
to the next matched bone's head) and ``d_B`` (BVH rest, likewise) give the minimal rotation ``A`` with
``A d_B = d_A``; the bone's world rotation at frame t is ``Q_b(t) A^-1 R0_c`` (``Q_b(t)``: the BVH joint's world
rotation, ``R0_c``: the Anny bone's zero-pose world rotation), so the bone points where the BVH bone points.
Unmatched bones keep their zero-pose rotation relative to their parent. The root moves by the BVH root's
displacement from frame 0, scaled by the ratio of the leg lengths (hip to ankle), and the clip is moved vertically
once so that its first frame's lowest foot joint stands where Anny's does at rest. Twist about a bone's own axis
is carried by ``Q_b(t)`` but the rest twist of the two skeletons is not aligned.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# Anny bone -> BVH joint names (lower case, prefix dropped), first match wins
BONE_MAP: dict[str, tuple[str, ...]] = {
    "root": ("hips", "hip", "pelvis", "root"),
    "spine05": ("spine", "lowerback", "abdomen", "spine0"),
    "spine03": ("spine1", "chest", "spine01"),
    "spine01": ("spine2", "chest2", "upperchest", "spine02"),
    "neck01": ("neck", "neck1"),
    "head": ("head",),
}
for _side, _bvh in (("L", ("left", "l")), ("R", ("right", "r"))):
    _lo, _short = _bvh
    BONE_MAP.update({
        f"clavicle.{_side}": (f"{_lo}shoulder", f"{_lo}collar", f"{_short}collar"),
        f"upperarm01.{_side}": (f"{_lo}arm", f"{_lo}uparm", f"{_lo}upperarm", f"{_short}shldr"),
        f"lowerarm01.{_side}": (f"{_lo}forearm", f"{_lo}lowarm", f"{_lo}lowerarm", f"{_short}forearm"),
        f"wrist.{_side}": (f"{_lo}hand", f"{_short}hand"),
        f"upperleg01.{_side}": (f"{_lo}upleg", f"{_lo}hip", f"{_lo}upperleg", f"{_lo}thigh", f"{_short}thigh"),
        f"lowerleg01.{_side}": (f"{_lo}leg", f"{_lo}knee", f"{_lo}lowerleg", f"{_lo}shin", f"{_short}shin"),
        f"foot.{_side}": (f"{_lo}foot", f"{_lo}ankle", f"{_short}foot"),
    })

_Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # (x, y, z) -> (x, -z, y)
_AXES = {"X": 0, "Y": 1, "Z": 2}


@dataclass
class Bvh:
    """A parsed BVH file (BVH units and axes).

    Attributes:
        names: joint names (End Sites excluded); parents: (J,) int (-1: root); offsets: (J, 3);
        end_sites: (J, 3) mean End Site offset of each joint (NaN where it has none);
        channels: per joint its channel names; motion: (T, C) values; frame_time: seconds per frame.
    """

    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    end_sites: np.ndarray
    channels: list[list[str]]
    motion: np.ndarray
    frame_time: float


def read_bvh(path: str | os.PathLike) -> Bvh:
    """Parse a BVH file (``ValueError`` naming the file and what is wrong)."""
    path = Path(path)
    try:
        return _parse(path.read_text(errors="replace").split())
    except (IndexError, ValueError) as exc:
        raise ValueError(f"{path}: not a readable BVH file ({exc})") from exc


def _parse(tok: list[str]) -> Bvh:
    i = 0

    def take(word: str | None = None) -> str:
        nonlocal i
        if i >= len(tok):
            raise ValueError("unexpected end of file")
        t = tok[i]
        i += 1
        if word is not None and t.upper() != word.upper():
            raise ValueError(f"expected {word!r}, found {t!r}")
        return t

    take("HIERARCHY")
    names, parents, offsets, channels, ends = [], [], [], [], {}
    stack: list[int] = []
    kind = take()
    if kind.upper() != "ROOT":
        raise ValueError(f"expected ROOT, found {kind!r}")
    pending = take()  # the joint's name
    take("{")
    names.append(pending)
    parents.append(-1)
    stack.append(0)
    while stack:
        t = take()
        u = t.upper()
        if u == "OFFSET":
            offsets.append([float(take()) for _ in range(3)])
        elif u == "CHANNELS":
            n = int(take())
            channels.append([take() for _ in range(n)])
        elif u == "JOINT":
            names.append(take())
            parents.append(stack[-1])
            take("{")
            stack.append(len(names) - 1)
        elif u == "END":
            take("Site")
            take("{")
            take("OFFSET")
            ends.setdefault(stack[-1], []).append([float(take()) for _ in range(3)])
            take("}")
        elif t == "}":
            stack.pop()
        else:
            raise ValueError(f"unexpected {t!r} in the hierarchy")
        if len(offsets) < len(names) - 1:
            raise ValueError(f"joint {names[-2]!r} has no OFFSET")
    if len(offsets) != len(names) or len(channels) != len(names):
        raise ValueError("every joint needs an OFFSET and CHANNELS")
    take("MOTION")
    take("Frames:")
    frames = int(take())
    take("Frame")
    take("Time:")
    frame_time = float(take())
    width = sum(len(c) for c in channels)
    values = np.array([float(x) for x in tok[i:i + frames * width]], dtype=np.float64)
    if frames < 1 or values.size != frames * width:
        raise ValueError(f"{frames} frames of {width} channels expected, found {values.size} values")
    if not (np.isfinite(values).all() and np.isfinite(frame_time) and frame_time > 0):
        raise ValueError("motion values or frame time are not finite and positive")
    end = np.full((len(names), 3), np.nan)
    for k, rows in ends.items():
        end[k] = np.mean(rows, axis=0)
    return Bvh(names, np.array(parents, np.int64), np.array(offsets, np.float64), end, channels,
               values.reshape(frames, width), frame_time)


def _axis_rotation(axis: int, deg: np.ndarray) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    m = np.zeros((len(a), 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m[:, axis, axis] = 1.0
    m[:, i, i] = c
    m[:, j, j] = c
    m[:, i, j] = -s
    m[:, j, i] = s
    return m


def bvh_world(bvh: Bvh) -> tuple[np.ndarray, np.ndarray]:
    """World rotations (T, J, 3, 3) and positions (T, J, 3) of every joint and frame, in the Z-up world (BVH units)."""
    T, J = len(bvh.motion), len(bvh.names)
    rot = np.zeros((T, J, 3, 3))
    pos = np.zeros((T, J, 3))
    col = 0
    for k in range(J):
        local_r = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
        local_t = np.broadcast_to(bvh.offsets[k], (T, 3)).copy()
        for ch in bvh.channels[k]:
            v = bvh.motion[:, col]
            col += 1
            kind, axis = ch[1:].lower(), _AXES.get(ch[0].upper())
            if axis is None:
                raise ValueError(f"unknown channel {ch!r}")
            if kind == "rotation":
                local_r = local_r @ _axis_rotation(axis, v)
            elif kind == "position":
                local_t[:, axis] = bvh.offsets[k, axis] + v
            else:
                raise ValueError(f"unknown channel {ch!r}")
        p = bvh.parents[k]
        if p < 0:
            rot[:, k], pos[:, k] = local_r, local_t
        else:
            rot[:, k] = rot[:, p] @ local_r
            pos[:, k] = pos[:, p] + np.einsum("tab,tb->ta", rot[:, p], local_t)
    c = _Y_UP_TO_Z_UP
    return c @ rot @ c.T, pos @ c.T


def _norm_name(name: str) -> str:
    return name.split(":")[-1].replace("_", "").replace(" ", "").lower()


def match_bones(bvh_names, anny_names) -> dict[int, int]:
    """{Anny bone index: BVH joint index} by ``BONE_MAP``."""
    lookup = {_norm_name(n): k for k, n in enumerate(bvh_names)}
    out = {}
    for bone, candidates in BONE_MAP.items():
        if bone in anny_names:
            hit = next((lookup[c] for c in candidates if c in lookup), None)
            if hit is not None:
                out[anny_names.index(bone)] = hit
    return out


def _min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking direction ``a`` to direction ``b``."""
    from scipy.spatial.transform import Rotation

    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return Rotation.from_rotvec(np.pi * perp / np.linalg.norm(perp)).as_matrix()
    return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()


def _direction(children: list[int], heads: np.ndarray, k: int, end: np.ndarray | None = None) -> np.ndarray | None:
    if children:
        return heads[children].mean(axis=0) - heads[k]
    if end is not None and np.isfinite(end).all() and np.linalg.norm(end) > 0:
        return end
    return None


def bvh_motion_world(body, phenotype, path: str | os.PathLike) -> tuple[np.ndarray, float]:
    """Anny joint world transforms (T, J, 4, 4) driven by a BVH file, and its frames per second."""
    from mgt.avatar.rig import bone_poses, rigid_inverse

    bvh = read_bvh(path)
    names = list(body.bone_labels)
    match = match_bones(bvh.names, names)
    if len(match) < 6:
        raise ValueError(f"{path}: only {len(match)} of its joints match Anny bones by name (names like Hips, "
                         "Spine, LeftUpLeg, LeftLeg, LeftArm, LeftForeArm are expected)")
    rot_b, pos_b = bvh_world(bvh)  # (T, Jb, 3, 3), (T, Jb, 3)
    rest_b = bvh_world(Bvh(bvh.names, bvh.parents, bvh.offsets, bvh.end_sites, bvh.channels,
                           np.zeros((1, bvh.motion.shape[1])), bvh.frame_time))[1][0]  # rest joint positions
    rest, zero = bone_poses(body, phenotype, np.zeros((len(names), 3)))
    parents = np.asarray(body._model.bone_parents, dtype=np.int64)
    heads = zero[:, :3, 3]
    inv_map = {b: a for a, b in match.items()}
    align = {}
    for a, b in match.items():
        kids_b = [k for k in range(len(bvh.names)) if bvh.parents[k] == b]
        mapped_b = [k for k in kids_b if k in inv_map]
        if mapped_b:  # aim at the next matched bone in both skeletons
            d_b = rest_b[mapped_b].mean(axis=0) - rest_b[b]
            d_a = heads[[inv_map[k] for k in mapped_b]].mean(axis=0) - heads[a]
        else:
            d_b = _direction(kids_b, rest_b, b, bvh.end_sites[b] @ _Y_UP_TO_Z_UP.T)
            d_a = _direction([k for k in range(len(names)) if parents[k] == a], heads, a)
        align[a] = np.eye(3) if d_a is None or d_b is None else _min_rotation(d_b, d_a)
    T = len(bvh.motion)
    rel = rigid_inverse(np.where((parents >= 0)[:, None, None], zero[np.maximum(parents, 0)], np.eye(4))) @ zero
    world = np.zeros((T, len(names), 4, 4))
    legs = [(match.get(names.index(h)), match.get(names.index(f))) for h, f in
            (("upperleg01.L", "foot.L"), ("upperleg01.R", "foot.R")) if h in names and f in names]
    legs = [(h, f) for h, f in legs if h is not None and f is not None]
    leg_b = np.mean([np.linalg.norm(rest_b[h] - rest_b[f]) for h, f in legs]) if legs else None
    leg_a = np.linalg.norm(heads[names.index("upperleg01.L")] - heads[names.index("foot.L")])
    scale = leg_a / leg_b if leg_b else 1.0
    root_b = match.get(0)
    for k in range(len(names)):
        p = parents[k]
        w = (world[:, p] if p >= 0 else np.broadcast_to(np.eye(4), (T, 4, 4))) @ rel[k]
        if k in match:
            w[:, :3, :3] = rot_b[:, match[k]] @ align[k].T @ zero[k, :3, :3]
        if p < 0 and root_b is not None:
            w[:, :3, 3] = zero[k, :3, 3] + scale * (pos_b[:, root_b] - pos_b[:1, root_b])
        world[:, k] = w
    from mgt.avatar.motion import FOOT_BONES

    feet = [k for k, b in enumerate(names) if b in FOOT_BONES]
    if feet:
        world[:, :, 2, 3] += rest[feet, 2, 3].min() - world[0, feet, 2, 3].min()
    return world, 1.0 / bvh.frame_time


__all__ = ["BONE_MAP", "Bvh", "bvh_motion_world", "bvh_world", "match_bones", "read_bvh"]
