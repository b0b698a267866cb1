"""The fake e-puck answers every documented command byte for byte, as a third-party client sees it.

The client side here is plain os.open/os.write/os.read (and socket): no project code.
"""

from __future__ import annotations

import math
import os
import select
import socket
import struct
import time

import pytest

from drivers.epuck_fake import FakeEPuck
from sim_backends.diffdrive import DiffDrive, geometry_for_model

BANNER = (b"\x0c\x07WELCOME to the SerCom protocol on e-Puck\r\n"
          b"the EPFL education robot type \"H\" for help\r\n")


def _read(fd: int, n: int | None = None, quiet_s: float = 0.08, limit_s: float = 2.0) -> bytes:
    out = b""
    end = time.monotonic() + limit_s
    while time.monotonic() < end and (n is None or len(out) < n):
        r, _, _ = select.select([fd], [], [], quiet_s)
        if not r:
            if n is None:
                break
            continue
        out += os.read(fd, 65536)
    return out


def _talk(fd: int, data: bytes, n: int | None = None) -> bytes:
    os.write(fd, data)
    return _read(fd, n)


@pytest.fixture(params=["epuck1", "epuck2"])
def model(request):
    return request.param


@pytest.fixture
def fake(model):
    plant = DiffDrive(geometry_for_model(model))
    with FakeEPuck(plant, model=model) as f:
        yield f


@pytest.fixture
def client(fake):
    fd = os.open(fake.pty_path, os.O_RDWR | os.O_NOCTTY)
    yield fd
    os.close(fd)


def test_boot_banner_then_version(fake, client, model):
    assert _read(client, len(BANNER)) == BANNER
    hw = b"FFFF" if model == "epuck2" else b"1300"
    version = (b"v,Version 2.0 January 2018 GCtronic\r\n" if model == "epuck2"
               else b"v,Version 1.2.2 August 2008 GCtronic\r\n")
    assert _talk(client, b"V\r") == version + b"HW version: " + hw + b"\r\n"


ASCII_COMMON = [
    (b"D,100,-200\r", b"d\r\n"),
    (b"E\r", b"e,100,-200\r\n"),
    (b"d,5,6\n", b"d\r\n"),             # first letter upper-cased, \n also ends a line
    (b"\r\n\r\nE\r", b"e,5,6\r\n"),      # leading CR/LF skipped
    (b"P,10,-20\r", b"p\r\n"),
    (b"Q\r", b"q,10,-20\r\n"),
    (b"N\r", b"n,12,9,7,5,6,8,10,11\r\n"),
    (b"O\r", b"o,3900,3900,3900,3900,3900,3900,3900,3900\r\n"),
    (b"b\r", b"b,3600 (54%)\r\n"),
    (b"C\r", None),
    (b"L,1,1\r", b"l\r\n"),
    (b"B,1\r", b"b\r\n"),
    (b"F,1\r", b"f\r\n"),
    (b"T,0\r", b"t\r\n"),
    (b"U\r", b"u,5,6,4\r\n"),
    (b"I\r", b"i,1,40,40,8,3200\r\n"),
    (b"S\r", b"s\r\n"),
    (b"E\r", b"e,0,0\r\n"),
    (b"X\r", b"z,Command not found\r\n"),
    (b"xyz\r", b"z,Command not found\r\n"),
]


def test_ascii_commands(fake, client, model):
    _read(client)
    for req, want in ASCII_COMMON:
        got = _talk(client, req)
        if req == b"C\r":
            want = b"c,3\r\n" if model == "epuck2" else b"c,0\r\n"
        assert got == want, req
    acc = b"a,0,0,2048\r\n" if model == "epuck2" else b"a,2048,2048,2860\r\n"
    assert _talk(client, b"A\r") == acc
    floor = b"m,820,830,815,0\r\n" if model == "epuck2" else b"m,820,830,815,0,0\r\n"
    assert _talk(client, b"M\r") == floor
    help_text = _talk(client, b"H\r")
    assert help_text.startswith(b"\n\"A\"") and b'"V"       Version of SerCom\r\n' in help_text
    assert _talk(client, b"K\r").endswith(b"k, Calibration finished\r\n")


