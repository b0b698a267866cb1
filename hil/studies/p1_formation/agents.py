"""Paper P1's agents around the pure controllers of ``hil/control/formation_p1``.

Agents and the bus (two-phase protocol, eq. 35):
- the leader follows its case's head-point velocity profile; in ``pre()`` it publishes its
  commanded velocity (``ux_m_s``, ``uy_m_s``) for the followers it pins (the paper's u_n);
- a follower subscribes to its own state and its graph neighbours' (``state_inputs``);
- ANFFC with ``coupling: solve``: in ``pre()`` each follower publishes its local bracket
  R_i = û_NFC + u_c − c2 e_i + c1 b_i u_n (own and neighbours' states, own adaptive state);
  in ``command()`` it solves c1(L̄+B)U = R for its connected follower component from the aux
  of the other members (``aux_inputs``) and keeps its own row. A member whose aux did not
  arrive this tick is replaced by its last received bracket (or, if none yet, the follower
  falls back to the local row with previous commands);
- ``coupling: previous``: fully local eq. 21 with the neighbours' last commands (published in
  ``pre()``), i.e. one period of lag on the coupling term.

``agents.anti_windup``: in a period whose command saturates a wheel, the error integral of S
and the ANFFC's adaptive laws are not advanced (conditional integration) — not in the paper,
whose simulation has no wheel limit; without it S and θ̂ wind up on an e-puck.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil.control.expr import TimeExpression
from hil.control.formation_p1 import (
    ANFFCLocal,
    ANFFCParams,
    ANFFCState,
    CAParams,
    IntegralState,
    NFCParams,
    SaturationKind,
    adaptation_effect_m_s,
    anffc_local,
    ca_velocity_m_s,
    formation_error_m,
    integrate_error,
    local_command_m_s,
    nfc_output,
    nfc_step,
    saturate_wheels,
    sliding_variable,
    solve_coupled_m_s,
    wheel_speeds_rad_s,
)
from hil.studies.base import AgentLogic, State
from hil.studies.p1_formation.config import Agents, Topology
from sim_backends.diffdrive import DiffDriveGeometry

WHEELS = ("wheel_left_rad_s", "wheel_right_rad_s")


@dataclass(frozen=True)
class CaseSpec:
    """A case's leader head-point velocity u_n(t), compiled."""

    name: str
    vx: TimeExpression
    vy: TimeExpression
    description: str = ""


def _dt(last_t: float | None, t_s: float, nominal_s: float) -> float:
    """The period actually elapsed (nominal on the first tick or if time did not advance)."""
    if last_t is None:
        return nominal_s
    dt = t_s - last_t
    return dt if dt > 0 else nominal_s


def _to_wheels(robot: str, ux: float, uy: float, state: State, geom: DiffDriveGeometry,
               saturation: SaturationKind) -> dict[str, float]:
    theta = float(state.get("theta_rad", 0.0))
    left, right = wheel_speeds_rad_s(ux, uy, theta, geom.wheel_radius_m, geom.half_axle_m,
                                     geom.head_offset_m)
    left, right, sat = saturate_wheels(left, right, geom.max_wheel_rad_s, saturation)
    return {"wheel_left_rad_s": left, "wheel_right_rad_s": right, "ux_m_s": ux, "uy_m_s": uy,
            "saturated": 1.0 if sat else 0.0}


class LeaderAgent(AgentLogic):
    """The leader: head-point velocity (u_x4(t), u_y4(t)) of its case, no feedback."""

    command_keys = WHEELS

    def __init__(self, robot: str, case: CaseSpec, geometry: DiffDriveGeometry,
                 options: Agents) -> None:
        super().__init__(robot, (robot,))
        self.case, self.geometry, self.options = case, geometry, options

    def velocity_m_s(self, t_s: float) -> tuple[float, float]:
        return self.case.vx(t=t_s), self.case.vy(t=t_s)

    def pre(self, t_s: float, states: Mapping[str, State]) -> dict[str, float] | None:
        ux, uy = self.velocity_m_s(t_s)
        return {"ux_m_s": ux, "uy_m_s": uy}

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        ux, uy = self.velocity_m_s(t_s)
        own = states.get(self.robot, {})
        return _to_wheels(self.robot, ux, uy, own, self.geometry, self.options.saturation)


def controller_kind(params: Any) -> str:
    """CA, NFC or ANFFC: which law a controller entry runs (negative controls included)."""
    if isinstance(params, ANFFCParams):
        return "ANFFC"
    if isinstance(params, CAParams):
        return "CA"
    return "NFC"


