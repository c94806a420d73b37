"""``mgt register`` and ``mgt register-dataset``: clothed scans -> meshes in the template topology (docs/register.md).

``mgt register SCAN --out DIR [--units m|cm|mm] [--up z|-y|...] [--image IMG --camera CAM]`` registers one scan
and writes it into DIR in the registered-data layout (``mgt.registration.export``), so that
``mgt train data.registered=DIR`` reads it. ``mgt register-dataset SCANS_DIR --out DIR [--workers N]`` does it
for every scan of a folder (images and cameras taken from ``SCANS_DIR/images/<id>.*`` and
``SCANS_DIR/cameras.json`` where they exist, renders otherwise), resumable: finished samples are skipped.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mgt.cli.args import int_in

SCAN_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")


def _register_one(job: tuple) -> tuple[str, dict | None, str | None]:
    """Worker: (scan path, out, sid, image, camera, units, up, fmt, threads) -> (sid, camera entry, error)."""
    scan, out, sid, image, camera, units, up, fmt, threads = job
    import warnings

    import torch

    from mgt.registration import register
    from mgt.registration.export import write_sample

    if threads is not None:  # (in a worker process; the serial path keeps the caller's setting)
        torch.set_num_threads(int(threads))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the report lists every warning
            result = register(scan, units=units, up=up)
        entry = write_sample(result, out, sid, image=image, camera=camera, fmt=fmt)
    except ValueError as exc:
        return sid, None, str(exc)
    return sid, entry, None


def run_register(args: argparse.Namespace) -> int:
    """``mgt register``: one scan. Returns the exit code (bad scans raise ValueError with a clear message)."""
    import warnings

    from mgt.registration import register
    from mgt.registration.export import merge_cameras, write_sample

    scan = Path(args.scan)
    sid = args.id or scan.stem
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # listed in the report and printed below
        result = register(scan, units=args.units, up=args.up, progress=not args.no_progress,
                          landmarks=args.landmarks)
    entry = write_sample(result, args.out, sid, image=args.image, camera=args.camera, fmt=args.format)
    merge_cameras(args.out, {sid: entry})
    rep = result.report
    q = rep["quality"]
    print(f"{scan}: {rep['verdict']}; scan reached {100 * q['scan_reached']:.1f} %, chamfer {q['chamfer_cm']:.2f} cm, "
          f"stretched faces {100 * q['stretched_faces']:.2f} %, {rep['seconds']['total']:.1f} s")
    for w in rep["warnings"]:
        print(f"  warning: {w}", file=sys.stderr)
    print(f"wrote {Path(args.out) / 'meshes' / f'{sid}.{args.format}'} and reports/{sid}.json")
    return 0


def _dataset_jobs(args) -> list[tuple]:
    src, out = Path(args.scans), Path(args.out)
    if not src.is_dir():
        raise FileNotFoundError(f"{src}: scan folder not found")
    scans = sorted(p for p in src.iterdir() if p.suffix.lower() in SCAN_SUFFIXES and p.is_file())
    if not scans:
        raise ValueError(f"{src}: no scans ({', '.join(SCAN_SUFFIXES)})")
    cams = src / "cameras.json"
    jobs = []
    for p in scans:
        sid = p.stem
        if (out / "meshes" / f"{sid}.{args.format}").is_file() and (out / "reports" / f"{sid}.json").is_file():
            continue  # done in an earlier run
        image = next((q for q in (src / "images" / f"{sid}{s}" for s in (".png", ".jpg", ".jpeg")) if q.is_file()),
                     None)
        camera = cams if image is not None and cams.is_file() else None
        if image is not None and camera is None:
            raise FileNotFoundError(f"{cams}: missing (needed for the image {image.name})")
        jobs.append((str(p), str(out), sid, image, camera, args.units, args.up, args.format, args.threads))
    return jobs


def run_register_dataset(args: argparse.Namespace) -> int:
    """``mgt register-dataset``: every scan of a folder; resumable; parallel over ``--workers`` processes."""
    from tqdm import tqdm

    from mgt.registration.export import merge_cameras

    out = Path(args.out)
    jobs = _dataset_jobs(args)
    # cameras of samples finished in earlier runs (their reports hold them) stay in cameras.json
    done = {}
    for rep in sorted((out / "reports").glob("*.json")) if (out / "reports").is_dir() else []:
        try:
            done[rep.stem] = json.loads(rep.read_text())["camera"]
        except (json.JSONDecodeError, KeyError):
            continue
    if done:
        merge_cameras(out, done)
    failed = {}
    bar = tqdm(total=len(jobs), desc="register-dataset", unit="scan", disable=args.no_progress)
    if args.workers > 1 and len(jobs) > 1:
        import multiprocessing as mp

        jobs = [(*j[:-1], j[-1] or 1) for j in jobs]

        with mp.get_context("spawn").Pool(args.workers) as pool:
            for sid, entry, err in pool.imap_unordered(_register_one, jobs):
                _collect(out, sid, entry, err, failed, bar)
    else:
        for job in jobs:
            _collect(out, *_register_one(job), failed, bar)
    bar.close()
    for sid, err in failed.items():
        print(f"{sid}: not registered: {err}", file=sys.stderr)
    print(f"{len(jobs) - len(failed)} scans registered, {len(failed)} failed, into {out}")
    return 1 if failed and len(failed) == len(jobs) else 0


def _collect(out, sid, entry, err, failed, bar):
    from mgt.registration.export import merge_cameras

    if err is None:
        merge_cameras(out, {sid: entry})
    else:
        failed[sid] = err
    bar.update(1)


def _common(p):
    p.add_argument("--out", required=True, help="output folder (registered-data layout, see docs/register.md)")
    p.add_argument("--units", choices=("m", "cm", "mm"), default=None, help="the scan's length unit (default: "
                   "detected from its height)")
    p.add_argument("--up", default=None, help="the scan's up axis: x, y, z, -x, -y or -z (default: detected)")
    p.add_argument("--format", choices=("ply", "obj"), default="ply", help="registered mesh format")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_parsers(sub) -> None:
    """Register ``register`` and ``register-dataset`` on an argparse sub-parsers object."""
    p = sub.add_parser("register", help="fit the template topology to a clothed scan (OBJ / PLY / GLB)",
                       description="Register a clothed 3D scan to the body template: clean it, fit the body model, "
                       "deform the template onto it, and write the mesh, the fitted body and a quality report in "
                       "the registered-data layout (mgt train data.registered=DIR).")
    p.add_argument("scan", help="the scan file (.obj, .ply, .glb)")
    p.add_argument("--image", default=None, help="the photo of the person (with --camera); default: a render")
    p.add_argument("--camera", default=None, help="camera JSON (K, R, t in the scan's axes, metres) for --image")
    p.add_argument("--id", default=None, help="sample id (default: the scan's file name stem)")
    p.add_argument("--landmarks", default=None, help="JSON of 3D COCO-17 keypoints in the scan file's axes and "
                   "unit, e.g. {\"left_shoulder\": [x, y, z], ...} (default: triangulated from renders)")
    _common(p)
    p.set_defaults(func=run_register)
    q = sub.add_parser("register-dataset", help="register every scan of a folder into the registered-data layout",
                       description="Register every scan in SCANS (images/<id>.png + cameras.json used where given, "
                       "renders by our renderer otherwise); resumable: finished samples are skipped.")
    q.add_argument("scans", help="folder of scans (<id>.obj / .ply / .glb; optional images/ and cameras.json)")
    q.add_argument("--workers", type=int_in(1, 256), default=1, help="parallel processes (default 1)")
    q.add_argument("--threads", type=int_in(1, 256), default=None,
                   help="torch threads per worker (default: 1 per worker with --workers > 1; torch's own otherwise)")
    _common(q)
    q.set_defaults(func=run_register_dataset)


__all__ = ["add_parsers", "run_register", "run_register_dataset"]
