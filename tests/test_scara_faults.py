"""Safety of the CAN arm: following error (host check), silent node, limit switch, dead drive,
interrupt. Drive-side protection (host silent, bus-off) is in ``test_cia402_protection.py``.

Each must put torque off on every axis, emit a ``safety_stop`` event and raise ``SafetyStop``.
Stated detection times: a silent node within ``heartbeat_timeout_s`` (default 0.5 s) plus one
control period; a following error after ``fe_timeout_ms`` of the run's clock beyond
``fe_window_rad``.
"""

from __future__ import annotations

import math
import re
import time

import pytest

from drivers.errors import SafetyStop
from drivers.factory import open_device
from hil.clock import SimClock
from sim_backends.scara import ScaraPlant

DT = 0.005


def _open(plant: ScaraPlant, query: str = ""):
    return open_device(f"scara+fake://?nodes=1,2{query}", name="arm", plant=plant)


def _run_until_stop(dev, plant, command, max_ticks=2000, sleep_s=0.0, clock=None):
    for k in range(max_ticks):
        try:
            dev.read()
            dev.apply(command)
        except SafetyStop as stop:
            return k, stop
        plant.step(DT)
        if clock is not None:
            clock.sleep_until((k + 1) * DT)
        if sleep_s:
            time.sleep(sleep_s)
    raise AssertionError("no safety stop")


def _assert_safe(dev, plant, reason_pattern):
    assert list(plant.tau_nm) == [0.0, 0.0]          # torque off on every axis
    states = {dev.card.status(a).state for a in range(2)}
    assert states <= {"QUICK STOP ACTIVE", "FAULT"}
    events = dev.drain_events()
    assert [e.kind for e in events] == ["safety_stop"]
    assert re.search(reason_pattern, events[0].detail)
    with pytest.raises(SafetyStop):                   # stays stopped
        dev.read()


def test_following_error_is_checked_on_the_host_in_torque_mode():
    # CiA 402: 0x6065/0x6066 belong to the position modes; a CST drive ignores them, so the
    # host checks the following error (fe_timeout_ms of the run's clock: plant time here)
    plant = ScaraPlant()
    clock = SimClock()
    dev = open_device("scara+fake://?nodes=1,2&fe_window_rad=0.05&fe_timeout_ms=20",
                      name="arm", plant=plant, clock=clock)
    try:
        k, stop = _run_until_stop(dev, plant, {"tau1_nm": 0.0, "tau2_nm": 0.3,
                                               "q1_ref_rad": 0.3, "q2_ref_rad": 0.0}, clock=clock)
        assert "node 1: following error 0.300 rad beyond the window 0.05 rad" in stop.reason
        assert k == 4                               # 20 ms of run time at a 5 ms period
        _assert_safe(dev, plant, "following error")
        assert {dev.card.status(a).state for a in range(2)} == {"QUICK STOP ACTIVE"}
        assert dev.rack.drive(1).param(0x6065) == 0xFFFFFFFF   # not written: not honoured
    finally:
        dev.close()


def test_silenced_heartbeat_is_detected():
    plant = ScaraPlant()
    timeout_s = 0.3
    dev = _open(plant, f"&heartbeat_ms=50&heartbeat_timeout_s={timeout_s}")
    try:
        for _ in range(5):
            dev.read()
            dev.apply({"tau1_nm": 0.0, "tau2_nm": 0.0})
        dev.rack.silence_heartbeat(2)
        silenced = time.monotonic()
        _, stop = _run_until_stop(dev, plant, {"tau1_nm": 0.2, "tau2_nm": 0.2}, sleep_s=DT)
        waited = time.monotonic() - silenced
        m = re.search(r"node 2: no heartbeat for ([0-9.]+) s", stop.reason)
        assert m, stop.reason
        assert float(m.group(1)) >= timeout_s         # not before the consumer timeout
        assert waited < 10 * timeout_s                # and detected (loose: shared CI machine)
        _assert_safe(dev, plant, "no heartbeat")
    finally:
        dev.close()


def test_limit_switch_turns_torque_off():
    plant = ScaraPlant(q1_rad=math.radians(133.0))
    dev = _open(plant)
    try:
        _, stop = _run_until_stop(dev, plant, {"tau1_nm": 2.0, "tau2_nm": 0.5})
        assert "joint 1 reached its positive limit switch" in stop.reason
        assert plant.x[0] >= plant.params.q_limit_rad
        _assert_safe(dev, plant, "limit switch")
        assert dev.card.status(0).limit_positive
    finally:
        dev.close()


def test_dead_drive_times_out_and_stops():
    plant = ScaraPlant()
    dev = _open(plant, "&tpdo_timeout_s=0.1")
    try:
        dev.apply({"tau1_nm": 0.3, "tau2_nm": 0.3})
        dev.rack.stop()                                  # the drives vanish from the bus
        with pytest.raises(SafetyStop, match=r"no TPDO within 0.1 s after SYNC"):
            dev.apply({"tau1_nm": 0.3, "tau2_nm": 0.3})
        assert [e.kind for e in dev.drain_events()] == ["safety_stop"]
    finally:
        dev.close()


def test_interrupt_during_a_cycle_quick_stops(monkeypatch):
    plant = ScaraPlant()
    dev = _open(plant)
    try:
        dev.apply({"tau1_nm": 0.5, "tau2_nm": 0.5})
        card = dev.card
        real = card.exchange
        calls = {"n": 0}

        def interrupted():
            calls["n"] += 1
            if calls["n"] == 1:
                raise KeyboardInterrupt
            real()

        monkeypatch.setattr(card, "exchange", interrupted)
        with pytest.raises(KeyboardInterrupt):
            dev.apply({"tau1_nm": 0.5, "tau2_nm": 0.5})
        assert calls["n"] == 1                      # the quick stop went out by the card itself
        _assert_safe(dev, plant, "interrupt")
    finally:
        dev.close()
