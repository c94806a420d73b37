"""glTF 2.0 binary (GLB) container: buffer views and accessors over one BIN chunk, written and read with numpy.

The pieces every GLB writer of the project shares (``mgt.inference.export``'s morph-target sequences and
``mgt.avatar.rigged``'s skinned avatars): the component-type and chunk constants, ``Buffer`` (collects byte
sections 4-byte aligned and the bufferView / accessor JSON that describes them), ``glb_bytes`` (header, JSON chunk
padded with spaces, BIN chunk padded with zeros), and on the reading side ``parse_glb`` and ``read_accessor``.
Facts from the glTF 2.0 specification: little-endian, matrices column-major, the JSON chunk first, every chunk
length a multiple of 4, vertex attribute elements 4-byte aligned.
"""

from __future__ import annotations

import json
import struct

import numpy as np

GLB_MAGIC = 0x46546C67  # b"glTF"
CHUNK_JSON = 0x4E4F534A  # b"JSON"
CHUNK_BIN = 0x004E4942  # b"BIN\0"

FLOAT, UINT8, UINT16, UINT32 = 5126, 5121, 5123, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
TRIANGLES = 4
COMPONENT_DTYPES = {5120: np.int8, UINT8: np.uint8, 5122: np.int16, UINT16: np.uint16, UINT32: np.uint32,
                    FLOAT: np.float32}
TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_KINDS = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}
_COMPONENTS = {np.dtype(d): c for c, d in COMPONENT_DTYPES.items()}


def pad4(n: int) -> int:
    """``n`` rounded up to a multiple of 4."""
    return (n + 3) & ~3


def floats(a) -> list[float]:
    """float32 values as JSON-exact Python floats (a float32 converts to float64 without rounding)."""
    return [float(x) for x in np.asarray(a, dtype=np.float32).ravel()]


def write_step_weights(fh, n_frames: int) -> None:
    """Write the morph-target weights of a STEP animation through ``n_frames`` frames to the open file ``fh``: keyframe
    k has weight 1 on target k - 1 (the target of frame k; frame 0 is the base mesh), 0 elsewhere: (F, F - 1)
    little-endian float32, one row at a time."""
    row = np.zeros(n_frames - 1, dtype="<f4")
    for k in range(n_frames):
        if k >= 1:
            row[k - 1] = 1.0
        fh.write(row.tobytes())
        if k >= 1:
            row[k - 1] = 0.0


class Layout:
    """The bufferViews and accessors of a buffer whose bytes are streamed later (frame after frame), by size only.

    ``view(nbytes, target, stride)`` reserves ``nbytes`` (4-byte aligned) and returns the view index;
    ``accessor(view, component, count, kind, byte_offset, **extra)`` describes data in a view and returns its index;
    ``length`` is the buffer's byte length so far (before the final padding). A writer then emits the sections in
    the same order, each padded to 4 bytes.
    """

    def __init__(self) -> None:
        self.views: list[dict] = []
        self.accessors: list[dict] = []
        self.length = 0

    def view(self, nbytes: int, target: int | None = None, stride: int | None = None) -> int:
        self.length = pad4(self.length)
        vw = {"buffer": 0, "byteOffset": self.length, "byteLength": int(nbytes)}
        if stride is not None:
            vw["byteStride"] = stride
        if target is not None:
            vw["target"] = target
        self.views.append(vw)
        self.length += int(nbytes)
        return len(self.views) - 1

    def accessor(self, view: int, component: int, count: int, kind: str, byte_offset: int = 0, **extra) -> int:
        acc = {"bufferView": view, "componentType": component, "count": count, "type": kind}
        if byte_offset:
            acc["byteOffset"] = byte_offset
        acc.update(extra)
        self.accessors.append(acc)
        return len(self.accessors) - 1


class Buffer:
    """One glTF buffer under construction: byte sections, their ``bufferViews`` and the ``accessors``.

    ``add_view(data)`` appends bytes (4-byte aligned) and returns the view index; ``add_accessor(array, ...)``
    appends a little-endian copy of an (count,) / (count, c) array with a view of its own and returns the accessor
    index. ``bytes()`` is the concatenated buffer, ``json()`` the three glTF arrays it needs.
    """

    def __init__(self) -> None:
        self.views: list[dict] = []
        self.accessors: list[dict] = []
        self._parts: list[bytes] = []
        self.length = 0

    def add_view(self, data: bytes, target: int | None = None, stride: int | None = None) -> int:
        pad = pad4(self.length) - self.length
        if pad:
            self._parts.append(b"\0" * pad)
            self.length += pad
        view = {"buffer": 0, "byteOffset": self.length, "byteLength": len(data)}
        if stride is not None:
            view["byteStride"] = stride
        if target is not None:
            view["target"] = target
        self._parts.append(bytes(data))
        self.length += len(data)
        self.views.append(view)
        return len(self.views) - 1

    def add_accessor(self, array, target: int | None = None, normalized: bool = False, bounds: bool = False,
                     kind: str | None = None) -> int:
        """Accessor of ``array`` (count,) or (count, c) (float32, uint8, uint16 or uint32); ``bounds``: store its
        per-component ``min`` / ``max`` (required for POSITION and animation inputs); ``kind`` overrides the type
        (e.g. "MAT4" for (count, 16))."""
        a = np.ascontiguousarray(array)
        if a.dtype not in _COMPONENTS:
            raise ValueError(f"accessor data: unsupported dtype {a.dtype}")
        width = 1 if a.ndim == 1 else int(a.shape[1])
        kind = kind or _KINDS[width]
        view = self.add_view(a.astype(a.dtype.newbyteorder("<")).tobytes(), target)
        acc = {"bufferView": view, "componentType": _COMPONENTS[a.dtype], "count": int(a.shape[0]), "type": kind}
        if normalized:
            acc["normalized"] = True
        if bounds:
            flat = a.reshape(len(a), -1)
            cast = floats if a.dtype == np.float32 else (lambda x: [int(v) for v in x])
            acc["min"], acc["max"] = cast(flat.min(axis=0)), cast(flat.max(axis=0))
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def bytes(self) -> bytes:
        return b"".join(self._parts)

    def json(self) -> dict:
        return {"buffers": [{"byteLength": self.length}], "bufferViews": self.views, "accessors": self.accessors}


