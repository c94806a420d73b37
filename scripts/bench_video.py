"""Frames per second of the photo-only ``mgt video`` per stage, on this machine.

    python scripts/bench_video.py [VIDEO] [--camera CAMERA.json] [--frames 40] [--size 512] [--threads 2]
                                  [--from-frame 10] [--batch 4] [--keep DIR]

Without VIDEO a clip is made: the first test render of data/synth scaled to ``--size`` pixels, shifted 3 pixels
and a little more each frame (a person walking sideways past a still camera). The whole photo-only chain runs in
this process, as ``mgt video VIDEO --out TMP`` runs it (the detector, body model and network loaded once, before
the clock): detect (tracking), body fit (over the clip), network, fit to the mask, and writing the outputs
(vertices.npz, sequence.glb, overlay.mp4). Per stage it prints seconds per frame and frames per second over the
frames from ``--from-frame`` on (the first frames pay for warm-up: the first full body fit, caches), then the whole
chain's frames per second over those frames (write shared out over all frames). Figures go to docs/experiments.md.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np


def make_clip(folder: Path, frames: int, size: int) -> tuple[Path, Path]:
    """A ``frames``-frame MP4 (``size`` x ``size``, 25 fps) of data/synth's first test render moving sideways, and
    its camera JSON."""
    import cv2

    from mgt.data.dataset import ShardDataset

    raw = ShardDataset("data/synth", "test").raw(0)
    img = cv2.resize(raw["image"], (size, size), interpolation=cv2.INTER_CUBIC)
    scale = size / raw["image"].shape[1]
    K = np.asarray(raw["K"], dtype=np.float64).copy()
    K[:2, :2] *= scale
    K[:2, 2] = (K[:2, 2] + 0.5) * scale - 0.5  # pixel centres at integer coordinates
    mp4 = folder / "clip.mp4"
    writer = cv2.VideoWriter(str(mp4), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (size, size))
    for k in range(frames):
        shift = int(round(3 * k - 0.02 * k * k)) - frames
        writer.write(cv2.cvtColor(np.roll(img, shift, axis=1), cv2.COLOR_RGB2BGR))
    writer.release()
    cam = folder / "camera.json"
    cam.write_text(json.dumps({"K": K.tolist(), "R": np.asarray(raw["R"]).tolist(),
                               "t": np.asarray(raw["t"]).tolist()}))
    return mp4, cam


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("video", nargs="?")
    ap.add_argument("--camera", default=None)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--from-frame", type=int, default=10)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--keep", default=None, help="write the outputs here instead of a temporary folder")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    tmp = Path(tempfile.mkdtemp(prefix="mgt-bench-video-"))
    try:
        _bench(args, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)  # the clip and (without --keep) the outputs


def _bench(args, tmp: Path) -> None:
    from mgt.detect.detector import PoseDetector
    from mgt.inference.api import Reconstructor
    from mgt.inference.photo import video_bodies
    from mgt.inference.video import run_video

    if args.video is None:
        video, camera = make_clip(tmp, args.frames, args.size)
    else:
        video, camera = Path(args.video), args.camera
    out = Path(args.keep) if args.keep else tmp / "out"
    t0 = time.perf_counter()
    recon = Reconstructor.from_pretrained()
    det = PoseDetector(threads=args.threads)
    recon.body_model.pose_vertices  # noqa: B018 - loaded before the clock
    print(f"load {time.perf_counter() - t0:.1f} s (not counted)")
    t0 = time.perf_counter()
    front = video_bodies(recon.body_model, video, out, camera=camera, detector=det, progress=False)
    t_front = time.perf_counter() - t0
    rep = run_video(recon, video, front["bodies"], out, camera=camera, batch=args.batch,
                    masks=front["mask_files"], progress=False, restart=True)
    t_all = time.perf_counter() - t0
    n = rep["frames"]
    if "shape" in front and front["shape"]:
        print(f"clip phenotype: {front['shape']['seconds']:.1f} s ({len(front['shape']['frames'])} body fits, "
              "counted in the whole run below, not per frame)")
    k0 = min(args.from_frame, n - 1)
    if "per_frame_s" in front and "per_frame_s" in rep:
        per = {"detect": front["per_frame_s"]["detect"], "body fit": front["per_frame_s"]["fit_body"],
               "network": rep["per_frame_s"]["network"], "prepare": rep["per_frame_s"]["prepare"],
               "fit": rep["per_frame_s"]["fit"]}
    else:  # an older version without per-frame timings: means over all frames (warm-up included)
        print("(no per-frame timings in this version: means over all frames, warm-up included)")
        spf = rep["seconds_per_frame"]
        per = {"detect": [front["detect_s"] / n] * n, "body fit": [front["fit_body_s"] / n] * n,
               "network": [spf["network"]] * n, "prepare": [spf["prepare"]] * n, "fit": [spf["fit"]] * n}
    per = {k: np.asarray(v[k0:], dtype=np.float64) for k, v in per.items()}
    per["write"] = np.full(n - k0, rep["write_seconds"] / n)
    print(f"{n} frames at {args.size} px, {args.threads} threads, batch {args.batch}; frames {k0}..{n - 1}:")
    total = 0.0
    for name, s in per.items():
        mean = float(s.mean())
        total += mean
        print(f"  {name:9s} {mean * 1e3:8.1f} ms/frame  {1 / max(mean, 1e-9):8.2f} frames/s  "
              f"(max {s.max() * 1e3:.0f} ms)")
    print(f"  {'all':9s} {total * 1e3:8.1f} ms/frame  {1 / total:8.2f} frames/s  (from frame {k0} on)")
    print(f"whole run incl. warm-up: {t_all:.1f} s for {n} frames = {n / t_all:.2f} frames/s "
          f"(front end {t_front:.1f} s)")


if __name__ == "__main__":
    main()
