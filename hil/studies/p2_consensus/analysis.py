"""What P2's checks rest on, from the recorded tables: do the robots' error states agree with
each other (not only each with its own line), and does the delay change the control (not only
arrive)?

- ``disagreement_m``: max over axes and robot pairs of |x_i1 − x_j1|, averaged over the last
  ``window_s``; under a per-robot bias isolated robots keep ``isolated_disagreement_m`` (their
  own loops' steady states), so only the coupling can bring it down.
- ``delay_replay``: eq. 2 written out from the case's matrices (independently of the
  controller's code) at every recorded tick on the recorded states: with each neighbour's state
  of the tick the agent recorded using (tick_<j>) it must give the recorded u less the repulsion
  and the recorded w (residual), and with the neighbours' states of the same tick (τ = 0) it
  gives what the delay changed (effect).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from hil.control.consensus_p2 import AgentGains, CouplingForm
from hil.studies.base import RunData
from hil.studies.p2_consensus.config import CaseData

AXES = (("ex_m", "ex2_m_s", "ux", "ca_x"), ("ey_m", "ey2_m_s", "uy", "ca_y"))
W_KEYS = (("wx_m_s", "wx_m_s2"), ("wy_m_s", "wy_m_s2"))


def disagreement_m(E: np.ndarray, t: np.ndarray, window_s: float) -> float:
    """``E`` (ticks, robots, axes) of offsets x_i1: the largest pairwise difference per tick
    (any axis), averaged over the last ``window_s``."""
    spread = np.max(np.max(E, axis=1) - np.min(E, axis=1), axis=-1)
    last = t >= t[-1] - window_s + 1e-9
    return float(np.mean(spread[last]))


def isolated_offsets_m(A_ii: Mapping[str, np.ndarray], gains: Mapping[str, AgentGains],
                       bias: Mapping[str, Sequence[float]]) -> dict[str, np.ndarray]:
    """Each isolated robot's steady offset per axis (x, y): x̄_i1 of −(A_ii + B K_ii)⁻¹ B b_i."""
    out: dict[str, np.ndarray] = {}
    for name, g in gains.items():
        M = np.asarray(A_ii[name], dtype=float) + np.outer(g.B, g.K_ii)
        b = np.asarray(bias.get(name, (0.0, 0.0)), dtype=float)
        out[name] = np.array([-np.linalg.solve(M, g.B * b[a])[0] for a in range(2)])
    return out


def isolated_disagreement_m(offsets: Mapping[str, np.ndarray]) -> float:
    """The largest pairwise difference of the isolated offsets (any axis)."""
    X = np.stack(list(offsets.values()))
    return float(np.max(X.max(axis=0) - X.min(axis=0)))


def _rows(table: Mapping[str, np.ndarray]) -> np.ndarray:
    """The controller's rows of a commands table (the runner's final stop row left out)."""
    stop = table.get("stop")
    keep = np.isfinite(table["ux"])
    if stop is not None:
        keep &= ~(np.nan_to_num(stop) > 0)
    return np.flatnonzero(keep)


def _state_at(tab: Mapping[str, np.ndarray], ticks: np.ndarray, a: int) -> np.ndarray:
    """(len(ticks), 2) error states of one axis at the given ticks."""
    rows = np.searchsorted(tab["tick"], ticks)
    return np.stack([tab[AXES[a][0]][rows], tab[AXES[a][1]][rows]], axis=-1)


def _eq2(case: CaseData, robot: str, xi: np.ndarray, xjs: Mapping[str, np.ndarray],
         form: CouplingForm, coupled: bool) -> tuple[np.ndarray, np.ndarray]:
    """u (ticks,) and w (ticks, 2) of one axis, written out from the case's matrices (not
    through the controller's functions, so that a broken controller shows as a residual)."""
    u = xi @ case.K_ii[robot]
    w = np.zeros_like(xi)
    for j, xj in xjs.items():
        if not coupled:
            continue
        c = xi - xj if form == "relative" else xj
        u = u + c @ case.K_ij[(robot, j)]
        w = w + c @ case.A_ij[(robot, j)].T
    return u, w


def delay_replay(data: RunData, case: CaseData, form: CouplingForm, coupled: bool = True) \
        -> dict[str, float]:
    """Residual of eq. 2 (u and w) on the samples used, and the largest change of u that the
    neighbours' current states (τ = 0) would have made."""
    residual = effect = 0.0
    for name, nbrs in case.neighbours.items():
        cmd, own = data.commands.get(name), data.states.get(name)
        if cmd is None or own is None:
            continue
        rows = _rows(cmd)
        ticks = cmd["tick"][rows]
        for a, (_, _, u_key, ca_key) in enumerate(AXES):
            xi = _state_at(own, ticks, a)
            late = {j: _state_at(data.states[j], cmd[f"tick_{j}"][rows], a) for j in nbrs}
            now = {j: _state_at(data.states[j], ticks, a) for j in nbrs}
            u_late, w_late = _eq2(case, name, xi, late, form, coupled)
            u_now, _ = _eq2(case, name, xi, now, form, coupled)
            w_rec = np.stack([cmd[k][rows] for k in W_KEYS[a]], axis=-1)
            u_rec = cmd[u_key][rows] - cmd[ca_key][rows]
            residual = max(residual, float(np.max(np.abs(u_rec - u_late), initial=0.0)),
                           float(np.max(np.abs(w_rec - w_late), initial=0.0)))
            effect = max(effect, float(np.max(np.abs(u_late - u_now), initial=0.0)))
    return {"eq2_residual": residual, "delay_effect_max_abs_u": effect}
