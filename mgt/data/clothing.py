"""Procedural garments as topology-preserving displacements of the body template.

A clothed human keeps the body's template topology (no new vertices): every garment is a displacement of the
REST-pose vertices of one phenotype, so ``body.pose(params, rest_offsets=offsets)`` dresses any pose by skinning.

* ``sample_outfit(rng, cfg)`` draws a JSON-serialisable outfit description (which garments, lengths, fit, folds).
* ``outfit_offsets(body, phenotype, outfit, cfg)`` turns it into per-vertex rest offsets (n, 3) and surface labels
  (n,) (``mgt.body.labels.SURFACE_LABELS``; the outermost layer at each vertex). Deterministic given the outfit.

Garments are placed with body-relative coordinates so they fit every phenotype:

* torso coordinate ``tau``: 0 at the hip joints, 1 at the neck base (``neck01`` joint), linear in height;
* arm coordinate ``a``: 0 at the shoulder joint (``upperarm01``), 1 at the elbow (``lowerarm01``), 2 at the wrist;
* leg coordinate ``l``: 0 at the hip joint (``upperleg01``), 1 at the knee (``lowerleg01``), 2 at the ankle (``foot``);
* head coordinate ``u``: 0 at the ``head`` joint, 1 at the top of the head.

Tops, jackets, trousers, shorts, shoes and hair move vertices along smoothed vertex normals by a thickness field
(base thickness x smooth mask + a smooth random fold field), capped by half the free space in front of each vertex
(ray cast along the normal, so arms and torso or the two thighs do not interpenetrate) and slope-limited over the
mesh edges so garment borders (hems, cuffs, necklines, waistbands) ramp smoothly instead of stepping. Skirts and the
skirt part of dresses push the leg and pelvis vertices between the waist and the hem horizontally onto a flared
bell around the body's vertical axis: above the crotch radially (target radius - current radius, positive only);
below it each leg's cross-section is mapped onto one half of the bell, its inner side onto the mid-plane (a hidden
"septum"), so the gap between the legs closes without folding the surface over itself.
"""

from __future__ import annotations

import copy
import json
import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import torch

from mesh_ops.normals import face_normals, vertex_face_incidence, vertex_normals
from mesh_ops.topology import adjacency, unique_edges
from mgt.body.labels import SURFACE_LABELS

# Garment names in their canonical order inside an outfit (also the order of precedence on exact ties).
GARMENTS = ("top", "jacket", "dress", "trousers", "shorts", "skirt", "hair", "shoes")
SLEEVES = ("none", "short", "elbow", "long")
TROUSER_LENGTHS = ("shorts", "knee", "capri", "full")
SKIRT_LENGTHS = ("mini", "knee", "midi", "maxi")
_BOTTOMS = ("trousers", "shorts", "skirt")


def _d(**kw):
    return field(default_factory=lambda: dict(kw))


