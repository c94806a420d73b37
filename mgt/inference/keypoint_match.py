"""Whether given 2D keypoints belong to the person in the image: the share of them on the person's mask and their
offset from the detected person's own keypoints (keypoints of another image, or of another person, move the fitted
body far off without any other sign). Torch-free; the figures go to the verdict (``mgt.inference.verdict``).
"""

from __future__ import annotations

import numpy as np

MASK_MARGIN = 0.05  # a keypoint within this share of the mask's box diagonal from the mask counts as on it
MIN_CONFIDENCE = 0.05  # keypoints with a lower confidence are not compared


def keypoint_match(keypoints: np.ndarray, mask: np.ndarray | None = None,
                   detected: np.ndarray | None = None) -> dict:
    """Figures of how well COCO-17 ``keypoints`` (17, 3: pixels + confidence) fit the image's person.

    Args:
        keypoints: the given keypoints; mask: (H, W) bool person mask or None; detected: the detected person's
            COCO-17 keypoints (17, 3) or None.
    Returns:
        ``{"in_mask": share of the confident keypoints on the mask (within ``MASK_MARGIN``), or None;
        "offset_rel": median distance to the detected keypoints of the same joints over the person's size, or None;
        "compared": number of keypoints compared}``.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    ok = (kp[:, 2] > MIN_CONFIDENCE) & np.isfinite(kp[:, :2]).all(axis=1)
    out: dict = {"in_mask": None, "offset_rel": None, "compared": int(ok.sum())}
    if not ok.any():
        return out
    if mask is not None and mask.any():
        m = np.asarray(mask, dtype=bool)
        h, w = m.shape
        rows, cols = np.nonzero(m)
        margin = MASK_MARGIN * float(np.hypot(np.ptp(rows), np.ptp(cols)) + 1.0)
        near = _dilate(m, int(np.ceil(margin)))
        u = np.round(kp[ok, 0]).astype(int)
        v = np.round(kp[ok, 1]).astype(int)
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        hit = np.zeros(len(u), dtype=bool)
        hit[inside] = near[v[inside], u[inside]]
        out["in_mask"] = float(hit.mean())
    if detected is not None:
        det = np.asarray(detected, dtype=np.float64)
        both = ok & (det[:, 2] > MIN_CONFIDENCE) & np.isfinite(det[:, :2]).all(axis=1)
        if both.sum() >= 3:
            size = float(np.linalg.norm(np.ptp(det[det[:, 2] > MIN_CONFIDENCE, :2], axis=0)))
            if size > 1.0:
                dist = np.linalg.norm(kp[both, :2] - det[both, :2], axis=1)
                out["offset_rel"] = float(np.median(dist) / size)
    return out


def _dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    if radius <= 0:
        return mask
    import cv2

    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.dilate(mask.astype(np.uint8), k) > 0


__all__ = ["keypoint_match"]
