"""Paper P2's delayed consensus law (eq. 2, reconstructed) and its collision-avoidance repulsion.

Pure functions of arrays. Per axis (x and y are handled alike, with the same matrices) robot i
has the error state x_i = [x_i1, x_i2] ∈ ℝ² (x_i1: offset from its reference point [m]; x_i2:
the model's second state, the rate of the offset for the 4-robot double integrator).

Reconstruction (papers.md §P2; eq. 2 was lost in the extraction; see experiments/p2_*.yaml):
- neighbour terms act on the *relative* state exchanged over the network,
  x_ij = x_i(t) − x_j(t − τ) (own state undelayed, the neighbour's as the bus delivered it; the
  paper's proof writes x̄_ij, and its introduction names a "relative position term"):
      u_i = K_ii x_i + Σ_j K_ij x_ij + u_ca,i                       (eq. 2)
      w_i = Σ_j A_ij x_ij     (the interconnection of eq. 1, which also needs x_j(t − τ))
  ``form="absolute"`` is the literal reading of eq. 1 / Theorem 1's closed loop
  (x_ij = x_j(t − τ)), kept as an option: with the published gains it does not converge for
  3 of the 5 cases (see the YAML).
- u_ca,i: repulsion from every neighbour closer than ``influence_m``,
  u_ca,i = L Σ_j (1/d_ij − 1/influence_m) (p_i − p_j)/d_ij, zero beyond ``influence_m``,
  growing without bound as d_ij → 0 (L = 0.1 in the paper), one component per axis.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]
CouplingForm = Literal["relative", "absolute"]


@dataclass(frozen=True)
class NeighbourGains:
    """What robot i applies to neighbour j's delayed state: A_ij (2×2) and K_ij (1×2)."""

    name: str
    A_ij: Array
    K_ij: Array


@dataclass(frozen=True)
class AgentGains:
    """One robot's eq. 1/2 data: K_ii (1×2), B (2,) and its neighbours' gains."""

    K_ii: Array
    B: Array
    neighbours: tuple[NeighbourGains, ...]


@dataclass(frozen=True)
class RepulsionParams:
    """Collision avoidance: coefficient L and the distance beyond which it is zero [m]."""

    L: float = 0.1
    influence_m: float = 0.15


def coupled_state(x_i: ArrayLike, x_j_delayed: ArrayLike, form: CouplingForm) -> Array:
    """x_ij of one axis: x_i(t) − x_j(t − τ) (relative) or x_j(t − τ) (absolute)."""
    xi = np.asarray(x_i, dtype=float)
    xj = np.asarray(x_j_delayed, dtype=float)
    return np.asarray(xi - xj if form == "relative" else xj)


def consensus_input(x_i: ArrayLike, x_j_delayed: Sequence[ArrayLike], gains: AgentGains,
                    form: CouplingForm = "relative") -> float:
    """u_i of one axis without the repulsion: K_ii x_i + Σ_j K_ij x_ij."""
    xi = np.asarray(x_i, dtype=float)
    if len(x_j_delayed) != len(gains.neighbours):
        raise ValueError(f"{len(x_j_delayed)} neighbour states for {len(gains.neighbours)} "
                         "neighbours")
    u = float(gains.K_ii @ xi)
    for xj, nb in zip(x_j_delayed, gains.neighbours, strict=True):
        u += float(nb.K_ij @ coupled_state(xi, xj, form))
    return u


def interconnection(x_i: ArrayLike, x_j_delayed: Sequence[ArrayLike], gains: AgentGains,
                    form: CouplingForm = "relative") -> Array:
    """w_i of one axis (2,): Σ_j A_ij x_ij, the network part of eq. 1."""
    xi = np.asarray(x_i, dtype=float)
    w = np.zeros(2)
    for xj, nb in zip(x_j_delayed, gains.neighbours, strict=True):
        w = w + nb.A_ij @ coupled_state(xi, xj, form)
    return np.asarray(w)


def repulsion(p_i: ArrayLike, p_others: Sequence[ArrayLike], params: RepulsionParams) -> Array:
    """u_ca,i (2,) = one component per axis (x, y) from the neighbours' positions [m]."""
    pi = np.asarray(p_i, dtype=float)
    out = np.zeros(2)
    for pj in p_others:
        diff = pi - np.asarray(pj, dtype=float)
        d = float(np.hypot(diff[0], diff[1]))
        if d >= params.influence_m:
            continue
        if d < 1e-9:
            # coincident: no direction to push along; the caller's geometry never gets here
            continue
        out += params.L * (1.0 / d - 1.0 / params.influence_m) * diff / d
    return np.asarray(out)


def closed_loop_matrices(A_ii: ArrayLike, gains: AgentGains, form: CouplingForm = "relative") \
        -> tuple[Array, dict[str, Array]]:
    """The per-axis closed loop ẋ_i = M_ii x_i + Σ_j M_ij x_j(t − τ) (without repulsion).

    For analysis (stability checks, tests): relative form gives
    M_ii = A_ii + B K_ii + Σ_j (A_ij + B K_ij), M_ij = −(A_ij + B K_ij).
    """
    A = np.asarray(A_ii, dtype=float)
    B = gains.B.reshape(2, 1)
    M_ii = A + B @ gains.K_ii.reshape(1, 2)
    M_ij: dict[str, Array] = {}
    for nb in gains.neighbours:
        C = nb.A_ij + B @ nb.K_ij.reshape(1, 2)
        if form == "relative":
            M_ii = M_ii + C
            M_ij[nb.name] = -C
        else:
            M_ij[nb.name] = C
    return np.asarray(M_ii), M_ij


def network_matrices(A_ii: Mapping[str, ArrayLike], gains: Mapping[str, AgentGains],
                     form: CouplingForm = "relative") -> tuple[Array, Array, Array]:
    """The whole group's per-axis closed loop ẋ = A0 x + A1 x(t − τ) without repulsion, and the
    plant's own part A_p = diag(A_ii) (hil/control/delay_certificate.py); robots in the order
    of ``gains``, two states each."""
    names = list(gains)
    n = 2 * len(names)
    A0, A1, Ap = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
    for i, name in enumerate(names):
        own = slice(2 * i, 2 * i + 2)
        M_ii, M_ij = closed_loop_matrices(A_ii[name], gains[name], form)
        A0[own, own] = M_ii
        Ap[own, own] = np.asarray(A_ii[name], dtype=float)
        for j_name, M in M_ij.items():
            j = names.index(j_name)
            A1[own, 2 * j:2 * j + 2] += M
    return A0, A1, Ap


def min_pairwise_distance_m(positions: ArrayLike) -> float:
    """Smallest distance between any two robots; ``positions`` (n, 2) [m]."""
    P = np.asarray(positions, dtype=float)
    n = P.shape[0]
    best = np.inf
    for i in range(n):
        for j in range(i + 1, n):
            best = min(best, float(np.hypot(*(P[i] - P[j]))))
    return best
