"""Command-line entry point ``mgt``."""

from __future__ import annotations

import argparse
import logging
import sys


def _cmd_demo(args: argparse.Namespace) -> int:
    from mgt.checkpoints import DEFAULT_WEIGHTS
    from mgt.cli.demo import print_reconstruction_report, print_report, run_demo, run_reconstruction_demo

    weights = args.weights or (DEFAULT_WEIGHTS if DEFAULT_WEIGHTS.is_file() else None)
    if args.image is not None or args.body is not None:
        from mgt.cli.demo import run_image_demo

        if args.image is None or args.body is None:
            raise ValueError("--image and --body go together")
        print_reconstruction_report(run_image_demo(weights, args.image, args.body, args.out, camera=args.camera,
                                                   mask=args.mask))
    elif weights is not None:
        print_reconstruction_report(run_reconstruction_demo(weights, args.out, seed=args.seed))
    else:
        print_report(run_demo(args.out, seed=args.seed, bone_sigma=args.bone_sigma))
    return 0


def _cmd_generate(args: argparse.Namespace) -> int:
    from mgt.config import load_config
    from mgt.data.generate import GenerateConfig, generate_split

    cfg = load_config(GenerateConfig, args.config, args.set)
    m = generate_split(args.data, args.split, args.count, args.seed, cfg, workers=args.workers,
                       progress=not args.no_progress)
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
    faces = get_body_model(ds.manifest["body_model"] if ds.manifest else "anny").faces
    print(f"wrote {len(samples)} samples to {export_registered(samples, args.out, faces)}")
    return 0


def _run_config(args: argparse.Namespace, cls):
    """(config, run folder) of ``mgt train`` / ``mgt train-normals``: a new run, or the run of ``--resume``."""
    from pathlib import Path

    from mgt.config import load_config

    if args.resume:
        run_dir = Path(args.resume)
        cfg_path = run_dir / "config.yaml"
        if not cfg_path.is_file():
            raise FileNotFoundError(f"{cfg_path}: not a run folder (no config.yaml)")
        return load_config(cls, cfg_path, args.overrides), run_dir
    return load_config(cls, args.config, args.overrides), Path(args.run_dir)


def _read_metrics(path):
    from mgt.inference.inputs import read_json

    return read_json(path) if path else None


def _cmd_train(args: argparse.Namespace) -> int:
    from mgt.training.train import TrainConfig, train

    cfg, run_dir = _run_config(args, TrainConfig)
    summary = train(cfg, run_dir, resume=bool(args.resume), progress=not args.no_progress,
                    stop_after=args.stop_after)
    print(f"trained to step {summary['steps']}; best validation loss {summary['best_val_loss']:.5g}; "
          f"run folder {summary['run_dir']}")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from mgt.evaluation.evaluate import evaluate, markdown_table

    models = {}
    for item in args.model:
        name, sep, path = item.partition("=")
        if not sep:
            name, path = item.rsplit("/", 1)[-1].removesuffix(".pt"), item
        models[name] = path
    res = evaluate(args.data, args.split, models, count=args.count, gt_body_upper_bound=not args.no_upper_bound,
                   heatmaps=tuple(args.heatmaps), out_dir=args.out, progress=not args.no_progress)
    print(markdown_table(res))
    print(f"wrote {args.out}/results.json and results.md")
    return 0


def _cmd_export_weights(args: argparse.Namespace) -> int:
    from mgt.checkpoints import export_weights

    print(f"wrote {export_weights(args.checkpoint, args.out, _read_metrics(args.metrics))}")
    return 0


def _cmd_reconstruct(args: argparse.Namespace) -> int:
    from mgt.inference.api import Reconstructor

    recon = Reconstructor.from_pretrained(args.weights, normal_weights=args.normal_weights)
    out = recon.reconstruct(args.image, args.body, camera=args.camera, mask=args.mask, refine=args.refine,
                            normals=args.normals)
    files = out.save(args.out, image=args.image, mask=args.mask, overlay=not args.no_overlay)
    t = out.timings
    extra = f", refinement {t['refine']:.2f} s" if "refine" in t else ""
    print(f"reconstructed {args.image}: {len(out.vertices)} vertices / {len(out.faces)} faces (template topology) "
          f"in {t['total']:.2f} s (network + rebuild {t['network']:.2f} s{extra})")
    for kind, path in files.items():
        print(f"wrote {kind:8s} {path}")
    return 0


