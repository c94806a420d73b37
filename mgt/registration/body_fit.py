"""Fit the body model's pose and phenotype to a cleaned scan by robust point-to-surface distances.

The scan is given as dense surface samples with normals in the registration frame (metres, +Z up). The fit runs
in stages, each an L-BFGS solve (``mgt.fitting.lbfgs``) of a robust two-way distance with correspondences fixed
inside a solve and refreshed between solves (ICP-style):

1. rigid starts: ``yaw_hypotheses`` yaws about +Z times {upright, upside down} (the up *sign* of a scan is often
   unknown), each with the rest pose, moved and turned (global orientation, translation, and the height
   phenotype for the overall size) onto the scan;
2. the ``keep`` best starts get the major bones (``mgt.body.skeleton.MAJOR_BONES``) and the phenotype;
3. the best one gets every body bone but fingers and toes, then is clipped to the joint limits.

Distances: body -> scan point-to-plane (the scan's normal at the nearest sample) mixed with point-to-point, and
scan -> body point-to-point to the nearest body vertex of the subset, both under a Geman-McClure kernel of scale
``sigma`` (annealed). The clothed scan lies outside the body, so the fitted body is a little too large: it is only
the start of the non-rigid stage (``mgt.registration.nonrigid``), which does the rest.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from mgt.body import BodyModel, BodyParams

_SKIP_STEMS = ("finger", "metacarpal", "thumb", "toe", "eye", "jaw", "tongue", "breast")


@dataclass
class BodyFitConfig:
    """Settings of ``fit_body_to_scan`` (defaults: a few seconds on one core)."""

    body_vertices: int = 2500  # template vertices (evenly spaced) posed in the fit
    scan_points: int = 3000  # scan samples in the scan -> body term
    yaw_hypotheses: int = 8  # rigid starts about +Z without a facing estimate (times 2 with try_flip)
    facing_spread_deg: tuple = (0.0,)  # rigid starts about a facing estimate from renders (beside the keypoint fit)
    try_flip: bool = False  # also try the scan upside down
    keep: int = 1  # rigid starts carried into the pose stage (beside the keypoint fit of a render)
    pose_starts: int = 3  # of all starts (keypoint fits + rigid), the best this many by start score get the pose stages
    rigid_rounds: int = 3  # correspondence refreshes x iterations, per stage
    rigid_iters: int = 15
    shape_rounds: int = 2  # phenotype (+ rigid) stages: each evaluation rebuilds the rest model (slow)
    shape_iters: int = 8
    pose_rounds: int = 5  # major bones with the phenotype fixed (fast)
    pose_iters: int = 25
    full_rounds: int = 3  # every body bone
    full_iters: int = 25
    sigma_start: float = 0.15  # Geman-McClure scale (m), annealed to sigma_end
    sigma_end: float = 0.03
    w_pose: float = 1e-3  # L2 of the local bone rotations (rad^2)
    w_phenotype: float = 1e-2  # L2 of the phenotype change from 0.5
    w_plane: float = 0.7  # share of point-to-plane in the body -> scan term
    w_inside: float = 0.3  # weight of the pairs where the body lies inside the scan (clothing is outside the body:
    #                        below 1 the fit is pulled less toward the cloth than out of it); 1: symmetric
    inside_per_refresh: bool = False  # which side a pair is on: fixed at each correspondence refresh (a smooth loss
    #                                   inside a solve) instead of re-read at every step (the measured default)
    w_wide: float = 0.0  # weight of a second, wide Geman-McClure kernel (scale sigma_wide) in both directions
    sigma_wide: float = 0.15
    w_keypoints: float = 0.5  # 3D keypoints triangulated from renders (when given), Geman-McClure of scale below
    keypoint_sigma: float = 0.05
    keypoint_support: int = 40  # template vertices per keypoint in the (sparsified) regressor
    keypoint_hands: float = 0.5  # weight of the hand landmarks (pinky / index / thumb knuckles: the hand's turn)
    keypoint_feet: float = 0.5  # weight of the heels and foot tips (the foot's turn); both need (27, 3) keypoints
    #                             (COCO-17 + ``mgt.registration.views.EXTRA_NAMES``)
    keypoint_face: float = 0.5  # weight of the face keypoints (nose, eyes, ears: the head's turn) against the
    #                             body joints' 1 in that term; 0: the body joints (shoulders .. ankles) only
    fit_hands: bool = False  # the last stage fits finger flexion: per hand, 3 angles (knuckle, middle, tip joint)
    #                         shared by fingers 2-5 (a relaxed hand curls them together); the thumb stays at rest
    w_curl: float = 1e-3  # L2 of those angles (rad^2)
    normal_gate_deg: float | None = 60.0  # correspondences only between body and scan points whose normals agree
    #                                       within this angle (the nearest such of ``normal_candidates``); None: off
    normal_candidates: int = 8
    normal_from_stage: str = "pose"  # where the gate starts: "rigid" (every stage) or "pose" (the pose stages)
    final_candidates: int = 1  # pose-stage results that get the last stages; the best two-way score after them wins
    full_sigmas: tuple = ()  # Geman-McClure scales (m) of the last stage's rounds (default: sigma_end for each)


_CURL_SCALE = 10.0  # the curl variables are radians / this: steps the size of the bone rotations' for L-BFGS


def _gm(r2: torch.Tensor, sigma: float) -> torch.Tensor:
    s2 = sigma * sigma
    return r2 / (r2 + s2)


def _yaw_flip(yaw: float, flip: bool) -> np.ndarray:
    """(3,) axis-angle of a yaw about +Z after an optional half turn about +X (upside down)."""
    from scipy.spatial.transform import Rotation

    r = Rotation.from_euler("z", yaw)
    if flip:
        r = Rotation.from_euler("x", math.pi) * r
    return r.as_rotvec()


_EXTRA_CACHE: dict = {}


def extra_regressor(body: BodyModel, support: int = 12) -> list[np.ndarray]:
    """Template vertex sets (one per ``mgt.registration.views.EXTRA_NAMES`` landmark) whose mean is that landmark:
    the ``support`` surface vertices nearest the pinky / index first knuckles and the thumb's second knuckle (bone
    heads of ``finger5-1``, ``finger2-1``, ``finger1-2``), and around the heel (the rearmost of the foot's lowest
    vertices) and the foot tip (its foremost vertex); the rest template faces -Y."""
    key = id(body)
    if key in _EXTRA_CACHE:
        return _EXTRA_CACHE[key]
    from scipy.spatial import cKDTree

    labels = [str(b) for b in body.bone_labels]
    with torch.no_grad():
        v, joints = body.pose_with_joints(body.default_params())
    v, joints = v[0].numpy(), joints[0].numpy()
    regions = body.regions()
    out = []
    for bone in ("finger5-1", "finger2-1", "finger1-2"):
        for side in "LR":
            hand = np.flatnonzero(regions[f"hand.{side}"])
            _, nn = cKDTree(v[hand]).query(joints[labels.index(f"{bone}.{side}")], k=support)
            out.append(hand[nn])
    for what in ("heel", "tip"):
        for side in "LR":
            foot = np.flatnonzero(regions[f"foot.{side}"])
            fv = v[foot]
            if what == "heel":
                low = np.flatnonzero(fv[:, 2] < fv[:, 2].min() + 0.02)
                p = fv[low[np.argmax(fv[low, 1])]]
            else:
                p = fv[np.argmin(fv[:, 1])]
            _, nn = cKDTree(fv).query(p, k=support)
            out.append(foot[nn])
    _EXTRA_CACHE[key] = out
    return out


class _Scan:
    """Scan samples with a KD-tree (points (N, 3), normals (N, 3)) and a fixed subset for the scan -> body term."""

    def __init__(self, points: np.ndarray, normals: np.ndarray, n_sub: int, rng: np.random.Generator):
        from scipy.spatial import cKDTree

        self.points, self.normals = points, normals
        self.tree = cKDTree(points)
        sub = rng.choice(len(points), size=min(n_sub, len(points)), replace=False)
        self.sub = torch.from_numpy(points[sub])
        self.sub_normals = normals[sub]


class _Fitter:
    def __init__(self, body: BodyModel, scan: _Scan, cfg: BodyFitConfig):
        self.body, self.scan, self.cfg = body, scan, cfg
        n = body.n_vertices
        step = max(1, n // cfg.body_vertices)
        self.index = torch.arange(0, n, step)
        labels = [str(b) for b in body.bone_labels]
        from mgt.body.skeleton import MAJOR_BONES

        self.major = [labels.index(b) for b in MAJOR_BONES if b in labels]
        stems = [b.split(".")[0].rstrip("0123456789-") for b in labels]
        self.all_bones = [i for i, s in enumerate(stems) if not s.startswith(_SKIP_STEMS)]
        self.height = list(body.phenotype_labels).index("height") if "height" in body.phenotype_labels else None
        self.kp = None
        self._area = None
        self.curl = self._curl_basis(labels) if cfg.fit_hands else None
        self._faces = np.asarray(body.faces, dtype=np.int64)
        self.use_normals = False  # switched on by the stage that starts the normal gate
        self._sub_normals = torch.from_numpy(scan.sub_normals)

    def _curl_basis(self, labels: list[str]):
        """(bones (k,), basis (6, k, 3)): the local rotation vector per unit of each hand-curl angle (L then R; knuckle,
        middle, tip), i.e. flexion about each finger joint's anatomical flexion axis (``mgt.body.skeleton``)."""
        from mgt.body.skeleton import anatomical_angles

        J = len(labels)
        # anatomical = frames @ local: the frames' rows, recovered through the public map of the basis vectors
        frames = np.stack([anatomical_angles(self.body, np.tile(e, (J, 1))) for e in np.eye(3)], axis=-1)  # (J,3,3)
        bones, rows = [], []
        for h, side in enumerate("LR"):
            for k in range(2, 6):
                for level in range(3):
                    name = f"finger{k}-{level + 1}.{side}"
                    if name in labels:
                        j = labels.index(name)
                        bones.append(j)
                        rows.append((3 * h + level, frames[j][0]))  # local direction of anatomical component 0
        if len(bones) < 6:
            return None
        basis = np.zeros((6, len(bones), 3))
        for c, (a, d) in enumerate(rows):
            basis[a, c] = d
        return torch.tensor(bones), torch.from_numpy(basis)

    def area_centroid(self, verts: np.ndarray) -> np.ndarray:
        """Area-weighted centroid (3,) of the posed subset ``verts`` (k, 3), weights from the rest template's
        vertex areas (the first ``len(verts)`` subset vertices)."""
        if self._area is None:
            import trimesh

            rest = np.asarray(self.body.template_vertices, dtype=np.float64)
            mesh = trimesh.Trimesh(rest, np.asarray(self.body.faces), process=False)
            area = np.zeros(len(rest))
            np.add.at(area, np.asarray(self.body.faces).ravel(), np.repeat(mesh.area_faces / 3.0, 3))
            self._area = area
        w = self._area[self.index.numpy()[: len(verts)]]
        return (w[:, None] * verts).sum(0) / max(w.sum(), 1e-12)

    def set_keypoints(self, kp3d: np.ndarray, conf: np.ndarray) -> None:
        """3D keypoint targets (J, 3) with confidences (J,): COCO-17 (J = 17), optionally followed by the 10 hand and
        foot landmarks of ``mgt.registration.views.EXTRA_NAMES`` (J = 27). The body joints (shoulders .. ankles)
        weigh 1 (their weights sum to 1), the face points ``cfg.keypoint_face``, the hand landmarks
        ``cfg.keypoint_hands`` and the feet's ``cfg.keypoint_feet`` (0: not used)."""
        cfg = self.cfg
        kp3d = np.asarray(kp3d, dtype=np.float64)
        conf = np.asarray(conf, dtype=np.float64)
        W = np.asarray(self.body.keypoint_regressor())  # (17, n)
        top = np.argsort(-W, axis=1)[:, : cfg.keypoint_support]
        rows = [(top[r], W[r, top[r]]) for r in range(17)]
        gain = np.array([cfg.keypoint_face] * 5 + [1.0] * 12)
        if len(kp3d) >= 27 and (cfg.keypoint_hands > 0 or cfg.keypoint_feet > 0):
            rows += [(ix, np.ones(len(ix))) for ix in extra_regressor(self.body)]
            gain = np.concatenate([gain, [cfg.keypoint_hands] * 6 + [cfg.keypoint_feet] * 4])
        c = conf[: len(gain)] * gain
        if (conf[5:17] > 0).sum() < 4:
            return
        use = np.flatnonzero(c > 0)
        index = np.unique(np.concatenate([rows[r][0] for r in use]))
        Ws = np.zeros((len(use), len(index)))
        for i, r in enumerate(use):
            cols = np.searchsorted(index, rows[r][0])
            Ws[i, cols] = rows[r][1]
        Ws /= Ws.sum(1, keepdims=True)
        # the keypoint vertices join the posed subset (one subset: the backend caches its set-up per subset)
        start = len(self.index)
        self.index = torch.cat([self.index, torch.from_numpy(index)])
        self.kp = (start, torch.from_numpy(Ws), torch.from_numpy(kp3d[use]),
                   torch.from_numpy(c[use] / c[5:17].sum()))  # the body joints' weights sum to 1

    def keypoint_loss(self, verts: torch.Tensor) -> torch.Tensor:
        """The 3D keypoint term of the posed subset ``verts`` (k, 3)."""
        start, W, target, c = self.kp
        joints = W @ verts[start:]  # (used keypoints, 3)
        return self.cfg.w_keypoints * (c * _gm(((joints - target) ** 2).sum(-1), self.cfg.keypoint_sigma)).sum()

    def params(self, orient, trans, rot_free, bones, pheno, curl=None) -> BodyParams:
        J = len(self.body.bone_labels)
        rot = torch.zeros(1, J, 3, dtype=torch.float64)
        if bones:
            rot = rot.index_put((torch.zeros(len(bones), dtype=torch.long), torch.tensor(bones)), rot_free)
        if curl is not None and self.curl is not None:
            fb, basis = self.curl
            rot = rot.index_put((torch.zeros(len(fb), dtype=torch.long), fb),
                                torch.einsum("a,akc->kc", curl * _CURL_SCALE, basis))
        return BodyParams(phenotype=pheno, bone_rotations=rot, global_orient=orient, translation=trans)

    def loss(self, verts: torch.Tensor, corr, sigma: float) -> torch.Tensor:
        """verts (k, 3); corr = (target points (k, 3), target normals (k, 3), scan->body vertex index (s,))."""
        tgt, nrm, back = corr[:3]
        d = verts - tgt
        plane = (d * nrm).sum(-1) ** 2
        point = (d * d).sum(-1)
        w = self.cfg.w_plane
        gap = self.scan.sub - verts[back]  # (s, 3)
        back2 = (gap * gap).sum(-1)
        if len(corr) > 4 and corr[4] is not None:  # sides fixed at the refresh
            plane, point, back2 = plane * corr[4][0], point * corr[4][0], back2 * corr[4][1]
        elif self.cfg.w_inside != 1.0:  # body inside the scan: the scan's outward normal points away from the body
            wi = self.cfg.w_inside
            with torch.no_grad():
                side_f = torch.where((d * nrm).sum(-1) < 0, wi, 1.0)
                side_b = torch.where((gap * self._sub_normals).sum(-1) > 0, wi, 1.0)
            plane, point, back2 = plane * side_f, point * side_f, back2 * side_b
        if len(corr) > 3 and corr[3] is not None:  # normal-gated pairs: the others weigh 0
            wf, wb = corr[3]
            fwd = (wf * _gm(w * plane + (1 - w) * point, sigma)).sum() / wf.sum().clamp_min(1.0)
            bwd = (wb * _gm(back2, sigma)).sum() / wb.sum().clamp_min(1.0)
        else:
            fwd = _gm(w * plane + (1 - w) * point, sigma).mean()
            bwd = _gm(back2, sigma).mean()
        if self.cfg.w_wide > 0:  # a wide kernel as well: parts missed by far (a head, a hand) keep pulling
            s = self.cfg.sigma_wide
            fwd = fwd + self.cfg.w_wide * _gm(point, s).mean()
            bwd = bwd + self.cfg.w_wide * _gm(back2, s).mean()
        return fwd + bwd

    def correspondences(self, verts: np.ndarray, normals: np.ndarray | None = None):
        """Nearest scan sample of each body vertex and nearest body vertex of each scan sample of the subset; with
        ``normals`` (k, 3) of the body vertices and ``cfg.normal_gate_deg`` set, the nearest *agreeing* one of
        ``cfg.normal_candidates`` (an arm vertex is not matched to the torso's side facing it), and pairs without
        one get weight 0. Returns (target points (k, 3), target normals (k, 3), back index (s,)[, weights ((k,),
        (s,))])."""
        from scipy.spatial import cKDTree

        gate = self.cfg.normal_gate_deg
        if normals is None or gate is None:
            _, nn = self.scan.tree.query(verts, k=1)
            _, back = cKDTree(verts).query(self.scan.sub.numpy(), k=1)
            corr = (torch.from_numpy(self.scan.points[nn]), torch.from_numpy(self.scan.normals[nn]),
                    torch.from_numpy(back))
            return corr + (None, self._sides(verts, nn, back)) if self.cfg.inside_per_refresh else corr
        K = max(1, self.cfg.normal_candidates)
        cos = math.cos(math.radians(gate))

        def pick(idx, dots):  # idx, dots (q, K): the first agreeing candidate, else the nearest with weight 0
            ok = dots > cos
            first = np.argmax(ok, axis=1)
            has = ok[np.arange(len(idx)), first]
            return idx[np.arange(len(idx)), first], has.astype(np.float64)

        _, nn = self.scan.tree.query(verts, k=min(K, len(self.scan.points)))
        nn = nn.reshape(len(verts), -1)
        nn, wf = pick(nn, np.einsum("qkc,qc->qk", self.scan.normals[nn], normals))
        _, back = cKDTree(verts).query(self.scan.sub.numpy(), k=min(K, len(verts)))
        back = back.reshape(len(self.scan.sub), -1)
        back, wb = pick(back, np.einsum("qkc,qc->qk", normals[back], self.scan.sub_normals))
        return (torch.from_numpy(self.scan.points[nn]), torch.from_numpy(self.scan.normals[nn]),
                torch.from_numpy(back), (torch.from_numpy(wf), torch.from_numpy(wb)),
                self._sides(verts, nn, back) if self.cfg.inside_per_refresh else None)

    def _sides(self, verts: np.ndarray, nn: np.ndarray, back: np.ndarray):
        """((k,), (s,)) residual weights of the pairs at refresh time: ``cfg.w_inside`` where the body lies inside
        the scan, else 1."""
        wi = self.cfg.w_inside
        f = ((verts - self.scan.points[nn]) * self.scan.normals[nn]).sum(-1) < 0
        b = ((self.scan.sub.numpy() - verts[back]) * self.scan.sub_normals).sum(-1) > 0
        return torch.from_numpy(np.where(f, wi, 1.0)), torch.from_numpy(np.where(b, wi, 1.0))

    def subset_normals(self, p: BodyParams) -> np.ndarray:
        """(k, 3) unit normals of the posed body at the subset vertices (from the whole posed mesh)."""
        from mesh_ops.normals import vertex_normals

        with torch.no_grad():
            v = self.body.pose(p)[0].numpy()
        return vertex_normals(v, self._faces)[self.index.numpy()]

    def run(self, state: dict, bones: list[int], fit_pheno: str, rounds: int, iters: int, sigmas,
            fit_curl: bool = False) -> float:
        """Optimise ``state`` (orient (1,3), trans (1,3), rot (len(bones), 3) over ``state['bones']``, pheno (1,P),
        optional curl (6,): the hand-curl angles) in place; fit_pheno: "none", "height" or "all"; fit_curl: the
        hand-curl angles too. Returns the last loss."""
        from mgt.fitting.lbfgs import lbfgs

        cfg = self.cfg
        if state["bones"] != bones:  # carry rotations over to the new bone set
            old = dict(zip(state["bones"], state["rot"].detach(), strict=True))
            state["rot"] = torch.stack([old.get(b, torch.zeros(3, dtype=torch.float64)) for b in bones]) \
                if bones else torch.zeros(0, 3, dtype=torch.float64)
            state["bones"] = bones
        orient = state["orient"].clone().requires_grad_(True)
        trans = state["trans"].clone().requires_grad_(True)
        rot = state["rot"].clone().requires_grad_(bool(bones))
        pheno0 = state["pheno"].clone()
        dph = torch.zeros_like(pheno0, requires_grad=fit_pheno != "none")
        mask = torch.zeros_like(pheno0)
        if fit_pheno == "all":
            mask[:] = 1.0
        elif fit_pheno == "height" and self.height is not None:
            mask[0, self.height] = 1.0
        fit_curl = fit_curl and self.curl is not None
        curl0 = state.get("curl")
        curl = (torch.zeros(6, dtype=torch.float64) if curl0 is None else curl0.clone()).requires_grad_(fit_curl)
        use_curl = curl if (fit_curl or curl0 is not None) else None
        variables = [orient, trans] + ([rot] if bones else []) + ([dph] if fit_pheno != "none" else []) + \
            ([curl] if fit_curl else [])
        last = float("nan")
        for r in range(rounds):
            sigma = sigmas[min(r, len(sigmas) - 1)]
            with torch.no_grad():
                p = self.params(orient, trans, rot, bones, (pheno0 + dph * mask).clamp(0, 1), use_curl)
                verts = self.body.pose_vertices(p, self.index)[0].numpy()
            corr = self.correspondences(verts, self.subset_normals(p) if self.use_normals else None)

            def closure(corr=corr, sigma=sigma):
                for v in variables:
                    v.grad = None
                ph = (pheno0 + dph * mask).clamp(0, 1)
                p = self.params(orient, trans, rot, bones, ph, use_curl)
                verts = self.body.pose_vertices(p, self.index)[0]
                loss = self.loss(verts, corr, sigma)
                if self.kp is not None:
                    loss = loss + self.keypoint_loss(verts)
                if bones:
                    loss = loss + cfg.w_pose * (rot * rot).sum()
                loss = loss + cfg.w_phenotype * ((ph - 0.5) ** 2).sum()
                if fit_curl:
                    loss = loss + cfg.w_curl * _CURL_SCALE ** 2 * (curl * curl).sum()
                loss.backward()
                return loss

            out = lbfgs(closure, variables, max_iter=iters)
            last = float(out["loss"])
        state["orient"], state["trans"], state["rot"] = orient.detach(), trans.detach(), rot.detach()
        state["pheno"] = (pheno0 + dph.detach() * mask).clamp(0, 1)
        if use_curl is not None:
            state["curl"] = curl.detach()
        return last

    def score(self, state: dict) -> float:
        """Mean two-way distance (m) of the state's body subset to the scan (for ranking starts)."""
        with torch.no_grad():
            p = self.to_params(state)
            verts = self.body.pose_vertices(p, self.index)[0].numpy()
        from scipy.spatial import cKDTree

        d1 = self.scan.tree.query(verts, k=1)[0]
        d2 = cKDTree(verts).query(self.scan.sub.numpy(), k=1)[0]
        return float(0.5 * (np.mean(np.minimum(d1, 0.3)) + np.mean(np.minimum(d2, 0.3))))

    def to_params(self, state: dict) -> BodyParams:
        return self.params(state["orient"], state["trans"], state["rot"], state["bones"], state["pheno"],
                           state.get("curl"))


