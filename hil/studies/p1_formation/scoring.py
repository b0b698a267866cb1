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


def itse_itae(t: np.ndarray, E: np.ndarray, integration: str) -> tuple[float, float]:
    """ITSE ∫ t Σ_i (e_xi² + e_yi²) dt and ITAE ∫ t Σ_i (|e_xi| + |e_yi|) dt."""
    return (integrate(t * np.sum(E**2, axis=(1, 2)), t, integration),
            integrate(t * np.sum(np.abs(E), axis=(1, 2)), t, integration))


def formation_metrics(data: RunData, t: np.ndarray, E: np.ndarray, followers: tuple[str, ...],
                      metrics: Metrics) -> dict[str, float]:
    """ITSE, ITAE, initial/final RMS error, final peak error and the saturated fraction."""
    itse, itae = itse_itae(t, E, metrics.integration)
    rms = np.sqrt(np.mean(E**2, axis=(1, 2)))
    final = t >= (t[-1] - metrics.converge_window_s + 1e-9)
    out = {"ITSE": itse, "ITAE": itae,
           "e_rms_initial_m": float(rms[0]), "e_rms_final_m": float(np.mean(rms[final])),
           "e_max_final_m": float(np.max(np.abs(E[final])))}
    out.update(reading_metrics(t, E, metrics.integration))
    sat = []
    for f in followers:
        cmd = data.commands.get(f, {})
        if "saturated" in cmd:
            sat.append(np.asarray(cmd["saturated"], dtype=float))
    if sat:
        out["saturated_fraction"] = float(np.mean(np.concatenate(sat)))
    out.update(adaptation_metrics(data, followers))
    return out


def reading_metrics(t: np.ndarray, E: np.ndarray, integration: str) -> dict[str, float]:
    """ITSE/ITAE under the other readings of the paper's formula: summed over the samples
    without dt (``_sum``: [m² s], [m s]) and with the sum over followers and axes inside the
    square / absolute value (``_literal``: ∫ t (Σ e)² dt, ∫ t |Σ e| dt). In cm they are our
    values × 1e4 / × 1e2 (reading_table)."""
    lit = np.sum(E, axis=(1, 2))
    return {"ITSE_sum": float(np.sum(t * np.sum(E**2, axis=(1, 2)))),
            "ITAE_sum": float(np.sum(t * np.sum(np.abs(E), axis=(1, 2)))),
            "ITSE_literal": integrate(t * lit**2, t, integration),
            "ITAE_literal": integrate(t * np.abs(lit), t, integration)}


def adaptation_metrics(data: RunData, followers: tuple[str, ...]) -> dict[str, float]:
    """An ANFFC run's eq. 25 signals: Σ S·Δ over followers, axes and periods, with Δ what the
    adaptation changed in û_NFC + u_c at that period's S [m²/s]; the fraction of the periods
    whose adaptation was frozen by the anti-windup (a safety net, not in the paper)."""
    cmds = [data.commands.get(f, {}) for f in followers]
    if not cmds or not all("adapt_dx_m_s" in c for c in cmds):
        return {}
    descent = sum(float(np.sum(c["S_x"] * c["adapt_dx_m_s"] + c["S_y"] * c["adapt_dy_m_s"]))
                  for c in cmds)
    frozen = np.concatenate([np.asarray(c["adapt_frozen"], dtype=float) for c in cmds])
    return {"adaptation_S_delta_m2_s": descent, "adaptation_frozen_fraction":
            float(np.mean(frozen))}


def _published(paper: Paper, case: str, idx: str) -> str:
    """Every published table's CA, NFC, ANFFC on one index and case (e.g. table2, table3)."""
    parts = []
    for tname, table in paper.tables().items():
        row = table.get(case)
        got = {c: getattr(getattr(row, c, None), idx, None) for c in CONTROLLERS}
        if row is None or any(v is None for v in got.values()):
            continue
        vals = {c: float(v or 0.0) for c, v in got.items()}
        parts.append(f"paper {tname} CA {vals['CA']:g}, NFC {vals['NFC']:g}, ANFFC "
                     f"{vals['ANFFC']:g} (NFC/CA {vals['NFC'] / vals['CA']:.3g}, ANFFC/CA "
                     f"{vals['ANFFC'] / vals['CA']:.3g})")
    return "; ".join(parts)


def _index(by: Mapping[tuple[str, str], RunResult], case: str, ctrl: str, idx: str) \
        -> float | None:
    r = by.get((case, ctrl))
    v = r.metrics.get(idx) if r is not None else None
    return None if v is None else float(v)


