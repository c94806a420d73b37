"""``--landmarks FILE``: 3D keypoints of the scan given by the user (a JSON file), read and checked once.

The file is a JSON object mapping COCO-17 keypoint names (``mgt.keypoint_layouts.COCO17_NAMES``: ``nose``,
``left_shoulder``, ... ``right_ankle``) to ``[x, y, z]`` in the scan file's axes and unit; names may be left out
(at least four of the body joints, shoulders to ankles, must be given). For example::

    {"left_shoulder": [0.18, 1.42, 0.02], "right_shoulder": [-0.18, 1.41, 0.03], "left_hip": [0.1, 0.95, 0.0], ...}

They replace the keypoints triangulated from renders as the body fit's 3D keypoint term, with full confidence.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from mgt.keypoint_layouts import COCO17_NAMES

BODY_JOINTS = COCO17_NAMES[5:]  # shoulders .. ankles: what the body fit's keypoint term uses


def read_landmarks(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a landmark file.

    Args:
        path: the JSON file (see the module docstring).
    Returns:
        ((17, 3) float64 points in the scan file's axes and unit, zeros where not given; (17,) float64 confidence,
        1 where given, 0 elsewhere). Raises ValueError naming the file and the bad entry.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the landmark file ({exc.strerror or exc})") from exc
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc.msg}, line {exc.lineno})") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object of keypoint name -> [x, y, z], got {type(data).__name__}")
    unknown = sorted(set(data) - set(COCO17_NAMES))
    if unknown:
        raise ValueError(f"{path}: unknown keypoint names {unknown}; expected COCO-17 names {list(COCO17_NAMES)}")
    pts = np.zeros((17, 3))
    conf = np.zeros(17)
    for name, value in data.items():
        if value is None:
            continue
        ok = isinstance(value, (list, tuple)) and len(value) == 3 and all(
            isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in value)
        if not ok:
            raise ValueError(f"{path}: {name!r}: expected [x, y, z] (three finite numbers), got {value!r}")
        i = COCO17_NAMES.index(name)
        pts[i] = value
        conf[i] = 1.0
    n_body = int(conf[5:].sum())
    if n_body < 4:
        raise ValueError(f"{path}: {n_body} body joints given ({', '.join(BODY_JOINTS)}); at least 4 are needed")
    return pts, conf


__all__ = ["read_landmarks"]
