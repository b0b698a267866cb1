"""P2's metrics (consensus time, minimum distance, velocity spread, inputs, sample ages) from
the recorded tables, and the paper's claims checked over every run."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hil.studies.base import Check, RunData, RunResult
from hil.studies.p2_consensus.config import Metrics


def aligned_tables(data: RunData, names: Sequence[str]) -> tuple[
        np.ndarray, dict[str, dict[str, np.ndarray]]]:
    """Every robot's states at the ticks all of them recorded: (t, robot → column → array)."""
    for n in names:
        if n not in data.states:
            raise ValueError(f"run {data.spec.label}: no recorded states for robot {n}")
    common = data.states[names[0]]["tick"]
    for n in names[1:]:
        common = np.intersect1d(common, data.states[n]["tick"])
    out: dict[str, dict[str, np.ndarray]] = {}
    for n in names:
        tab = data.states[n]
        rows = np.searchsorted(tab["tick"], common)
        out[n] = {k: v[rows] for k, v in tab.items()}
    return out[names[0]]["t"], out


def _command_maxima(data: RunData, names: Sequence[str]) -> dict[str, float]:
    """The largest |u|, |u_ca| and neighbour-sample age any robot's commands recorded."""
    u_max = ca_max = age_max = 0.0
    for n in names:
        cmd = data.commands.get(n, {})
        # commands.csv has a column per neighbour of anyone: NaN in other robots' rows
        for key, col in cmd.items():
            vals = np.abs(col[np.isfinite(col)])
            if not len(vals):
                continue
            if key in ("ux", "uy"):
                u_max = max(u_max, float(vals.max()))
            elif key in ("ca_x", "ca_y"):
                ca_max = max(ca_max, float(vals.max()))
            elif key.startswith("age_"):
                age_max = max(age_max, float(vals.max()))
    return {"max_abs_u": u_max, "max_abs_u_ca": ca_max, "neighbour_age_max_s": age_max}


def consensus_metrics(data: RunData, names: Sequence[str], m: Metrics) -> dict[str, float]:
    """Errors, time to consensus, minimum distance and the final velocity spread of one run."""
    t, tabs = aligned_tables(data, names)
    E = np.stack([np.stack([tabs[n]["ex_m"], tabs[n]["ey_m"]], axis=-1) for n in names],
                 axis=1)                                   # (ticks, robots, 2)
    err = np.max(np.abs(E), axis=(1, 2))
    above = np.flatnonzero(err >= m.threshold_m)
    if len(above) == 0:
        t_cons = float(t[0])
    elif above[-1] + 1 < len(t):
        t_cons = float(t[above[-1] + 1])
    else:
        t_cons = -1.0                                      # not reached
    P = np.stack([np.stack([tabs[n]["x_m"], tabs[n]["y_m"]], axis=-1) for n in names],
                 axis=1)
    V = np.stack([np.stack([tabs[n]["vx_m_s"], tabs[n]["vy_m_s"]], axis=-1) for n in names],
                 axis=1)
    dmin = math.inf
    spread = np.zeros(len(t))
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            dmin = min(dmin, float(np.min(np.linalg.norm(P[:, i] - P[:, j], axis=-1))))
            spread = np.maximum(spread, np.linalg.norm(V[:, i] - V[:, j], axis=-1))
    last = t >= t[-1] - m.window_s + 1e-9
    out = {"initial_error_m": float(err[0]), "final_error_m": float(err[-1]),
           "consensus_reached": 1.0 if t_cons >= 0 else 0.0,
           "time_to_consensus_s": t_cons, "min_distance_m": dmin,
           "velocity_spread_final_m_s": float(np.mean(spread[last]))}
    out.update(_command_maxima(data, names))
    return out


def _case_checks(case: str, met: dict[str, float], m: Metrics, ds: float, tau_s: float,
                 period_s: float) -> list[Check]:
    ok = met.get("consensus_reached", 0.0) > 0 and met["final_error_m"] < m.threshold_m
    checks = [
        Check(f"{case}: consensus (offsets < {m.threshold_m:g} m for good)", bool(ok),
              f"max offset {met['initial_error_m']:.3g} m at start, {met['final_error_m']:.2g} m "
              f"at the end; below {m.threshold_m:g} m from t = "
              f"{met['time_to_consensus_s']:.1f} s"),
        Check(f"{case}: common velocity",
              met["velocity_spread_final_m_s"] < m.velocity_tolerance_m_s,
              f"largest pairwise velocity difference {met['velocity_spread_final_m_s']:.2g} m/s "
              f"over the last {m.window_s:g} s (< {m.velocity_tolerance_m_s:g})"),
        Check(f"{case}: minimum distance > safety distance d_s", met["min_distance_m"] > ds,
              f"min pairwise distance {met['min_distance_m']:.3f} m, d_s = {ds:g} m"),
        Check(f"{case}: no collision", met["min_distance_m"] > m.collision_distance_m,
              f"min pairwise distance {met['min_distance_m']:.3f} m > robot diameter "
              f"{m.collision_distance_m:g} m")]
    if tau_s > 0:
        age = met.get("neighbour_age_max_s", 0.0)
        checks.append(Check(
            f"{case}: neighbour states arrive τ late (bus)",
            abs(age - tau_s) < 0.5 * period_s,
            f"oldest neighbour sample used {age:.2f} s old, τ = {tau_s:g} s"))
    return checks


