"""Skirts and the skirt part of dresses: the horizontal push of the legs and pelvis onto a flared bell.

Unlike the other garments, which move vertices along their normals, a skirt moves the vertices between the waist
and the hem horizontally: above the crotch radially onto the bell (positive push only), below it each leg's
cross-section onto one half of the bell with its inner side on the mid-plane (a hidden "septum"), so the gap
between the legs closes without folding the surface over itself. ``_skirt_push`` returns that push and the skirt's
coverage.
"""

from __future__ import annotations

import numpy as np

from mgt.data.clothing.fields import _smoothstep
from mgt.data.clothing.geometry import _BodyCache, _Geometry

_SEAM_OVERLAP = 0.06  # radians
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
