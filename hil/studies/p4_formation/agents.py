"""The P4 formation agents: the leader on its case's path, followers under the fuzzy controller.

- the leader follows its case's path — linear: constant velocity (eqs. 33–34); sine:
  L_x = b t + L_x(0), L_y = (a/ω) sin ωt + L_y(0) (eqs. 35–37) — by commanding its vehicle the
  chord velocity to the path point one period ahead;
- a follower subscribes to its own state and the leader's. The leader's samples arrive as the
  bus link delivers them (``bus.links.default.update_s`` = the thesis' Δt, held in between).
  With ``recompute: on_update`` the follower recomputes its command only when a new leader
  sample (a new leader tick) arrives and holds it otherwise; ``every_tick`` recomputes each
  period from the held sample. The received leader tick is recorded as ``leader_tick``, the
  leader data the command used as ``leader_x_m`` … ``leader_heading_rad``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from hil.control.formation_p4 import FormationFIS, formation_command
from hil.studies.base import AgentLogic, State

VELOCITY = ("vx_cmd_m_s", "vy_cmd_m_s")


@dataclass(frozen=True)
class LeaderMotion:
    """The leader's path P(t) from its start [m] (linear: velocity; sine: b, a, ω)."""

    kind: str
    x0_m: float
    y0_m: float
    vx_m_s: float = 0.0        # linear
    vy_m_s: float = 0.0
    b_m_s: float = 0.0         # sine
    a_m_s: float = 0.0
    omega_rad_s: float = 0.0

    def velocity_m_s(self, t_s: float) -> tuple[float, float]:
        if self.kind == "linear":
            return self.vx_m_s, self.vy_m_s
        return self.b_m_s, self.a_m_s * math.cos(self.omega_rad_s * t_s)

    def position_m(self, t_s: float) -> tuple[float, float]:
        if self.kind == "linear":
            return self.x0_m + self.vx_m_s * t_s, self.y0_m + self.vy_m_s * t_s
        return (self.x0_m + self.b_m_s * t_s,
                self.y0_m + self.a_m_s / self.omega_rad_s * math.sin(self.omega_rad_s * t_s))


class LeaderAgent(AgentLogic):
    """The leader: follows its case's path P(t) (eqs. 33-36).

    It commands the chord velocity (P(t + T) − p)/T from its own position p to where the path
    is one period T later — on the path this is the secant of P, so a held command over the
    period neither lags the sine (as holding Ṗ(t) would, ≈ 10 m over a run) nor drifts.
    """

    command_keys = VELOCITY

    def __init__(self, robot: str, motion: LeaderMotion, period_s: float) -> None:
        super().__init__(robot, (robot,))
        self.motion, self.period_s = motion, period_s

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        own = states.get(self.robot)
        nx, ny = self.motion.position_m(t_s + self.period_s)
        if own is None or "x_m" not in own:
            vx, vy = self.motion.velocity_m_s(t_s)
        else:
            vx = (nx - float(own["x_m"])) / self.period_s
            vy = (ny - float(own["y_m"])) / self.period_s
        return {"vx_cmd_m_s": vx, "vy_cmd_m_s": vy}


class FollowerAgent(AgentLogic):
    """A follower: DR/CR/Velocity FIS from its own state and the leader's delivered sample."""

    command_keys = VELOCITY

    def __init__(self, robot: str, leader: str, fis: FormationFIS, recompute: str,
                 guard: bool, velocity_fis: bool = True) -> None:
        super().__init__(robot, (robot, leader))
        self.leader, self.fis, self.recompute, self.guard = leader, fis, recompute, guard
        self.velocity_fis = velocity_fis
        self.last_leader_tick: float | None = None
        self.held: dict[str, float] | None = None

    @staticmethod
    def leader_data(t_s: float, lead: State) -> dict[str, float]:
        """The leader quantities the command is computed from, recorded with it (the check
        that they stay the delivered sample's between updates reads them)."""
        return {"leader_x_m": float(lead["x_m"]), "leader_y_m": float(lead["y_m"]),
                "leader_vx_m_s": float(lead["vx_m_s"]), "leader_vy_m_s": float(lead["vy_m_s"]),
                "leader_heading_rad": float(lead.get("heading_rad", 0.0))}

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        own = states[self.robot]
        lead = states.get(self.leader)
        if lead is None:  # nothing delivered yet: keep the current velocity
            return {"vx_cmd_m_s": float(own["vx_m_s"]), "vy_cmd_m_s": float(own["vy_m_s"]),
                    "leader_tick": -1.0, "updated": 0.0}
        tick = float(lead.get("tick", -1))
        fresh = tick != self.last_leader_tick
        if self.held is None or fresh or self.recompute == "every_tick":
            used = self.leader_data(t_s, lead)
            c = formation_command(self.fis, (float(own["x_m"]), float(own["y_m"])),
                                  (used["leader_x_m"], used["leader_y_m"]),
                                  (used["leader_vx_m_s"], used["leader_vy_m_s"]),
                                  used["leader_heading_rad"], guard=self.guard,
                                  velocity_fis=self.velocity_fis)
            self.held = {"vx_cmd_m_s": c.vx_m_s, "vy_cmd_m_s": c.vy_m_s, "e_dr_m": c.e_dr_m,
                         "e_cr_m": c.e_cr_m, "v_fdr_m_s": c.v_fdr_m_s,
                         "v_fcr_m_s": c.v_fcr_m_s, "v_fcr_lim_m_s": c.v_fcr_limited_m_s,
                         "guard_scale": c.guard_scale, **used}
        self.last_leader_tick = tick
        return dict(self.held, leader_tick=tick, updated=1.0 if fresh else 0.0)
