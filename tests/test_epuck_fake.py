"""The fake e-puck answers every documented command byte for byte, as a third-party client sees it.

The client side here is plain os.open/os.write/os.read (and socket): no project code. Each
firmware fact is cited by file and function: e-puck1 ``Asercom.c`` ``run_asercom``
(gctronic/e-puck-library program/DemoGCtronic-complete), e-puck2 ``src/epuck1x/Asercom2.c``
``run_asercom2`` and ``src/motors.c`` (e-puck2/e-puck2_main-processor), the ESP32 radio's
``socket_e-puck2.c`` ``socket_task`` and ``uart_e-puck2.c`` (GCtronic's ESP32 firmware).
"""

from __future__ import annotations

import math
import os
import selectors
import socket
import struct
import time

import pytest

from drivers.epuck_fake import FakeEPuck
from sim_backends.diffdrive import DiffDrive, geometry_for_model

BANNER = (b"\x0c\x07WELCOME to the SerCom protocol on e-Puck\r\n"
          b"the EPFL education robot type \"H\" for help\r\n")


def _read(fd: int, n: int | None = None, quiet_s: float = 0.08, limit_s: float = 2.0,
          first_s: float = 0.5) -> bytes:
    """Bytes until ``n`` came, or (``n`` None) until ``quiet_s`` passes without more; the
    first byte may take ``first_s`` (a loaded machine starts the fake's reply late)."""
    out = b""
    end = time.monotonic() + limit_s
    while time.monotonic() < end and (n is None or len(out) < n):
        with selectors.PollSelector() as sel:
            sel.register(fd, selectors.EVENT_READ)
            r = sel.select(quiet_s if out else max(quiet_s, first_s))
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
    (b"E\r", b"e,5,6\r\n"),           # S stops the wheels but leaves speedl/speedr alone
    (b"X\r", b"z,Command not found\r\n"),
    (b"xyz\r", b"z,Command not found\r\n"),
]


def test_ascii_commands(fake, client, model):
    _read(client)
    for req, want in ASCII_COMMON:
        got = _talk(client, req)
        if req == b"C\r":
            want = b"c,3\r\n"          # Asercom runs at selector 3 (e-puck1 main_c.c; BT on e2)
        assert got == want, req
    acc = b"a,0,0,2048\r\n" if model == "epuck2" else b"a,2048,2048,2860\r\n"
    assert _talk(client, b"A\r") == acc
    # CLIFF_SENSORS is defined in both: 5 values (Asercom2.c case 'M' prints get_ground_prox 0-4)
    assert _talk(client, b"M\r") == b"m,820,830,815,0,0\r\n"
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
    assert _talk(client, b"E\r\n") == b"e,0,0\r\n"    # nothing commanded yet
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
    with FakeEPuck(model="epuck2", transport="tcp", wifi=True, wifi_stream=False,
                   wifi_loop_s=0.002) as f:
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


# ---- firmware facts of issue 11, each with its source ------------------------------------------

def test_stop_stops_the_wheels_and_e_repeats_the_last_d(fake, client, model):
    """Asercom.c / Asercom2.c case 'S': e_set_speed_left(0); e_set_speed_right(0);
    e_set_led(8, 0) — speedl/speedr untouched, so case 'E' still prints the last D."""
    _read(client)
    assert _talk(client, b"L,8,1\r") == b"l\r\n"
    assert _talk(client, b"D,300,-300\r") == b"d\r\n"
    assert fake.applied_steps_s == (300, -300)
    assert _talk(client, b"S\r") == b"s\r\n"
    assert fake.applied_steps_s == (0, 0)                       # the motors stopped
    assert fake.plant.left_rad_s == 0.0 and fake.plant.right_rad_s == 0.0
    assert fake.leds == [0] * 8                                 # e_set_led(8, 0): ring LEDs off
    q = _talk(client, b"Q\r")
    for _ in range(10):
        fake.plant.step(0.1)
    assert _talk(client, b"Q\r") == q                           # the wheels really did not turn
    assert _talk(client, b"E\r") == b"e,300,-300\r\n"           # E repeats the last D
    assert _talk(client, b"\xbb\x00", 4) == struct.pack("<hh", 300, -300)   # binary E too


def test_ascii_l_8_sets_every_ring_led_binary_l_8_is_the_body_led(fake, client, model):
    """ASCII 'L': e_set_led(LED_nbr, LED_action), whose default case sets all eight (e_led.c);
    binary 'L': case 8 e_set_body_led, case 9 e_set_front_led, default e_set_led."""
    _read(client)
    _talk(client, b"L,8,1\r")
    assert fake.leds == [1] * 8 and fake.body_led == 0
    _talk(client, b"L,2,2\r")                                   # value > 1 toggles one LED
    assert fake.leds[2] == 0
    assert _talk(client, b"\xb4\x08\x01\xb4\x09\x01\x00") == b""
    assert fake.body_led == 1 and fake.front_led == 1


