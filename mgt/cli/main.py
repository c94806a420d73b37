"""Command-line entry point ``mgt``: each command group (``mgt.cli.<group>``) registers its own sub-parsers."""

from __future__ import annotations

import argparse
import logging
import sys

GROUPS = ("demo", "data", "train", "evaluate", "infer", "detect", "fit")  # modules of mgt.cli, in --help order


def build_parser() -> argparse.ArgumentParser:
    import importlib

    parser = argparse.ArgumentParser(
        prog="mgt",
        description="Topology-consistent clothed-human reconstruction (multi-scale graph transformation networks).",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress messages")
    sub = parser.add_subparsers(dest="command", required=True)
    for group in GROUPS:
        module = importlib.import_module(f"mgt.cli.{group}")
        (getattr(module, "add_parsers", None) or module.add_parser)(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from mgt.cli import lean_torch
    from mgt.errors import MgtError

    lean_torch.install()  # a command's own process: torch without its compiler-only modules (no-op if imported)
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="[mgt] %(message)s")
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print(f"mgt {args.command}: interrupted (finished outputs are kept; rerun to resume)", file=sys.stderr)
        return 130
    except (MgtError, ValueError, OSError) as exc:
        print(f"mgt {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - the last net: one line, never a traceback (unless --verbose)
        if args.verbose:
            raise
        print(f"mgt {args.command}: internal error: {type(exc).__name__}: {exc} (this is a bug; rerun with -v for "
              "the traceback and report it)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
