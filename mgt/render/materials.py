"""Random per-vertex albedo (skin, hair, garments with procedural patterns, shoes) and random backgrounds.

Colours are display values in [0, 1] (the renderer multiplies them by the SH shading and clips). Garment
patterns are functions of the CANONICAL (rest-pose, template-aligned) vertex positions, so they move with
the garment when the body is posed. Because colours live on the vertices (the torso's median edge is about
2 cm, the legs' 2.5 cm), each vertex gets the pattern averaged over its one-ring (weighted by the linear
"hat" basis of the vertex): stripes finer than about two edges blend into their mean colour instead of
aliasing into noise.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from mgt.body.labels import SURFACE_LABELS

GARMENT_LABELS = tuple(SURFACE_LABELS[k] for k in ("top", "jacket", "trousers", "shorts", "skirt", "dress"))
PATTERNS = ("plain", "stripes_h", "stripes_v", "checks", "dots", "noise")

# skin: a light-to-dark line of display RGB values (roughly Fitzpatrick I..VI), sampled with a little hue jitter
_SKIN = np.array([[0.90, 0.76, 0.66], [0.84, 0.66, 0.54], [0.74, 0.54, 0.41], [0.60, 0.41, 0.29],
                  [0.44, 0.29, 0.19], [0.28, 0.18, 0.12]])
_HAIR = {
    "black": [0.05, 0.045, 0.04], "dark_brown": [0.17, 0.11, 0.07], "brown": [0.33, 0.22, 0.13],
    "blond": [0.78, 0.64, 0.40], "red": [0.55, 0.25, 0.12], "grey": [0.62, 0.62, 0.60],
}
_HAIR_P = np.array([0.3, 0.25, 0.18, 0.12, 0.05, 0.10])
_SHOES = np.array([[0.05, 0.05, 0.05], [0.18, 0.11, 0.06], [0.25, 0.25, 0.27], [0.12, 0.14, 0.22],
                   [0.35, 0.23, 0.14], [0.85, 0.85, 0.83]])
_SHOES_P = np.array([0.35, 0.2, 0.15, 0.1, 0.1, 0.1])

# barycentric sample points of a triangle (cubic lattice): used for the one-ring pre-filter
_LATTICE = np.array([(i, j, 3 - i - j) for i in range(4) for j in range(4 - i)], dtype=np.float64) / 3.0


def _hsv(h: float, s: float, v: float) -> np.ndarray:
    """HSV in [0, 1] -> RGB (3,)."""
    i = int(h * 6.0) % 6
    f = h * 6.0 - math.floor(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    return np.array([(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i])


def _garment_color(rng: np.random.Generator) -> np.ndarray:
    """A random fabric colour: neutrals (black/white/grey/beige/navy) or a hue of varied saturation."""
    r = rng.random()
    if r < 0.3:
        neutrals = np.array([[0.06, 0.06, 0.07], [0.9, 0.9, 0.88], [0.45, 0.45, 0.46], [0.72, 0.64, 0.5],
                             [0.1, 0.13, 0.3], [0.25, 0.27, 0.3]])
        c = neutrals[rng.integers(len(neutrals))] * rng.uniform(0.85, 1.1)
    elif r < 0.45:  # denim-ish blues
        c = _hsv(rng.uniform(0.57, 0.63), rng.uniform(0.35, 0.7), rng.uniform(0.2, 0.6))
    else:
        c = _hsv(rng.random(), rng.uniform(0.15, 0.9), rng.uniform(0.15, 0.95))
    return np.clip(c, 0.0, 1.0)


def _second_color(rng: np.random.Generator, base: np.ndarray) -> np.ndarray:
    """A contrasting colour for a pattern: white/black, a lighter/darker shade, or another hue."""
    r = rng.random()
    if r < 0.3:
        c = np.array([0.92, 0.92, 0.9]) if base.mean() < 0.5 else np.array([0.05, 0.05, 0.06])
    elif r < 0.6:
        c = base * (rng.uniform(1.6, 2.5) if base.mean() < 0.45 else rng.uniform(0.3, 0.6))
    else:
        c = _garment_color(rng)
    return np.clip(c, 0.0, 1.0)


def _random_pattern(rng: np.random.Generator):
    """A random pattern: (name, f) with f mapping canonical points (N, 3) -> mix weights (N,) in [0, 1]."""
    name = PATTERNS[int(rng.choice(len(PATTERNS), p=[0.3, 0.15, 0.12, 0.15, 0.13, 0.15]))]
    phase = rng.uniform(0.0, 1.0)
    az = rng.uniform(0.0, math.pi)
    horiz = np.array([math.cos(az), math.sin(az), 0.0])  # a horizontal direction (Z up)
    tilt = rng.normal(0.0, 0.05, 2)
    vert = np.array([tilt[0], tilt[1], 1.0]) / math.hypot(1.0, *tilt)
    period = rng.uniform(0.01, 0.06)  # metres
    duty = rng.uniform(0.3, 0.7)

    def stripes(p, axis, per, ph):
        return ((p @ axis / per + ph) % 1.0 < duty).astype(np.float64)

    if name == "plain":
        def f(p):
            return np.zeros(len(p))
    elif name == "stripes_h":
        def f(p):
            return stripes(p, vert, period, phase)
    elif name == "stripes_v":
        def f(p):
            return stripes(p, horiz, period, phase)
    elif name == "checks":
        period2 = period * rng.uniform(0.8, 1.25)

        def f(p):
            a = ((p @ vert / period + phase) % 1.0) < 0.5
            b = ((p @ horiz / period2 + phase) % 1.0) < 0.5
            return (a ^ b).astype(np.float64)
    elif name == "dots":
        radius = rng.uniform(0.2, 0.4) * period
        shift = rng.uniform(0.0, 1.0, 3) * period

        def f(p):
            q = (p + shift) / period
            dist = np.linalg.norm((q - np.round(q)) * period, axis=1)
            return (dist < radius).astype(np.float64)
    else:  # low-frequency noise: a few random sinusoids in canonical coordinates
        k = rng.integers(3, 7)
        freqs = rng.normal(size=(k, 3))
        freqs *= (rng.uniform(2.0, 12.0, k) / np.linalg.norm(freqs, axis=1))[:, None] * 2 * math.pi  # cycles / m
        phases = rng.uniform(0.0, 2 * math.pi, k)
        amps = rng.uniform(0.5, 1.0, k)
        sharp = rng.uniform(1.0, 4.0)

        def f(p):
            s = (np.sin(p @ freqs.T + phases) * amps).sum(1) / amps.sum()
            return 0.5 + 0.5 * np.tanh(sharp * 2.0 * s)
    return name, f


def _one_ring_average(points: np.ndarray, faces: np.ndarray, n: int, verts_sel: np.ndarray, fn) -> np.ndarray:
    """Hat-weighted one-ring average of ``fn`` (points (N, 3) -> (N,)) at the vertices ``verts_sel`` (k,)."""
    mark = np.zeros(n, dtype=bool)
    mark[verts_sel] = True
    out = np.zeros(n)
    wsum = np.zeros(n)
    tri = points[faces]  # (m, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) + 1e-12
    for corner in range(3):
        sel = np.nonzero(mark[faces[:, corner]])[0]
        if len(sel) == 0:
            continue
        lat = _LATTICE[_LATTICE[:, corner] > 0]  # (L, 3): the points where this corner's hat is non-zero
        q = np.einsum("lc,fcd->fld", lat, tri[sel]).reshape(-1, 3)
        w = (lat[None, :, corner] * area[sel, None]).reshape(-1)
        val = fn(q)
        v = np.repeat(faces[sel, corner], len(lat))
        out += np.bincount(v, weights=w * val, minlength=n)
        wsum += np.bincount(v, weights=w, minlength=n)
    res = np.zeros(n)
    ok = wsum > 0
    res[ok] = out[ok] / wsum[ok]
    iso = mark & ~ok  # vertices without faces: point sample
    if iso.any():
        res[iso] = fn(points[iso])
    return res[verts_sel]


def surface_albedo(canonical_vertices, labels, rng: np.random.Generator, faces=None) -> np.ndarray:
    """Random per-vertex albedo for a clothed body.

    Args:
        canonical_vertices: (n, 3) rest-pose positions (template frame, Z up, metres); patterns are
            functions of these, so they stay attached to the garment when the body moves.
        labels: (n,) int surface labels (``mgt.body.labels.SURFACE_LABELS``).
        rng: numpy Generator.
        faces: (m, 3) int triangles for the one-ring pre-filter of patterns; None point-samples the patterns
            at the vertices (the result depends only on the arguments, never on what ran before).
    Returns:
        (n, 3) float64 colours in [0, 1]: one skin tone, one hair colour, one shoe colour, and for each garment
        label a base colour with a pattern (plain, horizontal/vertical stripes of period 1-6 cm, checks,
        dots or low-frequency noise).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    try:
        p = np.asarray(canonical_vertices, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError("canonical_vertices: expected an (n, 3) float array") from e
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"canonical_vertices: expected shape (n, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("canonical_vertices: contains NaN or inf")
    lab = np.asarray(labels)
    if lab.shape != (len(p),) or not np.issubdtype(lab.dtype, np.integer):
        raise ValueError(f"labels: expected an integer array of shape ({len(p)},), got {lab.dtype} {lab.shape}")
    valid = np.array(sorted(SURFACE_LABELS.values()))
    if not np.isin(lab, valid).all():
        raise ValueError(f"labels: values must be in {valid.tolist()}, got {np.setdiff1d(lab, valid).tolist()}")
    n = len(p)
    if faces is not None:
        faces = np.asarray(faces)
        if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
            raise ValueError(f"faces: expected an (m, 3) integer array, got {faces.dtype} {faces.shape}")
        if len(faces) and (faces.min() < 0 or faces.max() >= n):
            raise ValueError(f"faces: indices must be in [0, {n})")

    out = np.zeros((n, 3))
    # skin: one tone along the light-to-dark line, a slight hue jitter and a soft low-frequency variation
    s = rng.uniform(0.0, len(_SKIN) - 1)
    i = min(int(s), len(_SKIN) - 2)
    skin = _SKIN[i] * (i + 1 - s) + _SKIN[i + 1] * (s - i)
    skin = skin * (1.0 + rng.normal(0.0, 0.03, 3))
    sel = lab == SURFACE_LABELS["skin"]
    if sel.any():
        w = rng.normal(size=3)
        w *= 2 * math.pi * 3.0 / np.linalg.norm(w)
        var = 1.0 + 0.03 * np.sin(p[sel] @ w + rng.uniform(0, 2 * math.pi))
        out[sel] = skin[None] * var[:, None]
    # hair
    hair = np.array(list(_HAIR.values()))[rng.choice(len(_HAIR), p=_HAIR_P)] * rng.uniform(0.85, 1.15)
    sel = lab == SURFACE_LABELS["hair"]
    if sel.any():
        w = rng.normal(size=3)
        w *= 2 * math.pi * 8.0 / np.linalg.norm(w)
        var = 1.0 + 0.06 * np.sin(p[sel] @ w + rng.uniform(0, 2 * math.pi))
        out[sel] = hair[None] * var[:, None]
    # shoes: mostly dark
    shoe = _SHOES[rng.choice(len(_SHOES), p=_SHOES_P)] * rng.uniform(0.85, 1.15)
    out[lab == SURFACE_LABELS["shoes"]] = shoe
    # garments: base colour, second colour and pattern drawn per label (always drawn: stable rng stream)
    for g in GARMENT_LABELS:
        base = _garment_color(rng)
        second = _second_color(rng, base)
        name, f = _random_pattern(rng)
        idx = np.nonzero(lab == g)[0]
        if len(idx) == 0:
            continue
        if name == "plain":
            mix = np.zeros(len(idx))
        elif faces is not None:
            mix = _one_ring_average(p, faces, n, idx, f)
        else:
            mix = f(p[idx])
        out[idx] = base[None] * (1.0 - mix[:, None]) + second[None] * mix[:, None]
    return np.clip(out, 0.0, 1.0)


# ---------------------------------------------------------------------------- backgrounds


def _smooth_noise(rng: np.random.Generator, height: int, width: int, cells: int, channels: int = 1) -> np.ndarray:
    """(H, W, channels) smooth noise in about [-1, 1]: a random (cells x cells) grid upsampled bicubically."""
    gh = max(2, int(round(cells * height / max(height, width))) + 1)
    gw = max(2, int(round(cells * width / max(height, width))) + 1)
    grid = rng.uniform(-1.0, 1.0, (gh, gw, channels)).astype(np.float32)
    up = cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC)
    return up.reshape(height, width, channels).astype(np.float64)