@dataclass
class ClothingConfig:
    """Outfit sampling distribution and the hard limits of the garment displacements (lengths in metres).

    Probabilities (``sample_outfit``):
        p_dress: an outfit is a dress (no top, no bottom) instead of a top.
        p_jacket: a jacket is worn over the top (never over a dress).
        p_bottom: probabilities of the bottom garment when there is no dress (must sum to 1).
        p_loose_top: the top is loose (``loose_top`` thickness) rather than tight (``tight_top``).
        p_hair: the head has hair; p_shoes: the feet wear shoes.
        p_sleeve, p_trouser_length, p_shorts_length, p_skirt_length: categorical choices.

    Coordinate ranges (see the module docstring for the coordinates):
        sleeve_end: arm coordinate where each sleeve type ends; trouser_end: leg coordinate per trouser length
        (``shorts``/``knee`` are worn as the ``shorts`` garment, ``capri``/``full`` as ``trousers``);
        skirt_end: leg coordinate of the hem per skirt length; top_hem / jacket_hem: torso coordinate of the hem;
        waist: torso coordinate of a trouser/skirt waistband; dress_waist: torso coordinate where a dress's
        skirt part starts; neck_depth: how far (m) the neckline dips at the front below a crew neck;
        hair_front / hair_back: head coordinate of the hairline above the face / at the nape; shoe_top: leg
        coordinate where shoes end (2 = ankle joint).

    Magnitude ranges (thickness of the layer along the normal):
        tight_top 0.5-1.5 cm, loose_top 2-5 cm, jacket 3-8 cm (and at least the top + 1 cm), trousers 1-4 cm,
        shorts 1-4 cm, skirt_ease 0.5-2 cm (gap at the waist), skirt_flare 0.05-0.45 (bell radius growth per
        metre below the hips; the hem moves out up to ``bounds['skirt']``), dress_thickness 0.5-3 cm (top
        part), hair 1-8 cm (scalp only), shoes 0.5-2 cm, fold_amplitude 0.2-1.5 cm, fold_wavelength 8-30 cm.
        These are adult values: ``outfit_offsets`` scales them (not shoes) by min(1, body height / 1.6 m).

    Hard bounds:
        bounds: maximal offset length per surface label, applied to every vertex by its label (skin: what the
        smooth falloff may leave on vertices labelled skin).

    Shape of the fields:
        normal_smoothing: Laplacian steps applied to the vertex normals; mask_smoothing: steps applied to the
        garment masks and the skirt push; border_slope: the largest rise of a garment's thickness per metre
        of surface (fine_slope for hair and shoes, whose meshes are much finer); max_edge_step: the largest thickness
        change across one edge outside skirts; clearance_fraction: share of the free space along the normal
        that a layer may fill; label_threshold: vertices displaced by less that no garment covers are skin;
        flip_repair_steps: rounds of local smoothing/shrinking of the offsets at faces that flip.
    """

    p_dress: float = 0.15
    p_jacket: float = 0.25
    p_bottom: dict = _d(trousers=0.5, shorts=0.25, skirt=0.25)
    p_loose_top: float = 0.4
    p_hair: float = 0.75
    p_shoes: float = 0.9
    p_sleeve: dict = _d(none=0.15, short=0.4, elbow=0.15, long=0.3)
    p_trouser_length: dict = _d(capri=0.2, full=0.8)
    p_shorts_length: dict = _d(shorts=0.6, knee=0.4)
    p_skirt_length: dict = _d(mini=0.25, knee=0.35, midi=0.25, maxi=0.15)

    sleeve_end: dict = _d(none=(-0.15, 0.0), short=(0.3, 0.55), elbow=(0.9, 1.05), long=(1.8, 1.9))
    trouser_end: dict = _d(shorts=(0.3, 0.55), knee=(0.9, 1.05), capri=(1.45, 1.6), full=(1.82, 1.9))
    skirt_end: dict = _d(mini=(0.35, 0.55), knee=(0.85, 1.05), midi=(1.3, 1.5), maxi=(1.7, 1.85))
    top_hem: tuple = (0.0, 0.2)
    jacket_hem: tuple = (-0.1, 0.05)
    waist: tuple = (0.1, 0.25)
    dress_waist: tuple = (0.3, 0.45)
    neck_depth: tuple = (0.0, 0.08)

    tight_top: tuple = (0.005, 0.015)
    loose_top: tuple = (0.02, 0.05)
    jacket: tuple = (0.03, 0.08)
    trousers: tuple = (0.01, 0.04)
    shorts: tuple = (0.01, 0.04)
    skirt_ease: tuple = (0.005, 0.02)
    skirt_flare: tuple = (0.05, 0.45)
    dress_thickness: tuple = (0.005, 0.03)
    hair: tuple = (0.01, 0.08)
    hair_front: tuple = (0.55, 0.7)
    hair_back: tuple = (-0.05, 0.25)
    shoes: tuple = (0.005, 0.02)
    shoe_top: tuple = (1.93, 2.0)
    fold_amplitude: tuple = (0.002, 0.015)
    fold_wavelength: tuple = (0.08, 0.3)
    fold_count: int = 6

    bounds: dict = _d(
        skin=0.002, hair=0.08, top=0.05, jacket=0.08, trousers=0.04, shorts=0.04, skirt=0.25, dress=0.25, shoes=0.02
    )

    normal_smoothing: int = 8
    mask_smoothing: int = 2
    border_slope: float = 0.5
    fine_slope: float = 2.5
    max_edge_step: float = 0.009
    clearance_fraction: float = 0.45
    label_threshold: float = 0.0015
    flip_repair_steps: int = 10


# ----------------------------------------------------------------------------------------------------------------
# outfit sampling and validation


def _choice(rng: np.random.Generator, probs: dict) -> str:
    keys = list(probs)
    p = np.asarray([probs[k] for k in keys], dtype=np.float64)
    return str(keys[int(rng.choice(len(keys), p=p / p.sum()))])


def _uniform(rng: np.random.Generator, lohi) -> float:
    return float(rng.uniform(lohi[0], lohi[1]))


