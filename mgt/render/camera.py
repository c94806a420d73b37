"""Pinhole camera in the OpenCV convention, and a sampler of realistic cameras framing a body.

Conventions: ``x_cam = R @ x_world + t``; the camera looks along +z, x points right and y down in the image.
Pixel (row ``i``, column ``j``) has its centre at ``u = j``, ``v = i``; ``u = fx * x / z + s * y / z + cx``,
``v = fy * y / z + cy`` with ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]``. The image centre is therefore at
``((width - 1) / 2, (height - 1) / 2)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mesh_ops.checks import check_array, check_points, positive_int, to_numpy
from mesh_ops.projection import project, world_to_camera

SENSOR_WIDTH_MM = 36.0  # full-frame sensor width, for focal lengths "equivalent to ... mm"


def focal_from_fov(fov_deg: float, width: int) -> float:
    """Focal length in pixels of a horizontal field of view ``fov_deg`` (degrees) over ``width`` pixels."""
    return width / (2.0 * math.tan(math.radians(fov_deg) / 2.0))


def centered_K(focal_px: float, width: int, height: int) -> np.ndarray:
    """(3, 3) intrinsics with square pixels, no skew and the principal point at the image centre."""
    return np.array([[focal_px, 0.0, (width - 1) / 2.0], [0.0, focal_px, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def framing_distance(rel: np.ndarray, ax: float, ay: float) -> float:
    """Smallest camera distance ``d`` with ``|x| <= ax (z + d)`` and ``|y| <= ay (z + d)`` for every point.

    Args:
        rel: (N, 3) points relative to the look-at centre, in camera axes (x right, y down, z forward).
        ax, ay: tangents of the allowed half-angles (half the used image width / height over the focal length).
    """
    return float(np.max(np.maximum(np.abs(rel[:, 0]) / ax, np.abs(rel[:, 1]) / ay) - rel[:, 2]))


def _points(points, name: str = "points") -> np.ndarray:
    """(N, 3) float64 finite ``points`` (a single (3,) point becomes (1, 3))."""
    p = to_numpy(points, name)
    return check_points(p[None] if p.shape == (3,) else p, name, batched=False)


def _unit(v: np.ndarray, name: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        raise ValueError(f"{name}: zero-length vector")
    return v / n


@dataclass
class Camera:
    """Pinhole camera. ``K`` (3, 3), ``R`` (3, 3) rotation world -> camera, ``t`` (3,), image ``width`` x ``height``.

    ``__post_init__`` converts the arrays to float64 and checks them (ValueError naming the argument).
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    def __post_init__(self):
        self.K = check_array(self.K, "K", (3, 3))
        self.R = check_array(self.R, "R", (3, 3))
        self.t = check_array(self.t, "t", (3,))
        self.width = positive_int(self.width, "width")
        self.height = positive_int(self.height, "height")
        if not np.allclose(self.K[2], [0.0, 0.0, 1.0]) or self.K[1, 0] != 0.0:
            raise ValueError(f"K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {self.K.tolist()}")
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise ValueError(f"K: focal lengths must be positive, got fx={self.K[0, 0]}, fy={self.K[1, 1]}")
        if not np.allclose(self.R @ self.R.T, np.eye(3), atol=1e-6) or np.linalg.det(self.R) < 0:
            raise ValueError("R: expected a rotation matrix (orthonormal, det +1)")

    # ------------------------------------------------------------------ geometry
    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates (``-R^T t``)."""
        return -self.R.T @ self.t

    @property
    def fov_deg(self) -> tuple[float, float]:
        """(horizontal, vertical) field of view in degrees (of the full image, principal point ignored)."""
        return (math.degrees(2 * math.atan(self.width / (2 * self.K[0, 0]))),
                math.degrees(2 * math.atan(self.height / (2 * self.K[1, 1]))))

    def to_camera(self, points) -> np.ndarray:
        """World points (N, 3) -> camera-space points (N, 3)."""
        return world_to_camera(_points(points), self.R, self.t)

    def project(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Project world points.

        Args:
            points: (N, 3) world coordinates.
        Returns:
            uv (N, 2) pixel coordinates (u = column, v = row), depth (N,) camera-space z. Points with
            z <= 0 (behind the camera) get meaningless uv (inf or nan at z == 0); check ``depth > 0``.
        """
        return project(_points(points), self.K, self.R, self.t)

    def in_image(self, uv: np.ndarray, depth: np.ndarray, min_depth: float = 0.0) -> np.ndarray:
        """(N,) bool: which of ``project``'s points (uv (N, 2), depth (N,)) lie in front of the camera (depth over
        ``min_depth``) and on the image, its pixels' outer edges included ([-0.5, width - 0.5] x [-0.5, height -
        0.5])."""
        uv = np.asarray(uv)
        return ((np.asarray(depth) > min_depth) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= self.width - 0.5)
                & (uv[:, 1] >= -0.5) & (uv[:, 1] <= self.height - 0.5))

    def pixel_uv(self, supersample: int = 1) -> np.ndarray:
        """(H*s, W*s, 2) sample positions (u, v) of the s x s sub-pixel grid (s = 1: the pixel centres).

        Sub-sample (a, b) of pixel (i, j) sits at row index ``i*s + a``, column ``j*s + b`` and at
        ``u = j + (b + 0.5) / s - 0.5``, ``v = i + (a + 0.5) / s - 0.5``.
        """
        s = positive_int(supersample, "supersample")
        u = (np.arange(self.width * s) + 0.5) / s - 0.5
        v = (np.arange(self.height * s) + 0.5) / s - 0.5
        uu, vv = np.meshgrid(u, v)
        return np.stack([uu, vv], axis=-1)

    def directions_for_uv(self, uv) -> np.ndarray:
        """Unit world-space ray directions (..., 3) through pixel positions ``uv`` (..., 2)."""
        uv = np.asarray(uv, dtype=np.float64)
        if uv.shape[-1:] != (2,):
            raise ValueError(f"uv: expected shape (..., 2), got {uv.shape}")
        K = self.K
        y = (uv[..., 1] - K[1, 2]) / K[1, 1]
        x = (uv[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        inv = 1.0 / np.sqrt(x * x + y * y + 1.0)  # R is orthonormal: |R^T d_cam| = |d_cam|
        R = self.R
        return (x * inv)[..., None] * R[0] + (y * inv)[..., None] * R[1] + inv[..., None] * R[2]

    def rays(self, supersample: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """World-space rays through the pixel centres (or the s x s sub-pixel samples, see ``pixel_uv``).

        Returns:
            origins (H*s, W*s, 3) (all the camera centre), directions (H*s, W*s, 3) unit vectors, float64.
            Average s x s blocks (``x.reshape(H, s, W, s, ...).mean((1, 3))``) to get per-pixel values.
        """
        d = self.directions_for_uv(self.pixel_uv(supersample))
        return np.broadcast_to(self.center, d.shape).copy(), d

    # ------------------------------------------------------------------ (de)serialisation
    def resized(self, max_side: int) -> Camera:
        """This camera for the image resized so that its longer side is at most ``max_side`` pixels (itself when
        it already is). Pixel centres map as ``u' = sx (u + 0.5) - 0.5`` with ``sx = width' / width``."""
        w, h = self.width, self.height
        if max(w, h) <= max_side:
            return self
        s = max_side / max(w, h)
        nw, nh = max(1, round(w * s)), max(1, round(h * s))
        sx, sy = nw / w, nh / h
        A = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
        return Camera(K=A @ self.K, R=self.R, t=self.t, width=nw, height=nh)

    def to_dict(self) -> dict:
        """JSON-ready dict (nested lists of floats)."""
        return {"K": self.K.tolist(), "R": self.R.tolist(), "t": self.t.tolist(),
                "width": int(self.width), "height": int(self.height)}

    @classmethod
    def from_dict(cls, d: dict) -> Camera:
        """Inverse of ``to_dict``."""
        missing = {"K", "R", "t", "width", "height"} - set(d)
        if missing:
            raise ValueError(f"d: missing keys {sorted(missing)}")
        return cls(K=d["K"], R=d["R"], t=d["t"], width=int(d["width"]), height=int(d["height"]))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def look_at(cls, eye, target, up=(0.0, 0.0, 1.0), focal_px: float | None = None, fov_deg: float | None = None,
                width: int | None = None, height: int | None = None) -> Camera:
        """Camera at ``eye`` looking at ``target`` with ``up`` (world) pointing up in the image.

        Args:
            eye, target, up: (3,) world vectors (``up`` must not be parallel to the viewing direction).
            focal_px: focal length in pixels (fx = fy), or
            fov_deg: horizontal field of view in degrees (exactly one of the two; neither: 40 degrees).
            width, height: image size in pixels (required).
        Returns:
            Camera with square pixels, no skew and the principal point at the image centre, so that
            ``target`` projects to ``((width - 1) / 2, (height - 1) / 2)``.
        """
        if width is None or height is None:
            raise ValueError("width/height: required")
        width, height = positive_int(width, "width"), positive_int(height, "height")
        eye = check_array(eye, "eye", (3,))
        target = check_array(target, "target", (3,))
        up = _unit(check_array(up, "up", (3,)), "up")
        if focal_px is not None and fov_deg is not None:
            raise ValueError("focal_px/fov_deg: give at most one of them")
        if focal_px is None:
            fov = 40.0 if fov_deg is None else float(fov_deg)
            if not (0.0 < fov < 180.0):
                raise ValueError(f"fov_deg: expected a value in (0, 180), got {fov_deg}")
            focal_px = focal_from_fov(fov, width)
        focal_px = float(focal_px)
        if not (math.isfinite(focal_px) and focal_px > 0):
            raise ValueError(f"focal_px: expected a positive finite value, got {focal_px}")
        R = _look_rotation(target - eye, up)
        return cls(K=centered_K(focal_px, width, height), R=R, t=-R @ eye, width=width, height=height)


def _look_rotation(forward: np.ndarray, up: np.ndarray) -> np.ndarray:
    """World -> camera rotation whose rows are (right, down, forward)."""
    f = _unit(np.asarray(forward, dtype=np.float64), "target - eye")
    right = np.cross(f, up)
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("up: parallel to the viewing direction")
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    return np.stack([right, down, f])


def _roll(R: np.ndarray, roll_rad: float) -> np.ndarray:
    """Rotate the camera about its optical axis by ``roll_rad`` (the image turns by the same angle)."""
    c, s = math.cos(roll_rad), math.sin(roll_rad)
    Rz = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return Rz @ R


def _check_range(r, name: str, lo: float = -math.inf, hi: float = math.inf) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in r)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: expected a (low, high) pair, got {r!r}") from e
    if not (math.isfinite(a) and math.isfinite(b) and lo <= a <= b <= hi):
        raise ValueError(f"{name}: expected {lo} <= low <= high <= {hi}, got {r!r}")
    return a, b


def sample_camera(rng: np.random.Generator, target_points, width: int, height: int, *,
                  azimuth: float | None = None, focal_mm: tuple[float, float] = (35.0, 85.0),
                  elevation_deg: tuple[float, float] = (-15.0, 25.0), roll_deg: tuple[float, float] = (-5.0, 5.0),
                  margin: tuple[float, float] = (0.10, 0.20), offset: float = 0.5,
                  up=(0.0, 0.0, 1.0)) -> Camera:
    """A realistic camera that frames ``target_points`` (e.g. the clothed body vertices).

    Draws a focal length log-uniformly in ``focal_mm`` (full-frame equivalent, 36 mm sensor width:
    35-85 mm is a horizontal FOV of about 54-24 degrees), an elevation (camera above the body's centre for
    positive values), a roll about the optical axis, and a margin: the points' projection fills
    ``1 - margin`` of the limiting image dimension (10-20 % free, split over both sides). The camera then
    moves sideways so that the body's image shifts by up to ``offset`` times the free space on each side
    (it always stays inside the image).

    Args:
        rng: numpy Generator (the only source of randomness).
        target_points: (n, 3) world points to frame (Z up with the default ``up``).
        width, height: image size in pixels.
        azimuth: camera direction around ``up`` in radians: for Z up the camera sits in the direction
            (sin az, -cos az, .) from the body (0: on the -Y side looking along +Y, pi / 2: on the +X side);
            None draws it uniformly.
        focal_mm, elevation_deg, roll_deg, margin: (low, high) ranges.
        offset: in [0, 1], the largest off-centre shift as a fraction of the free space on each side.
        up: world up vector.
    Returns:
        Camera (principal point at the image centre, square pixels).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    pts = _points(target_points, "target_points")
    width, height = positive_int(width, "width"), positive_int(height, "height")
    f_lo, f_hi = _check_range(focal_mm, "focal_mm", 1e-3)
    e_lo, e_hi = _check_range(elevation_deg, "elevation_deg", -89.0, 89.0)
    r_lo, r_hi = _check_range(roll_deg, "roll_deg", -180.0, 180.0)
    m_lo, m_hi = _check_range(margin, "margin", 0.0, 0.95)
    if not (0.0 <= float(offset) <= 1.0):
        raise ValueError(f"offset: expected a value in [0, 1], got {offset}")
    if azimuth is not None and not math.isfinite(float(azimuth)):
        raise ValueError(f"azimuth: expected a finite angle in radians, got {azimuth}")
    up = _unit(check_array(up, "up", (3,)), "up")

    f_mm = math.exp(rng.uniform(math.log(f_lo), math.log(f_hi)))
    focal = f_mm / SENSOR_WIDTH_MM * width
    az = rng.uniform(0.0, 2.0 * math.pi)  # always drawn: the stream does not depend on ``azimuth``
    az = az if azimuth is None else float(azimuth)
    el = math.radians(rng.uniform(e_lo, e_hi))
    roll = math.radians(rng.uniform(r_lo, r_hi))
    m = rng.uniform(m_lo, m_hi)
    shift = rng.uniform(-1.0, 1.0, size=2) * float(offset)

    # horizontal basis (e1, e2) orthogonal to up; azimuth 0 puts the camera at -e2 (-Y for up = +Z)
    e1 = np.cross(np.array([0.0, 1.0, 0.0]), up)
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(np.array([0.0, 0.0, 1.0]), up)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    horiz = math.cos(az) * e2 - math.sin(az) * e1  # viewing direction projected on the ground
    forward = math.cos(el) * horiz - math.sin(el) * up  # positive elevation: looking down
    center = 0.5 * (pts.min(0) + pts.max(0))
    R = _roll(_look_rotation(forward, up), roll)

    # distance: every point inside the (1 - m) central part of the image, |x| <= a (z + d)
    rel = (pts - center) @ R.T
    ax = (1.0 - m) * 0.5 * width / focal
    ay = (1.0 - m) * 0.5 * height / focal
    d = max(framing_distance(rel, ax, ay), float(np.max(-rel[:, 2])) + 0.05, 1e-3)  # all in front of the camera
    K = centered_K(focal, width, height)

    def make(s: np.ndarray) -> Camera:
        # moving the camera by -dx (camera x) moves the image of the centre by +focal * dx / d pixels
        free = 0.5 * m * np.array([width, height])
        dx = s * free * d / focal
        eye = center - d * R[2] - dx[0] * R[0] - dx[1] * R[1]
        return Camera(K=K, R=R, t=-R @ eye, width=width, height=height)

    for _ in range(8):
        cam = make(shift)
        uv, z = cam.project(pts)
        if cam.in_image(uv, z).all():
            return cam
        shift = shift * 0.5
    return make(np.zeros(2))


def frame_camera(points, R, focal_px: float, width: int, height: int, *, box=(0.1, 0.1, 0.9, 0.9),
                 anchor=(0.5, 0.5), iterations: int = 8) -> Camera:
    """A camera of rotation ``R`` and focal length ``focal_px`` (principal point at the image centre) placed so that
    the projection of ``points`` fills the image ``box`` in its limiting dimension.

    The box is given in fractions of the image (0: the left / top edge, 1: the right / bottom edge) and may reach
    beyond the image: a box whose bottom is 1.02 cuts the points just above their lowest projection (a crop). In the
    other dimension the points sit at ``anchor`` (0: at the box's left / top side, 0.5: centred, 1: at its right /
    bottom side). The camera first moves back until every point fits (``framing_distance``), then sideways in its
    image plane (depths unchanged) until the projection's extremes sit where the box and anchor say (to a fraction
    of a pixel), moving along its axis as needed to keep the fill.

    Args:
        points: (n, 3) world points (e.g. a body's vertices, or the part of them to keep in view).
        R: (3, 3) world -> camera rotation; focal_px: focal length in pixels; width, height: image size.
        box: (left, top, right, bottom) fractions with left < right and top < bottom.
        anchor: (horizontal, vertical) placement in [0, 1] inside the box.
        iterations: sideways corrections (each one projection of ``points``).
    Returns:
        Camera.
    """
    pts = _points(points, "points")
    R = check_array(R, "R", (3, 3))
    width, height = positive_int(width, "width"), positive_int(height, "height")
    f = float(focal_px)
    if not (math.isfinite(f) and f > 0):
        raise ValueError(f"focal_px: expected a positive finite value, got {focal_px}")
    try:
        left, top, right, bottom = (float(x) for x in box)
    except (TypeError, ValueError) as e:
        raise ValueError(f"box: expected (left, top, right, bottom), got {box!r}") from e
    if not (all(math.isfinite(x) for x in (left, top, right, bottom)) and left < right and top < bottom):
        raise ValueError(f"box: expected finite left < right and top < bottom, got {box!r}")
    a = np.asarray(anchor, dtype=np.float64)
    if a.shape != (2,) or not np.isfinite(a).all() or (a < 0).any() or (a > 1).any():
        raise ValueError(f"anchor: expected two values in [0, 1], got {anchor!r}")
    iterations = positive_int(iterations, "iterations")
    K = centered_K(f, width, height)
    centre = 0.5 * (pts.min(0) + pts.max(0))
    rel = (pts - centre) @ R.T
    ax, ay = (right - left) * 0.5 * width / f, (bottom - top) * 0.5 * height / f
    d = max(framing_distance(rel, ax, ay), float(np.max(-rel[:, 2])) + 0.05, 1e-3)
    eye = centre - d * R[2]
    box_lo = np.array([left * width, top * height]) - 0.5  # pixel edges: the image spans [-0.5, W - 0.5]
    box_size = np.array([(right - left) * width, (bottom - top) * height])
    cam = Camera(K=K, R=R, t=-R @ eye, width=width, height=height)
    for _ in range(iterations):
        uv, z = cam.project(pts)
        lo_i, hi_i = uv.argmin(0), uv.argmax(0)
        lo, hi = uv[lo_i, [0, 1]], uv[hi_i, [0, 1]]
        fill = float(np.max((hi - lo) / box_size))  # 1: the limiting dimension spans the box
        if abs(fill - 1.0) > 1e-3:  # move along the axis: the extent scales about as 1 / depth
            z_ref = float(np.mean(z[np.r_[lo_i, hi_i]]))
            step = min(z_ref * (1.0 - fill), float(z.min()) - 0.05)  # stay in front of every point
            eye = eye + step * R[2]
            cam = Camera(K=K, R=R, t=-R @ eye, width=width, height=height)
            uv, z = cam.project(pts)
            lo_i, hi_i = uv.argmin(0), uv.argmax(0)
            lo, hi = uv[lo_i, [0, 1]], uv[hi_i, [0, 1]]
        delta = box_lo + a * (box_size - (hi - lo)) - lo  # (2,) pixels to move the projection by
        if np.abs(delta).max() < 0.05 and abs(fill - 1.0) <= 1e-3:
            break
        # moving the camera by -s along its x axis moves a point at depth z by +f s / z pixels
        zs = z[lo_i]  # depths of the extreme points being placed
        eye = eye - (delta[0] * zs[0] / f) * R[0] - (delta[1] * zs[1] / f) * R[1]
        cam = Camera(K=K, R=R, t=-R @ eye, width=width, height=height)
    return cam
