"""``mgt reconstruct`` and ``mgt video``: reconstruction for users."""

from __future__ import annotations

import argparse
import sys

from mgt.cli.args import (
    batch_int,
    float_in,
    output_folder,
    person_index_int,
    phenotype_setting,
    size_px,
)


def _cmd_reconstruct(args: argparse.Namespace) -> int:
    from mgt.inference.batch import is_batch  # torch-free

    if args.avatar or args.rest_pose:  # before any work: the avatar needs one image and the body's parameters
        from mgt.cli.avatar import check_avatar_args

        check_avatar_args(args, is_batch(args.image) or args.ray is not None)
    if is_batch(args.image) or args.ray is not None:
        return _cmd_reconstruct_batch(args)
    args.image = args.image[0]
    if args.body is None:
        return _cmd_reconstruct_photo(args)
    from mgt.inference.api import Reconstructor

    if args.person_index is not None:
        raise ValueError("--person-index: picks a detected person; it needs no --body (photo-only reconstruction)")
    if args.phenotype:
        raise ValueError("--phenotype: sets the body fitted from the photo; with --body the body is given")
    if args.keypoints is not None and (args.mask is None or args.no_fit):
        raise ValueError("--keypoints: used by the fit to the mask; give --mask (and not --no-fit)")
    from mgt.inference.pipeline import photo_output_paths
    from mgt.outputs import check_output_paths, write_outputs

    check_output_paths(args.out, photo_output_paths(not args.no_overlay, photo=False))  # before any work
    recon = Reconstructor.from_pretrained(args.weights, normal_weights=args.normal_weights)
    out = recon.reconstruct(args.image, args.body, camera=args.camera, mask=args.mask, refine=args.refine,
                            normals=args.normals, fit=args.mask is not None and not args.no_fit,
                            keypoints=args.keypoints, fit_cfg=_fit_config(args, None))
    files = write_outputs(args.out, "reconstruct", lambda stage: out.save(
        stage, image=args.image, mask=args.mask, overlay=not args.no_overlay), reports=("reconstruction.json",))
    if args.avatar or args.rest_pose:  # rigged, textured avatar files (mgt.avatar)
        from mgt.cli.avatar import reconstruction_avatar

        files.update(reconstruction_avatar(args, out))
    _print_result(args, out, files)
    return _exit_code(args, out)


def _fit_config(args: argparse.Namespace, base):
    """The fit's ``ImageFitConfig``: ``base`` (None: the defaults) with ``--depth-uncertainty``."""
    if args.depth_uncertainty is None:
        return base
    from dataclasses import replace

    from mgt.fitting.image_fit import ImageFitConfig

    return replace(base if base is not None else ImageFitConfig(), depth_sigma_rel=args.depth_uncertainty)


def _cmd_reconstruct_photo(args: argparse.Namespace) -> int:
    from mgt.inference.pipeline import PhotoPipeline, photo_output_paths
    from mgt.outputs import check_output_paths

    check_output_paths(args.out, photo_output_paths(not args.no_overlay))  # before any work (again before writing)

    fit_cfg = None
    if args.depth_uncertainty is not None:  # (mgt.inference.photo loads torch: only then, before the fork)
        from mgt.inference.photo import photo_fit_config

        fit_cfg = _fit_config(args, photo_fit_config())
    pipe = PhotoPipeline(args.weights, normal_weights=args.normal_weights, fit=not args.no_fit,
                         refine=args.refine, fit_cfg=fit_cfg)
    try:
        out = pipe.run(args.image, camera=args.camera, mask=args.mask, keypoints=args.keypoints,
                       person_index=args.person_index, phenotype=args.phenotype, normals=args.normals)
    except ValueError as exc:  # the library names its argument; the CLI its flag
        text = str(exc)
        raise ValueError("--" + text if text.startswith("phenotype ") else
                         text) from None
    files = pipe.save(out, args.out, overlay=not args.no_overlay)
    if args.avatar or args.rest_pose:  # rigged, textured avatar files (mgt.avatar)
        from mgt.cli.avatar import reconstruction_avatar

        files.update(reconstruction_avatar(args, out))
    rep = out.photo
    cut = f"; cut off or not visible: {', '.join(rep['cut_off'])}" if rep["cut_off"] else ""
    print(f"{args.image}: {rep['people_found']} {'person' if rep['people_found'] == 1 else 'people'} found, "
          f"reconstructing person {rep['person_index']} (detection {out.timings['detect']:.2f} s, body fit "
          f"{out.timings['fit_body']:.2f} s, reprojection {rep['body_fit']['reprojection_px']:.1f} px{cut})")
    _print_result(args, out, files)
    return _exit_code(args, out)


