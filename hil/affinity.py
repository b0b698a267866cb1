"""``hil run --cpu N``: every thread of the run's process on one CPU (Linux).

Why: in lockstep every period hands work between threads of the process and back (the runner
and a fake device's own thread: P3's drives answer each SYNC on theirs). On a virtual machine a
hand-off to an idle vCPU waits tens of microseconds for it to wake; on one CPU it is a context
switch. P3 through CAN, whole runs on an idle 2-core VM: 7.2–9.1× real time unpinned, 12.6–13.5×
pinned (12.2–13.6× unpinned with the other core busy). A choice for such runs, off by default:
a wall-clock run or one whose work runs in parallel threads (the camera's OpenCV) gives up the
other cores.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

from hil.errors import HilError


def _threads() -> list[int]:
    try:
        return [int(tid) for tid in os.listdir("/proc/self/task")]
    except OSError:
        return [0]  # no /proc: this thread only (those started later inherit it)


def _set(tid: int, cpus: set[int]) -> None:
    try:
        os.sched_setaffinity(tid, cpus)
    except ProcessLookupError:
        pass  # a thread that ended meanwhile


def check_cpu(cpu: int) -> set[int]:
    """The CPUs this process may use, ``cpu`` among them (else a one-line error)."""
    if not hasattr(os, "sched_setaffinity"):
        raise HilError(f"--cpu {cpu}: this system cannot pin a process to a CPU (Linux can)")
    allowed = os.sched_getaffinity(0)
    if cpu not in allowed:
        raise HilError(f"--cpu {cpu}: not a CPU this process may use "
                       f"({', '.join(map(str, sorted(allowed)))})")
    return allowed


@contextmanager
def pinned(cpu: int | None) -> Iterator[None]:
    """Within: this process's threads (and those it starts) on ``cpu``; after: as before."""
    if cpu is None:
        yield
        return
    allowed = check_cpu(cpu)
    for tid in _threads():
        _set(tid, {cpu})
    try:
        yield
    finally:
        for tid in _threads():  # also those started while pinned
            _set(tid, allowed)
