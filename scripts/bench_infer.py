"""Benchmark of inference (prints figures; not a test).

1. Per-frame seconds of ``Reconstructor.reconstruct`` on a 256 x 256 synthetic image (crop, DR encode of the
   body, network + rebuild), batch 1, with the stage split.
2. Frames/s of ``reconstruct_batch`` at batch 1, 4 and 8 (the video path; inputs prepared).
3. ``mgt video`` end to end on generated clips of ``--frames`` (default 30 and 300) frames: frames/s of the
   reconstruction pass and the peak resident memory of each run (a separate process per clip, so the peaks
   are comparable: flat memory means the 300-frame peak is about the 30-frame one).

Usage: python scripts/bench_infer.py [--weights W] [--frames 30 300] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from _bench import timed

CLIP_CODE = r"""
import json, resource, sys, time
import cv2, numpy as np
from mgt.inference.api import Reconstructor
from mgt.inference.video import run_video
from mgt.body import get_body_model
from mgt.data.generate import GenerateConfig, synthesize
root, frames, weights = sys.argv[1], int(sys.argv[2]), sys.argv[3]
import bench_infer
recon = bench_infer.reconstructor(weights if weights != "-" else None)
s, _ = synthesize(recon.body_model, GenerateConfig(supersample=1), 0, "bench", 0)
bench_infer.write_clip(root, s, frames)
t0 = time.perf_counter()
rep = run_video(recon, f"{root}/clip.mp4", f"{root}/bodies.jsonl", f"{root}/out", camera=f"{root}/camera.json",
                batch=4, progress=False)
rep["wall_s"] = time.perf_counter() - t0
rep["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps(rep))
"""


def reconstructor(weights: str | None):
    """Shipped/given weights, or the default architecture untrained (the same cost) when none exist."""
    from mgt.body import get_body_model
    from mgt.checkpoints import DEFAULT_WEIGHTS
    from mgt.inference.api import Reconstructor
    from mgt.model import MGTNet, ModelConfig

    if weights or DEFAULT_WEIGHTS.is_file():
        return Reconstructor.from_pretrained(weights)
    torch.manual_seed(0)
    body = get_body_model("anny")
    return Reconstructor(MGTNet(ModelConfig(), body.template_vertices, body.faces), body, source="untrained")


def write_clip(root: str, s: dict, frames: int) -> None:
    """An MP4 of ``frames`` frames (the sample's image shifting sideways) with per-frame bodies and a camera."""
    import cv2

    root = Path(root)
    h, w = s["image"].shape[:2]
    writer = cv2.VideoWriter(str(root / "clip.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (w, h))
    verts = np.round(s["est_body_vertices"].astype(np.float64), 6).tolist()
    with open(root / "bodies.jsonl", "w") as fh:
        for k in range(frames):
            writer.write(cv2.cvtColor(np.roll(s["image"], k % 7, axis=1), cv2.COLOR_RGB2BGR))
            fh.write(json.dumps({"frame": k, "vertices": verts}) + "\n")
    writer.release()
    (root / "camera.json").write_text(json.dumps({"K": s["K"].tolist(), "R": s["R"].tolist(),
                                                  "t": s["t"].tolist()}))


def main() -> None:
    from mgt.data.generate import GenerateConfig, synthesize

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default=None)
    ap.add_argument("--frames", type=int, nargs="*", default=[30, 300])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    recon = reconstructor(args.weights)
    print(f"weights: {recon.source}; torch threads {torch.get_num_threads()}")
    s, _ = synthesize(recon.body_model, GenerateConfig(supersample=1), 0, "bench", 0)
    cam = {"K": s["K"].tolist(), "R": s["R"].tolist(), "t": s["t"].tolist()}
    est = s["est_body_vertices"].astype(np.float64)

    out = recon.reconstruct(s["image"], est, camera=cam)
    ms = timed(lambda: recon.reconstruct(s["image"], est, camera=cam), args.repeats)
    stages = recon.reconstruct(s["image"], est, camera=cam).timings
    print(f"reconstruct, 256x256, batch 1: {ms / 1e3:.3f} s/frame (crop+body {stages['body'] * 1e3:.0f} ms, "
          f"encode {stages['encode'] * 1e3:.0f} ms, network+rebuild {stages['network'] * 1e3:.0f} ms); "
          f"{len(out.vertices)} vertices")
    for b in (1, 4, 8):
        items = [recon.prepare(s["image"], est, cam) for _ in range(b)]
        ms = timed(lambda items=items: recon.reconstruct_batch(items), args.repeats)
        print(f"reconstruct_batch {b}: {b / (ms / 1e3):.2f} frames/s ({ms / b:.0f} ms/frame)")
    for n in args.frames:
        with tempfile.TemporaryDirectory() as root:
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-c", CLIP_CODE, root, str(n), args.weights or "-"],
                                  capture_output=True, text=True, cwd=Path(__file__).parent)
            if proc.returncode != 0:
                raise SystemExit(proc.stderr[-3000:])
            rep = json.loads(proc.stdout.strip().splitlines()[-1])
            print(f"mgt video, {n} frames 256x256 (batch 4): reconstruction {rep['frames_per_s']:.2f} frames/s, "
                  f"outputs {rep['write_seconds']:.1f} s, whole run {rep['wall_s']:.1f} s, peak RSS "
                  f"{rep['peak_rss_mb']:.0f} MB (process {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
