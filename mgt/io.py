"""File input and output shared by every stage: atomic writes (a file is either the complete new version or the
untouched old one) and the one reader of each image kind (``read_image``, ``read_mask``). Imports no torch."""

from __future__ import annotations

import os
import re
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()  # read once at import (changing the umask later, with threads running, is racy)


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> Path:
    """Call ``write(tmp_path)`` on a temporary file next to ``path``, then rename it over ``path``.

    The temporary name keeps ``path``'s suffix so that format-sniffing writers (trimesh, numpy) work.
    On any error the temporary file is removed and an existing ``path`` is left untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        with open(tmp, "rb") as fh:  # on disk before the rename: a power loss leaves the old or the new file
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600 files; give the usual permissions
        os.replace(tmp, path)
    except OSError as exc:
        if os.path.exists(tmp):
            os.remove(tmp)
        if str(path) in str(exc):
            raise
        raise OSError(exc.errno, f"{path}: could not write the file ({exc.strerror or exc}); an earlier version, "
                      "if any, is unchanged") from exc
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


_TEMP_NAME = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.tmp(\.[A-Za-z0-9]+)?$")  # what atomic_write's mkstemp makes
STALE_AFTER_S = 600.0  # a temporary file untouched this long belongs to no running write


def sha256_file(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file, read in 1 MiB chunks (model files, videos and bodies files can be large)."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def require_free_space(folder: str | os.PathLike, n_bytes: int, what: str, advice: str) -> None:
    """Raise ``OSError`` naming ``folder`` unless its disk (of its nearest existing ancestor) has ``n_bytes``
    free: ``"{folder}: F MiB free, {what} needs N MiB ({advice})"``."""
    import shutil

    probe = Path(folder)
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    if free < n_bytes:
        raise OSError(f"{folder}: {free / 2**20:.0f} MiB free, {what} needs {n_bytes / 2**20:.0f} MiB ({advice})")


def remove_stale_temporaries(folder: str | os.PathLike, stale_after_s: float = STALE_AFTER_S) -> list[Path]:
    """Delete the temporary files (``.<name>.<8 random chars>.tmp<suffix>``, as ``atomic_write`` names them) that
    killed runs left in ``folder``, when untouched for ``stale_after_s`` seconds (a concurrent run's live
    temporaries and the user's own files are left alone; 0 for folders only one process writes, e.g. a run's
    checkpoints).

    Called when a command starts writing into ``folder`` (training, video, reconstruct), so that a run killed
    mid-write (SIGKILL, power loss) leaves nothing behind for long.
    """
    import logging
    import time

    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    now = time.time()
    for name in names:
        p = os.path.join(folder, name)
        try:
            if _TEMP_NAME.match(name) and os.path.isfile(p) and now - os.path.getmtime(p) >= stale_after_s:
                os.remove(p)
                removed.append(Path(p))
        except OSError:
            pass
    if removed:
        logging.getLogger(__name__).info("removed %d temporary file(s) left by an interrupted run in %s",
                                         len(removed), folder)
    return removed


def save_mesh(path: str | os.PathLike, vertices, faces) -> Path:
    """Write a triangle mesh (format from the suffix: .obj, .ply, .glb, ...) atomically, vertex order kept."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces), process=False)
    suffix = Path(path).suffix.lstrip(".").lower()
    return atomic_write(path, lambda tmp: mesh.export(tmp, file_type=suffix))


# ---------------------------------------------------------------------------- images and OpenCV paths
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
MAX_IMAGE_PIXELS = 178_000_000  # a header claiming more is refused before decoding (about Pillow's own bomb limit)


def read_bytes(path: str | os.PathLike, what: str = "file") -> bytes:
    """The bytes of ``path``; missing files, folders and unreadable files are errors naming the path."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such {what}")
    if path.is_dir():
        raise ValueError(f"{path}: is a folder, expected a {what}")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise OSError(f"{path}: cannot read the {what} ({exc.strerror})") from None


def image_header_size(data: bytes, where: str) -> tuple[int, int]:
    """(width, height) from an encoded image's header (Pillow reads the header only; nothing is decoded)."""
    import io as _io

    from PIL import Image

    try:
        with Image.open(_io.BytesIO(data)) as im:
            return int(im.size[0]), int(im.size[1])
    except Image.DecompressionBombError as exc:  # Pillow's own limit (over 2 x 89 Mpx): report ours
        raise ValueError(f"{where}: the header claims an image over the limit of "
                         f"{MAX_IMAGE_PIXELS / 1e6:.0f} megapixels ({exc})") from None
    except Exception as exc:  # noqa: BLE001 - any header problem: not an image we can read
        raise ValueError(f"{where}: not a readable image ({type(exc).__name__})") from None


