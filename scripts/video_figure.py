"""The README's video figure: one clip's input frame, the per-frame and the temporal reconstruction over it, and the
acceleration error over time of both (docs/video_jitter.png).

    python scripts/video_figure.py CLIP PER_FRAME.npz TEMPORAL.npz [--frame K] [--out docs/video_jitter.png]

CLIP: a ``mgt generate --clips`` clip folder (video.mp4, cameras.jsonl, gt.npz); the two ``vertices.npz`` are what
``mgt video`` (or ``scripts/video_clips.py``) wrote for it: independent per-frame reconstruction and the temporal
pipeline. The plot is ``mgt.evaluation.video.acceleration_error`` per frame (mm/frame^2) and the GT's own
acceleration (its floor); the title gives each curve's mean.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("clip")
    ap.add_argument("per_frame")
    ap.add_argument("temporal")
    ap.add_argument("--frame", type=int, default=None, help="the frame shown (default: the middle one)")
    ap.add_argument("--out", default="docs/video_jitter.png")
    ap.add_argument("--panel", type=int, default=256, help="side of each image panel, pixels")
    args = ap.parse_args()

    import cv2

    from mgt.body import get_body_model
    from mgt.data.clips import load_clip
    from mgt.evaluation.video import acceleration_error, jitter, jitter_plot_png
    from mgt.inference.inputs import read_camera
    from mgt.io import write_image
    from mgt.render.views import overlay_image

    clip = Path(args.clip)
    c = load_clip(clip)
    gt = c["gt_vertices"].astype(np.float64)
    pf = np.load(args.per_frame)["vertices"].astype(np.float64)[: len(gt)]
    tp = np.load(args.temporal)["vertices"].astype(np.float64)[: len(gt)]
    gt = gt[: min(len(pf), len(tp))]
    pf, tp = pf[: len(gt)], tp[: len(gt)]
    k = len(gt) // 2 if args.frame is None else int(args.frame)
    cap = cv2.VideoCapture(str(clip / "video.mp4"))
    for _ in range(k + 1):
        ok, frame = cap.read()
    cap.release()
    if not ok:
        raise SystemExit(f"{clip}: no frame {k}")
    rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
    row = json.loads((clip / "cameras.jsonl").read_text().splitlines()[k])
    cam = read_camera({key: v for key, v in row.items() if key != "frame"}, rgb.shape[1], rgb.shape[0])
    faces = get_body_model("anny").faces
    s = args.panel

    def panel(img: np.ndarray, text: str) -> np.ndarray:
        img = cv2.resize(img, (s, s), interpolation=cv2.INTER_AREA)
        cv2.putText(img, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 2, cv2.LINE_AA)
        cv2.putText(img, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        return img

    top = np.concatenate([panel(rgb, f"input, frame {k}"), panel(overlay_image(rgb, pf[k], faces, cam),
                                                                 "per-frame"),
                          panel(overlay_image(rgb, tp[k], faces, cam), "temporal")], axis=1)
    acc_pf, acc_tp = 1000 * acceleration_error(pf, gt), 1000 * acceleration_error(tp, gt)
    acc_gt = 1000 * jitter(gt)
    fps = float(c.get("fps", 25.0))
    tmp = Path(args.out).with_suffix(".plot.png")
    jitter_plot_png({"per-frame": acc_pf, "temporal": acc_tp, "GT motion": acc_gt}, tmp, fps=fps,
                    title="acceleration error of the vertices (GT: its own acceleration)", size=(3 * s, 240))
    plot = cv2.cvtColor(cv2.imread(str(tmp)), cv2.COLOR_BGR2RGB)
    tmp.unlink()
    out = write_image(Path(args.out), np.concatenate([top, plot], axis=0))
    print(f"wrote {out}: per-frame {acc_pf.mean():.2f}, temporal {acc_tp.mean():.2f}, GT {acc_gt.mean():.2f} mm/f^2")


if __name__ == "__main__":
    main()
