"""The P4 formation metrics (from the recorded tables) and the claims checked over every run.

Metrics: final percent errors %e_DR = |e_DR|/|DR_des|·100, %e_CR = |e_CR|/|CR_des|·100 (eqs.
15–16) per follower at the last recorded tick (true states), plus the absolute errors [m], how
far the leader's vehicle strays from its path, the leader updates a follower received and how
often the guard trimmed a command; the pre-guard speed |(V_FDR, V_FCR,lim)| (what the Velocity
FIS left, before our safety net); the settling times: the first instant after which %e_DR,
%e_CR (and both) stay below ``max_pct`` to the end of the run (inf: not settled).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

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
    if "v_fdr_m_s" in cmd and len(cmd["v_fdr_m_s"]) > 0:
        # the speed the Velocity FIS left, before the guard (the signal the claim is about)
        pre = np.hypot(np.asarray(cmd["v_fdr_m_s"], dtype=float),
                       np.asarray(cmd["v_fcr_lim_m_s"], dtype=float))
        out[f"{f}_speed_pre_guard_max_m_s"] = float(np.nanmax(pre)) if np.isfinite(
            pre).any() else float("nan")
    if "vx_cmd_m_s" in cmd and len(cmd["vx_cmd_m_s"]) > 0:
        out[f"{f}_cmd_speed_max_m_s"] = float(np.max(np.hypot(cmd["vx_cmd_m_s"],
                                                              cmd["vy_cmd_m_s"])))
    return out


#: the leader data a follower's command used → the recorded leader state it is compared with
#: (heading may be absent: 0)
_STATE_OF = {"leader_x_m": "x_m", "leader_y_m": "y_m", "leader_vx_m_s": "vx_m_s",
             "leader_vy_m_s": "vy_m_s", "leader_heading_rad": "heading_rad"}
LEADER_DATA = tuple(_STATE_OF)


def hold_metrics(cmd: Mapping[str, np.ndarray], lead: Mapping[str, np.ndarray], f: str,
                 period_s: float) -> dict[str, float]:
    """Follower ``f``'s update instants as it saw them (a new ``leader_tick``) and whether the
    leader data its commands used stayed the delivered sample in between: the sd of the
    intervals [s] and the rows whose used data moved without an update or is not the
    leader's recorded state at the used tick (NaN when the data used was not recorded)."""
    if "leader_tick" not in cmd or len(cmd["leader_tick"]) == 0:
        return {}
    lt = np.asarray(cmd["leader_tick"], dtype=float)
    changes = np.flatnonzero(np.diff(lt) != 0)   # the intervals of command_metrics' mean
    out: dict[str, float] = {f"{f}_update_intervals": float(max(len(changes) - 1, 0))}
    if len(changes) > 2:
        out[f"{f}_update_interval_sd_s"] = float(np.std(np.diff(changes), ddof=1) * period_s)
    ok = lt >= 0   # -1: nothing delivered yet
    lt = lt[ok]
    if not all(k in cmd for k in LEADER_DATA):
        out[f"{f}_hold_violations"] = math.nan
        return out
    used = np.stack([np.asarray(cmd[k], dtype=float)[ok] for k in LEADER_DATA], axis=1)
    moved = np.any(np.diff(used, axis=0) != 0, axis=1) & (np.diff(lt) == 0)
    ticks = np.asarray(lead["tick"], dtype=float)
    rows = np.minimum(np.searchsorted(ticks, lt), len(ticks) - 1)
    sent = np.stack([np.asarray(lead[_STATE_OF[k]], dtype=float)[rows]
                     if _STATE_OF[k] in lead else np.zeros(len(lt)) for k in LEADER_DATA],
                    axis=1)
    other = (ticks[rows] != lt) | np.any(
        np.abs(used - sent) > 1e-9 * np.maximum(1.0, np.abs(sent)), axis=1)
    other[1:] |= moved
    out[f"{f}_hold_violations"] = float(np.sum(other))
    return out


def _settled_at(t: np.ndarray, pct: np.ndarray, max_pct: float) -> float:
    """The first instant after which ``pct`` stays below ``max_pct`` (inf: never)."""
    bad = np.flatnonzero(~(pct < max_pct))
    if bad.size == 0:
        return float(t[0])
    return float(t[bad[-1] + 1]) if bad[-1] + 1 < len(t) else math.inf


