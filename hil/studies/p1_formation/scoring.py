"""Paper P1's indices (ITSE, ITAE, convergence, saturation) and its claims, from the records.

ITSE = ∫ t Σ_i (e_xi² + e_yi²) dt, ITAE = ∫ t Σ_i (|e_xi| + |e_yi|) dt over the followers,
e (eq. 12) from the recorded head points.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from hil.control.formation_p1 import formation_errors_m
from hil.studies.base import Check, RunData, RunResult
from hil.studies.p1_formation.config import CONTROLLERS, Metrics, Paper, Topology
from sim_backends.diffdrive import DiffDriveGeometry

INDICES = ("ITSE", "ITAE")


def _common_rows(data: RunData, names: tuple[str, ...]) \
        -> tuple[dict[str, dict[str, np.ndarray]], str | None, np.ndarray]:
    """Every robot's table, the key rows are matched on (``tick``) and the common rows."""
    tables = {}
    for n in names:
        if n not in data.states:
            raise ValueError(f"run {data.spec.label}: no recorded states for robot {n}")
        tables[n] = data.states[n]
    key = "tick" if all("tick" in tables[n] for n in names) else None
    if key is not None:
        common = tables[names[0]][key]
        for n in names[1:]:
            common = np.intersect1d(common, tables[n][key])
    else:
        common = np.arange(min(len(tables[n]["t"]) for n in names))
    return tables, key, common


def formation_errors(data: RunData, topo: Topology,
                     offsets: Mapping[str, tuple[float, float]],
                     geometry: Mapping[str, DiffDriveGeometry]) -> tuple[np.ndarray, np.ndarray]:
    """Time [s] and formation errors (ticks, followers, 2) from the recorded head points."""
    names = topo.followers + (topo.leader,)
    tables, key, common = _common_rows(data, names)
    heads = {}
    t = None
    for n in names:
        tab = tables[n]
        rows = (np.searchsorted(tab[key], common) if key is not None
                else common.astype(int))
        if "xh_m" in tab and "yh_m" in tab:
            xy = np.stack([tab["xh_m"][rows], tab["yh_m"][rows]], axis=-1)
        else:
            lh = geometry[n].head_offset_m
            th = tab["theta_rad"][rows]
            xy = np.stack([tab["x_m"][rows] + lh * np.cos(th),
                           tab["y_m"][rows] + lh * np.sin(th)], axis=-1)
        heads[n] = xy
        if t is None:
            t = tab["t"][rows]
    assert t is not None
    Z = np.stack([heads[f] for f in topo.followers], axis=1)
    P = np.array([offsets[f] for f in topo.followers])
    E = formation_errors_m(Z, P, topo.A_ff, topo.b, heads[topo.leader],
                           np.array(offsets[topo.leader]))
    return np.asarray(t, dtype=float), E


def integrate(y: np.ndarray, t: np.ndarray, integration: str) -> float:
    if len(t) < 2:
        return 0.0
    if integration == "trapezoid":
        return float(np.trapezoid(y, t))
    return float(np.sum(y[:-1] * np.diff(t)))   # left rectangle at the period


def formation_metrics(data: RunData, t: np.ndarray, E: np.ndarray, followers: tuple[str, ...],
                      metrics: Metrics) -> dict[str, float]:
    """ITSE, ITAE, initial/final RMS error, final peak error and the saturated fraction."""
    sq = np.sum(E**2, axis=(1, 2))
    ab = np.sum(np.abs(E), axis=(1, 2))
    rms = np.sqrt(np.mean(E**2, axis=(1, 2)))
    final = t >= (t[-1] - metrics.converge_window_s + 1e-9)
    out = {"ITSE": integrate(t * sq, t, metrics.integration),
           "ITAE": integrate(t * ab, t, metrics.integration),
           "e_rms_initial_m": float(rms[0]), "e_rms_final_m": float(np.mean(rms[final])),
           "e_max_final_m": float(np.max(np.abs(E[final])))}
    sat = []
    for f in followers:
        cmd = data.commands.get(f, {})
        if "saturated" in cmd:
            sat.append(np.asarray(cmd["saturated"], dtype=float))
    if sat:
        out["saturated_fraction"] = float(np.mean(np.concatenate(sat)))
    return out


def _ordering_check(by: Mapping[tuple[str, str], RunResult], case: str, idx: str,
                    paper: Paper) -> Check:
    """Claim: ANFFC < NFC < CA on one index in one case, with the published ratios beside."""
    vals = {c: by[(case, c)].metrics.get(idx) for c in CONTROLLERS
            if (case, c) in by}
    name = f"{case}: {idx} ANFFC < NFC < CA"
    if len(vals) < 3 or any(v is None for v in vals.values()):
        return Check(name, False, "not every controller was run")
    v = {c: float(x) for c, x in vals.items() if x is not None}
    ok = v["ANFFC"] < v["NFC"] < v["CA"]
    detail = (f"ours CA {v['CA']:.3g}, NFC {v['NFC']:.3g}, ANFFC {v['ANFFC']:.3g} "
              f"(NFC/CA {v['NFC'] / v['CA']:.3g}, ANFFC/CA {v['ANFFC'] / v['CA']:.3g})")
    published = {c: paper.values(case, c) for c in CONTROLLERS}
    if all(idx in published[c] for c in CONTROLLERS):
        p = {c: published[c][idx] for c in CONTROLLERS}
        detail += (f"; paper {paper.compared()} CA {p['CA']:g}, NFC {p['NFC']:g}, "
                   f"ANFFC {p['ANFFC']:g} (NFC/CA {p['NFC'] / p['CA']:.3g}, "
                   f"ANFFC/CA {p['ANFFC'] / p['CA']:.3g})")
    return Check(name, ok, detail)


def _convergence_check(r: RunResult | None, case: str, metrics: Metrics) -> Check:
    """Claim: under ANFFC the RMS formation error falls below ratio × its initial value."""
    name = f"{case}: ANFFC formation error converges"
    if r is None:
        return Check(name, False, "ANFFC was not run")
    e0 = r.metrics.get("e_rms_initial_m", math.nan)
    ef = r.metrics.get("e_rms_final_m", math.nan)
    ok = bool(e0 > 0 and ef < metrics.converge_ratio * e0)
    return Check(name, ok, f"RMS error {e0:.3g} m at start, {ef:.3g} m over the "
                           f"last {metrics.converge_window_s:g} s (must be < "
                           f"{metrics.converge_ratio:g} × start)")


def formation_checks(results: list[RunResult], cases: list[str], paper: Paper,
                     metrics: Metrics) -> list[Check]:
    """Per case: the ordering on ITSE and ITAE, and ANFFC's convergence."""
    by = {(r.spec.case, r.spec.controller): r for r in results}
    checks: list[Check] = []
    for case in cases:
        for idx in INDICES:
            checks.append(_ordering_check(by, case, idx, paper))
        checks.append(_convergence_check(by.get((case, "ANFFC")), case, metrics))
    return checks
