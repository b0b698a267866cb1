"""``study: crawl_race``: every crawler drives to a finish line at x = finish_m."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from hil.schema import Field, Section
from hil.studies.base import AgentLogic, Check, RunData, RunResult, RunSpec, State, Study
from hil_lab_plugin.robot import CrawlerPlant
from sim_backends.base import World


class Race(Section):
    finish_m: float = Field(1.0, description="the finish line [m]")
    gain_per_s: float = Field(2.0, gt=0, description="speed per metre to go [1/s]")


class RaceConfig(Section):
    race: Race = Field(default_factory=Race, description="the race")


class Crawl(AgentLogic):
    command_keys = ("speed_m_s",)

    def __init__(self, robot: str, finish_m: float, gain: float) -> None:
        super().__init__(robot, (robot,))
        self.finish_m, self.gain = finish_m, gain

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        return {"speed_m_s": self.gain * (self.finish_m - states[self.robot]["x_m"])}


class CrawlRace(Study[RaceConfig]):
    name = "crawl_race"
    Config = RaceConfig

    def runs(self) -> list[RunSpec]:
        return [RunSpec("race", "proportional")]

    def build_world(self, run: RunSpec, rng: np.random.Generator) -> World:
        world = World()
        for name, spec in self.setup.robots.items():
            world.add(name, CrawlerPlant(spec.initial["x_m"]))
        return world

    def agents(self, run: RunSpec) -> list[AgentLogic]:
        r = self.config.race
        return [Crawl(name, r.finish_m, r.gain_per_s) for name in self.setup.robots]

    def metrics(self, data: RunData) -> dict[str, float]:
        return {f"{n}_final_x_m": float(s["x_m"][-1]) for n, s in data.states.items()}

    def paper_values(self, run: RunSpec) -> dict[str, float]:
        return {}

    def checks(self, results: list[RunResult]) -> list[Check]:
        finish = self.config.race.finish_m
        return [Check(f"{k} reached the line", abs(v - finish) < 0.05, f"{v:.3f} m")
                for r in results for k, v in r.metrics.items()]
