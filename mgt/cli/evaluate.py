"""``mgt evaluate``: the field's metrics for checkpoints and the body-estimate baseline."""

from __future__ import annotations

import argparse

from mgt.cli.args import count_int, int_in, output_folder, seed_int


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from mgt.evaluation.evaluate import degrade_from_settings, evaluate, markdown_table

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
                        "(with and without ICP alignment); writes results.json, results.md and heat maps.")
    ev.add_argument("data", help="data folder given to `mgt generate`")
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

