"""Where robot states come from: the simulator's truth, the devices' own sensors, or a camera.

``pose_source: {kind: truth}`` reads the plants (sim backend only); ``{kind: device}`` calls each
device's ``read()`` (encoders of an arm); ``{kind: camera, ...}`` runs the marker tracker on a
real webcam (hardware) or on frames rendered from the simulated scene (sim), see ``vision/``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from drivers.base import Device
from hil.config import Node
from hil.interfaces import PoseSource
from hil.studies.base import RobotSpec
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


def make_pose_source(spec: Node, *, backend: str, world: World | None,
                     devices: Mapping[str, Device], robots: Mapping[str, RobotSpec],
                     lab: Node | None, base_dir: Path) -> PoseSource:
    kind = spec["kind"].as_str(("truth", "camera", "device"))
    if kind == "truth":
        if world is None:
            raise spec["kind"].error("'truth' exists only on the sim backend; use camera or "
                                     "device on hardware")
        return TruthPoseSource(world)
    if kind == "device":
        return DevicePoseSource(devices)
    from vision.in_loop import make_pose_source as make_camera

    return make_camera(spec, backend=backend, world=world, robots=robots, lab=lab,
                       base_dir=base_dir)
