"""Paper P4 (thesis §3) as the runner sees it: fuzzy leader selection among vehicles with the
1-, 2- and 3-input FIS.

Runs = case × FIS for the (case, FIS) pairs the thesis evaluates (every case for a FIS the
``paper`` section does not list). Vehicles are paper-P4 turn-rate-limited plants
(``vehicle+sim://``). The pick compared with the thesis is the agents' vote at ``decide_at``
(``initial``: the first tick, the states that name the cases of Tables 4/6/9; ``final``: the
last tick).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hil.control.leader_selection import FISSpec, build_fis
from hil.control.mamdani import MamdaniFIS
from hil.errors import ConfigError
from hil.studies.base import AgentLogic, Check, RunData, RunResult, RunSpec, Setup, Study
from hil.studies.p4_leader_selection.agents import HeuristicAgent, SelectionOptions, VoterAgent
from hil.studies.p4_leader_selection.config import (
    HEURISTIC,
    LeaderSelectionConfig,
    P4Robot,
)
from hil.studies.p4_leader_selection.plots import selection_plots
from hil.studies.p4_leader_selection.scoring import (
    count_check,
    heuristic_check,
    pick_checks,
    vote_metrics,
)
from sim_backends.base import World
from sim_backends.vehicle import Vehicle


class P4LeaderSelection(Study[LeaderSelectionConfig]):
    """Paper P4 leader selection: which of three vehicles leads, by fuzzy leader capability."""

    name = "p4_leader_selection"
    Config = LeaderSelectionConfig
    Robot = P4Robot

    def configure(self, config: LeaderSelectionConfig, setup: Setup) -> None:
        super().configure(config, setup)
        #: the vehicles, in the file's order (1-based picks index this)
        self.vehicles: tuple[str, ...] = tuple(setup.robots)
        if len(self.vehicles) < 2:
            raise ConfigError("leader selection needs at least two vehicles", field="robots")
        sel = config.selection
        self.options = SelectionOptions(math.radians(sel.line_of_travel_deg), sel.ddof,
                                        sel.tie_tol, sel.decide_at, sel.motion)
        #: case → vehicle → (x, y, vx, vy) [m, m/s]
        self.cases: dict[str, dict[str, tuple[float, float, float, float]]] = {
            c: {v: (s.vehicles[v].x_m, s.vehicles[v].y_m, s.vehicles[v].vx_m_s,
                    s.vehicles[v].vy_m_s) for v in self.vehicles}
            for c, s in config.cases.items()}
        self.fis_specs: dict[str, FISSpec] = {n: f.spec() for n, f in config.fis.items()}
        self.fis: dict[str, MamdaniFIS] = {n: build_fis(s) for n, s in self.fis_specs.items()}
        #: published pick(s) per FIS and case: 1-based vehicle indices (two or more = a tie)
        self.paper: dict[str, dict[str, tuple[int, ...]]] = {
            f: {c: tuple(sorted(self.vehicles.index(v) + 1
                                for v in ([p] if isinstance(p, str) else p)))
                for c, p in picks.items()}
            for f, picks in config.paper.items()}

    # runs and world ---------------------------------------------------------------------------
    def runs(self) -> list[RunSpec]:
        """Every case under every FIS the thesis evaluates it with (all FIS if ``paper`` is empty
        for it), in case order then FIS order."""
        out = []
        for case in self.cases:
            for fis in self.fis:
                if not self.paper.get(fis) or case in self.paper[fis]:
                    out.append(RunSpec(case, fis))
            if self.config.checks.heuristic and self._published_for(case):
                out.append(RunSpec(case, HEURISTIC))
        return out

    def _published_for(self, case: str) -> dict[str, tuple[int, ...]]:
        """Every FIS's published pick of ``case``."""
        return {f: p[case] for f, p in self.paper.items() if case in p}

    def build_world(self, run: RunSpec, rng: np.random.Generator) -> World:
        world = World()
        vehicle = self.config.vehicle.model_dump()
        for name, (x, y, vx, vy) in self.cases[run.case].items():
            world.add(name, Vehicle(x, y, vx, vy, **vehicle))
        return world

    def initial_pose(self, robot: str) -> tuple[float, float, float]:
        x, y, vx, vy = next(iter(self.cases.values()))[robot]
        return x, y, math.atan2(vy, vx)

    def agents(self, run: RunSpec) -> list[AgentLogic]:
        if run.controller == HEURISTIC:
            return [HeuristicAgent(v, self.vehicles, self.options) for v in self.vehicles]
        return [VoterAgent(v, self.vehicles, self.fis[run.controller],
                           self.fis_specs[run.controller], self.options)
                for v in self.vehicles]

    # results -----------------------------------------------------------------------------------
    def metrics(self, data: RunData) -> dict[str, float]:
        return vote_metrics(data, self.vehicles, self.options.decide_at)

    def _published(self, case: str, fis: str) -> tuple[int, ...]:
        return self.paper.get(fis, {}).get(case, ())

    def paper_values(self, run: RunSpec) -> dict[str, float]:
        if run.controller == HEURISTIC:
            return {}
        picks = self._published(run.case, run.controller)
        if not picks:
            return {}
        return {"pick": float(picks[0]), "tie": float(len(picks) > 1)}

    def checks(self, results: list[RunResult]) -> list[Check]:
        fis_runs = [r for r in results if r.spec.controller != HEURISTIC]
        heur = [r for r in results if r.spec.controller == HEURISTIC]
        out = pick_checks(fis_runs, self.vehicles, self._published, self.options.tie_tol)
        n = self.config.checks.min_picks
        out.insert(0, count_check(fis_runs, self.vehicles, self._published, n))
        if heur:
            out.insert(1, heuristic_check(heur, self.vehicles, self._published_for, n))
        return out

    def plots(self, data: list[RunData], folder: Path) -> list[Path]:
        return selection_plots(data, folder, self.vehicles, self.fis_specs, self.options)
