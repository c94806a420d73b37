"""BlazePose pre- and post-processing as pure functions on arrays (no model, no I/O).

Coordinates: image pixels with pixel centres at integers (``u`` = column, ``v`` = row), as everywhere in mgt. A
region of interest (ROI) is a square of side ``size`` pixels centred at ``center`` and turned by ``rotation``
radians; a crop of it, ``n x n`` model pixels, maps a normalised crop coordinate ``q`` in [0, 1]^2 (0 and 1 are
the crop's edges) to the image point ``center + size * R(rotation) (q - 1/2)`` with
``R = [[cos, -sin], [sin, cos]]`` (image axes: x right, y down). Every model output goes back to the image through
that one map (``roi_to_image``) and its inverse warp (``roi_affine``).

Detector (``pose_detection.tflite``, 224 x 224 RGB in [-1, 1], the whole image letter-boxed): 2254 SSD anchors
(strides 8, 16, 32, 32, 32; two anchors a layer; fixed size), each with a box (x, y, w, h) and 4 keypoints (hip
centre, a point on the full-body circle, shoulder centre, a point on the upper-body circle) as offsets in model
pixels; scores are logits. Overlapping boxes are merged by weighted non-maximum suppression (IoU > 0.3).

Landmarks (``pose_landmark_full.tflite``, 256 x 256 RGB in [0, 1] of the ROI): 39 points x (x, y, z, visibility,
presence) in crop pixels (33 body landmarks + 6 auxiliary; 33 and 34 give the next frame's ROI), a pose-presence
logit, a 256 x 256 segmentation logit map, and 39 x 3 world landmarks (metres, origin between the hips).
The ROI of a person is centred on the hip centre, rotated so that the hip -> circle-point vector points up, and
has side 2.5 x the circle radius (MediaPipe's 1.25 x expansion of the 2 x radius square).
"""

from __future__ import annotations

import math

import numpy as np

DETECTOR_SIZE = 224
LANDMARK_SIZE = 256
N_ANCHORS = 2254
N_LANDMARKS = 33  # body landmarks (MediaPipe Pose); the model emits 39 (6 auxiliary)
ROI_EXPANSION = 1.25  # ROI side = 2 x radius x this
_STRIDES = (8, 16, 32, 32, 32)
_MIN_SCALE, _MAX_SCALE = 0.1484375, 0.75  # only the anchor count per location depends on these (fixed sizes)


def sigmoid(x: np.ndarray) -> np.ndarray:
    """Numerically safe logistic function (inputs clipped to +-100, as the model card's score clipping)."""
    return 1.0 / (1.0 + np.exp(-np.clip(np.asarray(x, np.float64), -100.0, 100.0)))


def ssd_anchors(input_size: int = DETECTOR_SIZE, strides: tuple[int, ...] = _STRIDES) -> np.ndarray:
    """Anchor centres of the pose detector, normalised to [0, 1], in the model's output order.

    Layers with the same stride share one feature map; each layer adds two anchors per location (its own scale
    and the interpolated one), all of size 1 x 1 (``fixed_anchor_size``), so only the centres matter.

    Returns:
        (N, 2) float64 (x, y); N = 2254 for the defaults.
    """
    centres = []
    layer = 0
    while layer < len(strides):
        stride = strides[layer]
        same = 0
        while layer + same < len(strides) and strides[layer + same] == stride:
            same += 1
        per_location = 2 * same
        side = math.ceil(input_size / stride)
        ys, xs = np.meshgrid((np.arange(side) + 0.5) / side, (np.arange(side) + 0.5) / side, indexing="ij")
        grid = np.stack([xs.ravel(), ys.ravel()], axis=1)
        centres.append(np.repeat(grid, per_location, axis=0))
        layer += same
    return np.concatenate(centres, axis=0)


