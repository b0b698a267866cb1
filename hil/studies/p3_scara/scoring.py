"""P3's metrics (RMS over the run, e_max after ``emax_after_s``, per joint) and its claim:
both decrease PD > FLC > ANFC, in every case."""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from hil.control.scara import SineReference
from hil.studies.base import Check, RunData, RunResult

KINDS = ("pd", "flc", "anfc")
METRICS = ("RMS_joint1_rad", "RMS_joint2_rad", "emax_joint1_rad", "emax_joint2_rad")


def tracking_errors(data: RunData, robot: str,
                    ref: SineReference) -> tuple[np.ndarray, np.ndarray]:
    """(t, e) with e of shape (2, N): θ_d − θ per joint at every recorded tick."""
    s = data.states[robot]
    t = np.asarray(s["t"], dtype=float)
    qd, _, _ = ref.at(t)
    e = qd - np.vstack([s["q1_rad"], s["q2_rad"]])
    return t, e


def tracking_metrics(data: RunData, robot: str, ref: SineReference,
                     emax_after_s: float) -> dict[str, float]:
    """RMS_joint{1,2}_rad over the whole run, emax_joint{1,2}_rad after ``emax_after_s``."""
    if robot not in data.states:
        return {}
    t, e = tracking_errors(data, robot, ref)
    late = t >= emax_after_s
    out: dict[str, float] = {}
    for j in range(2):
        out[f"RMS_joint{j + 1}_rad"] = float(np.sqrt(np.mean(e[j] ** 2)))
        out[f"emax_joint{j + 1}_rad"] = float(np.max(np.abs(e[j][late]))) if late.any() \
            else math.nan
    return out


def ordering_checks(results: list[RunResult], cases: Iterable[str],
                    order: list[str | None]) -> list[Check]:
    """Per case and metric: PD > FLC > ANFC. ``order`` names the first controller of each
    kind (pd, flc, anfc); no checks unless the file runs all three."""
    if None in order:
        return []
    checks: list[Check] = []
    for case in cases:
        by = {r.spec.controller: r.metrics for r in results if r.spec.case == case}
        if not all(name in by for name in order):
            continue
        for m in METRICS:
            vals = [by[str(name)].get(m, math.nan) for name in order]
            ok = all(a > b for a, b in zip(vals, vals[1:], strict=False))
            detail = " > ".join(f"{n} {v:.4g}" for n, v in zip(order, vals, strict=True))
            checks.append(Check(f"{case}: {m} decreases PD > FLC > ANFC", ok, detail))
    return checks
