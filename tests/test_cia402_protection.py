"""Drive-side protection, tested against the simulated drive acting as a standard drive (no
private watchdog): the host's heartbeat consumed by each drive (0x1016) with the 0x6007
abort-connection reaction; bus-off and error-passive seen by the host; EMCY warnings vs errors.

Stated reaction time: a drive stops once its consumer time (``host_timeout_ms``, here 500 ms)
has passed since the host's last heartbeat (each heartbeat restarts the fake's consumer timer).
"""

from __future__ import annotations

import time

import can
import pytest

from drivers import cia402 as c
from drivers.errors import SafetyStop
from drivers.factory import open_device
from sim_backends.scara import ScaraPlant

HOST_TIMEOUT_MS = 500


def _wait_for(cond, timeout_s: float = 3.0) -> bool:
    """Poll ``cond`` (behaviour, not speed: a generous deadline for a loaded machine)."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def _open(query: str = ""):
    plant = ScaraPlant()
    dev = open_device(f"scara+fake://?nodes=1,2&host_timeout_ms={HOST_TIMEOUT_MS}{query}",
                      name="arm", plant=plant)
    return dev, plant


def _run(dev, n: int, cmd=None) -> None:
    for _ in range(n):
        dev.read()
        dev.apply(cmd or {"tau1_nm": 0.4, "tau2_nm": 0.4})


def test_drives_are_configured_to_consume_the_host_heartbeat():
    dev, _ = _open()
    try:
        time.sleep(0.25)
        for nid in (1, 2):
            d = dev.rack.drive(nid)
            assert d.consumer_entries() == [(127, HOST_TIMEOUT_MS / 1000)]
            assert d.param(c.ABORT_CONNECTION_OPTION_CODE) == c.ABORT_QUICK_STOP
            assert 127 in d.heartbeat_seen           # the host produces a heartbeat
    finally:
        dev.close()


def test_a_drive_without_a_heartbeat_consumer_is_refused_unless_protection_is_off():
    from drivers.scara_drive_sim import DriveBehaviour

    b = DriveBehaviour(heartbeat_consumer=False)
    with pytest.raises(Exception, match=r"arm: node 1: cannot set up drive-side protection "
                                        r"\(0x1016 .*Object does not exist; host_timeout_ms=0"):
        open_device("scara+fake://?nodes=1,2", name="arm", plant=ScaraPlant(), drive_behaviour=b)
    with open_device("scara+fake://?nodes=1,2&host_timeout_ms=0", name="arm",
                     plant=ScaraPlant(), drive_behaviour=b) as dev:
        dev.apply({"tau1_nm": 0.0, "tau2_nm": 0.0})
        assert "no drive-side protection" in dev.card.fallback_stop()


def test_host_silent_for_1_s_drives_stop_within_the_heartbeat_consumer_time():
    dev, plant = _open()
    try:
        time.sleep(0.25)                              # a few host heartbeats
        _run(dev, 5)
        assert plant.tau_nm[0] == pytest.approx(0.4, abs=1e-3)
        dev.card.silence_host()                       # the host dies: no heartbeat, no SYNC
        time.sleep(1.0)
        assert list(plant.tau_nm) == [0.0, 0.0]
        for nid in (1, 2):
            d = dev.rack.drive(nid)
            assert d.state == "QUICK STOP ACTIVE"
            last_hb = d.heartbeat_seen[127]
            t_stop = next(t for t, what in d.events if what.startswith("quick stop"))
            reaction = t_stop - last_hb
            print(f"node {nid}: quick stop {reaction * 1000:.0f} ms after the last host "
                  f"heartbeat (consumer time {HOST_TIMEOUT_MS} ms)")
            assert reaction >= HOST_TIMEOUT_MS / 1000     # not before the consumer time
    finally:
        dev.close()


def test_abort_option_fault_puts_the_drives_in_fault():
    dev, plant = _open("&abort_option=1")
    try:
        time.sleep(0.15)
        _run(dev, 3)
        dev.card.silence_host()
        assert _wait_for(lambda: {dev.rack.drive(n).state for n in (1, 2)} == {"FAULT"})
        assert list(plant.tau_nm) == [0.0, 0.0]
        assert dev.rack.drive(1).fault_code == c.EMCY_HEARTBEAT
    finally:
        dev.close()


def test_a_consumer_time_written_while_monitoring_applies_from_the_next_heartbeat():
    dev, _ = _open()
    try:
        time.sleep(0.25)
        _run(dev, 3)
        # node 1 now gives the host 100 ms, node 2 keeps 500 ms (CiA 301 0x1016)
        dev.card._sdo_write(dev.card.axes[0], c.CONSUMER_HEARTBEAT_TIME, (127 << 16) | 100, sub=1)
        time.sleep(0.25)                              # a few more host heartbeats
        dev.card.silence_host()
        assert _wait_for(lambda: {dev.rack.drive(n).state for n in (1, 2)}
                         == {"QUICK STOP ACTIVE"})
        stops = [next(t for t, what in dev.rack.drive(n).events if what.startswith("quick stop"))
                 for n in (1, 2)]
        assert stops[0] < stops[1]                    # the shorter consumer time ran out first
    finally:
        dev.close()


def _inject(dev, msg: can.Message) -> can.BusABC:
    bus = can.Bus(channel=dev.card.bus_kwargs["channel"], interface="virtual")
    bus.send(msg)
    return bus


def _until_stop(dev, max_ticks: int = 200) -> SafetyStop:
    for _ in range(max_ticks):
        try:
            _run(dev, 1)
        except SafetyStop as stop:
            return stop
        time.sleep(0.002)
    raise AssertionError("no safety stop")


def test_bus_off_during_a_run_says_what_really_happened():
    dev, plant = _open()
    bus = None
    try:
        time.sleep(0.15)
        _run(dev, 5)
        bus = _inject(dev, can.Message(arbitration_id=0x40, is_error_frame=True,
                                       data=bytes(8)))     # socketcan CAN_ERR_BUSOFF
        stop = _until_stop(dev)
        assert stop.reason.startswith("CAN bus-off (error frame 0x00000040)")
        events = dev.drain_events()
        assert [e.kind for e in events] == ["safety_stop"]
        detail = events[0].detail
        assert "quick stop not confirmed" in detail and "torque off on every axis" not in detail
        assert f"0x1016 consumer {HOST_TIMEOUT_MS} ms" in detail
        assert events[0].data["confirmed"] is False
        # the drives stop by themselves once the host heartbeat is gone
        assert _wait_for(lambda: {dev.rack.drive(n).state for n in (1, 2)}
                         == {"QUICK STOP ACTIVE"})
        assert list(plant.tau_nm) == [0.0, 0.0]
        with pytest.raises(SafetyStop, match="bus-off"):
            dev.read()
    finally:
        dev.close()
        if bus is not None:
            bus.shutdown()


def test_error_passive_ends_the_run():
    dev, _ = _open()
    bus = None
    try:
        _run(dev, 2)
        bus = _inject(dev, can.Message(arbitration_id=0x04, is_error_frame=True,
                                       data=bytes([0, 0x20, 0, 0, 0, 0, 0, 0])))
        stop = _until_stop(dev)
        assert "CAN controller error-passive (tx" in stop.reason
        events = dev.drain_events()
        assert events[0].detail.startswith("torque off on every axis: CAN controller")
        assert {dev.rack.drive(n).state for n in (1, 2)} == {"QUICK STOP ACTIVE"}
    finally:
        dev.close()
        if bus is not None:
            bus.shutdown()


def test_emcy_warning_is_an_event_and_an_error_stops():
    dev, plant = _open()
    try:
        _run(dev, 2)
        dev.rack.drive(1).warn(0x4210)                 # temperature, generic bit clear
        warnings = []
        for _ in range(100):
            _run(dev, 1)
            warnings += [e for e in dev.drain_events() if e.kind == "drive_warning"]
            if warnings:
                break
            time.sleep(0.002)
        assert warnings and "node 1: EMCY 0x4210 (excess temperature device" in warnings[0].detail
        assert dev.card.status(0).state == "OPERATION ENABLED"
        assert dev.card.status(0).statusword & c.SW_WARNING
        dev.rack.drive(2).node.emcy.send(0x2310, c.ER_GENERIC | c.ER_CURRENT)  # overcurrent
        stop = _until_stop(dev)
        assert "node 2: EMCY 0x2310" in stop.reason
        assert list(plant.tau_nm) == [0.0, 0.0]
    finally:
        dev.close()


def test_emcy_warn_list_overrides_the_error_register():
    dev, _ = _open("&emcy_warn=0x2310")
    try:
        dev.rack.drive(2).node.emcy.send(0x2310, c.ER_GENERIC | c.ER_CURRENT)
        seen = []
        for _ in range(100):
            _run(dev, 1)
            seen += [e.kind for e in dev.drain_events()]
            if seen:
                break
            time.sleep(0.002)
        assert seen == ["drive_warning"]
    finally:
        dev.close()


@pytest.mark.parametrize("code, register, kind", [
    (0x0000, 0x00, "reset"), (0x4210, c.ER_TEMPERATURE, "warning"),
    (0x4210, c.ER_GENERIC | c.ER_TEMPERATURE, "error"), (0x8611, 0x21, "error"),
    (0x8130, c.ER_COMMUNICATION, "warning"),
])
def test_classify_emcy(code, register, kind):
    assert c.classify_emcy(code, register).kind == kind


def test_a_drive_left_in_fault_blocks_open_with_a_hint_and_reset_faults_clears_it():
    dev, plant = _open()
    try:
        dev.rack.drive(2).fault(0x2310)
        dev.card.on_close = None              # the drives stay powered
        dev.card.close()                      # the run ends; the drive stays in FAULT
        with pytest.raises(Exception, match=r"arm: node 2: drive in FAULT .*reset it first "
                                            r"\(hil arm reset, or reset_faults=1\)"):
            dev.card.open()
        assert dev.rack.drive(2).state == "FAULT"   # NMT reset communication keeps it
        dev.card.opts.reset_faults = True
        dev.card.open()
        assert dev.card.status(1).state == "OPERATION ENABLED"
    finally:
        dev.close()
        dev.rack.stop()


def test_a_drive_that_stopped_by_itself_ends_the_run():
    dev, plant = _open()
    try:
        _run(dev, 2)
        dev.rack.drive(1).abort_connection("test")     # e.g. its own consumer ran out
        with pytest.raises(SafetyStop, match=r"joint 1 drive is not enabled \(QUICK STOP ACTIVE"):
            _run(dev, 3)
    finally:
        dev.close()


def test_drive_timestamps_far_from_host_time_do_not_trip_the_heartbeat_check():
    # PCAN stamps frames from the adapter's boot; here the drives' frames keep timestamp 0.0
    from drivers.scara_drive_sim import DriveRack

    dev, plant = _open()
    try:
        assert isinstance(dev.rack, DriveRack)
    finally:
        dev.close()
    rack = DriveRack("ts-test", plant, [1, 2], bus_options={"preserve_timestamps": True})
    dev.rack, dev.card.bus_kwargs = rack, {"channel": "ts-test", "interface": "virtual"}
    dev.card.on_close = rack.stop
    dev.open()
    try:
        time.sleep(0.25)
        _run(dev, 5)
        assert dev.card.axes[0].node.nmt.timestamp == 0.0   # what the bus said
    finally:
        dev.close()


@pytest.mark.parametrize("kind, reason", [
    ("emcy", r"node 1: EMCY 0x2310 \(continuous over current|drive fault: node 1 .*FAULT"),
    ("heartbeat_loss", r"node 1: no heartbeat for"),
])
def test_injected_faults_stop_the_arm(kind, reason):
    dev, plant = _open("&heartbeat_ms=50&heartbeat_timeout_s=0.3")
    try:
        assert set(dev.fault_kinds()) == {"emcy", "emcy_warning", "heartbeat_loss"}
        _run(dev, 2)
        dev.inject_fault(kind)
        deadline = time.monotonic() + 5.0
        with pytest.raises(SafetyStop, match=reason):
            while time.monotonic() < deadline:
                _run(dev, 1)
                time.sleep(0.005)
        assert list(plant.tau_nm) == [0.0, 0.0]
    finally:
        dev.close()


def test_injected_emcy_warning_keeps_the_arm_running():
    dev, _ = _open()
    try:
        dev.inject_fault("emcy_warning")
        assert _wait_for(lambda: (_run(dev, 1), any(
            e.kind == "drive_warning" for e in dev.drain_events()))[1])
        _run(dev, 3)
    finally:
        dev.close()
