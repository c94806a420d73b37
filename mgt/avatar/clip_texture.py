"""One texture for a video clip: an atlas baked from several frames, and a textured sequence GLB.

A reconstructed clip is one mesh in the template topology per frame, so every texel of the template's UV layout
(``mgt.avatar.uv``) is the same surface point in every frame. ``bake_clip_texture`` bakes one atlas from several
frames with the single-photo rules of ``mgt.avatar.texture`` (seen, mirrored, diffused, push-pull gutter), where
"seen" now means seen in *some* frame:

* ``mode="best"`` (default): each texel (and each vertex the diffusion starts from) takes its colour from the frame
  that sees it most squarely (largest cosine between its normal and the direction to that frame's camera, among
  the frames where it passes the visibility test): sharp, one frame per texel;
* ``mode="blend"``: the facing-weighted mean over the frames that see it, weights ``cos^power``: smoother where
  frames meet, blurred where the reconstruction moves between them.

``choose_frames`` picks which frames to bake from: greedily the frames that add most facing (the sum over vertices
of the best cosine so far), from evenly spaced candidates, so that a person turning round gives front, sides and
back. ``clip_texture_from_video`` reads those frames of a video file (OpenCV) and bakes. ``write_textured_sequence_glb``
writes the clip as one glTF 2.0 binary: one mesh (seams split as the avatar's, ``TEXCOORD_0``, the PNG embedded as
the base colour), frame 0 as ``POSITION`` and one morph target per later frame, played by a STEP animation of the
node's weights (the layout of ``mgt.inference.export.write_animated_glb``, which writes the untextured sequence),
streamed frame by frame so that a memory-mapped clip is never held in memory whole.
"""

from __future__ import annotations

import json
import math
import os
import struct
from pathlib import Path

import numpy as np

from mgt.avatar.texture import TEXTURE_SIZE, PhotoSampler, atlas_image, fill_atlas

CLIP_FRAMES = 8  # frames baked from by default
MAX_SEQUENCE_FRAMES = 5000  # as mgt.inference.export.MAX_ANIMATION_FRAMES (the STEP weights grow as F * (F - 1))
CLIP_MODES = ("best", "blend")


class ClipSampler:
    """Colour samples of surface points over several frames (``PhotoSampler`` per frame), combined by ``mode``.

    Calling it with ``tri`` (k, 3), ``bary`` (k, 3) and a minimum facing cosine returns colours (k, 3) in [0, 1] and
    (k,) bool seen (in at least one frame); ``last_frame`` then holds (k,) int the frame each came from (``best``;
    ``blend``: the frame of the largest weight), -1 where none.
    """

    def __init__(self, samplers: list[PhotoSampler], mode: str = "best", power: float = 4.0) -> None:
        if mode not in CLIP_MODES:
            raise ValueError(f"mode: expected one of {CLIP_MODES}, got {mode!r}")
        self.samplers, self.mode, self.power = samplers, mode, float(power)
        self.last_frame = np.zeros(0, np.int64)

    def __call__(self, tri, bary, min_facing: float) -> tuple[np.ndarray, np.ndarray]:
        k = len(tri)
        best_cos = np.full(k, -np.inf)
        frame = np.full(k, -1, np.int64)
        col = np.zeros((k, 3))
        wsum = np.zeros(k)
        for j, s in enumerate(self.samplers):
            c, ok, cos, _ = s(tri, bary, min_facing)
            score = np.where(ok, cos, -np.inf)
            better = score > best_cos
            if self.mode == "best":
                col[better] = c[better]
            else:
                w = np.where(ok, np.maximum(cos, 1e-3) ** self.power, 0.0)
                col += w[:, None] * c
                wsum += w
            frame[better] = j
            best_cos = np.maximum(best_cos, score)
        seen = frame >= 0
        if self.mode == "blend":
            col[seen] /= wsum[seen, None]
        self.last_frame = frame
        return col, seen


