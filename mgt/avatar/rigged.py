"""Skinned avatars as glTF 2.0 binaries: skeleton nodes, a skin, the mesh, an optional texture and animation.

Layout written by ``write_rigged_glb`` (J joints, n vertices):

* node 0 ``"avatar"``: the scene root; its rotation (default -90 degrees about X) turns the project's Z-up world
  into glTF's Y-up (the body's front, -Y, becomes glTF's front, +Z), or the given ``root_rotation`` (a camera's
  view); its children are the root joints;
* nodes 1..J: the joints (the body model's bone names), each with its parent's-frame rest transform as
  translation + rotation (unit quaternion, x y z w), so that the node's world transform equals
  ``Skin.node_world`` (in the Z-up world, below node 0);
* node J + 1 ``"mesh"``: a root node with the mesh and skin 0 (no transform, as glTF wants for skinned meshes);
* skin 0: ``joints`` = nodes 1..J, ``skeleton`` = the first root joint, ``inverseBindMatrices`` (J MAT4 float32,
  column-major) = ``Skin.inverse_bind``;
* the primitive: ``POSITION`` float32 (the given vertices, exactly: a viewer shows
  ``sum_k w_k node_world[j_k] inverse_bind[j_k] p``, which is ``p`` when ``inverse_bind = inv(node_world)``),
  ``NORMAL`` (unit, float32), ``JOINTS_0`` (uint8, or uint16 beyond 255 joints), ``WEIGHTS_0`` (float32, rows
  renormalised in float32), optional ``TEXCOORD_0`` (glTF convention: origin top-left) with the PNG embedded
  in the BIN chunk as the material's base colour, or optional ``COLOR_0``; uint32 ``indices``;
* optional animation 0: per joint a LINEAR ``rotation`` channel and, where the local translation differs from
  the node's, a ``translation`` channel, at the given times;
* root ``extras``: whatever the caller passes (``mgt`` stores the body parameters there, ``mgt.avatar.build``).

``read_rigged_glb`` parses such a file back (``RiggedGlb``). Every file goes through ``mgt.io.atomic_write``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mgt.avatar.gltf import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, TRIANGLES, Buffer, glb_bytes, parse_glb, read_accessor
from mgt.avatar.rig import rigid_inverse

Z_UP_TO_Y_UP = (-np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5))  # quaternion (x, y, z, w): -90 degrees about X
_LINEAR, _LINEAR_MIPMAP_LINEAR, _CLAMP = 9729, 9987, 33071


@dataclass(frozen=True)
class Skin:
    """What a skinned file needs beyond the mesh.

    Attributes:
        names: J joint names; parents: (J,) int parent indices (-1: root), parents before children.
        node_world: (J, 4, 4) rigid world transforms of the joint nodes in the file's default pose (Z-up world).
        inverse_bind: (J, 4, 4) the skin's inverse bind matrices (the world -> joint transforms of the pose the
            stored positions are in).
        joints: (n, K) int joint indices per vertex; weights: (n, K) float, rows summing to 1 (K <= 4).
    """

    names: tuple[str, ...]
    parents: np.ndarray
    node_world: np.ndarray
    inverse_bind: np.ndarray
    joints: np.ndarray
    weights: np.ndarray


@dataclass(frozen=True)
class Animation:
    """Joint world transforms over time: ``times`` (T,) seconds, increasing; ``world`` (T, J, 4, 4) rigid."""

    times: np.ndarray
    world: np.ndarray
    name: str = "motion"


@dataclass
class RiggedGlb:
    """A parsed rigged GLB (see ``read_rigged_glb``); arrays float64 unless noted."""

    positions: np.ndarray  # (n, 3) as stored (float32 values)
    faces: np.ndarray  # (m, 3) int64
    joints: np.ndarray  # (n, 4) int64
    weights: np.ndarray  # (n, 4)
    inverse_bind: np.ndarray  # (J, 4, 4)
    names: tuple[str, ...]
    parents: np.ndarray  # (J,) int64
    node_world: np.ndarray  # (J, 4, 4) the joints' default pose, Z-up world (below the root node)
    uv: np.ndarray | None = None  # (n, 2) glTF convention
    image_png: bytes | None = None
    extras: dict = field(default_factory=dict)
    animation: Animation | None = None
    gltf: dict = field(default_factory=dict, repr=False)


def _quat_from_matrix(r: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(r).as_quat()  # (..., 4) x y z w, unit


def _matrix_from_trs(t, q) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    m = np.zeros((*np.shape(t)[:-1], 4, 4))
    m[..., :3, :3] = Rotation.from_quat(np.asarray(q, dtype=np.float64).reshape(-1, 4)).as_matrix().reshape(
        *np.shape(t)[:-1], 3, 3)
    m[..., :3, 3] = t
    m[..., 3, 3] = 1.0
    return m


def local_transforms(world: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """Parent-frame transforms (..., J, 4, 4) of world joint transforms (..., J, 4, 4) (roots: their world)."""
    world = np.asarray(world, dtype=np.float64)
    par = np.asarray(parents, dtype=np.int64)
    pw = np.where((par >= 0)[:, None, None], world[..., np.maximum(par, 0), :, :], np.eye(4))
    return rigid_inverse(pw) @ world


def _check_skin(skin: Skin, n: int) -> tuple[np.ndarray, np.ndarray]:
    J = len(skin.names)
    par = np.asarray(skin.parents, dtype=np.int64)
    if par.shape != (J,) or (par >= np.arange(J)).any() or (par < -1).any():
        raise ValueError(f"skin.parents: expected ({J},) indices with every parent before its child")
    for name, m in (("node_world", skin.node_world), ("inverse_bind", skin.inverse_bind)):
        m = np.asarray(m)
        if m.shape != (J, 4, 4) or not np.isfinite(m).all():
            raise ValueError(f"skin.{name}: expected finite ({J}, 4, 4), got {m.shape}")
    j = np.asarray(skin.joints)
    w = np.asarray(skin.weights, dtype=np.float64)
    if j.ndim != 2 or j.shape != w.shape or len(j) != n or j.shape[1] > 4:
        raise ValueError(f"skin.joints / weights: expected ({n}, K <= 4), got {j.shape} / {w.shape}")
    if j.size and (j.min() < 0 or j.max() >= J):
        raise ValueError(f"skin.joints: indices outside [0, {J})")
    if not np.isfinite(w).all() or (w < 0).any() or np.abs(w.sum(axis=1) - 1.0).max() > 1e-6:
        raise ValueError("skin.weights: expected non-negative rows summing to 1")
    j = np.where(w > 0, j, 0)  # glTF: a joint slot of weight 0 holds joint 0
    if j.shape[1] < 4:  # pad to VEC4
        pad = 4 - j.shape[1]
        j = np.concatenate([j, np.zeros((n, pad), j.dtype)], axis=1)
        w = np.concatenate([w, np.zeros((n, pad))], axis=1)
    return j.astype(np.int64), w


def _float32_weights(w: np.ndarray) -> np.ndarray:
    """Weights as float32 rows whose float32 sum is 1 (the largest weight absorbs the rounding)."""
    w32 = (w / w.sum(axis=1, keepdims=True)).astype(np.float32)
    top = np.argmax(w32, axis=1)
    rows = np.arange(len(w32))
    rest = w32.sum(axis=1, dtype=np.float32) - w32[rows, top]
    w32[rows, top] = np.float32(1.0) - rest
    return w32


def _unit_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    from mesh_ops.normals import vertex_normals

    nrm = np.nan_to_num(vertex_normals(vertices, faces))
    length = np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm = np.where(length > 1e-12, nrm / np.maximum(length, 1e-12), [0.0, 0.0, 1.0])
    nrm = nrm.astype(np.float32)
    return nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def write_rigged_glb(path: str | os.PathLike, vertices, faces, skin: Skin, uv=None, texture_png: bytes | None = None,
                     colors=None, animation: Animation | None = None, extras: dict | None = None,
                     root_rotation=None) -> Path:
    """Write a skinned mesh as a GLB (layout: module docstring), atomically.

    Args:
        path: output ``.glb``.
        vertices: (n, 3) float positions (stored as float32, exactly these values); faces: (m, 3) int.
        skin: the ``Skin`` (joints, weights per vertex; joint transforms).
        uv: optional (n, 2) texture coordinates in glTF's convention (u right, v down from the top-left);
            texture_png: the PNG bytes of the base-colour image (needs ``uv``).
        colors: optional (n, 3) uint8 vertex colours (``COLOR_0``), when there is no texture.
        animation: optional ``Animation`` of the joints.
        extras: optional JSON-ready dict stored as the root ``extras``.
        root_rotation: optional (3, 3) rotation of the root node (world -> glTF axes); default ``Z_UP_TO_Y_UP``.
    Returns:
        The written path.
    """
    from mesh_ops.checks import check_mesh
    from mgt.io import atomic_write

    if Path(path).suffix.lower() != ".glb":
        raise ValueError(f"path {str(path)!r}: expected a .glb file")
    v, f = check_mesh(vertices, faces)
    n = len(v)
    j, w = _check_skin(skin, n)
    J = len(skin.names)
    par = np.asarray(skin.parents, dtype=np.int64)
    if texture_png is not None and uv is None:
        raise ValueError("texture_png: needs uv")
    buf = Buffer()
    indices = buf.add_accessor(f.astype(np.uint32).ravel(), ELEMENT_ARRAY_BUFFER)
    attributes = {"POSITION": buf.add_accessor(v.astype(np.float32), ARRAY_BUFFER, bounds=True),
                  "NORMAL": buf.add_accessor(_unit_normals(v, f), ARRAY_BUFFER)}
    if uv is not None:
        t = np.asarray(uv, dtype=np.float64)
        if t.shape != (n, 2) or not np.isfinite(t).all():
            raise ValueError(f"uv: expected finite ({n}, 2), got {t.shape}")
        attributes["TEXCOORD_0"] = buf.add_accessor(t.astype(np.float32), ARRAY_BUFFER)
    if colors is not None:
        c = np.asarray(colors)
        if c.shape != (n, 3) or c.dtype != np.uint8:
            raise ValueError(f"colors: expected ({n}, 3) uint8, got {c.shape} {c.dtype}")
        rgba = np.concatenate([c, np.full((n, 1), 255, np.uint8)], axis=1)
        attributes["COLOR_0"] = buf.add_accessor(rgba, ARRAY_BUFFER, normalized=True)
    attributes["JOINTS_0"] = buf.add_accessor(j.astype(np.uint8 if J < 256 else np.uint16), ARRAY_BUFFER)
    attributes["WEIGHTS_0"] = buf.add_accessor(_float32_weights(w), ARRAY_BUFFER)
    ibm = np.asarray(skin.inverse_bind, dtype=np.float64).copy()
    ibm[:, 3] = [0.0, 0.0, 0.0, 1.0]
    ibm_acc = buf.add_accessor(np.swapaxes(ibm, 1, 2).reshape(J, 16).astype(np.float32), kind="MAT4")

    local = local_transforms(skin.node_world, par)
    quats = _quat_from_matrix(local[:, :3, :3])
    roots = [int(c) for c in np.flatnonzero(par < 0)]
    root_q = list(Z_UP_TO_Y_UP)
    if root_rotation is not None:
        r = np.asarray(root_rotation, dtype=np.float64)
        if r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise ValueError("root_rotation: expected a (3, 3) rotation matrix")
        root_q = [float(x) for x in _quat_from_matrix(r)]
    nodes: list[dict] = [{"name": "avatar", "rotation": root_q, "children": [1 + c for c in roots]}]
    for c in range(J):
        node = {"name": skin.names[c], "translation": [float(x) for x in local[c, :3, 3]],
                "rotation": [float(x) for x in quats[c]]}
        children = [1 + int(k) for k in np.flatnonzero(par == c)]
        if children:
            node["children"] = children
        nodes.append(node)
    primitive: dict = {"attributes": attributes, "indices": indices, "mode": TRIANGLES, "material": 0}
    material: dict = {"name": "avatar", "pbrMetallicRoughness": {"metallicFactor": 0.0, "roughnessFactor": 1.0}}
    gltf: dict = {
        "asset": {"version": "2.0", "generator": "mgt.avatar"},
        "scene": 0,
        "scenes": [{"name": "avatar", "nodes": [0, J + 1]}],
        "nodes": nodes + [{"name": "mesh", "mesh": 0, "skin": 0}],
        "meshes": [{"name": "avatar", "primitives": [primitive]}],
        "skins": [{"name": "skeleton", "joints": list(range(1, J + 1)), "skeleton": 1 + roots[0],
                   "inverseBindMatrices": ibm_acc}],
        "materials": [material],
    }
    if texture_png is not None:
        image_view = buf.add_view(texture_png)
        gltf["images"] = [{"name": "texture", "bufferView": image_view, "mimeType": "image/png"}]
        gltf["samplers"] = [{"magFilter": _LINEAR, "minFilter": _LINEAR_MIPMAP_LINEAR, "wrapS": _CLAMP,
                             "wrapT": _CLAMP}]
        gltf["textures"] = [{"source": 0, "sampler": 0}]
        material["pbrMetallicRoughness"]["baseColorTexture"] = {"index": 0}
    if animation is not None:
        gltf["animations"] = [_animation_json(buf, animation, par, local[:, :3, 3])]
    if extras:
        gltf["extras"] = extras
    gltf.update(buf.json())
    data = glb_bytes(gltf, buf.bytes())
    return atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))


def _animation_json(buf: Buffer, anim: Animation, parents: np.ndarray, default_t: np.ndarray) -> dict:
    times = np.asarray(anim.times, dtype=np.float64)
    world = np.asarray(anim.world, dtype=np.float64)
    J = len(parents)
    if times.ndim != 1 or len(times) == 0 or (np.diff(times) <= 0).any() or times[0] < 0:
        raise ValueError("animation.times: expected increasing non-negative seconds")
    if world.shape != (len(times), J, 4, 4) or not np.isfinite(world).all():
        raise ValueError(f"animation.world: expected finite ({len(times)}, {J}, 4, 4), got {world.shape}")
    local = local_transforms(world, parents)  # (T, J, 4, 4)
    quats = _quat_from_matrix(local[..., :3, :3].reshape(-1, 3, 3)).reshape(len(times), J, 4)
    for k in range(1, len(times)):  # the shorter way round between keyframes
        flip = (quats[k] * quats[k - 1]).sum(axis=1) < 0
        quats[k, flip] *= -1.0
    t_in = buf.add_accessor(times.astype(np.float32), bounds=True)
    samplers, channels = [], []
    for c in range(J):
        q = quats[:, c].astype(np.float32)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        samplers.append({"input": t_in, "output": buf.add_accessor(q), "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": 1 + c, "path": "rotation"}})
        tr = local[:, c, :3, 3]
        if np.abs(tr - default_t[c]).max() > 1e-7:  # differs from the node's own translation
            samplers.append({"input": t_in, "output": buf.add_accessor(tr.astype(np.float32)),
                             "interpolation": "LINEAR"})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": 1 + c, "path": "translation"}})
    return {"name": anim.name, "samplers": samplers, "channels": channels}


def read_rigged_glb(path: str | os.PathLike) -> RiggedGlb:
    """Parse a GLB written by ``write_rigged_glb`` (``ValueError`` naming the file if it is not one)."""
    path = Path(path)
    data = path.read_bytes()
    try:
        return _parse(data)
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: not a rigged avatar GLB ({type(exc).__name__}: {exc})") from exc


def _parse(data: bytes) -> RiggedGlb:
    from mgt.avatar.gltf import read_view

    gltf, binary = parse_glb(data)
    mesh_node = next(nd for nd in gltf["nodes"] if "skin" in nd and "mesh" in nd)
    skin = gltf["skins"][mesh_node["skin"]]
    prim = gltf["meshes"][mesh_node["mesh"]]["primitives"][0]
    att = prim["attributes"]

    def acc(i):
        return read_accessor(gltf, binary, i)

    positions = acc(att["POSITION"]).astype(np.float64)
    faces = acc(prim["indices"]).astype(np.int64).reshape(-1, 3)
    joint_nodes = list(skin["joints"])
    node_slot = {nd: k for k, nd in enumerate(joint_nodes)}
    parents = np.full(len(joint_nodes), -1, np.int64)
    for k, nd in enumerate(joint_nodes):
        for child in gltf["nodes"][nd].get("children", []):
            if child in node_slot:
                parents[node_slot[child]] = k
    local = np.stack([_node_matrix(gltf["nodes"][nd]) for nd in joint_nodes])
    world = _world(local, parents)
    ibm = np.swapaxes(acc(skin["inverseBindMatrices"]).astype(np.float64).reshape(-1, 4, 4), 1, 2)
    uv = acc(att["TEXCOORD_0"]).astype(np.float64) if "TEXCOORD_0" in att else None
    image = None
    if gltf.get("images"):
        image = read_view(gltf, binary, gltf["images"][0]["bufferView"])
    out = RiggedGlb(positions=positions, faces=faces, joints=acc(att["JOINTS_0"]).astype(np.int64),
                    weights=acc(att["WEIGHTS_0"]).astype(np.float64), inverse_bind=ibm,
                    names=tuple(gltf["nodes"][nd].get("name", str(nd)) for nd in joint_nodes), parents=parents,
                    node_world=world, uv=uv, image_png=image, extras=gltf.get("extras", {}), gltf=gltf)
    if gltf.get("animations"):
        out.animation = _read_animation(gltf, binary, gltf["animations"][0], joint_nodes, local, parents)
    return out


def _node_matrix(node: dict) -> np.ndarray:
    if "matrix" in node:
        return np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T
    return _matrix_from_trs(np.asarray(node.get("translation", [0.0, 0.0, 0.0])),
                            np.asarray(node.get("rotation", [0.0, 0.0, 0.0, 1.0])))


def _world(local: np.ndarray, parents: np.ndarray) -> np.ndarray:
    world = local.copy()
    for c in range(local.shape[-3]):
        if parents[c] >= 0:
            world[..., c, :, :] = world[..., parents[c], :, :] @ local[..., c, :, :]
    return world


def _read_animation(gltf, binary, anim, joint_nodes, local, parents) -> Animation:
    slot = {nd: k for k, nd in enumerate(joint_nodes)}
    times = None
    rot = {}
    trans = {}
    for ch in anim["channels"]:
        s = anim["samplers"][ch["sampler"]]
        t = read_accessor(gltf, binary, s["input"]).astype(np.float64)
        times = t if times is None else times
        k = slot[ch["target"]["node"]]
        out = read_accessor(gltf, binary, s["output"]).astype(np.float64)
        (rot if ch["target"]["path"] == "rotation" else trans)[k] = out
    T = len(times)
    loc = np.repeat(local[None], T, axis=0)
    for k, q in rot.items():
        loc[:, k, :3, :3] = _matrix_from_trs(np.zeros((T, 3)), q)[:, :3, :3]
    for k, t in trans.items():
        loc[:, k, :3, 3] = t
    return Animation(times=times, world=_world(loc, parents), name=anim.get("name", "motion"))


__all__ = ["Animation", "RiggedGlb", "Skin", "Z_UP_TO_Y_UP", "local_transforms", "read_rigged_glb",
           "write_rigged_glb"]
