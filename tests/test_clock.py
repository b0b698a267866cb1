"""Clocks: lockstep time jumps to deadlines; wall time keeps absolute deadlines, counts misses."""

import time

from hil.clock import SimClock, WallClock


def test_sim_clock_jumps_to_deadlines_and_never_goes_back():
    c = SimClock()
    assert c.now() == 0.0
    assert c.sleep_until(0.1)
    assert c.now() == 0.1
    c.sleep_until(0.05)
    assert c.now() == 0.1
    assert c.missed_deadlines == 0


def test_wall_clock_counts_a_missed_deadline_and_keeps_absolute_schedule():
    c = WallClock()
    time.sleep(0.02)
    assert not c.sleep_until(0.001)
    assert c.missed_deadlines == 1
    # absolute deadlines: the next one is not shifted by the miss
    target = c.now() + 0.01
    assert c.sleep_until(target)
    assert c.now() >= target
