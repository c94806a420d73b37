"""Evaluate the fit-to-image stage (``mgt.fitting.image_fit``) on a generated split (prints figures; not a test).

For each sample: the network's output from the body estimate, then the fit against the rendered person mask.
Reports silhouette IoU before / after, GT->prediction (P2S) and prediction->GT distances and Chamfer without and
with ICP, the 4-view normal error, per garment, and the time per fit.

Usage: python scripts/eval_fit.py data/synth --split test --count 200 [--weights W.pt] [--out results.json]
       [--set key=value ...] (ImageFitConfig overrides, e.g. smooth_weight=10)
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch


def _metrics(pred, gt, faces, quick: bool = False) -> dict:
    from mgt.evaluation.metrics import evaluate_mesh, icp_align, surface_distances

    if quick:  # tuning: the shape after ICP only, without the normal renders
        aligned, _, _ = icp_align(pred, gt, faces, count=2000, init="centroid")
        g2p, p2g = (100 * d for d in surface_distances(aligned, gt, faces, count=3000))
        r2p, p2r = (100 * d for d in surface_distances(pred, gt, faces, count=3000))  # the placement, no ICP
        return {"gt_to_pred_cm_icp": g2p, "pred_to_gt_cm_icp": p2g, "chamfer_cm_icp": 0.5 * (g2p + p2g),
                "gt_to_pred_cm": r2p, "pred_to_gt_cm": p2r, "chamfer_cm": 0.5 * (r2p + p2r)}
    out = {}
    for suffix, align in (("", False), ("_icp", True)):
        m = evaluate_mesh(pred, gt, faces, align=align, count=5000)
        out["gt_to_pred_cm" + suffix] = m["p2s_cm"]
        out["pred_to_gt_cm" + suffix] = m["s2p_cm"]
        out["chamfer_cm" + suffix] = m["chamfer_cm"]
        out["normal_deg" + suffix] = m["normal_deg"]
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("data")
    p.add_argument("--split", default="test")
    p.add_argument("--count", type=int, default=40)
    p.add_argument("--start", type=int, default=0)
    p.add_argument("--weights", default=None, help="default: the shipped weights")
    p.add_argument("--out", default=None, help="write per-sample results and the summary as JSON")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="ImageFitConfig overrides")
    p.add_argument("--keypoints", action="store_true", help="also fit the projected GT joints (3 px noise)")
    p.add_argument("--quick", action="store_true", help="only IoU and the after-ICP distances (for tuning)")
    args = p.parse_args()

    from mgt.checkpoints import DEFAULT_WEIGHTS, model_from_checkpoint
    from mgt.config import apply_overrides, from_dict, to_dict
    from mgt.data.dataset import ShardDataset
    from mgt.fitting.image_fit import ImageFitConfig, fit_to_image, template_fit_operators
    from mgt.model import model_inputs
    from mgt.render.camera import Camera

    cfg = from_dict(ImageFitConfig, apply_overrides(to_dict(ImageFitConfig()), args.set))
    model = model_from_checkpoint(args.weights or DEFAULT_WEIGHTS)
    from mgt.body import get_body_model

    body = get_body_model("anny")
    faces = body.faces
    ops = template_fit_operators(body, model.cfg.ratios, cfg)
    regressor = body.keypoint_regressor() if args.keypoints else None
    ds = ShardDataset(args.data, args.split)
    rows = []
    rng = np.random.default_rng(0)
    for i in range(args.start, min(len(ds), args.start + args.count)):
        s = ds.raw(i)
        batch = torch.utils.data.default_collate([ds[i]])
        with torch.no_grad():
            pred = model(**model_inputs(batch))["vertices"][-1][0].double().numpy()
        gt = s["gt_vertices"].astype(np.float64)
        h, w = s["image"].shape[:2]
        cam = Camera(K=s["K"], R=s["R"], t=s["t"], width=w, height=h)
        kp = None
        if args.keypoints:
            from mesh_ops.projection import project

            j = regressor @ s["gt_body_vertices"].astype(np.float64)
            uv, _ = project(j, cam.K, cam.R, cam.t)
            kp = np.c_[uv + rng.normal(0, 3.0, uv.shape), np.ones(17)]
        t0 = time.perf_counter()
        fitted, rep = fit_to_image(pred, faces, cam, s["mask"] > 0, ops, keypoints=kp, regressor=regressor, cfg=cfg)
        dt = time.perf_counter() - t0
        row = {"index": i, "garments": s["meta"]["outfit"]["garments"], "accepted": rep["accepted"],
               "reason": rep.get("reason"), "checks": {k: v for k, v in rep.get("checks", {}).items() if k != "failed"},
               "iou_before": rep["iou_before"], "iou_after": rep["iou_after"], "seconds": dt,
               "network": _metrics(pred, gt, faces, args.quick), "fitted": _metrics(fitted, gt, faces, args.quick),
               "estimate": None if args.quick else _metrics(s["est_body_vertices"].astype(np.float64), gt, faces)}
        rows.append(row)
        print(f"{i:4d} IoU {rep['iou_before']:.3f} -> {rep['iou_after']:.3f}  GT->pred ICP "
              f"{row['network']['gt_to_pred_cm_icp']:.2f} -> {row['fitted']['gt_to_pred_cm_icp']:.2f}  pred->GT ICP "
              f"{row['network']['pred_to_gt_cm_icp']:.2f} -> {row['fitted']['pred_to_gt_cm_icp']:.2f}  "
              f"{dt:.2f} s", flush=True)
    summary = summarize(rows)
    print(json.dumps(summary, indent=1))
    if args.out:
        Path(args.out).write_text(json.dumps({"config": to_dict(cfg), "summary": summary, "rows": rows}, indent=1))


def summarize(rows: list) -> dict:
    keys = list(rows[0]["network"])
    out = {"count": len(rows), "accepted": int(sum(r["accepted"] for r in rows)),
           "iou_before": float(np.mean([r["iou_before"] for r in rows])),
           "iou_after": float(np.mean([r["iou_after"] for r in rows])),
           "seconds_mean": float(np.mean([r["seconds"] for r in rows]))}
    for stage in ("estimate", "network", "fitted"):
        if rows[0][stage] is not None:
            out[stage] = {k: float(np.mean([r[stage][k] for r in rows])) for k in keys}
    out["fitted_over_network"] = {k: out["fitted"][k] / out["network"][k] for k in keys}
    # per sample: the fit's error at most the network's (the "never worse" figure), with and without ICP
    out["not_worse_share"] = {k: float(np.mean([r["fitted"][k] <= r["network"][k] + 1e-9 for r in rows]))
                              for k in keys if k.startswith("chamfer")}
    out["refused"] = sorted({r["reason"].split(";")[0].split(" (")[0] for r in rows if r.get("reason")})
    garments = sorted({g for r in rows for g in r["garments"]})
    out["per_garment"] = {}
    for g in garments:
        sel = [r for r in rows if g in r["garments"]]
        out["per_garment"][g] = {"count": len(sel), **{
            f"{stage}_{k}": float(np.mean([r[stage][k] for r in sel]))
            for stage in ("network", "fitted") for k in ("gt_to_pred_cm_icp", "pred_to_gt_cm_icp", "chamfer_cm_icp")}}
    return out


if __name__ == "__main__":
    main()