def decode_detections(raw_boxes: np.ndarray, raw_scores: np.ndarray, anchors: np.ndarray,
                      input_size: int = DETECTOR_SIZE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw detector outputs -> boxes, keypoints and scores in normalised model coordinates.

    Args:
        raw_boxes: (N, 12) per anchor: x, y, w, h offsets then 4 keypoints (x, y), in model pixels.
        raw_scores: (N,) or (N, 1) logits.
        anchors: (N, 2) anchor centres (``ssd_anchors``).
    Returns:
        boxes (N, 4) [x_min, y_min, x_max, y_max], keypoints (N, 4, 2), scores (N,) in [0, 1].
    """
    raw_boxes = np.asarray(raw_boxes, np.float64).reshape(len(anchors), -1)
    scores = sigmoid(np.asarray(raw_scores).reshape(len(anchors)))
    centre = raw_boxes[:, 0:2] / input_size + anchors
    half = raw_boxes[:, 2:4] / input_size / 2.0
    boxes = np.concatenate([centre - half, centre + half], axis=1)
    kps = raw_boxes[:, 4:12].reshape(-1, 4, 2) / input_size + anchors[:, None, :]
    return boxes, kps, scores


def box_iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one box (4,) with many (M, 4), all [x_min, y_min, x_max, y_max]."""
    lo = np.maximum(box[:2], boxes[:, :2])
    hi = np.minimum(box[2:], boxes[:, 2:])
    inter = np.prod(np.clip(hi - lo, 0.0, None), axis=1)
    area = np.prod(np.clip(box[2:] - box[:2], 0.0, None))
    areas = np.prod(np.clip(boxes[:, 2:] - boxes[:, :2], 0.0, None), axis=1)
    union = area + areas - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def weighted_nms(boxes: np.ndarray, keypoints: np.ndarray, scores: np.ndarray, score_threshold: float = 0.5,
                 iou_threshold: float = 0.3) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Weighted non-maximum suppression: each kept detection is the score-weighted mean of its cluster.

    The best remaining box and every remaining box overlapping it by IoU > ``iou_threshold`` form a cluster; its
    box and keypoints are their score-weighted means and its score the best one's.

    Returns:
        [(box (4,), keypoints (K, 2), score)], best first.
    """
    keep = np.flatnonzero(scores >= score_threshold)
    order = keep[np.argsort(-scores[keep], kind="stable")]
    out = []
    while order.size:
        best = order[0]
        iou = box_iou(boxes[best], boxes[order])
        cluster = order[iou > iou_threshold]
        if cluster.size == 0:  # a degenerate box (zero area) still counts as itself
            cluster = order[:1]
        w = scores[cluster] / scores[cluster].sum()
        out.append(((w[:, None] * boxes[cluster]).sum(0), (w[:, None, None] * keypoints[cluster]).sum(0),
                    float(scores[best])))
        order = order[~np.isin(order, cluster)]
    return out


def roi_from_points(centre: np.ndarray, circle_point: np.ndarray,
                    expansion: float = ROI_EXPANSION) -> tuple[np.ndarray, float, float]:
    """The ROI of a person from two image points: the hip centre and a point on the full-body circle.

    Returns:
        (centre (2,), side in pixels, rotation in radians in [-pi, pi)): the hip -> circle vector points up in
        the crop.
    """
    centre = np.asarray(centre, np.float64)
    d = np.asarray(circle_point, np.float64) - centre
    size = 2.0 * float(np.hypot(*d)) * expansion
    rotation = math.pi / 2 - math.atan2(-d[1], d[0])
    rotation = (rotation + math.pi) % (2 * math.pi) - math.pi
    return centre, size, rotation


def letterbox_roi(width: int, height: int) -> tuple[np.ndarray, float, float]:
    """The ROI that holds the whole image, unrotated, padded to a square (the detector's input)."""
    return np.array([(width - 1) / 2.0, (height - 1) / 2.0]), float(max(width, height)), 0.0


def roi_to_image(q: np.ndarray, centre: np.ndarray, size: float, rotation: float) -> np.ndarray:
    """Normalised crop coordinates (..., 2) in [0, 1] -> image pixels (..., 2)."""
    c, s = math.cos(rotation), math.sin(rotation)
    r = np.array([[c, -s], [s, c]])
    return np.asarray(centre) + size * (np.asarray(q, np.float64) - 0.5) @ r.T


def roi_affine(centre: np.ndarray, size: float, rotation: float, n: int) -> np.ndarray:
    """2 x 3 affine taking crop pixel centres (0 .. n-1) to image pixel centres, for ``cv2.warpAffine``.

    Crop pixel ``j`` has normalised coordinate ``(j + 0.5) / n``; ``roi_to_image`` of that is the image point.
    Use it with ``cv2.WARP_INVERSE_MAP`` to cut the crop out of the image, and as it is to paste a crop-sized
    map (the segmentation) back into the image.
    """
    c, s = math.cos(rotation), math.sin(rotation)
    a = (size / n) * np.array([[c, -s], [s, c]])
    t = np.asarray(centre, np.float64) + a @ np.array([0.5, 0.5]) - 0.5 * size * np.array([c - s, s + c])
    return np.concatenate([a, t[:, None]], axis=1)


def decode_landmarks(raw: np.ndarray, centre: np.ndarray, size: float, rotation: float,
                     input_size: int = LANDMARK_SIZE) -> np.ndarray:
    """Landmark-model output -> image landmarks.

    Args:
        raw: (195,) or (39, 5): x, y, z in crop pixels, visibility and presence logits.
    Returns:
        (39, 5) float64: u, v (image pixels), z (pixels, same scale as u; smaller = nearer, hips ~0),
        visibility, presence (probabilities).
    """
    raw = np.asarray(raw, np.float64).reshape(-1, 5)
    out = np.empty_like(raw)
    out[:, :2] = roi_to_image(raw[:, :2] / input_size, centre, size, rotation)
    out[:, 2] = raw[:, 2] / input_size * size
    out[:, 3] = sigmoid(raw[:, 3])
    out[:, 4] = sigmoid(raw[:, 4])
    return out


def decode_world(raw: np.ndarray, rotation: float) -> np.ndarray:
    """World landmarks (117,) or (39, 3) -> (39, 3) metres, turned by the ROI's rotation about the camera axis.

    Axes as the image (x right, y down, z away from the camera), origin between the hips.
    """
    w = np.asarray(raw, np.float64).reshape(-1, 3).copy()
    c, s = math.cos(rotation), math.sin(rotation)
    x, y = w[:, 0].copy(), w[:, 1].copy()
    w[:, 0] = c * x - s * y
    w[:, 1] = s * x + c * y
    return w