def _cmd_train_normals(args: argparse.Namespace) -> int:
    from mgt.training.normals import NormalTrainConfig, train_normals

    cfg, run_dir = _run_config(args, NormalTrainConfig)
    summary = train_normals(cfg, run_dir, resume=bool(args.resume), progress=not args.no_progress,
                            stop_after=args.stop_after)
    print(f"{summary['steps']} steps; best validation angular error {summary['best_val_angular_error_deg']:.2f} deg; "
          f"checkpoints in {summary['run_dir']}/checkpoints")
    return 0


def _cmd_export_normals(args: argparse.Namespace) -> int:
    from mgt.checkpoints import export_normal_weights

    print(f"wrote {export_normal_weights(args.checkpoint, args.out, _read_metrics(args.metrics))}")
    return 0


def _cmd_video(args: argparse.Namespace) -> int:
    from mgt.inference.api import Reconstructor
    from mgt.inference.video import run_video

    smooth = {"min_cutoff": args.min_cutoff, "beta": args.beta} if args.smooth else None
    recon = Reconstructor.from_pretrained(args.weights)
    rep = run_video(recon, args.video, args.bodies, args.out, camera=args.camera, batch=args.batch, ply=args.ply,
                    smooth=smooth, overlay=not args.no_overlay, overlay_size=args.overlay_size,
                    progress=not args.no_progress)
    print(f"{rep['frames']} frames ({rep['resumed_from']} from an earlier run), "
          f"{rep['frames_per_s']:.2f} frames/s; outputs written in {rep['write_seconds']:.1f} s")
    for kind, path in rep["files"].items():
        print(f"wrote {kind:4s} {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mgt",
        description="Topology-consistent clothed-human reconstruction (multi-scale graph transformation networks).",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress messages")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser(
        "demo",
        help="run the main job on the embedded default body model",
        description="With the shipped weights: reconstruct a held-out synthetic subject (or --image with --body), "
        "write the mesh (OBJ, GLB) and a PNG (input | body estimate | reconstruction | ground truth | error after "
        "ICP), print the metrics. Without weights: the deformation-representation round trip on a random body.",
    )
    demo.add_argument("--out", default="outputs/demo", help="output folder (default: %(default)s)")
    demo.add_argument("--seed", type=int, default=0, help="random seed of the body (default: %(default)s)")
    demo.add_argument("--weights", default=None,
                      help="trained weights or checkpoint; default: the shipped weights if present, else the "
                      "deformation-representation demo")
    demo.add_argument("--image", default=None, help="reconstruct this image instead of a synthetic subject")
    demo.add_argument("--body", default=None, help="body estimate for --image (docs/formats.md)")
    demo.add_argument("--camera", default=None, help="camera JSON for --image (default: a field-of-view guess)")
    demo.add_argument("--mask", default=None, help="person mask for --image")
    demo.add_argument("--bone-sigma", type=float, default=0.3,
                      help="per-axis std of the random bone rotations in radians (default: %(default)s)")
    demo.set_defaults(func=_cmd_demo)

    gen = sub.add_parser(
        "generate",
        help="generate synthetic clothed-human training data",
        description="Render synthetic clothed humans (template topology) with body estimates, into shards under "
        "DATA/SPLIT. Resumable: finished shards are kept; rerun the same command to continue.",
    )
    gen.add_argument("data", help="output data folder")
    gen.add_argument("--split", default="train", help="split name (default: %(default)s)")
    gen.add_argument("--count", type=int, default=2000, help="number of samples (default: %(default)s)")
    gen.add_argument("--seed", type=int, default=0, help="base random seed (default: %(default)s)")
    gen.add_argument("--workers", type=int, default=2, help="worker processes (default: %(default)s)")
    gen.add_argument("--config", default=None, help="YAML file over the generator defaults")
    gen.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                     help="config overrides, e.g. width=512 clothing.fold_max=0.01")
    gen.add_argument("--no-progress", action="store_true", help="no progress bar")
    gen.set_defaults(func=_cmd_generate)

    prev = sub.add_parser("preview", help="contact sheet of generated samples",
                          description="Write a PNG grid: image | mask | normal map | ground-truth mesh per sample.")
    prev.add_argument("data", help="data folder given to `mgt generate`")
    prev.add_argument("--split", default="train")
    prev.add_argument("--out", required=True, help="output PNG path")
    prev.add_argument("--count", type=int, default=16)
    prev.add_argument("--columns", type=int, default=2, help="samples per row")
    prev.add_argument("--size", type=int, default=128, help="panel size in pixels")
    prev.set_defaults(func=_cmd_preview)

    tr = sub.add_parser("train", help="train MGTNet",
                        description="Train MGTNet on data made by `mgt generate`. Multi-process: "
                        "`torchrun --nproc_per_node 2 -m mgt.cli train ...` (gloo backend on CPU).")
    tr.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides, e.g. steps=500 model.blocks=1")
    tr.add_argument("--config", default=None, help="YAML file over the defaults of mgt.training.train.TrainConfig")
    tr.add_argument("--run-dir", default="runs/default", help="output folder of a new run (default: %(default)s)")
    tr.add_argument("--resume", default=None, metavar="RUN_DIR", help="continue the run in RUN_DIR exactly")
    tr.add_argument("--stop-after", type=int, default=None, metavar="N", help="stop after N steps of this run")
    tr.add_argument("--no-progress", action="store_true")
    tr.set_defaults(func=_cmd_train)

    ev = sub.add_parser("evaluate", help="P2S / Chamfer / normal error of models and baselines on a split",
                        description="Evaluate checkpoints and the body-estimate baseline on a data split "
                        "(with and without ICP alignment); writes results.json, results.md and heat maps.")
    ev.add_argument("data", help="data folder given to `mgt generate`")
    ev.add_argument("--split", default="test")
    ev.add_argument("--model", action="append", default=[], metavar="[NAME=]CHECKPOINT",
                    help="a checkpoint to evaluate (repeatable)")
    ev.add_argument("--count", type=int, default=None, help="first COUNT samples (default: all)")
    ev.add_argument("--heatmaps", type=int, nargs="*", default=[], metavar="INDEX", help="samples to draw heat maps of")
    ev.add_argument("--no-upper-bound", action="store_true", help="skip the ground-truth-body runs")
    ev.add_argument("--out", default="outputs/evaluate")
    ev.add_argument("--no-progress", action="store_true")
    ev.set_defaults(func=_cmd_evaluate)

    rc = sub.add_parser("reconstruct", help="reconstruct a clothed mesh from one image and a body estimate",
                        description="Reconstruct IMAGE given a body estimate (body parameters JSON or a mesh in "
                        "template topology; formats in docs/formats.md). Writes OBJ, PLY and GLB with vertex "
                        "colours sampled from the image where visible, an overlay PNG and a JSON report.")
    rc.add_argument("image", help="input image (PNG/JPEG/...)")
    rc.add_argument("--body", required=True, help="body JSON (parameters or vertices) or mesh file")
    rc.add_argument("--camera", default=None,
                    help="camera JSON (K or fov_deg, optional R, t); default: a 37 degree horizontal field of view "
                    "with the body in camera coordinates")
    rc.add_argument("--mask", default=None, help="person mask image (non-zero = person); limits colour sampling")
    rc.add_argument("--out", required=True, help="output folder")
    rc.add_argument("--weights", default=None, help="weights or checkpoint (default: the shipped weights)")
    rc.add_argument("--no-overlay", action="store_true", help="skip the overlay PNG")
    rc.add_argument("--refine", action="store_true",
                    help="add detail with the normal-map stage (L-BFGS; the shipped normal estimator unless "
                    "--normals is given)")
    rc.add_argument("--normals", default=None,
                    help="your own camera-space normal map for --refine, same size as IMAGE, RGB = (n + 1) / 2 * 255 "
                    "(OpenCV axes: x right, y down, z forward; black = unknown); implies --refine")
    rc.add_argument("--normal-weights", default=None, help="normal-estimator weights (default: the shipped ones)")
    rc.set_defaults(func=_cmd_reconstruct)

    vd = sub.add_parser("video", help="reconstruct every frame of a video (one topology, resumable)",
                        description="Reconstruct each frame of VIDEO with the body of the same line of BODIES "
                        "(JSON Lines). Writes vertices.npz (frames x n x 3 + faces), sequence.glb (morph-target "
                        "animation), overlay.mp4 and report.json; --ply adds per-frame PLYs. An interrupted run "
                        "resumes from the last finished frame when the same command is run again.")
    vd.add_argument("video", help="input video (any format OpenCV reads)")
    vd.add_argument("--bodies", required=True, help="JSON Lines file, one body per frame")
    vd.add_argument("--camera", default=None, help="camera JSON for all frames, or .jsonl with one per frame")
    vd.add_argument("--out", required=True, help="output folder")
    vd.add_argument("--weights", default=None, help="weights or checkpoint (default: the shipped weights)")
    vd.add_argument("--batch", type=int, default=4, help="frames per network pass (default: %(default)s)")
    vd.add_argument("--ply", action="store_true", help="also write frames/NNNNNN.ply")
    vd.add_argument("--smooth", action="store_true", help="One-Euro filter on the vertex trajectories")
    vd.add_argument("--min-cutoff", type=float, default=1.0, help="One-Euro min cutoff in Hz (default: %(default)s)")
    vd.add_argument("--beta", type=float, default=0.5, help="One-Euro speed coefficient (default: %(default)s)")
    vd.add_argument("--overlay-size", type=int, default=512,
                    help="longer side of the overlay video in pixels (default: %(default)s)")
    vd.add_argument("--no-overlay", action="store_true", help="skip overlay.mp4")
    vd.add_argument("--no-progress", action="store_true")
    vd.set_defaults(func=_cmd_video)

    tn = sub.add_parser("train-normals", help="train the normal-map estimator",
                        description="Train the U-Net normal-map estimator on renders made by `mgt generate` "
                        "(loss 1 - cos inside the person mask); --resume continues exactly.")
    tn.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides, e.g. steps=500 model.base=24")
    tn.add_argument("--config", default=None, help="YAML file over mgt.training.normals.NormalTrainConfig")
    tn.add_argument("--run-dir", default="runs/normals", help="output folder of a new run (default: %(default)s)")
    tn.add_argument("--resume", default=None, metavar="RUN_DIR", help="continue the run in RUN_DIR exactly")
    tn.add_argument("--stop-after", type=int, default=None, metavar="N")
    tn.add_argument("--no-progress", action="store_true")
    tn.set_defaults(func=_cmd_train_normals)

    xn = sub.add_parser("export-normals", help="half-precision normal-estimator weights from a checkpoint")
    xn.add_argument("checkpoint")
    xn.add_argument("--out", required=True)
    xn.add_argument("--metrics", default=None, help="JSON file of evaluation figures to store beside the weights")
    xn.set_defaults(func=_cmd_export_normals)

    from mgt.cli.fit import add_parser as add_fit_body

    add_fit_body(sub)

    xw = sub.add_parser("export-weights", help="half-precision weights file from a training checkpoint",
                        description="Write a checkpoint's model in float16 with its configs and metrics (<= 20 MiB).")
    xw.add_argument("checkpoint")
    xw.add_argument("--out", required=True)
    xw.add_argument("--metrics", default=None, help="JSON file of evaluation figures to store beside the weights")
    xw.set_defaults(func=_cmd_export_weights)

    exp = sub.add_parser("export-registered", help="write generated samples in the registered-data folder layout",
                         description="Export samples as images/, masks/, meshes/, bodies/ and cameras.json "
                         "(the layout `RegisteredDataset` reads; see datasets/README.md).")
    exp.add_argument("data")
    exp.add_argument("--split", default="test")
    exp.add_argument("--count", type=int, default=2)
    exp.add_argument("--out", required=True)
    exp.set_defaults(func=_cmd_export_registered)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="[mgt] %(message)s")
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print(f"mgt {args.command}: interrupted (finished outputs are kept; rerun to resume)", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, OSError) as exc:
        print(f"mgt {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
