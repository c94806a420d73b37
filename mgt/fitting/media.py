"""The picture a fit is made for: the width, height and frame count of an image or a video file.

This module's one job is ``media_size``: a keypoint fit needs the image size (for the default camera, normalised
landmarks and the mask check) and, for a video, its frame count, without decoding more than it must (a video's
size comes from its header through OpenCV; an image is decoded by ``mgt.io.imread``). ``VIDEO_SUFFIXES`` names
the file suffixes read as videos.
"""

from __future__ import annotations

import os
from pathlib import Path

from mgt.io import imread, opencv_path

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")


def media_size(path: str | os.PathLike) -> tuple[int, int, int | None]:
    """Width, height and frame count of an image or a video file.

    Args:
        path: an image file, or a video file (a suffix in ``VIDEO_SUFFIXES``, case-insensitive).
    Returns:
        (width, height, frames) in pixels; frames is the count the video's header reports, or None for an image
        (and for a video whose header reports no count).
    Raises:
        FileNotFoundError: no such file.
        ValueError: a video OpenCV cannot open or that reports no frame size; an image that does not decode.
    """
    import cv2

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such image or video file")
    if p.suffix.lower() in VIDEO_SUFFIXES:
        with opencv_path(p) as name:
            cap = cv2.VideoCapture(name)
        try:
            if not cap.isOpened():
                raise ValueError(f"{p}: not a readable video (OpenCV could not open it)")
            w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
            n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        finally:
            cap.release()
        if w < 1 or h < 1:
            raise ValueError(f"{p}: the video reports no frame size")
        return w, h, (n if n > 0 else None)
    img = imread(p)
    return int(img.shape[1]), int(img.shape[0]), None
