"""Given keypoints against the image's person (``mgt.inference.keypoint_match``): the figures for the right keypoints
(the GT joints projected, 3 px noise) and for the next render's keypoints, on test renders (prints figures; not a
test). The verdict's ``keypoint_offset_rel`` / ``keypoints_in_mask`` thresholds were set from it.

    python scripts/eval_keypoint_match.py [data/synth] [--count 40]
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    from mgt.body import get_body_model
    from mgt.data.shards import Shard, list_shards
    from mgt.detect.detector import PoseDetector, detect_people
    from mgt.detect.formats import fit_keypoints
    from mgt.inference.keypoint_match import keypoint_match
    from mgt.render.camera import Camera

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="?", default="data/synth")
    ap.add_argument("--count", type=int, default=40)
    args = ap.parse_args()
    regressor = get_body_model("anny").keypoint_regressor()
    detector = PoseDetector(threads=1)
    samples = []
    for path in list_shards(f"{args.data}/test"):
        shard = Shard(path)
        for i in range(len(shard)):
            if len(samples) >= args.count:
                break
            s = {f: np.asarray(shard.array(f)[i]) for f in ("image", "K", "R", "t", "mask", "gt_body_vertices")}
            h, w = s["image"].shape[:2]
            cam = Camera(K=s["K"], R=s["R"], t=s["t"], width=w, height=h)
            uv, _ = cam.project(regressor @ s["gt_body_vertices"].astype(np.float64))
            people = detect_people(s["image"], detector)
            samples.append({"kp": np.c_[uv, np.ones(17)], "mask": s["mask"].reshape(h, w) > 0,
                            "detected": fit_keypoints(people[0]) if people else None})
    rng = np.random.default_rng(0)
    right, other = [], []
    for k, s in enumerate(samples):
        kp = s["kp"].copy()
        kp[:, :2] += rng.normal(0.0, 3.0, (17, 2))
        right.append(keypoint_match(kp, s["mask"], s["detected"]))
        other.append(keypoint_match(samples[(k + 1) % len(samples)]["kp"], s["mask"], s["detected"]))
    for name, rows in (("right keypoints", right), ("the next render's", other)):
        on = np.array([r["in_mask"] for r in rows if r["in_mask"] is not None])
        off = np.array([r["offset_rel"] for r in rows if r["offset_rel"] is not None])
        print(f"{name}: on the mask min {on.min():.3f} median {np.median(on):.3f}; offset min {off.min():.3f} "
              f"median {np.median(off):.3f} p95 {np.percentile(off, 95):.3f} max {off.max():.3f}")
    for t in (0.08, 0.1, 0.12, 0.15):
        flag = [sum((r["in_mask"] is not None and r["in_mask"] < 0.8)
                    or (r["offset_rel"] is not None and r["offset_rel"] > t) for r in rows) for rows in (right, other)]
        print(f"doubtful at offset {t}: right {flag[0]} / {len(right)}, next render's {flag[1]} / {len(other)}")


if __name__ == "__main__":
    main()
