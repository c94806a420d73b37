"""Keypoint readers: OpenPose, COCO, MediaPipe, auto-detection, several people, videos and bad files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mgt.fitting.keypoints import (
    BODY25_NAMES,
    BODY25_TO_COCO17,
    COCO17_FLIP,
    COCO17_NAMES,
    MEDIAPIPE33_NAMES,
    MEDIAPIPE33_TO_COCO17,
    OPENPOSE_COCO18_NAMES,
    OPENPOSE_COCO18_TO_COCO17,
    detect_format,
    keypoint_bbox,
    read_keypoints,
    read_keypoints_sequence,
)


def _coco_person(rng, offset=(0.0, 0.0), scale=100.0) -> np.ndarray:
    """(17, 3) COCO keypoints of a 'person' around ``offset``, confidences in [0.5, 1]."""
    uv = rng.uniform(0, 1, (17, 2)) * scale + np.asarray(offset)
    return np.concatenate([uv, rng.uniform(0.5, 1.0, (17, 1))], axis=1)


def _to_source(kp17: np.ndarray, mapping, n_source: int) -> np.ndarray:
    """Scatter COCO-17 keypoints into a source layout (other joints: zeros)."""
    src = np.zeros((n_source, 3))
    src[list(mapping)] = kp17
    return src


def _openpose(people) -> dict:
    return {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": p.ravel().tolist()} for p in people]}


def _write(tmp_path, name, obj) -> str:
    path = tmp_path / name
    path.write_text(json.dumps(obj))
    return str(path)


def test_mapping_tables_are_consistent():
    assert len(COCO17_NAMES) == 17 and len(BODY25_NAMES) == 25 and len(MEDIAPIPE33_NAMES) == 33
    for k, name in enumerate(COCO17_NAMES):
        assert MEDIAPIPE33_NAMES[MEDIAPIPE33_TO_COCO17[k]] == name
        op = BODY25_NAMES[BODY25_TO_COCO17[k]]
        assert OPENPOSE_COCO18_NAMES[OPENPOSE_COCO18_TO_COCO17[k]] == op
        side = {"left": "L", "right": "R"}.get(name.split("_")[0], "")
        assert op.startswith(side) and op[len(side):].lower() == name.split("_")[-1].replace("_", "")
    flip = [COCO17_NAMES[i].replace("left", "X").replace("right", "left").replace("X", "right") for i in COCO17_FLIP]
    assert tuple(flip) == COCO17_NAMES


def test_the_layouts_are_those_of_the_torch_free_leaf():
    """mgt.keypoint_layouts owns the layouts; the readers, the body models and the detector re-use its objects."""
    from mgt import keypoint_layouts
    from mgt.body import base
    from mgt.detect import formats
    from mgt.fitting import keypoints

    for name in keypoint_layouts.__all__:
        if hasattr(keypoints, name):
            assert getattr(keypoints, name) is getattr(keypoint_layouts, name), name
    assert base.COCO17_NAMES is keypoints.COCO17_NAMES is keypoint_layouts.COCO17_NAMES
    assert formats.MEDIAPIPE33_TO_BODY25 is keypoint_layouts.MEDIAPIPE33_TO_BODY25
    assert keypoint_layouts.N_KEYPOINTS == 17 and len(keypoint_layouts.COCO17_EDGES) == 16
    for k, src in enumerate(keypoint_layouts.MEDIAPIPE33_TO_BODY25):  # BODY_25 joints named as their landmarks
        name = keypoint_layouts.BODY25_NAMES[k]
        if len(src) == 1 and name[0] in "LR" and name[1].isupper():
            side = {"L": "left", "R": "right"}[name[0]]
            assert keypoint_layouts.MEDIAPIPE33_NAMES[src[0]].startswith(side), (name, src)


def test_openpose_body25_and_coco18(tmp_path, rng):
    kp = _coco_person(rng)
    kp[3] = 0.0  # left ear missing
    path = _write(tmp_path, "op.json", _openpose([_to_source(kp, BODY25_TO_COCO17, 25)]))
    out = read_keypoints(path)
    assert out.shape == (17, 3)
    np.testing.assert_allclose(out, kp)
    assert out[3, 2] == 0.0
    path18 = _write(tmp_path, "op18.json", _openpose([_to_source(kp, OPENPOSE_COCO18_TO_COCO17, 18)]))
    np.testing.assert_allclose(read_keypoints(path18), kp)


def test_openpose_several_people_largest_and_index(tmp_path, rng):
    small, large = _coco_person(rng, scale=50), _coco_person(rng, (200, 0), scale=150)
    path = _write(tmp_path, "op.json", _openpose([_to_source(p, BODY25_TO_COCO17, 25) for p in (small, large)]))
    np.testing.assert_allclose(read_keypoints(path), large)
    np.testing.assert_allclose(read_keypoints(path, person_index=0), small)
    with pytest.raises(ValueError, match=r"op\.json.*person_index 5 out of range \(2 people\)"):
        read_keypoints(path, person_index=5)


def test_coco_formats(tmp_path, rng):
    kp = _coco_person(rng)
    flags = kp.copy()
    flags[:, 2] = 2.0
    flags[[1, 2], 2] = [0.0, 1.0]
    ann = {"image_id": 7, "category_id": 1, "keypoints": flags.ravel().tolist(), "score": 0.9, "bbox": [0, 0, 9, 9]}
    want = flags.copy()
    want[:, 2] = [0.0 if v == 0 else 1.0 for v in flags[:, 2]]
    for obj in ([ann], {"annotations": [ann], "images": [{"id": 7}]}, ann):
        np.testing.assert_allclose(read_keypoints(_write(tmp_path, "coco.json", obj)), want)
    # detector scores (not flags) are kept, clipped to [0, 1]; nested (17, 3) lists are accepted
    scores = kp.copy()
    scores[0, 2] = 1.3
    out = read_keypoints([{"keypoints": scores.tolist()}])
    assert out[0, 2] == 1.0 and np.allclose(out[1:], scores[1:])
    with pytest.raises(ValueError, match="annotations of 2 images"):
        read_keypoints([ann, {**ann, "image_id": 8}])


def _mediapipe(kp17: np.ndarray, w: int, h: int, normalised=True) -> list[dict]:
    src = np.zeros((33, 3))
    src[list(MEDIAPIPE33_TO_COCO17)] = kp17
    if normalised:
        src[:, 0] = (src[:, 0] + 0.5) / w
        src[:, 1] = (src[:, 1] + 0.5) / h
    return [{"x": float(x), "y": float(y), "z": 0.0, "visibility": float(c)} for x, y, c in src]


def test_mediapipe_formats(tmp_path, rng):
    kp = _coco_person(rng, (10, 20))
    w, h = 320, 240
    lms = _mediapipe(kp, w, h)
    np.testing.assert_allclose(read_keypoints(lms, image_size=(w, h)), kp, atol=1e-9)
    with pytest.raises(ValueError, match="image size is needed"):
        read_keypoints(_write(tmp_path, "mp.json", lms))
    obj = {"image_width": w, "image_height": h, "pose_landmarks": [lms]}  # the Tasks API: a list of people
    np.testing.assert_allclose(read_keypoints(_write(tmp_path, "mp.json", obj)), kp, atol=1e-9)
    legacy = {"pose_landmarks": {"landmark": lms}}  # the legacy solution's results.pose_landmarks
    np.testing.assert_allclose(read_keypoints(legacy, image_size=(w, h)), kp, atol=1e-9)
    pixels = {"normalized": False, "landmarks": _mediapipe(kp, w, h, normalised=False)}
    np.testing.assert_allclose(read_keypoints(pixels), kp, atol=1e-9)
    with pytest.raises(ValueError, match='"normalized": false'):
        read_keypoints({"landmarks": _mediapipe(kp, w, h, normalised=False)}, image_size=(w, h))
    with pytest.raises(ValueError, match="does not match the image"):
        read_keypoints(obj, image_size=(w + 1, h))
    with pytest.raises(ValueError, match="32 landmarks, expected 33"):
        read_keypoints(lms[:32], image_size=(w, h))


def test_detect_format(rng):
    kp = _coco_person(rng)
    assert detect_format(_openpose([_to_source(kp, BODY25_TO_COCO17, 25)])) == "openpose"
    assert detect_format([{"keypoints": kp.ravel().tolist()}]) == "coco"
    assert detect_format({"annotations": []}) == "coco"
    assert detect_format(_mediapipe(kp, 10, 10)) == "mediapipe"
    assert detect_format([_mediapipe(kp, 10, 10)]) == "mediapipe"
    assert detect_format({"pose_landmarks": []}) == "mediapipe"
    with pytest.raises(ValueError, match="unknown keypoint format"):
        detect_format({"foo": 1})
    # forcing a format that does not fit fails clearly
    with pytest.raises(ValueError, match="keypoints"):
        read_keypoints(_openpose([_to_source(kp, BODY25_TO_COCO17, 25)]), fmt="coco")


def test_bad_files(tmp_path, rng):
    with pytest.raises(FileNotFoundError, match="missing.json"):
        read_keypoints(tmp_path / "missing.json")
    cases = {
        "empty.json": ("", "empty file"),
        "broken.json": ("{\"people\": [", "malformed JSON"),
        "nobody.json": (json.dumps({"people": []}), "no person"),
        "nolist.json": (json.dumps([]), "no people"),
        "count.json": (json.dumps({"people": [{"pose_keypoints_2d": [1.0] * 30}]}), "30 values"),
        "nan.json": ('{"people": [{"pose_keypoints_2d": [NaN' + ", 1.0" * 74 + "]}]}", "NaN"),
        "zero.json": (json.dumps(_openpose([np.zeros((25, 3))])), "no person with a keypoint confidence"),
        "strings.json": (json.dumps([{"keypoints": ["a"] * 51}]), "list of numbers"),
        "other.json": (json.dumps({"images": []}), "unknown keypoint format"),
    }
    for fname, (text, message) in cases.items():
        path = tmp_path / fname
        path.write_text(text)
        with pytest.raises(ValueError, match=message) as err:
            read_keypoints(path)
        assert fname in str(err.value)
    with pytest.raises(ValueError, match="read_keypoints_sequence"):
        read_keypoints(_write(tmp_path, "video.jsonl", {}))
    with pytest.raises(ValueError, match=r"shape \(17, 3\)"):
        read_keypoints(np.zeros((18, 3)))


def test_keypoint_bbox(rng):
    kp = _coco_person(rng)
    kp[0] = [1000.0, 1000.0, 0.05]  # not confident: ignored
    box = keypoint_bbox(kp)
    assert box[2] < 1000 and box[0] == kp[1:, 0].min()
    assert keypoint_bbox(np.zeros((17, 3))) is None


def test_sequence_jsonl(tmp_path, rng):
    a, b = _coco_person(rng, (0, 0), 100), _coco_person(rng, (300, 0), 60)
    lines = [
        _openpose([_to_source(p, BODY25_TO_COCO17, 25) for p in (a, b)]),
        {"frame": 1, **_openpose([_to_source(p, BODY25_TO_COCO17, 25) for p in (b * [1.9, 2.5, 1.0], a)])},
        {"people": []},
        {"annotations": [{"keypoints": a.ravel().tolist()}]},
    ]
    path = tmp_path / "video.jsonl"
    path.write_text("\n".join(json.dumps(x) for x in lines) + "\n\n")
    with pytest.raises(ValueError, match=r"video\.jsonl: frame 2: no person"):
        read_keypoints_sequence(path)
    seq = read_keypoints_sequence(path, allow_missing=True)
    assert seq.shape == (4, 17, 3)
    # frame 1: person b grew larger than a, but a overlaps frame 0's choice: tracking keeps a
    np.testing.assert_allclose(seq[1], a)
    assert (seq[2] == 0).all()
    np.testing.assert_allclose(seq[3], a)
    np.testing.assert_allclose(read_keypoints_sequence(path, person_index=0, allow_missing=True)[1],
                               b * [1.9, 2.5, 1.0])
    bad = tmp_path / "bad.jsonl"
    bad.write_text(json.dumps({"frame": 3, "people": []}) + "\n")
    with pytest.raises(ValueError, match=r"bad\.jsonl: frame 0: has \"frame\": 3"):
        read_keypoints_sequence(bad)
    bad.write_text("{\n")
    with pytest.raises(ValueError, match=r"bad\.jsonl: line 1: malformed JSON"):
        read_keypoints_sequence(bad)
    bad.write_text(json.dumps({"people": []}) + "\n")
    with pytest.raises(ValueError, match="no frame has a person"):
        read_keypoints_sequence(bad, allow_missing=True)


def test_cli_keypoint_formats_agree_with_the_reader():
    from mgt.cli.fit import KEYPOINT_FORMATS
    from mgt.fitting.keypoints import FORMATS

    assert KEYPOINT_FORMATS == FORMATS


def test_building_the_cli_parser_does_not_import_torch():
    import subprocess
    import sys

    code = "import sys; from mgt.cli.main import build_parser; build_parser(); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