def decode_image(data: bytes, where: str, color: bool = True, max_side: int | None = None):
    """Decode image bytes to uint8 RGB (H, W, 3) or grey (H, W), checking the header first.

    Args:
        data: the encoded file; where: the name used in errors (the path).
        color: RGB (True) or single channel (False).
        max_side: when the longer side exceeds this, decode reduced by 2, 4 or 8 (JPEG: at decode time) and
            resize so that the longer side is ``max_side``; None keeps the size.
    Returns:
        (array, scale): the image and the factor its pixel coordinates were multiplied by (1.0 when kept).
    Raises:
        ValueError: not an image, or a header claiming more than ``MAX_IMAGE_PIXELS`` pixels.
    """
    import cv2
    w, h = image_header_size(data, where)
    if w < 1 or h < 1:
        raise ValueError(f"{where}: the image is empty ({w} x {h} pixels)")
    if w * h > MAX_IMAGE_PIXELS:
        raise ValueError(f"{where}: {w} x {h} pixels, over the limit of {MAX_IMAGE_PIXELS / 1e6:.0f} megapixels")
    flag = cv2.IMREAD_COLOR if color else cv2.IMREAD_GRAYSCALE
    if max_side is not None and max(w, h) > max_side:
        reduce = 1
        while reduce < 8 and max(w, h) // (reduce * 2) >= max_side:
            reduce *= 2
        flag = {1: flag, 2: cv2.IMREAD_REDUCED_COLOR_2 if color else cv2.IMREAD_REDUCED_GRAYSCALE_2,
                4: cv2.IMREAD_REDUCED_COLOR_4 if color else cv2.IMREAD_REDUCED_GRAYSCALE_4,
                8: cv2.IMREAD_REDUCED_COLOR_8 if color else cv2.IMREAD_REDUCED_GRAYSCALE_8}[reduce]
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), flag | cv2.IMREAD_IGNORE_ORIENTATION)
    if arr is None or arr.size == 0:
        raise ValueError(f"{where}: not a readable image (OpenCV could not decode it)")
    scale = 1.0
    if max_side is not None and max(arr.shape[:2]) > max_side:
        f = max_side / max(arr.shape[:2])
        arr = cv2.resize(arr, (max(1, round(arr.shape[1] * f)), max(1, round(arr.shape[0] * f))),
                         interpolation=cv2.INTER_AREA)
    if arr.shape[:2] != (h, w):
        scale = arr.shape[1] / w
    if color:
        arr = cv2.cvtColor(arr, cv2.COLOR_BGR2RGB)
    return np.ascontiguousarray(arr), scale


def decode_mask(data: bytes, where: str):
    """A person mask (H, W) bool from image bytes: the alpha channel of an RGBA image (a cut-out), else any
    non-zero channel; 8- or 16-bit. Header checked as in ``decode_image``."""
    import cv2
    w, h = image_header_size(data, where)
    if w * h > MAX_IMAGE_PIXELS:
        raise ValueError(f"{where}: {w} x {h} pixels, over the limit of {MAX_IMAGE_PIXELS / 1e6:.0f} megapixels")
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED | cv2.IMREAD_IGNORE_ORIENTATION)
    if arr is None or arr.size == 0:
        raise ValueError(f"{where}: not a readable image (OpenCV could not decode it)")
    if arr.ndim == 3 and arr.shape[2] == 4:
        return arr[..., 3] > 0
    return (arr > 0).any(axis=2) if arr.ndim == 3 else arr > 0


def imread(path: str | os.PathLike, color: bool = True, what: str = "image"):
    """Read an image file: (H, W, 3) uint8 RGB (``color``) or (H, W) uint8 grey, with errors naming the file.

    The bytes are read here and decoded in memory (OpenCV never sees the path, so any file name works); the
    header is checked against ``mgt.io.MAX_IMAGE_PIXELS`` before anything is decoded.
    """
    path = Path(path)
    if not path.is_file() and not path.is_dir():
        raise FileNotFoundError(f"{path}: no such {what} file")
    return decode_image(read_bytes(path, f"{what} file"), str(path), color=color)[0]