class FollowerAgent(AgentLogic):
    """A follower under CA, NFC or ANFFC; computes only from delivered states and aux.

    ``controller`` is the entry's name (a negative control runs its kind's law)."""

    command_keys = WHEELS

    def __init__(self, robot: str, topo: Topology, offsets: Mapping[str, tuple[float, float]],
                 controller: str, params: Any, geometry: DiffDriveGeometry,
                 options: Agents, coupling: str, period_s: float) -> None:
        self.topo, self.name, self.params = topo, controller, params
        self.controller = controller = controller_kind(params)
        self.geometry, self.options, self.period_s = geometry, options, period_s
        self.i = topo.index(robot)
        self.b_i = float(topo.b[self.i])
        self.nbrs = topo.neighbours(robot)
        self.a_row = np.array([topo.A_ff[self.i, topo.index(n)] for n in self.nbrs])
        self.offsets = {n: np.asarray(p, dtype=float) for n, p in offsets.items()}
        inputs = (robot,) + self.nbrs + ((topo.leader,) if self.b_i > 0 else ())
        self.coupled = controller == "ANFFC" or (controller == "NFC" and
                                                 getattr(params, "law", "") == "eq21")
        self.coupling = coupling if self.coupled else "none"
        aux_in: tuple[str, ...] = ()
        pinned_here = self.b_i > 0
        if self.coupling == "solve":
            comp = topo.component(robot)
            aux_in = tuple(n for n in comp if n != robot)
            pinned_here = any(topo.b[topo.index(n)] > 0 for n in comp)
        elif self.coupling == "previous":
            aux_in = self.nbrs
        if self.coupled and pinned_here and options.leader_velocity == "broadcast":
            aux_in = aux_in + (topo.leader,)
        super().__init__(robot, inputs, aux_in)
        if controller == "ANFFC":
            self.anffc_state: ANFFCState = ANFFCState.initial(params)
        self.int_state = IntegralState.zero()
        self.last_t: float | None = None
        self.last_u = np.zeros(2)
        self._tick: _Tick | None = None
        self.last_brackets: dict[str, np.ndarray] = {}

    # pieces --------------------------------------------------------------------------------
    @staticmethod
    def _head(state: State) -> np.ndarray:
        return np.array([state["xh_m"], state["yh_m"]], dtype=float)

    def error_m(self, states: Mapping[str, State]) -> np.ndarray:
        own = self._head(states[self.robot])
        nb = [(float(a), self._head(states[n]), self.offsets[n])
              for a, n in zip(self.a_row, self.nbrs, strict=True)]
        lead = self._head(states[self.topo.leader]) if self.b_i > 0 else None
        return formation_error_m(own, self.offsets[self.robot], nb, self.b_i, lead,
                                 self.offsets[self.topo.leader])

    def _measured_leader_velocity(self, states: Mapping[str, State]) -> np.ndarray:
        if self.b_i <= 0:
            return np.zeros(2)
        ls = states[self.topo.leader]
        return np.array([ls.get("vxh_m_s", 0.0), ls.get("vyh_m_s", 0.0)], dtype=float)

    def _broadcast_leader_velocity(self, aux: Mapping[str, Mapping[str, float]]) \
            -> np.ndarray | None:
        if self.options.leader_velocity != "broadcast":
            return None
        msg = aux.get(self.topo.leader)
        if msg is None or "ux_m_s" not in msg:
            return None
        return np.array([msg["ux_m_s"], msg["uy_m_s"]], dtype=float)

    def _local(self, t_s: float, states: Mapping[str, State]) -> _Tick:
        """This tick's error, bracket without the leader term R0 and the next state (cached)."""
        if self._tick is not None and self._tick.t_s == t_s:
            return self._tick
        dt = _dt(self.last_t, t_s, self.period_s)
        e = self.error_m(states)
        c1 = getattr(self.params, "c1", 0.0)
        lead = c1 * self.b_i * self._measured_leader_velocity(states)
        if self.controller == "ANFFC":
            local = anffc_local(self.anffc_state, e, self.b_i, np.zeros(2), self.params, dt)
            tick = _Tick(t_s, dt, e, local.S, local.bracket_m_s, lead, local, None)
        elif self.coupled:
            p: NFCParams = self.params
            integral = integrate_error(self.int_state.integral_m_s, e, dt)
            S = sliding_variable(e, integral, p.c1, p.c2)
            R0 = nfc_output(S, p) - p.c2 * e
            tick = _Tick(t_s, dt, e, S, R0, lead, None, IntegralState(integral))
        else:
            tick = _Tick(t_s, dt, e, e, np.zeros(2), lead, None, None)
        self._tick = tick
        return tick

    # bus phases ------------------------------------------------------------------------------
    def pre(self, t_s: float, states: Mapping[str, State]) -> dict[str, float] | None:
        """Phase 1 of eq. 35: the local bracket (without the leader term) and the last command."""
        if not self.coupled:
            return None
        tk = self._local(t_s, states)
        return {"R0x_m_s": float(tk.R0[0]), "R0y_m_s": float(tk.R0[1]),
                "Lx_m_s": float(tk.lead_meas[0]), "Ly_m_s": float(tk.lead_meas[1]),
                "ux_prev_m_s": float(self.last_u[0]), "uy_prev_m_s": float(self.last_u[1])}

    def _law(self, t_s: float, states: Mapping[str, State],
             aux: Mapping[str, Mapping[str, float]]) \
            -> tuple[np.ndarray, np.ndarray, np.ndarray, _Tick | None, IntegralState | None]:
        """This period's (u, e, S, the coupled tick or None, the next ∫e state or None)."""
        if self.coupled:
            tk = self._local(t_s, states)
            return self._solve(tk, aux), tk.e, tk.S, tk, tk.nfc_state
        dt = _dt(self.last_t, t_s, self.period_s)
        e = self.error_m(states)
        if self.controller == "CA":
            return ca_velocity_m_s(e, self.params), e, e, None, None
        u, S, next_int = nfc_step(self.int_state, e, self.params, dt,
                                  degree=self.b_i + float(self.a_row.sum()))
        return u, e, S, None, next_int

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        u, e, S, tk, next_int = self._law(t_s, states, aux)
        local = tk.local if tk is not None else None
        self._tick = None
        self.last_t = t_s
        self.last_u = np.asarray(u, dtype=float)
        cmd = _to_wheels(self.robot, float(u[0]), float(u[1]), states[self.robot],
                         self.geometry, self.options.saturation)
        # Conditional integration: a saturated period advances neither ∫e nor the estimates.
        frozen = self.options.anti_windup and cmd["saturated"] > 0
        diag: dict[str, float] = {}
        if not frozen and next_int is not None:
            self.int_state = next_int
        if local is not None:
            # what eq. 25 changed in û_NFC + u_c at this S (zero when frozen)
            delta = np.zeros(2) if frozen or tk is None else adaptation_effect_m_s(
                self.anffc_state, local, tk.e, self.b_i, self.params, tk.dt_s, anffc_local)
            if not frozen:
                self.anffc_state = local.next_state
            diag.update({"unfc_x_m_s": float(local.u_nfc_m_s[0]),
                         "unfc_y_m_s": float(local.u_nfc_m_s[1]),
                         "uc_x_m_s": float(local.u_c_m_s[0]),
                         "uc_y_m_s": float(local.u_c_m_s[1]),
                         "Ehat_x": float(self.anffc_state.E_hat[0]),
                         "Ehat_y": float(self.anffc_state.E_hat[1]),
                         "adapt_dx_m_s": float(delta[0]), "adapt_dy_m_s": float(delta[1])})
        diag["adapt_frozen"] = 1.0 if frozen else 0.0
        cmd.update({"ex_m": float(e[0]), "ey_m": float(e[1]), "S_x": float(S[0]),
                    "S_y": float(S[1])})
        cmd.update(diag)
        return cmd

    def _member_bracket(self, name: str, msg: Mapping[str, float] | None,
                        u_bcast: np.ndarray | None) -> np.ndarray | None:
        """R_j = R0_j + c1 b_j u_n of a component member (held if this tick's aux is missing)."""
        if msg is not None and "R0x_m_s" in msg:
            R0 = np.array([msg["R0x_m_s"], msg["R0y_m_s"]], dtype=float)
            b_j = float(self.topo.b[self.topo.index(name)])
            if u_bcast is not None:
                lead = self.params.c1 * b_j * u_bcast
            else:
                lead = np.array([msg["Lx_m_s"], msg["Ly_m_s"]], dtype=float)
            self.last_brackets[name] = R0 + lead
        return self.last_brackets.get(name)

    def _solve(self, tk: _Tick, aux: Mapping[str, Mapping[str, float]]) -> np.ndarray:
        c1 = self.params.c1
        u_bcast = self._broadcast_leader_velocity(aux)
        own_lead = c1 * self.b_i * u_bcast if u_bcast is not None else tk.lead_meas
        own_R = tk.R0 + own_lead
        if self.coupling == "solve":
            comp = self.topo.component(self.robot)
            R: list[np.ndarray] = []
            for n in comp:
                r = own_R if n == self.robot else self._member_bracket(n, aux.get(n), u_bcast)
                if r is None:
                    break
                R.append(r)
            else:
                idx = [self.topo.index(n) for n in comp]
                U = solve_coupled_m_s(self.topo.A_ff[np.ix_(idx, idx)], self.topo.b[idx], c1,
                                      np.array(R))
                return np.asarray(U[comp.index(self.robot)])
        # fully local row of eq. 21 with the neighbours' previous commands
        u_nb = []
        for n in self.nbrs:
            msg = aux.get(n)
            if msg is not None and "ux_prev_m_s" in msg:
                u_nb.append([msg["ux_prev_m_s"], msg["uy_prev_m_s"]])
            else:
                u_nb.append([0.0, 0.0])
        return local_command_m_s(own_R, c1, self.a_row, self.b_i,
                                 np.array(u_nb, dtype=float).reshape(len(self.nbrs), 2))


@dataclass(frozen=True)
class _Tick:
    """A follower's per-tick intermediate results, shared by ``pre`` and ``command``."""

    t_s: float
    dt_s: float
    e: np.ndarray
    S: np.ndarray
    R0: np.ndarray            # bracket of eq. 21 without the leader term c1 b_i u_n
    lead_meas: np.ndarray     # c1 b_i u_n with the leader velocity measured from its state
    local: ANFFCLocal | None
    nfc_state: IntegralState | None
