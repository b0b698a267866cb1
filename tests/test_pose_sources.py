"""Pose sources: the plants' truth, and dead reckoning from wheel counters."""

import math

import pytest

from drivers.sim_diffdrive import SimDiffDriveRobot
from hil.pose_sources import OdometryPoseSource, TruthPoseSource
from sim_backends.base import World
from sim_backends.diffdrive import DiffDrive, geometry_for_model


def test_odometry_follows_the_truth_without_disturbance():
    world = World()
    plant = world.add("R", DiffDrive(geometry_for_model("epuck1"), 0.1, -0.2, 0.3))
    dev = SimDiffDriveRobot("R", plant).open()
    odo = OdometryPoseSource({"R": dev}, {"R": (0.1, -0.2, 0.3)})
    truth = TruthPoseSource(world)
    odo.read(0.0)
    for k in range(200):  # a curve, then a spin, then straight
        left, right = (3.0, 5.0) if k < 80 else (4.0, -4.0) if k < 120 else (5.0, 5.0)
        dev.set_wheel_speeds_rad_s(left, right)
        world.step(0.05)
        est = odo.read((k + 1) * 0.05)["R"]
    true = truth.read(0.0)["R"]
    assert est["x_m"] == pytest.approx(true["x_m"], abs=1e-9)
    assert est["y_m"] == pytest.approx(true["y_m"], abs=1e-9)
    assert math.cos(est["theta_rad"] - true["theta_rad"]) == pytest.approx(1.0)


def test_odometry_cannot_see_a_disturbance():
    world = World()
    plant = world.add("R", DiffDrive(geometry_for_model("epuck1"), 0, 0, 0,
                                     disturbance=lambda: (0.01, 0.0)))
    dev = SimDiffDriveRobot("R", plant).open()
    odo = OdometryPoseSource({"R": dev}, {"R": (0.0, 0.0, 0.0)})
    odo.read(0.0)
    for k in range(10):
        world.step(0.1)
        est = odo.read(k * 0.1)["R"]
    assert est["x_m"] == 0.0 and plant.x_m == pytest.approx(0.01)
