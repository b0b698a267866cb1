"""Lab files: which real device each robot is, the lab's camera and table, its pose source and
bus. The schema of ``--lab LAB.yaml`` (see ``experiments/lab.example.yaml``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import field_validator

from hil.bus import BusEndpoints, free_port
from hil.config import Node, load_file
from hil.errors import ConfigError
from hil.safety import SafetySection
from hil.schema import Field, Section, parse
from hil.studies.base import RobotSpec


class LabRobot(Section):
    device: str = Field(description="device string (epuck:///dev/rfcomm0, "
                        "scara+canopen://socketcan/can0?nodes=1,2, …)")
    marker_id: int | None = Field(None, ge=0, description="the ArUco id on the robot's top "
                                  "plate (camera pose source)")


class LabCamera(Section):
    file: str | None = Field(None, description="intrinsics file (hil calibrate intrinsics), "
                             "relative to the lab file")
    device: int | str | None = Field(None, description="capture device: an index or /dev/videoN")
    resolution: list[int] | None = Field(None, min_length=2, max_length=2,
                                         description="capture size [width, height] in pixels")


class LabBus(Section):
    listen: list[str] = Field(default_factory=list, description="Zenoh endpoints the run's "
                              "session listens on, with a fixed port (default: 127.0.0.1, a "
                              "free port)")
    connect: list[str] = Field(default_factory=list, description="Zenoh endpoints to connect to")
    multicast_scouting: bool = Field(False, description="Zenoh multicast scouting")
    zenoh: dict[str, str] = Field(default_factory=dict, description="more Zenoh settings: key → "
                                  "JSON5 text (TLS, user/password, access control)")

    @field_validator("listen")
    @classmethod
    def _fixed_ports(cls, value: list[str]) -> list[str]:
        for item in value:
            if item.rsplit(":", 1)[-1] == "0":
                raise ValueError(f"'{item}': give a fixed port: agents and the recorder "
                                 "connect to it")
        return value


class LabFile(Section):
    robots: dict[str, LabRobot] = Field(description="each robot of the experiment, by name")
    camera: str | LabCamera | None = Field(None, description="the lab's camera: an intrinsics "
                                           "file, or {file, device, resolution}")
    arena: str | None = Field(None, description="the table's arena file (hil calibrate arena), "
                              "relative to the lab file")
    pose_source: dict[str, Any] | None = Field(None, description=(
        "where robot states come from in this lab (camera or odometry); replaces the "
        "experiment's on hardware, so one experiment file runs unchanged"))
    bus: LabBus = Field(default_factory=LabBus, description="the lab's Zenoh bus")
    safety: SafetySection = Field(default_factory=SafetySection, description=(
        "this lab's limits: each may only tighten the experiment's"))
    description: str = Field("", description="free text")


@dataclass
class Lab:
    """A loaded lab file."""

    path: Path
    doc: Node
    spec: LabFile
    devices: dict[str, str] = field(default_factory=dict)

    @property
    def folder(self) -> Path:
        return self.path.parent

    def camera(self) -> LabCamera | None:
        cam = self.spec.camera
        return LabCamera(file=cam) if isinstance(cam, str) else cam

    def marker_ids(self) -> dict[str, int]:
        return {n: r.marker_id for n, r in self.spec.robots.items() if r.marker_id is not None}

    def endpoints(self) -> BusEndpoints | None:
        if "bus" not in self.doc:
            return None
        bus = self.spec.bus
        listen = list(bus.listen) or [f"tcp/127.0.0.1:{free_port()}"]
        return BusEndpoints(listen=listen, connect=list(bus.connect),
                            multicast_scouting=bus.multicast_scouting,
                            extra_json5=dict(bus.zenoh))


def load_lab(path: str | Path, robots: Mapping[str, RobotSpec]) -> Lab:
    """Read a lab file and check it names a device for every robot of the experiment."""
    p = Path(path)
    doc = load_file(p)
    spec = parse(doc, LabFile)
    for name in robots:
        if name not in spec.robots:
            raise ConfigError(f"no device for robot '{name}' of the experiment", file=doc.file,
                              line=doc["robots"].line, field="robots")
    return Lab(p, doc, spec, {n: r.device for n, r in spec.robots.items()})
