"""Reading user inputs: images, masks, bodies and cameras (formats in ``docs/formats.md``).

Every reader raises ``ValueError`` (or ``FileNotFoundError``) naming the file, frame or argument at fault;
nothing here writes files.

Body: one of
    * ``BodyParams`` (any batch size of 1) or a dict/JSON object with its keys (``phenotype`` (6,),
      ``bone_rotations`` (104, 3) axis-angle radians, ``global_orient`` (3,), ``translation`` (3,));
    * a dict/JSON object ``{"vertices": [[x, y, z], ...]}`` of the posed body in template vertex order;
    * an (n, 3) array, or a mesh file (.obj/.ply/.glb/.off/.stl) in template topology.
    The optional key ``"body_model"`` must name the model the weights were trained with.
Camera: a dict/JSON object with ``K`` (3x3 pixels) or ``fov_deg`` (horizontal field of view) or
``focal_px``, optional ``R`` (3x3) / ``t`` (3,) world -> camera (default identity: the body is given in
OpenCV camera coordinates, x right, y down, z forward), optional ``width``/``height`` (must match the image).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mesh_ops.checks import check_array
from mgt.io import read_bytes, read_image, read_mask  # noqa: F401 - the image readers live in mgt.io (torch-free)
from mgt.render.camera import Camera, centered_K, focal_from_fov
from mgt.schemas import MAX_JSON_BYTES, parse_json_object, validate_body, validate_camera

DEFAULT_FOV_DEG = 37.0  # horizontal; the geometric mean of the training cameras (35-85 mm full-frame)
MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".off", ".stl")


# ---------------------------------------------------------------------------------------------- JSON
def _existing(path: str | Path) -> Path:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    return path


def read_json(path: str | Path) -> dict:
    """One JSON object from a file (clear errors for a missing, empty or malformed file)."""
    path = _existing(path)
    if path.stat().st_size > MAX_JSON_BYTES:
        raise ValueError(f"{path}: {path.stat().st_size / 2**20:.0f} MiB, over the {MAX_JSON_BYTES >> 20} MiB "
                         "limit for a JSON file")
    text = read_bytes(path, "JSON file")
    if not text.strip():
        raise ValueError(f"{path}: empty file")
    return parse_json_object(text, str(path))


def read_jsonl(path: str | Path) -> list[dict]:
    """A JSON Lines file: one object per non-empty line (errors name the line)."""
    rows: list[dict] = []
    JsonlFile(path, check=lambda k, obj: rows.append(obj))  # one pass that keeps the objects
    return rows


class JsonlFile:
    """Lazy JSON Lines reader: one pass checks every line (then forgets it), ``rows[k]`` re-reads line k.

    Keeps only the byte offsets in memory, so a long video's bodies file (vertex arrays per frame) does not
    have to fit in memory at once. ``check(k, obj)`` may validate each object during the first pass.
    """

    def __init__(self, path: str | Path, check=None):
        self.path = _existing(path)
        self.offsets: list[int] = []
        self.lines: list[int] = []  # the file line of each object (blank lines are skipped)
        with self.path.open("rb") as fh:
            pos = 0
            for k, line in enumerate(fh, start=1):
                if line.strip():
                    obj = self._parse(line, k)
                    if check is not None:
                        check(len(self.offsets), obj)
                    self.offsets.append(pos)
                    self.lines.append(k)
                pos += len(line)
        if not self.offsets:
            raise ValueError(f"{self.path}: no JSON objects")

    def _parse(self, line: bytes, k: int) -> dict:
        return parse_json_object(line, f"{self.path}: line {k}")

    def __len__(self) -> int:
        return len(self.offsets)

    def __getitem__(self, i: int) -> dict:
        with self.path.open("rb") as fh:
            fh.seek(self.offsets[i])
            return self._parse(fh.readline(), self.lines[i])


# ---------------------------------------------------------------------------------------------- bodies
def body_vertices(body, body_model, name: str = "body", video: bool = False) -> np.ndarray:
    """The posed body's vertices (n, 3) float64 in template order from any supported body input.

    Args:
        body: see the module docstring; body_model: a ``mgt.body.BodyModel`` (the weights' template).
        name: how errors refer to the input (e.g. the file name and frame).
        video: the object is a line of a video's bodies file (the key ``frame`` is allowed).
    """
    from mgt.body import BodyParams

    n = body_model.n_vertices
    if isinstance(body, (str, Path)):
        path = Path(body)
        if path.suffix.lower() in MESH_SUFFIXES:
            return _mesh_vertices(path, body_model)
        return body_vertices(read_json(path), body_model, name=str(path))
    if isinstance(body, BodyParams):
        params = body
    elif isinstance(body, dict):
        model_name = body.get("body_model")
        if isinstance(model_name, str) and model_name != body_model.name:
            raise ValueError(f"{name}: body_model {model_name!r}, but the weights use {body_model.name!r}")
        validate_body(body, name, body_model, video=video, vertex_count=False)  # the count: checked below
        if "vertices" in body:
            return body_vertices(check_array(body["vertices"], f"{name}: vertices"), body_model, name)
        shapes = {"phenotype": (len(body_model.phenotype_labels),), "bone_rotations": (len(body_model.bone_labels), 3),
                  "global_orient": (3,), "translation": (3,)}
        for key, shape in shapes.items():
            arr = check_array(body[key], f"{name}: {key}")
            if arr.shape != shape and arr.shape != (1, *shape):
                raise ValueError(f"{name}: {key} has shape {arr.shape}, expected {shape}")
        params = BodyParams.from_dict({k: body[k] for k in shapes})
    else:
        arr = np.asarray(body)
        if arr.dtype == object or not np.issubdtype(arr.dtype, np.number):
            raise ValueError(f"{name}: expected body parameters, a vertex array or a mesh file, "
                             f"got {type(body).__name__}")
        arr = check_array(arr, name)
        if arr.ndim == 3 and arr.shape[0] == 1:
            arr = arr[0]
        if arr.shape != (n, 3):
            raise ValueError(f"{name}: body has {arr.shape[0] if arr.ndim == 2 else arr.shape} vertices, "
                             f"the {body_model.name} template has {n} (shape ({n}, 3) expected)")
        return arr
    if params.phenotype.shape[0] != 1:
        raise ValueError(f"{name}: expected one body, got a batch of {params.phenotype.shape[0]}")
    verts = body_model.pose(params)[0].detach().double().numpy()
    if not np.isfinite(verts).all():
        raise ValueError(f"{name}: the body parameters give non-finite vertices")
    return verts


def _mesh_vertices(path: Path, body_model) -> np.ndarray:
    import trimesh

    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such mesh file")
    try:
        mesh = trimesh.load(path, process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types on bad files
        raise ValueError(f"{path}: not a readable mesh ({exc})") from exc
    v, f = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces)
    if v.shape != (body_model.n_vertices, 3) or f.shape != body_model.faces.shape or \
            not np.array_equal(f, body_model.faces):
        raise ValueError(f"{path}: not in the {body_model.name} template topology ({len(v)} vertices / {len(f)} "
                         f"faces; the template has {body_model.n_vertices} / {len(body_model.faces)} with fixed "
                         "face order)")
    if not np.isfinite(v).all():
        raise ValueError(f"{path}: contains NaN or inf vertices")
    return v


# ---------------------------------------------------------------------------------------------- framing
MIN_IN_FRONT = 0.9  # fraction of the body's vertices that must be in front of the camera
MIN_IN_IMAGE = 0.25  # fraction of the body's vertices whose projection must fall inside the image
MIN_COVERED_PIXELS = 64  # the body's projected bounding box must cover at least this many image pixels


def check_body_in_view(vertices: np.ndarray, camera: Camera, name: str = "body") -> None:
    """Raise ``ValueError`` when the body is (mostly) behind the camera, outside the image, or covers almost none
    of it: the camera or the body is then wrong, and no reconstruction would mean anything."""
    uv, z = camera.project(vertices)
    front = z > 1e-6
    if front.mean() < MIN_IN_FRONT:
        raise ValueError(f"{name}: {100 * (1 - front.mean()):.0f} % of the body is behind the camera (depth "
                         f"{np.median(z):.3g} m); check the camera's R, t and the body's translation")
    inside = camera.in_image(uv, z, min_depth=1e-6)
    if inside.mean() < MIN_IN_IMAGE:
        lo, hi = uv[front].min(0), uv[front].max(0)
        raise ValueError(f"{name}: the body projects outside the {camera.width} x {camera.height} image (only "
                         f"{100 * inside.mean():.0f} % of it inside; its box spans u {lo[0]:.0f}..{hi[0]:.0f}, "
                         f"v {lo[1]:.0f}..{hi[1]:.0f}); check the camera and the body's translation")
    lo, hi = uv[inside].min(0), uv[inside].max(0)
    area = float(np.prod(np.maximum(hi - lo, 0.0)))
    if area < MIN_COVERED_PIXELS:
        if camera.width * camera.height < 16 * MIN_COVERED_PIXELS:
            raise ValueError(f"{name}: the image is only {camera.width} x {camera.height} pixels, too small to "
                             "reconstruct a person from; give a larger photo")
        raise ValueError(f"{name}: the body covers only {area:.0f} pixels of the image (about {hi[0] - lo[0]:.1f} x "
                         f"{hi[1] - lo[1]:.1f}); it is too far from the camera or the focal length is wrong")


MIN_BOX_OVERLAP = 0.1  # a body whose image box overlaps the person mask's box less than this share (of the smaller
# box) lies off the person
MAX_SIZE_RATIO = 4.0  # a body this many times taller (or shorter) in the image than the person is misplaced
WARN_SIZE_RATIO = 2.0  # ... and beyond this, suspect (warned)
SMALL_BODY_SHARE = 0.05  # a body shorter in the image than this share of its height (and 32 px) is warned about


def _box(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.array([u.min(), v.min(), u.max(), v.max()], dtype=np.float64)


def check_body_on_mask(vertices: np.ndarray, camera: Camera, mask: np.ndarray | None, name: str = "body",
                       mask_name: str = "the person mask") -> dict:
    """Compare where a given body (n, 3) projects with the person ``mask`` (H, W) bool: raise ``ValueError``
    naming ``name`` when the body lies off the person (boxes overlapping under ``MIN_BOX_OVERLAP``) or its height in
    the image is ``MAX_SIZE_RATIO`` times the person's or more (its distance from the camera is off, e.g. a body
    50 m away); warn beyond ``WARN_SIZE_RATIO``, and about a body that is tiny in the image. Returns the figures
    ``{"box_iou", "size_ratio"}`` (None without a mask)."""
    import logging

    log = logging.getLogger(__name__)
    uv, z = camera.project(vertices)
    front = z > 1e-6
    u = np.clip(uv[front, 0], -0.5, camera.width - 0.5)
    v = np.clip(uv[front, 1], -0.5, camera.height - 0.5)
    body = _box(u, v)
    body_h = body[3] - body[1]
    if body_h < max(32.0, SMALL_BODY_SHARE * camera.height) and mask is None:
        log.warning("%s: the body is only %.0f pixels tall in the %d x %d image: is its distance from the camera "
                    "(translation, %.1f m) right? The reconstruction will be coarse", name, body_h, camera.width,
                    camera.height, float(np.median(z)))
    if mask is None or not np.asarray(mask).any():
        return {"box_iou": None, "size_ratio": None}
    rows, cols = np.nonzero(mask)
    person = np.array([cols.min() - 0.5, rows.min() - 0.5, cols.max() + 0.5, rows.max() + 0.5])
    inter = np.maximum(0.0, np.minimum(body[2:], person[2:]) - np.maximum(body[:2], person[:2]))
    area = lambda b: max(0.0, b[2] - b[0]) * max(0.0, b[3] - b[1])  # noqa: E731
    union = area(body) + area(person) - inter[0] * inter[1]
    iou = float(inter[0] * inter[1] / union) if union > 0 else 0.0
    # overlap over the smaller box: a body 50 m too far is a tiny figure inside the person's box (told by its size)
    overlap = float(inter[0] * inter[1] / max(min(area(body), area(person)), 1e-9))
    ratio = float(max(body_h, 1e-6) / max(person[3] - person[1], 1.0))
    where = (f"body u {body[0]:.0f}..{body[2]:.0f}, v {body[1]:.0f}..{body[3]:.0f}; person u {person[0]:.0f}.."
             f"{person[2]:.0f}, v {person[1]:.0f}..{person[3]:.0f}")
    if overlap < MIN_BOX_OVERLAP:
        raise ValueError(f"{name}: the body does not lie on the person in {mask_name} (their boxes overlap "
                         f"{overlap:.0%}: {where}); check the body's translation and the camera, or the mask")
    if not 1.0 / MAX_SIZE_RATIO < ratio < MAX_SIZE_RATIO:
        raise ValueError(f"{name}: the body is {ratio:.2g} x the person's height in {mask_name} ({where}); its "
                         f"distance from the camera (median depth {float(np.median(z[front])):.1f} m) or the camera's "
                         "focal length is off")
    if not 1.0 / WARN_SIZE_RATIO < ratio < WARN_SIZE_RATIO:
        log.warning("%s: the body is %.2g x the person's height in %s (%s): its distance from the camera or its "
                    "size may be off", name, ratio, mask_name, where)
    return {"box_iou": iou, "size_ratio": ratio}


# ---------------------------------------------------------------------------------------------- cameras
def default_camera(width: int, height: int, fov_deg: float = DEFAULT_FOV_DEG) -> Camera:
    """Camera at the world origin (OpenCV axes) with a horizontal FOV guess and a centred principal point."""
    K = centered_K(focal_from_fov(fov_deg, width), width, height)
    return Camera(K=K, R=np.eye(3), t=np.zeros(3), width=width, height=height)


def read_camera(camera, width: int, height: int, name: str = "camera", video: bool = False) -> Camera:
    """A ``Camera`` for a ``width`` x ``height`` image from None (the FOV guess), a Camera, a dict or a JSON file."""
    if camera is None:
        return default_camera(width, height)
    if isinstance(camera, Camera):
        d = camera.to_dict()
    elif isinstance(camera, (str, Path)):
        d, name = validate_camera(read_json(camera), str(camera)), str(camera)
    elif isinstance(camera, dict):
        d = validate_camera(camera, name, video=video)
    else:
        raise ValueError(f"{name}: expected a camera dict or JSON file, got {type(camera).__name__}")
    for key in ("width", "height"):
        if key in d and int(d[key]) != (width if key == "width" else height):
            raise ValueError(f"{name}: {key} {d[key]} does not match the image ({width} x {height})")
    given = [k for k in ("K", "fov_deg", "focal_px") if k in d]
    if len(given) > 1:
        raise ValueError(f"{name}: give one of K, fov_deg, focal_px (got {given})")
    try:
        if "K" in d:
            K = check_array(d["K"], f"{name}: K")
        else:
            if "focal_px" in d:
                f = float(check_array(d["focal_px"], f"{name}: focal_px"))
            else:
                fov = float(check_array(d.get("fov_deg", DEFAULT_FOV_DEG), f"{name}: fov_deg"))
                if not 0.0 < fov < 180.0:
                    raise ValueError(f"{name}: fov_deg must be in (0, 180), got {fov}")
                f = focal_from_fov(fov, width)
            K = centered_K(f, width, height)
        R = check_array(d.get("R", np.eye(3)), f"{name}: R")
        t = check_array(d.get("t", np.zeros(3)), f"{name}: t")
        return Camera(K=K, R=R, t=t, width=width, height=height)
    except ValueError as exc:
        msg = str(exc)
        raise ValueError(msg if msg.startswith(name) else f"{name}: {msg}") from exc
