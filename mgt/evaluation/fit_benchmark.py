"""Accuracy of the keypoint body fit on synthetic samples (``mgt.fitting``): keypoints, errors, benchmark.

Owns ``synthetic_keypoints`` (detector-like keypoints of a ``mgt.data.generate.synthesize`` sample), ``body_errors``
(MPJPE, PA-MPJPE, vertex and point-to-surface errors against the GT body, mid-hip aligned) and ``benchmark_fit``
(fits against the rest-pose baseline; ``docs/keypoints.md``).
"""

from __future__ import annotations

import numpy as np
import torch

from mesh_ops.alignment import align_points
from mgt.body import get_body_model
from mgt.body.base import BodyModel, BodyParams
from mgt.fitting.fit import FitConfig, body_keypoints, fit_body, keypoint_regressor, project_points
from mgt.fitting.keypoints import N_KEYPOINTS
from mgt.render.camera import Camera


def synthetic_keypoints(body: BodyModel, arrays: dict, rng: np.random.Generator, noise_px: float = 2.0,
                        drop: float = 0.0) -> tuple[np.ndarray, Camera, BodyParams]:
    """Detector-like keypoints of a ``mgt.data.generate.synthesize`` sample.

    The GT body's COCO keypoints projected with the sample's camera, Gaussian noise of ``noise_px`` pixels per
    coordinate, confidences uniform in [0.6, 1], and a fraction ``drop`` of the joints set to confidence 0.

    Returns:
        (keypoints (17, 3), camera, GT ``BodyParams``).
    """
    h, w = arrays["image"].shape[:2]
    camera = Camera(K=arrays["K"], R=arrays["R"], t=arrays["t"], width=w, height=h)
    gt = BodyParams(**{k: torch.as_tensor(arrays["gt_" + k])[None] for k in
                       ("phenotype", "bone_rotations", "global_orient", "translation")})
    with torch.no_grad():
        kp3 = body_keypoints(body, gt)[0].numpy()
    uv = project_points(camera, kp3) + rng.normal(0.0, noise_px, (N_KEYPOINTS, 2))
    conf = rng.uniform(0.6, 1.0, N_KEYPOINTS)
    n_drop = int(round(drop * N_KEYPOINTS))
    if n_drop:
        conf[rng.choice(N_KEYPOINTS, n_drop, replace=False)] = 0.0
    return np.concatenate([uv, conf[:, None]], axis=1), camera, gt


def body_errors(body: BodyModel, pred: BodyParams, gt: BodyParams, p2s_count: int = 5000) -> dict:
    """Errors of a body against the GT body, both translated so that their mid-hips (COCO 11, 12) coincide.

    Returns:
        dict: ``mpjpe_cm`` (mean 3D error of the 17 COCO keypoints), ``pa_mpjpe_cm`` (the same after the best
        similarity transform of the keypoints: pose without the scale / depth ambiguity), ``v2v_cm`` (mean vertex
        error, same vertex order), ``p2s_cm`` (``mgt.evaluation.metrics.p2s``: GT-surface samples to the predicted
        surface).
    """
    from mgt.evaluation.metrics import p2s

    with torch.no_grad():
        vp, vg = body.pose(pred)[0].numpy(), body.pose(gt)[0].numpy()
    w = keypoint_regressor(body)
    kp, kg = w @ vp, w @ vg
    shift = kg[11:13].mean(0) - kp[11:13].mean(0)
    kp, vp = kp + shift, vp + shift
    return {"mpjpe_cm": 100 * float(np.linalg.norm(kp - kg, axis=1).mean()),
            "pa_mpjpe_cm": 100 * float(np.linalg.norm(align_points(kp, kg, scale=True) - kg, axis=1).mean()),
            "v2v_cm": 100 * float(np.linalg.norm(vp - vg, axis=1).mean()),
            "p2s_cm": 100 * p2s(vp, vg, body.faces, count=p2s_count, seed=0)}


def benchmark_fit(count: int = 20, *, seed: int = 0, size: int = 256, noise_px: float = 2.0,
                  cfg: FitConfig | None = None, body_model: BodyModel | None = None, verbose: bool = True) -> dict:
    """Fit ``count`` synthetic samples (``synthesize``, test split) and compare with the rest pose.

    For each sample: rest pose (default phenotype, zero bone rotations, the GT global orientation), the fit with all
    17 keypoints and the fit with 50 % of them dropped (``synthetic_keypoints``, ``noise_px`` noise); errors from
    ``body_errors`` (mid-hip aligned), the reprojection error against the noise-free GT projections (all 17 joints)
    and the time per fit. Returns the means (and the per-sample rows under ``"rows"``).
    """
    from mgt.data.generate import GenerateConfig, synthesize

    body = body_model or get_body_model("anny")
    gcfg = GenerateConfig(width=size, height=size, supersample=1)
    rows = []
    for i in range(int(count)):
        arrays, meta = synthesize(body, gcfg, seed, "test", i)
        rng = np.random.default_rng([seed, i])
        row = {"index": i, "category": meta["category"]}
        for tag, drop in (("all", 0.0), ("drop50", 0.5)):
            kp, camera, gt = synthetic_keypoints(body, arrays, rng, noise_px=noise_px, drop=drop)
            params, info = fit_body(kp, camera, body, cfg=cfg)
            with torch.no_grad():
                clean = project_points(camera, body_keypoints(body, gt)[0].numpy())
                fitted = project_points(camera, body_keypoints(body, params)[0].numpy())
            row[tag] = {**body_errors(body, params, gt), "reprojection_px": float(np.linalg.norm(
                fitted - clean, axis=1).mean()), "seconds": info["seconds"]}
        rest = body.default_params()
        rest.global_orient = gt.global_orient.clone()
        row["rest"] = body_errors(body, rest, gt)
        rows.append(row)
        if verbose:
            print(f"{i:3d} {meta['category']:13s} " + "  ".join(
                f"{k}: mpjpe {row[k]['mpjpe_cm']:5.1f} pa {row[k]['pa_mpjpe_cm']:5.1f} p2s {row[k]['p2s_cm']:4.1f}"
                for k in ("rest", "all", "drop50")))
    summary = {k: {m: float(np.mean([r[k][m] for r in rows])) for m in rows[0][k]} for k in ("rest", "all", "drop50")}
    summary["rows"] = rows
    return summary


__all__ = ["benchmark_fit", "body_errors", "synthetic_keypoints"]
