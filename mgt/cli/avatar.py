"""``mgt animate`` and the avatar files of ``mgt reconstruct --avatar`` / ``--rest-pose`` (``mgt.avatar``)."""

from __future__ import annotations

import argparse


def _body_params_json(body) -> dict | None:
    """The parameters object of a ``--body`` file, or None when it gives vertices or a mesh."""
    if body is None or not str(body).lower().endswith(".json"):
        return None
    from mgt.inference.inputs import read_json

    d = read_json(body)
    return d if isinstance(d, dict) and "bone_rotations" in d else None


def check_avatar_args(args: argparse.Namespace, batch: bool) -> None:
    """``ValueError`` before any work when ``--avatar`` / ``--rest-pose`` cannot be honoured."""
    if batch:
        raise ValueError("--avatar / --rest-pose: one image at a time (not with several images, a folder or --ray)")
    if args.body is not None and _body_params_json(args.body) is None:
        raise ValueError("--avatar / --rest-pose: need the body's parameters (a --body JSON with phenotype and "
                         "bone_rotations, or no --body); a body given as vertices or a mesh has no skeleton pose")


def reconstruction_avatar(args: argparse.Namespace, out) -> dict:
    """Rig and texture ``mgt reconstruct``'s result and write the avatar files into ``args.out``.

    The body parameters come from the photo pipeline's body fit or from ``--body`` (a parameters JSON; a body given
    as vertices or a mesh has no skeleton pose: ``ValueError``). Returns {kind: path}.
    """
    import numpy as np

    from mgt.avatar.build import build_avatar, save_avatar
    from mgt.body import BodyParams, get_body_model
    from mgt.io import read_image, read_mask

    if out.photo_inputs is not None:
        params = out.photo_inputs["params"]
        image, mask = out.photo_inputs["image"], out.photo_inputs["mask"]
    else:
        body_json = _body_params_json(args.body)
        if body_json is None:
            raise ValueError("--avatar / --rest-pose: need the body's parameters (a --body JSON with phenotype and "
                             "bone_rotations, or no --body); a body given as vertices or a mesh has no skeleton pose")
        params = BodyParams.from_dict({k: body_json[k] for k in ("phenotype", "bone_rotations", "global_orient",
                                                                 "translation")})
        image = read_image(args.image)
        mask = read_mask(args.mask, image.shape[:2]) if args.mask is not None else None
    body = get_body_model("anny")
    if len(out.vertices) != body.n_vertices:
        raise ValueError("--avatar: the reconstruction is not in the Anny template (rigging needs Anny's skeleton)")
    shift = None
    if out.fit_info is not None and out.fit_info.get("accepted") and out.fit_info.get("translation_m") is not None:
        shift = np.asarray(out.fit_info["translation_m"], dtype=np.float64)
    avatar = build_avatar(body, params, out.vertices, out.faces, extra_translation=shift, camera=out.camera,
                          image=image, mask=mask)

    def write(stage):
        return save_avatar(avatar, stage, rest_pose=args.rest_pose)

    try:
        from mgt.outputs import write_outputs
    except ImportError:  # pragma: no cover - older tree without staged outputs
        return write(args.out)
    return write_outputs(args.out, "avatar", write)


def _cmd_animate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mgt.avatar.animate import animate_avatar

    motion = args.motion
    if motion.lower().endswith(".bvh") and not Path(motion).is_file():
        raise FileNotFoundError(f"--motion: {motion}: no such BVH file")
    if Path(args.out).suffix.lower() != ".glb":
        raise ValueError(f"--out: {args.out}: expected a .glb file")
    if args.preview is not None and Path(args.preview).suffix.lower() != ".mp4":
        raise ValueError(f"--preview: {args.preview}: expected a .mp4 file")
    res = animate_avatar(args.avatar, motion, args.out, fps=args.fps, preview=args.preview, seed=args.seed)
    print(f"animated {args.avatar} with {res['motion']}: {res['frames']} frames, {res['seconds']:.2f} s")
    print(f"wrote glb     {res['glb']}")
    if "preview" in res:
        print(f"wrote preview {res['preview']}")
    return 0


def add_parsers(sub) -> None:
    from mgt.avatar.motion import PROCEDURAL

    an = sub.add_parser("animate", help="drive a rigged avatar GLB with a motion (animated GLB, MP4 preview)",
                        description="Read AVATAR (a GLB written by `mgt reconstruct --avatar`, posed or rest pose), "
                        "bring it into the body model's rest pose and write OUT: the same avatar (texture included) "
                        "bound at rest with the motion as a glTF animation. Motions: the project's own cycles ("
                        + ", ".join(PROCEDURAL) + ") and its pose categories (standing, walking, running, sitting, "
                        "crouching, arms_raised, arms_crossed, kungfu: through two sampled poses and back), or a BVH "
                        "file mapped onto the skeleton by joint names (docs/avatar.md).")
    an.add_argument("avatar", help="avatar GLB (avatar.glb or avatar_rest.glb from `mgt reconstruct --avatar`)")
    an.add_argument("--motion", required=True, help="a motion name (walk, wave, squat, or a pose category) or a .bvh")
    an.add_argument("--out", required=True, help="the animated GLB to write")
    from mgt.cli.args import float_in, seed_int

    an.add_argument("--fps", type=float_in(0.0, 240.0, low_open=True), default=30.0,
                    help="frames per second of a named motion, up to 240 (default 30)")
    an.add_argument("--seed", type=seed_int, default=0, help="seed of the pose sampler for a pose-category motion")
    an.add_argument("--preview", default=None, help="also render an MP4 preview to this path")
    an.set_defaults(func=_cmd_animate)