def _rigid_starts(fitter: _Fitter, centre: np.ndarray, yaws, flips, cfg: BodyFitConfig) -> tuple[list, list]:
    """Rigid fits of the rest body (default phenotype) with a free scale, from each (yaw, flip): (states, scores)."""
    from scipy.spatial.transform import Rotation

    from mesh_ops.rotations import exp_so3
    from mgt.fitting.lbfgs import lbfgs

    body = fitter.body
    with torch.no_grad():
        rest = body.pose_vertices(body.default_params(), fitter.index)[0]  # (k, 3)
    rc = rest.mean(0)
    states, scores = [], []
    s0, s1 = cfg.sigma_start, cfg.sigma_end
    for flip in flips:
        for yaw in yaws:
            rv = _yaw_flip(yaw, flip)
            orient = torch.tensor(rv)[None].requires_grad_(True)
            trans = torch.from_numpy(centre - Rotation.from_rotvec(rv).apply(rc.numpy()))[None].requires_grad_(True)
            log_s = torch.zeros(1, dtype=torch.float64, requires_grad=True)

            def verts_of(orient=orient, trans=trans, log_s=log_s):
                R = exp_so3(orient)[0]
                return ((rest - rc) * torch.exp(log_s) + rc) @ R.T + trans[0]

            for r in range(cfg.rigid_rounds):
                sigma = s0 if r < cfg.rigid_rounds - 1 else 0.5 * (s0 + s1)
                with torch.no_grad():
                    corr = fitter.correspondences(verts_of().numpy())

                def closure(corr=corr, sigma=sigma, orient=orient, trans=trans, log_s=log_s, verts_of=verts_of):
                    for v in (orient, trans, log_s):
                        v.grad = None
                    loss = fitter.loss(verts_of(), corr, sigma) + 0.1 * (log_s ** 2).sum()
                    loss.backward()
                    return loss

                lbfgs(closure, [orient, trans, log_s], max_iter=cfg.rigid_iters)
            with torch.no_grad():
                v = verts_of().numpy()
            from scipy.spatial import cKDTree

            d1 = fitter.scan.tree.query(v, k=1)[0]
            d2 = cKDTree(v).query(fitter.scan.sub.numpy(), k=1)[0]
            scores.append(float(0.5 * (np.mean(np.minimum(d1, 0.3)) + np.mean(np.minimum(d2, 0.3)))))
            # the body model has no free scale (the phenotype stage sizes it); the translation keeps the centroid
            states.append({"orient": orient.detach(), "trans": trans.detach(), "scale": float(torch.exp(log_s)),
                           "pheno": torch.full((1, len(body.phenotype_labels)), 0.5, dtype=torch.float64),
                           "bones": [], "rot": torch.zeros(0, 3, dtype=torch.float64), "flip": flip, "yaw": yaw})
    return states, scores


