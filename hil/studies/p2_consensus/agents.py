"""P2's agent: eq. 2 (hil/control/consensus_p2.py) from the robot's own state and its
neighbours' as the bus delivered them, τ late.

The agent records the tick and age of every neighbour sample it used (``tick_<robot>``,
``age_<robot>_s`` in commands.csv) and the repulsion (``ca_x``, ``ca_y``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from hil.control.consensus_p2 import (
    AgentGains,
    CouplingForm,
    NeighbourGains,
    RepulsionParams,
    consensus_input,
    interconnection,
    repulsion,
)
from hil.studies.base import AgentLogic, State
from hil.studies.p2_consensus.config import Controller, UncoupledController

#: The error state's keys per axis (x1 [m], x2 [m/s]) in a published state.
ERR_KEYS = (("ex_m", "ex2_m_s"), ("ey_m", "ey2_m_s"))
#: Per axis: the control along B and the interconnection input on both states (linear+sim://).
COMMAND_KEYS = ("ux", "wx_m_s", "wx_m_s2", "uy", "wy_m_s", "wy_m_s2")


@dataclass(frozen=True)
class ControllerSpec:
    """What an agent needs of a ``controllers.<name>`` section."""

    name: str
    coupling: CouplingForm = "relative"
    ca_enabled: bool = True
    ca: RepulsionParams = RepulsionParams()
    safety_distance_m: float = 0.1
    position_estimate: str = "extrapolated"   # or "delayed"
    fresh_only: bool = True
    coupled: bool = True                      # False: K_ij = A_ij = 0 (the negative control)

    @classmethod
    def from_section(cls, name: str, section: Controller) -> ControllerSpec:
        ca = section.collision_avoidance
        return cls(name, section.coupling, ca.enabled, RepulsionParams(ca.L, ca.influence_m),
                   ca.safety_distance_m, ca.position_estimate, ca.fresh_samples_only,
                   coupled=not isinstance(section, UncoupledController))

    def gains(self, gains: AgentGains) -> AgentGains:
        """The gains this controller applies: the case's, or with K_ij = A_ij = 0."""
        if self.coupled:
            return gains
        zero = tuple(NeighbourGains(nb.name, np.zeros((2, 2)), np.zeros(2))
                     for nb in gains.neighbours)
        return AgentGains(gains.K_ii, gains.B, zero)


def _error_state(state: State) -> np.ndarray:
    """(2 axes, 2 states) from a published state."""
    return np.array([[state[a], state[b]] for a, b in ERR_KEYS], dtype=float)


class ConsensusAgent(AgentLogic):
    """One robot's eq. 2 from its own (undelayed) state and its neighbours' as delivered."""

    command_keys = COMMAND_KEYS

    def __init__(self, robot: str, gains: AgentGains, ctrl: ControllerSpec) -> None:
        super().__init__(robot, (robot,) + tuple(nb.name for nb in gains.neighbours))
        self.gains, self.ctrl = gains, ctrl
        self._last_tick: dict[str, float] = {}

    # A neighbour's position enters the repulsion only in a period that brought a new sample of
    # it (fresh_samples_only): the sample the bus holds before the first delayed one is due
    # (constant initial history) says where the neighbour *started*, not where it is.
    def neighbour_position_m(self, t_s: float, msg: State) -> np.ndarray:
        """Where neighbour j is believed to be now, from its delivered sample."""
        p = np.array([msg["x_m"], msg["y_m"]], dtype=float)
        if self.ctrl.position_estimate == "extrapolated":
            age = t_s - float(msg["t_s"])
            p = p + age * np.array([msg.get("vx_m_s", 0.0), msg.get("vy_m_s", 0.0)])
        return p

    def _delivered(self, t_s: float, states: Mapping[str, State]) -> tuple[
            list[NeighbourGains], list[np.ndarray], list[np.ndarray], dict[str, float]]:
        """The neighbours heard from, their error states and positions, and the diagnostics."""
        diag: dict[str, float] = {}
        used: list[NeighbourGains] = []
        x_js: list[np.ndarray] = []
        p_js: list[np.ndarray] = []
        for nb in self.gains.neighbours:
            msg = states.get(nb.name)
            if msg is None:                      # nothing delivered yet (wall clock only)
                diag[f"tick_{nb.name}"] = -1.0
                continue
            used.append(nb)
            x_js.append(_error_state(msg))
            fresh = float(msg["tick"]) > self._last_tick.get(nb.name, -1.0)
            self._last_tick[nb.name] = float(msg["tick"])
            if fresh or not self.ctrl.fresh_only:
                p_js.append(self.neighbour_position_m(t_s, msg))
            diag[f"tick_{nb.name}"] = float(msg["tick"])
            diag[f"age_{nb.name}_s"] = t_s - float(msg["t_s"])
        return used, x_js, p_js, diag

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        own = states[self.robot]
        x_i = _error_state(own)
        used, x_js, p_js, diag = self._delivered(t_s, states)
        gains = AgentGains(self.gains.K_ii, self.gains.B, tuple(used))
        p_i = np.array([own["x_m"], own["y_m"]], dtype=float)
        u_ca = repulsion(p_i, p_js, self.ctrl.ca) if self.ctrl.ca_enabled else np.zeros(2)
        cmd: dict[str, float] = {}
        for a, (u_key, w1, w2) in enumerate((("ux", "wx_m_s", "wx_m_s2"),
                                             ("uy", "wy_m_s", "wy_m_s2"))):
            xj_axis = [xj[a] for xj in x_js]
            u = consensus_input(x_i[a], xj_axis, gains, self.ctrl.coupling) + float(u_ca[a])
            w = interconnection(x_i[a], xj_axis, gains, self.ctrl.coupling)
            cmd[u_key] = u
            cmd[w1], cmd[w2] = float(w[0]), float(w[1])
        cmd["ca_x"], cmd["ca_y"] = float(u_ca[0]), float(u_ca[1])
        cmd.update(diag)
        return cmd
