"""Link faults injected in the fake: the driver resyncs, counts timeouts, reconnects, stops."""

from __future__ import annotations

import pytest

from drivers import epuck_protocol as p
from drivers.epuck import EPuckRobot
from drivers.errors import SafetyStop
from drivers.factory import open_device
from sim_backends.diffdrive import DiffDrive, geometry_for_model

FAST = "&timeout_s=0.05&stall_s=0.3&outage_s=0.15"


def _open(model: str, protocol: str, faults: str = "", extra: str = "") -> EPuckRobot:
    plant = DiffDrive(geometry_for_model(model))
    dev = open_device(f"epuck+fake://?model={model}&protocol={protocol}&faults={faults}"
                      f"{FAST}{extra}", name="r", plant=plant)
    assert isinstance(dev, EPuckRobot)
    return dev


def _run(dev: EPuckRobot, ticks: int, speed_steps: int = 200) -> None:
    assert dev.fake is not None
    for _ in range(ticks):
        applied = dev.set_wheel_speeds_rad_s(speed_steps * p.RAD_PER_STEP,
                                             speed_steps * p.RAD_PER_STEP)
        # whatever happened on the wire, the robot runs the commanded speed afterwards
        assert dev.fake.applied_steps_s == (speed_steps, speed_steps)
        assert applied[0] == pytest.approx(speed_steps * p.RAD_PER_STEP)
        dev.fake.plant.step(0.1)


def _kinds(dev: EPuckRobot) -> list[str]:
    return [e.kind for e in dev.drain_events()]


@pytest.mark.parametrize("model,protocol", [("epuck1", "binary"), ("epuck2", "packet")])
def test_dropped_byte_resyncs(model, protocol):
    dev = _open(model, protocol, "drop@4")
    try:
        _run(dev, 6)
        s = dev.link_stats()
        assert s["resyncs"] >= 1 and s["timeouts"] + s["desyncs"] >= 1 and s["reconnects"] == 0
        assert "resync" in _kinds(dev)
        r = dev.read()                    # the counters survive the desync
        assert abs(r["steps_left"] - 6 * 20) <= 1
    finally:
        dev.close()


@pytest.mark.parametrize("model,protocol", [("epuck1", "binary"), ("epuck1", "ascii"),
                                            ("epuck2", "packet"), ("epuck2", "wifi")])
def test_garbage_bytes_are_detected(model, protocol):
    dev = _open(model, protocol, "garbage@4")
    try:
        _run(dev, 5)
        s = dev.link_stats()
        assert s["desyncs"] + s["timeouts"] >= 1 and s["resyncs"] >= 1
    finally:
        dev.close()


@pytest.mark.parametrize("model,protocol", [("epuck1", "binary"), ("epuck1", "ascii"),
                                            ("epuck2", "packet")])
def test_stalled_reply_counts_a_timeout(model, protocol):
    dev = _open(model, protocol, "stall@4")
    try:
        _run(dev, 5)
        s = dev.link_stats()
        assert s["timeouts"] >= 1 and s["reconnects"] == 0
        assert "timeout" in _kinds(dev)
    finally:
        dev.close()


@pytest.mark.parametrize("model,protocol", [("epuck1", "binary"), ("epuck2", "packet"),
                                            ("epuck2", "wifi")])
def test_link_closed_mid_run_reconnects_and_stops_first(model, protocol):
    dev = _open(model, protocol, "close@5")
    assert dev.fake is not None
    try:
        _run(dev, 8, speed_steps=300)
        s = dev.link_stats()
        assert s["reconnects"] == 1
        kinds = _kinds(dev)
        assert "link_lost" in kinds and "reconnect" in kinds
        log = list(dev.fake.speed_log)
        # before the outage: 300; first thing on the new link: stop; then the run resumes
        first_stop = log.index((0, 0), 1)
        assert log[first_stop - 1] == (300, 300) and log[first_stop + 1:][-1] == (300, 300)
    finally:
        dev.close()
    assert dev.fake.speed_command == (0, 0)


def test_fault_injected_from_a_test():
    dev = _open("epuck1", "binary")
    assert dev.fake is not None
    try:
        _run(dev, 2)
        dev.fake.inject("stall")
        _run(dev, 2)
        assert dev.link_stats()["timeouts"] >= 1
    finally:
        dev.close()


def test_link_that_stays_down_is_a_safety_stop_and_close_does_not_raise():
    dev = _open("epuck1", "binary", "close@3", "&reconnect_timeout_s=0.2&outage_s=5")
    try:
        with pytest.raises(SafetyStop, match="reconnect failed"):
            _run(dev, 5)
        kinds = _kinds(dev)
        assert "link_lost" in kinds
    finally:
        dev.close()                       # stop on a dead link: recorded, never raised
    assert "stop_failed" in _kinds(dev)
