"""Second-order spherical-harmonics lighting (Ramamoorthi & Hanrahan 2001) in world coordinates.

An SH environment is a (9, 3) array: 9 coefficients of the incident radiance per RGB channel, in the order
``[L00, L1-1, L10, L11, L2-2, L2-1, L20, L21, L22]`` of the real SH basis ``Y00 = 0.282095``,
``Y1-1 = 0.488603 y``, ``Y10 = 0.488603 z``, ``Y11 = 0.488603 x``, ``Y2-2 = 1.092548 xy``,
``Y2-1 = 1.092548 yz``, ``Y20 = 0.315392 (3 z^2 - 1)``, ``Y21 = 1.092548 xz``, ``Y22 = 0.546274 (x^2 - y^2)``
(world axes, Z up). A Lambertian surface of albedo ``a`` and normal ``n`` shows ``a * E(n) / pi``; a
constant radiance of 1 from every direction therefore renders albedo 0.5 as 0.5.
"""

from __future__ import annotations

import math

import numpy as np

from mesh_ops.checks import check_array

# Ramamoorthi-Hanrahan irradiance constants
C1, C2, C3, C4, C5 = 0.429043, 0.511664, 0.743125, 0.886227, 0.247708
Y00 = 0.282095
# cosine-lobe band weights A_l per coefficient: A_0 = pi, A_1 = 2 pi / 3, A_2 = pi / 4
_BAND_WEIGHT = np.array([math.pi] + [2 * math.pi / 3] * 3 + [math.pi / 4] * 5)


def check_sh(sh) -> np.ndarray:
    """``sh`` as a finite (9, 3) float64 array (ValueError naming ``sh`` otherwise)."""
    return check_array(sh, "sh", (9, 3))


