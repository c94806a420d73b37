"""2D body keypoints from common detectors, converted to one joint set: COCO-17 (formats in ``docs/keypoints.md``).

Every reader returns keypoints as a float64 array of shape (17, 3): pixel coordinates ``u`` (column) and ``v`` (row)
in the image, with pixel centres at integer coordinates (as ``mgt.render.camera``), and a confidence in [0, 1]
(0 = missing). The joints are in ``COCO17_NAMES`` order; "left" is the person's left.

Accepted inputs (auto-detected, or forced with ``fmt``):

* ``"openpose"``: OpenPose JSON ``{"people": [{"pose_keypoints_2d": [x, y, c, ...]}, ...]}`` with BODY_25 (75
  values) or the older COCO-18 layout (54 values); missing joints are ``0, 0, 0``.
* ``"coco"``: COCO-format person annotations or detector results: a list of annotations, a dict with
  ``"annotations"``, or one annotation; each has ``"keypoints"`` ``[x, y, v] * 17`` (flat or nested) and optional
  ``"score"`` / ``"bbox"`` / ``"image_id"``. Third values that are all 0, 1 or 2 are COCO visibility flags
  (0 -> confidence 0, 1 or 2 -> 1); otherwise they are detector scores, clipped to [0, 1].
* ``"mediapipe"``: MediaPipe Pose (BlazePose, 33 landmarks): a list of 33 ``{"x", "y", "z"?, "visibility"?,
  "presence"?}`` objects, a list of such lists (several people), or a dict with ``"landmarks"`` /
  ``"pose_landmarks"`` (either of the above, or ``{"landmark": [...]}``). Coordinates are normalised to [0, 1] of
  the image width / height (MediaPipe's output; the image size is needed: ``image_size`` or the dict keys
  ``"image_width"`` / ``"image_height"``) unless the dict says ``"normalized": false`` (pixel coordinates).
  Confidence = ``visibility``, else ``presence``, else 1.

Several people: ``person_index`` picks one; by default the person whose confident keypoints (confidence >=
``MIN_CONFIDENCE``) span the largest bounding box. Videos: JSON Lines, one of the above objects per frame
(``read_keypoints_sequence``); without ``person_index`` the first frame takes the largest person and later frames
the person whose box overlaps the previous frame's choice most.

Errors are ``ValueError`` (``FileNotFoundError`` for a missing file) naming the file, and the frame for videos.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from mgt.keypoint_layouts import (  # the layouts live in a torch-free leaf; re-exported here
    BODY25_NAMES,
    BODY25_TO_COCO17,
    COCO17_EDGES,
    COCO17_FLIP,
    COCO17_NAMES,
    MEDIAPIPE33_NAMES,
    MEDIAPIPE33_TO_COCO17,
    N_KEYPOINTS,
    OPENPOSE_COCO18_NAMES,
    OPENPOSE_COCO18_TO_COCO17,
)
from mgt.schemas import parse_json

FORMATS = ("openpose", "coco", "mediapipe")
MIN_CONFIDENCE = 0.1  # keypoints below this do not count for person selection (the fit weighs by confidence)
_NORMALISED_LIMIT = 3.0  # |normalised coordinate| beyond this: the file is probably in pixels


log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------- helpers
class BadPerson:
    """A person of a keypoint file whose values are invalid: kept in place (indices stay those of the file) and
    skipped with a warning unless it is the person asked for."""

    def __init__(self, message: str):
        self.message = message


def _check_finite(kp: np.ndarray, name: str) -> np.ndarray:
    if not np.isfinite(kp).all():
        raise ValueError(f"{name}: keypoints contain NaN or inf")
    return kp


def _numbers(values, name: str) -> np.ndarray:
    if isinstance(values, (str, bytes, dict)) or values is None:
        raise ValueError(f"{name}: expected a list of numbers, got {type(values).__name__}")
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a list of numbers ({exc})") from exc
    return arr


def check_keypoints(keypoints, name: str = "keypoints") -> np.ndarray:
    """Validate one person's COCO-17 keypoints: (17, 3) finite, confidences in [0, 1]; returns a float64 copy."""
    kp = _numbers(keypoints, name)
    if kp.shape != (N_KEYPOINTS, 3):
        raise ValueError(f"{name}: expected COCO-17 keypoints of shape ({N_KEYPOINTS}, 3), got {kp.shape}")
    _check_finite(kp, name)
    if (kp[:, 2] < 0).any() or (kp[:, 2] > 1).any():
        raise ValueError(f"{name}: confidences must be in [0, 1], got {kp[:, 2].min():.3g}..{kp[:, 2].max():.3g}")
    return kp.copy()


