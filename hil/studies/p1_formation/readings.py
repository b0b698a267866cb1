"""Our ITSE/ITAE under every candidate reading of the paper's formula, against Table 2.

The extraction leaves open whether the indices integrate (× dt) or sum the samples, in which
unit, and whether the sum over followers and axes is inside the square. Each reading is
computed from the run's recorded states (``reading_metrics``); the check asks whether the
claimed ordering depends on the reading we chose (ours: ∫ dt, m, squares summed).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

from hil.studies.base import RunResult
from hil.studies.p1_formation.config import CONTROLLERS, Paper
from hil.studies.p1_formation.scoring import INDICES
from hil.studies.p1_formation.tables import TableCheck

Pair = tuple[float, float]
#: (label with units [ITSE, ITAE], the two indices from a run's metrics)
READINGS: tuple[tuple[str, Callable[[Mapping[str, float]], Pair]], ...] = (
    ("ours: ∫ dt [m²s² / m s²]", lambda m: (m["ITSE"], m["ITAE"])),
    ("Σ, no dt [m²s / m s]", lambda m: (m["ITSE_sum"], m["ITAE_sum"])),
    ("∫ dt [cm²s² / cm s²]", lambda m: (m["ITSE"] * 1e4, m["ITAE"] * 1e2)),
    ("Σ, no dt [cm²s / cm s]", lambda m: (m["ITSE_sum"] * 1e4, m["ITAE_sum"] * 1e2)),
    ("Σe inside, ∫ dt [m²s² / m s²]", lambda m: (m["ITSE_literal"], m["ITAE_literal"])),
)


def _values(by: Mapping[tuple[str, str], RunResult], case: str, ctrl: str) -> list[Pair] | None:
    r = by.get((case, ctrl))
    if r is None or not all(k in r.metrics for k in ("ITSE_sum", "ITSE_literal")):
        return None
    return [f(r.metrics) for _, f in READINGS]


def _cell(v: Pair, paper: Mapping[str, float]) -> str:
    text = f"{v[0]:.3g} / {v[1]:.3g}"
    if paper.get("ITSE") and paper.get("ITAE"):
        text += f" (×{v[0] / paper['ITSE']:.2g} / ×{v[1] / paper['ITAE']:.2g})"
    return text


def _fails(vals: Mapping[str, list[Pair]], cases: list[str], j: int) -> list[str]:
    """Where ANFFC < NFC < CA fails under reading ``j``."""
    return [f"{c} {idx}" for c in cases for i, idx in enumerate(INDICES)
            if not vals[f"{c}/ANFFC"][j][i] < vals[f"{c}/NFC"][j][i] < vals[f"{c}/CA"][j][i]]


def _log_ratio(vals: Mapping[str, list[Pair]], paper: Paper, cases: list[str], j: int) -> float:
    """The geometric mean of ours / paper over the published cells (1: Table 2's scale)."""
    logs = [math.log(vals[f"{c}/{k}"][j][i] / p[idx]) for c in cases for k in CONTROLLERS
            for i, idx in enumerate(INDICES)
            if (p := paper.values(c, k)).get(idx) and vals[f"{c}/{k}"][j][i] > 0]
    return math.exp(sum(logs) / len(logs)) if logs else math.nan


def reading_check(results: list[RunResult], cases: list[str], paper: Paper) -> TableCheck | None:
    """Claim: ANFFC < NFC < CA on both indices in every case, under every reading (the dt and
    the unit scale every run alike, so only the Σe-inside reading can change it); the table
    puts each reading's values beside the compared table's. None if a case lacks a run."""
    by = {(r.spec.case, r.spec.controller): r for r in results}
    vals: dict[str, list[Pair]] = {}
    for c in cases:
        for k in CONTROLLERS:
            v = _values(by, c, k)
            if v is None:
                return None
            vals[f"{c}/{k}"] = v
    table = paper.compared()
    rows = []
    for c in cases:
        for k in CONTROLLERS:
            p = paper.values(c, k)
            pub = f"{p['ITSE']:g} / {p['ITAE']:g}" if "ITSE" in p and "ITAE" in p else "-"
            rows.append([c, k, pub, *(_cell(v, p) for v in vals[f"{c}/{k}"])])
    fails = [_fails(vals, cases, j) for j in range(len(READINGS))]
    rows.append(["ordering", "ANFFC < NFC < CA", "", *("holds" if not f else
                                                       "fails: " + ", ".join(f) for f in fails)])
    scale = [_log_ratio(vals, paper, cases, j) for j in range(len(READINGS))]
    rows.append(["scale", f"ours / {table}", "", *(f"×{g:.2g} (geometric mean)" for g in scale)])
    best = min(range(len(READINGS)), key=lambda j: abs(math.log(scale[j]))
               if math.isfinite(scale[j]) and scale[j] > 0 else math.inf)
    held = [READINGS[j][0] for j, f in enumerate(fails) if not f]
    detail = (f"holds under {len(held)} of {len(READINGS)} readings ({'; '.join(held)}); "
              f"closest to {table}'s scale: {READINGS[best][0]} "
              f"(×{scale[best]:.2g})")
    return TableCheck(
        "ANFFC < NFC < CA under every reading of ITSE/ITAE (dt or not, m or cm, Σe inside)",
        not any(fails), detail, title=f"ITSE / ITAE under the candidate readings, against "
        f"{table} (ours / paper in brackets)",
        caption="Each cell ITSE / ITAE from the run's recorded head points. Ours (our "
        "choice) is the first column: ∫ t Σ_i (e_xi² + e_yi²) dt and ∫ t Σ_i (|e_xi| + "
        "|e_yi|) dt in m, trapezoid at the period. The others are the readings the "
        "extraction leaves open: Σ over the samples without dt, in cm, and the sum over "
        "followers and axes inside the square / absolute value (∫ t (Σ e)² dt, ∫ t |Σ e| "
        "dt). Dt and unit scale every run alike: they move the absolute values, not the "
        "ordering.",
        columns=["case", "controller", f"{table} ITSE / ITAE", *(r for r, _ in READINGS)],
        rows=rows)
