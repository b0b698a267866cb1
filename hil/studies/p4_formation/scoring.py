"""The P4 formation metrics (from the recorded tables) and the claims checked over every run.

Metrics: final percent errors %e_DR = |e_DR|/|DR_des|·100, %e_CR = |e_CR|/|CR_des|·100 (eqs.
15–16) per follower at the last recorded tick (true states), plus the absolute errors [m], how
far the leader's vehicle strays from its path, the leader updates a follower received and how
often the guard trimmed a command.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np

from hil.control.formation_p4 import leader_frame_errors
from hil.studies.base import Check, RunData, RunResult
from hil.studies.p4_formation.agents import LeaderMotion
from hil.studies.p4_formation.config import Desired


def final_errors(data: RunData, leader: str,
                 followers: Mapping[str, Desired]) -> dict[str, float]:
    """Final DR/CR errors per follower from the recorded true states (last common tick)."""
    lead = data.states.get(leader)
    if lead is None:
        raise ValueError(f"run {data.spec.label}: no recorded states for {leader}")
    out: dict[str, float] = {}
    for f, d in followers.items():
        tab = data.states.get(f)
        if tab is None:
            raise ValueError(f"run {data.spec.label}: no recorded states for {f}")
        ticks = np.intersect1d(lead["tick"], tab["tick"])
        k = ticks[-1]
        i, j = int(np.searchsorted(lead["tick"], k)), int(np.searchsorted(tab["tick"], k))
        e_dr, e_cr, _, _ = leader_frame_errors(
            (float(tab["x_m"][j]), float(tab["y_m"][j])),
            (float(lead["x_m"][i]), float(lead["y_m"][i])),
            (float(lead["vx_m_s"][i]), float(lead["vy_m_s"][i])), d.dr_des_m, d.cr_des_m,
            float(lead["heading_rad"][i]) if "heading_rad" in lead else 0.0)
        out[f"{f}_e_dr_m"] = e_dr
        out[f"{f}_e_cr_m"] = e_cr
        out[f"{f}_dr_pct"] = abs(e_dr) / abs(d.dr_des_m) * 100.0
        out[f"{f}_cr_pct"] = abs(e_cr) / abs(d.cr_des_m) * 100.0
        out[f"{f}_speed_final_m_s"] = float(np.hypot(tab["vx_m_s"][j], tab["vy_m_s"][j]))
        out[f"{f}_speed_max_m_s"] = float(np.max(np.hypot(tab["vx_m_s"], tab["vy_m_s"])))
    return out


def command_metrics(cmd: Mapping[str, np.ndarray], f: str, period_s: float) -> dict[str, float]:
    """What follower ``f``'s recorded commands say: leader updates, guard, commanded speed."""
    out: dict[str, float] = {}
    if "leader_tick" in cmd and len(cmd["leader_tick"]) > 0:
        lt = np.asarray(cmd["leader_tick"], dtype=float)
        changes = np.flatnonzero(np.diff(lt) != 0)
        out[f"{f}_leader_updates"] = float(len(changes) + 1)
        if len(changes) > 1:
            out[f"{f}_update_interval_mean_s"] = float(np.mean(np.diff(changes)) * period_s)
    if "guard_scale" in cmd and len(cmd["guard_scale"]) > 0:
        # how often the safety net had to trim the CR part (the Velocity FIS did not)
        out[f"{f}_guard_acted"] = float(np.sum(np.asarray(cmd["guard_scale"]) < 1 - 1e-9))
    if "vx_cmd_m_s" in cmd and len(cmd["vx_cmd_m_s"]) > 0:
        out[f"{f}_cmd_speed_max_m_s"] = float(np.max(np.hypot(cmd["vx_cmd_m_s"],
                                                              cmd["vy_cmd_m_s"])))
    return out


def formation_metrics(data: RunData, leader: str, followers: Mapping[str, Desired],
                      motion: LeaderMotion | None, period_s: float) -> dict[str, float]:
    """Every metric of one run (``motion``: the leader's path, None if the case is unknown)."""
    out = final_errors(data, leader, followers)
    lead = data.states[leader]
    if motion is not None and len(lead["t"]) > 0:
        # the leader's vehicle tracks the case's path through its own dynamics
        ref = np.array([motion.position_m(float(t)) for t in lead["t"]])
        dev = np.hypot(lead["x_m"] - ref[:, 0], lead["y_m"] - ref[:, 1])
        out["leader_path_error_max_m"] = float(np.max(dev))
    for f in followers:
        out.update(command_metrics(data.commands.get(f, {}), f, period_s))
    return out


def _pct_keys(followers: Mapping[str, Desired]) -> list[str]:
    return [f"{f}_{a}_pct" for f in followers for a in ("dr", "cr")]


def below_max_check(results: list[RunResult], followers: Mapping[str, Desired],
                    max_pct: float) -> Check:
    """Every run's final percent errors below ``max_pct``."""
    worst = []
    ok = True
    for r in results:
        vals = [r.metrics.get(k, math.inf) for k in _pct_keys(followers)]
        m = max(vals)
        worst.append(f"{r.spec.label} {m:.3g}%")
        ok = ok and m < max_pct
    return Check(f"every case < {max_pct:g} % on DR and CR (Tables 17/19/21/25)",
                 ok and bool(results), "worst per run: " + ", ".join(worst))


def invariance_checks(results: list[RunResult], followers: Mapping[str, Desired],
                      pairs: list[list[str]], controllers: list[str],
                      tol_pct: float) -> list[Check]:
    """Each pair's rotated case gives the original's percent errors (pairs not run: none)."""
    checks: list[Check] = []
    by = {(r.spec.case, r.spec.controller): r for r in results}
    for a, b in pairs:
        for ctrl in controllers:
            ra, rb = by.get((a, ctrl)), by.get((b, ctrl))
            if ra is None or rb is None:
                continue
            diff = max(abs(ra.metrics.get(k, math.nan) - rb.metrics.get(k, math.nan))
                       for k in _pct_keys(followers))
            checks.append(Check(
                f"{b} = {a} (rotation/translation invariance, {ctrl})",
                bool(diff <= tol_pct),
                f"largest difference of the percent errors {diff:.3g} % points "
                f"(tolerance {tol_pct:g})"))
    return checks


def speed_limit_checks(results: list[RunResult], followers: Mapping[str, Desired],
                       v_max_of_case: Callable[[str], float]) -> list[Check]:
    """Every follower's commanded speed stays within its case's V_max."""
    checks: list[Check] = []
    for f in followers:
        vmax_ok = True
        detail = []
        for r in results:
            vmax = v_max_of_case(r.spec.case)
            s = r.metrics.get(f"{f}_cmd_speed_max_m_s", 0.0)
            detail.append(f"{r.spec.label} {s:.3g}/{vmax:g}")
            vmax_ok = vmax_ok and s <= vmax * (1 + 1e-9)
        checks.append(Check(f"{f}: commanded |V_F| <= V_max", vmax_ok, ", ".join(detail)))
    return checks
