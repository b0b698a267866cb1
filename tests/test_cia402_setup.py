"""Set-up of the CiA 402 arm: device strings (every python-can interface/channel, options passed
through, unknown keys refused), an EDS/DCF per node, limits written to the drives and checked on
the host, a CAN log, SYNC from a timer, homing methods and ``move_to``."""

from __future__ import annotations

import math
import time

import can
import canopen
import pytest

from drivers import cia402 as c
from drivers.base import DeviceURL
from drivers.errors import DeviceOperationError, DeviceTimeoutError, SafetyStop
from drivers.factory import open_device
from drivers.scara_canopen import CanopenScara, parse_interface_channel
from drivers.scara_drive_sim import DriveBehaviour
from hil.clock import WallClock
from sim_backends.scara import ScaraPlant

DT = 0.005


@pytest.mark.parametrize("raw, interface, channel", [
    ("scara+canopen://socketcan/can0?nodes=1,2", "socketcan", "can0"),
    ("scara+canopen://slcan//dev/ttyACM0@115200?nodes=1,2", "slcan", "/dev/ttyACM0@115200"),
    ("scara+canopen://pcan/PCAN_USBBUS1", "pcan", "PCAN_USBBUS1"),
    ("scara+canopen://kvaser/0", "kvaser", "0"),
    ("scara+canopen://ixxat/0?can.bitrate=500000", "ixxat", "0"),
    ("scara+canopen://slcan/COM3", "slcan", "COM3"),
])
def test_interface_and_channel_survive(raw, interface, channel):
    assert parse_interface_channel(raw) == (interface, channel)
    dev = CanopenScara.from_url(DeviceURL.parse(raw), name="arm")
    assert dev.card.bus_kwargs["interface"] == interface
    assert dev.card.bus_kwargs["channel"] == channel


def test_python_can_options_pass_through():
    dev = CanopenScara.from_url(DeviceURL.parse(
        "scara+canopen://pcan/PCAN_USBBUS1?can.bitrate=500000&can.fd=true&can.state=x&bitrate=1e6"),
        name="arm")
    kw = dev.card.bus_kwargs
    assert kw["fd"] is True and kw["state"] == "x" and kw["bitrate"] == 1_000_000


@pytest.mark.parametrize("url, match", [
    ("scara+canopen://socketcan/can0?eds_file=x.eds", r"eds_file='x.eds': unknown key"),
    ("scara+canopen://socketcan/can0?sync=fast", "sync='fast' must be exchange or timer"),
    ("scara+canopen://socketcan/can0?host_id=1", "host_id=1 must be 1..127 and not a drive"),
    ("scara+canopen://socketcan/can0?plant_step_s=0.1", "plant_step_s.*unknown key"),
    ("scara+canopen://socketcan/can0?q_max_rad=1,2,3", "one value or two"),
])
def test_unknown_or_bad_keys_are_refused(url, match):
    with pytest.raises(ValueError, match=match):
        CanopenScara.from_url(DeviceURL.parse(url), name="arm")


def test_eds_per_node(tmp_path):
    paths = []
    for nid in (1, 2):
        path = tmp_path / f"drive{nid}.eds"
        canopen.export_od(c.cia402_object_dictionary(nid), str(path), doc_type="eds")
        paths.append(path)
    plant = ScaraPlant(q1_rad=0.4)
    with open_device(f"scara+fake://?nodes=1,2&eds={paths[0]},{paths[1]}", name="arm",
                     plant=plant) as dev:
        assert dev.read()["q1_rad"] == pytest.approx(0.4, abs=2e-3)
        assert dev.card.axes[0].node.object_dictionary[c.TARGET_TORQUE].name == "Target torque"
    with pytest.raises(Exception, match=r"arm: node 1: cannot read EDS/DCF .*missing.eds"):
        open_device(f"scara+fake://?eds={tmp_path / 'missing.eds'}", name="arm",
                    plant=ScaraPlant())


def test_limits_are_written_to_the_drive_and_checked_on_the_host():
    plant = ScaraPlant(q1_rad=0.0)
    dev = open_device("scara+fake://?nodes=1,2&q_min_rad=-1,-2&q_max_rad=0.2,2"
                      "&max_speed_rad_s=3,4&max_torque_nm=5,4", name="arm", plant=plant)
    try:
        d1 = dev.rack.drive(1)
        per_rad = 4000 / (2 * math.pi)
        assert d1.param(c.SOFTWARE_POSITION_LIMIT, 1) == round(-1 * per_rad)
        assert d1.param(c.SOFTWARE_POSITION_LIMIT, 2) == round(0.2 * per_rad)
        assert d1.param(c.MAX_MOTOR_SPEED) == math.ceil(3 * 60 / (2 * math.pi))
        assert d1.param(c.MAX_PROFILE_VELOCITY) == math.ceil(3 * per_rad)
        assert d1.param(c.MAX_TORQUE) * d1.unit_nm == pytest.approx(5, abs=1e-3)
        stop = None
        for _ in range(400):
            try:
                dev.read()
                dev.apply({"tau1_nm": 1.0, "tau2_nm": 0.0})
            except SafetyStop as exc:
                stop = exc
                break
            plant.step(DT)
        assert stop is not None and "node 1: position" in stop.reason
        assert "above the software limit +0.200 rad (0x607D:2)" in stop.reason \
            or "beyond the maximum 3 rad/s (0x6080)" in stop.reason
        assert list(plant.tau_nm) == [0.0, 0.0]
    finally:
        dev.close()