def _gradient(rng, height, width):
    a, b = _garment_color(rng), _garment_color(rng)
    ang = rng.uniform(0, 2 * math.pi)
    yy, xx = np.mgrid[0:height, 0:width] / max(height, width)
    t = (xx * math.cos(ang) + yy * math.sin(ang))
    t = (t - t.min()) / max(t.max() - t.min(), 1e-9)
    t = t ** rng.uniform(0.5, 2.0)
    return a * (1 - t[..., None]) + b * t[..., None]


def _noise_bg(rng, height, width):
    a, b = _garment_color(rng), _garment_color(rng)
    t = _smooth_noise(rng, height, width, int(rng.integers(2, 8)))[..., 0]
    t = 0.5 + 0.5 * np.tanh(rng.uniform(1, 3) * t)
    img = a * (1 - t[..., None]) + b * t[..., None]
    return img + 0.08 * _smooth_noise(rng, height, width, int(rng.integers(8, 24)), 3)


def _room(rng, height, width):
    """A wall and a floor with a horizon, optional wall stripes/panels, and a few rectangles (furniture, frames)."""
    wall, floor = _garment_color(rng) * 0.8 + 0.15, _garment_color(rng) * 0.8 + 0.1
    horizon = int(height * rng.uniform(0.45, 0.9))
    img = np.empty((height, width, 3))
    img[:horizon] = wall
    yy = np.arange(height - horizon)[:, None] / max(height - horizon, 1)
    img[horizon:] = floor[None, None] * (0.75 + 0.35 * yy[..., None])
    if rng.random() < 0.4:  # wall stripes or panels
        period = int(rng.integers(8, max(9, width // 3)))
        off = int(rng.integers(0, period))
        cols = ((np.arange(width) + off) % period) < period * rng.uniform(0.2, 0.6)
        img[:horizon, cols] *= rng.uniform(0.75, 0.95)
    if rng.random() < 0.5:  # floor boards / tiles
        period = int(rng.integers(6, 30))
        rows = (np.arange(height - horizon) % period) == 0
        img[horizon:][rows] *= 0.8
    for _ in range(int(rng.integers(0, 5))):
        h = int(height * rng.uniform(0.05, 0.5))
        w = int(width * rng.uniform(0.05, 0.4))
        y0 = int(rng.integers(0, max(1, height - h)))
        x0 = int(rng.integers(0, max(1, width - w)))
        img[y0:y0 + h, x0:x0 + w] = _garment_color(rng)
    # soft light fall-off across the wall
    img *= 0.85 + 0.3 * (0.5 + 0.5 * _smooth_noise(rng, height, width, 2))
    return img


def _photo_like(rng, height, width):
    """Blurred multi-octave colour noise with a few blobs: a stand-in for an out-of-focus photograph."""
    img = np.zeros((height, width, 3))
    amp = 1.0
    for cells in (2, 4, 8, 16, 32):
        img += amp * _smooth_noise(rng, height, width, cells, 3)
        amp *= 0.55
    mean = _garment_color(rng)
    img = mean + 0.18 * img
    for _ in range(int(rng.integers(2, 8))):
        cy, cx = rng.uniform(0, height), rng.uniform(0, width)
        r = rng.uniform(0.05, 0.3) * max(height, width)
        yy, xx = np.mgrid[0:height, 0:width]
        w = np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * r * r))
        img = img * (1 - w[..., None]) + _garment_color(rng) * w[..., None]
    sigma = rng.uniform(0.5, 3.0) * max(height, width) / 256
    return cv2.GaussianBlur(img.astype(np.float32), (0, 0), sigma).astype(np.float64)


def random_background(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """(H, W, 3) float64 random background in [0, 1].

    One of: a colour gradient, smooth two-colour noise, a room (wall + floor, stripes, rectangles), or
    (less often) blurred multi-octave "photo-like" noise; then a random brightness, a mild vignette and a
    little pixel noise, so no two seeds give the same image.
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    for name, v in (("height", height), ("width", width)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) < 1:
            raise ValueError(f"{name}: expected a positive integer, got {v!r}")
    height, width = int(height), int(width)
    kind = rng.choice(4, p=[0.25, 0.25, 0.32, 0.18])
    img = (_gradient, _noise_bg, _room, _photo_like)[kind](rng, height, width)
    img = img * rng.uniform(0.7, 1.15)
    yy, xx = np.mgrid[0:height, 0:width]
    r2 = ((yy - (height - 1) / 2) / height) ** 2 + ((xx - (width - 1) / 2) / width) ** 2
    img = img * (1.0 - rng.uniform(0.0, 0.6) * r2)[..., None]
    img = img + rng.normal(0.0, rng.uniform(0.002, 0.015), img.shape)
    return np.clip(img, 0.0, 1.0)


# scikit-image's bundled photographs without people (astronaut and camera show one): scenes, objects, textures
PHOTO_BACKGROUNDS = ("coffee", "chelsea", "rocket", "hubble_deep_field", "immunohistochemistry", "brick", "grass",
                     "gravel", "coins", "clock", "moon", "page")


@functools.cache
def _photo(name: str) -> np.ndarray:
    """(h, w, 3) float32 RGB in [0, 1] of ``skimage.data.<name>`` (grey images repeated over the channels)."""
    try:
        from skimage import data
    except ImportError as exc:  # pragma: no cover - the dev extra
        raise ImportError("real photo backgrounds need scikit-image: pip install -e '.[dev]'") from exc
    img = np.asarray(getattr(data, name)())
    img = np.repeat(img[..., None], 3, axis=2) if img.ndim == 2 else img[..., :3]
    out = img.astype(np.float32) / 255.0
    out.setflags(write=False)
    return out


def photo_background(rng: np.random.Generator, height: int, width: int,
                     names=PHOTO_BACKGROUNDS) -> tuple[np.ndarray, str]:
    """(H, W, 3) float64 background in [0, 1] cut from a real photograph, and the photograph's name.

    One of ``names`` (``skimage.data`` images; scikit-image is in the ``dev`` extra) is drawn uniformly; a random
    crop of the image's aspect ``width / height`` and 40-100 % of the largest such crop, mirrored with probability
    0.5, is resized to the output size (area filter when shrinking), then given a random brightness (0.8-1.1 x).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    for label, v in (("height", height), ("width", width)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) < 1:
            raise ValueError(f"{label}: expected a positive integer, got {v!r}")
    names = tuple(names)
    if not names or any(n not in PHOTO_BACKGROUNDS for n in names):
        raise ValueError(f"names: expected a non-empty subset of {PHOTO_BACKGROUNDS}, got {names!r}")
    height, width = int(height), int(width)
    name = names[int(rng.integers(len(names)))]
    img = _photo(name)
    h, w = img.shape[:2]
    ch, cw = (h, h * width / height) if h * width / height <= w else (w * height / width, w)
    s = rng.uniform(0.4, 1.0)
    ch, cw = max(2, int(round(ch * s))), max(2, int(round(cw * s)))
    y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
    crop = img[y0:y0 + ch, x0:x0 + cw]
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
    inter = cv2.INTER_AREA if ch > height else cv2.INTER_LINEAR
    out = cv2.resize(np.ascontiguousarray(crop), (width, height), interpolation=inter).astype(np.float64)
    return np.clip(out * rng.uniform(0.8, 1.1), 0.0, 1.0), name
