"""CiA 402 over canopen: start-up and state-machine frame transcripts from the virtual bus."""

from __future__ import annotations

import math
import struct
import time

import can
import pytest

from drivers.base import DeviceURL
from drivers.errors import DeviceError
from drivers.factory import open_device
from drivers.scara_canopen import CanopenScara
from drivers.scara_drive_sim import SimulatedDrive, torque_scaling
from sim_backends.scara import ScaraPlant

Frame = tuple[int, str]


def _build(plant: ScaraPlant, query: str = "nodes=1,2") -> tuple[CanopenScara, can.BusABC]:
    dev = CanopenScara.from_url(DeviceURL.parse(f"scara+fake://?{query}"), name="arm", plant=plant)
    sniffer = can.Bus(channel=dev.card.bus_kwargs["channel"], interface="virtual")
    return dev, sniffer


def _frames(bus: can.BusABC) -> list[Frame]:
    """Everything seen on the wire so far, heartbeats left out (they are timer-driven)."""
    out: list[Frame] = []
    while (msg := bus.recv(timeout=0.05)) is not None:
        assert not msg.is_extended_id, "CANopen uses 11-bit identifiers"
        if not 0x701 <= msg.arbitration_id <= 0x77F or msg.data[:1] == b"\x00":
            out.append((msg.arbitration_id, msg.data.hex(" ")))
    return out


def _index(frames: list[Frame], frame: Frame, start: int = 0) -> int:
    for i in range(start, len(frames)):
        if frames[i] == frame:
            return i
    raise AssertionError(f"frame {frame[0]:03X} [{frame[1]}] not found after #{start}")


def _changes(values: list[str]) -> list[str]:
    """Values with consecutive repeats collapsed (every cycle repeats each RPDO)."""
    return [v for i, v in enumerate(values) if i == 0 or v != values[i - 1]]


@pytest.fixture
def arm():
    plant = ScaraPlant(q1_rad=math.pi / 2, q2_rad=-0.25)
    dev, sniffer = _build(plant)
    dev.open()
    try:
        yield dev, sniffer, plant
    finally:
        dev.close()
        sniffer.shutdown()


def test_startup_transcript(arm):
    dev, sniffer, plant = arm
    frames = _frames(sniffer)
    # NMT reset communication → boot-up, for each node in turn
    i = _index(frames, (0x000, "82 01"))
    i = _index(frames, (0x701, "00"), i)
    i = _index(frames, (0x000, "82 02"), i)
    i = _index(frames, (0x702, "00"), i)
    # SDO: device type (CiA 402 servo), encoder resolution, heartbeat producer 100 ms
    i = _index(frames, (0x601, "40 00 10 00 00 00 00 00"), i)
    i = _index(frames, (0x581, "43 00 10 00 92 01 02 00"), i)
    i = _index(frames, (0x581, "43 8f 60 01 a0 0f 00 00"), i)        # 4000 increments
    i = _index(frames, (0x601, "2b 17 10 00 64 00 00 00"), i)
    # the drive consumes the host's heartbeat (node 127, 2000 ms for the fake) and quick-stops
    # on its loss (0x6007 = 3)
    i = _index(frames, (0x601, "23 16 10 01 d0 07 7f 00"), i)
    i = _index(frames, (0x601, "2b 07 60 00 03 00 00 00"), i)
    # RPDO1 = controlword, target torque, target position; every SYNC
    i = _index(frames, (0x601, "23 00 14 01 01 02 00 80"), i)        # disable while mapping
    i = _index(frames, (0x601, "2f 00 14 02 01 00 00 00"), i)        # transmission type 1
    i = _index(frames, (0x601, "23 00 16 01 10 00 40 60"), i)
    i = _index(frames, (0x601, "23 00 16 02 10 00 71 60"), i)
    i = _index(frames, (0x601, "23 00 16 03 20 00 7a 60"), i)
    i = _index(frames, (0x601, "23 00 14 01 01 02 00 00"), i)        # valid again
    # TPDO1 = statusword, mode display, position; TPDO2 = velocity, digital inputs
    i = _index(frames, (0x601, "23 00 1a 01 10 00 41 60"), i)
    i = _index(frames, (0x601, "23 00 1a 03 20 00 64 60"), i)
    i = _index(frames, (0x601, "23 01 1a 01 20 00 6c 60"), i)
    i = _index(frames, (0x601, "23 01 1a 02 20 00 fd 60"), i)
    # mode of operation 10 (cyclic synchronous torque), read back from 0x6061
    i = _index(frames, (0x601, "2f 60 60 00 0a 00 00 00"), i)
    i = _index(frames, (0x601, "40 61 60 00 00 00 00 00"), i)
    i = _index(frames, (0x581, "4f 61 60 00 0a 00 00 00"), i)
    i = _index(frames, (0x602, "2f 60 60 00 0a 00 00 00"), i)
    # NMT start, then the first SYNC cycle: RPDOs, SYNC, the TPDOs of both nodes
    i = _index(frames, (0x000, "01 01"), i)
    i = _index(frames, (0x000, "01 02"), i)
    cycle = [f[0] for f in frames[i + 1:i + 8]]
    assert cycle == [0x201, 0x202, 0x080, 0x181, 0x281, 0x182, 0x282]
    # the CiA 402 state machine of node 1 on the wire: controlwords out, statuswords back
    cws = [struct.unpack_from("<H", bytes.fromhex(d))[0] for cid, d in frames[i:]
           if cid == 0x201]
    sws = [struct.unpack_from("<H", bytes.fromhex(d))[0] for cid, d in frames[i:]
           if cid == 0x181]
    assert cws[:4] == [0x0000, 0x0006, 0x0007, 0x000F]
    assert sws[:4] == [0x0240, 0x0221, 0x0233, 0x0237]  # disabled, ready, on, enabled
    # TPDO1 also shows the mode (10) and position: q1 = π/2 → 1000 of 4000 counts
    first_tpdo = bytes.fromhex(next(d for cid, d in frames[i:] if cid == 0x181))
    assert first_tpdo[2] == 10
    assert struct.unpack_from("<i", first_tpdo, 3)[0] == 1000
    st = dev.read()
    assert st["q1_counts"] == 1000 and st["q1_rad"] == pytest.approx(math.pi / 2)
    assert st["statusword1"] == 0x0237 and st["statusword2"] == 0x0237


