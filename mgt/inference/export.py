"""Mesh export for viewers: coloured static meshes (OBJ / PLY / GLB) and animated vertex sequences (GLB).

* ``save_colored_mesh``: one mesh with optional per-vertex colours, vertex order and faces exactly as given. PLY
  (binary little-endian, float32 positions) and GLB (``write_animated_glb`` with one frame) store the colours as
  8-bit RGBA vertex colours; OBJ has no standard colour field and gets the common ``v x y z r g b`` extension
  (floats in [0, 1], 8 decimals) that trimesh, MeshLab and Blender read back. The same layouts trimesh writes,
  written here with numpy: importing trimesh costs a second of a photo's reconstruction (docs/experiments.md);
  tests read every file back with trimesh.
* ``write_animated_glb``: a sequence of frames in one topology (e.g. a reconstructed video) as a glTF 2.0 binary,
  written here with ``struct`` / ``json``: frame 0 is the base mesh and every later frame is a morph target holding
  its displacement from frame 0; an animation on the node's morph ``weights`` (STEP interpolation, keyframe ``k``
  at ``k / fps`` seconds) switches target ``k`` fully on at keyframe ``k``. The frames are read one at a time, so
  a ``numpy.memmap`` larger than memory works.
* ``read_animated_glb``: parse such a file back to ``(frames, faces, fps)``, to check a file or to reload it.

Meshes are ``vertices`` (n, 3) float and ``faces`` (m, 3) int; colours are (n, 3) floats in [0, 1] or uint8.
Inputs are checked (shape, NaN / inf, face indices in range) and a ``ValueError`` names the bad argument. Every
file goes through ``mgt.io.atomic_write``: on any error an existing file at the path is left untouched.
"""

from __future__ import annotations

import json
import math
import os
import struct
from pathlib import Path

import numpy as np

from mesh_ops.checks import check_faces, check_finite, check_mesh, check_real, to_numpy
from mgt.avatar.gltf import (
    ARRAY_BUFFER,
    CHUNK_BIN,
    CHUNK_JSON,
    ELEMENT_ARRAY_BUFFER,
    FLOAT,
    GLB_MAGIC,
    TRIANGLES,
    UINT8,
    UINT32,
    Layout,
    floats,
    pad4,
    parse_glb,
    read_accessor,
    write_step_weights,
)
from mgt.io import atomic_write

__all__ = ["MAX_ANIMATION_FRAMES", "read_animated_glb", "save_colored_mesh", "write_animated_glb"]

MAX_ANIMATION_FRAMES = 5000
"""Frame limit of ``write_animated_glb``: the STEP weights matrix alone is F * (F - 1) float32 (100 MB at 5000)."""

_MESH_SUFFIXES = ("obj", "ply", "glb")

# the GLB container's constants and helpers are shared with the rigged-avatar writer (mgt.avatar.gltf)
_GLB_MAGIC, _CHUNK_JSON, _CHUNK_BIN = GLB_MAGIC, CHUNK_JSON, CHUNK_BIN
_FLOAT, _UINT8, _UINT32 = FLOAT, UINT8, UINT32
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER, _TRIANGLES = ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, TRIANGLES
_pad4, _floats, _read_accessor = pad4, floats, read_accessor


# ---------------------------------------------------------------------------- input checks


