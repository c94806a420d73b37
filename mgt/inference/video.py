"""``mgt video``: reconstruct every frame of a video in the template topology, resumably.

Frames are read with OpenCV one at a time and reconstructed in batches (the network's cost per frame drops
with batching); raw per-frame vertices go to a memory-mapped array in ``OUT/.partial/`` and a small progress
file is replaced atomically after every batch, so an interrupted run continues from the last finished frame
(the same command again). When all frames are done the outputs are written, each atomically:

    vertices.npz      frames x n x 3 float32 ``vertices``, the shared ``faces``, ``fps``
    sequence.glb      one mesh with a morph target per frame and a step animation (``mgt.inference.export``)
    overlay.mp4       the mesh rendered over each frame (longer side at most ``overlay_size`` pixels)
    frames/NNNNNN.ply optional per-frame meshes (``ply=True``)
    report.json       counts, timings and frames/s

Memory stays flat in the clip length: one batch of frames (crops) is held at a time, and the outputs are
written frame by frame from the memory map. An optional One-Euro filter (off by default) smooths the
vertex trajectories before the outputs are written.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np

from mgt.inference.inputs import JsonlFile, read_camera, read_json, read_jsonl
from mgt.io import atomic_write

PARTIAL = ".partial"


def _open_video(path: Path):
    import cv2

    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such video file")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise ValueError(f"{path}: not a readable video (OpenCV could not open it)")
    return cap


def _digest(path: Path) -> str:
    """Short SHA-256 of a file, read in chunks (a bodies file of vertex arrays can be large)."""
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


def _file_sig(path: Path) -> str:
    st = path.stat()
    return f"{path.resolve()}:{st.st_size}:{int(st.st_mtime)}"


def _cameras(camera, n_frames: int, width: int, height: int) -> list:
    """One Camera per frame from None, a JSON object (all frames) or a JSON Lines file (one per frame)."""
    if camera is None:
        return [read_camera(None, width, height)] * n_frames
    path = Path(camera)
    if path.suffix.lower() == ".jsonl":
        rows = read_jsonl(path)
        if len(rows) != n_frames:
            raise ValueError(f"{path}: {len(rows)} cameras for {n_frames} frames")
        return [read_camera(r, width, height, name=f"{path}: frame {k}") for k, r in enumerate(rows)]
    return [read_camera(read_json(path), width, height, name=str(path))] * n_frames


def _bodies(path: Path) -> JsonlFile:
    def check(k: int, r: dict) -> None:
        if "frame" in r and int(r["frame"]) != k:
            raise ValueError(f"{path}: line {k + 1} has frame {r['frame']}, expected {k} (one body per frame, "
                             "in order)")

    return JsonlFile(path, check)  # read frame by frame: the bodies of a long clip need not fit in memory


def run_video(recon, video: str | Path, bodies: str | Path, out_dir: str | Path, camera=None, batch: int = 4,
              ply: bool = False, smooth: dict | None = None, overlay: bool = True, overlay_size: int = 512,
              progress: bool = True) -> dict:
    """Reconstruct all frames of ``video``; see the module docstring for the outputs.

    Args:
        recon: ``mgt.inference.api.Reconstructor``; video: file OpenCV reads; bodies: JSON Lines, one body per frame
            (``mgt.inference.inputs`` formats); camera: None, a JSON camera for all frames or a JSONL file per frame.
        batch: frames per network pass; smooth: None, or One-Euro parameters (``min_cutoff``, ``beta``,
            ``d_cutoff``) for the vertex trajectories.
    Returns:
        the report (also written to ``out_dir/report.json``).
    """
    import cv2
    from tqdm import tqdm

    video, bodies, out_dir = Path(video), Path(bodies), Path(out_dir)
    if batch < 1:
        raise ValueError(f"batch: expected >= 1, got {batch}")
    if overlay_size < 16:
        raise ValueError(f"overlay_size: expected >= 16 pixels, got {overlay_size}")
    body_rows = _bodies(bodies)
    cap = _open_video(video)
    try:
        width, height = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        fps = float(cap.get(cv2.CAP_PROP_FPS)) or 30.0
        counted = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        n_frames = len(body_rows)
        if counted > 0 and counted != n_frames:
            raise ValueError(f"{video} has {counted} frames but {bodies} has {n_frames} bodies")
        cams = _cameras(camera, n_frames, width, height)
        n, faces = recon.body_model.n_vertices, recon.faces
        job = {"video": _file_sig(video), "bodies": _digest(bodies),
               "camera": None if camera is None else _digest(Path(camera)),
               "weights": recon.source, "frames": n_frames, "vertices": n}
        part = out_dir / PARTIAL
        state_path = part / "progress.json"
        done = 0
        if state_path.is_file():
            state = json.loads(state_path.read_text())
            if state.get("job") != job:
                raise ValueError(f"{out_dir}: holds an unfinished run of another job (video, bodies, camera or "
                                 f"weights differ); remove {part} or choose another --out")
            done = int(state["done"])
        part.mkdir(parents=True, exist_ok=True)
        raw_path = part / "vertices.npy"
        if done == 0 or not raw_path.is_file():
            done = 0
            raw = np.lib.format.open_memmap(raw_path, mode="w+", dtype=np.float32, shape=(n_frames, n, 3))
        else:
            raw = np.load(raw_path, mmap_mode="r+")
        if ply:
            (out_dir / "frames").mkdir(parents=True, exist_ok=True)
        t_start = time.perf_counter()
        for j in range(done if done < n_frames else 0):  # skip finished frames without decoding them
            if not cap.grab():
                raise ValueError(f"{video}: ended at frame {j} while resuming ({n_frames} bodies)")
        bar = tqdm(total=n_frames, initial=done, unit="frame", desc="video", disable=not progress)
        k = done
        timing = {"network": 0.0, "prepare": 0.0}
        while k < n_frames:
            t0 = time.perf_counter()
            items = []
            for j in range(k, min(n_frames, k + batch)):
                ok, frame = cap.read()
                if not ok:
                    raise ValueError(f"{video}: ended after {j} frames but {bodies} has {n_frames} bodies")
                rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
                items.append(recon.prepare(rgb, body_rows[j], cams[j], name=f"{bodies}: frame {j}"))
            t1 = time.perf_counter()
            results = recon.reconstruct_batch(items)
            timing["prepare"] += t1 - t0
            timing["network"] += time.perf_counter() - t1
            for j, r in enumerate(results):
                raw[k + j] = r.vertices.astype(np.float32)
            raw.flush()
            if ply:
                from mgt.inference.export import save_colored_mesh

                for j, r in enumerate(results):
                    save_colored_mesh(out_dir / "frames" / f"{k + j:06d}.ply", r.vertices, faces)
            k += len(results)
            atomic_write(state_path, lambda tmp, k=k: Path(tmp).write_text(json.dumps({"job": job, "done": k})))
            bar.update(len(results))
            bar.set_postfix(fps=f"{(k - done) / max(time.perf_counter() - t_start, 1e-9):.2f}")
        bar.close()
        t_frames = time.perf_counter() - t_start
    finally:
        cap.release()
    report = _finish(raw_path, out_dir, faces, fps, video, cams, smooth, overlay, overlay_size, progress)
    report.update({"frames": n_frames, "resumed_from": done, "fps_video": fps,
                   "reconstruct_seconds": t_frames, "frames_per_s": (n_frames - done) / max(t_frames, 1e-9),
                   "seconds_per_frame": {k: v / max(1, n_frames - done) for k, v in timing.items()}})
    atomic_write(out_dir / "report.json", lambda tmp: Path(tmp).write_text(json.dumps(report, indent=2)))
    shutil.rmtree(out_dir / PARTIAL, ignore_errors=True)
    return report


def _finish(raw_path: Path, out_dir: Path, faces, fps: float, video: Path, cams, smooth, overlay: bool,
            overlay_size: int, progress: bool) -> dict:
    """Filter (optional) and write vertices.npz, sequence.glb and overlay.mp4 from the raw memory map."""
    from mgt.inference.export import write_animated_glb

    t0 = time.perf_counter()
    raw = np.load(raw_path, mmap_mode="r")
    seq = raw
    if smooth:
        from mgt.inference.temporal import OneEuroFilter

        filt = OneEuroFilter(fps=fps, **smooth)
        seq = np.lib.format.open_memmap(raw_path.with_name("smoothed.npy"), mode="w+", dtype=np.float32,
                                        shape=raw.shape)
        for k in range(len(raw)):
            seq[k] = filt(np.asarray(raw[k]))
        seq.flush()
    if not all(np.isfinite(seq[k]).all() for k in range(len(seq))):  # frame by frame: no full-size temporary
        raise ValueError("video: non-finite vertices in the reconstruction (no outputs written)")
    files = {}
    files["npz"] = atomic_write(out_dir / "vertices.npz", lambda tmp: np.savez(
        tmp, vertices=seq, faces=np.asarray(faces, dtype=np.int32), fps=np.float64(fps)))
    files["glb"] = write_animated_glb(out_dir / "sequence.glb", faces, seq, fps=fps)
    if overlay:
        files["mp4"] = _write_overlay(out_dir / "overlay.mp4", video, seq, faces, cams, fps, overlay_size,
                                      progress)
    return {"files": {k: str(v) for k, v in files.items()}, "write_seconds": time.perf_counter() - t0,
            "smooth": smooth or None}


def _write_overlay(path: Path, video: Path, seq, faces, cams, fps: float, max_side: int, progress: bool) -> Path:
    import cv2
    from tqdm import tqdm

    from mgt.render.views import overlay_image

    cap = _open_video(video)
    writer = None
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.mp4")
    try:
        for k in tqdm(range(len(seq)), unit="frame", desc="overlay", disable=not progress):
            ok, frame = cap.read()
            if not ok:
                raise ValueError(f"{video}: ended at frame {k} while writing the overlay")
            img = overlay_image(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB), np.asarray(seq[k], dtype=np.float64),
                                faces, cams[k], max_side=max_side)
            if writer is None:
                writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, img.shape[1::-1])
                if not writer.isOpened():
                    raise ValueError(f"{path}: OpenCV cannot write MP4 (mp4v) files here")
            writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        writer.release()
        writer = None
        os.replace(tmp, path)
    finally:
        cap.release()
        if writer is not None:
            writer.release()
        if tmp.exists():
            tmp.unlink()
    return path
