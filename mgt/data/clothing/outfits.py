"""Outfit descriptions: drawing a coherent random outfit and checking a given one.

An outfit is a JSON-serialisable dict (which garments, their lengths, fit and thickness, and the parameters of
the fold field). ``sample_outfit`` draws one from a ``ClothingConfig``; ``default_garment_params`` gives the
value of every parameter an outfit leaves out; ``_validate_outfit`` checks an outfit (names, coherence,
categories, finite numbers) and fills in those defaults. Nothing here touches a body's geometry.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from mgt.data.clothing.config import _BOTTOMS, GARMENTS, SKIRT_LENGTHS, SLEEVES, TROUSER_LENGTHS, ClothingConfig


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