def test_reset_differs_between_models(fake, client, model):
    _read(client)
    _talk(client, b"D,300,300\rP,5,5\r")
    got = _talk(client, b"R\r")
    if model == "epuck1":
        assert got == b"r\r\n" + BANNER            # answers, reboots: banner again
        assert _talk(client, b"E\r") == b"e,0,0\r\n"
        assert _talk(client, b"Q\r") == b"q,0,0\r\n"
    else:
        assert got == b""                         # e-puck2 ignores R
        assert _talk(client, b"E\r") == b"e,300,300\r\n"


def test_speed_clamp_and_int_width(fake, client, model):
    _read(client)
    assert _talk(client, b"D,5000,-5000\r") == b"d\r\n"
    lim = 1100 if model == "epuck2" else 1000
    assert fake.applied_steps_s == (lim, -lim)
    assert _talk(client, b"E\r") == b"e,5000,-5000\r\n"   # E reports what was commanded
    # sscanf %d into a 16-bit int on the dsPIC wraps; 32-bit on the e-puck2
    _talk(client, b"D,70000,0\r")
    want = b"e,4464,0\r\n" if model == "epuck1" else b"e,70000,0\r\n"
    assert _talk(client, b"E\r") == want
    _talk(client, b"D,7\r")                     # sscanf stops early: right wheel unchanged
    assert _talk(client, b"E\r") == b"e,7,0\r\n"


def test_binary_replies_concatenated_after_zero(fake, client, model):
    _read(client)
    req = bytes.fromhex("bc 6400 9cff") + bytes.fromhex("bb af b2 9e") + b"\x00"
    got = _talk(client, req, 4 + 4 + 16 + 2)
    assert got == (struct.pack("<hh", 100, -100) + struct.pack("<hh", 0, 0)
                   + struct.pack("<8H", 12, 9, 7, 5, 6, 8, 10, 11) + struct.pack("<H", 3600))
    assert _talk(client, b"\xbc\x00\x00\x00\x00\x00") == b""     # D alone: no reply at all
    assert _talk(client, bytes.fromhex("b0 e803 18fc af 00"), 4) == struct.pack("<hh", 1000,
                                                                                -1000)
    floor = _talk(client, b"\xb3\x00", 8)
    assert len(floor) == (8 if model == "epuck2" else 10)
    assert len(_talk(client, b"\x9f\x00", 6)) == 6 and len(_talk(client, b"\xbf\x00", 12)) == 12
    assert len(_talk(client, b"\x8b\x00", 6)) == 6 and len(_talk(client, b"\xb1\x00", 16)) == 16
    assert _talk(client, b"\xb4\x08\x01\x00") == b"" and fake.body_led == 1
    img = _talk(client, b"\xb7\x00", 3 + 3200)
    assert img[:3] == bytes([1, 40, 40]) and len(img) == 3203
    assert _talk(client, b"\x98\x00") == b""                    # unknown: silently ignored


def test_missing_argument_eats_next_request(fake, client):
    """The pitfall every client handles: a short D swallows the next packet's bytes."""
    _read(client)
    assert _talk(client, b"\xbc\x64\x00") == b""          # waits for 2 more bytes
    assert _talk(client, b"\xaf\x00") == b""              # ...they were Q and 0x00
    assert _talk(client, b"\x00" * 8 + b"\rV\r").startswith(b"v,Version")  # resync works


def test_newline_before_binary_swallows_it(fake, client):
    _read(client)
    assert _talk(client, b"E\r\n") == b"e,0,0\r\n"
    assert _talk(client, b"\xaf\x00") == b""              # the \n opened a line: no binary reply
    assert _talk(client, b"\r") == b"z,Command not found\r\n"


