"""One function run in a forked child process while this process goes on: ``start(fn, ...) -> Job``.

The photo-only ``mgt reconstruct`` fits the body in a child (one core, ~2 s) while this process detects the person
(before torch is imported here), sends the detection over (``Job.send``) and then loads the network's code, weights
and operators (the other core). ``Job.result()`` returns the function's value, or raises its exception (the same
type and text where it pickles, else a ``RuntimeError`` naming it).

The child is forked only where that is safe and useful: the 'fork' start method exists (Linux, macOS), torch is not
imported in this process yet (a fresh command: no thread pools to inherit), at least two CPU cores are free to this
process, and the environment variable ``MGT_FORK`` is not ``0``. Otherwise the function runs here: at ``start``, or
with an inbox at ``result()``, after what was sent: the same values, one core.
"""

from __future__ import annotations

import os
import pickle
import sys
from collections.abc import Callable
from typing import Any

_ALL = pickle.HIGHEST_PROTOCOL


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def can_fork() -> bool:
    """Whether ``start`` would fork (see the module docstring)."""
    import multiprocessing as mp

    return (os.environ.get("MGT_FORK", "1") != "0" and "fork" in mp.get_all_start_methods()
            and "torch" not in sys.modules and _cores() >= 2)


def _dumps(outcome: tuple[str, Any], what: str) -> bytes:
    # plain pickle, not the connection's own pickler: torch registers reductions there that pass tensors through
    # shared memory, which the sender's exit would take away before the other side reads them
    try:
        data = pickle.dumps(outcome, protocol=_ALL)
        if outcome[0] == "error":  # an exception class whose arguments do not come back fails only when loaded
            pickle.loads(data)
        return data
    except Exception:  # noqa: BLE001 - a value or exception that does not pickle
        exc = outcome[1]
        text = f"{type(exc).__name__}: {exc}" if outcome[0] == "error" else "its value does not pickle"
        return pickle.dumps(("error", RuntimeError(f"{what} (in another process): {text}")), protocol=_ALL)


def _unwrap(outcome: tuple[str, Any]) -> Any:
    kind, value = outcome
    if kind == "error":
        raise value
    return value


def _write(conn, queue) -> None:
    """Send the queued values until ``None`` comes, then close the connection (the child's ``receive()`` then ends
    with an error instead of waiting for a value that will not come)."""
    try:
        while (data := queue.get()) is not None:
            conn.send_bytes(data)
    except OSError:  # the child is gone (stopped, or failed before reading): result() says why
        pass
    finally:
        conn.close()


def _receive(inbox):
    try:
        data = inbox.recv_bytes()
    except EOFError:
        raise RuntimeError("the parent process sent nothing more (it stopped, or had nothing to send)") from None
    return _unwrap(pickle.loads(data))


def _child(conn, inbox, parent_ends: tuple, fn: Callable, args: tuple, kwargs: dict) -> None:
    # the parent's ends of both pipes came along with the fork: closed here, so that the parent's exit (even a kill)
    # ends this child's reads and writes instead of leaving it waiting on a pipe only it still holds open
    for end in parent_ends:
        if end is not None:
            end.close()
    try:
        call_args = ((lambda: _receive(inbox)), *args) if inbox is not None else args
        outcome = ("value", fn(*call_args, **kwargs))
    except (Exception, KeyboardInterrupt) as exc:  # noqa: BLE001 - every failure goes to the parent
        outcome = ("error", exc)
    except BaseException as exc:  # noqa: BLE001 - SystemExit and the like: said, not re-enacted, by the parent
        outcome = ("error", RuntimeError(f"{getattr(fn, '__name__', 'job')}: {type(exc).__name__}: {exc}"))
    try:
        conn.send_bytes(_dumps(outcome, getattr(fn, "__name__", "job")))
    except OSError:  # the parent is gone (it stopped with an error of its own)
        pass
    finally:
        conn.close()


