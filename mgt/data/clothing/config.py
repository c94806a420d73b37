"""The garment vocabulary and ``ClothingConfig``: the outfit sampling distribution and the garment limits.

This module's one job is to name things: the garments (``GARMENTS``, in their canonical order), the categories
of sleeves and lengths, and the dataclass of every probability, coordinate range, thickness range, hard bound
and smoothing setting that ``mgt.data.clothing.outfits`` samples from and ``mgt.data.clothing.offsets`` obeys
(the body-relative coordinates are described in ``mgt.data.clothing``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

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

    Coordinate ranges (the coordinates are described in the ``mgt.data.clothing`` docstring):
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
