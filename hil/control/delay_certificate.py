"""Stability certificates of a linear system with one constant delay: pure functions of arrays.

The system (stacked over every robot and state, one axis):

    ẋ(t) = A0 x(t) + A1 x(t − τ)                                    (continuous)

and as the runner executes it, sampled every T with the inputs held (zero-order hold) and the
delayed term a sample d = τ/T periods old:

    x[k+1] = D0 x[k] + D1 x[k − d],   D0 = Φ + Γ (A0 − A_p),  D1 = Γ A1,
    Φ = e^{A_p T}, Γ = ∫₀^T e^{A_p s} ds,

A_p being the part of A0 the plant integrates itself (its own dynamics) and A0 − A_p, A1 what a
controller adds from samples. Certificates:

- ``spectral_radius``: of the lifted matrix on z[k] = [x[k], …, x[k − d]]; the sampled delay
  system is asymptotically stable iff it is below 1 (necessary and sufficient);
- ``max_stable_delay``: the largest d·T such that every delay 0, T, …, d·T is stable;
- ``lk_lmi_feasible``: the delay-dependent Lyapunov–Krasovskii LMI with Jensen's bound for the
  continuous system (sufficient only): P, Q, R ≻ 0 with
      [[P A0 + A0ᵀP + Q − R, P A1 + R], [·, −Q − R]] + τ² [A0 A1]ᵀ R [A0 A1] ≺ 0
  (V = xᵀPx + ∫_{t−τ}^t xᵀQx + τ ∫_{−τ}^0 ∫_{t+θ}^t ẋᵀRẋ; Fridman, Introduction to
  Time-Delay Systems, 2014, §3.6). Solved with cvxpy (open-source solver).

Known answers (tests/test_delay_certificate.py): x[k+1] = x[k] − α x[k − d] is stable iff
0 < α < 2 sin(π / (2(2d + 1))); ẋ = −a x(t − τ) is stable iff aτ < π/2, and the Jensen LMI is
feasible only below that (it is conservative: feasible up to aτ = √2, not π/2).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import expm

Array = NDArray[np.float64]


def sampled_matrices(A0: ArrayLike, A1: ArrayLike, A_plant: ArrayLike, period_s: float) \
        -> tuple[Array, Array]:
    """(D0, D1) of the sampled delay system (see the module doc)."""
    A0_, A1_, Ap = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (A0, A1, A_plant))
    n = Ap.shape[0]
    aug = np.zeros((2 * n, 2 * n))
    aug[:n, :n] = Ap
    aug[:n, n:] = np.eye(n)
    E = expm(aug * period_s)
    Phi, Gam = E[:n, :n], E[:n, n:]
    return np.asarray(Phi + Gam @ (A0_ - Ap)), np.asarray(Gam @ A1_)


def lifted_matrix(D0: ArrayLike, D1: ArrayLike, d: int) -> Array:
    """The companion matrix of x[k+1] = D0 x[k] + D1 x[k − d] on [x[k], …, x[k − d]]."""
    D0_, D1_ = np.atleast_2d(np.asarray(D0, dtype=float)), np.atleast_2d(np.asarray(D1, float))
    if d < 0:
        raise ValueError(f"the delay must be >= 0 periods, got {d}")
    n = D0_.shape[0]
    if d == 0:
        return np.asarray(D0_ + D1_)
    L = np.zeros((n * (d + 1), n * (d + 1)))
    L[:n, :n] = D0_
    L[:n, n * d:] = D1_
    L[n:, :n * d] = np.eye(n * d)
    return L


def spectral_radius(D0: ArrayLike, D1: ArrayLike, d: int) -> float:
    """Largest |eigenvalue| of the lifted sampled delay system (stable iff < 1)."""
    return float(np.max(np.abs(np.linalg.eigvals(lifted_matrix(D0, D1, d)))))


def max_stable_delay(D0: ArrayLike, D1: ArrayLike, period_s: float, max_delay_s: float,
                     step: int = 5) -> float:
    """The largest τ = d·T below the first unstable delay (radius ≥ 1) on the grid 0, step·T,
    2·step·T, … refined period by period; ``math.inf`` if none up to ``max_delay_s``; −1 if τ = 0
    is unstable. (An unstable window narrower than ``step`` periods could be missed.)"""
    d_max = int(round(max_delay_s / period_s))
    stable_to = -1
    for d in [*range(0, d_max + 1, step), d_max]:
        if spectral_radius(D0, D1, d) >= 1.0:
            break
        stable_to = d
    else:
        return math.inf
    for d in range(stable_to + 1, d_max + 1):
        if spectral_radius(D0, D1, d) >= 1.0:
            return (d - 1) * period_s if d else -1.0
    return math.inf


def lk_lmi_feasible(A0: ArrayLike, A1: ArrayLike, tau_s: float, margin: float = 1e-6) -> bool:
    """The continuous Jensen Lyapunov–Krasovskii LMI at delay ``tau_s`` (module doc) feasible?

    Homogeneous in (P, Q, R), so normalised by trace(P) = n; strictness by ``margin``."""
    import cvxpy as cp

    A0_, A1_ = np.atleast_2d(np.asarray(A0, dtype=float)), np.atleast_2d(np.asarray(A1, float))
    n = A0_.shape[0]
    P, Q, R = (cp.Variable((n, n), symmetric=True) for _ in range(3))
    G = np.hstack([A0_, A1_])
    top = cp.hstack([P @ A0_ + A0_.T @ P + Q - R, P @ A1_ + R])
    bot = cp.hstack([A1_.T @ P + R, -Q - R])
    M = cp.vstack([top, bot]) + tau_s ** 2 * (G.T @ R @ G)
    M = (M + M.T) / 2
    eye = np.eye(n)
    cons = [P >> margin * eye, Q >> margin * eye, R >> margin * eye,
            M << -margin * np.eye(2 * n), cp.trace(P) == n]
    prob = cp.Problem(cp.Minimize(0), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError:
        prob.solve(solver=cp.SCS)
    return prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and _holds(P, Q, R, M, margin)


def _holds(P: object, Q: object, R: object, M: object, margin: float) -> bool:
    """The solver's answer re-checked on the eigenvalues (an inaccurate 'optimal' is refused)."""
    vals = [np.asarray(getattr(v, "value", None)) for v in (P, Q, R, M)]
    if any(v is None or v.shape == () for v in vals):
        return False
    p, q, r, m = vals
    pos = min(float(np.linalg.eigvalsh(x).min()) for x in (p, q, r))
    return pos > 0 and float(np.linalg.eigvalsh((m + m.T) / 2).max()) < 0
