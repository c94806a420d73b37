"""Detected people -> the keypoint layouts the fitter reads, JSON files, masks and an overlay picture.

Written by ``mgt detect`` into its output folder (people surest first, ``detector.rank_people``; ``--person-index``
downstream picks one):

* ``keypoints.json``: MediaPipe-33 landmarks normalised to the image (what ``mgt fit-body`` reads; ``visibility`` is 0
  for landmarks outside the image, the model's own value is ``model_visibility``), with
  ``image_width`` / ``image_height`` and, per person (``detections``), score, presence, box, world landmarks
  (metres), the parts cut off by the image border and the mask file.
* ``keypoints_openpose.json`` (BODY_25) and ``keypoints_coco.json`` (COCO-17): the same people in those layouts.
* ``mask_K.png`` (0 / 255) per person and ``overlay.png``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mgt.detect.detector import confidence
from mgt.io import atomic_write, write_image
from mgt.keypoint_layouts import (
    BODY25_NAMES,
    COCO17_EDGES,
    MEDIAPIPE33_NAMES,
    MEDIAPIPE33_TO_BODY25,  # BODY_25 joint k <- mean of these MediaPipe landmarks (empty: confidence 0)
    MEDIAPIPE33_TO_COCO17,
)

# Body parts for the "cut off by the image border" report: part -> MediaPipe landmarks.
PARTS = {
    "head": (0, 7, 8), "left arm": (13, 15), "right arm": (14, 16), "hips": (23, 24), "left leg": (25, 27),
    "right leg": (26, 28), "feet": (29, 30, 31, 32),
}
MIN_PRESENCE = 0.5
MIN_VISIBILITY_CUT = 0.5  # a joint of a limb reported missing is used by the fit only above this (fit_keypoints)


def _inside(person) -> np.ndarray:
    """(33,) bool: the landmark lies within the image (its edges at -0.5 and size - 0.5)."""
    h, w = person.mask.shape
    u, v = person.landmarks[:, 0], person.landmarks[:, 1]
    return (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)


def keypoint_confidence(person) -> np.ndarray:
    """(33,) confidence per landmark: MediaPipe's visibility, 0 where the landmark lies outside the image."""
    return np.where(_inside(person), person.landmarks[:, 3], 0.0)


def coco17(person) -> np.ndarray:
    """(17, 3) u, v, confidence in COCO-17 order (``mgt.keypoint_layouts.COCO17_NAMES``)."""
    conf = keypoint_confidence(person)
    idx = list(MEDIAPIPE33_TO_COCO17)
    return np.concatenate([person.landmarks[idx, :2], conf[idx, None]], axis=1)


def fit_keypoints(person) -> np.ndarray:
    """``coco17`` without the doubtful joints of limbs that ``missing_parts`` reports cut off or not visible.

    A limb whose end the model cannot see still gets all its landmarks, the hidden ones guessed: a knee under a long
    coat, with the leg below the frame, is put on the coat, and a fit that follows it raises the leg out of the
    person's outline. In such a limb every joint the model doubts (visibility below ``MIN_VISIBILITY_CUT`` or
    presence below ``MIN_PRESENCE``) gets confidence 0, so the body fit places it by its priors; the joints it does
    see (an elbow above a wrist that leaves the frame) are kept.
    """
    kp = coco17(person)
    missing = set(missing_parts(person))
    idx = list(MEDIAPIPE33_TO_COCO17)
    lm = person.landmarks
    for part, landmarks in PARTS.items():
        if part in missing and part not in ("head", "hips"):
            for k in landmarks:
                if k in idx and (lm[k, 3] < MIN_VISIBILITY_CUT or lm[k, 4] < MIN_PRESENCE):
                    kp[idx.index(k), 2] = 0.0
    return kp


def coco17_world(person) -> np.ndarray:
    """(17, 3) world landmarks (metres, camera axes) in COCO-17 order, relative to the mid-hip (for ``fit_body``)."""
    return world33_to_coco17(person.world)


