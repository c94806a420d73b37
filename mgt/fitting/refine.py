"""Detail refinement with a normal map (paper Sec. V-D, eq. 4-7), without changing the topology.

Minimises ``L_normal + lambda L_smooth + beta L_position`` over the positions of the free vertices (all but
the face and hand vertices, which stay fixed as in the paper) with L-BFGS (``mgt.fitting.lbfgs``):

* ``L_normal``: mean squared difference between the mesh's rendered camera-space normal map and the target
  normal map over the pixels inside the mask whose visible triangle has no fixed vertex (eq. 5);
* ``L_smooth``: mean squared uniform Laplacian ``p_i - mean_j p_j`` of the free vertices (eq. 6);
* ``L_position``: mean squared displacement of the free vertices from the network output (eq. 7).
The two geometric terms are divided by the squared mean edge length, so ``lambda`` and ``beta`` do not
depend on the mesh's scale.

Differentiable normal rendering on the CPU: the ray caster (``mgt.render.raycast.rasterize_ids``) gives
per-pixel triangle ids and barycentrics, refreshed every ``refresh_every`` L-BFGS iterations; in between,
the pixel normals are the barycentric blend of torch vertex normals, so gradients reach the vertices.

Normal maps (target and rendered) are camera-space unit vectors in OpenCV axes (x right, y down, z forward:
surfaces facing the camera have negative z). As an image file they are stored as RGB = (n + 1) / 2 * 255.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from mesh_ops.checks import check_mesh
from mesh_ops.normals import vertex_normals_torch
from mgt.body.groups import vertex_groups
from mgt.fitting.lbfgs import lbfgs
from mgt.render.camera import Camera


@dataclass
class RefineConfig:
    """Settings of ``refine`` (defaults chosen on validation samples, see the issue notes)."""

    iterations: int = 40  # L-BFGS iterations in all
    refresh_every: int = 10  # re-rasterize (visibility, barycentrics) after this many iterations
    smooth_weight: float = 2.0  # lambda of eq. 4
    position_weight: float = 1.0  # beta of eq. 4
    exclude: tuple[str, ...] = ("face", "hand")  # fixed vertex groups (see ``fixed_vertices``)
    history: int = 10  # L-BFGS history size
    max_angle_deg: float = 60.0  # ignore pixels whose rendered and target normals differ more (misalignment)
    min_facing: float = 0.2  # ignore pixels whose target normal faces the camera less (-n_z below this)
    along_normals: bool = False  # move each free vertex only along its initial normal (no tangential sliding)
    # hierarchy levels (``mesh_ops.sampling``) whose coarse displacement fields are unknowns too, beside the
    # per-vertex ones: L-BFGS then moves whole regions as readily as single vertices (the energy is the same)
    levels: tuple[int, ...] = ()

    @classmethod
    def for_given_map(cls, **overrides) -> RefineConfig:
        """Settings for a normal map the caller supplies (``--normals``): weaker smoothness and position priors,
        and the hierarchy's two coarse levels as unknowns too.

        The defaults suit the shipped estimator's blurry, partly wrong map; a sharper map (a better estimator, a
        capture) carries detail those priors would smooth away, and larger-scale tilts that per-vertex steps reach
        slowly. Chosen on validation samples after the fit to the mask (docs/experiments.md): with the
        ground-truth map the 4-view normal error falls 2.3 deg on 60 of them (smooth 0.2 / position 0.1 without
        levels, the earlier choice: 1.8); with the shipped estimator's map weak priors make it rise, so not the
        default there (the levels alone change nothing measurable with that map).
        """
        return cls(**{"smooth_weight": 0.2, "position_weight": 0.01, "levels": (2, 1), **overrides})

    def __post_init__(self):
        if self.iterations < 0 or self.refresh_every < 1 or self.history < 1:
            raise ValueError("iterations must be >= 0, refresh_every and history >= 1")
        if not (self.smooth_weight >= 0 and self.position_weight >= 0):
            raise ValueError("smooth_weight and position_weight must be >= 0")
        self.levels = tuple(int(v) for v in self.levels)
        if any(v < 1 for v in self.levels):
            raise ValueError(f"levels {self.levels}: coarse hierarchy levels are >= 1 (level 0 is the mesh itself)")
        if self.levels and self.along_normals:
            raise ValueError("levels and along_normals: the coarse levels move vertices in 3D, along_normals only "
                             "along their normals; use one of them")


def fixed_vertices(body_model, groups=("face", "hand")) -> np.ndarray:
    """(n,) bool: template vertices kept fixed by the refinement (``mgt.body.groups.vertex_groups``)."""
    return vertex_groups(body_model, groups)


def refine_upsamplers(hierarchy, levels) -> list:
    """The ``up`` argument of ``refine`` for ``RefineConfig.levels``: (n, n_l) ``SparseMatrix`` per level."""
    from mesh_ops.sparse_solve import SparseMatrix

    return [SparseMatrix(hierarchy.upsampler(lv)) for lv in levels]


def pixel_normals(v: torch.Tensor, faces: torch.Tensor, face_id: torch.Tensor, bary: torch.Tensor,
                  R: torch.Tensor) -> torch.Tensor:
    """Camera-space unit normals (P, 3) at pixels with triangle ids ``face_id`` (P,) and barycentrics (P, 3)."""
    vn = vertex_normals_torch(v, faces)
    n = (vn[faces[face_id]] * bary[..., None]).sum(1)
    n = n / n.norm(dim=1, keepdim=True).clamp_min(1e-20)
    return n @ R.T


def read_normal_map(normals, shape: tuple[int, int], name: str = "normals") -> np.ndarray:
    """A target normal map (H, W, 3) float from a path (RGB = (n + 1) / 2 * 255) or an array in [-1, 1].

    Pixels whose vector is shorter than 0.5 (e.g. a black background) are invalid and become 0.
    """
    from pathlib import Path

    from mgt.io import imread

    if isinstance(normals, (str, Path)):
        img = imread(normals, what="normal-map")
        arr, name = img.astype(np.float64) / 255.0 * 2.0 - 1.0, str(normals)
        arr[(img == 0).all(axis=2)] = 0.0  # black = no normal
    else:
        arr = np.asarray(normals, dtype=np.float64)
        if arr.dtype == np.int8:
            arr = arr / 127.0
    if arr.shape != (*shape, 3):
        raise ValueError(f"{name}: normal map of shape {arr.shape}, expected {(*shape, 3)}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: contains NaN or inf")
    length = np.linalg.norm(arr, axis=2, keepdims=True)
    return np.where(length >= 0.5, arr / np.maximum(length, 1e-12), 0.0)


def refine(vertices: np.ndarray, faces: np.ndarray, camera: Camera, target_normals: np.ndarray,
           mask: np.ndarray | None = None, fixed: np.ndarray | None = None,
           cfg: RefineConfig | None = None, up: list | None = None) -> tuple[np.ndarray, dict]:
    """Refine ``vertices`` (n, 3) so the mesh's normal map matches ``target_normals`` (H, W, 3).

    Args:
        vertices: (n, 3) world; faces: (m, 3); camera: the normal map's camera (``camera.width/height`` = map
        size); target_normals: camera-space unit normals, 0 where unknown; mask: optional (H, W) bool person
        mask; fixed: (n,) bool vertices that do not move (default none); cfg: ``RefineConfig``.
    Returns:
        refined vertices (n, 3) float64 (same topology) and info: losses before/after, pixels used, seconds.
    """
    from mgt.render.raycast import rasterize_ids

    cfg = cfg or RefineConfig()
    t0 = time.perf_counter()
    v0, f = check_mesh(vertices, faces, min_vertices=3, allow_degenerate=True)
    target = read_normal_map(target_normals, (camera.height, camera.width))
    valid = np.linalg.norm(target, axis=2) > 0.5
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape != valid.shape:
            raise ValueError(f"mask: shape {m.shape}, the normal map is {valid.shape}")
        valid &= m
    fixed = np.zeros(len(v0), dtype=bool) if fixed is None else np.asarray(fixed, dtype=bool)
    if fixed.shape != (len(v0),):
        raise ValueError(f"fixed: expected ({len(v0)},) bool, got {fixed.shape}")
    free_faces = ~fixed[f].any(axis=1)

    from mesh_ops.topology import adjacency, unique_edges

    edges = unique_edges(f)
    h2 = float(np.mean(np.sum((v0[edges[:, 0]] - v0[edges[:, 1]]) ** 2, axis=1)))
    adj = adjacency(len(v0), edges).tocoo()
    deg = np.bincount(adj.row, minlength=len(v0)).astype(np.float64)
    lap_rows = torch.from_numpy(adj.row.astype(np.int64))
    lap_cols = torch.from_numpy(adj.col.astype(np.int64))
    lap_w = torch.from_numpy(1.0 / deg[adj.row])
    free_idx = torch.from_numpy(np.flatnonzero(~fixed))
    ft = torch.from_numpy(f)
    R = torch.from_numpy(camera.R)
    tgt_all = torch.from_numpy(target)
    base = torch.from_numpy(v0)
    if cfg.along_normals:
        n0 = vertex_normals_torch(base, ft)[free_idx]
        x = torch.zeros(len(free_idx), dtype=torch.float64, requires_grad=True)
    else:
        x = base[free_idx].clone().requires_grad_(True)
    up = list(up or [])
    if len(up) != len(cfg.levels):
        raise ValueError(f"up: {len(up)} interpolations for levels {cfg.levels}: pass up=refine_upsamplers(hierarchy, "
                         "cfg.levels) with the template's mesh hierarchy, or a config with levels=()")
    for u in up:
        if u.shape[0] != len(v0):
            raise ValueError(f"up: interpolation of shape {u.shape}, expected ({len(v0)}, n_l) rows")
    coarse = [torch.zeros(u.shape[1], 3, dtype=torch.float64, requires_grad=True) for u in up]

    def assemble(xv: torch.Tensor) -> torch.Tensor:
        if cfg.along_normals:
            free = base[free_idx] + xv[:, None] * n0
        else:
            free = xv
        for u, c in zip(up, coarse, strict=True):
            free = free + (u @ c)[free_idx]
        return base.index_put((free_idx,), free)

    def terms(v: torch.Tensor, fid: torch.Tensor, bary: torch.Tensor, tgt: torch.Tensor) -> dict:
        nrm = pixel_normals(v, ft, fid, bary, R)
        l_normal = ((nrm - tgt) ** 2).sum(1).mean() if len(fid) else v.sum() * 0.0
        nb_mean = torch.zeros_like(v).index_add_(0, lap_rows, v[lap_cols] * lap_w[:, None])
        lap = (v - nb_mean)[free_idx]
        l_smooth = (lap ** 2).sum(1).mean() / h2
        l_pos = ((v[free_idx] - base[free_idx]) ** 2).sum(1).mean() / h2
        total = l_normal + cfg.smooth_weight * l_smooth + cfg.position_weight * l_pos
        return {"total": total, "normal": l_normal, "smooth": l_smooth, "position": l_pos}

    facing = -target[..., 2] >= cfg.min_facing
    cos_max = float(np.cos(np.radians(cfg.max_angle_deg)))

    def raster(v: np.ndarray):
        face_id, bary, _ = rasterize_ids(v, f, camera)
        use = valid & facing & (face_id >= 0)
        use[use] &= free_faces[face_id[use]]
        fid = torch.from_numpy(face_id[use].astype(np.int64))
        bary = torch.from_numpy(bary[use].astype(np.float64))
        tgt = tgt_all[torch.from_numpy(use)]
        with torch.no_grad():  # drop pixels where the mesh and the map disagree too much (another surface)
            keep = (pixel_normals(torch.from_numpy(v), ft, fid, bary, R) * tgt).sum(1) >= cos_max
        return fid[keep], bary[keep], tgt[keep]

    fid, bary, tgt = raster(v0)
    with torch.no_grad():
        before = {k: float(val) for k, val in terms(base, fid, bary, tgt).items()}
    pixels = int(len(fid))
    done = 0
    unknowns = [x, *coarse]
    while done < cfg.iterations and len(x) and pixels:

        def closure(fid=fid, bary=bary, tgt=tgt):
            for p in unknowns:
                p.grad = None
            loss = terms(assemble(x), fid, bary, tgt)["total"]
            loss.backward()
            return loss

        # each round starts a new L-BFGS memory: the loss changes with the new rasterization
        lbfgs(closure, unknowns, max_iter=min(cfg.refresh_every, cfg.iterations - done),
              max_eval=cfg.refresh_every * 5 // 4, history=cfg.history, tol_grad=1e-9, tol_change=1e-12)
        done += cfg.refresh_every
        with torch.no_grad():
            current = assemble(x).numpy().copy()
        if not np.isfinite(current).all():
            raise ValueError("refine: the optimisation diverged (non-finite vertices); try larger weights")
        fid, bary, tgt = raster(current)
    with torch.no_grad():
        out = assemble(x).double().numpy().copy()
        after = {k: float(val) for k, val in terms(assemble(x), fid, bary, tgt).items()}
    return out, {"before": before, "after": after, "pixels": pixels, "free_vertices": int((~fixed).sum()),
                 "iterations": min(done, cfg.iterations), "smooth_weight": cfg.smooth_weight,
                 "position_weight": cfg.position_weight, "levels": list(cfg.levels),
                 "seconds": time.perf_counter() - t0}
