"""Eq. 21 written out from the experiment file, against the commands a run recorded.

Per follower and tick, eq. 21 (solved over the followers, eq. 35) says
c1 (d_i + b_i) u_i − c1 Σ_j a_ij u_j = û_NFC(S_i) + u_c(S_i) − c2 e_i + c1 b_i u_n,
with u_c = −Ê sat(S/φ) (or −Ê sgn S) from the Ê in force that tick (the previous tick's
recorded Ê, Ê(0) first) and û_NFC the recorded fuzzy output (ANFFC: θ̂ is not recorded) or
θᵀξ(S) from the file (NFC_eq21). Every quantity comes from the recorded commands (u, e, S, û_NFC,
Ê) and the leader's recorded command u_n: a law that drops or flips a term of eq. 21 leaves a
residual. ``coupling: previous`` uses the neighbours' commands of the previous tick.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from hil.control.formation_p1 import ANFFCParams, NFCParams, nfc_output, robust_term
from hil.studies.base import RunData
from hil.studies.p1_formation.config import Topology

AXES = (("ux_m_s", "ex_m", "S_x", "unfc_x_m_s", "Ehat_x"),
        ("uy_m_s", "ey_m", "S_y", "unfc_y_m_s", "Ehat_y"))


def _fuzzy(cmd: Mapping[str, np.ndarray], S: np.ndarray, unfc_key: str,
           params: ANFFCParams | NFCParams) -> np.ndarray:
    if isinstance(params, NFCParams):
        return np.asarray(nfc_output(np.stack([S, S], axis=-1), params)[..., 0])
    return np.asarray(cmd[unfc_key], dtype=float)


def _robust(cmd: Mapping[str, np.ndarray], S: np.ndarray, ehat_key: str,
            params: ANFFCParams | NFCParams) -> np.ndarray:
    if isinstance(params, NFCParams):
        return np.zeros_like(S)
    E = np.asarray(cmd[ehat_key], dtype=float)
    E_used = np.concatenate([[params.E0], E[:-1]])
    return np.asarray(robust_term(S, E_used, params.robust, params.boundary_width))


def eq21_residual_m_s(data: RunData, topo: Topology, params: ANFFCParams | NFCParams,
                      coupling: str) -> float | None:
    """max |eq. 21's two sides| / (c1 (d_i + b_i)) over followers, axes, ticks [m/s]."""
    names = (*topo.followers, topo.leader)
    cmds = [data.commands.get(n, {}) for n in names]
    if not all("ux_m_s" in c for c in cmds) or not all("ex_m" in c for c in cmds[:-1]):
        return None
    n = min(len(c["ux_m_s"]) for c in cmds)
    c1, c2 = params.c1, params.c2
    worst = 0.0
    for ax in AXES:
        u_key, e_key, s_key, unfc_key, ehat_key = ax
        U = np.stack([np.asarray(c[u_key], dtype=float)[:n] for c in cmds[:-1]], axis=1)
        u_n = np.asarray(cmds[-1][u_key], dtype=float)[:n]
        U_nb = U if coupling == "solve" else np.vstack([np.zeros((1, U.shape[1])), U[:-1]])
        for i, cmd in enumerate(cmds[:-1]):
            deg = float(topo.A_ff[i].sum() + topo.b[i])
            S = np.asarray(cmd[s_key], dtype=float)[:n]
            rhs = (_fuzzy(cmd, S, unfc_key, params)[:n] + _robust(cmd, S, ehat_key, params)[:n]
                   - c2 * np.asarray(cmd[e_key], dtype=float)[:n] + c1 * topo.b[i] * u_n)
            lhs = c1 * deg * U[:, i] - c1 * (U_nb @ topo.A_ff[i])
            worst = max(worst, float(np.max(np.abs(lhs - rhs))) / (c1 * deg))
    return worst
