"""Video evaluation on clips with ground truth (issue 36): run the baselines, measure them, print the acceptance table.

    python scripts/eval_video.py run  --clips data/clips/test --pred outputs/video_eval [--methods perframe,input]
    python scripts/eval_video.py eval --clips data/clips/test --pred outputs/video_eval [--methods ...] [--out DIR]

Methods (``PRED/<method>/<clip>/vertices.npz``, what ``mgt video`` writes):
    input      the input bodies' own trajectories: the estimate's vertices (``gt.npz`` ``est_vertices``), no network
    perframe   every frame alone: ``mgt video --bodies bodies.jsonl --camera cameras.jsonl`` with no masks and the
               options that tie frames together switched off (``--smooth-frames 0 --free-size`` where ``mgt video``
               has them); the network has no state across frames, and without masks there is no fit to warm-start
    perframe_fit  the same with ``--masks`` (the GT masks): the fit to the mask is warm-started from the previous
               frame by ``mgt.inference.video`` (not independent; slow: ~10 s a frame on 2 cores)
    bodies     ``mgt video --bodies ... --masks ...`` with its defaults (the temporal pipeline with given bodies)
    bodies_nofit  the same without masks (no fit to the mask: fast)
    photo      photo-only ``mgt video`` (no --bodies: detection, tracking, body fit, fit to the detected masks)
    perframe_temporal  ``perframe``'s vertices through the temporal post-processing ``mgt video`` applies by default
               since issue 36 part 2 (Gaussian smoothing, sigma 2 frames, then one size per clip), by its own library
               functions (``mgt.inference.temporal``): equal to ``bodies_nofit`` without running the network again
    <m>_smooth the One-Euro filter of ``mgt video --smooth`` with the CLI's defaults (min_cutoff 1 Hz, beta 0.5, not
               tuned on these clips) applied to the finished method ``<m>``'s vertices (e.g. ``perframe_smooth``:
               what ``mgt video --bodies --smooth`` gives, without running the network again)
Any other folder under PRED with the same layout is evaluated too when named in ``--methods``.
``run`` skips clips a method has finished (rerun to continue); ``--limit`` takes the first clips only.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
MGT = [sys.executable, "-m", "mgt.cli"]
RUNNERS = ("input", "perframe", "perframe_fit", "bodies", "bodies_nofit", "photo")


def _independent_flags() -> list[str]:
    """The ``mgt video`` options that switch off whatever ties frames together (the temporal smoothing and the one
    size per clip of issue 36), where this version of ``mgt video`` has them."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    text = subprocess.run([*MGT, "video", "--help"], cwd=ROOT, env=env, capture_output=True, text=True).stdout
    flags = []
    if "--smooth-frames" in text:
        flags += ["--smooth-frames", "0"]
    if "--free-size" in text:
        flags.append("--free-size")
    return flags


def _clips(clips_dir: Path, limit: int | None) -> list[Path]:
    from mgt.data.clips import list_clips

    found = list_clips(clips_dir)
    if not found:
        raise SystemExit(f"{clips_dir}: no clips (make them with `mgt generate ROOT --clips --split test`)")
    return found[:limit] if limit else found


def _command(method: str, clip: Path, out: Path) -> list[str] | None:
    v, cams = str(clip / "video.mp4"), str(clip / "cameras.jsonl")
    base = [*MGT, "video", v, "--camera", cams, "--out", str(out), "--no-overlay", "--no-progress"]
    if method == "perframe":
        return [*base, "--bodies", str(clip / "bodies.jsonl"), *_independent_flags()]
    if method == "perframe_fit":
        return [*base, "--bodies", str(clip / "bodies.jsonl"), "--masks", str(clip / "masks"), *_independent_flags()]
    if method == "bodies":
        return [*base, "--bodies", str(clip / "bodies.jsonl"), "--masks", str(clip / "masks")]
    if method == "bodies_nofit":
        return [*base, "--bodies", str(clip / "bodies.jsonl")]
    if method == "photo":
        return base
    return None


def _smooth(pred: Path, source: str, method: str, clips: list[Path]) -> None:
    """``PRED/<source>_smooth/<clip>/vertices.npz``: the One-Euro filter of ``mgt video --smooth`` (its defaults)
    on ``PRED/<source>/<clip>/vertices.npz``."""
    from mgt.inference.temporal import OneEuroFilter
    from mgt.io import atomic_write

    for clip in clips:
        src, out = pred / source / clip.name / "vertices.npz", pred / method / clip.name / "vertices.npz"
        if out.is_file() or not src.is_file():
            continue
        with np.load(src) as d:
            v, faces, fps = d["vertices"], d["faces"], float(d["fps"])
        filt = OneEuroFilter(min_cutoff=1.0, beta=0.5, fps=fps)
        seq = np.stack([filt(np.asarray(x, np.float64)) for x in v]).astype(np.float32)
        atomic_write(out, lambda tmp, seq=seq, faces=faces, fps=fps: np.savez(tmp, vertices=seq, faces=faces,
                                                                               fps=fps))
        print(f"{method} {clip.name}: filtered", flush=True)


