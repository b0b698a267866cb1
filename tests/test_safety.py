"""The safety layer: what it lets through, what it changes, and that every change is recorded."""

from __future__ import annotations

import csv
import json
import math

import pytest

from drivers.base import DiffDriveRobot
from hil.errors import ConfigError
from hil.experiment import load_experiment
from hil.runner import Runner, RunOptions
from hil.safety import SafetyLayer, SafetySection, StalePose, tightened


class _Wheels(DiffDriveRobot):
    wheel_radius_m, half_axle_m = 0.02, 0.025

    @classmethod
    def from_url(cls, url, *, name, **context):  # pragma: no cover - not opened
        raise NotImplementedError

    def _open(self): ...

    def _close(self): ...

    def set_wheel_speeds_rad_s(self, left, right):
        return left, right


class _Arm:
    kind = "arm"

    def required_command_keys(self):
        return ("tau1_nm", "tau2_nm")


def _layer(**limits) -> SafetyLayer:
    return SafetyLayer(SafetySection(**limits))


def _wheels(cmd):
    return cmd["wheel_left_rad_s"], cmd["wheel_right_rad_s"]


POSE = {"R": {"x_m": 0.0, "y_m": 0.0, "theta_rad": 0.0}}


def test_nothing_set_passes_everything():
    layer = _layer()
    cmd, notes = layer.filter("R", {"wheel_left_rad_s": 50.0, "wheel_right_rad_s": -50.0},
                              _Wheels("R"), POSE, 0.1)
    assert not layer.active and notes == [] and _wheels(cmd) == (50.0, -50.0)


def test_wheel_speed_limit_keeps_the_curvature():
    cmd, notes = _layer(max_wheel_speed_rad_s=2.0).filter(
        "R", {"wheel_left_rad_s": 4.0, "wheel_right_rad_s": 2.0}, _Wheels("R"), POSE, 0.1)
    assert _wheels(cmd) == pytest.approx((2.0, 1.0))
    assert [n.kind for n in notes] == ["clamp_wheel"]


def test_speed_turn_and_acceleration_limits():
    dev = _Wheels("R")
    cmd, _ = _layer(max_speed_m_s=0.01).filter(
        "R", {"wheel_left_rad_s": 5.0, "wheel_right_rad_s": 5.0}, dev, POSE, 0.1)
    assert 0.5 * 0.02 * sum(_wheels(cmd)) == pytest.approx(0.01)
    cmd, _ = _layer(max_turn_rate_rad_s=0.1).filter(
        "R", {"wheel_left_rad_s": -5.0, "wheel_right_rad_s": 5.0}, dev, POSE, 0.1)
    assert 0.5 * 0.02 * (cmd["wheel_right_rad_s"] - cmd["wheel_left_rad_s"]) / 0.025 == \
        pytest.approx(0.1)
    layer = _layer(max_accel_m_s2=0.1)  # 0.01 m/s more per 0.1 s period
    speeds = []
    for _ in range(3):
        cmd, _ = layer.filter("R", {"wheel_left_rad_s": 5.0, "wheel_right_rad_s": 5.0}, dev,
                              POSE, 0.1)
        speeds.append(0.5 * 0.02 * sum(_wheels(cmd)))
    assert speeds == pytest.approx([0.01, 0.02, 0.03])


def test_geofence_stops_a_robot_outside_unless_it_heads_back():
    layer = _layer(geofence_m=[-1.0, -1.0, 1.0, 1.0])
    out = {"R": {"x_m": 1.2, "y_m": 0.0, "theta_rad": 0.0}}  # outside, facing further out
    cmd, notes = layer.filter("R", {"wheel_left_rad_s": 1.0, "wheel_right_rad_s": 1.0},
                              _Wheels("R"), out, 0.1)
    assert _wheels(cmd) == (0.0, 0.0) and notes[0].kind == "geofence"
    back = {"R": {"x_m": 1.2, "y_m": 0.0, "theta_rad": math.pi}}
    cmd, notes = layer.filter("R", {"wheel_left_rad_s": 1.0, "wheel_right_rad_s": 1.0},
                              _Wheels("R"), back, 0.1)
    assert _wheels(cmd) == (1.0, 1.0) and notes == []


def test_minimum_distance_stops_only_a_robot_closing_in():
    layer = _layer(min_distance_m=0.1)
    states = {"R": {"x_m": 0.0, "y_m": 0.0, "theta_rad": 0.0},
              "S": {"x_m": 0.05, "y_m": 0.0, "theta_rad": 0.0}}
    cmd, notes = layer.filter("R", {"wheel_left_rad_s": 1.0, "wheel_right_rad_s": 1.0},
                              _Wheels("R"), states, 0.1)
    assert _wheels(cmd) == (0.0, 0.0) and notes[0].kind == "distance"
    cmd, notes = layer.filter("R", {"wheel_left_rad_s": -1.0, "wheel_right_rad_s": -1.0},
                              _Wheels("R"), states, 0.1)  # backing away
    assert _wheels(cmd) == (-1.0, -1.0) and notes == []


