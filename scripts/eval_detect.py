"""Accuracy of the photo front end on synthetic test renders: detector keypoints and mask, then detect -> fit-body.

    python scripts/eval_detect.py data/synth --split test --count 200 [--chain 200] [--out runs/detect/test.json]

Per sample (the largest detected person):
* PCK@5 % / 10 %: detected COCO-17 keypoints within 5 % / 10 % of the person's height (the GT mask's vertical
  extent) of the GT body's projected COCO-17 joints (confidence ignored; a missed person counts as all wrong);
* mask IoU against the GT mask (a missed person: 0);
* chain (first ``--chain`` samples): ``fit_body`` on the detected keypoints + mask + world landmarks, against
  ``fit_body`` on the GT keypoints with 3 px noise; MPJPE / PA-MPJPE / P2S (cm, mid-hip aligned,
  ``mgt.evaluation.fit_benchmark.body_errors``) and the torso-facing error (degrees; > 90 counts as turned round).
Both fits use the sample's camera. Prints means and writes every row as JSON.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch


def facing(body, params) -> np.ndarray:
    """Unit forward direction of the torso (world axes) from the body's COCO keypoints."""
    from mgt.fitting.fit import body_keypoints

    with torch.no_grad():
        k = body_keypoints(body, params)[0].numpy()
    across = k[5] - k[6] + k[11] - k[12]  # right -> left (person's left)
    up = k[5:7].mean(0) - k[11:13].mean(0)
    fwd = np.cross(across, up)  # left x up = forward for a right-handed frame
    return fwd / max(np.linalg.norm(fwd), 1e-9)


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data")
    ap.add_argument("--split", default="test")
    ap.add_argument("--count", type=int, default=200)
    ap.add_argument("--start", type=int, default=0, help="first sample (disjoint ranges split the work)")
    ap.add_argument("--chain", type=int, default=0, help="also fit the body on the first N samples (from --start)")
    ap.add_argument("--out", default=None)
    ap.add_argument("--refine", type=int, default=2, help="landmark passes per person")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-world", action="store_true", help="fit without the world-landmark 3D term")
    ap.add_argument("--drop-missing", action="store_true",
                    help="fit without the joints of limbs reported cut off (mgt.detect.formats.fit_keypoints)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the GT-keypoint (3 px noise) fit")
    ap.add_argument("--ray", action="store_true", help="turn the world landmarks onto the ray through the hips")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="FitConfig fields for the detected chain, e.g. w_world=3 world_sigma_m=0.15")
    args = ap.parse_args()

    from mgt.body import get_body_model
    from mgt.body.base import BodyParams
    from mgt.data.dataset import ShardDataset
    from mgt.detect.detector import PoseDetector, detect_people
    from mgt.detect.formats import coco17, coco17_world, fit_keypoints, world_to_camera
    from mgt.evaluation.fit_benchmark import body_errors, synthetic_keypoints
    from mgt.fitting.fit import body_keypoints, fit_body, project_points
    from mgt.render.camera import Camera

    torch.set_num_threads(args.threads)
    from mgt.fitting.fit import FitConfig

    fcfg = FitConfig()
    for item in args.set:
        key, value = item.split("=", 1)
        kind = type(getattr(fcfg, key))
        setattr(fcfg, key, value.lower() in ("1", "true", "yes") if kind is bool else kind(value))
    fcfg.validate()
    ds = ShardDataset(args.data, args.split)
    body = get_body_model(ds.body_model)
    det = PoseDetector(refine=args.refine)
    rows = []
    if not 0 <= args.start < len(ds):
        raise SystemExit(f"--start {args.start}: the split has {len(ds)} samples")
    for i in range(args.start, min(args.start + args.count, len(ds))):
        a = ds.raw(i)
        meta = a["meta"]
        h, w = a["image"].shape[:2]
        camera = Camera(K=a["K"], R=a["R"], t=a["t"], width=w, height=h)
        gt = BodyParams(**{k: torch.as_tensor(a["gt_" + k])[None] for k in
                           ("phenotype", "bone_rotations", "global_orient", "translation")})
        with torch.no_grad():
            gt_uv = project_points(camera, body_keypoints(body, gt)[0].numpy())
        gt_mask = a["mask"].reshape(h, w) > 0
        rows_px = np.flatnonzero(gt_mask.any(1))
        height_px = float(rows_px[-1] - rows_px[0] + 1) if rows_px.size else float(h)
        t0 = time.perf_counter()
        people = detect_people(a["image"], det, max_people=1)
        t_det = time.perf_counter() - t0
        row = {"index": i, "category": meta.get("category"), "garments": meta.get("garments"),
               "detect_s": t_det, "found": bool(people)}
        if people:
            p = people[0]
            kp = coco17(p)
            err = np.linalg.norm(kp[:, :2] - gt_uv, axis=1)
            m = p.binary_mask()
            row.update(pck5=float((err <= 0.05 * height_px).mean()), pck10=float((err <= 0.10 * height_px).mean()),
                       kp_err_px=float(np.median(err)), iou=float((m & gt_mask).sum() / max((m | gt_mask).sum(), 1)))
        else:
            row.update(pck5=0.0, pck10=0.0, kp_err_px=None, iou=0.0)
        if i < args.start + args.chain:
            gt_fwd = facing(body, gt)
            fits = {}
            if people:
                t0 = time.perf_counter()
                world = None if args.no_world else coco17_world(p)
                if world is not None and args.ray:
                    world = world_to_camera(world, p.landmarks[23:25, :2].mean(0), camera.K)
                fit_kp = fit_keypoints(p) if args.drop_missing else kp
                params, _ = fit_body(fit_kp, camera, body, mask=m, world=world, cfg=fcfg)
                fits["detected"] = (params, time.perf_counter() - t0)
            if not args.no_baseline:
                rng = np.random.default_rng([0, i])
                kp_noisy, _, _ = synthetic_keypoints(body, a, rng, noise_px=3.0)
                t0 = time.perf_counter()
                params, _ = fit_body(kp_noisy, camera, body)
                fits["gt3px"] = (params, time.perf_counter() - t0)
            for tag, (params, secs) in fits.items():
                row[tag] = {**body_errors(body, params, gt), "facing_deg": angle_deg(facing(body, params), gt_fwd),
                            "fit_s": secs}
        rows.append(row)
        line = f"{i:3d} {str(row['category']):13s} pck5 {row['pck5']:.2f} pck10 {row['pck10']:.2f} iou {row['iou']:.3f}"
        for tag in ("detected", "gt3px"):
            if tag in row:
                r = row[tag]
                line += (f" | {tag} mpjpe {r['mpjpe_cm']:5.1f} pa {r['pa_mpjpe_cm']:4.1f} p2s {r['p2s_cm']:4.1f} "
                         f"face {r['facing_deg']:5.1f} {r['fit_s']:.1f}s")
        print(line, flush=True)

    def mean(key, sub=None):
        vals = [(r[sub][key] if sub else r[key]) for r in rows if (sub is None or sub in r)
                and (r[sub][key] if sub else r[key]) is not None]
        return float(np.mean(vals)) if vals else float("nan")

    summary = {"samples": len(rows), "found": sum(r["found"] for r in rows), "pck5": mean("pck5"),
               "pck10": mean("pck10"), "median_kp_err_px": mean("kp_err_px"), "mask_iou": mean("iou"),
               "detect_s": mean("detect_s")}
    for tag in ("detected", "gt3px"):
        n = sum(tag in r for r in rows)
        if n:
            summary[tag] = {k: mean(k, tag) for k in ("mpjpe_cm", "pa_mpjpe_cm", "p2s_cm", "facing_deg", "fit_s")}
            summary[tag]["samples"] = n
            summary[tag]["turned_over_90"] = sum(r[tag]["facing_deg"] > 90 for r in rows if tag in r)
    print(json.dumps(summary, indent=1))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"summary": summary, "rows": rows}, indent=1, default=str))


if __name__ == "__main__":
    main()
