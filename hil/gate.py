"""A lock whose waiters are woken once, when what they wait for holds, after it is released.

``threading.Condition`` wakes a waiter on every ``notify``: with samples arriving one by one
(a robot's six neighbours) the waiting thread wakes six times per tick, and each time it then
blocks again on the lock the notifying thread still holds — two thread switches per sample,
which on a loaded 2-core machine is most of a bus delivery's latency. Here the thread that
changed the state tests the waiters' predicates itself, on leaving the lock, and releases
only those that hold, once the lock is free.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from types import TracebackType


class Gate:
    """``with gate:`` guards the state; ``gate.wait_for(pred, timeout)`` inside it waits.

    Predicates run under the lock, in whichever thread leaves it after a change, so they must
    be cheap and must not block.
    """

    def __init__(self, lock: threading.Lock | None = None) -> None:
        self._lock = lock or threading.Lock()
        self._waiters: list[tuple[Callable[[], bool], threading.Lock]] = []

    def __enter__(self) -> Gate:
        self._lock.acquire()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._release()

    def _ready(self) -> list[threading.Lock]:
        """The waiters whose predicate holds now, taken off the list (under the lock)."""
        ready = []
        keep = []
        for waiter in self._waiters:
            if waiter[0]():
                ready.append(waiter[1])
            else:
                keep.append(waiter)
        self._waiters = keep
        return ready

    def _release(self) -> None:
        ready = self._ready() if self._waiters else ()
        self._lock.release()
        for wake in ready:
            wake.release()

    def wait_for(self, predicate: Callable[[], bool], timeout: float | None) -> bool:
        """Wait (holding the gate, as with a Condition) until ``predicate()`` holds or the
        timeout passes; its value at the end."""
        if predicate():
            return True
        ready = self._ready() if self._waiters else ()  # others the caller's changes satisfy
        wake = threading.Lock()
        wake.acquire()
        waiter = (predicate, wake)
        self._waiters.append(waiter)
        self._lock.release()
        for other in ready:
            other.release()
        try:
            wake.acquire(timeout=-1 if timeout is None else max(0.0, timeout))
        finally:
            self._lock.acquire()
            if waiter in self._waiters:
                self._waiters.remove(waiter)
        return predicate()
