"""Injected clocks: the scheduler asks ``now()`` and ``sleep_until(deadline)``.

``SimClock`` jumps to each deadline at once (lockstep, as fast as the machine allows);
``WallClock`` keeps absolute deadlines on the monotonic clock (no drift) and counts misses;
its time 0 is set by ``start()`` when the loop is ready.
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod


class Clock(ABC):
    """Run time in seconds since the clock's start."""

    #: True when time only moves when the scheduler sleeps (lockstep simulation).
    lockstep: bool = False

    def __init__(self) -> None:
        self.missed_deadlines = 0

    def start(self) -> None:
        """Time 0 is now: called once the loop is ready (bus joined, devices and pose source
        open), so set-up does not count against the first deadlines."""
        return None

    @abstractmethod
    def now(self) -> float:
        """Seconds since start [s]."""

    @abstractmethod
    def sleep_until(self, deadline_s: float) -> bool:
        """Block until ``deadline_s``; return False (and count a miss) if it had already passed."""


class SimClock(Clock):
    """Simulated time: ``sleep_until`` moves time to the deadline instantly."""

    lockstep = True

    def __init__(self, start_s: float = 0.0) -> None:
        super().__init__()
        self._t = float(start_s)
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._t

    def sleep_until(self, deadline_s: float) -> bool:
        with self._lock:
            if deadline_s < self._t:
                return True  # simulated time cannot be late; never goes backwards
            self._t = float(deadline_s)
        return True


class WallClock(Clock):
    """Monotonic wall time with absolute deadlines; a deadline already past counts as missed."""

    def __init__(self, *, miss_tolerance_s: float = 0.0) -> None:
        super().__init__()
        self._t0 = time.monotonic()
        self._tol = miss_tolerance_s

    def start(self) -> None:
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def sleep_until(self, deadline_s: float) -> bool:
        remaining = deadline_s - self.now()
        if remaining < -self._tol:
            self.missed_deadlines += 1
            return False
        if remaining > 0:
            time.sleep(remaining)
        return True
