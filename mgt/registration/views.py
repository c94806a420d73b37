"""Which way a scan faces (and whether it stands upright), from renders of it put through the built-in detector.

The scan (registration frame, +Z up) is rendered by our CPU ray caster from ``n_views`` horizontal directions
around it (``mgt.render.raycast``) and each render goes through BlazePose (``mgt.detect``). A person seen from
the front has their left shoulder and hip on the image's right: the view where that left-right spread is largest
faces the person. Their head above their hips in that render says the scan is upright; below, upside down.
"""

from __future__ import annotations

import math

import numpy as np

COCO_L = (5, 11)  # left shoulder, left hip (COCO-17)
COCO_R = (6, 12)
COCO_NOSE, COCO_HIPS = 0, (11, 12)
_DETECTOR = None  # one detector per process (its models load once)
# BlazePose landmarks beyond COCO-17 that are triangulated as well (the hands' and feet's turn):
# pinky / index first knuckles, thumb second knuckle (L, R each), heels, foot tips (``EXTRA_NAMES``)
EXTRA33 = (17, 18, 19, 20, 21, 22, 29, 30, 31, 32)
EXTRA_NAMES = ("left_pinky", "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb", "left_heel",
               "right_heel", "left_foot_index", "right_foot_index")


def look_camera(points: np.ndarray, azimuth: float, size: int = 256, fov_deg: float = 40.0):
    """A camera looking horizontally at ``points`` (k, 3) (+Z up) from azimuth ``azimuth`` (radians, 0 = from -Y
    toward +Y), framed to fill the image."""
    from mgt.render.camera import focal_from_fov, frame_camera

    forward = np.array([math.sin(azimuth), math.cos(azimuth), 0.0])  # azimuth 0: camera at -Y looking along +Y
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R = np.stack([right, down, forward])
    return frame_camera(points, R, focal_from_fov(fov_deg, size), size, size, box=(0.1, 0.05, 0.9, 0.95))


def facing_from_renders(vertices: np.ndarray, faces: np.ndarray, n_views: int = 8, size: int = 256,
                        detector=None) -> dict:
    """Estimate the scan's facing and up sign.

    Args:
        vertices: (n, 3) scan vertices (metres, +Z up); faces: (m, 3).
        n_views: renders around the scan; size: their side in pixels; detector: a ``PoseDetector`` to reuse.
    Returns:
        dict: ``yaw`` (radians: the body model's yaw, Anny facing -Y at 0, that faces the same way) or None when
        no view showed a person, ``upright`` (bool or None), ``confidence`` (the best view's mean keypoint
        confidence), ``views`` (per view: azimuth, spread, confidence), ``best`` (the best view: camera, mask,
        person), ``good`` (every view that showed a person facing it, best first, same keys + azimuth, spread),
        ``keypoints3d`` / ``keypoint_conf`` (``triangulate``: (27, 3) / (27,): COCO-17, then ``EXTRA_NAMES``).
    """
    from mgt.detect import PoseDetector, detect_people
    from mgt.detect.formats import coco17, keypoint_confidence
    from mgt.render.raycast import render

    global _DETECTOR
    if detector is None:
        if _DETECTOR is None:
            _DETECTOR = PoseDetector(threads=1)
        detector = _DETECTOR
    import trimesh

    from mgt.render.lighting import constant_sh, directional_sh

    # a smoothed copy for the renders: a scan's noise makes the shading speckled, which the detector dislikes
    smooth = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces), process=False)
    trimesh.smoothing.filter_taubin(smooth, iterations=10)
    sv = np.asarray(smooth.vertices)
    views, shots = [], []
    for k in range(n_views):
        az = 2 * math.pi * k / n_views
        cam = look_camera(vertices, az, size)
        # a light from the camera (and above): every view is lit from the front
        sh = constant_sh(0.4) + directional_sh(-cam.R[2] + np.array([0.0, 0.0, 0.6]), 0.7, softness=0.05)
        shot = render(sv, faces, cam, sh=sh, supersample=1, background=np.full((size, size, 3), 0.35))
        shots.append((cam, shot.mask, None, None))
        try:
            people = detect_people(shot.rgb, detector, max_people=1)
        except ValueError:
            people = []
        if not people:
            views.append({"azimuth": az, "spread": 0.0, "confidence": 0.0, "upright": None})
            continue
        kp = coco17(people[0])  # (17, 3) u, v, confidence
        extra = np.concatenate([people[0].landmarks[list(EXTRA33), :2],
                                keypoint_confidence(people[0])[list(EXTRA33), None]], axis=1)  # (10, 3)
        shots[-1] = (cam, shot.mask, people[0], np.concatenate([kp, extra]))
        conf = float(kp[list(COCO_L + COCO_R), 2].mean())
        spread = float(np.mean([kp[i, 0] - kp[j, 0] for i, j in zip(COCO_L, COCO_R, strict=True)])) / size
        head_v = kp[COCO_NOSE, 1]
        hip_v = kp[list(COCO_HIPS), 1].mean()
        views.append({"azimuth": az, "spread": spread * conf, "confidence": conf, "upright": bool(head_v < hip_v)})
    best = max(views, key=lambda v: v["spread"])
    if best["spread"] <= 0.01:
        return {"yaw": None, "upright": None, "confidence": 0.0, "views": views, "best": None, "good": []}
    # the camera at azimuth az sits at -forward; the person faces it: front = -forward(az)
    # the spread goes as the cosine of the angle between the view and the person's front: its first Fourier
    # component over the views gives the facing between them
    sp = np.array([v["spread"] for v in views])
    azs = np.array([v["azimuth"] for v in views])
    az = math.atan2(float((sp * np.sin(azs)).sum()), float((sp * np.cos(azs)).sum()))
    front = -np.array([math.sin(az), math.cos(az)])
    # Anny at yaw 0 faces -Y: front(yaw) = Rz(yaw) (0, -1) = (sin yaw, -cos yaw)
    yaw = math.atan2(front[0], -front[1])
    cam, mask, person, _ = shots[views.index(best)]
    ranked = sorted((k for k, v in enumerate(views) if v["spread"] > 0.01), key=lambda k: -views[k]["spread"])
    good = [{"camera": shots[k][0], "mask": shots[k][1], "person": shots[k][2], "azimuth": views[k]["azimuth"],
             "spread": views[k]["spread"]} for k in ranked]
    kp3d, kp_conf = triangulate([s[0] for s in shots if s[3] is not None], [s[3] for s in shots if s[3] is not None],
                                size)
    return {"yaw": yaw, "upright": best["upright"], "confidence": best["confidence"], "views": views,
            "best": {"camera": cam, "mask": mask, "person": person}, "good": good, "keypoints3d": kp3d,
            "keypoint_conf": kp_conf}


