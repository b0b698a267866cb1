"""The driver over the e-puck2 WiFi stream, and over descriptors above 1024 (issues 11 and 14).

The radio (``socket_e-puck2.c`` ``socket_task``) streams the last command's answer every loop and
sends sensor samples one UART exchange old (``uart_e-puck2.c`` ``uart_get_data_ptr``): a read must
never return a packet sampled before it was asked for.
"""

from __future__ import annotations

import contextlib
import os
import resource
import socket
import struct
import time

import pytest

from drivers import epuck_protocol as p
from drivers.epuck import EPuckRobot
from drivers.epuck_fake import FakeEPuck
from drivers.errors import DeviceOpenError
from drivers.factory import open_device
from sim_backends.diffdrive import DiffDrive, geometry_for_model


def _open_wifi(stream: bool, loop_s: float = 0.002) -> tuple[EPuckRobot, DiffDrive]:
    plant = DiffDrive(geometry_for_model("epuck2"))
    dev = open_device(f"epuck+fake://?model=epuck2&protocol=wifi&wifi_stream={int(stream)}"
                      f"&wifi_loop_s={loop_s}", name="w", plant=plant)
    assert isinstance(dev, EPuckRobot)
    return dev, plant


@pytest.mark.parametrize("stream", [True, False])
def test_wifi_read_is_never_stale(stream):
    dev, plant = _open_wifi(stream)
    try:
        assert dev.fake is not None and dev.fake.wifi_stream is stream
        for k in range(1, 8):
            if stream:   # let the radio stream a few packets sampled before the change
                sent = dev.fake.wifi_packets
                while dev.fake.wifi_packets < sent + 3:
                    time.sleep(0.001)
            plant.left_angle_rad = 37 * k * p.RAD_PER_STEP      # the robot moved since then
            plant.right_angle_rad = -11 * k * p.RAD_PER_STEP
            r = dev.read()
            assert (r["steps_left"], r["steps_right"]) == (37 * k, -11 * k)
        if stream:       # packets sampled before each request were there, and were dropped
            assert dev.link_stats()["stale_packets"] > 0
    finally:
        dev.close()
    assert dev.fake.applied_steps_s == (0, 0)


def test_wifi_speed_has_reached_the_wheels_when_the_call_returns():
    dev, plant = _open_wifi(True)
    try:
        for v in (100, -250, 700, 0, 1100):
            dev.set_wheel_speeds_rad_s(v * p.RAD_PER_STEP, -v * p.RAD_PER_STEP)
            assert dev.fake is not None and dev.fake.applied_steps_s == (v, -v)
            assert plant.left_rad_s == pytest.approx(v * p.RAD_PER_STEP)
        dev.stop()
        assert dev.fake.applied_steps_s == (0, 0) and plant.left_rad_s == 0.0
    finally:
        dev.close()


def test_wifi_bad_header_byte_is_named_and_the_stream_reframed():
    dev, _ = _open_wifi(True)
    try:
        assert dev.fake is not None
        dev.fake.inject("garbage")
        dev.set_wheel_speeds_rad_s(1.0, 1.0)
        details = [e.detail for e in dev.drain_events() if e.kind == "desync"]
        assert details and "0xa5" in details[0] and "\n" not in details[0]
        assert dev.link_stats()["resyncs"] >= 1
        r = dev.read()                                        # and the link works again
        assert "steps_left" in r
    finally:
        dev.close()


def test_driver_stop_stops_the_wheels_on_every_protocol():
    """The driver stops with D 0,0 (never relies on E after S): the motors run 0."""
    for model, protocol in [("epuck1", "binary"), ("epuck1", "ascii"), ("epuck2", "packet")]:
        plant = DiffDrive(geometry_for_model(model))
        dev = open_device(f"epuck+fake://?model={model}&protocol={protocol}", name="r",
                          plant=plant)
        assert isinstance(dev, EPuckRobot) and dev.fake is not None
        try:
            dev.set_wheel_speeds_rad_s(3.0, -3.0)
            dev.stop()
            assert dev.fake.applied_steps_s == (0, 0) and plant.left_rad_s == 0.0
        finally:
            dev.close()


def test_missing_device_is_an_open_error():
    with pytest.raises(DeviceOpenError, match="no such device"):
        open_device("epuck:///dev/does-not-exist-43", name="r")


# ---- file descriptors above 1024 (issue 14) ------------------------------------------------------

@contextlib.contextmanager
def _low_fds_taken(above: int = 1100):
    """Fill every descriptor below ``above`` so that whatever opens next gets a high number."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = above + 256
    if soft < want:
        if hard != resource.RLIM_INFINITY and hard < want:
            pytest.skip(f"RLIMIT_NOFILE hard limit {hard} < {want}")
        resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
    held: list[int] = []
    try:
        fd = os.open(os.devnull, os.O_RDONLY)
        held.append(fd)
        while fd < above:
            fd = os.dup(held[0])
            held.append(fd)
        yield
    finally:
        for fd in held:
            os.close(fd)
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))


@pytest.mark.parametrize("model,protocol", [("epuck1", "binary"), ("epuck2", "packet"),
                                            ("epuck2", "wifi"), ("epuck1", "ascii")])
def test_fake_and_driver_work_with_descriptors_above_1024(model, protocol):
    with _low_fds_taken():
        plant = DiffDrive(geometry_for_model(model))
        extra = "&wifi_loop_s=0.002" if protocol == "wifi" else ""
        dev = open_device(f"epuck+fake://?model={model}&protocol={protocol}{extra}", name="hi",
                          plant=plant)
        assert isinstance(dev, EPuckRobot) and dev.fake is not None
        try:
            ser_fd = dev._ser.fileno()
            fake_fd = dev.fake._fileno()
            assert ser_fd > 1024 and fake_fd > 1024
            mark = len(dev.fake.transcript)
            dev.set_wheel_speeds_rad_s(200 * p.RAD_PER_STEP, 200 * p.RAD_PER_STEP)
            assert dev.fake.applied_steps_s == (200, 200)
            plant.left_angle_rad = plant.right_angle_rad = 321 * p.RAD_PER_STEP
            assert dev.read()["steps_left"] == 321
            if protocol == "binary":
                assert list(dev.fake.transcript)[mark:mark + 2] == [
                    ("RX", bytes.fromhex("bc c800 c800 bb 00")), ("TX", bytes.fromhex("c800 c800"))]
        finally:
            dev.close()
        assert dev.fake.applied_steps_s == (0, 0)


def test_raw_tcp_client_with_a_high_descriptor():
    with _low_fds_taken(), FakeEPuck(model="epuck1", transport="tcp") as f:
        with socket.create_connection(("127.0.0.1", f.port), timeout=2) as s:
            assert s.fileno() > 1024
            s.settimeout(2)
            got = b""
            while not got.endswith(b"help\r\n"):
                got += s.recv(4096)                           # the boot banner
            s.sendall(b"\xaf\x00")
            assert s.recv(4) == struct.pack("<hh", 0, 0)
