"""From an outfit to per-vertex rest offsets and surface labels: the assembly of all garment layers.

``outfit_offsets`` validates the outfit and the phenotype, builds each garment's thickness layer along the
smoothed normals, keeps the outermost layer at each vertex, caps it by the free space in front of the vertex,
slope-limits it over the edges (borders ramp instead of stepping), adds the skirt push, clips every offset to
its label's hard bound and repairs faces that would flip. Deterministic given the outfit.
"""

from __future__ import annotations

import numpy as np
import torch

from mesh_ops.normals import face_normals
from mgt.body.labels import SURFACE_LABELS
from mgt.data.clothing.config import GARMENTS, ClothingConfig
from mgt.data.clothing.fields import _fold_field, _hair_mask, _lower_garment_mask, _smoothstep, _upper_garment_mask
from mgt.data.clothing.geometry import _body_cache, _BodyCache, _Geometry, _geometry
from mgt.data.clothing.outfits import _validate_outfit
from mgt.data.clothing.skirt import _skirt_push


def _slope_limit(d: np.ndarray, caps: np.ndarray, bc: _BodyCache, max_iter: int = 200) -> np.ndarray:
    """Largest field <= d with d_i <= d_j + caps[ij] over every edge (CSR order of ``bc.adj``)."""
    indptr = bc.adj.indptr[:-1]
    for _ in range(max_iter):
        lower = np.minimum.reduceat(d[bc.adj.indices] + caps, indptr)
        new = np.minimum(d, lower)
        if np.array_equal(new, d):
            break
        d = new
    return d


def _as_phenotype(phenotype, n_labels: int) -> torch.Tensor:
    if isinstance(phenotype, torch.Tensor):
        p = phenotype.detach().to("cpu", torch.float64)
    else:
        try:
            p = torch.as_tensor(np.asarray(phenotype, dtype=np.float64))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"phenotype: cannot read values ({exc})") from exc
    if p.dim() == 2 and p.shape[0] == 1:
        p = p[0]
    if tuple(p.shape) != (n_labels,):
        raise ValueError(f"phenotype must have shape ({n_labels},), got {tuple(p.shape)}")
    if not torch.isfinite(p).all():
        raise ValueError("phenotype contains NaN or inf")
    if (p < 0).any() or (p > 1).any():
        raise ValueError("phenotype values must lie in [0, 1]")
    return p.contiguous()