def _cmd_reconstruct_batch(args: argparse.Namespace) -> int:
    """Several images, a folder or a glob: ``mgt.inference.batch.run_batch`` (one folder per input, summary files)."""
    from mgt.inference.batch import BatchOptions, run_batch

    for flag in ("body", "mask", "keypoints", "normals"):
        if getattr(args, flag) is not None:
            raise ValueError(f"--{flag}: belongs to one image; a batch (several images, a folder, a glob or --ray) "
                             "is photo-only and takes no per-image files")
    options = BatchOptions(weights=args.weights, normal_weights=args.normal_weights, fit=not args.no_fit,
                           refine=args.refine, depth_uncertainty=args.depth_uncertainty, camera=args.camera,
                           person_index=args.person_index, phenotype=args.phenotype, overlay=not args.no_overlay)
    rep = run_batch(args.image, args.out, options, progress=not args.no_progress, ray=args.ray)
    c = rep.counts
    n = len(rep.rows)
    print(f"{n} images: {c['done']} reconstructed, {c['skipped']} finished earlier (skipped), {c['failed']} failed "
          f"in {rep.seconds:.1f} s ({60 * c['done'] / max(rep.seconds, 1e-9):.1f} images/min; front end: "
          f"{rep.front_end})")
    for row in rep.rows:
        if row["status"] == "failed":
            said = row["error"] if row["input"] in row["error"] else f"{row['input']}: {row['error']}"
            print(f"error: {said}", file=sys.stderr)
        elif row["verdict"] not in (None, "ok"):
            print(f"warning: {row['input']}: the result is {row['verdict'].upper()}: " + "; ".join(row["warnings"]),
                  file=sys.stderr)
    print(f"wrote summary {rep.summary_csv}\nwrote summary {rep.summary_json}")
    if c["failed"]:
        return 2
    if args.strict and any(r["verdict"] == "failed" for r in rep.rows):
        print("--strict: a verdict is FAILED (see the warnings above and the summary); exit code 3", file=sys.stderr)
        return 3
    return 0


def _print_result(args: argparse.Namespace, out, files: dict) -> None:
    t = out.timings
    extra = f", refinement {t['refine']:.2f} s" if "refine" in t else ""
    if out.fit_info is not None:
        f = out.fit_info
        ious = (f"IoU {f['iou_before']:.3f} -> {f['iou_after']:.3f}" if f.get("iou_before") is not None
                else "no IoU")
        extra += (f", fit to the mask {t['fit']:.2f} s ({ious}"
                  + ("" if f["accepted"] else f"; not applied: {f['reason']}") + ")")
    print(f"reconstructed {args.image}: {len(out.vertices)} vertices / {len(out.faces)} faces (template topology) "
          f"in {t['total']:.2f} s (network + rebuild {t['network']:.2f} s{extra})")
    for kind, path in files.items():
        print(f"wrote {kind:8s} {path}")
    v = out.verdict
    if v is not None and v["verdict"] != "ok":
        unseen = v["figures"].get("unseen")
        print(f"warning: the result is {v['verdict'].upper()}: " + "; ".join(v["reasons"])
              + (f" (not seen in the image: {', '.join(unseen)})" if unseen else ""), file=sys.stderr)


