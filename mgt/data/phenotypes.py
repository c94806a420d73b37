"""Random phenotypes of synthetic people: ages from children to the elderly, sex, height, weight, muscle.

Owns ``sample_phenotype`` (``PHENOTYPE_AGE_GROUPS``) and Anny's age calibration ``age_value`` / ``age_years`` (years
<-> Anny's 'age' value), with the age- and sex-conditional height distributions it samples from.
"""

from __future__ import annotations

import numpy as np

# Anny's shape calibration (anny/data/shape_calibration, fitted to WHO height-for-age data): age in years <-> Anny's
# 'age' value, and Beta(alpha, beta) distributions of the 'height' value given the age value.
_AGE_YEARS = np.array([0.0, 1.0, 4.0, 11.0, 16.0, 18.0, 64.0, 110.0])
_AGE_VALUE = np.array([0.0, 0.05, 0.215, 0.415, 0.67, 0.77, 0.83, 1.0])
_HEIGHT_AGE = np.array([0.0, 0.05, 0.215, 0.415, 0.67])
_HEIGHT_BETA = {  # gender <= 0.5 (male) / > 0.5 (female): (alpha anchors, beta anchors)
    "male": (np.array([21.596, 51.978, 22.147, 13.405, 16.496]), np.array([58.601, 57.360, 45.859, 22.105, 25.656])),
    "female": (np.array([29.521, 66.282, 31.816, 21.264, 13.684]), np.array([96.722, 74.540, 59.491, 23.975, 25.748])),
}
# (probability, youngest, oldest years): children, teenagers, adults, elderly
PHENOTYPE_AGE_GROUPS = ((0.2, 3.0, 12.0), (0.1, 12.0, 18.0), (0.55, 18.0, 64.0), (0.15, 64.0, 90.0))


def age_value(years) -> np.ndarray:
    """Anny 'age' phenotype value for an age in years (Anny's calibration; 1 y -> 0.05, 18 y -> 0.77)."""
    return np.interp(np.asarray(years, dtype=np.float64), _AGE_YEARS, _AGE_VALUE)


def age_years(value) -> np.ndarray:
    """Inverse of ``age_value``."""
    return np.interp(np.asarray(value, dtype=np.float64), _AGE_VALUE, _AGE_YEARS)


def sample_phenotype(rng: np.random.Generator) -> np.ndarray:
    """Random plausible phenotype, (6,) float64 in [0, 1]: [gender, age, muscle, weight, height, proportions].

    * age: years from ``PHENOTYPE_AGE_GROUPS`` (20% children 3-12 y, 10% teenagers, 55% adults 18-64, 15% elderly
      64-90), mapped with Anny's calibration (3 y -> 0.16, 12 y -> 0.46, 18 y -> 0.77, 90 y -> 0.93). Values below
      ~0.15 are babies / toddlers and are not produced.
    * gender: 0 = male, 1 = female; 45% near 0 (0-0.25), 45% near 1 (0.75-1), 10% in between.
    * height: Anny's age- and sex-conditional Beta distribution (adult means ~0.39 male -> 1.75 m, ~0.35 female ->
      1.61 m; one unit of 'height' is ~1 m at adult size), clipped to [0.1, 0.75].
    * weight, muscle: Beta(2, 2) (0.5 average; the extremes look thin / heavy but not pathological);
      proportions: Beta(1.5, 1.5).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    probs = np.array([g[0] for g in PHENOTYPE_AGE_GROUPS])
    g = PHENOTYPE_AGE_GROUPS[int(rng.choice(len(probs), p=probs / probs.sum()))]
    age = float(age_value(rng.uniform(g[1], g[2])))
    u = rng.random()
    gender = rng.uniform(0.0, 0.25) if u < 0.45 else rng.uniform(0.75, 1.0) if u < 0.9 else rng.uniform(0.25, 0.75)
    a_anchors, b_anchors = _HEIGHT_BETA["male" if gender <= 0.5 else "female"]
    a = np.interp(age, _HEIGHT_AGE, a_anchors)
    b = np.interp(age, _HEIGHT_AGE, b_anchors)
    height = float(np.clip(rng.beta(a, b), 0.1, 0.75))
    muscle = rng.beta(2.0, 2.0)
    weight = rng.beta(2.0, 2.0)
    proportions = rng.beta(1.5, 1.5)
    return np.array([gender, age, muscle, weight, height, proportions], dtype=np.float64)


__all__ = ["PHENOTYPE_AGE_GROUPS", "age_value", "age_years", "sample_phenotype"]
