"""The example's agents: the leader drives straight, the follower closes the gap.

The control law is a pure function with units in its names; the agent only picks the inputs
out of what the bus delivered and names the outputs as the device's command keys.
"""

from __future__ import annotations

from collections.abc import Mapping

from hil.studies.base import AgentLogic, State

WHEELS = ("wheel_left_rad_s", "wheel_right_rad_s")


def follow_wheel_speed_rad_s(leader_x_m: float, leader_vx_m_s: float, own_x_m: float,
                             gap_m: float, gain_rad_s_per_m: float,
                             wheel_radius_m: float) -> float:
    """Both wheels' speed [rad/s]: the leader's speed fed forward, plus the gap error [m]
    times the gain (without the feed-forward a proportional law lags a moving leader)."""
    return leader_vx_m_s / wheel_radius_m + gain_rad_s_per_m * (leader_x_m - own_x_m - gap_m)


class LeaderAgent(AgentLogic):
    command_keys = WHEELS

    def __init__(self, robot: str, speed_rad_s: float) -> None:
        super().__init__(robot, (robot,))
        self.speed_rad_s = speed_rad_s

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        return dict.fromkeys(WHEELS, self.speed_rad_s)


class FollowerAgent(AgentLogic):
    command_keys = WHEELS

    def __init__(self, robot: str, leader: str, gap_m: float, gain_rad_s_per_m: float,
                 wheel_radius_m: float) -> None:
        super().__init__(robot, (robot, leader))
        self.leader, self.gap_m, self.gain = leader, gap_m, gain_rad_s_per_m
        self.wheel_radius_m = wheel_radius_m

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        own, lead = states[self.robot], states.get(self.leader)
        if lead is None:  # nothing delivered yet: stand still
            return {**dict.fromkeys(WHEELS, 0.0), "gap_error_m": 0.0}
        w = follow_wheel_speed_rad_s(lead["x_m"], lead.get("vx_m_s", 0.0), own["x_m"],
                                     self.gap_m, self.gain, self.wheel_radius_m)
        return {**dict.fromkeys(WHEELS, w),
                "gap_error_m": lead["x_m"] - own["x_m"] - self.gap_m}


class StillAgent(AgentLogic):
    """The negative control: a follower that never moves."""

    command_keys = WHEELS

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        return dict.fromkeys(WHEELS, 0.0)
