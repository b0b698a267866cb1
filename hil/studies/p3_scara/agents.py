"""P3's agent: θ_d(t) and the measured joint state → joint torques, under PD, FLC or ANFC.

The laws are the pure step functions of ``hil/control/scara.py``; the agent picks the joint
state out of what the bus delivered, keeps the ANFC's adaptive gain, and names the outputs as
the motion card's command keys (plus diagnostics).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from hil.control.feedforward import FeedForwardNet
from hil.control.scara import (
    AdaptiveGain,
    FlcGains,
    PdGains,
    SineReference,
    anfc_init,
    anfc_step,
    errors,
    flc_step,
    pd_step,
)
from hil.studies.base import AgentLogic, State

TORQUES = ("tau1_nm", "tau2_nm")


@dataclass(frozen=True)
class ControllerSpec:
    """One enabled controller of the file: its name, law and gains."""

    name: str
    kind: str
    pd: PdGains | None = None
    flc: FlcGains | None = None
    adapt: AdaptiveGain | None = None


class ScaraAgent(AgentLogic):
    """The arm's agent: θ_d(t), the measured joint state → joint torques (+ diagnostics)."""

    command_keys = TORQUES

    def __init__(self, robot: str, ctrl: ControllerSpec, ref: SineReference,
                 ff: FeedForwardNet | None) -> None:
        super().__init__(robot, (robot,))
        self.ctrl, self.ref, self.ff = ctrl, ref, ff
        self.anfc = anfc_init(ctrl.flc) if ctrl.kind == "anfc" and ctrl.flc else None
        self.t_prev: float | None = None
        self.last_state: State | None = None

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        s = states.get(self.robot, self.last_state)
        if s is None:  # wall-clock run: the first state has not arrived yet — no torque
            return dict.fromkeys(TORQUES, 0.0)
        self.last_state = s  # a late state (wall clock) is replaced by the last one delivered
        q = np.array([s["q1_rad"], s["q2_rad"]])
        dq = np.array([s["dq1_rad_s"], s["dq2_rad_s"]])
        qd, dqd, _ = self.ref.at(t_s)
        e, de = errors(q, dq, qd, dqd)
        dt = 0.0 if self.t_prev is None else max(0.0, t_s - self.t_prev)
        self.t_prev = t_s
        tau, out = self._law(e, de, qd, dqd, dt)
        return {"tau1_nm": float(tau[0]), "tau2_nm": float(tau[1]),
                "q1_ref_rad": float(qd[0]), "q2_ref_rad": float(qd[1]),
                "e1_rad": float(e[0]), "e2_rad": float(e[1]), **out}

    def _law(self, e: np.ndarray, de: np.ndarray, qd: np.ndarray, dqd: np.ndarray,
             dt: float) -> tuple[np.ndarray, dict[str, float]]:
        """The controller's torque and its diagnostics (the ANFC's parts and gain)."""
        c = self.ctrl
        if c.kind == "pd":
            assert c.pd is not None
            return pd_step(e, de, c.pd), {}
        if c.kind == "flc":
            assert c.flc is not None
            return flc_step(e, de, c.flc), {}
        assert c.flc is not None and c.adapt is not None and self.anfc is not None
        # on-line the network is fed the desired trajectory (θ_d, θ̇_d), as in the paper
        x = np.array([qd[0], dqd[0], qd[1], dqd[1]])
        ff = self.ff(x) if self.ff is not None else np.zeros(2)
        k_used = self.anfc.k
        tau, u_fb, self.anfc = anfc_step(e, de, ff, self.anfc, c.flc, c.adapt, dt)
        return tau, {"tau_ff1_nm": float(ff[0]), "tau_ff2_nm": float(ff[1]),
                     "tau_fb1_nm": float(u_fb[0]), "tau_fb2_nm": float(u_fb[1]),
                     "k1_nm": float(k_used[0]), "k2_nm": float(k_used[1])}
