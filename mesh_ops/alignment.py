"""Rigid and similarity alignment of corresponding point sets (Kabsch / Umeyama): the one implementation."""

from __future__ import annotations

import numpy as np

from mesh_ops.checks import check_points


def rigid_transform(src, dst, scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares transform with ``dst ~ s * src @ R.T + t`` (R a proper rotation, det +1).

    Minimises ``sum_i |s R src_i + t - dst_i|^2`` (Kabsch; with ``scale``, Umeyama 1991). Reflections are
    excluded: when the best orthogonal map is a reflection, the singular direction of least weight is flipped.

    Args:
        src, dst: (N, 3) corresponding points, N >= 1 (N >= 3 non-collinear for a unique rotation).
        scale: also fit a uniform scale ``s`` (Umeyama); otherwise ``s = 1``.
    Returns:
        R (3, 3) float64, t (3,) float64, s (float; 1.0 without ``scale``, 0.0 if ``src`` is a single point).
    """
    src = check_points(src, "src", batched=False)
    dst = check_points(dst, "dst", n=len(src), batched=False)
    if len(src) == 0:
        raise ValueError("src: expected at least one point, got shape (0, 3)")
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    U, sv, Vt = np.linalg.svd(a.T @ b)  # a.T @ b = U diag(sv) Vt
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    D = np.array([1.0, 1.0, d])
    R = Vt.T @ np.diag(D) @ U.T
    s = float((sv * D).sum() / max((a * a).sum(), 1e-300)) if scale else 1.0
    return R, md - s * R @ ms, s


def align_points(src, dst, scale: bool = False) -> np.ndarray:
    """``src`` (N, 3) moved onto ``dst`` (N, 3) by the best rigid (or, with ``scale``, similarity) transform.

    Returns:
        (N, 3) float64 ``s * src @ R.T + t`` with ``(R, t, s) = rigid_transform(src, dst, scale)``.
    """
    R, t, s = rigid_transform(src, dst, scale=scale)
    return s * check_points(src, "src", batched=False) @ R.T + t