def _check_clip(frames_vertices, cameras, images, masks):
    v = np.asarray(frames_vertices, dtype=np.float64)
    if v.ndim != 3 or v.shape[2] != 3 or len(v) == 0:
        raise ValueError(f"frames_vertices: expected (T, n, 3) with T >= 1, got {v.shape}")
    if not np.isfinite(v).all():
        raise ValueError("frames_vertices: non-finite values")
    t = len(v)
    if len(cameras) != t or len(images) != t:
        raise ValueError(f"cameras / images: expected {t} of each (one per frame), got {len(cameras)} and "
                         f"{len(images)}")
    if masks is not None and len(masks) != t:
        raise ValueError(f"masks: expected {t} (one per frame) or None, got {len(masks)}")
    return v


def bake_clip_texture(frames_vertices, faces, corner_uv, cameras, images, masks=None, size: int = TEXTURE_SIZE,
                      mirror: np.ndarray | None = None, mode: str = "best", power: float = 4.0, tol_m: float = 0.02,
                      min_facing: float = 0.15, fill_min_facing: float | None = None) -> tuple[np.ndarray, dict]:
    """Bake one (size, size, 3) uint8 atlas from several frames of a clip (module docstring).

    Args:
        frames_vertices: (T, n, 3) the mesh in each chosen frame (world, template topology); faces: (m, 3);
            corner_uv: (m, 3, 2) glTF-convention UVs.
        cameras: T ``Camera``; images: T (H_t, W_t, 3) uint8 RGB frames of their camera's size; masks: None or T
            optional (H_t, W_t) bool person masks (an entry may be None).
        size: atlas side; mirror: optional (n,) ``mirror_map``; mode: ``"best"`` or ``"blend"``; power: the
            exponent of the blend's facing weights; tol_m / min_facing / fill_min_facing: as ``bake_texture``'s.
    Returns:
        texture (size, size, 3) uint8 and a report: the shares ``seen`` (in any frame), ``mirrored``, ``diffused``,
        ``unreached``, ``gutter`` as ``bake_texture``'s, ``frames`` T, ``mode``, ``frame_share`` (T floats: the share
        of the seen texels each frame gave) and ``seen_mean_rgb``.
    """
    v = _check_clip(frames_vertices, cameras, images, masks)
    f = np.asarray(faces, dtype=np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or f.min() < 0 or f.max() >= v.shape[1]:
        raise ValueError(f"faces: expected (m, 3) indices into {v.shape[1]} vertices")
    samplers = []
    for j in range(len(v)):
        try:
            samplers.append(PhotoSampler(v[j], f, cameras[j], images[j], None if masks is None else masks[j],
                                         tol_m))
        except ValueError as exc:
            raise ValueError(f"frame {j}: {exc}") from None
    sampler = ClipSampler(samplers, mode, power)
    frames_of_texels: list[np.ndarray] = []

    def sample(tri, bary, facing):
        out = sampler(tri, bary, facing)
        frames_of_texels.append(sampler.last_frame)
        return out

    seed_facing = min_facing if fill_min_facing is None else max(min_facing, fill_min_facing)
    col, info = fill_atlas(sample, f, v.shape[1], corner_uv, size, mirror, None, seed_facing, min_facing)
    seen = info["seen"]
    # fill_atlas samples the vertices, their mirror images (with a mirror map), then the texels
    texel_frames = frames_of_texels[2 if mirror is not None else 1]
    assert len(texel_frames) == len(seen)
    counts = np.bincount(texel_frames[seen], minlength=len(v)).astype(np.float64)
    report = {**info["report"], "frames": len(v), "mode": mode,
              "frame_share": (counts / max(counts.sum(), 1.0)).tolist(),
              "seen_mean_rgb": (col[seen].mean(axis=0) if seen.any() else np.full(3, 0.5)).tolist()}
    report.pop("front_back_vertices", None)
    return atlas_image(col, info["pixels"], info["face"]), report


def choose_frames(frames_vertices, faces, cameras, count: int = CLIP_FRAMES, candidates: int = 48,
                  visibility_side: int = 256) -> np.ndarray:
    """(<= count,) sorted int64 frame indices to bake a clip texture from.

    From ``candidates`` evenly spaced frames of ``frames_vertices`` ((T, n, 3) array-like, e.g. a memory map: only
    the candidates are read), greedily the frame that raises most the sum over vertices of the best facing cosine so
    far (a vertex counts where it is front-most in that frame's z-buffer at ``visibility_side`` px, 2 cm
    tolerance); stops early when no frame adds anything. The first pick is the frame that sees most squarely.
    """
    from mesh_ops.normals import vertex_normals
    from mgt.render.raster import face_ids

    t = len(frames_vertices)
    if t == 0:
        raise ValueError("frames_vertices: no frames")
    if len(cameras) != t:
        raise ValueError(f"cameras: expected {t} (one per frame), got {len(cameras)}")
    if count < 1:
        raise ValueError(f"count: expected >= 1, got {count}")
    f = np.asarray(faces, dtype=np.int64)
    cand = np.unique(np.linspace(0, t - 1, min(t, max(candidates, count))).round().astype(np.int64))
    scores = []
    for j in cand:
        v = np.asarray(frames_vertices[j], dtype=np.float64)
        cam = cameras[j]
        dcam = cam.resized(visibility_side)
        _, depth = face_ids(v, f, dcam, depth=True)
        uv, z = dcam.project(v)
        pix = np.rint(np.nan_to_num(uv, nan=-1.0, posinf=-1.0, neginf=-1.0)).astype(np.int64)
        inside = (z > 0) & (pix[:, 0] >= 0) & (pix[:, 0] < dcam.width) & (pix[:, 1] >= 0) & (pix[:, 1] < dcam.height)
        d = np.zeros(len(v))
        d[inside] = depth[pix[inside, 1], pix[inside, 0]]
        front = inside & (d > 0) & (z <= d + 0.02)
        to_cam = cam.center - v
        to_cam /= np.maximum(np.linalg.norm(to_cam, axis=1, keepdims=True), 1e-12)
        cos = (vertex_normals(v, f) * to_cam).sum(axis=1)
        scores.append(np.where(front, np.maximum(cos, 0.0), 0.0))
    s = np.array(scores)  # (C, n)
    best = np.zeros(s.shape[1])
    picked: list[int] = []
    for _ in range(min(count, len(cand))):
        gain = np.maximum(s - best, 0.0).sum(axis=1)
        gain[picked] = -1.0
        j = int(np.argmax(gain))
        if gain[j] <= 1e-9 and picked:
            break
        picked.append(j)
        best = np.maximum(best, s[j])
    return np.sort(cand[picked])


def read_video_frames(video, indices) -> list[np.ndarray]:
    """The frames ``indices`` (sorted, non-negative) of a video file as (H, W, 3) uint8 RGB, read in one pass."""
    import cv2

    want = sorted(int(i) for i in indices)
    path = Path(video)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such video file")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise ValueError(f"{path}: OpenCV cannot open it as a video")
    out: dict[int, np.ndarray] = {}
    try:
        k = 0
        for target in want:
            while k <= target:
                ok, frame = cap.read()
                if not ok:
                    raise ValueError(f"{path}: ended at frame {k}, frame {target} was asked for")
                if k == target:
                    out[target] = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
                k += 1
    finally:
        cap.release()
    return [out[i] for i in want]


def clip_texture_from_video(video, frames_vertices, faces, corner_uv, cameras, count: int = CLIP_FRAMES,
                            masks=None, **bake) -> tuple[np.ndarray, dict]:
    """``bake_clip_texture`` from ``count`` frames of a video file chosen by ``choose_frames``.

    Args:
        video: the clip's file; frames_vertices: (T, n, 3) array-like, one mesh per video frame (a memory map is
            fine: only the chosen and candidate frames are read); faces / corner_uv: the template's; cameras: T
            ``Camera`` of the video's frame size; masks: optional callable ``masks(frame_index) -> (H, W) bool or
            None``; bake: further keyword arguments of ``bake_clip_texture`` (``size``, ``mirror``, ``mode``, ...).
    Returns:
        the texture and ``bake_clip_texture``'s report with ``frame_indices`` (the frames baked from) added.
    """
    idx = choose_frames(frames_vertices, faces, cameras, count)
    images = read_video_frames(video, idx)
    verts = np.stack([np.asarray(frames_vertices[i], dtype=np.float64) for i in idx])
    tex, report = bake_clip_texture(verts, faces, corner_uv, [cameras[i] for i in idx], images,
                                    None if masks is None else [masks(int(i)) for i in idx], **bake)
    report["frame_indices"] = [int(i) for i in idx]
    return tex, report


def write_clip_sequence(path: str | os.PathLike, video, frames, faces, cameras, fps: float, body=None,
                        count: int = CLIP_FRAMES, size: int = TEXTURE_SIZE, masks=None, **bake) -> tuple[Path, dict]:
    """The video writer's one call: bake one texture for the clip from its video file and write the textured
    sequence GLB (``clip_texture_from_video`` + ``write_textured_sequence_glb``).

    Args:
        path: the ``.glb`` to write; video: the clip's file (frames read with OpenCV, RGB); frames: (T, n, 3)
            array-like, the reconstruction of every video frame (a memory map is fine); faces: (m, 3), the body
            model's template faces; cameras: T ``Camera`` of the video's frame size; fps: the clip's rate;
            body: the body model (default ``get_body_model("anny")``: its UV layout and mirror map); count: frames
            baked from; size: atlas side; masks: optional ``masks(frame_index) -> (H, W) bool or None``; bake:
            further ``bake_clip_texture`` keyword arguments.
    Returns:
        the written path and the texture report (``frame_indices``, shares, ``seconds``).
    """
    import time

    from mgt.avatar.texture import mirror_map
    from mgt.avatar.uv import template_corner_uvs

    t0 = time.perf_counter()
    if body is None:
        from mgt.body import get_body_model

        body = get_body_model("anny")
    f = np.asarray(faces)
    if f.shape != body.faces.shape or not np.array_equal(f, body.faces):
        raise ValueError("faces: the clip texture needs the body model's template faces (its UV layout)")
    corner_uv = template_corner_uvs(body)
    mirror = getattr(body, "_mgt_mirror_map", None)
    if mirror is None:
        mirror = body._mgt_mirror_map = mirror_map(body.template_vertices)
    bake.setdefault("mirror", mirror)
    tex, report = clip_texture_from_video(video, frames, f, corner_uv, cameras, count=count, masks=masks, size=size,
                                          **bake)
    report["seconds"] = time.perf_counter() - t0
    written = write_textured_sequence_glb(path, f, frames, corner_uv, tex, fps=fps, extras={"texture": report})
    return written, report


# ---------------------------------------------------------------------------- textured sequence GLB


def _sequence_gltf(n_frames: int, n: int, m: int, png_len: int, fps: float, bounds, extras: dict) -> dict:
    """The glTF JSON of ``write_textured_sequence_glb`` (its buffer's byteLength: the BIN data before padding)."""
    from mgt.avatar.gltf import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, FLOAT, TRIANGLES, UINT32, Layout, floats

    lay = Layout()
    view, accessor = lay.view, lay.accessor

    indices = accessor(view(m * 12, ELEMENT_ARRAY_BUFFER), UINT32, m * 3, "SCALAR")
    lo, hi = bounds[0]
    attrs = {"POSITION": accessor(view(n * 12, ARRAY_BUFFER), FLOAT, n, "VEC3", min=floats(lo), max=floats(hi)),
             "TEXCOORD_0": accessor(view(n * 8, ARRAY_BUFFER), FLOAT, n, "VEC2")}
    image_view = view(png_len)
    primitive = {"attributes": attrs, "indices": indices, "mode": TRIANGLES, "material": 0}
    mesh = {"name": "sequence", "primitives": [primitive]}
    gltf = {
        "asset": {"version": "2.0", "generator": "mgt.avatar.clip_texture"},
        "extras": {"fps": fps, "frames": n_frames, **extras},
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"name": "sequence", "mesh": 0}], "meshes": [mesh],
        "materials": [{"name": "clip", "pbrMetallicRoughness": {"baseColorTexture": {"index": 0},
                                                                "metallicFactor": 0.0, "roughnessFactor": 1.0}}],
        "images": [{"name": "texture", "bufferView": image_view, "mimeType": "image/png"}],
        "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}],
        "textures": [{"source": 0, "sampler": 0}],
    }
    if n_frames > 1:
        nt = n_frames - 1
        tv = view(nt * n * 12, ARRAY_BUFFER, stride=12)
        primitive["targets"] = [{"POSITION": accessor(tv, FLOAT, n, "VEC3", byte_offset=j * n * 12,
                                                      min=floats(bounds[j + 1][0]), max=floats(bounds[j + 1][1]))}
                                for j in range(nt)]
        mesh["weights"] = [0.0] * nt
        times = (np.arange(n_frames) / fps).astype(np.float32)
        t_in = accessor(view(n_frames * 4), FLOAT, n_frames, "SCALAR", min=[float(times[0])], max=[float(times[-1])])
        w_out = accessor(view(n_frames * nt * 4), FLOAT, n_frames * nt, "SCALAR")
        gltf["animations"] = [{"name": "frames", "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
                               "samplers": [{"input": t_in, "output": w_out, "interpolation": "STEP"}]}]
    gltf["buffers"] = [{"byteLength": lay.length}]
    gltf["bufferViews"] = lay.views
    gltf["accessors"] = lay.accessors
    return gltf


