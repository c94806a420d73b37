"""Time the photo front end on this machine: detection, body fit, and the whole photo-only `mgt reconstruct`.

    python scripts/bench_photo.py [IMAGE ...] [--runs 3] [--threads 2]

Default images: scikit-image's astronaut (a real photo, 512 x 512, head to waist) and the first test render of
data/synth when present. In-process figures (warm: the detector and body model are loaded once) come first; then
the wall time of `mgt reconstruct IMAGE --out TMP` as a user runs it (a fresh process: start-up, model loading,
detection, body fit, network, fit to the mask, writing every file).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("images", nargs="*")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    images = [Path(p) for p in args.images]
    tmp = Path(tempfile.mkdtemp(prefix="mgt-bench-photo-"))
    if not images:
        import skimage

        images.append(Path(skimage.__file__).parent / "data" / "astronaut.png")
        synth = Path("data/synth/test")
        if synth.is_dir():
            from mgt.data.dataset import ShardDataset
            from mgt.io import write_image

            images.append(write_image(tmp / "render0.png", ShardDataset("data/synth", "test").raw(0)["image"]))

    from mgt.body import get_body_model
    from mgt.detect.detector import PoseDetector, detect_people
    from mgt.detect.formats import coco17, coco17_world
    from mgt.fitting.fit import fit_body
    from mgt.inference.inputs import default_camera, read_image

    t0 = time.perf_counter()
    det = PoseDetector(threads=args.threads)
    print(f"detector load {time.perf_counter() - t0:.2f} s")
    body = get_body_model("anny")
    for path in images:
        img = read_image(path)
        h, w = img.shape[:2]
        cam = default_camera(w, h)
        t_det, t_fit = [], []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            person = detect_people(img, det)[0]
            t_det.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            fit_body(coco17(person), cam, body, mask=person.binary_mask(), world=coco17_world(person))
            t_fit.append(time.perf_counter() - t0)
        print(f"{path.name} ({w} x {h}): detect {statistics.median(t_det):.3f} s, fit-body (keypoints + mask + "
              f"world) {statistics.median(t_fit):.2f} s  (median of {args.runs})")
    for path in images:
        walls = []
        for k in range(args.runs):
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-m", "mgt.cli", "reconstruct", str(path), "--out",
                                   str(tmp / f"out{k}")], capture_output=True, text=True)
            walls.append(time.perf_counter() - t0)
            if proc.returncode != 0:
                raise SystemExit(proc.stderr)
        print(f"{path.name}: `mgt reconstruct` (photo only, fresh process, all outputs) wall "
              f"{statistics.median(walls):.2f} s (median of {args.runs}; runs {', '.join(f'{x:.2f}' for x in walls)})")
        print("   " + proc.stdout.strip().splitlines()[0][:200])
        print("   " + proc.stdout.strip().splitlines()[1][:200])


if __name__ == "__main__":
    main()
