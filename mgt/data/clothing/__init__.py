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

Modules (this package re-exports the public names):

* ``config``: the garment vocabulary (``GARMENTS``, ``SLEEVES``, ``TROUSER_LENGTHS``, ``SKIRT_LENGTHS``) and
  ``ClothingConfig``;
* ``outfits``: ``sample_outfit``, ``default_garment_params`` and the validation of an outfit;
* ``geometry``: the cached per-body and per-phenotype rest geometry the garments are placed on;
* ``fields``: coverage masks of the garments and the fold field;
* ``skirt``: the push of skirts and dresses onto a flared bell;
* ``offsets``: ``outfit_offsets``, which assembles the layers into offsets and labels.
"""

from __future__ import annotations

from mgt.data.clothing.config import GARMENTS, SKIRT_LENGTHS, SLEEVES, TROUSER_LENGTHS, ClothingConfig
from mgt.data.clothing.offsets import outfit_offsets
from mgt.data.clothing.outfits import default_garment_params, sample_outfit

__all__ = ["GARMENTS", "SKIRT_LENGTHS", "SLEEVES", "TROUSER_LENGTHS", "ClothingConfig", "default_garment_params",
           "outfit_offsets", "sample_outfit"]