def keypoint_bbox(keypoints, min_confidence: float = MIN_CONFIDENCE) -> tuple[float, float, float, float] | None:
    """Bounding box (u0, v0, u1, v1) of the keypoints with confidence >= ``min_confidence``; None if fewer than one."""
    kp = np.asarray(keypoints, dtype=np.float64)
    ok = kp[:, 2] >= min_confidence
    if not ok.any():
        return None
    uv = kp[ok, :2]
    return float(uv[:, 0].min()), float(uv[:, 1].min()), float(uv[:, 0].max()), float(uv[:, 1].max())


def _area(box) -> float:
    return 0.0 if box is None else max(box[2] - box[0], 0.0) * max(box[3] - box[1], 0.0)


def _iou(a, b) -> float:
    if a is None or b is None:
        return 0.0
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    inter = max(w, 0.0) * max(h, 0.0)
    union = _area(a) + _area(b) - inter
    return inter / union if union > 0 else 0.0


def json_key(value) -> str:
    """A hashable, printable key of any JSON value (e.g. a COCO ``image_id`` that is a list)."""
    return json.dumps(value, sort_keys=True)


def _remap(src: np.ndarray, mapping: tuple[int, ...]) -> np.ndarray:
    return src[list(mapping)].copy()


# ---------------------------------------------------------------------------------------------- formats
def detect_format(obj) -> str:
    """The keypoint format of a parsed JSON value: one of ``FORMATS`` (ValueError if none fits)."""
    if isinstance(obj, dict):
        if "people" in obj:
            return "openpose"
        if "annotations" in obj or "keypoints" in obj:
            return "coco"
        if any(k in obj for k in ("landmarks", "pose_landmarks", "landmark")):
            return "mediapipe"
        raise ValueError(f"unknown keypoint format: a JSON object with keys {sorted(obj)[:8]} (expected 'people' "
                         "(OpenPose), 'annotations' / 'keypoints' (COCO) or 'landmarks' / 'pose_landmarks' "
                         "(MediaPipe))")
    if isinstance(obj, list):
        if not obj:
            raise ValueError("no people (an empty list)")
        first = obj[0]
        if isinstance(first, dict) and "keypoints" in first:
            return "coco"
        if isinstance(first, dict) and "x" in first and "y" in first:
            return "mediapipe"
        if isinstance(first, list) and first and isinstance(first[0], dict) and "x" in first[0]:
            return "mediapipe"
        if isinstance(first, dict) and ("landmarks" in first or "landmark" in first):
            return "mediapipe"
        raise ValueError(f"unknown keypoint format: a list of {type(first).__name__} (expected COCO annotations or "
                         "MediaPipe landmarks)")
    raise ValueError(f"unknown keypoint format: expected a JSON object or list, got {type(obj).__name__}")


def _openpose_people(obj: dict, name: str) -> list[np.ndarray]:
    people = obj.get("people")
    if not isinstance(people, list):
        raise ValueError(f"{name}: 'people' must be a list, got {type(people).__name__}")
    out = []
    for i, person in enumerate(people):
        pname = f"{name}: people[{i}]"
        try:
            kp = _openpose_person(person, pname)
        except ValueError as exc:
            kp = BadPerson(str(exc))
        if kp is not None:
            out.append(kp)
    return out


