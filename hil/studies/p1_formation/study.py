"""Paper P1 (Lin et al. 2013) as the runner sees it: leader-follower formation of e-pucks under
CA, NFC and ANFFC, head-point differential-drive plants, the paper's ITSE/ITAE, its claims and
figures in the style of Figs. 5-6 (experiments/p1_formation.yaml has every key and the
reconstructions)."""

from __future__ import annotations

import zlib
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from hil.control.expr import compile_expression
from hil.control.formation_p1 import ANFFCParams, NFCParams, head_point_m
from hil.studies.base import (
    AgentLogic,
    Check,
    RunData,
    RunResult,
    RunSpec,
    Setup,
    Study,
    case_rng,
)
from hil.studies.p1_formation.agents import CaseSpec, FollowerAgent, LeaderAgent
from hil.studies.p1_formation.config import CONTROLLERS, P1Config, P1Robot, Topology
from hil.studies.p1_formation.conformance import eq21_residual_m_s
from hil.studies.p1_formation.gains import GainMap, compute_gain_map, gain_map_check, gain_map_plot
from hil.studies.p1_formation.plots import formation_plots
from hil.studies.p1_formation.readings import reading_check
from hil.studies.p1_formation.scoring import formation_checks, formation_errors, formation_metrics
from sim_backends.base import World
from sim_backends.diffdrive import DiffDrive, DiffDriveGeometry, geometry_for_model