def world_to_camera(world17: np.ndarray, hip_uv, K) -> np.ndarray:
    """World keypoints (17, 3) turned from the landmark crop's axes into the camera's.

    The landmark model sees a crop centred on the hips, so its 3D axes are those of a camera looking along the ray
    through the hip centre, not along the optical axis; for a person off the image centre that differs by the
    ray's angle (about 18 degrees at the edge of a 37-degree view). The minimal rotation taking the optical axis
    onto that ray undoes it.

    Args:
        world17: (17, 3) metres, camera-like axes (x right, y down, z away), e.g. ``coco17_world``.
        hip_uv: (2,) the hip centre in pixels; K: (3, 3) camera intrinsics.
    """
    from scipy.spatial.transform import Rotation

    ray = np.linalg.solve(np.asarray(K, np.float64), np.array([hip_uv[0], hip_uv[1], 1.0]))
    ray /= np.linalg.norm(ray)
    axis = np.cross([0.0, 0.0, 1.0], ray)  # |axis| = sin, ray_z = cos of the angle between the two
    rot = Rotation.from_rotvec(axis / max(np.linalg.norm(axis), 1e-300) * np.arctan2(np.linalg.norm(axis), ray[2]))
    return np.asarray(world17, np.float64) @ rot.as_matrix().T


def world33_to_coco17(world33) -> np.ndarray:
    """(33, 3) MediaPipe world landmarks -> (17, 3) COCO-17 order, relative to the mid-hip."""
    w = np.asarray(world33, np.float64)[list(MEDIAPIPE33_TO_COCO17)]
    return w - w[11:13].mean(0)


