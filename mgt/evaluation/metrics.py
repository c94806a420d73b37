"""Reconstruction metrics of clothed-human meshes, as in the PIFu / PaMIR / MGTNet evaluations.

* ``p2s``: point-to-surface distance, the mean distance from uniform samples of the ground-truth surface to the
  predicted surface; ``chamfer``: the mean of that and of the reverse direction (prediction samples to the GT
  surface). Distances are exact point-to-triangle distances (libigl's AABB tree), in the input units.
* ``normal_error``: camera-space normal maps of both meshes rendered (``mgt.render.raycast``) from cameras orbiting
  the GT about the vertical Z axis; mean angular error (degrees) and mean L2 distance of the unit normals over the
  pixels that both masks cover, and the IoU of the two masks.
* ``icp_align``: rigid point-to-point ICP (Kabsch, no scale, no reflection) of the prediction to the GT surface,
  for the "aligned" variant of the metrics; ``evaluate_mesh`` runs everything and reports centimetres.
* ``per_vertex_error`` / ``heatmap_colors`` / ``render_heatmap``: error visualisation with a labelled colour bar.

Meshes are ``vertices`` (n, 3) float and ``faces`` (m, 3) int; the prediction and the GT usually share the
template topology (one ``faces``), but every function also takes separate ``pred_faces`` / ``gt_faces``. Inputs
are checked (shape, NaN / inf, face indices in range) and a ``ValueError`` names the bad argument.
"""

from __future__ import annotations

import math

import cv2
import igl
import numpy as np
from scipy.spatial.transform import Rotation

from mesh_ops.alignment import rigid_transform
from mesh_ops.checks import check_array, check_mesh, check_points, positive_float, positive_int
from mgt.render.camera import Camera, focal_from_fov, framing_distance
from mgt.render.lighting import constant_sh, directional_sh
from mgt.render.raycast import render

__all__ = [
    "chamfer",
    "evaluate_mesh",
    "heatmap_colors",
    "icp_align",
    "normal_error",
    "orbit_cameras",
    "p2s",
    "per_vertex_error",
    "point_to_surface",
    "render_heatmap",
    "sample_surface",
    "surface_distances",
]

_COLORMAPS = {"viridis": cv2.COLORMAP_VIRIDIS, "turbo": cv2.COLORMAP_TURBO, "inferno": cv2.COLORMAP_INFERNO,
              "jet": cv2.COLORMAP_JET}


# ---------------------------------------------------------------------------- input checks


