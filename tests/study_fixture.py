"""A minimal study for runner tests: a leader driving straight and a follower that steers its
speed from the leader's x as delivered by the bus. Every agent records what it received."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from hil.schema import Section
from hil.studies.base import AgentLogic, Check, RunData, RunResult, RunSpec, Setup, Study
from sim_backends.base import World
from sim_backends.diffdrive import DiffDrive, geometry_for_model

RECEIVED: list[dict[str, Any]] = []


class Leader(AgentLogic):
    command_keys = ("wheel_left_rad_s", "wheel_right_rad_s")

    def __init__(self, name: str, speed_rad_s: float) -> None:
        super().__init__(name, (name,))
        self.speed = speed_rad_s

    def command(self, t_s, states, aux):
        return {"wheel_left_rad_s": self.speed, "wheel_right_rad_s": self.speed}


class Follower(AgentLogic):
    command_keys = ("wheel_left_rad_s", "wheel_right_rad_s")

    def __init__(self, name: str, leader: str, gain: float, slow: tuple[float, float] = (0, 0),
                 ) -> None:
        super().__init__(name, (name, leader))
        self.leader, self.gain = leader, gain
        self.slow_from_s, self.slow_s = slow

    def command(self, t_s, states, aux):
        if self.slow_s and self.slow_from_s - 1e-9 <= t_s < self.slow_from_s + 0.05:
            time.sleep(self.slow_s)  # a controller that overruns its tick once
        lead = states.get(self.leader)
        RECEIVED.append({"t_s": t_s, "robot": self.robot,
                         "leader_tick": None if lead is None else lead["tick"],
                         "leader_x_m": None if lead is None else lead["x_m"]})
        err = 0.0 if lead is None else lead["x_m"] - states[self.robot]["x_m"] - 0.1
        w = self.gain * err
        return {"wheel_left_rad_s": w, "wheel_right_rad_s": w, "err_m": err}


class FollowSection(Section):
    gain: float
    speed_rad_s: float = 1.0
    controllers: list[str] = ["P"]
    #: The follower's controller takes ``slow_s`` [s] once, at ``slow_from_s`` [s].
    slow_from_s: float = 0.0
    slow_s: float = 0.0


class FollowConfig(Section):
    follow: FollowSection


class FollowStudy(Study[FollowConfig]):
    name = "follow_fixture"
    Config = FollowConfig

    def configure(self, config: FollowConfig, setup: Setup) -> None:
        super().configure(config, setup)
        self.gain = config.follow.gain
        self.speed = config.follow.speed_rad_s
        self.controllers = config.follow.controllers
        self.slow = (config.follow.slow_from_s, config.follow.slow_s)
        self.robots = dict(setup.robots)

    def runs(self):
        return [RunSpec("C1", c) for c in self.controllers]

    def build_world(self, run, rng: np.random.Generator) -> World:
        world = World()
        for name, spec in self.robots.items():
            world.add(name, DiffDrive(geometry_for_model(spec.model), spec.initial["x_m"],
                                      spec.initial.get("y_m", 0.0), 0.0))
        return world

    def agents(self, run):
        return [Leader("L", self.speed), Follower("F", "L", self.gain, self.slow)]

    def metrics(self, data: RunData):
        f = data.states["F"]
        lx = data.states["L"]["x_m"]
        return {"final_gap_m": float(lx[-1] - f["x_m"][-1]), "ticks": float(len(f["t"]))}

    def paper_values(self, run):
        return {"final_gap_m": 0.1}

    def checks(self, results: list[RunResult]):
        return [Check("ran", bool(results), f"{len(results)} runs")]
