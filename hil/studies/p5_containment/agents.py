"""P5's agents: a virtual leader (commands nothing) and a follower (containment law →
kinematic control → dynamic compensation), around the pure controllers of
``hil.control.containment_p5``.

Follower agent per tick: r_i, v_i = own effector position/velocity, neighbours' from the bus →
u_i (eq. 6, sigm or sgn) → velocity reference v_ref (``integrate``: v_ref += u_i dt, the
double integrator of Cao et al.; ``measured``: v_ref = v_i + u_i dt) → [u_c, ω_c, q̇] =
J# v_ref + null-space posture term → (u_c, ω_c) clamped to the Pioneer limits → eq. 15 with
v̇_c by backward difference → (u_ref, ω_ref) clamped → device.

Besides the device's keys the command carries diagnostics: the containment acceleration
``a*``, the velocity reference ``v*_ref``, the clamped kinematic command ``u_c``/``w_c`` and
the REQUESTS before any clamp (ours or the device's): ``u_c_req``/``w_c_req`` (J# v_ref) and
``u_req``/``w_req`` (eq. 15). The limit check reads the requests, not what the clamps let
through.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

import numpy as np

from hil.control.containment_p5 import (
    ArmGeometry,
    ContainmentParams,
    DynamicParams,
    KinematicParams,
    clamp_platform,
    containment_accel_m_s2,
    dynamic_compensation_request,
    kinematic_control,
)
from hil.studies.base import AgentLogic, State

#: The ``manipulator`` device's actuator keys (drivers/sim_manipulator.py ``apply``).
MANIPULATOR_KEYS = ("u_m_s", "w_rad_s", "q1_rate_rad_s", "q2_rate_rad_s", "q3_rate_rad_s")


class VirtualLeaderAgent(AgentLogic):
    """A virtual leader: not actuated; its plant rides on the reference (the world steps it)."""

    command_keys = ()  # its device ignores commands; ``virtual`` is a diagnostic

    def __init__(self, robot: str) -> None:
        super().__init__(robot, (robot,))

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        return {"virtual": 1.0}


def _vec(state: State, prefix: str, suffix: str) -> np.ndarray:
    return np.array([state[f"{prefix}x{suffix}"], state[f"{prefix}y{suffix}"],
                     state[f"{prefix}z{suffix}"]], dtype=float)


class FollowerAgent(AgentLogic):
    """A follower: containment law → kinematic control → dynamic compensation."""

    command_keys = MANIPULATOR_KEYS

    def __init__(self, robot: str, neighbours: tuple[str, ...], a_row: tuple[float, ...],
                 params: ContainmentParams, arm: ArmGeometry, kin: KinematicParams,
                 dyn: DynamicParams, velocity_reference: Literal["integrate", "measured"],
                 period_s: float) -> None:
        super().__init__(robot, (robot,) + neighbours)
        self.nbrs, self.a_row = neighbours, np.asarray(a_row, dtype=float)
        self.params, self.arm, self.kin, self.dyn = params, arm, kin, dyn
        self.velocity_reference, self.period_s = velocity_reference, period_s
        self.v_ref: np.ndarray | None = None
        self.vc_prev: np.ndarray | None = None
        self.last_t: float | None = None

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        dt = self.period_s if self.last_t is None or t_s <= self.last_t else t_s - self.last_t
        own = states[self.robot]
        r, v = _vec(own, "h", "_m"), _vec(own, "hv", "_m_s")
        nb = [n for n in self.nbrs if n in states]
        a = self.a_row[[self.nbrs.index(n) for n in nb]]
        acc = containment_accel_m_s2(r, v, [_vec(states[n], "h", "_m") for n in nb],
                                     [_vec(states[n], "hv", "_m_s") for n in nb], a, self.params)
        if self.velocity_reference == "measured" or self.v_ref is None:
            base = v
        else:
            base = self.v_ref
        self.v_ref = base + acc * dt
        q = (own["q1_rad"], own["q2_rad"], own["q3_rad"])
        qd = kinematic_control(own["theta_rad"], q, self.v_ref, self.arm, self.kin)
        lim_u, lim_w = self.dyn.max_u_m_s, self.dyn.max_w_rad_s
        vc = np.array(clamp_platform(float(qd[0]), float(qd[1]), lim_u, lim_w))
        vdot = np.zeros(2) if self.vc_prev is None else (vc - self.vc_prev) / dt
        self.vc_prev = vc
        req = dynamic_compensation_request(vc, vdot, (own["u_m_s"], own["w_rad_s"]), self.dyn)
        ref = clamp_platform(float(req[0]), float(req[1]), lim_u, lim_w)
        self.last_t = t_s
        return {"u_m_s": ref[0], "w_rad_s": ref[1],
                "q1_rate_rad_s": float(qd[2]), "q2_rate_rad_s": float(qd[3]),
                "q3_rate_rad_s": float(qd[4]), "u_c_m_s": float(vc[0]),
                "w_c_rad_s": float(vc[1]), "ax_m_s2": float(acc[0]), "ay_m_s2": float(acc[1]),
                "az_m_s2": float(acc[2]), "vx_ref_m_s": float(self.v_ref[0]),
                "vy_ref_m_s": float(self.v_ref[1]), "vz_ref_m_s": float(self.v_ref[2]),
                "u_c_req_m_s": float(qd[0]), "w_c_req_rad_s": float(qd[1]),
                "u_req_m_s": float(req[0]), "w_req_rad_s": float(req[1])}
