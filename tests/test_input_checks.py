"""Input checks of the second bad-input campaign (issue 33): each class of input that used to pass silently, crash or
give a vague error gets its own test here, with the message that names the culprit (file, shard, sample, option,
config key) and says what to do next."""

import io
import json
import logging
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mgt.render.camera import Camera


def _jpeg(image: np.ndarray, exif_orientation: int | None = None, quality: int = 92) -> bytes:
    from PIL import Image

    im = Image.fromarray(image)
    buf = io.BytesIO()
    if exif_orientation is None:
        im.save(buf, "JPEG", quality=quality)
    else:
        exif = im.getexif()
        exif[0x0112] = exif_orientation
        im.save(buf, "JPEG", quality=quality, exif=exif)
    return buf.getvalue()


@pytest.fixture(scope="module")
def photo():
    import skimage.data

    return skimage.data.astronaut()[:, 56:456]  # 512 x 400: not square, so a turn shows in the shape


# ---------------------------------------------------------------------------------------------- corrupt images
def test_a_jpeg_damaged_in_the_middle_is_refused_naming_the_file(photo, tmp_path):
    from mgt.io import read_image, read_mask

    data = bytearray(_jpeg(photo))
    good = tmp_path / "good.jpg"
    good.write_bytes(bytes(data))
    assert read_image(good).shape == photo.shape
    mid = len(data) // 2
    damaged = bytearray(data)
    damaged[mid:mid + 200] = np.random.default_rng(0).integers(0, 256, 200, dtype=np.uint8).tobytes()
    (tmp_path / "damaged.jpg").write_bytes(bytes(damaged))
    with pytest.raises(ValueError, match=r"damaged\.jpg: the JPEG data is damaged \(libjpeg: Corrupt JPEG data"):
        read_image(tmp_path / "damaged.jpg")
    with pytest.raises(ValueError, match=r"damaged\.jpg: the JPEG data is damaged"):
        read_mask(tmp_path / "damaged.jpg", photo.shape[:2])
    cut = bytearray(data)
    del cut[mid:mid + 1000]  # bytes missing inside the entropy-coded data
    (tmp_path / "cut.jpg").write_bytes(bytes(cut))
    with pytest.raises(ValueError, match=r"cut\.jpg: the JPEG data is damaged"):
        read_image(tmp_path / "cut.jpg")
    (tmp_path / "truncated.jpg").write_bytes(bytes(data[: len(data) * 2 // 3]))
    with pytest.raises(ValueError, match=r"truncated\.jpg: not a readable image .*looks truncated"):
        read_image(tmp_path / "truncated.jpg")
    # data after the end-of-image marker (phones append motion-photo videos there) is no damage
    (tmp_path / "trailer.jpg").write_bytes(bytes(data) + b"\x00ftypmp42" + bytes(5000))
    assert np.array_equal(read_image(tmp_path / "trailer.jpg"), read_image(good))


def test_a_damaged_png_is_refused_with_libpngs_reason_naming_the_file(photo, tmp_path, capfd):
    import cv2

    from mgt.io import read_image

    data = cv2.imencode(".png", photo)[1].tobytes()
    (tmp_path / "half.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"half\.png: not a readable image \(libpng: .*looks truncated"):
        read_image(tmp_path / "half.png")
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0xFF
    (tmp_path / "flipped.png").write_bytes(bytes(flipped))
    with pytest.raises(ValueError, match=r"flipped\.png: not a readable image \(libpng: "):
        read_image(tmp_path / "flipped.png")
    assert "libpng error" not in capfd.readouterr().err  # said once, in the error, not as a stray line


def test_the_damage_check_passes_other_standard_error_output_on(photo, tmp_path, capfd):
    import os

    from mgt.io import _decode_checked

    def noisy_decode(*args):  # something else writes to fd 2 during the decode: it is passed on, not swallowed
        os.write(2, b"unrelated native line\n")
        return real(*args)

    import cv2

    real = cv2.imdecode
    data = _jpeg(photo)
    cv2.imdecode, saved = noisy_decode, cv2.imdecode
    try:
        arr = _decode_checked(data, cv2.IMREAD_COLOR, "x.jpg")
    finally:
        cv2.imdecode = saved
    assert arr.shape == photo.shape and "unrelated native line" in capfd.readouterr().err


def test_a_tiny_image_is_blamed_on_its_size_not_the_focal_length(tmp_path):
    from mgt.io import read_image, write_image

    write_image(tmp_path / "one.png", np.zeros((1, 1, 3), np.uint8))
    with pytest.raises(ValueError, match=r"one\.png: expected an \(H, W, 3\) image of at least 8 x 8 pixels, got 1 x"):
        read_image(tmp_path / "one.png")


# ---------------------------------------------------------------------------------------------- EXIF orientation
@pytest.mark.parametrize("orientation", range(1, 9))
def test_exif_orientation_is_honoured_as_pillow_does(photo, tmp_path, orientation):
    from PIL import Image, ImageOps

    from mgt.io import read_image, read_mask

    path = tmp_path / f"o{orientation}.jpg"
    path.write_bytes(_jpeg(photo, orientation, quality=95))
    want = np.asarray(ImageOps.exif_transpose(Image.open(path)).convert("RGB"))
    got = read_image(path)
    assert got.shape == want.shape and np.abs(got.astype(int) - want).max() <= 2
    assert read_mask(path, got.shape[:2]).shape == got.shape[:2]  # a mask file is turned the same way


def test_a_phone_photo_turned_by_exif_is_read_upright_and_the_person_found_upright(photo, tmp_path):
    """A rotated copy of the test photo carrying EXIF orientation 6 (the camera held upright, the pixels stored on
    their side): read upright, and the detector finds the same person, head up, as in the original."""
    from mgt.detect import models
    from mgt.io import read_image

    stored = np.ascontiguousarray(np.rot90(photo, k=1))  # what the phone stores: turned 90 degrees anticlockwise
    path = tmp_path / "phone.jpg"
    path.write_bytes(_jpeg(stored, exif_orientation=6, quality=95))
    upright = read_image(path)
    assert upright.shape == photo.shape and np.abs(upright.astype(int) - photo).mean() < 3.0
    if not models.models_present():
        pytest.skip("the detector's model files are not cached")
    from mgt.detect.detector import PoseDetector, detect_people
    from mgt.detect.formats import fit_keypoints

    det = PoseDetector()
    a = fit_keypoints(detect_people(photo, det)[0])
    b = fit_keypoints(detect_people(upright, det)[0])
    seen = (a[:, 2] > 0.3) & (b[:, 2] > 0.3)
    assert seen.sum() >= 5 and np.median(np.linalg.norm(a[seen, :2] - b[seen, :2], axis=1)) < 10.0
    if b[0, 2] > 0.3:
        assert b[0, 1] < photo.shape[0] / 2  # the nose is in the top half: the head is up


@pytest.mark.slow
def test_a_phone_jpeg_with_exif_rotation_90_reconstructs_upright(photo, body, tmp_path, capsys):
    """The acceptance case: `mgt reconstruct` of a rotated copy of the test photo carrying EXIF orientation 6 gives an
    upright person (head above the hips in the image) on a 400 x 512 (portrait) image."""
    import trimesh

    from mgt.detect import models

    if not models.models_present():
        pytest.skip("the detector's model files are not cached")
    from mgt.cli import main

    path = tmp_path / "phone.jpg"
    path.write_bytes(_jpeg(np.ascontiguousarray(np.rot90(photo, k=1)), exif_orientation=6, quality=95))
    assert main(["reconstruct", str(path), "--out", str(tmp_path / "out"), "--no-overlay"]) == 0
    rep = json.loads((tmp_path / "out" / "reconstruction.json").read_text())
    cam = Camera.from_dict(rep["camera"])
    assert (cam.width, cam.height) == (photo.shape[1], photo.shape[0])
    assert rep["photo"]["body_fit"]["torso_turn_deg"] < 30.0
    mesh = trimesh.load(tmp_path / "out" / "reconstruction.obj", process=False, force="mesh")
    uv, _ = cam.project(np.asarray(mesh.vertices))
    z = body.template_vertices[:, 2]  # Z up in the template: the head's vertices are the highest
    head, hips = uv[z > np.quantile(z, 0.97)].mean(0), uv[np.abs(z - np.quantile(z, 0.5)) < 0.02].mean(0)
    assert head[1] < hips[1] - 50 and abs(head[0] - hips[0]) < abs(head[1] - hips[1])


# ---------------------------------------------------------------------------------------------- keypoints
def _person(rng, shift=(0.0, 0.0), size=200.0):
    """COCO-17 keypoints of a stick figure (17, 3) and its mask (H, W) of a 480 x 640 image."""
    base = np.array([[0, -0.9], [-0.05, -0.95], [0.05, -0.95], [-0.1, -0.9], [0.1, -0.9], [-0.25, -0.6],
                     [0.25, -0.6], [-0.35, -0.2], [0.35, -0.2], [-0.4, 0.1], [0.4, 0.1], [-0.15, 0.1],
                     [0.15, 0.1], [-0.15, 0.5], [0.15, 0.5], [-0.15, 0.9], [0.15, 0.9]])
    uv = base * size + np.array([320.0, 240.0]) + np.asarray(shift)
    kp = np.c_[uv + rng.normal(0, 2.0, uv.shape), np.full(17, 0.9)]
    import cv2

    mask = np.zeros((480, 640), np.uint8)
    for a, b in [(5, 6), (5, 11), (6, 12), (11, 12), (5, 7), (7, 9), (6, 8), (8, 10), (11, 13), (13, 15), (12, 14),
                 (14, 16), (0, 5), (0, 6)]:
        cv2.line(mask, tuple(int(x) for x in uv[a]), tuple(int(x) for x in uv[b]), 1, thickness=25)
    return kp, mask > 0


@settings(max_examples=40, deadline=None)
@given(dx=st.floats(-150, 150), dy=st.floats(-100, 100), seed=st.integers(0, 2**16))
def test_keypoints_of_another_image_are_judged_failed_and_the_same_persons_pass(dx, dy, seed):
    from mgt.inference.keypoint_match import keypoint_match
    from mgt.inference.verdict import figures_of, judge

    rng = np.random.default_rng(seed)
    detected, mask = _person(rng)
    same = detected.copy()
    same[:, :2] += rng.normal(0, 3.0, (17, 2))  # another detector on the same person
    m = keypoint_match(same, mask, detected)
    assert m["in_mask"] >= 0.9 and m["offset_rel"] < 0.05
    other, _ = _person(rng, shift=(dx, dy), size=rng.uniform(120, 260))  # another image's person
    m2 = keypoint_match(other, mask, detected)
    offset = np.hypot(dx, dy)
    if offset > 120:
        photo = {"keypoint_match": m2, "body_fit": {}}
        verdict = judge(figures_of(photo, None))
        assert verdict["verdict"] == "failed", (m2, verdict)
        assert any("--person-index" in r for r in verdict["reasons"])


@pytest.mark.slow
def test_reconstruct_with_another_images_keypoints_warns_and_strict_refuses(photo, tmp_path, capsys):
    """`mgt reconstruct photo --keypoints K` with K of another image (here: the photo's own person, shrunk and moved,
    as another photo's would be): a warning naming the keypoints, exit code 3 under --strict."""
    from mgt.detect import models

    if not models.models_present():
        pytest.skip("the detector's model files are not cached")
    from mgt.cli import main
    from mgt.detect.detector import PoseDetector, detect_people
    from mgt.detect.formats import fit_keypoints
    from mgt.io import write_image

    write_image(tmp_path / "photo.png", photo)
    kp = fit_keypoints(detect_people(photo, PoseDetector())[0])
    other = kp.copy()
    other[:, :2] = (kp[:, :2] - [150.0, 300.0]) * 0.7 + [250.0, 330.0]
    (tmp_path / "other.json").write_text(json.dumps([{"keypoints": other.ravel().tolist(), "score": 0.8}]))
    code = main(["reconstruct", str(tmp_path / "photo.png"), "--keypoints", str(tmp_path / "other.json"), "--out",
                 str(tmp_path / "out"), "--no-overlay", "--strict"])
    err = capsys.readouterr().err
    assert code in (2, 3), err  # refused by the body fit (mostly off the mask) or judged failed
    if code == 3:
        assert "given keypoints" in err and "--person-index" in err
    else:
        assert "--keypoints" in err and "mask and the keypoints" not in err


def test_given_keypoints_figures_reach_the_verdict_for_a_given_body_too():
    from mgt.inference.verdict import figures_of, judge

    fit = {"keypoint_match": {"in_mask": 0.4, "offset_rel": None}, "accepted": True, "checks": {}}
    v = judge(figures_of(None, fit))
    assert v["verdict"] == "failed" and "given keypoints lie on the person" in v["reasons"][0]


def test_a_false_detection_is_explained_in_the_users_words():
    from mgt.inference.photo import _in_the_users_words

    fit_text = ("photo.png: only 3 of 12 confident keypoints lie on or near the mask; are the mask and the keypoints "
                "from the same image and person?")
    text = _in_the_users_words(fit_text, "photo.png", 0, 2, mask_given=False, keypoints_given=False)
    assert "mask and the keypoints" not in text and "--person-index 1" in text and "mgt detect photo.png" in text
    assert "false detection" in text
    text = _in_the_users_words(fit_text, "photo.png", 0, 1, mask_given=False, keypoints_given=True)
    assert "--keypoints and the detected person's outline disagree" in text
    assert _in_the_users_words("other error", "p.png", 0, 1, False, False) == "other error"


# ---------------------------------------------------------------------------------------------- body JSON
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(index=st.integers(0, 5), value=st.one_of(st.floats(1.0001, 1e9), st.floats(-1e9, -0.0001)))
def test_phenotype_values_out_of_range_are_refused_naming_the_file_and_key(body, index, value, tmp_path_factory):
    from mgt.inference.inputs import body_vertices
    from mgt.schemas import validate_body

    n_ph = len(body.phenotype_labels)
    ph = [0.5] * n_ph
    ph[index % n_ph] = value
    obj = {"phenotype": ph, "bone_rotations": np.zeros((len(body.bone_labels), 3)).tolist(),
           "global_orient": [0, 0, 0], "translation": [0, 0, 3]}
    label = body.phenotype_labels[index % n_ph]
    with pytest.raises(ValueError, match=rf"b\.json: phenotype\[{index % n_ph}\] \({label}\) is .* outside \[0, 1\]"):
        validate_body(obj, "b.json", body)
    path = tmp_path_factory.mktemp("body") / "body.json"
    path.write_text(json.dumps(obj))
    with pytest.raises(ValueError, match=rf"body\.json: phenotype\[{index % n_ph}\]"):
        body_vertices(path, body)


def test_phenotype_values_in_range_pass(body):
    from mgt.schemas import validate_body

    n_ph = len(body.phenotype_labels)
    obj = {"phenotype": [0.0] + [1.0] * (n_ph - 1), "bone_rotations": np.zeros((len(body.bone_labels), 3)).tolist(),
           "global_orient": [0, 0, 0], "translation": [0, 0, 3]}
    validate_body(obj, "b.json", body)


# ---------------------------------------------------------------------------------------------- body placement
def _camera_and_mask(body, t=(0.0, 0.0, 6.0)):
    K = np.array([[800.0, 0, 160], [0, 800.0, 200], [0, 0, 1]])  # the body about 230 px tall
    R = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # Z up -> y down
    cam = Camera(K=K, R=R, t=np.asarray(t, dtype=np.float64), width=320, height=400)
    uv, _ = cam.project(body.template_vertices)
    mask = np.zeros((400, 320), bool)
    u = np.clip(np.round(uv[:, 0]).astype(int), 0, 319)
    v = np.clip(np.round(uv[:, 1]).astype(int), 0, 399)
    mask[v, u] = True
    return K, R, cam, mask


def test_a_body_off_the_person_or_50_m_away_is_refused(body, caplog):
    from mgt.inference.inputs import check_body_in_view, check_body_on_mask

    K, R, cam, mask = _camera_and_mask(body)
    v = body.template_vertices
    fig = check_body_on_mask(v, cam, mask, name="body.json")
    assert fig["box_iou"] > 0.9 and 0.9 < fig["size_ratio"] < 1.1
    width = float(np.ptp(v[:, 0]))
    beside = v + np.array([width + 0.05, 0.0, 0.0])  # in view, but beside the person
    check_body_in_view(beside, cam)
    with pytest.raises(ValueError, match=r"body\.json: the body does not lie on the person in the mask m\.png"):
        check_body_on_mask(beside, cam, mask, name="body.json", mask_name="the mask m.png")
    far = v + np.array([0.0, 50.0, 0.0])  # 50 m farther from the camera: a tiny figure on the person
    check_body_in_view(far, cam)
    with pytest.raises(ValueError, match=r"body\.json: the body is 0\.1 x the person's height .*median depth 55\.9 m"):
        check_body_on_mask(far, cam, mask, name="body.json")
    with caplog.at_level(logging.WARNING):
        check_body_on_mask(far, cam, None, name="body.json")  # no mask: warned
    assert "body.json: the body is only" in caplog.text


def test_reconstruct_with_a_body_and_no_mask_falls_back_to_its_outline_offline(body, monkeypatch, caplog):
    """The detector's model files missing (offline): the mask-reading network reads the body's own outline,
    with a warning that says how to do better."""
    import mgt.detect.detector as detector
    from mgt.detect.models import ModelFetchError
    from mgt.inference.photo import BodyMasks

    def offline(*a, **k):
        raise ModelFetchError("/cache/pose_detection.tflite: the pose_detection model is not cached. When online...")

    monkeypatch.setattr(detector, "PoseDetector", offline)
    K, R, cam, mask = _camera_and_mask(body)
    finder = BodyMasks(body.faces)
    with caplog.at_level(logging.WARNING):
        m = finder.find(np.zeros((400, 320, 3), np.uint8), cam, body.template_vertices)
        m2 = finder.find(np.zeros((400, 320, 3), np.uint8), cam, body.template_vertices)
    assert m.shape == (400, 320) and m.dtype == bool and m.any() and np.array_equal(m, m2)
    assert finder.last_source == "outline"
    assert (m & mask).sum() > 0.8 * mask.sum()  # the body's own silhouette
    assert caplog.text.count("person detector is not available") == 1 and "mgt fetch-models" in caplog.text


# ---------------------------------------------------------------------------------------------- weights
def test_weights_with_a_dead_layer_are_warned_about_at_load(tmp_path, caplog):
    import torch

    from mgt.checkpoints import DEFAULT_WEIGHTS, dead_tensors, load_checkpoint

    ckpt = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)
    state = ckpt["model"]
    assert dead_tensors(state) == []  # the shipped weights are sound
    name = next(k for k, v in state.items() if v.is_floating_point() and v.ndim >= 2)
    with caplog.at_level(logging.WARNING):
        load_checkpoint(DEFAULT_WEIGHTS)
    assert "damaged weights" not in caplog.text
    for how, change in [("all zero", torch.zeros_like), ("one value", lambda v: torch.full_like(v, 0.25)),
                        ("values up to", lambda v: v.flatten().index_fill(0, torch.tensor([0]), 3e4).view_as(v))]:
        bad = dict(ckpt, model={**state, name: change(state[name].float()).to(state[name].dtype)})
        path = tmp_path / f"bad_{how.split()[0]}.pt"
        torch.save(bad, path)
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            load_checkpoint(path)
        assert f"{path}: damaged weights?" in caplog.text and name in caplog.text and how in caplog.text


def test_bad_weights_metadata_names_the_file(tmp_path):
    import torch

    from mgt.checkpoints import DEFAULT_WEIGHTS
    from mgt.errors import CheckpointError
    from mgt.inference.api import Reconstructor

    ckpt = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)
    for key, value, match in [("input_size", "big", "'input_size' must be an integer"),
                              ("body_model", 3, "'body_model' must be a name"),
                              ("body_model", "smlp", "unknown body model 'smlp'")]:
        path = tmp_path / f"w_{key}.pt"
        torch.save(dict(ckpt, **{key: value}), path)
        with pytest.raises(CheckpointError, match=rf"{path}: .*{match}"):
            Reconstructor.from_pretrained(path)
    path = tmp_path / "w_ratios.pt"
    torch.save(dict(ckpt, model_config={**ckpt["model_config"], "ratios": []}), path)
    with pytest.raises(CheckpointError, match=rf"{path}: its model_config does not build a network \(ratios"):
        Reconstructor.from_pretrained(path)


# ---------------------------------------------------------------------------------------------- shards
def _split(tmp_path, images, extra=None):
    from mgt.data.shards import shard_name, write_shard

    root = tmp_path / "data"
    samples = [{"image": im, "K": np.eye(3, dtype=np.float32), **(extra or {})} for im in images]
    write_shard(root / "train" / shard_name(0), samples, [{"index": 10 + i} for i in range(len(images))])
    return root


def test_blank_or_half_blank_shard_images_are_warned_about_naming_shard_and_sample(tmp_path, caplog):
    from mgt.data.dataset import ShardDataset

    rng = np.random.default_rng(0)
    images = [rng.integers(0, 256, (32, 32, 3), dtype=np.uint8) for _ in range(4)]
    images[1] = np.zeros((32, 32, 3), np.uint8)  # blank
    images[3][16:] = 0  # half blank
    root = _split(tmp_path, images)
    with caplog.at_level(logging.WARNING):
        ds = ShardDataset(root, "train")
    shard = str(root / "train" / "shard_00000")
    assert [(s, why.split(" (")[0]) for _, s, why in ds.defects] == [
        ("sample 1 (index 11)", "its image is blank"), ("sample 3 (index 13)", "its image is partly blank")]
    assert f"{shard}: sample 1 (index 11): its image is blank" in caplog.text
    assert f"{shard}: sample 3 (index 13): its image is partly blank (50 % of its rows" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        ok = ShardDataset(_split(tmp_path / "ok", [images[0], images[2]]), "train")
    assert ok.defects == [] and caplog.text == ""


def test_nan_in_a_shard_names_the_shard_sample_and_field(tmp_path):
    from mgt.data.dataset import ShardDataset

    rng = np.random.default_rng(1)
    images = [rng.integers(0, 256, (16, 16, 3), dtype=np.uint8) for _ in range(2)]
    root = _split(tmp_path, images)
    v = np.load(root / "train" / "shard_00000" / "K.npy")
    v[1, 0, 0] = np.nan
    np.save(root / "train" / "shard_00000" / "K.npy", v)
    ds = ShardDataset(root, "train")
    ds.raw(0)
    with pytest.raises(ValueError, match=r"shard_00000: sample 1 \(index 11\): K holds NaN or inf"):
        ds.raw(1)


# ---------------------------------------------------------------------------------------------- CLI options
BOUNDED = [
    (["detect", "p.png", "--out", "o", "--threads", "100000"], "--threads: expected an integer >= 1 and <= 256"),
    (["detect", "p.png", "--out", "o", "--max-people", "1000000"], "--max-people: expected an integer >= 1 and <="),
    (["generate", "d", "--count", "99999999999"], "--count: expected an integer >= 1 and <="),
    (["generate", "d", "--workers", "100000"], "--workers: expected an integer >= 1 and <= 256"),
    (["generate", "d", "--seed", "99999999999999"], "--seed: expected an integer >= 0 and <="),
    (["preview", "d", "--out", "a.png", "--columns", "100000"], "--columns: expected an integer >= 1 and <="),
    (["evaluate", "d", "--start", "-1"], "--start: expected an integer >= 0"),
    (["evaluate", "d", "--degrade-seed", "1e3"], "--degrade-seed: expected an integer, got '1e3'"),
    (["reconstruct", "p.png", "--out", "o", "--person-index", "100000"], "--person-index: expected an integer >= 0"),
    (["reconstruct", "p.png", "--out", "o", "--depth-uncertainty", "1e9"], "--depth-uncertainty: expected a number"),
    (["video", "v.mp4", "--out", "o", "--batch", "100000"], "--batch: expected an integer >= 1 and <= 1024"),
    (["video", "v.mp4", "--out", "o", "--beta", "inf"], "--beta: expected a finite number"),
    (["fit-body", "p.png", "--keypoints", "k.json", "--out", "b.json", "--iterations", "10000000"],
     "--iterations: expected an integer >= 1 and <="),
    (["fit-body", "p.png", "--keypoints", "k.json", "--out", "b.json", "--person-index", "-2"],
     "--person-index: expected an integer >= 0"),
    (["demo", "--bone-sigma", "1e6"], "--bone-sigma: expected a number >= 0 and <= 10"),
    (["train", "--stop-after", "10000000000000"], "--stop-after: expected an integer >= 1 and <="),
    (["animate", "a.glb", "--motion", "walk", "--out", "o.glb", "--fps", "1e9"], "--fps: expected a number > 0"),
]


def test_no_numeric_option_of_any_command_is_unbounded():
    import argparse

    from mgt.cli import args as cli_args
    from mgt.cli.main import build_parser

    unbounded = {int, float, cli_args.positive_int, cli_args.nonnegative_int, cli_args.positive_float,
                 cli_args.nonnegative_float}
    found = []
    parser = build_parser()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                found += [f"{name} {a.option_strings or a.dest}" for a in sub._actions if a.type in unbounded]
    assert found == [], f"numeric options without an upper bound: {found}"


@pytest.mark.parametrize("argv, match", BOUNDED)
def test_every_numeric_option_is_bounded_with_a_clear_error(argv, match, capsys):
    from mgt.cli import main

    with pytest.raises(SystemExit) as info:
        main(argv)
    err = capsys.readouterr().err
    assert info.value.code == 2 and match in err and "Traceback" not in err, err


@settings(max_examples=60, deadline=None)
@given(value=st.integers(-10**12, 10**12))
def test_threads_takes_any_integer_in_range_and_refuses_the_rest(value):
    import argparse

    from mgt.cli.args import threads_int

    if 1 <= value <= 256:
        assert threads_int(str(value)) == value
    else:
        with pytest.raises(argparse.ArgumentTypeError, match=f"got {value}"):
            threads_int(str(value))


def test_a_file_name_starting_with_a_dash_gets_a_hint(capsys):
    from mgt.cli import main

    with pytest.raises(SystemExit):
        main(["detect", "-photo.png", "--out", "o"])
    err = capsys.readouterr().err
    assert "'-photo.png' was read as an option" in err and "./-photo.png" in err


# ---------------------------------------------------------------------------------------------- configs
@pytest.mark.parametrize("text, match", [
    ("lr: [1, 2\nsteps: 3\n", r"config\.yaml, line 2, column \d+: not valid YAML"),
    ("a: b: c\n", r"config\.yaml, line 1, column \d+: not valid YAML \(mapping values are not allowed here\)"),
    ("- 1\n- 2\n", r"config\.yaml: expected a mapping of config sections, got list"),
    ("steps: ten\n", r"config\.yaml: config key 'steps': expected an int, got 'ten'"),
    ("batch_size: 2.5\n", r"config key 'batch_size': expected an int, got 2\.5"),
    ("lr: true\n", r"config key 'lr': expected a float, got True"),
    (b"\xff\xfe\x00bad", r"config\.yaml: not a text file"),
])
def test_a_broken_run_config_names_the_file_and_line(text, match, tmp_path, capsys):
    from mgt.cli import main

    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_bytes(text if isinstance(text, bytes) else text.encode())
    assert main(["train", "--resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert "internal error" not in err and "Traceback" not in err
    import re

    assert re.search(match, err), err


def test_config_type_errors_name_the_key_not_pythons_words():
    from mgt.config import load_config
    from mgt.training.train import TrainConfig

    with pytest.raises(ValueError, match=r"config key 'val_samples': expected an int, got 'many' \(str\)") as err:
        load_config(TrainConfig, None, ["val_samples=many"])
    assert "not supported between" not in str(err.value)
    with pytest.raises(ValueError, match=r"config key 'model\.ratios': expected a list of ints \(like \[4, 4\]\)"):
        load_config(TrainConfig, None, ["model.ratios=[a, b]"])
    assert load_config(TrainConfig, None, ["lr=1e-3"]).lr == pytest.approx(1e-3)  # YAML leaves 1e-3 a string


# ---------------------------------------------------------------------------------------------- model files
def _wheel(path: Path, members: dict) -> Path:
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return path


def test_a_zip_bomb_wheel_is_refused_fast_and_in_bounded_memory(tmp_path):
    import time
    import tracemalloc

    from mgt.detect import models

    spec = models.MODELS["pose_detection"]
    wheel = _wheel(tmp_path / "bomb.whl", {spec.member: bytes(256 * 2**20)})  # 256 MiB of zeros in ~0.3 MiB
    tracemalloc.start()
    t0 = time.perf_counter()
    with pytest.raises(models.ModelFetchError, match=r"bomb\.whl: .*is declared as 268435456 bytes, expected "):
        models.fetch_models(wheel=wheel, cache_dir=tmp_path / "cache")
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert time.perf_counter() - t0 < 2.0 and peak < 16 * 2**20
    assert not models.model_dir(tmp_path / "cache").exists()


def test_a_wheel_whose_header_lies_about_the_size_is_read_with_a_cap(tmp_path):
    import struct
    import tracemalloc

    from mgt.detect import models

    spec = models.MODELS["pose_detection"]
    wheel = _wheel(tmp_path / "liar.whl", {spec.member: bytes(64 * 2**20)})
    data = bytearray(wheel.read_bytes())
    for sig, offset in ((b"PK\x03\x04", 22), (b"PK\x01\x02", 24)):  # local and central headers: uncompressed size
        at = data.find(sig)
        data[at + offset:at + offset + 4] = struct.pack("<I", spec.size)
    wheel.write_bytes(bytes(data))
    tracemalloc.start()
    with pytest.raises(models.ModelFetchError, match=r"liar\.whl: .*(sha256|cannot be read)"):
        models.fetch_models(wheel=wheel, cache_dir=tmp_path / "cache")
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 4 * spec.size + 16 * 2**20


def test_a_cached_model_that_fails_its_checksum_says_so_and_how_to_repair_it(tmp_path, monkeypatch):
    from mgt.detect import models

    spec = models.MODELS["pose_detection"]
    folder = models.model_dir(tmp_path / "cache")
    folder.mkdir(parents=True)
    (folder / "pose_detection.tflite").write_bytes(bytes(spec.size))  # the right size, flipped contents
    with pytest.raises(models.ModelFetchError, match=r"pose_detection\.tflite: the cached pose_detection model "
                       r"failed its checksum \(its sha256 [0-9a-f]{64} does not match .*mgt fetch-models --force"):
        models.model_path("pose_detection", tmp_path / "cache", fetch=False)

    def offline(dest, quiet, folder):
        raise models.ModelFetchError("could not download mediapipe==0.10.21 (...): no network")

    monkeypatch.setattr(models, "_download_wheel", offline)
    with pytest.raises(models.ModelFetchError, match=r"failed its checksum .*, and fetching it again failed: could "
                       "not download"):
        models.model_path("pose_detection", tmp_path / "cache")
    (folder / "pose_detection.tflite").write_bytes(bytes(1000))  # truncated
    with pytest.raises(models.ModelFetchError, match=r"1000 bytes, expected 2959046: truncated or damaged"):
        models.model_path("pose_detection", tmp_path / "cache", fetch=False)


def test_a_cache_folder_that_is_a_file_is_named(tmp_path, monkeypatch):
    from mgt.detect import models

    (tmp_path / "cachefile").write_text("x")
    monkeypatch.setenv("MGT_CACHE_DIR", str(tmp_path / "cachefile"))
    with pytest.raises(models.ModelFetchError, match=r"cachefile: is a file, not a folder.*MGT_CACHE_DIR="):
        models.model_path("pose_detection")
