"""Paper P4 (thesis §4) as the runner sees it: fuzzy leader-follower formation of
turn-rate-limited vehicles.

Robots: one leader and followers, model ``vehicle`` (sim device ``vehicle+sim://``); initial
states are per case (``cases.<case>.leader`` / ``followers``), not in ``robots.<name>.initial``.
Runs: every case (``only_cases``) × its controllers. The leader's samples reach a follower as
the bus link delivers them: ``bus.links.<link>.update_s`` is the thesis' Δt, a whole number of
periods.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from hil.control.formation_p4 import FormationFIS, Tuning
from hil.errors import ConfigError
from hil.studies.base import AgentLogic, Check, RunData, RunResult, RunSpec, Setup, Study
from hil.studies.p4_formation.agents import FollowerAgent, LeaderAgent, LeaderMotion
from hil.studies.p4_formation.config import Case, P4FormationConfig, P4Robot
from hil.studies.p4_formation.plots import dr_cr_plot, path_plots
from hil.studies.p4_formation.scoring import (
    below_max_check,
    dr_lag_check,
    formation_metrics,
    guard_check,
    hold_check,
    invariance_checks,
    negative_speed_check,
    settle_order_check,
    speed_limit_checks,
)
from sim_backends.base import World
from sim_backends.vehicle import Vehicle


def check_update_periods(setup: Setup) -> None:
    """Every link's update time is a whole number of periods (update instants fall on ticks).

    Raised from ``configure`` (the bus section is the runner's): the error names the field and
    the loader places it at that field's line.
    """
    links = {"default": setup.default_link}
    links.update({f"{src}->{dst}": spec for (src, dst), spec in setup.links.items()})
    for key, spec in links.items():
        if spec.update_s == 0:
            continue
        ratio = spec.update_s / setup.period_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(f"the update time must be a whole number of periods "
                              f"(period_s {setup.period_s:g} s)",
                              field=f"bus.links.{key}.update_s")


class P4Formation(Study[P4FormationConfig]):
    """Paper P4 formation: a leader and followers under the DR/CR/Velocity FIS."""

    name = "p4_formation"
    Config = P4FormationConfig
    Robot = P4Robot

    def __init__(self) -> None:
        self._fis_cache: dict[tuple[str, str, str], FormationFIS] = {}

    def configure(self, config: P4FormationConfig, setup: Setup) -> None:
        super().configure(config, setup)
        check_update_periods(setup)
        self.leader = config.formation.leader
        self.followers = config.formation.followers
        self.cases: dict[str, Case] = config.run_cases()
        self.tunings: dict[str, Tuning] = {n: t.tuning() for n, t in config.tunings.items()}
        self.paths: dict[str, LeaderMotion] = {c: s.leader.path() for c, s in self.cases.items()}
        self.vehicle = config.vehicle.model_dump()
        for k, ctrl in config.controllers.items():
            for c in ctrl.cases or ():
                if c not in config.cases:
                    raise ConfigError(f"unknown case '{c}' ({', '.join(config.cases)})",
                                      field=f"controllers.{k}.cases")

    def _controllers(self, case: Case) -> list[str]:
        return list(self.config.controllers) if case.controllers is None else case.controllers

    # runs and world ----------------------------------------------------------------------
    def runs(self) -> list[RunSpec]:
        ctrl = self.config.controllers
        return [RunSpec(c, k) for c, spec in self.cases.items() for k in self._controllers(spec)
                if c in (ctrl[k].cases or self.cases)]

    def _paper_controllers(self) -> list[str]:
        return [k for k, c in self.config.controllers.items() if not c.negative_control]

    def build_world(self, run: RunSpec, rng: np.random.Generator) -> World:
        case, path = self.cases[run.case], self.paths[run.case]
        world = World()
        lvx, lvy = path.velocity_m_s(0.0)
        world.add(self.leader, Vehicle(path.x0_m, path.y0_m, lvx, lvy, **self.vehicle))
        vx, vy = case.follower_velocity_m_s
        for f, start in case.followers.items():
            world.add(f, Vehicle(start.x_m, start.y_m, vx, vy, **self.vehicle))
        return world

    def initial_pose(self, robot: str) -> tuple[float, float, float]:
        name, case = next(iter(self.cases.items()))
        if robot == self.leader:
            path = self.paths[name]
            vx, vy = path.velocity_m_s(0.0)
            return path.x0_m, path.y0_m, math.atan2(vy, vx)
        start = case.followers[robot]
        vx, vy = case.follower_velocity_m_s
        return start.x_m, start.y_m, math.atan2(vy, vx)

    def fis(self, case: str, controller: str, follower: str) -> FormationFIS:
        key = (case, controller, follower)
        if key not in self._fis_cache:
            d = self.followers[follower]
            tun = replace(self.tunings[self.cases[case].tuning], dr_des_m=d.dr_des_m,
                          cr_des_m=d.cr_des_m,
                          elastic=self.config.controllers[controller].elastic)
            self._fis_cache[key] = FormationFIS(tun)
        return self._fis_cache[key]

    def agents(self, run: RunSpec) -> list[AgentLogic]:
        f = self.config.formation
        out: list[AgentLogic] = [LeaderAgent(self.leader, self.paths[run.case],
                                             self.setup.period_s)]
        ctrl = self.config.controllers[run.controller]
        guard = f.guard if ctrl.guard is None else ctrl.guard
        for name in self.followers:
            out.append(FollowerAgent(name, self.leader, self.fis(run.case, run.controller, name),
                                     f.recompute, guard, ctrl.velocity_fis))
        return out

    # results -----------------------------------------------------------------------------
    def metrics(self, data: RunData) -> dict[str, float]:
        return formation_metrics(data, self.leader, self.followers,
                                 self.paths.get(data.spec.case), self.setup.period_s,
                                 self.config.checks.max_pct)

    def paper_values(self, run: RunSpec) -> dict[str, float]:
        out: dict[str, float] = {}
        for f, p in self.config.paper.get(run.case, {}).items():
            out[f"{f}_dr_pct"] = p.dr_pct
            out[f"{f}_cr_pct"] = p.cr_pct
        return out

    def checks(self, results: list[RunResult]) -> list[Check]:
        """The paper's claims on the paper's controllers; each negative control's own checks
        (the claim its broken equation must fail, stated so that it passes when it does)."""
        c = self.config.checks
        ctrl = self.config.controllers
        paper = [r for r in results if not ctrl[r.spec.controller].negative_control]
        out = [below_max_check(paper, self.followers, c.max_pct),
               *invariance_checks(paper, self.followers, c.invariant_pairs,
                                  self._paper_controllers(), c.invariance_tol_pct),
               *speed_limit_checks(paper, self.followers, self._v_max)]
        ran = {r.spec.controller for r in results}
        for k in self._paper_controllers():
            if k in ran:
                out.append(guard_check(paper, self.followers, k, c.max_guard_ticks))
            if k in ran and c.settle_order:
                out.append(settle_order_check(paper, self.followers, k, c.settle_order))
        lag = dr_lag_check(paper, self.followers, self.config.paper)
        if lag is not None:
            out.append(lag)
        for k, spec in ctrl.items():
            if spec.negative_control and k in ran:
                out.append(negative_speed_check(results, self.followers, k, self._v_max))
        links = {f: (self.setup.link(self.leader, f).update_s,
                     self.setup.link(self.leader, f).update_std_s) for f in self.followers}
        held = hold_check(results, self.followers, links, self.setup.period_s)
        return out if held is None else [*out, held]

    def _v_max(self, case: str) -> float:
        return self.tunings[self.cases[case].tuning].v_max_m_s

    def plots(self, data: list[RunData], folder: Path) -> list[Path]:
        return [*path_plots(data, folder, self.leader), dr_cr_plot(data, folder, self.followers)]
