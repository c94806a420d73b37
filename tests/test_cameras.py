"""mgt.inference.cameras: the camera of an image, or one camera per frame of a video."""

import json

import numpy as np
import pytest

from mgt.inference.cameras import read_cameras
from mgt.inference.inputs import default_camera
from mgt.render.camera import Camera


def test_read_cameras_one_camera_or_one_per_frame(tmp_path):
    cam = read_cameras(None, 64, 48, None)
    assert isinstance(cam, Camera)
    np.testing.assert_array_equal(cam.K, default_camera(64, 48).K)
    path = tmp_path / "cam.json"
    path.write_text(json.dumps({"focal_px": 100.0}))
    for frames in (None, 3):  # a JSON file: one camera, shared by every frame of a video
        cam = read_cameras(str(path), 64, 48, frames)
        assert isinstance(cam, Camera) and cam.K[0, 0] == 100.0 and (cam.width, cam.height) == (64, 48)

    per_frame = tmp_path / "cams.JSONL"  # the suffix is case-insensitive
    per_frame.write_text("".join(json.dumps({"focal_px": 50.0 + k, "frame": k}) + "\n" for k in range(3)))
    cams = read_cameras(per_frame, 64, 48, 3)
    assert isinstance(cams, list) and [c.K[0, 0] for c in cams] == [50.0, 51.0, 52.0]
    with pytest.raises(ValueError, match="need a video"):
        read_cameras(per_frame, 64, 48, None)
    with pytest.raises(ValueError, match="3 cameras for 2 keypoint frames"):
        read_cameras(per_frame, 64, 48, 2)
    per_frame.write_text(json.dumps({"focal_px": 50.0}) + "\n" + json.dumps({"focal_px": 50.0, "fov_deg": 40}) + "\n")
    with pytest.raises(ValueError, match="line 2"):
        read_cameras(per_frame, 64, 48, 2)
    with pytest.raises(FileNotFoundError):
        read_cameras(str(tmp_path / "missing.json"), 64, 48, None)