def as_rgb_image(image, name: str = "image"):
    """An image array as (H, W, 3) uint8 RGB: grey (H, W) repeated, RGBA's alpha dropped, floats in [0, 1] scaled.

    Raises:
        ValueError: another shape, smaller than 8 x 8 pixels, or non-finite / non-numeric values (names ``name``).
    """

    arr = np.asarray(image)
    if arr.ndim == 2:
        arr = np.repeat(arr[..., None], 3, axis=2)
    if arr.ndim != 3 or arr.shape[2] not in (3, 4) or min(arr.shape[:2]) < 8:
        raise ValueError(f"{name}: expected an (H, W, 3) RGB image of at least 8x8 pixels, got shape {arr.shape}")
    arr = arr[..., :3]
    if arr.dtype == np.uint8:
        return np.ascontiguousarray(arr)
    if not np.issubdtype(arr.dtype, np.floating) or not np.isfinite(arr).all():
        raise ValueError(f"{name}: expected uint8 or finite float values in [0, 1]")
    return (np.clip(arr, 0.0, 1.0) * 255 + 0.5).astype(np.uint8)


def read_image(image, name: str = "image") -> np.ndarray:
    """An RGB image as (H, W, 3) uint8 from a path (decoded, ``imread``) or an array (checked and converted,
    ``as_rgb_image``): the one image reader, called once at a public boundary."""
    if isinstance(image, (str, os.PathLike)):
        return imread(image)
    return as_rgb_image(image, name)


def read_mask(mask, shape: tuple[int, int], name: str = "mask") -> np.ndarray | None:
    """A person mask as (H, W) bool (non-zero = person) from a path or an array of the image's ``shape`` (H, W);
    None passes through. The one mask reader, called once at a public boundary."""
    if mask is None:
        return None
    if isinstance(mask, (str, os.PathLike)):
        path = Path(mask)
        if not path.is_file() and not path.is_dir():
            raise FileNotFoundError(f"{path}: no such mask file")
        arr, name = decode_mask(read_bytes(path, "mask file"), str(path)), str(path)
    else:
        arr = np.asarray(mask)
        if arr.ndim == 3:
            arr = arr[..., 0]
    if arr.shape != tuple(shape):
        raise ValueError(f"{name}: mask is {arr.shape[1::-1] if arr.ndim == 2 else arr.shape} pixels (w, h), "
                         f"the image is {tuple(shape)[::-1]}")
    if arr.dtype != bool and not np.isfinite(arr.astype(np.float64)).all():
        raise ValueError(f"{name}: contains NaN or inf")
    return arr > 0


def write_image(path: str | os.PathLike, image, rgb: bool = True, params: tuple = ()) -> Path:
    """Encode ``image`` (uint8 (H, W, 3) RGB, or BGR with ``rgb=False``, or (H, W) grey) by the suffix of
    ``path`` and write it atomically. OpenCV never sees the path (any file name the OS accepts works)."""
    import cv2
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise ValueError(f"{path}: the file name must end in one of {', '.join(IMAGE_SUFFIXES)}")
    img = np.asarray(image)
    if img.ndim == 3 and rgb:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(suffix, img, list(params))
    if not ok:
        raise ValueError(f"{path}: OpenCV could not encode a {img.shape} {img.dtype} image as {suffix}")
    data = buf.tobytes()
    return atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))


class opencv_path:
    """``with opencv_path(p) as s:`` a ``str`` OpenCV can open for ``p`` (video capture / writer).

    OpenCV crashes on file names that are not valid UTF-8 (legal on Linux); for those, ``s`` is a link with a
    plain name in a temporary folder (removed on exit) that points at ``p`` (or, for a file still to be
    written, at its folder).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.tmpdir = None

    def __enter__(self) -> str:
        text = str(self.path)
        try:
            text.encode("utf-8")
            return text
        except UnicodeEncodeError:
            pass
        self.tmpdir = tempfile.mkdtemp(prefix="mgt-path-")
        link_dir = Path(self.tmpdir) / "d"
        os.symlink(os.fsencode(str(self.path.resolve().parent)), link_dir)
        name = self.path.name
        try:
            name.encode("utf-8")
        except UnicodeEncodeError:
            name = "file" + "".join(self.path.suffixes[-1:]).encode("utf-8", "replace").decode()
            link = Path(self.tmpdir) / name
            os.symlink(os.fsencode(str(self.path.resolve())), link)
            return str(link)
        return str(link_dir / name)

    def __exit__(self, *exc) -> None:
        if self.tmpdir is not None:
            import shutil

            shutil.rmtree(self.tmpdir, ignore_errors=True)