def test_arm_torque_and_joint_limits():
    layer = _layer(max_torque_nm=1.0, joint_limits_rad={"q1": [-1.0, 1.0]})
    states = {"A": {"q1_rad": 1.05, "q2_rad": 0.0}}
    cmd, notes = layer.filter("A", {"tau1_nm": 0.5, "tau2_nm": -3.0}, _Arm(), states, 0.005)
    assert cmd == {"tau1_nm": 0.0, "tau2_nm": -1.0}
    assert sorted(n.kind for n in notes) == ["clamp_torque", "joint_limit"]
    cmd, _ = layer.filter("A", {"tau1_nm": -0.5, "tau2_nm": 0.0}, _Arm(), states, 0.005)
    assert cmd["tau1_nm"] == -0.5  # pulling back inside is allowed


def test_a_stale_pose_stops_the_robot_or_aborts():
    stale = {"R": {"x_m": 0.0, "y_m": 0.0, "theta_rad": 0.0, "age_s": 0.5}}
    layer = _layer(stale_pose_s=0.2)
    cmd, notes = layer.filter("R", {"wheel_left_rad_s": 1.0, "wheel_right_rad_s": 1.0},
                              _Wheels("R"), stale, 0.1)
    assert _wheels(cmd) == (0.0, 0.0) and notes[0].kind == "stale_pose"
    with pytest.raises(StalePose, match="R: pose stale"):
        _layer(stale_pose_s=0.2, on_stale="abort").filter(
            "R", {"wheel_left_rad_s": 1.0, "wheel_right_rad_s": 1.0}, _Wheels("R"), stale, 0.1)
    assert layer.counts == {"R": {"stale_pose": 1}}


def test_a_lab_may_only_tighten():
    base = SafetySection(max_speed_m_s=0.2, geofence_m=[0.0, 0.0, 2.0, 2.0], min_distance_m=0.1)
    lab = SafetySection(max_speed_m_s=0.1, geofence_m=[0.5, -1.0, 3.0, 1.5],
                        min_distance_m=0.15, max_torque_nm=2.0)
    merged = tightened(base, lab, "lab.yaml")
    assert merged.max_speed_m_s == 0.1 and merged.min_distance_m == 0.15
    assert merged.geofence_m == [0.5, 0.0, 2.0, 1.5] and merged.max_torque_nm == 2.0
    with pytest.raises(ConfigError, match="lab.yaml: safety.max_speed_m_s: 0.5 is looser"):
        tightened(base, SafetySection(max_speed_m_s=0.5), "lab.yaml")
    with pytest.raises(ConfigError, match="safety.min_distance_m: 0.05 is looser"):
        tightened(base, SafetySection(min_distance_m=0.05), "lab.yaml")


def test_in_a_run_asked_and_applied_are_both_recorded(follow_yaml, tmp_path):
    exp = load_experiment(follow_yaml("safety: {max_wheel_speed_rad_s: 1.5}\n"))
    summary = Runner(exp, RunOptions(out=tmp_path / "o", progress=False)).run()
    with (tmp_path / "o" / "C1-P" / "commands.csv").open() as fh:
        rows = [r for r in csv.DictReader(fh) if r["robot"] == "F" and r.get("stop") != "1.0"]
    asked = [abs(float(r["wheel_left_rad_s"])) for r in rows]
    applied = [abs(float(r["applied_wheel_left_rad_s"])) for r in rows]
    assert max(asked) > 1.5 >= max(applied)
    clamps = sum(1 for r in rows if r["safety_interventions"])
    assert clamps == summary["runs"][0]["safety"]["F"]["clamp_wheel"] > 0
    events = (tmp_path / "o" / "C1-P" / "events.csv").read_text()
    assert events.count("safety_clamp_wheel") == clamps
    written = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert written["runs"][0]["safety"] == summary["runs"][0]["safety"]


def test_a_looser_lab_limit_is_refused_before_anything_opens(follow_yaml, tmp_path):
    from hil.errors import HilError

    exp = load_experiment(follow_yaml("safety: {max_wheel_speed_rad_s: 1.5}\n"))
    lab = tmp_path / "lab.yaml"
    lab.write_text("robots: {L: {device: 'x://'}, F: {device: 'x://'}}\n"
                   "pose_source: {kind: device}\nsafety: {max_wheel_speed_rad_s: 3.0}\n")
    with pytest.raises(HilError, match=r"lab.yaml:3: safety.max_wheel_speed_rad_s: 3 is looser"):
        Runner(exp, RunOptions(backend="hardware", lab=lab, out=tmp_path / "o"))
