"""``mgt app``: the local web page (``mgt.app``; needs the extra: pip install 'mgt[app]')."""

from __future__ import annotations

import argparse
import sys


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number 0..65535, got {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port number 0..65535, got {value}")
    return value


def _positive(kind):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
        return value

    return parse


def _cmd_app(args: argparse.Namespace) -> int:
    import importlib.util

    missing = [m for m in ("fastapi", "uvicorn", "python_multipart") if importlib.util.find_spec(m) is None]
    if missing:
        raise ValueError(f"mgt app needs the app extra ({missing[0]} is missing): pip install 'mgt[app]'")
    try:
        import fastapi  # noqa: F401
        import uvicorn  # noqa: F401
    except ImportError as exc:
        raise ValueError(f"mgt app needs the app extra ({exc.name} is missing): pip install 'mgt[app]'") from None
    from dataclasses import replace
    from pathlib import Path

    from mgt.app.server import AppConfig, bind_warning, find_three, is_loopback, serve
    from mgt.app.uploads import Limits

    limits = replace(Limits(), max_bytes=int(args.max_upload_mb * 2**20), max_pixels=int(args.max_pixels),
                     max_video_s=float(args.max_video_s))
    cfg = AppConfig(limits=limits, capacity=args.queue, weights=args.weights,
                    max_age_s=args.keep_days * 86400.0, max_bytes=int(args.keep_gb * 2**30),
                    allowed_hosts=["127.0.0.1", "localhost", "[::1]", "::1"] if is_loopback(args.host) else None)
    if args.data_dir is not None:
        cfg.data_dir = Path(args.data_dir)
    warning = bind_warning(args.host)
    if warning:
        print(warning, file=sys.stderr)
    if find_three() is None:
        print("warning: three.js is not installed (.tools/node_modules/three): the page works but shows no 3D "
              "viewer; run scripts/install_clients.sh", file=sys.stderr)

    def ready(url: str) -> None:
        print(f"mgt app: {url} (results in {cfg.data_dir}; the model loads in the background; Ctrl-C stops)",
              flush=True)

    try:
        serve(cfg, host=args.host, port=args.port, on_ready=ready)
    except KeyboardInterrupt:
        pass
    return 0


def add_parsers(sub) -> None:
    ap = sub.add_parser("app", help="a local web page: drop a photo or a short video, get the 3D avatar",
                        description="Start a local web server and print its URL. The page takes a photo (or a short "
                        "video), shows the progress of each stage, the detected people to choose from, the overlay, "
                        "the textured, rigged avatar in a 3D viewer with the result's warnings, and download buttons "
                        "(GLB, OBJ, PLY, JSON). One worker process holds the model; jobs wait in a bounded queue "
                        "(more are answered 'busy'). Results stay in --data-dir until removed on the page or until "
                        "the age / size limits. docs/app.md")
    ap.add_argument("--host", default="127.0.0.1",
                    help="address to listen on (default 127.0.0.1: this machine only; anything else is reachable "
                    "from the network, with no login, and is warned about)")
    ap.add_argument("--port", type=_port, default=7860, help="port (default %(default)s; 0: any free port)")
    ap.add_argument("--data-dir", default=None,
                    help="where jobs and results are kept (default $MGT_APP_DATA or ~/.cache/mgt/app)")
    ap.add_argument("--queue", type=_positive(int), default=4,
                    help="jobs taken at once, the running one included (default %(default)s); more get 'busy'")
    ap.add_argument("--weights", default=None, help="weights or checkpoint (default: the shipped weights)")
    ap.add_argument("--max-upload-mb", type=_positive(float), default=40.0,
                    help="largest upload in MiB (default %(default)s)")
    ap.add_argument("--max-pixels", type=_positive(int), default=50_000_000,
                    help="largest photo in pixels, width x height (default %(default)s)")
    ap.add_argument("--max-video-s", type=_positive(float), default=20.0,
                    help="longest video in seconds (default %(default)s; at most 300 frames)")
    ap.add_argument("--keep-days", type=_positive(float), default=7.0,
                    help="finished jobs older than this are removed (default %(default)s)")
    ap.add_argument("--keep-gb", type=_positive(float), default=4.0,
                    help="the oldest finished jobs are removed while all together take more (default %(default)s)")
    ap.set_defaults(func=_cmd_app)
