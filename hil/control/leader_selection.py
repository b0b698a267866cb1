"""Paper P4's fuzzy leader selection (thesis §3.1, §3.3-3.5): line-of-travel metrics per vehicle,
the 1-, 2- and 3-input leader-capability FIS (Mamdani) and the pick = argmax with ties.

Metrics relative to the formation line-of-travel (unit vector u at angle ``line_rad``, normal n):
- α_i = heading_i − line, wrapped to (−π, π] (angle from the line to the vehicle's direction);
- centroid point c = mean of the positions; centroid line = the line through c along u;
- d_per,i = (p_i − c)·n (signed perpendicular distance to the centroid line),
  d_par,i = (p_i − c)·u (signed parallel distance to the centroid point);
- w_par: 1, 1/2, 1/3 … for the 1st, 2nd, 3rd … vehicle along the line (largest d_par first;
  equal d_par keep the vehicles' order);
- eqs. 7, 9: d_pern = (d_per − μ)/σ, d_parn = (d_par − μ)/σ (σ with ``ddof``; σ = 0 gives 0).
  The 2- and 3-input systems use |α| and |d_pern| (the thesis: "measured absolutely").
Pure: numpy + the Mamdani engine only.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from hil.control.mamdani import MF, MamdaniFIS, Rule, Variable

#: FIS input names and what feeds them.
INPUTS = ("alpha_deg", "abs_alpha_deg", "d_pern", "d_parn")


@dataclass(frozen=True)
class LineMetrics:
    """Per-vehicle metrics (arrays of length n) relative to the line of travel."""

    alpha_rad: np.ndarray
    d_per_m: np.ndarray
    d_par_m: np.ndarray
    w_par: np.ndarray
    d_pern: np.ndarray      # signed z-score of d_per (eq. 7)
    d_parn: np.ndarray      # signed z-score of d_par (eq. 9)

    def fis_inputs(self) -> dict[str, np.ndarray]:
        """The values every FIS input name stands for."""
        a_deg = np.degrees(self.alpha_rad)
        return {"alpha_deg": a_deg, "abs_alpha_deg": np.abs(a_deg),
                "d_pern": np.abs(self.d_pern), "d_parn": self.d_parn}


def wrap_rad(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to (−π, π]."""
    w = np.remainder(np.asarray(a, dtype=float) + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def normalise(d: np.ndarray, ddof: int = 0) -> np.ndarray:
    """(d − mean) / std (eqs. 7, 9); all zeros when the spread is zero."""
    d = np.asarray(d, dtype=float)
    dev = d - d.mean()
    if d.size <= ddof:
        return np.zeros_like(d)
    sigma = float(np.std(dev, ddof=ddof))
    return dev / sigma if sigma > 1e-12 else np.zeros_like(d)


def parallel_weights(d_par_m: np.ndarray) -> np.ndarray:
    """1/rank along the line: the vehicle furthest along gets 1, the next 1/2, …"""
    order = np.argsort(-np.asarray(d_par_m, dtype=float), kind="stable")
    w = np.empty(len(order))
    w[order] = 1.0 / np.arange(1, len(order) + 1)
    return w


def line_metrics(positions_m: np.ndarray, velocities_m_s: np.ndarray, line_rad: float,
                 ddof: int = 0) -> LineMetrics:
    """Metrics of n vehicles: ``positions_m`` and ``velocities_m_s`` of shape (n, 2)."""
    p = np.asarray(positions_m, dtype=float).reshape(-1, 2)
    v = np.asarray(velocities_m_s, dtype=float).reshape(-1, 2)
    if p.shape != v.shape or p.shape[0] == 0:
        raise ValueError("positions and velocities must both be (n, 2) with n ≥ 1")
    u = np.array([np.cos(line_rad), np.sin(line_rad)])
    nrm = np.array([-u[1], u[0]])
    rel = p - p.mean(axis=0)
    d_per = rel @ nrm
    d_par = rel @ u
    heading = np.arctan2(v[:, 1], v[:, 0])
    alpha = wrap_rad(heading - line_rad)
    return LineMetrics(alpha, d_per, d_par, parallel_weights(d_par), normalise(d_per, ddof),
                       normalise(d_par, ddof))


# ---------------------------------------------------------------------------------------------
# the leader-capability FIS


@dataclass(frozen=True)
class SetSpec:
    kind: str
    params: tuple[float, ...]


@dataclass(frozen=True)
class VariableSpec:
    """A linguistic variable: the input it reads (one of ``INPUTS``, or the output) and sets."""

    name: str
    lo: float
    hi: float
    sets: Mapping[str, SetSpec]


@dataclass(frozen=True)
class FISSpec:
    """One leader-selection FIS: inputs, output ``LC``, rules, settings, parallel weighting."""

    inputs: tuple[VariableSpec, ...]
    output: VariableSpec
    rules: tuple[Rule, ...]
    weighted: bool = True
    defuzz: str = "mom"
    and_op: str = "prod"
    implication: str = "min"
    aggregation: str = "probor"
    resolution: int = 1001
    label: str = ""
    extra: Mapping[str, float] = field(default_factory=dict)


def _variable(spec: VariableSpec) -> Variable:
    sets = {}
    for name, s in spec.sets.items():
        try:
            sets[name] = MF(s.kind, tuple(float(x) for x in s.params))
        except ValueError as exc:
            raise ValueError(f"set '{name}': {exc}") from None
    return Variable(spec.name, spec.lo, spec.hi, sets)


def build_fis(spec: FISSpec) -> MamdaniFIS:
    """The Mamdani system of ``spec`` (ValueError naming the bad part)."""
    for v in spec.inputs:
        if v.name not in INPUTS:
            raise ValueError(f"unknown input '{v.name}'; known: {', '.join(INPUTS)}")
    return MamdaniFIS([_variable(v) for v in spec.inputs], _variable(spec.output),
                      spec.rules, and_op=spec.and_op, implication=spec.implication,
                      aggregation=spec.aggregation, defuzz=spec.defuzz,
                      resolution=spec.resolution)


def capabilities(fis: MamdaniFIS, metrics: LineMetrics, weighted: bool) -> np.ndarray:
    """Leader capability LC_i of every vehicle; with ``weighted`` scaled by w_par (eq. 5).

    Scaling the output universe and its sets by w_par (the thesis's Figs. 6-7) scales the
    defuzzified value by w_par for centroid and mean of maxima alike, so we scale the output.
    """
    values = metrics.fis_inputs()
    lc = fis(**{name: values[name] for name in fis.inputs})
    return np.asarray(lc * metrics.w_par if weighted else lc, dtype=float)


@dataclass(frozen=True)
class Selection:
    """The pick (0-based index of the largest LC) and every vehicle within ``tie_tol`` of it."""

    pick: int
    tied: tuple[int, ...]
    lc: tuple[float, ...]

    @property
    def is_tie(self) -> bool:
        return len(self.tied) > 1


def select_leader(lc: Sequence[float] | np.ndarray, tie_tol: float = 0.0) -> Selection:
    """argmax of LC; vehicles with LC ≥ max − ``tie_tol`` are reported as tied (pick: lowest)."""
    arr = np.asarray(lc, dtype=float)
    if arr.size == 0 or not np.all(np.isfinite(arr)):
        raise ValueError(f"leader capabilities must be finite and non-empty: {arr}")
    top = float(arr.max())
    tied = tuple(int(i) for i in np.flatnonzero(arr >= top - tie_tol))
    return Selection(tied[0], tied, tuple(float(x) for x in arr))


def select_from_states(fis: MamdaniFIS, spec: FISSpec, positions_m: np.ndarray,
                       velocities_m_s: np.ndarray, line_rad: float, tie_tol: float = 0.0,
                       ddof: int = 0) -> tuple[LineMetrics, Selection]:
    """Metrics → capabilities → selection, in one call."""
    m = line_metrics(positions_m, velocities_m_s, line_rad, ddof)
    return m, select_leader(capabilities(fis, m, spec.weighted), tie_tol)
