"""How sure a reconstruction is: each stage's quality figures and one verdict (``ok`` / ``doubtful`` / ``failed``)
with its reasons (habit 13).

``judge(figures) -> {"verdict", "reasons", "notes", "figures"}`` reads a flat dict of figures that the stages report
(``figures_of``: from the photo front end's report, the fit's report and its checks, and the body's pose against
the detected keypoints). A figure that is missing (e.g. no detection when a body was given) is simply not judged.
The thresholds (``THRESHOLDS``) were set on the robustness conditions of ``scripts/eval_robust.py``
(docs/experiments.md): "failed" where outputs were far off on most samples, "doubtful" where they were off on many.
"""

from __future__ import annotations

import math

import numpy as np

VERDICTS = ("ok", "doubtful", "failed")
# body parts (``mgt.detect.formats.PARTS``) whose absence from the image makes the output doubtful: the mesh there is
# the prior's guess (crops at the waist, chest or knees: Chamfer after ICP 2-3x the median of whole people)
INVENTED_PARTS = ("hips", "left leg", "right leg")

# figure -> (doubtful when beyond, failed when beyond, direction: "above" = bad when larger, "below" = bad when
# smaller); None: that level is not used
THRESHOLDS = {
    # detector score x pose presence (mgt.detect.detector.confidence); 0.50-0.58 reads of generated renders under
    # wide lenses, real backgrounds and head cuts were as good as the rest (scripts/eval_robust.py, 96 samples)
    "detection_confidence": (0.45, 0.3, "below"),
    "keypoints_used": (8, 5, "below"),  # COCO-17 keypoints the body fit used
    "reprojection_rel": (0.05, 0.12, "above"),  # body-fit reprojection error over the person's size in pixels
    "torso_turn_deg": (60.0, 100.0, "above"),  # the fitted torso's image direction against the detected one
    # the final mesh's silhouette IoU against the person mask (an occluded person's mask: 0.63-0.79 with the mesh
    # itself fine, so only below 0.7; a mesh off its person: 0.00-0.03)
    "iou_final": (0.7, 0.4, "below"),
    # the share of the body (its vertices) outside the image: cut at the waist or chest 0.35-0.6 (Chamfer after ICP
    # up to 2-3x the median of whole people: the unseen part is the estimate's or the prior's guess), at the knees
    # or through the head under 0.25 (as good as whole people)
    "outside_image_share": (0.3, None, "above"),
    "stretched_share": (0.001, 0.01, "above"),  # faces with an edge stretched over 3x by the fit
    # |the placed network mesh's height in the image / the person's - 1| after the fit: the estimate's depth or size
    # is off by more than its prior let the fit correct
    # (a 7-12 % mismatch was the generator's default estimator's depth error on half the samples, with the shape
    # after ICP as good as the rest: only a larger one is judged)
    "height_mismatch": (0.15, None, "above"),
    # given keypoints against the image's person (mgt.inference.keypoint_match): the share on its mask, and their
    # median offset from the detected keypoints over the person's size. Measured on 40 test renders (the GT joints
    # projected, 3 px noise, against the detector's read): on the mask 1.00 always, offset median 0.032, max 0.084;
    # the next render's keypoints (the same framing: a hard case): on the mask 0.29-1.0 (median 0.82), offset
    # 0.05-0.41 (median 0.17); doubtful at 0.1 flags 32 of those 40 and none of the right ones (0.15: 24)
    "keypoints_in_mask": (0.8, 0.5, "below"),
    "keypoint_offset_rel": (0.1, 0.3, "above"),
}

REASONS = {
    "detection_confidence": "the person detection is unsure (confidence {v:.2f})",
    "keypoints_used": "only {v:.0f} body keypoints were usable (cut off or hidden)",
    "reprojection_rel": "the fitted body misses the detected keypoints by {v:.0%} of the person's size",
    "torso_turn_deg": "the fitted body's torso is turned {v:.0f} deg from the detected one (upside down or folded)",
    "iou_final": "the mesh's outline matches the person mask poorly (IoU {v:.2f})",
    "stretched_share": "{v:.2%} of the faces are stretched over 3x",
    "height_mismatch": "the body is {v:.0%} off the person's height in the image (its depth or size is off; a larger "
                       "depth uncertainty lets the fit move it)",
    "outside_image_share": "{v:.0%} of the body is outside the image (its shape there is a guess)",
    "keypoints_in_mask": "only {v:.0%} of the given keypoints lie on the person (keypoints of another image or "
                         "person? with several people, --person-index picks one; `mgt detect` lists them)",
    "keypoint_offset_rel": "the given keypoints lie {v:.0%} of the person's size away from the detected person's "
                           "(keypoints of another image or person? --person-index picks another person)",
}


def _level(value: float, doubtful, failed, direction: str) -> int:
    bad = (lambda x, t: x > t) if direction == "above" else (lambda x, t: x < t)
    if failed is not None and bad(value, failed):
        return 2
    if doubtful is not None and bad(value, doubtful):
        return 1
    return 0


