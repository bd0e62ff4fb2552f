"""Shared helpers of the load benchmarks (not a benchmark): a busy core, SCHED_FIFO for a run.

* :func:`busy_core`: one bounded busy-loop subprocess (a plain ``while``
  loop in Python, at normal priority, not pinned), as issue 10's "one busy
  core": it ends by itself after ``seconds`` even if this process dies.
* :func:`fifo_prefix`: the ``chrt -f N`` prefix that starts a child process
  under SCHED_FIFO (all its threads inherit it).
* :func:`set_own_priority`: this process's threads to SCHED_FIFO ``N`` or back
  to normal scheduling (``modrobot_ros.realtime``).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys

BUSY_LOOP = ("import time\n"
             "end = time.monotonic() + {seconds!r}\n"
             "while time.monotonic() < end:\n"
             "    pass\n")


@contextlib.contextmanager
def busy_core(seconds: float, enabled: bool = True):
    """Keep one core busy for at most ``seconds`` (a subprocess), ended on exit.

    Yields the process (None when not ``enabled``).
    """
    if not enabled:
        yield None
        return
    proc = subprocess.Popen([sys.executable, "-c", BUSY_LOOP.format(seconds=float(seconds))])
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


def fifo_prefix(priority: int) -> list[str]:
    """``["chrt", "-f", N]`` for ``priority`` > 0, else ``[]``."""
    if priority <= 0:
        return []
    chrt = shutil.which("chrt")
    if chrt is None:
        raise RuntimeError("chrt (util-linux) is needed for --rt-priority > 0")
    return [chrt, "-f", str(int(priority))]


def set_own_priority(priority: int) -> str:
    """Every thread of this process to SCHED_FIFO ``priority`` (0: back to normal).

    :return: a warning, or ''.
    """
    from modrobot_ros.realtime import set_fifo_priority, set_fifo_priority_off

    if priority <= 0:
        set_fifo_priority_off()
        return ""
    _, warning = set_fifo_priority(int(priority))
    return warning


def scheduling() -> str:
    """This process's main thread's policy and priority, for the report."""
    policy = os.sched_getscheduler(0)
    name = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO"}.get(policy, str(policy))
    return f"{name} {os.sched_getparam(0).sched_priority}"
