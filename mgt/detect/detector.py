"""Run BlazePose on an image: every person, their 33 landmarks, world landmarks and mask.

``PoseDetector`` holds the two LiteRT interpreters (built once, ~0.1 s); ``detect_people`` finds several people
with a single-person-per-pass loop: detect on the letter-boxed image, run the landmark model on each new
detection's ROI, paint the found people out (their masks, dilated, filled with grey) and detect again, until
nothing new appears or ``max_people`` are found; the landmark model's read of the whole image and the weaker
detections (down to ``CANDIDATE_SCORE``) join as candidates. With several, each is looked at again on a crop of its
own (``PoseDetector.second_look``). People come out credible ones first (``rank_people``, ``credible``: a sure
detection score, or one a second look confirmed), largest first among them, then the others surest first: a large
false positive in a crowd (score 0.51, never confirmed) must not outrank the person the photo is of, and a
frontal bystander must not outrank the photo's subject seen from the side; reads below ``MIN_CONFIDENCE`` are
dropped.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
from dataclasses import dataclass, field, replace

import numpy as np

from mgt.detect import blazepose as bp
from mgt.detect.models import model_path
from mgt.io import as_rgb_image

log = logging.getLogger(__name__)

MIN_DETECTION_SCORE = 0.5
MIN_PRESENCE = 0.5  # the landmark model's "a pose is in this ROI" probability
MASK_THRESHOLD = 0.5
# an upright whole-image read this sure of a pose (below MIN_PRESENCE) is taken where the only other reads are
# upside down (a chest-up view from behind: upright read at 0.31, the turned ROI's read upside down at 0.58)
WEAK_PRESENCE = 0.25
MIN_CONFIDENCE = 0.3  # score x presence below this: dropped (unless it is the only read, see ``rank_people``)
# sure reads (score x presence at least this) come first, largest first among them: the photo is of its largest
# sure person. Measured: real people read 0.62-0.97 (the detector's score varies more than their size does: a
# decoy 0.96 at half the size of the main person's 0.86), the press photo's crowd false positive 0.51
SURE_CONFIDENCE = 0.75
# a read ranks among the people by size when its confidence is at least this and its detector score is sure or a
# second look confirmed it (``credible``); and detections down to CANDIDATE_SCORE are kept as candidates beside the
# people found. Chosen on the decoy and crowd scenes (docs/experiments.md): the photo chain reconstructs the intended
# person on 40 / 40 decoy and 40 / 40 crowd scenes (37 and, read by the detector alone, 34 before)
CREDIBLE_CONFIDENCE = 0.5
CANDIDATE_SCORE = 0.25
# the second look (``PoseDetector.second_look``) when several people are found: the detector again on crops centred on
# each read, their ROI side times these; a detection confirms the read when its hip centre lies within this
# fraction of the ROI side. Measured on the decoy scenes (docs/experiments.md): the main person seen from the side
# read 0.53 / 0.55 on the whole image (below SURE_CONFIDENCE, behind a frontal decoy at a quarter of the size) and
# 0.91 / 0.88 on crops of their own
SECOND_LOOK_SCALES = (1.0, 1.5)
SECOND_LOOK_HIP = 0.1
COVER_THRESHOLD = 0.3  # a pixel this likely a found person's is theirs when looking for the next person
# The mirror check: the landmarks read from the mirrored image (mapped back) disagree with the direct ones when the
# median landmark lies further apart than this fraction of the person's landmark-box height (agreeing reads differ
# by 1-2 %, a left-right confusion by ~15 %, on the test renders).
MIRROR_DISAGREE = 0.06
# a mirrored read is the same person's when this much of the smaller of the two masks lies inside the other (a
# failed read may hold only part of the person)
MIRROR_SAME_PERSON = 0.5
# The detector's ROI sometimes comes turned round (rotation near 180 deg) for a standing person with raised arms, and
# the landmarks read from it are upside down; every such read on the 200 test and 400 training renders was wrong.
# A detection whose ROI is turned more than TURNED_ROI_DEG from upright and whose read has the head and shoulders
# below the hips is set aside: the other detections, the whole-image read and the mirror check then find the person,
# and the set-aside read is used only where none does (a photo turned upside down, a handstand).
TURNED_ROI_DEG = 90.0
# When nobody is found, the image is tried again inside a black border of these fractions of its longer side (each
# side): the detector keys on a face and a torso seen whole, and misses a person cut by the frame (waist-up,
# chest-up) whom it finds once the frame is no longer full of them. On 52 generated waist-up / chest-up crops:
# found 39 -> 48 (scripts/eval_robust.py; docs/experiments.md)
PAD_RETRIES = (0.25, 0.5)


def _mirror_permutation() -> np.ndarray:
    """(33,) index: landmark k of a mirrored image is landmark ``perm[k]`` of the original (left <-> right)."""
    perm = np.arange(bp.N_LANDMARKS)
    pairs = [(1, 4), (2, 5), (3, 6), (7, 8), (9, 10)] + [(k, k + 1) for k in range(11, 33, 2)]
    for a, b in pairs:
        perm[a], perm[b] = b, a
    return perm


MIRROR_33 = _mirror_permutation()


@dataclass
class Person:
    """One detected person (image pixels, pixel centres at integers).

    Attributes:
        landmarks: (33, 5) u, v, z (pixels; smaller z = nearer the camera, hips ~0), visibility, presence.
        world: (33, 3) metres, origin between the hips, axes as the image (x right, y down, z away).
        mask: (H, W) float32 person probability in [0, 1] (zero outside the ROI).
        score: detector score; presence: the landmark model's pose-presence probability.
        second_look: the detector's best score on crops centred on this person that confirms this read (0: not
            looked, or not confirmed; see ``PoseDetector.second_look``).
        mirror_gap: how far the mirrored image's read of this person lay from this one (median landmark distance
            over the taller read's height; None: no mirror check, or nobody there in the mirrored image).
        box: detector box [u_min, v_min, u_max, v_max] in pixels.
        roi: (centre (2,), side, rotation) the landmarks were read from.
    """

    landmarks: np.ndarray
    world: np.ndarray
    mask: np.ndarray
    score: float
    presence: float
    box: np.ndarray
    roi: tuple
    aux: np.ndarray = field(default=None, repr=False)  # (6, 5) auxiliary landmarks (33, 34: next ROI)
    second_look: float = 0.0  # the detector's score on crops centred on this read (``PoseDetector.second_look``)
    mirror_gap: float | None = None  # median landmark gap to the mirrored image's read / the read's height

    def binary_mask(self, threshold: float = MASK_THRESHOLD) -> np.ndarray:
        """(H, W) bool."""
        return self.mask >= threshold

    def area(self) -> int:
        return int(self.binary_mask().sum())

    def next_roi(self):
        """The ROI for the next video frame (from the auxiliary hip-centre and circle landmarks)."""
        return bp.roi_from_points(self.aux[0, :2], self.aux[1, :2])


def _points_box(points: np.ndarray) -> np.ndarray:
    """[u_min, v_min, u_max, v_max] of (N, >= 2) image points."""
    return np.concatenate([points[:, :2].min(0), points[:, :2].max(0)])


def _interpreter(path, threads: int):
    try:
        from ai_edge_litert.interpreter import Interpreter
    except ImportError as exc:  # a dependency of the project; only a broken install lacks it
        raise ImportError("the detector needs the LiteRT runtime: pip install ai-edge-litert") from exc
    # the runtime's C++ logger prints "INFO: Created TensorFlow Lite XNNPACK delegate for CPU." on the process's
    # stderr while the interpreter is built (TF_CPP_MIN_LOG_LEVEL is read too early to help); errors still
    # surface as Python exceptions
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            it = Interpreter(model_path=str(path), num_threads=max(1, int(threads)))
            it.allocate_tensors()
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    return it


class PoseDetector:
    """The BlazePose detector + landmark models (LiteRT), loaded once.

    Args:
        threads: interpreter threads (default 2).
        refine: landmark passes per person; the second re-crops on the first pass's own ROI (tighter than the
            detector's), as MediaPipe does between video frames.
        cache_dir: model cache root (see ``mgt.detect.models``); the files are fetched on first use.
    """

    def __init__(self, threads: int = 2, refine: int = 2, cache_dir=None):
        if int(refine) < 1:
            raise ValueError(f"refine: expected >= 1 landmark pass, got {refine}")
        self.refine = int(refine)
        self._det = _interpreter(model_path("pose_detection", cache_dir), threads)
        self._lm = _interpreter(model_path("pose_landmark_full", cache_dir), threads)
        self._anchors = bp.ssd_anchors()
        self._det_in = self._det.get_input_details()[0]["index"]
        outs = {tuple(d["shape"]): d["index"] for d in self._det.get_output_details()}
        self._det_boxes, self._det_scores = outs[(1, bp.N_ANCHORS, 12)], outs[(1, bp.N_ANCHORS, 1)]
        self._lm_in = self._lm.get_input_details()[0]["index"]
        outs = {tuple(d["shape"]): d["index"] for d in self._lm.get_output_details()}
        n = bp.LANDMARK_SIZE
        self._lm_points, self._lm_flag = outs[(1, 195)], outs[(1, 1)]
        self._lm_seg, self._lm_world = outs[(1, n, n, 1)], outs[(1, 117)]

    # ------------------------------------------------------------------------------------------ model passes
    @staticmethod
    def crop(image: np.ndarray, roi, n: int, replicate: bool = False) -> np.ndarray:
        """The ROI of ``image`` (H, W, 3) uint8 as an (n, n, 3) uint8 crop; outside the image black, or the edge
        pixels repeated (``replicate``: what the landmark model was trained with; the detector gets black)."""
        import cv2

        m = bp.roi_affine(*roi, n)
        border = cv2.BORDER_REPLICATE if replicate else cv2.BORDER_CONSTANT
        return cv2.warpAffine(image, m, (n, n), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=border,
                              borderValue=(0, 0, 0))

    def detections(self, image: np.ndarray, min_score: float = MIN_DETECTION_SCORE, roi=None):
        """Person detections on the whole (letter-boxed) image, or on the square ``roi`` (centre, side, rotation).

        Returns:
            [(box (4,) pixels, keypoints (4, 2) pixels (hip centre, full-body circle point, ...), score)], best first.
        """
        h, w = image.shape[:2]
        roi = bp.letterbox_roi(w, h) if roi is None else roi
        crop = self.crop(image, roi, bp.DETECTOR_SIZE)
        x = (crop.astype(np.float32) / 127.5 - 1.0)[None]
        self._det.set_tensor(self._det_in, x)
        self._det.invoke()
        boxes, kps, scores = bp.decode_detections(self._det.get_tensor(self._det_boxes)[0],
                                                  self._det.get_tensor(self._det_scores)[0], self._anchors)
        out = []
        for box, kp, score in bp.weighted_nms(boxes, kps, scores, score_threshold=min_score):
            corners = bp.roi_to_image(box.reshape(2, 2), *roi)
            out.append((corners.reshape(4), bp.roi_to_image(kp, *roi), score))
        return out

    def landmarks(self, image: np.ndarray, roi) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """One landmark pass on ``roi``.

        Returns:
            (landmarks (39, 5) image pixels, world (39, 3), mask (H, W) float32, presence probability).
        """
        import cv2

        h, w = image.shape[:2]
        n = bp.LANDMARK_SIZE
        crop = self.crop(image, roi, n, replicate=True)
        self._lm.set_tensor(self._lm_in, (crop.astype(np.float32) / 255.0)[None])
        self._lm.invoke()
        lms = bp.decode_landmarks(self._lm.get_tensor(self._lm_points)[0], *roi)
        world = bp.decode_world(self._lm.get_tensor(self._lm_world)[0], roi[2])
        presence = float(np.clip(self._lm.get_tensor(self._lm_flag).reshape(()), 0.0, 1.0))  # a probability already
        seg = bp.sigmoid(self._lm.get_tensor(self._lm_seg)[0, :, :, 0]).astype(np.float32)
        mask = cv2.warpAffine(seg, bp.roi_affine(*roi, n), (w, h), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return lms, world, mask, presence

    def second_look(self, image: np.ndarray, person: Person, scales=SECOND_LOOK_SCALES) -> float:
        """The detector's best score on upright square crops centred on ``person``'s ROI (its side times each of
        ``scales``) among the detections that confirm this read: their hip centre within ``SECOND_LOOK_HIP`` of the
        ROI side from the read's hips. A person seen from the side or far off in a wide shot scores low on the whole
        image and high on a crop of their own; a read that no detection on its own crop confirms gets 0."""
        centre, side, _ = person.roi
        hips = person.landmarks[23:25, :2].mean(0)
        best = 0.0
        for scale in scales:
            for _box, kps, score in self.detections(image, 0.1, roi=(np.asarray(centre, np.float64),
                                                                     float(side) * float(scale), 0.0)):
                if float(np.linalg.norm(kps[0] - hips)) <= SECOND_LOOK_HIP * float(side):
                    best = max(best, float(score))
        return best

    def person(self, image: np.ndarray, roi, score: float = 1.0, box=None,
               min_presence: float = MIN_PRESENCE) -> Person:
        """Landmarks, world landmarks and mask of the person in ``roi`` (``self.refine`` passes; a pass that finds
        no pose, presence < ``min_presence``, ends the refinement)."""
        for k in range(self.refine):
            lms, world, mask, presence = self.landmarks(image, roi)
            if presence < min_presence:
                break
            if k + 1 < self.refine:
                roi = bp.roi_from_points(lms[33, :2], lms[34, :2])
        if box is None:
            box = _points_box(lms[:bp.N_LANDMARKS])
        return Person(landmarks=lms[:bp.N_LANDMARKS], world=world[:bp.N_LANDMARKS], mask=mask, score=float(score),
                      presence=presence, box=np.asarray(box, np.float64), roi=roi, aux=lms[bp.N_LANDMARKS:])


def _paint_out(image: np.ndarray, people: list[Person]) -> np.ndarray:
    """The image with every found person replaced by grey (masks dilated by ~2 % of the image size)."""
    import cv2

    covered = np.zeros(image.shape[:2], np.uint8)
    for p in people:
        covered |= p.binary_mask(COVER_THRESHOLD).astype(np.uint8)
    k = max(3, int(0.02 * max(image.shape[:2])) | 1)
    covered = cv2.dilate(covered, np.ones((k, k), np.uint8)) > 0
    out = image.copy()
    out[covered] = 127
    return out


def _overlaps_known(person: Person, people: list[Person]) -> bool:
    """Whether ``person``'s mask lies mostly on one of ``people``'s (``MIRROR_SAME_PERSON`` of the smaller mask): a
    second read of someone found (the hip centre can fall between the legs, off both masks)."""
    own = person.binary_mask()
    for p in people:
        other = p.binary_mask()
        if float((own & other).sum()) > MIRROR_SAME_PERSON * max(float(min(own.sum(), other.sum())), 1.0):
            return True
    return False


def _read_known(person: Person, people: list[Person]) -> bool:
    """Whether a read is of someone already found: its hip centre on their mask, or its mask mostly on theirs."""
    return _is_known(person.landmarks[23:25, :2].mean(0), people) or _overlaps_known(person, people)


def _is_known(hip: np.ndarray, people: list[Person]) -> bool:
    """Whether a detection's hip centre falls on a person already found."""
    u, v = int(round(hip[0])), int(round(hip[1]))
    for p in people:
        h, w = p.mask.shape
        if 0 <= v < h and 0 <= u < w and p.mask[v, u] >= COVER_THRESHOLD:
            return True
    return False