def test_binary_gyro_and_temperature_answer_on_both_models(fake, client, model):
    """Asercom.c and Asercom2.c binary case 'g' (6 bytes) and 't' (1 byte): a following Q is
    answered in frame."""
    _read(client)
    _talk(client, b"P,11,-12\r")
    got = _talk(client, b"\x99\x8c\xaf\x00", 6 + 1 + 4)
    assert len(got) == 11 and got[:6] == bytes(6)
    # Asercom.c: getTemperature() on a 1.3; Asercom2.c sends 0 unless a gumstix is connected
    assert got[6] == (0 if model == "epuck2" else 25)
    assert got[7:] == struct.pack("<hh", 11, -12)


def test_binary_i2c_write_takes_three_bytes(fake, client, model):
    """Asercom.c / Asercom2.c binary case 'W': mod, reg, val read, nothing sent back; case 'w'
    (RGB panel): 24 + 3 + 8 bytes read."""
    _read(client)
    _talk(client, b"P,1,2\r")
    assert _talk(client, b"\xa9\xaf\xaf\xaf\xaf\x00", 4) == struct.pack("<hh", 1, 2)
    assert _talk(client, b"\x89" + b"\xaf" * 35 + b"\xaf\x00", 4) == struct.pack("<hh", 1, 2)


def test_epuck1_binary_mic_buffer_sends_600_bytes_first():
    """Asercom.c binary case 'U': e_send_uart1_char(e_mic_scan, 600) at once, then 1 byte."""
    with FakeEPuck(DiffDrive(geometry_for_model("epuck1")), model="epuck1") as f:
        fd = os.open(f.pty_path, os.O_RDWR | os.O_NOCTTY)
        try:
            _read(fd)
            assert len(_talk(fd, b"\xab\x00", 601)) == 601
        finally:
            os.close(fd)


def test_epuck2_one_byte_commands_and_i2c_read_keep_the_frame():
    """Asercom2.c cases 0xF (0xF1 magnetometer), 0x10 (0xF0 proximity), 0x11 (0xEF ToF): one
    argument byte, one reply byte (0, success); binary 'Y' (0xA7): mod, reg → 1 byte."""
    with FakeEPuck(DiffDrive(geometry_for_model("epuck2")), model="epuck2") as f:
        fd = os.open(f.pty_path, os.O_RDWR | os.O_NOCTTY)
        try:
            _read(fd)
            _talk(fd, b"P,5,6\r")
            got = _talk(fd, b"\xf1\x01\xf0\x02\xef\x00\xa7\xaf\xaf\xaf\x00", 3 + 1 + 4)
            assert got == b"\x00\x00\x00" + b"\x00" + struct.pack("<hh", 5, 6)
        finally:
            os.close(fd)


@pytest.mark.parametrize("model,fits,too_big", [
    ("epuck1", (48, 36), (49, 36)),       # Asercom.c 'J': cam_size > BUFFER_SIZE = 48·36·2
    ("epuck2", (47, 44), (48, 44)),       # Asercom2.c 'J': cam_size > IMAGE_MAX_SIZE = 4136
])
def test_camera_size_limit_per_model(model, fits, too_big):
    with FakeEPuck(DiffDrive(geometry_for_model(model)), model=model) as f:
        fd = os.open(f.pty_path, os.O_RDWR | os.O_NOCTTY)
        try:
            _read(fd)
            w, h = fits
            assert _talk(fd, b"J,1,%d,%d,8\r" % (w, h)) == b"j\r\n"
            assert _talk(fd, b"I\r") == b"i,1,%d,%d,8,%d\r\n" % (w, h, w * h * 2)
            assert len(_talk(fd, b"\xb7\x00", 3 + w * h * 2)) == 3 + w * h * 2
            w, h = too_big
            assert _talk(fd, b"J,1,%d,%d,8\r" % (w, h)) == b"j\r\n"
            assert _talk(fd, b"I\r") == b"i,1,40,40,8,3200\r\n"   # the 40×40 default
        finally:
            os.close(fd)


def test_binary_words_are_unsigned_on_the_epuck2(fake, client, model):
    """Asercom.c / Asercom2.c binary 'D', 'P' and 0xF7: ``(unsigned char) c1 + ((unsigned int)
    c2 << 8)`` into an int — 16-bit on the dsPIC (−300), 32-bit on the F407 (65236). The motors
    get ``(int16_t)`` of it (e-puck2 src/epuck1x/motor_led/advance_one_timer/e_motors.c
    ``e_set_speed_left``), so they run −300 either way; ASCII E and Q print the stored value."""
    _read(client)
    e2 = model == "epuck2"
    neg = b"e,65236,300\r\n" if e2 else b"e,-300,300\r\n"
    assert _talk(client, b"\xbc" + struct.pack("<hh", -300, 300) + b"\x00") == b""
    assert fake.applied_steps_s == (-300, 300)
    assert _talk(client, b"E\r") == neg
    assert _talk(client, b"\xbb\x00", 4) == struct.pack("<hh", -300, 300)   # low 16 bits
    assert _talk(client, b"\xb0" + struct.pack("<hh", -300, 7) + b"\x00") == b""
    assert _talk(client, b"Q\r") == (b"q,65236,7\r\n" if e2 else b"q,-300,7\r\n")
    assert _talk(client, b"\xaf\x00", 4) == struct.pack("<hh", -300, 7)
    if e2:                                   # Asercom2.c case 0x9: speedl the same way
        act = bytes([0]) + struct.pack("<hh", -200, 100) + bytes(14)
        assert len(_talk(client, b"\xf7" + act + b"\xf8\x00", 103)) == 103
        assert fake.applied_steps_s == (-200, 100)
        assert _talk(client, b"E\r") == b"e,65336,100\r\n"


