"""Bad input never crashes, never gives a traceback from deep inside a library, never leaves a half file and
never passes silently: each class of the bad-input campaign gets its exact error, and earlier outputs stay."""

import json
import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mgt.inference.inputs import body_vertices, check_body_in_view, read_camera, read_json
from mgt.io import imread
from mgt.render.camera import Camera
from mgt.schemas import parse_json, validate_body, validate_camera

# ---------------------------------------------------------------------------------------------- JSON
json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=20,
)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200) | st.text(max_size=200))
def test_any_text_parses_or_gives_a_value_error(text):
    try:
        parse_json(text, "f.json")
    except ValueError as exc:
        assert str(exc).startswith("f.json: ")


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(json_values)
def test_any_json_value_is_a_valid_body_or_camera_or_a_value_error(body, value):
    for check in (lambda v: validate_body(v, "b.json", body), lambda v: validate_camera(v, "c.json"),
                  lambda v: read_camera(v, 64, 48, name="c.json") if isinstance(v, dict) else None):
        try:
            check(value)
        except ValueError as exc:
            assert str(exc).startswith(("b.json", "c.json")), exc


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.dictionaries(st.sampled_from(["K", "fov_deg", "focal_px", "R", "t", "width", "height", "fov", "rotation"]),
                       json_values, max_size=4))
def test_camera_dicts_with_wrong_types_never_raise_type_errors(value):
    try:
        read_camera(value, 64, 48, name="cam.json")
    except ValueError as exc:
        assert str(exc).startswith("cam.json"), exc


@pytest.mark.parametrize("text, match", [
    ("[" * 100_000 + "]" * 100_000, "nested deeper than"),
    ('{"a": ' * 50 + "1" + "}" * 50, "nested deeper than"),
    ('{"focal_px": ' + "9" * 400 + "}", "out of range"),
    ('{"focal_px": 1e400}', "does not fit a float64"),
    ('{"focal_px": NaN}', "NaN is not allowed"),
    ('{"t": [0, 0, -Infinity]}', "-Infinity is not allowed"),
    ('{"a": 1', "malformed JSON"),
    (b'{"a": "\xff"}', "not UTF-8"),
])
def test_json_that_json_would_mangle_is_refused(text, match):
    with pytest.raises(ValueError, match=match):
        parse_json(text, "x.json")