def unmirror(person: Person, width: int) -> Person:
    """A person read from the horizontally mirrored image, in the original image's terms: x -> w - 1 - x, left
    <-> right landmarks, world x negated, mask and ROI mirrored back."""
    lms = person.landmarks[MIRROR_33].copy()
    lms[:, 0] = (width - 1.0) - lms[:, 0]
    world = person.world[MIRROR_33].copy()
    world[:, 0] *= -1.0
    aux = None
    if person.aux is not None:
        aux = person.aux.copy()
        aux[:, 0] = (width - 1.0) - aux[:, 0]
    centre, side, rotation = person.roi
    box = np.asarray(person.box, np.float64)
    return Person(landmarks=lms, world=world, mask=np.ascontiguousarray(person.mask[:, ::-1]), score=person.score,
                  presence=person.presence, box=np.array([width - 1.0 - box[2], box[1], width - 1.0 - box[0], box[3]]),
                  roi=(np.array([width - 1.0 - centre[0], centre[1]]), side, -rotation), aux=aux)


def mirror_checked(person: Person, mirrored: list[Person]) -> tuple[Person, bool]:
    """The person's landmarks checked against a read of the mirrored image.

    The landmark model sometimes confuses left and right (a person seen from behind, crossed or raised arms): the
    2D fit then lands but the body is turned round. ``mirrored`` holds the people found in the mirrored image,
    already mapped back (``unmirror``); the one whose mask overlaps this person's most (at least
    ``MIRROR_SAME_PERSON`` of the smaller mask) is this person's second read. When the two reads agree (median
    landmark distance <= ``MIRROR_DISAGREE`` of the taller read's height) they are averaged (``fuse``: test-time
    flip averaging of the landmark positions and depths, the world landmarks and the mask; the visibilities, ROI and
    scores stay the direct read's); when they disagree, the read with the higher mean landmark visibility wins.

    Returns:
        (the person (fused with its mirrored read when they agree), or its mirrored read (landmarks, world landmarks,
        mask, ROI; the detector score kept) when that won; whether it did).
    """
    if not mirrored:
        return person, False
    own = person.binary_mask()

    def overlap(m: Person) -> float:
        other = m.binary_mask()
        return float((own & other).sum()) / max(float(min(own.sum(), other.sum())), 1.0)

    best, q = max(((overlap(m), m) for m in mirrored), key=lambda pair: pair[0])
    if best < MIRROR_SAME_PERSON:
        return person, False  # nobody there in the mirrored read
    height = max(float(np.ptp(person.landmarks[:, 1])), float(np.ptp(q.landmarks[:, 1])), 1.0)
    gap = float(np.median(np.linalg.norm(q.landmarks[:, :2] - person.landmarks[:, :2], axis=1)))
    rel = gap / height
    if gap <= MIRROR_DISAGREE * height:
        return replace(fuse(person, q), mirror_gap=rel), False
    if float(q.landmarks[:, 3].mean()) <= float(person.landmarks[:, 3].mean()):
        return replace(person, mirror_gap=rel), False
    return replace(q, score=person.score, mirror_gap=rel), True


