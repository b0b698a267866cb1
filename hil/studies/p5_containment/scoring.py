"""P5's metrics (effector errors against the containment goal, hull membership, reach time,
chattering as total variation of the applied commands) and the paper's claims over the runs.

Desired effector r_f* = D r_l, D = −L_ff⁻¹ L_fl (the containment goal; equals reference +
Table 1 offset). "Last part" = the last ``last_fraction`` of the run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from hil.control.containment_p5 import ContainmentWeights, total_variation
from hil.studies.base import Check, RunData, RunResult
from hil.studies.p5_containment.config import Metrics

Tracks = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
METRICS = ("final_error_max_m", "final_error_mean_m", "steady_error_max_m", "hull_fraction_last",
           "reach_time_s", "reached", "centroid_error_final_m", "centroid_error_steady_max_m",
           "tv_u_last_m_s_per_s", "tv_w_last_rad_s_per_s", "tv_u_total_m_s", "tv_w_total_rad_s",
           "max_abs_u_m_s", "max_abs_w_rad_s")


def desired_matrix(w: ContainmentWeights, leaders: Sequence[str],
                   followers: Sequence[str]) -> np.ndarray:
    """D (followers × leaders) with r_f* = D r_l = −L_ff⁻¹ L_fl r_l (the containment goal)."""
    L = w.laplacian
    fi = [w.names.index(n) for n in followers]
    li = [w.names.index(n) for n in leaders]
    return np.asarray(-np.linalg.solve(L[np.ix_(fi, fi)], L[np.ix_(fi, li)]))


def tracks(data: RunData, leaders: Sequence[str], followers: Sequence[str],
           D: np.ndarray) -> Tracks:
    """t, follower effectors (T, F, 3), leader points (T, Lc, 3), desired (T, F, 3)."""
    def eff(n: str) -> np.ndarray:
        tab = data.states[n]
        return np.stack([tab["hx_m"], tab["hy_m"], tab["hz_m"]], axis=1)

    n_t = min(len(data.states[n]["t"]) for n in tuple(leaders) + tuple(followers))
    t = np.asarray(data.states[followers[0]]["t"][:n_t], dtype=float)
    H = np.stack([eff(n)[:n_t] for n in followers], axis=1)
    Lp = np.stack([eff(n)[:n_t] for n in leaders], axis=1)
    return t, H, Lp, np.einsum("fl,tlk->tfk", D, Lp)


def _command_variation(data: RunData, followers: Sequence[str], t_from: float
                       ) -> dict[str, float]:
    """Summed over followers: total variation of the applied u, ω (after ``t_from`` and over
    the whole run) and the largest |u|, |ω|."""
    tv_u = tv_w = tv_u_all = tv_w_all = 0.0
    max_u = max_w = 0.0
    for f in followers:
        c = data.commands.get(f, {})
        if "u_m_s" not in c or not len(c["u_m_s"]):
            continue  # not commanded (a run that stopped before its first command)
        u = np.asarray(c.get("applied_u_m_s", c["u_m_s"]), dtype=float)
        w = np.asarray(c.get("applied_w_rad_s", c["w_rad_s"]), dtype=float)
        tc = np.asarray(c["t"], dtype=float)
        sel = tc >= t_from
        tv_u += total_variation(u[sel])
        tv_w += total_variation(w[sel])
        tv_u_all += total_variation(u)
        tv_w_all += total_variation(w)
        max_u, max_w = max(max_u, float(np.abs(u).max())), max(max_w, float(np.abs(w).max()))
    return {"tv_u": tv_u, "tv_w": tv_w, "tv_u_all": tv_u_all, "tv_w_all": tv_w_all,
            "max_u": max_u, "max_w": max_w}


def containment_metrics(data: RunData, leaders: Sequence[str], followers: Sequence[str],
                        D: np.ndarray, m: Metrics) -> dict[str, float]:
    """The run's errors, hull fraction, reach time and command smoothness (see the module)."""
    from scipy.spatial import Delaunay

    t, H, Lp, Hd = tracks(data, leaders, followers, D)
    if t.size == 0:  # nothing recorded (a run that failed at its start)
        return dict.fromkeys(METRICS, math.nan)
    E = H - Hd
    err = np.linalg.norm(E, axis=2)
    last = t >= t[-1] - m.last_fraction * (t[-1] - t[0])
    inside = np.zeros(err.shape, dtype=bool)
    for k in range(len(t)):
        inside[k] = Delaunay(Lp[k, :, :2]).find_simplex(H[k, :, :2]) >= 0
    worst = err.max(axis=1)
    above = np.flatnonzero(worst >= m.reach_tol_m)
    # never settled: the run's end (the check then fails on ``reached``)
    reached = above.size == 0 or above[-1] + 1 < len(t)
    reach = float(t[0]) if above.size == 0 else \
        float(t[above[-1] + 1]) if reached else float(t[-1])
    cen = np.linalg.norm(E.mean(axis=1), axis=1)
    n_last = int(last.sum())
    tv = _command_variation(data, followers, t[-1] - m.last_fraction * (t[-1] - t[0]))
    span = max(m.last_fraction * (t[-1] - t[0]), 1e-9)
    nf = len(followers)
    return {
        "final_error_max_m": float(err[-1].max()),
        "final_error_mean_m": float(err[-1].mean()),
        "steady_error_max_m": float(err[last].max()) if n_last else math.nan,
        "hull_fraction_last": float(inside[last].mean()) if n_last else math.nan,
        "reach_time_s": reach,
        "reached": 1.0 if reached else 0.0,
        "centroid_error_final_m": float(cen[-1]),
        "centroid_error_steady_max_m": float(cen[last].max()) if n_last else math.nan,
        "tv_u_last_m_s_per_s": tv["tv_u"] / span / nf,
        "tv_w_last_rad_s_per_s": tv["tv_w"] / span / nf,
        "tv_u_total_m_s": tv["tv_u_all"] / nf,
        "tv_w_total_rad_s": tv["tv_w_all"] / nf,
        "max_abs_u_m_s": tv["max_u"],
        "max_abs_w_rad_s": tv["max_w"],
    }


