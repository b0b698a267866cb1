"""Where robot states come from: the simulator's truth, the devices' own sensors, or a camera.

``pose_source: {kind: truth}`` reads the plants (sim backend only); ``{kind: device}`` calls each
device's ``read()`` (encoders of an arm); ``{kind: odometry}`` dead-reckons planar
robots from their wheel counters; ``{kind: camera, ...}`` runs the marker tracker on a
real webcam (hardware) or on frames rendered from the simulated scene (sim), see ``vision/``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

from drivers.base import Device, DiffDriveRobot
from hil.config import Node
from hil.interfaces import PoseSource
from hil.studies.base import RobotSpec, Study
from sim_backends.base import World


class TruthPoseSource(PoseSource):
    """The plants' true state (what an ideal sensor would give)."""

    def __init__(self, world: World) -> None:
        self.world = world

    def read(self, t_s: float) -> dict[str, dict[str, float]]:
        return {name: plant.truth() for name, plant in self.world.plants.items()}


class DevicePoseSource(PoseSource):
    """Each device's own measurements (``Device.read()``)."""

    def __init__(self, devices: Mapping[str, Device]) -> None:
        self.devices = devices

    def read(self, t_s: float) -> dict[str, dict[str, float]]:
        return {name: dev.read() for name, dev in self.devices.items()}


class OdometryPoseSource(PoseSource):
    """Dead reckoning from each robot's wheel angles (e-puck step counters) and its geometry.

    Starts from the study's initial pose; drifts as real odometry does (wheel slip is not seen).
    """

    def __init__(self, devices: Mapping[str, Device],
                 initial: Mapping[str, tuple[float, float, float]]) -> None:
        self.devices = devices
        self.pose = {name: list(p) for name, p in initial.items()}
        self._last: dict[str, tuple[float, float]] = {}

    def read(self, t_s: float) -> dict[str, dict[str, float]]:
        out = {}
        for name, dev in self.devices.items():
            if not isinstance(dev, DiffDriveRobot):
                continue
            d = dev.read()
            wheels = (d["wheel_left_rad"], d["wheel_right_rad"])
            last = self._last.get(name, wheels)
            self._last[name] = wheels
            dl = (wheels[0] - last[0]) * dev.wheel_radius_m
            dr = (wheels[1] - last[1]) * dev.wheel_radius_m
            x, y, th = self.pose[name]
            ds, dth = 0.5 * (dl + dr), 0.5 * (dr - dl) / dev.half_axle_m
            if abs(dth) < 1e-12:
                x, y = x + ds * math.cos(th), y + ds * math.sin(th)
            else:  # exact arc for wheel speeds constant over the period
                radius = ds / dth
                x += radius * (math.sin(th + dth) - math.sin(th))
                y -= radius * (math.cos(th + dth) - math.cos(th))
            th = math.atan2(math.sin(th + dth), math.cos(th + dth))
            self.pose[name] = [x, y, th]
            out[name] = {"x_m": x, "y_m": y, "theta_rad": th, "stale": 0.0, **d}
        return out


POSE_KINDS = ("truth", "camera", "device", "odometry")


def check_pose_source(node: Node) -> None:
    """``pose_source`` names a known kind."""
    if not node.is_map():
        raise node.error("expected a mapping with 'kind: truth|camera|device|odometry'")
    node["kind"].as_str(POSE_KINDS)


def make_pose_source(spec: Node, *, backend: str, world: World | None,
                     devices: Mapping[str, Device], robots: Mapping[str, RobotSpec],
                     lab: Node | None, base_dir: Path, study: Study) -> PoseSource:
    kind = spec["kind"].as_str(("truth", "camera", "device", "odometry"))
    if kind == "truth":
        if world is None:
            raise spec["kind"].error("'truth' exists only on the sim backend; use camera or "
                                     "device on hardware")
        return TruthPoseSource(world)
    if kind == "device":
        return DevicePoseSource(devices)
    if kind == "odometry":
        initial = {n: study.initial_pose(n) for n in devices}
        return OdometryPoseSource(devices, {n: p for n, p in initial.items() if p is not None})
    from vision.in_loop import make_pose_source as make_camera

    return make_camera(spec, backend=backend, world=world, robots=robots, lab=lab,
                       base_dir=base_dir)