def shifted(person: Person, offset: int, height: int, width: int) -> Person:
    """A person read from the image inside a border of ``offset`` pixels on every side, in the original (height,
    width) image's terms: pixel coordinates (landmarks, auxiliary landmarks, box, ROI centre) moved back by
    ``offset``, the mask cut back to the image."""
    d = float(offset)
    lms = person.landmarks.copy()
    lms[:, :2] -= d
    aux = None
    if person.aux is not None:
        aux = person.aux.copy()
        aux[:, :2] -= d
    centre, side, rotation = person.roi
    mask = np.ascontiguousarray(person.mask[offset:offset + height, offset:offset + width])
    return replace(person, landmarks=lms, aux=aux, mask=mask, box=np.asarray(person.box, np.float64) - d,
                   roi=(np.asarray(centre, np.float64) - d, side, rotation))


def fuse(person: Person, other: Person) -> Person:
    """The mean of two reads of one person (e.g. the direct and the mirrored one, mapped back): landmark positions
    and depths (columns 0-2), world landmarks and mask averaged; visibility, presence, box, ROI and scores are
    ``person``'s. On the 200 test renders the mean of the agreeing reads is nearer the truth than the direct read
    (PCK@5 % 0.849 -> 0.864, mask IoU 0.964 -> 0.966, the chain's MPJPE 12.46 -> 12.03 cm; docs/experiments.md)."""
    landmarks = person.landmarks.copy()
    landmarks[:, :3] = 0.5 * (person.landmarks[:, :3] + other.landmarks[:, :3])
    return replace(person, landmarks=landmarks, world=0.5 * (person.world + other.world),
                   mask=(0.5 * (person.mask + other.mask)).astype(person.mask.dtype))


