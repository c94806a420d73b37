"""Fit-to-image configurations side by side on the same network outputs (prints figures; not a test).

    python scripts/compare_fit_configs.py data/synth --count 40 [--start 0] [--split test] \
        --config legacy: --config new: [--config d10:depth_sigma_rel=0.1] [--keypoints] [--out rows.json]

Each ``--config NAME:KEY=VALUE,...`` is an ``ImageFitConfig`` with those overrides (``new:`` = the defaults;
``legacy:`` alone is a shorthand for the fit before 2026-12-23: the silhouette moves the depth, only the IoU and the
translation are checked, no stretch term, feet free, keypoint weight 0.5, limb turns in 3D). Per sample the
network's output from the body estimate is fitted to the render's GT mask with every configuration
(``--keypoints``: also to the projected GT joints with 3 px noise), and per configuration the script prints the mean
Chamfer without and after ICP (cm, 3000 seeded surface samples), the share of samples whose Chamfer without ICP is
worse than the network's, the after-ICP gain over the network, the accepted share and the share with over 0.1 % of
faces stretched over 3x. The rows of ``--out`` also hold, per configuration, the height mismatch at the start and
its gate, the IoU before / after, the translation, and where the result's centroid lies against the GT's (``place``:
cm along the optical axis, signed, and across it; ``network_place`` the same for the network's output): which of
depth and lateral placement a fit changed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

LEGACY = ("keep_depth=false,max_depth_change_rel=1000000000.0,scale_range=[0.000001,1000000.0],max_stretched_share=1.0,"
          "max_keypoint_worsening_px=1000000000.0,stretch_weight=0.0,exclude=[face,hand],keypoint_weight=0.5,"
          "pose_in_plane=false")


def _config(text: str):
    from mgt.config import apply_overrides, from_dict, to_dict
    from mgt.fitting.image_fit import ImageFitConfig

    name, _, items = text.partition(":")
    if name == "legacy" and not items:
        items = LEGACY
    # split on commas outside brackets
    parts, depth, cur = [], 0, ""
    for ch in items:
        depth += (ch == "[") - (ch == "]")
        if ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    if cur:
        parts.append(cur)
    return name, from_dict(ImageFitConfig, apply_overrides(to_dict(ImageFitConfig()), parts))


def _figures(pred, gt, faces) -> tuple[float, float]:
    from mgt.evaluation.metrics import icp_align, surface_distances

    aligned, _, _ = icp_align(pred, gt, faces, count=2000, init="centroid")
    g, p = (100 * d for d in surface_distances(aligned, gt, faces, count=3000))
    g0, p0 = (100 * d for d in surface_distances(pred, gt, faces, count=3000))
    return 0.5 * (g0 + p0), 0.5 * (g + p)


def _placement(pred, gt, axis) -> dict:
    """Centroid offset of ``pred`` from ``gt`` (cm): along the optical ``axis`` (signed) and across it."""
    d = 100 * (pred.mean(0) - gt.mean(0))
    along = float(d @ axis)
    return {"along_cm": along, "across_cm": float(np.linalg.norm(d - along * axis))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data")
    ap.add_argument("--split", default="test")
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--count", type=int, default=20)
    ap.add_argument("--config", action="append", required=True, metavar="NAME:KEY=VALUE,...")
    ap.add_argument("--keypoints", action="store_true", help="also fit the projected GT joints (3 px noise)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=None, help="per-sample rows as JSON")
    args = ap.parse_args()

    from mesh_ops.projection import project
    from mgt.body import get_body_model
    from mgt.checkpoints import DEFAULT_WEIGHTS, model_from_checkpoint
    from mgt.data.dataset import ShardDataset
    from mgt.fitting.image_fit import fit_to_image, template_fit_operators
    from mgt.model import model_inputs
    from mgt.render.camera import Camera

    torch.set_num_threads(args.threads)
    configs = dict(_config(c) for c in args.config)
    model = model_from_checkpoint(DEFAULT_WEIGHTS)
    body = get_body_model("anny")
    faces, regressor = body.faces, body.keypoint_regressor()
    ops = {k: template_fit_operators(body, model.cfg.ratios, c) for k, c in configs.items()}
    ds = ShardDataset(args.data, args.split)
    rows = []
    for i in range(args.start, min(len(ds), args.start + args.count)):
        s = ds.raw(i)
        with torch.no_grad():
            pred = model(**model_inputs(torch.utils.data.default_collate([ds[i]])))["vertices"][-1][0].double().numpy()
        gt = s["gt_vertices"].astype(np.float64)
        h, w = s["image"].shape[:2]
        cam = Camera(K=s["K"], R=s["R"], t=s["t"], width=w, height=h)
        kp = None
        if args.keypoints:
            uv, _ = project(regressor @ s["gt_body_vertices"].astype(np.float64), cam.K, cam.R, cam.t)
            kp = np.c_[uv + np.random.default_rng(i).normal(0, 3.0, uv.shape), np.ones(17)]
        axis = np.asarray(cam.R, dtype=np.float64)[2]  # the optical axis, world coordinates
        row = {"index": i, "network": _figures(pred, gt, faces), "network_place": _placement(pred, gt, axis)}
        for k, c in configs.items():
            fitted, rep = fit_to_image(pred, faces, cam, s["mask"] > 0, ops[k], cfg=c, keypoints=kp,
                                       regressor=regressor if kp is not None else None)
            checks = rep.get("checks") or {}
            row[k] = {"chamfer": (f := _figures(fitted, gt, faces))[0], "chamfer_icp": f[1],
                      "accepted": rep["accepted"], "reason": rep.get("reason"),
                      "stretched_share": checks.get("stretched_share", 0.0),
                      "depth_change_m": checks.get("depth_change_m"),
                      "height_start": checks.get("height_ratio_start"), "height_gate": checks.get("height_gate"),
                      "iou": [rep.get("iou_before"), rep.get("iou_fitted")],
                      "translation_m": rep.get("translation_m"), "place": _placement(fitted, gt, axis)}
        rows.append(row)
        print(json.dumps(row), flush=True)
    net = np.array([r["network"] for r in rows])
    print(f"{'network':10s} chamfer {net[:, 0].mean():.2f}  after ICP {net[:, 1].mean():.3f}  ({len(rows)} samples)")
    for k in configs:
        ch = np.array([r[k]["chamfer"] for r in rows])
        icp = np.array([r[k]["chamfer_icp"] for r in rows])
        st = np.array([r[k]["stretched_share"] for r in rows])
        print(f"{k:10s} chamfer {ch.mean():.2f}  after ICP {icp.mean():.3f}  worse than the network without ICP "
              f"{np.mean(ch > net[:, 0] + 1e-9):.0%}  after-ICP gain {1 - icp.mean() / net[:, 1].mean():.1%}  "
              f"accepted {np.mean([r[k]['accepted'] for r in rows]):.0%}  stretched > 0.1 %: {np.mean(st > 1e-3):.0%}")
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
