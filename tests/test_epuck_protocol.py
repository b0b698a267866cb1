"""e-puck wire codecs: exact bytes of every request the driver builds, replies it decodes, units."""

from __future__ import annotations

import math
import struct

import pytest

from drivers import epuck_protocol as p


def test_binary_command_bytes_are_negated_letters():
    assert p.CMD_SET_SPEED == 0xBC and p.CMD_SET_STEPS == 0xB0 and p.CMD_GET_STEPS == 0xAF
    assert p.CMD_GET_SPEED == 0xBB and p.CMD_PROXIMITY == 0xB2 and p.CMD_AMBIENT == 0xB1
    assert p.CMD_ACC_RAW == 0x9F and p.CMD_ACC_FLOAT == 0xBF and p.CMD_BATTERY == 0x9E
    assert p.CMD_LED == 0xB4 and p.CMD_IMAGE == 0xB7 and p.CMD_FLOOR == 0xB3
    assert p.CMD_MICS == 0x8B


def test_reply_sizes_per_model():
    assert p.binary_reply_size(p.CMD_FLOOR, "epuck1") == 10
    assert p.binary_reply_size(p.CMD_FLOOR, "epuck2") == 8
    assert p.binary_reply_size(p.CMD_SENSORS, "epuck2") == 103
    assert p.binary_reply_size(p.CMD_SENSORS, "epuck1") == 0   # unknown there: ignored
    assert p.binary_reply_size(p.CMD_PROXIMITY, "epuck1") == 16
    assert p.binary_reply_size(p.CMD_SET_SPEED, "epuck2") == 0


def test_driver_requests_byte_exact():
    # binary set speed + speed echo (what set_wheel_speeds sends), and the counter read
    req = p.binary_request((p.CMD_SET_SPEED, p.set_speed_args(100, -100)), (p.CMD_GET_SPEED, b""))
    assert req == bytes.fromhex("bc 6400 9cff bb 00")
    assert p.binary_request((p.CMD_GET_STEPS, b""), (p.CMD_PROXIMITY, b""),
                            (p.CMD_BATTERY, b"")) == bytes.fromhex("af b2 9e 00")
    assert p.ascii_command("D", 100, -100) == b"D,100,-100\r"
    assert p.ascii_command("Q") == b"Q\r"
    pkt = p.packet_request(p.Actuators(left=-1100, right=300, leds=0x21))
    assert len(pkt) == 22 and pkt[0] == 0xF7 and pkt[-2:] == b"\xf8\x00"
    assert pkt[1] == 0 and pkt[2:6] == struct.pack("<hh", -1100, 300) and pkt[6] == 0x21
    wifi = p.WifiCommand(request=p.WIFI_REQ_SENSORS, left=500, right=-500).encode()
    assert len(wifi) == 21 and wifi[:3] == b"\x80\x02\x00"
    assert wifi[3:7] == struct.pack("<hh", 500, -500)
    assert p.WifiCommand.decode(wifi).right == -500


def test_ascii_replies_parse_and_reject():
    assert p.parse_ascii_reply(b"q,12,-4\r\n", "q") == [12, -4]
    assert p.parse_ascii_reply(b"n,1,2,3,4,5,6,7,8\r\n", "n") == list(range(1, 9))
    assert p.parse_ascii_reply(b"b,3600 (54%)\r\n", "b") == [3600, 54]
    assert p.parse_ascii_reply(b"d\r\n", "d") == []
    with pytest.raises(ValueError):
        p.parse_ascii_reply(b"z,Command not found\r\n", "q")
    with pytest.raises(ValueError):
        p.parse_ascii_reply(b"q,1,x\r\n", "q")


def test_version_detects_model():
    v1 = p.parse_version(b"\x00junk" + p.VERSION_LINE["epuck1"] + b"HW version: 1300\r\n")
    assert (v1.model, v1.version, v1.hw_version) == ("epuck1", "1.2.2 August 2008 GCtronic",
                                                    "1300")
    v2 = p.parse_version(p.VERSION_LINE["epuck2"] + b"HW version: FFFF\r\n")
    assert v2.model == "epuck2" and v2.hw_version == "FFFF"
    with pytest.raises(ValueError):
        p.parse_version(b"z,Command not found\r\n")


def test_sensor_packet_layout_round_trip():
    s = p.Sensors(acc_raw=(1, -2, 3), proximity=list(range(100, 108)), steps_left=70000,
                  steps_right=-5, battery_raw=3600, selector=3, tof_mm=123,
                  ground_proximity=[7, 8, 9], button=1)
    pkt = s.encode_packet()
    assert len(pkt) == 103 and pkt[102] == 0
    assert struct.unpack_from("<8H", pkt, 37) == tuple(range(100, 108))
    assert struct.unpack_from("<hh", pkt, 79) == (p.wrap_int(70000, 16), -5)  # low 16 bits only
    assert pkt[89] == 3 and struct.unpack_from("<H", pkt, 83)[0] == 3600
    back = p.Sensors.decode(pkt)
    assert back.proximity == s.proximity and back.tof_mm == 123 and back.selector == 3
    wifi = s.encode_wifi()
    assert len(wifi) == 104 and wifi[:102] == pkt[:102] and wifi[102] == 1
    assert p.Sensors.decode(wifi).button == 1


def test_unwrap_16_bit_counters():
    u = p.StepUnwrapper(16)
    total = 32000
    assert u.update(32000) == 32000
    for _ in range(10):  # +3000 per reading, through several wraps
        total += 3000
        assert u.update(p.wrap_int(total, 16)) == total
    for _ in range(30):
        total -= 3000
        assert u.update(p.wrap_int(total, 16)) == total


def test_units_quantise_and_clamp():
    assert p.rad_s_to_steps_s(2 * math.pi) == pytest.approx(1000)
    assert p.m_s_to_steps_s(0.1, 0.02) == pytest.approx(1000 * 5 / (2 * math.pi))
    assert p.steps_s_to_m_s(1000, 0.02) == pytest.approx(2 * math.pi * 0.02)
    c = p.speed_command_rad_s(0.5 * p.RAD_PER_STEP * 3 + 1e-9, 3 * math.pi, "epuck1")
    assert (c.left_steps_s, c.right_steps_s, c.clamped) == (2, 1000, True)
    c2 = p.speed_command_rad_s(-3 * math.pi, 2.1 * math.pi, "epuck2")
    assert (c2.left_steps_s, c2.right_steps_s, c2.clamped) == (-1100, 1050, True)
    c3 = p.speed_command_rad_s(1.0, -1.0, "epuck1")
    assert not c3.clamped and c3.left_rad_s == pytest.approx(159 * p.RAD_PER_STEP)
    assert p.clamp_steps(float("nan"), "epuck1") == (0, True)
    assert p.firmware_clamp(-32768, "epuck1") == -1000
