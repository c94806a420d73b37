"""Rigid and similarity alignment of corresponding point sets (Kabsch / Umeyama): the one implementation."""

from __future__ import annotations

import numpy as np


def rigid_transform(src: np.ndarray, dst: np.ndarray, scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares transform with ``dst ~ s * src @ R.T + t`` (R a proper rotation, det +1).

    Args:
        src, dst: (N, 3) corresponding points.
        scale: also fit a uniform scale ``s`` (Umeyama); otherwise ``s = 1``.
    Returns:
        R (3, 3), t (3,), s (float).
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    U, sv, Vt = np.linalg.svd(a.T @ b)  # a.T @ b = U diag(sv) Vt
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    D = np.array([1.0, 1.0, d])
    R = Vt.T @ np.diag(D) @ U.T
    s = float((sv * D).sum() / max((a * a).sum(), 1e-300)) if scale else 1.0
    return R, md - s * R @ ms, s


def align_points(src: np.ndarray, dst: np.ndarray, scale: bool = False) -> np.ndarray:
    """``src`` (N, 3) moved onto ``dst`` (N, 3) by the best rigid (or, with ``scale``, similarity) transform."""
    R, t, s = rigid_transform(src, dst, scale=scale)
    return s * np.asarray(src, dtype=np.float64) @ R.T + t
