"""Small analytic meshes for the tests: a closed tube, its twists and bends."""

from __future__ import annotations

import cv2
import numpy as np


def closed_tube(length: float = 1.0, radius: float = 0.01, rings: int = 161, around: int = 12):
    """Capped cylinder along +z from z=0 to z=length; vertex 0 is the centre of the z=0 cap.

    Returns:
        (vertices (n, 3), faces (m, 3)), outward-facing triangles.
    """
    a = 2 * np.pi * np.arange(around) / around
    z = np.linspace(0.0, length, rings)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)
    side = np.concatenate([np.column_stack([ring, np.full(around, zz)]) for zz in z])
    verts = np.vstack([[0.0, 0.0, 0.0], side, [0.0, 0.0, length]])
    top = len(verts) - 1
    faces = []
    for r in range(rings - 1):
        for k in range(around):
            a0 = 1 + r * around + k
            a1 = 1 + r * around + (k + 1) % around
            b0, b1 = a0 + around, a1 + around
            faces += [[a0, a1, b1], [a0, b1, b0]]
    for k in range(around):
        faces.append([0, 1 + (k + 1) % around, 1 + k])
        base = 1 + (rings - 1) * around
        faces.append([top, base + k, base + (k + 1) % around])
    return verts, np.array(faces, dtype=np.int64)


def twist(verts: np.ndarray, total: float, length: float = 1.0) -> np.ndarray:
    """Rotate each cross-section about z by ``total * z / length``."""
    phi = total * verts[:, 2] / length
    c, s = np.cos(phi), np.sin(phi)
    out = verts.copy()
    out[:, 0] = c * verts[:, 0] - s * verts[:, 1]
    out[:, 1] = s * verts[:, 0] + c * verts[:, 1]
    return out


def bend(verts: np.ndarray, total: float, length: float = 1.0) -> np.ndarray:
    """Bend the tube's axis into a circular arc of angle ``total`` in the x-z plane (lengths kept)."""
    radius = length / total
    theta = verts[:, 2] / radius
    rr = radius - verts[:, 0]
    out = verts.copy()
    out[:, 0] = radius - rr * np.cos(theta)
    out[:, 2] = rr * np.sin(theta)
    return out


def fillpoly_silhouette(camera, V, F, factor):
    """Independent silhouette: every projected triangle filled with cv2.fillPoly on a grid ``factor`` times finer.

    ``factor`` is odd, so that pixel centre j maps to the fine pixel ``factor * j + (factor - 1) / 2``, which is
    read back (fillPoly rounds vertices to its grid and fills inclusively, i.e. it dilates by half a fine pixel).
    """
    uv, z = camera.project(V)
    assert (z > 0).all()
    fine = np.zeros((camera.height * factor, camera.width * factor), np.uint8)
    pts = np.round((uv * factor + (factor - 1) / 2) * 256).astype(np.int32)[F]  # 8 fractional bits
    for tri in pts:
        cv2.fillPoly(fine, [tri], 1, lineType=cv2.LINE_8, shift=8)
    c = (factor - 1) // 2
    return fine[c::factor, c::factor].astype(bool)
