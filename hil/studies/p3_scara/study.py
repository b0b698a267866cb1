"""P3 as the runner sees it: the arm, its controllers' agents, the metrics and the figures."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from hil.control.feedforward import FeedForwardNet
from hil.control.scara import SineReference
from hil.errors import ConfigError
from hil.studies.base import AgentLogic, Check, RunData, RunResult, RunSpec, Setup, Study
from hil.studies.p3_scara.agents import ControllerSpec, ScaraAgent
from hil.studies.p3_scara.config import AnfcController, Controller, P3Config, P3Robot, PdController
from hil.studies.p3_scara.plots import p3_plots
from hil.studies.p3_scara.scoring import KINDS, ordering_checks, tracking_errors, tracking_metrics
from sim_backends.base import World
from sim_backends.scara import ScaraParams, ScaraPlant


def controller_spec(name: str, c: Controller) -> ControllerSpec:
    if isinstance(c, PdController):
        return ControllerSpec(name, c.kind, pd=c.gains())
    adapt = c.adaptation() if isinstance(c, AnfcController) else None
    return ControllerSpec(name, c.kind, flc=c.gains(), adapt=adapt)


class P3Scara(Study[P3Config]):
    """SCARA joint tracking under PD, FLC (eq. 10) and ANFC (adaptive FLC + ANN feed-forward)."""

    name = "p3_scara"
    Config = P3Config
    Robot = P3Robot

    def __init__(self) -> None:
        self.ref = SineReference()
        self.controllers: list[ControllerSpec] = []
        self.cases: dict[str, dict[str, float]] = {}
        self.robot = "arm"
        self.initial: dict[str, float] = {}
        self.ff: FeedForwardNet | None = None
        self.ff_path: Path | None = None
        self.emax_after_s = 2.0

    def configure(self, config: P3Config, setup: Setup) -> None:
        super().configure(config, setup)
        if len(setup.robots) != 1:
            raise ConfigError(f"P3 drives exactly one arm, got {len(setup.robots)} robots "
                              f"({', '.join(setup.robots)})", field="robots")
        (self.robot, spec), = setup.robots.items()
        self.initial = {k: float(v) for k, v in spec.initial.items()}
        self.ref = config.reference.sine()
        self.controllers = [controller_spec(n, c) for n, c in config.controllers.items()
                            if c.enabled]  # a sibling file can run a subset (PD only)
        self.ff = self.ff_path = None
        if config.feedforward is not None and any(c.kind == "anfc" for c in self.controllers):
            self.ff_path = config.feedforward.resolved(setup.base_dir)
            self.ff = FeedForwardNet.load(self.ff_path)  # the section's validator loaded it once
        self.cases = {name: case.overrides() for name, case in config.cases.items()}
        self.emax_after_s = config.paper.emax_after_s

    # runs ----------------------------------------------------------------------------------
    def runs(self) -> list[RunSpec]:
        return [RunSpec(case, c.name) for case in self.cases for c in self.controllers]

    def start_pose(self, run: RunSpec, robot: str) -> list[float] | None:
        """Every controller starts from the experiment's initial joint angles (on hardware the
        arm is moved there first, so a run does not start where the previous one ended)."""
        if robot != self.robot:
            return None
        return [self.initial.get("q1_rad", 0.0), self.initial.get("q2_rad", 0.0)]

    def build_world(self, run: RunSpec, rng: np.random.Generator) -> World:
        world = World()
        params = ScaraParams.from_options(self.cases.get(run.case, {}))
        world.add(self.robot, ScaraPlant(params, **self.initial))
        return world

    def _ctrl(self, name: str) -> ControllerSpec:
        return next(c for c in self.controllers if c.name == name)

    def agents(self, run: RunSpec) -> list[AgentLogic]:
        return [ScaraAgent(self.robot, self._ctrl(run.controller), self.ref, self.ff)]

    def state_from_reading(self, robot: str, reading: Mapping[str, float],
                           previous: Mapping[str, float] | None, dt_s: float) -> dict[str, float]:
        state = {k: float(v) for k, v in reading.items()}
        for j in ("1", "2"):
            if f"dq{j}_rad_s" not in state:  # no tachometer: backward difference
                q = state[f"q{j}_rad"]
                state[f"dq{j}_rad_s"] = 0.0 if previous is None else \
                    (q - previous[f"q{j}_rad"]) / dt_s
        return state

    # scoring -------------------------------------------------------------------------------
    def tracking_errors(self, data: RunData) -> tuple[np.ndarray, np.ndarray]:
        """(t, e) with e of shape (2, N): θ_d − θ per joint at every recorded tick."""
        return tracking_errors(data, self.robot, self.ref)

    def metrics(self, data: RunData) -> dict[str, float]:
        return tracking_metrics(data, self.robot, self.ref, self.emax_after_s)

    def paper_values(self, run: RunSpec) -> dict[str, float]:
        return {}  # the paper gives bar charts only (Figs. 21-22)

    def checks(self, results: list[RunResult]) -> list[Check]:
        order = [next((c.name for c in self.controllers if c.kind == k), None) for k in KINDS]
        return ordering_checks(results, self.cases, order)

    def plots(self, data: list[RunData], folder: Path) -> list[Path]:
        return p3_plots(data, folder, self.cases, self.robot, self.ref, self.metrics,
                        self.emax_after_s)