@pytest.mark.parametrize("camera, match", [
    ({"focal_px": [500]}, "focal_px: expected a number, got an array"),
    ({"focal_px": 500, "width": None}, "width: expected an integer, got null"),
    ({"fov": 40}, "unknown key 'fov' \\(did you mean 'fov_deg'\\?\\)"),
    ({"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}, "unknown key 'rotation'.*known keys: K, R,"),
    ({"K": [[1, 0], [0, 1]]}, "K: expected an array of shape \\(3, 3\\)"),
    ({"fov_deg": 40, "focal_px": 500}, "give one of K, fov_deg, focal_px"),
    ({"fov_deg": 0}, "fov_deg: 0 is below the allowed range"),
    ({"t": [0, 0, "3"]}, "t: expected numbers, got a string"),
    ({"R": [[1, 0, 0], [0, 1], [0, 0, 1]]}, "R: ragged array"),
])
def test_camera_errors_name_the_key(camera, match, tmp_path):
    path = tmp_path / "cam.json"
    path.write_text(json.dumps(camera))
    with pytest.raises(ValueError, match=match):
        read_camera(path, 64, 48)


@pytest.mark.parametrize("bad, match", [
    ({"phenotype": [0.5] * 6, "bone_rotaions": []}, "unknown key 'bone_rotaions' \\(did you mean 'bone_rotations'"),
    ({"vertices": [[0, 0, 0]], "phenotype": [0.5] * 6}, "either 'vertices' or body parameters"),
    ({"vertices": "abc"}, "vertices: expected numbers, got a string"),
    ({"vertices": [[0, 0, 0]], "frame": None}, "frame: expected an integer, got null"),
    ({"vertices": [[0, 0, 0]], "body_model": 5}, "body_model: expected a string"),
])
def test_body_errors_name_the_key(body, bad, match):
    with pytest.raises(ValueError, match=match):
        body_vertices(bad, body, name="body.json")


def test_a_huge_json_file_is_refused_before_reading(tmp_path, monkeypatch):
    import mgt.inference.inputs as inputs

    path = tmp_path / "big.json"
    path.write_text('{"a": [' + "0," * 1000 + "0]}")
    monkeypatch.setattr(inputs, "MAX_JSON_BYTES", 1000)
    with pytest.raises(ValueError, match="big.json: .* over the 0 MiB limit"):
        read_json(path)


# ---------------------------------------------------------------------------------------------- images
def _png_claiming(width: int, height: int) -> bytes:
    """A PNG whose header claims ``width`` x ``height`` pixels (its data is a 1 x 1 image)."""
    import cv2

    data = bytearray(cv2.imencode(".png", np.zeros((1, 1, 3), np.uint8))[1].tobytes())
    ihdr = bytes(data[12:16]) + struct.pack(">II", width, height) + bytes(data[24:29])
    data[16:24] = struct.pack(">II", width, height)
    data[29:33] = struct.pack(">I", zlib.crc32(ihdr) & 0xFFFFFFFF)
    return bytes(data)


def test_an_image_header_claiming_a_huge_size_is_refused_before_decoding(tmp_path):
    path = tmp_path / "bomb.png"
    path.write_bytes(_png_claiming(100_000, 100_000))
    with pytest.raises(ValueError, match="bomb.png: .*over the limit of 178 megapixels"):
        imread(path)
    (tmp_path / "junk.png").write_bytes(b"\x89PNG not really")
    with pytest.raises(ValueError, match="junk.png: not a readable image"):
        imread(tmp_path / "junk.png")
    with pytest.raises(FileNotFoundError, match="missing.png"):
        imread(tmp_path / "missing.png")
    with pytest.raises(ValueError, match="is a folder"):
        imread(tmp_path)


def test_file_names_that_are_not_utf8_work_for_reading_and_writing(tmp_path):
    """OpenCV segfaults on such names; run in a subprocess so that a regression fails this test, not the run."""
    code = f"""
import os, numpy as np
from mgt.io import write_image, opencv_path
from mgt.io import imread
d = os.fsdecode({bytes(tmp_path)!r} + b"/d\\xff")
os.mkdir(d)
p = os.path.join(d, os.fsdecode(b"img\\xfe.png"))
write_image(p, np.full((8, 9, 3), 200, np.uint8))
a = imread(p)
assert a.shape == (8, 9, 3) and int(a[0, 0, 0]) == 200
import cv2
with opencv_path(os.path.join(d, os.fsdecode(b"v\\xfd.mp4"))) as name:
    w = cv2.VideoWriter(name, cv2.VideoWriter_fourcc(*"mp4v"), 5.0, (16, 16))
    w.write(np.zeros((16, 16, 3), np.uint8)); w.release()
assert os.path.exists(os.path.join(d, os.fsdecode(b"v\\xfd.mp4")))
print("ok")
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "ok" in proc.stdout, (proc.returncode, proc.stderr[-2000:])


# ---------------------------------------------------------------------------------------------- framing
def test_a_body_the_camera_cannot_see_is_an_error(body):
    v = body.template_vertices
    K = np.array([[60.0, 0, 32], [0, 60, 24], [0, 0, 1]])
    R = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # Z up -> y down
    cam = Camera(K=K, R=R, t=np.array([0.0, 0.0, 3.0]), width=64, height=48)
    check_body_in_view(v, cam)  # in view: no error
    with pytest.raises(ValueError, match="behind the camera"):
        check_body_in_view(v, Camera(K=K, R=R, t=np.array([0.0, 0.0, -3.0]), width=64, height=48))
    with pytest.raises(ValueError, match="projects outside the 64 x 48 image"):
        check_body_in_view(v, Camera(K=K, R=R, t=np.array([30.0, 0.0, 3.0]), width=64, height=48))
    with pytest.raises(ValueError, match="covers only"):
        check_body_in_view(v, Camera(K=K, R=R, t=np.array([0.0, 0.0, 300.0]), width=64, height=48))


def test_reconstruct_refuses_an_unseen_body_and_keeps_earlier_outputs(tiny_sample, tmp_path, capsys):
    from mgt.cli import main

    s = tiny_sample
    from mgt.io import write_image

    write_image(tmp_path / "img.png", s["image"])
    (tmp_path / "body.json").write_text(json.dumps({"vertices": s["est_body_vertices"].tolist()}))
    cam = {"K": np.asarray(s["K"]).tolist(), "R": np.asarray(s["R"]).tolist(), "t": np.asarray(s["t"]).tolist()}
    (tmp_path / "cam.json").write_text(json.dumps(cam))
    out = tmp_path / "out"
    assert main(["reconstruct", str(tmp_path / "img.png"), "--body", str(tmp_path / "body.json"), "--camera",
                 str(tmp_path / "cam.json"), "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    far = dict(cam, t=[float(cam["t"][0]) + 500.0, *cam["t"][1:]])
    (tmp_path / "far.json").write_text(json.dumps(far))
    capsys.readouterr()
    assert main(["reconstruct", str(tmp_path / "img.png"), "--body", str(tmp_path / "body.json"), "--camera",
                 str(tmp_path / "far.json"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "projects outside" in err and "Traceback" not in err
    (tmp_path / "typo.json").write_text(json.dumps({**cam, "rotation": cam["R"]}))
    assert main(["reconstruct", str(tmp_path / "img.png"), "--body", str(tmp_path / "body.json"), "--camera",
                 str(tmp_path / "typo.json"), "--out", str(out)]) == 2
    assert "unknown key 'rotation'" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # byte-identical, no temporaries


# ---------------------------------------------------------------------------------------------- keypoints
def _coco(kp, **extra):
    return {"keypoints": np.asarray(kp).ravel().tolist(), **extra}


def test_keypoint_files_skip_a_spurious_person_and_refuse_only_the_one_asked_for(tmp_path, caplog):
    from mgt.fitting.keypoints import read_keypoints

    good = [{"x": 0.3 + 0.01 * j, "y": 0.2 + 0.015 * j, "visibility": 0.9} for j in range(33)]
    bad = [dict(lm) for lm in good]
    bad[4]["y"] = -3.03
    path = tmp_path / "mp.json"
    path.write_text(json.dumps({"pose_landmarks": [good, bad], "image_width": 100, "image_height": 200}))
    kp = read_keypoints(path, person_index=0)
    assert kp.shape == (17, 3)
    with caplog.at_level("WARNING"):
        assert read_keypoints(path).shape == (17, 3)  # largest valid person; the bad one skipped with a warning
    assert "skipped a person" in caplog.text
    with pytest.raises(ValueError, match=r"person 1: a coordinate of -3\.03 is not normalised"):
        read_keypoints(path, person_index=1)
    coco = tmp_path / "coco.json"
    kp17 = np.c_[np.random.default_rng(0).uniform(10, 90, (17, 2)), np.full(17, 2.0)]
    coco.write_text(json.dumps({"annotations": [_coco(kp17, image_id=[1, 2])]}))
    assert read_keypoints(coco).shape == (17, 3)  # an image_id that is a list: no TypeError


def test_fit_body_refuses_collapsed_keypoints(body):
    from mgt.fitting.fit import fit_body

    K = np.array([[300.0, 0, 128], [0, 300, 128], [0, 0, 1]])
    cam = Camera(K=K, R=np.eye(3), t=np.zeros(3), width=256, height=256)
    kp = np.tile([100.0, 100.0, 1.0], (17, 1))
    with pytest.raises(ValueError, match="k.json: the confident keypoints span only 0 pixels"):
        fit_body(kp, cam, body, name="k.json")


# ---------------------------------------------------------------------------------------------- CLI values
@pytest.mark.parametrize("argv, match", [
    (["evaluate", "data", "--count", "0"], "--count: expected an integer >= 1"),
    (["preview", "data", "--out", "a.png", "--columns", "0"], "--columns: expected an integer >= 1"),
    (["preview", "data", "--out", "a.png", "--size", "0"], "--size: expected a size of 16 to 8192"),
    (["preview", "data", "--out", "sheet"], "--out: 'sheet': the file name must end in one of .png"),
    (["preview", "data", "--out", "sheet.xyz"], "--out: 'sheet.xyz': the file name must end in one of"),
    (["video", "v.mp4", "--bodies", "b.jsonl", "--out", "o", "--batch", "-1"], "--batch: expected an integer >= 1"),
    (["video", "v.mp4", "--bodies", "b.jsonl", "--out", "o", "--min-cutoff", "nan"], "expected a finite number"),
    (["export-weights", "c.pt", "--out", "w.bin"], "must end in .pt"),
    (["train", "--stop-after", "0"], "--stop-after: expected an integer >= 1"),
])
def test_bad_flag_values_are_one_clear_line(argv, match, capsys):
    from mgt.cli import main

    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    import re

    assert re.search(match, err), err


@pytest.mark.parametrize("override, match", [
    ("grad_clip=nan", "grad_clip must be a finite number"),
    ("threads=-1", "threads must be >= 0"),
    ("val_samples=0", "val_samples must be >= 1"),
    ("model.widht=4", "unknown key"),
])
def test_bad_training_config_values_are_refused(override, match, tmp_path, capsys):
    from mgt.cli import main

    assert main(["train", override, "--run-dir", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert re_search(match, err) and "Traceback" not in err
    assert not (tmp_path / "r").exists()


def re_search(pattern, text):
    import re

    return re.search(pattern, text)


# ---------------------------------------------------------------------------------------------- data / disk
def test_generation_interrupted_before_its_first_shard_refuses_another_seed(tmp_path, monkeypatch, body):
    import mgt.data.generate as gen

    def interrupted(job):
        raise KeyboardInterrupt

    monkeypatch.setattr(gen, "_shard_job", interrupted)
    cfg = gen.GenerateConfig(width=32, height=32, supersample=1, shard_size=1)
    with pytest.raises(KeyboardInterrupt):
        gen.generate_split(tmp_path, "train", 2, seed=0, cfg=cfg, progress=False)
    manifest = json.loads((tmp_path / "train" / "manifest.json").read_text())
    assert manifest["seed"] == 0 and manifest["complete"] is False
    with pytest.raises(ValueError, match="other settings \\(seed differ\\)"):
        gen.generate_split(tmp_path, "train", 2, seed=1, cfg=cfg, progress=False)
    (tmp_path / "train" / "manifest.json").write_text("{garbled")
    with pytest.raises(ValueError, match="manifest.json: unreadable manifest"):
        gen.generate_split(tmp_path, "train", 2, seed=0, cfg=cfg, progress=False)


def test_a_full_disk_while_saving_a_checkpoint_is_one_clear_error(tmp_path, monkeypatch):
    import torch

    from mgt.checkpoints import save_checkpoint

    path = tmp_path / "last.pt"
    save_checkpoint(path, {"step": 1})
    before = path.read_bytes()

    def full(obj, f, *a, **k):
        Path(f).write_bytes(b"partial")
        raise RuntimeError("[enforce fail at inline_container.cc:603] . unexpected pos 64 vs 0; basic_ios::clear")

    monkeypatch.setattr(torch, "save", full)
    with pytest.raises(OSError, match="last.pt: could not write the checkpoint .* the previous file is unchanged"):
        save_checkpoint(path, {"step": 2})
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]  # no temporary left behind


def test_video_memory_map_is_reserved_so_a_full_disk_is_an_error_not_sigbus(tmp_path, monkeypatch):
    import shutil as _shutil

    from mgt.inference import video

    f = tmp_path / "raw.npy"
    f.write_bytes(b"")
    usage = _shutil.disk_usage(tmp_path)
    monkeypatch.setattr(video.shutil, "disk_usage", lambda p: usage._replace(free=10 << 20))
    with pytest.raises(OSError, match="MiB free, the reconstruction of this video needs"):
        video._reserve(f, 64 << 20)
    monkeypatch.undo()
    video._reserve(f, 1 << 20)
    assert os.path.getsize(f) == 1 << 20


def test_review_cases_duplicate_keys_rgba_masks_mask_order_and_export_onto_itself(tmp_path):
    from mgt.inference.inputs import read_mask
    from mgt.inference.video import _natural
    from mgt.io import write_image

    with pytest.raises(ValueError, match="the key 'fov_deg' appears twice"):
        parse_json('{"fov_deg": 30, "fov_deg": 200}', "c.json")
    rgba = np.zeros((6, 7, 4), np.uint8)
    rgba[2:4, 3:5, 3] = 255  # a cut-out: black RGB, the person in alpha
    write_image(tmp_path / "cut.png", rgba, rgb=False)
    m = read_mask(tmp_path / "cut.png", (6, 7))
    assert m.sum() == 4 and m[2, 3]
    names = [Path(f"{k}.png") for k in (10, 2, 1, 100)]
    assert [p.name for p in sorted(names, key=_natural)] == ["1.png", "2.png", "10.png", "100.png"]
    from mgt.checkpoints import DEFAULT_WEIGHTS, export_weights

    with pytest.raises(ValueError, match="the same file as the checkpoint"):
        export_weights(DEFAULT_WEIGHTS, DEFAULT_WEIGHTS)


def test_keypoints_without_a_mask_are_refused(capsys):
    from mgt.cli import main

    assert main(["reconstruct", "img.png", "--body", "b.json", "--out", "o", "--keypoints", "k.json"]) == 2
    assert "--keypoints: used by the fit to the mask" in capsys.readouterr().err