def test_binary_floor_sizes(fake, client, model):
    """Asercom.c binary 'M': 6 ground + 4 cliff bytes; Asercom2.c: get_ground_prox(0..3)."""
    _read(client)
    got = _talk(client, b"\xb3\x00", 10 if model == "epuck1" else 8)
    assert got == struct.pack("<5H" if model == "epuck1" else "<4H",
                              *[820, 830, 815, 0, 0][: 5 if model == "epuck1" else 4])


# ---- WiFi: socket_task as the ESP32 runs it ------------------------------------------------------

def _wifi(stream: bool = True, plant: DiffDrive | None = None) -> FakeEPuck:
    return FakeEPuck(plant or DiffDrive(geometry_for_model("epuck2")), model="epuck2",
                     transport="tcp", wifi=True, wifi_stream=stream, wifi_loop_s=0.002)


def _cmd(request: int, left: int = 0, right: int = 0) -> bytes:
    return b"\x80" + bytes([request, 0]) + struct.pack("<hh", left, right) + bytes(14)


def _packets(data: bytes) -> list[bytes]:
    """Split a WiFi byte stream at its headers (0x01 + 38400, 0x02 + 104, 0x03 alone)."""
    sizes = {1: 38400, 2: 104, 3: 0}
    out, pos = [], 0
    while pos < len(data):
        n = 1 + sizes[data[pos]]
        out.append(data[pos:pos + n])
        pos += n
    return out


def test_wifi_sends_nothing_before_a_valid_command_then_streams():
    """socket_task case 3: ``valid_cmd_received`` gates every send; after it, each pass of the
    loop re-sends what the last command asked for (case 5 → case 3 → case 5 …)."""
    with _wifi() as f, socket.create_connection(("127.0.0.1", f.port), timeout=2) as s:
        assert _read(s.fileno(), quiet_s=0.05, first_s=0.2) == b""  # connected, nothing sent
        s.sendall(_cmd(0x02, 100, -100))
        got = _read(s.fileno(), 3 * 105)                           # one command, many packets
        pkts = _packets(got[: len(got) // 105 * 105])
        assert len(pkts) >= 3 and all(p[0] == 2 and len(p) == 105 for p in pkts)
        assert f.applied_steps_s == (100, -100)


def test_wifi_request_zero_gets_the_empty_header():
    """socket_task: ``actuators_buff_last[1] == 0x00`` → case 6, header 0x03 and no payload;
    the speeds still go to the main processor (uart_set_actuators_state)."""
    with _wifi(stream=False) as f, socket.create_connection(("127.0.0.1", f.port),
                                                            timeout=2) as s:
        s.sendall(_cmd(0x00, 250, 250))
        assert _read(s.fileno(), 1) == b"\x03"
        assert _read(s.fileno(), quiet_s=0.05, first_s=0.2) == b""  # streaming off: once
        assert f.applied_steps_s == (250, 250)
    with _wifi() as f, socket.create_connection(("127.0.0.1", f.port), timeout=2) as s:
        s.sendall(_cmd(0x00))
        assert _read(s.fileno(), 3).startswith(b"\x03\x03\x03")    # streamed


def test_wifi_first_packet_after_a_command_predates_it():
    """uart_e-puck2.c ``uart_get_data_ptr`` hands over the buffer of the *previous* UART exchange
    (F8 sensors, then F7 actuators): the packet right after a command was sampled before it."""
    plant = DiffDrive(geometry_for_model("epuck2"))
    with _wifi(stream=False, plant=plant) as f, \
            socket.create_connection(("127.0.0.1", f.port), timeout=2) as s:
        def steps() -> int:
            s.sendall(_cmd(0x02))
            pkt = _read(s.fileno(), 105)
            assert len(pkt) == 105 and pkt[0] == 2
            return struct.unpack_from("<h", pkt, 1 + 79)[0]
        assert steps() == 0
        plant.left_angle_rad = 123 * 2 * math.pi / 1000
        assert steps() == 0                          # stale: sampled before the change
        assert steps() == 123                        # the next one has it
