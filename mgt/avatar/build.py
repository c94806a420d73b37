"""One reconstruction -> a rigged (and, with the photo, textured) avatar, and its files.

``build_avatar`` takes the reconstructed mesh in the template topology, the body it was reconstructed from (its
parameters: the skeleton and the fitted pose) and optionally the photo, and returns an ``Avatar``:

* ``rig``: Anny's bones at rest and in the fitted pose (``mgt.avatar.rig.body_rig``);
* ``joints`` / ``weights``: at most 4 influences per vertex, the body's weights where skin-tight and diffused where
  the clothing is loose (``mgt.avatar.weights.clothing_weights``), smoothed on the seams where the body's own
  skinning stretches the mesh in stress poses within the joint limits (``seam_vertices``), and cut to 4 by merging
  bones that move alike in those poses (``merge_influences``; ``RIG_CFG``);
* ``rest_vertices``: the avatar unposed into Anny's rest pose by inverse linear blend skinning with exactly these
  weights and the fitted pose (``mgt.avatar.skinning.unskin``), the clothing kept: skinning them again gives the
  reconstructed vertices back (to round-off);
* ``corner_uv`` / ``texture``: Anny's UV layout and, with a photo, the baked texture (``mgt.avatar.texture``).

``save_avatar`` writes ``NAME.glb`` (the posed avatar: positions exactly the reconstructed vertices, the joints
in the fitted pose, bind matrices their inverses; its root node turns the photo's camera view into glTF's, so a
viewer shows the avatar as the photo does), with ``rest_pose`` also ``NAME_rest.glb`` (positions the rest
vertices, joints at rest), and with a texture ``NAME.obj`` / ``.mtl`` / ``.png`` (the rest pose's OBJ as
``NAME_rest.obj`` beside it). Every GLB carries the body parameters in its root ``extras["mgt"]``, which
``mgt.avatar.motion`` reads to drive the avatar.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mgt.avatar.rig import Rig, body_rig, bone_poses, limit_poses, rigid_inverse

RIG_VERSION = 1  # of the extras["mgt"] record
# clothing_weights settings of the avatar (docs/avatar.md, "Measured"): the function's defaults (tau 50, no floor
# but on the seams, RIG_CFG). SMOOTH_WEIGHTS (weight_cfg=SMOOTH_WEIGHTS, session 20): a longer diffusion and a light
# smoothing of the body's own weights everywhere; measured with top_influences (before RIG_CFG's merge): every pair
# of the rig benchmark <= 0.5 % faces stretched over 3x, but the skin-tight vertices' weights move off the body's
# (main bone kept on 94.6 %: tests/test_avatar.py's scene), P2S against the generator's skinned ground truth 0.47 cm
# (0.31 then) and about 0.5 s more: not the default
SMOOTH_WEIGHTS = {"tau": 150.0, "min_mobility": 0.1}
PLAIN_WEIGHTS = {"tau": 50.0, "min_mobility": 0.0}
AVATAR_WEIGHTS: dict = {}
# the influence choice and the seam smoothing (docs/avatar.md, "Rig"): ``stress_poses`` poses drawn within
# the joint limits (``mgt.avatar.rig.limit_poses``, seed ``stress_seed``); ``merge``: at most 4 influences by
# ``merge_influences`` judged in those poses (its ``candidates`` / ``min_weight``: ``merge_candidates`` /
# ``merge_min_weight``; False: ``top_influences``, the largest renormalised); the stress test
# ``seam_vertices`` (the body's weights stretching an edge over ``seam_ratio`` against the input pose, grown by
# ``seam_rings``) floors the mobility there at ``seam_floor`` (0: off), so the body's weights are smoothed on those
# seams only and kept exactly elsewhere
RIG_CFG = {"stress_poses": 8, "stress_seed": 0, "merge": True, "merge_candidates": 8, "merge_min_weight": 0.01,
           "seam_ratio": 2.0, "seam_rings": 1, "seam_floor": 0.1}
OPENCV_TO_GLTF = np.diag([1.0, -1.0, -1.0])  # camera axes (x right, y down, z forward) -> glTF's (y up, z back)


@dataclass
class Avatar:
    """A rigged avatar in the template topology (arrays float64 unless noted; n vertices, m faces, J joints).

    Attributes:
        vertices: (n, 3) the reconstructed (posed) mesh; faces: (m, 3) int64.
        rig: the skeleton (rest and fitted pose); joints: (n, 4) int64; weights: (n, 4) rows summing to 1.
        rest_vertices: (n, 3) the mesh unposed into the rest pose.
        params: the body parameters as JSON-ready lists (``BodyParams.to_dict`` of one body, batch removed).
        corner_uv: (m, 3, 2) UVs (glTF convention) or None; texture: (S, S, 3) uint8 or None.
        view: (3, 3) rotation world -> glTF axes for the posed file's root node: with a camera, the camera's view
            turned to glTF's (x right, y up, the viewer at +z): the avatar stands as in the photo; None: Z-up world.
        report: figures (seconds per step, texture shares, round-trip error).
    """

    vertices: np.ndarray
    faces: np.ndarray
    rig: Rig
    joints: np.ndarray
    weights: np.ndarray
    rest_vertices: np.ndarray
    params: dict
    body_model: str = "anny"
    corner_uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    view: np.ndarray | None = None
    report: dict = field(default_factory=dict)


def build_avatar(body, params, vertices, faces=None, body_vertices=None, extra_translation=None, camera=None,
                 image=None, mask=None, texture_size: int = 1024, weight_cfg: dict | None = None,
                 rig_cfg: dict | None = None) -> Avatar:
    """Rig (and texture) one reconstructed mesh.

    Args:
        body: the ``AnnyBody``; params: its ``BodyParams`` (batch 1) the mesh was reconstructed from.
        vertices: (n, 3) the reconstructed mesh (template topology, world); faces: (m, 3) (default: the body's).
        body_vertices: (n, 3) the posed body under the clothing (default: ``body.pose(params)`` moved by
            ``extra_translation``).
        extra_translation: optional (3,) metres the mesh was moved by after the body (the fit to the image's
            ``translation_m``): added to the skeleton's translation.
        camera / image / mask: the photo (``Camera``, (H, W, 3) uint8, optional (H, W) bool) to bake the
            texture from; without an image there is no texture (the UVs are still set).
        texture_size: atlas side in texels; weight_cfg: keyword arguments of ``clothing_weights`` (over
            ``AVATAR_WEIGHTS``; a ``min_mobility`` there is a floor everywhere, the seams' floor on top);
            rig_cfg: the influence choice and the seam smoothing (over ``RIG_CFG``).
    """
    import torch

    from mgt.avatar.skinning import skin, unskin, unskin_dense
    from mgt.avatar.uv import template_corner_uvs
    from mgt.avatar.weights import (
        MAX_INFLUENCES,
        clothing_weights,
        merge_influences,
        seam_vertices,
        top_influences,
    )

    t0 = time.perf_counter()
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(body.faces if faces is None else faces, dtype=np.int64)
    if v.shape != (body.n_vertices, 3) or not np.isfinite(v).all():
        raise ValueError(f"vertices: expected finite ({body.n_vertices}, 3) (the template topology), got {v.shape}")
    if f.shape != body.faces.shape or not np.array_equal(f, body.faces):
        raise ValueError("faces: the avatar needs the body model's template faces")
    rig = body_rig(body, params, extra_translation)
    if body_vertices is None:
        with torch.no_grad():
            b = body.pose(params)[0].numpy()
        if extra_translation is not None:
            b = b + np.asarray(extra_translation, dtype=np.float64).reshape(3)
    else:
        b = np.asarray(body_vertices, dtype=np.float64)
        if b.shape != v.shape:
            raise ValueError(f"body_vertices: expected {v.shape}, got {b.shape}")
    cfg = {**RIG_CFG, **(rig_cfg or {})}
    unknown = sorted(set(cfg) - set(RIG_CFG))
    if unknown:
        raise ValueError(f"rig_cfg: unknown keys {unknown}; expected some of {sorted(RIG_CFG)}")
    transforms = rig.skinning_transforms()
    body_w = body.skinning_weights()
    body_top = getattr(body, "_mgt_top_influences", None)
    if body_top is None:
        body_top = body._mgt_top_influences = top_influences(body_w)
    body_joints, body_weights = body_top
    # where clothing links across limbs: in the mesh unposed with the body's weights (limbs touching only in
    # this pose stay apart); vertices whose blend cannot be inverted stay where they are
    try:
        unposed = unskin(v, body_joints, body_weights, transforms)
        invertible = True
    except ValueError:
        unposed, invertible = v, False
    wcfg = {**AVATAR_WEIGHTS, **(weight_cfg or {})}
    stress = None
    if int(cfg["stress_poses"]) > 0 and (cfg["merge"] or cfg["seam_floor"] > 0):
        _, stress_posed = bone_poses(body, params.phenotype[0].detach().numpy(),
                                     limit_poses(body, int(cfg["stress_poses"]), int(cfg["stress_seed"])))
        stress = stress_posed @ rigid_inverse(rig.rest)  # (P, J, 4, 4) rest -> each stress pose (model space)
    n_seam = n_merged = 0
    if stress is not None and cfg["seam_floor"] > 0 and invertible:
        seams = seam_vertices(v, f, unposed, body_joints, body_weights, stress, float(cfg["seam_ratio"]),
                              int(cfg["seam_rings"]))
        n_seam = int(seams.sum())
        wcfg["min_mobility"] = np.maximum(wcfg.get("min_mobility", 0.0), float(cfg["seam_floor"]) * seams)
    regions = body.regions()
    lower = regions["pelvis"] | regions["upper_leg"] | regions["lower_leg"]  # where garments span two limbs
    dense = clothing_weights(body_w, v, b, f, link_vertices=unposed, link_mask=lower, **wcfg)
    if stress is not None and cfg["merge"]:
        # the rest positions the merge is judged at: unposed with these weights where a merge is needed
        dense_rest = unposed.copy()
        min_weight = float(cfg["merge_min_weight"])
        many = np.flatnonzero((dense >= min_weight).sum(1) > MAX_INFLUENCES)
        try:
            dense_rest[many] = unskin_dense(v[many], dense[many], transforms)
        except ValueError:
            pass  # a blend that cannot be inverted: judged at the body's unposing
        joints, weights = merge_influences(dense, dense_rest, stress, candidates=int(cfg["merge_candidates"]),
                                           min_weight=min_weight)
        n_merged = len(many)
    else:
        joints, weights = top_influences(dense)
    rest = unskin(v, joints, weights, transforms)
    roundtrip = float(np.abs(skin(rest, joints, weights, transforms) - v).max())
    t_rig = time.perf_counter() - t0
    offsets = np.linalg.norm(v - b, axis=1)
    report = {"rig_s": t_rig, "roundtrip_max_m": roundtrip, "influences_max": int((weights > 0).sum(1).max()),
              "clothing_vertices": int((offsets > 0.03).sum()), "seam_vertices": n_seam,
              "merged_vertices": n_merged}
    one = {k: np.asarray(val)[0].tolist() for k, val in params.to_dict().items()}
    corner_uv = template_corner_uvs(body)
    texture = None
    if image is not None:
        from mgt.avatar.texture import bake_texture, mirror_map

        if camera is None:
            raise ValueError("image: baking the texture needs the camera")
        t1 = time.perf_counter()
        mirror = getattr(body, "_mgt_mirror_map", None)
        if mirror is None:
            mirror = body._mgt_mirror_map = mirror_map(body.template_vertices)
        texture, tex_report = bake_texture(v, f, corner_uv, camera, image, mask, size=texture_size, mirror=mirror)
        report["texture"] = {**tex_report, "seconds": time.perf_counter() - t1}
    view = None if camera is None else OPENCV_TO_GLTF @ np.asarray(camera.R, dtype=np.float64)
    return Avatar(vertices=v, faces=f, rig=rig, joints=joints, weights=weights, rest_vertices=rest, params=one,
                  body_model=body.name, corner_uv=corner_uv, texture=texture, view=view, report=report)


def avatar_extras(avatar: Avatar, bind: str) -> dict:
    """The root ``extras`` of an avatar GLB: {"mgt": body model, parameters, which pose the positions are in}."""
    return {"mgt": {"rig_version": RIG_VERSION, "body_model": avatar.body_model, "bind": bind,
                    "template_vertices": int(len(avatar.vertices)), **avatar.params}}


def png_bytes(texture: np.ndarray) -> bytes:
    """PNG encoding of an (H, W, 3) uint8 RGB image."""
    import cv2

    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.asarray(texture), cv2.COLOR_RGB2BGR))
    if not ok:  # pragma: no cover - OpenCV always encodes uint8 RGB
        raise ValueError("texture: OpenCV could not encode it as PNG")
    return buf.tobytes()


def avatar_skin(avatar: Avatar, rest_pose: bool = False, source: np.ndarray | None = None):
    """The ``mgt.avatar.rigged.Skin`` of the posed (default) or rest-pose avatar, for output vertices ``source``
    (template index of each, default all in order)."""
    from mgt.avatar.rigged import Skin

    world = avatar.rig.rest if rest_pose else avatar.rig.posed
    src = np.arange(len(avatar.vertices)) if source is None else source
    return Skin(names=avatar.rig.names, parents=avatar.rig.parents, node_world=world,
                inverse_bind=rigid_inverse(world), joints=avatar.joints[src], weights=avatar.weights[src])


def save_avatar(avatar: Avatar, out_dir: str | os.PathLike, stem: str = "avatar", rest_pose: bool = False,
                obj: bool = True) -> dict[str, Path]:
    """Write the avatar's files (module docstring) into ``out_dir``; returns {kind: path}."""
    from mgt.avatar.obj import write_textured_obj
    from mgt.avatar.rigged import write_rigged_glb
    from mgt.avatar.uv import split_seams

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    if avatar.corner_uv is not None:
        source, uv, faces = split_seams(avatar.faces, avatar.corner_uv, len(avatar.vertices))
    else:
        source, uv, faces = np.arange(len(avatar.vertices)), None, avatar.faces
    png = png_bytes(avatar.texture) if avatar.texture is not None else None
    poses = [("", False)] + ([("_rest", True)] if rest_pose else [])
    for suffix, rest in poses:
        verts = avatar.rest_vertices if rest else avatar.vertices
        files[f"avatar{suffix} glb"] = write_rigged_glb(
            out_dir / f"{stem}{suffix}.glb", verts[source], faces, avatar_skin(avatar, rest, source),
            uv=uv if png is not None else None, texture_png=png, extras=avatar_extras(avatar, "rest" if rest else
                                                                                     "posed"),
            root_rotation=None if rest else avatar.view)
        if obj and avatar.texture is not None:
            written = write_textured_obj(out_dir / f"{stem}{suffix}.obj", verts, avatar.faces, avatar.corner_uv,
                                         avatar.texture)
            files[f"avatar{suffix} obj"] = written["obj"]
            files.setdefault("avatar texture", written["texture"])
    return files


__all__ = ["AVATAR_WEIGHTS", "PLAIN_WEIGHTS", "RIG_CFG", "SMOOTH_WEIGHTS", "Avatar", "avatar_extras", "avatar_skin",
           "build_avatar", "png_bytes", "save_avatar"]