def consensus_checks(results: list[RunResult], cases: Sequence[str], ctrl: str, m: Metrics,
                     ds: float, tau_s: float, period_s: float) -> list[Check]:
    """Per case, under ``ctrl``: consensus, a common velocity, the distances, τ from the bus."""
    checks: list[Check] = []
    by = {(r.spec.case, r.spec.controller): r for r in results}
    for case in cases:
        r = by.get((case, ctrl))
        if r is None:
            checks.append(Check(f"{case}: {ctrl} ran", False, "no completed run"))
            continue
        checks.extend(_case_checks(case, r.metrics, m, ds, tau_s, period_s))
    return checks


def _delay_check(case: str, met: dict[str, float], m: Metrics, negative: bool) -> Check:
    res, eff = met.get("eq2_residual", math.nan), met.get("delay_effect_max_abs_u", math.nan)
    changes = bool(res < 1e-9 and eff >= m.delay_effect_min)
    detail = (f"the recorded u, w are eq. 2 (written out from the file's matrices) on the "
              f"neighbour samples used (largest residual "
              f"{res:.2g}); on the neighbours' current states (τ = 0) eq. 2 would differ by up to "
              f"{eff:.3g} (threshold {m.delay_effect_min:g})")
    if negative:
        return Check(f"{case}: negative control: τ does not change the uncoupled command",
                     not changes, detail)
    return Check(f"{case}: τ changes the command (eq. 2 on τ-old samples)", changes, detail)


def _agreement_check(case: str, met: dict[str, float], m: Metrics, negative: bool) -> Check:
    ratio = met.get("agreement_ratio", math.nan)
    agrees = bool(ratio <= m.agreement_ratio)
    final = met.get("disagreement_final_m", math.nan)
    iso = met.get("disagreement_isolated_m", math.nan)
    detail = (f"under the per-robot bias the error states end {final:.3g} m apart; isolated "
              f"robots {iso:.3g} m (ratio {ratio:.3f}, at most {m.agreement_ratio:g} to agree)")
    if negative:
        return Check(f"{case}: negative control: uncoupled robots do not agree under the bias",
                     not agrees, detail)
    return Check(f"{case}: the error states agree under a per-robot bias (coupling)", agrees,
                 detail)


def coupling_checks(results: list[RunResult], cases: Sequence[str], ctrl: str, m: Metrics,
                    bias_suffix: str, negative: str = "uncoupled") -> list[Check]:
    """What the coupling and the delay do: τ changes ``ctrl``'s command, and its robots agree
    under the bias; the uncoupled negative control (when run) fails both."""
    by = {(r.spec.case, r.spec.controller): r.metrics for r in results}
    checks: list[Check] = []
    for case in cases:
        for name, neg in ((ctrl, False), (negative, True)):
            if neg and not any(c == negative for _, c in by):
                continue
            if (case, name) in by:
                checks.append(_delay_check(case, by[(case, name)], m, neg))
            if (case + bias_suffix, name) in by:
                checks.append(_agreement_check(case, by[(case + bias_suffix, name)], m, neg))
            elif any(k[0].endswith(bias_suffix) for k in by):
                checks.append(Check(f"{case}{bias_suffix}: {name} ran", False, "no completed run"))
    return checks


def certificate_checks(certs: Mapping[str, Mapping[str, Any]], tau_s: float, scan_s: float) \
        -> list[Check]:
    """Per case: the reconstructed model certified stable at τ (radius < 1 and LK-LMI feasible);
    the printed model's certificate beside it."""
    checks: list[Check] = []
    for case, c in certs.items():
        rec, pr = c["reconstructed"], c["printed"]
        checks.append(Check(
            f"{case}: the reconstructed model is certified stable at τ = {tau_s:g} s",
            bool(rec.stable and rec.lmi_feasible),
            f"reconstructed: {rec.text(scan_s)}; printed: {pr.text(scan_s)}"))
    return checks