def upside_down(person: Person) -> bool:
    """Whether the read's face (landmarks 0-10) and shoulders (11, 12) both lie below its hips (23, 24) in the
    image (image y grows downward)."""
    y = person.landmarks[:, 1]
    hips = y[23:25].mean()
    return bool(y[0:11].mean() > hips and y[11:13].mean() > hips)


NO_PERSON = "no person found (the detector needs a person at least ~1/8 of the image height, mostly in view)"
PHOTO_HINT = "; give --body to reconstruct from your own body estimate"  # what a photo-only run can do instead


def detect_photo(image, person_index: int | None = None, detector=None, max_people: int = 4,
                 name: str = "image") -> tuple[list, float]:
    """The people in ``image`` (H, W, 3) uint8, surest first (``rank_people``), at least ``person_index + 1`` of them
    looked for: (people, seconds). Imports no torch (``mgt reconstruct`` runs it while torch loads in another
    process)."""
    t0 = time.perf_counter()
    detector = detector or PoseDetector()
    wanted = max(int(max_people), 1 if person_index is None else int(person_index) + 1)
    people = detect_people(image, detector, max_people=wanted, name=name)
    return people, time.perf_counter() - t0


def pick_person(people: list, index: int | None, name: str = "image", hint: str = "") -> int:
    """The index (default 0) of the person to use among ``people`` (surest first); ValueError naming ``name`` when
    there is nobody (``NO_PERSON`` + ``hint``) or ``index`` is out of range."""
    if not people:
        raise ValueError(f"{name}: {NO_PERSON}{hint}")
    k = 0 if index is None else int(index)
    if k >= len(people):
        raise ValueError(f"person_index {k}: only {len(people)} {'person' if len(people) == 1 else 'people'} found "
                         f"in {name} (surest first, from 0)")
    return k