def sample_outfit(rng: np.random.Generator, cfg: ClothingConfig | None = None) -> dict:
    """Draw a coherent outfit: a top (optionally under a jacket) or a dress; trousers, shorts or a skirt unless a
    dress is worn; optional hair; usually shoes; and the parameters of the fold field.

    Args:
        rng: numpy random generator (the only source of randomness).
        cfg: sampling distribution (``ClothingConfig()`` if None).
    Returns:
        JSON-serialisable dict: ``garments`` (list of names in ``GARMENTS`` order), one parameter dict per garment
        (keys as in ``default_garment_params``) and ``folds`` (seed, amplitude, wavelengths, joint_gain, pleats).
    """
    cfg = cfg or ClothingConfig()
    out: dict = {}
    names: list[str] = []
    if rng.random() < cfg.p_dress:
        names.append("dress")
        sleeve = _choice(rng, cfg.p_sleeve)
        length = _choice(rng, cfg.p_skirt_length)
        out["dress"] = {
            "thickness": _uniform(rng, cfg.dress_thickness),
            "sleeve": sleeve,
            "sleeve_end": _uniform(rng, cfg.sleeve_end[sleeve]),
            "neck_depth": _uniform(rng, cfg.neck_depth),
            "waist": _uniform(rng, cfg.dress_waist),
            "length": length,
            "hem_end": _uniform(rng, cfg.skirt_end[length]),
            "flare": _uniform(rng, cfg.skirt_flare),
        }
    else:
        names.append("top")
        loose = bool(rng.random() < cfg.p_loose_top)
        sleeve = _choice(rng, cfg.p_sleeve)
        top = {
            "fit": "loose" if loose else "tight",
            "thickness": _uniform(rng, cfg.loose_top if loose else cfg.tight_top),
            "sleeve": sleeve,
            "sleeve_end": _uniform(rng, cfg.sleeve_end[sleeve]),
            "hem": _uniform(rng, cfg.top_hem),
            "neck_depth": _uniform(rng, cfg.neck_depth),
        }
        out["top"] = top
        if rng.random() < cfg.p_jacket:
            names.append("jacket")
            jsleeve = "long" if rng.random() < 0.85 else "elbow"
            out["jacket"] = {
                "thickness": max(_uniform(rng, cfg.jacket), min(top["thickness"] + 0.01, cfg.jacket[1])),
                "sleeve": jsleeve,
                "sleeve_end": _uniform(rng, cfg.sleeve_end[jsleeve]),
                "hem": _uniform(rng, cfg.jacket_hem),
                "neck_depth": _uniform(rng, (0.05, 0.15)),
            }
        bottom = _choice(rng, cfg.p_bottom)
        names.append(bottom)
        if bottom == "skirt":
            length = _choice(rng, cfg.p_skirt_length)
            out["skirt"] = {
                "length": length,
                "hem_end": _uniform(rng, cfg.skirt_end[length]),
                "waist": _uniform(rng, cfg.waist),
                "flare": _uniform(rng, cfg.skirt_flare),
                "ease": _uniform(rng, cfg.skirt_ease),
            }
        else:
            length = _choice(rng, cfg.p_trouser_length if bottom == "trousers" else cfg.p_shorts_length)
            out[bottom] = {
                "length": length,
                "length_end": _uniform(rng, cfg.trouser_end[length]),
                "waist": _uniform(rng, cfg.waist),
                "thickness": _uniform(rng, getattr(cfg, bottom)),
            }
    if rng.random() < cfg.p_hair:
        names.append("hair")
        out["hair"] = {
            "volume": _uniform(rng, cfg.hair),
            "front": _uniform(rng, cfg.hair_front),
            "back": _uniform(rng, cfg.hair_back),
        }
    if rng.random() < cfg.p_shoes:
        names.append("shoes")
        out["shoes"] = {"thickness": _uniform(rng, cfg.shoes), "top": _uniform(rng, cfg.shoe_top)}
    lo, hi = cfg.fold_wavelength
    out["folds"] = {
        "seed": int(rng.integers(0, 2**31 - 1)),
        "amplitude": _uniform(rng, cfg.fold_amplitude),
        "wavelengths": sorted(float(w) for w in rng.uniform(lo, hi, size=cfg.fold_count)),
        "joint_gain": _uniform(rng, (0.5, 2.0)),
        "pleats": int(rng.integers(6, 13)),
    }
    out["garments"] = [g for g in GARMENTS if g in names]
    return {"garments": out["garments"], **{k: out[k] for k in out if k != "garments"}}


def default_garment_params() -> dict:
    """Default parameters of each garment (used for keys an outfit leaves out), and of ``folds``."""
    return {
        "top": {"fit": "tight", "thickness": 0.01, "sleeve": "short", "sleeve_end": 0.45, "hem": 0.1,
                "neck_depth": 0.02},
        "jacket": {"thickness": 0.05, "sleeve": "long", "sleeve_end": 1.85, "hem": 0.0, "neck_depth": 0.1},
        "dress": {"thickness": 0.015, "sleeve": "short", "sleeve_end": 0.45, "neck_depth": 0.03, "waist": 0.35,
                  "length": "knee", "hem_end": 0.95, "flare": 0.2},
        "trousers": {"length": "full", "length_end": 1.88, "waist": 0.15, "thickness": 0.02},
        "shorts": {"length": "shorts", "length_end": 0.45, "waist": 0.15, "thickness": 0.02},
        "skirt": {"length": "knee", "hem_end": 0.95, "waist": 0.15, "flare": 0.2, "ease": 0.01},
        "hair": {"volume": 0.03, "front": 0.62, "back": 0.1},
        "shoes": {"thickness": 0.01, "top": 1.96},
        "folds": {"seed": 0, "amplitude": 0.005, "wavelengths": [0.1, 0.15, 0.2], "joint_gain": 1.0, "pleats": 8},
    }


# Allowed values of the categorical parameters. ``sleeve`` and ``length`` name the category a value was drawn
# from; the geometry comes from the numbers (``sleeve_end``, ``length_end``, ``hem_end``).
_CATEGORICAL = {
    ("top", "fit"): ("tight", "loose"),
    ("top", "sleeve"): SLEEVES,
    ("jacket", "sleeve"): SLEEVES,
    ("dress", "sleeve"): SLEEVES,
    ("dress", "length"): SKIRT_LENGTHS,
    ("skirt", "length"): SKIRT_LENGTHS,
    ("trousers", "length"): TROUSER_LENGTHS,
    ("shorts", "length"): TROUSER_LENGTHS,
}


