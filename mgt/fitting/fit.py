"""Fitting the body model to 2D keypoints (and optionally a person mask): ``mgt fit-body``.

The fit minimises, over the global orientation, the translation, the rotations of the major bones and the phenotype:

* the confidence-weighted Geman-McClure reprojection error of the body's COCO-17 keypoints (``body_keypoints``,
  regressed from the mesh vertices with Anny's COCO regressor), measured in metres at the body's depth (pixels
  divided by the pixels-per-metre of the initial placement, so the weights do not depend on the image size);
* a pose prior: the joint limits of ``mgt.data.poses`` as a soft quadratic penalty outside the limits, plus a
  small L2 on each bone's anatomical angles relative to its range (pulls joints without evidence to the rest pose);
* a weak L2 of the phenotype towards its initial value (the phenotype itself is ``sigmoid(z)``, so it stays in
  [0, 1]);
* with a mask: the squared distance (metres) of the projected vertices outside the mask, read bilinearly from the
  distance transform of the mask's outside. Only the outside is penalised: the mask of a clothed person is larger
  than the body;
* in ``fit_sequence``: the squared velocity of the 3D keypoints from the previous frame.

Stages (L-BFGS with strong-Wolfe line search by default, or Adam): (1) rigid: orientation and translation of the
initial pose, from several yaw hypotheses at once (the body facing the camera, turned by 90, 180, 270 degrees about
the torso axis seen in the image); (2) + the bone rotations, for the best hypotheses; (3) + the phenotype (and the
silhouette) for the best one; (4) the pose again with the final phenotype. Stages without a phenotype gradient or a
mask compute only the keypoints, by forward kinematics (``_AnnyKeypoints``), about 5x faster than posing the mesh.
The translation is parametrised in camera space as the model origin at ``exp(l) * (a, b, 1)``, so the body never
goes behind the camera; its depth starts at ``f * L / l_px`` from the lengths ``L`` of the initial body's torso (or
limb) segments and their pixel lengths ``l_px``.

Public API: ``FitConfig``, ``fit_body``, ``fit_sequence``, ``params_to_json``, ``body_keypoints``,
``keypoint_regressor``, ``project_points``; for evaluation ``synthetic_keypoints``, ``body_errors``,
``benchmark_fit``. Formats and measured accuracy: ``docs/keypoints.md``.
"""

from __future__ import annotations

import logging
import math
import time
import weakref
from dataclasses import dataclass, field

import numpy as np
import torch

from mgt.body.base import BodyModel, BodyParams
from mgt.fitting.keypoints import N_KEYPOINTS, check_keypoints
from mgt.render.camera import Camera

log = logging.getLogger(__name__)

# The bones the fit moves by default: what COCO-17 keypoints can tell (no hands, feet, twists or fingers).
MAJOR_BONES = (
    "spine05", "spine04", "spine03", "spine02", "spine01", "neck01", "neck02", "neck03", "head",
    "clavicle.L", "clavicle.R", "upperarm01.L", "upperarm01.R", "lowerarm01.L", "lowerarm01.R",
    "upperleg01.L", "upperleg01.R", "lowerleg01.L", "lowerleg01.R",
)  # fmt: skip
_NO_FIT_STEMS = ("finger", "metacarpal", "toe", "eye", "root", "pelvis")  # never moved by the "body" bone set

# Depth initialisation: COCO-17 segments (index pairs) in order of reliability (torso first: least foreshortened).
_TORSO_SEGMENTS = ((5, 11), (6, 12), (5, 12), (6, 11))
_LIMB_SEGMENTS = ((11, 13), (12, 14), (13, 15), (14, 16), (5, 7), (6, 8), (7, 9), (8, 10), (5, 6), (11, 12))


