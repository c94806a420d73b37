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
    fd, tmp = tempfile.mkstemp(prefix=temp_prefix(path.stem), suffix=f".tmp{path.suffix}", dir=path.parent)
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


def temp_prefix(stem: str) -> str:
    """The start of a temporary file's name for an output named ``stem``: ``.<stem>.<pid>-`` (``mkstemp`` adds 8
    random characters and ``.tmp<suffix>``). The writer's process id in the name tells a later run whether the
    file belongs to a live write or to a run that was killed (``remove_stale_temporaries``)."""
    return f".{stem}.{os.getpid()}-"


# what atomic_write's mkstemp makes: with the writer's pid (``temp_prefix``), or the older name without it
_TEMP_NAME = re.compile(r"^\..+\.(?:(?P<pid>\d+)-)?[A-Za-z0-9_]{8}\.tmp(\.[A-Za-z0-9]+)?$")
STAGE_PREFIX = ".mgt-stage."  # staging folders of ``mgt.outputs.StagedOutputs``: ``.mgt-stage.<pid>-<8 chars>``
_STAGE_NAME = re.compile(r"^\.mgt-stage\.(?P<pid>\d+)-[A-Za-z0-9_]{8}$")
STALE_AFTER_S = 600.0  # an older temporary file (no pid in its name) untouched this long belongs to no running write


def pid_alive(pid: int) -> bool:
    """Whether a process with id ``pid`` exists (this one included); a process of another user counts as alive."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def _temporary_is_dead(name: str, path: str, stale_after_s: float, now: float) -> bool:
    """Whether ``name`` (in a folder, full path ``path``) is a temporary file or staging folder of no live run:
    its writer's pid (in the name) is not alive, or, for the older names without a pid, it is ``stale_after_s``
    old. ``stale_after_s`` 0: every temporary is dead (a folder only one process writes)."""
    match = _TEMP_NAME.match(name) if os.path.isfile(path) else _STAGE_NAME.match(name) if os.path.isdir(path) \
        else None
    if match is None or os.path.islink(path):
        return False
    if stale_after_s <= 0:
        return True
    pid = match.group("pid")
    if pid is not None:
        return int(pid) != os.getpid() and not pid_alive(int(pid))
    return now - os.path.getmtime(path) >= stale_after_s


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


def remove_stale_temporaries(folder: str | os.PathLike, stale_after_s: float = STALE_AFTER_S,
                             depth: int = 0) -> list[Path]:
    """Delete the temporary files (``.<name>.<pid>-<8 random chars>.tmp<suffix>``, as ``atomic_write`` names them)
    and staging folders (``.mgt-stage.<pid>-<8 chars>``, ``mgt.outputs``) that killed runs left in ``folder``:
    those whose writer's process is gone, whatever their age (a live run's temporaries and the user's own files
    are left alone). Older names without a pid go when untouched for ``stale_after_s`` seconds; 0 removes every
    temporary (folders only one process writes, e.g. a run's checkpoints). ``depth``: how many levels of
    sub-folders to clean too (e.g. 2 for ``OUT/detect/masks``; links are not followed).

    Called when a command starts writing into ``folder`` (training, video, reconstruct, detect), so that a run
    killed mid-write (SIGKILL, power loss) leaves nothing behind.
    """
    import logging
    import shutil
    import time

    removed = []
    try:
        names = sorted(os.listdir(folder))
    except OSError:
        return removed
    now = time.time()
    for name in names:
        p = os.path.join(folder, name)
        try:
            if _temporary_is_dead(name, p, stale_after_s, now):
                if os.path.isdir(p):
                    shutil.rmtree(p)
                else:
                    os.remove(p)
                removed.append(Path(p))
            elif depth > 0 and os.path.isdir(p) and not os.path.islink(p):
                removed += remove_stale_temporaries(p, stale_after_s, depth - 1)
        except OSError:
            pass
    if removed and depth >= 0:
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
MIN_IMAGE_SIDE = 8  # pixels: a smaller image shows no person (read_image refuses it, naming the file)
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
    return image_header(data, where)[:2]


def image_header(data: bytes, where: str) -> tuple[int, int, int]:
    """(width, height, EXIF orientation 1..8) from an encoded image's header, as stored (before the orientation is
    applied); 1 where the file has no orientation tag. Nothing is decoded."""
    import io as _io

    from PIL import Image

    try:
        with Image.open(_io.BytesIO(data)) as im:
            w, h = int(im.size[0]), int(im.size[1])
            try:
                orientation = int(im.getexif().get(_EXIF_ORIENTATION, 1) or 1)
            except Exception:  # noqa: BLE001 - a damaged EXIF block: the pixels are still readable, keep them as stored
                orientation = 1
            return w, h, orientation if 1 <= orientation <= 8 else 1
    except Image.DecompressionBombError as exc:  # Pillow's own limit (over 2 x 89 Mpx): report ours
        raise ValueError(f"{where}: the header claims an image over the limit of "
                         f"{MAX_IMAGE_PIXELS / 1e6:.0f} megapixels ({exc})") from None
    except Exception as exc:  # noqa: BLE001 - any header problem: not an image we can read
        raise ValueError(f"{where}: not a readable image ({type(exc).__name__})") from None


_EXIF_ORIENTATION = 0x0112  # the EXIF tag: how the stored pixels must be turned to be seen upright


def apply_orientation(arr: np.ndarray, orientation: int) -> np.ndarray:
    """The stored pixels ``arr`` (H, W[, C]) turned upright as EXIF ``orientation`` (1..8) says (2: mirrored,
    3: 180 degrees, 4: flipped, 5: transposed, 6: turned 90 degrees clockwise, 7: transverse, 8: 90 anticlockwise);
    as Pillow's ``ImageOps.exif_transpose``."""
    if orientation == 2:
        arr = arr[:, ::-1]
    elif orientation == 3:
        arr = arr[::-1, ::-1]
    elif orientation == 4:
        arr = arr[::-1]
    elif orientation == 5:
        arr = np.swapaxes(arr, 0, 1)
    elif orientation == 6:
        arr = np.rot90(arr, k=-1)
    elif orientation == 7:
        arr = np.swapaxes(arr, 0, 1)[::-1, ::-1]
    elif orientation == 8:
        arr = np.rot90(arr, k=1)
    return np.ascontiguousarray(arr)


