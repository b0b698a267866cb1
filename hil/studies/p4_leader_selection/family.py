"""P4 leader selection without the runner: the picks at the cases' initial states, the one-line
heuristic, and a seeded family of break-point sets consistent with the thesis's figures.

The vote at the first tick is computed from the initial states (Tables 4, 6, 9), so these picks
equal the runner's ``decide_at: initial`` votes (tests/test_study_p4_leader.py checks that).

The family (what "consistent with the figures" allows; the sets are only drawn in Figs. 5,
14-16, 24-26): α peaks jittered ±10° around the figures' positions (the outer ones stay at the
ends of |α|), the d_pern / d_parn sets "concentrated near small values" — peaks and feet drawn
within [0, 2.5] (d_parn: mirrored about 0) with complete overlap —, outputs as the file's.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from hil.control.leader_selection import (
    FISSpec,
    SetSpec,
    VariableSpec,
    build_fis,
    line_metrics,
    select_from_states,
)

Picks = Mapping[str, Mapping[str, tuple[int, ...]]]
Cases = Mapping[str, Mapping[str, tuple[float, float, float, float]]]


@dataclass(frozen=True)
class Pick:
    fis: str
    case: str
    published: tuple[int, ...]
    ours: tuple[int, ...]
    margin: float          # winner's LC − runner-up's

    @property
    def hit(self) -> bool:
        return self.ours == self.published


def _states(cases: Cases, case: str, vehicles: tuple[str, ...]) -> np.ndarray:
    return np.array([cases[case][v] for v in vehicles], dtype=float)


def fis_picks(specs: Mapping[str, FISSpec], cases: Cases, vehicles: tuple[str, ...],
              paper: Picks, line_rad: float, tie_tol: float, ddof: int = 0) -> list[Pick]:
    """Every published (FIS, case) pick against ours at the initial states."""
    out = []
    for name, picks in paper.items():
        fis = build_fis(specs[name])
        for case, want in picks.items():
            arr = _states(cases, case, vehicles)
            _, sel = select_from_states(fis, specs[name], arr[:, :2], arr[:, 2:], line_rad,
                                        tie_tol, ddof)
            lc = sorted(sel.lc, reverse=True)
            out.append(Pick(name, case, want, tuple(i + 1 for i in sel.tied), lc[0] - lc[1]))
    return out


def heuristic_scores(positions_m: np.ndarray, velocities_m_s: np.ndarray,
                     line_rad: float) -> np.ndarray:
    """The one-line rule as scores: smallest |α| first, then furthest along the line.

    score = 1 − |α|/180° + 1e-4 · w_par: a degree of |α| outweighs any rank bonus (w_par ≤ 1).
    """
    m = line_metrics(positions_m, velocities_m_s, line_rad)
    return np.asarray(1.0 - np.abs(np.degrees(m.alpha_rad)) / 180.0 + 1e-4 * m.w_par)


def heuristic_picks(cases: Cases, vehicles: tuple[str, ...], paper: Picks,
                    line_rad: float) -> list[Pick]:
    """The heuristic's pick per case scored against every FIS's published pick of that case."""
    out = []
    for name, picks in paper.items():
        for case, want in picks.items():
            arr = _states(cases, case, vehicles)
            s = heuristic_scores(arr[:, :2], arr[:, 2:], line_rad)
            top = sorted(s, reverse=True)
            out.append(Pick(name, case, want, (int(np.argmax(s)) + 1,), float(top[0] - top[1])))
    return out


# the family ---------------------------------------------------------------------------------
def _sets(spec: VariableSpec, sets: dict[str, tuple[str, tuple[float, ...]]]) -> VariableSpec:
    return VariableSpec(spec.name, spec.lo, spec.hi, {k: SetSpec(*v) for k, v in sets.items()})


def _ruspini(peaks: list[float], lo: float, hi: float,
             names: tuple[str, ...]) -> dict[str, tuple[str, tuple[float, ...]]]:
    """Triangles peaking at ``peaks`` with feet at the neighbours' peaks, shoulders to lo/hi."""
    out: dict[str, tuple[str, tuple[float, ...]]] = {}
    for i, name in enumerate(names):
        left = peaks[i - 1] if i > 0 else lo
        right = peaks[i + 1] if i + 1 < len(peaks) else hi
        if i == 0:
            out[name] = ("trap", (lo, lo, peaks[0], right))
        elif i == len(peaks) - 1:
            out[name] = ("trap", (left, peaks[i], hi, hi))
        else:
            out[name] = ("tri", (left, peaks[i], right))
    return out


def _distance_sets(names: tuple[str, ...], rng: np.random.Generator,
                   lo: float, hi: float) -> dict[str, tuple[str, tuple[float, ...]]]:
    """n sets on [0, hi] concentrated near small values: peaks 0 < … < p_max ≤ 2.5."""
    n = len(names)
    top = rng.uniform(1.0, 2.5)
    inner = np.sort(rng.uniform(0.15, 0.85, n - 2)) * top
    peaks = [0.0, *inner.tolist(), top]
    return _ruspini(peaks, lo, hi, names)


def sample_specs(specs: Mapping[str, FISSpec], rng: np.random.Generator) -> dict[str, FISSpec]:
    """One member of the family: every FIS's input sets redrawn (outputs and rules kept)."""
    out = {}
    for name, spec in specs.items():
        inputs = []
        for v in spec.inputs:
            keys = tuple(v.sets)
            if v.name == "alpha_deg":
                base = np.linspace(-150.0, 150.0, len(keys))
                peaks = np.sort(base + rng.uniform(-10, 10, len(keys)))
                inputs.append(_sets(v, _ruspini(peaks.tolist(), v.lo, v.hi, keys)))
            elif v.name == "abs_alpha_deg":
                base = np.linspace(0.0, 180.0, len(keys))
                jit = rng.uniform(-10, 10, len(keys))
                jit[0] = jit[-1] = 0.0
                inputs.append(_sets(v, _ruspini(np.sort(base + jit).tolist(), v.lo, v.hi,
                                                keys)))
            elif v.name == "d_pern":
                inputs.append(_sets(v, _distance_sets(keys, rng, v.lo, v.hi)))
            else:   # d_parn: mirrored about 0 (NegHigh, Low, PosHigh)
                top = rng.uniform(1.0, 2.5)
                inputs.append(_sets(v, _ruspini([-top, 0.0, top], v.lo, v.hi, keys)))
        out[name] = replace(spec, inputs=tuple(inputs))
    return out


def family_hits(specs: Mapping[str, FISSpec], cases: Cases, vehicles: tuple[str, ...],
                paper: Picks, line_rad: float, tie_tol: float, n: int,
                seed: int = 0) -> np.ndarray:
    """Hits (published picks reproduced) of ``n`` seeded family members."""
    rng = np.random.default_rng(seed)
    return np.array([sum(p.hit for p in fis_picks(sample_specs(specs, rng), cases, vehicles,
                                                    paper, line_rad, tie_tol))
                     for _ in range(n)])