def _exit_code(args: argparse.Namespace, out) -> int:
    """0, or 3 with ``--strict`` when the verdict is "failed" (the files are written either way)."""
    if getattr(args, "strict", False) and out.verdict is not None and out.verdict["verdict"] == "failed":
        print("--strict: the verdict is FAILED (see the warning above and the report); exit code 3", file=sys.stderr)
        return 3
    return 0


VIDEO_SMOOTH_FRAMES = 2.0  # `mgt video`'s zero-phase smoothing (frames): on 4 validation clips the acceleration
# error 75.9 -> 3.6 mm/f^2 (sigma 1: 8.9, 1.5: 4.9, 3: 2.7 with the IoU falling), docs/experiments.md 2026-12-24


def _cmd_video(args: argparse.Namespace) -> int:
    from mgt.inference.batch import is_batch  # torch-free

    smooth = {"min_cutoff": args.min_cutoff, "beta": args.beta} if args.smooth else \
        {"method": "gaussian", "sigma": args.smooth_frames} if args.smooth_frames else None  # --smooth: One-Euro
    if is_batch(args.video):
        return _video_batch(args, smooth)
    args.video = args.video[0]
    _one_video(args, smooth)
    return 0


def _one_video(args: argparse.Namespace, smooth, recon=None) -> dict:
    """One video into ``args.out`` (the single-video command; in a batch, each video): the output paths checked
    before any work, then ``_video`` under the output folder's lock. Returns ``run_video``'s report."""
    from mgt.inference.video import output_paths
    from mgt.outputs import OutputLock, check_output_paths

    photo_only = args.bodies is None
    check_output_paths(args.out, output_paths(args.ply) + (["detect/masks/", "detect/bodies.jsonl"] if photo_only
                                                          else []))  # before any work
    with OutputLock(args.out, "video"):  # one run at a time; a killed run's leftovers go (OUT/detect/ too)
        return _video(args, smooth, recon)


def _video_batch(args: argparse.Namespace, smooth) -> int:
    """Several videos, a folder or a glob: ``mgt.inference.batch.video_batch`` (``OUT/<name>/`` per video, each
    what one ``mgt video VIDEO --out OUT/<name>`` writes, and the summary files); one network for all of them."""
    from pathlib import Path

    from mgt.inference.batch import options_fingerprint, video_batch

    for flag in ("bodies", "masks"):
        if getattr(args, flag) is not None:
            raise ValueError(f"--{flag}: belongs to one video; a batch (several videos, a folder or a glob) is "
                             "photo-only and takes no per-video files")
    if args.camera is not None and Path(args.camera).suffix.lower() == ".jsonl":
        raise ValueError(f"--camera {args.camera}: a .jsonl file holds the cameras of one video's frames; a batch "
                         "takes one camera JSON for every video (or none)")
    fp = options_fingerprint({"weights": args.weights, "camera": args.camera, "person_index": args.person_index or 0,
                              "ply": args.ply, "smooth": smooth, "one_size": not args.free_size,
                              "overlay": not args.no_overlay,
                              "overlay_size": args.overlay_size, "fit": not args.no_fit,
                              **({"texture": True} if args.texture else {})}, ("weights", "camera"))
    loaded = []  # the Reconstructor, loaded for the first video to do and kept for the others

    def run_one(video: str, folder: Path) -> dict:
        if not loaded:
            from mgt.inference.api import Reconstructor

            loaded.append(Reconstructor.from_pretrained(args.weights))
        one = argparse.Namespace(**{**vars(args), "video": video, "out": str(folder)})
        return _one_video(one, smooth, loaded[0])

    rep = video_batch(args.video, args.out, fp, run_one, progress=not args.no_progress)
    c = rep.counts
    print(f"{len(rep.rows)} videos: {c['done']} reconstructed, {c['skipped']} finished earlier (skipped), "
          f"{c['failed']} failed in {rep.seconds:.1f} s")
    for row in rep.rows:
        if row["status"] == "failed":
            said = row["error"] if row["input"] in row["error"] else f"{row['input']}: {row['error']}"
            print(f"error: {said}", file=sys.stderr)
    print(f"wrote summary {rep.summary_csv}\nwrote summary {rep.summary_json}")
    return 2 if c["failed"] else 0