def _mesh(v, f, v_name: str, f_name: str) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) float64 C-contiguous finite vertices (n >= 3), (m, 3) int64 faces (degenerate triangles allowed)."""
    return check_mesh(v, f, v_name, f_name, min_vertices=3, allow_degenerate=True)


def _vertices(x, name: str) -> np.ndarray:
    """(n, 3) float64 C-contiguous finite vertices (n >= 3)."""
    v = check_points(x, name, batched=False)
    if len(v) < 3:
        raise ValueError(f"{name}: expected at least 3 vertices, got shape {tuple(v.shape)}")
    return np.ascontiguousarray(v)


def _pair(pred_v, gt_v, faces, pred_faces, gt_faces):
    """Checked (pred_v, pred_f, gt_v, gt_f); ``pred_faces`` / ``gt_faces`` override the shared ``faces``."""
    pf_name = "pred_faces" if pred_faces is not None else "faces"
    gf_name = "gt_faces" if gt_faces is not None else "faces"
    pv, pf = _mesh(pred_v, pred_faces if pred_faces is not None else faces, "pred_v", pf_name)
    gv, gf = _mesh(gt_v, gt_faces if gt_faces is not None else faces, "gt_v", gf_name)
    return pv, pf, gv, gf


def _count(x, name: str = "count") -> int:
    return positive_int(x, name)


def _rng(seed) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or int(seed) < 0:
        raise ValueError(f"seed: expected a non-negative integer or a numpy Generator, got {seed!r}")
    return np.random.default_rng(int(seed))


def _views(views) -> tuple[float, ...]:
    try:
        out = tuple(float(a) for a in views)
    except (TypeError, ValueError) as e:
        raise ValueError(f"views: expected a sequence of azimuths in degrees, got {views!r}") from e
    if not out or not all(math.isfinite(a) for a in out):
        raise ValueError(f"views: expected a non-empty sequence of finite azimuths in degrees, got {views!r}")
    return out


# ---------------------------------------------------------------------------- sampling and distances


def sample_surface(vertices, faces, count: int, seed=0, return_faces: bool = False):
    """Area-weighted uniform samples of the surface ``(vertices, faces)``.

    Faces are drawn with probability proportional to their area (inverse CDF of the cumulative areas), and a
    point uniformly inside each drawn triangle (two uniforms ``(u, v)`` folded onto ``u + v <= 1``).

    Args:
        vertices: (n, 3) float; faces: (m, 3) int.
        count: number of samples.
        seed: int (the samples are a deterministic function of it) or a ``numpy.random.Generator`` (drawn from).
        return_faces: also return the face index of every sample.
    Returns:
        points (count, 3) float64, and face_index (count,) int64 if ``return_faces``.
    """
    v, f = _mesh(vertices, faces, "vertices", "faces")
    count = _count(count)
    rng = _rng(seed)
    v0 = v[f[:, 0]]
    e1, e2 = v[f[:, 1]] - v0, v[f[:, 2]] - v0
    area2 = np.linalg.norm(np.cross(e1, e2), axis=1)
    cdf = np.cumsum(area2)
    if not cdf[-1] > 0:
        raise ValueError("faces: the mesh has zero surface area")
    fi = np.searchsorted(cdf, rng.random(count) * cdf[-1], side="right")
    np.minimum(fi, len(f) - 1, out=fi)  # zero-area faces have empty CDF intervals and are never drawn
    uv = rng.random((count, 2))
    fold = uv.sum(1) > 1.0
    uv[fold] = 1.0 - uv[fold]
    points = v0[fi] + uv[:, :1] * e1[fi] + uv[:, 1:] * e2[fi]
    return (points, fi.astype(np.int64)) if return_faces else points


def _closest(points: np.ndarray, v: np.ndarray, f: np.ndarray):
    """Squared distances (N,), face ids (N,) and closest points (N, 3) of ``points`` on ``(v, f)`` (libigl)."""
    return igl.point_mesh_squared_distance(np.ascontiguousarray(points, dtype=np.float64), v, f)


def point_to_surface(points, vertices, faces) -> np.ndarray:
    """Unsigned distance of every point to the triangle mesh (exact point-to-triangle, libigl AABB tree).

    Args:
        points: (N, 3); vertices: (n, 3); faces: (m, 3) int.
    Returns:
        distances (N,) float64, in the input units.
    """
    p = check_points(points, "points", batched=False)
    v, f = _mesh(vertices, faces, "vertices", "faces")
    if len(p) == 0:
        return np.zeros(0)
    d2, _, _ = _closest(p, v, f)
    return np.sqrt(np.maximum(d2, 0.0))


def p2s(pred_v, gt_v, faces=None, count: int = 10000, seed=0, *, pred_faces=None, gt_faces=None) -> float:
    """Point-to-surface distance: mean distance of ``count`` uniform GT-surface samples to the predicted surface.

    Args:
        pred_v: (n_p, 3) predicted vertices; gt_v: (n_g, 3) ground-truth vertices.
        faces: (m, 3) int topology shared by both (the template), unless ``pred_faces`` / ``gt_faces`` are given.
        count, seed: the GT samples (``sample_surface(gt_v, gt_faces, count, seed)``).
    Returns:
        the mean distance, in the input units (metres for the body model).
    """
    pv, pf, gv, gf = _pair(pred_v, gt_v, faces, pred_faces, gt_faces)
    pts = sample_surface(gv, gf, count, seed)
    return float(np.mean(point_to_surface(pts, pv, pf)))


def _pred_seed(seed):
    """The stream of the prediction's samples in ``chamfer`` (independent of the GT's stream ``seed``)."""
    if isinstance(seed, np.random.Generator):
        return seed
    _rng(seed)  # validation
    return np.random.default_rng([int(seed), 1])


def chamfer(pred_v, gt_v, faces=None, count: int = 10000, seed=0, *, pred_faces=None, gt_faces=None) -> float:
    """Symmetric Chamfer distance: ``(p2s(GT samples -> pred surface) + mean(pred samples -> GT surface)) / 2``.

    The GT samples are exactly those of ``p2s`` with the same ``count`` / ``seed``; the prediction gets
    ``count`` samples of its own (an independent stream derived from ``seed``).

    Args:
        pred_v: (n_p, 3); gt_v: (n_g, 3); faces: (m, 3) shared topology (or ``pred_faces`` / ``gt_faces``).
    Returns:
        the Chamfer distance, in the input units.
    """
    pv, pf, gv, gf = _pair(pred_v, gt_v, faces, pred_faces, gt_faces)
    gt_to_pred, pred_to_gt = _both_directions(pv, pf, gv, gf, count, seed)
    return float(0.5 * (gt_to_pred + pred_to_gt))


def surface_distances(pred_v, gt_v, faces=None, count: int = 10000, seed=0, *, pred_faces=None,
                      gt_faces=None) -> tuple[float, float]:
    """Both directions of ``chamfer`` at once: (GT -> prediction, prediction -> GT) mean distances.

    The first is ``p2s`` (the same GT samples), their mean is ``chamfer``; arguments as for ``chamfer``.
    """
    pv, pf, gv, gf = _pair(pred_v, gt_v, faces, pred_faces, gt_faces)
    return _both_directions(pv, pf, gv, gf, count, seed)


def _both_directions(pv, pf, gv, gf, count, seed) -> tuple[float, float]:
    """Mean GT-samples -> prediction (``p2s``) and prediction-samples -> GT distances, the samples of ``chamfer``."""
    count = _count(count)
    gt_to_pred = np.mean(point_to_surface(sample_surface(gv, gf, count, seed), pv, pf))
    pred_to_gt = np.mean(point_to_surface(sample_surface(pv, pf, count, _pred_seed(seed)), gv, gf))
    return float(gt_to_pred), float(pred_to_gt)


# ---------------------------------------------------------------------------- rigid alignment


def _to_params(R: np.ndarray, t: np.ndarray, diag: float) -> np.ndarray:
    """(6,) rotation vector and translation / ``diag`` of a rigid transform (the space ICP is accelerated in)."""
    return np.concatenate([Rotation.from_matrix(R).as_rotvec(), t / diag])


def _from_params(x: np.ndarray, diag: float) -> tuple[np.ndarray, np.ndarray]:
    return Rotation.from_rotvec(x[:3]).as_matrix(), x[3:] * diag


def icp_align(pred_v, gt_v, faces=None, iterations: int = 30, count: int = 5000, seed=0, init: str = "identity",
              tol: float = 1e-7, *, accelerate: bool = True, pred_faces=None, gt_faces=None,
              return_info: bool = False):
    """Rigid ICP of the prediction onto the GT surface (point-to-point, no scale, no reflection).

    ``count`` uniform samples of the predicted surface are matched to their closest points on the GT surface
    (exact point-to-triangle, libigl AABB tree built once); each iteration re-matches and solves the best rigid
    transform of the samples onto their matches (Kabsch / SVD, reflections excluded). It stops after
    ``iterations`` or when an update moves no sample by more than ``tol`` times the GT's bounding-box diagonal.

    Plain point-to-point ICP converges only linearly where the surfaces can slide along each other (a body is
    mostly vertical cylinders); ``accelerate`` applies Anderson acceleration (memory 5) to the fixed-point map
    "transform -> Kabsch transform of its matches" in (rotation vector, translation) space, with the usual
    safeguard (Pavlov et al. 2018, Zhang et al. 2021): an accelerated transform whose mean squared distance is
    larger than the previous one is replaced by the plain ICP update, so the error never increases. Every
    iteration is still one matching and one Kabsch solve; ``accelerate=False`` gives the textbook iteration.

    Args:
        pred_v: (n_p, 3); gt_v: (n_g, 3); faces: (m, 3) shared topology (or ``pred_faces`` / ``gt_faces``).
        iterations: maximum number of iterations (matchings).
        count, seed: the prediction's surface samples.
        init: ``"identity"`` or ``"centroid"`` (start with the translation between the two surfaces' centroids).
        tol: convergence tolerance, relative to the GT's bounding-box diagonal.
        return_info: also return a dict ``{"iterations", "converged", "rmse_initial", "rmse"}`` (RMS of the
            sample-to-GT distances before and after).
    Returns:
        aligned_pred_v (n_p, 3) = ``pred_v @ R.T + t``, R (3, 3) rotation, t (3,) [, info].
    """
    pv, pf, gv, gf = _pair(pred_v, gt_v, faces, pred_faces, gt_faces)
    iterations = _count(iterations, "iterations")
    if init not in ("identity", "centroid"):
        raise ValueError(f"init: expected 'identity' or 'centroid', got {init!r}")
    tol = float(tol)
    if not (math.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol: expected a non-negative number, got {tol!r}")
    rng = _rng(seed)
    src = sample_surface(pv, pf, count, rng)
    tree = igl.AABB()
    tree.init(gv, gf)
    diag = float(np.linalg.norm(gv.max(0) - gv.min(0))) or 1.0

    def match(R, t):
        d2, _, closest = tree.squared_distance(gv, gf, src @ R.T + t)
        return float(np.mean(d2)), closest

    R, t = np.eye(3), np.zeros(3)
    if init == "centroid":
        t = sample_surface(gv, gf, count, rng).mean(0) - src.mean(0)
    x = _to_params(R, t, diag)
    hist_g: list[np.ndarray] = []
    hist_f: list[np.ndarray] = []
    e_prev, g_prev = math.inf, None
    rmse0 = None
    converged, it = False, 0
    for it in range(1, iterations + 1):  # noqa: B007 - ``it`` is reported
        R, t = _from_params(x, diag)
        err, closest = match(R, t)
        if rmse0 is None:
            rmse0 = math.sqrt(err)
        if accelerate and err > e_prev and g_prev is not None:  # accelerated step overshot: plain update
            x, hist_g, hist_f = g_prev, [], []
            R, t = _from_params(x, diag)
            err, closest = match(R, t)
        e_prev = err
        R_new, t_new, _ = rigid_transform(src, closest)
        step = float(np.max(np.linalg.norm(src @ (R_new - R).T + (t_new - t), axis=1)))
        R, t = R_new, t_new
        if step <= tol * diag:
            converged = True
            break
        g = _to_params(R, t, diag)
        g_prev = g
        if not accelerate:
            x = g
            continue
        hist_g.append(g)
        hist_f.append(g - x)
        del hist_g[:-6], hist_f[:-6]  # memory 5: five differences
        if len(hist_f) < 2:
            x = g
            continue
        dF = np.diff(np.array(hist_f), axis=0).T  # (6, k)
        dG = np.diff(np.array(hist_g), axis=0).T
        gamma = np.linalg.lstsq(dF, hist_f[-1], rcond=None)[0]
        x = g - dG @ gamma
        if not np.isfinite(x).all() or np.linalg.norm(x[:3]) >= math.pi:
            x, hist_g, hist_f = g, [], []
    aligned = pv @ R.T + t
    if not return_info:
        return aligned, R, t
    err, _ = match(R, t)
    info = {"iterations": it, "converged": converged, "rmse_initial": rmse0, "rmse": math.sqrt(err)}
    return aligned, R, t, info


# ---------------------------------------------------------------------------- normal maps


def orbit_cameras(vertices, views=(0, 90, 180, 270), size: int = 256, fov_deg: float = 30.0, fill: float = 0.85,
                  width: int | None = None) -> list[Camera]:
    """Cameras on a horizontal circle around ``vertices``, looking at the centre of their bounding box.

    Azimuth ``a`` (degrees) puts the camera in the direction ``(sin a, -cos a, 0)`` from the centre (0: on the -Y
    side, looking along +Y, as ``mgt.render.camera.sample_camera``; 90: on the +X side), Z up. The distance of
    each camera is the smallest at which every vertex projects into the central ``fill`` fraction of the image
    (both dimensions), so the body fills ``fill`` of the limiting dimension.

    Args:
        vertices: (n, 3) points to frame; views: azimuths in degrees; size: image height (and width unless
        ``width``); fov_deg: horizontal field of view; fill: in (0, 1].
    Returns:
        one ``Camera`` per view.
    """
    v = _vertices(vertices, "vertices")
    views = _views(views)
    size = _count(size, "size")
    width = size if width is None else _count(width, "width")
    fov = float(fov_deg)
    if not (0.0 < fov < 180.0):
        raise ValueError(f"fov_deg: expected a value in (0, 180), got {fov_deg!r}")
    fill = float(fill)
    if not (0.0 < fill <= 1.0):
        raise ValueError(f"fill: expected a value in (0, 1], got {fill!r}")
    centre = 0.5 * (v.min(0) + v.max(0))
    scale = float(np.linalg.norm(v.max(0) - v.min(0))) or 1.0
    focal = focal_from_fov(fov, width)
    ax, ay = fill * 0.5 * width / focal, fill * 0.5 * size / focal
    cams = []
    for az in views:
        a = math.radians(az)
        away = np.array([math.sin(a), -math.cos(a), 0.0])
        R = Camera.look_at(centre + away * scale, centre, fov_deg=fov, width=width, height=size).R
        rel = (v - centre) @ R.T  # camera axes: x right, y down, z forward (away from the camera)
        d = max(framing_distance(rel, ax, ay), float(np.max(-rel[:, 2])) + 1e-3 * scale)
        cams.append(Camera.look_at(centre + away * d, centre, fov_deg=fov, width=width, height=size))
    return cams


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles (degrees) between rows of unit vectors ``a`` and ``b`` (atan2 form: exact near 0 and 180)."""
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b)))


