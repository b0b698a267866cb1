"""Paper P3's joint controllers as pure step functions: PD, FLC (eq. 10) and ANFC.

Errors follow the paper: e = θ − θ_d, ė = θ̇ − θ̇_d, per joint; torques [N·m]. Every controller
returns its torque and diagnostics; the ANFC's adaptive gain is explicit state passed in and out.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SineReference:
    """θ_d(t) = amplitude · sin(2π f t) on every joint (eq. 1: 50° at 0.056 Hz)."""

    amplitude_rad: float = math.radians(50.0)
    frequency_hz: float = 0.056
    offset_rad: float = 0.0

    def at(self, t_s: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """θ_d, θ̇_d, θ̈_d at ``t_s`` (scalar → arrays of 2 joints; array → shape (2, N))."""
        w = 2 * math.pi * self.frequency_hz
        t = np.asarray(t_s, dtype=float)
        s, c = np.sin(w * t), np.cos(w * t)
        one = np.ones((2,) + t.shape)
        return (self.offset_rad + self.amplitude_rad * s * one,
                self.amplitude_rad * w * c * one,
                -self.amplitude_rad * w * w * s * one)


@dataclass(frozen=True)
class PdGains:
    """U = −(K_p e + K_d ė) with diagonal K_p [N·m/rad], K_d [N·m·s/rad] (eq. 5)."""

    kp: tuple[float, float]
    kd: tuple[float, float]


def pd_step(e_rad: np.ndarray, de_rad_s: np.ndarray, gains: PdGains) -> np.ndarray:
    """Eq. 5 with the sign chosen so that the torque opposes the error (e = θ − θ_d)."""
    return -(np.asarray(gains.kp) * e_rad + np.asarray(gains.kd) * de_rad_s)


@dataclass(frozen=True)
class FlcGains:
    """Eq. 10: u_i = −k_i [tanh(2 a_1i e_i) + tanh(2 a_2i ė_i)]; k [N·m], a1 [1/rad], a2 [s/rad]."""

    k: tuple[float, float]
    a1: tuple[float, float]
    a2: tuple[float, float]


def flc_step(e_rad: np.ndarray, de_rad_s: np.ndarray, gains: FlcGains,
             k: np.ndarray | None = None) -> np.ndarray:
    """The 4-rule Lyapunov fuzzy law in closed form; ``k`` overrides the gain (the ANFC's)."""
    kk = np.asarray(gains.k if k is None else k, dtype=float)
    return -kk * (np.tanh(2 * np.asarray(gains.a1) * e_rad)
                  + np.tanh(2 * np.asarray(gains.a2) * de_rad_s))


@dataclass(frozen=True)
class AdaptiveGain:
    """The lost eq. 15, reconstructed: dk_i/dt = γ_i (|e_i| + λ_i |ė_i|), k_i ∈ [k_min, k_max].

    γ [N·m/(rad·s)], λ [s]; k(0) is the FLC gain. The gain only grows while an error remains,
    as in the paper's Fig. 18 (a performance-index driven increase of the fuzzy gain).
    """

    gamma: tuple[float, float]
    lam: tuple[float, float]
    k_min: tuple[float, float]
    k_max: tuple[float, float]


@dataclass
class AnfcState:
    """The ANFC's adaptive state: current fuzzy gains k_i [N·m]."""

    k: np.ndarray


def anfc_init(flc: FlcGains) -> AnfcState:
    return AnfcState(k=np.asarray(flc.k, dtype=float).copy())


def anfc_step(e_rad: np.ndarray, de_rad_s: np.ndarray, tau_ff_nm: np.ndarray, state: AnfcState,
              flc: FlcGains, adapt: AdaptiveGain, dt_s: float) \
        -> tuple[np.ndarray, np.ndarray, AnfcState]:
    """u = τ_FF + u_FB(k); returns (u, u_FB, next state); k is updated after use (Euler)."""
    u_fb = flc_step(e_rad, de_rad_s, flc, state.k)
    dk = np.asarray(adapt.gamma) * (np.abs(e_rad) + np.asarray(adapt.lam) * np.abs(de_rad_s))
    k_next = np.clip(state.k + dk * dt_s, np.asarray(adapt.k_min), np.asarray(adapt.k_max))
    return np.asarray(tau_ff_nm) + u_fb, u_fb, AnfcState(k=k_next)


#: A feed-forward model: (θ1, θ̇1, θ2, θ̇2) → (τ_FF1, τ_FF2) [N·m].
FeedForward = Callable[[np.ndarray], np.ndarray]


def errors(q_rad: np.ndarray, dq_rad_s: np.ndarray, qd_rad: np.ndarray, dqd_rad_s: np.ndarray) \
        -> tuple[np.ndarray, np.ndarray]:
    """e = θ − θ_d and ė = θ̇ − θ̇_d (eqs. 3, 4)."""
    return np.asarray(q_rad) - qd_rad, np.asarray(dq_rad_s) - dqd_rad_s
