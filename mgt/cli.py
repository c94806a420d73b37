"""Command-line entry point ``mgt``."""

from __future__ import annotations

import argparse
import logging
import sys


def _cmd_demo(args: argparse.Namespace) -> int:
    from mgt.demo import print_report, run_demo

    print_report(run_demo(args.out, seed=args.seed, bone_sigma=args.bone_sigma))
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
        description="Pose a random Anny body, encode it with the 9D deformation representation, rebuild it, "
        "print the error and timings, and write the meshes (OBJ, template topology).",
    )
    demo.add_argument("--out", default="outputs/demo", help="output folder (default: %(default)s)")
    demo.add_argument("--seed", type=int, default=0, help="random seed of the body (default: %(default)s)")
    demo.add_argument("--bone-sigma", type=float, default=0.3,
                      help="per-axis std of the random bone rotations in radians (default: %(default)s)")
    demo.set_defaults(func=_cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="[mgt] %(message)s")
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, OSError) as exc:
        print(f"mgt {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