@dataclass
class FitConfig:
    """Settings of ``fit_body`` / ``fit_sequence`` (defaults: a fit of a few seconds on one CPU core)."""

    optimizer: str = "lbfgs"  # "lbfgs" (strong-Wolfe line search) or "adam"
    global_iters: int = 40  # stage 1: rigid fit (cheap: the initial pose's keypoints are fixed)
    pose_iters: int = 150  # stage 2: + bone rotations (cheap: keypoints by forward kinematics only)
    shape_iters: int = 20  # stage 3: + phenotype (+ silhouette with a mask); poses the whole mesh
    refine_iters: int = 60  # stage 4: the pose again with the final phenotype (cheap without a mask)
    sequence_iters: int = 60  # later frames of fit_sequence: one stage (pose, orientation, translation)
    adam_lr: float = 0.03  # Adam step on the (well-scaled) variables; Adam runs 4x the iterations above
    sigma_m: float = 0.08  # Geman-McClure scale of the reprojection residual, metres at the body's depth
    global_sigma_m: float = 0.25  # a wider scale for the rigid stage (the initial pose is far from the truth)
    pose_sigma_m: float = 0.2  # the pose stage's scale (annealed to sigma_m in the shape stage)
    w_keypoints: float = 1.0
    w_limits: float = 50.0  # per squared radian outside a joint limit
    w_pose: float = 0.01  # L2 of the anatomical angles divided by the half range of each joint
    w_phenotype: float = 0.02  # L2 of the phenotype change from its initial value
    w_silhouette: float = 1.0  # mean squared outside distance of the projected vertices, per (sigma_m)^2
    w_temporal: float = 0.3  # mean squared 3D keypoint velocity (m / frame), per (sigma_m)^2
    bones: str | tuple = "major"  # "major" (MAJOR_BONES), "body" (all but fingers / toes / eyes) or bone names
    fit_phenotype: bool = True
    yaw_hypotheses: int = 4  # rigid-stage starts, evenly spaced yaws about the torso axis
    keep_hypotheses: int = 1  # hypotheses carried into the pose stage
    min_confidence: float = 0.05  # keypoints below this count as missing
    min_keypoints: int = 4  # fewer confident keypoints: ValueError (fit_body) / the previous frame (fit_sequence)
    silhouette_vertices: int = 2000  # vertices (evenly spaced indices) checked against the mask

    def validate(self) -> None:
        if self.optimizer not in ("lbfgs", "adam"):
            raise ValueError(f"cfg.optimizer: expected 'lbfgs' or 'adam', got {self.optimizer!r}")
        for key in ("global_iters", "pose_iters", "shape_iters", "refine_iters", "sequence_iters"):
            if int(getattr(self, key)) < 0:
                raise ValueError(f"cfg.{key}: expected >= 0, got {getattr(self, key)}")
        for key in ("sigma_m", "global_sigma_m", "pose_sigma_m", "adam_lr"):
            if not float(getattr(self, key)) > 0:
                raise ValueError(f"cfg.{key}: expected > 0, got {getattr(self, key)}")
        for key in ("w_keypoints", "w_limits", "w_pose", "w_phenotype", "w_silhouette", "w_temporal"):
            v = float(getattr(self, key))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"cfg.{key}: expected a finite value >= 0, got {v}")
        if int(self.yaw_hypotheses) < 1 or int(self.keep_hypotheses) < 1:
            raise ValueError("cfg.yaw_hypotheses and cfg.keep_hypotheses must be >= 1")
        if int(self.min_keypoints) < 2:
            raise ValueError(f"cfg.min_keypoints: expected >= 2, got {self.min_keypoints}")
        if not 0.0 <= float(self.min_confidence) < 1.0:
            raise ValueError(f"cfg.min_confidence: expected a value in [0, 1), got {self.min_confidence}")


# ---------------------------------------------------------------------------------------------- keypoint regressor
_REGRESSORS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_FAST: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_EYE_RADIUS = 0.03  # metres: template vertices around an eye that may carry its refitted regression weights