def triangulate(cameras: list, keypoints: list, size: int, min_conf: float = 0.5,
                max_err: float = 0.04) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints (COCO-17, and any more rows) in 3D from several views: confidence-weighted DLT, then again without
    the views whose reprojection error exceeds ``max_err`` x the image side (a left / right swap, a wrong limb).

    Args:
        cameras: k ``Camera``; keypoints: k (J, 3) arrays (u, v, confidence), J >= 17; size: the image side (pixels).
    Returns:
        ((J, 3) world points, (J,) confidence: the mean detector confidence of the views kept times the share of
        views kept; 0 where fewer than two views agree).
    """
    J = len(keypoints[0]) if keypoints else 17
    out = np.zeros((J, 3))
    conf = np.zeros(J)
    if len(cameras) < 2:
        return out, conf
    P = [c.K @ np.concatenate([c.R, c.t[:, None]], axis=1) for c in cameras]  # (3, 4) each

    def solve(j, use):
        rows = []
        for k in use:
            u, v, w = keypoints[k][j]
            rows += [w * (u * P[k][2] - P[k][0]), w * (v * P[k][2] - P[k][1])]
        x = np.linalg.svd(np.asarray(rows))[2][-1]
        return x[:3] / x[3] if abs(x[3]) > 1e-12 else None

    for j in range(J):
        use = [k for k in range(len(cameras)) if keypoints[k][j, 2] >= min_conf]
        X = None
        while len(use) >= 2:
            X = solve(j, use)
            if X is None:
                break
            err = [np.linalg.norm(cameras[k].project(X[None])[0][0] - keypoints[k][j, :2]) / size for k in use]
            if max(err) <= max_err:
                break
            use = [k for k in use if k != use[int(np.argmax(err))]]  # drop the worst view, solve again
            X = None
        if X is not None:
            out[j] = X
            conf[j] = float(np.mean([keypoints[k][j, 2] for k in use])) * len(use) / len(cameras)
    return out, conf


def body_from_view(best: dict, body) -> tuple:
    """The keypoint body fit (``mgt.fitting.fit_body``: 2D keypoints, world landmarks, mask) of the best view of
    ``facing_from_renders``: (BodyParams in the scan's registration frame, info) or (None, {"error": ...})."""
    from mgt.detect.formats import coco17_world, fit_keypoints
    from mgt.fitting.config import FitConfig
    from mgt.fitting.fit import fit_body

    person = best["person"]
    try:
        params, info = fit_body(fit_keypoints(person), best["camera"], body, mask=best["mask"],
                                cfg=FitConfig(refine_silhouette=False), world=coco17_world(person), name="scan render")
    except ValueError as exc:
        return None, {"error": str(exc)}
    return params, {"reprojection_px": float(info["reprojection_px"])}
