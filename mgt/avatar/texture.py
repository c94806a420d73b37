"""A texture image baked from the photo in the template's UV layout, filled where the photo does not see.

Every texel of the (S, S) atlas that lies inside a UV triangle gets a surface point (``texel_surface``: the
triangle containing the texel centre, found with the project's z-buffer rasterizer ``mgt.render.raster.face_ids``
run on the layout itself, and the barycentric coordinates there). Its colour, in order of preference:

1. **seen**: the point projects into the image, inside the person mask, is the front-most surface at its pixel
   (z-buffer of the posed mesh, ``tol_m``) and faces the camera (``min_facing``: cosine between the normal and the
   direction to the camera): the bilinear image sample there;
2. **mirrored**: else, where the body is left/right symmetric (the template vertex's mirror image ``x -> -x`` is a
   template vertex within ``mirror_tol_m``, ``mirror_map``), the same test and sample at the mirrored surface
   point (the barycentric combination of the mirrored corners on the posed mesh): the far arm takes the near
   arm's colours, the hidden side of the head the visible side's;
3. **diffused**: else the per-vertex colours (each vertex seen or mirrored as above) spread over the mesh edges
   to the vertices neither reaches (each round the mean of the known neighbours, like ``mgt.inference.colors``),
   interpolated with the texel's barycentric coordinates: the back of a shirt takes the colours at its edges.
   Two options of ``bake_texture``, off by default (measured no better on the test split,
   ``scripts/eval_avatar.py``): ``front_back`` (``front_back_map``): before the diffusion, an unseen vertex takes
   the colour of its seen counterpart straight through the body (front <-> back); ``fill_min_facing``: only
   vertices seen at least that squarely seed the diffusion;
4. **gutter**: texels outside every triangle take a push-pull fill of the atlas (``push_pull``: a pyramid of
   known-weighted means, each level's holes filled from the coarser level) so that bilinear and mipmapped lookups
   near the seams do not bleed in black.

``bake_texture`` returns the image and the share of texels each rule filled.
"""

from __future__ import annotations

import numpy as np

from mgt.render.camera import Camera

TEXTURE_SIZE = 1024
VISIBILITY_MAX_SIDE = 1024  # the z-buffer for the visibility test is made at most at this resolution


def texel_surface(faces, corner_uv, size: int) -> tuple[np.ndarray, np.ndarray]:
    """The triangle and barycentric coordinates under every texel centre of an (size, size) atlas.

    Args:
        faces: (m, 3) int (only their count is used); corner_uv: (m, 3, 2) UVs (glTF convention: texel row
            ``i`` has its centre at ``v = (i + 0.5) / size``); size: atlas side in texels.
    Returns:
        face (size, size) int32 (-1: no triangle) and bary (size, size, 3) float64 (0 where no triangle).
    """
    from mgt.render.raster import face_ids

    c = np.asarray(corner_uv, dtype=np.float64)
    m = len(c)
    px = c * size - 0.5  # texel-centre pixel coordinates
    verts = np.concatenate([px.reshape(-1, 2), np.ones((3 * m, 1))], axis=1)  # (3m, 3) at depth 1
    tri = np.arange(3 * m).reshape(m, 3)
    cam = Camera(K=np.eye(3), R=np.eye(3), t=np.zeros(3), width=size, height=size)
    face = face_ids(verts, tri, cam)
    bary = np.zeros((size, size, 3))
    rows, cols = np.nonzero(face >= 0)
    f = face[rows, cols]
    a, b, cc = px[f, 0], px[f, 1], px[f, 2]
    p = np.stack([cols, rows], axis=1).astype(np.float64)
    v0, v1, v2 = b - a, cc - a, p - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) > 1e-20, den, 1.0)
    l1 = (d11 * d20 - d01 * d21) / den
    l2 = (d00 * d21 - d01 * d20) / den
    lam = np.clip(np.stack([1.0 - l1 - l2, l1, l2], axis=1), 0.0, 1.0)
    bary[rows, cols] = lam / lam.sum(axis=1, keepdims=True)
    return face, bary


_TEXEL_CACHE: dict = {}


def _texels(corner_uv, size: int) -> tuple[np.ndarray, np.ndarray]:
    """``texel_surface`` of a UV layout, kept for the last few layouts (the template's never changes)."""
    c = np.ascontiguousarray(corner_uv, dtype=np.float64)
    key = (size, c.shape, hash(c.tobytes()))
    if key not in _TEXEL_CACHE:
        if len(_TEXEL_CACHE) >= 4:
            _TEXEL_CACHE.pop(next(iter(_TEXEL_CACHE)))
        _TEXEL_CACHE[key] = texel_surface(np.zeros((len(c), 3), np.int64), c, size)
    return _TEXEL_CACHE[key]