class Job:
    """A function's outcome, computed in a child process (``forked``) or here."""

    def __init__(self, fn: Callable, args: tuple, kwargs: dict, fork: bool, inbox: bool = False):
        self.name = getattr(fn, "__name__", "job")
        self.forked = fork
        self._call = (fn, args, kwargs)
        self._outcome: tuple[str, Any] | None = None
        self._sent: list = []
        self._writer = self._queue = None
        self._inbox_wanted = inbox
        self._process = self._conn = self._inbox = None
        if fork:
            import multiprocessing as mp

            ctx = mp.get_context("fork")
            self._conn, child_out = ctx.Pipe(duplex=False)
            child_in = None
            if inbox:
                child_in, self._inbox = ctx.Pipe(duplex=False)
            self._process = ctx.Process(target=_child, args=(child_out, child_in, (self._conn, self._inbox), fn,
                                                             args, kwargs), daemon=True, name=f"mgt-{self.name}")
            try:
                self._process.start()
            except OSError:  # no process to be had (a process or memory limit): the job runs here instead
                self._process = None
                for conn in (self._conn, child_out, self._inbox, child_in):
                    if conn is not None:
                        conn.close()
                self._conn = self._inbox = None
                self.forked = fork = False
            else:
                child_out.close()
                if child_in is not None:
                    child_in.close()
        if not fork and not inbox:
            self._run_here()

    def _run_here(self) -> None:
        fn, args, kwargs = self._call
        if self._inbox_wanted:
            sent = iter(self._sent)

            def receive():
                try:
                    return next(sent)
                except StopIteration:
                    raise RuntimeError(f"{self.name}: waits for a value that was never sent") from None

            args = (receive, *args)
        try:
            self._outcome = ("value", fn(*args, **kwargs))
        except Exception as exc:  # noqa: BLE001 - raised by result(), as a forked job's would be
            self._outcome = ("error", exc)

    def send(self, value: Any) -> None:
        """Hand ``value`` to the function's ``receive()`` (jobs started with ``inbox=True``)."""
        if not self._inbox_wanted:
            raise RuntimeError(f"{self.name}: started without an inbox")
        if self.forked and self._inbox is None:
            raise RuntimeError(f"{self.name}: its inbox is closed (its result was asked for, or it was closed)")
        if self.forked:
            # written by one thread, in order: the child reads when it gets there, and a large value fills the
            # pipe's buffer long before; blocked on the pipe the thread holds no interpreter lock
            if self._writer is None:
                import queue
                import threading

                self._queue = queue.SimpleQueue()
                self._writer = threading.Thread(target=_write, args=(self._inbox, self._queue), daemon=True,
                                                name=f"mgt-{self.name}-send")
                self._writer.start()
            self._queue.put(_dumps(("value", value), self.name))
        else:
            self._sent.append(value)

    def result(self) -> Any:
        """The function's return value (waits for the child); raises the function's exception."""
        if self._outcome is None:
            if self._process is None:
                self._run_here()
            else:
                self._end_inbox()  # nothing more to send: a child still waiting for a value gets an error
                try:
                    data = self._conn.recv_bytes()
                    try:
                        self._outcome = pickle.loads(data)
                    except Exception as exc:  # noqa: BLE001 - e.g. a class missing here
                        self._outcome = ("error", RuntimeError(f"{self.name}: its result does not unpickle here "
                                                               f"({type(exc).__name__}: {exc})"))
                except EOFError:
                    self._process.join()
                    self._outcome = ("error", RuntimeError(
                        f"{self.name}: its child process ended without a result (exit code {self._process.exitcode})"))
                finally:
                    self.close()
        return _unwrap(self._outcome)

    def _end_inbox(self) -> None:
        """No more values: the writer thread closes the inbox after what it holds (or it is closed here)."""
        if self._inbox is None:
            return
        if self._writer is not None:
            self._queue.put(None)
        elif self._inbox is not None:
            self._inbox.close()
        self._inbox = None

    def close(self) -> None:
        """Stop the child if it still runs (after an error here) and release the pipes; idempotent."""
        if self._process is not None:
            if self._process.is_alive() and self._outcome is None:
                self._process.terminate()
            self._process.join(timeout=10)
            if self._process.is_alive():  # pragma: no cover - a child that ignores SIGTERM
                self._process.kill()
                self._process.join()
            self._process = None
        self._end_inbox()
        if self._writer is not None:
            self._writer.join(timeout=10)  # the child is gone: a blocked write has failed by now
            self._writer = None
        if self._conn is not None:
            self._conn.close()
        self._conn = None

    def __enter__(self) -> Job:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def start(fn: Callable, *args, inbox: bool = False, fork: bool = True, **kwargs) -> Job:
    """``fn(*args, **kwargs)`` in a forked child where ``fork`` and ``can_fork()``, else here; returns the ``Job``.

    With ``inbox``, ``fn`` is called as ``fn(receive, *args, **kwargs)``: ``receive()`` returns the next value this
    process hands over with ``Job.send`` (the child waits for it). The arguments are inherited by the child (no
    pickling); the result and the sent values travel pickled."""
    return Job(fn, args, kwargs, bool(fork) and can_fork(), inbox=inbox)


__all__ = ["Job", "can_fork", "start"]