def _ordered(by: Mapping[tuple[str, str], RunResult], case: str, idx: str,
             best: str = "ANFFC") -> tuple[bool | None, str]:
    """Is ``best`` < NFC < CA on ``idx`` (None if a run is missing), and the figures."""
    v = {c: _index(by, case, c, idx) for c in ("CA", "NFC", best)}
    if any(x is None for x in v.values()):
        return None, "not every controller was run"
    ca, nfc, top = (float(v[c] or 0.0) for c in ("CA", "NFC", best))
    return top < nfc < ca, (f"ours CA {ca:.3g}, NFC {nfc:.3g}, {best} {top:.3g} "
                            f"(NFC/CA {nfc / ca:.3g}, {best}/CA {top / ca:.3g})")


def _ordering_check(by: Mapping[tuple[str, str], RunResult], case: str, idx: str,
                    paper: Paper) -> Check:
    """Claim: ANFFC < NFC < CA on one index in one case, with every published table beside."""
    ok, detail = _ordered(by, case, idx)
    published = _published(paper, case, idx)
    return Check(f"{case}: {idx} ANFFC < NFC < CA", bool(ok),
                 detail + (f"; {published}" if published and ok is not None else ""))


def _ordering_control(by: Mapping[tuple[str, str], RunResult], case: str) -> Check:
    """Negative control of the ordering: with ANFFC_fixed in ANFFC's place it must fail."""
    name = f"{case}: the ordering fails with ANFFC_fixed in ANFFC's place (negative control)"
    got = {idx: _ordered(by, case, idx, "ANFFC_fixed") for idx in INDICES}
    if any(ok is None for ok, _ in got.values()):
        return Check(name, False, "ANFFC_fixed, NFC or CA was not run")
    held = [idx for idx, (ok, _) in got.items() if ok]
    verdict = (f"the fixed-parameter law also satisfies it on {', '.join(held)}: the ordering "
               "does not show the adaptation") if held else "the ordering fails as it must"
    return Check(name, not held, verdict + "; " + "; ".join(
        f"{idx}: {d}" for idx, (_, d) in got.items()))


def _beats(by: Mapping[tuple[str, str], RunResult], case: str, ctrl: str, ref: str) \
        -> tuple[bool | None, str]:
    """``ctrl`` below ``ref`` on both indices (None if a run is missing), and the figures."""
    parts, ok = [], True
    for idx in INDICES:
        a, b = _index(by, case, ctrl, idx), _index(by, case, ref, idx)
        if a is None or b is None:
            return None, f"{ctrl} or {ref} was not run"
        ok = ok and a < b
        parts.append(f"{idx} {ctrl} {a:.4g} vs {ref} {b:.4g} (ratio {a / b:.3f})")
    return ok, ", ".join(parts)


def _adaptation_checks(by: Mapping[tuple[str, str], RunResult], case: str) -> list[Check]:
    """Claim: the adaptation (eq. 25) is what makes the ANFFC better — it beats eq. 21 with
    the same parameters fixed (NFC_eq21); the negative control ANFFC_fixed must not."""
    ok, detail = _beats(by, case, "ANFFC", "NFC_eq21")
    ctl, ctl_detail = _beats(by, case, "ANFFC_fixed", "NFC_eq21")
    return [Check(f"{case}: ANFFC beats eq. 21 with fixed parameters (the adaptation "
                  "improves ITSE and ITAE)", bool(ok), detail),
            Check(f"{case}: ANFFC_fixed does not beat eq. 21 with fixed parameters (negative "
                  "control)", ctl is False, ctl_detail)]


def _descent_check(by: Mapping[tuple[str, str], RunResult], case: str) -> Check:
    """Eq. 25's Lyapunov argument: the adaptation moves û_NFC + u_c against S (Σ S·Δ < 0)."""
    name = f"{case}: eq. 25 moves the ANFFC's output against S (sum of S·Δ < 0)"
    r = by.get((case, "ANFFC"))
    v = r.metrics.get("adaptation_S_delta_m2_s") if r is not None else None
    if v is None:
        return Check(name, False, "ANFFC was not run (or recorded no adaptation signals)")
    frozen = r.metrics.get("adaptation_frozen_fraction", math.nan) if r is not None else math.nan
    ctl = by.get((case, "ANFFC_fixed"))
    ctl_v = ctl.metrics.get("adaptation_S_delta_m2_s") if ctl is not None else None
    detail = (f"ANFFC {v:.3g} m²/s (adaptation frozen by the anti-windup in {frozen:.0%} of "
              "the periods)")
    if ctl_v is not None:
        detail += f"; ANFFC_fixed {ctl_v:.3g} (no adaptation: must not pass)"
    return Check(name, v < 0, detail)