def outfit_offsets(body, phenotype, outfit: dict, cfg: ClothingConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Rest-pose displacements and surface labels of an outfit on one body.

    Args:
        body: a ``BodyModel`` with skinning weights (e.g. ``get_body_model("anny")``).
        phenotype: (P,) (or (1, P)) torch tensor or array in [0, 1], ordered as ``body.phenotype_labels``.
        outfit: dict from ``sample_outfit`` (missing garment parameters take ``default_garment_params``).
        cfg: limits and smoothing (``ClothingConfig()`` if None); the bounds in ``cfg.bounds`` are hard.
    Returns:
        offsets: (n, 3) float64, to add to ``body.rest_vertices(phenotype)`` (or pass as ``rest_offsets``);
            ``|offsets[i]| <= cfg.bounds[label of i]``.
        labels: (n,) int8, ``SURFACE_LABELS`` of the outermost layer at each vertex (skin where uncovered).
    Raises:
        ValueError: unknown garment or parameter, incoherent outfit, wrong phenotype shape, NaN/inf values.
    """
    cfg = cfg or ClothingConfig()
    full = _validate_outfit(outfit)
    pheno = _as_phenotype(phenotype, len(body.phenotype_labels))
    bc = _body_cache(body)
    g = _geometry(body, bc, pheno, cfg)
    n = bc.n
    names = full["garments"]
    folds = full["folds"]
    fold, joint = _fold_field(g, bc, folds)
    # Thicknesses are given for an adult; smaller bodies (children) get proportionally thinner layers.
    size = g.size
    amp = float(folds["amplitude"]) * size
    joint_gain = float(folds["joint_gain"])

    layers: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # name -> (coverage (n,), thickness (n,))

    def add_normal_layer(name: str, cover: np.ndarray, base: np.ndarray, fold_scale: float) -> None:
        # fold_scale in [0, 1] grows with looseness: bigger folds and more of the concavities bridged.
        a = amp * fold_scale * (1.0 + joint_gain * joint)
        thick = np.maximum(base + a * fold, 0.4 * base) + fold_scale * g.concavity
        layers[name] = (cover, np.minimum(thick, cfg.bounds[name]))

    def profile_upper(p_thick: float) -> np.ndarray:
        # Cloth hangs from the shoulders: tighter there and toward the cuffs, full ease on the body.
        shoulders = 0.35 + 0.65 * (1.0 - _smoothstep(g.tau, 0.55, 0.95))
        cuffs = 1.0 - 0.35 * bc.w_arm * np.clip(g.arm / 2.0, 0.0, 1.0)
        return p_thick * shoulders * cuffs

    for name in ("top", "jacket", "dress"):
        if name not in names:
            continue
        p = full[name]
        t = float(p["thickness"]) * size
        widen = {"top": 0.01, "jacket": 0.03, "dress": 0.012}[name]
        hem = float(p["waist"]) - 0.1 if name == "dress" else float(p["hem"])
        cover = _upper_garment_mask(g, bc, p, hem, widen)
        add_normal_layer(name, cover, profile_upper(t), min(1.0, 0.3 + t / 0.04))
    for name in ("trousers", "shorts"):
        if name in names:
            p = full[name]
            t = float(p["thickness"]) * size
            cover = _lower_garment_mask(g, bc, float(p["waist"]), float(p["length_end"]))
            add_normal_layer(name, cover, np.full(n, t), min(1.0, 0.3 + t / 0.03))
    if "shoes" in names:
        p = full["shoes"]
        cover = _smoothstep(g.leg, float(p["top"]) - 0.04, float(p["top"])) * (1.0 - _smoothstep(bc.w_arm, 0.05, 0.5))
        thick = float(p["thickness"]) + g.shoe_fill  # out to the foot's convex hull: toes merged, arch filled
        layers["shoes"] = (cover, np.minimum(thick, cfg.bounds["shoes"]))
    if "hair" in names:
        p = full["hair"]
        cover, prof = _hair_mask(g, bc, p)
        layers["hair"] = (cover, np.minimum(float(p["volume"]) * size * prof, cfg.bounds["hair"]))

    order = [k for k in GARMENTS if k in layers]
    # Smooth the coverage masks a few Laplacian steps (all garments at once).
    if order:
        cov = np.stack([layers[k][0] for k in order], 1)
        for _ in range(cfg.mask_smoothing):
            cov = bc.smooth @ cov
        cov[cov < 1e-4] = 0.0  # no numerical dust on far-away skin
        thick = np.stack([layers[k][1] for k in order], 1)
        mag = cov * thick  # (n, G)
        mag = np.minimum(mag, np.asarray([cfg.bounds[k] for k in order])[None])
        best = mag.argmax(1)
        d = mag[np.arange(n), best]
        covered = cov[np.arange(n), best] > 0.5
    else:
        cov = np.zeros((n, 0))
        best = np.zeros(n, dtype=np.int64)
        d = np.zeros(n)
        covered = np.zeros(n, dtype=bool)
    # Free space: a layer fills at most a share of the distance to the next body surface along the normal (not
    # shoes, which fill the gaps between the toes on purpose).
    fine = np.zeros(n, dtype=bool)  # hair and shoes: fine mesh, steep borders allowed
    for k in ("hair", "shoes"):
        if k in order:
            fine |= best == order.index(k)
    is_shoe = (best == order.index("shoes")) if "shoes" in order else np.zeros(n, dtype=bool)
    d = np.where(is_shoe, d, np.minimum(d, cfg.clearance_fraction * g.clearance))
    # Slope limit over the edges: borders ramp, no steps.
    slope = np.where(fine, cfg.fine_slope, cfg.border_slope)[bc.rows]
    caps = np.minimum(slope * g.edge_len, cfg.max_edge_step)
    d = _slope_limit(d, caps, bc)

    offsets = d[:, None] * g.normals
    codes = np.asarray([SURFACE_LABELS[k] for k in order] or [SURFACE_LABELS["skin"]], dtype=np.int8)
    labels = codes[best]
    labels[~covered & (d <= cfg.label_threshold)] = SURFACE_LABELS["skin"]

    skirt = "skirt" if "skirt" in names else "dress" if "dress" in names else None
    scover_all = np.zeros(n)
    if skirt is not None:
        p = full[skirt]
        waist = float(p["waist"])
        ease = (float(p["ease"]) if skirt == "skirt" else float(p["thickness"])) * size
        pleat_rng = np.random.default_rng(int(folds["seed"]) + 1)
        push, scover = _skirt_push(g, bc, waist, float(p["hem_end"]), float(p["flare"]), ease,
                                   pleat_amp=0.5 * amp * (1.0 + 4.0 * float(p["flare"])), pleats=int(folds["pleats"]),
                                   pleat_phase=float(pleat_rng.uniform(0, 2 * np.pi)), steps=cfg.mask_smoothing + 1)
        plen = np.linalg.norm(push, axis=1)
        scover_all = scover
        # Layers on top of the skirt (a jacket hem, a top hanging over the waistband) stay outside it.
        along = np.einsum("ij,ij->i", push, g.normals)
        extra = np.maximum(d - along, 0.0)
        in_skirt = plen > 1e-9
        offsets = np.where(in_skirt[:, None], push + extra[:, None] * g.normals, offsets)
        skirt_wins = in_skirt & ((plen >= d) | (scover > 0.5) & (d < cfg.label_threshold))
        skirt_wins |= (scover > 0.5) & (labels == SURFACE_LABELS["skin"])
        labels[skirt_wins] = SURFACE_LABELS[skirt]

    bound_of = np.zeros(max(SURFACE_LABELS.values()) + 1)
    for key, code in SURFACE_LABELS.items():
        bound_of[code] = cfg.bounds[key]
    bound = bound_of[labels]
    offsets = _clip_lengths(offsets, bound)
    # (Not inside skirts: their few folded faces sit at the crotch and the hem, hidden, and shrinking the push
    # there would dent the bell.)
    offsets = _repair_flips(g, bc, offsets, bound, cfg.flip_repair_steps, frozen=scover_all > 0)
    # The repair may have left steps: slope-limit the lengths again (skirts, whose hems step by design, excepted).
    length = np.linalg.norm(offsets, axis=1)
    skirtish = np.isin(labels, [SURFACE_LABELS["skirt"], SURFACE_LABELS["dress"]]) & (scover_all > 0)
    caps = np.where(skirtish[bc.rows], np.inf, caps)
    limited = _slope_limit(length, caps, bc)
    # Sub-0.1 mm tails of the falloff on skin are set to exactly zero.
    limited[(labels == SURFACE_LABELS["skin"]) & (limited < 1e-4)] = 0.0
    offsets = offsets * (limited / np.maximum(length, 1e-300))[:, None]
    return offsets, labels


def _clip_lengths(offsets: np.ndarray, bound: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(offsets, axis=1)
    scale = np.where(length > bound, bound / np.maximum(length, 1e-300), 1.0)
    return offsets * scale[:, None]


def _repair_flips(g: _Geometry, bc: _BodyCache, offsets: np.ndarray, bound: np.ndarray, steps: int,
                  frozen: np.ndarray) -> np.ndarray:
    """Where a displaced face turns against the body's face (tight concave spots: armpits, crotch, toes), replace
    the offsets of its corners (not the ``frozen`` ones) by the local mean and shrink them a little; a few rounds.
    """
    f = bc.faces
    n0 = g.face_normals
    faces = np.arange(len(f))  # faces to check: all at first, then those next to changed vertices
    for _ in range(steps):
        n1 = face_normals(g.v + offsets, f[faces])
        bad = faces[np.einsum("ij,ij->i", n0[faces], n1) <= 0.05 * np.linalg.norm(n1, axis=1)]
        if len(bad) == 0:
            break
        sel = np.unique(f[bad].ravel())
        sel = sel[~frozen[sel]]
        if len(sel) == 0:
            break
        offsets = offsets.copy()
        offsets[sel] = 0.85 * (bc.smooth[sel] @ offsets)
        offsets[sel] = _clip_lengths(offsets[sel], bound[sel])
        faces = np.unique(bc.vf[sel].indices)
    return offsets