def test_epuck2_packet_and_epuck1_ignores_it(fake, client, model):
    _read(client)
    fake.plant.left_angle_rad = 40000 * 2 * math.pi / 1000    # counter beyond 16 bits
    act = bytes([0]) + struct.pack("<hh", 500, -500) + bytes([0x10]) + bytes(12) + b"\x00"
    req = b"\xf7" + act + b"\xf8\x00"
    assert len(req) == 22
    got = _talk(client, req, 103 if model == "epuck2" else None)
    if model == "epuck1":
        # 0xF7/0xF8 are not commands there; the payload bytes are parsed (and ignored) instead
        assert got == b"" or len(got) != 103
        return
    assert len(got) == 103 and got[102] == 0 and got[89] == 3
    assert fake.applied_steps_s == (500, -500) and fake.body_led == 1
    assert struct.unpack_from("<h", got, 79)[0] == 40000 - 65536   # low 16 bits of int32
    assert _talk(client, b"Q\r") == b"q,40000,0\r\n"                 # ASCII shows int32
    # flag bit2: the speeds are counter values
    act2 = bytes([4]) + struct.pack("<hh", 7, 8) + bytes(14)
    _talk(client, b"\xf7" + act2 + b"\xf8\x00", 103)
    assert _talk(client, b"Q\r") == b"q,7,8\r\n"


def test_epuck1_counters_wrap_16_bits():
    plant = DiffDrive(geometry_for_model("epuck1"))
    with FakeEPuck(plant, model="epuck1") as f:
        plant.left_angle_rad = 40000 * 2 * math.pi / 1000
        fd = os.open(f.pty_path, os.O_RDWR | os.O_NOCTTY)
        try:
            _read(fd)
            assert _talk(fd, b"Q\r") == b"q,-25536,0\r\n"
        finally:
            os.close(fd)


def test_1000_steps_for_1_s_of_simulated_time(fake, client):
    _read(client)
    assert _talk(client, b"D,1000,-1000\r") == b"d\r\n"
    for _ in range(10):
        fake.plant.step(0.1)      # lockstep: the simulation steps the plant, not the fake
    left, right = (int(v) for v in _talk(client, b"Q\r")[2:].split(b","))
    assert abs(left - 1000) <= 1 and abs(right + 1000) <= 1


def test_wall_clock_mode_turns_wheels_in_real_time():
    with FakeEPuck(model="epuck1", time_mode="wall") as f:
        fd = os.open(f.pty_path, os.O_RDWR | os.O_NOCTTY)
        try:
            _read(fd)
            _talk(fd, b"D,500,500\r")
            time.sleep(0.3)
            left = int(_talk(fd, b"Q\r")[2:].split(b",")[0])
            assert 100 < left < 400
        finally:
            os.close(fd)


def test_tcp_serial_bridge_and_wifi():
    with FakeEPuck(model="epuck1", transport="tcp") as f:
        with socket.create_connection(("127.0.0.1", f.port), timeout=2) as s:
            assert _read(s.fileno(), len(BANNER)) == BANNER
            s.sendall(b"Q\r")
            assert _read(s.fileno(), 9) == b"q,0,0\r\n"
    with FakeEPuck(model="epuck2", transport="tcp", wifi=True) as f:
        with socket.create_connection(("127.0.0.1", f.port), timeout=2) as s:
            cmd = b"\x80\x02\x00" + struct.pack("<hh", 1200, -300) + bytes(14)
            s.sendall(cmd)
            got = _read(s.fileno(), 105)
            assert len(got) == 105 and got[0] == 0x02 and got[1 + 89] == 3
            assert f.applied_steps_s == (1100, -300)
            s.sendall(b"\x80\x01" + bytes(19))
            img = _read(s.fileno(), 1 + 38400)
            assert len(img) == 38401 and img[0] == 0x01


def test_fault_string_is_validated():
    with pytest.raises(ValueError, match="unknown fault"):
        FakeEPuck(faults="explode@3")
    with pytest.raises(ValueError, match="integer"):
        FakeEPuck(faults="drop@x")
