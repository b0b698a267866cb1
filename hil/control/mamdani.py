"""Mamdani fuzzy inference with MATLAB-style settings, vectorised over many evaluations.

Settings (paper P4): AND = product (or min), implication = min (or product), aggregation =
probabilistic OR a + b − ab (or max, or bounded sum), defuzzification = centroid, mean of maxima
(``mom``), smallest/largest of maxima or bisector, on an output universe sampled at
``resolution`` points. Inputs outside their universe are clipped to it. When no rule fires the
output is the middle of the output universe (MATLAB's convention).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

MF_KINDS = ("tri", "trap", "gauss")
DEFUZZ = ("centroid", "mom", "som", "lom", "bisector")


@dataclass(frozen=True)
class MF:
    """A membership function: ``tri`` (a, b, c), ``trap`` (a, b, c, d), ``gauss`` (mean, σ).

    Shoulders: a trapezoid with a == b (or c == d) is flat to that edge, as MATLAB's trapmf.
    """

    kind: str
    params: tuple[float, ...]

    def __post_init__(self) -> None:
        n = {"tri": 3, "trap": 4, "gauss": 2}.get(self.kind)
        if n is None:
            raise ValueError(f"unknown membership function '{self.kind}'; known: "
                             f"{', '.join(MF_KINDS)}")
        if len(self.params) != n:
            raise ValueError(f"a '{self.kind}' set takes {n} numbers, got {len(self.params)}")
        if self.kind == "gauss":
            if self.params[1] <= 0:
                raise ValueError("a 'gauss' set needs σ > 0")
        elif list(self.params) != sorted(self.params):
            raise ValueError(f"'{self.kind}' break-points must not decrease: {self.params}")

    def __call__(self, x: ArrayLike) -> Array:
        x = np.asarray(x, dtype=float)
        p = self.params
        if self.kind == "gauss":
            return np.asarray(np.exp(-0.5 * ((x - p[0]) / p[1]) ** 2))
        a, b, c, d = (p[0], p[1], p[1], p[2]) if self.kind == "tri" else p
        with np.errstate(divide="ignore", invalid="ignore"):
            rise = np.where(b > a, (x - a) / (b - a), 1.0)
            fall = np.where(d > c, (d - x) / (d - c), 1.0)
        y = np.minimum(rise, fall)
        y = np.where((x < a) | (x > d), 0.0, y)
        y = np.where((x >= b) & (x <= c), 1.0, y)
        return np.asarray(np.clip(y, 0.0, 1.0))


@dataclass(frozen=True)
class Variable:
    """A linguistic variable: its universe [lo, hi] and named sets."""

    name: str
    lo: float
    hi: float
    sets: Mapping[str, MF] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.hi > self.lo:
            raise ValueError(f"variable '{self.name}': universe [{self.lo}, {self.hi}] is empty")
        if not self.sets:
            raise ValueError(f"variable '{self.name}' has no sets")


@dataclass(frozen=True)
class Rule:
    """IF every (input, set) of ``when`` THEN output is ``then`` (with an optional weight)."""

    when: tuple[tuple[str, str], ...]
    then: str
    weight: float = 1.0


class MamdaniFIS:
    """A Mamdani system of several inputs and one output."""

    def __init__(self, inputs: Sequence[Variable], output: Variable, rules: Sequence[Rule], *,
                 and_op: str = "prod", implication: str = "min", aggregation: str = "probor",
                 defuzz: str = "centroid", resolution: int = 1001) -> None:
        self.inputs = {v.name: v for v in inputs}
        self.output = output
        self.rules = list(rules)
        for name, choices, value in (("and_op", ("prod", "min"), and_op),
                                     ("implication", ("min", "prod"), implication),
                                     ("aggregation", ("probor", "max", "sum"), aggregation),
                                     ("defuzz", DEFUZZ, defuzz)):
            if value not in choices:
                raise ValueError(f"{name} '{value}' is not one of {', '.join(choices)}")
        self.and_op, self.implication = and_op, implication
        self.aggregation, self.defuzz = aggregation, defuzz
        if not self.rules:
            raise ValueError("a fuzzy system needs at least one rule")
        for i, rule in enumerate(self.rules):
            for var, s in rule.when:
                if var not in self.inputs:
                    raise ValueError(f"rule {i + 1}: unknown input '{var}'")
                if s not in self.inputs[var].sets:
                    raise ValueError(f"rule {i + 1}: input '{var}' has no set '{s}'")
            if rule.then not in output.sets:
                raise ValueError(f"rule {i + 1}: output '{output.name}' has no set '{rule.then}'")
        self.universe = np.linspace(output.lo, output.hi, resolution)
        # output sets sampled once, one row per rule
        self._consequents = np.stack([output.sets[r.then](self.universe) for r in self.rules])
        self._weights = np.array([r.weight for r in self.rules], dtype=float)

    def firing(self, **inputs: ArrayLike) -> Array:
        """Rule strengths, shape (n_rules, n) for inputs of shape (n,) (or (n_rules,))."""
        values = {}
        for name, var in self.inputs.items():
            if name not in inputs:
                raise ValueError(f"missing input '{name}'")
            values[name] = np.clip(np.atleast_1d(np.asarray(inputs[name], dtype=float)),
                                   var.lo, var.hi)
        n = max(v.shape[0] for v in values.values())
        memberships: dict[tuple[str, str], Array] = {}  # each set once per call, not per rule
        out = np.empty((len(self.rules), n))
        for i, rule in enumerate(self.rules):
            degree = np.ones(n)
            for term in rule.when:
                mu = memberships.get(term)
                if mu is None:
                    var_name, set_name = term
                    mu = memberships[term] = self.inputs[var_name].sets[set_name](
                        values[var_name])
                degree = degree * mu if self.and_op == "prod" else np.minimum(degree, mu)
            out[i] = degree * self._weights[i]
        return out

    def aggregate(self, **inputs: ArrayLike) -> Array:
        """The aggregated output membership on ``universe``, shape (n, resolution)."""
        w = self.firing(**inputs)[:, :, None]            # (R, n, 1)
        c = self._consequents[:, None, :]                 # (R, 1, U)
        implied = np.minimum(w, c) if self.implication == "min" else w * c
        if self.aggregation == "probor":
            return np.asarray(1.0 - np.prod(1.0 - implied, axis=0))
        if self.aggregation == "max":
            return np.asarray(implied.max(axis=0))
        return np.asarray(np.minimum(implied.sum(axis=0), 1.0))

    def __call__(self, **inputs: ArrayLike) -> Array:
        """Crisp outputs, shape (n,)."""
        agg = self.aggregate(**inputs)
        u = self.universe
        out = np.full(agg.shape[0], 0.5 * (self.output.lo + self.output.hi))
        total = agg.sum(axis=1)
        fired = total > 1e-12
        if self.defuzz == "centroid":
            out[fired] = (agg[fired] @ u) / total[fired]
        elif self.defuzz == "bisector":
            cum = np.cumsum(agg, axis=1)
            for i in np.flatnonzero(fired):
                out[i] = u[int(np.searchsorted(cum[i], 0.5 * cum[i, -1]))]
        else:
            peak = agg.max(axis=1, keepdims=True)
            at_max = np.isclose(agg, peak, rtol=0, atol=1e-9) & fired[:, None]
            for i in np.flatnonzero(fired):
                xs = u[at_max[i]]
                out[i] = {"mom": xs.mean(), "som": xs.min(), "lom": xs.max()}[self.defuzz]
        return out

    def evaluate(self, **inputs: float) -> float:
        """One crisp output for scalar inputs."""
        return float(self(**inputs)[0])