def write_textured_sequence_glb(path: str | os.PathLike, faces, frames, corner_uv, texture, fps: float = 30.0,
                                extras: dict | None = None) -> Path:
    """Write a clip in one topology with one texture as an animated glTF 2.0 binary, atomically.

    Args:
        path: output ``.glb`` path.
        faces: (m, 3) int in [0, n); frames: (F, n, 3) float array-like (e.g. a ``numpy.memmap``; read one frame at a
            time, twice), 1 <= F <= ``MAX_SEQUENCE_FRAMES``; corner_uv: (m, 3, 2) glTF-convention UVs per face corner
            (``mgt.avatar.uv.template_corner_uvs``); texture: (S, S, 3) uint8 RGB atlas (``bake_clip_texture``).
        fps: frames per second (positive, finite); extras: JSON-ready values added to the root ``extras`` (e.g.
            the texture report).
    Returns:
        the written path. Vertices on UV seams are duplicated (``mgt.avatar.uv.split_seams``: the first n are the
        template's in order); every frame moves a duplicate with its source vertex.
    """
    from mgt.avatar.build import png_bytes
    from mgt.avatar.gltf import CHUNK_BIN, CHUNK_JSON, GLB_MAGIC, pad4, write_step_weights
    from mgt.avatar.uv import check_textured, split_seams
    from mgt.io import atomic_write

    p = Path(path)
    if p.suffix.lower() != ".glb":
        raise ValueError(f"path: expected a .glb file, got {p.name}")
    if len(frames) == 0 or len(frames) > MAX_SEQUENCE_FRAMES:
        raise ValueError(f"frames: expected 1 to {MAX_SEQUENCE_FRAMES} frames, got {len(frames)}")
    first = np.asarray(frames[0], dtype=np.float64)
    if first.ndim != 2 or first.shape[1] != 3:
        raise ValueError(f"frames: expected (F, n, 3), got frames[0] of shape {first.shape}")
    n = len(first)
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer) or f.min() < 0 or f.max() >= n:
        raise ValueError(f"faces: expected (m, 3) integer indices into {n} vertices")
    cu, tex = check_textured(corner_uv, texture, len(f))
    if isinstance(fps, bool) or not isinstance(fps, (int, float, np.integer, np.floating)) or \
            not math.isfinite(float(fps)) or float(fps) <= 0:
        raise ValueError(f"fps: expected a positive finite number, got {fps!r}")
    fps = float(fps)
    source, uv, faces_out = split_seams(f, cu, n)
    n_out = len(source)
    png = png_bytes(tex)

    def frame(k: int) -> np.ndarray:
        a = np.asarray(frames[k], dtype=np.float64)
        if a.shape != (n, 3) or not np.isfinite(a).all():
            raise ValueError(f"frames[{k}]: expected finite ({n}, 3), got {a.shape}")
        return a

    base32 = first.astype(np.float32)
    if not np.isfinite(base32).all():
        raise ValueError("frames[0]: non-finite values (or too large for float32)")
    bounds = [(base32.min(axis=0), base32.max(axis=0))]
    for k in range(1, len(frames)):  # pass 1: check every frame, the bounds the JSON needs
        d = (frame(k) - base32).astype(np.float32)
        bounds.append((d.min(axis=0), d.max(axis=0)))
    gltf = _sequence_gltf(len(frames), n_out, len(faces_out), len(png), fps, bounds, extras or {})
    js = json.dumps(gltf, separators=(",", ":")).encode("utf-8")
    js += b" " * (pad4(len(js)) - len(js))
    bin_len = gltf["buffers"][0]["byteLength"]
    total = 12 + 8 + len(js) + 8 + pad4(bin_len)

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            fh.write(struct.pack("<III", GLB_MAGIC, 2, total))
            fh.write(struct.pack("<II", len(js), CHUNK_JSON))
            fh.write(js)
            fh.write(struct.pack("<II", pad4(bin_len), CHUNK_BIN))
            start = fh.tell()

            def section(data: bytes) -> None:
                fh.write(b"\0" * (pad4(fh.tell() - start) - (fh.tell() - start)))
                fh.write(data)

            section(faces_out.astype("<u4").tobytes())
            section(base32[source].astype("<f4").tobytes())
            section(uv.astype("<f4").tobytes())
            section(png)
            if len(frames) > 1:
                fh.write(b"\0" * (pad4(fh.tell() - start) - (fh.tell() - start)))
                for k in range(1, len(frames)):
                    fh.write((frame(k) - base32).astype(np.float32)[source].astype("<f4").tobytes())
                section((np.arange(len(frames)) / fps).astype("<f4").tobytes())
                fh.write(b"\0" * (pad4(fh.tell() - start) - (fh.tell() - start)))
                write_step_weights(fh, len(frames))
            written = fh.tell() - start
            if written != bin_len:  # pragma: no cover - internal consistency check
                raise RuntimeError(f"textured sequence GLB: wrote {written} data bytes, expected {bin_len}")
            fh.write(b"\0" * (pad4(bin_len) - bin_len))

    return atomic_write(p, write)


