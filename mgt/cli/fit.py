"""``mgt fit-body``: body parameters from 2D keypoints, for ``mgt reconstruct`` / ``mgt video`` (docs/keypoints.md).

One image:  ``mgt fit-body IMAGE --keypoints K.json [--mask M.png] [--camera CAM.json] [--person-index N]
--out BODY.json``. A video: ``mgt fit-body VIDEO_OR_FRAME --keypoints K.jsonl [--camera CAM.json|CAMS.jsonl]
--out BODIES.jsonl`` (one body per line, in frame order). The image (or video) gives the image size, which the
default camera (``mgt.inference.inputs.read_camera(None, w, h)``), normalised MediaPipe landmarks and the mask check
need.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from mgt.cli.args import iterations_int, person_index_int, phenotype_setting, phenotype_vector
from mgt.fitting.media import VIDEO_SUFFIXES, media_size


def _write_json(path: str, obj: dict) -> Path:
    from mgt.io import atomic_write

    return atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(obj, indent=1) + "\n"))


def _write_jsonl(path: str, rows: list[dict]) -> Path:
    from mgt.io import atomic_write

    text = "".join(json.dumps(r) + "\n" for r in rows)
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def _config(args: argparse.Namespace):
    from mgt.fitting.fit import FitConfig

    cfg = FitConfig()
    if args.no_phenotype:
        cfg.fit_phenotype = False
    if args.iterations is not None:
        if args.iterations < 1:
            raise ValueError(f"--iterations: expected >= 1, got {args.iterations}")
        scale = args.iterations / cfg.pose_iters
        cfg.pose_iters = int(args.iterations)
        cfg.world_pose_iters = max(1, round(cfg.world_pose_iters * scale))
        cfg.shape_iters = max(1, round(cfg.shape_iters * scale))
        cfg.refine_iters = max(1, round(cfg.refine_iters * scale))
        cfg.sequence_iters = max(1, round(cfg.sequence_iters * scale))
    cfg.validate()
    return cfg


def _init_phenotype(init: dict, body, path: str):
    """The phenotype of an ``--init`` body dict (checked), as the base of ``--phenotype``."""
    from mgt.body.base import BodyParams

    try:
        params = BodyParams.from_dict(init)
        body.check_params(params)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
    return params.phenotype[0].detach().double().numpy()


def run_fit_body(args: argparse.Namespace) -> int:
    """The ``fit-body`` handler: returns the exit code (errors are raised as ValueError / FileNotFoundError)."""
    import numpy as np

    from mgt.body import get_body_model
    from mgt.detect.formats import detected_world
    from mgt.fitting.fit import fit_body, fit_sequence, params_to_json
    from mgt.fitting.keypoints import keypoints_in_image, load_keypoint_file, read_keypoints_sequence, read_person
    from mgt.inference.cameras import read_cameras
    from mgt.inference.inputs import read_json, read_mask

    kp_path = Path(args.keypoints)
    video = kp_path.suffix.lower() == ".jsonl"
    out = Path(args.out)
    if video and out.suffix.lower() != ".jsonl":
        raise ValueError(f"--out {out}: a video (--keypoints {kp_path.name}) writes one body per line; use a .jsonl "
                         "output")
    if not video and out.suffix.lower() != ".json":
        raise ValueError(f"--out {out}: expected a .json file (one body)")
    if args.person_index is not None and args.person_index < 0:
        raise ValueError(f"--person-index: expected >= 0, got {args.person_index}")
    width, height, n_frames = media_size(args.image)
    cfg = _config(args)
    body = get_body_model(args.body_model)
    init = read_json(args.init) if args.init else None
    if init is not None and init.get("body_model", body.name) != body.name:
        raise ValueError(f"{args.init}: body_model {init['body_model']!r}, but the fit uses {body.name!r}")
    if init is not None and "phenotype" in init:
        from mgt.schemas import check_phenotype_range

        check_phenotype_range(init["phenotype"], args.init, list(body.phenotype_labels), body.name)
    phenotype = phenotype_vector(args.phenotype, body.phenotype_labels,
                                 base=_init_phenotype(init, body, args.init) if init is not None else None)
    if phenotype is not None:
        cfg.fit_phenotype = False  # what the user knows is kept as given

    if not video:
        doc = load_keypoint_file(kp_path)  # read once: the keypoints and, from `mgt detect`, world landmarks
        index, kp = read_person(doc, fmt=args.format, person_index=args.person_index, image_size=(width, height),
                                name=str(kp_path))
        world = detected_world(doc, index)
        if keypoints_in_image(kp, width, height) < 0.5:
            raise ValueError(f"{kp_path}: most keypoints lie far outside the {width} x {height} image "
                             f"{args.image}; are they for this image?")
        mask = read_mask(args.mask, (height, width)) if args.mask else None
        camera = read_cameras(args.camera, width, height, None)
        params, info = fit_body(kp, camera, body, mask=mask, init=init, cfg=cfg, name=str(kp_path), world=world,
                                phenotype=phenotype)
        path = _write_json(str(out), params_to_json(params, body))
        print(f"fitted {kp_path}: {info['keypoints_used']} keypoints" + (" + world landmarks" if world is not None
              else "") + f", reprojection error {info['reprojection_px']:.1f} px (confidence-weighted mean), depth "
              f"{info['depth_m']:.2f} m, {info['seconds']:.1f} s")
        print(f"wrote {path}")
        return 0

    if args.mask:
        raise ValueError("--mask: masks are supported for one image only (not with a .jsonl video)")
    kps = read_keypoints_sequence(kp_path, fmt=args.format, person_index=args.person_index,
                                  image_size=(width, height), allow_missing=args.allow_missing)
    if n_frames is not None and n_frames != len(kps) and Path(args.image).suffix.lower() in VIDEO_SUFFIXES:
        raise ValueError(f"{kp_path}: {len(kps)} keypoint frames, but the video {args.image} has {n_frames} frames")
    cameras = read_cameras(args.camera, width, height, len(kps))
    bodies, info = fit_sequence(kps, cameras, body, init=init, cfg=cfg, progress=not args.no_progress,
                                name=str(kp_path), phenotype=phenotype)
    rows = [{"frame": t, **params_to_json(p, body)} for t, p in enumerate(bodies)]
    path = _write_jsonl(str(out), rows)
    errs = [f["reprojection_px"] for f in info["per_frame"] if f["reprojection_px"] is not None]
    copied = f"; {len(info['copied'])} frames without enough keypoints copy a neighbour" if info["copied"] else ""
    print(f"fitted {len(bodies)} frames of {kp_path} in {info['seconds']:.1f} s, mean reprojection error "
          f"{float(np.mean(errs)):.1f} px{copied}")
    print(f"wrote {path}")
    return 0


# ``mgt.fitting.keypoints.FORMATS``, spelled here so that building the parser does not import torch
# (tests/test_keypoints.py checks that the two agree)
KEYPOINT_FORMATS = ("openpose", "coco", "mediapipe")


def add_parser(sub) -> argparse.ArgumentParser:
    """Register ``fit-body`` on an argparse sub-parsers object; ``func`` is set to ``run_fit_body``."""
    p = sub.add_parser(
        "fit-body", help="fit the body model to 2D keypoints (OpenPose / COCO / MediaPipe) for reconstruct / video",
        description="Fit the body model (pose, orientation, translation, phenotype) to one person's 2D keypoints and "
        "write the body JSON that `mgt reconstruct --body` reads; with a .jsonl keypoint file (one frame per line), "
        "fit every frame with temporal smoothness and write BODIES.jsonl for `mgt video --bodies`. Formats in "
        "docs/keypoints.md.")
    p.add_argument("image", help="the image (or the video, or one of its frames): gives the image size")
    p.add_argument("--keypoints", required=True, help="keypoint JSON (one image) or JSON Lines (one frame per line)")
    p.add_argument("--out", required=True, help="BODY.json (one image) or BODIES.jsonl (video)")
    p.add_argument("--mask", default=None, help="person mask image (non-zero = person), one image only")
    p.add_argument("--camera", default=None,
                   help="camera JSON (K or fov_deg or focal_px, optional R, t; .jsonl: one per frame); default: a 37 "
                   "degree horizontal field of view with the body in camera coordinates (as mgt reconstruct)")
    p.add_argument("--person-index", type=person_index_int, default=None,
                   help="which person of the keypoint file (default: the largest; in videos, then the best overlap)")
    p.add_argument("--format", default="auto", choices=("auto", *KEYPOINT_FORMATS),
                   help="keypoint format (default: auto)")
    p.add_argument("--init", default=None, help="body JSON to start from (parameters, as written by fit-body)")
    p.add_argument("--body-model", default="anny", help="body model (default: %(default)s)")
    p.add_argument("--iterations", type=iterations_int, default=None,
                   help="L-BFGS iterations of the pose stage (default 100; the other stages scale with it)")
    p.add_argument("--no-phenotype", action="store_true", help="keep the average phenotype (fit the pose only)")
    p.add_argument("--phenotype", nargs="+", type=phenotype_setting, default=None, metavar="NAME=VALUE",
                   help="what you know of the person, kept as given (the rest stays at the average, or --init's): "
                   "Anny's gender (0 male .. 1 female), age (0..1, or years: age=8y), muscle, weight, height, "
                   "proportions; e.g. --phenotype age=8y gender=0. Sets the body's size for a child (docs/detect.md)")
    p.add_argument("--allow-missing", action="store_true",
                   help="video: frames without a person copy a neighbouring frame instead of failing")
    p.add_argument("--no-progress", action="store_true", help="no progress bar for videos")
    p.set_defaults(func=run_fit_body)
    return p


__all__ = ["add_parser", "run_fit_body"]
