"""Per-vertex colours sampled from an image where the mesh is visible, filled in elsewhere."""

from __future__ import annotations

import numpy as np

from mgt.render.camera import Camera

UNSEEN_GREY = 0.5


VISIBILITY_MAX_SIDE = 1024  # the depth test runs at most at this resolution (an 8000 px photo needs no more)


def visible_vertices(vertices: np.ndarray, faces: np.ndarray, camera: Camera, tol: float = 0.02,
                     max_side: int = VISIBILITY_MAX_SIDE) -> np.ndarray:
    """(n,) bool: vertices in front of the camera, inside the image, and not hidden by the mesh.

    A vertex is visible when the nearest surface at its pixel is no more than ``tol`` (scene units, metres)
    in front of it (the depth of the front-most face at the pixel centre, ``mgt.render.raster.face_ids``: the ray
    caster's answer by z-buffer). The depth image is made at the camera's resolution reduced to ``max_side`` pixels
    at most (memory and time stay bounded for huge images).
    """
    from mgt.render.raster import face_ids

    camera = camera.resized(max_side)

    _, depth = face_ids(vertices, faces, camera, depth=True)
    uv, z = camera.project(vertices)
    px = np.rint(np.nan_to_num(uv, nan=-1.0, posinf=-1.0, neginf=-1.0)).astype(np.int64)
    inside = (z > 0) & (px[:, 0] >= 0) & (px[:, 0] < camera.width) & (px[:, 1] >= 0) & (px[:, 1] < camera.height)
    vis = np.zeros(len(vertices), dtype=bool)
    d = depth[px[inside, 1], px[inside, 0]]
    vis[inside] = (d > 0) & (z[inside] <= d + tol)
    return vis


def fill_unseen(colors: np.ndarray, known: np.ndarray, faces: np.ndarray, max_rounds: int = 500) -> np.ndarray:
    """Spread known colours to unknown vertices over mesh edges (each round: mean of known neighbours;
    ``mgt.avatar.texture.diffuse_colors``).

    Vertices no known colour reaches get ``UNSEEN_GREY``.
    """
    from mgt.avatar.texture import diffuse_colors

    out, known = diffuse_colors(colors, known, faces, max_rounds=max_rounds)
    out[~known] = UNSEEN_GREY
    return out


def vertex_colors_from_image(vertices, faces, camera: Camera, image: np.ndarray, mask=None) -> np.ndarray:
    """(n, 3) float colours in [0, 1]: bilinear image samples at visible vertices (inside ``mask`` if given),
    neighbours' colours spread over the rest.

    Args:
        vertices: (n, 3) world; faces: (m, 3); camera: the image's Camera; image: (H, W, 3) uint8 RGB;
        mask: optional (H, W) bool person mask.
    """
    import cv2

    v = np.asarray(vertices, dtype=np.float64)
    if image.shape[:2] != (camera.height, camera.width):
        raise ValueError(f"image: {image.shape[1]} x {image.shape[0]} pixels, the camera is "
                         f"{camera.width} x {camera.height}")
    vis = visible_vertices(v, faces, camera)
    uv, _ = camera.project(v)
    uv = np.where(np.isfinite(uv), uv, -1.0).astype(np.float32)
    sampled = cv2.remap(image, uv[:, None, 0].copy(), uv[:, None, 1].copy(), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)[:, 0].astype(np.float64) / 255.0
    if mask is not None:
        px = np.clip(np.rint(uv).astype(np.int64), 0, [camera.width - 1, camera.height - 1])
        vis &= np.asarray(mask, dtype=bool)[px[:, 1], px[:, 0]]
    colors = np.where(vis[:, None], sampled, 0.0)
    return fill_unseen(colors, vis, np.asarray(faces))
