"""Face ids at the pixel centres by z-buffer rasterization (the fit's silhouette refreshes).

The same answer as ``mgt.render.raycast.rasterize_ids``'s face ids (the front-most face whose triangle contains the
pixel centre), computed without building a ray-tracing scene: every face's projected triangle is tested against the
pixel centres inside its bounding box (edge functions), its depth there comes from interpolating ``1 / z`` (exact
for a planar triangle under perspective), and the nearest face per pixel wins. For a body mesh at a few hundred
pixels most faces cover one or two pixel centres, so this takes about half the time of building the Embree scene
and casting the rays (``scripts/bench_render.py``). Meshes with a vertex behind or nearly at the camera plane, and
views so close that the triangles' boxes would hold too many pixels, fall back to the ray caster.

Pixel (row i, column j) has its centre at (u, v) = (j, i), as in ``Camera.pixel_uv``.
"""

from __future__ import annotations

import numpy as np

from mgt.render.camera import Camera

MAX_CANDIDATES = 8_000_000  # face-pixel pairs tested at most; more fall back to the ray caster
_NEAR = 1e-6  # metres: a vertex this close to the camera plane (or behind it) sends the mesh to the ray caster


SMALL_BOXES = (2, 4)  # faces whose pixel box fits a k x k square are tested on dense (m, k^2) grids


def _face_planes(tri: np.ndarray, inv_z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Screen-space planes of each face: barycentrics l0, l1 and the inverse depth as ``a u + b v + c``.

    Args:
        tri: (m, 3, 2) projected corners; inv_z: (m, 3) their inverse depths.
    Returns:
        coef (m, 3, 3): rows (l0, l1, 1 / z), columns (a, b, c); ok (m,) bool: non-degenerate in the image.
    """
    (ax, ay), (bx, by), (cx, cy) = (tri[:, k].T for k in range(3))
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    ok = area != 0
    inv = np.zeros_like(area)
    inv[ok] = 1.0 / area[ok]
    # l0 = cross(c - b, p - b) / area, l1 = cross(a - c, p - c) / area, each linear in p = (u, v)
    l0 = np.stack([-(cy - by), cx - bx, (cy - by) * bx - (cx - bx) * by], axis=1) * inv[:, None]
    l1 = np.stack([-(ay - cy), ax - cx, (ay - cy) * cx - (ax - cx) * cy], axis=1) * inv[:, None]
    l2 = -l0 - l1
    l2[:, 2] += 1.0
    zc = inv_z[:, :1] * l0 + inv_z[:, 1:2] * l1 + inv_z[:, 2:] * l2
    return np.stack([l0, l1, zc], axis=1), ok


def _hits(coef: np.ndarray, faces_idx: np.ndarray, px: np.ndarray, py: np.ndarray, valid: np.ndarray, W: int):
    """(pixel, face, inverse depth) of the candidate pixel centres (px, py) (any shape, one row per face) inside
    their face; ``valid`` marks real candidates."""
    c = coef[faces_idx]  # (k, 3, 3)
    pxf, pyf = px.astype(np.float32), py.astype(np.float32)
    lam = [c[:, r, 0, None] * pxf + c[:, r, 1, None] * pyf + c[:, r, 2, None] for r in range(3)]
    inside = valid & (lam[0] >= 0) & (lam[1] >= 0) & (lam[0] + lam[1] <= 1)
    rows, cols = np.nonzero(inside)
    return (py[rows, cols] * W + px[rows, cols]), faces_idx[rows], lam[2][rows, cols]


def face_ids(vertices, faces, camera: Camera, depth: bool = False):
    """(H, W) int32 index of the front-most face whose projected triangle contains each pixel centre (-1: none).

    Args:
        vertices: (n, 3) world positions; faces: (m, 3) int; camera: the ``Camera``.
        depth: also return that face's camera depth at the pixel centre.
    Returns:
        face_id (H, W) int32, and with ``depth`` (face_id, depth (H, W) float32: camera z, 0 where no face), as
        ``mgt.render.raycast.rasterize_ids``. A pixel centre exactly on an edge shared by two faces goes to either.
    """
    ids, z = _zbuffer(vertices, faces, camera)
    return (ids, z) if depth else ids


def _zbuffer(vertices, faces, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(face_id (H, W) int32, depth (H, W) float32) of ``face_ids``."""
    from mgt.render.raycast import _check_camera, _check_mesh, rasterize_ids

    v, f = _check_mesh(vertices, faces)
    camera = _check_camera(camera)
    H, W = camera.height, camera.width
    out = np.full(H * W, -1, np.int32)
    z_out = np.zeros(H * W, np.float32)
    if len(f) == 0:
        return out.reshape(H, W), z_out.reshape(H, W)
    uv, z = camera.project(v)
    if not (z > _NEAR).all():
        ids, _, d = rasterize_ids(v, f, camera)
        return ids, d
    tri = uv[f]  # (m, 3, 2)
    lo = np.ceil(np.minimum(np.minimum(tri[:, 0], tri[:, 1]), tri[:, 2])).astype(np.int64)
    hi = np.floor(np.maximum(np.maximum(tri[:, 0], tri[:, 1]), tri[:, 2])).astype(np.int64)
    np.maximum(lo, 0, out=lo)
    np.minimum(hi, [W - 1, H - 1], out=hi)
    size = hi - lo + 1  # (m, 2) box width, height in pixel centres
    coef, ok = _face_planes(tri, 1.0 / z[f])
    live = ok & (size > 0).all(1)
    coef = coef.astype(np.float32)  # the candidates' arithmetic in float32 (half the memory traffic)
    parts, dense = [], np.zeros(len(f), bool)
    for box in SMALL_BOXES:  # dense box x box grids from each box's corner, smallest grid that holds the box
        sf = np.nonzero(live & ~dense & (size <= box).all(1))[0]
        dense[sf] = True
        if len(sf):
            off = np.arange(box * box)
            du, dv = off % box, off // box
            px = lo[sf, :1] + du
            py = lo[sf, 1:] + dv
            valid = (du < size[sf, :1]) & (dv < size[sf, 1:])
            parts.append(_hits(coef, sf, px, py, valid, W))
    big = np.nonzero(live & ~dense)[0]
    count = size[big, 0] * size[big, 1]
    if int(count.sum()) > MAX_CANDIDATES:
        ids, _, d = rasterize_ids(v, f, camera)
        return ids, d
    if len(big):  # every pixel centre of the larger boxes, one row per candidate
        face = np.repeat(big, count)
        local = np.arange(int(count.sum()), dtype=np.int64) - np.repeat(np.cumsum(count) - count, count)
        width = size[face, 0]
        px = (lo[face, 0] + local % width)[:, None]
        py = (lo[face, 1] + local // width)[:, None]
        parts.append(_hits(coef, face, px, py, np.ones_like(px, bool), W))
    pix = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0, np.int64)
    if len(pix) == 0:
        return out.reshape(H, W), z_out.reshape(H, W)
    face = np.concatenate([p[1] for p in parts])
    inv_depth = np.concatenate([p[2] for p in parts])
    order = np.lexsort((-inv_depth, pix))  # by pixel, nearest (largest 1 / z) first
    ps = pix[order]
    first = np.ones(len(ps), bool)
    first[1:] = ps[1:] != ps[:-1]
    out[ps[first]] = face[order[first]]
    z_out[ps[first]] = 1.0 / inv_depth[order[first]]
    return out.reshape(H, W), z_out.reshape(H, W)


__all__ = ["MAX_CANDIDATES", "face_ids"]