def settle_times(data: RunData, leader: str, followers: Mapping[str, Desired],
                 max_pct: float) -> dict[str, float]:
    """Per follower: when %e_DR, %e_CR and both first stay below ``max_pct`` [s]."""
    lead = data.states[leader]
    out: dict[str, float] = {}
    for f, d in followers.items():
        tab = data.states[f]
        ticks, i, j = np.intersect1d(lead["tick"], tab["tick"], return_indices=True)
        if ticks.size == 0:
            continue
        u_angle = np.arctan2(lead["vy_m_s"][i], lead["vx_m_s"][i])
        if "heading_rad" in lead:   # a leader at rest: its heading (as leader_frame_errors)
            still = np.hypot(lead["vx_m_s"][i], lead["vy_m_s"][i]) <= 1e-9
            u_angle = np.where(still, lead["heading_rad"][i], u_angle)
        rx, ry = tab["x_m"][j] - lead["x_m"][i], tab["y_m"][j] - lead["y_m"][i]
        dr = rx * np.cos(u_angle) + ry * np.sin(u_angle)
        cr = -rx * np.sin(u_angle) + ry * np.cos(u_angle)
        dr_pct = np.abs(d.dr_des_m - dr) / abs(d.dr_des_m) * 100.0
        cr_pct = np.abs(d.cr_des_m - cr) / abs(d.cr_des_m) * 100.0
        t = np.asarray(tab["t"], dtype=float)[j]
        out[f"{f}_dr_settle_s"] = _settled_at(t, dr_pct, max_pct)
        out[f"{f}_cr_settle_s"] = _settled_at(t, cr_pct, max_pct)
        out[f"{f}_settle_s"] = _settled_at(t, np.maximum(dr_pct, cr_pct), max_pct)
    return out


def formation_metrics(data: RunData, leader: str, followers: Mapping[str, Desired],
                      motion: LeaderMotion | None, period_s: float,
                      max_pct: float = 10.0) -> dict[str, float]:
    """Every metric of one run (``motion``: the leader's path, None if the case is unknown)."""
    out = final_errors(data, leader, followers)
    out.update(settle_times(data, leader, followers, max_pct))
    lead = data.states[leader]
    if motion is not None and len(lead["t"]) > 0:
        # the leader's vehicle tracks the case's path through its own dynamics
        ref = np.array([motion.position_m(float(t)) for t in lead["t"]])
        dev = np.hypot(lead["x_m"] - ref[:, 0], lead["y_m"] - ref[:, 1])
        out["leader_path_error_max_m"] = float(np.max(dev))
    for f in followers:
        out.update(command_metrics(data.commands.get(f, {}), f, period_s))
        out.update(hold_metrics(data.commands.get(f, {}), lead, f, period_s))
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


def _of(results: list[RunResult], controller: str) -> list[RunResult]:
    return [r for r in results if r.spec.controller == controller]


def guard_check(results: list[RunResult], followers: Mapping[str, Desired], controller: str,
                max_ticks: int) -> Check:
    """The guard (our |V_F| safety net) acts on at most ``max_ticks`` ticks per follower: the
    Velocity FIS, not the guard, keeps the speed (the pre-guard speed is in the detail)."""
    runs = _of(results, controller)
    worst, detail = 0.0, []
    for r in runs:
        acted = [r.metrics.get(f"{f}_guard_acted", math.inf) for f in followers]
        pre = max(r.metrics.get(f"{f}_speed_pre_guard_max_m_s", math.nan) for f in followers)
        worst = max(worst, *acted)
        detail.append(f"{r.spec.case} {max(acted):g} ticks (pre-guard |V_F| {pre:.4g})")
    return Check(f"{controller}: the |V_F| guard acts on <= {max_ticks} ticks (the Velocity "
                 "FIS keeps |V_F| <= V_max)", bool(runs) and worst <= max_ticks,
                 ", ".join(detail))


def settle_order_check(results: list[RunResult], followers: Mapping[str, Desired],
                       controller: str, order: list[list[str]]) -> Check:
    """Groups of cases settle in the thesis's order (§4.2.1: 1a fastest, then 1b, 2x, 3x/4x)."""
    by = {r.spec.case: r for r in _of(results, controller)}
    spans = []
    for group in order:
        times = [max(by[c].metrics.get(f"{f}_settle_s", math.inf) for f in followers)
                 for c in group if c in by]
        if times:
            spans.append((group, min(times), max(times)))
    ok = (bool(spans) and all(math.isfinite(hi) for _, _, hi in spans)
          and all(a[2] < b[1] for a, b in zip(spans, spans[1:], strict=False)))
    text = " < ".join(f"{'/'.join(g)} {lo:.0f}-{hi:.0f} s" for g, lo, hi in spans)
    return Check(f"{controller}: the cases settle (< max_pct for good) in the thesis's order",
                 ok, text)