def mirror_map(template_vertices, tol_m: float = 0.005) -> np.ndarray:
    """(n,) int64 index of each template vertex's left/right mirror image (``x -> -x``), -1 where none within
    ``tol_m`` (an asymmetric spot)."""
    from scipy.spatial import cKDTree

    v = np.asarray(template_vertices, dtype=np.float64)
    dist, idx = cKDTree(v).query(v * [-1.0, 1.0, 1.0])
    return np.where(dist <= tol_m, idx, -1).astype(np.int64)


def front_back_map(template_vertices, faces, groups, tol_m: float = 0.03, min_normal: float = 0.3) -> np.ndarray:
    """(n,) int64 index of each template vertex's front/back counterpart, -1 where none.

    The template faces -Y. A vertex whose normal points backwards (``n_y >= min_normal``) maps to the
    forward-pointing vertex (``n_y <= -min_normal``) of the same group nearest in (x, z) (the point straight in
    front of it through the body), within ``tol_m``; and a forward-pointing one to the backward-pointing one the
    same way. ``groups``: (n,) int body part of each vertex (-1: never mapped, e.g. the head, whose face and back
    differ): a thigh's back maps to the same thigh's front, not to the other leg's.
    """
    from scipy.spatial import cKDTree

    from mesh_ops.normals import vertex_normals

    v = np.asarray(template_vertices, dtype=np.float64)
    g = np.asarray(groups, dtype=np.int64)
    ny = vertex_normals(v, np.asarray(faces, dtype=np.int64))[:, 1]
    out = np.full(len(v), -1, np.int64)
    for label in np.unique(g[g >= 0]):
        for src, dst in ((ny >= min_normal, ny <= -min_normal), (ny <= -min_normal, ny >= min_normal)):
            a, b = np.flatnonzero(src & (g == label)), np.flatnonzero(dst & (g == label))
            if len(a) == 0 or len(b) == 0:
                continue
            dist, idx = cKDTree(v[b][:, [0, 2]]).query(v[a][:, [0, 2]])
            out[a[dist <= tol_m]] = b[idx[dist <= tol_m]]
    return out


def _visible_samples(points, normals, camera: Camera, image, depth_cam: Camera, depth, mask, tol_m: float,
                     min_facing: float) -> tuple[np.ndarray, np.ndarray]:
    """(k, 3) float colours in [0, 1] and (k,) bool seen of world points (k, 3) with normals (k, 3)."""
    uv, z = camera.project(points)
    # the depth camera is the photo's resized (Camera.resized): the same projection scaled about pixel centres
    sx, sy = depth_cam.width / camera.width, depth_cam.height / camera.height
    uvd, zd = (uv + 0.5) * [sx, sy] - 0.5, z
    ok = np.isfinite(uv).all(axis=1) & (z > 0)
    pix = np.rint(np.where(np.isfinite(uvd), uvd, -1.0)).astype(np.int64)
    ok &= (pix[:, 0] >= 0) & (pix[:, 0] < depth_cam.width) & (pix[:, 1] >= 0) & (pix[:, 1] < depth_cam.height)
    idx = np.flatnonzero(ok)
    d = depth[pix[idx, 1], pix[idx, 0]]
    front = (d > 0) & (zd[idx] <= d + tol_m)
    to_cam = camera.center - points[idx]
    to_cam /= np.maximum(np.linalg.norm(to_cam, axis=1, keepdims=True), 1e-12)
    facing = (normals[idx] * to_cam).sum(axis=1) >= min_facing
    ok[idx] = front & facing
    if mask is not None:
        full = np.clip(np.rint(np.nan_to_num(uv, nan=0.0, posinf=0.0, neginf=0.0)).astype(np.int64), 0,
                       [camera.width - 1, camera.height - 1])
        ok &= mask[full[:, 1], full[:, 0]]
    return bilinear(image, np.where(ok[:, None], uv, 0.0)), ok