def detect_people(image, detector: PoseDetector | None = None, max_people: int = 4,
                  min_score: float = MIN_DETECTION_SCORE, min_presence: float = MIN_PRESENCE,
                  whole_image: bool = True, name: str = "image", mirror_check: bool = True,
                  pad_retries: tuple = PAD_RETRIES, second_look: bool = True,
                  candidates: bool = True) -> list[Person]:
    """Every person in ``image``, surest first (``rank_people``).

    Args:
        image: (H, W, 3) uint8 RGB (or anything ``mgt.inference.inputs.read_image`` takes as an array).
        detector: a loaded ``PoseDetector`` (default: a new one).
        max_people: stop after this many.
        min_score: detector score threshold; min_presence: landmark pose-presence threshold.
        whole_image: when the detector finds nobody, read the landmark model on the whole image (score 0); with
            ``candidates``, that read is also one more candidate beside the people found.
        name: how errors refer to the image (e.g. its path).
        mirror_check: detect again in the mirrored image and check every person against it
            (``mirror_checked``; the detection work runs twice): fixes left-right confusions, and averages the two
            reads where they agree.
        pad_retries: when nobody is found, look again in the image inside a black border of each of these
            fractions of its longer side, in turn, until someone is found (``PAD_RETRIES``: people cut by the frame).
        second_look: when several people are found, look at each again on a crop of their own
            (``PoseDetector.second_look``; two detector runs a person): their confidence takes the better score.
        candidates: beside the people found, keep the whole-image read and the detections down to
            ``CANDIDATE_SCORE`` (with the found painted out) as candidates; they rank last unless a second look
            confirms them. The mirrored image's pass looks for candidates only where one was kept.
    Returns:
        list of ``Person``, at most ``max_people`` (possibly empty).
    """
    image = as_rgb_image(image, name)
    if int(max_people) < 1:
        raise ValueError(f"max_people: expected >= 1, got {max_people}")
    detector = detector or PoseDetector()
    people: list[Person] = []
    turned: list[Person] = []  # upside-down reads of turned ROIs: used only where nothing else finds the person
    weak = None  # an upright whole-image read below min_presence: taken before a turned one
    work = image
    for _ in range(int(max_people)):
        added = False
        for box, kps, score in detector.detections(work, min_score):
            if len(people) >= max_people:
                break
            if _is_known(kps[0], people):
                continue
            person = detector.person(image, bp.roi_from_points(kps[0], kps[1]), score=score, box=box,
                                     min_presence=min_presence)
            if person.presence < min_presence or _read_known(person, people):
                continue
            if abs(math.degrees(person.roi[2])) > TURNED_ROI_DEG and upside_down(person):
                log.debug("set aside an upside-down read from a turned detection ROI (%.0f deg)",
                          math.degrees(person.roi[2]))
                turned.append(person)
                continue
            people.append(person)
            added = True
        if not added or len(people) >= max_people:
            break
        work = _paint_out(image, people)
    h, w = image.shape[:2]
    n_found = len(people)  # reads after these, up to ``extra_end``, are candidates (when someone was found)
    if whole_image and (candidates or not people):
        # the detector keys on the face: a person seen from behind, crouched or with the head down can be missed;
        # the landmark model on the whole image (its second pass re-crops on the person) finds them when the
        # photo holds one person (9 of the 10 misses of 200 test renders; docs/experiments.md), and, beside people
        # found, the photo's subject seen from the side behind a frontal bystander (a decoy or crowd scene)
        person = detector.person(image, bp.letterbox_roi(w, h), score=0.0, min_presence=min_presence)
        new = person.area() > 0 and not _read_known(person, people)
        if new and person.presence >= min_presence and (not people or not upside_down(person)):
            people.append(person)
        elif new and not people and person.presence >= WEAK_PRESENCE and not upside_down(person):
            weak = person
    if people and candidates:
        # detections below min_score, once the people found are painted out: kept as candidates, ranked last
        # unless a look at a crop of their own confirms them (``rank_people``)
        work = _paint_out(image, people)
        for box, kps, score in detector.detections(work, CANDIDATE_SCORE):
            if len(people) >= 2 * max_people:
                break
            if score >= min_score or _is_known(kps[0], people):
                continue
            person = detector.person(image, bp.roi_from_points(kps[0], kps[1]), score=score, box=box,
                                     min_presence=min_presence)
            if (person.presence >= min_presence and person.area() > 0 and not upside_down(person)
                    and not _read_known(person, people)):
                people.append(person)
    for frac in pad_retries if not people else ():
        pad = max(int(round(float(frac) * max(h, w))), 1)
        framed = np.ascontiguousarray(np.pad(image, ((pad, pad), (pad, pad), (0, 0))))
        inside = detect_people(framed, detector, max_people=max_people, min_score=min_score,
                              min_presence=min_presence, whole_image=whole_image, name=name, mirror_check=False,
                              pad_retries=(), second_look=False)
        for q in (shifted(q, pad, h, w) for q in inside):
            if q.area() == 0:
                continue
            # a turned ROI's upside-down read stays the last resort here too (a waist-up render read so inside a
            # border came out upside down)
            (turned if abs(math.degrees(q.roi[2])) > TURNED_ROI_DEG and upside_down(q) else people).append(q)
        if people:
            log.debug("found %d person(s) inside a %d px border", len(people), pad)
            break
    if not people and turned and weak is not None:
        # an upright whole-image read the model is unsure of beats an upside-down one (a chest-up back view came
        # out turned 151 deg); its confidence says how unsure it is
        log.debug("an unsure upright read (presence %.2f) taken before an upside-down one", weak.presence)
        people, turned = [weak], []
    extra_end = len(people) if n_found else 0
    for person in turned:  # e.g. a photo turned upside down, or a handstand: nothing but the turned read sees them
        if len(people) < max_people and not _is_known(person.landmarks[23:25, :2].mean(0), people):
            people.append(person)
    if mirror_check and people:
        w = image.shape[1]
        mirrored = detect_people(np.ascontiguousarray(image[:, ::-1]), detector, max_people=max_people,
                                 min_score=min_score, min_presence=min_presence, whole_image=whole_image, name=name,
                                 mirror_check=False, pad_retries=pad_retries, second_look=False,
                                 candidates=candidates and any(p.score < min_score for p in people))
        people = [mirror_checked(p, [unmirror(m, w) for m in mirrored])[0] for p in people]
    if second_look and len(people) > 1:  # who comes first matters only among several
        people = [replace(p, second_look=detector.second_look(image, p)) for p in people]
        # a candidate no crop of its own confirmed is no detection (a background blob read as a person beside the
        # people found): dropped
        people = [p for k, p in enumerate(people) if not n_found <= k < extra_end or p.second_look > 0]
    return rank_people(people)[:max_people]