def _anny_full_vertices(model, phenotype: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """All of Anny's vertices (eyeballs included): (B, V_full, 3) for phenotypes (B, P) and bone rotations (B, J, 3)."""
    from roma import rotvec_to_rotmat

    b, j = rotations.shape[:2]
    transforms = torch.eye(4, dtype=torch.float64).repeat(b, j, 1, 1)
    transforms[:, :, :3, :3] = rotvec_to_rotmat(torch.as_tensor(rotations).reshape(-1, 3)).reshape(b, j, 3, 3)
    with torch.no_grad():
        out = model(pose_parameters=transforms, phenotype_kwargs=torch.as_tensor(phenotype, dtype=torch.float64))
    return out["vertices"].detach().double().cpu().numpy()


def _anny_regressor(body: BodyModel) -> np.ndarray:
    """Anny's COCO regressor moved onto the template vertices (Anny's own vertex set includes the eyeballs).

    Anny ships ``data/keypoints/coco.pth`` (``anny.KeypointsRegressor.coco``): per COCO joint, weights over its
    vertices that sum to 1. All of them lie on the body surface (the template) except for the two eyes, whose weights
    are 70 % on the eyeballs. For those, affine weights (summing to 1) over the template vertices within 3 cm of the
    eye are solved by least squares so that they reproduce Anny's eye keypoint over random phenotypes and head poses
    (residual below 1 mm; affine weights follow any rigid motion of the head exactly).
    """
    import anny

    model = body._model
    reg = anny.KeypointsRegressor.coco(model)
    labels = list(reg.labels)
    from mgt.fitting.keypoints import COCO17_NAMES

    missing = [n for n in COCO17_NAMES if n not in labels]
    if missing:
        raise ValueError(f"body: Anny's COCO regressor lacks {missing}")
    full = reg.regression_weights.detach().double().cpu().numpy()[[labels.index(n) for n in COCO17_NAMES]]
    index_map = np.asarray(body.index_map)
    out = full[:, index_map].copy()
    off_template = np.abs(out.sum(axis=1) - 1.0) > 1e-3
    if off_template.any():
        rng = np.random.default_rng(0)
        n_samples = 12
        phen = np.concatenate([np.full((1, len(body.phenotype_labels)), 0.5),
                               rng.uniform(0.0, 1.0, (n_samples - 1, len(body.phenotype_labels)))])
        rot = np.zeros((n_samples, len(body.bone_labels), 3))
        head = [i for i, b in enumerate(body.bone_labels) if b.startswith(("neck", "head"))]
        rot[1:, head] = rng.uniform(-0.3, 0.3, (n_samples - 1, len(head), 3))
        verts = _anny_full_vertices(model, phen, rot)  # (S, V_full, 3)
        target = np.einsum("kv,svd->skd", full, verts)  # (S, 17, 3)
        tv = verts[:, index_map]  # (S, n, 3)
        for k in np.nonzero(off_template)[0]:
            w0 = out[k] / out[k].sum()
            cand = np.union1d(np.nonzero(out[k])[0], np.nonzero(np.linalg.norm(tv[0] - target[0, k], axis=1)
                                                                < _EYE_RADIUS)[0])
            a = np.concatenate([tv[:, cand, c] for c in range(3)])  # (3S, C)
            y = np.concatenate([target[:, k, c] for c in range(3)])
            ridge = 1e-2
            a = np.vstack([a, 100.0 * np.ones((1, len(cand))), ridge * np.eye(len(cand))])
            y = np.concatenate([y, [100.0], ridge * w0[cand]])
            w = np.linalg.lstsq(a, y, rcond=None)[0]
            out[k] = 0.0
            out[k, cand] = w
    return out


def keypoint_regressor(body: BodyModel) -> np.ndarray:
    """COCO-17 keypoint regressor of the body model: (17, n) float64 weights over the template vertices.

    ``keypoints = W @ vertices`` (rows sum to 1). Built once per body model (a fraction of a second for Anny).
    """
    if not isinstance(body, BodyModel):
        raise ValueError(f"body_model: expected a BodyModel, got {type(body).__name__}")
    w = _REGRESSORS.get(body)
    if w is None:
        if getattr(body, "name", None) != "anny" or not hasattr(body, "_model"):
            raise ValueError(f"body_model: no COCO keypoint regressor for the {getattr(body, 'name', '?')!r} model "
                             "(only 'anny')")
        w = _REGRESSORS[body] = _anny_regressor(body)
    return w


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
    """Pixel positions (N, 2) of world points (N, 3) (``Camera.project``; points behind the camera raise)."""
    uv, z = camera.project(np.asarray(points, dtype=np.float64))
    if (z <= 0).any():
        raise ValueError("points: some are behind the camera")
    return uv


class _AnnyKeypoints:
    """Anny's COCO keypoints without skinning every vertex (for stages with a fixed phenotype and no mask).

    Skinning is linear in the rest vertices and the keypoints are linear in the skinned vertices, so
    ``kp_k = sum_j T_j @ Q_kj`` with the bone transforms ``T_j`` (4 x 4) and ``Q_kj = sum_i W_ki w_ij [r_i; 1]``
    (``W`` the regressor, ``w`` the skinning weights, ``r`` the rest vertices of the phenotype). ``Q`` is computed once
    per phenotype; an evaluation then only runs Anny's forward kinematics (about 5x faster than posing the mesh).
    Uses the same Anny steps as ``mgt.body.anny_backend.AnnyBody._pose``; ``tests/test_fit.py`` checks the equality.
    """

    def __init__(self, body: BodyModel, w: np.ndarray):
        self.m = body._model
        self.index = torch.as_tensor(np.asarray(body.index_map))
        used = np.nonzero(np.abs(w).sum(axis=0) > 0)[0]
        self.used = torch.as_tensor(used)
        self.w = torch.as_tensor(w[:, used])  # (17, U)
        self.skin = torch.as_tensor(body.skinning_weights()[used])  # (U, J)
        self.n_bones = len(body.bone_labels)
        self._key, self._cache = None, None

    def _transforms(self, rotations: torch.Tensor) -> torch.Tensor:
        from roma import rotvec_to_rotmat

        b, j = rotations.shape[:2]
        t = torch.eye(4, dtype=torch.float64).repeat(b, j, 1, 1)
        t[:, :, :3, :3] = rotvec_to_rotmat(rotations.reshape(-1, 3)).reshape(b, j, 3, 3)
        return t

    def prepare(self, phenotype: torch.Tensor):
        """(Q (B, 17, J, 4), rest bone poses) for phenotypes (B, P), cached for the last phenotype."""
        key = phenotype.detach().cpu().numpy().tobytes()
        if key != self._key:
            m = self.m
            with torch.no_grad():
                eye = self._transforms(torch.zeros(phenotype.shape[0], self.n_bones, 3, dtype=torch.float64))
                _, phen, local, facial = m.get_tensor_inputs(eye, phenotype.detach(), None, None)
                rest = m.get_rest_model(m._get_phenotype_blendshape_coefficients(phen, local, facial))
                r = rest["rest_vertices"].to(torch.float64)[:, self.index][:, self.used]  # (B', U, 3)
                rh = torch.cat([r, torch.ones_like(r[..., :1])], dim=-1)
                q = torch.einsum("ku,uj,bud->bkjd", self.w, self.skin, rh)
            self._key, self._cache = key, (q, rest["rest_bone_poses"])
        return self._cache

    def keypoints(self, rotations: torch.Tensor, phenotype: torch.Tensor) -> torch.Tensor:
        """Model-space keypoints (B, 17, 3) for bone rotations (B, J, 3) and a fixed phenotype (B, P)."""
        q, rest_bone_poses = self.prepare(phenotype)
        m = self.m
        pose, _, _, _ = m.get_tensor_inputs(self._transforms(rotations), phenotype.detach(), None, None)
        bone_transforms, _ = m.get_bone_transforms(pose, rest_bone_poses)
        q = q.expand(rotations.shape[0], -1, -1, -1)
        return torch.einsum("bjxy,bkjy->bkx", bone_transforms[:, :, :3, :].to(torch.float64), q)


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
    from mgt.data.poses import anatomical_angles

    j = len(body.bone_labels)
    try:
        cols = [anatomical_angles(body, np.tile(e, (j, 1))) for e in np.eye(3)]  # column c: frames[:, :, c]
    except ValueError:
        return None
    return np.stack(cols, axis=-1)


def _limits(body: BodyModel, idx: list[int]):
    """(frames (A, 3, 3), lo (A, 3), hi (A, 3), scale (A, 3)) as torch tensors for the active bones."""
    from mgt.data.poses import joint_limits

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
    from mesh_ops.rotations import exp_so3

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


class _Problem:
    def __init__(self, body: BodyModel, keypoints: np.ndarray, camera: Camera, cfg: FitConfig, mask, init: BodyParams,
                 temporal: _Temporal | None, name: str):
        self.body, self.cfg, self.camera, self.name = body, cfg, camera, name
        self.W = torch.as_tensor(keypoint_regressor(body))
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
        self.init = init
        self.ph0 = init.phenotype[0].clamp(0.0, 1.0)
        self.temporal = temporal
        self.dist = None
        if mask is not None:
            self.dist = torch.as_tensor(_mask_distance(mask, camera, name=f"{name}: mask"))
            n = body.n_vertices
            k = min(int(cfg.silhouette_vertices), n)
            self.sil_idx = torch.as_tensor(np.linspace(0, n - 1, k).round().astype(np.int64))
        self.ppm = 1.0  # pixels per metre at the body's depth, set by the initialisation
        self.fast = None
        if getattr(body, "name", None) == "anny" and hasattr(body, "_model"):
            self.fast = _FAST.get(body)
            if self.fast is None:
                self.fast = _FAST[body] = _AnnyKeypoints(body, keypoint_regressor(body))

    # ------------------------------------------------------------------ geometry
    def project(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """World points (B, N, 3) -> pixels (B, N, 2), depth (B, N)."""
        pc = x @ self.R.T + self.t
        z = pc[..., 2]
        zs = z.clamp(min=1e-3)
        xn, yn = pc[..., 0] / zs, pc[..., 1] / zs
        k = self.K
        return torch.stack([k[0, 0] * xn + k[0, 1] * yn + k[0, 2], k[1, 1] * yn + k[1, 2]], dim=-1), z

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
        """Model-space vertices (B, n, 3) (or None) and keypoints (B, 17, 3)."""
        b = s.theta.shape[0]
        if not need_vertices and self.fast is not None and not s.z_ph.requires_grad:
            return None, self.fast.keypoints(self.bones(s), self.phenotype(s).detach())
        params = BodyParams(phenotype=self.phenotype(s), bone_rotations=self.bones(s),
                            global_orient=torch.zeros(b, 3, dtype=torch.float64),
                            translation=torch.zeros(b, 3, dtype=torch.float64))
        verts = self.body.pose(params)
        kp = torch.einsum("kn,bnd->bkd", self.W, verts)
        return (verts if need_vertices else None), kp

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
        e2 = (res * res).sum(-1)
        rho = e2 / (e2 + sigma * sigma)
        out = {"keypoints": cfg.w_keypoints * (self.conf * rho).sum(-1) / N_KEYPOINTS}
        out["behind"] = 1e3 * torch.relu(0.1 - z).pow(2).sum(-1)
        if use_pose:
            a = torch.einsum("aij,baj->bai", self.frames, s.theta)
            over = torch.relu(self.lo - a) + torch.relu(a - self.hi)
            out["limits"] = cfg.w_limits * over.pow(2).sum((-1, -2))
            out["pose"] = cfg.w_pose * (a / self.scale).pow(2).sum((-1, -2))
            ph = self.phenotype(s)
            out["phenotype"] = cfg.w_phenotype * (ph - self.ph0).pow(2).sum(-1)
        if use_mask and verts is not None:
            vw = self.to_world(s, verts[:, self.sil_idx])
            vuv, _ = self.project(vw)
            out["silhouette"] = cfg.w_silhouette * self._outside(vuv).pow(2).mean(-1) / (cfg.sigma_m ** 2)
        if self.temporal is not None:
            vel = kp_w - self.temporal.keypoints3d
            out["temporal"] = cfg.w_temporal * (vel * vel).sum(-1).mean(-1) / (cfg.sigma_m ** 2)
        return out

    def _outside(self, uv: torch.Tensor) -> torch.Tensor:
        """Distance outside the mask (metres at the body's depth) at pixel positions (B, N, 2): (B, N)."""
        h, w = self.dist.shape
        b = uv.shape[0]
        grid = torch.stack([uv[..., 0] / max(w - 1, 1) * 2 - 1, uv[..., 1] / max(h - 1, 1) * 2 - 1], dim=-1)
        d = torch.nn.functional.grid_sample(self.dist.expand(b, 1, h, w), grid[:, None], mode="bilinear",
                                            padding_mode="border", align_corners=True)[:, 0, 0]
        beyond = torch.relu(-uv[..., 0]) + torch.relu(uv[..., 0] - (w - 1)) + torch.relu(-uv[..., 1]) + \
            torch.relu(uv[..., 1] - (h - 1))
        return torch.relu(d + beyond - 0.5) / self.ppm  # half a pixel of slack for the mask's own edge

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
        with torch.no_grad():
            _, mk = self.model_points(s, need_vertices=False)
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


# ---------------------------------------------------------------------------------------------- optimisation
def _optimise(problem: _Problem, s: _State, names: tuple[str, ...], iters: int, loss_fn) -> tuple[torch.Tensor, int]:
    """Minimise ``loss_fn(state) -> (B,)`` (summed) over the state fields ``names``; keeps the best finite state.

    Returns:
        (final per-hypothesis losses (B,), number of loss evaluations).
    """
    cfg = problem.cfg
    if iters <= 0:
        with torch.no_grad():
            return loss_fn(s), 0
    leaves = []
    for n in names:
        t = getattr(s, n).detach().clone().requires_grad_(True)
        setattr(s, n, t)
        leaves.append(t)
    best = {"loss": math.inf, "values": [t.detach().clone() for t in leaves]}
    evals = [0]

    def evaluate():
        per = loss_fn(s)
        total = per.sum()
        evals[0] += 1
        val = float(total.detach())
        if math.isfinite(val) and val < best["loss"]:
            best["loss"] = val
            best["values"] = [t.detach().clone() for t in leaves]
        return total

    if cfg.optimizer == "lbfgs":
        opt = torch.optim.LBFGS(leaves, lr=1.0, max_iter=iters, max_eval=int(iters * 1.25) + 1, history_size=20,
                                tolerance_grad=1e-9, tolerance_change=1e-12, line_search_fn="strong_wolfe")

        def closure():
            opt.zero_grad()
            total = evaluate()
            if torch.isfinite(total):
                total.backward()
            else:  # make the line search back off: a huge value with a zero gradient
                for t in leaves:
                    t.grad = torch.zeros_like(t)
                total = torch.tensor(1e30, dtype=torch.float64)
            return total

        try:
            opt.step(closure)
        except RuntimeError as exc:  # pragma: no cover - numerical trouble: fall back to the best state
            log.warning("%s: L-BFGS stopped early (%s)", problem.name, exc)
    else:
        opt = torch.optim.Adam(leaves, lr=cfg.adam_lr)
        for _ in range(4 * iters):
            opt.zero_grad()
            total = evaluate()
            if not torch.isfinite(total):
                break
            total.backward()
            opt.step()
        evaluate()
    with torch.no_grad():
        for t, v in zip(leaves, best["values"], strict=True):
            t.copy_(v)
    for n, t in zip(names, leaves, strict=True):
        setattr(s, n, t.detach())
    with torch.no_grad():
        return loss_fn(s), evals[0]


def _sum_terms(terms: dict) -> torch.Tensor:
    return sum(terms.values())


def _check_inputs(keypoints, camera, body_model, name: str) -> np.ndarray:
    if not isinstance(camera, Camera):
        raise ValueError(f"camera: expected a mgt.render.camera.Camera, got {type(camera).__name__}")
    if not isinstance(body_model, BodyModel):
        raise ValueError(f"body_model: expected a BodyModel, got {type(body_model).__name__}")
    return check_keypoints(keypoints, name)


def _fit_one(keypoints: np.ndarray, camera: Camera, body: BodyModel, mask, init, cfg: FitConfig,
             temporal: _Temporal | None, name: str, warm: BodyParams | None = None) -> tuple[BodyParams, dict]:
    t0 = time.perf_counter()
    init_p = _as_params(init, body)
    n_valid = int((keypoints[:, 2] >= cfg.min_confidence).sum())
    if n_valid < cfg.min_keypoints:
        raise ValueError(f"{name}: only {n_valid} keypoints with confidence >= {cfg.min_confidence} "
                         f"(at least {cfg.min_keypoints} needed)")
    problem = _Problem(body, keypoints, camera, cfg, mask, warm if warm is not None else init_p, temporal, name)
    if problem.dist is not None:
        _check_mask_overlap(problem, name)
    stages = []
    state = None
    if warm is not None:
        state = problem.state_from_params(warm)
        if state is None:  # the extrapolated body went behind the camera: a full fit instead
            warm = None
    if state is None and init is not None:
        state = problem.state_from_params(init_p)
    if state is None:
        state = problem.initial_states(int(cfg.yaw_hypotheses))
    extra = dict(state.extra)

    if warm is not None:  # a sequence frame: one stage from the previous frame, its phenotype kept
        names = ("rot_delta", "ab", "log_z", "theta")
        per, n = _optimise(problem, state, names, int(cfg.sequence_iters),
                           lambda s: _sum_terms(problem.losses(s, cfg.sigma_m, use_mask=True)))
        stages.append({"stage": "sequence", "loss": float(per[0]), "evaluations": n})
        best = 0
    else:
        # stage 1: rigid, the initial pose's keypoints are fixed
        with torch.no_grad():
            _, mk = problem.model_points(state, need_vertices=False)
        per, n = _optimise(problem, state, ("rot_delta", "ab", "log_z"), int(cfg.global_iters),
                           lambda s: _sum_terms(problem.losses(s, cfg.global_sigma_m, model_kp=mk, use_pose=False)))
        stages.append({"stage": "global", "loss": [float(x) for x in per], "evaluations": n})
        order = torch.argsort(per).tolist()[: int(cfg.keep_hypotheses)]
        state = state.select(order)
        yaw = [extra["yaw_deg"][i] for i in order]
        # stage 2: + bone rotations
        per, n = _optimise(problem, state, ("rot_delta", "ab", "log_z", "theta"), int(cfg.pose_iters),
                           lambda s: _sum_terms(problem.losses(s, cfg.pose_sigma_m)))
        stages.append({"stage": "pose", "loss": [float(x) for x in per], "evaluations": n})
        best = int(torch.argmin(per))
        state = state.select([best])
        extra["yaw_deg"] = yaw[best]
        # stage 3: + phenotype, + silhouette
        names = ("rot_delta", "ab", "log_z", "theta") + (("z_ph",) if cfg.fit_phenotype else ())
        if cfg.shape_iters > 0 and (cfg.fit_phenotype or problem.dist is not None):
            per, n = _optimise(problem, state, names, int(cfg.shape_iters),
                               lambda s: _sum_terms(problem.losses(s, cfg.sigma_m, use_mask=True)))
            stages.append({"stage": "shape", "loss": float(per[0]), "evaluations": n})
        # stage 4: the pose again with the final phenotype (cheap without a mask)
        if cfg.refine_iters > 0:
            per, n = _optimise(problem, state, ("rot_delta", "ab", "log_z", "theta"), int(cfg.refine_iters),
                               lambda s: _sum_terms(problem.losses(s, cfg.sigma_m, use_mask=True)))
            stages.append({"stage": "refine", "loss": float(per[0]), "evaluations": n})
        best = 0

    params = problem.to_params(state, best)
    for key in ("phenotype", "bone_rotations", "global_orient", "translation"):
        if not torch.isfinite(getattr(params, key)).all():  # pragma: no cover - guarded by _optimise
            raise ValueError(f"{name}: the fit diverged ({key} is not finite)")
    with torch.no_grad():
        terms = problem.losses(state, cfg.sigma_m, use_mask=True)
        kp3d = body_keypoints(body, params)[0]
        uv, _ = problem.project(kp3d[None])
    err = (uv[0] - problem.kp).norm(dim=-1).numpy()
    conf = problem.conf.numpy()
    info = {
        "reprojection_px": float((err * conf).sum() / max(conf.sum(), 1e-9)),
        "per_keypoint_px": [float(e) if c > 0 else None for e, c in zip(err, conf, strict=True)],
        "projected_keypoints": uv[0].numpy().tolist(),
        "keypoints_used": n_valid,
        "loss_terms": {k: float(v[0]) for k, v in terms.items()},
        "stages": stages,
        "yaw_deg": extra.get("yaw_deg"),
        "depth_init_m": extra.get("depth_init_m"),
        "depth_m": float((kp3d.mean(0).numpy() @ camera.R.T + camera.t)[2]),
        "seconds": time.perf_counter() - t0,
        "keypoints3d": kp3d.numpy(),
    }
    return params, info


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


def fit_body(keypoints, camera: Camera, body_model: BodyModel, mask=None, init=None, cfg: FitConfig | None = None,
             name: str = "keypoints") -> tuple[BodyParams, dict]:
    """Fit the body model to one person's 2D keypoints.

    Args:
        keypoints: (17, 3) COCO-17 keypoints (u, v pixels; confidence in [0, 1], 0 = missing), e.g. from
            ``mgt.fitting.keypoints.read_keypoints``.
        camera: the image's ``Camera`` (world -> camera; the body is placed in world coordinates).
        body_model: the body model (Anny).
        mask: optional (H, W) person mask (non-zero = person) of the camera's image size: the projected body is
            kept inside it.
        init: optional ``BodyParams`` (batch 1) or body dict to start from (its phenotype, pose, orientation and
            translation; a body behind the camera gets the keypoint-based placement instead).
        cfg: ``FitConfig``.
        name: how errors refer to the input (e.g. the file name).
    Returns:
        (``BodyParams`` of batch 1, float64; info dict: ``reprojection_px`` (confidence-weighted mean pixel error
        of the confident keypoints), ``per_keypoint_px``, ``projected_keypoints`` (17, 2), ``loss_terms``,
        ``stages``, ``yaw_deg`` (the chosen start), ``depth_m``, ``seconds``, ``keypoints3d`` (17, 3) world).
    """
    cfg = FitConfig() if cfg is None else cfg
    if not isinstance(cfg, FitConfig):
        raise ValueError(f"cfg: expected a FitConfig, got {type(cfg).__name__}")
    cfg.validate()
    kp = _check_inputs(keypoints, camera, body_model, name)
    params, info = _fit_one(kp, camera, body_model, mask, init, cfg, None, name)
    info["keypoints3d"] = info["keypoints3d"].tolist()
    return params, info


def fit_sequence(keypoints, cameras, body_model: BodyModel, masks=None, init=None, cfg: FitConfig | None = None,
                 progress: bool = False, name: str = "keypoints") -> tuple[list[BodyParams], dict]:
    """Fit a body to every frame of a video, frames in order, with temporal smoothness.

    The first frame with at least ``cfg.min_keypoints`` confident keypoints gets a full ``fit_body``; every later
    frame starts from its predecessor (translation extrapolated at constant velocity), keeps its phenotype (one
    person, one shape) and adds the squared 3D keypoint velocity to the loss; frames before the first good one are
    fitted backwards from it the same way. A frame with too few keypoints copies its predecessor (listed in
    ``info["copied"]``).

    Args:
        keypoints: (T, 17, 3) keypoints (``mgt.fitting.keypoints.read_keypoints_sequence``).
        cameras: one ``Camera`` for all frames or a list of T.
        body_model: the body model.
        masks: optional list of T masks (or None entries).
        init: optional start of the first fitted frame (as ``fit_body``).
        cfg: ``FitConfig``; ``progress``: a tqdm bar.
    Returns:
        (list of T ``BodyParams`` (batch 1), info: ``per_frame`` (reprojection_px, seconds), ``copied``, ``seconds``).
    """
    from tqdm import tqdm

    cfg = FitConfig() if cfg is None else cfg
    if not isinstance(cfg, FitConfig):
        raise ValueError(f"cfg: expected a FitConfig, got {type(cfg).__name__}")
    cfg.validate()
    kps = np.asarray(keypoints, dtype=np.float64)
    if kps.ndim != 3 or kps.shape[1:] != (N_KEYPOINTS, 3) or len(kps) == 0:
        raise ValueError(f"{name}: expected keypoints of shape (T, {N_KEYPOINTS}, 3), got {kps.shape}")
    n = len(kps)
    cams = list(cameras) if isinstance(cameras, (list, tuple)) else [cameras] * n
    if len(cams) != n:
        raise ValueError(f"cameras: {len(cams)} cameras for {n} frames")
    ms = list(masks) if masks is not None else [None] * n
    if len(ms) != n:
        raise ValueError(f"masks: {len(ms)} masks for {n} frames")
    for t in range(n):
        _check_inputs(kps[t], cams[t], body_model, f"{name}: frame {t}")
    good = [(kps[t, :, 2] >= cfg.min_confidence).sum() >= cfg.min_keypoints for t in range(n)]
    if not any(good):
        raise ValueError(f"{name}: no frame has {cfg.min_keypoints} keypoints with confidence >= "
                         f"{cfg.min_confidence}")
    first = good.index(True)
    t0 = time.perf_counter()
    out: list[BodyParams | None] = [None] * n
    kp3d: list[torch.Tensor | None] = [None] * n
    per_frame: list[dict | None] = [None] * n
    copied = []
    bar = tqdm(total=n, unit="frame", desc="fit-body", disable=not progress)
    params, info = _fit_one(kps[first], cams[first], body_model, ms[first], init, cfg, None, f"{name}: frame {first}")
    out[first], kp3d[first] = params, torch.as_tensor(info["keypoints3d"])
    per_frame[first] = {"reprojection_px": info["reprojection_px"], "seconds": info["seconds"]}
    bar.update(1)
    order = [(t, t - 1, t - 2) for t in range(first + 1, n)] + [(t, t + 1, t + 2) for t in range(first - 1, -1, -1)]
    for t, prev, prev2 in order:
        p_prev = out[prev]
        if not good[t]:
            out[t], kp3d[t] = p_prev, kp3d[prev]
            per_frame[t] = {"reprojection_px": None, "seconds": 0.0}
            copied.append(t)
            bar.update(1)
            continue
        warm = BodyParams(**{k: getattr(p_prev, k).clone() for k in
                             ("phenotype", "bone_rotations", "global_orient", "translation")})
        if 0 <= prev2 < n and out[prev2] is not None and prev2 not in copied and prev not in copied:
            warm.translation = 2 * p_prev.translation - out[prev2].translation  # constant velocity
        temporal = _Temporal(keypoints3d=kp3d[prev])
        params, info = _fit_one(kps[t], cams[t], body_model, ms[t], None, cfg, temporal, f"{name}: frame {t}",
                                warm=warm)
        out[t], kp3d[t] = params, torch.as_tensor(info["keypoints3d"])
        per_frame[t] = {"reprojection_px": info["reprojection_px"], "seconds": info["seconds"]}
        bar.update(1)
    bar.close()
    return list(out), {"per_frame": per_frame, "copied": sorted(copied), "first_fitted": first,
                       "seconds": time.perf_counter() - t0}


def params_to_json(params: BodyParams, body_model: BodyModel) -> dict:
    """The body JSON object (``docs/formats.md``) of one body: ``BodyParams.to_dict`` without the batch dimension
    plus ``"body_model"``; ``mgt.inference.inputs.body_vertices`` reads it."""
    if params.batch_size != 1:
        raise ValueError(f"params: expected one body, got a batch of {params.batch_size}")
    d = params.index(0).to_dict()
    return {"body_model": body_model.name, **{k: v[0] for k, v in d.items()}}


# ---------------------------------------------------------------------------------------------- benchmark
def synthetic_keypoints(body: BodyModel, arrays: dict, rng: np.random.Generator, noise_px: float = 2.0,
                        drop: float = 0.0) -> tuple[np.ndarray, Camera, BodyParams]:
    """Detector-like keypoints of a ``mgt.data.generate.synthesize`` sample.

    The GT body's COCO keypoints projected with the sample's camera, Gaussian noise of ``noise_px`` pixels per
    coordinate, confidences uniform in [0.6, 1], and a fraction ``drop`` of the joints set to confidence 0.

    Returns:
        (keypoints (17, 3), camera, GT ``BodyParams``).
    """
    h, w = arrays["image"].shape[:2]
    camera = Camera(K=arrays["K"], R=arrays["R"], t=arrays["t"], width=w, height=h)
    gt = BodyParams(**{k: torch.as_tensor(arrays["gt_" + k])[None] for k in
                       ("phenotype", "bone_rotations", "global_orient", "translation")})
    with torch.no_grad():
        kp3 = body_keypoints(body, gt)[0].numpy()
    uv = project_points(camera, kp3) + rng.normal(0.0, noise_px, (N_KEYPOINTS, 2))
    conf = rng.uniform(0.6, 1.0, N_KEYPOINTS)
    n_drop = int(round(drop * N_KEYPOINTS))
    if n_drop:
        conf[rng.choice(N_KEYPOINTS, n_drop, replace=False)] = 0.0
    return np.concatenate([uv, conf[:, None]], axis=1), camera, gt


def _procrustes(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """``src`` (N, 3) moved onto ``dst`` by the best similarity transform (rotation, scale, translation)."""
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    u, sv, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(u @ vt))
    corr = np.diag([1.0, 1.0, d])
    rot = u @ corr @ vt
    scale = float((sv * np.diag(corr)).sum() / max((a * a).sum(), 1e-12))
    return scale * a @ rot + md


def body_errors(body: BodyModel, pred: BodyParams, gt: BodyParams, p2s_count: int = 5000) -> dict:
    """Errors of a body against the GT body, both translated so that their mid-hips (COCO 11, 12) coincide.

    Returns:
        dict: ``mpjpe_cm`` (mean 3D error of the 17 COCO keypoints), ``pa_mpjpe_cm`` (the same after the best
        similarity transform of the keypoints: pose without the scale / depth ambiguity), ``v2v_cm`` (mean vertex
        error, same vertex order), ``p2s_cm`` (``mgt.evaluation.metrics.p2s``: GT-surface samples to the predicted surface).
    """
    from mgt.evaluation.metrics import p2s

    with torch.no_grad():
        vp, vg = body.pose(pred)[0].numpy(), body.pose(gt)[0].numpy()
    w = keypoint_regressor(body)
    kp, kg = w @ vp, w @ vg
    shift = kg[11:13].mean(0) - kp[11:13].mean(0)
    kp, vp = kp + shift, vp + shift
    return {"mpjpe_cm": 100 * float(np.linalg.norm(kp - kg, axis=1).mean()),
            "pa_mpjpe_cm": 100 * float(np.linalg.norm(_procrustes(kp, kg) - kg, axis=1).mean()),
            "v2v_cm": 100 * float(np.linalg.norm(vp - vg, axis=1).mean()),
            "p2s_cm": 100 * p2s(vp, vg, body.faces, count=p2s_count, seed=0)}


def benchmark_fit(count: int = 20, *, seed: int = 0, size: int = 256, noise_px: float = 2.0,
                  cfg: FitConfig | None = None, body_model: BodyModel | None = None, verbose: bool = True) -> dict:
    """Fit ``count`` synthetic samples (``synthesize``, test split) and compare with the rest pose.

    For each sample: rest pose (default phenotype, zero bone rotations, the GT global orientation), the fit with all
    17 keypoints and the fit with 50 % of them dropped (``synthetic_keypoints``, ``noise_px`` noise); errors from
    ``body_errors`` (mid-hip aligned), the reprojection error against the noise-free GT projections (all 17 joints)
    and the time per fit. Returns the means (and the per-sample rows under ``"rows"``).
    """
    from mgt.body import get_body_model
    from mgt.data.generate import GenerateConfig, synthesize

    body = body_model or get_body_model("anny")
    gcfg = GenerateConfig(width=size, height=size, supersample=1)
    rows = []
    for i in range(int(count)):
        arrays, meta = synthesize(body, gcfg, seed, "test", i)
        rng = np.random.default_rng([seed, i])
        row = {"index": i, "category": meta["category"]}
        for tag, drop in (("all", 0.0), ("drop50", 0.5)):
            kp, camera, gt = synthetic_keypoints(body, arrays, rng, noise_px=noise_px, drop=drop)
            params, info = fit_body(kp, camera, body, cfg=cfg)
            with torch.no_grad():
                clean = project_points(camera, body_keypoints(body, gt)[0].numpy())
                fitted = project_points(camera, body_keypoints(body, params)[0].numpy())
            row[tag] = {**body_errors(body, params, gt), "reprojection_px": float(np.linalg.norm(
                fitted - clean, axis=1).mean()), "seconds": info["seconds"]}
        rest = body.default_params()
        rest.global_orient = gt.global_orient.clone()
        row["rest"] = body_errors(body, rest, gt)
        rows.append(row)
        if verbose:
            print(f"{i:3d} {meta['category']:13s} " + "  ".join(
                f"{k}: mpjpe {row[k]['mpjpe_cm']:5.1f} pa {row[k]['pa_mpjpe_cm']:5.1f} p2s {row[k]['p2s_cm']:4.1f}"
                for k in ("rest", "all", "drop50")))
    summary = {k: {m: float(np.mean([r[k][m] for r in rows])) for m in rows[0][k]} for k in ("rest", "all", "drop50")}
    summary["rows"] = rows
    return summary


__all__ = [
    "MAJOR_BONES",
    "FitConfig",
    "benchmark_fit",
    "body_errors",
    "body_keypoints",
    "fit_body",
    "fit_sequence",
    "keypoint_regressor",
    "params_to_json",
    "project_points",
    "synthetic_keypoints",
]
