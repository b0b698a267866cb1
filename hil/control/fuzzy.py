"""Single-input neuro-fuzzy inference: Gaussian sets, singleton outputs (paper P1, eqs. 15-18).

``firing`` gives the normalised firing vector ξ(S) = μ(S) / Σμ(S), so the centroid
(weighted-mean) output of singletons θ is θᵀξ; ``firing_gradients`` adds G = ∂ξ/∂C and
H = ∂ξ/∂σ (row k is the gradient of ξ_k). Everything broadcasts over leading batch axes:
``s`` of shape (...,), centres and sigmas of shape (..., n).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def _prepare(s: ArrayLike, centres: ArrayLike, sigmas: ArrayLike) -> tuple[Array, Array, Array]:
    s_arr = np.asarray(s, dtype=float)[..., None]
    c, sig = np.broadcast_arrays(np.asarray(centres, dtype=float),
                                 np.asarray(sigmas, dtype=float))
    if np.any(sig <= 0):
        raise ValueError("Gaussian widths (sigma) must be > 0")
    return s_arr, c, sig


def gaussian_mf(s: ArrayLike, centres: ArrayLike, sigmas: ArrayLike) -> Array:
    """Membership grades μ_k = exp(-½((s − c_k)/σ_k)²), shape (..., n)."""
    s_arr, c, sig = _prepare(s, centres, sigmas)
    return np.asarray(np.exp(-0.5 * ((s_arr - c) / sig) ** 2))


def firing(s: ArrayLike, centres: ArrayLike, sigmas: ArrayLike) -> Array:
    """Normalised firing strengths ξ_k = μ_k / Σ_j μ_j (sum 1), shape (..., n).

    Computed as a softmax of the log-memberships, so it stays finite far outside the centres
    (where every μ_k underflows) and tends to the one-hot vector of the nearest set.
    """
    s_arr, c, sig = _prepare(s, centres, sigmas)
    log_mu = -0.5 * ((s_arr - c) / sig) ** 2
    log_mu = log_mu - log_mu.max(axis=-1, keepdims=True)
    mu = np.exp(log_mu)
    return np.asarray(mu / mu.sum(axis=-1, keepdims=True))


def centroid_output(s: ArrayLike, centres: ArrayLike, sigmas: ArrayLike,
                    singletons: ArrayLike) -> Array:
    """The weighted-mean (centroid of singletons) output θᵀξ(s), shape (...)."""
    xi = firing(s, centres, sigmas)
    return np.asarray(np.sum(xi * np.asarray(singletons, dtype=float), axis=-1))


def firing_gradients(s: ArrayLike, centres: ArrayLike,
                     sigmas: ArrayLike) -> tuple[Array, Array, Array]:
    """ξ and its Jacobians G[k, m] = ∂ξ_k/∂c_m, H[k, m] = ∂ξ_k/∂σ_m, shapes (..., n, n).

    With ∂μ_m/∂c_m = μ_m (s − c_m)/σ_m² and ∂μ_m/∂σ_m = μ_m (s − c_m)²/σ_m³,
    ∂ξ_k/∂p_m = ξ_k (δ_km − ξ_m) (∂μ_m/∂p_m)/μ_m.
    """
    s_arr, c, sig = _prepare(s, centres, sigmas)
    xi = firing(s, centres, sigmas)
    d = s_arr - c
    dlog_dc = d / sig**2           # ∂ log μ_m / ∂c_m
    dlog_dsig = d**2 / sig**3      # ∂ log μ_m / ∂σ_m
    n = c.shape[-1]
    eye = np.eye(n)
    # base[k, m] = ξ_k (δ_km − ξ_m)
    base = xi[..., :, None] * (eye - xi[..., None, :])
    G = base * dlog_dc[..., None, :]
    H = base * dlog_dsig[..., None, :]
    return xi, np.asarray(G), np.asarray(H)


def output_gradients(s: ArrayLike, centres: ArrayLike, sigmas: ArrayLike,
                     singletons: ArrayLike) -> tuple[Array, Array, Array, Array]:
    """Output u = θᵀξ and its gradients ∂u/∂C = Gᵀθ, ∂u/∂σ = Hᵀθ, ∂u/∂θ = ξ."""
    xi, G, H = firing_gradients(s, centres, sigmas)
    theta = np.asarray(singletons, dtype=float)
    u = np.sum(xi * theta, axis=-1)
    du_dc = np.einsum("...km,...k->...m", G, theta)
    du_dsig = np.einsum("...km,...k->...m", H, theta)
    return np.asarray(u), np.asarray(du_dc), np.asarray(du_dsig), xi
