"""Paper P2 as the runner sees it: one linear agent per robot riding on its reference line, one
consensus agent per robot, τ delivered by the bus."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from hil.errors import ConfigError, HilError
from hil.studies.base import AgentLogic, Check, RunData, RunResult, RunSpec, Setup, Study
from hil.studies.p2_consensus.agents import ERR_KEYS, ConsensusAgent, ControllerSpec
from hil.studies.p2_consensus.config import CaseData, P2Config, P2Robot, References, case_data
from hil.studies.p2_consensus.plots import consensus_plots
from hil.studies.p2_consensus.scoring import consensus_checks, consensus_metrics
from sim_backends.base import World
from sim_backends.linear_agent import LinearAgent, MovingReference


def bus_delay_s(setup: Setup) -> float:
    """τ, the default link's delay; every link's delay must be a whole number of periods (the
    runner samples there)."""
    links = [(f"{src}->{dst}", link) for (src, dst), link in setup.links.items()]
    for key, link in links + [("default", setup.default_link)]:
        ratio = link.delay_s / setup.period_s
        if abs(ratio - round(ratio)) > 1e-6:
            # the bus section is the header's: no line reaches a study (see the package doc)
            raise ConfigError(f"the delay {link.delay_s:g} s is not a whole number of periods "
                              f"(period_s {setup.period_s:g} s)",
                              field=f"bus.links.{key}.delay_s")
    return setup.default_link.delay_s


def moving_reference(refs: References, robot: str, initial_x_m: float) -> MovingReference:
    """``robot``'s reference point: on its line at the start x, moving along +x of the line."""
    line = refs.lines[robot]
    xs = refs.start_x_m(initial_x_m)
    norm = math.hypot(1.0, line.slope)
    return MovingReference(xs, line.y_at(xs), refs.speed_m_s / norm,
                           refs.speed_m_s * line.slope / norm)


class P2Consensus(Study[P2Config]):
    """Paper P2: n linear agents, reference lines, delayed neighbour states from the bus."""

    name = "p2_consensus"
    Config = P2Config
    Robot = P2Robot

    def configure(self, config: P2Config, setup: Setup) -> None:
        super().configure(config, setup)
        self.tau_s = bus_delay_s(setup)
        self.references = {name: moving_reference(config.references, name, spec.initial["x_m"])
                           for name, spec in setup.robots.items()}
        self.cases: dict[str, CaseData] = {
            name: case_data(name, case, config.model, setup.robots)
            for name, case in config.cases.items()}
        self.controllers = {name: ControllerSpec.from_section(name, ctrl)
                            for name, ctrl in config.controllers.items()}

    # runs and world ----------------------------------------------------------------------
    def runs(self) -> list[RunSpec]:
        return [RunSpec(case, ctrl) for case in self.cases for ctrl in self.controllers]

    def build_world(self, run: RunSpec, rng: np.random.Generator) -> World:
        case = self.cases[run.case]
        world = World()
        for name, spec in self.setup.robots.items():
            x2 = (spec.initial.get("ex2_m_s", 0.0), spec.initial.get("ey2_m_s", 0.0))
            world.add(name, LinearAgent(case.A_ii[name], case.B[name], self.references[name],
                                        spec.initial["x_m"], spec.initial["y_m"], x2))
        return world

    def agents(self, run: RunSpec) -> list[AgentLogic]:
        case = self.cases[run.case]
        ctrl = self.controllers[run.controller]
        return [ConsensusAgent(r, case.gains(r), ctrl) for r in self.setup.robots]

    def state_from_reading(self, robot: str, reading: Mapping[str, float],
                           previous: Mapping[str, float] | None, dt_s: float) -> dict[str, float]:
        state = super().state_from_reading(robot, reading, previous, dt_s)
        missing = [k for pair in ERR_KEYS for k in pair if k not in state]
        if missing:
            raise HilError(f"robot {robot}: the pose source gives no {', '.join(missing)}; P2 "
                           "needs the error state (pose_source truth or device)")
        return state

    # scores and figures ------------------------------------------------------------------
    def metrics(self, data: RunData) -> dict[str, float]:
        return consensus_metrics(data, list(self.setup.robots), self.config.metrics)

    def paper_values(self, run: RunSpec) -> dict[str, float]:
        return {}   # the paper gives figures only

    def checks(self, results: list[RunResult]) -> list[Check]:
        ctrl = "delayed_consensus" if "delayed_consensus" in self.controllers \
            else next(iter(self.controllers))
        return consensus_checks(results, list(self.cases), ctrl, self.config.metrics,
                                self.controllers[ctrl].safety_distance_m, self.tau_s,
                                self.setup.period_s)

    def plots(self, data: list[RunData], folder: Path) -> list[Path]:
        ds = {name: c.safety_distance_m for name, c in self.controllers.items()}
        return consensus_plots(data, folder, list(self.setup.robots), self.config.references.lines,
                               ds, self.config.plots.snapshots_s)
