"""What the web app accepts: an upload checked by its content (magic bytes, then decoded), never by its name.

``check_upload(data, name, limits)`` returns an ``Upload`` (the kind, a file suffix chosen by us, the size) or raises
``UploadError`` with a message for the page. Photos go through the CLI's own reader (``mgt.io.read_image``: header
first, a pixel-bomb header refused before decoding, damaged JPEG / truncated PNG refused, at least 8 x 8 pixels), so
the page refuses exactly what ``mgt reconstruct`` refuses, plus the app's own, smaller pixel limit. Videos: the
container's magic bytes, then OpenCV must open it and read a first frame; its length and frame size are limited.
The user's file name is used in messages only (``display_name``: cleaned, shortened); nothing on disk is named by it.
Torch-free.
"""

from __future__ import annotations

import os
import re
import unicodedata
from dataclasses import dataclass
from pathlib import Path


class UploadError(ValueError):
    """A refused upload; ``status`` is the HTTP status to answer with (400 bad input, 413 too large)."""

    def __init__(self, message: str, status: int = 400):
        super().__init__(message)
        self.status = int(status)


@dataclass(frozen=True)
class Limits:
    """Upload limits (defaults: a phone photo or a short clip fits, a decompression bomb does not)."""

    max_bytes: int = 40 * 2**20  # one upload, photo or video
    max_pixels: int = 50_000_000  # a photo's width x height (mgt.io's own limit is 178 Mpx)
    max_video_s: float = 20.0  # seconds of video
    max_video_frames: int = 300  # frames of video (whatever the frame rate)
    max_video_pixels: int = 1920 * 1088  # a video frame's width x height


PHOTO_SUFFIXES = {"png": ".png", "jpeg": ".jpg", "webp": ".webp", "bmp": ".bmp", "tiff": ".tif"}
VIDEO_SUFFIXES = {"mp4": ".mp4", "matroska": ".mkv", "avi": ".avi"}
ACCEPTED = "photos: PNG, JPEG, WebP, BMP, TIFF; videos: MP4 / MOV, WebM / MKV, AVI"


@dataclass(frozen=True)
class Upload:
    """A checked upload: ``kind`` "photo" or "video", ``format`` (png, jpeg, mp4, ...), ``suffix`` of the file we
    store it as (``input<suffix>``), ``bytes``; photos: ``width``, ``height``; videos also ``frames``, ``fps``."""

    kind: str
    format: str
    suffix: str
    bytes: int
    width: int = 0
    height: int = 0
    frames: int = 0
    fps: float = 0.0


def sniff(head: bytes) -> tuple[str, str] | None:
    """(kind, format) from a file's first bytes, or None when it is nothing we read. Only magic bytes count."""
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return "photo", "png"
    if head.startswith(b"\xff\xd8\xff"):
        return "photo", "jpeg"
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        return "photo", "webp"
    if head[:2] == b"BM" and len(head) >= 26:
        return "photo", "bmp"
    if head[:4] in (b"II*\x00", b"MM\x00*"):
        return "photo", "tiff"
    if head[4:8] == b"ftyp":
        return "video", "mp4"  # MP4, MOV, 3GP: the ISO base media file format
    if head.startswith(b"\x1a\x45\xdf\xa3"):
        return "video", "matroska"  # MKV, WebM
    if head[:4] == b"RIFF" and head[8:12] == b"AVI ":
        return "video", "avi"
    return None


_UNSAFE = re.compile(r"[\x00-\x1f\x7f<>\"'`\\/:*?|]+")


def display_name(name: str | None, limit: int = 80) -> str:
    """The user's file name as it may appear in messages and on the page: the last path part only, control and
    path characters replaced, at most ``limit`` characters; "upload" when nothing is left. Never used on disk."""
    text = unicodedata.normalize("NFC", str(name or ""))
    text = text.replace("\\", "/").rsplit("/", 1)[-1]
    text = _UNSAFE.sub("_", text).strip(" .")
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return text or "upload"


def check_name(name: str | None) -> str:
    """The upload's file name as given by the client, refused (``UploadError``) when it is path-like: a folder
    separator, ``..``, a NUL or another control character (a browser sends the plain name; nothing is ever stored
    under it either way). Returns the ``display_name``."""
    text = str(name or "")
    if any(c in text for c in "/\\") or text.strip() in (".", "..") or any(ord(c) < 32 or ord(c) == 127 for c in text):
        raise UploadError(f"{display_name(text)}: the file name {text[:80]!r} looks like a path; send the file under "
                          "its plain name (files are stored under the app's own names, never the sender's)")
    return display_name(text)


def check_upload(path: str | os.PathLike, name: str, limits: Limits = Limits()) -> Upload:
    """Check the uploaded file at ``path`` (already written by us, under our own name); ``name``: the display name.

    Raises:
        UploadError: empty, too large, not a photo or video we read, a photo the CLI would refuse (the CLI's own
            message, naming ``name``), over the pixel limit, or a video too long / too large / unreadable.
    """
    path = Path(path)
    size = path.stat().st_size
    if size == 0:
        raise UploadError(f"{name}: the file is empty (0 bytes)")
    if size > limits.max_bytes:
        raise UploadError(f"{name}: {size / 2**20:.1f} MiB, over the upload limit of {limits.max_bytes / 2**20:.0f} "
                          "MiB", 413)
    with open(path, "rb") as fh:
        head = fh.read(64)
    found = sniff(head)
    if found is None:
        raise UploadError(f"{name}: not a photo or video this app reads (by its content, whatever its name says; "
                          f"{ACCEPTED})")
    kind, fmt = found
    if kind == "photo":
        return _check_photo(path, name, fmt, size, limits)
    return _check_video(path, name, fmt, size, limits)


