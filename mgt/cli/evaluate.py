"""``mgt evaluate``: the field's metrics for checkpoints and the body-estimate baseline."""

from __future__ import annotations

import argparse

from mgt.cli.args import count_int, int_in, output_folder, seed_int


def _cmd_video(args: argparse.Namespace) -> int:
    """``mgt evaluate --video CLIPS --pred PRED``: ``mgt.evaluation.video`` on clips with ground truth."""
    from mgt.evaluation.video import acceptance_table, evaluate_methods, write_results

    if args.data is not None or args.model:
        raise ValueError("--video: evaluates clips against predictions (--pred); it takes no DATA folder or --model")
    if args.pred is None:
        raise ValueError("--video: give --pred PRED (PRED/<method>/clip_NNNNN/vertices.npz, as `mgt video` writes)")
    methods = [m for m in (args.methods or "").split(",") if m] or None
    res = evaluate_methods(args.video, args.pred, methods, limit=args.count, samples=args.samples,
                           icp=not args.no_icp, stride=args.stride, progress=not args.no_progress)
    a, b = write_results(res, args.out)
    print(acceptance_table(res))
    print(f"wrote {a} and {b}")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from mgt.evaluation.evaluate import degrade_from_settings, evaluate, markdown_table

    if args.video is not None:
        return _cmd_video(args)
    if args.data is None:
        raise ValueError("evaluate: give a DATA folder (or --video CLIPS --pred PRED)")

    models = {}
    for item in args.model:
        name, sep, path = item.partition("=")
        if not sep:
            name, path = item.rsplit("/", 1)[-1].removesuffix(".pt"), item
        models[name] = path
    degrade = degrade_from_settings(args.degrade, "--degrade") if args.degrade else None
    res = evaluate(args.data, args.split, models, count=args.count, gt_body_upper_bound=not args.no_upper_bound,
                   heatmaps=tuple(args.heatmaps), out_dir=args.out, progress=not args.no_progress, start=args.start,
                   degrade=degrade, degrade_seed=args.degrade_seed)
    print(markdown_table(res))
    print(f"wrote {args.out}/results.json and results.md")
    return 0


def add_parsers(sub) -> None:
    ev = sub.add_parser("evaluate", help="P2S / Chamfer / normal error of models and baselines on a split",
                        description="Evaluate checkpoints and the body-estimate baseline on a data split "
                        "(with and without ICP alignment); writes results.json, results.md and heat maps. With "
                        "--video: video metrics of predictions on clips with ground truth (`mgt generate --clips`): "
                        "P2S / Chamfer with and without ICP, silhouette IoU, acceleration error, jitter, shape drift; "
                        "writes "
                        "video_results.json and video_results.md.")
    ev.add_argument("data", nargs="?", default=None, help="data folder given to `mgt generate`")
    ev.add_argument("--video", default=None, metavar="CLIPS",
                    help="a split folder of clips (`mgt generate ROOT --clips --split SPLIT`: ROOT/SPLIT)")
    ev.add_argument("--pred", default=None, metavar="PRED",
                    help="--video: predictions PRED/<method>/clip_NNNNN/vertices.npz (or PRED/clip_NNNNN/...)")
    ev.add_argument("--methods", default=None, metavar="A,B",
                    help="--video: the method folders under PRED (default: all)")
    ev.add_argument("--samples", type=int_in(100, 1_000_000), default=3000,
                    help="--video: surface samples per frame (default: %(default)s)")
    ev.add_argument("--stride", type=int_in(1, 10_000), default=1,
                    help="--video: surface metrics on every STRIDE-th frame (default: %(default)s)")
    ev.add_argument("--no-icp", action="store_true", help="--video: skip the ICP-aligned figures")
    ev.add_argument("--split", default="test")
    ev.add_argument("--model", action="append", default=[], metavar="[NAME=]CHECKPOINT",
                    help="a checkpoint to evaluate (repeatable)")
    ev.add_argument("--count", type=count_int, default=None, help="COUNT samples (default: all)")
    ev.add_argument("--start", type=int_in(0, 10_000_000), default=0,
                    help="first sample index (default 0); disjoint ranges in several processes split the work")
    ev.add_argument("--heatmaps", type=int_in(0, 10_000_000), nargs="*", default=[], metavar="INDEX",
                    help="samples to draw heat maps of")
    ev.add_argument("--no-upper-bound", action="store_true", help="skip the ground-truth-body runs")
    ev.add_argument("--out", type=output_folder, default="outputs/evaluate")
    ev.add_argument("--degrade", nargs="+", default=[], metavar="KEY=VALUE",
                    help="degrade every input as a photograph would arrive, with the training augmentation's "
                    "settings (e.g. blur=1.2 noise=0.03 jpeg=50 mask_jitter=2 brightness=0.25); the same degraded "
                    "inputs for every model, seeded by --degrade-seed")
    ev.add_argument("--degrade-seed", type=seed_int, default=0, help="seed of --degrade (default 0)")
    ev.add_argument("--no-progress", action="store_true")
    ev.set_defaults(func=_cmd_evaluate)

