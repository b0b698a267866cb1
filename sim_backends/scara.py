"""Horizontal 2-link SCARA plant (paper P3): M(q)q̈ + C(q, q̇)q̇ + F_v q̇ + F_c sgn(q̇) = τ.

Rigid-body dynamics of waist (joint 1) and elbow (joint 2) in the horizontal plane (no gravity
term), viscous and Coulomb friction, actuator saturation and mechanical end stops, integrated with
fixed-step RK4 sub-steps (``max_substep_s``) inside each control period.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from sim_backends.base import Plant


@dataclass(frozen=True)
class ScaraParams:
    """Physical parameters of a small direct-drive SCARA (ours, the paper gives none).

    Values are those of a desktop SCARA of the paper's size class (350 mm + 250 mm reach, a few kg
    of moving mass) with direct-drive DC motors (the paper removed the gearboxes), so the rotor
    inertias are added on the joint axes and friction is felt directly at the joint.
    """

    l1_m: float = 0.35            #: link 1 length (waist axis → elbow axis)
    l2_m: float = 0.25            #: link 2 length (elbow axis → tool)
    lc1_m: float = 0.175          #: link 1 centre of mass from the waist axis
    lc2_m: float = 0.12           #: link 2 centre of mass from the elbow axis
    m1_kg: float = 4.0            #: link 1 mass (includes the elbow motor housing)
    m2_kg: float = 2.0            #: link 2 mass (includes roll/Z axes hardware)
    i1_kg_m2: float = 0.0408      #: link 1 inertia about its centre of mass (≈ m1·l1²/12)
    i2_kg_m2: float = 0.0104      #: link 2 inertia about its centre of mass (≈ m2·l2²/12)
    jm1_kg_m2: float = 0.05       #: rotor inertia of the joint-1 direct-drive motor
    jm2_kg_m2: float = 0.02       #: rotor inertia of the joint-2 direct-drive motor
    fv1_nm_s_rad: float = 0.8     #: viscous friction joint 1
    fv2_nm_s_rad: float = 0.4     #: viscous friction joint 2
    fc1_nm: float = 0.6           #: Coulomb friction joint 1
    fc2_nm: float = 0.3           #: Coulomb friction joint 2
    tau_max1_nm: float = 15.0     #: actuator saturation joint 1 (peak torque)
    tau_max2_nm: float = 8.0      #: actuator saturation joint 2 (peak torque)
    q_limit_rad: float = math.radians(135.0)   #: joint range ±135° (270° as in the paper)
    #: mechanical end stop beyond the limit switch (the arm hits it inelastically)
    stop_margin_rad: float = math.radians(5.0)
    #: velocity scale of the smoothed sign(q̇) of Coulomb friction: tanh(q̇ / v_eps)
    coulomb_eps_rad_s: float = 0.01
    #: largest RK4 sub-step; the friction slope F_c/v_eps over M22 (~1 ms time constant) needs it
    max_substep_s: float = 0.0005

    @classmethod
    def from_options(cls, options: dict[str, Any]) -> ScaraParams:
        """Parameters with ``options`` (same field names) overriding the defaults."""
        known = set(cls.__dataclass_fields__)
        bad = sorted(set(options) - known)
        if bad:
            raise KeyError(f"unknown SCARA parameter(s) {', '.join(bad)}")
        return replace(cls(), **{k: float(v) for k, v in options.items()})

    @property
    def tau_max_nm(self) -> np.ndarray:
        return np.array([self.tau_max1_nm, self.tau_max2_nm])


class ScaraPlant(Plant):
    """The arm's joint state ``q`` [rad], ``dq`` [rad/s] under saturated joint torques [N·m]."""

    def __init__(self, params: ScaraParams | None = None, *, q1_rad: float = 0.0,
                 q2_rad: float = 0.0, dq1_rad_s: float = 0.0, dq2_rad_s: float = 0.0) -> None:
        self.params = params or ScaraParams()
        self.x = np.array([q1_rad, q2_rad, dq1_rad_s, dq2_rad_s], dtype=float)
        self.tau_nm = np.zeros(2)
        self.t_s = 0.0
        self.stop_hits = 0  #: how many times a joint hit its mechanical end stop
        self._tau1 = self._tau2 = 0.0

    # command -----------------------------------------------------------------------------
    def set_torques(self, tau1_nm: float, tau2_nm: float) -> tuple[float, float]:
        """Command joint torques [N·m]; return what the saturated actuators deliver."""
        lim = self.params.tau_max_nm
        tau = np.clip(np.array([tau1_nm, tau2_nm], dtype=float), -lim, lim)
        self.tau_nm = tau
        return float(tau[0]), float(tau[1])

    def set_torque(self, axis: int, tau_nm: float) -> float:
        """Command one joint (0 = waist, 1 = elbow); return the saturated torque."""
        lim = float(self.params.tau_max_nm[axis])
        self.tau_nm = self.tau_nm.copy()
        self.tau_nm[axis] = min(lim, max(-lim, float(tau_nm)))
        return float(self.tau_nm[axis])

    # model -------------------------------------------------------------------------------
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        p = self.params
        c2 = math.cos(q[1])
        m22 = p.i2_kg_m2 + p.m2_kg * p.lc2_m ** 2
        m12 = m22 + p.m2_kg * p.l1_m * p.lc2_m * c2
        m11 = (p.i1_kg_m2 + p.m1_kg * p.lc1_m ** 2 + p.jm1_kg_m2 + p.i2_kg_m2
               + p.m2_kg * (p.l1_m ** 2 + p.lc2_m ** 2 + 2 * p.l1_m * p.lc2_m * c2))
        return np.array([[m11, m12], [m12, m22 + p.jm2_kg_m2]])

    def bias_nm(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """C(q, q̇)q̇ + F_v q̇ + F_c sgn(q̇) (smoothed sign)."""
        p = self.params
        h = p.m2_kg * p.l1_m * p.lc2_m * math.sin(q[1])
        coriolis = np.array([-h * dq[1] * (2 * dq[0] + dq[1]), h * dq[0] ** 2])
        fv = np.array([p.fv1_nm_s_rad, p.fv2_nm_s_rad])
        fc = np.array([p.fc1_nm, p.fc2_nm])
        return coriolis + fv * dq + fc * np.tanh(dq / p.coulomb_eps_rad_s)

    def inverse_dynamics_nm(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """τ needed for (q, q̇, q̈) — for tests and for checking an identified feed-forward."""
        return self.mass_matrix(q) @ ddq + self.bias_nm(q, dq)

    def _deriv_fn(self) -> Callable[[float, float, float, float], tuple[float, float]]:
        """q̈(q, q̇) from M(q)q̈ = τ − bias under the step's torques, the 2×2 inverse in closed
        form: scalar code, the constant leading terms of each sum added once per step, in the
        order the sum adds them (the same floating-point results as summing them per call)."""
        p = self.params
        a = p.m2_kg * p.l1_m * p.lc2_m
        m22_0 = p.i2_kg_m2 + p.m2_kg * p.lc2_m ** 2
        m11_0 = (p.i1_kg_m2 + p.m1_kg * p.lc1_m ** 2 + p.jm1_kg_m2 + p.i2_kg_m2
                 + p.m2_kg * (p.l1_m ** 2 + p.lc2_m ** 2))
        a2, m22 = 2 * a, m22_0 + p.jm2_kg_m2
        fv1, fv2, fc1, fc2 = p.fv1_nm_s_rad, p.fv2_nm_s_rad, p.fc1_nm, p.fc2_nm
        eps, tau1, tau2 = p.coulomb_eps_rad_s, self._tau1, self._tau2
        cos, sin, tanh = math.cos, math.sin, math.tanh

        def deriv(q1: float, q2: float, w1: float, w2: float) -> tuple[float, float]:
            c2 = cos(q2)
            m12 = m22_0 + a * c2
            m11 = m11_0 + a2 * c2
            h = a * sin(q2)
            r1 = tau1 + h * w2 * (2 * w1 + w2) - fv1 * w1 - fc1 * tanh(w1 / eps)
            r2 = tau2 - h * w1 * w1 - fv2 * w2 - fc2 * tanh(w2 / eps)
            det = m11 * m22 - m12 * m12
            return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det
        return deriv

    def step(self, dt_s: float) -> None:
        n = max(1, math.ceil(dt_s / self.params.max_substep_s - 1e-9))
        h = dt_s / n
        q1, q2, w1, w2 = (float(v) for v in self.x)
        self._tau1, self._tau2 = float(self.tau_nm[0]), float(self.tau_nm[1])
        stop = self.params.q_limit_rad + self.params.stop_margin_rad
        f = self._deriv_fn()
        hh, h6 = 0.5 * h, h / 6.0
        for _ in range(n):
            a1, b1 = f(q1, q2, w1, w2)
            a2, b2 = f(q1 + hh * w1, q2 + hh * w2, w1 + hh * a1, w2 + hh * b1)
            v1, v2 = w1 + hh * a1, w2 + hh * b1
            a3, b3 = f(q1 + hh * v1, q2 + hh * v2, w1 + hh * a2, w2 + hh * b2)
            u1, u2 = w1 + hh * a2, w2 + hh * b2
            a4, b4 = f(q1 + h * u1, q2 + h * u2, w1 + h * a3, w2 + h * b3)
            y1, y2 = w1 + h * a3, w2 + h * b3
            q1 += h6 * (w1 + 2 * v1 + 2 * u1 + y1)
            q2 += h6 * (w2 + 2 * v2 + 2 * u2 + y2)
            w1 += h6 * (a1 + 2 * a2 + 2 * a3 + a4)
            w2 += h6 * (b1 + 2 * b2 + 2 * b3 + b4)
            if abs(q1) > stop:  # inelastic mechanical end stops
                q1, w1 = math.copysign(stop, q1), 0.0
                self.stop_hits += 1
            if abs(q2) > stop:
                q2, w2 = math.copysign(stop, q2), 0.0
                self.stop_hits += 1
        self.x = np.array([q1, q2, w1, w2])
        self.t_s += dt_s

    def truth(self) -> dict[str, float]:
        q1, q2, dq1, dq2 = (float(v) for v in self.x)
        return {"q1_rad": q1, "q2_rad": q2, "dq1_rad_s": dq1, "dq2_rad_s": dq2,
                "tau1_nm": float(self.tau_nm[0]), "tau2_nm": float(self.tau_nm[1])}