# libjpeg's warnings about damaged data (it decodes on, filling in grey): such a file is refused, not used as is
_JPEG_DAMAGE = ("Corrupt JPEG data", "Premature end of JPEG file")


def _truncated(data: bytes) -> str:
    """``"; the file looks truncated ..."`` for a JPEG or PNG that lacks its closing marker, else ``""``."""
    tail = data[-64:]
    if data.startswith(b"\xff\xd8") and b"\xff\xd9" not in tail:
        return "; the JPEG file looks truncated: no end-of-image marker. Copy or export it again"
    if data.startswith(b"\x89PNG") and b"IEND" not in tail:
        return "; the PNG file looks truncated: no IEND chunk. Copy or export it again"
    return ""


def _decode_checked(data: bytes, flag: int, where: str):
    """``cv2.imdecode(data, flag)``, refusing a JPEG that libjpeg reports damaged, and naming libpng's reason for a
    PNG it cannot decode. The libraries write these to the process's standard error, so fd 2 is caught for the
    call; anything else written there meanwhile is passed on."""
    import sys

    import cv2

    buf = np.frombuffer(data, np.uint8)
    jpeg, png = data.startswith(b"\xff\xd8"), data.startswith(b"\x89PNG")
    if not (jpeg or png):
        return cv2.imdecode(buf, flag)
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):  # no standard error to catch: decode without the check
        return cv2.imdecode(buf, flag)
    with tempfile.TemporaryFile() as caught:
        try:
            os.dup2(caught.fileno(), 2)
            arr = cv2.imdecode(buf, flag)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        caught.seek(0)
        lines = caught.read().decode("utf-8", "replace").splitlines()
    damage = [line.strip() for line in lines if line.strip().startswith(_JPEG_DAMAGE)]
    png_errors = [line.strip()[len("libpng error:"):].strip() for line in lines
                  if line.strip().startswith("libpng error:")]
    rest = "".join(line + "\n" for line in lines if not line.strip().startswith((*_JPEG_DAMAGE, "libpng error:")))
    if rest:
        os.write(2, rest.encode())
    if damage:
        raise ValueError(f"{where}: the JPEG data is damaged (libjpeg: {damage[0]}); the decoded picture would be "
                         "partly grey or shifted. Copy or export the photo again")
    if (arr is None or arr.size == 0) and png_errors:
        raise ValueError(f"{where}: not a readable image (libpng: {png_errors[0]}{_truncated(data)})")
    return arr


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
    w, h, orientation = image_header(data, where)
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
    arr = _decode_checked(data, flag | cv2.IMREAD_IGNORE_ORIENTATION, where)
    if arr is None or arr.size == 0:
        raise ValueError(f"{where}: not a readable image (OpenCV could not decode it{_truncated(data)})")
    arr = apply_orientation(arr, orientation)  # upright, as a phone's gallery shows it
    if orientation >= 5:
        w, h = h, w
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
    w, h, orientation = image_header(data, where)
    if w * h > MAX_IMAGE_PIXELS:
        raise ValueError(f"{where}: {w} x {h} pixels, over the limit of {MAX_IMAGE_PIXELS / 1e6:.0f} megapixels")
    arr = _decode_checked(data, cv2.IMREAD_UNCHANGED | cv2.IMREAD_IGNORE_ORIENTATION, where)
    if arr is None or arr.size == 0:
        raise ValueError(f"{where}: not a readable image (OpenCV could not decode it{_truncated(data)})")
    arr = apply_orientation(arr, orientation)  # as the image it belongs to is read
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
    if arr.ndim != 3 or arr.shape[2] not in (3, 4) or min(arr.shape[:2]) < MIN_IMAGE_SIDE:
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
        arr = imread(image)
        if min(arr.shape[:2]) < MIN_IMAGE_SIDE:
            raise ValueError(f"{image}: expected an (H, W, 3) image of at least {MIN_IMAGE_SIDE} x {MIN_IMAGE_SIDE} "
                             f"pixels, got {arr.shape[1]} x {arr.shape[0]} (too small to see a person in)")
        return arr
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
