"""Reconstruct every clip of a ``mgt generate --clips`` split three ways, for ``scripts/eval_video.py``:

    python scripts/video_clips.py CLIPS/SPLIT PRED_ROOT [--mode temporal|per-frame|bodies] [--frames N]
                                  [--smooth-frames SIGMA] [--limit K] [--stride N]

* ``temporal``: the photo-only ``mgt video`` as a user runs it (``mgt video video.mp4 --camera cameras.jsonl``):
  tracking, one phenotype for the clip, the body fit over time, network, warm-started fit to the detected masks;
* ``per-frame``: independent per-frame reconstruction (the reference the temporal figures are compared to): each
  frame detected afresh, its body fitted alone (phenotype free, no temporal term, no warm start), the network, and
  the fit to its own mask and keypoints from a cold start: the photo chain per frame;
* ``bodies``: ``mgt video --bodies bodies.jsonl --masks masks`` (the clip's time-correlated body estimates);
* ``network``: ``mgt video --bodies bodies.jsonl`` alone (the network per frame on the estimates, no fit: the
  independent per-frame reference of ``scripts/eval_video.py``'s ``perframe``).

Writes PRED_ROOT/clip_NNNNN/vertices.npz (``vertices`` F x n x 3, ``faces``, ``fps``) as ``mgt video`` does, and
PRED_ROOT/timings.json. ``--frames N`` reconstructs only the first N frames of each clip (the clip folder is copied
cut to N frames into PRED_ROOT/_inputs/ first), so that a slow reference fits in the time there is.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def cut_clip(src: Path, dst: Path, frames: int) -> Path:
    """``src`` clip folder's first ``frames`` frames (video, masks, bodies, cameras) in ``dst``."""
    import cv2

    from mgt.io import write_image

    dst.mkdir(parents=True, exist_ok=True)
    cap = cv2.VideoCapture(str(src / "video.mp4"))
    fps = cap.get(cv2.CAP_PROP_FPS) or 25.0
    writer = None
    for _ in range(frames):
        ok, frame = cap.read()
        if not ok:
            break
        if writer is None:
            writer = cv2.VideoWriter(str(dst / "video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                     frame.shape[1::-1])
        writer.write(frame)
    writer.release()
    cap.release()
    (dst / "masks").mkdir(exist_ok=True)
    for k, m in enumerate(sorted((src / "masks").glob("*.png"))[:frames]):
        write_image(dst / "masks" / m.name, cv2.imread(str(m), cv2.IMREAD_GRAYSCALE))
        del k
    for name in ("bodies.jsonl", "cameras.jsonl"):
        lines = (src / name).read_text().splitlines()[:frames]
        (dst / name).write_text("\n".join(lines) + "\n")
    meta = json.loads((src / "clip.json").read_text())
    with np.load(src / "gt.npz") as gt:  # the per-frame arrays cut too (for scripts/eval_video.py)
        arrays = {k: gt[k][:frames] if gt[k].ndim and gt[k].shape[0] == meta["frames"] else gt[k] for k in gt.files}
    np.savez(dst / "gt.npz", **arrays)
    (dst / "clip.json").write_text(json.dumps({**meta, "frames": min(frames, meta["frames"])}))
    return dst


def per_frame(recon, det, clip: Path, out: Path, stride: int = 1) -> None:
    """Independent per-frame reconstruction of ``clip`` into ``out/vertices.npz`` (see the module docstring).

    ``stride`` > 1 reconstructs every ``stride``-th frame only and holds it over the frames up to the next one (the
    npz says ``stride``): only the surface figures at those frames (``scripts/eval_video.py eval --stride`` the
    same) mean anything; its trajectory figures (acceleration, jitter, V2V) are those of a held sequence."""
    import cv2

    from mgt.detect.detector import detect_people
    from mgt.inference.inputs import read_camera, read_jsonl
    from mgt.inference.pipeline import PhotoPipeline

    pipe = PhotoPipeline(reconstructor=recon, detector=det, overlap=False)
    cams = read_jsonl(clip / "cameras.jsonl")
    cap = cv2.VideoCapture(str(clip / "video.mp4"))
    fps = cap.get(cv2.CAP_PROP_FPS) or 25.0
    verts, prev = [], None
    for k, row in enumerate(cams):
        ok, frame = cap.read()
        if not ok:
            break
        if k % stride:
            verts.append(prev)
            continue
        rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
        cam = read_camera({k2: v for k2, v in row.items() if k2 != "frame"}, rgb.shape[1], rgb.shape[0])
        try:
            if not detect_people(rgb, det):
                raise ValueError("nobody detected")
            res = pipe.run(rgb, camera=cam)
            prev = res.vertices.astype(np.float32)
        except ValueError as exc:  # a frame the photo chain refuses: the previous frame's mesh (as a player shows)
            print(f"{clip.name} frame {k}: {exc}; previous frame kept")
            if prev is None:
                raise
        verts.append(prev)
    cap.release()
    out.mkdir(parents=True, exist_ok=True)
    np.savez(out / "vertices.npz", vertices=np.stack(verts), faces=np.asarray(recon.faces, np.int32),
             fps=np.float64(fps), stride=np.int64(stride))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("clips")
    ap.add_argument("pred")
    ap.add_argument("--mode", choices=("temporal", "per-frame", "bodies", "network"), default="temporal")
    ap.add_argument("--frames", type=int, default=0)
    ap.add_argument("--smooth-frames", type=float, default=None,
                    help="default: mgt video's default; 0: raw frames (also --free-size), for filters applied later")
    ap.add_argument("--limit", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reverse", action="store_true", help="last clip first (a second process on the same split)")
    ap.add_argument("--stride", type=int, default=1,
                    help="per-frame mode: every N-th frame only, held in between (surface figures at those frames "
                         "only: eval --stride N)")
    args = ap.parse_args()
    if args.stride < 1 or (args.stride > 1 and args.mode != "per-frame"):
        ap.error("--stride: an integer >= 1, and only with --mode per-frame")

    import torch

    torch.set_num_threads(args.threads)
    from mgt.cli.main import main as mgt_main
    from mgt.detect.detector import PoseDetector
    from mgt.inference.api import Reconstructor

    clips = sorted(p for p in Path(args.clips).iterdir() if p.is_dir() and p.name.startswith("clip_"))
    clips = clips[: args.limit] if args.limit else clips
    clips = clips[::-1] if args.reverse else clips
    pred = Path(args.pred)
    pred.mkdir(parents=True, exist_ok=True)
    recon = Reconstructor.from_pretrained() if args.mode == "per-frame" else None
    det = PoseDetector(threads=args.threads) if args.mode == "per-frame" else None
    timings = {}
    for clip in clips:
        out = pred / clip.name
        if (out / "vertices.npz").is_file():
            continue
        src = cut_clip(clip, pred / "_inputs" / clip.name, args.frames) if args.frames else clip
        t0 = time.perf_counter()
        if args.mode == "per-frame":
            per_frame(recon, det, src, out, args.stride)
        else:
            cmd = ["video", str(src / "video.mp4"), "--camera", str(src / "cameras.jsonl"), "--out", str(out),
                   "--no-overlay", "--no-progress"]
            if args.mode in ("bodies", "network"):
                cmd += ["--bodies", str(src / "bodies.jsonl")]
            if args.mode == "bodies":
                cmd += ["--masks", str(src / "masks")]
            if args.smooth_frames is not None:  # 0: the raw frames (no smoothing, each frame's own size)
                cmd += ["--smooth-frames", str(args.smooth_frames)] + (["--free-size"] if not args.smooth_frames
                                                                       else [])
            mgt_main(cmd)
        timings[clip.name] = time.perf_counter() - t0
        print(f"{clip.name}: {timings[clip.name]:.1f} s")
        (pred / "timings.json").write_text(json.dumps(timings, indent=1))


if __name__ == "__main__":
    main()