def glb_bytes(gltf: dict, binary: bytes) -> bytes:
    """A complete GLB file: the 12-byte header, the JSON chunk (space-padded) and the BIN chunk (zero-padded)."""
    js = json.dumps(gltf, separators=(",", ":")).encode("utf-8")
    js += b" " * (pad4(len(js)) - len(js))
    bin_len = pad4(len(binary))
    total = 12 + 8 + len(js) + (8 + bin_len if binary else 0)
    out = [struct.pack("<III", GLB_MAGIC, 2, total), struct.pack("<II", len(js), CHUNK_JSON), js]
    if binary:
        out += [struct.pack("<II", bin_len, CHUNK_BIN), binary, b"\0" * (bin_len - len(binary))]
    return b"".join(out)


def parse_glb(data: bytes) -> tuple[dict, bytes]:
    """The JSON (dict) and BIN chunk (bytes, empty when absent) of a GLB file's bytes; ``ValueError`` if malformed."""
    if len(data) < 20:
        raise ValueError(f"file of {len(data)} bytes is too short for a GLB header")
    magic, version, length = struct.unpack_from("<III", data, 0)
    if magic != GLB_MAGIC:
        raise ValueError("bad magic (not a binary glTF file)")
    if version != 2:
        raise ValueError(f"glTF container version {version}, expected 2")
    if length != len(data):
        raise ValueError(f"header says {length} bytes, file has {len(data)}")
    json_len, json_type = struct.unpack_from("<II", data, 12)
    if json_type != CHUNK_JSON or 20 + json_len > len(data):
        raise ValueError("first chunk is not a complete JSON chunk")
    gltf = json.loads(data[20:20 + json_len].decode("utf-8"))
    if not isinstance(gltf, dict):
        raise ValueError("JSON chunk is not an object")
    binary = b""
    pos = 20 + pad4(json_len)
    if pos + 8 <= len(data):
        bin_len, bin_type = struct.unpack_from("<II", data, pos)
        if bin_type != CHUNK_BIN or pos + 8 + bin_len > len(data):
            raise ValueError("second chunk is not a complete BIN chunk")
        binary = data[pos + 8:pos + 8 + bin_len]
    return gltf, binary


def read_view(gltf: dict, binary: bytes, index: int) -> bytes:
    """The bytes of bufferView ``index`` (of buffer 0, the GLB's BIN chunk)."""
    view = gltf["bufferViews"][index]
    start, n = int(view.get("byteOffset", 0)), int(view["byteLength"])
    if view.get("buffer", 0) != 0 or start + n > len(binary):
        raise ValueError(f"bufferView {index}: outside the GLB's BIN chunk")
    return binary[start:start + n]


def read_accessor(gltf: dict, binary: bytes, index: int) -> np.ndarray:
    """Accessor ``index`` as a (count, components) (or (count,) for SCALAR) array; normalized ints scaled to [0, 1]."""
    if isinstance(index, bool) or not isinstance(index, int):
        raise ValueError(f"accessor index {index!r} is not an integer")
    acc = gltf["accessors"][index]
    if "sparse" in acc:
        raise ValueError(f"accessor {index}: sparse accessors are not supported")
    dtype = np.dtype(COMPONENT_DTYPES[acc["componentType"]]).newbyteorder("<")
    ncomp = TYPE_SIZES[acc["type"]]
    count = int(acc["count"])
    shape = (count,) if ncomp == 1 else (count, ncomp)
    if "bufferView" not in acc:
        return np.zeros(shape, dtype=dtype)
    view = gltf["bufferViews"][acc["bufferView"]]
    if view.get("buffer", 0) != 0:
        raise ValueError(f"accessor {index}: only the GLB's own buffer 0 is supported")
    view_start = int(view.get("byteOffset", 0))
    view_len = int(view["byteLength"])
    elem = dtype.itemsize * ncomp
    stride = int(view.get("byteStride", elem))
    start = view_start + int(acc.get("byteOffset", 0))
    need = stride * (count - 1) + elem if count else 0
    if count < 0 or stride < elem or start + need > view_start + view_len or view_start + view_len > len(binary):
        raise ValueError(f"accessor {index}: data lies outside its bufferView or the BIN chunk")
    arr = np.ndarray((count, ncomp), dtype=dtype, buffer=binary, offset=start, strides=(stride, dtype.itemsize))
    arr = arr.reshape(shape).copy()
    if acc.get("normalized") and dtype.kind in "iu":
        arr = arr.astype(np.float32) / np.float32(np.iinfo(dtype).max)
    return arr


__all__ = ["ARRAY_BUFFER", "Buffer", "CHUNK_BIN", "CHUNK_JSON", "COMPONENT_DTYPES", "ELEMENT_ARRAY_BUFFER", "FLOAT",
           "GLB_MAGIC", "TRIANGLES", "TYPE_SIZES", "UINT16", "UINT32", "UINT8", "floats", "glb_bytes", "pad4",
           "parse_glb", "read_accessor", "read_view"]
