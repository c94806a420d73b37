"""``mgt detect`` (people, keypoints and masks from a photo) and ``mgt fetch-models`` (the detector's files)."""

from __future__ import annotations

import argparse
import sys
import time

from mgt.cli.args import int_in, output_folder, threads_int


def _cmd_detect(args: argparse.Namespace) -> int:
    from mgt.inference.batch import is_batch  # torch-free

    if is_batch(args.image):
        return _cmd_detect_batch(args)
    args.image = args.image[0]
    from mgt.detect.detector import PoseDetector, confidence, detect_people, pick_person
    from mgt.detect.formats import missing_parts, write_detections
    from mgt.io import imread  # not mgt.inference.inputs.read_image (the same for a path): that loads torch
    from mgt.outputs import check_output_paths, write_outputs

    check_output_paths(args.out, DETECT_OUTPUTS)  # before any work: nothing is in the way of the files
    t0 = time.perf_counter()
    image = imread(args.image)
    detector = PoseDetector(threads=args.threads)
    people = detect_people(image, detector, max_people=args.max_people, name=args.image)
    seconds = time.perf_counter() - t0
    pick_person(people, None, args.image)  # nobody found: the error that names the image
    # written aside and renamed into place; of the earlier files only those an earlier `mgt detect` listed in the
    # folder's manifest (mask_K.png of people not found now) are deleted, never a user's own mask_K.png
    files = write_outputs(args.out, "detect", lambda stage: write_detections(stage, image, people,
                                                                             overlay=not args.no_overlay))
    print(f"{args.image}: {len(people)} {'person' if len(people) == 1 else 'people'} in {seconds:.2f} s "
          "(sure or confirmed reads first, largest first among them; --person-index picks one downstream)")
    for k, p in enumerate(people):
        cut = missing_parts(p)
        look = f", on a crop of their own {p.second_look:.2f}" if p.second_look > 0 else ""
        print(f"  person {k}: confidence {confidence(p):.2f} (detection score {p.score:.2f}{look}, pose presence "
              f"{p.presence:.2f}), {p.area()} mask pixels"
              + (f"; cut off or not visible: {', '.join(cut)}" if cut else ""))
    for kind, path in files.items():
        print(f"wrote {kind:9s} {path}")
    return 0


def _cmd_detect_batch(args: argparse.Namespace) -> int:
    """Several photos, a folder or a glob: ``mgt.inference.batch.detect_batch`` (OUT/<name>/ each, summary files)."""
    from mgt.inference.batch import detect_batch

    rep = detect_batch(args.image, args.out, max_people=args.max_people, threads=args.threads,
                       overlay=not args.no_overlay, progress=not args.no_progress)
    c = rep.counts
    print(f"{len(rep.rows)} images: {c['done']} detected, {c['skipped']} finished earlier (skipped), {c['failed']} "
          f"failed in {rep.seconds:.1f} s")
    for row in rep.rows:
        if row["status"] == "failed":
            print(f"error: {row['error']}", file=sys.stderr)
    print(f"wrote summary {rep.summary_csv}\nwrote summary {rep.summary_json}")
    return 2 if c["failed"] else 0


DETECT_OUTPUTS = ("keypoints.json", "keypoints_openpose.json", "keypoints_coco.json", "overlay.png")


def _cmd_fetch_models(args: argparse.Namespace) -> int:
    from mgt.detect.models import fetch_models, model_dir

    paths = fetch_models(wheel=args.wheel, force=args.force)
    print(f"detector models ready in {model_dir()}:")
    for name, path in paths.items():
        print(f"  {name:20s} {path}")
    return 0


def add_parsers(sub) -> None:
    d = sub.add_parser("detect", help="find people in a photo: 2D / 3D keypoints and a mask per person (offline)",
                       description="Detect every person in IMAGE with BlazePose (run locally; the model files are "
                       "fetched once, see `mgt fetch-models`). Writes, in --out: keypoints.json (MediaPipe-33, "
                       "normalised, with world landmarks, scores and the parts cut off by the border), "
                       "keypoints_openpose.json (BODY_25), keypoints_coco.json (COCO-17), mask_K.png per person "
                       "and overlay.png. People are ordered sure reads first (detection score x pose presence "
                       ">= 0.75), largest first among them; `mgt fit-body --person-index K` picks one.")
    d.add_argument("image", nargs="+",
                   help="input photo (PNG/JPEG/...); several photos, a folder or a glob pattern (quoted) make a batch: "
                   "OUT/<name>/ per photo, OUT/summary.csv and summary.json; finished photos are skipped on a rerun")
    d.add_argument("--out", type=output_folder, required=True, help="output folder")
    d.add_argument("--max-people", type=int_in(1, 64), default=4,
                   help="stop after this many, 1 to 64 (default: %(default)s)")
    d.add_argument("--threads", type=threads_int, default=2,
                   help="interpreter threads, 1 to 256 (default: %(default)s)")
    d.add_argument("--no-overlay", action="store_true", help="skip overlay.png")
    d.add_argument("--no-progress", action="store_true", help="batch: no progress bar")
    d.set_defaults(func=_cmd_detect)

    f = sub.add_parser("fetch-models", help="download and verify the detector's model files (once, needs network)",
                       description="Fetch the BlazePose model files from the mediapipe 0.10.21 wheel (downloaded "
                       "with pip, not installed), check their sha256 and cache them in $MGT_CACHE_DIR/models "
                       "(default ~/.cache/mgt/models). Offline machines: download the wheel elsewhere and pass "
                       "--wheel.")
    f.add_argument("--wheel", default=None, help="a local mediapipe-0.10.21 wheel instead of downloading")
    f.add_argument("--force", action="store_true",
                   help="fetch again even when the cached files are good (they are replaced only once the new ones "
                   "are verified)")
    f.set_defaults(func=_cmd_fetch_models)
