"""What a paper module provides to the generic runner.

Per tick the runner: reads the pose source → builds each robot's state → publishes states on the
bus → for each agent waits for the states it subscribes to (after the links' delays) → phase 1:
``agent.pre`` (optional, published as ``aux``) → phase 2: ``agent.command`` → the robot's device
``apply`` → the world steps (sim) → the clock sleeps to the next deadline.
Controllers are pure functions in ``hil/control``; an ``AgentLogic`` wraps one with its adaptive
state and converts its output (e.g. head-point velocity) to actuator quantities.
"""

from __future__ import annotations

import zlib
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Generic, TypeVar

import numpy as np
from pydantic import ValidationInfo

from hil.schema import Field, Section

if TYPE_CHECKING:
    from sim_backends.base import World

C = TypeVar("C", bound=Section)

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


@dataclass(frozen=True)
class LinkSpec:
    """How a bus link delivers samples: fixed delay [s], uniform jitter [s], drop probability,
    and update instants every ``N(update_s, update_std_s)`` seconds (0: every sample)."""

    delay_s: float = 0.0
    jitter_s: float = 0.0
    drop: float = 0.0
    update_s: float = 0.0
    update_std_s: float = 0.0


@dataclass(frozen=True)
class Setup:
    """The generic part of an experiment, validated, as a study sees it."""

    name: str
    period_s: float
    duration_s: float
    seed: int
    robots: Mapping[str, RobotSpec]
    #: The experiment file's folder: relative paths in a study's sections start here.
    base_dir: Path = Path(".")
    links: Mapping[tuple[str, str], LinkSpec] = field(default_factory=dict)
    default_link: LinkSpec = LinkSpec()

    @property
    def ticks(self) -> int:
        return int(round(self.duration_s / self.period_s))

    def link(self, src: str, dst: str) -> LinkSpec:
        return self.links.get((src, dst), self.default_link)


class RobotSection(Section):
    """``robots.<name>``: what every study reads. A study narrows ``model`` and ``initial`` by
    subclassing this as its ``Robot``."""

    role: str = Field(description="the robot's part in the experiment (leader, follower, …)")
    model: str = Field(description="the plant/geometry model (e.g. epuck1, linear, scara)")
    initial: dict[str, float] = Field(
        description="initial state, quantities with units (x_m, y_m, theta_rad, q1_rad, …)")
    sim_device: str | None = Field(
        None, description="device string on the sim backend, overriding sim.device")


def case_rng(seed: int, case: str) -> np.random.Generator:
    """The random stream a case's plants are built with: the same for every controller of the
    case (a fair comparison), from the run's seed and the case's name."""
    return np.random.default_rng([seed, zlib.crc32(case.encode())])


def setup_of(info: ValidationInfo) -> Setup:
    """The experiment's ``Setup`` inside a pydantic validator of a study's section."""
    context = info.context or {}
    setup = context.get("setup")
    if not isinstance(setup, Setup):
        raise TypeError("a study section is validated with context={'setup': Setup}")
    return setup


class AgentLogic(ABC):
    """One controlled robot's agent: what it reads from the bus and how it computes a command.

    ``state_inputs`` lists the robots whose states it subscribes to (its own first, then its
    neighbours in the graph); it must compute only from what the bus delivered.
    ``command_keys`` names the actuator quantities every command carries; the runner checks
    them against the robot's device before anything moves (other keys are diagnostics).
    """

    command_keys: ClassVar[tuple[str, ...]] = ()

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


class Study(ABC, Generic[C]):
    """A paper, as the runner sees it: typed sections in, runs, agents, plants, scores out.

    A study is a small package (``config``, ``agents``, ``scoring``, ``plots``; see
    ``hil/studies/example`` to copy). The runner calls, in order: ``configure`` once, then for
    each of ``runs()``: ``build_world`` (sim backend), ``agents``, per tick
    ``state_from_reading``, after the run ``metrics`` and ``paper_values``; at the end
    ``checks`` over every run and ``plots``.
    """

    #: The name experiment files give as ``study:``.
    name: ClassVar[str] = ""
    #: The study's own top-level sections: one field per section key.
    Config: ClassVar[type[Section]]
    #: The model of each ``robots.<name>`` entry.
    Robot: ClassVar[type[RobotSection]] = RobotSection

    config: C
    setup: Setup

    @classmethod
    def sections(cls) -> tuple[str, ...]:
        """Top-level experiment keys this study reads (besides the runner's generic ones)."""
        return tuple(cls.Config.model_fields)

    def configure(self, config: C, setup: Setup) -> None:
        """Receive the validated sections and the generic setup; derive what the runs need.

        Raise ``ConfigError`` (or ``ValueError`` inside a validator) on a combination the
        types cannot express.
        """
        self.config, self.setup = config, setup

    @abstractmethod
    def runs(self) -> list[RunSpec]:
        """Every (case, controller) run, in order."""

    @abstractmethod
    def build_world(self, run: RunSpec, rng: np.random.Generator) -> World:
        """The simulated scene for ``run``: one plant per robot, named as the robot."""

    @abstractmethod
    def agents(self, run: RunSpec) -> list[AgentLogic]:
        """Fresh agents (fresh adaptive state) for ``run``."""

    def initial_pose(self, robot: str) -> tuple[float, float, float] | None:
        """Where ``robot``'s centre starts [m, m, rad; table frame], for dead reckoning; None
        when the robot is not a planar one (odometry is then refused before the run)."""
        init = self.setup.robots[robot].initial
        if "x_m" in init and "y_m" in init:
            return init["x_m"], init["y_m"], init.get("theta_rad", 0.0)
        return None

    def start_pose(self, run: RunSpec, robot: str) -> list[float] | None:
        """Joint positions [rad] ``robot`` is brought to before ``run``'s controller starts, on
        hardware whose device can ``move_to`` (an arm); None: the robot starts where it is."""
        return None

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
        """The paper's metrics computed from the recorded tables (NaN where undefined)."""

    @abstractmethod
    def paper_values(self, run: RunSpec) -> dict[str, float]:
        """The published values to print beside ours (empty where the paper gives figures only)."""

    @abstractmethod
    def checks(self, results: list[RunResult]) -> list[Check]:
        """The paper's claims, checked over the completed runs."""

    def plots(self, data: list[RunData], folder: Path) -> list[Path]:
        """Figures in the style of the paper's, written as PNG into ``folder``."""
        return []
