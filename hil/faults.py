"""Faults injected from the experiment file (``faults:``), into the devices' fakes, the pose
source, the agents and the bus, at a stated time, so every safety path is exercised in CI.

=====================  ========================================================================
kind                   what happens from ``at_s`` on (for ``duration_s``, default: to the end)
=====================  ========================================================================
link_drop              the robot's link closes and comes back (e-puck fake: ``close``)
dropped_bytes          a byte of the next request is lost (e-puck fake: ``drop``, desync)
garbage                garbage bytes before the next reply (e-puck fake: ``garbage``)
stall                  the next reply is held back (e-puck fake: ``stall``)
emcy                   the robot's drive reports an error EMCY and faults (CiA 402 fake)
emcy_warning           the drive reports a warning EMCY (it keeps running)
heartbeat_loss         the robot's drive stops producing heartbeats (CiA 402 fake)
camera_freeze          the pose source gives the same poses, growing older (a frozen webcam)
marker_occlusion       the robot is not seen by the pose source (its marker hidden)
killed_agent           the robot's agent stops (crashed): no more commands from it
bus_partition          the robot's samples stop reaching the other agents and theirs stop
                       reaching it (each side holds the last sample it had)
foreign_state          a session without the run's signature puts aux samples for the robot
duplicate_marker       a second copy of the robot's marker lies on the table (camera pose
                       source on the sim backend): the tracker refuses both copies
=====================  ========================================================================

Device faults go to ``Device.inject_fault``; the others are applied by the runner through
``FaultPlan``. Every fault's start and end is an event.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from pydantic import ValidationInfo, field_validator

from hil.schema import Field, Section

DEVICE_FAULTS = ("link_drop", "dropped_bytes", "garbage", "stall", "emcy", "emcy_warning",
                 "heartbeat_loss")
FaultKind = Literal["link_drop", "dropped_bytes", "garbage", "stall", "emcy", "emcy_warning",
                    "heartbeat_loss", "camera_freeze", "marker_occlusion", "killed_agent",
                    "bus_partition", "foreign_state", "duplicate_marker"]


class FaultSection(Section):
    """``faults[]``: one injected fault."""

    kind: FaultKind = Field(description="what goes wrong (see hil/faults.py)")
    at_s: float = Field(ge=0, description="run time the fault starts [s]")
    robot: str | None = Field(None, validate_default=True, description=(
        "the robot it hits (every robot when left out, for camera_freeze)"))
    duration_s: float | None = Field(None, gt=0, description=(
        "how long it lasts (the pose, agent and bus faults) [s]; default: to the end"))

    @field_validator("robot")
    @classmethod
    def _needs_robot(cls, value: str | None, info: ValidationInfo) -> str | None:
        kind = info.data.get("kind")
        if value is None and kind not in (None, "camera_freeze"):
            raise ValueError(f"a {kind} fault names the robot it hits")
        return value


@dataclass
class FaultPlan:
    """The faults of one run, started and ended as the run's clock passes them."""

    faults: list[FaultSection]
    started: set[int] = field(default_factory=set)
    ended: set[int] = field(default_factory=set)
    frozen: dict[str, dict[str, float]] | None = None
    _freeze_t: float = 0.0
    held: dict[tuple[str, str], Mapping[str, Any]] = field(default_factory=dict)

    def _active(self, i: int, t: float) -> bool:
        f = self.faults[i]
        end = f.at_s + (f.duration_s if f.duration_s is not None else math.inf)
        return f.at_s <= t + 1e-9 < end

    def transitions(self, t: float) -> tuple[list[FaultSection], list[FaultSection]]:
        """The faults that start and that end at ``t`` (each once)."""
        start, end = [], []
        for i, f in enumerate(self.faults):
            if i not in self.started and self._active(i, t):
                self.started.add(i)
                start.append(f)
            elif i in self.started and i not in self.ended and not self._active(i, t):
                self.ended.add(i)
                end.append(f)
        return start, end

    def active(self, kind: str, t: float) -> list[FaultSection]:
        return [f for i, f in enumerate(self.faults) if f.kind == kind and self._active(i, t)]

    def robots_hit(self, kind: str, t: float) -> set[str]:
        return {f.robot for f in self.active(kind, t) if f.robot is not None}

    # --- the pose source --------------------------------------------------------------------
    def reading(self, t: float, reading: dict[str, dict[str, float]]) -> dict[str, dict[str,
                                                                                       float]]:
        """The pose source's reading as the faults leave it."""
        freezes = self.active("camera_freeze", t)
        if freezes:
            if self.frozen is None:
                self.frozen, self._freeze_t = {k: dict(v) for k, v in reading.items()}, t
            hit = {f.robot for f in freezes}
            age = t - self._freeze_t
            reading = {name: ({**self.frozen.get(name, r), "measured": 0.0,
                               "age_s": age + self.frozen.get(name, r).get("age_s", 0.0)}
                              if None in hit or name in hit else r)
                       for name, r in reading.items()}
        else:
            self.frozen = None
        hidden = self.robots_hit("marker_occlusion", t)
        return {name: r for name, r in reading.items() if name not in hidden}

    # --- the bus ----------------------------------------------------------------------------
    def delivered(self, t: float, robot: str,
                  states: Mapping[str, Mapping[str, Any]]) -> dict[str, Mapping[str, Any]]:
        """What ``robot``'s agent receives while a partition cuts it off (or cuts off a
        neighbour): the last sample from before the partition, held."""
        cut = self.robots_hit("bus_partition", t)
        out: dict[str, Mapping[str, Any]] = {}
        for src, msg in states.items():
            severed = src != robot and (robot in cut or src in cut)
            if not severed:
                self.held[(robot, src)] = msg
                out[src] = msg
            elif (robot, src) in self.held:
                out[src] = self.held[(robot, src)]
        return out
