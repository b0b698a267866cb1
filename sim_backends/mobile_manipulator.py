"""Mobile manipulator of paper P5: unicycle platform with De la Cruz-Carelli dynamics + 3-DOF arm.

Also the virtual leader of a containment formation: a point that follows a reference exactly.

Platform (De la Cruz & Carelli 2006, eq. 3 of P5): wheel-centroid (x, y), heading ψ, forward
speed u [m/s] and turn rate ω [rad/s] driven by the robot's own velocity commands (u_ref, ω_ref):
    u̇ = (θ3/θ1) ω² − (θ4/θ1) u + u_ref/θ1,   ω̇ = −(θ5/θ2) u ω − (θ6/θ2) ω + ω_ref/θ2,
    ẋ = u cos ψ,  ẏ = u sin ψ,  ψ̇ = ω.
Arm: joint angles q1 (about z), q2, q3 (elevation) follow commanded joint rates exactly (P5
neglects the arm's dynamics), clamped to ``max_joint_rate_rad_s``. Effector (P5 §3.1):
    h = [x + a cos ψ + cos(q1+ψ) R, y + a sin ψ + sin(q1+ψ) R, l1 + l2 sin q2 + l3 sin(q2+q3)],
    R = l2 cos q2 + l3 cos(q2+q3).
Integration: classical RK4 over ``substeps`` equal sub-steps per period (deterministic).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from sim_backends.base import Plant


@dataclass(frozen=True)
class ManipulatorGeometry:
    """Arm base offset a, base height l1, links l2, l3 [m] (P5 §5: 0.2, 0.383, 0.233, 0.203)."""

    a_m: float = 0.2
    l1_m: float = 0.383
    l2_m: float = 0.233
    l3_m: float = 0.203


#: Identified Pioneer 3-DX parameters (Martins et al. 2008, the De la Cruz-Carelli model's
#: values for a Pioneer 3-DX with laser; P5 only says "chosen for a unicycle robot, according
#: to (De la Cruz, 2006)" and lists none): θ1 [s], θ2 [s], θ3 [s/m], θ4 [1], θ5 [s/m], θ6 [1].
PIONEER_3DX_THETA = (0.2604, 0.2509, -0.000499, 0.9965, 0.00263, 1.0768)


@dataclass(frozen=True)
class PlatformLimits:
    """Pioneer 3-DX datasheet limits of the velocity commands (P5 §5)."""

    max_u_m_s: float = 1.2
    max_w_rad_s: float = 5.24
    max_joint_rate_rad_s: float = 2.0


def effector_m(x_m: float, y_m: float, psi_rad: float, q: Sequence[float],
               g: ManipulatorGeometry) -> np.ndarray:
    """The effector position h [m; world frame]."""
    q1, q2, q3 = q
    reach = g.l2_m * math.cos(q2) + g.l3_m * math.cos(q2 + q3)
    return np.array([x_m + g.a_m * math.cos(psi_rad) + math.cos(q1 + psi_rad) * reach,
                     y_m + g.a_m * math.sin(psi_rad) + math.sin(q1 + psi_rad) * reach,
                     g.l1_m + g.l2_m * math.sin(q2) + g.l3_m * math.sin(q2 + q3)])


class MobileManipulator(Plant):
    """State (x, y, ψ, u, ω, q1, q2, q3); commands (u_ref, ω_ref, q̇1, q̇2, q̇3)."""

    def __init__(self, geometry: ManipulatorGeometry = ManipulatorGeometry(),
                 theta: Sequence[float] = PIONEER_3DX_THETA,
                 limits: PlatformLimits = PlatformLimits(), *, x_m: float = 0.0,
                 y_m: float = 0.0, psi_rad: float = 0.0,
                 q_rad: Sequence[float] = (0.0, 0.0, 0.0), substeps: int = 10) -> None:
        if len(theta) != 6 or theta[0] <= 0 or theta[1] <= 0:
            raise ValueError("theta needs 6 values with θ1, θ2 > 0")
        self.geometry, self.theta, self.limits = geometry, tuple(float(v) for v in theta), limits
        self.substeps = max(1, int(substeps))
        # x, y, ψ, u, ω, q1, q2, q3
        self.s = np.array([x_m, y_m, psi_rad, 0.0, 0.0, *q_rad], dtype=float)
        self.cmd = np.zeros(5)

    def set_command(self, u_m_s: float, w_rad_s: float,
                    q_rates_rad_s: Sequence[float]) -> tuple[float, float, tuple[float, ...]]:
        """Clamp to the limits and hold until the next command; returns what was applied."""
        lim = self.limits
        u = max(-lim.max_u_m_s, min(lim.max_u_m_s, float(u_m_s)))
        w = max(-lim.max_w_rad_s, min(lim.max_w_rad_s, float(w_rad_s)))
        r = lim.max_joint_rate_rad_s
        rates = tuple(max(-r, min(r, float(v))) for v in q_rates_rad_s)
        self.cmd = np.array([u, w, *rates])
        return u, w, rates

    def _deriv(self, s: np.ndarray) -> np.ndarray:
        t1, t2, t3, t4, t5, t6 = self.theta
        _, _, psi, u, w = s[:5]
        ur, wr = self.cmd[0], self.cmd[1]
        return np.array([u * math.cos(psi), u * math.sin(psi), w,
                         (t3 / t1) * w * w - (t4 / t1) * u + ur / t1,
                         -(t5 / t2) * u * w - (t6 / t2) * w + wr / t2,
                         self.cmd[2], self.cmd[3], self.cmd[4]])

    def step(self, dt_s: float) -> None:
        h = dt_s / self.substeps
        s = self.s
        for _ in range(self.substeps):
            k1 = self._deriv(s)
            k2 = self._deriv(s + 0.5 * h * k1)
            k3 = self._deriv(s + 0.5 * h * k2)
            k4 = self._deriv(s + h * k3)
            s = s + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        s[2] = math.atan2(math.sin(s[2]), math.cos(s[2]))
        self.s = s

    def effector_velocity_m_s(self) -> np.ndarray:
        """ḣ = J(q)[u, ω, q̇] with the actual u, ω and the applied joint rates."""
        g = self.geometry
        x, y, psi, u, w, q1, q2, q3 = self.s
        reach = g.l2_m * math.cos(q2) + g.l3_m * math.cos(q2 + q3)
        dreach2 = -g.l2_m * math.sin(q2) - g.l3_m * math.sin(q2 + q3)
        dreach3 = -g.l3_m * math.sin(q2 + q3)
        c, s_ = math.cos(q1 + psi), math.sin(q1 + psi)
        dq1, dq2, dq3 = self.cmd[2:]
        turn = w + dq1
        dr = dreach2 * dq2 + dreach3 * dq3
        return np.array([u * math.cos(psi) - g.a_m * math.sin(psi) * w - s_ * reach * turn
                         + c * dr,
                         u * math.sin(psi) + g.a_m * math.cos(psi) * w + c * reach * turn
                         + s_ * dr,
                         (g.l2_m * math.cos(q2) + g.l3_m * math.cos(q2 + q3)) * dq2
                         + g.l3_m * math.cos(q2 + q3) * dq3])

    def truth(self) -> dict[str, float]:
        x, y, psi, u, w, q1, q2, q3 = (float(v) for v in self.s)
        h = effector_m(x, y, psi, (q1, q2, q3), self.geometry)
        hv = self.effector_velocity_m_s()
        return {"x_m": x, "y_m": y, "theta_rad": psi, "u_m_s": u, "w_rad_s": w,
                "q1_rad": q1, "q2_rad": q2, "q3_rad": q3,
                "hx_m": float(h[0]), "hy_m": float(h[1]), "hz_m": float(h[2]),
                "hvx_m_s": float(hv[0]), "hvy_m_s": float(hv[1]), "hvz_m_s": float(hv[2])}


Reference = Callable[[float], tuple[Sequence[float], Sequence[float]]]


class VirtualLeader(Plant):
    """A virtual leader: its point is ``reference(t) + offset`` exactly, stepped by the world.

    ``reference(t)`` returns (position [m], velocity [m/s]) in 3-D. It is not actuated: a device
    on it ignores commands. Its state uses the follower's effector keys (``hx_m`` …) so that a
    follower reads leaders and neighbours alike.
    """

    virtual = True

    def __init__(self, reference: Reference, offset_m: Sequence[float] = (0.0, 0.0, 0.0),
                 t0_s: float = 0.0) -> None:
        self.reference = reference
        self.offset = np.asarray(offset_m, dtype=float)
        self.t_s = float(t0_s)

    def step(self, dt_s: float) -> None:
        self.t_s += dt_s

    def truth(self) -> dict[str, float]:
        pos, vel = self.reference(self.t_s)
        p = np.asarray(pos, dtype=float) + self.offset
        v = np.asarray(vel, dtype=float)
        return {"x_m": float(p[0]), "y_m": float(p[1]), "theta_rad": 0.0,
                "hx_m": float(p[0]), "hy_m": float(p[1]), "hz_m": float(p[2]),
                "hvx_m_s": float(v[0]), "hvy_m_s": float(v[1]), "hvz_m_s": float(v[2])}
