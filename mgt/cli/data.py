"""``mgt generate``, ``mgt preview``, ``mgt export-registered``: synthetic data commands."""

from __future__ import annotations

import argparse

from mgt.cli.args import count_int, image_path, int_in, output_folder, seed_int, size_px, workers_int


def _condition(text: str) -> str:
    """A test condition of ``mgt.data.conditions`` (names joined by "+" combine)."""
    from mgt.data.conditions import parse_condition

    try:
        parse_condition(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def generate_overrides(estimator: str | None, condition: str | None) -> list[str]:
    """``key=value`` overrides of ``--estimator`` (the preset's values, over the YAML file) and ``--condition``; the
    ``--set`` overrides come after them."""
    out = []
    if estimator is not None:
        import json

        from mgt.data.estimator import ESTIMATOR_PRESETS, EstimatorErrorConfig

        EstimatorErrorConfig.preset(estimator)  # ValueError naming the known presets
        defaults = EstimatorErrorConfig()
        # every field, so that the preset replaces an estimator section of the YAML file as a whole
        values = {k: ESTIMATOR_PRESETS[estimator].get(k, getattr(defaults, k)) for k in vars(defaults)}
        out += [f"estimator.{k}={json.dumps(list(v) if isinstance(v, tuple) else v)}" for k, v in values.items()]
    if condition is not None:
        out.append(f"condition={condition}")
    return out


def _cmd_clips(args: argparse.Namespace) -> int:
    """``mgt generate --clips`` / ``--crossing``: video clips with ground truth (``mgt.data.clips``)."""
    import json
    from pathlib import Path

    from mgt.config import load_config
    from mgt.data.clips import ClipConfig, crossing_clip, generate_clips

    if args.condition is not None:
        raise ValueError("--condition: the photo generator's test conditions do not apply to --clips / --crossing")
    if args.ray is not None:
        raise ValueError("--ray: clips are made in one process (they are cheap); drop --ray")
    over = generate_overrides(args.estimator, None) + [f"frames={args.frames}", f"fps={args.fps}"] + args.set
    cfg = load_config(ClipConfig, args.config, over)
    if args.crossing:
        made = 0
        for i in range(args.count):
            folder = Path(args.data) / args.split / f"crossing_{i:05d}"
            if (folder / "clip.json").is_file():
                continue
            info = crossing_clip(folder, frames=cfg.frames, fps=cfg.fps, width=cfg.width, height=cfg.height,
                                 seed=args.seed + i, supersample=cfg.supersample)
            made += 1
            print(json.dumps(info))
        print(f"{args.split}: {args.count} crossing clips under {Path(args.data) / args.split} ({made} made now)")
        return 0
    m = generate_clips(args.data, args.split, args.count, args.seed, cfg, progress=not args.no_progress)
    run = m["last_run"]
    print(f"{args.split}: {len(m['clips'])} clips of {cfg.frames} frames at {cfg.fps:g} fps, "
          f"{m['bytes'] / 2**20:.0f} MiB; this run made {run['generated']} in {run['seconds']:.1f} s")
    return 0


def _cmd_generate(args: argparse.Namespace) -> int:
    from mgt.config import load_config

    if args.clips or args.crossing:
        return _cmd_clips(args)
    from mgt.data.generate import GenerateConfig, generate_split

    cfg = load_config(GenerateConfig, args.config, generate_overrides(args.estimator, args.condition) + args.set)
    m = generate_split(args.data, args.split, args.count, args.seed, cfg, workers=args.workers,
                       progress=not args.no_progress, ray=args.ray)
    total = sum(s["count"] for s in m["shards"])
    run = m["last_run"]
    rate = run["generated"] / run["seconds"] if run["seconds"] > 0 else float("nan")
    print(f"{args.split}: {total} samples in {len(m['shards'])} shards, {m['bytes'] / 2**20:.0f} MiB; "
          f"this run made {run['generated']} in {run['seconds']:.1f} s ({rate:.2f} samples/s)")
    return 0


def _cmd_preview(args: argparse.Namespace) -> int:
    from mgt.data.preview import contact_sheet

    out = contact_sheet(args.data, args.split, args.out, count=args.count, columns=args.columns, size=args.size)
    print(f"wrote {out}")
    return 0


def _cmd_export_registered(args: argparse.Namespace) -> int:
    from mgt.body import get_body_model
    from mgt.data.dataset import ShardDataset
    from mgt.data.registered import export_registered

    ds = ShardDataset(args.data, args.split)
    samples = [ds.raw(i) for i in range(min(args.count, len(ds)))]
    faces = get_body_model(ds.body_model).faces
    print(f"wrote {len(samples)} samples to {export_registered(samples, args.out, faces)}")
    return 0


def add_parsers(sub) -> None:
    from mgt.data.conditions import condition_help

    gen = sub.add_parser(
        "generate",
        help="generate synthetic clothed-human training data",
        description="Render synthetic clothed humans (template topology) with body estimates, into shards under "
        "DATA/SPLIT. Resumable: finished shards are kept; rerun the same command to continue.\n\n"
        "Test conditions (--condition; names joined by '+' combine, e.g. waist_up+real_background):\n  "
        + condition_help().replace("\n", "\n  "),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    gen.add_argument("data", help="output data folder")
    gen.add_argument("--split", default="train", help="split name (default: %(default)s)")
    gen.add_argument("--count", type=count_int, default=2000, help="number of samples (default: %(default)s)")
    gen.add_argument("--seed", type=seed_int, default=0, help="base random seed (default: %(default)s)")
    gen.add_argument("--workers", type=workers_int, default=2, help="worker processes (default: %(default)s)")
    gen.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                     help="shards as tasks on a Ray cluster instead of --workers (the same bytes; no ADDRESS: a local "
                     "cluster; DATA on storage every node sees); needs pip install 'mgt[ray]' (docs/cluster.md)")
    gen.add_argument("--config", default=None, help="YAML file over the generator defaults")
    gen.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                     help="config overrides, e.g. width=512 clothing.fold_max=0.01")
    gen.add_argument("--estimator", default=None, metavar="NAME",
                     help="named body-estimator errors (EstimatorErrorConfig.preset): 'default' (an HMR-style "
                     "estimator, 5-15 %% depth error) or 'accurate' (a good modern HMR: 0-3 %% depth error, about half "
                     "the angle errors); over the YAML file, under --set")
    gen.add_argument("--condition", default=None, type=_condition, metavar="NAME",
                     help="test condition (listed above; default: 'default'); over the YAML file, under --set")
    gen.add_argument("--clips", action="store_true",
                     help="video clips with ground truth instead of photos: one person per clip moving smoothly "
                     "(walk, turn, arm swings, sitting down), a still or trucking camera, every frame's GT mesh, body, "
                     "mask and a body estimate with errors correlated over time (DATA/SPLIT/clip_NNNNN/; "
                     "docs/formats.md); --set takes mgt.data.clips.ClipConfig keys (e.g. width=512)")
    gen.add_argument("--crossing", action="store_true",
                     help="clips of two people walking past each other, one hiding the other briefly "
                     "(DATA/SPLIT/crossing_NNNNN/; for tracking tests)")
    gen.add_argument("--frames", type=int_in(3, 100_000), default=50,
                     help="--clips: frames per clip (default: %(default)s)")
    gen.add_argument("--fps", type=int_in(1, 240), default=25, help="--clips: frame rate (default: %(default)s)")
    gen.add_argument("--no-progress", action="store_true", help="no progress bar")
    gen.set_defaults(func=_cmd_generate)

    prev = sub.add_parser("preview", help="contact sheet of generated samples",
                          description="Write a PNG grid: image | mask | normal map | ground-truth mesh per sample.")
    prev.add_argument("data", help="data folder given to `mgt generate`")
    prev.add_argument("--split", default="train")
    prev.add_argument("--out", required=True, type=image_path, help="output PNG path")
    prev.add_argument("--count", type=int_in(1, 1024), default=16, help="samples (default: %(default)s)")
    prev.add_argument("--columns", type=int_in(1, 64), default=2, help="samples per row (default: %(default)s)")
    prev.add_argument("--size", type=size_px, default=128, help="panel size in pixels (default: %(default)s)")
    prev.set_defaults(func=_cmd_preview)

    exp = sub.add_parser("export-registered", help="write generated samples in the registered-data folder layout",
                         description="Export samples as images/, masks/, meshes/, bodies/ and cameras.json "
                         "(the layout `RegisteredDataset` reads; see datasets/README.md).")
    exp.add_argument("data")
    exp.add_argument("--split", default="test")
    exp.add_argument("--count", type=int_in(1, 10_000), default=2, help="samples (default: %(default)s)")
    exp.add_argument("--out", type=output_folder, required=True, help="output folder")
    exp.set_defaults(func=_cmd_export_registered)