def _cli_words(exc: Exception, path: Path, name: str) -> str:
    """The reader's message with our stored path replaced by the user's name."""
    return str(exc).replace(str(path), name)


def _check_photo(path: Path, name: str, fmt: str, size: int, limits: Limits) -> Upload:
    from mgt.io import image_header, read_bytes, read_image

    try:
        w, h, _ = image_header(read_bytes(path, "image file"), name)
    except (ValueError, OSError) as exc:
        raise UploadError(_cli_words(exc, path, name)) from None
    if w * h > limits.max_pixels:
        raise UploadError(f"{name}: {w} x {h} pixels, over this app's limit of {limits.max_pixels / 1e6:.0f} "
                          "megapixels (scale the photo down, or start `mgt app --max-pixels ...`)", 413)
    try:
        img = read_image(path)  # the CLI's reader: decodes, refuses damaged data and too-small images
    except (ValueError, OSError) as exc:
        raise UploadError(_cli_words(exc, path, name)) from None
    return Upload("photo", fmt, PHOTO_SUFFIXES[fmt], size, width=int(img.shape[1]), height=int(img.shape[0]))


def _check_video(path: Path, name: str, fmt: str, size: int, limits: Limits) -> Upload:
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise UploadError(f"{name}: not a readable video (OpenCV could not open it)")
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        if w * h > limits.max_video_pixels:
            raise UploadError(f"{name}: video frames of {w} x {h} pixels, over this app's limit of "
                              f"{limits.max_video_pixels / 1e6:.1f} megapixels (scale it down)", 413)
        ok, frame = cap.read()
        if not ok or frame is None or min(frame.shape[:2]) < 8:
            raise UploadError(f"{name}: not a readable video (no frame could be decoded)")
        if frames <= 0:  # no count in the header: count them, up to the limit
            frames = 1
            while frames <= limits.max_video_frames and cap.grab():
                frames += 1
    finally:
        cap.release()
    seconds = frames / fps if fps > 0 else 0.0
    if frames > limits.max_video_frames or seconds > limits.max_video_s:
        raise UploadError(f"{name}: {frames} frames ({seconds:.1f} s), over this app's limit of "
                          f"{limits.max_video_frames} frames / {limits.max_video_s:g} s (cut it shorter; "
                          "`mgt video` has no limit)", 413)
    return Upload("video", fmt, VIDEO_SUFFIXES[fmt], size, width=w, height=h, frames=frames, fps=fps)


# ---------------------------------------------------------------------------- options
PHENOTYPE_NAMES = ("gender", "age", "muscle", "weight", "height", "proportions")  # Anny's (the shipped weights')


def parse_phenotype(text: str | None) -> list[tuple[str, float]]:
    """The page's phenotype field ("age=8y gender=1", commas or spaces between settings) as [(name, value)], with
    the CLI's rules (``mgt reconstruct --phenotype``): values in [0, 1], or years for the age (1..110 y). Raises
    ``UploadError`` naming the setting."""
    import math

    out: list[tuple[str, float]] = []
    for item in re.split(r"[\s,;]+", (text or "").strip()):
        if not item:
            continue
        key, sep, value = item.partition("=")
        key, value = key.strip().lower(), value.strip().lower()
        if not sep or not key or not value:
            raise UploadError(f"phenotype: expected NAME=VALUE (e.g. age=0.3, age=8y, gender=0), got {item!r}")
        if key not in PHENOTYPE_NAMES:
            raise UploadError(f"phenotype {key}: not a phenotype of this body model ({', '.join(PHENOTYPE_NAMES)})")
        if key in (k for k, _ in out):
            raise UploadError(f"phenotype {key}: given twice")
        years = value.endswith("y")
        try:
            number = float(value[:-1] if years else value)
        except ValueError:
            number = math.nan
        if not math.isfinite(number):
            raise UploadError(f"phenotype {item!r}: not a number")
        if years:
            if key != "age":
                raise UploadError(f"phenotype {item!r}: only age takes years (e.g. age=8y)")
            if not 1.0 <= number <= 110.0:
                raise UploadError(f"phenotype {item!r}: expected an age of 1 to 110 years")
            from mgt.data.phenotypes import age_value

            number = float(age_value(number))
        elif not 0.0 <= number <= 1.0:
            raise UploadError(f"phenotype {item!r}: phenotype values lie in [0, 1]"
                              + (" (or give years: age=8y)" if key == "age" else ""))
        out.append((key, number))
    return out


def parse_person(text: str | int | None) -> int | None:
    """The person field: empty (the surest person) or a 0-based index >= 0 (the page counts from 1)."""
    if text is None or str(text).strip() == "":
        return None
    try:
        value = int(str(text).strip())
    except ValueError:
        raise UploadError(f"person: expected a whole number >= 0, got {str(text)[:40]!r}") from None
    if value < 0 or value > 99:
        raise UploadError(f"person: expected a whole number from 0 to 99, got {value}")
    return value