def _unit_rows(n: np.ndarray) -> np.ndarray:
    n = n.astype(np.float64)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def face_normal_deg(pred_v, gt_v, faces) -> float:
    """Mean angle (degrees) between corresponding face normals of two meshes of one topology.

    A direct measure of roughness and local orientation (rendering-free, every face counts, hidden ones too);
    it depends on the meshes' relative rotation, so compare aligned meshes. Degenerate faces count as 90 degrees.

    Args:
        pred_v, gt_v: (n, 3) vertices; faces: (m, 3) the shared topology.
    """
    from mesh_ops.normals import face_normals

    pv, f = check_mesh(pred_v, faces, "pred_v", allow_degenerate=True)
    gv, _ = check_mesh(gt_v, f, "gt_v", allow_degenerate=True)
    if len(pv) != len(gv):
        raise ValueError(f"pred_v has {len(pv)} vertices, gt_v {len(gv)}: not one topology")
    a, b = face_normals(pv, f), face_normals(gv, f)
    angle = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b))  # stable near 0
    degenerate = (np.linalg.norm(a, axis=1) == 0) | (np.linalg.norm(b, axis=1) == 0)
    return float(np.degrees(np.where(degenerate, np.pi / 2, angle)).mean())


def normal_error(pred_v, gt_v, faces=None, views=(0, 90, 180, 270), size: int = 256, fov_deg: float = 30.0, *,
                 fill: float = 0.85, pred_faces=None, gt_faces=None, return_maps: bool = False) -> dict:
    """Normal-map error of the prediction against the GT, rendered from cameras orbiting the GT.

    Both meshes are ray cast (``mgt.render.raycast.render``, one ray per pixel centre, interpolated vertex
    normals in camera space) through the same ``orbit_cameras(gt_v, views, size, fov_deg, fill)``. Over the
    pixels where both masks are set, pooled over all views:

    * ``normal_deg``: mean angle between the two unit normals, in degrees;
    * ``normal_l2``: mean Euclidean distance ``|n_pred - n_gt|`` of the unit normals (in [0, 2]);
    * ``mask_iou``: |pred mask & GT mask| / |pred mask | GT mask| (pooled over the views);
    * ``pixels``: number of pixels in both masks; ``per_view``: a list of the same figures per view.

    With no common pixel, ``normal_deg`` and ``normal_l2`` are NaN.

    Args:
        pred_v: (n_p, 3); gt_v: (n_g, 3); faces: (m, 3) shared topology (or ``pred_faces`` / ``gt_faces``).
        views: camera azimuths in degrees about +Z; size: square image side in pixels; fov_deg: field of view.
        return_maps: also return ``"maps"``: per view a dict of ``pred_normal`` / ``gt_normal`` (size, size, 3)
            float32 and ``pred_mask`` / ``gt_mask`` (size, size) bool.
    Returns:
        dict as above.
    """
    pv, pf, gv, gf = _pair(pred_v, gt_v, faces, pred_faces, gt_faces)
    cams = orbit_cameras(gv, views, size, fov_deg, fill)
    per_view, maps = [], []
    ang_sum = l2_sum = 0.0
    n_both = n_union = 0
    for az, cam in zip(_views(views), cams, strict=True):
        rp = render(pv, pf, cam, supersample=1)
        rg = render(gv, gf, cam, supersample=1)
        both = rp.mask & rg.mask
        union = int((rp.mask | rg.mask).sum())
        k = int(both.sum())
        a, b = _unit_rows(rp.normal[both]), _unit_rows(rg.normal[both])
        ang = _angle_deg(a, b)
        l2 = np.linalg.norm(a - b, axis=1)
        ang_sum += float(ang.sum())
        l2_sum += float(l2.sum())
        n_both += k
        n_union += union
        per_view.append({"azimuth_deg": az, "normal_deg": float(ang.mean()) if k else math.nan,
                         "normal_l2": float(l2.mean()) if k else math.nan,
                         "mask_iou": k / union if union else 1.0, "pixels": k})
        if return_maps:
            maps.append({"pred_normal": rp.normal, "gt_normal": rg.normal, "pred_mask": rp.mask, "gt_mask": rg.mask})
    out = {"normal_deg": ang_sum / n_both if n_both else math.nan, "normal_l2": l2_sum / n_both if n_both else math.nan,
           "mask_iou": n_both / n_union if n_union else 1.0, "pixels": n_both, "per_view": per_view}
    if return_maps:
        out["maps"] = maps
    return out


