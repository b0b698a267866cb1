"""The example study's sections: every key with its type, unit, range, default and doc line.

``hil docs`` turns these models into the experiment-file reference; errors in a file come back
as ``file:line: field: message`` without a line of validation code here.
"""

from __future__ import annotations

from typing import Literal

from pydantic import ValidationInfo, field_validator

from hil.schema import Field, Section
from hil.studies.base import RobotSection, setup_of


class ExampleRobot(RobotSection):
    """``robots.<name>``: an e-puck starting on the x axis."""

    model: Literal["epuck1", "epuck2", "p1_paper"] = Field(
        description="e-puck geometry (sim_backends/diffdrive.py)")


Controller = Literal["proportional", "none"]


class Follow(Section):
    """``follow``: the follower's law and who leads."""

    leader: str = Field("L", description="the robot being followed")
    gap_m: float = Field(0.1, gt=0, description="the gap kept behind the leader [m]")
    gain_rad_s_per_m: float = Field(50.0, gt=0, description="wheel speed per metre of gap "
                                    "error [rad/s/m]")
    leader_speed_rad_s: float = Field(2.0, description="the leader's wheel speed [rad/s]")
    controllers: list[Controller] = Field(
        default_factory=lambda: list[Controller](["proportional"]),
        description="'proportional', and 'none' (the follower stands still): the negative "
                    "control that the convergence check must fail")

    @field_validator("leader")
    @classmethod
    def _known(cls, value: str, info: ValidationInfo) -> str:
        robots = setup_of(info).robots
        if value not in robots:
            raise ValueError(f"'{value}' is not a robot of the file ({', '.join(robots)})")
        return value


class Checks(Section):
    """``checks``: what counts as following."""

    converged_gap_error_m: float = Field(0.01, gt=0, description="the final gap error below "
                                         "which the follower is said to follow [m]")


class ExampleConfig(Section):
    """The example study's top-level sections."""

    follow: Follow = Field(default_factory=Follow, description="the follower's law")
    checks: Checks = Field(default_factory=Checks, description="the claims' tolerances")