def dr_lag_check(results: list[RunResult], followers: Mapping[str, Desired],
                 paper: Mapping[str, Mapping[str, Any]]) -> Check | None:
    """Where the thesis's larger final error is >= 1 % and tenfold the other, ours is on the same
    axis (Table 17: the fast-leader cases keep a DR error ≈ 5.6 % with CR small); None when
    no published pair qualifies. The settling times
    per axis (which of DR/CR lags in time) are in the detail: the thesis gives them only as
    figures."""
    ok, detail, lag = True, [], []
    for r in results:
        for f in followers:
            p = paper.get(r.spec.case, {}).get(f)
            if p is None:
                continue
            d, c = r.metrics.get(f"{f}_dr_pct", math.nan), r.metrics.get(f"{f}_cr_pct", math.nan)
            lag.append(f"{r.spec.label} {f} DR {r.metrics.get(f'{f}_dr_settle_s', math.nan):.0f}"
                       f"/CR {r.metrics.get(f'{f}_cr_settle_s', math.nan):.0f} s")
            big, small = max(p.dr_pct, p.cr_pct), min(p.dr_pct, p.cr_pct)
            if big < 1.0 or big < 10 * small:   # no clear pattern in the thesis's numbers
                continue
            same = (p.dr_pct > p.cr_pct) == (d > c)
            ok = ok and same
            detail.append(f"{r.spec.label} {f}: thesis DR {p.dr_pct:g}/CR {p.cr_pct:g} %, ours "
                          f"{d:.3g}/{c:.3g} %{'' if same else ' (other axis)'}")
    if not detail:
        return None
    return Check("the larger final error is on the thesis's axis (where it is >= 1 % and "
                 "tenfold the other)", ok,
                 "; ".join(detail) + ". Settling per axis: " + ", ".join(lag))


def negative_speed_check(results: list[RunResult], followers: Mapping[str, Desired],
                         controller: str, v_max_of_case: Callable[[str], float]) -> Check:
    """The negative control (Velocity FIS bypassed): the pre-guard |V_F| exceeds V_max, i.e. the
    guard check would catch it. Its < max_pct result is in the detail."""
    runs = _of(results, controller)
    over, detail = False, []
    for r in runs:
        vmax = v_max_of_case(r.spec.case)
        pre = max(r.metrics.get(f"{f}_speed_pre_guard_max_m_s", 0.0) for f in followers)
        acted = max(r.metrics.get(f"{f}_guard_acted", 0.0) for f in followers)
        pct = max(r.metrics.get(f"{f}_{a}_pct", math.inf) for f in followers
                  for a in ("dr", "cr"))
        over = over or pre > vmax * (1 + 1e-6)
        detail.append(f"{r.spec.case} pre-guard |V_F| {pre:.4g}/{vmax:g} on "
                      f"{acted:g} guarded ticks, final worst {pct:.3g} %")
    return Check(f"negative control {controller}: |V_F| exceeds V_max without the Velocity FIS",
                 bool(runs) and over, ", ".join(detail))


def seen_interval_sd_s(update_s: float, update_std_s: float, period_s: float) -> float:
    """The sd of the update intervals a follower sees: instants N(update_s, update_std_s)
    apart are taken at the next tick, which adds two independent uniform [0, T) roundings
    (variance T²/6) once σ > 0; with σ = 0 every interval is update_s (a whole number of T)."""
    if update_std_s <= 0:
        return 0.0
    return math.sqrt(update_std_s**2 + period_s**2 / 6.0)


def hold_check(results: list[RunResult], followers: Mapping[str, Desired],
               links: Mapping[str, tuple[float, float]], period_s: float) -> Check | None:
    """Claim (thesis §4.2.3): a follower gets the leader's data only at update instants spaced
    N(μ, σ) (``links``: follower → the leader link's μ, σ [s]) and holds it in between. Per
    run and follower the seen intervals' mean and sd within 4 standard errors (+ the rounding
    of the two ends) of μ and ``seen_interval_sd_s``, and no row whose used leader data
    moved without an update or is not the leader's recorded state at the tick it names.
    None when no link has update instants."""
    links = {f: v for f, v in links.items() if v[0] > 0}
    if not links:
        return None
    ok, detail = bool(results), []
    for r in results:
        for f, (mu, sigma) in links.items():
            n = r.metrics.get(f"{f}_update_intervals", 0.0)
            mean = r.metrics.get(f"{f}_update_interval_mean_s", math.nan)
            sd = r.metrics.get(f"{f}_update_interval_sd_s", math.nan)
            bad = r.metrics.get(f"{f}_hold_violations", math.nan)
            want = seen_interval_sd_s(mu, sigma, period_s)
            tol_mean = 4 * want / math.sqrt(max(n, 1)) + 2 * period_s / max(n, 1) + 1e-9
            tol_sd = 4 * want / math.sqrt(max(2 * (n - 1), 1)) + 1e-9
            good = (n >= 3 and abs(mean - mu) <= tol_mean and abs(sd - want) <= tol_sd
                    and bad == 0)
            ok = ok and good
            detail.append(f"{r.spec.label} {f}: {n:g} intervals, mean {mean:.3f} s (want "
                          f"{mu:g} ± {tol_mean:.2g}), sd {sd:.3f} s (want {want:.3f} ± "
                          f"{tol_sd:.2g}), {bad:g} rows not held")
    mus = sorted({v for v in links.values()})
    spec = ", ".join(f"~ N({mu:g}, {sigma:g}) s" if sigma > 0 else f"= {mu:g} s"
                     for mu, sigma in mus)
    return Check(f"followers take the leader's data at update instants Δt {spec} and hold "
                 "it in between", ok, "; ".join(detail))