def _video(args: argparse.Namespace, smooth, recon=None) -> dict:
    """``mgt video`` under the output folder's lock, with ``recon`` (None: ``--weights`` loaded here). Returns
    ``run_video``'s report."""
    from mgt.inference.api import Reconstructor
    from mgt.inference.video import run_video

    if recon is None:
        recon = Reconstructor.from_pretrained(args.weights)
    bodies, masks = args.bodies, args.masks
    if bodies is None:
        from mgt.inference.photo import video_bodies

        if args.masks is not None:
            raise ValueError("--masks: without --bodies the masks come from the detector; give both or neither")
        front = video_bodies(recon.body_model, args.video, args.out, camera=args.camera,
                             person_index=args.person_index or 0, progress=not args.no_progress)
        bodies, masks = front["bodies"], front["mask_files"]
        print(f"{front['frames']} frames: person tracked"
              + (f", missing in {len(front['missing'])}" if front["missing"] else "")
              + (" (detections and bodies reused from an earlier run)" if front["reused"] else
                 f"; detection {front['detect_s']:.1f} s, body fit {front['fit_body_s']:.1f} s"))
    elif args.person_index is not None:
        raise ValueError("--person-index: picks a detected person; it needs no --bodies")
    rep = run_video(recon, args.video, bodies, args.out, camera=args.camera, batch=args.batch, ply=args.ply,
                    smooth=smooth, overlay=not args.no_overlay, overlay_size=args.overlay_size,
                    progress=not args.no_progress, restart=args.restart,
                    masks=None if args.no_fit else masks, one_size=not args.free_size, texture=args.texture)
    print(f"{rep['frames']} frames ({rep['resumed_from']} from an earlier run), "
          f"{rep['frames_per_s']:.2f} frames/s; outputs written in {rep['write_seconds']:.1f} s")
    for kind, path in rep["files"].items():
        print(f"wrote {kind:4s} {path}")
    _warn_frames(rep.get("fit") or {})
    return rep


def _warn_frames(fit: dict) -> None:
    """A warning naming the video's doubtful and failed frames (their verdicts are in report.json)."""
    from mgt.inference.video import flagged_frames_text

    text = flagged_frames_text(fit)
    if text:
        print(f"warning: {text}", file=sys.stderr)