def _openpose_person(person, pname: str) -> np.ndarray | None:
    if not isinstance(person, dict):
        raise ValueError(f"{pname}: expected an object, got {type(person).__name__}")
    key = "pose_keypoints_2d" if "pose_keypoints_2d" in person else "pose_keypoints"
    if key not in person:
        raise ValueError(f"{pname}: no 'pose_keypoints_2d'")
    flat = _numbers(person[key], f"{pname}: {key}").ravel()
    if flat.size == 3 * len(BODY25_NAMES):
        mapping = BODY25_TO_COCO17
    elif flat.size == 3 * len(OPENPOSE_COCO18_NAMES):
        mapping = OPENPOSE_COCO18_TO_COCO17
    elif flat.size == 0:
        return None  # OpenPose writes empty lists for people without body keypoints (e.g. face-only runs)
    else:
        raise ValueError(f"{pname}: {key} has {flat.size} values; expected 75 (BODY_25) or 54 (COCO-18)")
    kp = _remap(_check_finite(flat.reshape(-1, 3), pname), mapping)
    kp[:, 2] = np.clip(kp[:, 2], 0.0, 1.0)
    kp[kp[:, 2] <= 0, :] = 0.0  # OpenPose: (0, 0, 0) = not detected
    return kp


def _coco_people(obj, name: str) -> list[np.ndarray]:
    if isinstance(obj, dict):
        anns = obj["annotations"] if "annotations" in obj else [obj]
    else:
        anns = obj
    if not isinstance(anns, list):
        raise ValueError(f"{name}: 'annotations' must be a list, got {type(anns).__name__}")
    ids = {json_key(a.get("image_id")) for a in anns if isinstance(a, dict) and "image_id" in a}
    if len(ids) > 1:
        raise ValueError(f"{name}: annotations of {len(ids)} images (image_id {sorted(map(str, ids))[:5]}...); keep "
                         "only the annotations of the image to fit")
    out = []
    for i, ann in enumerate(anns):
        try:
            out.append(_coco_person(ann, f"{name}: annotation {i}"))
        except ValueError as exc:
            out.append(BadPerson(str(exc)))
    return out


def _coco_person(ann, aname: str) -> np.ndarray:
    if not isinstance(ann, dict) or "keypoints" not in ann:
        raise ValueError(f"{aname}: expected an object with 'keypoints'")
    kp = _numbers(ann["keypoints"], f"{aname}: keypoints")
    if kp.size != 3 * N_KEYPOINTS:
        raise ValueError(f"{aname}: 'keypoints' has {kp.size} values, expected 51 ([x, y, v] * 17)")
    kp = _check_finite(kp.reshape(N_KEYPOINTS, 3).copy(), aname)
    third = kp[:, 2]
    if np.isin(third, (0.0, 1.0, 2.0)).all():  # visibility flags
        kp[:, 2] = (third > 0).astype(np.float64)
    else:  # detector scores
        kp[:, 2] = np.clip(third, 0.0, 1.0)
    if "score" in ann and not isinstance(ann["score"], (int, float)):
        raise ValueError(f"{aname}: 'score' must be a number, got {type(ann['score']).__name__}")
    return kp


def _landmark_list(value, name: str) -> list[list]:
    """MediaPipe value -> list of people, each a list of 33 landmark dicts."""
    if isinstance(value, dict) and "landmark" in value:
        value = value["landmark"]
    if not isinstance(value, list):
        raise ValueError(f"{name}: expected a list of landmarks, got {type(value).__name__}")
    if not value:
        return []
    if isinstance(value[0], dict) and "x" in value[0]:
        return [value]
    people = []
    for i, v in enumerate(value):
        if isinstance(v, dict) and "landmark" in v:
            v = v["landmark"]
        if isinstance(v, dict) and "landmarks" in v:
            v = v["landmarks"]
        if not isinstance(v, list):
            raise ValueError(f"{name}: person {i}: expected a list of 33 landmarks, got {type(v).__name__}")
        people.append(v)
    return people