def _sigm_checks(name: str, met: Mapping[str, float], m: Metrics) -> list[Check]:
    """The smooth law: reach inside the hull in time, small errors, centroid ~0."""
    return [
        Check(f"{name}: followers reach their places inside the hull quickly",
              met["reached"] > 0 and met["reach_time_s"] <= m.reach_time_s
              and met["hull_fraction_last"] >= 1.0,
              f"all within {m.reach_tol_m:g} m after {met['reach_time_s']:.1f} s "
              f"(≤ {m.reach_time_s:g} s); inside the hull {100 * met['hull_fraction_last']:.1f}"
              " % of the last part"),
        Check(f"{name}: effector errors stay in a small ball",
              met["steady_error_max_m"] < m.error_tol_m,
              f"max error over the last part {met['steady_error_max_m']:.4f} m "
              f"(< {m.error_tol_m:g} m), final {met['final_error_max_m']:.4f} m"),
        Check(f"{name}: centroid error ~0",
              met["centroid_error_steady_max_m"] < m.centroid_tol_m,
              f"{met['centroid_error_steady_max_m']:.4f} m over the last part "
              f"(< {m.centroid_tol_m:g} m)"),
    ]


def _smoother(name: str, met: Mapping[str, float], other: str, om: Mapping[str, float],
              m: Metrics) -> Check:
    """The sigm law's commands vary less than the sgn law's (no chattering)."""
    tv = met["tv_u_last_m_s_per_s"] + met["tv_w_last_rad_s_per_s"]
    tv_o = om["tv_u_last_m_s_per_s"] + om["tv_w_last_rad_s_per_s"]
    return Check(
        f"{name}: commands smoother than {other} (no chattering)",
        tv < m.smooth_ratio * tv_o,
        f"total variation of u, ω per follower per s {tv:.4g} vs {tv_o:.4g} "
        f"(ratio {tv / tv_o if tv_o > 0 else math.inf:.3g} < {m.smooth_ratio:g})")


def containment_checks(results: list[RunResult], kinds: Mapping[str, str], m: Metrics,
                       max_u_m_s: float, max_w_rad_s: float) -> list[Check]:
    """Per sigm run: the claims above and smoother than every sgn run; per run: within the
    Pioneer 3-DX limits. ``kinds``: controller name → its switch (sigm or sgn)."""
    by = {r.spec.controller: r.metrics for r in results}
    out: list[Check] = []
    for name, met in by.items():
        if kinds.get(name) != "sigm":
            continue
        out.extend(_sigm_checks(name, met, m))
        out.extend(_smoother(name, met, other, om, m) for other, om in by.items()
                   if kinds.get(other) == "sgn")
    for name, met in by.items():
        ok = met["max_abs_u_m_s"] <= max_u_m_s + 1e-9 and \
            met["max_abs_w_rad_s"] <= max_w_rad_s + 1e-9
        out.append(Check(f"{name}: commands within the Pioneer 3-DX limits", ok,
                         f"max |u| {met['max_abs_u_m_s']:.3f} m/s (≤ {max_u_m_s:g}),"
                         f" max |ω| {met['max_abs_w_rad_s']:.3f} rad/s "
                         f"(≤ {max_w_rad_s:g})"))
    return out
