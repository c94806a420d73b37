"""The body-fit problem: variables (``_State``), loss terms (``_Problem.losses``), initialisation, mask distance.

Owns the COCO-17 keypoints of a body (``keypoint_regressor``, ``body_keypoints``: the body model's public
``BodyModel.keypoint_regressor``), ``project_points``, and the problem the optimiser (``mgt.fitting.optimise``)
minimises: the Geman-McClure reprojection error, the joint-limit and pose priors (``mgt.body.skeleton``), the
phenotype prior, the silhouette term (distance transform of the mask's outside) and the temporal term. Stages with a
fixed phenotype and no mask compute the keypoints by forward kinematics (``BodyModel.keypoint_kinematics``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from mesh_ops.projection import project
from mesh_ops.rotations import exp_so3
from mgt.body.base import BodyModel, BodyParams
from mgt.body.pose_prior import load_pose_prior
from mgt.body.skeleton import anatomical_angles, joint_limits
from mgt.fitting.config import _NO_FIT_STEMS, MAJOR_BONES, FitConfig
from mgt.fitting.keypoints import N_KEYPOINTS
from mgt.render.camera import Camera

# Depth initialisation: COCO-17 segments (index pairs) in order of reliability (torso first: least foreshortened).
_TORSO_SEGMENTS = ((5, 11), (6, 12), (5, 12), (6, 11))
_LIMB_SEGMENTS = ((11, 13), (12, 14), (13, 15), (14, 16), (5, 7), (6, 8), (7, 9), (8, 10), (5, 6), (11, 12))


# ---------------------------------------------------------------------------------------------- keypoints
def keypoint_regressor(body: BodyModel) -> np.ndarray:
    """COCO-17 keypoint regressor of the body model: (17, n) float64 weights over the template vertices.

    ``keypoints = W @ vertices`` (rows sum to 1), rows in ``COCO17_NAMES`` order: ``BodyModel.keypoint_regressor``
    (built once per body model, a fraction of a second for Anny), with a ValueError for models without one.
    """
    if not isinstance(body, BodyModel):
        raise ValueError(f"body_model: expected a BodyModel, got {type(body).__name__}")
    try:
        return body.keypoint_regressor()
    except NotImplementedError as exc:
        raise ValueError(f"body_model: no COCO keypoint regressor for the {getattr(body, 'name', '?')!r} model "
                         "(only 'anny')") from exc


def body_keypoints(body: BodyModel, params: BodyParams | None = None, vertices=None) -> torch.Tensor:
    """The body's COCO-17 keypoints in 3D (world, metres): (B, 17, 3) float64.

    Args:
        body: the body model.
        params: ``BodyParams`` (batch B), or
        vertices: posed vertices (B, n, 3) or (n, 3) (then B = 1); differentiable.
    """
    w = torch.as_tensor(keypoint_regressor(body))
    if vertices is None:
        if params is None:
            raise ValueError("body_keypoints: give params or vertices")
        vertices = body.pose(params)
    v = torch.as_tensor(vertices, dtype=torch.float64)
    if v.dim() == 2:
        v = v[None]
    if v.shape[1:] != (body.n_vertices, 3):
        raise ValueError(f"vertices: expected (B, {body.n_vertices}, 3), got {tuple(v.shape)}")
    return torch.einsum("kn,bnd->bkd", w, v)


def project_points(camera: Camera, points) -> np.ndarray:
    """Pixel positions (N, 2) of world points (N, 3) (``mesh_ops.projection.project``; points behind the camera
    raise)."""
    uv, z = project(np.asarray(points, dtype=np.float64), camera.K, camera.R, camera.t)
    if (z <= 0).any():
        raise ValueError("points: some are behind the camera")
    return uv


# ---------------------------------------------------------------------------------------------- helpers
def _bone_indices(body: BodyModel, bones) -> list[int]:
    labels = list(body.bone_labels)
    if bones == "major":
        names = [b for b in MAJOR_BONES if b in labels]
    elif bones == "body":
        names = [b for b in labels if not b.split(".")[0].rstrip("0123456789-").startswith(_NO_FIT_STEMS)]
    elif isinstance(bones, (tuple, list)):
        unknown = [b for b in bones if b not in labels]
        if unknown:
            raise ValueError(f"cfg.bones: unknown bones {unknown[:5]}")
        names = list(bones)
    else:
        raise ValueError(f"cfg.bones: expected 'major', 'body' or a list of bone names, got {bones!r}")
    return [labels.index(b) for b in names]


def _anatomical_frames(body: BodyModel) -> np.ndarray | None:
    """(J, 3, 3) rows = anatomical axes in local rotation-vector coordinates, or None without the Anny skeleton."""
    j = len(body.bone_labels)
    try:
        cols = [anatomical_angles(body, np.tile(e, (j, 1))) for e in np.eye(3)]  # column c: frames[:, :, c]
    except ValueError:
        return None
    return np.stack(cols, axis=-1)


def _limits(body: BodyModel, idx: list[int]):
    """(frames (A, 3, 3), lo (A, 3), hi (A, 3), scale (A, 3)) as torch tensors for the active bones."""
    frames = _anatomical_frames(body)
    if frames is None:  # not the Anny skeleton: only the L2 prior, in the local axes
        a = len(idx)
        eye = torch.eye(3, dtype=torch.float64).repeat(a, 1, 1)
        big = torch.full((a, 3), math.pi, dtype=torch.float64)
        return eye, -big, big, torch.full((a, 3), 1.0, dtype=torch.float64)
    lo, hi = joint_limits(body)
    lo, hi = lo[idx], hi[idx]
    scale = np.maximum((hi - lo) / 2.0, math.radians(5.0))
    t = lambda x: torch.as_tensor(np.asarray(x), dtype=torch.float64)  # noqa: E731
    return t(frames[idx]), t(lo), t(hi), t(scale)


def _rotvec_to_matrix(v: torch.Tensor) -> torch.Tensor:
    return exp_so3(v)


def _matrix_to_rotvec(r: torch.Tensor) -> torch.Tensor:
    from roma import rotmat_to_rotvec

    return rotmat_to_rotvec(r)


def _unit(v: np.ndarray) -> np.ndarray | None:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else None


def _as_params(init, body: BodyModel) -> BodyParams:
    if init is None:
        return body.default_params()
    if isinstance(init, dict):
        try:
            init = BodyParams.from_dict(init)
        except ValueError as exc:
            raise ValueError(f"init: {exc}") from exc
    if not isinstance(init, BodyParams):
        raise ValueError(f"init: expected BodyParams or a body dict, got {type(init).__name__}")
    init = init.to(torch.float64)
    if init.batch_size != 1:
        raise ValueError(f"init: expected one body, got a batch of {init.batch_size}")
    try:
        body.check_params(init)
    except ValueError as exc:
        raise ValueError(f"init: {exc}") from exc
    return BodyParams(**{k: getattr(init, k).detach().clone() for k in
                         ("phenotype", "bone_rotations", "global_orient", "translation")})


def _mask_distance(mask, camera: Camera, name: str = "mask") -> np.ndarray:
    """(H, W) float64: each pixel's distance (pixels) to the nearest mask pixel (0 inside the mask)."""
    import cv2

    m = np.asarray(mask)
    if m.ndim == 3:
        m = m[..., 0]
    if m.shape != (camera.height, camera.width):
        raise ValueError(f"{name}: mask is {m.shape[1::-1]} pixels (w, h), the camera is "
                         f"{(camera.width, camera.height)}")
    m = m > 0
    if not m.any():
        raise ValueError(f"{name}: the mask is empty (no person pixel)")
    outside = (~m).astype(np.uint8)
    return cv2.distanceTransform(outside, cv2.DIST_L2, 5).astype(np.float64)