def _mediapipe_people(obj, name: str, image_size: tuple[int, int] | None) -> list[np.ndarray]:
    normalized = True
    size = image_size
    if isinstance(obj, dict):
        normalized = obj.get("normalized", True)
        if not isinstance(normalized, bool):
            raise ValueError(f"{name}: 'normalized' must be true or false, got {normalized!r}")
        if "image_width" in obj or "image_height" in obj:
            try:
                file_size = (int(obj["image_width"]), int(obj["image_height"]))
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"{name}: 'image_width' and 'image_height' must both be integers") from exc
            if size is not None and tuple(size) != file_size:
                raise ValueError(f"{name}: image_width x image_height {file_size} does not match the image {size}")
            size = file_size
        key = next(k for k in ("pose_landmarks", "landmarks", "landmark") if k in obj)
        value = obj[key] if key != "landmark" else obj
    else:
        value = obj
    if normalized and size is None:
        raise ValueError(f"{name}: MediaPipe coordinates are normalised; the image size is needed (pass "
                         "image_size or add image_width / image_height to the file)")
    out = []
    for i, lms in enumerate(_landmark_list(value, name)):
        try:
            out.append(_mediapipe_person(lms, f"{name}: person {i}", normalized, size))
        except ValueError as exc:
            out.append(BadPerson(str(exc)))
    return out


def _mediapipe_person(lms, pname: str, normalized: bool, size) -> np.ndarray:
    if not isinstance(lms, list) or len(lms) != len(MEDIAPIPE33_NAMES):
        got = len(lms) if isinstance(lms, list) else type(lms).__name__
        raise ValueError(f"{pname}: {got} landmarks, expected 33 (MediaPipe Pose)")
    rows = []
    for j, lm in enumerate(lms):
        if not isinstance(lm, dict) or "x" not in lm or "y" not in lm:
            raise ValueError(f"{pname}: landmark {j} must be an object with 'x' and 'y'")
        conf = lm.get("visibility", lm.get("presence", 1.0))
        try:
            rows.append([float(lm["x"]), float(lm["y"]), float(conf)])
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{pname}: landmark {j} has non-numeric values") from exc
    src = _check_finite(np.asarray(rows), pname)
    if normalized:
        worst = src[np.unravel_index(np.abs(src[:, :2]).argmax(), src[:, :2].shape)]
        if np.abs(src[:, :2]).max() > _NORMALISED_LIMIT:
            raise ValueError(f"{pname}: a coordinate of {worst:.6g} is not normalised to [0, 1] (beyond "
                             f"+-{_NORMALISED_LIMIT:g}); for pixel coordinates add \"normalized\": false")
        w, h = size
        src[:, 0] = src[:, 0] * w - 0.5  # [0, 1] spans the image edges; pixel centres are at integers
        src[:, 1] = src[:, 1] * h - 0.5
    kp = _remap(src, MEDIAPIPE33_TO_COCO17)
    kp[:, 2] = np.clip(kp[:, 2], 0.0, 1.0)
    return kp


def parse_people(obj, fmt: str = "auto", image_size: tuple[int, int] | None = None,
                 name: str = "keypoints") -> tuple[str, list[np.ndarray]]:
    """All people of a parsed JSON value.

    Args:
        obj: the JSON value (dict or list) of one image.
        fmt: ``"auto"`` or one of ``FORMATS``.
        image_size: (width, height) in pixels; needed for normalised MediaPipe coordinates.
        name: how errors refer to the input.
    Returns:
        (format, list of (17, 3) float64 arrays), possibly empty.
    """
    if fmt == "auto":
        try:
            fmt = detect_format(obj)
        except ValueError as exc:
            raise ValueError(f"{name}: {exc}") from exc
    if fmt not in FORMATS:
        raise ValueError(f"fmt: expected 'auto' or one of {FORMATS}, got {fmt!r}")
    if image_size is not None:
        image_size = (int(image_size[0]), int(image_size[1]))
    try:
        if fmt == "openpose":
            if not isinstance(obj, dict):
                raise ValueError(f"{name}: OpenPose JSON must be an object with 'people'")
            return fmt, _openpose_people(obj, name)
        if fmt == "coco":
            return fmt, _coco_people(obj, name)
        return fmt, _mediapipe_people(obj, name, image_size)
    except (KeyError, StopIteration) as exc:
        raise ValueError(f"{name}: not valid {fmt} keypoints (missing {exc})") from exc


