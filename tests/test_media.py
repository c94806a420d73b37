"""mgt.fitting.media: width, height and frame count of the image or video a fit is made for."""

import cv2
import numpy as np
import pytest

from mgt.fitting.media import VIDEO_SUFFIXES, media_size


def test_media_size_of_an_image_a_video_and_a_missing_file(tmp_path):
    image = tmp_path / "frame.png"
    cv2.imwrite(str(image), np.zeros((24, 40, 3), np.uint8))
    assert media_size(image) == (40, 24, None) and media_size(str(image)) == (40, 24, None)

    assert ".avi" in VIDEO_SUFFIXES
    video = tmp_path / "clip.AVI"  # the suffix is case-insensitive
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 16))
    if not writer.isOpened():  # pragma: no cover - an OpenCV build without the MJPG writer
        pytest.skip("OpenCV cannot write MJPG")
    for k in range(3):
        writer.write(np.full((16, 32, 3), 40 * k, np.uint8))
    writer.release()
    assert media_size(video) == (32, 16, 3)

    with pytest.raises(FileNotFoundError, match="no such image or video file"):
        media_size(tmp_path / "nothing.png")
    (tmp_path / "broken.mp4").write_bytes(b"not a video")
    with pytest.raises(ValueError, match="broken.mp4"):
        media_size(tmp_path / "broken.mp4")