def fit_body_to_scan(points: np.ndarray, normals: np.ndarray, body: BodyModel, cfg: BodyFitConfig | None = None,
                     init: BodyParams | None = None, seed: int = 0, facing: float | None = None,
                     allow_flip: bool | None = None, use_starts: bool = True,
                     keypoints3d=None, reject_above: float | None = None) -> tuple[BodyParams | None, dict]:
    """Pose and phenotype of ``body`` fitted to scan samples.

    Args:
        points: (N, 3) float64 scan surface samples, metres, +Z up; normals: (N, 3) unit outward normals.
        body: the body model; cfg: BodyFitConfig; init: optional start (e.g. the keypoint fit of a render), moved
            onto the scan and competing with the rigid starts (only it with ``use_starts=False``).
        seed: seeds the scan subset; facing: optional yaw (radians, ``mgt.registration.views``) the rigid starts
            spread around (``cfg.facing_spread_deg``); without it ``cfg.yaw_hypotheses`` yaws all around.
        allow_flip: also try the scan upside down (default ``cfg.try_flip``).
        keypoints3d: optional ((17, 3) COCO-17 points, (17,) confidences), e.g. triangulated from renders
            (``mgt.registration.views.triangulate``): a robust 3D term on the body's joints.
        reject_above: optional score (m): when every start scores worse, stop early and return
            (None, {"rejected": True, "start_best_m": ...}).
    Returns:
        (BodyParams batch 1 float64, info: ``score_m`` (mean two-way distance of the fitted body, m, distances
        capped at 0.3 m), ``starts`` (score of every rigid start), ``flipped``, ``seconds``).
    """
    cfg = cfg or BodyFitConfig()
    t0 = time.perf_counter()
    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or normals.shape != points.shape or len(points) < 100:
        raise ValueError(f"points / normals: expected two (N, 3) arrays with N >= 100, got {points.shape}, "
                         f"{normals.shape}")
    rng = np.random.default_rng(seed)
    fitter = _Fitter(body, _Scan(points, normals, cfg.scan_points, rng), cfg)
    if keypoints3d is not None and cfg.w_keypoints > 0:
        fitter.set_keypoints(*keypoints3d)
    centre = points.mean(0)
    s0, s1 = cfg.sigma_start, cfg.sigma_end
    anneal = [s0 * (s1 / s0) ** (k / max(1, cfg.pose_rounds - 1)) for k in range(cfg.pose_rounds)]
    starts: list = []
    states = []
    inits = [] if init is None else list(init) if isinstance(init, (list, tuple)) else [init]
    for one in inits:
        st = {"orient": one.global_orient.clone().double(), "trans": one.translation.clone().double(),
              "pheno": one.phenotype.clone().double(), "bones": fitter.all_bones,
              "rot": one.bone_rotations[0, fitter.all_bones].clone().double(), "init": True}
        with torch.no_grad():  # move the start onto the scan's centroid (a keypoint fit's depth is a guess)
            v = body.pose_vertices(fitter.to_params(st), fitter.index)[0].numpy()
        # the subset is dense on hands and face: weigh its vertices by their surface area (the scan's centroid is
        # an area centroid)
        st["trans"] = st["trans"] + torch.from_numpy(centre - fitter.area_centroid(v))[None]
        fitter.run(st, fitter.all_bones, "none", cfg.rigid_rounds, cfg.rigid_iters // 2, [s0, 0.5 * (s0 + s1)])
        starts.append(fitter.score(st))
        states.append(st)
    state_scores = list(starts)
    if not inits or use_starts:
        if facing is not None:
            yaws = [facing + math.radians(d) for d in cfg.facing_spread_deg]
        else:
            yaws = [2 * math.pi * k / cfg.yaw_hypotheses for k in range(cfg.yaw_hypotheses)]
        flip = cfg.try_flip if allow_flip is None else allow_flip
        rigid, scores = _rigid_starts(fitter, centre, yaws, (False, True) if flip else (False,), cfg)
        order = np.argsort(scores)[: cfg.keep]
        states += [rigid[i] for i in order]
        state_scores += [scores[i] for i in order]
        starts += scores
    if reject_above is not None and min(state_scores) > reject_above:
        # early reject: every start is clearly worse than a competitor's (e.g. another up direction)
        return None, {"rejected": True, "start_best_m": float(min(state_scores)), "starts": starts,
                      "seconds": time.perf_counter() - t0}
    # only the best few starts get the (costly) pose stages
    keep = np.argsort(state_scores)[: max(1, cfg.pose_starts)]
    states = [states[i] for i in sorted(keep)]
    t_rigid = time.perf_counter()
    if cfg.normal_gate_deg is not None and cfg.normal_from_stage == "pose":
        fitter.use_normals = True
    results = []
    for st in states:
        # size first (the rest model is rebuilt at every evaluation: few of them)
        fitter.run(st, st["bones"], "all", cfg.shape_rounds, cfg.shape_iters, [s0, 0.5 * (s0 + s1)])
        fitter.run(st, fitter.all_bones if st.get("init") else fitter.major, "none", cfg.pose_rounds, cfg.pose_iters,
                   anneal)
        results.append(fitter.score(st))
    from mgt.body.skeleton import clip_to_limits

    # the last stages on the best few; the best two-way score after them wins
    finals = []
    full_sigmas = list(cfg.full_sigmas) or [s1]
    for i in np.argsort(results)[: max(1, cfg.final_candidates)]:
        st = states[int(i)]
        fitter.run(st, st["bones"], "all", cfg.shape_rounds, cfg.shape_iters, [s1])
        fitter.run(st, fitter.all_bones, "none", cfg.full_rounds, cfg.full_iters, full_sigmas, fit_curl=cfg.fit_hands)
        params = fitter.to_params(st)
        clipped = torch.from_numpy(clip_to_limits(body, params.bone_rotations[0].numpy()))[None]
        st["rot"] = clipped[0, st["bones"]]
        st["final"] = BodyParams(phenotype=params.phenotype, bone_rotations=clipped,
                                 global_orient=params.global_orient, translation=params.translation)
        finals.append((fitter.score(st), int(i)))
    best = states[min(finals)[1]]
    params = best["final"]
    info = {"score_m": fitter.score(best), "starts": [float(s) for s in starts],
            "flipped": bool(best.get("flip", False)), "seconds": time.perf_counter() - t0,
            "start": "keypoint fit of a render" if best.get("init") else "rigid start", "pose_scores": results,
            "rigid_seconds": t_rigid - t0, "start_best_m": float(min(state_scores)),
            "final_scores": [f[0] for f in finals],
            "hand_curl_deg": None if best.get("curl") is None else
            [round(math.degrees(_CURL_SCALE * float(c)), 1) for c in best["curl"]]}
    return params, info