def select_person(people: list[np.ndarray], person_index: int | None = None, name: str = "keypoints",
                  previous_box=None) -> tuple[int, np.ndarray]:
    """Pick one person: ``person_index``, else the best overlap with ``previous_box``, else the largest box.

    Returns:
        (index into ``people``, (17, 3) keypoints).
    """
    if not people:
        raise ValueError(f"{name}: no person")
    if person_index is not None:
        if isinstance(person_index, bool) or not isinstance(person_index, (int, np.integer)):
            raise ValueError(f"person_index: expected an integer, got {person_index!r}")
        if not 0 <= int(person_index) < len(people):
            raise ValueError(f"{name}: person_index {person_index} out of range ({len(people)} people)")
        kp = people[int(person_index)]
        if isinstance(kp, BadPerson):
            raise ValueError(kp.message)
        if not (kp[:, 2] > 0).any():
            raise ValueError(f"{name}: person {person_index} has no keypoint with a confidence above 0")
        return int(person_index), kp
    bad = [p for p in people if isinstance(p, BadPerson)]
    for p in bad:
        log.warning("skipped a person with invalid keypoints: %s", p.message)
    if len(bad) == len(people):
        raise ValueError(bad[0].message)
    boxes = [None if isinstance(kp, BadPerson) else keypoint_bbox(kp) for kp in people]
    if all(b is None for b in boxes):
        raise ValueError(f"{name}: no person with a keypoint confidence >= {MIN_CONFIDENCE}")
    if previous_box is not None:
        overlaps = [_iou(b, previous_box) for b in boxes]
        if max(overlaps) > 0:
            i = int(np.argmax(overlaps))
            return i, people[i]
    i = int(np.argmax([_area(b) if b is not None else -1.0 for b in boxes]))
    return i, people[i]


