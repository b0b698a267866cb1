"""What a paper module provides to the generic runner.

Per tick the runner: reads the pose source → builds each robot's state → publishes states on the
bus → for each agent waits for the states it subscribes to (after the links' delays) → phase 1:
``agent.pre`` (optional, published as ``aux``) → phase 2: ``agent.command`` → the robot's device
``apply`` → the world steps (sim) → the clock sleeps to the next deadline.
Controllers are pure functions in ``hil/control``; an ``AgentLogic`` wraps one with its adaptive
state and converts its output (e.g. head-point velocity) to actuator quantities.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hil.config import Node

if TYPE_CHECKING:
    from sim_backends.base import World

#: A robot's state as it crosses the bus: ``t_s``, ``tick`` and named quantities with units.
State = Mapping[str, float]


@dataclass(frozen=True)
class RunSpec:
    """One run of an experiment: a case under a controller."""

    case: str
    controller: str

    @property
    def label(self) -> str:
        return f"{self.case}-{self.controller}"


@dataclass
class Check:
    """A claim of the paper, checked against our runs."""

    name: str
    passed: bool
    detail: str

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "passed": bool(self.passed), "detail": self.detail}


@dataclass
class RunData:
    """A run's recorded tables, per robot: column name → array (one row per tick)."""

    spec: RunSpec
    states: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    commands: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    folder: Path | None = None


@dataclass
class RunResult:
    spec: RunSpec
    metrics: dict[str, float]
    paper: dict[str, float]


@dataclass(frozen=True)
class RobotSpec:
    """A robot of the experiment file (backend-independent part)."""

    name: str
    role: str
    model: str
    initial: Mapping[str, float]
    options: Mapping[str, Any] = field(default_factory=dict)


class AgentLogic(ABC):
    """One controlled robot's agent: what it reads from the bus and how it computes a command.

    ``state_inputs`` lists the robots whose states it subscribes to (its own first, then its
    neighbours in the graph); it must compute only from what the bus delivered.
    """

    def __init__(self, robot: str, state_inputs: tuple[str, ...],
                 aux_inputs: tuple[str, ...] = ()) -> None:
        self.robot = robot
        self.state_inputs = state_inputs
        self.aux_inputs = aux_inputs

    def pre(self, t_s: float, states: Mapping[str, State]) -> dict[str, float] | None:
        """Phase 1 (optional): a message for the agents that list this robot in ``aux_inputs``."""
        return None

    @abstractmethod
    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        """Phase 2: the command as named quantities (actuator keys plus diagnostics)."""


class Study(ABC):
    """A paper: reads its sections of the experiment file, builds runs, agents and metrics."""

    name: str = ""
    #: Top-level experiment keys this study reads (besides the runner's generic ones).
    sections: tuple[str, ...] = ()

    @abstractmethod
    def configure(self, doc: Node, robots: Mapping[str, RobotSpec]) -> None:
        """Read and validate the study's sections; raise ``ConfigError`` on bad input."""

    @abstractmethod
    def runs(self) -> list[RunSpec]:
        """Every (case, controller) run, in order."""

    @abstractmethod
    def build_world(self, run: RunSpec, rng: np.random.Generator) -> World:
        """The simulated scene for ``run``: one plant per robot, named as the robot."""

    @abstractmethod
    def agents(self, run: RunSpec) -> list[AgentLogic]:
        """Fresh agents (fresh adaptive state) for ``run``."""

    def initial_pose(self, robot: str) -> tuple[float, float, float]:
        """Where ``robot``'s centre starts [m, m, rad; table frame] (dead reckoning starts here).

        Default: ``initial: {x_m, y_m, theta_rad}`` of the experiment file.
        """
        raise NotImplementedError(f"study {self.name} gives no initial pose for {robot}")

    def state_from_reading(self, robot: str, reading: Mapping[str, float],
                           previous: Mapping[str, float] | None, dt_s: float) -> dict[str, float]:
        """The state published for ``robot``; default adds backward-difference velocities."""
        state = dict(reading)
        for key, vel in (("x_m", "vx_m_s"), ("y_m", "vy_m_s")):
            if key in state and vel not in state:
                state[vel] = 0.0 if previous is None else (state[key] - previous[key]) / dt_s
        return state

    @abstractmethod
    def metrics(self, data: RunData) -> dict[str, float]:
        """The paper's metrics computed from the recorded tables."""

    @abstractmethod
    def paper_values(self, run: RunSpec) -> dict[str, float]:
        """The published values to print beside ours (empty where the paper gives figures only)."""

    @abstractmethod
    def checks(self, results: list[RunResult]) -> list[Check]:
        """The paper's claims, checked."""

    def plots(self, data: list[RunData], folder: Path) -> list[Path]:
        """Figures in the style of the paper's, written as PNG into ``folder``."""
        return []