def test_torque_is_a_16_bit_code_on_the_wire_and_reaches_the_plant(arm):
    dev, sniffer, plant = arm
    _frames(sniffer)
    applied = dev.apply({"tau1_nm": 1.0, "tau2_nm": -0.5, "q1_ref_rad": math.pi / 2})
    rated1, max1 = torque_scaling(plant.params.tau_max1_nm)
    rated2, _ = torque_scaling(plant.params.tau_max2_nm)
    raw1, raw2 = round(1.0 / (rated1 / 1e6)), round(-0.5 / (rated2 / 1e6))
    assert applied["tau1_nm"] == pytest.approx(raw1 * rated1 / 1e6)
    assert applied["tau2_nm"] == pytest.approx(raw2 * rated2 / 1e6)
    assert abs(applied["tau1_nm"] - 1.0) <= 0.5 * rated1 / 1e6  # one LSB of ±peak/32767
    frames = _frames(sniffer)
    rpdo1 = bytes.fromhex(next(d for cid, d in frames if cid == 0x201))
    assert struct.unpack("<Hhi", rpdo1) == (0x000F, raw1, 1000)
    assert plant.tau_nm[0] == pytest.approx(applied["tau1_nm"])
    assert plant.tau_nm[1] == pytest.approx(applied["tau2_nm"])
    # saturation at the drive's max torque (0x6072), i.e. the actuator's peak
    big = dev.apply({"tau1_nm": 1e3, "tau2_nm": -1e3})
    assert big["tau1_nm"] == pytest.approx(max1 * rated1 / 1e6)
    assert big["tau1_nm"] <= plant.params.tau_max1_nm


def test_lockstep_exchanges_read_their_tpdos_in_the_loops_thread(arm):
    """In lockstep the receive thread hands the bus to the exchange (no thread hand-off per
    cycle) and takes it back for SDO (whose answers it delivers) and when the loop idles."""
    dev, _, plant = arm
    card, tap = dev.card, dev.card.tap
    for _ in range(5):
        dev.apply({"tau1_nm": 0.1, "tau2_nm": 0.0})
        plant.step(0.005)
    assert tap.parked
    fed = card.axes[0].rx[0]
    assert card._sdo_read(card.axes[0], 0x6061, fmt="<b") == 10   # an SDO answer arrives
    assert not tap.parked
    dev.apply({"tau1_nm": 0.1, "tau2_nm": 0.0})
    assert card.axes[0].rx[0] == fed + 1 and card.tpdo_timeouts == 0
    card.idle()
    assert not tap.parked
    heard = card.axes[0].last_heartbeat
    time.sleep(0.3)                  # heartbeats every 100 ms, no exchange: the thread reads
    assert card.axes[0].last_heartbeat > heard