# ---------------------------------------------------------------------------------------------- files
def load_keypoint_file(path: str | Path):
    """The parsed JSON value of a keypoint file (a clear error for a missing, empty or malformed file)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such keypoint file")
    text = path.read_bytes()
    if not text.strip():
        raise ValueError(f"{path}: empty file")
    return parse_json(text, str(path))


def read_keypoints(source, *, fmt: str = "auto", person_index: int | None = None,
                   image_size: tuple[int, int] | None = None, name: str | None = None) -> np.ndarray:
    """One person's COCO-17 keypoints (17, 3) from a keypoint JSON file, a parsed JSON value or a (17, 3) array.

    Args:
        source: path (.json), a dict / list as parsed from JSON, or an array of COCO-17 keypoints.
        fmt: ``"auto"`` (detect) or one of ``FORMATS``.
        person_index: which person when there are several (default: the largest).
        image_size: (width, height); needed for normalised MediaPipe landmarks.
        name: how errors refer to the input (default: the path).
    Returns:
        (17, 3) float64: u, v in pixels and a confidence in [0, 1].
    """
    if isinstance(source, np.ndarray):
        return check_keypoints(source, name or "keypoints")
    return read_person(source, fmt=fmt, person_index=person_index, image_size=image_size, name=name)[1]


def read_person(source, *, fmt: str = "auto", person_index: int | None = None,
                image_size: tuple[int, int] | None = None, name: str | None = None) -> tuple[int, np.ndarray]:
    """``read_keypoints`` of a file or parsed JSON value that also says which person it chose.

    Returns:
        (index of the person in the file, (17, 3) keypoints).
    """
    if isinstance(source, (str, Path)):
        path = Path(source)
        if path.suffix.lower() == ".jsonl":
            raise ValueError(f"{path}: a JSON Lines file holds a video; use read_keypoints_sequence")
        name = name or str(path)
        obj = load_keypoint_file(path)
    else:
        obj, name = source, name or "keypoints"
    _, people = parse_people(obj, fmt, image_size, name)
    index, kp = select_person(people, person_index, name)
    return index, check_keypoints(kp, name)


def read_keypoints_sequence(source, *, fmt: str = "auto", person_index: int | None = None,
                            image_size: tuple[int, int] | None = None, allow_missing: bool = False,
                            name: str | None = None) -> np.ndarray:
    """Keypoints of one person over a video: (T, 17, 3).

    Args:
        source: a JSON Lines file (one keypoint object per frame, in frame order; an optional ``"frame": k`` key is
            checked against the line's position), a list of parsed per-frame values, or a (T, 17, 3) array.
        fmt, person_index, image_size: as ``read_keypoints`` (``person_index`` applies to every frame).
        allow_missing: frames without a person get all-zero keypoints (confidence 0) instead of an error.
    Returns:
        (T, 17, 3) float64.
    """
    if isinstance(source, np.ndarray):
        arr = _numbers(source, name or "keypoints")
        if arr.ndim != 3 or arr.shape[1:] != (N_KEYPOINTS, 3) or len(arr) == 0:
            raise ValueError(f"{name or 'keypoints'}: expected shape (T, {N_KEYPOINTS}, 3), got {arr.shape}")
        return np.stack([check_keypoints(k, f"{name or 'keypoints'}: frame {t}") for t, k in enumerate(arr)])
    if isinstance(source, (str, Path)):
        path = Path(source)
        name = name or str(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such keypoint file")
        frames = []
        with path.open("rb") as fh:
            for line_no, line in enumerate(fh, start=1):
                if not line.strip():
                    continue
                frames.append(parse_json(line, f"{path}: line {line_no}"))
        if not frames:
            raise ValueError(f"{path}: empty file (expected one keypoint object per frame)")
    elif isinstance(source, (list, tuple)):
        frames, name = list(source), name or "keypoints"
        if not frames:
            raise ValueError(f"{name}: no frames")
    else:
        raise ValueError(f"{name or 'keypoints'}: expected a .jsonl path, a list of frames or a (T, 17, 3) array, "
                         f"got {type(source).__name__}")
    out, previous = [], None
    for t, obj in enumerate(frames):
        fname = f"{name}: frame {t}"
        if isinstance(obj, dict) and "frame" in obj:
            if obj["frame"] != t:
                raise ValueError(f"{fname}: has \"frame\": {obj['frame']!r}, expected {t} (frames must be in order)")
            obj = {k: v for k, v in obj.items() if k != "frame"}
        _, people = parse_people(obj, fmt, image_size, fname)
        try:
            _, kp = select_person(people, person_index, fname, previous_box=previous)
        except ValueError:
            if not allow_missing:
                raise
            out.append(np.zeros((N_KEYPOINTS, 3)))
            continue
        kp = check_keypoints(kp, fname)
        previous = keypoint_bbox(kp) or previous
        out.append(kp)
    arr = np.stack(out)
    if not (arr[..., 2] > 0).any():
        raise ValueError(f"{name}: no frame has a person")
    return arr


def keypoints_in_image(keypoints, width: int, height: int, margin: float = 0.5) -> float:
    """Fraction of the confident keypoints inside the image grown by ``margin`` of its size on each side."""
    kp = np.asarray(keypoints, dtype=np.float64)
    ok = kp[:, 2] >= MIN_CONFIDENCE
    if not ok.any():
        return 0.0
    u, v = kp[ok, 0], kp[ok, 1]
    inside = (u >= -margin * width) & (u <= (1 + margin) * width) & (v >= -margin * height) & \
        (v <= (1 + margin) * height)
    return float(inside.mean())


__all__ = [
    "BODY25_NAMES",
    "BODY25_TO_COCO17",
    "COCO17_EDGES",
    "COCO17_FLIP",
    "COCO17_NAMES",
    "FORMATS",
    "MEDIAPIPE33_NAMES",
    "MEDIAPIPE33_TO_COCO17",
    "MIN_CONFIDENCE",
    "N_KEYPOINTS",
    "OPENPOSE_COCO18_NAMES",
    "OPENPOSE_COCO18_TO_COCO17",
    "check_keypoints",
    "detect_format",
    "keypoint_bbox",
    "keypoints_in_image",
    "load_keypoint_file",
    "parse_people",
    "read_keypoints",
    "read_keypoints_sequence",
    "read_person",
    "select_person",
]