def judge(figures: dict, thresholds: dict | None = None) -> dict:
    """The verdict of one output from its figures (see ``THRESHOLDS`` for the names; others are kept, not judged).

    Returns:
        {"verdict": "ok" | "doubtful" | "failed", "reasons": [str, ...] (worst first), "notes": what the stages say
        without it counting against the output (e.g. the fit was refused and the network's output kept), "figures"}.
    """
    thresholds = THRESHOLDS if thresholds is None else thresholds
    found = []
    for name, (doubtful, failed, direction) in thresholds.items():
        value = figures.get(name)
        if value is None or not math.isfinite(float(value)):
            continue
        level = _level(float(value), doubtful, failed, direction)
        if level:
            found.append((level, REASONS.get(name, name + " {v}").format(v=float(value))))
    for note in figures.get("notes", ()):  # doubtful by itself
        found.append((1, note))
    found.sort(key=lambda x: -x[0])
    level = max((lv for lv, _ in found), default=0)
    return {"verdict": VERDICTS[level], "reasons": [text for _, text in found], "notes": list(figures.get("info", ())),
            "figures": {k: v for k, v in figures.items() if k not in ("notes", "info")}}


def torso_direction(keypoints: np.ndarray, min_confidence: float = 0.3) -> np.ndarray | None:
    """(2,) unit image direction from the hips (or, cut off, the shoulders) up to the shoulders (or the face) of
    COCO-17 keypoints (17, 3) pixels + confidence; None when neither pair is seen."""
    kp = np.asarray(keypoints, dtype=np.float64)
    ok = kp[:, 2] >= min_confidence

    def mid(ids):
        sel = [i for i in ids if ok[i]]
        return kp[sel, :2].mean(0) if sel else None

    shoulders, hips, face = mid((5, 6)), mid((11, 12)), mid((0, 1, 2, 3, 4))
    lo, hi = (hips, shoulders) if hips is not None and shoulders is not None else (shoulders, face)
    if lo is None or hi is None:
        return None
    d = hi - lo
    n = float(np.linalg.norm(d))
    return d / n if n > 1e-6 else None


def turn_deg(a: np.ndarray | None, b: np.ndarray | None) -> float | None:
    """The angle in degrees between two (2,) unit directions (None if either is missing)."""
    if a is None or b is None:
        return None
    return float(np.degrees(np.arccos(np.clip(float(a @ b), -1.0, 1.0))))


def figures_of(photo: dict | None, fit: dict | None, torso_turn: float | None = None) -> dict:
    """The flat figures ``judge`` reads, from the photo front end's report (None: a body was given), the fit's
    report (None: not fitted) and the fitted torso's turn against the detected keypoints (degrees)."""
    out: dict = {"notes": [], "info": []}
    if photo is not None:
        out["detection_confidence"] = photo.get("detection_confidence")
        bf = photo.get("body_fit") or {}
        out["keypoints_used"] = bf.get("keypoints_used")
        size = photo.get("person_size_px")
        if bf.get("reprojection_px") is not None and size:
            out["reprojection_rel"] = float(bf["reprojection_px"]) / float(size)
        out["reprojection_px"] = bf.get("reprojection_px")
        match = photo.get("keypoint_match") or {}  # only where keypoints were given
        for key, name in (("in_mask", "keypoints_in_mask"), ("offset_rel", "keypoint_offset_rel")):
            if match.get(key) is not None:
                out[name] = match[key]
        if photo.get("cut_off"):
            out["unseen"] = list(photo["cut_off"])
            guessed = [p for p in out["unseen"] if p in INVENTED_PARTS]
            if guessed:  # their shape comes from the body prior, not the image (said; judged by outside_image_share)
                out["info"].append(f"not in the image, so from the body prior: {', '.join(guessed)}")
    if torso_turn is not None:
        out["torso_turn_deg"] = torso_turn
    if fit is not None:
        if photo is None and (fit.get("keypoint_match") or {}).get("in_mask") is not None:
            out["keypoints_in_mask"] = fit["keypoint_match"]["in_mask"]  # a given body's fit to given keypoints
        out["iou_before"] = fit.get("iou_before")
        out["iou_final"] = fit.get("iou_after")
        checks = fit.get("checks") or {}
        if fit.get("accepted"):  # a refused fit's figures are not the output's (the network's output is)
            for key in ("depth_change_m", "depth_change_rel", "scale", "stretched_share"):
                if key in checks:
                    out[key] = checks[key]
        if checks.get("outside_image_share") is not None and photo is not None:
            # judged for a body fitted to the photo (the unseen part is the prior's guess); a given body estimate
            # brings its own (on the generator's crops, judging it flagged 16 of 93 good outputs)
            out["outside_image_share"] = checks["outside_image_share"]
        if checks.get("height_ratio") is not None:
            out["height_mismatch"] = abs(float(checks["height_ratio"]) - 1.0)
        if not fit.get("accepted") and fit.get("reason"):  # the output is the network's: said, not judged
            out["info"].append("the fit to the image was not applied: " + fit["reason"])
    return out


__all__ = ["THRESHOLDS", "VERDICTS", "figures_of", "judge", "torso_direction", "turn_deg"]
