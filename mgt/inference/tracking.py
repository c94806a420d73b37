"""Keeping the identity of people through a video: association of per-frame detections to tracks.

Each track carries a box ``[u0, v0, u1, v1]`` with a constant-velocity model (centre and size), the last COCO-17
keypoints (moved by the same velocity) and an appearance: a normalised hue-saturation histogram of the pixels
under the person's mask, updated slowly. Per frame the cost of giving detection ``j`` to track ``i`` is

    w_box * (1 - IoU(predicted box_i, box_j))
  + w_keypoints * min(1, mean |predicted keypoint - keypoint| / predicted box diagonal)   (joints seen in both)
  + w_appearance * Bhattacharyya distance of the histograms                               (in [0, 1])

and the assignment minimising the total cost is taken (Hungarian, ``scipy.optimize.linear_sum_assignment``); pairs
costing more than ``max_cost`` are not matched. A track without a detection is kept alive, coasting on its
velocity, for ``max_missed`` frames (a short occlusion), and a detection without a track starts a new one. When two
people cross, their boxes overlap, but the predicted boxes (they keep moving) and the appearance tell them apart.

``Tracker.update`` works on plain arrays (``Detection``); ``person_detection`` makes one from a
``mgt.detect.detector.Person`` and its frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Detection", "Track", "Tracker", "colour_histogram", "containment_matrix", "iou_matrix",
           "person_detection"]

HIST_BINS = (12, 6)  # hue x saturation bins of the appearance histogram
MIN_ASPECT = 0.5  # person_detection's boxes are at least this wide for their height


def colour_histogram(image: np.ndarray, mask: np.ndarray, bins: tuple[int, int] = HIST_BINS) -> np.ndarray | None:
    """Normalised hue-saturation histogram (prod(bins),) float64 of the (H, W, 3) uint8 RGB ``image`` under the
    (H, W) bool ``mask``; None when the mask is empty."""
    import cv2

    image, mask = np.asarray(image), np.asarray(mask, dtype=bool)
    if image.ndim != 3 or image.shape[2] != 3 or mask.shape != image.shape[:2]:
        raise ValueError(f"colour_histogram: expected an (H, W, 3) image and an (H, W) mask, got {image.shape} and "
                         f"{mask.shape}")
    if not mask.any():
        return None
    hsv = cv2.cvtColor(np.ascontiguousarray(image, dtype=np.uint8), cv2.COLOR_RGB2HSV)
    h = cv2.calcHist([hsv], [0, 1], mask.astype(np.uint8), list(bins), [0, 180, 0, 256]).ravel().astype(np.float64)
    return h / max(h.sum(), 1e-12)


@dataclass
class Detection:
    """One person in one frame: ``box`` (4,) [u0, v0, u1, v1] pixels; ``keypoints`` optional (17, 3) u, v, confidence;
    ``hist`` optional appearance histogram (``colour_histogram``); ``payload``: anything (e.g. the ``Person``)."""

    box: np.ndarray
    keypoints: np.ndarray | None = None
    hist: np.ndarray | None = None
    payload: object = None

    def __post_init__(self):
        self.box = np.asarray(self.box, dtype=np.float64).reshape(4)
        if not np.isfinite(self.box).all() or self.box[2] < self.box[0] or self.box[3] < self.box[1]:
            raise ValueError(f"Detection: box must be finite [u0, v0, u1, v1] with u1 >= u0, v1 >= v0, got {self.box}")
        if self.keypoints is not None:
            self.keypoints = np.asarray(self.keypoints, dtype=np.float64)
            if self.keypoints.ndim != 2 or self.keypoints.shape[1] != 3:
                raise ValueError(f"Detection: keypoints must be (K, 3), got {self.keypoints.shape}")


@dataclass
class Track:
    """A tracked person: ``id`` (stable), state of the constant-velocity model, appearance, bookkeeping."""

    id: int
    box: np.ndarray  # (4,) last estimate
    velocity: np.ndarray  # (4,) box change per frame
    keypoints: np.ndarray | None
    hist: np.ndarray | None
    missed: int = 0  # frames since the last matched detection
    hits: int = 1  # matched detections so far
    last: Detection | None = field(default=None, repr=False)

    def predicted_box(self, frames: int = 1) -> np.ndarray:
        return self.box + frames * self.velocity

    def predicted_keypoints(self, frames: int = 1) -> np.ndarray | None:
        if self.keypoints is None:
            return None
        centre_v = 0.5 * (self.velocity[:2] + self.velocity[2:])
        kp = self.keypoints.copy()
        kp[:, :2] += frames * centre_v
        return kp


def _area(x: np.ndarray) -> np.ndarray:
    return np.prod(np.clip(x[:, 2:] - x[:, :2], 0, None), axis=-1)


def _intersection(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    return np.prod(np.clip(hi - lo, 0, None), axis=-1)


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) IoU of boxes (N, 4) and (M, 4)."""
    inter = _intersection(a, b)
    union = _area(a)[:, None] + _area(b)[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def containment_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) intersection over the smaller box's area: 1 when one box holds the other."""
    inter = _intersection(a, b)
    small = np.minimum(_area(a)[:, None], _area(b)[None, :])
    return np.where(small > 0, inter / np.maximum(small, 1e-12), 0.0)


