"""The whole photo-only chain on generated renders: detect -> fit-body -> network -> fit to the image, the final mesh
against the truth (prints figures; not a test).

    python scripts/eval_photo.py data/synth --split val --count 40 [--start 0] [--out runs/photo/val.json]
        [--body-set KEY=VALUE ...] [--fit-set KEY=VALUE ...] [--threads 1]

Per sample (the render's own camera; the detected mask and keypoints, as ``mgt.inference.pipeline.reconstruct_photo``
without a body): the final mesh's silhouette IoU against the GT mask, GT->prediction / prediction->GT / Chamfer (cm,
after ICP: the shape; and without: the placement) against the GT clothed mesh, the fitted body's MPJPE / PA-MPJPE (cm,
mid-hip aligned), and the seconds of the body fit and of the fit to the image. ``--body-set`` overrides the photo
chain's ``FitConfig`` (``refine_silhouette=False``), ``--fit-set`` its ``ImageFitConfig`` (``photo_fit_config()``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch


def _set(obj, items: list[str]):
    """``obj`` (a config dataclass) with KEY=VALUE overrides, checked as the config checks itself."""
    from dataclasses import replace

    changes = {}
    for item in items:
        key, value = item.split("=", 1)
        if not hasattr(obj, key):
            raise SystemExit(f"{type(obj).__name__} has no field {key!r}")
        cur = getattr(obj, key)
        if isinstance(cur, bool):
            changes[key] = value.lower() in ("1", "true", "yes")
        elif isinstance(cur, tuple):
            changes[key] = tuple(type(cur[0])(x) for x in value.split(","))
        else:
            changes[key] = type(cur)(value)
    obj = replace(obj, **changes)
    if hasattr(obj, "validate"):
        obj.validate()
    return obj


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data")
    ap.add_argument("--split", default="val")
    ap.add_argument("--count", type=int, default=40)
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--out", default=None)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--body-set", nargs="*", default=[], metavar="KEY=VALUE")
    ap.add_argument("--fit-set", nargs="*", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()

    from mgt.body.base import BodyParams
    from mgt.data.dataset import ShardDataset
    from mgt.detect.detector import PoseDetector
    from mgt.evaluation.fit_benchmark import body_errors
    from mgt.evaluation.metrics import icp_align, surface_distances
    from mgt.fitting.config import FitConfig
    from mgt.fitting.image_fit import iou, silhouette
    from mgt.inference.api import Reconstructor
    from mgt.inference.photo import photo_fit_config
    from mgt.inference.pipeline import reconstruct_photo
    from mgt.render.camera import Camera

    torch.set_num_threads(args.threads)
    body_cfg = _set(FitConfig(refine_silhouette=False), args.body_set)
    fit_cfg = _set(photo_fit_config(), args.fit_set)
    recon = Reconstructor.from_pretrained()
    body = recon.body_model
    detector = PoseDetector()
    ds = ShardDataset(args.data, args.split)
    rows = []
    for i in range(args.start, min(len(ds), args.start + args.count)):
        s = ds.raw(i)
        h, w = s["image"].shape[:2]
        cam = Camera(K=s["K"], R=s["R"], t=s["t"], width=w, height=h)
        t0 = time.perf_counter()
        try:
            out = reconstruct_photo(recon, s["image"], camera=cam, detector=detector, fit_body_cfg=body_cfg,
                                          fit_cfg=fit_cfg)
        except ValueError as exc:
            print(f"{i:4d} skipped: {exc}", flush=True)
            continue
        wall = time.perf_counter() - t0
        gt_mask = s["mask"].reshape(h, w) > 0
        gt = BodyParams(**{k: torch.as_tensor(s["gt_" + k])[None] for k in
                           ("phenotype", "bone_rotations", "global_orient", "translation")})
        gt_v = s["gt_vertices"].astype(np.float64)
        g2p, p2g = (100 * d for d in surface_distances(out.vertices, gt_v, body.faces, count=5000))
        aligned, _, _ = icp_align(out.vertices, gt_v, body.faces, count=2000, init="centroid")
        g2p_i, p2g_i = (100 * d for d in surface_distances(aligned, gt_v, body.faces, count=5000))
        be = body_errors(body, out.photo_inputs["params"], gt)
        row = {"index": i, "category": s["meta"].get("category"), "iou": iou(silhouette(out.vertices, body.faces,
                                                                                          cam)[0], gt_mask),
               "chamfer_cm": 0.5 * (g2p + p2g), "gt_to_pred_cm": g2p, "pred_to_gt_cm": p2g,
               "chamfer_cm_icp": 0.5 * (g2p_i + p2g_i), "gt_to_pred_cm_icp": g2p_i, "pred_to_gt_cm_icp": p2g_i,
               "mpjpe_cm": be["mpjpe_cm"], "pa_mpjpe_cm": be["pa_mpjpe_cm"],
               "fit_body_s": out.timings["fit_body"], "fit_s": out.timings.get("fit", 0.0), "wall_s": wall,
               "accepted": bool(out.fit_info and out.fit_info["accepted"])}
        rows.append(row)
        print(f"{i:4d} IoU {row['iou']:.3f} chamfer {row['chamfer_cm']:.2f} (ICP {row['chamfer_cm_icp']:.2f}) "
              f"mpjpe {row['mpjpe_cm']:.1f} body fit {row['fit_body_s']:.2f} s fit {row['fit_s']:.2f} s", flush=True)
    keys = [k for k in rows[0] if k not in ("index", "category", "accepted")] if rows else []
    summary = {"count": len(rows), "accepted": sum(r["accepted"] for r in rows),
               **{k: float(np.mean([r[k] for r in rows])) for k in keys}}
    print(json.dumps(summary, indent=1))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"body_set": args.body_set, "fit_set": args.fit_set,
                                              "summary": summary, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
