"""Paper P3's feed-forward: a 4-10-2 network (tanh hidden, linear out) from (θ1, θ̇1, θ2, θ̇2) to
(τ_FF1, τ_FF2) [N·m], trained off-line with Levenberg–Marquardt (scipy) and stored as ``.npz``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

N_IN, N_OUT = 4, 2


@dataclass
class FeedForwardNet:
    """y = V tanh(W x̂ + b) + c with inputs standardised x̂ = (x − mean) / scale."""

    w: np.ndarray          # (hidden, 4)
    b: np.ndarray          # (hidden,)
    v: np.ndarray          # (2, hidden)
    c: np.ndarray          # (2,)
    x_mean: np.ndarray     # (4,)
    x_scale: np.ndarray    # (4,)
    y_scale: np.ndarray    # (2,) outputs are learnt in units of y_scale [N·m]
    rms_error_nm: np.ndarray | None = None  # identification RMS per output on the training set

    @property
    def hidden(self) -> int:
        return int(self.b.shape[0])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """τ_FF for one input (4,) → (2,), or a batch (N, 4) → (N, 2)."""
        xa = np.asarray(x, dtype=float)
        xs = (xa - self.x_mean) / self.x_scale
        h = np.tanh(xs @ self.w.T + self.b)
        out: np.ndarray = (h @ self.v.T + self.c) * self.y_scale
        return out

    # persistence -------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        arrays: dict[str, np.ndarray] = dict(w=self.w, b=self.b, v=self.v, c=self.c,
                                             x_mean=self.x_mean, x_scale=self.x_scale,
                                             y_scale=self.y_scale)
        if self.rms_error_nm is not None:
            arrays["rms_error_nm"] = self.rms_error_nm
        np.savez(path, **arrays)  # type: ignore[arg-type]

    @classmethod
    def load(cls, path: str | Path) -> FeedForwardNet:
        with np.load(path) as z:
            missing = {"w", "b", "v", "c", "x_mean", "x_scale", "y_scale"} - set(z.files)
            if missing:
                raise ValueError(f"{path}: not a feed-forward file (missing {sorted(missing)})")
            net = cls(w=z["w"], b=z["b"], v=z["v"], c=z["c"], x_mean=z["x_mean"],
                      x_scale=z["x_scale"], y_scale=z["y_scale"],
                      rms_error_nm=z["rms_error_nm"] if "rms_error_nm" in z.files else None)
        if net.w.shape[1] != N_IN or net.v.shape[0] != N_OUT:
            raise ValueError(f"{path}: expected a {N_IN}-H-{N_OUT} network, got "
                             f"{net.w.shape[1]}-{net.hidden}-{net.v.shape[0]}")
        return net


def _unpack(p: np.ndarray, hidden: int) -> tuple[np.ndarray, ...]:
    i = 0
    w = p[i:i + hidden * N_IN].reshape(hidden, N_IN)
    i += hidden * N_IN
    b = p[i:i + hidden]
    i += hidden
    v = p[i:i + N_OUT * hidden].reshape(N_OUT, hidden)
    i += N_OUT * hidden
    c = p[i:i + N_OUT]
    return w, b, v, c


def train(x: np.ndarray, y: np.ndarray, *, hidden: int = 10, seed: int = 0,
          max_nfev: int = 2000) -> FeedForwardNet:
    """Fit the network to samples ``x`` (N, 4) → torques ``y`` (N, 2) by LM least squares."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.ndim != 2 or x.shape[1] != N_IN or y.shape != (x.shape[0], N_OUT):
        raise ValueError(f"training data must be (N, {N_IN}) → (N, {N_OUT}); got {x.shape} → "
                         f"{y.shape}")
    n_params = hidden * N_IN + hidden + N_OUT * hidden + N_OUT
    if x.shape[0] * N_OUT < n_params:
        raise ValueError(f"{x.shape[0]} samples are too few for {n_params} weights")
    x_mean = x.mean(axis=0)
    x_scale = np.where(x.std(axis=0) > 1e-9, x.std(axis=0), 1.0)
    y_scale = np.where(np.abs(y).max(axis=0) > 1e-9, np.abs(y).max(axis=0), 1.0)
    xs = (x - x_mean) / x_scale
    ys = y / y_scale
    rng = np.random.default_rng(seed)
    p0 = np.concatenate([rng.normal(0, 1.0, hidden * N_IN), rng.normal(0, 0.5, hidden),
                         rng.normal(0, 0.3, N_OUT * hidden), np.zeros(N_OUT)])

    def residual(p: np.ndarray) -> np.ndarray:
        w, b, v, c = _unpack(p, hidden)
        return ((np.tanh(xs @ w.T + b) @ v.T + c) - ys).ravel()

    def jacobian(p: np.ndarray) -> np.ndarray:
        w, b, v, _ = _unpack(p, hidden)
        h = np.tanh(xs @ w.T + b)                 # (N, H)
        dh = 1.0 - h * h                          # (N, H)
        n = xs.shape[0]
        jac = np.zeros((n, N_OUT, p.size))
        o_w, o_b = 0, hidden * N_IN
        o_v, o_c = o_b + hidden, o_b + hidden + N_OUT * hidden
        for k in range(N_OUT):
            g = dh * v[k]                         # (N, H): ∂y_k/∂(pre-activation)
            jac[:, k, o_w:o_b] = (g[:, :, None] * xs[:, None, :]).reshape(n, -1)
            jac[:, k, o_b:o_v] = g
            jac[:, k, o_v + k * hidden:o_v + (k + 1) * hidden] = h
            jac[:, k, o_c + k] = 1.0
        return jac.reshape(n * N_OUT, p.size)

    sol = least_squares(residual, p0, jac=jacobian, method="lm", max_nfev=max_nfev)
    w, b, v, c = _unpack(sol.x, hidden)
    net = FeedForwardNet(w=w, b=b, v=v, c=c, x_mean=x_mean, x_scale=x_scale, y_scale=y_scale)
    net.rms_error_nm = np.sqrt(np.mean((net(x) - y) ** 2, axis=0))
    return net
