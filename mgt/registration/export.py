"""Write a registration in the registered-data layout (``mgt.data.registered``), atomically, one sample at a time.

Per sample id (the scan's file stem)::

    <out>/meshes/<id>.ply        the registered mesh (template topology), the scan file's axes, metres
    <out>/bodies/<id>.json       the fitted body (the body estimate a training sample starts from), same frame
    <out>/reports/<id>.json      the registration report (figures, verdict, warnings)
    <out>/images/<id>.png        the given image, or a render of the scan by our renderer (front view)
    <out>/masks/<id>.png         the render's mask (renders only)
    <out>/cameras.json           one entry per id (the given camera, or the render's)

A given camera is taken to be in the scan file's axes and in metres (``x_cam = R x + t``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np


def _write_json(path: Path, obj) -> Path:
    from mgt.io import atomic_write

    return atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(obj, indent=1) + "\n"))


def read_camera_file(path: str | Path, sid: str) -> dict:
    """A camera entry ``{"K", "R", "t", "width", "height"}`` from a JSON file: one camera, or a dict of cameras by id
    (``sid`` or ``"default"``) as in ``cameras.json``. ValueError naming the file when it is not one."""
    from mgt.data.registered import read_camera

    path = Path(path)
    try:
        obj = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the camera JSON ({exc})") from exc
    if isinstance(obj, dict) and "K" not in obj:
        obj = obj.get(sid, obj.get("default"))
        if obj is None:
            raise ValueError(f"{path}: no camera for {sid!r} and no 'default' entry")
    cam = read_camera(obj, str(path))
    out = {k: v.tolist() for k, v in cam.items()}
    for k in ("width", "height"):
        if k in obj:
            out[k] = int(obj[k])
    return out


def render_view(result, size: int = 512) -> tuple[np.ndarray, np.ndarray, dict]:
    """A front render of the cleaned scan (grey, default light): (RGB (size, size, 3) uint8, mask (size, size) bool,
    camera entry in the file's axes, metres)."""
    from mgt.registration.views import look_camera
    from mgt.render.raycast import render

    scan = result.scan
    yaw = result.report.get("body_fit", {}).get("facing_deg")
    if yaw is None:  # the fitted body's yaw: the camera in front of it
        from scipy.spatial.transform import Rotation

        yaw = math.degrees(Rotation.from_rotvec(result.params.global_orient[0].numpy()).as_euler("zyx")[0])
    # the body faces front(yaw) = (sin yaw, -cos yaw); the camera looks back along it
    y = math.radians(yaw)
    az = math.atan2(-math.sin(y), math.cos(y))  # forward(az) = (sin az, cos az) = -front
    cam = look_camera(scan.vertices, az, size)
    shot = render(scan.vertices, scan.faces, cam, supersample=2, background=np.full((size, size, 3), 0.5))
    R = cam.R @ scan.rotation  # registration frame -> file axes (metres): x_reg = rotation @ x
    entry = {"K": cam.K.tolist(), "R": R.tolist(), "t": cam.t.tolist(), "width": size, "height": size}
    return shot.rgb, shot.mask, entry


def write_sample(result, out: str | Path, sid: str, image: str | Path | None = None,
                 camera: str | Path | None = None, fmt: str = "ply", render_size: int = 512) -> dict:
    """Write one registered sample (layout in the module docstring) except ``cameras.json``; returns its camera
    entry (the caller merges it: ``merge_cameras``)."""
    from mgt.io import save_mesh, write_image

    out = Path(out)
    if (image is None) != (camera is None):
        raise ValueError("--image and --camera go together (a render is made when neither is given)")
    if fmt not in ("ply", "obj"):
        raise ValueError(f"format: expected ply or obj, got {fmt!r}")
    if image is not None:
        from mgt.data.registered import read_image

        entry = read_camera_file(camera, sid)
        img = read_image(Path(image))
        entry.setdefault("width", int(img.shape[1]))
        entry.setdefault("height", int(img.shape[0]))
        mask = None
    else:
        img, mask, entry = render_view(result, render_size)
    # the image makes a sample visible to the loader and the report marks it done (resume): both come last
    body = {k: v[0] for k, v in result.params_in_file_axes().to_dict().items()}  # one body, no batch dimension
    _write_json(out / "bodies" / f"{sid}.json", body)
    save_mesh(out / "meshes" / f"{sid}.{fmt}", result.vertices_in("metres"), result.faces)
    if mask is not None:
        write_image(out / "masks" / f"{sid}.png", mask.astype(np.uint8) * 255)
    write_image(out / "images" / f"{sid}.png", img)
    _write_json(out / "reports" / f"{sid}.json", {**result.report, "camera": entry})
    return entry


def merge_cameras(out: str | Path, entries: dict) -> Path:
    """Add ``entries`` (id -> camera entry) to ``<out>/cameras.json`` (atomically, keeping the others)."""
    path = Path(out) / "cameras.json"
    cams = {}
    if path.is_file():
        try:
            cams = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON ({exc}); remove it to rebuild it from reports/") from exc
    cams.update(entries)
    return _write_json(path, cams)
