"""Mamdani fuzzy inference with MATLAB-style settings, vectorised over many evaluations.

Settings (paper P4): AND = product (or min), implication = min (or product), aggregation =
probabilistic OR a + b − ab (or max, or bounded sum), defuzzification = centroid, mean of maxima
(``mom``), smallest/largest of maxima or bisector, on an output universe sampled at
``resolution`` points. Inputs outside their universe are clipped to it. When no rule fires the
output is the middle of the output universe (MATLAB's convention).
"""

from __future__ import annotations

import functools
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
        return self._bank(x.reshape(1, -1)).reshape(x.shape)

    @functools.cached_property
    def _bank(self) -> _SetBank:
        return _SetBank([self])

    def corners(self) -> tuple[float, ...]:
        """A ``tri`` or ``trap`` set as the trapezoid (a, b, c, d)."""
        p = self.params
        return (p[0], p[1], p[1], p[2]) if self.kind == "tri" else p


class _SetBank:
    """Sets evaluated at once, element by element (one set's ``MF.__call__`` is a bank of
    one): a dozen numpy calls for all the sets of a system instead of a dozen per set."""

    def __init__(self, sets: Sequence[MF]) -> None:
        self.linear = [i for i, mf in enumerate(sets) if mf.kind != "gauss"]
        self.gauss = [i for i, mf in enumerate(sets) if mf.kind == "gauss"]
        abcd = np.array([sets[i].corners() for i in self.linear], dtype=float).reshape(-1, 4)
        self.a, self.b, self.c, self.d = (abcd[:, j:j + 1] for j in range(4))
        self.rises, self.falls = self.b > self.a, self.d > self.c
        # shoulders divide by 1 instead of 0 (no warnings); np.where replaces them by 1 anyway
        self.rise_span = np.where(self.rises, self.b - self.a, 1.0)
        self.fall_span = np.where(self.falls, self.d - self.c, 1.0)
        ms = np.array([sets[i].params for i in self.gauss], dtype=float).reshape(-1, 2)
        self.mean, self.sigma = ms[:, :1], ms[:, 1:]

    def __call__(self, x: Array) -> Array:
        """Memberships, shape (number of sets, n), for x of that shape (row i: set i's input)."""
        if not self.gauss:
            return self._linear(x)
        out = np.empty_like(x)
        out[self.linear] = self._linear(x[self.linear])
        out[self.gauss] = np.exp(-0.5 * ((x[self.gauss] - self.mean) / self.sigma) ** 2)
        return out

    def _linear(self, x: Array) -> Array:
        a, b, c, d = self.a, self.b, self.c, self.d
        rise = np.where(self.rises, (x - a) / self.rise_span, 1.0)
        fall = np.where(self.falls, (d - x) / self.fall_span, 1.0)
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

    def __post_init__(self) -> None:
        if not 0.0 <= self.weight <= 1.0:
            raise ValueError(f"a rule weight must be in [0, 1], got {self.weight}")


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
        self._weights = np.array([r.weight for r in self.rules], dtype=float)[:, None]
        # The sets of all inputs in one bank, one row per (input, set); the rules' terms are
        # row numbers, padded with a row of 1 (x·1 = min(x, 1) = x for memberships in [0, 1]).
        row: dict[tuple[str, str], int] = {}
        row_input: list[int] = []
        for i, (name, variable) in enumerate(self.inputs.items()):
            row.update({(name, s): len(row) + j for j, s in enumerate(variable.sets)})
            row_input += [i] * len(variable.sets)
        self._row_input = np.array(row_input, dtype=np.intp)
        universes = np.array([(v.lo, v.hi) for v in self.inputs.values()])[self._row_input]
        self._row_lo, self._row_hi = universes[:, :1], universes[:, 1:]
        self._bank = _SetBank([self.inputs[name].sets[s] for name, s in row])
        width = max(1, max(len(r.when) for r in self.rules))
        terms = [[row[t] for t in r.when] + [len(row)] * (width - len(r.when)) for r in self.rules]
        self._terms = np.array(terms, dtype=np.intp).T          # (width, R)

    def firing(self, **inputs: ArrayLike) -> Array:
        """Rule strengths, shape (n_rules, n) for inputs of shape (n,) (or (1,))."""
        values = []
        for name in self.inputs:
            if name not in inputs:
                raise ValueError(f"missing input '{name}'")
            values.append(np.atleast_1d(np.asarray(inputs[name], dtype=float)))
        n = max(v.shape[0] for v in values)
        x = np.empty((len(values), n))
        for i, v in enumerate(values):
            x[i] = v
        mu = np.empty((len(self._row_input) + 1, n))
        mu[:-1] = self._bank(np.clip(x[self._row_input], self._row_lo, self._row_hi))
        mu[-1] = 1.0
        # the rules' first terms (1·μ = min(1, μ) = μ), then their second terms, ...
        degree = mu[self._terms[0]]
        for term in self._terms[1:]:
            degree = degree * mu[term] if self.and_op == "prod" else np.minimum(degree, mu[term])
        return np.asarray(degree * self._weights)

    def aggregate(self, **inputs: ArrayLike) -> Array:
        """The aggregated output membership on ``universe``, shape (n, resolution)."""
        w = self.firing(**inputs)
        # A rule that fires nowhere implies 0 everywhere (weights >= 0): a factor 1 - 0 = 1 of
        # probor, a term 0 of the sum, never above the max (>= 0): leaving it out changes no
        # bit (the reductions over rules run one rule after another) and skips most rules.
        fired = w.any(axis=1)
        w = w[fired][:, :, None]                          # (R fired, n, 1)
        c = self._consequents[fired][:, None, :]          # (R fired, 1, U)
        implied = np.minimum(w, c) if self.implication == "min" else w * c
        if self.aggregation == "probor":
            return np.asarray(1.0 - np.prod(1.0 - implied, axis=0))
        if self.aggregation == "max":
            return np.asarray(implied.max(axis=0, initial=0.0))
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