def detected_world(doc, index: int) -> np.ndarray | None:
    """The world keypoints (17, 3) of person ``index`` of a parsed ``keypoints.json`` (``people_json``), or None
    when ``doc`` is another keypoint file or holds no usable world landmarks for that person."""
    if not isinstance(doc, dict) or doc.get("format") != "mediapipe" or not isinstance(doc.get("detections"), list):
        return None
    if not 0 <= index < len(doc["detections"]) or not isinstance(doc["detections"][index], dict):
        return None
    try:
        world = np.asarray(doc["detections"][index].get("world_landmarks", []), dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if world.shape != (33, 3) or not np.isfinite(world).all():
        return None
    return world33_to_coco17(world)


def body25(person) -> np.ndarray:
    """(25, 3) u, v, confidence in OpenPose BODY_25 order (missing joints 0, 0, 0)."""
    conf = keypoint_confidence(person)
    out = np.zeros((len(BODY25_NAMES), 3))
    for k, src in enumerate(MEDIAPIPE33_TO_BODY25):
        if src:
            out[k, :2] = person.landmarks[list(src), :2].mean(0)
            out[k, 2] = conf[list(src)].min()
    return out


def missing_parts(person) -> list[str]:
    """Body parts the image border cuts off (or the model finds absent), e.g. ``["left leg", "feet"]``."""
    missing = ~_inside(person) | (person.landmarks[:, 4] < MIN_PRESENCE)
    return [part for part, idx in PARTS.items() if missing[list(idx)].any()]


def _r(x: float, nd: int = 5) -> float:
    return round(float(x), nd)


def people_json(people: list, width: int, height: int, mask_names: list[str] | None = None) -> dict:
    """The ``keypoints.json`` object (MediaPipe layout, normalised to [0, 1] of the image edges)."""
    landmarks, meta = [], []
    for k, p in enumerate(people):
        lm = p.landmarks
        conf = keypoint_confidence(p)  # 0 outside the image: readers must not fit extrapolated points
        landmarks.append([{"x": _r((u + 0.5) / width), "y": _r((v + 0.5) / height), "z": _r(z / width),
                           "visibility": _r(c, 4), "model_visibility": _r(vis, 4), "presence": _r(pres, 4)}
                          for (u, v, z, vis, pres), c in zip(lm, conf, strict=True)])
        meta.append({"score": _r(p.score, 4), "second_look": _r(p.second_look, 4), "presence": _r(p.presence, 4),
                     "confidence": _r(confidence(p), 4),
                     "box": [_r(b, 1) for b in p.box], "mask_area_px": p.area(),
                     "cut_off": missing_parts(p),
                     "world_landmarks": [[_r(c, 4) for c in xyz] for xyz in p.world],
                     **({"mask": mask_names[k]} if mask_names else {})})
    return {"format": "mediapipe", "layout": list(MEDIAPIPE33_NAMES), "image_width": int(width),
            "image_height": int(height), "normalized": True, "landmarks": landmarks, "detections": meta}


def openpose_json(people: list) -> dict:
    return {"version": 1.3, "people": [{"pose_keypoints_2d": [_r(c, 2) for c in body25(p).ravel()]}
                                       for p in people]}


def coco_json(people: list) -> list[dict]:
    out = []
    for p in people:
        kp = coco17(p)
        x0, y0, x1, y1 = p.box
        out.append({"keypoints": [_r(c, 2) for c in kp.ravel()], "score": _r(p.score, 4),
                    "bbox": [_r(x0, 1), _r(y0, 1), _r(x1 - x0, 1), _r(y1 - y0, 1)], "category_id": 1})
    return out


_COLOURS = ((230, 57, 70), (42, 157, 143), (244, 162, 97), (69, 123, 157), (155, 93, 229), (233, 196, 106))


def draw_overlay(image: np.ndarray, people: list) -> np.ndarray:
    """The image with each person's mask tinted and COCO-17 skeleton drawn (uint8 RGB)."""
    import cv2

    out = image.astype(np.float32).copy()
    for k, p in enumerate(people):
        col = np.array(_COLOURS[k % len(_COLOURS)], np.float32)
        m = p.binary_mask()
        out[m] = 0.6 * out[m] + 0.4 * col
    out = np.clip(out, 0, 255).astype(np.uint8)
    thick = max(1, round(max(image.shape[:2]) / 300))
    for k, p in enumerate(people):
        col = tuple(int(c) for c in _COLOURS[k % len(_COLOURS)])
        kp = coco17(p)
        for a, b in COCO17_EDGES:
            if kp[a, 2] > 0.3 and kp[b, 2] > 0.3:
                cv2.line(out, tuple(int(round(c)) for c in kp[a, :2]), tuple(int(round(c)) for c in kp[b, :2]),
                         (255, 255, 255), thick + 1, cv2.LINE_AA)
                cv2.line(out, tuple(int(round(c)) for c in kp[a, :2]), tuple(int(round(c)) for c in kp[b, :2]),
                         col, thick, cv2.LINE_AA)
        for u, v, c in kp:
            if c > 0.3:
                cv2.circle(out, (int(round(u)), int(round(v))), thick + 1, col, -1, cv2.LINE_AA)
        x0, y0 = int(p.box[0]), int(p.box[1])
        cv2.putText(out, str(k), (max(0, x0), max(12, y0)), cv2.FONT_HERSHEY_SIMPLEX, 0.4 * thick + 0.2, col,
                    thick, cv2.LINE_AA)
    return out


def write_detections(out_dir: str | Path, image: np.ndarray, people: list, overlay: bool = True) -> dict[str, Path]:
    """Write every file of ``mgt detect`` into ``out_dir`` (each atomically). Returns {kind: path}."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    h, w = image.shape[:2]
    files: dict[str, Path] = {}
    names = [f"mask_{k}.png" for k in range(len(people))]
    for old in out_dir.glob("mask_*.png"):  # an earlier run that found more people
        if old.name not in names and old.stem[5:].isdigit():
            old.unlink()
    for k, p in enumerate(people):
        files[f"mask {k}"] = write_image(out_dir / names[k], p.binary_mask().astype(np.uint8) * 255, rgb=False)

    def dump(name: str, obj) -> Path:
        text = json.dumps(obj, indent=1) + "\n"
        return atomic_write(out_dir / name, lambda tmp: Path(tmp).write_text(text))

    files["keypoints"] = dump("keypoints.json", people_json(people, w, h, names))
    files["openpose"] = dump("keypoints_openpose.json", openpose_json(people))
    files["coco"] = dump("keypoints_coco.json", coco_json(people))
    if overlay:
        files["overlay"] = write_image(out_dir / "overlay.png", draw_overlay(image, people))
    return files
