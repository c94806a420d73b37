"""Fit a reconstructed mesh to the image: its silhouette to the person mask (both ways) and, when given, its
joints to 2D keypoints. The topology never changes; face and hands keep their shape.

Unknowns, coarse to fine (each stage L-BFGS, ``mgt.fitting.lbfgs``):

1. a global translation (3D: moving along the camera ray scales the projection);
2. with ``pose_iters`` and limb segments in the operators (``mgt.body.groups.limb_segments``): a rotation of each
   limb segment (upper arm, forearm + hand, thigh, shin + foot, each side) about its joint, children following
   their parents, blended by the body model's skinning weights (``articulate``): wrong limb angles of the body
   estimate are turned, not smeared by offsets; by default (``pose_in_plane``) only in the image plane, about axes
   parallel to the optical axis: such a turn moves no vertex in depth, and a turn out of that plane changes only a
   limb's foreshortening, whose sign the silhouette cannot tell; the joints are where a segment's vertices share
   weight with its parent's (``segment_pivots``), the prior is the squared angles (``pose_weight``); the rotations
   stay free in the later stages;
3. smooth vertex offsets, defined on a coarse level of the mesh hierarchy (``mesh_ops.sampling``) and
   interpolated to every vertex with the hierarchy's barycentric up-sampling (834 vertices, then 3337); along
   the edges of the face and hands the offsets must (nearly) agree, so those parts move but keep their shape.

Terms (pixel distances at the fit resolution, robust Geman-McClure ``rho(d) = d^2 / (d^2 + s^2)`` so a bad
mask, a hole or a second person cannot drag the mesh far; the scale s is ``translation_robust_px`` for the
translation, ``pose_robust_px`` for the articulation and ``shape_robust_px`` per offset level: 20 px on the coarse
level lets a skirt or coat far outside the body pull the mesh out, 10 px on the finer one, and the cover term its
own, wider ``cover_robust_px`` (40 / 20 px) so a long coat's far mask pixels keep pulling; where s is larger than
``robust_px`` the image terms are multiplied by ``(s / robust_px)^2`` so that small residuals keep their weight
against the priors):

* ``outside``: every vertex's projection should lie inside the mask: the distance transform of the mask's
  complement, sampled bilinearly at the projected vertices (pulls the mesh in);
* ``cover``: every mask pixel should be covered: mask pixels outside the mesh's silhouette pull the nearest
  silhouette-contour vertex (pulls the mesh out; contour and assignments refreshed every ``refresh_every``);
* ``keypoints``: optional 2D reprojection of the body model's COCO-17 joints (regressor on the mesh);
* ``smooth``: squared uniform Laplacian of the offsets (divided by the squared mean edge), ``offset``: their
  squared size over ``offset_scale_m``, ``rigid``: squared offset differences along face and hand edges; the
  depth component of the offsets is only regularised.

What the image cannot tell stays as it was (``keep_depth``): the silhouette terms move the translation and the
offsets only across the camera's optical axis; along it (depth, and so the projected size) only the keypoints and
the ``height`` term (the person's height in the image, which clothing hardly changes) move it, against a ``depth``
prior of ``depth_sigma_rel`` times the distance, bounded beyond ``depth_robust`` sigmas. Without this a garment's
silhouette (a coat, a dress) pulled the whole mesh toward the camera to cover more pixels.

The fit checks its own result (habit 9): when the silhouette IoU against the mask does not improve by
``min_iou_gain``, or the result fails one of the checks beyond the IoU (``report["checks"]``, figures of
``mgt.fitting.quality``: the centroid moved along the ray by more than ``max_depth_change_rel`` of its distance,
the size changed outside ``scale_range``, more than ``max_stretched_share`` of the faces stretched by an edge over
``stretch_ratio`` times, the joints moved away from the keypoints), the input mesh is returned unchanged and the
report says why.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from mesh_ops.checks import check_mesh
from mesh_ops.projection import project
from mesh_ops.rotations import exp_so3
from mesh_ops.sparse_solve import SparseMatrix
from mesh_ops.topology import uniform_laplacian
from mgt.fitting.lbfgs import lbfgs
from mgt.fitting.problem import geman_mcclure, sample_map
from mgt.render.camera import Camera


@dataclass
class ImageFitConfig:
    """Settings of ``fit_to_image`` (defaults chosen on validation samples; see docs/experiments.md)."""

    max_side: int = 320  # the fit runs at this image resolution at most (longer side, pixels)
    translation_iters: int = 20
    pose_iters: int = 20  # articulation stage: rotations of the limb segments about their joints (0: off)
    pose_weight: float = 1.0  # its prior: squared rotation angles (radians^2), summed over the segments
    shape_iters: tuple[int, ...] = (30, 30)  # L-BFGS iterations per offset level, coarse first
    levels: tuple[int, ...] = (2, 1)  # hierarchy levels that carry the offsets, coarse first
    warm_translation_iters: int = 0  # with a warm start (the previous video frame's fit): fewer iterations
    warm_shape_iters: tuple[int, ...] = (10, 10)
    refresh_every: int = 10  # re-rasterize the silhouette (contour, coverage) after this many iterations
    robust_px: float = 6.0  # Geman-McClure scale of the silhouette and keypoint distances, pixels
    translation_robust_px: float = 40.0  # the same for the translation stage (large initial misalignment)
    pose_robust_px: float = 0.0  # the same for the articulation stage (0: ``robust_px``)
    # per offset level (coarse first; empty: ``robust_px`` for all): the coarse level reaches garments ~20 px out
    shape_robust_px: tuple[float, ...] = (20.0, 10.0)
    # the cover term's own scale per offset level (empty: ``shape_robust_px``): a wider one lets mask pixels far
    # outside the mesh (a long coat) pull it out while the outside and outline terms stay as robust
    cover_robust_px: tuple[float, ...] = (40.0, 20.0)
    outside_weight: float = 1.0
    outline_weight: float = 3.0  # the mesh's outline vertices onto the mask's outline (signed distance)
    # outline vertices only on the occluding contour (edges between a face turned toward the camera and one turned
    # away): the rim of faces under the silhouette's edge pixels lies ~1 px inside the outline on average, which
    # pulls the mesh ~1 px larger all round. Off by default: val IoU 0.964 -> 0.974 and pred->GT 0.884x -> 0.873x,
    # test IoU 0.961 -> 0.970 with the 3D distances level, but a mesh displaced 15 cm in depth is left 3.2 cm too
    # far instead of 0.5 cm (docs/experiments.md, 2026-12-22)
    outline_contour: bool = False
    cover_weight: float = 5.0  # 1 before 2026-12-22 (val: a coat's far mask pixels were left uncovered)
    keypoint_weight: float = 2.0  # 0.5 before 2026-12-23: with the depth on the keypoints alone they need more say
    smooth_weight: float = 2.0
    offset_weight: float = 0.01
    offset_scale_m: float = 0.05
    rigid_weight: float = 100.0  # offset differences along face and hand edges: they move, not deform
    cover_samples: int = 3000  # uncovered mask pixels used per refresh
    # vertex groups that keep their shape (``mgt.body.groups``); the feet since 2026-12-23: a shoe's mask pulled
    # the soles' short edges 3-5x long (test 40: 0.5-1 % of the faces stretched over 3x, docs/experiments.md)
    exclude: tuple[str, ...] = ("face", "hand", "foot")
    min_iou_gain: float = 0.0  # accept the fit only if the silhouette IoU improves by more than this
    min_start_iou: float = 0.2  # a mask overlapping the reconstruction less than this is not its person's
    max_translation_m: float = 1.5  # a fit that moves the mesh farther is refused (a wrong mask or camera)
    # depth and overall size are what a silhouette cannot tell (a coat or dress covers more pixels when the mesh
    # comes nearer): with ``keep_depth`` the silhouette terms move the mesh only across the camera's optical axis;
    # along it, only the keypoints and the height move it, against a prior of ``depth_sigma_rel`` times the mesh's
    # distance (the estimate's own uncertainty). Off: the translation follows the silhouette too
    # (before 2026-12-23; a child pulled 42 cm toward the camera on a hold-out, docs/experiments.md)
    keep_depth: bool = True
    # the prior's width: the body estimate's depth uncertainty, relative (a good estimator's, ~3 %; raise it for an
    # estimate whose projected size is off: the generator's default estimator, 5-15 % depth error, is best served
    # by ~0.1, docs/experiments.md 2026-12-23)
    depth_sigma_rel: float = 0.03
    # the prior is quadratic near 0 and, beyond ``depth_robust`` sigmas, bounded (Geman-McClure; 0: quadratic): a
    # small disagreement of the height with the estimate (noise: hair, shoes, limb angles) leaves the depth nearly
    # as it was; a large one (the estimate's projected size plainly wrong) moves it as far as the evidence says
    depth_robust: float = 2.0
    # the one silhouette figure that clothing hardly changes: the person's height in the image (head to soles; a
    # coat or dress widens the mask, it does not lengthen it). Where the mask touches neither the top nor the bottom
    # border, the ``height`` term pulls the vertical extent of the network's own shape (without the fit's offsets and
    # limb turns), moved by the fit's translation, to the mask's:
    # ``height_weight * 9 rho(r^2)`` with ``r = (h_mesh / h_mask - 1) / height_sigma_rel`` and rho Geman-McClure at 3
    # (quadratic near 0, bounded); it moves the depth (neither the offsets nor the limbs can meet it by stretching or
    # bending). Its noise (hair, shoes, the estimate's limb angles) is ~3 %, as large as a good estimate's depth error
    height_weight: float = 1.0
    height_sigma_rel: float = 0.03
    # the height term's weight by the mismatch at the start, (lo, hi): 0 below lo (the estimate's depth is trusted:
    # that much mismatch is its own size and limb angles: the accurate preset's network meshes median 3 %, p90 6 %,
    # the GT mesh's own 0.5 %), 1 above hi (plainly off: corrected all the way),
    # smoothstep between; None: always 1. (0.03, 0.05) since 2026-12-24: accurate preset test 0-59 Chamfer without
    # ICP 2.80 -> 2.72 cm, worse than the network on 40 -> 27 % of the samples, after ICP 6.8 -> 7.5 % better than
    # it; default test 0-39 5.42 -> 5.53, after ICP 9.4 -> 8.6 % (docs/experiments.md)
    height_gate_rel: tuple | None = (0.03, 0.05)
    # the limb segments turn only in the image plane (about axes parallel to the optical axis): such a turn moves no
    # vertex along the axis, and it is what a silhouette tells; a turn out of the plane changes only the limb's
    # foreshortening, whose sign the silhouette cannot tell: with 3 angles the turns moved the mesh's centroid up to
    # 2.8 cm along the axis with the height term gated off. Chosen on validation splits (seed 7); accurate preset
    # test 200: the fit's un-aligned Chamfer at most the network's on 73.0 -> 85.0 % of the samples, after ICP
    # 8.7 -> 10.4 % better than the network; default test 0-99: 5.58 -> 5.61 cm without ICP, 1.655 -> 1.672 after.
    # False: the fit before 2026-12-24 (docs/experiments.md)
    pose_in_plane: bool = True
    depth_weight: float = 1.0
    # "never worse" beyond the IoU (habit 9): the fit is refused, and the network's output kept, when it moves the
    # centroid along the ray by more than ``max_depth_change_rel`` of its distance, changes the size (RMS radius)
    # outside ``scale_range``, stretches more than ``max_stretched_share`` of the faces by an edge over
    # ``stretch_ratio`` times the network's length, or worsens the keypoint reprojection by more than
    # ``max_keypoint_worsening_px`` (pixels of the input image)
    max_depth_change_rel: float = 0.3
    scale_range: tuple[float, float] = (0.8, 1.35)
    stretch_ratio: float = 3.0
    # the ``stretch`` term: every edge longer than ``stretch_free`` times its length in the network's output costs
    # ``stretch_weight * (ratio - stretch_free)^2`` (summed over the edges): a garment's mask pulls the mesh's
    # outline out, never tears a flap off it (before 2026-12-23, 0.5-1 % of the faces stretched over 3x, mostly
    # the soles under a shoe's mask)
    stretch_free: float = 2.5
    stretch_weight: float = 0.1
    max_stretched_share: float = 0.001
    max_keypoint_worsening_px: float = 3.0
    history: int = 10

    def __post_init__(self):
        if self.max_side < 32 or self.refresh_every < 1 or self.history < 1:
            raise ValueError("max_side must be >= 32, refresh_every and history >= 1")
        for name in ("shape_robust_px", "cover_robust_px"):  # one scale per offset level, or () for the default
            scales = tuple(float(x) for x in getattr(self, name))
            if scales and (len(scales) != len(self.levels) or not all(x > 0 for x in scales)):
                raise ValueError(f"{name} {scales}: one scale > 0 per level {self.levels}, or ()")
            setattr(self, name, scales)
        if len(self.shape_iters) != len(self.levels) or len(self.warm_shape_iters) != len(self.levels):
            raise ValueError(f"shape_iters {self.shape_iters}, warm_shape_iters {self.warm_shape_iters} and levels "
                             f"{self.levels} must have the same length")
        lo, hi = (float(x) for x in self.scale_range)
        if not 0 < lo <= 1 <= hi:
            raise ValueError(f"scale_range {self.scale_range}: expected (lo, hi) with 0 < lo <= 1 <= hi")
        self.scale_range = (lo, hi)
        if not self.stretch_free >= 1:
            raise ValueError("stretch_free must be >= 1")
        for name in ("robust_px", "translation_robust_px", "offset_scale_m", "max_translation_m", "depth_sigma_rel",
                     "height_sigma_rel",
                     "max_depth_change_rel", "stretch_ratio", "max_keypoint_worsening_px"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        if self.height_gate_rel is not None:
            lo, hi = (float(x) for x in self.height_gate_rel)
            if not 0 <= lo < hi:
                raise ValueError(f"height_gate_rel {self.height_gate_rel}: expected (lo, hi) with 0 <= lo < hi")
            self.height_gate_rel = (lo, hi)
        if not self.depth_robust >= 0:
            raise ValueError("depth_robust must be >= 0 (0: a quadratic prior)")
        if not self.pose_robust_px >= 0:
            raise ValueError("pose_robust_px must be >= 0 (0: robust_px)")
        if self.pose_iters < 0:
            raise ValueError("pose_iters must be >= 0")
        if not 0 <= self.max_stretched_share <= 1:
            raise ValueError("max_stretched_share must be in [0, 1]")
        for name in ("rigid_weight", "outside_weight", "outline_weight", "cover_weight", "keypoint_weight",
                     "smooth_weight", "offset_weight", "pose_weight", "depth_weight", "stretch_weight",
                     "height_weight"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0")


@dataclass
class FitOperators:
    """Topology-derived operators of ``fit_to_image``, built once per template (``fit_operators``)."""

    up: list  # per level in ``cfg.levels``: (n, n_l) ``SparseMatrix`` interpolation to the full mesh
    laplacian: SparseMatrix  # (n, n) uniform Laplacian I - D^-1 A
    rigid_edges: torch.Tensor  # (E, 2) int64: edges between two vertices that keep their shape (face, hands)
    mean_edge: float
    segment_weights: torch.Tensor | None = None  # (n, S + 1) limb-segment weights, column 0 the torso
    segment_parents: tuple = ()  # (S + 1,) parent column per segment (-1 for the torso), parents first
    faces: np.ndarray | None = None  # (m, 3) the template's faces (hierarchy level 0)
    edges: torch.Tensor | None = None  # (E, 2) int64 the template's edges (the stretch term)
    _adjacency: tuple | None = field(default=None, repr=False)
    _differences: dict = field(default_factory=dict, repr=False)

    def differences(self, name: str) -> SparseMatrix | None:
        """The (E, n) signed incidence matrix of ``edges`` (``"edges"``) or ``rigid_edges`` (``"rigid"``): row k
        is ``x[a_k] - x[b_k]``, built on first use: one sparse product forward and one backward, instead of two
        gathers and their scattered (index_put) backward, the largest single cost of an evaluation before."""
        if name not in self._differences:
            e = self.edges if name == "edges" else self.rigid_edges
            if e is None or not len(e):
                self._differences[name] = None
            else:
                import scipy.sparse as sp

                e = e.numpy()
                rows = np.repeat(np.arange(len(e)), 2)
                vals = np.tile([1.0, -1.0], len(e))
                self._differences[name] = SparseMatrix(sp.csr_matrix((vals, (rows, e.reshape(-1))),
                                                                     shape=(len(e), self.laplacian.shape[0])))
        return self._differences[name]

    def face_adjacency(self) -> tuple:
        """((F, 2) faces sharing an edge, (F, 2) that edge) of the template (trimesh), built on first use."""
        if self._adjacency is None:
            import trimesh

            self._adjacency = trimesh.graph.face_adjacency(faces=self.faces, return_edges=True)
        return self._adjacency


def fit_operators(hierarchy, fixed: np.ndarray | None, levels=(2, 1), segments=None) -> FitOperators:
    """Up-sampling chains, Laplacian and free-vertex mask for a template's hierarchy (``mesh_ops.sampling``);
    ``segments``: optional ``(weights (n, S + 1), parents)`` of ``mgt.body.groups.limb_segments`` for the
    articulation stage."""
    n = hierarchy.sizes[0]
    ups = []
    for lv in levels:
        if not 0 <= lv < hierarchy.num_levels:
            raise ValueError(f"levels: {lv} is not a level of the hierarchy (0..{hierarchy.num_levels - 1})")
        ups.append(SparseMatrix(hierarchy.upsampler(lv)))
    e = hierarchy.edges[0]
    lap = uniform_laplacian(n, e)
    v = hierarchy.vertices[0]
    mean_edge = float(np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1).mean())
    fixed = np.zeros(n, bool) if fixed is None else np.asarray(fixed, dtype=bool)
    if fixed.shape != (n,):
        raise ValueError(f"fixed: expected ({n},) bool, got {fixed.shape}")
    rigid = torch.from_numpy(e[fixed[e[:, 0]] & fixed[e[:, 1]]].astype(np.int64))
    seg_w, seg_p = None, ()
    if segments is not None:
        seg_w = torch.as_tensor(np.asarray(segments[0], dtype=np.float64))
        seg_p = tuple(int(x) for x in segments[1])
        if seg_w.shape != (n, len(seg_p)) or any(not -1 <= q < k for k, q in enumerate(seg_p)):
            raise ValueError(f"segments: expected ({n}, S) weights and S parent columns (parents first)")
    return FitOperators(up=ups, laplacian=SparseMatrix(lap), rigid_edges=rigid, mean_edge=mean_edge,
                        segment_weights=seg_w, segment_parents=seg_p, faces=hierarchy.faces[0],
                        edges=torch.from_numpy(np.asarray(e, dtype=np.int64)))


def template_fit_operators(body_model, ratios, cfg: ImageFitConfig | None = None) -> FitOperators:
    """``fit_operators`` of a body model's template: its hierarchy (``ratios``, from the cache), the vertex groups
    that keep their shape (``cfg.exclude``) and its limb segments."""
    from mesh_ops.sampling import load_or_build_hierarchy
    from mgt.body.groups import limb_segments, vertex_groups

    cfg = cfg or ImageFitConfig()
    hierarchy = load_or_build_hierarchy(body_model.template_vertices, body_model.faces, tuple(ratios))
    names, weights, parents = limb_segments(body_model)
    return fit_operators(hierarchy, vertex_groups(body_model, cfg.exclude), cfg.levels,
                         segments=(weights, parents) if len(names) > 1 else None)


def segment_pivots(vertices: np.ndarray, weights: np.ndarray, parents) -> np.ndarray:
    """(S + 1, 3) joint of each segment: the centroid of the vertices it shares with its parent (weighted by the
    product of the two segments' weights; the torso's row is its centroid)."""
    v = np.asarray(vertices, np.float64)
    w = np.asarray(weights, np.float64)
    out = np.empty((w.shape[1], 3))
    for k, q in enumerate(parents):
        share = w[:, k] * (w[:, q] if q >= 0 else 1.0)
        if share.sum() < 1e-9:  # no overlap: the segment's own centroid
            share = w[:, k]
        out[k] = share @ v / max(share.sum(), 1e-12)
    return out


def articulate(base: torch.Tensor, rotvecs: torch.Tensor, weights: torch.Tensor, pivots: torch.Tensor,
               parents) -> torch.Tensor:
    """Vertices (n, 3) with each limb segment turned about its joint, children following their parents,
    blended by the segment weights (linear blend skinning). ``rotvecs`` (S, 3) for the segments after the torso."""
    rots = exp_so3(rotvecs)
    eye = torch.eye(3, dtype=base.dtype)
    A, b = [eye], [torch.zeros(3, dtype=base.dtype)]
    for k in range(1, len(parents)):
        q = parents[k]
        r, p = rots[k - 1], pivots[k]
        A.append(A[q] @ r)
        b.append(A[q] @ (p - r @ p) + b[q])
    # sum_s w_s (A_s x + b_s) = (sum_s w_s [A_s | b_s]) [x; 1]: blend the (S + 1) transforms per vertex (one matrix
    # product), then apply each vertex's own (3 x 4) - 3x faster forward and backward than moving every vertex by
    # every segment
    T = torch.cat([torch.stack(A), torch.stack(b)[:, :, None]], dim=2).reshape(len(parents), 12)
    blend = (weights @ T).reshape(-1, 3, 4)  # (n, 3, 4)
    return torch.einsum("nij,nj->ni", blend, torch.cat([base, torch.ones_like(base[:, :1])], dim=1))


def _resize_mask(mask: np.ndarray, camera: Camera, max_side: int) -> tuple[np.ndarray, Camera]:
    import cv2

    cam = camera.resized(max_side)
    if (cam.width, cam.height) == (camera.width, camera.height):
        return mask, cam
    m = cv2.resize(mask.astype(np.uint8), (cam.width, cam.height), interpolation=cv2.INTER_AREA)
    return m > 0, cam


def silhouette(vertices: np.ndarray, faces: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) bool silhouette and (H, W) int32 face ids of a mesh at the pixel centres (z-buffer,
    ``mgt.render.raster.face_ids``: the ray caster's answer, faster)."""
    from mgt.render.raster import face_ids

    face_id = face_ids(vertices, faces, camera)
    return face_id >= 0, face_id