# ---------------------------------------------------------------------------- everything at once


def _rotation_angle_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, max(-1.0, (float(np.trace(R)) - 1.0) / 2.0))))


def evaluate_mesh(pred_v, gt_v, faces=None, align: bool = False, count: int = 10000, seed=0,
                  views=(0, 90, 180, 270), size: int = 256, fov_deg: float = 30.0, *, icp_iterations: int = 30,
                  icp_samples: int = 2000, pred_faces=None, gt_faces=None) -> dict:
    """All metrics of one prediction, vertices in metres, distances reported in centimetres.

    Args:
        pred_v: (n_p, 3); gt_v: (n_g, 3); faces: (m, 3) shared topology (or ``pred_faces`` / ``gt_faces``).
        align: first align the prediction rigidly to the GT (``icp_align`` with ``icp_iterations`` and
            ``icp_samples`` surface samples, centroid start); the metrics are then those of the aligned prediction.
        count, seed: surface samples of ``p2s`` / ``chamfer`` (seed also of the ICP).
        views, size, fov_deg: the normal maps (``normal_error``).
    Returns:
        dict with ``p2s_cm`` (GT -> prediction), ``s2p_cm`` (prediction -> GT), ``chamfer_cm`` (their mean; all
        x100 of the metre values), ``normal_deg``, ``normal_l2``,
        ``mask_iou``, ``face_deg`` when both meshes share the topology (``face_normal_deg``), and with ``align``:
        ``icp_rotation_deg`` (angle of R) and ``icp_translation_cm`` (|t|).
    """
    pv, pf, gv, gf = _pair(pred_v, gt_v, faces, pred_faces, gt_faces)
    out = {}
    if align:
        pv, R, t = icp_align(pv, gv, pred_faces=pf, gt_faces=gf, iterations=icp_iterations,
                             count=icp_samples, seed=seed, init="centroid")
        out.update(icp_rotation_deg=_rotation_angle_deg(R), icp_translation_cm=100.0 * float(np.linalg.norm(t)))
    ne = normal_error(pv, gv, views=views, size=size, fov_deg=fov_deg, pred_faces=pf, gt_faces=gf)
    gt_to_pred, pred_to_gt = _both_directions(pv, pf, gv, gf, count, seed)  # p2s is chamfer's first half
    res = {"p2s_cm": 100.0 * gt_to_pred, "s2p_cm": 100.0 * pred_to_gt,
           "chamfer_cm": 100.0 * float(0.5 * (gt_to_pred + pred_to_gt)),
           "normal_deg": ne["normal_deg"], "normal_l2": ne["normal_l2"], "mask_iou": ne["mask_iou"]}
    if len(pv) == len(gv) and pf.shape == gf.shape and np.array_equal(pf, gf):
        res["face_deg"] = face_normal_deg(pv, gv, pf)
    res.update(out)
    return res


