"""mgt.inference.forked: a function in a forked child (values, exceptions, the inbox) or here, with the same outcome."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from mgt.inference import forked

pytestmark = pytest.mark.skipif("fork" not in __import__("multiprocessing").get_all_start_methods(),
                                reason="no fork start method")


def _square(x):
    return {"pid": os.getpid(), "value": x * x}


def _fails(message):
    raise ValueError(message)


def _dies():
    os._exit(3)


class _Unpicklable(Exception):
    def __init__(self, a, b):  # pickling re-creates it with one argument: TypeError on the way back
        super().__init__(f"{a}/{b}")


def _raises_unpicklable():
    raise _Unpicklable("x", "y")


def _adds(receive, offset):
    a = receive()
    b = receive()
    return a + b + offset


@pytest.mark.parametrize("fork", [True, False])
def test_value_exception_and_inbox_come_back_alike(fork):
    with forked.Job(_square, (7,), {}, fork) as job:
        out = job.result()
    assert out["value"] == 49 and (out["pid"] != os.getpid()) == fork
    with forked.Job(_fails, ("no person found",), {}, fork) as job, pytest.raises(ValueError, match="no person found"):
        job.result()
    with forked.Job(_adds, ([1],), {}, fork, inbox=True) as job:
        job.send(list(range(100_000)))  # larger than a pipe's buffer: the send must not wait for the reader
        job.send([5])
        assert job.result() == list(range(100_000)) + [5, 1]


def test_inbox_values_arrive_in_order_and_the_result_is_kept():
    with forked.Job(_adds, (10,), {}, True, inbox=True) as job:
        job.send(1)
        job.send(2)
        assert job.result() == 13 and job.result() == 13  # the outcome is kept after the child has gone


def test_a_child_that_dies_or_sends_what_does_not_pickle_gives_a_clear_error():
    with forked.Job(_dies, (), {}, True) as job, pytest.raises(RuntimeError, match="exit code 3"):
        job.result()
    with forked.Job(_raises_unpicklable, (), {}, True) as job, pytest.raises(RuntimeError, match="_Unpicklable: x/y"):
        job.result()


def test_closing_early_stops_the_child_and_a_job_without_inbox_refuses_values():
    job = forked.Job(_adds, (0,), {}, True, inbox=True)  # waits for a value that never comes
    job.close()
    job.close()  # idempotent
    with forked.Job(_square, (2,), {}, True) as job, pytest.raises(RuntimeError, match="without an inbox"):
        job.send(1)
    with forked.Job(_adds, (0,), {}, False, inbox=True) as job:
        job.send(1)
        with pytest.raises(RuntimeError, match="never sent"):
            job.result()


def test_start_forks_only_in_a_fresh_process():
    import torch  # noqa: F401 - a process with torch (its thread pools) never forks

    assert not forked.can_fork()
    code = ("import os, sys\nfrom mgt.inference import forked\nprint(forked.can_fork(), 'torch' in sys.modules)\n"
            "job = forked.start(os.getpid)\nprint(job.forked, job.result() != os.getpid())\n")
    env = {**os.environ, "MGT_FORK": "1"}
    lines = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                           check=True).stdout.split("\n")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    expected = "True" if cores >= 2 else "False"
    assert lines[0] == f"{expected} False" and lines[1] == f"{expected} {expected}"
    env["MGT_FORK"] = "0"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout
    assert out.split("\n")[:2] == ["False False", "False False"]


def test_a_result_asked_for_before_anything_is_sent_is_an_error_not_a_hang():
    with forked.Job(_adds, (0,), {}, True, inbox=True) as job, pytest.raises(RuntimeError, match="sent nothing"):
        job.result()
    with forked.Job(_adds, (0,), {}, True, inbox=True) as job:
        job.send(1)  # the second receive() finds the inbox closed
        with pytest.raises(RuntimeError, match="sent nothing"):
            job.result()
        with pytest.raises(RuntimeError, match="inbox is closed"):
            job.send(2)


def _exits(code):
    raise SystemExit(code)


def test_system_exit_in_the_child_is_reported_not_re_enacted():
    with forked.Job(_exits, (4,), {}, True) as job, pytest.raises(RuntimeError, match="SystemExit: 4"):
        job.result()


def test_a_killed_parent_does_not_leave_its_child_waiting():
    """The child holds no copy of the parent's pipe ends: the parent's death ends the child's wait for a value."""
    import signal
    import time

    code = ("import os, sys, time\nfrom mgt.inference import forked\n"
            "def waits(receive):\n    return receive()\n"
            "job = forked.Job(waits, (), {}, True, inbox=True)\nprint(job._process.pid, flush=True)\n"
            "time.sleep(0.5)\nos.kill(os.getpid(), 9)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL
    child = int(proc.stdout.split()[0])
    def gone() -> bool:  # exited: no such process, or a zombie no init process has reaped yet
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            return True
        try:
            return Path(f"/proc/{child}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
        except OSError:
            return True

    for _ in range(50):
        if gone():
            break
        time.sleep(0.1)
    else:
        os.kill(child, signal.SIGKILL)
        raise AssertionError("the child outlived its parent, waiting on the inbox")