def test_quick_stop_disable_and_reenable_transcript(arm):
    dev, sniffer, plant = arm
    dev.apply({"tau1_nm": 1.0, "tau2_nm": 1.0})
    _frames(sniffer)
    dev.stop()                                     # quick stop on every axis
    assert dev.card.status(0).state == "QUICK STOP ACTIVE"
    assert dev.card.status(0).statusword == 0x0217
    assert list(plant.tau_nm) == [0.0, 0.0]
    dev.card.enable(0)                             # transition 16: back to operation enabled
    dev.card.disable(1)                            # transitions 12, 2, 3 → switched on
    frames = _frames(sniffer)
    cw1 = _changes([d[:5] for cid, d in frames if cid == 0x201])
    cw2 = _changes([d[:5] for cid, d in frames if cid == 0x202])
    assert cw1 == ["02 00", "0f 00"]               # quick stop, enable operation
    assert cw2 == ["02 00", "00 00", "06 00", "07 00"]  # disable voltage, shutdown, switch on
    assert dev.card.status(0).statusword == 0x0237
    assert dev.card.status(1).statusword == 0x0233


def test_fault_reset_transcript(arm):
    dev, sniffer, plant = arm
    drive = dev.rack.drive(1)
    drive.fault(0x8611)
    dev.card.exchange()
    assert dev.card.status(0).state == "FAULT" and dev.card.status(0).statusword == 0x0208
    _frames(sniffer)
    dev.card.reset_fault(0)
    frames = _frames(sniffer)
    cw = [struct.unpack_from("<H", bytes.fromhex(d))[0] for cid, d in frames if cid == 0x201]
    sw = [struct.unpack_from("<H", bytes.fromhex(d))[0] for cid, d in frames if cid == 0x181]
    assert cw[:2] == [0x0000, 0x0080]               # rising edge of the fault-reset bit
    assert sw[1] == 0x0240 and sw[-1] == 0x0237
    assert (0x081, "00 00 00 00 00 00 00 00") in frames   # EMCY error reset


def test_homing_on_current_position(arm):
    dev, sniffer, plant = arm
    assert dev.read()["q1_counts"] == 1000
    assert dev.card.home(0)
    st = dev.read()
    assert st["q1_counts"] == 0 and st["q2_counts"] == round(-0.25 * 4000 / (2 * math.pi))
    assert dev.card.status(0).state == "OPERATION ENABLED"


def test_op_mode_is_read_back_not_trusted(monkeypatch):
    original = SimulatedDrive._on_sdo_write

    def refuse_cst(self, index, subindex, od, data):
        if index == 0x6060:
            return  # a drive that ignores the mode write (SDO acknowledged anyway)
        original(self, index, subindex, od, data)

    monkeypatch.setattr(SimulatedDrive, "_on_sdo_write", refuse_cst)
    with pytest.raises(DeviceError, match=r"node 1: mode of operation reads back 0, not 10"):
        open_device("scara+fake://?nodes=1,2", name="arm", plant=ScaraPlant())


def test_node_ids_come_from_the_device_string():
    plant = ScaraPlant()
    dev, sniffer = _build(plant, "nodes=5,9")
    with dev:
        ids = {cid for cid, _ in _frames(sniffer)}
    sniffer.shutdown()
    assert {0x205, 0x209, 0x185, 0x189, 0x605, 0x609} <= ids
    assert not ids & {0x201, 0x202}


@pytest.mark.parametrize("url, match", [
    ("scara+fake://?nodes=1", "two distinct"),
    ("scara+fake://?nodes=1,x", "node ids"),
    ("scara+canopen://socketcan?nodes=1,2", "no CAN channel"),
])
def test_bad_device_strings(url, match):
    with pytest.raises(ValueError, match=match):
        CanopenScara.from_url(DeviceURL.parse(url), name="arm", plant=ScaraPlant())


def test_fake_needs_a_scara_plant():
    with pytest.raises(ValueError, match="needs a ScaraPlant"):
        CanopenScara.from_url(DeviceURL.parse("scara+fake://"), name="arm", plant=None)
