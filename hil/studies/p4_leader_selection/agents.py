"""The P4 leader-selection agent: every vehicle hears all, computes every LC_i and votes.

Each agent subscribes to all vehicles' states (all-to-all), computes every vehicle's leader
capability LC_i with the run's FIS from what the bus delivered, and publishes its vote in its
command (``lc_V1`` …, ``pick`` = 1-based index, ``tie``, ``tied_V1`` …) beside its velocity
command. The motion is the thesis's testing algorithm (Fig. 9): keep the speed and turn toward
the line of travel (``turn_to_line``), or keep the initial velocity (``hold``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from hil.control.leader_selection import (
    FISSpec,
    LineMetrics,
    Selection,
    capabilities,
    line_metrics,
    select_leader,
)
from hil.control.mamdani import MamdaniFIS
from hil.studies.base import AgentLogic, State
from hil.studies.p4_leader_selection.family import heuristic_scores


@dataclass(frozen=True)
class SelectionOptions:
    """How the metrics and the pick are formed (section ``selection``, the line in rad)."""

    line_of_travel_rad: float = math.pi / 4
    ddof: int = 0
    tie_tol: float = 0.01
    decide_at: str = "initial"
    motion: str = "turn_to_line"


class VoterAgent(AgentLogic):
    """One vehicle: reads every vehicle's state, computes all LC_i with the FIS and votes."""

    command_keys = ("vx_cmd_m_s", "vy_cmd_m_s")

    def __init__(self, robot: str, vehicles: tuple[str, ...], fis: MamdaniFIS | None,
                 spec: FISSpec | None, options: SelectionOptions) -> None:
        others = tuple(v for v in vehicles if v != robot)
        super().__init__(robot, (robot, *others))
        self.vehicles = vehicles
        self.fis, self.spec, self.options = fis, spec, options
        self.last: dict[str, tuple[float, float, float, float]] = {}
        self.hold: tuple[float, float] | None = None

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        for v in self.vehicles:
            s = states.get(v)
            if s is not None:
                self.last[v] = (s["x_m"], s["y_m"], s["vx_m_s"], s["vy_m_s"])
        own = states[self.robot]
        cmd = self._motion(own)
        if any(v not in self.last for v in self.vehicles):
            return cmd   # a vehicle never heard from: no vote yet
        arr = np.array([self.last[v] for v in self.vehicles], dtype=float)
        m = line_metrics(arr[:, :2], arr[:, 2:], self.options.line_of_travel_rad,
                         self.options.ddof)
        sel = self._select(m, arr)
        i = self.vehicles.index(self.robot)
        cmd.update({"pick": float(sel.pick + 1), "tie": float(sel.is_tie),
                    "alpha_deg": math.degrees(float(m.alpha_rad[i])),
                    "d_per_m": float(m.d_per_m[i]), "d_par_m": float(m.d_par_m[i]),
                    "w_par": float(m.w_par[i]), "d_pern": float(m.d_pern[i]),
                    "d_parn": float(m.d_parn[i])})
        for j, v in enumerate(self.vehicles):
            cmd[f"lc_{v}"] = sel.lc[j]
            cmd[f"tied_{v}"] = float(j in sel.tied)
        return cmd

    def _select(self, m: LineMetrics, arr: np.ndarray) -> Selection:
        assert self.fis is not None and self.spec is not None
        return select_leader(capabilities(self.fis, m, self.spec.weighted), self.options.tie_tol)

    def _motion(self, own: State) -> dict[str, float]:
        """The testing algorithm's motion: constant speed, heading toward the line of travel."""
        vx, vy = own["vx_m_s"], own["vy_m_s"]
        if self.options.motion == "hold":
            if self.hold is None:
                self.hold = (vx, vy)
            vx, vy = self.hold
        else:
            speed = math.hypot(vx, vy)
            line = self.options.line_of_travel_rad
            vx, vy = speed * math.cos(line), speed * math.sin(line)
        return {"vx_cmd_m_s": vx, "vy_cmd_m_s": vy}


class HeuristicAgent(VoterAgent):
    """The negative control: the one-line rule "smallest |α|, then furthest along the line"
    (scores 1 − |α|/180° + 10⁻⁴·w_par in the ``lc_*`` columns; no ties)."""

    def __init__(self, robot: str, vehicles: tuple[str, ...], options: SelectionOptions) -> None:
        super().__init__(robot, vehicles, None, None, options)

    def _select(self, m: LineMetrics, arr: np.ndarray) -> Selection:
        return select_leader(heuristic_scores(arr[:, :2], arr[:, 2:],
                                              self.options.line_of_travel_rad), 0.0)