def occluding_contour(vertices: np.ndarray, faces: np.ndarray, camera: Camera, adjacency=None) -> np.ndarray:
    """Sorted vertex ids (k,) on the mesh's occluding contour seen from ``camera``: the endpoints of every edge
    shared by a face turned toward the camera centre and one turned away. ``vertices`` (n, 3), ``faces`` (m, 3);
    ``adjacency``: ``trimesh.graph.face_adjacency(faces, return_edges=True)`` when known
    (``FitOperators.face_adjacency``), else computed here."""
    if adjacency is None:
        import trimesh

        adjacency = trimesh.graph.face_adjacency(faces=faces, return_edges=True)
    pairs, edges = adjacency
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centre = -camera.R.T @ camera.t
    front = np.einsum("ij,ij->i", normal, centre - tri.mean(1)) > 0
    return np.unique(edges[front[pairs[:, 0]] != front[pairs[:, 1]]])


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1.0 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def _sample_map(dmap: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear samples (N,) of an (H, W) distance map at pixel positions uv (N, 2). Outside the image the
    distance grows with the distance to the image's edge where the edge is outside the mask; where the mask
    reaches the edge (a body cut off by the frame) nothing is known beyond it and the edge value is kept."""
    h, w = dmap.shape
    u = uv[:, 0].clamp(0, w - 1)
    v = uv[:, 1].clamp(0, h - 1)
    beyond = torch.stack([uv[:, 0] - u, uv[:, 1] - v], dim=1).norm(dim=1)
    # one bilinear gather: 0.7x the time of four gathers, forward and backward, the same values
    # (tests/test_image_fit.py)
    d = sample_map(dmap, torch.stack([u, v], dim=1)[None])[0]
    return d + beyond * (d > 0)


class _Diverged(Exception):
    """The fit's parameters became non-finite."""


class _Silhouette:
    """Targets of the silhouette terms for the current mesh: refreshed every few iterations."""

    def __init__(self, mask: np.ndarray, cfg: ImageFitConfig, rng: np.random.Generator, adjacency=None):
        import cv2

        self.mask = mask
        self.cfg = cfg
        self.rng = rng
        self.adjacency = adjacency  # the template's face adjacency (``outline_contour``; None: computed each time)
        outside = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)  # 0 inside the mask
        inside = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5)  # 0 outside the mask
        self.dist_out = torch.from_numpy(outside.astype(np.float64))
        # signed distance to the mask's outline; bilinear samples cross zero on the pixel edges between the
        # last mask pixel (-1) and the first outside pixel (+1)
        self.sdf = torch.from_numpy((outside - inside).astype(np.float64))
        self.rim = torch.zeros(0, dtype=torch.long)
        self.contour = torch.zeros(0, dtype=torch.long)
        self.targets = torch.zeros((0, 2), dtype=torch.float64)

    def refresh(self, vertices: np.ndarray, faces: np.ndarray, camera: Camera, uv: np.ndarray) -> float:
        """Recompute contour vertices and the uncovered mask pixels they are pulled to; returns the IoU."""
        import cv2
        from scipy.spatial import cKDTree

        sil, face_id = silhouette(vertices, faces, camera)
        edge = sil & ~cv2.erode(sil.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        contour = np.unique(faces[face_id[edge]].ravel()) if edge.any() else np.zeros(0, np.int64)
        if len(contour):  # rim: contour vertices that project onto the silhouette's outline (within 1 px)
            to_edge = cv2.distanceTransform((~edge).astype(np.uint8), cv2.DIST_L2, 3)
            px = np.clip(np.rint(uv[contour]).astype(np.int64), 0, [camera.width - 1, camera.height - 1])
            rim = contour[to_edge[px[:, 1], px[:, 0]] <= 1.0]
            if self.cfg.outline_contour:
                on_contour = np.isin(rim, occluding_contour(vertices, faces, camera, self.adjacency))
                rim = rim[on_contour] if on_contour.any() else rim
            self.rim = torch.from_numpy(rim.astype(np.int64))
        else:
            self.rim = torch.zeros(0, dtype=torch.long)
        uncovered = np.argwhere(self.mask & ~sil)  # (P, 2) rows, cols
        if len(uncovered) > self.cfg.cover_samples:
            uncovered = uncovered[self.rng.choice(len(uncovered), self.cfg.cover_samples, replace=False)]
        if len(contour) and len(uncovered):
            _, nearest = cKDTree(uv[contour]).query(uncovered[:, ::-1].astype(np.float64))
            self.contour = torch.from_numpy(contour[nearest].astype(np.int64))
            self.targets = torch.from_numpy(uncovered[:, ::-1].astype(np.float64))
        else:
            self.contour = torch.zeros(0, dtype=torch.long)
            self.targets = torch.zeros((0, 2), dtype=torch.float64)
        return iou(sil, self.mask)


def _checks(before: np.ndarray, after: np.ndarray, faces: np.ndarray, centre: np.ndarray, cfg: ImageFitConfig,
            keypoints, regressor, camera: Camera) -> dict:
    """The fit's "never worse" figures beyond the IoU (``mgt.fitting.quality``) and the ones that fail."""
    from mgt.fitting.quality import depth_and_scale, stretched_face_share

    out = {**depth_and_scale(before, after, centre),
           "stretched_share": stretched_face_share(before, after, faces, cfg.stretch_ratio)}
    failed = []
    if abs(out["depth_change_rel"]) > cfg.max_depth_change_rel:
        failed.append(f"the fit moved the mesh {abs(out['depth_change_m']):.2f} m along the camera ray "
                      f"({abs(out['depth_change_rel']):.0%} of its distance, over {cfg.max_depth_change_rel:.0%}): "
                      "depth is what the silhouette cannot tell")
    lo, hi = cfg.scale_range
    if not lo <= out["scale"] <= hi:
        failed.append(f"the fit changed the mesh's size by {out['scale']:.2f}x (outside {lo}..{hi})")
    if out["stretched_share"] > cfg.max_stretched_share:
        failed.append(f"the fit stretched {out['stretched_share']:.2%} of the faces by an edge over "
                      f"{cfg.stretch_ratio:g}x (over {cfg.max_stretched_share:.2%})")
    if keypoints is not None:
        kp = np.asarray(keypoints, dtype=np.float64)
        conf = kp[:, 2]
        if conf.sum() > 0:
            W = np.asarray(regressor, dtype=np.float64)
            err = [float((np.linalg.norm(camera.project(W @ v)[0] - kp[:, :2], axis=1) * conf).sum() / conf.sum())
                   for v in (before, after)]
            out["keypoints_px_before"], out["keypoints_px_after"] = err
            if err[1] > err[0] + cfg.max_keypoint_worsening_px:
                failed.append(f"the fit moved the joints away from the keypoints ({err[0]:.1f} -> {err[1]:.1f} px)")
    out["failed"] = failed
    return out


def fit_to_image(vertices, faces, camera: Camera, mask, operators: FitOperators, keypoints=None,
                 regressor=None, cfg: ImageFitConfig | None = None, warm: dict | None = None,
                 seed: int = 0) -> tuple[np.ndarray, dict]:
    """Fit ``vertices`` (n, 3) to the person ``mask`` (H, W) of the image seen by ``camera``.

    Args:
        vertices: (n, 3) world positions (the network's output); faces: (m, 3) template faces.
        camera: the image's camera; mask: (H, W) bool (non-zero = person), the image's size.
        operators: ``fit_operators(hierarchy, fixed, cfg.levels)`` of the template (built once, reused).
        keypoints: optional (17, 3) COCO-17 pixels + confidence; regressor: (17, n) joint regressor (needed with
            keypoints, e.g. ``body_model.keypoint_regressor()``).
        cfg: ``ImageFitConfig``. warm: the ``"state"`` of the previous video frame's result (warm start).
        seed: seeds the subsampling of uncovered mask pixels.
    Returns:
        (fitted vertices (n, 3) float64, report dict: ``accepted``, ``reason``, ``iou_before``, ``iou_after``,
        translation (3,), offset statistics, per-stage losses, ``seconds``, ``state`` (for the next frame)).
    """
    cfg = cfg or ImageFitConfig()
    t0 = time.perf_counter()
    v0, f = check_mesh(vertices, faces, min_vertices=3, allow_degenerate=True)
    m = np.asarray(mask)
    if m.shape != (camera.height, camera.width):
        raise ValueError(f"mask: {m.shape[1::-1]} pixels, the camera is {camera.width} x {camera.height}")
    m = m > 0
    if m.sum() < 16:
        return v0.copy(), {"accepted": False, "reason": "the mask is (almost) empty", "iou_before": None,
                           "iou_after": None, "seconds": 0.0}
    m, cam = _resize_mask(m, camera, cfg.max_side)
    if len(operators.up) != len(cfg.levels) or operators.laplacian.shape[0] != len(v0):
        raise ValueError("operators: built for another template or other levels (fit_operators)")
    K, R, tc = (torch.from_numpy(np.asarray(a, dtype=np.float64)) for a in (cam.K, cam.R, cam.t))
    base = torch.from_numpy(v0)
    kp = conf = W = None
    if keypoints is not None:
        if regressor is None:
            raise ValueError("regressor: needed with keypoints (body_model.keypoint_regressor())")
        kp_arr = np.asarray(keypoints, dtype=np.float64)
        if kp_arr.shape != (17, 3) or not np.isfinite(kp_arr).all():
            raise ValueError(f"keypoints: expected finite (17, 3) pixels + confidence, got {kp_arr.shape}")
        sxy = np.array([cam.width / camera.width, cam.height / camera.height])
        kp = torch.from_numpy(kp_arr[:, :2] * sxy + 0.5 * sxy - 0.5)  # to fit-resolution pixels
        conf = torch.from_numpy(kp_arr[:, 2])
        W = torch.from_numpy(np.asarray(regressor, dtype=np.float64))
    sil_state = _Silhouette(m, cfg, np.random.default_rng(seed),
                            operators.face_adjacency() if cfg.outline_contour else None)
    robust = {"s": cfg.robust_px}
    h2 = operators.mean_edge ** 2

    centre = -cam.R.T @ cam.t  # the camera centre, world coordinates
    optical_axis = torch.from_numpy(np.asarray(cam.R, dtype=np.float64)[2].copy())  # the camera's z axis, world
    ray = depth_sigma = None
    if cfg.keep_depth:
        # "depth" is along the camera's optical axis: a pinhole image scales with 1 / z_camera, and a move across
        # the axis only shifts it (the ray through the centroid is not enough: a move across that ray that changes
        # z_camera still rescales an off-centre body, and a size term then pulls the mesh sideways to do it)
        axis = np.asarray(cam.R, dtype=np.float64)[2]  # the camera's z axis in world coordinates
        depth_sigma = cfg.depth_sigma_rel * max(float((v0.mean(0) - centre) @ axis), 1e-3)
        ray = torch.from_numpy(axis.copy())
    height = None
    rows_in = np.nonzero(m.any(axis=1))[0]
    if cfg.keep_depth and cfg.height_weight > 0 and len(rows_in) and rows_in[0] > 0 and rows_in[-1] < m.shape[0] - 1:
        height = {"px": float(max(rows_in[-1] - rows_in[0], 1))}  # first to last row centre, as the mesh's extent
    stretch = None
    if cfg.stretch_weight > 0 and operators.edges is not None and len(operators.edges):
        e = operators.edges
        if int(e.max()) >= len(v0):
            raise ValueError("operators: the edges were built for another template")
        length = (base[e[:, 0]] - base[e[:, 1]]).norm(dim=1)
        length = length.clamp_min(0.05 * operators.mean_edge)
        stretch = {"diff": operators.differences("edges"), "length": length,
                   "free_l2": (cfg.stretch_free * length) ** 2}
    trans = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    coarse = [torch.zeros((u.shape[1], 3), dtype=torch.float64, requires_grad=True) for u in operators.up]
    articulated = operators.segment_weights is not None and cfg.pose_iters > 0
    rot = pivots = None
    if articulated:
        if operators.segment_weights.shape[0] != len(v0):
            raise ValueError("operators: the limb segments were built for another template")
        # in the image plane only (``pose_in_plane``): one angle per segment about the optical axis
        rot = torch.zeros((len(operators.segment_parents) - 1, 1 if cfg.pose_in_plane else 3), dtype=torch.float64,
                          requires_grad=True)
        pivots = torch.from_numpy(segment_pivots(v0, operators.segment_weights.numpy(), operators.segment_parents))
    if warm is not None:
        with torch.no_grad():
            trans.copy_(torch.as_tensor(warm["translation"]))
            for c, w in zip(coarse, warm["coarse"], strict=True):
                if tuple(w.shape) == tuple(c.shape):
                    c.copy_(w)
            if rot is not None and warm.get("rotations") is not None and warm["rotations"].shape == rot.shape:
                rot.copy_(warm["rotations"])

    def offsets() -> torch.Tensor:
        return sum(u @ c for u, c in zip(operators.up, coarse, strict=True))

    def current_posed() -> torch.Tensor:
        if rot is None:
            return base
        rotvecs = rot * optical_axis if cfg.pose_in_plane else rot  # (S, 3)
        return articulate(base, rotvecs, operators.segment_weights, pivots, operators.segment_parents)

    def current() -> torch.Tensor:
        return current_posed() + trans + offsets()

    def placed_height() -> torch.Tensor:
        """The vertical extent in pixels of the network's own shape (no offsets, no turned limbs: they would meet
        the height by bending) moved by the translation, between its extreme vertices (a soft maximum over the flat
        soles' many vertices sits pixels beyond): what the ``height`` term compares with the mask's."""
        rows = project(base + trans, K, R, tc, min_depth=1e-3)[0][:, 1]
        return rows.max() - rows.min()

    if height is not None:
        with torch.no_grad():
            height["start"] = float(placed_height() / height["px"] - 1.0)
        height["gate"] = 1.0
        if cfg.height_gate_rel is not None:
            lo, hi = cfg.height_gate_rel
            x = min(max((abs(height["start"]) - lo) / (hi - lo), 0.0), 1.0)
            height["gate"] = x * x * (3.0 - 2.0 * x)

    def terms(v: torch.Tensor, with_shape: bool, d: torch.Tensor | None = None,
              lap_d: torch.Tensor | None = None) -> dict:
        """The energy's parts at vertices ``v``; ``d`` / ``lap_d``: the offsets and their Laplacian when known."""
        s2 = robust["s"]
        v_kp = v
        if ray is not None:  # the silhouette cannot tell depth: no gradient along the optical axis (``ray``),
            along = (trans @ ray) * ray  # neither for the translation nor for the offsets (off-centre vertices
            v = v - along + along.detach()  # brought nearer spread out in the image: a garment would pull them)
            if d is not None:
                along_d = (d @ ray)[:, None] * ray
                v = v - along_d + along_d.detach()
        uv, _ = project(v, K, R, tc, min_depth=1e-3)
        out = {"outside": geman_mcclure(_sample_map(sil_state.dist_out, uv) ** 2, s2).mean()}
        if len(sil_state.rim):
            out["outline"] = geman_mcclure(_sample_map(sil_state.sdf, uv[sil_state.rim]) ** 2, s2).mean()
        else:
            out["outline"] = v.sum() * 0.0
        if len(sil_state.contour):
            d2 = ((uv[sil_state.contour] - sil_state.targets) ** 2).sum(1)
            cs = robust.get("cover_s", s2)
            out["cover"] = (geman_mcclure(d2, cs).mean() * (len(sil_state.targets) / max(m.sum(), 1)) ** 0.5
                            * robust.get("cover_gain", 1.0))
        else:
            out["cover"] = v.sum() * 0.0
        if kp is not None:
            juv, _ = project(W @ v_kp, K, R, tc, min_depth=1e-3)
            rho = geman_mcclure(((juv - kp) ** 2).sum(1), s2)
            out["keypoints"] = (conf * rho).sum() / conf.sum().clamp_min(1e-9)
        if with_shape:
            if d is None:
                d = offsets()
            if lap_d is None:
                lap_d = operators.laplacian @ d
            out["smooth"] = (lap_d * lap_d).sum() / (len(lap_d) * h2)
            rigid_diff = operators.differences("rigid")
            if rigid_diff is not None:  # face and hands: offsets (nearly) equal along their edges = moved, not deformed
                dd = rigid_diff @ d
                out["rigid"] = (dd * dd).sum() / (len(dd) * h2)
            out["offset"] = (d * d).sum() / (len(d) * cfg.offset_scale_m ** 2)
        if rot is not None:
            out["pose"] = (rot ** 2).sum()
        if stretch is not None and (with_shape or rot is not None):
            ev = stretch["diff"] @ v_kp
            l2 = (ev * ev).sum(1)
            # only edges beyond the free ratio cost (and have a gradient): the square roots for those alone
            over = torch.nonzero(l2.detach() > stretch["free_l2"])[:, 0]
            ratio = l2[over].sqrt() / stretch["length"][over]
            out["stretch"] = ((ratio - cfg.stretch_free) ** 2).sum()
        if ray is not None:
            r2 = ((trans @ ray) / depth_sigma) ** 2
            c = cfg.depth_robust
            out["depth"] = r2 if c <= 0 else c * c * geman_mcclure(r2, c)
        if height is not None and height["gate"] > 0:  # gated off: nothing to compute
            # robust (Geman-McClure at 3 sigma): a mask whose height is not the person's (a raised object, a
            # second person below) cannot drag the depth far
            r2 = (placed_height() / height["px"] - 1.0) ** 2 / cfg.height_sigma_rel ** 2
            out["height"] = 9.0 * height["gate"] * geman_mcclure(r2, 3.0)
        return out

    weights = {"outside": cfg.outside_weight, "outline": cfg.outline_weight, "cover": cfg.cover_weight,
               "keypoints": cfg.keypoint_weight,
               "smooth": cfg.smooth_weight, "offset": cfg.offset_weight, "rigid": cfg.rigid_weight,
               "pose": cfg.pose_weight, "depth": cfg.depth_weight, "stretch": cfg.stretch_weight,
               "height": cfg.height_weight}

    image_terms = ("outside", "outline", "cover", "keypoints")

    def total(parts: dict) -> torch.Tensor:
        gain = robust.get("gain", 1.0)
        return sum(weights[k] * (gain if k in image_terms else 1.0) * v for k, v in parts.items())

    def set_scale(scale: float, balance: bool = True, cover: float | None = None) -> None:
        # a larger robust scale s flattens rho near 0 by 1 / s^2: against the priors, the image terms are scaled
        # so small residuals weigh the same at every scale (the translation stage, without priors, needs none);
        # ``cover``: the cover term's own scale (its gain relative to the others' so that it, too, is balanced)
        robust["s"] = scale
        robust["gain"] = (scale / cfg.robust_px) ** 2 if balance else 1.0
        robust.pop("cover_s", None)
        robust.pop("cover_gain", None)
        if cover is not None and cover != scale:
            robust["cover_s"] = cover
            robust["cover_gain"] = (cover / scale) ** 2 if balance else 1.0

    last_iou = {}  # the IoU of the latest refresh: the current vertices' (the fitted mesh's after the last stage)

    def refresh() -> float:
        with torch.no_grad():
            v = current()
            uv, _ = project(v, K, R, tc, min_depth=1e-3)
        last_iou["value"] = sil_state.refresh(v.numpy(), f, cam, uv.numpy())
        return last_iou["value"]

    iou_start = refresh()  # the start's IoU: the network's output, or its warm-started placement
    iou_before = iou_start if warm is None else iou(silhouette(v0, f, cam)[0], m)  # the network's, for the check
    if iou_before < cfg.min_start_iou:
        return v0.copy(), {"accepted": False, "iou_before": iou_before, "iou_after": iou_before,
                           "reason": f"the mask hardly overlaps the reconstruction (IoU {iou_before:.3f} < "
                                     f"{cfg.min_start_iou}): another person, or a wrong camera; kept the network's "
                                     "output", "seconds": time.perf_counter() - t0}
    stages = []

    def stage_state(params: list, with_shape: bool):
        """A function of the stage's free ``params`` giving (vertices, offsets, their Laplacian or None).

        What the stage does not optimise (the rotations in the translation stage, the offset levels not free) is
        computed once, without gradient, so each L-BFGS evaluation does only the free part's sparse products.
        """
        free = [any(c is p for p in params) for c in coarse]
        rot_free = rot is not None and any(rot is p for p in params)
        with torch.no_grad():
            posed_fixed = None if rot_free else current_posed()
            d_fixed = sum((u @ c for u, c, fr in zip(operators.up, coarse, free, strict=True)
                           if not fr), torch.zeros_like(base))
            lap_fixed = operators.laplacian @ d_fixed if with_shape else None

        def state():
            posed = current_posed() if rot_free else posed_fixed
            d_free = [u @ c for u, c, fr in zip(operators.up, coarse, free, strict=True) if fr]
            if not d_free:
                return posed + trans + d_fixed, d_fixed, lap_fixed
            d_new = d_free[0] if len(d_free) == 1 else sum(d_free[1:], d_free[0])
            d = d_fixed + d_new
            lap_d = None if lap_fixed is None else lap_fixed + operators.laplacian @ d_new
            return posed + trans + d, d, lap_d

        return state

    def run(params: list, iters: int, with_shape: bool, name: str) -> None:
        done = 0
        state = stage_state(params, with_shape)

        def closure():
            for p in params:
                p.grad = None
            v, d, lap_d = state()
            loss = total(terms(v, with_shape, d, lap_d))
            loss.backward()
            return loss

        while done < iters:
            # each round starts a new L-BFGS memory: refresh() changes the targets
            lbfgs(closure, params, max_iter=min(cfg.refresh_every, iters - done),
                  max_eval=cfg.refresh_every * 5 // 4, history=cfg.history, tol_grad=1e-10, tol_change=1e-12)
            done += cfg.refresh_every
            if not all(bool(torch.isfinite(p).all()) for p in params):
                raise _Diverged
            refresh()
        with torch.no_grad():
            stages.append({"stage": name, "iterations": iters,
                           **{k: float(v) for k, v in terms(current(), with_shape).items()}})

    t_iters = cfg.translation_iters if warm is None else cfg.warm_translation_iters
    try:
        if t_iters > 0:
            set_scale(cfg.translation_robust_px, balance=False)
            run([trans], t_iters, False, "translation")
            set_scale(cfg.robust_px)
        joints = [] if rot is None else [rot]
        if rot is not None and warm is None:
            set_scale(cfg.pose_robust_px or cfg.robust_px)
            run([trans, rot], cfg.pose_iters, False, "pose")
        scales = cfg.shape_robust_px or (cfg.robust_px,) * len(cfg.levels)
        cover_scales = cfg.cover_robust_px or scales
        for lv, c, iters, scale, cover in zip(cfg.levels, coarse,
                                              cfg.shape_iters if warm is None else cfg.warm_shape_iters, scales,
                                              cover_scales, strict=True):
            if iters > 0:
                set_scale(scale, cover=cover)
                run([trans, c, *joints], iters, True, f"offsets level {lv}")
    except _Diverged:
        return v0.copy(), {"accepted": False, "iou_before": iou_before, "iou_after": iou_before, "stages": stages,
                           "reason": "the optimisation diverged (non-finite values); kept the network's output",
                           "seconds": time.perf_counter() - t0}
    with torch.no_grad():
        fitted = current().numpy().copy()
        d = offsets().numpy()
    # every stage ends with a refresh of the vertices that are now ``fitted``: its IoU is theirs (no render again)
    iou_after = last_iou["value"] if stages else iou(silhouette(fitted, f, cam)[0], m)
    moved = float(np.linalg.norm(trans.detach().numpy()))
    checks = _checks(v0, fitted, f, centre, cfg, keypoints, regressor, camera)
    # the share of the mesh the image does not show (cut off by the frame)
    checks["outside_image_share"] = float(np.mean(~camera.in_image(*camera.project(v0))))
    if height is not None:  # the network's own shape, placed: still taller / shorter than the person in the image?
        with torch.no_grad():
            checks["height_ratio"] = float(placed_height() / height["px"])
        checks["height_ratio_start"], checks["height_gate"] = 1.0 + height["start"], height["gate"]
    reason = None
    if iou_after <= iou_before + cfg.min_iou_gain:
        reason = f"the silhouette IoU did not improve ({iou_before:.4f} -> {iou_after:.4f}); kept the network's output"
    elif moved > cfg.max_translation_m:
        reason = (f"the fit moved the mesh {moved:.2f} m (over {cfg.max_translation_m} m): the mask or the camera "
                  "is probably wrong; kept the network's output")
    elif checks["failed"]:
        reason = "; ".join(checks["failed"]) + "; kept the network's output"
    accepted = reason is None
    report = {
        "checks": checks,
        "accepted": accepted,
        "reason": reason,
        "iou_before": iou_before, "iou_after": iou_after if accepted else iou_before, "iou_fitted": iou_after,
        "translation_m": trans.detach().numpy().tolist(),
        "offset_mean_m": float(np.linalg.norm(d, axis=1).mean()),
        "offset_max_m": float(np.linalg.norm(d, axis=1).max()),
        "stages": stages, "fit_resolution": [cam.width, cam.height], "seconds": time.perf_counter() - t0,
        "pose_deg": None if rot is None else [float(np.degrees(np.linalg.norm(r))) for r in rot.detach().numpy()],
        "state": {"translation": trans.detach().clone(), "coarse": [c.detach().clone() for c in coarse],
                  "rotations": None if rot is None else rot.detach().clone()},
    }
    return (fitted if accepted else v0.copy()), report
