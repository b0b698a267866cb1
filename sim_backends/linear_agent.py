"""Paper P2's robot: a linear agent per axis, ẋ = A_ii x + B u + w, riding on its reference line.

Reconstruction of eq. 1 (papers.md §P2), ẋ_i = A_ii x_i + Σ_j A_ij [x_j(t − τ) − Δ_j] + B u_i:
- physics (this plant): A_ii x_i + B u_i, the robot's own error dynamics, one copy per axis;
- network (the agent): the interconnection Σ_j A_ij (…) needs neighbour states, which a robot
  only has through the network, τ late. So the agent computes it from what the bus delivered
  and hands it to the plant as the exogenous input w_i ∈ ℝ² (per axis), held over the period
  like u (zero-order hold). Δ_j, the offset between robot frames, is zero here: every state is
  already an error from the robot's own reference (its moving frame C_i).
State per axis: x = [x1, x2], x1 the offset from the reference point [m], x2 the model's second
state [m/s; the offset rate for the 4-robot double integrator]. The reference point moves along
the robot's line at a constant velocity; the robot's table position is reference + x1.
Each step integrates the held inputs exactly (matrix exponential of the augmented system).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import expm

from sim_backends.base import Plant

Array = NDArray[np.float64]
AXES = ("x", "y")


@dataclass(frozen=True)
class MovingReference:
    """A reference point p0 + v t [m; table frame] moving at velocity v [m/s]."""

    x0_m: float
    y0_m: float
    vx_m_s: float
    vy_m_s: float

    def at(self, t_s: float) -> tuple[float, float]:
        return self.x0_m + self.vx_m_s * t_s, self.y0_m + self.vy_m_s * t_s


class LinearAgent(Plant):
    """Per axis ẋ = A x + B u + w (A 2×2, B 2-vector); inputs held constant over a step."""

    def __init__(self, A: ArrayLike, B: ArrayLike, reference: MovingReference,
                 x_m: float, y_m: float, x2_m_s: tuple[float, float] = (0.0, 0.0)) -> None:
        self.A = np.asarray(A, dtype=float).reshape(2, 2)
        self.B = np.asarray(B, dtype=float).reshape(2)
        if not (np.all(np.isfinite(self.A)) and np.all(np.isfinite(self.B))):
            raise ValueError("A and B must be finite")
        self.reference = reference
        self.t_s = 0.0
        rx, ry = reference.at(0.0)
        # rows: axes x, y; columns: x1 [m], x2 [m/s]
        self.state = np.array([[x_m - rx, x2_m_s[0]], [y_m - ry, x2_m_s[1]]], dtype=float)
        self.u = np.zeros(2)          # per axis, along B
        self.w = np.zeros((2, 2))     # per axis, the interconnection input
        self._discrete: dict[float, tuple[Array, Array]] = {}

    def set_input(self, axis: int, u: float, w: ArrayLike = (0.0, 0.0)) -> None:
        """Hold control ``u`` and interconnection ``w`` (2,) on ``axis`` (0 = x, 1 = y)."""
        self.u[axis] = float(u)
        self.w[axis] = np.asarray(w, dtype=float).reshape(2)

    def _zoh(self, dt_s: float) -> tuple[Array, Array]:
        """Φ = e^{A dt}, Γ = ∫₀^dt e^{A s} ds: x⁺ = Φ x + Γ (B u + w)."""
        cached = self._discrete.get(dt_s)
        if cached is None:
            M = np.zeros((4, 4))
            M[:2, :2] = self.A
            M[:2, 2:] = np.eye(2)
            E = expm(M * dt_s)
            cached = (E[:2, :2].copy(), E[:2, 2:].copy())
            self._discrete[dt_s] = cached
        return cached

    def step(self, dt_s: float) -> None:
        Phi, Gam = self._zoh(dt_s)
        for a in range(2):
            drive = self.B * self.u[a] + self.w[a]
            self.state[a] = Phi @ self.state[a] + Gam @ drive
        self.t_s += dt_s

    def position_m(self) -> tuple[float, float]:
        rx, ry = self.reference.at(self.t_s)
        return rx + float(self.state[0, 0]), ry + float(self.state[1, 0])

    def truth(self) -> dict[str, float]:
        x_m, y_m = self.position_m()
        rx, ry = self.reference.at(self.t_s)
        return {"x_m": x_m, "y_m": y_m,
                "ex_m": float(self.state[0, 0]), "ex2_m_s": float(self.state[0, 1]),
                "ey_m": float(self.state[1, 0]), "ey2_m_s": float(self.state[1, 1]),
                "xref_m": rx, "yref_m": ry}
