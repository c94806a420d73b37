"""CPU ray casting of a triangle mesh with Embree: RGB (SH-lit Lambertian), mask, normals, depth, ids.

Visibility comes from Embree (``embreex``, the engine behind ``trimesh.ray.ray_pyembree``; the scene is
built here directly, with trimesh's conditioning: shifted to the bounding-box corner and scaled to about
100 units, in float32) and is refined in float64: the barycentrics and the ray distance of every hit are
recomputed exactly (Moller-Trumbore) on the triangle Embree reports. Only pixels inside the bounding box
of the projected vertices are traced.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

from mesh_ops.checks import check_array, check_mesh, to_numpy
from mesh_ops.normals import vertex_normals
from mgt.render.camera import Camera
from mgt.render.lighting import check_sh, default_sh, sh_irradiance


@dataclass
class RenderOutput:
    """Images of one render (H, W = camera height, width).

    rgb (H, W, 3) uint8; mask (H, W) bool (the pixel centre's ray hits the mesh); normal (H, W, 3) float32
    camera-space unit normals (interpolated vertex normals, turned towards the camera on back faces), 0
    outside; depth (H, W) float32 camera-space z, 0 outside; face_id (H, W) int32, -1 outside; bary (H, W, 3)
    float32 barycentrics of the hit (point = sum_k bary[k] * vertices[faces[face_id, k]]), 0 outside.
    """

    rgb: np.ndarray
    mask: np.ndarray
    normal: np.ndarray
    depth: np.ndarray
    face_id: np.ndarray
    bary: np.ndarray


# ---------------------------------------------------------------------------- checks


def _check_mesh(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) float64 vertices (n >= 3) and (m, 3) int64 faces (integer dtype; degenerate faces allowed)."""
    return check_mesh(vertices, faces, min_vertices=3, allow_degenerate=True, integer_dtype=True)


def _check_camera(camera) -> Camera:
    if not isinstance(camera, Camera):
        raise ValueError(f"camera: expected a mgt.render.camera.Camera, got {type(camera).__name__}")
    return camera


def _check_supersample(s) -> int:
    if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or not (1 <= int(s) <= 8):
        raise ValueError(f"supersample: expected an integer in [1, 8], got {s!r}")
    return int(s)


# ---------------------------------------------------------------------------- tracing


class _Tracer:
    """Embree scene of one mesh (built once) and exact float64 hit refinement."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.v = vertices
        self.f = faces
        lo, hi = vertices.min(0), vertices.max(0)
        diag = float(np.linalg.norm(hi - lo))
        self.origin = lo
        self.scale = 100.0 / diag if diag > 0 else 1.0
        self.scene = rtcore_scene.EmbreeScene()
        TriangleMesh(scene=self.scene, vertices=((vertices - lo) * self.scale).astype(np.float32),
                     indices=faces.astype(np.int32))
        self.v0 = vertices[faces[:, 0]]
        self.e1 = vertices[faces[:, 1]] - self.v0
        self.e2 = vertices[faces[:, 2]] - self.v0
        self.face_normal = np.cross(self.e1, self.e2)  # (m, 3), length = 2 * area
        self._eye = None

    def _per_face(self, eye: np.ndarray):
        """Moller-Trumbore terms that depend only on the face and the common ray origin ``eye``."""
        if self._eye is None or not np.array_equal(self._eye, eye):
            s = eye[None] - self.v0
            q = np.cross(s, self.e1)
            # rows: N = e1 x e2, A = e2 x s, q = s x e1; then det = -d.N, u = d.A / det, v = d.q / det
            self._M = np.stack([self.face_normal, np.cross(self.e2, s), q], axis=1)  # (m, 3, 3)
            self._tnum = np.einsum("ij,ij->i", self.e2, q)  # t = e2.q / det
            self._eye = eye.copy()
        return self._M, self._tnum

    def first_hit(self, origin: np.ndarray, dirs: np.ndarray):
        """Closest hits of rays from one ``origin`` (3,) along unit ``dirs`` (N, 3).

        Returns:
            idx (k,) indices of the rays that hit, face (k,) int64, bary (k, 3) float64, dist (k,) float64,
            back (k,) bool (the ray hit the back of the face: d . (e1 x e2) > 0).
        """
        n = len(dirs)
        if n == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool)
        o32 = np.empty((n, 3), np.float32)
        o32[:] = ((origin - self.origin) * self.scale).astype(np.float32)
        prim = self.scene.run(o32, dirs.astype(np.float32))
        idx = np.nonzero(prim >= 0)[0]
        face = prim[idx].astype(np.int64)
        M, tnum = self._per_face(np.asarray(origin, dtype=np.float64))
        r = np.einsum("kij,kj->ki", M[face], dirs[idx])  # (k, 3): d.N, d.A, d.q
        dn = r[:, 0]
        ok = np.abs(dn) > 1e-300
        inv = np.zeros_like(dn)
        inv[ok] = -1.0 / dn[ok]
        u, w = r[:, 1] * inv, r[:, 2] * inv
        dist = tnum[face] * inv
        # Embree decided the hit in float32: clamp the exact barycentrics onto the triangle
        bary = np.stack([1.0 - u - w, u, w], axis=1)
        np.clip(bary, 0.0, 1.0, out=bary)
        bary /= bary.sum(1, keepdims=True)
        keep = ok & (dist > 0)
        return idx[keep], face[keep], bary[keep], dist[keep], dn[keep] > 0


def _interp(values: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Barycentric interpolation of per-vertex ``values`` (n, c) at hits (face (k,), bary (k, 3)) -> (k, c)."""
    return np.einsum("kjc,kj->kc", values[faces[face]], bary)


def _unit_normals(n: np.ndarray, tr: _Tracer, face: np.ndarray, back: np.ndarray) -> np.ndarray:
    """Normalise interpolated normals (k, 3) in place, flat face normal where they cancel, flipped on back faces."""
    length = np.sqrt(np.einsum("ij,ij->i", n, n))
    bad = length < 1e-12
    if bad.any():
        n[bad] = tr.face_normal[face[bad]]
        length[bad] = np.linalg.norm(n[bad], axis=1)
    n /= np.where(back, -1.0, 1.0)[:, None] * np.maximum(length, 1e-300)[:, None]
    return n


def _crop(camera: Camera, vertices: np.ndarray) -> tuple[int, int, int, int]:
    """Pixel rows [i0, i1) and columns [j0, j1) that can contain hits (the whole image if unsure)."""
    H, W = camera.height, camera.width
    uv, z = camera.project(vertices)
    if not (z > 1e-9).all():
        return 0, H, 0, W
    lo = np.floor(uv.min(0)).astype(np.int64) - 1
    hi = np.ceil(uv.max(0)).astype(np.int64) + 2
    j0, i0 = max(0, int(lo[0])), max(0, int(lo[1]))
    j1, i1 = min(W, int(hi[0])), min(H, int(hi[1]))
    return i0, max(i0, i1), j0, max(j0, j1)


def _uv_grid(i0: int, i1: int, j0: int, j1: int, s: int) -> np.ndarray:
    """(h*s, w*s, 2) sub-pixel sample positions of the pixel block rows [i0, i1), columns [j0, j1)."""
    u = j0 + (np.arange((j1 - j0) * s) + 0.5) / s - 0.5
    v = i0 + (np.arange((i1 - i0) * s) + 0.5) / s - 0.5
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu, vv], axis=-1)


