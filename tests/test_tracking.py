"""mgt.inference.tracking: identities kept when people cross and through short occlusions."""

import numpy as np
import pytest

from mgt.inference.tracking import Detection, Tracker, colour_histogram

# a COCO-17 stick figure in box coordinates (u, v in [0, 1]): head, shoulders, elbows, wrists, hips, knees, ankles
_FIGURE = np.array([[0.5, 0.05], [0.45, 0.03], [0.55, 0.03], [0.4, 0.05], [0.6, 0.05], [0.2, 0.2], [0.8, 0.2],
                    [0.1, 0.38], [0.9, 0.38], [0.05, 0.52], [0.95, 0.52], [0.3, 0.55], [0.7, 0.55], [0.3, 0.77],
                    [0.7, 0.77], [0.3, 0.98], [0.7, 0.98]])


def _person(u0: float, v0: float, hist, w: float = 60.0, h: float = 160.0, mirror: bool = False) -> Detection:
    fig = _FIGURE.copy()
    if mirror:  # seen from the back: left and right swapped in the image
        fig[:, 0] = 1 - fig[:, 0]
    kp = np.c_[u0 + fig[:, 0] * w, v0 + fig[:, 1] * h, np.ones(17)]
    return Detection(box=[u0, v0, u0 + w, v0 + h], keypoints=kp, hist=hist)


def _hist(hue_bin: int) -> np.ndarray:
    h = np.full(72, 0.02 / 71)
    h[hue_bin] = 0.98
    return h / h.sum()


def _crossing(frames: int = 30, hidden=(13, 14, 15, 16), same_look: bool = False, rng=None):
    """Per frame: the detections of A (left -> right) and B (right -> left) and which is which. They cross in
    the middle, where B passes behind A and is not detected in ``hidden``; the detector lists them in random order
    and adds a few pixels of noise."""
    rng = rng or np.random.default_rng(0)
    ha, hb = (_hist(3), _hist(3)) if same_look else (_hist(3), _hist(40))
    out = []
    for k in range(frames):
        ua, ub = 40 + 12 * k, 400 - 12 * k
        dets = [("A", _person(ua + rng.normal(0, 2), 100 + rng.normal(0, 2), ha)),
                ("B", _person(ub + rng.normal(0, 2), 96 + rng.normal(0, 2), hb, mirror=True))]
        if k in hidden:
            dets = dets[:1]
        order = rng.permutation(len(dets))
        out.append([dets[i] for i in order])
    return out


def _identities(tracker: Tracker, frames) -> dict:
    seen = {"A": set(), "B": set()}
    for dets in frames:
        ids = tracker.update([d for _, d in dets])
        for (who, _), i in zip(dets, ids, strict=True):
            seen[who].add(i)
    return seen


def test_two_people_crossing_keep_their_identities():
    seen = _identities(Tracker(), _crossing())
    assert len(seen["A"]) == 1 and len(seen["B"]) == 1, seen
    assert seen["A"] != seen["B"]


def test_crossing_without_appearance_is_told_apart_by_motion():
    """Same colours and no keypoint difference that helps: the constant-velocity prediction alone keeps them."""
    seen = _identities(Tracker(w_appearance=0.0), _crossing(same_look=True, rng=np.random.default_rng(3)))
    assert len(seen["A"]) == 1 and len(seen["B"]) == 1 and seen["A"] != seen["B"], seen


def test_a_tracker_that_forgets_at_once_loses_the_occluded_person():
    """The same clip with tracks dropped as soon as they are unseen: B comes back as a new person (the property the
    first test checks is not automatic)."""
    seen = _identities(Tracker(max_missed=0), _crossing())
    assert len(seen["B"]) == 2 and len(seen["A"]) == 1


def test_a_person_gone_for_long_gets_a_new_track_and_ids_are_not_reused():
    t = Tracker(max_missed=2)
    a = t.update([_person(10, 10, _hist(1))])
    for _ in range(3):
        assert t.update([]) == []
    b = t.update([_person(10, 10, _hist(1))])
    assert a != b and t.track(a[0]) is None and t.track(b[0]) is not None


def test_colour_histogram_and_bad_inputs():
    img = np.zeros((8, 8, 3), np.uint8)
    img[:, :4] = (255, 0, 0)
    img[:, 4:] = (0, 0, 255)
    left, right = np.zeros((8, 8), bool), np.zeros((8, 8), bool)
    left[:, :4], right[:, 4:] = True, True
    hl, hr = colour_histogram(img, left), colour_histogram(img, right)
    assert hl.sum() == pytest.approx(1.0) and np.sqrt(hl * hr).sum() == pytest.approx(0.0)
    assert colour_histogram(img, np.zeros((8, 8), bool)) is None
    with pytest.raises(ValueError, match="expected an \\(H, W, 3\\) image"):
        colour_histogram(img, np.ones((4, 4), bool))
    with pytest.raises(ValueError, match="box must be finite"):
        Detection(box=[10, 0, 5, 10])
    with pytest.raises(ValueError, match="max_missed"):
        Tracker(max_missed=-1)


def _mask(root, who: str, k: int) -> np.ndarray:
    import cv2

    return cv2.imread(str(sorted((root / "cross" / f"masks_{who}").glob("*.png"))[k]), cv2.IMREAD_GRAYSCALE) > 127


def test_the_followed_person_keeps_its_identity_in_a_rendered_crossing(tmp_path):
    """Part 1's crossing clip (``mgt.data.clips.crossing_clip``: a walks right in front, b walks left behind and is
    hidden mid-clip), through the photo front end's follower with the real detector: following either person, every
    frame's person is that one (its mask covers more of that person's visible pixels than of the other's), and b is
    missing, not replaced by a, while it is hidden."""
    import cv2

    from mgt.data.clips import crossing_clip
    from mgt.detect.detector import PoseDetector, detect_people
    from mgt.errors import MgtError
    from mgt.inference.photo import PersonFollower
    from mgt.inference.tracking import iou_matrix, person_detection

    try:
        det = PoseDetector(threads=2)
    except (MgtError, ImportError, OSError) as exc:  # pragma: no cover - offline without the model files
        pytest.skip(f"no person detector: {exc}")
    info = crossing_clip(tmp_path / "cross", frames=40, seed=3)
    gt = np.load(tmp_path / "cross" / "gt.npz")
    cap = cv2.VideoCapture(str(tmp_path / "cross" / "video.mp4"))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(f, cv2.COLOR_BGR2RGB))
    cap.release()
    for who, other in (("a", "b"), ("b", "a")):
        people = detect_people(frames[0], det)  # start on the person asked for: the detection nearest its GT box
        boxes = np.stack([person_detection(p, frames[0]).box for p in people])
        follow = PersonFollower(det, int(np.argmax(iou_matrix(np.asarray(gt[f"box_{who}"][0])[None], boxes)[0])))
        labels = []
        for k, rgb in enumerate(frames):
            p, _ = follow(rgb)
            if p is None:
                labels.append("-")
                continue
            m = p.binary_mask()  # whose visible pixels does the followed person's mask cover more of?
            mine, theirs = (float((m & _mask(tmp_path, x, k)).sum()) for x in (who, other))
            labels.append(who if mine >= theirs else other)
        text = "".join(labels)
        assert other not in text, f"following {who}: {text}"
        # missing at most while hidden and a few frames around it (half hidden), and back for good afterwards
        assert text.count(who) >= len(frames) - len(info["occluded_frames"]) - 5 and text.endswith(who * 10), text
    assert follow.report()["identity_restarts"] == 0