# ---------------------------------------------------------------------------- error visualisation


def per_vertex_error(pred_v, gt_v, faces=None, *, gt_faces=None) -> np.ndarray:
    """Distance of every predicted vertex to the GT surface.

    Args:
        pred_v: (n, 3) predicted vertices; gt_v: (n_g, 3); faces: (m, 3) GT topology (or ``gt_faces``).
    Returns:
        errors (n,) float64, in the input units.
    """
    pv = _vertices(pred_v, "pred_v")
    gv, gf = _mesh(gt_v, gt_faces if gt_faces is not None else faces, "gt_v",
                   "gt_faces" if gt_faces is not None else "faces")
    d2, _, _ = _closest(pv, gv, gf)
    return np.sqrt(np.maximum(d2, 0.0))


def _errors(errors, n: int | None = None) -> np.ndarray:
    """(n,) finite float64 per-vertex errors."""
    return check_array(errors, "errors", (n,))


def heatmap_colors(errors, vmax: float, cmap: str = "viridis") -> np.ndarray:
    """Colours of ``errors`` on a perceptual colour map (OpenCV's 256-entry tables), clipped to [0, vmax].

    Args:
        errors: (n,) non-negative values; vmax: the value mapped to the top colour (> 0);
        cmap: ``"viridis"`` (default), ``"turbo"``, ``"inferno"`` or ``"jet"``.
    Returns:
        (n, 3) float64 RGB in [0, 1].
    """
    e = _errors(errors)
    vmax = positive_float(vmax, "vmax")
    if cmap not in _COLORMAPS:
        raise ValueError(f"cmap: expected one of {sorted(_COLORMAPS)}, got {cmap!r}")
    idx = np.round(np.clip(e / vmax, 0.0, 1.0) * 255.0).astype(np.uint8)
    bgr = cv2.applyColorMap(idx.reshape(-1, 1), _COLORMAPS[cmap]).reshape(-1, 3)
    return bgr[:, ::-1].astype(np.float64) / 255.0


