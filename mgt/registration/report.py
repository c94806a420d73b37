"""Quality report of a registration: distances both ways, the scan not reached, stretched faces, one verdict.

Thresholds (the issue's acceptance lines): the scan is *reached* where a sample lies within ``REACH_M`` (1.5 cm)
of the registered surface; a face is *stretched* when one of its edges is longer than ``STRETCH`` (3x) its length
on the fitted body. The verdict is "good" when at least 99 % of the scan is reached and at most 0.5 % of the faces
are stretched, "usable" at 95 % / 2 %, "poor" otherwise.
"""

from __future__ import annotations

import numpy as np

REACH_M = 0.015
STRETCH = 3.0
GOOD = (0.99, 0.005)
USABLE = (0.95, 0.02)


def _mesh_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    import igl

    d2, _, _ = igl.point_mesh_squared_distance(np.ascontiguousarray(points, dtype=np.float64),
                                               np.ascontiguousarray(vertices, dtype=np.float64),
                                               np.ascontiguousarray(faces, dtype=np.int64))
    return np.sqrt(np.maximum(d2, 0.0))


def quality(result: np.ndarray, faces: np.ndarray, scan_points: np.ndarray, scan_vertices: np.ndarray,
            scan_faces: np.ndarray, reference: np.ndarray) -> dict:
    """Figures of a registration.

    Args:
        result: (n, 3) registered vertices (template topology); faces: (m, 3) template faces.
        scan_points: (k, 3) scan surface samples; scan_vertices / scan_faces: the scan mesh.
        reference: (n, 3) the fitted body (the stretch reference).
    Returns:
        dict of floats: ``scan_to_result_mean_cm``, ``scan_to_result_p95_cm``, ``result_to_scan_mean_cm``,
        ``result_to_scan_p95_cm``, ``chamfer_cm``, ``scan_reached`` (share within REACH_M), ``scan_not_reached``,
        ``stretched_faces`` (share of faces with an edge over STRETCH x), ``max_edge_stretch``.
    """
    from mgt.fitting.quality import edge_stretch, stretched_face_share

    d_sr = _mesh_distance(scan_points, result, faces)
    d_rs = _mesh_distance(result, scan_vertices, scan_faces)
    stretch, _ = edge_stretch(reference, result, faces)
    reached = float((d_sr <= REACH_M).mean())
    return {
        "scan_to_result_mean_cm": float(100 * d_sr.mean()),
        "scan_to_result_p95_cm": float(100 * np.percentile(d_sr, 95)),
        "result_to_scan_mean_cm": float(100 * d_rs.mean()),
        "result_to_scan_p95_cm": float(100 * np.percentile(d_rs, 95)),
        "chamfer_cm": float(50 * (d_sr.mean() + d_rs.mean())),
        "scan_reached": reached,
        "scan_not_reached": 1.0 - reached,
        "stretched_faces": stretched_face_share(reference, result, faces, ratio=STRETCH),
        "max_edge_stretch": float(np.max(stretch[np.isfinite(stretch)])) if np.isfinite(stretch).any() else 0.0,
    }


def verdict(figures: dict) -> str:
    """"good", "usable" or "poor" from ``quality``'s figures (thresholds in the module docstring)."""
    r, s = figures["scan_reached"], figures["stretched_faces"]
    if r >= GOOD[0] and s <= GOOD[1]:
        return "good"
    if r >= USABLE[0] and s <= USABLE[1]:
        return "usable"
    return "poor"


def build_report(figures: dict, clean_info: dict, fit_info: dict, warnings: list, seconds: dict) -> dict:
    """The JSON report: figures, verdict, the cleaning and body-fit figures, warnings, timings."""
    warnings = list(warnings)
    if figures["scan_reached"] < GOOD[0]:
        warnings.append(f"{100 * figures['scan_not_reached']:.1f} % of the scan lies more than "
                        f"{100 * REACH_M:.1f} cm from the registered mesh (not reached)")
    if figures["stretched_faces"] > GOOD[1]:
        warnings.append(f"{100 * figures['stretched_faces']:.2f} % of the faces are stretched more than {STRETCH:g}x")
    return {"verdict": verdict(figures), "quality": figures, "scan": clean_info, "body_fit": fit_info,
            "warnings": warnings, "seconds": seconds,
            "thresholds": {"reach_m": REACH_M, "stretch": STRETCH, "good": GOOD, "usable": USABLE}}
