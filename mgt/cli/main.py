"""Command-line entry point ``mgt``: each command group (``mgt.cli.<group>``) registers its own sub-parsers."""

from __future__ import annotations

import argparse
import logging
import sys

from mgt.cli import startup

GROUPS = ("demo", "data", "train", "evaluate", "infer", "detect", "fit", "avatar", "app",
          "register")  # mgt.cli modules, --help order


class _Parser(argparse.ArgumentParser):
    """argparse with one addition: when a word starting with ``-`` that is no option of the command made the
    parse fail (``mgt detect -photo.png``), the error says so and how to name such a file."""

    argv: list[str] = []  # the words being parsed (set by ``main``)

    def error(self, message: str):
        known = set(self._option_string_actions) | {"-v", "-h", "--verbose", "--help"}  # the top level's too
        odd = [w for w in self.argv if w.startswith("-") and w not in ("-", "--") and w.split("=")[0] not in known
               and not self._negative_number_matcher.match(w) and not w.startswith("--")]
        if odd and ("required" in message or "unrecognized" in message):
            w = odd[0]
            message += (f"; {w!r} was read as an option, not a file name: write ./{w} (or put -- before it) to name "
                        "a file whose name starts with '-'")
        super().error(message)


def build_parser() -> argparse.ArgumentParser:
    import importlib

    parser = _Parser(
        prog="mgt",
        description="Topology-consistent clothed-human reconstruction (multi-scale graph transformation networks).",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress messages")
    sub = parser.add_subparsers(dest="command", required=True)
    for group in GROUPS:
        module = importlib.import_module(f"mgt.cli.{group}")
        (getattr(module, "add_parsers", None) or module.add_parser)(sub)
    return parser


# commands that end a short run, whose process (called as the program) skips the interpreter's teardown
QUICK_EXIT = ("reconstruct", "fit-body", "detect", "video")


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns its exit code. Called as the program (``argv`` None: the ``mgt`` script,
    ``python -m mgt.cli``), the process's start-up machinery is on (``mgt.cli.startup``: where verified for the
    installed torch) and a ``QUICK_EXIT`` command ends the process itself (``exit_now``)."""
    if argv is None:
        startup.activate()  # a command's own process, before anything imports torch (a no-op where it would not do)
    _Parser.argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="[mgt] %(message)s")
    code = _run(args)
    if argv is None and args.command in QUICK_EXIT:
        exit_now(code)
    return code


def exit_now(code: int) -> None:
    """End the process with ``code`` (``SystemExit``): where the start-up machinery is on, after its non-daemon
    threads, the atexit handlers (logging, multiprocessing, weakref finalizers) and flushing the standard streams,
    without the interpreter's teardown of every module and object (~0.3 s once torch is loaded; nothing of it writes
    a file: every output is written and closed by then). See ``mgt.cli.startup``."""
    startup.exit_now(code)


def _run(args) -> int:
    from mgt.cli.signals import exit_code, handle_signals, signal_name
    from mgt.errors import MgtError

    try:
        with handle_signals():  # SIGTERM / SIGINT: an exception, so that the clean-up on the way out runs
            return args.func(args)
    except KeyboardInterrupt as exc:
        print(f"mgt {args.command}: interrupted ({signal_name(exc)}); rerun the same command to resume (finished "
              "outputs are kept, temporary files removed)", file=sys.stderr)
        return exit_code(exc)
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
