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


def overlay_image(image: np.ndarray, vertices: np.ndarray, faces: np.ndarray, camera, alpha: float = 0.6,
                  color=(0.75, 0.8, 0.9), max_side: int | None = None) -> np.ndarray:
    """The mesh, headlight-shaded, blended over ``image`` (H, W, 3) uint8 where it covers it.

    ``max_side`` renders (and returns) a copy scaled so its longer side is at most that many pixels
    (videos: keeps the overlay cheap at high resolution). Returns (h, w, 3) uint8.
    """
    import cv2

    from mgt.render.raycast import render

    img = np.asarray(image)
    h, w = img.shape[:2]
    if (h, w) != (camera.height, camera.width):
        raise ValueError(f"image: {w} x {h} pixels, the camera is {camera.width} x {camera.height}")
    if max_side is not None and max(h, w) > max_side:
        camera = camera.resized(max_side)
        img = cv2.resize(img, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
    shot = render(np.asarray(vertices, dtype=np.float64), faces, camera, supersample=1)
    shade = np.clip(0.15 + 0.85 * -shot.normal[..., 2], 0.0, 1.0)[..., None]
    mesh = np.asarray(color, dtype=np.float64) * shade * 255.0
    a = alpha * shot.mask[..., None]
    return np.clip(img * (1 - a) + mesh * a + 0.5, 0, 255).astype(np.uint8)