def test_can_log_records_every_frame(tmp_path):
    log_path = tmp_path / "run" / "can.asc"
    # generous timeouts: what is asserted is the log, not the drives' timing under load
    with open_device("scara+fake://?nodes=1,2&tpdo_timeout_s=3&heartbeat_timeout_s=3",
                     name="arm", plant=ScaraPlant(), can_log=log_path) as dev:
        for _ in range(3):
            dev.apply({"tau1_nm": 0.1, "tau2_nm": 0.1})
    text = log_path.read_text()
    assert " Tx " in text and " Rx " in text
    assert "201" in text and "181" in text and " 80 " in text or "80  " in text
    blf = tmp_path / "later.blf"
    with open_device("scara+fake://?nodes=1,2&tpdo_timeout_s=3&heartbeat_timeout_s=3",
                     name="arm", plant=ScaraPlant()) as dev:
        dev.start_can_log(blf)
        dev.apply({"tau1_nm": 0.1, "tau2_nm": 0.1})
    ids = {m.arbitration_id for m in can.BLFReader(str(blf))}
    assert {0x080, 0x201, 0x181, 0x282} <= ids


def test_timer_sync_in_wall_clock_mode_records_jitter():
    plant = ScaraPlant()
    dev = open_device("scara+fake://?nodes=1,2&sync_period_s=0.005&tpdo_timeout_s=3"
                      "&heartbeat_timeout_s=3&host_timeout_ms=3000", name="arm", plant=plant,
                      clock=WallClock())
    try:
        assert dev.card.timer_sync
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.3:
            dev.read()
            dev.apply({"tau1_nm": 0.2, "tau2_nm": 0.0})
            time.sleep(0.005)
        assert plant.tau_nm[0] == pytest.approx(0.2, abs=1e-3)   # applied at a timer SYNC
        stats = dev.link_stats()
        assert {"sync_period_p50_ms", "sync_period_p99_ms"} <= set(stats)
        assert dev.rack.sync_count > 20
    finally:
        dev.close()


def test_timer_mode_host_loop_stall_stops_the_drives():
    plant = ScaraPlant()
    dev = open_device("scara+fake://?nodes=1,2&host_timeout_ms=400&sync=timer"
                      "&tpdo_timeout_s=3&heartbeat_timeout_s=3", name="arm", plant=plant,
                      clock=WallClock())
    try:
        for _ in range(5):
            dev.read()
            dev.apply({"tau1_nm": 0.3, "tau2_nm": 0.3})
            time.sleep(0.005)
        # the control loop hangs; SYNC and the heartbeat thread live on
        deadline = time.monotonic() + 3.0
        while dev.rack.drive(1).state != "QUICK STOP ACTIVE" and time.monotonic() < deadline:
            time.sleep(0.01)
        assert list(plant.tau_nm) == [0.0, 0.0]
        assert dev.rack.drive(1).state == "QUICK STOP ACTIVE"
        # the latched controlword (enable operation) does not undo the drive's own quick stop;
        # the driver re-enables by the long way when transition 16 does not come
        dev.card.enable(0)
        assert dev.card.status(0).state == "OPERATION ENABLED"
    finally:
        dev.close()


# homing --------------------------------------------------------------------------------------
@pytest.mark.parametrize("method, q0, home_at", [
    (35, 0.5, 0.5), (37, -0.3, -0.3),
    (19, -0.3, math.radians(1.0)),       # positive home switch: home at its far edge
    (21, 0.3, -math.radians(1.0)),
    (34, -0.4, 0.0), (33, 0.4, 0.0),     # index pulse (once per turn, at q = 0)
    (18, 2.0, math.radians(135.0)),      # positive limit switch: home where it releases
    (17, -2.0, -math.radians(135.0)),
    (2, 2.0, 0.0),                       # positive limit switch, then the index pulse
    (3, -0.3, 0.0),                      # home switch, then the index pulse
])
def test_homing_methods(method, q0, home_at):
    plant = ScaraPlant(q1_rad=q0)
    dev = open_device(f"scara+fake://?nodes=1,2&plant_step_s={DT}&homing_method={method},35"
                      "&tpdo_timeout_s=3&heartbeat_timeout_s=3", name="arm", plant=plant)
    try:
        assert dev.card.home(0)
        q_home_plant = float(plant.x[0]) - dev.read()["q1_rad"]   # plant angle read as 0
        assert q_home_plant == pytest.approx(home_at, abs=0.03)
        assert dev.card.status(0).state == "OPERATION ENABLED"
        assert dev.rack.drive(1).mode == c.CST
    finally:
        dev.close()


