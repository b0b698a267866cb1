"""Paper P5's controllers: containment weights, the containment law, arm kinematics, dynamics.

Pure functions of arrays (Vizuete, Abad Torres, Leica, ICINCO 2017; papers.md §P5):
- ``solve_containment_weights``: Laplacian edge weights from desired positions and an edge set
  (L·[x_des, y_des] = 0 with pinned weights; least squares, rejecting edge sets without an
  exact positive solution or with a follower no leader reaches);
- ``containment_accel_m_s2``: the containment law of Cao et al. 2010 (RECONSTRUCTED from the
  garbled eq. 6) u_i = −Σ a_ij[(r_i − r_j) + α(v_i − v_j)] − β f(Σ a_ij[γ(r_i − r_j) + (v_i − v_j)])
  with f = sigm (the paper's, x/(|x|+ε) per axis), sgn (Cao's, the chattering baseline) or
  none (the switching term removed: the negative control);
- ``effector_m`` / ``jacobian``: the mobile manipulator's h(q) and its 3×5 Jacobian in
  (u, ω, q̇1, q̇2, q̇3), and the pseudo-inverse kinematic controller;
- ``dynamic_compensation``: eq. 15, the De la Cruz-Carelli inverse-dynamics controller with
  sigm saturation of the velocity error, bounded to the Pioneer 3-DX limits
  (``dynamic_compensation_request``: the same before that bound, what eq. 15 asks for).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import lsq_linear
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order

Array = NDArray[np.float64]
SwitchKind = Literal["sigm", "sgn", "none"]
Edge = tuple[str, str]

# ---------------------------------------------------------------------------------------------
# Laplacian weights (P5 §5)


@dataclass(frozen=True)
class ContainmentWeights:
    """The solved graph: ``A[i, j] = a_ij`` (i listens to j) over ``names``, and per edge."""

    names: tuple[str, ...]
    leaders: tuple[str, ...]
    A: Array
    weights: dict[Edge, float]
    residual_m: float
    free_dims: int

    @property
    def laplacian(self) -> Array:
        return np.asarray(np.diag(self.A.sum(axis=1)) - self.A)

    def neighbours(self, name: str) -> tuple[str, ...]:
        i = self.names.index(name)
        return tuple(self.names[j] for j in np.flatnonzero(self.A[i] > 0))


def edge_key(edge: Edge, leaders: Sequence[str]) -> Edge:
    """Leader edges keep their direction; follower pairs are undirected (sorted)."""
    a, b = edge
    if a in leaders:
        return (a, b)
    return (a, b) if a <= b else (b, a)


def _check_robots(names: tuple[str, ...], leaders: tuple[str, ...],
                  positions_m: Mapping[str, Sequence[float]]) -> list[str]:
    """The followers, after checking every leader is a robot and every robot has a position."""
    followers = [n for n in names if n not in leaders]
    for n in leaders:
        if n not in names:
            raise ValueError(f"leader '{n}' is not one of the robots")
    if not followers:
        raise ValueError("no followers")
    for n in names:
        if n not in positions_m:
            raise ValueError(f"no desired position for '{n}'")
    return followers


def _edge_keys(names: tuple[str, ...], leaders: tuple[str, ...],
               edges: Sequence[Edge]) -> list[Edge]:
    """One key per edge (see ``edge_key``), rejecting unknown robots, loops, edges into a
    leader and duplicates."""
    keys: list[Edge] = []
    for edge in edges:
        a, b = edge
        for n in (a, b):
            if n not in names:
                raise ValueError(f"edge {a} -> {b}: unknown robot '{n}'")
        if a == b:
            raise ValueError(f"edge {a} -> {b}: self-loop")
        if b in leaders:
            raise ValueError(f"edge {a} -> {b}: leaders only transmit (no edge into {b})")
        key = edge_key(edge, leaders)
        if key in keys:
            raise ValueError(f"edge {a} -> {b} given twice")
        keys.append(key)
    return keys


def _pinned(keys: list[Edge], leaders: tuple[str, ...],
            pins: Mapping[Edge, float]) -> dict[Edge, float]:
    """The pinned weights by edge key: each an edge of the graph, finite and > 0; at least one."""
    pinned: dict[Edge, float] = {}
    for edge, value in pins.items():
        key = edge_key(edge, leaders)
        if key not in keys:
            raise ValueError(f"pinned weight {edge[0]} -> {edge[1]} is not an edge of the graph")
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"pinned weight {edge[0]} -> {edge[1]} must be > 0, got {value:g}")
        pinned[key] = float(value)
    if not pinned:
        raise ValueError("pin at least one weight (the homogeneous system fixes only ratios)")
    return pinned


def _adjacency(names: tuple[str, ...], leaders: tuple[str, ...], keys: list[Edge],
               weights: ArrayLike) -> Array:
    """A[i, j] = weight of the edge j → i (follower edges in both directions)."""
    index = {n: k for k, n in enumerate(names)}
    A = np.zeros((len(names), len(names)))
    for (a, b), v in zip(keys, np.asarray(weights, dtype=float), strict=True):
        A[index[b], index[a]] = v
        if a not in leaders:
            A[index[a], index[b]] = v
    return A


def _check_reachable(names: tuple[str, ...], leaders: tuple[str, ...], followers: list[str],
                     keys: list[Edge]) -> None:
    """Reject a follower no leader reaches: no weights can place it."""
    index = {n: k for k, n in enumerate(names)}
    flow = csr_matrix(_adjacency(names, leaders, keys, [1.0] * len(keys)).T)
    reached: set[int] = set()
    for ld in leaders:
        reached.update(int(k) for k in np.atleast_1d(
            breadth_first_order(flow, index[ld], directed=True, return_predecessors=False)))
    lost = [f for f in followers if index[f] not in reached]
    if lost:
        raise ValueError(f"follower(s) {', '.join(lost)} have no path from any leader "
                         f"({', '.join(leaders)})")


def _constraints(P: Mapping[str, Array], leaders: tuple[str, ...], followers: list[str],
                 keys: list[Edge], dim: int) -> Array:
    """M with M w = 0 ⇔ every follower row of L·P = 0: rows (follower, axis), columns edges."""
    M = np.zeros((len(followers) * dim, len(keys)))
    frow = {f: k for k, f in enumerate(followers)}
    for c, (a, b) in enumerate(keys):
        d = P[b] - P[a]
        M[frow[b] * dim:(frow[b] + 1) * dim, c] += d
        if a not in leaders:
            M[frow[a] * dim:(frow[a] + 1) * dim, c] -= d
    return M


def _solve_free(M: Array, keys: list[Edge], pinned: Mapping[Edge, float],
                min_weight: float) -> tuple[Array, int]:
    """All weights (pins fixed, the rest least squares, bounded below if the minimum-norm
    solution has a weight under ``min_weight``) and the number of undetermined unknowns."""
    pin_cols = [c for c, k in enumerate(keys) if k in pinned]
    free_cols = [c for c in range(len(keys)) if c not in pin_cols]
    w = np.zeros(len(keys))
    for c in pin_cols:
        w[c] = pinned[keys[c]]
    rhs = -M[:, pin_cols] @ w[pin_cols]
    free_dims = 0
    if free_cols:
        Mf = M[:, free_cols]
        sol, *_ = np.linalg.lstsq(Mf, rhs, rcond=None)
        free_dims = len(free_cols) - int(np.linalg.matrix_rank(Mf))
        if np.any(sol < min_weight):
            res = lsq_linear(Mf, rhs, bounds=(min_weight, np.inf), method="bvls")
            sol = np.asarray(res.x)
        w[free_cols] = sol
    return w, free_dims


def solve_containment_weights(names: Sequence[str], leaders: Sequence[str],
                              positions_m: Mapping[str, Sequence[float]],
                              edges: Sequence[Edge], pins: Mapping[Edge, float],
                              *, tol_m: float = 1e-6, min_weight: float = 1e-3
                              ) -> ContainmentWeights:
    """Weights a_e > 0 of ``edges`` such that every follower row of L·P = 0 (P the positions).

    ``edges``: (sender, receiver); an edge from a leader is directed (leader → follower), an
    edge between followers is undirected (one weight, both directions; the paper's
    "undirected among the followers"); an edge into a leader is rejected (leaders only
    transmit). ``pins``: weights fixed beforehand (the paper fixes one to 1; the scale of the
    weights is free). The remaining weights solve the linear system in the least-squares
    sense; if unknowns are left undetermined (``free_dims`` > 0) the minimum-norm solution is
    taken, or, if that has a weight below ``min_weight``, the least-squares solution within
    ``[min_weight, ∞)`` (scipy ``lsq_linear``). ``ValueError`` when the residual exceeds
    ``tol_m`` (no positive weights place the followers at their positions with these edges)
    or a follower has no path from any leader.
    """
    names, leaders = tuple(names), tuple(leaders)
    followers = _check_robots(names, leaders, positions_m)
    P = {n: np.asarray(positions_m[n], dtype=float) for n in names}
    dim = len(next(iter(P.values())))
    keys = _edge_keys(names, leaders, edges)
    pinned = _pinned(keys, leaders, pins)
    _check_reachable(names, leaders, followers, keys)
    M = _constraints(P, leaders, followers, keys, dim)
    w, free_dims = _solve_free(M, keys, pinned, min_weight)
    residual = float(np.max(np.abs(M @ w))) if M.size else 0.0
    if residual > tol_m:
        raise ValueError(f"no positive edge weights place every follower at its desired position "
                         f"with these edges (residual {residual:.3g} m > {tol_m:g} m): a "
                         f"follower must lie inside the hull of the robots it listens to")
    A = _adjacency(names, leaders, keys, w)
    return ContainmentWeights(names, leaders, A, dict(zip(keys, (float(v) for v in w),
                                                          strict=True)), residual, free_dims)


# ---------------------------------------------------------------------------------------------
# containment law (eq. 6, reconstructed)


def sigm(x: ArrayLike, eps: float) -> Array:
    """sigm(x) = x / (|x| + ε) per component: a smooth sgn, |sigm| < 1."""
    xa = np.asarray(x, dtype=float)
    return np.asarray(xa / (np.abs(xa) + eps))


def switch(x: ArrayLike, kind: SwitchKind, eps: float) -> Array:
    """The switching function of the law: ``sigm`` (the paper's), ``sgn`` (Cao et al.) or
    ``none`` (zero: the switching term removed, the negative control)."""
    if kind == "none":
        return np.zeros_like(np.asarray(x, dtype=float))
    if kind == "sgn":
        return np.asarray(np.sign(np.asarray(x, dtype=float)))
    return sigm(x, eps)


@dataclass(frozen=True)
class ContainmentParams:
    """α, β [m/s²], γ [1/s], ε of sigm and the switching kind."""

    alpha_s: float = 1.0
    beta_m_s2: float = 0.1
    gamma_1_s: float = 1.0
    eps: float = 0.05
    kind: SwitchKind = "sigm"


def containment_accel_m_s2(r_i: ArrayLike, v_i: ArrayLike, r_nbrs: ArrayLike,
                           v_nbrs: ArrayLike, a_row: ArrayLike,
                           p: ContainmentParams) -> Array:
    """u_i of eq. 6 for one follower: r, v shape (d,), neighbours (n, d), weights (n,)."""
    r = np.asarray(r_i, dtype=float)
    v = np.asarray(v_i, dtype=float)
    rn = np.asarray(r_nbrs, dtype=float).reshape(-1, r.size)
    vn = np.asarray(v_nbrs, dtype=float).reshape(-1, r.size)
    a = np.asarray(a_row, dtype=float).reshape(-1, 1)
    dr = (a * (r - rn)).sum(axis=0)
    dv = (a * (v - vn)).sum(axis=0)
    return np.asarray(-(dr + p.alpha_s * dv) - p.beta_m_s2 * switch(p.gamma_1_s * dr + dv,
                                                                    p.kind, p.eps))


def total_variation(x: ArrayLike) -> float:
    """Σ |x_{k+1} − x_k| of a sampled signal (the chattering measure)."""
    xa = np.asarray(x, dtype=float)
    return float(np.abs(np.diff(xa)).sum()) if xa.size > 1 else 0.0


# ---------------------------------------------------------------------------------------------
# mobile manipulator kinematics (eqs. 1-2)


@dataclass(frozen=True)
class ArmGeometry:
    """a, l1, l2, l3 [m] (P5 §5)."""

    a_m: float = 0.2
    l1_m: float = 0.383
    l2_m: float = 0.233
    l3_m: float = 0.203


def effector_m(x_m: float, y_m: float, psi_rad: float, q_rad: Sequence[float],
               g: ArmGeometry) -> Array:
    """h(q) [m; world frame] of the wheel centroid (x, y), heading ψ and joints q1..q3."""
    q1, q2, q3 = (float(v) for v in q_rad)
    reach = g.l2_m * math.cos(q2) + g.l3_m * math.cos(q2 + q3)
    return np.array([x_m + g.a_m * math.cos(psi_rad) + math.cos(q1 + psi_rad) * reach,
                     y_m + g.a_m * math.sin(psi_rad) + math.sin(q1 + psi_rad) * reach,
                     g.l1_m + g.l2_m * math.sin(q2) + g.l3_m * math.sin(q2 + q3)])


def jacobian(psi_rad: float, q_rad: Sequence[float], g: ArmGeometry) -> Array:
    """J (3×5) with ḣ = J [u, ω, q̇1, q̇2, q̇3]ᵀ (u forward speed of the wheel centroid)."""
    q1, q2, q3 = (float(v) for v in q_rad)
    c, s = math.cos(q1 + psi_rad), math.sin(q1 + psi_rad)
    reach = g.l2_m * math.cos(q2) + g.l3_m * math.cos(q2 + q3)
    d2 = -g.l2_m * math.sin(q2) - g.l3_m * math.sin(q2 + q3)
    d3 = -g.l3_m * math.sin(q2 + q3)
    z2 = g.l2_m * math.cos(q2) + g.l3_m * math.cos(q2 + q3)
    z3 = g.l3_m * math.cos(q2 + q3)
    cp, sp = math.cos(psi_rad), math.sin(psi_rad)
    return np.array([[cp, -g.a_m * sp - s * reach, -s * reach, c * d2, c * d3],
                     [sp, g.a_m * cp + c * reach, c * reach, s * d2, s * d3],
                     [0.0, 0.0, 0.0, z2, z3]])


@dataclass(frozen=True)
class KinematicParams:
    """Pseudo-inverse kinematic control (our choices, papers.md leaves them open).

    ``weights``: W of the weighted pseudo-inverse J# = W⁻¹Jᵀ(JW⁻¹Jᵀ)⁻¹ over (u, ω, q̇1..3):
    a larger weight makes that coordinate move less. ``posture_rad``/``posture_gain_1_s``:
    a null-space term (I − J#J) k (q* − q) on the arm joints keeps the arm away from its
    stretched singularity (Andaluz-style redundancy resolution). ``damping``: λ² added to
    JW⁻¹Jᵀ (damped least squares) near singular configurations.
    """

    weights: tuple[float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 1.0)
    posture_rad: tuple[float, float, float] = (0.0, 0.3, -1.2)
    posture_gain_1_s: float = 1.0
    damping: float = 1e-4


def kinematic_control(psi_rad: float, q_rad: Sequence[float], hdot_ref_m_s: ArrayLike,
                      g: ArmGeometry, p: KinematicParams) -> Array:
    """[u_c, ω_c, q̇1, q̇2, q̇3] = J# ḣ_ref + (I − J#J) ν, ν the posture term on the arm."""
    J = jacobian(psi_rad, q_rad, g)
    Winv = np.diag(1.0 / np.asarray(p.weights, dtype=float))
    JW = J @ Winv
    Jpinv = JW.T @ np.linalg.inv(J @ JW.T + p.damping * np.eye(3))
    nu = np.zeros(5)
    nu[2:] = p.posture_gain_1_s * (np.asarray(p.posture_rad) - np.asarray(q_rad, dtype=float))
    return np.asarray(Jpinv @ np.asarray(hdot_ref_m_s, dtype=float)
                      + (np.eye(5) - Jpinv @ J) @ nu)


# ---------------------------------------------------------------------------------------------
# platform dynamic compensation (eq. 15)


@dataclass(frozen=True)
class DynamicParams:
    """θ1..θ6 of the De la Cruz-Carelli model, gains k_u, k_ω, sigm ε, Pioneer limits."""

    theta: tuple[float, float, float, float, float, float] = (0.2604, 0.2509, -0.000499,
                                                              0.9965, 0.00263, 1.0768)
    k_u: float = 2.0
    k_w: float = 2.0
    eps: float = 0.1
    max_u_m_s: float = 1.2
    max_w_rad_s: float = 5.24


def clamp_platform(u_m_s: float, w_rad_s: float, max_u: float, max_w: float
                   ) -> tuple[float, float]:
    return (max(-max_u, min(max_u, u_m_s)), max(-max_w, min(max_w, w_rad_s)))


def dynamic_compensation_request(v_c: ArrayLike, vdot_c: ArrayLike, v: ArrayLike,
                                 p: DynamicParams) -> Array:
    """[u_ref, ω_ref] = H(v̇_c + K sigm(v_c − v)) + C(v) v, NOT clamped (what eq. 15 asks).

    H = diag(θ1, θ2), C(v) = [[θ4, −θ3 ω], [θ5 ω, θ6]] (De la Cruz & Carelli 2006): with an exact
    model the velocity error obeys ṽ̇ = −K sigm(ṽ), so v → v_c.
    """
    t1, t2, t3, t4, t5, t6 = p.theta
    vc = np.asarray(v_c, dtype=float)
    vd = np.asarray(vdot_c, dtype=float)
    u, w = (float(x) for x in np.asarray(v, dtype=float))
    err = vc - np.array([u, w])
    sig = vd + np.array([p.k_u, p.k_w]) * sigm(err, p.eps)
    return np.array([t1 * sig[0] + t4 * u - t3 * w * w, t2 * sig[1] + t5 * u * w + t6 * w])


def dynamic_compensation(v_c: ArrayLike, vdot_c: ArrayLike, v: ArrayLike,
                         p: DynamicParams) -> Array:
    """``dynamic_compensation_request`` clamped to the Pioneer limits (what is sent)."""
    ref = dynamic_compensation_request(v_c, vdot_c, v, p)
    return np.array(clamp_platform(float(ref[0]), float(ref[1]), p.max_u_m_s, p.max_w_rad_s))