def _check_mesh(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) float64 finite vertices and (m, 3) int64 faces indexing them."""
    return check_mesh(vertices, faces)


def _check_colors(colors, n: int) -> np.ndarray | None:
    """``None``, (n, 3) uint8, or (n, 3) float64 in [0, 1]."""
    if colors is None:
        return None
    c = to_numpy(colors, "colors")
    if c.shape != (n, 3):
        raise ValueError(f"colors: expected shape ({n}, 3) (one RGB colour per vertex), got {tuple(c.shape)}")
    if c.dtype == np.uint8:
        return np.ascontiguousarray(c)
    if not np.issubdtype(c.dtype, np.floating):
        raise ValueError(f"colors: expected uint8 or float values in [0, 1], got dtype {c.dtype}")
    c = c.astype(np.float64)
    check_finite(c, "colors")
    if c.min() < 0.0 or c.max() > 1.0:
        raise ValueError(f"colors: float colours must lie in [0, 1], found range [{c.min():g}, {c.max():g}]")
    return c


def _suffix(path: str | os.PathLike, allowed: tuple[str, ...]) -> str:
    suffix = Path(path).suffix.lstrip(".").lower()
    if suffix not in allowed:
        raise ValueError(f"path {str(path)!r}: unsupported suffix {Path(path).suffix!r}; expected one of "
                         + ", ".join(f".{s}" for s in allowed))
    return suffix


# ---------------------------------------------------------------------------- static meshes


def save_colored_mesh(path: str | os.PathLike, vertices, faces, colors=None) -> Path:
    """Write a triangle mesh with optional per-vertex colours atomically; the format comes from the suffix.

    Args:
        path: ``.obj``, ``.ply`` or ``.glb`` (case-insensitive); any other suffix raises ``ValueError``.
        vertices: (n, 3) float, finite.
        faces: (m, 3) int in [0, n). Vertex order and faces are written exactly as given (no merging).
        colors: ``None``, or (n, 3) per-vertex RGB as floats in [0, 1] or uint8. Stored as 8-bit vertex colours
            (floats are rounded to the nearest of 256 levels), alpha 255. PLY and GLB round-trip them exactly;
            OBJ gets the ``v x y z r g b`` extension (8 decimals), which trimesh reads back to the same uint8 values.

    Returns:
        The written path.
    """
    suffix = _suffix(path, _MESH_SUFFIXES)
    v, f = _check_mesh(vertices, faces)
    c = _check_colors(colors, len(v))
    if c is not None and c.dtype != np.uint8:
        c = np.rint(c * 255.0).astype(np.uint8)
    with np.errstate(over="ignore"):
        v32 = v.astype(np.float32)
    if not np.isfinite(v32).all():
        raise ValueError("vertices: values too large for float32")
    if suffix == "glb":
        return write_animated_glb(path, f, v[None], colors=c)
    data = _ply_bytes(v32, f, c) if suffix == "ply" else _obj_bytes(v, f, c)
    return atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))


def _ply_bytes(v: np.ndarray, f: np.ndarray, c: np.ndarray | None) -> bytes:
    """Binary little-endian PLY: float32 x y z (+ uchar red green blue alpha), faces as uchar-counted int32 lists."""
    props = ["property float x", "property float y", "property float z"]
    fields = [("xyz", "<f4", (3,))]
    if c is not None:
        props += [f"property uchar {k}" for k in ("red", "green", "blue", "alpha")]
        fields.append(("rgba", "u1", (4,)))
    header = "\n".join(["ply", "format binary_little_endian 1.0", "comment written by mgt",
                        f"element vertex {len(v)}", *props, f"element face {len(f)}",
                        "property list uchar int vertex_indices", "end_header"]) + "\n"
    verts = np.empty(len(v), dtype=fields)
    verts["xyz"] = v
    if c is not None:
        verts["rgba"] = _rgba(c)
    tris = np.empty(len(f), dtype=[("n", "u1"), ("idx", "<i4", (3,))])
    tris["n"] = 3
    tris["idx"] = f
    return header.encode("ascii") + verts.tobytes() + tris.tobytes()


def _obj_bytes(v: np.ndarray, f: np.ndarray, c: np.ndarray | None) -> bytes:
    """Wavefront OBJ: ``v x y z [r g b]`` (float64 positions and colours as floats in [0, 1], 8 decimals) and
    1-based ``f a b c``."""
    if c is None:
        rows, fmt = v, "v %.8f %.8f %.8f"
    else:
        rows, fmt = np.concatenate([v, c / 255.0], axis=1), "v %.8f %.8f %.8f %.8f %.8f %.8f"
    # one %-format over the whole array (the same text as a format per row, ~5x faster)
    lines = ((fmt + "\n") * len(rows)) % tuple(rows.ravel().tolist())
    tris = ("f %d %d %d\n" * len(f)) % tuple((f + 1).ravel().tolist())
    return ("# written by mgt\n" + lines + tris).encode("ascii")


# ---------------------------------------------------------------------------- animated GLB


def _displacement(frames: np.ndarray, k: int, base32: np.ndarray) -> np.ndarray:
    """(n, 3) float32 displacement of frame ``k`` from the stored (float32) base, checked to be finite."""
    frame = np.asarray(frames[k], dtype=np.float64)
    check_finite(frame, f"frames[{k}]")
    with np.errstate(over="ignore"):
        d = (frame - base32).astype(np.float32)
    if not np.isfinite(d).all():
        raise ValueError(f"frames[{k}]: displacement from frames[0] too large for float32")
    return d


def write_animated_glb(path: str | os.PathLike, faces, frames, fps: float = 30.0, colors=None) -> Path:
    """Write a vertex animation in one topology as an animated glTF 2.0 binary (morph targets), atomically.

    Layout: one node, one mesh, one triangle primitive with uint32 ``indices``, base ``POSITION`` = frame 0 and
    one morph target per frame 1..F-1 whose ``POSITION`` is that frame's displacement from frame 0 (no normals).
    ``mesh.weights`` are all 0; the animation has one channel on the node's ``weights`` with STEP interpolation,
    input times ``k / fps`` (k = 0..F-1) and output weights F x (F-1) where keyframe ``k`` has weight 1 on the
    target of frame ``k`` and 0 elsewhere. ``fps`` is also stored in the root ``extras``. A single frame (F == 1)
    gives a plain static mesh with no targets and no animation.

    Args:
        path: output path; the suffix must be ``.glb``.
        faces: (m, 3) int in [0, n).
        frames: (F, n, 3) float, finite, 1 <= F <= ``MAX_ANIMATION_FRAMES`` (5000). Any array-like; a
            ``numpy.memmap`` is read one frame at a time (twice: bounds first, then the data), so apart from
            O(n) per-frame buffers nothing of the size of the sequence is held in memory.
        fps: frames per second, positive and finite.
        colors: ``None``, or (n, 3) per-vertex colours ``COLOR_0``: floats in [0, 1] are stored as float VEC3,
            uint8 as normalized uint8 VEC4 (alpha 255).

    Returns:
        The written path.
    """
    _suffix(path, ("glb",))
    arr = to_numpy(frames, "frames")
    check_real(arr, "frames")
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(f"frames: expected a non-empty (F, n, 3) array, got shape {tuple(arr.shape)}")
    n_frames, n = int(arr.shape[0]), int(arr.shape[1])
    if n_frames > MAX_ANIMATION_FRAMES:
        raise ValueError(f"frames: {n_frames} frames is more than the {MAX_ANIMATION_FRAMES} supported (the STEP "
                         f"weights matrix grows as F * (F - 1)); split the sequence into several files")
    if isinstance(fps, bool) or not isinstance(fps, (int, float, np.integer, np.floating)):
        raise ValueError(f"fps: expected a positive number, got {fps!r}")
    fps = float(fps)
    if not math.isfinite(fps) or fps <= 0.0:
        raise ValueError(f"fps: expected a positive finite number, got {fps!r}")
    f = check_faces(faces, n).astype(np.uint32)
    c = _check_colors(colors, n)

    # Pass 1: validate every frame and collect the accessor bounds the JSON (written before the data) needs.
    base = np.asarray(arr[0], dtype=np.float64)
    check_finite(base, "frames[0]")
    with np.errstate(over="ignore"):
        base32 = base.astype(np.float32)
    if not np.isfinite(base32).all():
        raise ValueError("frames[0]: values too large for float32")
    bounds = [(base32.min(axis=0), base32.max(axis=0))]
    for k in range(1, n_frames):
        d = _displacement(arr, k, base32)
        bounds.append((d.min(axis=0), d.max(axis=0)))

    gltf, bin_length = _animated_gltf(n_frames, n, len(f), fps, c, bounds)
    json_bytes = json.dumps(gltf, separators=(",", ":")).encode("utf-8")
    json_bytes += b" " * (_pad4(len(json_bytes)) - len(json_bytes))
    bin_chunk = _pad4(bin_length)
    total = 12 + 8 + len(json_bytes) + 8 + bin_chunk

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            fh.write(struct.pack("<III", _GLB_MAGIC, 2, total))
            fh.write(struct.pack("<II", len(json_bytes), _CHUNK_JSON))
            fh.write(json_bytes)
            fh.write(struct.pack("<II", bin_chunk, _CHUNK_BIN))
            start = fh.tell()
            # Sections in bufferView order; every section size is a multiple of 4 bytes.
            fh.write(f.astype("<u4").tobytes())
            fh.write(base32.astype("<f4").tobytes())
            if c is not None:
                fh.write(_color_bytes(c))
            if n_frames > 1:
                for k in range(1, n_frames):
                    fh.write(_displacement(arr, k, base32).astype("<f4").tobytes())
                fh.write((np.arange(n_frames, dtype=np.float64) / fps).astype("<f4").tobytes())
                write_step_weights(fh, n_frames)
            written = fh.tell() - start
            if written != bin_length:  # pragma: no cover - internal consistency check
                raise RuntimeError(f"GLB writer: wrote {written} data bytes, expected {bin_length}")
            fh.write(b"\0" * (bin_chunk - bin_length))

    return atomic_write(path, write)


def _rgba(c: np.ndarray) -> np.ndarray:
    """(n, 3) uint8 colours -> (n, 4) with alpha 255."""
    return np.concatenate([c, np.full((len(c), 1), 255, dtype=np.uint8)], axis=1)


def _color_bytes(c: np.ndarray) -> bytes:
    if c.dtype == np.uint8:
        return _rgba(c).tobytes()
    return c.astype("<f4").tobytes()


def _animated_gltf(n_frames: int, n: int, m: int, fps: float, colors: np.ndarray | None,
                   bounds: list[tuple[np.ndarray, np.ndarray]]) -> tuple[dict, int]:
    """The glTF JSON of ``write_animated_glb`` and the byte length of its binary buffer (before padding)."""
    lay = Layout()
    add_view, add_accessor = lay.view, lay.accessor

    indices = add_accessor(add_view(m * 3 * 4, _ELEMENT_ARRAY_BUFFER), _UINT32, m * 3, "SCALAR")
    lo, hi = bounds[0]
    position = add_accessor(add_view(n * 12, _ARRAY_BUFFER), _FLOAT, n, "VEC3", min=_floats(lo), max=_floats(hi))
    attributes = {"POSITION": position}
    if colors is not None:
        if colors.dtype == np.uint8:
            view = add_view(n * 4, _ARRAY_BUFFER)
            attributes["COLOR_0"] = add_accessor(view, _UINT8, n, "VEC4", normalized=True)
        else:
            attributes["COLOR_0"] = add_accessor(add_view(n * 12, _ARRAY_BUFFER), _FLOAT, n, "VEC3")
    primitive: dict = {"attributes": attributes, "indices": indices, "mode": _TRIANGLES}
    mesh: dict = {"name": "mesh", "primitives": [primitive]}
    gltf: dict = {
        "asset": {"version": "2.0", "generator": "mgt.inference.export"},
        "extras": {"fps": fps, "frames": n_frames},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"name": "mesh", "mesh": 0}],
        "meshes": [mesh],
    }
    if n_frames > 1:
        n_targets = n_frames - 1
        # one view for all targets; glTF requires byteStride when vertex accessors share a view
        targets_view = add_view(n_targets * n * 12, _ARRAY_BUFFER, stride=12)
        primitive["targets"] = [
            {"POSITION": add_accessor(targets_view, _FLOAT, n, "VEC3", byte_offset=j * n * 12,
                                      min=_floats(bounds[j + 1][0]), max=_floats(bounds[j + 1][1]))}
            for j in range(n_targets)
        ]
        mesh["weights"] = [0.0] * n_targets
        times = (np.arange(n_frames, dtype=np.float64) / fps).astype(np.float32)
        t_in = add_accessor(add_view(n_frames * 4), _FLOAT, n_frames, "SCALAR",
                            min=[float(times[0])], max=[float(times[-1])])
        w_out = add_accessor(add_view(n_frames * n_targets * 4), _FLOAT, n_frames * n_targets, "SCALAR")
        gltf["animations"] = [{
            "name": "frames",
            "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
            "samplers": [{"input": t_in, "output": w_out, "interpolation": "STEP"}],
        }]
    gltf["buffers"] = [{"byteLength": lay.length}]
    gltf["bufferViews"] = lay.views
    gltf["accessors"] = lay.accessors
    return gltf, lay.length


# ---------------------------------------------------------------------------- reading


def read_animated_glb(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, float]:
    """Read a vertex animation written by ``write_animated_glb`` (or a similar morph-target GLB).

    The first mesh primitive gives the base positions and faces; frame ``k`` is the base plus the morph targets
    weighted by keyframe ``k`` of the first animation channel on that mesh's node ``weights`` (without such an
    animation: one frame, the base with ``mesh.weights``).

    Returns:
        ``frames`` (F, n, 3) float32, ``faces`` (m, 3) int64 and ``fps``: the value stored in the root ``extras``,
        else derived from the first two keyframe times, else 30.0.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: naming ``path`` if the file is not a well-formed GLB of that kind.
    """
    path = Path(path)
    data = path.read_bytes()
    try:
        return _parse_glb(data)
    except (KeyError, IndexError, TypeError, ValueError, struct.error, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a valid animated GLB ({type(exc).__name__}: {exc})") from exc


def _parse_glb(data: bytes) -> tuple[np.ndarray, np.ndarray, float]:
    gltf, binary = parse_glb(data)

    mesh_index = 0
    nodes = gltf.get("nodes", [])
    node_index = next((i for i, nd in enumerate(nodes) if "mesh" in nd), None)
    if node_index is not None:
        mesh_index = nodes[node_index]["mesh"]
    mesh = gltf["meshes"][mesh_index]
    prim = mesh["primitives"][0]
    if prim.get("mode", _TRIANGLES) != _TRIANGLES:
        raise ValueError(f"primitive mode {prim['mode']} is not TRIANGLES (4)")
    base = _read_accessor(gltf, binary, prim["attributes"]["POSITION"]).astype(np.float32)
    if base.ndim != 2 or base.shape[1] != 3:
        raise ValueError(f"POSITION accessor has shape {base.shape}, expected (n, 3)")
    n = len(base)
    if "indices" in prim:
        idx = _read_accessor(gltf, binary, prim["indices"]).reshape(-1)
    else:
        idx = np.arange(n)
    if idx.size % 3:
        raise ValueError(f"{idx.size} triangle indices is not a multiple of 3")
    faces = idx.astype(np.int64).reshape(-1, 3)
    if faces.size and (faces.min() < 0 or faces.max() >= n):
        raise ValueError(f"face indices outside [0, {n - 1}]")
    targets = [_read_accessor(gltf, binary, t["POSITION"]).astype(np.float32) for t in prim.get("targets", [])]
    for j, t in enumerate(targets):
        if t.shape != base.shape:
            raise ValueError(f"morph target {j} has shape {t.shape}, base POSITION has {base.shape}")
    n_targets = len(targets)

    times = None
    weights = np.asarray([mesh.get("weights", [0.0] * n_targets)], dtype=np.float32)
    for anim in gltf.get("animations", []):
        channel = next((ch for ch in anim.get("channels", []) if ch["target"].get("path") == "weights"
                        and ch["target"].get("node") == node_index), None)
        if channel is not None:
            sampler = anim["samplers"][channel["sampler"]]
            times = _read_accessor(gltf, binary, sampler["input"]).reshape(-1).astype(np.float64)
            out = _read_accessor(gltf, binary, sampler["output"]).reshape(-1).astype(np.float32)
            if sampler.get("interpolation", "LINEAR") == "CUBICSPLINE":
                raise ValueError("CUBICSPLINE weight animation is not supported")
            if out.size != len(times) * n_targets:
                raise ValueError(f"{out.size} output weights for {len(times)} keyframes x {n_targets} targets")
            weights = out.reshape(len(times), n_targets)
            break
    if weights.shape[1] != n_targets:
        raise ValueError(f"mesh.weights has {weights.shape[1]} entries for {n_targets} morph targets")

    frames = np.empty((len(weights), n, 3), dtype=np.float32)
    for k, w in enumerate(weights):
        frame = base.copy()
        for j in np.flatnonzero(w):
            frame += w[j] * targets[j]
        frames[k] = frame

    fps = gltf.get("extras", {}).get("fps") if isinstance(gltf.get("extras"), dict) else None
    if not (isinstance(fps, (int, float)) and not isinstance(fps, bool) and math.isfinite(fps) and fps > 0):
        fps = 30.0
        if times is not None and len(times) >= 2 and times[1] > times[0]:
            fps = 1.0 / float(times[1] - times[0])
    return frames, faces, float(fps)