# ---------------------------------------------------------------------------------------------- the problem
@dataclass
class _Temporal:
    keypoints3d: torch.Tensor  # (17, 3) previous frame's 3D keypoints (world)


@dataclass
class _State:
    """Optimisation variables for B hypotheses (torch leaves)."""

    rot_delta: torch.Tensor  # (B, 3) world-frame rotation applied on top of R0
    R0: torch.Tensor  # (B, 3, 3) model -> world rotation at the start
    ab: torch.Tensor  # (B, 2) normalised camera coordinates of the model origin
    log_z: torch.Tensor  # (B, 1) log depth of the model origin (metres)
    theta: torch.Tensor  # (B, A, 3) active bone rotations
    z_ph: torch.Tensor  # (B, P) phenotype logits
    base_rot: torch.Tensor  # (B, J, 3) bone rotations of the inactive bones
    extra: dict = field(default_factory=dict)

    def select(self, keep: list[int]) -> _State:
        k = torch.as_tensor(keep)
        return _State(*(getattr(self, f)[k].detach().clone() for f in
                        ("rot_delta", "R0", "ab", "log_z", "theta", "z_ph", "base_rot")))


def sample_map(dmap: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear samples (B, N) of an (H, W) map at pixel positions uv (B, N, 2) (pixel centres at integers, exact
    there; beyond the image the border value, with no gradient)."""
    h, w = dmap.shape
    grid = torch.stack([uv[..., 0] / max(w - 1, 1) * 2 - 1, uv[..., 1] / max(h - 1, 1) * 2 - 1], dim=-1)
    return torch.nn.functional.grid_sample(dmap.expand(uv.shape[0], 1, h, w), grid[:, None], mode="bilinear",
                                           padding_mode="border", align_corners=True)[:, 0, 0]


def geman_mcclure(d2: torch.Tensor, sigma: float) -> torch.Tensor:
    """Geman-McClure of squared residuals ``d2`` at scale ``sigma``: d2 / (d2 + sigma^2), in [0, 1)."""
    return d2 / (d2 + sigma * sigma)


class _Problem:
    """One fit: the keypoints, camera, mask distance and priors; poses states and evaluates the loss terms."""

    def __init__(self, body: BodyModel, keypoints: np.ndarray, camera: Camera, cfg: FitConfig, mask, init: BodyParams,
                 temporal: _Temporal | None, name: str, world: np.ndarray | None = None):
        self.body, self.cfg, self.camera, self.name = body, cfg, camera, name
        # 3D keypoints (17, 3) in camera axes, relative to the mid-hip (a detector's world landmarks), or None
        self.world = None if world is None else torch.as_tensor(np.asarray(world, np.float64))
        self.W = torch.as_tensor(keypoint_regressor(body))
        # the vertices the keypoints read (a stage without a mask poses only these)
        self.kp_idx = torch.as_tensor(np.nonzero(np.abs(self.W.numpy()).sum(0) > 0)[0])
        self.W_kp = self.W[:, self.kp_idx].contiguous()
        kp = keypoints.copy()
        kp[kp[:, 2] < cfg.min_confidence, 2] = 0.0
        self.kp = torch.as_tensor(kp[:, :2])
        self.conf = torch.as_tensor(kp[:, 2])
        self.valid = kp[:, 2] > 0
        self.K = torch.as_tensor(camera.K)
        self.R = torch.as_tensor(camera.R)
        self.t = torch.as_tensor(camera.t)
        self.idx = _bone_indices(body, cfg.bones)
        self.frames, self.lo, self.hi, self.scale = _limits(body, self.idx)
        self.w_prior = float(cfg.w_pose_prior if world is not None else cfg.w_pose_prior_2d)
        # legs with neither knee nor ankle seen, as (hip, knee, ankle) rows; the image's down direction in world axes
        self.unseen_legs = [leg for leg in ((11, 13, 15), (12, 14, 16)) if not (self.valid[leg[1]] or
                                                                                  self.valid[leg[2]])]
        self.down = torch.as_tensor(np.asarray(camera.R, np.float64)[1])
        self.prior = load_pose_prior(body) if self.w_prior > 0 else None
        if self.prior is not None:  # the prior's bones: their rows in the full rotations, their anatomical frames
            labels = list(body.bone_labels)
            self.prior_idx = torch.as_tensor([labels.index(b) for b in self.prior.bones])
            self.prior_frames = torch.as_tensor(_anatomical_frames(body)[self.prior_idx.numpy()])
        self.init = init
        self.ph0 = init.phenotype[0].clamp(0.0, 1.0)
        self.temporal = temporal
        self.dist = None
        if mask is not None:
            self.dist = torch.as_tensor(_mask_distance(mask, camera, name=f"{name}: mask"))
            inside = self.dist == 0
            # the image borders the person is cut off by (the mask reaches them): left, right, top, bottom
            self.cut_borders = tuple(bool(x.any()) for x in (inside[:, 0], inside[:, -1], inside[0], inside[-1]))
            n = body.n_vertices
            k = min(int(cfg.silhouette_vertices), n)
            self.sil_idx = torch.as_tensor(np.linspace(0, n - 1, k).round().astype(np.int64))
            # the vertices a silhouette stage poses: the silhouette's and the keypoints'
            self.posed_idx, inv = torch.unique(torch.cat([self.sil_idx, self.kp_idx]), return_inverse=True)
            self.sil_rows = inv[: len(self.sil_idx)]
            self.W_posed = torch.zeros(len(self.W), len(self.posed_idx), dtype=torch.float64)
            self.W_posed[:, inv[len(self.sil_idx):]] = self.W_kp
        self.ppm = 1.0  # pixels per metre at the body's depth, set by the initialisation
        self.fast = body.keypoint_kinematics()  # keypoints by forward kinematics (fixed phenotype), or None

    def variable_scales(self, s: _State, names: tuple[str, ...]) -> dict:
        """Factor per state field: the optimiser works on ``field * factor`` (a diagonal preconditioner).

        A unit of ``ab`` (normalised image coordinates of the model origin) moves the body by its depth, 2-10 m,
        while a unit of the other fields (radians, log depth, logits) moves keypoints by ~0.3-0.5 m; L-BFGS starts
        from a scalar Hessian. With world landmarks (3D evidence) ``ab`` is optimised in metres (times the depth at
        the stage's start, per hypothesis): the pose stage reaches in 60 iterations the loss of 100
        (``FitConfig.world_pose_iters``). 2D-only fits keep every factor at 1: preconditioned, they settled in
        worse minima of their depth-ambiguous loss (docs/experiments.md).
        """
        scaled = self.world is not None and self.cfg.w_world > 0
        return {n: (s.log_z.detach().exp() if n == "ab" and scaled else 1.0) for n in names}

    # ------------------------------------------------------------------ geometry
    def project(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """World points (B, N, 3) -> pixels (B, N, 2), depth (B, N) (divides by max(depth, 1 mm))."""
        return project(x, self.K, self.R, self.t, min_depth=1e-3)

    def rotation(self, s: _State) -> torch.Tensor:
        return _rotvec_to_matrix(s.rot_delta) @ s.R0

    def translation(self, s: _State) -> torch.Tensor:
        """(B, 3) world translation (the model origin's position)."""
        z = s.log_z.exp()
        p_cam = torch.cat([s.ab * z, z], dim=-1)
        return (p_cam - self.t) @ self.R

    def bones(self, s: _State) -> torch.Tensor:
        idx = torch.as_tensor(self.idx)
        return s.base_rot.index_copy(1, idx, s.theta)

    def phenotype(self, s: _State) -> torch.Tensor:
        return torch.sigmoid(s.z_ph)

    def model_points(self, s: _State, need_vertices: bool) -> tuple[torch.Tensor | None, torch.Tensor]:
        """Model-space silhouette vertices (B, k, 3) (rows ``sil_idx``; None unless ``need_vertices``, which needs a
        mask) and keypoints (B, 17, 3)."""
        b = s.theta.shape[0]
        if not need_vertices and self.fast is not None and not s.z_ph.requires_grad:
            # the chain over the moving bones only (the others' rotations are this stage's constants)
            return None, self.fast.keypoints(self.bones(s), self.phenotype(s).detach(), active=self.idx)
        params = BodyParams(phenotype=self.phenotype(s), bone_rotations=self.bones(s),
                            global_orient=torch.zeros(b, 3, dtype=torch.float64),
                            translation=torch.zeros(b, 3, dtype=torch.float64))
        if need_vertices:  # only the vertices the terms read
            verts = self.body.pose_vertices(params, self.posed_idx)
            return verts[:, self.sil_rows], torch.einsum("kn,bnd->bkd", self.W_posed, verts)
        return None, torch.einsum("kn,bnd->bkd", self.W_kp, self.body.pose_vertices(params, self.kp_idx))

    def to_world(self, s: _State, x: torch.Tensor) -> torch.Tensor:
        return x @ self.rotation(s).transpose(1, 2) + self.translation(s)[:, None]

    # ------------------------------------------------------------------ loss
    def losses(self, s: _State, sigma: float, model_kp=None, use_pose=True, use_mask=False) -> dict:
        """Per-hypothesis loss terms, each (B,)."""
        cfg = self.cfg
        verts = None
        if model_kp is None:
            verts, model_kp = self.model_points(s, need_vertices=use_mask and self.dist is not None)
        kp_w = self.to_world(s, model_kp)
        uv, z = self.project(kp_w)
        res = (uv - self.kp) / self.ppm
        rho = geman_mcclure((res * res).sum(-1), sigma)
        out = {"keypoints": cfg.w_keypoints * (self.conf * rho).sum(-1) / N_KEYPOINTS}
        out["behind"] = 1e3 * torch.relu(0.1 - z).pow(2).sum(-1)
        if use_pose:
            a = torch.einsum("aij,baj->bai", self.frames, s.theta)
            over = torch.relu(self.lo - a) + torch.relu(a - self.hi)
            out["limits"] = cfg.w_limits * over.pow(2).sum((-1, -2))
            out["pose"] = cfg.w_pose * (a / self.scale).pow(2).sum((-1, -2))
            if self.prior is not None:
                ap = torch.einsum("aij,baj->bai", self.prior_frames, self.bones(s)[:, self.prior_idx])
                out["pose_prior"] = self.w_prior * self.prior.nll(ap.reshape(len(ap), -1)) / self.prior.dim
            ph = self.phenotype(s)
            out["phenotype"] = cfg.w_phenotype * (ph - self.ph0).pow(2).sum(-1)
            if self.unseen_legs and cfg.w_unseen_legs > 0:
                c_tol = math.cos(math.radians(cfg.unseen_leg_tol_deg))
                gap = []
                for hip, knee, ankle in self.unseen_legs:
                    for a, b in ((hip, knee), (knee, ankle)):
                        seg = kp_w[:, b] - kp_w[:, a]
                        cos = (seg @ self.down) / seg.norm(dim=-1).clamp_min(1e-9)
                        gap.append(torch.relu(c_tol - cos).pow(2))
                out["unseen_legs"] = cfg.w_unseen_legs * torch.stack(gap, -1).sum(-1)
        if use_mask and verts is not None:
            vw = self.to_world(s, verts)
            vuv, _ = self.project(vw)
            out["silhouette"] = cfg.w_silhouette * self._outside(vuv).pow(2).mean(-1) / (cfg.sigma_m ** 2)
        if self.world is not None and cfg.w_world > 0:
            kp_c = kp_w @ self.R.T + self.t
            rel = kp_c - kp_c[:, 11:13].mean(1, keepdim=True)
            d2 = ((rel - self.world) ** 2).sum(-1)
            out["world"] = cfg.w_world * (self.conf * geman_mcclure(d2, cfg.world_sigma_m)).sum(-1) / N_KEYPOINTS
        if self.temporal is not None:
            vel = kp_w - self.temporal.keypoints3d
            out["temporal"] = cfg.w_temporal * (vel * vel).sum(-1).mean(-1) / (cfg.sigma_m ** 2)
        return out

    def _outside(self, uv: torch.Tensor) -> torch.Tensor:
        """Distance outside the mask (metres at the body's depth) at pixel positions (B, N, 2): (B, N)."""
        h, w = self.dist.shape
        d = sample_map(self.dist, uv)
        beyond = torch.relu(-uv[..., 0]) + torch.relu(uv[..., 0] - (w - 1)) + torch.relu(-uv[..., 1]) + \
            torch.relu(uv[..., 1] - (h - 1))
        out = torch.relu(d + beyond - 0.5) / self.ppm  # half a pixel of slack for the mask's own edge
        # beyond a border the mask reaches (a person cut off by the frame) the image says nothing: the legs below the
        # frame are free; beyond a border the person does not reach, the distance keeps growing
        left, right, top, bottom = self.cut_borders
        free = ((uv[..., 0] < 0) & left) | ((uv[..., 0] > w - 1) & right) | ((uv[..., 1] < 0) & top) | \
            ((uv[..., 1] > h - 1) & bottom)
        return torch.where(free, torch.zeros_like(out), out)

    # ------------------------------------------------------------------ initialisation
    def initial_states(self, n_yaw: int) -> _State:
        """Rigid starting points from the keypoints: up along the image torso axis, yaws about it, depth from size."""
        kp = self.kp.numpy()
        valid = self.valid
        init = self.init
        with torch.no_grad():
            s0 = self._blank(init, 1)
            _, model_kp = self.model_points(s0, need_vertices=False)
        mk = model_kp[0].numpy()
        ok = lambda *ids: all(valid[i] for i in ids)  # noqa: E731
        K, R = self.camera.K, self.camera.R

        # depth from segment lengths: torso segments if any, else the longest-in-pixels limb segments
        f = 0.5 * (K[0, 0] + K[1, 1])
        est = [f * np.linalg.norm(mk[i] - mk[j]) / max(np.linalg.norm(kp[i] - kp[j]), 1e-6)
               for i, j in _TORSO_SEGMENTS if ok(i, j) and np.linalg.norm(kp[i] - kp[j]) > 1.0]
        if est:
            depth = float(np.min(est))
        else:
            est = [f * np.linalg.norm(mk[i] - mk[j]) / max(np.linalg.norm(kp[i] - kp[j]), 1e-6)
                   for i, j in _LIMB_SEGMENTS if ok(i, j) and np.linalg.norm(kp[i] - kp[j]) > 1.0]
            if not est:
                idx = np.nonzero(valid)[0]
                span3 = np.ptp(mk[idx], axis=0).max()
                span2 = max(np.ptp(kp[idx], axis=0).max(), 1.0)
                est = [f * max(span3, 0.1) / span2]
            depth = float(np.median(est))
        depth = float(np.clip(depth, 0.3, 200.0))
        self.ppm = f / depth

        # the torso's up direction in the image -> camera-space up vector
        def mid(ids):
            sel = [i for i in ids if valid[i]]
            return kp[sel].mean(0) if sel else None

        top, bottom = mid((5, 6)), mid((11, 12))
        if top is None or bottom is None:
            top, bottom = mid((0, 1, 2, 3, 4, 5, 6)), mid((11, 12, 13, 14, 15, 16))
        up2 = None if top is None or bottom is None else _unit(top - bottom)
        up_c = np.array([0.0, -1.0, 0.0]) if up2 is None else np.array([up2[0], up2[1], 0.0])
        toward = np.array([0.0, 0.0, -1.0])
        toward = _unit(toward - up_c * (toward @ up_c))

        r0, ts = [], []
        centre2 = kp[valid].mean(0)
        ray = np.linalg.solve(K, np.array([centre2[0], centre2[1], 1.0]))
        ray = ray / ray[2]
        for k in range(n_yaw):
            yaw = 2.0 * math.pi * k / n_yaw
            fwd = math.cos(yaw) * toward + math.sin(yaw) * np.cross(up_c, toward)
            left = np.cross(-fwd, up_c)  # model X = Y x Z with model Y = -forward, Z = up
            r_cm = np.stack([left, -fwd, up_c], axis=1)  # model -> camera
            r_wm = R.T @ r_cm
            # place the model so that the centroid of its valid keypoints lies on the ray of the 2D centroid
            c_cam = r_cm @ mk[valid].mean(0)
            origin_cam = depth * ray - c_cam
            if origin_cam[2] < 0.2:
                origin_cam[2] = max(depth, 0.2)
            r0.append(r_wm)
            ts.append(origin_cam)
        s = self._blank(init, n_yaw)
        s.R0 = torch.as_tensor(np.stack(r0))
        oc = torch.as_tensor(np.stack(ts))
        s.ab = (oc[:, :2] / oc[:, 2:]).clone()
        s.log_z = oc[:, 2:].log().clone()
        s.extra["yaw_deg"] = [360.0 * k / n_yaw for k in range(n_yaw)]
        s.extra["depth_init_m"] = depth
        return s

    def state_from_params(self, p: BodyParams) -> _State | None:
        """A single-hypothesis state from body parameters, or None if they put the body behind the camera."""
        s = self._blank(p, 1)
        s.R0 = _rotvec_to_matrix(p.global_orient.to(torch.float64))
        oc = p.translation[0].numpy() @ self.camera.R.T + self.camera.t
        if oc[2] < 0.1:
            return None
        oc = torch.as_tensor(oc)[None]
        s.ab = (oc[:, :2] / oc[:, 2:]).clone()
        s.log_z = oc[:, 2:].log().clone()
        self.ppm = 0.5 * (self.camera.K[0, 0] + self.camera.K[1, 1]) / max(float(oc[0, 2]), 0.1)
        s.extra["yaw_deg"] = [0.0]
        s.extra["depth_init_m"] = float(oc[0, 2])
        return s

    def _blank(self, p: BodyParams, b: int) -> _State:
        idx = torch.as_tensor(self.idx)
        rot = p.bone_rotations.to(torch.float64).expand(b, -1, -1).clone()
        ph = p.phenotype.to(torch.float64).clamp(0.02, 0.98)
        return _State(rot_delta=torch.zeros(b, 3, dtype=torch.float64),
                      R0=torch.eye(3, dtype=torch.float64).repeat(b, 1, 1),
                      ab=torch.zeros(b, 2, dtype=torch.float64), log_z=torch.zeros(b, 1, dtype=torch.float64),
                      theta=rot[:, idx].clone(), z_ph=torch.logit(ph).expand(b, -1).clone(), base_rot=rot)

    def to_params(self, s: _State, i: int = 0) -> BodyParams:
        with torch.no_grad():
            r = self.rotation(s)[i:i + 1]
            return BodyParams(phenotype=self.phenotype(s)[i:i + 1].clone(),
                              bone_rotations=self.bones(s)[i:i + 1].clone(),
                              global_orient=_matrix_to_rotvec(r).clone(),
                              translation=self.translation(s)[i:i + 1].clone())


def _check_mask_overlap(problem: _Problem, name: str) -> None:
    """ValueError if most confident keypoints lie far outside the mask (another person, image or size)."""
    kp = problem.kp.numpy()[problem.valid]
    h, w = problem.dist.shape
    u = np.clip(np.round(kp[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.round(kp[:, 1]).astype(int), 0, h - 1)
    inside = (problem.dist.numpy()[v, u] <= 0.05 * max(h, w)) & (kp[:, 0] > -1) & (kp[:, 0] < w) & \
        (kp[:, 1] > -1) & (kp[:, 1] < h)
    if inside.mean() < 0.5:
        raise ValueError(f"{name}: only {inside.sum()} of {len(kp)} confident keypoints lie on or near the mask; "
                         "are the mask and the keypoints from the same image and person?")


__all__ = ["body_keypoints", "keypoint_regressor", "project_points"]
