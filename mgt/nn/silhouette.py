"""Per-pixel silhouette evidence from a person mask, for sampling at projected vertices.

``silhouette_field`` turns a mask into ``SILHOUETTE_CHANNELS`` maps a vertex can read where it projects:

- ``tanh(d / 8 px)`` and ``tanh(d / 32 px)``: the signed distance ``d`` to the mask's boundary (positive inside
  the person, negative outside), squashed at two scales so a vertex near the outline sees fine detail and a
  vertex under a skirt or coat still sees how far away the hem is;
- the unit direction of the distance's gradient (2 channels, image u and v): where the nearest boundary is.

The distances come from OpenCV's exact Euclidean distance transform (no gradient flows into the mask: it is
evidence, not an unknown). Distances are in pixels of the given map, so the field depends on the crop's
resolution the same way at training and at inference (both use the network's input crop).
"""

from __future__ import annotations

import numpy as np
import torch

SILHOUETTE_CHANNELS = 4
SCALES_PX = (8.0, 32.0)


def signed_distance(mask: np.ndarray) -> np.ndarray:
    """(H, W) mask (nonzero = person) -> (H, W) float32 signed distance in pixels (> 0 inside, < 0 outside).

    A pixel's distance is measured to the nearest pixel of the other class; a mask that is all person or all
    background has no boundary, and its field is +- the image diagonal.
    """
    import cv2

    m = np.ascontiguousarray(np.asarray(mask) > 0.5, dtype=np.uint8)
    if m.ndim != 2:
        raise ValueError(f"mask: expected (H, W), got {m.shape}")
    if m.all() or not m.any():
        diag = float(np.hypot(*m.shape))
        return np.full(m.shape, diag if m.all() else -diag, dtype=np.float32)
    inside = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    outside = cv2.distanceTransform(1 - m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    # both are 0 on their own complement; the half-pixel shift puts the zero level on the boundary between
    return np.where(m > 0, inside - 0.5, 0.5 - outside).astype(np.float32)


def silhouette_field(mask: torch.Tensor) -> torch.Tensor:
    """(B, 1, H, W) masks in [0, 1] -> (B, SILHOUETTE_CHANNELS, H, W) float field (see the module docstring)."""
    if not isinstance(mask, torch.Tensor) or mask.dim() != 4 or mask.shape[1] != 1:
        raise ValueError(f"mask: expected (B, 1, H, W), got {tuple(getattr(mask, 'shape', ()))}")
    out = np.empty((mask.shape[0], SILHOUETTE_CHANNELS, *mask.shape[2:]), dtype=np.float32)
    for k, m in enumerate(mask[:, 0].detach().cpu().numpy()):
        d = signed_distance(m)
        for c, s in enumerate(SCALES_PX):
            out[k, c] = np.tanh(d / s)
        gv, gu = np.gradient(d)
        norm = np.sqrt(gu * gu + gv * gv)
        norm[norm < 1e-6] = 1.0
        out[k, len(SCALES_PX)] = gu / norm
        out[k, len(SCALES_PX) + 1] = gv / norm
    return torch.from_numpy(out).to(mask.dtype if mask.dtype.is_floating_point else torch.float32)