def _eq21_check(by: Mapping[tuple[str, str], RunResult], case: str) -> Check:
    """The ANFFC's recorded commands satisfy eq. 21 written out from the file (conformance)."""
    name = f"{case}: the ANFFC's commands are eq. 21 written out (residual < 1e-9 m/s)"
    res = {c: r.metrics.get("eq21_residual_m_s") for (k, c), r in by.items() if k == case}
    v = res.get("ANFFC")
    if v is None:
        return Check(name, False, "ANFFC was not run (or recorded no eq. 21 terms)")
    return Check(name, v < 1e-9, ", ".join(f"{c} {x:.2g} m/s" for c, x in res.items()
                                           if x is not None) + " (NFC: its direct law is not "
                 "eq. 21, so it must not vanish)")


def _convergence_check(r: RunResult | None, case: str, metrics: Metrics,
                       ctrl: str = "ANFFC") -> Check:
    """Claim: under ANFFC the RMS formation error falls below ratio × its initial value; with
    ``ctrl`` = CA the check is the negative control (CA lags a moving leader: must not)."""
    name = f"{case}: ANFFC formation error converges" if ctrl == "ANFFC" else \
        f"{case}: {ctrl} formation error does not converge (negative control)"
    if r is None:
        return Check(name, False, f"{ctrl} was not run")
    e0 = r.metrics.get("e_rms_initial_m", math.nan)
    ef = r.metrics.get("e_rms_final_m", math.nan)
    converged = bool(e0 > 0 and ef < metrics.converge_ratio * e0)
    return Check(name, converged if ctrl == "ANFFC" else not converged,
                 f"RMS error {e0:.3g} m at start, {ef:.3g} m over the "
                 f"last {metrics.converge_window_s:g} s (converged: < "
                 f"{metrics.converge_ratio:g} × start)")


def _saturation_check(by: Mapping[tuple[str, str], RunResult], case: str,
                      metrics: Metrics) -> Check:
    """The comparison is made on commands the wheels can follow: every controller's wheel
    commands (before the scaling) saturated in at most ``saturated_max`` of the periods."""
    name = (f"{case}: wheel commands within the limit (saturated in <= "
            f"{metrics.saturated_max:.0%} of the periods, every controller)")
    fr = {c: r.metrics.get("saturated_fraction") for (k, c), r in by.items() if k == case}
    if not fr or any(v is None for v in fr.values()):
        return Check(name, False, "saturation was not recorded")
    vals = {c: float(v or 0.0) for c, v in fr.items()}
    return Check(name, all(v <= metrics.saturated_max for v in vals.values()),
                 ", ".join(f"{c} {v:.0%}" for c, v in vals.items())
                 + " (before the safety nets: scaling, anti-windup)")


def _c2_worse_check(by: Mapping[tuple[str, str], RunResult], cases: list[str],
                    paper: Paper) -> list[Check]:
    """Paper §5.A (Fig. 6, Table 2): under the time-varying leader C2 CA and NFC get worse."""
    if not {"C1", "C2"} <= set(cases):
        return []
    name = "C1 → C2: CA and NFC get worse (ITSE and ITAE; paper §5.A, Table 2)"
    parts, ok = [], True
    for ctrl in ("CA", "NFC"):
        for idx in INDICES:
            a, b = _index(by, "C1", ctrl, idx), _index(by, "C2", ctrl, idx)
            if a is None or b is None:
                return [Check(name, False, f"{ctrl} was not run in both cases")]
            ok = ok and b > a
            pub = {t: (getattr(getattr(tab.get("C1"), ctrl, None), idx, None),
                       getattr(getattr(tab.get("C2"), ctrl, None), idx, None))
                   for t, tab in paper.tables().items()}
            ref = ", ".join(f"{t} {p1:g} → {p2:g}" for t, (p1, p2) in pub.items()
                            if p1 is not None and p2 is not None)
            parts.append(f"{ctrl} {idx} {a:.3g} → {b:.3g}" + (f" (paper {ref})" if ref else ""))
    return [Check(name, ok, "; ".join(parts))]


def formation_checks(results: list[RunResult], cases: list[str], paper: Paper,
                     metrics: Metrics) -> list[Check]:
    """Per case: the ordering on ITSE and ITAE, ANFFC's convergence, the adaptation's benefit,
    eq. 25's direction, the wheel limit, and each claim's negative control; then C1 → C2."""
    by = {(r.spec.case, r.spec.controller): r for r in results}
    checks: list[Check] = []
    for case in cases:
        for idx in INDICES:
            checks.append(_ordering_check(by, case, idx, paper))
        checks.append(_convergence_check(by.get((case, "ANFFC")), case, metrics))
        if (case, "CA") in by:
            checks.append(_convergence_check(by[(case, "CA")], case, metrics, "CA"))
        checks.append(_ordering_control(by, case))
        checks.extend(_adaptation_checks(by, case))
        checks.append(_descent_check(by, case))
        checks.append(_eq21_check(by, case))
        checks.append(_saturation_check(by, case, metrics))
    checks.extend(_c2_worse_check(by, cases, paper))
    return checks