def _color_bar(height: int, width: int, vmax: float, cmap: str, unit_scale: float, unit: str) -> np.ndarray:
    """(height, width, 3) uint8 white strip with a vertical colour bar from 0 (bottom) to vmax, ticks labelled."""
    strip = np.full((height, width, 3), 255, np.uint8)
    font, fs = cv2.FONT_HERSHEY_SIMPLEX, max(0.3, 0.4 * height / 384)
    th = 1
    y0, y1 = int(round(0.12 * height)), int(round(0.9 * height))
    x0, bw = max(3, width // 10), max(6, width // 5)
    ys = np.arange(y0, y1 + 1)
    cols = heatmap_colors((y1 - ys) / max(y1 - y0, 1) * vmax, vmax, cmap)
    strip[y0:y1 + 1, x0:x0 + bw] = np.round(cols * 255.0).astype(np.uint8)[:, None]
    cv2.rectangle(strip, (x0 - 1, y0 - 1), (x0 + bw, y1 + 1), (0, 0, 0), 1)
    for k in range(5):
        y = int(round(y1 - k / 4 * (y1 - y0)))
        cv2.line(strip, (x0 + bw, y), (x0 + bw + 3, y), (0, 0, 0), 1)
        label = f"{k / 4 * vmax * unit_scale:.3g}" + (" +" if k == 4 else "")
        (_, h), _ = cv2.getTextSize(label, font, fs, th)
        cv2.putText(strip, label, (x0 + bw + 5, y + h // 2), font, fs, (0, 0, 0), th, cv2.LINE_AA)
    (w_t, h_t), _ = cv2.getTextSize(unit, font, fs, th)
    cv2.putText(strip, unit, (max(1, x0 + bw // 2 - w_t // 2), max(h_t + 1, y0 - h_t)), font, fs, (0, 0, 0), th,
                cv2.LINE_AA)
    return strip


def render_heatmap(pred_v, faces, errors, vmax: float, views=(0, 90), size: int = 384, fov_deg: float = 30.0, *,
                   cmap: str = "viridis", shading: float = 0.35, unit_scale: float = 100.0, unit: str = "cm",
                   supersample: int = 2) -> np.ndarray:
    """Images of the prediction coloured by per-vertex ``errors``, side by side, with a labelled colour bar.

    Each view is an ``orbit_cameras`` camera (azimuth in degrees, body filling 85 % of the image) on a white
    background; colours are ``heatmap_colors(errors, vmax, cmap)`` interpolated over the faces, lit by a light at
    the camera (``shading`` in [0, 1] is the share of directional light, the rest is ambient). The last view is
    rendered narrower and a white strip on its right holds the colour bar (0 .. vmax, labelled in ``unit`` =
    errors x ``unit_scale``: centimetres for errors in metres; the top tick reads "+": larger errors saturate).

    Args:
        pred_v: (n, 3); faces: (m, 3); errors: (n,) e.g. ``per_vertex_error``; vmax: top of the colour scale.
        views: azimuths in degrees; size: side of each view in pixels (>= 64).
    Returns:
        (size, size * len(views), 3) uint8 RGB image.
    """
    v, f = _mesh(pred_v, faces, "pred_v", "faces")
    e = _errors(errors, len(v))
    vmax = positive_float(vmax, "vmax")
    views = _views(views)
    size = _count(size, "size")
    if size < 64:
        raise ValueError(f"size: expected at least 64 pixels, got {size}")
    shading = float(shading)
    if not (0.0 <= shading <= 1.0):
        raise ValueError(f"shading: expected a value in [0, 1], got {shading!r}")
    unit_scale = positive_float(unit_scale, "unit_scale")
    colors = heatmap_colors(e, vmax, cmap)
    bar_w = max(40, size // 6)
    panels = []
    for k, az in enumerate(views):
        w = size - bar_w if k == len(views) - 1 else size
        cam = orbit_cameras(v, (az,), size, fov_deg, 0.85, width=w)[0]
        to_cam = -cam.R[2] - 0.35 * cam.R[1]  # towards the camera and a little up (R rows: right, down, forward)
        sh = constant_sh(1.0 - shading) + directional_sh(to_cam / np.linalg.norm(to_cam), shading, softness=0.1)
        out = render(v, f, cam, vertex_colors=colors, sh=sh, background=np.ones((size, w, 3)),
                     supersample=supersample)
        panels.append(out.rgb)
    panels.append(_color_bar(size, bar_w, vmax, cmap, unit_scale, unit))
    return np.concatenate(panels, axis=1)