def sh_basis(directions) -> np.ndarray:
    """Real SH basis up to l = 2 at unit ``directions`` (N, 3) -> (N, 9), in this module's order."""
    d = np.asarray(directions, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    return np.stack([np.full_like(x, Y00), 0.488603 * y, 0.488603 * z, 0.488603 * x, 1.092548 * x * y,
                     1.092548 * y * z, 0.315392 * (3 * z * z - 1), 1.092548 * x * z, 0.546274 * (x * x - y * y)],
                    axis=-1)


def sh_irradiance(normals, sh) -> np.ndarray:
    """Irradiance ``E(n)`` of the SH environment ``sh`` (9, 3) at ``normals`` (N, 3) -> (N, 3) float64.

    The standard closed form (Ramamoorthi & Hanrahan, eq. 13) of the cosine-convolved radiance; normals
    are normalised here (zero vectors give the constant term only). Shade with ``albedo * E / pi``.
    """
    sh = check_sh(sh)
    n = check_array(normals, "normals", (None, 3))
    length = np.sqrt(np.einsum("ij,ij->i", n, n))[:, None]
    n = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    # E = sum_lm A_l L_lm Y_lm(n), A = (pi, 2 pi / 3, pi / 4): term by term the RH closed form
    # c1 L22 (x^2 - y^2) + c3 L20 z^2 + c4 L00 - c5 L20 + 2 c1 (L2-2 xy + L21 xz + L2-1 yz) + 2 c2 (L11 x + ...)
    return sh_basis(n) @ (_BAND_WEIGHT[:, None] * sh)


def constant_sh(radiance=1.0) -> np.ndarray:
    """(9, 3) environment of constant ``radiance`` (scalar or (3,) RGB): shading ``E / pi == radiance``."""
    sh = np.zeros((9, 3))
    sh[0] = np.broadcast_to(np.asarray(radiance, dtype=np.float64), (3,)) / Y00
    return sh


def directional_sh(direction, power=1.0, softness: float = 0.0) -> np.ndarray:
    """(9, 3) SH of a distant light from unit ``direction`` (towards the light).

    ``power`` (scalar or (3,)) is chosen so that a surface facing the light gets ``E / pi ~= power``
    (a clamped cosine ``power * max(0, n . direction)`` in the order-2 approximation). ``softness`` >= 0
    damps the l = 1, 2 bands by ``exp(-softness * l (l + 1))`` (a wider, softer light).
    """
    d = np.asarray(direction, dtype=np.float64)
    if d.shape != (3,) or not np.isfinite(d).all() or np.linalg.norm(d) < 1e-12:
        raise ValueError(f"direction: expected a non-zero finite (3,) vector, got {direction!r}")
    d = d / np.linalg.norm(d)
    if not (math.isfinite(softness) and softness >= 0):
        raise ValueError(f"softness: expected a finite value >= 0, got {softness}")
    band = np.array([0, 1, 1, 1, 2, 2, 2, 2, 2])
    damp = np.exp(-softness * band * (band + 1))
    # a delta light of radiant intensity P has L_lm = P Y_lm(d) and E(d) ~= P; scale so E / pi ~= power
    coef = sh_basis(d[None])[0] * damp * math.pi
    return coef[:, None] * np.broadcast_to(np.asarray(power, dtype=np.float64), (3,))[None]


def default_sh() -> np.ndarray:
    """A neutral studio light: ambient 0.55 plus a key light from above, in front (-Y) and to the side."""
    return constant_sh(0.55) + directional_sh(np.array([0.45, -0.65, 0.6]), 0.6, softness=0.05)


def _tint(rng: np.random.Generator, amount: float) -> np.ndarray:
    c = np.clip(1.0 + rng.normal(0.0, amount, 3), 0.6, 1.4)
    return c / c.mean()


def _direction(rng: np.random.Generator, el_lo: float, el_hi: float) -> np.ndarray:
    az = rng.uniform(0.0, 2.0 * math.pi)
    el = math.radians(rng.uniform(el_lo, el_hi))
    return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


def random_sh(rng: np.random.Generator) -> np.ndarray:
    """(9, 3) plausible random lighting in world coordinates (Z up).

    An ambient term (slightly tinted) plus a soft key light from above (elevation 10-75 degrees, any
    azimuth) and, with probability 0.6, a weaker fill light, each slightly coloured. The key-to-ambient
    ratio varies from flat (overcast, indoor) to contrasted; the whole is then scaled so that ``E / pi``
    averaged over all normal directions is 0.9-1.15: albedo 0.5 renders close to mid-grey (mean about 125
    of 255 over the body's pixels in random shots; lit sides up to about 1.8 x, shadowed ones 0.7-0.95 x).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    ambient = rng.uniform(0.55, 0.95)
    sh = constant_sh(ambient * _tint(rng, 0.06))
    key = rng.uniform(0.3, 0.9)
    sh += directional_sh(_direction(rng, 10.0, 75.0), key * _tint(rng, 0.05), softness=rng.uniform(0.0, 0.15))
    if rng.random() < 0.6:
        fill = key * rng.uniform(0.15, 0.45)
        sh += directional_sh(_direction(rng, -10.0, 50.0), fill * _tint(rng, 0.08), softness=rng.uniform(0.05, 0.3))
    mean_shading = float(sh[0].mean()) * Y00  # mean of E / pi over the sphere
    return sh * (rng.uniform(0.9, 1.15) / mean_shading)


VARIED_LIGHTS = ("side", "back", "dim", "coloured")


def varied_sh(rng: np.random.Generator, right, forward, mode: str | None = None) -> tuple[np.ndarray, str]:
    """(9, 3) lighting of harder photos than ``random_sh``'s, in world coordinates (Z up), and its mode.

    Modes: ``side`` (a hard key light from the camera's left or right, little ambient: one half of the person in
    shadow), ``back`` (the key light behind the person, a dim front), ``dim`` (everything at 20-40 % of
    ``random_sh``'s level) and ``coloured`` (a strongly tinted ambient and a key light of another tint: tungsten,
    neon, sunset).

    Args:
        rng: numpy Generator; right, forward: (3,) the camera's right and viewing directions in world coordinates
            (``Camera.R[0]``, ``Camera.R[2]``); mode: one of ``VARIED_LIGHTS`` (None: drawn uniformly).
    Returns:
        (sh (9, 3), mode).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    right, forward = check_array(right, "right", (3,)), check_array(forward, "forward", (3,))
    if mode is None:
        mode = VARIED_LIGHTS[int(rng.integers(len(VARIED_LIGHTS)))]
    if mode not in VARIED_LIGHTS:
        raise ValueError(f"mode: expected one of {VARIED_LIGHTS} or None, got {mode!r}")
    up = np.array([0.0, 0.0, 1.0])
    if mode == "side":
        side = right * rng.choice([-1.0, 1.0]) + forward * rng.uniform(-0.3, 0.3) + up * rng.uniform(0.0, 0.6)
        sh = constant_sh(rng.uniform(0.08, 0.2)) + directional_sh(side, rng.uniform(1.1, 1.6), softness=0.0)
    elif mode == "back":
        back = forward + right * rng.uniform(-0.5, 0.5) + up * rng.uniform(0.2, 0.8)
        sh = constant_sh(rng.uniform(0.15, 0.3)) + directional_sh(back, rng.uniform(1.0, 1.5), softness=0.02)
    elif mode == "dim":
        sh = random_sh(rng) * rng.uniform(0.2, 0.4)
    else:
        a, k = _strong_tint(rng), _strong_tint(rng)
        sh = constant_sh(rng.uniform(0.4, 0.7) * a) + directional_sh(_direction(rng, 10.0, 60.0),
                                                                    rng.uniform(0.4, 0.8) * k, softness=0.05)
    return sh, mode


def _strong_tint(rng: np.random.Generator) -> np.ndarray:
    """(3,) RGB gain of mean 1 with one hue clearly dominant (saturation 0.4-0.8)."""
    h = rng.uniform(0.0, 1.0)
    c = np.array([abs(h * 6.0 - 3.0) - 1.0, 2.0 - abs(h * 6.0 - 2.0), 2.0 - abs(h * 6.0 - 4.0)]).clip(0.0, 1.0)
    c = 1.0 - rng.uniform(0.4, 0.8) * (1.0 - c)
    return c / c.mean()
