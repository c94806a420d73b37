"""Drive a saved avatar with a motion: an animated GLB (and optionally an MP4 preview).

``animate_avatar`` reads an avatar GLB written by ``mgt.avatar.build.save_avatar`` (posed or rest pose: its root
``extras["mgt"]`` holds the body parameters), brings its mesh into Anny's rest pose (inverse skinning with the
file's own weights and bind matrices: ``r = unskin(p, S)`` with ``S_c = inv(IBM_c) inv(rest_c)``; the identity
for a rest-pose file), and writes a new GLB bound at rest (``POSITION`` = the rest mesh, inverse bind matrices
``inv(rest_c)``) with one animation: the joints' world transforms of every frame of the motion
(``mgt.avatar.motion``: a named motion, a BVH file through ``mgt.avatar.bvh``, or bone rotations of your own).
UVs and texture are carried over. The preview renders the skinned mesh (headlight shading, texture colours) from
the front.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def avatar_rest_mesh(glb, body) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rest-pose positions (n, 3), rest bone poses (J, 4, 4) and phenotype (P,) of a parsed avatar GLB."""
    from mgt.avatar.rig import bone_poses, rigid_inverse
    from mgt.avatar.skinning import unskin

    info = glb.extras.get("mgt") if isinstance(glb.extras, dict) else None
    if not isinstance(info, dict) or "phenotype" not in info:
        raise ValueError("avatar: the GLB has no mgt body parameters (extras.mgt); write it with `mgt reconstruct "
                         "--avatar`")
    if info.get("body_model", "anny") != body.name:
        raise ValueError(f"avatar: made with the body model {info.get('body_model')!r}, not {body.name!r}")
    if tuple(glb.names) != tuple(body.bone_labels):
        raise ValueError("avatar: its joints are not the body model's bones")
    phenotype = np.asarray(info["phenotype"], dtype=np.float64)
    rest, _ = bone_poses(body, phenotype, np.zeros((len(body.bone_labels), 3)))
    to_bind = np.linalg.inv(glb.inverse_bind) @ rigid_inverse(rest)
    positions = unskin(glb.positions, glb.joints, glb.weights, to_bind)
    return positions, rest, phenotype


def animate_avatar(avatar: str | os.PathLike, motion, out: str | os.PathLike, fps: float = 30.0, body=None,
                   preview: str | os.PathLike | None = None, seed: int = 0, global_orient=None,
                   translation=None) -> dict:
    """Write ``out`` (.glb): the avatar bound at rest with the motion as its animation.

    Args:
        avatar: an avatar GLB (``save_avatar``, posed or rest pose).
        motion: a motion name (``mgt.avatar.motion.motion_names``), a ``.bvh`` path, or bone rotations
            (T, J, 3) (per frame ``BodyParams.bone_rotations``).
        out: the animated GLB to write; fps: frames per second of a named motion or rotations (a BVH has its own).
        body: the body model (default Anny); preview: optional ``.mp4`` path for a rendered preview.
        seed: the pose sampler's seed for a pose-category motion.
        global_orient / translation: optional (T, 3) or (3,) per frame with rotations of your own.
    Returns:
        {"glb": path, "frames": T, "seconds": duration, "motion": name, "preview": path (if any)}.
    """
    from mgt.avatar.motion import motion_rotations, motion_world
    from mgt.avatar.rig import rigid_inverse
    from mgt.avatar.rigged import Animation, Skin, read_rigged_glb, write_rigged_glb

    if body is None:
        from mgt.body import get_body_model

        body = get_body_model("anny")
    if isinstance(fps, bool) or not (isinstance(fps, (int, float)) and 0 < fps <= 240):
        raise ValueError(f"fps: expected a number in (0, 240], got {fps!r}")
    glb = read_rigged_glb(avatar)
    positions, rest, phenotype = avatar_rest_mesh(glb, body)
    name = "rotations"
    if isinstance(motion, (str, os.PathLike)) and str(motion).lower().endswith(".bvh"):
        from mgt.avatar.bvh import bvh_motion_world

        world, fps = bvh_motion_world(body, phenotype, motion)
        name = Path(motion).stem
    else:
        if isinstance(motion, str):
            name = motion
            rot = motion_rotations(body, motion, fps=fps, seed=seed)
        else:
            rot = np.asarray(motion, dtype=np.float64)
            if rot.ndim == 2:
                rot = rot[None]
            if rot.ndim != 3 or rot.shape[1:] != (len(body.bone_labels), 3) or not np.isfinite(rot).all():
                raise ValueError(f"motion: expected finite bone rotations (T, {len(body.bone_labels)}, 3), got "
                                 f"{rot.shape}")
        _, world = motion_world(body, phenotype, rot, global_orient, translation)
    times = np.arange(len(world)) / float(fps)
    if len(times) < 2:
        times = np.array([0.0])
    skin = Skin(names=glb.names, parents=glb.parents, node_world=rest, inverse_bind=rigid_inverse(rest),
                joints=glb.joints, weights=glb.weights)
    extras = {"mgt": {**glb.extras["mgt"], "bind": "rest", "motion": name, "fps": float(fps)}}
    path = write_rigged_glb(out, positions, glb.faces, skin, uv=glb.uv if glb.image_png else None,
                            texture_png=glb.image_png, animation=Animation(times, world, name=name), extras=extras)
    result = {"glb": path, "frames": int(len(world)), "seconds": float(times[-1]), "motion": name}
    if preview is not None:
        result["preview"] = render_preview(preview, positions, glb, world @ rigid_inverse(rest), fps)
    return result


def render_preview(path, positions, glb, transforms, fps: float, size: int = 384) -> Path:
    """An MP4 of the skinned mesh per frame (transforms (T, J, 4, 4)) seen from the front, texture colours."""
    import cv2

    from mgt.avatar.skinning import skin
    from mgt.io import atomic_write, opencv_path
    from mgt.render.camera import Camera
    from mgt.render.views import headlight_image

    frames = [skin(positions, glb.joints, glb.weights, t) for t in transforms]
    allv = np.concatenate(frames)
    lo, hi = allv.min(0), allv.max(0)
    centre = (lo + hi) / 2
    extent = float(max(hi[2] - lo[2], hi[0] - lo[0], 0.5))
    cam = Camera.look_at(eye=centre + [0.0, -2.6 * extent, 0.15 * extent], target=centre, fov_deg=30, width=size,
                         height=size)
    colors = None
    if glb.uv is not None and glb.image_png is not None:
        from mgt.avatar.texture import sample_texture

        tex = cv2.cvtColor(cv2.imdecode(np.frombuffer(glb.image_png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        colors = sample_texture(tex, glb.uv)

    def write(tmp: str) -> None:
        with opencv_path(tmp) as name:
            writer = cv2.VideoWriter(name, cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (size, size))
            try:
                for v in frames:
                    img = headlight_image(v, glb.faces, cam, vertex_colors=colors)
                    writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            finally:
                writer.release()

    return atomic_write(path, write)


__all__ = ["animate_avatar", "avatar_rest_mesh", "render_preview"]
