"""The example study as the runner sees it: the four parts wired behind ``Study``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.studies.base import AgentLogic, Check, RunData, RunResult, RunSpec, Study
from hil.studies.example.agents import FollowerAgent, LeaderAgent, StillAgent
from hil.studies.example.config import ExampleConfig, ExampleRobot
from hil.studies.example.plots import gap_plot
from hil.studies.example.scoring import follow_checks, gap_metrics
from sim_backends.base import World
from sim_backends.diffdrive import DiffDrive, geometry_for_model


class ExampleFollow(Study[ExampleConfig]):
    """A follower keeping a gap behind a leader (the template for a paper's study)."""

    name = "example_follow"
    Config = ExampleConfig
    Robot = ExampleRobot

    def runs(self) -> list[RunSpec]:
        return [RunSpec("straight", c) for c in self.config.follow.controllers]

    def build_world(self, run: RunSpec, rng: np.random.Generator) -> World:
        world = World()
        for name, spec in self.setup.robots.items():
            init = spec.initial
            world.add(name, DiffDrive(geometry_for_model(spec.model), init["x_m"],
                                      init.get("y_m", 0.0), init.get("theta_rad", 0.0)))
        return world

    def _followers(self) -> list[str]:
        return [r for r in self.setup.robots if r != self.config.follow.leader]

    def agents(self, run: RunSpec) -> list[AgentLogic]:
        f = self.config.follow
        agents: list[AgentLogic] = [LeaderAgent(f.leader, f.leader_speed_rad_s)]
        for name in self._followers():
            radius = geometry_for_model(self.setup.robots[name].model).wheel_radius_m
            agents.append(FollowerAgent(name, f.leader, f.gap_m, f.gain_rad_s_per_m, radius)
                          if run.controller == "proportional" else StillAgent(name, (name,)))
        return agents

    def metrics(self, data: RunData) -> dict[str, float]:
        f = self.config.follow
        return gap_metrics(data, f.leader, self._followers()[0], f.gap_m)

    def paper_values(self, run: RunSpec) -> dict[str, float]:
        return {}  # no paper: nothing published to compare with

    def checks(self, results: list[RunResult]) -> list[Check]:
        return follow_checks(results, self.config.checks.converged_gap_error_m)

    def plots(self, data: list[RunData], folder: Path) -> list[Path]:
        return gap_plot(data, folder, self.config.follow.leader, self._followers()[0])
