"""``mgt video``: reconstruct every frame of a video in the template topology, resumably.

Frames are read with OpenCV one at a time and reconstructed in batches (the network's cost per frame drops
with batching); raw per-frame vertices go to a memory-mapped array in ``OUT/.partial/`` and a small progress
file is replaced atomically after every batch, so an interrupted run continues from the last finished frame
(the same command again). Each batch's warm-start state of the fit to the masks (the last frame's, for the next
frame) is saved beside it, so a resumed run gives the same outputs, bit for bit, as one that was never interrupted
(the fit's only random draws are seeded per frame). When all frames are done the outputs are written into a staging
folder and renamed into place (``mgt.outputs``: a failed run leaves the previous outputs as they were, and only files
an earlier ``mgt video`` listed in ``OUT/.mgt-manifest.json`` are ever deleted):

    vertices.npz      frames x n x 3 float32 ``vertices``, the shared ``faces``, ``fps``
    sequence.glb      one mesh with a morph target per frame and a step animation (``mgt.inference.export``)
    overlay.mp4       the mesh rendered over each frame (longer side at most ``overlay_size`` pixels)
    frames/NNNNNN.ply optional per-frame meshes (``ply=True``)
    report.json       counts, timings and frames/s

Memory stays flat in the clip length: one batch of frames (crops) is held at a time, and the outputs are
written frame by frame from the memory map. An optional One-Euro filter (off by default) smooths the
vertex trajectories before the outputs are written, or a zero-phase Gaussian smoother (no lag: the clip is
finished when the outputs are written).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from mgt.config import to_dict
from mgt.inference.inputs import JsonlFile, body_vertices, read_camera, read_json, read_jsonl
from mgt.io import atomic_write, opencv_path, require_free_space, sha256_file, temp_prefix
from mgt.outputs import OutputLock, StagedOutputs, check_output_paths
from mgt.schemas import validate_body

PARTIAL = ".partial"
# checked before any work
OUTPUTS = ("vertices.npz", "sequence.glb", "sequence_textured.glb", "overlay.mp4", "report.json", f"{PARTIAL}/")
FIT_CHAINS = 2  # warm-start chains of the fit to the masks: frame k warm-starts from frame k - FIT_CHAINS, and the
# chains' frames are fitted at the same time, in threads with one torch thread each (the fit's small tensor operations
# use a second core poorly: 230 ms a frame with two torch threads, 150 ms with two chains; scripts/bench_video.py).
# Fixed, not the machine's core count: the outputs do not depend on the machine.
FAULT_ENV = "MGT_FAULT_AFTER_FRAME"  # fault injection for the resume tests: "N:SIGTERM" (SIGINT, SIGKILL, ...)


def output_paths(ply: bool = False) -> list[str]:
    """The paths (relative to ``--out``) a video run writes, for ``mgt.outputs.check_output_paths``."""
    return [*OUTPUTS, *(["frames/"] if ply else [])]


def _fault_injection(first: int, end: int) -> None:
    """With ``MGT_FAULT_AFTER_FRAME=N:SIGNAL`` set, send ``SIGNAL`` to this process once frame N (in ``first`` ..
    ``end - 1``, the batch just saved) is saved: a real signal at a chosen frame, for the resume tests."""
    spec = os.environ.get(FAULT_ENV)
    if not spec:
        return
    import signal

    frame, _, name = spec.partition(":")
    if first <= int(frame) < end:
        os.kill(os.getpid(), getattr(signal, name or "SIGTERM"))


def _save_warm(path: Path, warm: list | None) -> str | None:
    """Write the fit's warm-start states (one per chain, ``FIT_CHAINS``; each the ``fit_info["state"]`` of a frame:
    translation, coarse offsets, limb rotations, or None) to ``path`` (npz, exact float64); returns the file's name,
    or None (and no file) when there is no state."""
    if warm is None or all(w is None for w in warm):
        return None
    arrays = {}
    for k, w in enumerate(warm):
        if w is None:
            continue
        arrays[f"chain{k}_translation"] = np.asarray(w["translation"], dtype=np.float64)
        for i, c in enumerate(w["coarse"]):
            arrays[f"chain{k}_coarse_{i}"] = np.asarray(c, dtype=np.float64)
        if w.get("rotations") is not None:
            arrays[f"chain{k}_rotations"] = np.asarray(w["rotations"], dtype=np.float64)
    atomic_write(path, lambda tmp: np.savez(tmp, **arrays))
    return path.name


def _load_warm(path: Path) -> list:
    """The warm-start states ``_save_warm`` wrote (``FIT_CHAINS`` entries, None where a chain had none), as the
    torch tensors the fit returned. A file of an earlier version (one state, no chains) gives that state to every
    chain."""
    import torch

    def state(arrays: dict, prefix: str) -> dict | None:
        if f"{prefix}translation" not in arrays:
            return None
        n_coarse = sum(k.startswith(f"{prefix}coarse_") for k in arrays)
        return {"translation": torch.from_numpy(arrays[f"{prefix}translation"]),
                "coarse": [torch.from_numpy(arrays[f"{prefix}coarse_{i}"]) for i in range(n_coarse)],
                "rotations": torch.from_numpy(arrays[f"{prefix}rotations"]) if f"{prefix}rotations" in arrays
                else None}

    try:
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
        if "translation" in arrays:  # one state (an earlier version's file)
            return [state(arrays, "")] * FIT_CHAINS
        return [state(arrays, f"chain{k}_") for k in range(FIT_CHAINS)]
    except (OSError, ValueError, KeyError) as exc:
        raise ValueError(f"{path}: unreadable warm-start state of an unfinished run ({exc}); rerun with --restart "
                         "to start over") from None


def _open_video(path: Path):
    import cv2

    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such video file")
    with opencv_path(path) as name:
        cap = cv2.VideoCapture(name)
    if not cap.isOpened():
        raise ValueError(f"{path}: not a readable video (OpenCV could not open it)")
    return cap


def _digest(path: Path) -> str:
    """Short SHA-256 of a file (the job key of a resumable run)."""
    return sha256_file(path)[:16]


def _source_digest(recon) -> str:
    """Digest of the weights a Reconstructor was loaded from (its file's content), else its description."""
    src = Path(str(recon.source))
    return _digest(src) if src.is_file() else str(recon.source)


def _reserve(path: Path, n_bytes: int) -> None:
    """Allocate ``n_bytes`` of disk for ``path`` now, so that writing through a memory map can never hit a
    full disk (which would kill the process with SIGBUS); a full disk is a clear error here instead."""
    require_free_space(path.parent, n_bytes + (16 << 20), "the reconstruction of this video",
                       "free some space or choose another --out")
    if not hasattr(os, "posix_fallocate"):  # not on every system: the free-space check above has to do
        return
    fd = os.open(path, os.O_RDWR)
    try:
        os.posix_fallocate(fd, 0, n_bytes)
    except OSError as exc:
        raise OSError(f"{path}: could not reserve {n_bytes / 2**20:.0f} MiB ({exc.strerror}); free some space "
                      "or choose another --out") from None
    finally:
        os.close(fd)


def _cameras(camera, n_frames: int, width: int, height: int) -> list:
    """One Camera per frame from None, a JSON object (all frames) or a JSON Lines file (one per frame)."""
    if camera is None:
        return [read_camera(None, width, height)] * n_frames
    path = Path(camera)
    if path.suffix.lower() == ".jsonl":
        rows = read_jsonl(path)
        if len(rows) != n_frames:
            raise ValueError(f"{path}: {len(rows)} cameras for {n_frames} frames")
        for k, r in enumerate(rows):
            if "frame" in r and r["frame"] != k:
                raise ValueError(f"{path}: line {k + 1} has frame {r['frame']!r}, expected {k} (one camera per "
                                 "frame, in order)")
        return [read_camera(r, width, height, name=f"{path}: line {k + 1}", video=True) for k, r in enumerate(rows)]
    return [read_camera(read_json(path), width, height, name=str(path))] * n_frames


class _Bodies(JsonlFile):
    """The bodies file, validated line by line on the first pass; items come without the ``frame`` key."""

    def __getitem__(self, i: int) -> dict:
        row = super().__getitem__(i)
        row.pop("frame", None)
        return row


def _bodies(path: Path, body_model) -> JsonlFile:
    def check(k: int, r: dict) -> None:
        validate_body(r, f"{path}: frame {k}", body_model, video=True, vertex_count=False)
        if "frame" not in r:
            return
        if isinstance(r["frame"], bool) or not isinstance(r["frame"], int):
            raise ValueError(f"{path}: line {k + 1}: 'frame' must be an integer frame number, got {r['frame']!r}")
        if r["frame"] != k:
            raise ValueError(f"{path}: line {k + 1} has frame {r['frame']}, expected {k} (one body per frame, "
                             "in order)")

    return _Bodies(path, check)  # read frame by frame: the bodies of a long clip need not fit in memory


def _natural(path: Path) -> list:
    """Sort key that orders ``2.png`` before ``10.png`` (numbers compared as numbers)."""
    import re

    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


class _Masks:
    """Per-frame person masks from a folder of images (sorted by name), a list of image files (one per frame) or a
    mask video, read in frame order."""

    def __init__(self, source, n_frames: int):
        from mgt.io import IMAGE_SUFFIXES

        self.cap, self.files = None, None
        if isinstance(source, (list, tuple)):
            self.source, self.files = Path(source[0]).parent if source else Path("."), [Path(f) for f in source]
            if len(self.files) != n_frames:
                raise ValueError(f"{self.source}: {len(self.files)} mask images for {n_frames} frames")
            self.next = 0
            return
        source = self.source = Path(source)
        if source.is_dir():
            self.files = sorted((p for p in source.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=_natural)
            if len(self.files) != n_frames:
                raise ValueError(f"{source}: {len(self.files)} mask images for {n_frames} frames")
        else:
            self.cap = _open_video(source)
        self.next = 0

    def skip(self, count: int) -> None:
        for _ in range(count):
            self.read(self.next)

    def read(self, k: int) -> np.ndarray:
        import cv2

        from mgt.io import decode_mask, read_bytes

        if k != self.next:
            raise ValueError(f"{self.source}: masks are read in frame order (asked for {k}, next is {self.next})")
        self.next += 1
        if self.files is not None:
            return decode_mask(read_bytes(self.files[k], "mask file"), str(self.files[k]))
        ok, frame = self.cap.read()
        if not ok:
            raise ValueError(f"{self.source}: the mask video ended at frame {k}")
        return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) > 127

    def digest(self) -> str:
        if self.files is None:
            return _digest(self.source)
        h = hashlib.sha256()
        for f in self.files:
            h.update(_digest(f).encode())
        return h.hexdigest()[:16]

    def close(self) -> None:
        if self.cap is not None:
            self.cap.release()


def run_video(recon, video: str | Path, bodies: str | Path, out_dir: str | Path, camera=None, batch: int = 4,
              ply: bool = False, smooth: dict | None = None, overlay: bool = True, overlay_size: int = 512,
              progress: bool = True, restart: bool = False, masks=None, fit_cfg=None, one_size: bool = False,
              texture: bool = False) -> dict:
    """Reconstruct all frames of ``video``; see the module docstring for the outputs.

    Args:
        recon: ``mgt.inference.api.Reconstructor``; video: file OpenCV reads; bodies: JSON Lines, one body per frame
            (``mgt.inference.inputs`` formats); camera: None, a JSON camera for all frames or a JSONL file per frame.
        batch: frames per network pass; smooth: None, One-Euro parameters (``min_cutoff``, ``beta``,
            ``d_cutoff``) for the vertex trajectories, or ``{"method": "gaussian", "sigma": frames}`` for the
            zero-phase Gaussian smoother (``mgt.inference.temporal.gaussian_smooth``).
        restart: discard an unfinished run in ``out_dir`` instead of resuming it.
        masks: per-frame person masks (a folder of images, sorted by name, a list of image files, or a mask video):
            each frame's result is fitted to its mask (``mgt.fitting.image_fit``), warm-started from the previous
            frame's fit.
        fit_cfg: the ``ImageFitConfig`` of that fit.
        one_size: give the person one size over the clip (``mgt.inference.temporal.constant_size``: each frame
            scaled about its centroid to the clip's median size, after the smoothing), so that its height does not
            change between frames.
        texture: also write ``sequence_textured.glb``: the same sequence with one texture for the clip baked from
            its frames (``mgt.avatar.clip_texture``; the body model's UV layout).

    Resuming needs the same job: the contents of the video, bodies, camera and weights files and every
    option that changes an output; anything else is refused with a message naming what differs. A resumed run
    restores the saved warm-start state, so its outputs equal an uninterrupted run's bit for bit.
    Returns:
        the report (also written to ``out_dir/report.json``).
    Raises:
        OSError: an output path is in the way (a folder where a file goes, ...) or another run writes into
            ``out_dir``: before anything is written.
    """
    out_dir = Path(out_dir)
    if batch < 1:
        raise ValueError(f"batch: expected >= 1, got {batch}")
    smooth = _check_smooth(smooth)
    if overlay_size < 16:
        raise ValueError(f"overlay_size: expected >= 16 pixels, got {overlay_size}")
    check_output_paths(out_dir, output_paths(ply))
    with OutputLock(out_dir, "video"):
        return _run_video(recon, Path(video), Path(bodies), out_dir, camera, batch, ply, smooth, overlay,
                          overlay_size, progress, restart, masks, fit_cfg, one_size, texture)


def _check_smooth(smooth: dict | None) -> dict | None:
    """``run_video``'s ``smooth``, checked: None, One-Euro parameters or a Gaussian's ``sigma`` (frames)."""
    if not smooth:
        return None
    if not isinstance(smooth, dict):
        raise ValueError(f"smooth: expected None or a dict of filter parameters, got {smooth!r}")
    method = smooth.get("method", "one_euro")
    if method == "gaussian":
        sigma = smooth.get("sigma")
        if set(smooth) - {"method", "sigma"} or isinstance(sigma, bool) or not isinstance(sigma, (int, float)) \
                or not (np.isfinite(sigma) and sigma >= 0):
            raise ValueError(f"smooth: the Gaussian smoother takes one 'sigma' >= 0 (frames), got {smooth!r}")
        return None if sigma == 0 else {"method": "gaussian", "sigma": float(sigma)}
    if method != "one_euro" or set(smooth) - {"method", "min_cutoff", "beta", "d_cutoff"}:
        raise ValueError(f"smooth: expected One-Euro parameters (min_cutoff, beta, d_cutoff) or "
                         f"{{'method': 'gaussian', 'sigma': frames}}, got {smooth!r}")
    return smooth


def _read_progress(state_path: Path, job: dict) -> dict:
    """The progress file of an unfinished run of the same ``job`` ({"done", "warm", "fit"}); refuses another job's."""
    try:
        state = json.loads(state_path.read_text())
        old, done = state["job"], int(state["done"])
    except (ValueError, KeyError, TypeError):
        raise ValueError(f"{state_path}: unreadable progress file of an unfinished run; rerun with "
                         "--restart to start over") from None
    if old != job:
        what = ", ".join(k for k in sorted(set(job) | set(old)) if old.get(k) != job.get(k))
        raise ValueError(f"{state_path.parent.parent}: holds an unfinished run of another job ({what} differ); rerun "
                         "with --restart to start over, or choose another --out")
    return {"done": done, "warm": state.get("warm", "absent"), "fit": state.get("fit")}


def _new_fit_report() -> dict:
    return {"frames": 0, "accepted": 0, "iou_before": [], "iou_after": [], "verdicts": _verdict_counts(),
            "flagged": []}


def _verdict_counts() -> dict:
    return {"ok": 0, "doubtful": 0, "failed": 0}


def flagged_frames_text(fit: dict) -> str | None:
    """One sentence on a video report's doubtful and failed frames (``report["fit"]``), or None when none is."""
    counts, flagged = fit.get("verdicts") or {}, fit.get("flagged_frames") or []
    if not flagged:
        return None
    first = flagged[0]
    return (f"{counts.get('failed', 0)} frame(s) FAILED and {counts.get('doubtful', 0)} DOUBTFUL of "
            f"{sum(counts.values())} fitted (report.json, fit.flagged_frames); e.g. frame {first['frame']}: "
            + "; ".join(first["reasons"]))


def _judge_frame(fit_report: dict, frame: int, info: dict) -> None:
    """Count frame ``frame``'s verdict (``mgt.inference.verdict``, from its fit report ``info``) into
    ``fit_report``; a doubtful or failed one is listed with its reasons ([frame, verdict, reasons])."""
    from mgt.inference.verdict import figures_of, judge

    v = judge(figures_of(None, info))
    counts = fit_report.setdefault("verdicts", _verdict_counts())  # a progress file of an older version has none
    counts[v["verdict"]] += 1
    if v["verdict"] != "ok":
        fit_report.setdefault("flagged", []).append([int(frame), v["verdict"], v["reasons"]])


def _run_video(recon, video: Path, bodies: Path, out_dir: Path, camera, batch: int, ply: bool, smooth, overlay: bool,
               overlay_size: int, progress: bool, restart: bool, masks, fit_cfg, one_size: bool = False,
               texture: bool = False) -> dict:
    """``run_video`` under the output folder's lock."""
    import logging

    import cv2
    from tqdm import tqdm

    body_rows = _bodies(bodies, recon.body_model)
    mask_src = pool = None
    cap = _open_video(video)
    try:
        width, height = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        fps = float(cap.get(cv2.CAP_PROP_FPS)) or 30.0
        counted = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        n_frames = len(body_rows)
        if counted > 0 and counted != n_frames:
            raise ValueError(f"{video} has {counted} frames but {bodies} has {n_frames} bodies")
        cams = _cameras(camera, n_frames, width, height)
        mask_src = _Masks(masks, n_frames) if masks is not None else None
        n, faces = recon.body_model.n_vertices, recon.faces
        job = {"video": _digest(video), "bodies": _digest(bodies),
               "camera": None if camera is None else _digest(Path(camera)),
               "weights": _source_digest(recon), "frames": n_frames, "vertices": n,
               "ply": bool(ply), "smooth": smooth or None, "overlay": bool(overlay),
               "overlay_size": int(overlay_size) if overlay else None,
               "masks": None if mask_src is None else mask_src.digest(),
               "fit": None if mask_src is None else to_dict(fit_cfg) if fit_cfg is not None else "default"}
        if one_size:  # (only when asked: unfinished runs of earlier versions still resume)
            job["one_size"] = True
        if texture:
            job["texture"] = True
        part = out_dir / PARTIAL
        state_path = part / "progress.json"
        done, warm, fit_report = 0, None, _new_fit_report()
        if restart and part.exists():
            shutil.rmtree(part)
        if state_path.is_file():
            state = _read_progress(state_path, job)
            done, fit_report = state["done"], state["fit"] or fit_report
            if state["warm"] == "absent" and mask_src is not None and done:  # written by an older version
                logging.getLogger(__name__).warning("%s: the unfinished run saved no warm-start state: its next "
                                                    "frame starts cold", state_path)
            elif isinstance(state["warm"], str):
                warm = _load_warm(part / state["warm"])
        part.mkdir(parents=True, exist_ok=True)
        raw_path = part / "vertices.npy"
        if done == 0 or not raw_path.is_file():
            done, warm, fit_report = 0, None, _new_fit_report()
            raw = np.lib.format.open_memmap(raw_path, mode="w+", dtype=np.float32, shape=(n_frames, n, 3))
            _reserve(raw_path, raw.offset + raw.nbytes)
        else:
            raw = np.load(raw_path, mmap_mode="r+")
        if ply:
            (part / "frames").mkdir(parents=True, exist_ok=True)
        t_start = time.perf_counter()
        for j in range(done if done < n_frames else 0):  # skip finished frames without decoding them
            if not cap.grab():
                raise ValueError(f"{video}: ended at frame {j} while resuming ({n_frames} bodies)")
        if mask_src is not None:
            mask_src.skip(done if done < n_frames else 0)
        bar = tqdm(total=n_frames, initial=done, unit="frame", desc="video", disable=not progress)
        pool = ThreadPoolExecutor(FIT_CHAINS, thread_name_prefix="mgt-fit") if mask_src is not None else None
        k = done
        timing = {"network": 0.0, "prepare": 0.0, "fit": 0.0}
        per_frame = {"prepare": [], "network": [], "fit": []}  # seconds of each frame done in this run
        while k < n_frames:
            t0 = time.perf_counter()
            items, masks = [], []
            for j in range(k, min(n_frames, k + batch)):
                ok, frame = cap.read()
                if not ok:
                    raise ValueError(f"{video}: ended after {j} frames but {bodies} has {n_frames} bodies")
                rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
                masks.append(mask_src.read(j) if mask_src is not None else None)
                where = f"{bodies}: frame {j}"
                body, net_mask = body_rows[j], masks[-1] if recon.needs_mask else None
                if recon.needs_mask and net_mask is None:  # the network reads a mask: the detected person's
                    body = body_vertices(body, recon.body_model, name=where, video=True)
                    net_mask = recon.body_masks.find(rgb, cams[j], body, name=where)
                items.append(recon.prepare(rgb, body, cams[j], mask=net_mask, name=where))
            t1 = time.perf_counter()
            results = recon.reconstruct_batch(items)
            t_net = time.perf_counter() - t1
            timing["prepare"] += t1 - t0
            timing["network"] += t_net
            per_frame["prepare"] += [(t1 - t0) / len(results)] * len(results)
            per_frame["network"] += [t_net / len(results)] * len(results)
            if mask_src is not None:
                t2 = time.perf_counter()
                warm = warm if warm is not None else [None] * FIT_CHAINS
                for r0 in range(0, len(results), FIT_CHAINS):  # a round: the next frame of every chain at once
                    t3 = time.perf_counter()
                    js = list(range(r0, min(r0 + FIT_CHAINS, len(results))))
                    fitted = _fit_round(recon, pool, [(results[j], masks[j], warm[(k + j) % FIT_CHAINS])
                                                      for j in js], fit_cfg)
                    per_frame["fit"] += [(time.perf_counter() - t3) / len(js)] * len(js)
                    for j, r in zip(js, fitted, strict=True):
                        results[j] = r
                        info = r.fit_info
                        warm[(k + j) % FIT_CHAINS] = info.get("state") if info.get("accepted") else None
                        fit_report["frames"] += 1
                        fit_report["accepted"] += int(bool(info.get("accepted")))
                        fit_report["iou_before"].append(info.get("iou_before"))
                        fit_report["iou_after"].append(info.get("iou_after"))
                        _judge_frame(fit_report, k + j, info)
                timing["fit"] += time.perf_counter() - t2
            else:
                per_frame["fit"] += [0.0] * len(results)
            for j, r in enumerate(results):
                raw[k + j] = r.vertices.astype(np.float32)
            raw.flush()
            if ply:
                from mgt.inference.export import save_colored_mesh

                for j, r in enumerate(results):
                    save_colored_mesh(part / "frames" / f"{k + j:06d}.ply", r.vertices, faces)
            first, k = k, k + len(results)
            _save_progress(part, job, k, warm, fit_report)
            _fault_injection(first, k)
            bar.update(len(results))
            bar.set_postfix(fps=f"{(k - done) / max(time.perf_counter() - t_start, 1e-9):.2f}")
        bar.close()
        t_frames = time.perf_counter() - t_start
    finally:
        if pool is not None:
            pool.shutdown(wait=True)
        cap.release()
        if mask_src is not None:
            mask_src.close()
    with StagedOutputs(out_dir, "video") as stage:
        parts = None
        if one_size:
            from mgt.inference.temporal import rigid_cores

            parts = rigid_cores(recon.body_model.skinning_weights())
        report = _finish(raw_path, stage, faces, fps, video, cams, smooth, overlay, overlay_size, progress, parts,
                         texture=texture, body=recon.body_model)
        if ply:
            for j in range(n_frames):
                name = f"frames/{j:06d}.ply"
                staged = part / name
                if not staged.is_file() and (out_dir / name).is_file():  # an older version wrote frames in place
                    staged = out_dir / name
                stage.adopt(staged, name)
        if mask_src is not None:
            ious = [(a, b) for a, b in zip(fit_report["iou_before"], fit_report["iou_after"], strict=True)
                    if a is not None and b is not None]
            report["fit"] = {"frames": fit_report["frames"], "accepted": fit_report["accepted"],
                             "iou_before_mean": float(np.mean([a for a, _ in ious])) if ious else None,
                             "iou_after_mean": float(np.mean([b for _, b in ious])) if ious else None,
                             # frames judged in an older version's run before a resume are not counted
                             "verdicts": fit_report.get("verdicts"),
                             "flagged_frames": [{"frame": f, "verdict": v, "reasons": r}
                                                for f, v, r in fit_report.get("flagged", [])]}
        report.update({"frames": n_frames, "resumed_from": done, "fps_video": fps,
                       "reconstruct_seconds": t_frames, "frames_per_s": (n_frames - done) / max(t_frames, 1e-9),
                       "seconds_per_frame": {k: v / max(1, n_frames - done) for k, v in timing.items()},
                       "per_frame_s": per_frame})
        text = json.dumps(report, indent=2)
        atomic_write(stage.stage / "report.json", lambda tmp: Path(tmp).write_text(text))
        stage.commit()
    shutil.rmtree(out_dir / PARTIAL, ignore_errors=True)
    return report


def _fit_round(recon, pool, jobs: list, fit_cfg) -> list:
    """One frame of each warm-start chain fitted to its mask at once: ``jobs`` [(result, mask, warm)], one per chain,
    in ``pool``'s threads with torch on one thread each (set back afterwards). Returns the fitted results in order."""
    import torch

    if len(jobs) == 1:
        r, m, w = jobs[0]
        return [recon.fit(r, m, cfg=fit_cfg, warm=w)]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        futures = [pool.submit(recon.fit, r, m, cfg=fit_cfg, warm=w) for r, m, w in jobs]
        return [f.result() for f in futures]
    finally:
        torch.set_num_threads(threads)


def _save_progress(part: Path, job: dict, done: int, warm: list | None, fit_report: dict) -> None:
    """After a batch: the warm-start state for frame ``done`` (``warm-NNNNNN.npz``), then the progress file that
    names it (replaced atomically: a kill at any moment leaves a consistent pair), then older states go."""
    name = _save_warm(part / f"warm-{done:06d}.npz", warm)
    text = json.dumps({"job": job, "done": done, "warm": name, "fit": fit_report})
    atomic_write(part / "progress.json", lambda tmp: Path(tmp).write_text(text))
    for old in part.glob("warm-*.npz"):
        if old.name != name:
            old.unlink(missing_ok=True)


def _finish(raw_path: Path, stage: StagedOutputs, faces, fps: float, video: Path, cams, smooth, overlay: bool,
            overlay_size: int, progress: bool, parts=None, texture: bool = False, body=None) -> dict:
    """Filter (optional) and write vertices.npz, sequence.glb, overlay.mp4 and (``texture``) sequence_textured.glb
    from the raw memory map into the staging folder; the report's ``files`` name their final paths."""
    from mgt.inference.export import write_animated_glb

    t0 = time.perf_counter()
    raw = np.load(raw_path, mmap_mode="r")
    seq = raw
    if smooth:
        from mgt.inference.temporal import OneEuroFilter, gaussian_smooth

        params = {k: v for k, v in smooth.items() if k != "method"}
        seq = np.lib.format.open_memmap(raw_path.with_name("smoothed.npy"), mode="w+", dtype=np.float32,
                                        shape=raw.shape)
        _reserve(raw_path.with_name("smoothed.npy"), seq.offset + seq.nbytes)
        if smooth.get("method", "one_euro") == "gaussian":
            gaussian_smooth(raw, params["sigma"], out=seq)  # zero-phase, in blocks of vertices
        else:
            filt = OneEuroFilter(fps=fps, **params)
            for k in range(len(raw)):
                seq[k] = filt(np.asarray(raw[k]))
        seq.flush()
    size = None
    if parts is not None:  # one size for the clip, after the smoothing (which blurs sizes a little)
        from mgt.inference.temporal import constant_size

        src = seq
        if seq is raw:  # (the raw frames stay as they are: a rerun after a failure starts from them)
            seq = np.lib.format.open_memmap(raw_path.with_name("smoothed.npy"), mode="w+", dtype=np.float32,
                                            shape=raw.shape)
            _reserve(raw_path.with_name("smoothed.npy"), seq.offset + seq.nbytes)
        size = constant_size(src, parts, out=seq)
        seq.flush()
    if not all(np.isfinite(seq[k]).all() for k in range(len(seq))):  # frame by frame: no full-size temporary
        raise ValueError("video: non-finite vertices in the reconstruction (no outputs written)")
    # vertices.npz + sequence.glb (float32 vertex arrays each)
    out = stage.stage
    require_free_space(out, (3 if texture else 2) * raw.nbytes + (16 << 20), "writing the outputs",
                       "the finished frames are kept: free some space and rerun")
    files = {}
    files["npz"] = atomic_write(out / "vertices.npz", lambda tmp: np.savez(
        tmp, vertices=seq, faces=np.asarray(faces, dtype=np.int32), fps=np.float64(fps)))
    files["glb"] = write_animated_glb(out / "sequence.glb", faces, seq, fps=fps)
    texture_report = None
    if texture:
        from mgt.avatar.clip_texture import write_clip_sequence

        files["textured_glb"], texture_report = write_clip_sequence(out / "sequence_textured.glb", video, seq, faces,
                                                                    cams, fps=fps, body=body)
    if overlay:
        files["mp4"] = _write_overlay(out / "overlay.mp4", video, seq, faces, cams, fps, overlay_size,
                                      progress)
    return {"files": {k: str(stage.final(v)) for k, v in files.items()}, "write_seconds": time.perf_counter() - t0,
            "smooth": smooth or None, "one_size": size, "texture": texture_report}


def _write_overlay(path: Path, video: Path, seq, faces, cams, fps: float, max_side: int, progress: bool) -> Path:
    import cv2
    from tqdm import tqdm

    from mgt.render.views import overlay_image

    cap = _open_video(video)
    writer = None
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{temp_prefix(path.stem)}writing0.tmp.mp4")  # the shape remove_stale_temporaries knows
    try:
        with opencv_path(tmp) as tmp_name:  # OpenCV gets a name it can open, whatever the real one is
            for k in tqdm(range(len(seq)), unit="frame", desc="overlay", disable=not progress):
                ok, frame = cap.read()
                if not ok:
                    raise ValueError(f"{video}: ended at frame {k} while writing the overlay")
                img = overlay_image(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB), np.asarray(seq[k], dtype=np.float64),
                                    faces, cams[k], max_side=max_side)
                if writer is None:
                    writer = cv2.VideoWriter(tmp_name, cv2.VideoWriter_fourcc(*"mp4v"), fps, img.shape[1::-1])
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
