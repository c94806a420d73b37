"""The body-fit optimiser: staged L-BFGS / Adam over ``_Problem`` states, ``fit_body`` and ``fit_sequence``.

Stages (``_fit_one``): (1) rigid, from several yaw hypotheses; (2) + the bone rotations; (3) + the phenotype (and the
silhouette); (4) the pose again with the final phenotype. ``_optimise`` keeps the best finite state of each stage.
``fit_sequence`` fits the frames of a video in order, each from its predecessor, with a temporal term.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np
import torch

from mgt.body.base import BodyModel, BodyParams
from mgt.fitting.config import FitConfig
from mgt.fitting.keypoints import N_KEYPOINTS, check_keypoints
from mgt.fitting.lbfgs import lbfgs
from mgt.fitting.problem import _as_params, _check_mask_overlap, _Problem, _State, _Temporal, body_keypoints
from mgt.render.camera import Camera

log = logging.getLogger(__name__)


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
    # the optimiser's variables are the fields times their scales (``_Problem.variable_scales``)
    scales = problem.variable_scales(s, names)
    leaves = [(getattr(s, n).detach() * scales[n]).clone().requires_grad_(True) for n in names]
    best = {"loss": math.inf, "values": [t.detach().clone() for t in leaves]}
    evals = [0]

    def evaluate():
        for n, t in zip(names, leaves, strict=True):
            setattr(s, n, t / scales[n])
        per = loss_fn(s)
        total = per.sum()
        evals[0] += 1
        val = float(total.detach())
        if math.isfinite(val) and val < best["loss"]:
            best["loss"] = val
            best["values"] = [t.detach().clone() for t in leaves]
        return total

    if cfg.optimizer == "lbfgs":
        def closure():
            for t in leaves:
                t.grad = None
            total = evaluate()
            if torch.isfinite(total):
                total.backward()
            else:  # make the line search back off: a huge value with a zero gradient
                for t in leaves:
                    t.grad = torch.zeros_like(t)
                total = torch.tensor(1e30, dtype=torch.float64)
            return total

        try:
            lbfgs(closure, leaves, max_iter=iters, max_eval=int(iters * 1.25) + 1, history=20, tol_grad=1e-9,
                  tol_change=1e-12)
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
    for n, v in zip(names, best["values"], strict=True):
        setattr(s, n, (v / scales[n]).detach())
    with torch.no_grad():
        return loss_fn(s), evals[0]


def _sum_terms(terms: dict) -> torch.Tensor:
    return sum(terms.values())


MIN_SPREAD_PX = 3.0  # confident keypoints closer together than this cannot place a body
DEPTH_RANGE_M = (0.2, 200.0)  # a fitted body outside this distance from the camera is an error, not a result


def _check_inputs(keypoints, camera, body_model, name: str) -> np.ndarray:
    if not isinstance(camera, Camera):
        raise ValueError(f"camera: expected a mgt.render.camera.Camera, got {type(camera).__name__}")
    if not isinstance(body_model, BodyModel):
        raise ValueError(f"body_model: expected a BodyModel, got {type(body_model).__name__}")
    return check_keypoints(keypoints, name)


def _check_world(world, name: str) -> np.ndarray:
    w = np.asarray(world, np.float64)
    if w.shape != (N_KEYPOINTS, 3) or not np.isfinite(w).all():
        raise ValueError(f"{name}: world keypoints must be a finite ({N_KEYPOINTS}, 3) array, got shape {w.shape}")
    return w


def _check_phenotype(phenotype, body: BodyModel) -> torch.Tensor:
    """(1, P) float64 phenotype from an array-like of P values in [0, 1] (``body.phenotype_labels`` order)."""
    n = len(body.phenotype_labels)
    try:
        ph = np.asarray(phenotype.detach().cpu() if isinstance(phenotype, torch.Tensor) else phenotype, np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"phenotype: expected {n} numbers, got {phenotype!r}") from exc
    if ph.size != n or not np.isfinite(ph).all() or ph.min() < 0.0 or ph.max() > 1.0:
        raise ValueError(f"phenotype: expected {n} finite values in [0, 1] ({', '.join(body.phenotype_labels)}), "
                         f"got {np.array2string(ph.ravel(), precision=4)}")
    return torch.from_numpy(ph.reshape(1, n).copy())


def _fit_one(keypoints: np.ndarray, camera: Camera, body: BodyModel, mask, init, cfg: FitConfig,
             temporal: _Temporal | None, name: str, warm: BodyParams | None = None,
             world: np.ndarray | None = None, phenotype: torch.Tensor | None = None) -> tuple[BodyParams, dict]:
    t0 = time.perf_counter()
    init_p = _as_params(init, body)
    if phenotype is not None:  # a known phenotype (checked by the caller): the start and the prior's anchor
        init_p.phenotype = phenotype.clone()
    n_valid = int((keypoints[:, 2] >= cfg.min_confidence).sum())
    if n_valid < cfg.min_keypoints:
        raise ValueError(f"{name}: only {n_valid} keypoints with confidence >= {cfg.min_confidence} "
                         f"(at least {cfg.min_keypoints} needed)")
    confident = keypoints[keypoints[:, 2] >= cfg.min_confidence, :2]
    spread = float(np.linalg.norm(confident.max(0) - confident.min(0)))
    if spread < MIN_SPREAD_PX:
        raise ValueError(f"{name}: the confident keypoints span only {spread:.3g} pixels (collapsed onto one point); "
                         "a body cannot be placed from them")
    problem = _Problem(body, keypoints, camera, cfg, mask, warm if warm is not None else init_p, temporal, name,
                       world=world)
    if problem.dist is not None:
        _check_mask_overlap(problem, name)
    stages = []
    state = None
    # a sequence frame keeps its predecessor's phenotype exactly (one person, one shape), also when its warm start
    # fails and it is fitted afresh; the fit's logit parametrisation would otherwise round it off
    kept_phenotype = None if warm is None else warm.phenotype.detach().clone()
    if kept_phenotype is None and phenotype is not None and not cfg.fit_phenotype:
        kept_phenotype = init_p.phenotype.clone()  # a given phenotype that is not fitted comes back exactly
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
        pose_iters = cfg.world_pose_iters if problem.world is not None and cfg.w_world > 0 else cfg.pose_iters
        per, n = _optimise(problem, state, ("rot_delta", "ab", "log_z", "theta"), int(pose_iters),
                           lambda s: _sum_terms(problem.losses(s, cfg.pose_sigma_m)))
        stages.append({"stage": "pose", "loss": [float(x) for x in per], "evaluations": n})
        best = int(torch.argmin(per))
        state = state.select([best])
        extra["yaw_deg"] = yaw[best]
        # stage 3: + phenotype, + silhouette
        fit_ph = cfg.fit_phenotype and kept_phenotype is None
        names = ("rot_delta", "ab", "log_z", "theta") + (("z_ph",) if fit_ph else ())
        if cfg.shape_iters > 0 and (fit_ph or problem.dist is not None):
            per, n = _optimise(problem, state, names, int(cfg.shape_iters),
                               lambda s: _sum_terms(problem.losses(s, cfg.sigma_m, use_mask=True)))
            stages.append({"stage": "shape", "loss": float(per[0]), "evaluations": n})
        # stage 4: the pose again with the final phenotype (cheap without a mask)
        if cfg.refine_iters > 0:
            per, n = _optimise(problem, state, ("rot_delta", "ab", "log_z", "theta"), int(cfg.refine_iters),
                               lambda s: _sum_terms(problem.losses(s, cfg.sigma_m, use_mask=cfg.refine_silhouette)))
            stages.append({"stage": "refine", "loss": float(per[0]), "evaluations": n})
        best = 0

    params = problem.to_params(state, best)
    if kept_phenotype is not None:
        params.phenotype = kept_phenotype.to(params.phenotype.dtype)
    for key in ("phenotype", "bone_rotations", "global_orient", "translation"):
        if not torch.isfinite(getattr(params, key)).all():  # pragma: no cover - guarded by _optimise
            raise ValueError(f"{name}: the fit diverged ({key} is not finite)")
    depth = float((params.translation[0].numpy() @ camera.R.T + camera.t)[2])
    if not DEPTH_RANGE_M[0] <= depth <= DEPTH_RANGE_M[1]:
        raise ValueError(f"{name}: the fit placed the body {depth:.3g} m from the camera, outside "
                         f"{DEPTH_RANGE_M[0]:g}..{DEPTH_RANGE_M[1]:g} m: the keypoints do not describe a person "
                         "this camera could see (check the keypoints and the camera)")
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



def fit_body(keypoints, camera: Camera, body_model: BodyModel, mask=None, init=None, cfg: FitConfig | None = None,
             name: str = "keypoints", world=None, phenotype=None) -> tuple[BodyParams, dict]:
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
        world: optional (17, 3) COCO-17 3D keypoints in metres, camera axes (x right, y down, z forward), relative
            to the mid-hip (``mgt.detect.formats.coco17_world``: BlazePose's world landmarks); a robust 3D term
            (``cfg.w_world``) then resolves which limbs point toward the camera (not the body's size: the
            landmarks are about average-adult sized, docs/experiments.md).
        phenotype: optional known phenotype, ``len(body_model.phenotype_labels)`` values in [0, 1] (e.g. a child's
            age): the fit starts from it (instead of ``init``'s or the average) and its prior pulls toward it; with
            ``cfg.fit_phenotype=False`` it is kept exactly.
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
    world = None if world is None else _check_world(world, name)
    ph = None if phenotype is None else _check_phenotype(phenotype, body_model)
    params, info = _fit_one(kp, camera, body_model, mask, init, cfg, None, name, world=world, phenotype=ph)
    info["keypoints3d"] = info["keypoints3d"].tolist()
    return params, info


def fit_sequence(keypoints, cameras, body_model: BodyModel, masks=None, init=None, cfg: FitConfig | None = None,
                 progress: bool = False, name: str = "keypoints", world=None,
                 phenotype=None) -> tuple[list[BodyParams], dict]:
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
        init: optional start of the first fitted frame (as ``fit_body``); phenotype: a known phenotype (as
            ``fit_body``), every frame keeps the first fitted frame's.
        world: optional list of T (17, 3) world keypoints (or None entries), as ``fit_body``'s ``world``.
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
    ms = [None] * n if masks is None else masks if hasattr(masks, "__getitem__") else list(masks)  # read on access
    if len(ms) != n:
        raise ValueError(f"masks: {len(ms)} masks for {n} frames")
    ws = [None] * n if world is None else [None if w is None else _check_world(w, f"{name}: frame {t}")
                                           for t, w in enumerate(world)]
    if len(ws) != n:
        raise ValueError(f"world: {len(ws)} entries for {n} frames")
    for t in range(n):
        _check_inputs(kps[t], cams[t], body_model, f"{name}: frame {t}")
    ph = None if phenotype is None else _check_phenotype(phenotype, body_model)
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
    params, info = _fit_one(kps[first], cams[first], body_model, ms[first], init, cfg, None, f"{name}: frame {first}",
                            world=ws[first], phenotype=ph)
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
                                warm=warm, world=ws[t])
        out[t], kp3d[t] = params, torch.as_tensor(info["keypoints3d"])
        per_frame[t] = {"reprojection_px": info["reprojection_px"], "seconds": info["seconds"]}
        bar.update(1)
    bar.close()
    return list(out), {"per_frame": per_frame, "copied": sorted(copied), "first_fitted": first,
                       "seconds": time.perf_counter() - t0}


__all__ = ["fit_body", "fit_sequence"]
