"""``mgt train``, ``mgt train-normals``, ``mgt export-weights``, ``mgt export-normals``."""

from __future__ import annotations

import argparse

from mgt.cli.args import int_in, weights_path


def _run_config(args: argparse.Namespace, cls):
    """(config, run folder) of ``mgt train`` / ``mgt train-normals``: a new run, or the run of ``--resume``."""
    from pathlib import Path

    from mgt.config import load_config
    from mgt.training.run_config import load_run_config

    if args.resume:
        return load_run_config(cls, args.resume, args.overrides), Path(args.resume)
    return load_config(cls, args.config, args.overrides), Path(args.run_dir)


def _main_rank() -> bool:
    """True unless this process is a non-zero rank of a ``torchrun`` group."""
    import os

    return os.environ.get("RANK", "0") == "0"


def _read_metrics(path):
    from mgt.inference.inputs import read_json

    if not path:
        return None
    from mgt.checkpoints import _check_metrics

    metrics = read_json(path)
    try:
        return _check_metrics(metrics)
    except ValueError as exc:
        raise ValueError(f"--metrics {path}: {exc}") from None


def _cmd_train(args: argparse.Namespace) -> int:
    from mgt.training.train import TrainConfig, train

    cfg, run_dir = _run_config(args, TrainConfig)
    summary = train(cfg, run_dir, resume=bool(args.resume), progress=not args.no_progress,
                    stop_after=args.stop_after)
    if _main_rank():  # under torchrun only rank 0 validates: the others' best value would read "inf"
        print(f"trained to step {summary['steps']}; best validation loss {summary['best_val_loss']:.5g}; "
              f"run folder {summary['run_dir']}")
    return 0


def _cmd_train_normals(args: argparse.Namespace) -> int:
    from mgt.training.normals import NormalTrainConfig, train_normals

    cfg, run_dir = _run_config(args, NormalTrainConfig)
    summary = train_normals(cfg, run_dir, resume=bool(args.resume), progress=not args.no_progress,
                            stop_after=args.stop_after)
    if _main_rank():
        print(f"{summary['steps']} steps; best validation angular error "
              f"{summary['best_val_angular_error_deg']:.2f} deg; checkpoints in {summary['run_dir']}/checkpoints")
    return 0


def _cmd_export_weights(args: argparse.Namespace) -> int:
    from mgt.checkpoints import export_weights

    print(f"wrote {export_weights(args.checkpoint, args.out, _read_metrics(args.metrics))}")
    return 0


def _cmd_export_normals(args: argparse.Namespace) -> int:
    from mgt.checkpoints import export_normal_weights

    print(f"wrote {export_normal_weights(args.checkpoint, args.out, _read_metrics(args.metrics))}")
    return 0


def _add_run_arguments(p: argparse.ArgumentParser, config_help: str, default_run_dir: str, example: str) -> None:
    """The argument block every training command shares (overrides, config, run folder, resume, time box)."""
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help=f"config overrides, e.g. {example}")
    p.add_argument("--config", default=None, help=config_help)
    p.add_argument("--run-dir", default=default_run_dir, help="output folder of a new run (default: %(default)s)")
    p.add_argument("--resume", default=None, metavar="RUN_DIR", help="continue the run in RUN_DIR exactly")
    p.add_argument("--stop-after", type=int_in(1, 1_000_000_000), default=None, metavar="N",
                   help="stop after N steps of this run")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _add_export_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", help="a checkpoint written by the training command (best.pt / last.pt)")
    p.add_argument("--out", required=True, type=weights_path, help="output weights file (.pt)")
    p.add_argument("--metrics", default=None, help="JSON file of evaluation figures to store beside the weights")


def add_parsers(sub) -> None:
    tr = sub.add_parser("train", help="train MGTNet",
                        description="Train MGTNet on data made by `mgt generate`. Multi-process: "
                        "`torchrun --nproc_per_node 2 -m mgt.cli train ...` (gloo backend on CPU).")
    _add_run_arguments(tr, "YAML file over the defaults of mgt.training.train.TrainConfig", "runs/default",
                       "steps=500 model.blocks=1")
    tr.set_defaults(func=_cmd_train)

    tn = sub.add_parser("train-normals", help="train the normal-map estimator",
                        description="Train the U-Net normal-map estimator on renders made by `mgt generate` "
                        "(loss 1 - cos inside the person mask); --resume continues exactly.")
    _add_run_arguments(tn, "YAML file over mgt.training.normals.NormalTrainConfig", "runs/normals",
                       "steps=500 model.base=24")
    tn.set_defaults(func=_cmd_train_normals)

    xw = sub.add_parser("export-weights", help="half-precision weights file from a training checkpoint",
                        description="Write a checkpoint's model in float16 with its configs and metrics (<= 20 MiB).")
    _add_export_arguments(xw)
    xw.set_defaults(func=_cmd_export_weights)

    xn = sub.add_parser("export-normals", help="half-precision normal-estimator weights from a checkpoint",
                        description="Write a normal-estimator checkpoint in float16 with its config (<= 10 MiB).")
    _add_export_arguments(xn)
    xn.set_defaults(func=_cmd_export_normals)
