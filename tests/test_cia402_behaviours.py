"""The CiA 402 driver against the simulated drive set to behaviours the standard allows and real
drives show: statusword lag, slow switch-on, slow mode read-back, every quick stop option code,
units (0x608F missing / implausible, factor group, rpm velocity)."""

from __future__ import annotations

import math

import pytest

from drivers import cia402 as c
from drivers.errors import DeviceOpenError
from drivers.factory import open_device
from drivers.scara_canopen import CanopenScara, Cia402Card
from drivers.scara_drive_sim import DriveBehaviour
from sim_backends.scara import ScaraPlant

DT = 0.005


def _open(behaviour: DriveBehaviour | None = None, query: str = "",
          plant: ScaraPlant | None = None):
    plant = plant if plant is not None else ScaraPlant(q1_rad=0.3, q2_rad=-0.2)
    dev = open_device(f"scara+fake://?nodes=1,2{query}", name="arm", plant=plant,
                      drive_behaviour=behaviour)
    assert isinstance(dev, CanopenScara)
    return dev, plant


def _enabled(dev) -> bool:
    return all(dev.card.status(a).state == "OPERATION ENABLED" for a in range(2))


@pytest.mark.parametrize("lag", [1, 2, 3])
def test_statusword_lag_open_quick_stop_and_fault_reset(lag):
    dev, plant = _open(DriveBehaviour(statusword_lag_syncs=lag))
    try:
        assert _enabled(dev)
        dev.stop()
        dev.card.enable(0)
        dev.card.enable(1)
        assert _enabled(dev)
        dev.rack.drive(2).fault(0x2310)
        for _ in range(lag + 1):
            dev.card.exchange()
        assert dev.card.status(1).state == "FAULT"
        dev.card.reset_fault(1)
        assert _enabled(dev)
        applied = dev.apply({"tau1_nm": 0.2, "tau2_nm": 0.1})
        assert applied["tau2_nm"] == pytest.approx(0.1, abs=1e-3)
    finally:
        dev.close()


def test_slow_switch_on_50_ms():
    dev, _ = _open(DriveBehaviour(switch_on_delay_s=0.05))
    try:
        assert _enabled(dev)
        assert dev.card.cycles > 10      # it waited by time, cycling SYNC, not by a count
    finally:
        dev.close()


def test_switch_on_slower_than_one_transition_timeout_is_retried():
    dev, _ = _open(DriveBehaviour(switch_on_delay_s=0.5))   # > TIMEOUT_SWITCH_STATE_SINGLE
    try:
        assert _enabled(dev)
    finally:
        dev.close()


def test_switch_on_that_never_completes_is_a_clear_open_error(monkeypatch):
    monkeypatch.setattr(Cia402Card, "TIMEOUT_SWITCH_STATE_SINGLE", 0.05)
    monkeypatch.setattr(Cia402Card, "TIMEOUT_SWITCH_STATE_FINAL", 0.1)
    with pytest.raises(DeviceOpenError, match=r"arm: node 1: did not reach OPERATION ENABLED "
                                              r"within 0.1 s \(statusword 0x0221, READY TO SWITCH"):
        _open(DriveBehaviour(switch_on_delay_s=5.0))


def test_mode_display_follows_after_5_ms():
    dev, _ = _open(DriveBehaviour(mode_display_delay_s=0.005))
    try:
        assert _enabled(dev)
        assert all(dev.card.status(a).statusword & 0x6F == 0x27 for a in range(2))
        assert dev.rack.drive(1).mode_display == c.CST
    finally:
        dev.close()


@pytest.mark.parametrize("code", range(0, 9))
def test_reenable_after_quick_stop_for_every_quick_stop_option_code(code):
    dev, plant = _open(DriveBehaviour(quick_stop_option_code=code))
    try:
        dev.apply({"tau1_nm": 0.5, "tau2_nm": 0.5})
        dev.stop()
        assert list(plant.tau_nm) == [0.0, 0.0]
        expect = "QUICK STOP ACTIVE" if code >= 5 else "SWITCH ON DISABLED"
        assert dev.card.status(0).state == expect
        dev.card.enable(0)
        dev.card.enable(1)
        assert _enabled(dev)
    finally:
        dev.close()


