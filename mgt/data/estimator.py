"""Simulated errors of an HMR-style body estimator on ground-truth body parameters (the network's input bodies).

Owns ``EstimatorErrorConfig`` (per-bone-group rotation sigmas, global orientation, phenotype and depth errors; named
presets in ``ESTIMATOR_PRESETS``: ``EstimatorErrorConfig.preset("accurate")``) and ``estimator_error``, which perturbs
``BodyParams``; ``_rescale_height`` keeps the 2D size of a body moved in depth. For clips,
``estimator_error_sequence`` draws the same errors correlated over time (``TemporalErrorConfig``: AR(1) + jitter).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from mgt.body.base import BodyModel, BodyParams
from mgt.body.skeleton import bone_stem

# Named estimators: field -> value over the ``EstimatorErrorConfig`` defaults (one line each says what it stands for).
ESTIMATOR_PRESETS: dict[str, dict] = {
    # the project's training default: an HMR-style estimator of a few years ago (5-15 % depth error)
    "default": {},
    # a good modern HMR (e.g. 4DHumans, SMPLer-X class): ~0-3 % depth error, about half today's angle and shape errors
    "accurate": {"trunk_sigma_deg": 0.6, "limb_sigma_deg": 2.0, "twist_sigma_deg": 0.8, "extremity_sigma_deg": 3.0,
                 "digit_sigma_deg": 2.0, "global_tilt_sigma_deg": 0.7, "global_yaw_sigma_deg": 1.5,
                 "phenotype_sigma": (0.015, 0.01, 0.035, 0.035, 0.015, 0.025), "depth_range": (0.0, 0.03)},
}


@dataclass
class EstimatorErrorConfig:
    """Error model of an HMR-style body estimator (all sigmas are per axis; noise is truncated at ``truncate``
    sigmas).

    Attributes:
        trunk_sigma_deg: each spine and neck bone, clavicles, shoulder girdle (the 5-bone spine chain and the
            3-bone neck add up to ~sqrt(5) and ~sqrt(3) times more).
        limb_sigma_deg: shoulders (upperarm01), elbows (lowerarm01), hips (upperleg01), knees (lowerleg01); the
            angle error norm is ~1.6 sigma on average, up to ~15 degrees at 3 sigma.
        twist_sigma_deg: the mid-limb twist bones (upperarm02, lowerarm02, upperleg02, lowerleg02).
        extremity_sigma_deg: wrists, ankles, head.
        digit_sigma_deg: fingers, metacarpals, toes.
        global_tilt_sigma_deg, global_yaw_sigma_deg: error of the global orientation (world X / Y, and Z).
        phenotype_sigma: (6,) per phenotype value ([gender, age, muscle, weight, height, proportions]).
        depth_range: (lo, hi) relative depth error: the body moves along the camera ray by a factor 1 +- U(lo, hi).
        depth_compensation: fraction of the depth factor turned into a height change (1: the 2D projection keeps its
            size; 0: the body only moves).
    """

    trunk_sigma_deg: float = 1.2
    limb_sigma_deg: float = 4.0
    twist_sigma_deg: float = 1.5
    extremity_sigma_deg: float = 6.0
    digit_sigma_deg: float = 3.0
    global_tilt_sigma_deg: float = 1.5
    global_yaw_sigma_deg: float = 3.0
    phenotype_sigma: tuple = (0.03, 0.02, 0.07, 0.07, 0.03, 0.05)
    depth_range: tuple = (0.05, 0.15)
    depth_compensation: float = 0.3
    truncate: float = 2.5

    @classmethod
    def preset(cls, name: str) -> EstimatorErrorConfig:
        """The named estimator of ``ESTIMATOR_PRESETS`` (``"default"``: the field defaults; ``"accurate"``: a good
        modern HMR). ValueError naming the known presets for any other name."""
        if not isinstance(name, str) or name not in ESTIMATOR_PRESETS:
            raise ValueError(f"estimator preset: unknown name {name!r}; known: {sorted(ESTIMATOR_PRESETS)}")
        return cls(**ESTIMATOR_PRESETS[name])

    def bone_sigmas(self, bone_labels) -> np.ndarray:
        """(J,) per-bone sigma in radians (0 for the root, pelvis bones and eyes)."""
        out = np.zeros(len(bone_labels))
        for i, b in enumerate(bone_labels):
            st, name = bone_stem(b), b.split(".")[0]
            if st in ("wrist", "foot", "head"):
                out[i] = self.extremity_sigma_deg
            elif name in ("upperarm01", "lowerarm01", "upperleg01", "lowerleg01"):
                out[i] = self.limb_sigma_deg
            elif name in ("upperarm02", "lowerarm02", "upperleg02", "lowerleg02"):
                out[i] = self.twist_sigma_deg
            elif st in ("spine", "neck", "clavicle", "shoulder"):
                out[i] = self.trunk_sigma_deg
            elif st in ("finger", "metacarpal", "toe"):
                out[i] = self.digit_sigma_deg
        return np.radians(out)

    def validate(self, n_phenotype: int) -> None:
        for name in ("trunk_sigma_deg", "limb_sigma_deg", "twist_sigma_deg", "extremity_sigma_deg", "digit_sigma_deg",
                     "global_tilt_sigma_deg", "global_yaw_sigma_deg", "truncate"):  # fmt: skip
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"cfg.{name}: expected a finite number >= 0, got {v!r}")
        ps = np.asarray(self.phenotype_sigma, dtype=np.float64)
        if ps.shape != (n_phenotype,) or not np.isfinite(ps).all() or (ps < 0).any():
            raise ValueError(f"cfg.phenotype_sigma: expected {n_phenotype} values >= 0, got {self.phenotype_sigma!r}")
        dr = np.asarray(self.depth_range, dtype=np.float64)
        if dr.shape != (2,) or not np.isfinite(dr).all() or dr[0] < 0 or dr[0] > dr[1] or dr[1] >= 1:
            raise ValueError(f"cfg.depth_range: expected 0 <= lo <= hi < 1, got {self.depth_range!r}")
        if not (0.0 <= float(self.depth_compensation) <= 1.0):
            raise ValueError(f"cfg.depth_compensation: expected a value in [0, 1], got {self.depth_compensation!r}")


def _truncated_normal(rng, shape, truncate):
    """Standard normal samples of ``shape``, clipped to +-``truncate`` (no clipping when ``truncate`` <= 0)."""
    x = rng.standard_normal(shape)
    return np.clip(x, -truncate, truncate) if truncate > 0 else x



def _checked_inputs(body, params, rng, cfg) -> EstimatorErrorConfig:
    """The estimator functions' common arguments checked (clear errors naming the argument); returns ``cfg`` or the
    default ``EstimatorErrorConfig``."""
    if not isinstance(body, BodyModel):
        raise ValueError(f"body: expected a BodyModel, got {type(body).__name__}")
    if not isinstance(params, BodyParams):
        raise ValueError(f"params: expected BodyParams, got {type(params).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    cfg = EstimatorErrorConfig() if cfg is None else cfg
    if not isinstance(cfg, EstimatorErrorConfig):
        raise ValueError(f"cfg: expected an EstimatorErrorConfig, got {type(cfg).__name__}")
    try:
        body.check_params(params)
    except ValueError as exc:
        raise ValueError(f"params: {exc}") from exc
    return cfg

def estimator_error(
    body: BodyModel,
    params: BodyParams,
    rng: np.random.Generator,
    cfg: EstimatorErrorConfig | None = None,
    camera_center=None,
) -> BodyParams:
    """Simulate the errors of an HMR-style estimator on ground-truth body parameters.

    * bone rotations: each bone's rotation is composed with an independent axis-angle noise (in its own frame,
      per-axis sigma ``cfg.bone_sigmas``), so the angle between the true and the estimated local rotation is the
      noise's norm;
    * global orientation: world-frame tilt (X, Y) and yaw (Z) errors composed on the left;
    * phenotype: independent perturbations (``cfg.phenotype_sigma``), clipped to [0, 1];
    * depth / scale (only with ``camera_center``): the body's centre (its mean vertex) is moved along the ray from
      the camera by a factor 1 +- U(depth_range) and its height value is changed so that its metric height scales
      by that factor to the power ``depth_compensation`` (the 2D projection keeps a similar size).

    Args:
        body: the body model.
        params: ground-truth ``BodyParams`` (batch B); not modified.
        rng: numpy random generator.
        cfg: ``EstimatorErrorConfig`` (default values when None).
        camera_center: optional (3,) camera centre in world coordinates.

    Returns:
        New ``BodyParams`` of batch B (float64).
    """
    cfg = _checked_inputs(body, params, rng, cfg)
    n_ph = len(body.phenotype_labels)
    cfg.validate(n_ph)
    cam = None
    if camera_center is not None:
        cam = np.asarray(camera_center.detach().cpu() if isinstance(camera_center, torch.Tensor) else camera_center,
                         dtype=np.float64)  # fmt: skip
        if cam.shape != (3,) or not np.isfinite(cam).all():
            raise ValueError(f"camera_center: expected a finite (3,) point, got shape {cam.shape}")

    p = params.to(torch.float64)
    b, nj = p.batch_size, len(body.bone_labels)
    sig = cfg.bone_sigmas(body.bone_labels)
    noise = _truncated_normal(rng, (b, nj, 3), cfg.truncate) * sig[None, :, None]
    g_noise = _truncated_normal(rng, (b, 3), cfg.truncate) * np.radians(
        [cfg.global_tilt_sigma_deg, cfg.global_tilt_sigma_deg, cfg.global_yaw_sigma_deg]
    )
    ph_noise = _truncated_normal(rng, p.phenotype.shape, cfg.truncate) * np.asarray(cfg.phenotype_sigma)
    factor = None
    if cam is not None:
        lo, hi = cfg.depth_range
        factor = 1.0 + rng.uniform(lo, hi, b) * rng.choice([-1.0, 1.0], b)
    return _apply_errors(body, params, p, cfg, noise, g_noise, ph_noise, factor, cam)


def _apply_errors(body: BodyModel, params: BodyParams, p: BodyParams, cfg: EstimatorErrorConfig, noise: np.ndarray,
                  g_noise: np.ndarray, ph_noise: np.ndarray, factor: np.ndarray | None, cam) -> BodyParams:
    """The estimate of ``p`` (``params`` in float64) under drawn errors: bone noise (B, J, 3) and global noise (B, 3)
    in radians, phenotype noise (B, P), depth factors (B,) (None: no depth error) about the camera centre ``cam``."""
    b, nj = p.batch_size, len(body.bone_labels)
    rot = p.bone_rotations.detach().cpu().numpy().reshape(-1, 3)
    est_rot = (Rotation.from_rotvec(rot) * Rotation.from_rotvec(noise.reshape(-1, 3))).as_rotvec().reshape(b, nj, 3)
    g_err = Rotation.from_rotvec(g_noise * [0, 0, 1]) * Rotation.from_rotvec(g_noise * [1, 1, 0])
    est_glob = (g_err * Rotation.from_rotvec(p.global_orient.detach().cpu().numpy())).as_rotvec()

    ph = p.phenotype.detach().cpu().numpy()
    est_ph = np.clip(ph + ph_noise, 0, 1)
    est_t = p.translation.detach().cpu().numpy().copy()

    out = BodyParams(
        phenotype=torch.as_tensor(est_ph, dtype=torch.float64),
        bone_rotations=torch.as_tensor(est_rot, dtype=torch.float64),
        global_orient=torch.as_tensor(est_glob, dtype=torch.float64),
        translation=torch.as_tensor(est_t, dtype=torch.float64),
    )
    if cam is not None and factor is not None:
        with torch.no_grad():
            centre = body.pose(params.to(torch.float64)).mean(dim=1).numpy()  # (B, 3)
        cam = np.asarray(cam, dtype=np.float64)
        est_t = est_t + (factor[:, None] - 1.0) * (centre - (cam if cam.ndim == 2 else cam[None]))
        out.translation = torch.as_tensor(est_t, dtype=torch.float64)
        if cfg.depth_compensation > 0:
            out.phenotype = torch.as_tensor(_rescale_height(body, est_ph, factor**cfg.depth_compensation))
    return out


@dataclass
class TemporalErrorConfig:
    """How an estimator's errors evolve over the frames of a clip (``estimator_error_sequence``).

    Every error component is ``sigma * z_t`` with ``z_t`` a unit-variance mix of a stationary AR(1) process
    (``a_t = rho a_{t-1} + sqrt(1 - rho^2) e_t``: slow, correlated errors, as a tracker's) and white per-frame jitter:
    ``z_t = sqrt(1 - jitter) a_t + sqrt(jitter) w_t``, so each frame's marginal error equals ``estimator_error``'s
    (then truncated at ``cfg.truncate``). The phenotype error is mostly one bias for the whole clip
    (``shape_bias`` of its variance) plus the same AR + jitter mix for the rest; the depth factor is one draw of
    ``depth_range`` for the clip times ``1 + depth_sigma * z_t``.

    Attributes:
        rho: AR(1) coefficient per frame (0.92 at 25 fps: the correlation falls to 1/e in ~12 frames, 0.5 s).
        jitter: share of the variance that is white per-frame noise (0: smooth errors only).
        shape_bias: share of the phenotype error variance that is constant over the clip.
        depth_sigma: relative per-frame variation of the depth factor.
    """

    rho: float = 0.92
    jitter: float = 0.2
    shape_bias: float = 0.8
    depth_sigma: float = 0.003

    def validate(self) -> None:
        for name, hi in (("rho", 1.0), ("jitter", 1.0), ("shape_bias", 1.0), ("depth_sigma", 0.2)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= float(v) <= hi) or (name == "rho" and float(v) >= 1.0):
                raise ValueError(f"temporal.{name}: expected a number in [0, {hi}{')' if name == 'rho' else ']'}, "
                                 f"got {v!r}")


def correlated_normal(rng: np.random.Generator, frames: int, shape: tuple, rho: float, jitter: float) -> np.ndarray:
    """(frames, *shape) unit-variance noise: ``sqrt(1 - jitter)`` x a stationary AR(1) process of coefficient ``rho``
    plus ``sqrt(jitter)`` x white noise (lag-1 correlation ``(1 - jitter) rho``)."""
    if frames < 1:
        raise ValueError(f"frames: expected >= 1, got {frames}")
    e = rng.standard_normal((frames, *shape))
    w = rng.standard_normal((frames, *shape))
    a = np.empty_like(e)
    a[0] = e[0]
    k = np.sqrt(1.0 - rho * rho)
    for t in range(1, frames):
        a[t] = rho * a[t - 1] + k * e[t]
    return np.sqrt(1.0 - jitter) * a + np.sqrt(jitter) * w


def estimator_error_sequence(
    body: BodyModel,
    params: BodyParams,
    rng: np.random.Generator,
    cfg: EstimatorErrorConfig | None = None,
    temporal: TemporalErrorConfig | None = None,
    camera_center=None,
) -> BodyParams:
    """``estimator_error`` for the F frames of one clip (``params`` of batch F, in frame order), with errors
    correlated over time as a tracker makes them (``TemporalErrorConfig``): each frame's error has the marginal
    distribution of ``estimator_error``'s, but neighbouring frames' errors are alike.

    Args:
        body, params (batch F), rng, cfg: as for ``estimator_error``.
        temporal: ``TemporalErrorConfig`` (defaults when None).
        camera_center: optional (3,) or (F, 3) camera centre(s) in world coordinates (the depth error).
    Returns:
        New ``BodyParams`` of batch F (float64).
    """
    cfg = _checked_inputs(body, params, rng, cfg)
    temporal = TemporalErrorConfig() if temporal is None else temporal
    if not isinstance(temporal, TemporalErrorConfig):
        raise ValueError(f"temporal: expected a TemporalErrorConfig, got {type(temporal).__name__}")
    cfg.validate(len(body.phenotype_labels))
    temporal.validate()
    p = params.to(torch.float64)
    f, nj, n_ph = p.batch_size, len(body.bone_labels), len(body.phenotype_labels)
    cam = None
    if camera_center is not None:
        cam = np.asarray(camera_center, dtype=np.float64)
        if cam.shape not in ((3,), (f, 3)) or not np.isfinite(cam).all():
            raise ValueError(f"camera_center: expected finite (3,) or ({f}, 3) points, got shape {cam.shape}")
    rho, jit, tr = float(temporal.rho), float(temporal.jitter), float(cfg.truncate)

    def clip(z):
        return np.clip(z, -tr, tr) if tr > 0 else z

    sig = cfg.bone_sigmas(body.bone_labels)
    noise = clip(correlated_normal(rng, f, (nj, 3), rho, jit)) * sig[None, :, None]
    g_noise = clip(correlated_normal(rng, f, (3,), rho, jit)) * np.radians(
        [cfg.global_tilt_sigma_deg, cfg.global_tilt_sigma_deg, cfg.global_yaw_sigma_deg])
    sb = float(temporal.shape_bias)
    ph_z = np.sqrt(sb) * rng.standard_normal(n_ph)[None] + np.sqrt(1 - sb) * correlated_normal(rng, f, (n_ph,), rho,
                                                                                                 jit)
    ph_noise = clip(ph_z) * np.asarray(cfg.phenotype_sigma)
    factor = None
    if cam is not None:
        lo, hi = cfg.depth_range
        base = 1.0 + rng.uniform(lo, hi) * rng.choice([-1.0, 1.0])
        factor = base * (1.0 + float(temporal.depth_sigma) * clip(correlated_normal(rng, f, (), rho, jit)))
    return _apply_errors(body, params, p, cfg, noise, g_noise, ph_noise, factor, cam)


def _rescale_height(body: BodyModel, phenotype: np.ndarray, factor: np.ndarray) -> np.ndarray:
    """Change the 'height' value of phenotypes (B, P) so that the rest height scales by ``factor`` (B,)."""
    k = list(body.phenotype_labels).index("height") if "height" in body.phenotype_labels else None
    if k is None:
        return phenotype
    b = len(phenotype)
    step = 0.05
    probe = np.concatenate([phenotype, phenotype])
    probe[b:, k] = np.where(phenotype[:, k] + step <= 1, phenotype[:, k] + step, phenotype[:, k] - step)
    params = body.default_params(2 * b)
    params.phenotype = torch.as_tensor(probe, dtype=torch.float64)
    with torch.no_grad():
        z = body.pose(params)[..., 2].numpy()
    h = np.ptp(z, axis=1)
    slope = (h[b:] - h[:b]) / (probe[b:, k] - probe[:b, k])  # metres per unit of 'height'
    out = phenotype.copy()
    out[:, k] = np.clip(phenotype[:, k] + (factor - 1.0) * h[:b] / np.maximum(slope, 1e-3), 0.0, 1.0)
    return out


__all__ = ["ESTIMATOR_PRESETS", "EstimatorErrorConfig", "TemporalErrorConfig", "correlated_normal", "estimator_error",
           "estimator_error_sequence"]
