"""``register(scan)``: the whole registration of a clothed scan to the template topology, with its report.

Stages: ``clean`` (read, keep the person, metres, +Z up) -> ``body_fit`` (pose + phenotype by robust two-way
point-to-surface distances) -> ``nonrigid`` (Laplacian / ARAP-regularized offsets, coarse to fine) -> ``report``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from mgt.body import BodyParams
from mgt.registration.body_fit import BodyFitConfig, fit_body_to_scan
from mgt.registration.clean import CleanScan, ScanError, clean_scan, load_scan
from mgt.registration.nonrigid import NonrigidConfig, ScanSurface, register_nonrigid
from mgt.registration.report import build_report, quality


@dataclass
class RegisterConfig:
    """Settings of ``register`` (defaults: the acceptance runs)."""

    body_model: str = "anny"
    samples: int = 20000  # scan surface samples (scan -> template term, report)
    fit_samples: int = 8000  # of them, used by the body fit's KD-tree
    body_fit: BodyFitConfig = field(default_factory=BodyFitConfig)
    nonrigid: NonrigidConfig = field(default_factory=NonrigidConfig)
    seed: int = 0
    use_detector: bool = True  # facing and up sign from renders through the built-in detector
    use_keypoints3d: bool = True  # and keypoints triangulated from those renders as a term of the body fit
    axis_ratio: float = 0.7  # a detected up axis competes with a horizontal axis at least this long (x its height)
    orientation_fits: int = 3  # candidate up directions that get a body fit: clean's own, then the others as ranked
    #                            by the renders
    keypoint_starts: int = 2  # keypoint fits of the best views (by facing spread) as body-fit starts, per direction
    reject_ratio: float = 1.3  # a direction whose best start scores over this x an earlier one's best is dropped


@dataclass
class RegistrationResult:
    """A registered scan.

    Attributes:
        vertices: (n, 3) float64 registered vertices in the template topology, registration frame (metres, +Z up).
        faces: (m, 3) int64 template faces.
        params: BodyParams (batch 1) of the fitted body, registration frame.
        body_vertices: (n, 3) the fitted body.
        scan: the CleanScan (its ``to_file_frame`` maps results back to the file's frame and unit).
        report: the JSON report (``mgt.registration.report.build_report``).
    """

    vertices: np.ndarray
    faces: np.ndarray
    params: BodyParams
    body_vertices: np.ndarray
    scan: CleanScan
    report: dict

    def vertices_in(self, frame: str = "metres") -> np.ndarray:
        """The registered vertices in the scan file's axes: ``"metres"`` (file axes, metres) or ``"file"`` (file
        axes and unit)."""
        if frame == "file":
            return self.scan.to_file_frame(self.vertices)
        return self.vertices @ self.scan.rotation

    def params_in_file_axes(self) -> BodyParams:
        """The fitted body's parameters with orientation and translation in the scan file's axes (metres)."""
        from scipy.spatial.transform import Rotation

        rt = Rotation.from_matrix(self.scan.rotation.T)
        orient = (rt * Rotation.from_rotvec(self.params.global_orient[0].numpy())).as_rotvec()
        trans = self.scan.rotation.T @ self.params.translation[0].numpy()
        return BodyParams(phenotype=self.params.phenotype.clone(), bone_rotations=self.params.bone_rotations.clone(),
                          global_orient=torch.from_numpy(orient)[None], translation=torch.from_numpy(trans)[None])


def _rigid_mask(body) -> np.ndarray:
    regions = body.regions()
    mask = np.zeros(body.n_vertices, bool)
    for key in ("head", "hand"):
        if key in regions:
            mask |= regions[key]
    # the scalp and the back of the head carry hair: only the face is kept near the body
    if "head" in regions:
        v = body.template_vertices
        head = regions["head"]
        front = v[:, 1] < np.median(v[head, 1])  # Anny faces -Y
        mask &= ~head | front
    return mask


_FLIP = np.diag([1.0, -1.0, -1.0])  # half turn about X: the scan upside down
_TO_Z = {"+x": np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]]), "-x": np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]),
         "+y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), "-y": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])}


def _orientation_candidates(vertices: np.ndarray, axis_ratio: float) -> list:
    """Other up directions worth a look, as (label, (3, 3) rotation D taking that direction to +Z): the scan turned
    over, and each horizontal axis (both signs) whose extent is at least ``axis_ratio`` x the height (a crouching or
    sitting scan's longest axis need not be its up axis)."""
    ext = np.ptp(vertices, axis=0)  # (3,)
    out = [("turned over", _FLIP)]
    for a, name in ((0, "x"), (1, "y")):
        if ext[a] >= axis_ratio * ext[2]:
            out += [(f"registration {s}{name}", _TO_Z[s + name]) for s in "+-"]
    return out


def _sureness(facing) -> tuple:
    """How surely the renders show an upright person facing a camera (larger is surer; ranks up directions)."""
    if facing is None:
        return (False, 0.0)
    best = max(facing["views"], key=lambda v: v["spread"])
    return (facing["yaw"] is not None and facing["upright"] is True, best["spread"])


def register(scan, units: str | None = None, up: str | None = None, cfg: RegisterConfig | None = None,
             init: BodyParams | None = None, name: str | None = None, progress: bool = False,
             landmarks=None) -> RegistrationResult:
    """Register a clothed scan to the body template.

    Args:
        scan: a path (OBJ / PLY / GLB ...) or a trimesh.Trimesh.
        units: "m" / "cm" / "mm" or None (detected); up: "x" / "-y" ... or None (detected).
        cfg: RegisterConfig; init: optional BodyParams start in the registration frame (skips the rigid starts).
        name: how messages name the scan; progress: print a tqdm bar over the non-rigid iterations.
        landmarks: optional user keypoints: a JSON file path (``mgt.registration.landmarks``) or a tuple
            ((17, 3) COCO-17 points in the scan file's axes and unit, (17,) confidences); they replace the keypoints
            triangulated from renders in the body fit.
    Returns:
        RegistrationResult. Raises ScanError (a ValueError) for scans that cannot be registered.
    """
    from mgt.body import get_body_model

    cfg = cfg or RegisterConfig()
    t0 = time.perf_counter()
    if isinstance(scan, (str, Path)):
        name = name or str(scan)
        mesh = load_scan(scan)
    else:
        name = name or "scan"
        if not hasattr(scan, "vertices") or not hasattr(scan, "faces"):
            raise ScanError(f"{name}: expected a path or a trimesh.Trimesh, got {type(scan).__name__}")
        mesh = scan
    user_kp = None
    if landmarks is not None:
        if isinstance(landmarks, (str, Path)):
            from mgt.registration.landmarks import read_landmarks

            landmarks = read_landmarks(landmarks)
        pts, conf = (np.asarray(a, dtype=np.float64) for a in landmarks)
        if pts.shape != (17, 3) or conf.shape != (17,) or not (np.isfinite(pts).all() and np.isfinite(conf).all()):
            raise ValueError(f"landmarks: expected finite (17, 3) points and (17,) confidences, got {pts.shape}, "
                             f"{conf.shape}")
    clean = clean_scan(mesh, units=units, up=up, name=name)
    if landmarks is not None:
        user_kp = (clean.scale * pts @ clean.rotation.T, conf)  # registration frame
    t_clean = time.perf_counter()
    body = get_body_model(cfg.body_model)
    surface = ScanSurface(clean.vertices, clean.faces, samples=cfg.samples, seed=cfg.seed)
    k = min(cfg.fit_samples, len(surface.samples))
    detected = clean.info.get("up_source") == "detected"
    cands = [("given" if not detected else "detected", np.eye(3))]
    if init is None and cfg.use_detector and detected:
        # the up axis is a guess: the scan turned over (and, for a compact scan - crouching, sitting - the other
        # axes) compete; the renders rank them, the body fit's two-way score decides
        cands += _orientation_candidates(clean.vertices, cfg.axis_ratio)
    tried = []
    for label, D in cands:
        facing = None
        if init is None and cfg.use_detector:
            from mgt.registration.views import facing_from_renders

            facing = facing_from_renders(clean.vertices @ D.T, clean.faces)
        tried.append({"label": label, "D": D, "facing": facing, "sure": _sureness(facing)})
    # the up direction found by clean (given, or the principal axis) is always fitted; the others in the renders'
    # order (a compact scan's side view can look surer than its upright one)
    tried = tried[:1] + sorted(tried[1:], key=lambda c: c["sure"], reverse=True)
    t_views = time.perf_counter()
    fits, rejected = [], []
    best_start = None
    for cand in tried[: max(1, cfg.orientation_fits)]:
        facing, D = cand["facing"], cand["D"]
        kp_inits, kp_info = [], []
        if facing is not None:
            from mgt.registration.views import body_from_view

            for view in facing["good"][: cfg.keypoint_starts]:
                p, info = body_from_view(view, body)
                kp_info.append(info)
                if p is not None:
                    kp_inits.append(p)
        params, fit_info = fit_body_to_scan(
            surface.samples[:k] @ D.T, surface.sample_normals[:k] @ D.T, body, cfg.body_fit,
            init=[init] if init is not None else kp_inits, seed=cfg.seed, use_starts=init is None,
            keypoints3d=(user_kp[0] @ D.T, user_kp[1]) if user_kp is not None
            else None if facing is None or "keypoints3d" not in facing or not cfg.use_keypoints3d
            else (facing["keypoints3d"], facing["keypoint_conf"]),
            facing=None if facing is None else facing["yaw"],
            allow_flip=facing is None or facing["yaw"] is None,
            reject_above=None if best_start is None else cfg.reject_ratio * best_start)
        if params is None:  # early reject: its starts were clearly worse than an earlier direction's
            rejected.append({"up": cand["label"], "start_score_m": fit_info["start_best_m"]})
            continue
        best_start = fit_info["start_best_m"] if best_start is None else min(best_start, fit_info["start_best_m"])
        if facing is not None:
            fit_info["facing_deg"] = None if facing["yaw"] is None else float(np.degrees(facing["yaw"]))
            fit_info["facing_confidence"] = facing["confidence"]
            fit_info["keypoint_fit"] = kp_info[0] if kp_info else {}
        fits.append((fit_info["score_m"], cand, params, fit_info))
    score, cand, params, fit_info = min(fits, key=lambda f: f[0])
    fit_info["orientations"] = [{"up": f[1]["label"], "score_m": f[0]} for f in fits] + rejected
    fit_info["orientations_rendered"] = len(tried)
    fit_info["keypoints3d"] = "given (--landmarks)" if user_kp is not None else \
        "triangulated from renders" if cfg.use_keypoints3d and cand["facing"] is not None else "none"
    facing = cand["facing"]
    if cand["label"] not in ("detected", "given"):
        D = cand["D"]
        clean.vertices = clean.vertices @ D.T
        clean.rotation = D @ clean.rotation
        row = clean.rotation[2]  # the file direction that became +Z
        a = int(np.argmax(np.abs(row)))
        clean.up = ("+" if row[a] > 0 else "-") + "xyz"[a]
        clean.info["up"] = clean.up
        clean.info["up_source"] = "detected (body fit over turned scans)"
        surface = ScanSurface(clean.vertices, clean.faces, samples=cfg.samples, seed=cfg.seed)
    if facing is not None and facing["yaw"] is None:
        clean.warnings.append("no person found in renders of the scan: every facing was tried (slower, less sure)")
    with torch.no_grad():
        v0 = body.pose(params)[0].numpy()
    t_fit = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(cfg.nonrigid.alphas) * cfg.nonrigid.iters_per_level, desc="register", unit="it")

    def tick(level, it, figs):
        if bar is not None:
            bar.update(1)
            bar.set_postfix(mean_cm=f"{100 * figs['mean_m']:.2f}")

    verts, nr_info = register_nonrigid(v0, body.faces, surface, rigid_mask=_rigid_mask(body), cfg=cfg.nonrigid,
                                       progress=tick)
    if bar is not None:
        bar.close()
    if not np.isfinite(verts).all():
        raise ScanError(f"{name}: the non-rigid registration diverged (NaN); the scan may not be a person")
    t_nr = time.perf_counter()
    figures = quality(verts, body.faces, surface.samples, clean.vertices, clean.faces, v0)
    warnings = list(clean.warnings)
    if fit_info["flipped"]:
        warnings.append("the body fit turned the scan upside down (pass --up to be sure)")
    fit_info = {**fit_info, "phenotype": dict(zip(body.phenotype_labels, params.phenotype[0].tolist(), strict=True))}
    fit_info.pop("starts", None)
    seconds = {"clean": t_clean - t0, "views": t_views - t_clean, "body_fit": t_fit - t_views, "nonrigid": t_nr - t_fit,
               "report": time.perf_counter() - t_nr, "total": time.perf_counter() - t0}
    report = build_report(figures, clean.info, fit_info, warnings, seconds)
    report["nonrigid"] = {"history_cm": [100 * h for h in nr_info["history_m"]]}
    return RegistrationResult(vertices=verts, faces=np.asarray(body.faces, dtype=np.int64), params=params,
                              body_vertices=v0, scan=clean, report=report)


__all__ = ["RegisterConfig", "RegistrationResult", "ScanError", "register"]