def bilinear(image, points) -> np.ndarray:
    """(k, C) float colours in [0, 1] of a uint8 image (H, W, C) sampled bilinearly at pixel positions (k, 2) (u =
    column, v = row; borders replicated)."""
    import cv2

    p = np.asarray(points, dtype=np.float32)
    k = len(p)
    width = 1024  # OpenCV's remap takes maps below 32767 rows: the points as rows of 1024
    rows = max(1, -(-k // width))
    grid = np.zeros((rows * width, 2), np.float32)
    grid[:k] = p
    grid = grid.reshape(rows, width, 2)
    out = cv2.remap(np.asarray(image), grid[..., 0].copy(), grid[..., 1].copy(), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(rows * width, -1)[:k].astype(np.float64) / 255.0


def diffuse_colors(colors, known, faces, max_rounds: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """Spread known per-vertex colours (n, 3) over mesh edges to unknown vertices (each round: the mean of the
    known neighbours). Returns the colours and the (n,) bool of vertices reached (the rest keep their input)."""
    from mesh_ops.topology import adjacency, unique_edges

    out, known = np.array(colors, dtype=np.float64), np.array(known, dtype=bool)
    adj = adjacency(len(out), unique_edges(np.asarray(faces, dtype=np.int64))).astype(np.float64)
    for _ in range(max_rounds):
        if known.all():
            break
        k = known.astype(np.float64)
        cnt = adj @ k
        new = (~known) & (cnt > 0)
        if not new.any():
            break
        out[new] = (adj @ (out * k[:, None]))[new] / cnt[new, None]
        known |= new
    return out, known


def push_pull(image, known) -> np.ndarray:
    """Fill the unknown texels of ``image`` (H, W, C) float from the known (H, W) bool ones by push-pull.

    Push: halve the resolution repeatedly, each level the known-weighted mean of 2 x 2 blocks (weights summed).
    Pull: from the coarsest level down, a texel without weight takes the bilinearly enlarged coarser level.
    Known texels keep their values. All unknown (nothing known): returned unchanged.
    """
    import cv2

    img = np.asarray(image, dtype=np.float32)
    w = np.asarray(known, dtype=np.float32)
    if not w.any():
        return np.asarray(image, dtype=np.float64).copy()
    levels = [(img * w[..., None], w)]
    while min(levels[-1][1].shape) > 1:
        c, ww = levels[-1]
        h, wd = ww.shape
        h2, w2 = (h + 1) // 2, (wd + 1) // 2
        cp = np.zeros((h2 * 2, w2 * 2, img.shape[2]), np.float32)
        wp = np.zeros((h2 * 2, w2 * 2), np.float32)
        cp[:h, :wd], wp[:h, :wd] = c, ww
        levels.append((cp.reshape(h2, 2, w2, 2, -1).sum(axis=(1, 3)), wp.reshape(h2, 2, w2, 2).sum(axis=(1, 3))))
    c, ww = levels[-1]
    filled = c / np.maximum(ww, 1e-12)[..., None]
    for c, ww in reversed(levels[:-1]):
        h, wd = ww.shape
        up = cv2.resize(filled, (wd, h), interpolation=cv2.INTER_LINEAR).reshape(h, wd, -1)
        mean = c / np.maximum(ww, 1e-12)[..., None]
        filled = np.where((ww > 0)[..., None], mean, up)
    return np.where(np.asarray(known, bool)[..., None], np.asarray(image, dtype=np.float64), filled)


def bake_texture(vertices, faces, corner_uv, camera: Camera, image, mask=None, size: int = TEXTURE_SIZE,
                 mirror: np.ndarray | None = None, tol_m: float = 0.02,
                 min_facing: float = 0.15, front_back: np.ndarray | None = None,
                 fill_min_facing: float | None = None) -> tuple[np.ndarray, dict]:
    """Bake a (size, size, 3) uint8 texture of the posed mesh from the photo (rules: module docstring).

    Args:
        vertices: (n, 3) the posed mesh (world); faces: (m, 3); corner_uv: (m, 3, 2) glTF-convention UVs.
        camera: the photo's ``Camera``; image: (H, W, 3) uint8 RGB of the camera's size; mask: optional (H, W) bool.
        size: atlas side; mirror: optional (n,) ``mirror_map`` (-1 where none), None: no mirroring.
        tol_m: depth tolerance of the visibility test; min_facing: minimum cosine to the camera.
        front_back: optional (n,) ``front_back_map``: before the diffusion (rule 3), a vertex neither seen nor
            mirrored whose front/back counterpart is takes that vertex's colour (None: no such copy).
        fill_min_facing: optional larger minimum cosine for the per-vertex colours the diffusion (rule 3) starts
            from (silhouette vertices, seen at grazing angles, blend in the background; None: ``min_facing``).
    Returns:
        texture (size, size, 3) uint8 (row 0 = v 0, the top) and a report: the shares of the atlas's surface
        texels ``seen``, ``mirrored``, ``diffused``, ``unreached`` (grey), ``gutter`` texels (of all), the share of
        vertices ``front_back_vertices`` coloured by the front/back copy, and ``seen_mean_rgb``: the mean colour
        (3 floats in [0, 1]) of the seen texels (a flat-colour baseline's).
    """
    from mesh_ops.normals import vertex_normals
    from mgt.render.raster import face_ids

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    img = np.asarray(image)
    if img.shape[:2] != (camera.height, camera.width) or img.ndim != 3 or img.dtype != np.uint8:
        raise ValueError(f"image: expected ({camera.height}, {camera.width}, 3) uint8, got {img.shape} {img.dtype}")
    m = None if mask is None else np.asarray(mask, dtype=bool)
    if m is not None and m.shape != img.shape[:2]:
        raise ValueError(f"mask: expected {img.shape[:2]}, got {m.shape}")
    nrm = vertex_normals(v, f)
    dcam = camera.resized(VISIBILITY_MAX_SIDE)
    _, depth = face_ids(v, f, dcam, depth=True)

    def sample(points, normals, facing=min_facing):
        return _visible_samples(points, normals, camera, img[..., :3], dcam, depth, m, tol_m, facing)

    # per-vertex colours: seen, else mirrored, then diffused over the mesh (rule 3's base)
    seed_facing = min_facing if fill_min_facing is None else max(min_facing, fill_min_facing)
    vcol, vseen = sample(v, nrm, seed_facing)
    if mirror is not None:
        mi = np.asarray(mirror, dtype=np.int64)
        cand = np.flatnonzero(~vseen & (mi >= 0))
        mc, mok = sample(v[mi[cand]], nrm[mi[cand]], seed_facing)
        vcol[cand[mok]] = mc[mok]
        vseen[cand[mok]] = True
    copied = 0
    if front_back is not None:
        fb = np.asarray(front_back, dtype=np.int64)
        cand = np.flatnonzero(~vseen & (fb >= 0))
        cand = cand[vseen[fb[cand]]]
        vcol[cand] = vcol[fb[cand]]
        vseen[cand] = True
        copied = len(cand)
    vcol, reached = diffuse_colors(vcol, vseen, f)
    vcol[~reached] = 0.5

    face, bary = _texels(corner_uv, size)
    rows, cols = np.nonzero(face >= 0)
    tf = f[face[rows, cols]]  # (k, 3) corner vertices of each surface texel
    b = bary[rows, cols]
    pts = np.einsum("kc,kcd->kd", b, v[tf])
    tn = np.einsum("kc,kcd->kd", b, nrm[tf])
    tn /= np.maximum(np.linalg.norm(tn, axis=1, keepdims=True), 1e-12)
    col, seen = sample(pts, tn)
    mirrored = np.zeros(len(pts), bool)
    if mirror is not None:
        mt = np.asarray(mirror, dtype=np.int64)[tf]
        cand = np.flatnonzero(~seen & (mt >= 0).all(axis=1))
        if len(cand):
            mp = np.einsum("kc,kcd->kd", b[cand], v[mt[cand]])
            mn = np.einsum("kc,kcd->kd", b[cand], nrm[mt[cand]])
            mn /= np.maximum(np.linalg.norm(mn, axis=1, keepdims=True), 1e-12)
            mc, mok = sample(mp, mn)
            col[cand[mok]] = mc[mok]
            mirrored[cand[mok]] = True
    rest = ~seen & ~mirrored
    col[rest] = np.einsum("kc,kcd->kd", b[rest], vcol[tf[rest]])
    unreached = rest & ~reached[tf].any(axis=1)

    tex = np.zeros((size, size, 3))
    tex[rows, cols] = col
    surface = face >= 0
    tex = push_pull(tex, surface)
    k = max(len(pts), 1)
    report = {"size": size, "seen": float(seen.sum() / k), "mirrored": float(mirrored.sum() / k),
              "diffused": float((rest & ~unreached).sum() / k), "unreached": float(unreached.sum() / k),
              "gutter": float((~surface).sum() / surface.size),
              "front_back_vertices": float(copied / max(len(v), 1)),
              "seen_mean_rgb": (col[seen].mean(axis=0) if seen.any() else np.full(3, 0.5)).tolist()}
    return np.clip(np.rint(tex * 255.0), 0, 255).astype(np.uint8), report


def sample_texture(texture, uv) -> np.ndarray:
    """Bilinear colours (k, 3) float in [0, 1] of a (S, S, 3) uint8 texture at glTF-convention ``uv`` (k, 2)."""
    t = np.asarray(texture)
    return bilinear(t, np.asarray(uv, dtype=np.float64) * [t.shape[1], t.shape[0]] - 0.5)


__all__ = ["TEXTURE_SIZE", "bake_texture", "bilinear", "diffuse_colors", "front_back_map", "mirror_map", "push_pull",
           "sample_texture",
           "texel_surface"]