def test_unsupported_homing_method_is_refused():
    dev = open_device("scara+fake://?nodes=1,2", name="arm", plant=ScaraPlant(),
                      drive_behaviour=DriveBehaviour(homing_methods=(35,)))
    try:
        with pytest.raises(DeviceOperationError, match=r"node 1: homing method 37 is not in "
                                                       r"0x60E3 \(\[35\]\)"):
            dev.card.home(0, 37)
    finally:
        dev.close()


# move_to -------------------------------------------------------------------------------------
def test_move_to_with_the_runner_stepping_the_plant():
    plant = ScaraPlant(q1_rad=0.6, q2_rad=-0.8)
    with open_device("scara+fake://?nodes=1,2&tpdo_timeout_s=3&heartbeat_timeout_s=3",
                     name="arm", plant=plant) as dev:
        q = dev.move_to([0.174533, -0.174533], tol_rad=0.01, timeout_s=10.0, period_s=DT,
                        step=plant.step)
        assert q == pytest.approx([0.174533, -0.174533], abs=0.01)
        assert float(plant.x[0]) == pytest.approx(0.174533, abs=0.011)
        assert abs(float(plant.x[2])) < 0.05
        assert list(plant.tau_nm) == [0.0, 0.0]
        assert not dev.drain_events()


def test_move_to_standalone_fake_and_timeout():
    plant = ScaraPlant(q1_rad=-0.5, q2_rad=0.5)
    with open_device(f"scara+fake://?nodes=1,2&plant_step_s={DT}&tpdo_timeout_s=3"
                     "&heartbeat_timeout_s=3", name="arm", plant=plant) as dev:
        t = {"s": 0.0}

        def plant_time():
            return plant.t_s - t["s"]

        t["s"] = plant.t_s
        q = dev.move_to([0.3, 0.0], clock=plant_time)
        assert q == pytest.approx([0.3, 0.0], abs=0.01)
        t["s"] = plant.t_s
        with pytest.raises(DeviceTimeoutError, match=r"arm: move_to: joints at .* not within "
                                                     r"1e-06 rad of the target after 0.05 s"):
            dev.move_to([1.0, 0.0], tol_rad=1e-6, timeout_s=0.05, clock=plant_time)


def test_the_hardware_path_on_a_virtual_interface(capsys):
    # scara+canopen:// (not the fake): the lab's code path, here against drives on a virtual
    # channel; without a lockstep clock it runs SYNC from the timer
    from drivers.scara_drive_sim import DriveRack
    from hil.cli import main

    plant = ScaraPlant(q1_rad=0.2)
    rack = DriveRack("lab-arm-0", plant, [4, 5])
    rack.start()
    try:
        assert main(["probe", "scara+canopen://virtual/lab-arm-0?nodes=4,5", "--timeout",
                     "0.2"]) == 0
        assert "node 5: device type 0x00020192" in capsys.readouterr().out
        dev = open_device("scara+canopen://virtual/lab-arm-0?nodes=4,5&tpdo_timeout_s=3"
                          "&heartbeat_timeout_s=3", name="arm")
        try:
            assert dev.card.timer_sync
            for _ in range(10):
                st = dev.read()
                dev.apply({"tau1_nm": 0.1, "tau2_nm": 0.0})
                time.sleep(0.005)
            assert st["q1_rad"] == pytest.approx(0.2, abs=2e-3)
            assert plant.tau_nm[0] == pytest.approx(0.1, abs=1e-3)
        finally:
            dev.close()
    finally:
        rack.stop()


def test_sync_timer_skips_missed_slots_instead_of_bursting():
    from drivers.scara_canopen import _SyncTimer

    class _Net:
        def __init__(self) -> None:
            self.sent: list[float] = []

        def send_message(self, can_id: int, data: bytes) -> None:
            assert can_id == 0x080 and data == b""
            self.sent.append(time.perf_counter())
            if len(self.sent) == 2:
                time.sleep(0.05)           # a 50 ms stall: ten 5 ms slots missed

    net = _Net()
    t0 = time.perf_counter()
    timer = _SyncTimer(net, 0.005)        # type: ignore[arg-type]
    time.sleep(0.1)
    timer.stop()
    elapsed = time.perf_counter() - t0
    assert timer.skipped >= 9
    assert len(net.sent) <= elapsed / 0.005 - timer.skipped + 2   # the missed ones never sent


def test_the_virtual_bus_has_no_timer_of_its_own():
    from drivers.scara_canopen import TapBus

    bus = TapBus(can.Bus(channel="tap-test", interface="virtual"))
    try:
        assert not bus.native_periodic
    finally:
        bus.shutdown()


def test_the_fakes_can_channel_gives_log_writers_no_channel_number():
    """python-can's log writers read a channel number from a channel name's trailing digits
    (``channel2int``) and BLF packs it in 16 bits: the fake's name, made from ``id()`` in hex,
    ended in digits now and then (``…954710``) and the BLF log raised in the receive thread."""
    from can.util import channel2int

    with open_device("scara+fake://?nodes=1,2", name="arm", plant=ScaraPlant()) as dev:
        assert channel2int(dev.card.bus_kwargs["channel"]) is None