def _keypoint_cost(pred: np.ndarray | None, box: np.ndarray, kp: np.ndarray | None, min_conf: float) -> float:
    """Mean distance of the joints seen in both, over the predicted box's diagonal, capped at 1 (0.5 when nothing
    can be compared: no evidence either way)."""
    if pred is None or kp is None or pred.shape != kp.shape:
        return 0.5
    seen = (pred[:, 2] >= min_conf) & (kp[:, 2] >= min_conf)
    if seen.sum() < 2:
        return 0.5
    diag = max(float(np.hypot(box[2] - box[0], box[3] - box[1])), 1.0)
    return min(1.0, float(np.linalg.norm(pred[seen, :2] - kp[seen, :2], axis=1).mean()) / diag)


def _hist_distance(a: np.ndarray | None, b: np.ndarray | None) -> float:
    """Bhattacharyya (Hellinger) distance in [0, 1] of two normalised histograms (0.5 when one is missing)."""
    if a is None or b is None:
        return 0.5
    return float(np.sqrt(max(0.0, 1.0 - float(np.sqrt(a * b).sum()))))


class Tracker:
    """Multi-person tracker (see the module docstring). ``update`` once per frame, frames in order.

    Args:
        w_box, w_keypoints, w_appearance: weights of the three costs (each in [0, 1] before weighting).
        max_cost: pairs above this total cost are never matched (a new track instead).
        max_missed: frames a track stays alive without a detection (coasting at constant velocity).
        velocity_smoothing: weight of the newest velocity measurement (exponential average).
        appearance_rate: weight of the newest histogram in the track's appearance.
        min_confidence: keypoints below this are not compared.
    """

    def __init__(self, w_box: float = 1.0, w_keypoints: float = 1.0, w_appearance: float = 1.0, max_cost: float = 1.6,
                 max_missed: int = 12, velocity_smoothing: float = 0.5, appearance_rate: float = 0.1,
                 min_confidence: float = 0.3):
        for name, v in (("w_box", w_box), ("w_keypoints", w_keypoints), ("w_appearance", w_appearance),
                        ("max_cost", max_cost)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: expected a finite value >= 0, got {v}")
        if int(max_missed) < 0:
            raise ValueError(f"max_missed: expected >= 0, got {max_missed}")
        for name, v in (("velocity_smoothing", velocity_smoothing), ("appearance_rate", appearance_rate)):
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name}: expected a value in [0, 1], got {v}")
        self.w = (float(w_box), float(w_keypoints), float(w_appearance))
        self.max_cost, self.max_missed = float(max_cost), int(max_missed)
        self.vel_rate, self.app_rate, self.min_conf = float(velocity_smoothing), float(appearance_rate), min_confidence
        self.tracks: list[Track] = []
        self.next_id = 0
        self.frame = -1

    def cost_matrix(self, detections: list[Detection]) -> np.ndarray:
        """(tracks, detections) association costs for the next frame."""
        if not self.tracks or not detections:
            return np.zeros((len(self.tracks), len(detections)))
        pred = np.stack([t.predicted_box(t.missed + 1) for t in self.tracks])
        boxes = np.stack([d.box for d in detections])
        cost = self.w[0] * (1.0 - iou_matrix(pred, boxes))
        for i, t in enumerate(self.tracks):
            kp_pred = t.predicted_keypoints(t.missed + 1)
            for j, d in enumerate(detections):
                cost[i, j] += self.w[1] * _keypoint_cost(kp_pred, pred[i], d.keypoints, self.min_conf)
                cost[i, j] += self.w[2] * _hist_distance(t.hist, d.hist)
        return cost

    def update(self, detections: list[Detection]) -> list[int]:
        """Associate this frame's detections; returns each detection's track id (new tracks get new ids)."""
        from scipy.optimize import linear_sum_assignment

        self.frame += 1
        cost = self.cost_matrix(detections)
        ids = [-1] * len(detections)
        matched_tracks = set()
        if cost.size:
            rows, cols = linear_sum_assignment(cost)
            for i, j in zip(rows, cols, strict=True):
                if cost[i, j] <= self.max_cost:
                    self._match(self.tracks[i], detections[j])
                    ids[j] = self.tracks[i].id
                    matched_tracks.add(i)
        for i, t in enumerate(self.tracks):
            if i not in matched_tracks:
                t.missed += 1
        self.tracks = [t for t in self.tracks if t.missed <= self.max_missed]
        for j, d in enumerate(detections):
            if ids[j] < 0:
                t = Track(self.next_id, d.box.copy(), np.zeros(4), d.keypoints, d.hist, last=d)
                self.next_id += 1
                self.tracks.append(t)
                ids[j] = t.id
        return ids

    def update_known(self, track_id: int, detection: Detection) -> bool:
        """A frame where ``detection`` is known to be track ``track_id`` (e.g. followed by the detector's own ROI
        tracking) and nobody else was looked for: that track is matched, the others go unseen. False (nothing
        changed) when the track is not alive."""
        track = self.track(track_id)
        if track is None:
            return False
        self.frame += 1
        self._match(track, detection)
        for t in self.tracks:
            if t is not track:
                t.missed += 1
        self.tracks = [t for t in self.tracks if t.missed <= self.max_missed]
        return True

    def _match(self, t: Track, d: Detection) -> None:
        gap = t.missed + 1
        measured = (d.box - t.box) / gap
        t.velocity = measured if t.hits == 1 else (1 - self.vel_rate) * t.velocity + self.vel_rate * measured
        t.box = d.box.copy()
        if d.keypoints is not None:
            t.keypoints = d.keypoints.copy()
        if d.hist is not None:
            t.hist = d.hist.copy() if t.hist is None else (1 - self.app_rate) * t.hist + self.app_rate * d.hist
        t.missed, t.hits, t.last = 0, t.hits + 1, d

    def track(self, track_id: int) -> Track | None:
        """The live track of this id, or None (lost)."""
        return next((t for t in self.tracks if t.id == track_id), None)


def person_detection(person, image: np.ndarray) -> Detection:
    """A ``Detection`` of a ``mgt.detect.detector.Person`` in its (H, W, 3) uint8 frame: the box of its confident
    landmarks (the detector's box when too few), its COCO-17 keypoints and its mask's colour histogram."""
    from mgt.detect.formats import fit_keypoints

    kp = fit_keypoints(person)
    ok = kp[:, 2] >= 0.3
    if ok.sum() >= 3:
        box = np.r_[kp[ok, :2].min(0), kp[ok, :2].max(0)]
    else:
        box = np.asarray(person.box, dtype=np.float64)
    # at least MIN_ASPECT wide for its height (about the centre): a walker's limbs swing the keypoints' width (a
    # profile view is a thin box one frame and a wide one the next), which would make the IoU jump
    half = 0.5 * max(box[2] - box[0], MIN_ASPECT * (box[3] - box[1]))
    c = 0.5 * (box[0] + box[2])
    box = np.array([c - half, box[1], c + half, box[3]])
    mask = person.binary_mask()
    return Detection(box=box, keypoints=kp, hist=colour_histogram(image, mask), payload=person)
