"""Where robot states come from: a registry of pose-source kinds, each with its own section.

``pose_source: {kind: truth}`` reads the plants (sim backend only); ``{kind: device}`` calls each
device's ``read()`` (the arm's encoders); ``{kind: odometry}`` dead-reckons planar robots from
their wheel counters; ``{kind: camera, ...}`` runs the marker tracker on a real webcam
(hardware) or on frames rendered from the simulated scene (sim), see ``hil/pose_camera.py``.
A lab's package adds a kind through the ``hil.pose_sources`` entry point: a ``PoseSourceKind``.
On hardware the lab file's ``pose_source`` replaces the experiment's.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

from drivers.base import Device, DiffDriveRobot
from hil.config import Node
from hil.errors import ConfigError
from hil.interfaces import PoseSource
from hil.lab import Lab
from hil.plugins import PluginError, Registry
from hil.schema import Field, Section, parse
from hil.studies.base import RobotSpec, Study
from sim_backends.base import World


@dataclass
class PoseContext:
    """What a pose source may be built from, at the start of a run."""

    backend: str
    node: Node                      # the pose_source section (for errors at its lines)
    robots: Mapping[str, RobotSpec]
    study: Study[Any]
    base_dir: Path                  # relative paths in the section start here
    world: World | None = None      # sim backend only
    devices: Mapping[str, Device] | None = None
    lab: Lab | None = None


class PoseSourceKind(ABC):
    """One ``pose_source.kind``: its section's model, its checks, and how to build it."""

    name: ClassVar[str]
    Config: ClassVar[type[Section]]

    def check(self, config: Any, ctx: PoseContext) -> None:  # noqa: B027 - optional hook
        """Refuse, before anything opens, a combination that cannot work (ConfigError)."""

    @abstractmethod
    def build(self, config: Any, ctx: PoseContext) -> PoseSource:
        """The pose source for one run (devices are open, the world is built)."""


# --- truth -------------------------------------------------------------------------------------


class TruthPoseSource(PoseSource):
    """The plants' true state (what an ideal sensor would give)."""

    def __init__(self, world: World) -> None:
        self.world = world

    def read(self, t_s: float) -> dict[str, dict[str, float]]:
        return {name: plant.truth() for name, plant in self.world.plants.items()}


class TruthConfig(Section):
    kind: Literal["truth"] = Field(description="the simulator's plants (sim backend only)")


class TruthKind(PoseSourceKind):
    name, Config = "truth", TruthConfig

    def check(self, config: Any, ctx: PoseContext) -> None:
        if ctx.backend != "sim":
            raise ctx.node["kind"].error(
                "'truth' exists only on the sim backend; give the lab file a pose_source "
                "(camera or odometry), or the experiment one")

    def build(self, config: Any, ctx: PoseContext) -> PoseSource:
        assert ctx.world is not None
        return TruthPoseSource(ctx.world)


# --- device ------------------------------------------------------------------------------------


class DevicePoseSource(PoseSource):
    """Each device's own measurements (``Device.read()``)."""

    def __init__(self, devices: Mapping[str, Device]) -> None:
        self.devices = devices

    def read(self, t_s: float) -> dict[str, dict[str, float]]:
        return {name: dev.read() for name, dev in self.devices.items()}


class DeviceConfig(Section):
    kind: Literal["device"] = Field(description="each device's own sensors (the arm's encoders)")


class DeviceKind(PoseSourceKind):
    name, Config = "device", DeviceConfig

    def build(self, config: Any, ctx: PoseContext) -> PoseSource:
        devices = ctx.devices or {}
        for name, dev in devices.items():
            if isinstance(dev, DiffDriveRobot):
                raise ctx.node["kind"].error(
                    f"robot {name}'s device measures wheel angles, not a pose: use kind: "
                    "odometry (dead reckoning from those counters) or camera")
        return DevicePoseSource(devices)


# --- odometry ----------------------------------------------------------------------------------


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


class OdometryConfig(Section):
    kind: Literal["odometry"] = Field(description="dead reckoning from wheel counters (planar "
                                      "robots; drifts as real odometry does)")


class OdometryKind(PoseSourceKind):
    name, Config = "odometry", OdometryConfig

    def check(self, config: Any, ctx: PoseContext) -> None:
        for name in ctx.robots:
            if ctx.study.initial_pose(name) is None:
                raise ctx.node["kind"].error(
                    f"odometry dead-reckons planar robots from wheel counters; robot {name} "
                    f"of study {ctx.study.name} is not one (use device or camera)")

    def build(self, config: Any, ctx: PoseContext) -> PoseSource:
        devices = ctx.devices or {}
        for name, dev in devices.items():
            if not isinstance(dev, DiffDriveRobot):
                raise ctx.node["kind"].error(f"odometry needs wheel counters; robot {name}'s "
                                             f"device ({dev.kind}) has none")
        initial = {n: ctx.study.initial_pose(n) for n in devices}
        return OdometryPoseSource(devices, {n: p for n, p in initial.items() if p is not None})


# --- the registry ------------------------------------------------------------------------------

POSE_SOURCES = Registry("pose source", "hil.pose_sources", {
    "truth": "hil.pose_sources:TruthKind",
    "device": "hil.pose_sources:DeviceKind",
    "odometry": "hil.pose_sources:OdometryKind",
    "camera": "hil.pose_camera:CameraKind",
})


@dataclass
class PoseSpec:
    """A validated ``pose_source`` section: its kind and typed config, and where it was written."""

    kind: PoseSourceKind
    config: Any
    node: Node


def read_pose_source(node: Node) -> PoseSpec:
    """Validate a ``pose_source`` section against its kind's model."""
    if not node.is_map():
        raise node.error("expected a mapping with 'kind: " + "|".join(POSE_SOURCES.names()) + "'")
    kind_node = node["kind"]
    name = kind_node.as_str(POSE_SOURCES.names())
    try:
        cls = POSE_SOURCES.load(name)
    except PluginError as exc:
        raise kind_node.error(str(exc)) from None
    if not (isinstance(cls, type) and issubclass(cls, PoseSourceKind)):
        raise kind_node.error(f"pose source '{name}' is {cls!r}, not a PoseSourceKind")
    kind = cls()
    return PoseSpec(kind, parse(node, kind.Config), node)


def lab_pose_source(lab: Lab) -> PoseSpec | None:
    """The lab file's own ``pose_source`` (hardware), if it gives one."""
    node = lab.doc.child("pose_source")
    return read_pose_source(node) if node is not None else None


def checked(spec: PoseSpec, ctx: PoseContext) -> PoseSpec:
    """``spec`` after its kind's refusals, for ``ctx``'s backend and robots."""
    try:
        spec.kind.check(spec.config, ctx)
    except ValueError as exc:
        raise ConfigError(str(exc), file=spec.node.file, line=spec.node.line,
                          field=spec.node.path) from None
    return spec