def confidence(person: Person) -> float:
    """How sure the detection is, in [0, 1]: detector score (the better of the whole image's and, where it was
    taken, the second look's) times pose presence. The whole-image read (score 0: the detector found nobody, the
    landmark model found a pose) counts half its presence unless a second look confirms it."""
    score = max(float(person.score), float(person.second_look))
    return float((score if score > 0 else 0.5) * person.presence)


def credible(person: Person, sure: float = SURE_CONFIDENCE, level: float = CREDIBLE_CONFIDENCE) -> bool:
    """Whether a read counts as a person in its own right when people are ranked: confidence at least ``level``,
    and either a sure detector score on the whole image or a second look that confirmed it. (Reads from several
    people or from a background blob - large masks at scores 0.3-0.6 on the decoy and crowd scenes, a press photo's
    crowd at 0.51 - were never confirmed by a crop of their own.)"""
    return confidence(person) >= level and (person.score >= sure or person.second_look > 0)


def rank_people(people: list[Person], min_confidence: float = MIN_CONFIDENCE,
                sure: float = SURE_CONFIDENCE) -> list[Person]:
    """``people`` in the order a photo's subject is looked for: the credible reads (``credible``: a sure detector
    score, or a second look that confirmed them) largest first, then the others surest first (a large false
    positive in a crowd never outranks a person; of two people the larger is the photo's subject, however frontal
    the smaller one stands). Reads below ``min_confidence`` are dropped, except that the first always stays (a lone
    unsure read is reported as such, not hidden)."""
    if not people:
        return []
    conf = [confidence(p) for p in people]
    keys = [(0, -p.area()) if credible(p, sure) else (1, -c) for p, c in zip(people, conf, strict=True)]
    order = sorted(range(len(people)), key=lambda k: keys[k])
    return [people[order[0]]] + [people[k] for k in order[1:] if conf[k] >= min_confidence]


def track_person(image, detector: PoseDetector, previous: Person | None = None, person_index: int = 0,
                 min_presence: float = MIN_PRESENCE) -> tuple[Person | None, bool]:
    """The person of a video frame: re-cropped from the previous frame's landmarks, else detected again.

    Without ``previous`` (the first frame, or after losing the person) every person is detected and the
    ``person_index``-th surest taken; with it, the landmark model runs on the ROI the previous landmarks predict
    (MediaPipe's tracking), and when that finds no pose, the detection overlapping the previous person most.

    Returns:
        (the ``Person`` or None when nobody (or not person ``person_index``) is in the frame, whether it came from a
        fresh detection rather than tracking).
    """
    if previous is not None:
        p = detector.person(image, previous.next_roi(), score=previous.score, min_presence=min_presence)
        if p.presence >= min_presence:
            return p, False
    people = detect_people(image, detector, max_people=max(4, int(person_index) + 1), min_presence=min_presence)
    if previous is None:
        return (people[int(person_index)] if int(person_index) < len(people) else None), True
    if not people:
        return None, True
    box = _points_box(previous.landmarks)
    return max(people, key=lambda q: float(bp.box_iou(box, _points_box(q.landmarks)[None])[0])), True
