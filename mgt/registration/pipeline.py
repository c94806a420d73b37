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


def register(scan, units: str | None = None, up: str | None = None, cfg: RegisterConfig | None = None,
             init: BodyParams | None = None, name: str | None = None, progress: bool = False) -> RegistrationResult:
    """Register a clothed scan to the body template.

    Args:
        scan: a path (OBJ / PLY / GLB ...) or a trimesh.Trimesh.
        units: "m" / "cm" / "mm" or None (detected); up: "x" / "-y" ... or None (detected).
        cfg: RegisterConfig; init: optional BodyParams start in the registration frame (skips the rigid starts).
        name: how messages name the scan; progress: print a tqdm bar over the non-rigid iterations.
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
    clean = clean_scan(mesh, units=units, up=up, name=name)
    t_clean = time.perf_counter()
    body = get_body_model(cfg.body_model)
    facing = None
    if init is None and cfg.use_detector:
        from mgt.registration.views import facing_from_renders

        facing = facing_from_renders(clean.vertices, clean.faces)
        if clean.info.get("up_source") == "detected":
            # the up axis's sign is a guess: look at the scan turned over as well, keep the surer upright view
            flip = np.diag([1.0, -1.0, -1.0])  # half turn about X
            other = facing_from_renders(clean.vertices @ flip.T, clean.faces)

            def sureness(f):
                best = max(f["views"], key=lambda v: v["spread"])
                return (f["yaw"] is not None and f["upright"] is True, best["spread"])

            if sureness(other) > sureness(facing):
                facing = other
                clean.vertices = clean.vertices @ flip.T
                clean.rotation = flip @ clean.rotation
                clean.up = ("-" if clean.up.startswith("+") else "+") + clean.up[1:]
                clean.info["up"] = clean.up
                clean.info["up_source"] = "detected (renders)"
        if facing["yaw"] is None:
            clean.warnings.append("no person found in renders of the scan: every facing was tried (slower, less sure)")
    kp_init, kp_info = None, {}
    if facing is not None and facing.get("best") is not None:
        from mgt.registration.views import body_from_view

        kp_init, kp_info = body_from_view(facing["best"], body)
    t_views = time.perf_counter()
    surface = ScanSurface(clean.vertices, clean.faces, samples=cfg.samples, seed=cfg.seed)
    k = min(cfg.fit_samples, len(surface.samples))
    params, fit_info = fit_body_to_scan(surface.samples[:k], surface.sample_normals[:k], body, cfg.body_fit,
                                        init=init if init is not None else kp_init, seed=cfg.seed,
                                        use_starts=init is None, keypoints3d=None if facing is None or not
                                        cfg.use_keypoints3d else (facing["keypoints3d"], facing["keypoint_conf"]),
                                        facing=None if facing is None else facing["yaw"],
                                        allow_flip=facing is None or facing["yaw"] is None)
    if facing is not None:
        fit_info["facing_deg"] = None if facing["yaw"] is None else float(np.degrees(facing["yaw"]))
        fit_info["facing_confidence"] = facing["confidence"]
        fit_info["keypoint_fit"] = kp_info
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