def _validate_outfit(outfit: dict) -> dict:
    """Check an outfit dict and return it with defaults filled in (a new dict). Raises ``ValueError``."""
    if not isinstance(outfit, dict) or "garments" not in outfit:
        raise ValueError("outfit must be a dict with a 'garments' list")
    names = outfit["garments"]
    if isinstance(names, str) or not all(isinstance(g, str) for g in names):
        raise ValueError("outfit['garments'] must be a list of garment names")
    unknown = [g for g in names if g not in GARMENTS]
    if unknown:
        raise ValueError(f"unknown garment(s) {unknown}; known: {list(GARMENTS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"garment listed twice in {names}")
    if "dress" in names and ({"top", "jacket"} | set(_BOTTOMS)) & set(names):
        raise ValueError("a dress is worn without top, jacket, trousers, shorts or skirt")
    if sum(g in names for g in _BOTTOMS) > 1:
        raise ValueError(f"at most one of {_BOTTOMS} per outfit, got {names}")
    if "jacket" in names and "top" not in names:
        raise ValueError("a jacket is worn over a top")
    extra = [k for k in outfit if k not in GARMENTS and k not in ("garments", "folds")]
    if extra:
        raise ValueError(f"unknown outfit key(s) {extra}")
    defaults = default_garment_params()
    full: dict = {"garments": [g for g in GARMENTS if g in names]}
    for g in [*full["garments"], "folds"]:
        given = outfit.get(g, {}) or {}
        if not isinstance(given, dict):
            raise ValueError(f"outfit[{g!r}] must be a dict")
        bad = [k for k in given if k not in defaults[g]]
        if bad:
            raise ValueError(f"unknown parameter(s) {bad} for {g!r}; known: {sorted(defaults[g])}")
        params = {**defaults[g], **copy.deepcopy(given)}
        for key, value in params.items():
            if (g, key) in _CATEGORICAL:
                if value not in _CATEGORICAL[(g, key)]:
                    raise ValueError(f"{g}.{key} = {value!r} is not one of {_CATEGORICAL[(g, key)]}")
            elif key == "wavelengths":
                try:
                    w = np.asarray(value, dtype=np.float64)
                except (TypeError, ValueError):
                    w = np.zeros(0)
                if w.ndim != 1 or len(w) == 0 or not np.all(np.isfinite(w)) or np.any(w <= 0):
                    raise ValueError(f"folds.wavelengths must be a non-empty list of positive numbers, got {value}")
            else:
                try:
                    ok = math.isfinite(float(value))
                except (TypeError, ValueError):
                    ok = False
                if not ok:
                    raise ValueError(f"{g}.{key} must be a finite number, got {value!r}")
        for key in ("thickness", "volume", "ease", "flare", "amplitude"):
            if key in params and float(params[key]) < 0:
                raise ValueError(f"{g}.{key} must be >= 0, got {params[key]}")
        full[g] = params
    return full


# ----------------------------------------------------------------------------------------------------------------
# geometry shared by all outfits of a body / a phenotype

_ARM_PREFIX = ("shoulder", "upperarm", "lowerarm", "wrist", "finger", "metacarpal", "thumb")
_HAND_PREFIX = ("wrist", "finger", "metacarpal", "thumb")
_HEAD_PREFIX = ("head", "eye", "jaw", "tongue")


def _bone_mask(labels, prefixes) -> np.ndarray:
    return np.array([b.split(".")[0].rstrip("0123456789-") in prefixes for b in labels])


class _BodyCache:
    """Phenotype-independent data: skinning-weight groups, graph operators, fold coordinates."""

    def __init__(self, body):
        self.n = body.n_vertices
        self.faces = np.asarray(body.faces, dtype=np.int64)
        labels = [str(b) for b in body.bone_labels]
        self.bone_index = {b: i for i, b in enumerate(labels)}
        w = body.skinning_weights()

        def group(prefixes):  # summed weight, snapped to exactly 0 / 1 within round-off
            s = np.clip(w[:, _bone_mask(labels, prefixes)].sum(1), 0.0, 1.0)
            return np.where(s < 1e-9, 0.0, np.where(s > 1.0 - 1e-9, 1.0, s))

        self.w_arm = group(_ARM_PREFIX)
        self.w_hand = group(_HAND_PREFIX)
        self.w_head = group(_HEAD_PREFIX)
        self.w_neck = group(("neck",))
        self.edges = unique_edges(self.faces)
        adj = adjacency(self.n, self.edges).tocsr()
        adj.sort_indices()
        self.adj = adj
        deg = np.asarray(adj.sum(1)).ravel()
        # One Laplacian smoothing step x <- (x + mean of neighbours) / 2, as a sparse operator.
        self.smooth = (0.5 * sp.identity(self.n) + 0.5 * sp.diags(1.0 / deg) @ adj).tocsr()
        self.vf = vertex_face_incidence(self.n, self.faces)
        self.rows = np.repeat(np.arange(self.n), np.diff(adj.indptr))  # row of each CSR entry
        self.canonical = np.asarray(body.template_vertices, dtype=np.float64)


class _Geometry:
    """Rest-pose geometry of one phenotype: vertices, joints, smoothed normals, body coordinates, clearance."""

    def __init__(self, body, bc: _BodyCache, phenotype: torch.Tensor, cfg: ClothingConfig):
        params = body.default_params(1)
        params.phenotype = phenotype.reshape(1, -1).to(torch.float64)
        with torch.no_grad():
            v, j = body.pose_with_joints(params)
        self.v = v[0].numpy().astype(np.float64)
        self.j = j[0].numpy().astype(np.float64)
        bi = bc.bone_index
        jp = lambda name: self.j[bi[name]]  # noqa: E731
        x, y, z = self.v.T
        self.side = np.where(x >= 0, 1.0, -1.0)  # +1: left (+X), -1: right
        # Torso coordinate.
        self.z_hip = 0.5 * (jp("upperleg01.L")[2] + jp("upperleg01.R")[2])
        self.z_neck = jp("neck01")[2]
        self.tau = (z - self.z_hip) / (self.z_neck - self.z_hip)
        self.size = float(min(1.0, np.ptp(z) / _ADULT_HEIGHT))  # garment thickness scale
        # Limb coordinates (left chain for x >= 0, right chain otherwise).
        self.arm = np.empty(bc.n)
        self.leg = np.empty(bc.n)
        self.leg_chain = {}
        for s, sfx in ((1.0, "L"), (-1.0, "R")):
            m = self.side == s
            arm = np.stack([jp(f"upperarm01.{sfx}"), jp(f"lowerarm01.{sfx}"), jp(f"wrist.{sfx}")])
            leg = np.stack([jp(f"upperleg01.{sfx}"), jp(f"lowerleg01.{sfx}"), jp(f"foot.{sfx}")])
            self.arm[m] = _chain_coordinate(self.v[m], arm)
            self.leg[m] = _chain_coordinate(self.v[m], leg)
            self.leg_chain[s] = leg
        self.leg_z = 0.5 * (self.leg_chain[1.0][:, 2] + self.leg_chain[-1.0][:, 2])  # hip, knee, ankle heights
        # Smoothed normals; the feet (a fine mesh with toes) get more steps so shoes enclose the toes.
        nrm = vertex_normals(self.v, bc.faces, bc.vf)
        for _ in range(cfg.normal_smoothing):
            nrm = bc.smooth @ nrm
            nrm /= np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-12
        feet = (self.leg > 1.85)[:, None]
        for _ in range(3 * cfg.normal_smoothing):
            nrm = np.where(feet, bc.smooth @ nrm, nrm)
            nrm /= np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-12
        self.normals = nrm
        # Head coordinates: u (0 at the head joint, 1 at the top), frontness f (+1 at the face, -1 at the back).
        head = bc.w_head > 0.5
        hj = jp("head")
        top = self.v[head, 2].max()
        self.head_u = (z - hj[2]) / (top - hj[2])
        upper = head & (self.head_u > 0.2)
        ymin, ymax = self.v[upper, 1].min(), self.v[upper, 1].max()
        self.head_cy = 0.5 * (ymin + ymax)
        self.head_f = -(y - self.head_cy) / (0.5 * (ymax - ymin))
        self.head_half_width = np.abs(self.v[upper, 0] - hj[0]).max()
        self.head_x = hj[0]
        # Neck base: the height of the neck01 joint, centred on the neck's cross-section there (the joint itself
        # sits near the back of the neck).
        self.neck_base = jp("neck01").copy()
        neck = (bc.w_neck > 0.5) & (np.abs(z - self.neck_base[2]) < 0.03)
        if neck.sum() >= 8:
            lo, hi = self.v[neck, :2].min(0), self.v[neck, :2].max(0)
            self.neck_base[:2] = 0.5 * (lo + hi)
            self.neck_radius = float(np.median(np.linalg.norm(self.v[neck, :2] - self.neck_base[:2], axis=1)))
        else:  # pragma: no cover - every Anny phenotype has a neck
            self.neck_radius = 0.055
        # Crotch height: the lowest mesh edge that crosses the mid-plane (where the legs part in the topology,
        # whether or not the thighs touch).
        trunk = (bc.w_arm < 0.5) & (bc.w_head + bc.w_neck < 0.5)
        e = bc.edges
        cross = (x[e[:, 0]] * x[e[:, 1]] <= 0) & trunk[e[:, 0]] & trunk[e[:, 1]]
        cross &= (z[e[:, 0]] < self.z_hip + 0.1) & (np.abs(x[e[:, 0]]) < 0.05)
        self.z_crotch = float(z[e[cross]].min()) if cross.any() else self.z_hip - 0.08
        self.trunk = trunk
        # Body vertical axis for skirts (centre of the hip cross-section).
        band = trunk & (z > self.z_crotch + 0.02) & (z < self.z_hip + 0.1)
        self.axis = np.array([0.5 * (x[band].min() + x[band].max()), 0.5 * (y[band].min() + y[band].max())])
        # Depth of concavities (cleavage, small of the back, gluteal cleft): how far a smoothed surface lies
        # outside the body along the normal; loose layers bridge them.
        sm = self.v
        for _ in range(12):
            sm = bc.smooth @ sm
        self.concavity = np.maximum(np.einsum("ij,ij->i", sm - self.v, self.normals), 0.0)
        # Shoe shape: the convex hull of each foot (toes merged, arch filled): distance along the normal to it.
        self.shoe_fill = np.zeros(bc.n)
        for s_ in (1.0, -1.0):
            feet = np.flatnonzero((self.leg > 1.9) & (self.side == s_) & (bc.w_arm < 0.5))
            if len(feet) >= 4:
                self.shoe_fill[feet] = _hull_depth(self.v[feet], self.normals[feet])
        # Free space in front of each vertex along its smoothed normal (inf where the ray leaves the body).
        self.clearance = _clearance(self.v, bc.faces, self.normals)
        fn = face_normals(self.v, bc.faces)
        self.face_normals = fn / (np.linalg.norm(fn, axis=1, keepdims=True) + 1e-300)
        # Per-edge lengths in CSR order (for the slope limiter).
        self.edge_len = np.linalg.norm(self.v[bc.adj.indices] - self.v[bc.rows], axis=1)


def _chain_coordinate(p: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """Position of points along a joint chain: k + t on segment k (t in [0, 1]), extrapolated before the first and
    after the last joint; the segment is the nearest one.

    Args:
        p: (m, 3) points; joints: (k+1, 3) joint positions along the chain.
    Returns:
        (m,) coordinates (0 at the first joint, k at the last).
    """
    best = np.full(len(p), np.inf)
    coord = np.zeros(len(p))
    k = len(joints) - 1
    for s in range(k):
        a, b = joints[s], joints[s + 1]
        ab = b - a
        t = (p - a) @ ab / (ab @ ab)
        tc = np.clip(t, 0.0, 1.0)
        dist = np.linalg.norm(p - (a + tc[:, None] * ab), axis=1)
        lo = -np.inf if s == 0 else 0.0
        hi = np.inf if s == k - 1 else 1.0
        better = dist < best - 1e-9
        best = np.where(better, dist, best)
        coord = np.where(better, s + np.clip(t, lo, hi), coord)
    return coord


def _hull_depth(p: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Distance (m,) from points inside their convex hull along their normals to the hull's surface."""
    import trimesh

    hull = trimesh.Trimesh(p, process=False).convex_hull
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        rmi = RayMeshIntersector(hull)
    except Exception:  # pragma: no cover
        rmi = hull.ray
    origins = p - 1e-4 * normals
    _, ray, loc = rmi.intersects_id(origins, normals, multiple_hits=False, return_locations=True)
    out = np.zeros(len(p))
    out[ray] = np.maximum(np.linalg.norm(loc - origins[ray], axis=1) - 1e-4, 0.0)
    return out


def _clearance(v: np.ndarray, faces: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Distance (n,) from each vertex along its normal to the body surface (inf when the ray escapes)."""
    import trimesh

    mesh = trimesh.Trimesh(v, faces, process=False)
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        rmi = RayMeshIntersector(mesh)
    except Exception:  # pragma: no cover - embreex is a dependency; fall back to the slow pure-numpy caster
        rmi = mesh.ray
    eps = 1e-3
    origins = v + eps * normals
    tri, ray, loc = rmi.intersects_id(origins, normals, multiple_hits=False, return_locations=True)
    out = np.full(len(v), np.inf)
    out[ray] = np.linalg.norm(loc - origins[ray], axis=1) + eps
    return out


_BODY_CACHE: dict = {}
_GEOM_CACHE: OrderedDict = OrderedDict()
_GEOM_CACHE_SIZE = 8


def _body_cache(body) -> _BodyCache:
    entry = _BODY_CACHE.get(id(body))
    if entry is None or entry[0] is not body:  # the entry keeps the body alive, so its id is not reused
        entry = (body, _BodyCache(body))
        _BODY_CACHE[id(body)] = entry
    return entry[1]


def _geometry(body, bc: _BodyCache, phenotype: torch.Tensor, cfg: ClothingConfig) -> _Geometry:
    key = (id(bc), phenotype.numpy().tobytes(), cfg.normal_smoothing)
    if key in _GEOM_CACHE:
        _GEOM_CACHE.move_to_end(key)
        return _GEOM_CACHE[key]
    g = _Geometry(body, bc, phenotype, cfg)
    _GEOM_CACHE[key] = g
    while len(_GEOM_CACHE) > _GEOM_CACHE_SIZE:
        _GEOM_CACHE.popitem(last=False)
    return g


# ----------------------------------------------------------------------------------------------------------------
# garment fields


def _smoothstep(x, e0: float, e1: float):
    """0 at ``e0``, 1 at ``e1`` (either order), C1 in between."""
    t = np.clip((np.asarray(x, dtype=np.float64) - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _neck_hole(g: _Geometry, depth: float, widen: float) -> np.ndarray:
    """Smooth (n,) mask, 1 outside the neckline and 0 inside: an ellipsoid round the neck base, deeper in front."""
    rel = g.v - g.neck_base
    r = g.neck_radius + widen
    front = _smoothstep(-rel[:, 1], 0.0, r)  # 0 at the back, 1 in front
    cz = -0.4 * depth * front
    rz = 0.035 + depth * front
    dz = np.minimum(rel[:, 2] - cz, 0.0)  # open upward: the whole neck is inside the hole
    q = (rel[:, 0] / (r + 0.02)) ** 2 + (rel[:, 1] / (r + 0.015)) ** 2 + (dz / rz) ** 2
    return _smoothstep(q, 0.8, 1.3) * (1.0 - _smoothstep(rel[:, 2], 0.015, 0.04))  # nothing above the neck


def _upper_garment_mask(g: _Geometry, bc: _BodyCache, p: dict, hem_tau: float, widen: float) -> np.ndarray:
    """Coverage (n,) in [0, 1] of a top/jacket/dress bodice: torso above the hem, arms up to the sleeve end."""
    hem = _smoothstep(g.tau, hem_tau - 0.02, hem_tau + 0.04)
    end = float(p["sleeve_end"])
    sleeve = 1.0 - _smoothstep(g.arm, end - 0.06, end)
    hand = 1.0 - _smoothstep(bc.w_hand, 0.05, 0.5)
    not_head = 1.0 - _smoothstep(bc.w_head, 0.2, 0.7)
    torso = (1.0 - bc.w_arm) * hem
    arm = bc.w_arm * sleeve * hand
    return np.clip(torso + arm, 0.0, 1.0) * not_head * _neck_hole(g, float(p["neck_depth"]), widen)


def _lower_garment_mask(g: _Geometry, bc: _BodyCache, waist_tau: float, end_leg: float) -> np.ndarray:
    """Coverage (n,) of trousers/shorts: trunk below the waist and legs down to ``end_leg``."""
    waist = 1.0 - _smoothstep(g.tau, waist_tau - 0.03, waist_tau + 0.02)
    length = 1.0 - _smoothstep(np.maximum(g.leg, 0.0), end_leg - 0.05, end_leg)
    return waist * length * (1.0 - _smoothstep(bc.w_arm, 0.05, 0.5))


def _hair_mask(g: _Geometry, bc: _BodyCache, p: dict) -> tuple[np.ndarray, np.ndarray]:
    """Scalp coverage (n,) and a thickness profile (n,) in [0, 1] (fullest on the crown and at the back).

    The hairline is a height in head units that depends on the frontness: ``front`` above the face (so the
    forehead, eyes and everything below stay skin), 0.45 over the ears, ``back`` at the nape.
    """
    f = g.head_f
    line_side = 0.5
    line = np.where(f > 0, line_side + (float(p["front"]) - line_side) * _smoothstep(f, 0.0, 0.4),
                    line_side + (float(p["back"]) - line_side) * _smoothstep(f, -0.35, -0.75))
    scalp = _smoothstep(g.head_u - line, 0.0, 0.08)
    # Never on the face: in front (f > 0.3) nothing below the forehead line, whatever 'front' says.
    face = _smoothstep(f, 0.2, 0.45) * (1.0 - _smoothstep(g.head_u, 0.5, 0.55))
    ears = _smoothstep(np.abs(g.v[:, 0] - g.head_x) / g.head_half_width, 0.8, 0.9) * (
        1.0 - _smoothstep(g.head_u, 0.42, 0.5))
    mask = scalp * np.clip(bc.w_head + bc.w_neck, 0.0, 1.0) * (1.0 - face) * (1.0 - ears)
    profile = 0.45 + 0.55 * _smoothstep(g.head_u - line, 0.05, 0.35)
    return mask, profile


def _fold_field(g: _Geometry, bc: _BodyCache, folds: dict) -> tuple[np.ndarray, np.ndarray]:
    """Smooth random field (n,) in [-1, 1] (sum of sinusoids in canonical coordinates) and a joint weight (n,)
    in [0, 1] that peaks at the elbows and knees (where ring-shaped compression folds are added)."""
    rng = np.random.default_rng(int(folds["seed"]))
    lam = np.asarray(folds["wavelengths"], dtype=np.float64)
    dirs = rng.normal(size=(len(lam), 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    phase = rng.uniform(0, 2 * np.pi, size=len(lam))
    weights = rng.uniform(0.5, 1.0, size=len(lam))
    field_ = (np.sin(2 * np.pi * (bc.canonical @ dirs.T) / lam + phase) * weights).sum(1) / weights.sum()
    # Joint folds: rings around the limb near the elbow and the knee.
    ring_phase = rng.uniform(0, 2 * np.pi, size=2)
    ring_lam = 0.12  # limb-coordinate units (about 3 cm on a 25 cm segment)
    elbow = np.exp(-(((g.arm - 1.0) / 0.15) ** 2)) * bc.w_arm
    knee = np.exp(-(((g.leg - 1.0) / 0.15) ** 2)) * (1.0 - bc.w_arm)
    rings = elbow * np.sin(2 * np.pi * g.arm / ring_lam + ring_phase[0]) + knee * np.sin(
        2 * np.pi * g.leg / ring_lam + ring_phase[1])
    joint = np.clip(elbow + knee, 0.0, 1.0)
    return np.clip((1.0 - joint) * field_ + rings, -1.0, 1.0), joint


_SEAM_OVERLAP = 0.06  # radians
_ADULT_HEIGHT = 1.6  # metres; shorter bodies get proportionally thinner garments
_MAX_FLARE = 0.13  # metres


def _skirt_push(g: _Geometry, bc: _BodyCache, waist_tau: float, hem_end: float, flare: float, ease: float,
                pleat_amp: float, pleats: int, pleat_phase: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal push (n, 3) of the skirt zone onto a flared bell, and the skirt coverage (n,) in [0, 1].

    The bell's radius at each angle round the body axis and each height is the largest body radius at that angle
    from the waist down to that height (the cloth hangs from the widest point), plus ``ease``, plus
    ``flare`` x (height below the hip joints), plus pleats ``pleat_amp`` x sin(pleats x angle) growing toward the
    hem. Above the crotch the push is radial (target radius - current radius, positive only); below it each
    leg's cross-section, by its angle round the leg axis, is mapped onto its half of the bell (outer side) and the
    mid-plane between the legs (inner side), then the field is Laplacian-smoothed.
    """
    v = g.v
    x, y, z = v.T
    z_w = g.z_hip + waist_tau * (g.z_neck - g.z_hip)
    z_hem = float(np.interp(hem_end, [0.0, 1.0, 2.0], g.leg_z))
    zone = (g.trunk & (bc.w_arm < 0.5)) & (z < z_w + 0.06) & (z > z_hem - 0.15)
    cx, cy = g.axis
    rx, ry = x - cx, y - cy
    r = np.hypot(rx, ry)
    theta = np.arctan2(ry, rx)
    # Envelope R(theta, z) on a grid: rows from the waist down (1 cm), 48 angle bins.
    nt = 48
    zs = np.arange(z_w, z_hem - 0.1, -0.01)
    nz = len(zs)
    ti = np.floor((theta + np.pi) / (2 * np.pi) * nt).astype(np.int64) % nt
    zi = np.clip(np.round((z_w - z) / 0.01).astype(np.int64), 0, nz - 1)
    inside = zone & (z <= z_w + 0.005)
    env = np.zeros(nz * nt)
    np.maximum.at(env, zi[inside] * nt + ti[inside], r[inside])
    env = np.maximum.accumulate(env.reshape(nz, nt), axis=0)
    env = np.max(np.stack([np.roll(env, k, axis=1) for k in (-2, -1, 0, 1, 2)]), axis=0)
    env = np.mean(np.stack([np.roll(env, k, axis=1) for k in range(-3, 4)]), axis=0)
    drop = np.clip(g.z_hip - zs, 0.0, None)
    # A straight cone below the hips whose radius grows by at most _MAX_FLARE at the hem (long skirts get a
    # smaller angle), so the push stays within the bound instead of being clipped into a bulb.
    flare = min(flare, _MAX_FLARE / max(g.z_hip - z_hem, 1e-3))
    env = env + ease + flare * drop[:, None]
    hem_ramp = np.clip(drop / max(g.z_hip - z_hem, 1e-3), 0.0, 1.0)
    angles = (np.arange(nt) + 0.5) / nt * 2 * np.pi - np.pi
    env = env + pleat_amp * hem_ramp[:, None] * np.sin(pleats * angles[None] + pleat_phase)

    def radius(th, zz):
        """Bilinear lookup of the envelope at angles th and heights zz."""
        fz = np.clip((z_w - zz) / 0.01, 0, nz - 1)
        z0 = np.floor(fz).astype(np.int64)
        z1 = np.minimum(z0 + 1, nz - 1)
        wz = fz - z0
        ft = (th + np.pi) / (2 * np.pi) * nt - 0.5
        t0 = np.floor(ft).astype(np.int64)
        wt = ft - t0
        t0 %= nt
        t1 = (t0 + 1) % nt
        row0 = env[z0, t0] * (1 - wt) + env[z0, t1] * wt
        row1 = env[z1, t0] * (1 - wt) + env[z1, t1] * wt
        return row0 * (1 - wz) + row1 * wz

    target = v.copy()
    # Radial target (above the crotch): positive push only.
    rr = np.maximum(radius(theta, z), r + ease)
    safe = np.maximum(r, 1e-9)
    radial = np.stack([cx + rr * rx / safe, cy + rr * ry / safe, z], 1)
    # Leg mapping (below the crotch): angle phi round the leg axis, 0 outward, positive toward the front (-Y).
    # Share of the leg's perimeter that goes onto the bell: 62 % well below the crotch, nearly all at the crotch
    # (where the legs join the pelvis), so the crotch region lands on the bell instead of denting it.
    phi0_all = np.pi * (0.62 + 0.35 * _smoothstep(z, g.z_crotch - 0.1, g.z_crotch + 0.01))
    leg_t = np.empty((len(v), 3))
    leg_outer = np.empty(len(v))
    for s in (1.0, -1.0):
        m = g.side == s
        chain = g.leg_chain[s]
        zc = np.clip(z[m], chain[-1, 2], chain[0, 2])
        lx = np.interp(-zc, -chain[:, 2], chain[:, 0])
        ly = np.interp(-zc, -chain[:, 2], chain[:, 1])
        phi = np.arctan2(-(y[m] - ly), s * (x[m] - lx))
        phi0 = phi0_all[m]
        arc = np.abs(phi) <= phi0
        # sin / power warps bunch vertices toward the front and back centre, where the two halves meet.
        # The two halves overlap by a few degrees at the front and back centre so the seam stays closed.
        # Only where the legs are apart: above the crotch the mesh is connected across the mid-plane.
        overlap = _SEAM_OVERLAP * (1.0 - _smoothstep(z[m], g.z_crotch - 0.01, g.z_crotch + 0.025))
        tb = np.sin(np.clip(phi / phi0, -1.0, 1.0) * (np.pi / 2)) * (np.pi / 2 + overlap)
        dx, dy = s * np.cos(tb), -np.sin(tb)
        rad = radius(np.arctan2(dy, dx), z[m])
        q = np.clip((np.pi - np.abs(phi)) / (np.pi - phi0), 0.0, 1.0) ** 0.35
        fb = radius(np.where(phi > 0, -np.pi / 2, np.pi / 2), z[m])
        sx = cx + s * (0.004 * (1.0 - q) - q * fb * np.sin(overlap))
        sy = cy - np.sign(phi) * q * fb * np.cos(overlap)
        # Outer side of the leg, plus the ends of the septum next to the front / back centre lines.
        leg_outer[m] = np.maximum(_smoothstep(np.abs(phi), phi0 + 0.15, phi0 - 0.05), _smoothstep(q, 0.8, 0.97))
        leg_t[m] = np.stack([np.where(arc, cx + rad * dx, sx), np.where(arc, cy + rad * dy, sy), z[m]], 1)
    beta = 1.0 - _smoothstep(z, g.z_crotch + 0.01, g.z_crotch + 0.07)
    beta = np.maximum(beta, 1.0 - _smoothstep(r, 0.03, 0.06) * (z > g.z_crotch - 0.01))
    target = beta[:, None] * leg_t + (1.0 - beta[:, None]) * radial
    push = np.where(zone[:, None], target - v, 0.0)
    push[:, 2] = 0.0
    for _ in range(steps):
        push = np.where(zone[:, None], bc.smooth @ push, 0.0)
    # Smoothing rounds the bell inward where the two legs' halves meet (front and back centre): put the outer
    # (non-septum) vertices back onto the bell along their smoothed direction.
    outer = np.where(zone, beta * leg_outer + (1.0 - beta), 0.0)
    px, py = rx + push[:, 0], ry + push[:, 1]
    pr = np.hypot(px, py)
    want = np.maximum(radius(np.arctan2(py, px), z), pr)
    fix = outer * (want - pr) / np.maximum(pr, 1e-9)
    push[:, 0] += fix * px
    push[:, 1] += fix * py
    waist = 1.0 - _smoothstep(z, z_w - 0.03, z_w + 0.02)
    hem = _smoothstep(z, z_hem - 0.012, z_hem)
    cover = np.where(zone, waist * hem, 0.0)
    return push * cover[:, None], cover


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


def outfit_to_json(outfit: dict) -> str:
    """The outfit as a JSON string (sorted keys), e.g. for a dataset record."""
    return json.dumps(outfit, sort_keys=True)
