"""Paper P1's formation controllers (CA, NFC, ANFFC) for head-point differential-drive robots.

Pure functions of arrays: per follower, the x and y axes are handled together as arrays of
shape (2,) (errors, sliding variables) or (2, n) (fuzzy parameters per axis). Adaptive state is
an explicit frozen dataclass; a step returns the new state instead of mutating anything.

Reconstructions (papers.md §P1): CA is first-order leader-following consensus without leader
feed-forward; the ANFFC adaptive laws carry the Lyapunov-consistent signs
dÊ = r1|S|, dĈ = −r2 S Gᵀθ̂, dσ̂ = −r3 S Hᵀθ̂, dθ̂ = −r4 S ξ̂, integrated by forward Euler once
per period; the error integral of S = c1 e + c2 ∫e is the rectangle rule including the current
sample (I_k = I_{k−1} + e_k dt).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.control.fuzzy import centroid_output, firing_gradients

Array = NDArray[np.float64]
RobustKind = Literal["sgn", "boundary"]
NfcLaw = Literal["direct", "eq21"]
SaturationKind = Literal["scale", "clip", "none"]

# ---------------------------------------------------------------------------------------------
# head-point kinematics (eqs. 6-9)


def head_point_m(x_m: float, y_m: float, theta_rad: float, head_offset_m: float) \
        -> tuple[float, float]:
    """Head point (x_h, y_h) = centre + l_h (cos φ, sin φ)."""
    return (x_m + head_offset_m * math.cos(theta_rad), y_m + head_offset_m * math.sin(theta_rad))


def head_jacobian(theta_rad: float, wheel_radius_m: float, half_axle_m: float,
                  head_offset_m: float) -> Array:
    """T(φ) of eq. 9: [ẋ_h, ẏ_h]ᵀ = T(φ) [ω_L, ω_R]ᵀ, with l = 0.5 l_h / l_w."""
    r = wheel_radius_m
    lr = r * 0.5 * head_offset_m / half_axle_m
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    return np.array([[0.5 * r * c + lr * s, 0.5 * r * c - lr * s],
                     [0.5 * r * s - lr * c, 0.5 * r * s + lr * c]])


def wheel_speeds_rad_s(ux_m_s: float, uy_m_s: float, theta_rad: float, wheel_radius_m: float,
                       half_axle_m: float, head_offset_m: float) -> tuple[float, float]:
    """T(φ)⁻¹ [u_x, u_y]ᵀ in closed form (det T = r² l ≠ 0 for every heading)."""
    r = wheel_radius_m
    lr = r * 0.5 * head_offset_m / half_axle_m
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    forward = c * ux_m_s + s * uy_m_s     # centre speed v
    lateral = -s * ux_m_s + c * uy_m_s    # head-point speed across the heading = l_h ω
    return (forward / r - lateral / (2.0 * lr), forward / r + lateral / (2.0 * lr))


def saturate_wheels(left_rad_s: float, right_rad_s: float, max_rad_s: float,
                    kind: SaturationKind = "scale") -> tuple[float, float, bool]:
    """Respect the wheel-speed limit; returns (left, right, saturated).

    ``scale`` divides both wheels by the same factor, so the head point keeps the commanded
    direction (only slower); ``clip`` clamps each wheel as the firmware does (bends the
    direction); ``none`` leaves them (the plant or firmware clamps).
    """
    peak = max(abs(left_rad_s), abs(right_rad_s))
    if not math.isfinite(max_rad_s) or peak <= max_rad_s or kind == "none":
        return left_rad_s, right_rad_s, peak > max_rad_s
    if kind == "scale":
        f = max_rad_s / peak
        return left_rad_s * f, right_rad_s * f, True
    return (max(-max_rad_s, min(max_rad_s, left_rad_s)),
            max(-max_rad_s, min(max_rad_s, right_rad_s)), True)


# ---------------------------------------------------------------------------------------------
# errors (eq. 12) and sliding variable (eq. 13)


def formation_error_m(own_xy_m: ArrayLike, own_offset_m: ArrayLike,
                      neighbours: Sequence[tuple[float, ArrayLike, ArrayLike]],
                      b_i: float = 0.0, leader_xy_m: ArrayLike | None = None,
                      leader_offset_m: ArrayLike | None = None) -> Array:
    """e_i = Σ_j a_ij[(z_i − p_i) − (z_j − p_j)] + b_i[(z_i − p_i) − (z_n − p_n)], shape (2,).

    ``neighbours`` lists ``(a_ij, z_j, p_j)`` of the follower neighbours.
    """
    xi = np.asarray(own_xy_m, dtype=float) - np.asarray(own_offset_m, dtype=float)
    e = np.zeros(2)
    for a_ij, z_j, p_j in neighbours:
        e += a_ij * (xi - (np.asarray(z_j, dtype=float) - np.asarray(p_j, dtype=float)))
    if b_i:
        if leader_xy_m is None or leader_offset_m is None:
            raise ValueError("b_i > 0 needs the leader's position and offset")
        e += b_i * (xi - (np.asarray(leader_xy_m, dtype=float)
                          - np.asarray(leader_offset_m, dtype=float)))
    return e


def formation_errors_m(Z_m: ArrayLike, P_m: ArrayLike, A_ff: ArrayLike, b: ArrayLike,
                       z_leader_m: ArrayLike, p_leader_m: ArrayLike) -> Array:
    """All followers' errors at once: Z, P of shape (..., n, 2), leader (..., 2) → (..., n, 2).

    Equals [(L̄ + B) ⊗ I₂](Z − P) − (b ⊗ I₂)(z_n − p_n).
    """
    Xi = np.asarray(Z_m, dtype=float) - np.asarray(P_m, dtype=float)
    xin = np.asarray(z_leader_m, dtype=float) - np.asarray(p_leader_m, dtype=float)
    A_ff = np.asarray(A_ff, dtype=float)
    b = np.asarray(b, dtype=float)
    Lb = np.diag(A_ff.sum(axis=1) + b) - A_ff
    return np.asarray(np.einsum("ij,...jd->...id", Lb, Xi) - b[:, None] * xin[..., None, :])


def integrate_error(integral_m_s: Array, e_m: Array, dt_s: float) -> Array:
    """Rectangle rule including the current sample: I_k = I_{k−1} + e_k dt."""
    return np.asarray(integral_m_s + e_m * dt_s)


def sliding_variable(e_m: Array, integral_m_s: Array, c1: float, c2: float) -> Array:
    """S = c1 e + c2 ∫e dt (eq. 13)."""
    return np.asarray(c1 * e_m + c2 * integral_m_s)


# ---------------------------------------------------------------------------------------------
# CA: conventional consensus (reconstructed)


@dataclass(frozen=True)
class CAParams:
    """First-order leader-following consensus gain k [1/s]."""

    k_1_s: float = 1.0


def ca_velocity_m_s(e_m: ArrayLike, params: CAParams) -> Array:
    """u_i = −k Σ_j a_ij(ξ_i − ξ_j) − k b_i(ξ_i − ξ_n) = −k e_i (no leader feed-forward)."""
    return np.asarray(-params.k_1_s * np.asarray(e_m, dtype=float))


# ---------------------------------------------------------------------------------------------
# NFC: fixed neuro-fuzzy controller on S


@dataclass(frozen=True)
class NFCParams:
    """Fixed 6-set NFC: centres, widths, singletons θ (paired with the centres, NB…PB).

    ``law="direct"``: the head-point velocity is u_i = g_i·θᵀξ(S_i), a fuzzy PI on e without
    leader or neighbour feed-forward, with g_i = scale / (c1 (b_i + Σ_j a_ij)) when
    ``normalise`` (eq. 21's factor, so that the fixed fuzzy term drives Ṡ_i as in the ANFFC)
    or g_i = scale otherwise. ``law="eq21"``: the NFC output enters eq. 21 (feed-forward, no
    adaptation, no robust term) — an ablation of the ANFFC, not the paper's NFC baseline.
    """

    c1: float = 3.0
    c2: float = 2.0
    centres: tuple[float, ...] = (-1.0, -0.67, -0.33, 0.33, 0.67, 1.0)
    sigmas: tuple[float, ...] = (0.5,) * 6
    theta: tuple[float, ...] = (1.0, 0.67, 0.33, -0.33, -0.67, -1.0)
    output_scale_m_s: float = 1.0
    law: NfcLaw = "direct"
    normalise: bool = True


@dataclass(frozen=True)
class IntegralState:
    """The error integral ∫e dt per axis [m·s]."""

    integral_m_s: Array

    @classmethod
    def zero(cls) -> IntegralState:
        return cls(np.zeros(2))


def nfc_output(S: ArrayLike, params: NFCParams) -> Array:
    """scale · θᵀξ(S), per axis (S of shape (2,)) [m/s]."""
    return np.asarray(params.output_scale_m_s
                      * centroid_output(S, params.centres, params.sigmas, params.theta))


def nfc_step(state: IntegralState, e_m: Array, params: NFCParams, dt_s: float,
             degree: float = 1.0) -> tuple[Array, Array, IntegralState]:
    """One period of the direct NFC: (u [m/s], S, new state); ``degree`` = b_i + Σ_j a_ij."""
    integral = integrate_error(state.integral_m_s, e_m, dt_s)
    S = sliding_variable(e_m, integral, params.c1, params.c2)
    u = nfc_output(S, params)
    if params.normalise:
        u = u / (params.c1 * degree)
    return np.asarray(u), S, IntegralState(integral)


# ---------------------------------------------------------------------------------------------
# ANFFC


@dataclass(frozen=True)
class ANFFCParams:
    """ANFFC gains and initial values (paper §5.A); ``robust`` chooses sgn or a boundary layer.

    ``boundary_width`` φ [same unit as S]: sgn(S) is replaced by sat(S/φ) when robust is
    "boundary". ``sigma_min`` keeps the adapted widths positive (the paper's laws do not).
    """

    c1: float = 3.0
    c2: float = 2.0
    r1: float = 0.03
    r2: float = 0.19
    r3: float = 0.19
    r4: float = 0.19
    E0: float = 0.0
    centres0: tuple[float, ...] = (-1.0, -0.67, -0.33, 0.33, 0.67, 1.0)
    sigmas0: tuple[float, ...] = (0.5,) * 6
    theta0: tuple[float, ...] = (1.0, 0.67, 0.33, -0.33, -0.67, -1.0)
    robust: RobustKind = "sgn"
    boundary_width: float = 0.05
    sigma_min: float = 0.05


@dataclass(frozen=True)
class ANFFCState:
    """Per follower, both axes: ∫e [m·s] (2,), Ê (2,), Ĉ, σ̂, θ̂ (2, n)."""

    integral_m_s: Array
    E_hat: Array
    C_hat: Array
    sigma_hat: Array
    theta_hat: Array

    @classmethod
    def initial(cls, params: ANFFCParams) -> ANFFCState:
        return cls(integral_m_s=np.zeros(2), E_hat=np.full(2, params.E0),
                   C_hat=np.tile(np.asarray(params.centres0, dtype=float), (2, 1)),
                   sigma_hat=np.tile(np.asarray(params.sigmas0, dtype=float), (2, 1)),
                   theta_hat=np.tile(np.asarray(params.theta0, dtype=float), (2, 1)))


def robust_term(S: ArrayLike, E_hat: ArrayLike, kind: RobustKind = "sgn",
                boundary_width: float = 0.05) -> Array:
    """u_c = −Ê sgn(S), or −Ê sat(S/φ) with a boundary layer of width φ."""
    S = np.asarray(S, dtype=float)
    E_hat = np.asarray(E_hat, dtype=float)
    if kind == "sgn":
        return np.asarray(-E_hat * np.sign(S))
    if kind == "boundary":
        return np.asarray(-E_hat * np.clip(S / boundary_width, -1.0, 1.0))
    raise ValueError(f"unknown robust term '{kind}' (sgn or boundary)")


@dataclass(frozen=True)
class ANFFCLocal:
    """A follower's local part of eq. 21/35 for one period, before the coupled solve.

    ``bracket_m_s`` is R_i = û_NFC + u_c − c2 e_i + c1 b_i u_n per axis, so that
    c1 (d_i + b_i) u_i − c1 Σ_j a_ij u_j = R_i. ``next_state`` is the adapted state for the
    next period (the adaptation depends only on S and ξ, not on the solved command).
    """

    bracket_m_s: Array
    S: Array
    u_nfc_m_s: Array
    u_c_m_s: Array
    next_state: ANFFCState


def anffc_local(state: ANFFCState, e_m: Array, b_i: float, u_leader_m_s: ArrayLike,
                params: ANFFCParams, dt_s: float) -> ANFFCLocal:
    """The bracket of eq. 21 and the adaptive laws of eq. 25 (integrated over ``dt_s``)."""
    integral = integrate_error(state.integral_m_s, e_m, dt_s)
    S = sliding_variable(e_m, integral, params.c1, params.c2)
    xi, G, H = firing_gradients(S, state.C_hat, state.sigma_hat)
    u_nfc = np.sum(state.theta_hat * xi, axis=-1)
    u_c = robust_term(S, state.E_hat, params.robust, params.boundary_width)
    bracket = (u_nfc + u_c - params.c2 * e_m
               + params.c1 * b_i * np.asarray(u_leader_m_s, dtype=float))
    # eq. 25 with Lyapunov-consistent signs: every estimate moves so as to shrink S.
    dC = -params.r2 * S[:, None] * np.einsum("akm,ak->am", G, state.theta_hat)
    dsig = -params.r3 * S[:, None] * np.einsum("akm,ak->am", H, state.theta_hat)
    dtheta = -params.r4 * S[:, None] * xi
    dE = params.r1 * np.abs(S)
    nxt = replace(state, integral_m_s=integral,
                  E_hat=state.E_hat + dE * dt_s,
                  C_hat=state.C_hat + dC * dt_s,
                  sigma_hat=np.maximum(state.sigma_hat + dsig * dt_s, params.sigma_min),
                  theta_hat=state.theta_hat + dtheta * dt_s)
    return ANFFCLocal(bracket_m_s=np.asarray(bracket), S=S, u_nfc_m_s=np.asarray(u_nfc),
                      u_c_m_s=u_c, next_state=nxt)


def adaptation_effect_m_s(state: ANFFCState, local: ANFFCLocal, e_m: Array, b_i: float,
                          params: ANFFCParams, dt_s: float,
                          law: Callable[..., ANFFCLocal] | None = None) -> Array:
    """What one period of eq. 25 changed in the bracket of eq. 21 at this period's e and ∫e.

    The bracket recomputed with the adapted estimates (``local.next_state``, its ∫e reset to
    the old one) minus ``local.bracket_m_s``: Δ(û_NFC + u_c) as the law uses them [m/s] per
    axis. The Lyapunov argument behind eq. 25 needs S·Δ ≤ 0 (the adaptation moves the command
    against S). ``law`` is the local law used (default ``anffc_local``).
    """
    probe = replace(local.next_state, integral_m_s=state.integral_m_s)
    again = (law or anffc_local)(probe, e_m, b_i, np.zeros(2), params, dt_s)
    return np.asarray(again.bracket_m_s - local.bracket_m_s)


def coupled_matrix(A_ff: ArrayLike, b: ArrayLike, c1: float) -> Array:
    """c1 (L̄ + B) of eq. 35 (followers only)."""
    A_ff = np.asarray(A_ff, dtype=float)
    b = np.asarray(b, dtype=float)
    return np.asarray(c1 * (np.diag(A_ff.sum(axis=1) + b) - A_ff))


def solve_coupled_m_s(A_ff: ArrayLike, b: ArrayLike, c1: float, brackets_m_s: ArrayLike) -> Array:
    """U = [c1 (L̄ + B)]⁻¹ R per axis (eq. 35): brackets (n, 2) → commands (n, 2) [m/s].

    Raises ``ValueError`` when L̄ + B is singular (some follower has no path from the leader).
    """
    M = coupled_matrix(A_ff, b, c1)
    R = np.asarray(brackets_m_s, dtype=float)
    try:
        return np.asarray(np.linalg.solve(M, R))
    except np.linalg.LinAlgError:
        raise ValueError("c1(L̄+B) is singular: some follower has no path from the leader") \
            from None


def local_command_m_s(bracket_m_s: ArrayLike, c1: float, a_row: ArrayLike, b_i: float,
                      u_neighbours_m_s: ArrayLike) -> Array:
    """One row of eq. 21: u_i = [c1 (b_i + Σ a_ij)]⁻¹ [R_i + c1 Σ_j a_ij u_j].

    ``a_row`` (m,) weights of the follower neighbours whose commands ``u_neighbours`` (m, 2) are
    used (the solved ones, or their previous commands in the fully local mode).
    """
    a_row = np.asarray(a_row, dtype=float)
    deg = float(a_row.sum()) + b_i
    if deg <= 0:
        raise ValueError("a follower with no neighbours and no leader link cannot be commanded")
    u_nb = np.asarray(u_neighbours_m_s, dtype=float).reshape(len(a_row), 2)
    return np.asarray((np.asarray(bracket_m_s, dtype=float) + c1 * (a_row @ u_nb)) / (c1 * deg))
