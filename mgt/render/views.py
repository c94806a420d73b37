"""Quick looks at meshes: headlight-shaded renders for previews, demos and overlays."""

from __future__ import annotations

import numpy as np


def headlight_image(vertices: np.ndarray, faces: np.ndarray, camera, vertex_colors: np.ndarray | None = None,
                    base=(0.75, 0.8, 0.9), background=(1.0, 1.0, 1.0)) -> np.ndarray:
    """Mesh seen from ``camera`` with a light at the camera: (H, W, 3) uint8.

    Args:
        vertices: (n, 3) world; faces: (m, 3); camera: ``mgt.render.camera.Camera``.
        vertex_colors: optional (n, 3) in [0, 1] interpolated over the faces; default a flat ``base`` colour.
        background: RGB in [0, 1] where no surface is hit.
    """
    from mgt.render.raycast import render

    shot = render(np.asarray(vertices, dtype=np.float64), faces, camera, supersample=1)
    shade = np.clip(0.15 + 0.85 * -shot.normal[..., 2], 0.0, 1.0)[..., None]  # camera looks along +z
    if vertex_colors is None:
        albedo = np.broadcast_to(np.asarray(base, dtype=np.float64), shot.normal.shape)
    else:
        fid = np.maximum(shot.face_id, 0)
        corner = np.asarray(vertex_colors, dtype=np.float64)[np.asarray(faces)[fid]]  # (H, W, 3, 3)
        albedo = np.einsum("hwk,hwkc->hwc", shot.bary.astype(np.float64), corner)
    img = np.where(shot.mask[..., None], albedo * shade, np.asarray(background, dtype=np.float64))
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