class P1Formation(Study[P1Config]):
    """Paper P1: 3 followers + 1 leader, head-point control, CA vs NFC vs ANFFC."""

    name = "p1_formation"
    Config = P1Config
    Robot = P1Robot

    def configure(self, config: P1Config, setup: Setup) -> None:
        super().configure(config, setup)
        self.geometry: dict[str, DiffDriveGeometry] = {
            name: geometry_for_model(spec.model) for name, spec in setup.robots.items()}
        self.topology: Topology = config.graph.topology()
        self.offsets = {name: (o.x_m, o.y_m) for name, o in config.formation.items()}
        self.controllers = config.controllers.params()
        self.cases = {name: CaseSpec(name, compile_expression(c.leader_velocity.x_m_s),
                                     compile_expression(c.leader_velocity.y_m_s),
                                     c.description)
                      for name, c in config.cases.items()}
        unc = config.uncertainty
        self.uncertainty_amplitude_m_s = unc.amplitude_m_s if unc is not None else 0.0
        self.uncertainty_robots: tuple[str, ...] = () if unc is None else \
            tuple(unc.robots) if unc.robots is not None else tuple(setup.robots)
        self.delta_seeds: dict[str, int] = {}
        self.gain_map: GainMap | None = None

    # runs and world ----------------------------------------------------------------------
    def runs(self) -> list[RunSpec]:
        return [RunSpec(case, ctrl) for case in self.cases for ctrl in self.controllers]

    def _uncertainty(self, robot: str, seed: int) -> Callable[[], tuple[float, float]]:
        """δ = amplitude·rand(), rand ∈ [−1, 1] uniform per axis per step, own stream per robot."""
        amp = self.uncertainty_amplitude_m_s
        child = np.random.default_rng([seed, zlib.crc32(robot.encode())])

        def draw() -> tuple[float, float]:
            d = child.uniform(-1.0, 1.0, 2) * amp
            return float(d[0]), float(d[1])

        return draw

    def build_world(self, run: RunSpec, rng: np.random.Generator) -> World:
        # One draw from the run's generator seeds every robot's child stream (keyed by name),
        # so δ does not depend on the order in which robots are built or stepped. Kept per
        # case: the gain map's direct runs replay the same δ.
        seed = int(rng.integers(0, 2**63 - 1))
        self.delta_seeds[run.case] = seed
        return self.world(seed)

    def delta_seed(self, case: str) -> int:
        """The δ seed ``case``'s runs used (as the runner draws it from the file's seed if no
        run of the case was built in this process, e.g. ``hil report``)."""
        if case not in self.delta_seeds:
            rng = case_rng(self.setup.seed, case)
            return int(rng.integers(0, 2**63 - 1))
        return self.delta_seeds[case]

    def world(self, seed: int) -> World:
        """The four plants at their initial head points, δ streams from ``seed``."""
        world = World()
        for name, spec in self.setup.robots.items():
            dist = None
            if self.uncertainty_amplitude_m_s > 0 and name in self.uncertainty_robots:
                dist = self._uncertainty(name, seed)
            plant = DiffDrive.from_head_point(self.geometry[name], spec.initial["x_m"],
                                              spec.initial["y_m"],
                                              spec.initial.get("theta_rad", 0.0),
                                              disturbance=dist)
            world.add(name, plant)
        return world

    def initial_pose(self, robot: str) -> tuple[float, float, float]:
        """The centre pose behind the experiment file's initial head point."""
        spec = self.setup.robots[robot]
        plant = DiffDrive.from_head_point(self.geometry[robot], spec.initial["x_m"],
                                          spec.initial["y_m"], spec.initial.get("theta_rad", 0.0))
        return plant.x_m, plant.y_m, plant.theta_rad

    # agents ------------------------------------------------------------------------------
    def agents(self, run: RunSpec) -> list[AgentLogic]:
        return self.agents_with(run, self.controllers[run.controller])

    def agents_with(self, run: RunSpec, params: object) -> list[AgentLogic]:
        """``run``'s agents under ``params`` (a controller entry's, or a gain map variant)."""
        topo = self.topology
        case = self.cases[run.case]
        options = self.config.agents
        out: list[AgentLogic] = [LeaderAgent(topo.leader, case, self.geometry[topo.leader],
                                             options)]
        for f in topo.followers:
            out.append(FollowerAgent(f, topo, self.offsets, run.controller, params,
                                     self.geometry[f], options,
                                     self.config.controllers.coupling_of(run.controller),
                                     self.setup.period_s))
        return out

    def state_from_reading(self, robot: str, reading: Mapping[str, float],
                           previous: Mapping[str, float] | None, dt_s: float) -> dict[str, float]:
        state = super().state_from_reading(robot, reading, previous, dt_s)
        geom = self.geometry.get(robot)
        if geom is None or not all(k in state for k in ("x_m", "y_m", "theta_rad")):
            return state
        xh, yh = head_point_m(state["x_m"], state["y_m"], state["theta_rad"],
                              geom.head_offset_m)
        state["xh_m"], state["yh_m"] = xh, yh
        prev_h = None
        if previous is not None:
            if "xh_m" in previous and "yh_m" in previous:
                prev_h = (previous["xh_m"], previous["yh_m"])
            elif all(k in previous for k in ("x_m", "y_m", "theta_rad")):
                prev_h = head_point_m(previous["x_m"], previous["y_m"], previous["theta_rad"],
                                      geom.head_offset_m)
        if prev_h is None or dt_s <= 0:
            state["vxh_m_s"], state["vyh_m_s"] = 0.0, 0.0
        else:
            state["vxh_m_s"] = (xh - prev_h[0]) / dt_s
            state["vyh_m_s"] = (yh - prev_h[1]) / dt_s
        return state

    # scores and figures ------------------------------------------------------------------
    def _errors(self, data: RunData) -> tuple[np.ndarray, np.ndarray]:
        return formation_errors(data, self.topology, self.offsets, self.geometry)

    def metrics(self, data: RunData) -> dict[str, float]:
        t, E = self._errors(data)
        out = formation_metrics(data, t, E, self.topology.followers, self.config.metrics)
        params = self.controllers.get(data.spec.controller)
        if isinstance(params, ANFFCParams | NFCParams):
            res = eq21_residual_m_s(data, self.topology, params,
                                    self.config.controllers.coupling_of(data.spec.controller))
            if res is not None:
                out["eq21_residual_m_s"] = res
        return out

    def paper_values(self, run: RunSpec) -> dict[str, float]:
        return self.config.paper.values(run.case, run.controller)

    def checks(self, results: list[RunResult]) -> list[Check]:
        cases = list(self.cases)
        out = formation_checks(results, cases, self.config.paper, self.config.metrics)
        reading = reading_check(results, cases, self.config.paper)
        if reading is not None:
            out.append(reading)
        ran = {(r.spec.case, r.spec.controller) for r in results}
        if all((c, k) in ran for c in cases for k in CONTROLLERS):
            self.gain_map = compute_gain_map(self, cases)
            out.append(gain_map_check(self.gain_map, results))
        return out

    def plots(self, data: list[RunData], folder: Path) -> list[Path]:
        paths = formation_plots(data, folder, self.topology, self._errors,
                                self.config.plots.snapshots_s)
        # the map is the whole experiment's: drawn with the figures of all its cases
        if self.gain_map is not None and \
                set(self.gain_map.cases) <= {d.spec.case for d in data}:
            paths.append(gain_map_plot(self.gain_map, folder))
        return paths