def add_parsers(sub) -> None:
    rc = sub.add_parser("reconstruct", help="reconstruct a clothed mesh from one image (and a body estimate, if any)",
                        description="Reconstruct IMAGE. With --body (body parameters JSON or a mesh in template "
                        "topology; formats in docs/formats.md) the network starts from it; without, the photo "
                        "alone is used: the built-in detector finds the person (keypoints and mask, `mgt detect`), "
                        "the body model is fitted to them (`mgt fit-body`) and the result is fitted to the mask. "
                        "Writes OBJ, PLY and GLB with vertex colours sampled from the image where visible, an "
                        "overlay PNG and a JSON report (every stage and its time); photo-only runs add body.json "
                        "and detect/ (keypoints, masks, overlay).")
    rc.add_argument("image", nargs="+",
                    help="input image (PNG/JPEG/...); several images, a folder or a glob pattern (quoted) make a "
                    "batch: OUT/<name>/ per image, OUT/summary.csv and summary.json; finished images are skipped on "
                    "a rerun")
    rc.add_argument("--body", default=None,
                    help="body JSON (parameters or vertices) or mesh file; default: detect and fit it from the photo")
    rc.add_argument("--person-index", type=person_index_int, default=None,
                    help="without --body: which detected person (surest first, as `mgt detect` lists them; default 0)")
    rc.add_argument("--camera", default=None,
                    help="camera JSON (K or fov_deg, optional R, t); default: a 37 degree horizontal field of view "
                    "with the body in camera coordinates")
    rc.add_argument("--mask", default=None,
                    help="person mask image (non-zero = person): the result is fitted to it (see --no-fit) and colours "
                    "are sampled inside it; weights trained with model.mask_input also read it (without --mask they "
                    "use the detected person under the body)")
    rc.add_argument("--no-fit", action="store_true",
                    help="keep the network's output as it is (no silhouette / keypoint fit to the mask)")
    rc.add_argument("--keypoints", default=None,
                    help="2D keypoints of the person (OpenPose / COCO / MediaPipe JSON) for the fit to the mask "
                    "(without --body: instead of the detected ones)")
    rc.add_argument("--phenotype", nargs="+", type=phenotype_setting, default=None, metavar="NAME=VALUE",
                    help="without --body: what you know of the person, kept as given by the body fit (the rest at "
                    "the average): Anny's gender (0 male .. 1 female), age (0..1, or years: age=8y), muscle, weight, "
                    "height, proportions; e.g. --phenotype age=8y for a child (the photo alone cannot tell a "
                    "child's size, docs/detect.md)")
    rc.add_argument("--out", type=output_folder, required=True, help="output folder")
    rc.add_argument("--weights", default=None, help="weights or checkpoint (default: the shipped weights)")
    rc.add_argument("--no-overlay", action="store_true", help="skip the overlay PNG")
    rc.add_argument("--refine", action="store_true",
                    help="add detail with the normal-map stage (L-BFGS; the shipped normal estimator unless "
                    "--normals is given)")
    rc.add_argument("--normals", default=None,
                    help="your own camera-space normal map for --refine, same size as IMAGE, RGB = (n + 1) / 2 * 255 "
                    "(OpenCV axes: x right, y down, z forward; black = unknown); implies --refine. Your map is "
                    "trusted more than the shipped estimator's: weaker smoothness and position priors "
                    "(RefineConfig.for_given_map)")
    rc.add_argument("--normal-weights", default=None, help="normal-estimator weights (default: the shipped ones)")
    rc.add_argument("--depth-uncertainty", type=float_in(0.0, 1.0, low_open=True), default=None, metavar="REL",
                    help="how far off the body's distance from the camera may be, relative (default 0.03: a good "
                    "estimator's). The fit to the mask never takes depth from how much garment the outline covers: "
                    "only the keypoints and the person's height in the image move it, within this prior; raise it "
                    "(e.g. 0.1) for an estimate whose size in the image is visibly off")
    rc.add_argument("--strict", action="store_true",
                    help="exit with code 3 when the result's verdict is 'failed' (the report's \"verdict\": each "
                    "stage's figures and the reasons; doubtful and failed results are always printed as warnings)")
    rc.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                    help="batch: spread the images over a Ray cluster (chunks of images as tasks); no ADDRESS: a "
                    "local cluster; needs the extra: pip install 'mgt[ray]' (docs/cluster.md)")
    rc.add_argument("--no-progress", action="store_true", help="batch: no progress bar")
    rc.add_argument("--avatar", action="store_true",
                    help="also write the rigged avatar: avatar.glb (the body model's skeleton and skin, the mesh as "
                    "reconstructed, texture baked from the photo) and avatar.obj / .mtl / .png (docs/avatar.md)")
    rc.add_argument("--rest-pose", action="store_true",
                    help="also write the avatar unposed into the body model's rest pose, clothing kept "
                    "(avatar_rest.glb, avatar_rest.obj; implies --avatar)")
    rc.set_defaults(func=_cmd_reconstruct)

    vd = sub.add_parser("video", help="reconstruct every frame of a video (one topology, resumable)",
                        description="Reconstruct each frame of VIDEO with the body of the same line of BODIES "
                        "(JSON Lines); without --bodies, the built-in detector tracks the person and the body is "
                        "fitted to every frame first (OUT/detect/: keypoints.jsonl, masks/, bodies.jsonl), and each "
                        "frame is fitted to its detected mask. Writes vertices.npz (frames x n x 3 + faces), "
                        "sequence.glb (morph-target animation), overlay.mp4 and report.json; --ply adds per-frame "
                        "PLYs. An interrupted run resumes from the last finished frame when the same command is run "
                        "again. Several videos, a folder of videos or a glob pattern (quoted) make a batch: "
                        "OUT/<name>/ per video (what `mgt video VIDEO --out OUT/<name>` writes, and done.json), "
                        "OUT/summary.csv and summary.json (per video: done / skipped / failed, frames, seconds, "
                        "frames/s, error); the network loads once, finished videos are skipped on a rerun and an "
                        "unfinished one resumes, a failed video is a row and the others go on (exit code 2). A batch "
                        "is photo-only: --bodies, --masks and a per-frame camera .jsonl belong to one video.")
    vd.add_argument("video", nargs="+",
                    help="input video (any format OpenCV reads); several videos, a folder (its .mp4, .mov, .avi, "
                    ".mkv, ... files) or a glob pattern (quoted) make a batch")
    vd.add_argument("--bodies", default=None,
                    help="JSON Lines file, one body per frame; default: detect, track and fit from the video")
    vd.add_argument("--person-index", type=person_index_int, default=None,
                    help="without --bodies: which person of the first frame to track (surest first; default 0)")
    vd.add_argument("--camera", default=None, help="camera JSON for all frames, or .jsonl with one per frame")
    vd.add_argument("--out", type=output_folder, required=True,
                    help="output folder (a batch: OUT/<name>/ per video and the summary files)")
    vd.add_argument("--weights", default=None, help="weights or checkpoint (default: the shipped weights)")
    vd.add_argument("--batch", type=batch_int, default=4, help="frames per network pass (default: %(default)s)")
    vd.add_argument("--ply", action="store_true", help="also write frames/NNNNNN.ply")
    vd.add_argument("--smooth", action="store_true",
                    help="One-Euro filter on the vertex trajectories (causal) instead of the zero-phase Gaussian")
    vd.add_argument("--smooth-frames", type=float_in(0.0, 100.0), default=VIDEO_SMOOTH_FRAMES, metavar="SIGMA",
                    help="zero-phase Gaussian smoothing of the vertex trajectories, its standard deviation in "
                    "frames (no lag; 0: off; default: %(default)s, chosen on validation clips, docs/experiments.md)")
    vd.add_argument("--free-size", action="store_true",
                    help="keep each frame's own size (default: one size for the person over the clip, each frame "
                    "scaled about its centroid to the clip's median size)")
    vd.add_argument("--min-cutoff", type=float_in(0.0, 1000.0, low_open=True), default=1.0,
                    help="One-Euro min cutoff in Hz (default: %(default)s)")
    vd.add_argument("--beta", type=float_in(0.0, 1000.0), default=0.5,
                    help="One-Euro speed coefficient (default: %(default)s)")
    vd.add_argument("--overlay-size", type=size_px, default=512,
                    help="longer side of the overlay video in pixels (default: %(default)s)")
    vd.add_argument("--no-overlay", action="store_true", help="skip overlay.mp4")
    vd.add_argument("--texture", action="store_true",
                    help="also write sequence_textured.glb: one texture for the clip, baked from the frames that see "
                    "the body most squarely (the body model's UV layout; docs/avatar.md)")
    vd.add_argument("--masks", default=None,
                    help="person masks, one per frame: a folder of images (sorted by name) or a mask video; each "
                    "frame is fitted to its mask, warm-started from the previous frame")
    vd.add_argument("--no-fit", action="store_true", help="ignore --masks (the network's output as it is)")
    vd.add_argument("--restart", action="store_true",
                    help="discard an unfinished run in --out instead of resuming it (needed when an input or an "
                    "option changed)")
    vd.add_argument("--no-progress", action="store_true", help="no progress bars (a batch's over videos too)")
    vd.set_defaults(func=_cmd_video)

