"""SIGTERM and SIGINT end a command cleanly: the signal becomes an exception in the main thread, so every
``finally`` and ``with`` on the way out runs (temporary files and staging folders removed, locks released, a
video's finished frames kept for the resume), and ``mgt.cli.main`` prints one line and exits 128 + the signal's
number (130 for SIGINT, 143 for SIGTERM).

``Interrupted`` subclasses ``KeyboardInterrupt``, so code that already ends cleanly on Ctrl-C (training saves
``last.pt``, a forked child is stopped) does the same on SIGTERM. A second signal while the first is being handled
is ignored, so that the clean-up is not cut short (SIGKILL still ends the process at once; the next run of the
same command then removes what it left, ``mgt.outputs.OutputLock``).
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

HANDLED = (signal.SIGTERM, signal.SIGINT)


class Interrupted(KeyboardInterrupt):
    """A command stopped by a signal (``signum``)."""

    def __init__(self, signum: int):
        super().__init__(f"signal {signum}")
        self.signum = int(signum)

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name


def exit_code(exc: BaseException) -> int:
    """128 + the signal's number for an ``Interrupted``; 130 (SIGINT's) for any other ``KeyboardInterrupt``."""
    return 128 + (exc.signum if isinstance(exc, Interrupted) else int(signal.SIGINT))


def signal_name(exc: BaseException) -> str:
    """"SIGTERM", "SIGINT", ...: the signal that stopped the command (SIGINT for a plain ``KeyboardInterrupt``)."""
    return exc.name if isinstance(exc, Interrupted) else "SIGINT"


@contextmanager
def handle_signals():
    """While the block runs (in the main thread), SIGTERM and SIGINT raise ``Interrupted`` once; the previous
    handlers come back afterwards. Elsewhere than in the main thread it does nothing (handlers cannot be set)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    stopping = []

    def handler(signum, frame):
        if stopping:  # already on the way out: let the clean-up finish
            return
        stopping.append(signum)
        raise Interrupted(signum)

    previous = {s: signal.signal(s, handler) for s in HANDLED}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
