"""The e-puck driver against the fake: byte transcripts per protocol and model, units, lockstep."""

from __future__ import annotations

import math
import struct

import pytest

from drivers import epuck_protocol as p
from drivers.epuck import EPuckRobot
from drivers.factory import open_device
from sim_backends.diffdrive import DiffDrive, geometry_for_model

CASES = [("epuck1", "binary"), ("epuck1", "ascii"), ("epuck2", "packet"), ("epuck2", "binary"),
         ("epuck2", "ascii"), ("epuck2", "wifi")]


def _open(model: str, protocol: str, extra: str = "") -> tuple[EPuckRobot, DiffDrive]:
    plant = DiffDrive(geometry_for_model(model))
    dev = open_device(f"epuck+fake://?model={model}&protocol={protocol}{extra}", name="r",
                      plant=plant)
    assert isinstance(dev, EPuckRobot)
    return dev, plant


def _since(dev: EPuckRobot, mark: int) -> list[tuple[str, bytes]]:
    assert dev.fake is not None
    return list(dev.fake.transcript)[mark:]


def test_handshake_transcript():
    dev, _ = _open("epuck1", "binary")
    try:
        assert dev.fake is not None
        rx = [b for d, b in dev.fake.transcript if d == "RX"]
        tx = [b for d, b in dev.fake.transcript if d == "TX"]
        # a run of 0x00 (ignored), then "\r" opens a line that "V\r" completes
        assert rx[0] == b"\rV\r"
        assert tx[0] == b"v,Version 1.2.2 August 2008 GCtronic\r\nHW version: 1300\r\n"
        assert dev.version is not None and dev.version.model == "epuck1"
    finally:
        dev.close()


@pytest.mark.parametrize("model,protocol", CASES)
def test_speed_and_read_transcripts(model, protocol):
    dev, plant = _open(model, protocol)
    try:
        mark = len(dev.fake.transcript)
        applied = dev.set_wheel_speeds_rad_s(100 * p.RAD_PER_STEP, -100 * p.RAD_PER_STEP)
        assert applied == pytest.approx((100 * p.RAD_PER_STEP, -100 * p.RAD_PER_STEP))
        # lockstep: the command has landed on the plant when the call returns
        assert plant.left_rad_s == pytest.approx(100 * p.RAD_PER_STEP)
        tr = _since(dev, mark)
        if protocol == "binary":
            assert tr == [("RX", bytes.fromhex("bc 6400 9cff bb 00")),
                          ("TX", bytes.fromhex("6400 9cff"))]
        elif protocol == "ascii":
            assert tr == [("RX", b"D,100,-100\r"), ("TX", b"d\r\n")]
        elif protocol == "packet":
            assert tr[0] == ("RX", p.packet_request(p.Actuators(100, -100)))
            assert tr[1][0] == "TX" and len(tr[1][1]) == 103
        else:
            # sequence matching on the radio's stream (socket_e-puck2.c socket_task): the speeds
            # with request 0 until a 0x03 header comes back, then request 2 and the first 0x02
            marker = p.WifiCommand(request=0, left=100, right=-100).encode()
            fetch = p.WifiCommand(request=p.WIFI_REQ_SENSORS, left=100, right=-100).encode()
            assert [b for d, b in tr if d == "RX"][:2] == [marker, fetch]
            i = tr.index(("RX", fetch))
            assert tr[0] == ("RX", marker) and ("TX", b"\x03") in tr[1:i]
            assert tr[i + 1][0] == "TX" and len(tr[i + 1][1]) == 105 and tr[i + 1][1][0] == 2
        for _ in range(10):
            plant.step(0.1)
        mark = len(dev.fake.transcript)
        r = dev.read()
        assert abs(r["steps_left"] - 100) <= 1 and abs(r["steps_right"] + 100) <= 1
        assert r["wheel_left_rad"] == pytest.approx(r["steps_left"] * p.RAD_PER_STEP)
        tr = _since(dev, mark)
        if protocol == "binary":
            assert tr == [("RX", b"\xaf\x00"), ("TX", struct.pack("<hh", 100, -100))]
        elif protocol == "ascii":
            assert tr == [("RX", b"Q\r"), ("TX", b"q,100,-100\r\n")]
        else:
            assert "proximity_0" in r and r["battery_raw"] == 3600
    finally:
        dev.close()
    assert dev.fake.speed_command == (0, 0)            # close() stops the robot


@pytest.mark.parametrize("model,protocol", [("epuck1", "binary"), ("epuck2", "packet"),
                                            ("epuck1", "ascii")])
