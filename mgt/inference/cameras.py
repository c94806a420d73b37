"""Cameras for a fit or a reconstruction of an image or a video: one shared camera, or one per frame.

This module's one job is ``read_cameras``: the ``--camera`` argument of ``mgt fit-body`` (None, a camera JSON
file, or a JSON Lines file with one camera per frame) as ``mgt.render.camera.Camera`` objects for an image of
``width`` x ``height`` pixels, each camera read and checked by ``mgt.inference.inputs.read_camera``.
"""

from __future__ import annotations

import os
from pathlib import Path

from mgt.inference.inputs import read_camera, read_jsonl
from mgt.render.camera import Camera


def read_cameras(camera: str | os.PathLike | None, width: int, height: int,
                 frames: int | None) -> Camera | list[Camera]:
    """One camera for every frame, or one camera per frame from a ``.jsonl`` file.

    Args:
        camera: None (the default field-of-view guess, ``read_camera(None, width, height)``), a camera JSON file
            (or any other value ``read_camera`` takes), or a JSON Lines file (suffix ``.jsonl``, case-insensitive)
            with one camera object per frame, in frame order (rows are read with ``video=True``: a ``frame`` key
            is allowed; its value is not checked against the row's position).
        width, height: the image size in pixels.
        frames: the number of frames of a video, or None for a single image.
    Returns:
        a ``.jsonl`` file: a list of ``frames`` ``Camera`` objects (row k is frame k); anything else: one
        ``Camera`` (for an image, or shared by every frame of a video).
    Raises:
        ValueError: a ``.jsonl`` file with ``frames`` None or with another number of rows than ``frames``; a bad
            camera (the message names the file and, for ``.jsonl``, the line).
        FileNotFoundError: a camera file that does not exist.
    """
    if camera is not None and Path(camera).suffix.lower() == ".jsonl":
        if frames is None:
            raise ValueError(f"{camera}: per-frame cameras (.jsonl) need a video (--keypoints K.jsonl)")
        rows = read_jsonl(camera)
        if len(rows) != frames:
            raise ValueError(f"{camera}: {len(rows)} cameras for {frames} keypoint frames")
        return [read_camera(d, width, height, name=f"{camera}: line {k + 1}", video=True) for k, d in enumerate(rows)]
    return read_camera(camera, width, height)
