"""Paper P4's vehicle (thesis §3.2): turns toward the commanded heading on a circle of minimum
radius r_limit, changing speed by k per degree turned; once on heading it ramps its speed.

The thesis gives the model only in words and eqs. 1–2 (V = ω r_limit ≈ (γ/dt) r_limit, γ' = k γ).
Choices (documented, all constructor options):
- per step dt the vehicle can turn at most γ_max = V_turn dt / r_limit [rad], with
  V_turn = max(V, min_turn_speed_m_s) so a vehicle at rest can still start turning;
- while turning, the speed moves toward the commanded speed by k·(degrees turned) (γ' = k γ);
- once within γ_max of the commanded heading it snaps onto it for the rest of the step (it
  "leaves the circle") and keeps ramping the speed by k·γ_max per step (the degrees it *could*
  have turned) until it matches the command;
- a commanded speed below ``stop_speed_m_s`` keeps the heading and only ramps the speed;
- position: exact arc of the turned part (radius r_limit) then a straight segment, both at the
  mean of the speeds at the start and end of the step.
Deterministic: no noise.
"""

from __future__ import annotations

import math

from sim_backends.base import Plant


def wrap_rad(a: float) -> float:
    """Angle wrapped to (−π, π]."""
    w = math.remainder(a, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


class Vehicle(Plant):
    """A planar turn-rate-limited vehicle; command (V_x, V_y) held over each step."""

    def __init__(self, x_m: float = 0.0, y_m: float = 0.0, vx_m_s: float = 0.0,
                 vy_m_s: float = 0.0, heading_rad: float | None = None, *,
                 r_limit_m: float = 20.0, k_m_s_per_deg: float = 0.05,
                 min_turn_speed_m_s: float = 1.0, stop_speed_m_s: float = 1e-6) -> None:
        for name, val in (("r_limit_m", r_limit_m), ("k_m_s_per_deg", k_m_s_per_deg),
                          ("min_turn_speed_m_s", min_turn_speed_m_s)):
            if not (math.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be finite and > 0, got {val}")
        self.r_limit_m = float(r_limit_m)
        self.k_m_s_per_deg = float(k_m_s_per_deg)
        self.min_turn_speed_m_s = float(min_turn_speed_m_s)
        self.stop_speed_m_s = float(stop_speed_m_s)
        self.x_m = float(x_m)
        self.y_m = float(y_m)
        self.speed_m_s = math.hypot(vx_m_s, vy_m_s)
        if heading_rad is None:
            heading_rad = math.atan2(vy_m_s, vx_m_s) if self.speed_m_s > 0 else 0.0
        self.heading_rad = wrap_rad(float(heading_rad))
        self.cmd_vx_m_s = self.speed_m_s * math.cos(self.heading_rad)
        self.cmd_vy_m_s = self.speed_m_s * math.sin(self.heading_rad)
        self.t_s = 0.0
        self.last_turn_rad = 0.0

    def set_command(self, vx_m_s: float, vy_m_s: float) -> None:
        """Hold the commanded velocity (V_x, V_y) [m/s] until the next command."""
        if not (math.isfinite(vx_m_s) and math.isfinite(vy_m_s)):
            raise ValueError(f"non-finite velocity command ({vx_m_s}, {vy_m_s})")
        self.cmd_vx_m_s = float(vx_m_s)
        self.cmd_vy_m_s = float(vy_m_s)

    def max_turn_rad(self, dt_s: float) -> float:
        """γ_max for this step: eq. 1, γ = V dt / r_limit."""
        return max(self.speed_m_s, self.min_turn_speed_m_s) * dt_s / self.r_limit_m

    def step(self, dt_s: float) -> None:
        if dt_s <= 0:
            return
        v_des = math.hypot(self.cmd_vx_m_s, self.cmd_vy_m_s)
        v0 = self.speed_m_s
        gamma_max = self.max_turn_rad(dt_s)
        if v_des > self.stop_speed_m_s:
            delta = wrap_rad(math.atan2(self.cmd_vy_m_s, self.cmd_vx_m_s) - self.heading_rad)
        else:
            delta = 0.0
        turn = math.copysign(min(abs(delta), gamma_max), delta)
        on_circle = abs(delta) > gamma_max
        # γ' = k γ: while turning the degrees turned; on heading the degrees it could turn
        dv_max = self.k_m_s_per_deg * math.degrees(abs(turn) if on_circle else gamma_max)
        v1 = v0 + max(-dv_max, min(dv_max, v_des - v0))
        v_mean = 0.5 * (v0 + v1)
        # time on the arc: the turned fraction of the step's turning capacity
        t_arc = dt_s * abs(turn) / gamma_max if gamma_max > 0 else 0.0
        th0 = self.heading_rad
        if abs(turn) > 1e-12:
            r = v_mean * t_arc / abs(turn)  # arc length / angle (= r_limit at constant speed)
            s = math.copysign(1.0, turn)
            self.x_m += s * r * (math.sin(th0 + turn) - math.sin(th0))
            self.y_m += -s * r * (math.cos(th0 + turn) - math.cos(th0))
        else:
            t_arc = 0.0
        th1 = wrap_rad(th0 + turn)
        t_line = dt_s - t_arc
        self.x_m += v_mean * t_line * math.cos(th1)
        self.y_m += v_mean * t_line * math.sin(th1)
        self.heading_rad = th1
        self.speed_m_s = v1
        self.last_turn_rad = turn
        self.t_s += dt_s

    def velocity_m_s(self) -> tuple[float, float]:
        return (self.speed_m_s * math.cos(self.heading_rad),
                self.speed_m_s * math.sin(self.heading_rad))

    def truth(self) -> dict[str, float]:
        vx, vy = self.velocity_m_s()
        return {"x_m": self.x_m, "y_m": self.y_m, "vx_m_s": vx, "vy_m_s": vy,
                "speed_m_s": self.speed_m_s, "heading_rad": self.heading_rad}