def test_counters_unwrap_past_16_bits(model, protocol):
    dev, plant = _open(model, protocol)
    try:
        dev.read()
        for k in range(1, 8):
            plant.left_angle_rad = 10000 * k * p.RAD_PER_STEP
            plant.right_angle_rad = -10000 * k * p.RAD_PER_STEP
            r = dev.read()
            assert r["steps_left"] == 10000 * k and r["steps_right"] == -10000 * k
    finally:
        dev.close()


@pytest.mark.parametrize("model,limit", [("epuck1", 1000), ("epuck2", 1100)])
def test_clamp_reported_and_returned(model, limit):
    dev, plant = _open(model, "binary" if model == "epuck1" else "packet")
    try:
        left, right = dev.set_wheel_speeds_rad_s(10.0, -10.0)
        assert left == pytest.approx(limit * p.RAD_PER_STEP)
        assert right == pytest.approx(-limit * p.RAD_PER_STEP)
        assert dev.fake.applied_steps_s == (limit, -limit)
        dev.set_wheel_speeds_rad_s(10.0, 0.0)            # still clamping: one event only
        events = [e for e in dev.drain_events() if e.kind == "clamp"]
        assert len(events) == 1 and str(limit) in events[0].detail
        assert dev.link_stats()["clamps"] == 2
        v_left, _ = dev.set_wheel_speeds_m_s(0.05, 0.05)
        assert v_left == pytest.approx(round(0.05 / 0.02 / p.RAD_PER_STEP) * p.RAD_PER_STEP * 0.02)
    finally:
        dev.close()


def test_link_stats_and_snapshot():
    dev, _ = _open("epuck1", "binary", "&sensors=prox,battery")
    try:
        for _ in range(5):
            dev.set_wheel_speeds_rad_s(1.0, 1.0)
            r = dev.read()
        assert r["proximity_0"] == 12 and r["battery_raw"] == 3600
        snap = dev.snapshot()
        assert snap["selector"] == 3 and snap["proximity"][:2] == [12, 9]   # Asercom: selector 3
        assert snap["version"].startswith("1.2.2")
        s = dev.link_stats()
        assert s["exchanges"] >= 13 and s["timeouts"] == 0 and s["reconnects"] == 0
        assert 0 < s["mean_exchange_ms"] <= s["p99_exchange_ms"]
    finally:
        dev.close()


def test_model_detected_when_not_given():
    plant = DiffDrive(geometry_for_model("epuck2"))
    from drivers.epuck_fake import FakeEPuck
    with FakeEPuck(plant, model="epuck2") as fake:
        dev = open_device(fake.url, name="r")
        try:
            assert isinstance(dev, EPuckRobot)
            assert dev.model == "epuck2" and dev.protocol == "packet"
            assert dev.max_wheel_rad_s == pytest.approx(1100 * p.RAD_PER_STEP)
        finally:
            dev.close()


def test_exception_in_run_leaves_robot_stopped():
    dev, _ = _open("epuck1", "binary")
    with pytest.raises(KeyboardInterrupt):
        with dev:
            dev.set_wheel_speeds_rad_s(3.0, 3.0)
            raise KeyboardInterrupt
    assert dev.fake.speed_command == (0, 0) and dev.fake.speed_log[-1] == (0, 0)


def test_bad_device_strings_are_one_line_errors():
    for url, msg in [("epuck://", "serial device"), ("epuck+tcp://host", "HOST:PORT"),
                     ("epuck+fake://?model=p1_paper", "plant geometry"),
                     ("epuck+fake://?protocol=morse", "protocol"),
                     ("epuck:///dev/x?sensors=sonar", "sensors")]:
        with pytest.raises(ValueError, match=msg):
            open_device(url, name="r", plant=DiffDrive(geometry_for_model("epuck1")))
    from drivers.errors import DeviceError
    with pytest.raises(DeviceError, match="no such device"):
        open_device("epuck:///dev/does-not-exist-42", name="r")


def test_wall_clock_fake_without_plant():
    dev = open_device("epuck+fake://?model=epuck1", name="r")
    try:
        assert dev.fake is not None and dev.fake.time_mode == "wall"  # type: ignore[attr-defined]
        dev.set_wheel_speeds_rad_s(math.pi, math.pi)
    finally:
        dev.close()


def test_second_client_on_the_same_port_is_told_busy():
    from drivers.epuck_fake import FakeEPuck
    from drivers.errors import DeviceError
    with FakeEPuck(model="epuck1") as fake:
        first = open_device(fake.url, name="a")
        try:
            with pytest.raises(DeviceError, match="port busy"):
                open_device(fake.url, name="b")
        finally:
            first.close()