def _centre_pass(tr: _Tracer, camera: Camera, box):
    """Trace the pixel centres of the block ``box``: (dirs (h*w, 3), idx, face, bary, dist, back)."""
    i0, i1, j0, j1 = box
    dirs = camera.directions_for_uv(_uv_grid(i0, i1, j0, j1, 1)).reshape(-1, 3)
    return (dirs, *tr.first_hit(camera.center, dirs))


def _id_images(camera: Camera, box, dirs, idx, face, bary, dist):
    """Full-size face_id (H, W) int32, bary (H, W, 3) float32 and depth (H, W) float32 from block hits."""
    H, W = camera.height, camera.width
    i0, i1, j0, j1 = box
    out_f = np.full((H, W), -1, np.int32)
    out_b = np.zeros((H, W, 3), np.float32)
    out_d = np.zeros((H, W), np.float32)
    rows, cols = i0 + idx // max(j1 - j0, 1), j0 + idx % max(j1 - j0, 1)
    out_f[rows, cols] = face
    out_b[rows, cols] = bary
    out_d[rows, cols] = dist * (dirs[idx] @ camera.R[2])  # camera z of the unit direction
    return out_f, out_b, out_d


def rasterize_ids(vertices, faces, camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Visibility at the pixel centres only.

    Args:
        vertices: (n, 3) world positions; faces: (m, 3) int; camera: Camera.
    Returns:
        face_id (H, W) int32 (-1: no hit), bary (H, W, 3) float32, depth (H, W) float32 (camera z, 0: no hit).
    """
    v, f = _check_mesh(vertices, faces)
    camera = _check_camera(camera)
    tr = _Tracer(v, f)
    box = _crop(camera, v)
    dirs, idx, face, bary, dist, _ = _centre_pass(tr, camera, box)
    return _id_images(camera, box, dirs, idx, face, bary, dist)


def render(vertices, faces, camera: Camera, vertex_colors=None, sh=None, background=None,
           supersample: int = 2) -> RenderOutput:
    """Ray-cast ``vertices`` (n, 3, world) / ``faces`` (m, 3) through ``camera``.

    Args:
        vertex_colors: (n, 3) albedo in [0, 1] (None: uniform 0.6 grey), interpolated at the hits.
        sh: (9, 3) world-space SH lighting (``mgt.render.lighting``; None: ``default_sh()``). The colour of a
            hit is ``albedo * max(E(n_world), 0) / pi`` with ``E`` the SH irradiance at the smooth normal.
        background: (H, W, 3) float in [0, 1] (or uint8) shown where rays miss (None: black).
        supersample: s; the RGB image averages s x s sub-pixel rays (stratified grid), while mask, normal,
            depth, face_id and bary come from the ray through the pixel centre.
    Returns:
        RenderOutput (see its docstring).
    """
    v, f = _check_mesh(vertices, faces)
    camera = _check_camera(camera)
    s = _check_supersample(supersample)
    H, W = camera.height, camera.width
    if vertex_colors is None:
        colors = np.full((len(v), 3), 0.6)
    else:
        colors = check_array(vertex_colors, "vertex_colors", (len(v), 3))
        if colors.min() < 0.0 or colors.max() > 1.0:
            raise ValueError("vertex_colors: values must lie in [0, 1]")
    sh = default_sh() if sh is None else check_sh(sh)
    if background is None:
        bg = np.zeros((H, W, 3))
    else:
        bg = to_numpy(background, "background")
        if bg.shape != (H, W, 3):
            raise ValueError(f"background: expected shape ({H}, {W}, 3), got {bg.shape}")
        bg = bg / 255.0 if bg.dtype == np.uint8 else check_array(bg, "background")

    tr = _Tracer(v, f)
    attrs = np.concatenate([vertex_normals(v, f), colors], axis=1)  # (n, 6)
    box = _crop(camera, v)
    i0, i1, j0, j1 = box
    h, w = i1 - i0, j1 - j0
    dirs, idx, face, bary, dist, back = _centre_pass(tr, camera, box)
    face_id, bary_img, depth = _id_images(camera, box, dirs, idx, face, bary, dist)
    at = _interp(attrs, f, face, bary)
    n_world = _unit_normals(at[:, :3], tr, face, back)
    normal = np.zeros((H, W, 3), np.float32)
    normal[face_id >= 0] = n_world @ camera.R.T  # idx enumerates the block row-major, as the mask does

    def shade(at_, n_):
        return at_[:, 3:] * np.maximum(sh_irradiance(n_, sh), 0.0) / math.pi

    img = np.clip(bg, 0.0, 1.0)  # a new array
    if h > 0 and w > 0:
        block = img[i0:i1, j0:j1]
        if s == 1:
            flat = block.reshape(-1, 3)
            flat[idx] = shade(at, n_world)
            block = flat.reshape(h, w, 3)
        else:
            sdirs = camera.directions_for_uv(_uv_grid(i0, i1, j0, j1, s)).reshape(-1, 3)
            sidx, sface, sbary, _, sback = tr.first_hit(camera.center, sdirs)
            sat = _interp(attrs, f, sface, sbary)
            sub = np.repeat(np.repeat(block, s, axis=0), s, axis=1).reshape(-1, 3)
            sub[sidx] = shade(sat, _unit_normals(sat[:, :3], tr, sface, sback))
            block = sub.reshape(h, s, w, s, 3).mean(axis=(1, 3))
        img[i0:i1, j0:j1] = block
    rgb = np.round(np.clip(img, 0.0, 1.0) * 255.0).astype(np.uint8)
    return RenderOutput(rgb=rgb, mask=face_id >= 0, normal=normal, depth=depth, face_id=face_id, bary=bary_img)
