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

**Lighting** (``shading``, off by default: ``None`` keeps the photo's shaded colours). The photo's colours are
albedo times shading; the unseen back, filled from the seen edges, would carry the front's shading. The option fits
low-order spherical-harmonics shading to the seen vertices (``fit_shading``: per channel, the colour as a linear
function of the SH basis of the posed mesh's world normals, least squares with a small ridge, albedo variation
treated as noise) and takes each sample's colour divided by the fitted shading at the normal it was sampled at,
relative to the mean over the seen vertices and clamped (``shading_ratio``):

* ``"delight"``: the texture holds that estimate of the albedo (times the mean shading);
* ``"relight"``: the same, then every texel multiplied by the fitted shading at its own normal: the unseen back
  gets the photo's lighting extrapolated around the body instead of the front's copied.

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
                     min_facing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(k, 3) float colours in [0, 1], (k,) bool seen and (k,) float facing cosine (-1 where not tested) of world
    points (k, 3) with unit normals (k, 3)."""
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
    cosine = np.full(len(points), -1.0)
    cosine[idx] = (normals[idx] * to_cam).sum(axis=1)
    ok[idx] = front & (cosine[idx] >= min_facing)
    if mask is not None:
        full = np.clip(np.rint(np.nan_to_num(uv, nan=0.0, posinf=0.0, neginf=0.0)).astype(np.int64), 0,
                       [camera.width - 1, camera.height - 1])
        ok &= mask[full[:, 1], full[:, 0]]
    return bilinear(image, np.where(ok[:, None], uv, 0.0)), ok, cosine


def surface_points(vertices, normals, tri, bary) -> tuple[np.ndarray, np.ndarray]:
    """World points (k, 3) and unit normals (k, 3) at barycentric ``bary`` (k, 3) of the corners ``tri`` (k, 3) int
    of a mesh with ``vertices`` (n, 3) and vertex ``normals`` (n, 3)."""
    pts = np.einsum("kc,kcd->kd", bary, vertices[tri])
    nrm = np.einsum("kc,kcd->kd", bary, normals[tri])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    return pts, nrm


class PhotoSampler:
    """The visibility test and colour sample of surface points of one posed mesh seen by one photo.

    ``PhotoSampler(vertices, faces, camera, image, mask, tol_m)`` builds the z-buffer once; calling it with
    corner indices ``tri`` (k, 3), barycentrics ``bary`` (k, 3) and a minimum facing cosine returns the colours
    (k, 3) in [0, 1], the (k,) bool seen and the (k,) facing cosine (``_visible_samples``).
    """

    def __init__(self, vertices, faces, camera: Camera, image, mask=None, tol_m: float = 0.02) -> None:
        from mesh_ops.normals import vertex_normals
        from mgt.render.raster import face_ids

        self.v = np.asarray(vertices, dtype=np.float64)
        self.f = np.asarray(faces, dtype=np.int64)
        img = np.asarray(image)
        if img.ndim != 3 or img.shape[:2] != (camera.height, camera.width) or img.dtype != np.uint8:
            raise ValueError(f"image: expected ({camera.height}, {camera.width}, 3) uint8, got {img.shape} "
                             f"{img.dtype}")
        m = None if mask is None else np.asarray(mask, dtype=bool)
        if m is not None and m.shape != img.shape[:2]:
            raise ValueError(f"mask: expected {img.shape[:2]}, got {m.shape}")
        self.image, self.mask, self.camera, self.tol_m = img[..., :3], m, camera, tol_m
        self.normals = vertex_normals(self.v, self.f)
        self.depth_cam = camera.resized(VISIBILITY_MAX_SIDE)
        _, self.depth = face_ids(self.v, self.f, self.depth_cam, depth=True)

    def __call__(self, tri, bary, min_facing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Colours (k, 3), seen (k,), facing cosine (k,) and the unit normals (k, 3) at the points."""
        pts, nrm = surface_points(self.v, self.normals, tri, bary)
        col, ok, cos = _visible_samples(pts, nrm, self.camera, self.image, self.depth_cam, self.depth, self.mask,
                                        self.tol_m, min_facing)
        return col, ok, cos, nrm


SHADING_MODES = (None, "delight", "relight")


def fit_shading(colors, normals, order: int = 1, ridge: float = 1e-3) -> np.ndarray:
    """Per-channel low-order SH shading fitted to colours seen at unit normals.

    Least squares ``colors[:, c] ~ B(normals) @ L[:, c]`` with ``B`` the real SH basis (``mgt.render.lighting.
    sh_basis``) truncated to bands ``<= order`` (1: 4 terms, 2: 9), the higher terms damped by ``ridge`` times the
    number of samples (the constant term free).

    Args:
        colors: (k, C) float; normals: (k, 3) unit world normals (k >= the number of terms).
        order: 1 or 2; ridge: >= 0.
    Returns:
        (T, C) float64 coefficients, T = (order + 1)^2.
    """
    from mgt.render.lighting import sh_basis

    if order not in (1, 2):
        raise ValueError(f"order: expected 1 or 2, got {order}")
    c = np.asarray(colors, dtype=np.float64)
    terms = (order + 1) ** 2
    b = sh_basis(np.asarray(normals, dtype=np.float64))[:, :terms]
    if c.ndim != 2 or len(c) != len(b) or len(b) < terms:
        raise ValueError(f"colors / normals: expected (k, C) and (k, 3) with k >= {terms}, got {c.shape}, "
                         f"{np.shape(normals)}")
    reg = np.full(terms, ridge * len(b))
    reg[0] = 0.0
    return np.linalg.solve(b.T @ b + np.diag(reg), b.T @ c)


def shading_ratio(coeffs, normals, reference, clamp: tuple[float, float] = (0.5, 2.0)) -> np.ndarray:
    """(k, C) fitted shading ``B(normals) @ coeffs`` (``fit_shading``'s (T, C)) at unit ``normals`` (k, 3) divided by
    ``reference`` (C,) (the mean over the seen vertices), clamped to ``clamp`` (also where the extrapolated shading
    is <= 0)."""
    from mgt.render.lighting import sh_basis

    coef = np.asarray(coeffs, dtype=np.float64)
    s = sh_basis(np.asarray(normals, dtype=np.float64))[:, :len(coef)] @ coef
    ref = np.maximum(np.asarray(reference, dtype=np.float64), 1e-6)
    return np.clip(s / ref, clamp[0], clamp[1])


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


def _vertex_corners(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``tri`` / ``bary`` that put a surface point on each of ``n`` vertices."""
    return np.repeat(np.arange(n)[:, None], 3, axis=1), np.tile([1.0, 0.0, 0.0], (n, 1))


def fill_atlas(sample, faces, n_vertices: int, corner_uv, size: int, mirror=None, front_back=None,
               seed_facing: float = 0.15, min_facing: float = 0.15) -> tuple[np.ndarray, dict]:
    """Rules 1-4 of the module docstring with any sampler of surface points (one photo or several frames).

    Args:
        sample: ``sample(tri (k, 3) int, bary (k, 3), min_facing) -> (colours (k, 3) in [0, 1], seen (k,) bool)``.
        faces: (m, 3); n_vertices: n; corner_uv: (m, 3, 2); size: atlas side; mirror / front_back: optional (n,)
            maps (-1 where none); seed_facing: the minimum cosine of the per-vertex colours the diffusion starts
            from; min_facing: that of the texels.
    Returns:
        (size, size, 3) float texture in [0, 1] (gutter filled) and {"report": shares as ``bake_texture``'s,
        "texels": (tri, bary) of the surface texels, "pixels": their (rows, cols), "colors", "seen"}.
    """
    f = np.asarray(faces, dtype=np.int64)
    vt, vb = _vertex_corners(n_vertices)
    vcol, vseen = sample(vt, vb, seed_facing)
    if mirror is not None:
        mi = np.asarray(mirror, dtype=np.int64)
        cand = np.flatnonzero(~vseen & (mi >= 0))
        mc, mok = sample(np.repeat(mi[cand][:, None], 3, axis=1), vb[cand], seed_facing)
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
    col, seen = sample(tf, b, min_facing)
    mirrored = np.zeros(len(tf), bool)
    if mirror is not None:
        mt = np.asarray(mirror, dtype=np.int64)[tf]
        cand = np.flatnonzero(~seen & (mt >= 0).all(axis=1))
        if len(cand):
            mc, mok = sample(mt[cand], b[cand], min_facing)
            col[cand[mok]] = mc[mok]
            mirrored[cand[mok]] = True
    rest = ~seen & ~mirrored
    col[rest] = np.einsum("kc,kcd->kd", b[rest], vcol[tf[rest]])
    unreached = rest & ~reached[tf].any(axis=1)
    k = max(len(tf), 1)
    report = {"size": size, "seen": float(seen.sum() / k), "mirrored": float(mirrored.sum() / k),
              "diffused": float((rest & ~unreached).sum() / k), "unreached": float(unreached.sum() / k),
              "gutter": float((face < 0).sum() / face.size),
              "front_back_vertices": float(copied / max(n_vertices, 1))}
    return col, {"report": report, "texels": (tf, b), "pixels": (rows, cols), "seen": seen, "face": face}


def atlas_image(colors, pixels, face) -> np.ndarray:
    """(S, S, 3) uint8 atlas: the surface texels' ``colors`` (k, 3) in [0, 1] at ``pixels`` (rows, cols), the
    gutter (``face < 0``) filled by push-pull."""
    size = face.shape[0]
    tex = np.zeros((size, size, 3))
    tex[pixels[0], pixels[1]] = colors
    tex = push_pull(tex, face >= 0)
    return np.clip(np.rint(tex * 255.0), 0, 255).astype(np.uint8)


def bake_texture(vertices, faces, corner_uv, camera: Camera, image, mask=None, size: int = TEXTURE_SIZE,
                 mirror: np.ndarray | None = None, tol_m: float = 0.02,
                 min_facing: float = 0.15, front_back: np.ndarray | None = None,
                 fill_min_facing: float | None = None, shading: str | None = None, shading_order: int = 1,
                 shading_clamp: tuple[float, float] = (0.5, 2.0)) -> tuple[np.ndarray, dict]:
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
        shading: None (the photo's colours), ``"delight"`` or ``"relight"`` (module docstring); shading_order: SH
            bands of the fitted shading (1 or 2); shading_clamp: (low, high) bounds of the shading ratio.
    Returns:
        texture (size, size, 3) uint8 (row 0 = v 0, the top) and a report: the shares of the atlas's surface
        texels ``seen``, ``mirrored``, ``diffused``, ``unreached`` (grey), ``gutter`` texels (of all), the share of
        vertices ``front_back_vertices`` coloured by the front/back copy, ``seen_mean_rgb``: the mean colour
        (3 floats in [0, 1]) of the seen texels as photographed (a flat-colour baseline's), and with ``shading``
        ``shading_fit_r2``: the share of the seen vertices' colour variance the fitted shading explains.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if shading not in SHADING_MODES:
        raise ValueError(f"shading: expected one of {SHADING_MODES}, got {shading!r}")
    lo, hi = (float(x) for x in shading_clamp)
    if not 0.0 < lo <= 1.0 <= hi:
        raise ValueError(f"shading_clamp: expected 0 < low <= 1 <= high, got {shading_clamp}")
    photo = PhotoSampler(v, f, camera, image, mask, tol_m)
    shade = None  # (coefficients, reference) of the fitted shading

    def sample(tri, bary, facing):
        col, ok, _, nrm = photo(tri, bary, facing)
        if shade is not None and ok.any():
            col[ok] = np.clip(col[ok] / shading_ratio(shade[0], nrm[ok], shade[1], (lo, hi)), 0.0, 1.0)
        return col, ok

    fit_r2 = None
    if shading is not None:
        vc, vs = sample(*_vertex_corners(len(v)), min_facing)
        nv = photo.normals[vs]
        if vs.sum() >= 3 * (shading_order + 1) ** 2:
            from mgt.render.lighting import sh_basis

            coeffs = fit_shading(vc[vs], nv, shading_order)
            pred = sh_basis(nv)[:, :len(coeffs)] @ coeffs
            var = float(((vc[vs] - vc[vs].mean(0)) ** 2).sum())
            fit_r2 = float(1.0 - ((vc[vs] - pred) ** 2).sum() / max(var, 1e-12))
            shade = (coeffs, pred.mean(axis=0))

    seed_facing = min_facing if fill_min_facing is None else max(min_facing, fill_min_facing)
    col, info = fill_atlas(sample, f, len(v), corner_uv, size, mirror, front_back, seed_facing, min_facing)
    seen = info["seen"]
    tri, bary = info["texels"]
    # the flat baseline's colour: the seen texels' mean as photographed, whatever ``shading``
    seen_raw = (col[seen] if shade is None else photo(tri[seen], bary[seen], min_facing)[0]) if seen.any() else None
    if shade is not None and shading == "relight":
        _, tn = surface_points(v, photo.normals, tri, bary)
        col = np.clip(col * shading_ratio(shade[0], tn, shade[1], (lo, hi)), 0.0, 1.0)
    report = info["report"]
    report["seen_mean_rgb"] = (seen_raw.mean(axis=0) if seen_raw is not None else np.full(3, 0.5)).tolist()
    if shading is not None:
        report["shading"] = shading if shade is not None else None  # None: too few seen vertices to fit
        report["shading_fit_r2"] = fit_r2
    return atlas_image(col, info["pixels"], info["face"]), report


def sample_texture(texture, uv) -> np.ndarray:
    """Bilinear colours (k, 3) float in [0, 1] of a (S, S, 3) uint8 texture at glTF-convention ``uv`` (k, 2)."""
    t = np.asarray(texture)
    return bilinear(t, np.asarray(uv, dtype=np.float64) * [t.shape[1], t.shape[0]] - 0.5)


__all__ = ["PhotoSampler", "SHADING_MODES", "TEXTURE_SIZE", "atlas_image", "bake_texture", "bilinear",
           "diffuse_colors", "fill_atlas", "fit_shading", "front_back_map", "mirror_map", "push_pull",
           "sample_texture", "shading_ratio", "surface_points", "texel_surface"]