def read_textured_sequence_glb(path: str | os.PathLike) -> dict:
    """Read a file of ``write_textured_sequence_glb``: {"frames" (F, n', 3) float32 (seams split), "faces" (m, 3),
    "uv" (n', 2), "texture" (S, S, 3) uint8, "fps", "extras"}."""
    import cv2

    from mgt.avatar.gltf import parse_glb, read_accessor, read_view

    data = Path(path).read_bytes()
    try:
        gltf, binary = parse_glb(data)
        prim = gltf["meshes"][0]["primitives"][0]
        base = read_accessor(gltf, binary, prim["attributes"]["POSITION"])
        uv = read_accessor(gltf, binary, prim["attributes"]["TEXCOORD_0"])
        faces = read_accessor(gltf, binary, prim["indices"]).astype(np.int64).reshape(-1, 3)
        targets = [read_accessor(gltf, binary, t["POSITION"]) for t in prim.get("targets", [])]
        png = read_view(gltf, binary, gltf["images"][0]["bufferView"])
    except (KeyError, IndexError, TypeError, ValueError, struct.error) as exc:
        raise ValueError(f"{path}: not a textured sequence GLB ({type(exc).__name__}: {exc})") from exc
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    frames = np.stack([base] + [base + t for t in targets]).astype(np.float32)
    return {"frames": frames, "faces": faces, "uv": uv, "texture": cv2.cvtColor(img, cv2.COLOR_BGR2RGB),
            "fps": float(gltf.get("extras", {}).get("fps", 30.0)), "extras": gltf.get("extras", {})}


__all__ = ["CLIP_FRAMES", "CLIP_MODES", "ClipSampler", "bake_clip_texture", "choose_frames", "clip_texture_from_video",
           "read_textured_sequence_glb", "read_video_frames", "write_clip_sequence", "write_textured_sequence_glb"]