def _temporal(pred: Path, clips: list[Path], sigma: float = 2.0) -> None:
    """``PRED/perframe_temporal/<clip>/vertices.npz``: what ``mgt video --bodies`` (no masks) makes of the independent
    per-frame outputs with its temporal defaults of issue 36 part 2, by the same library calls in the same order
    (``mgt.inference.temporal.gaussian_smooth`` with ``sigma`` frames, then ``constant_size`` on the rigid cores):
    the network has no state across frames, so this equals a rerun without the network's cost."""
    from mgt.body import get_body_model
    from mgt.inference import temporal
    from mgt.io import atomic_write

    parts = temporal.rigid_cores(get_body_model("anny").skinning_weights())
    for clip in clips:
        src, out = pred / "perframe" / clip.name / "vertices.npz", pred / "perframe_temporal" / clip.name
        if (out / "vertices.npz").is_file() or not src.is_file():
            continue
        with np.load(src) as d:
            raw, faces, fps = d["vertices"], d["faces"], float(d["fps"])
        seq = np.empty_like(raw)
        temporal.gaussian_smooth(raw, sigma, out=seq)
        temporal.constant_size(seq, parts, out=seq)
        atomic_write(out / "vertices.npz", lambda tmp, seq=seq, faces=faces, fps=fps: np.savez(
            tmp, vertices=seq, faces=faces, fps=fps))
        print(f"perframe_temporal {clip.name}: derived", flush=True)


def run(args) -> int:
    from mgt.data.clips import load_clip
    from mgt.io import atomic_write

    pred = Path(args.pred)
    for method in args.methods:
        if method == "perframe_temporal":
            _temporal(pred, _clips(Path(args.clips), args.limit))
            continue
        if method.endswith("_smooth") and method[: -len("_smooth")] in RUNNERS:
            _smooth(pred, method[: -len("_smooth")], method, _clips(Path(args.clips), args.limit))
            continue
        if method not in RUNNERS:
            raise SystemExit(f"--methods: run knows {RUNNERS}, got {method!r}")
        for clip in _clips(Path(args.clips), args.limit):
            out = pred / method / clip.name
            if (out / "vertices.npz").is_file():
                continue
            t0 = time.perf_counter()
            if method == "input":
                c = load_clip(clip)
                from mgt.body import get_body_model

                faces = get_body_model("anny").faces
                atomic_write(out / "vertices.npz", lambda tmp, c=c, faces=faces: np.savez(
                    tmp, vertices=c["est_vertices"], faces=np.asarray(faces, np.int32), fps=c["fps"]))
            else:
                cmd = _command(method, clip, out)
                env = {**os.environ, "PYTHONPATH": str(ROOT)}
                res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
                if res.returncode != 0:
                    print(f"{method} {clip.name}: failed ({res.returncode}): {res.stderr.strip()[-400:]}",
                          file=sys.stderr)
                    continue
            dt = time.perf_counter() - t0
            print(f"{method} {clip.name}: {dt:.1f} s", flush=True)
            atomic_write(out / "run.json", lambda tmp, dt=dt: Path(tmp).write_text(json.dumps({"seconds": dt})))
    return 0


def evaluate(args) -> int:
    from mgt.evaluation.video import acceptance_table, evaluate_methods, write_results

    res = evaluate_methods(Path(args.clips), Path(args.pred), args.methods, limit=args.limit,
                           samples=args.samples, icp=not args.no_icp, stride=args.stride, progress=True)
    out = Path(args.out) if args.out else Path(args.pred)
    a, b = write_results(res, out)
    print(acceptance_table(res))
    print(f"wrote {a} and {b}")
    if args.heatmap:
        from mgt.evaluation.video import heatmap_png, jitter_plot_png

        first = res["clips"][0]
        series = {}
        for method, r in res["methods"].items():
            p = heatmap_png(Path(args.clips) / first, Path(args.pred) / method / first / "vertices.npz",
                            out / f"heatmap_{method}_{first}.png")
            print(f"wrote {p}")
            series[method] = r["clips"][0]["per_frame"]["accel_mm"]
        fps = float(json.loads((Path(args.clips) / first / "clip.json").read_text())["fps"])
        print(f"wrote {jitter_plot_png(series, out / f'jitter_{first}.png', fps=fps)}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name in ("run", "eval"):
        p = sub.add_parser(name)
        p.add_argument("--clips", required=True, help="a split folder of `mgt generate --clips` (ROOT/SPLIT)")
        p.add_argument("--pred", required=True, help="PRED root: PRED/<method>/<clip>/vertices.npz")
        p.add_argument("--methods", type=lambda s: [m for m in s.split(",") if m], default=["input", "perframe"])
        p.add_argument("--limit", type=int, default=None, help="first LIMIT clips only")
        if name == "eval":
            p.add_argument("--samples", type=int, default=3000, help="surface samples per frame for P2S / Chamfer")
            p.add_argument("--stride", type=int, default=5,
                           help="surface metrics (P2S, Chamfer, ICP, IoU) on every STRIDE-th frame (default 5); the "
                           "trajectory metrics use every frame")
            p.add_argument("--no-icp", action="store_true", help="skip the ICP-aligned figures (faster)")
            p.add_argument("--out", default=None, help="where the results go (default: PRED)")
            p.add_argument("--heatmap", action="store_true", help="a heat map PNG of each method's first clip")
    args = ap.parse_args(argv)
    if args.cmd == "run":
        return run(args)
    return evaluate(args)


if __name__ == "__main__":
    sys.exit(main())