# units ------------------------------------------------------------------------------------------
def test_missing_0x608f_is_a_clear_error_and_counts_per_rev_overrides_it():
    with pytest.raises(DeviceOpenError, match=r"arm: node 1: 0x608F position encoder resolution "
                                              r"cannot be read; give counts_per_rev="):
        _open(DriveBehaviour(encoder_resolution=None))
    dev, plant = _open(DriveBehaviour(encoder_resolution=None), "&counts_per_rev=4000")
    try:
        assert dev.read()["q1_rad"] == pytest.approx(0.3, abs=2e-3)
    finally:
        dev.close()


def test_implausible_0x608f_is_refused():
    with pytest.raises(DeviceOpenError, match=r"arm: node 1: 0x608F position encoder resolution "
                                              r"1/1 is implausible"):
        _open(DriveBehaviour(encoder_resolution=(1, 1)))


@pytest.mark.parametrize("behaviour, units_per_rev", [
    (DriveBehaviour(encoder_resolution=(2048, 1), gear_ratio=(50, 1)), 102400),
    (DriveBehaviour(encoder_resolution=(4096, 1), gear_ratio=(10, 1),
                    feed_constant=(36000, 1)), 36000),     # position in 0.01° (factor group)
])
def test_factor_group_gives_position_units(behaviour, units_per_rev):
    dev, plant = _open(behaviour)
    try:
        assert dev.card.counts_per_rev == (units_per_rev, units_per_rev)
        st = dev.read()
        assert st["q1_rad"] == pytest.approx(0.3, abs=2 * math.pi / units_per_rev)
        assert st["q2_rad"] == pytest.approx(-0.2, abs=2 * math.pi / units_per_rev)
    finally:
        dev.close()


@pytest.mark.parametrize("behaviour", [
    DriveBehaviour(velocity_unit="rpm"),
    DriveBehaviour(velocity_unit="rpm", gear_ratio=(4, 1), encoder_resolution=(1000, 1)),
])
def test_velocity_in_the_drives_declared_unit(behaviour):
    plant = ScaraPlant(dq1_rad_s=3.0, dq2_rad_s=-1.5)
    dev, _ = _open(behaviour, plant=plant)
    try:
        st = dev.read()
        rpm_lsb = 2 * math.pi / 60 / (behaviour.gear_ratio or (1, 1))[0]
        assert st["dq1_rad_s"] == pytest.approx(3.0, abs=rpm_lsb)
        assert st["dq2_rad_s"] == pytest.approx(-1.5, abs=rpm_lsb)
    finally:
        dev.close()


def test_undeclared_rpm_velocity_needs_the_override():
    plant = ScaraPlant(dq1_rad_s=3.0)
    b = DriveBehaviour(velocity_unit="rpm", declares_velocity_unit=False)
    dev, _ = _open(b, "&velocity_unit=rpm", plant=plant)
    try:
        assert dev.read()["dq1_rad_s"] == pytest.approx(3.0, abs=0.11)
    finally:
        dev.close()


def test_rated_torque_override_and_max_torque_written():
    dev, plant = _open(query="&max_torque_nm=2,1")
    try:
        applied = dev.apply({"tau1_nm": 10.0, "tau2_nm": -10.0})
        assert applied["tau1_nm"] == pytest.approx(2.0, abs=1e-3)
        assert applied["tau2_nm"] == pytest.approx(-1.0, abs=1e-3)
        assert plant.tau_nm[0] == pytest.approx(2.0, abs=1e-3)     # the drive limits too
        drive = dev.rack.drive(1)
        assert drive.param(c.MAX_TORQUE) * drive.unit_nm == pytest.approx(2.0, abs=1e-3)
    finally:
        dev.close()


@pytest.mark.parametrize("factor", [(1, 10), (25, 2)])
def test_velocity_in_the_factor_groups_velocity_units(factor):
    """0x6096 (CiA 402 factor group): 0x606C in velocity units, increments/s = value × num/div."""
    plant = ScaraPlant(dq1_rad_s=3.0, dq2_rad_s=-1.5)
    dev, _ = _open(DriveBehaviour(declares_velocity_unit=False, velocity_factor=factor),
                   plant=plant)
    try:
        st = dev.read()
        lsb = 2 * math.pi / 4000 * factor[0] / factor[1]  # one velocity unit [rad/s]
        assert st["dq1_rad_s"] == pytest.approx(3.0, abs=lsb)
        assert st["dq2_rad_s"] == pytest.approx(-1.5, abs=lsb)
    finally:
        dev.close()


def test_an_implausible_velocity_factor_is_refused():
    with pytest.raises(DeviceOpenError, match=r"0x6096 velocity factor 1/0 is implausible"):
        _open(DriveBehaviour(declares_velocity_unit=False, velocity_factor=(1, 0)))
