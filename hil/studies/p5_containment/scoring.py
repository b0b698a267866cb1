"""P5's metrics (effector errors against the containment goal, hull membership, reach time,
chattering as total variation of the applied commands, the controller's requests before any
clamp) and the paper's claims over the runs.

Desired effector r_f* = D r_l, D = −L_ff⁻¹ L_fl (the containment goal; equals reference +
Table 1 offset). "Last part" = the last ``last_fraction`` of the run.

Each claim is its own check and each can fail on its own:
- reach: every follower within ``reach_tol_m`` of its place by ``reach_time_s``;
- inside the hull: a point-in-convex-hull test of every follower's effector (x, y) against the
  leaders' hull at every tick of the last part (signed distance to the hull's edges, > 0
  inside); NOT implied by the error check (a place near an edge and an error under
  ``error_tol_m`` pointing out of the hull passes one and fails the other);
- errors in a small ball; centroid error ~0 (the sigm law's own ball: see the experiment file);
- smoother than sgn (total variation of the applied u, ω);
- within the Pioneer limits: the REQUESTS the controller made (J# v_ref and eq. 15 before our
  clamps and the device's), over the last part; the whole run's largest request and the time
  any request was beyond a limit (when the clamps did the work) are metrics beside it;
- the negative control (``switch: none``, no switching term) must leave the small ball.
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
           "max_abs_u_m_s", "max_abs_w_rad_s", "hull_margin_min_last_m",
           "centroid_outward_steady_m", "max_req_u_m_s", "max_req_w_rad_s",
           "max_req_u_last_m_s", "max_req_w_last_rad_s", "req_over_limit_s")
#: the controller's requests before any clamp (agents.py): kinematic (J# v_ref) and eq. 15
REQUEST_U = ("u_c_req_m_s", "u_req_m_s")
REQUEST_W = ("w_c_req_rad_s", "w_req_rad_s")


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


def _requests(data: RunData, followers: Sequence[str], t_from: float,
              limits: tuple[float, float]) -> dict[str, float]:
    """The largest requested |u|, |ω| before any clamp (whole run and after ``t_from``) and the
    longest time a follower's request was beyond a limit [s]; NaN without the request keys."""
    out = dict.fromkeys(("u", "w", "u_last", "w_last"), 0.0)
    over_s, seen = 0.0, False
    for f in followers:
        c = data.commands.get(f, {})
        if not all(k in c for k in REQUEST_U + REQUEST_W) or not len(c["t"]):
            continue
        seen = True
        tc = np.asarray(c["t"], dtype=float)
        last = tc >= t_from
        u = np.max(np.abs([c[k] for k in REQUEST_U]), axis=0)
        w = np.max(np.abs([c[k] for k in REQUEST_W]), axis=0)
        for key, x in (("u", u), ("w", w)):
            out[key] = max(out[key], float(x.max()))
            out[f"{key}_last"] = max(out[f"{key}_last"], float(x[last].max()) if last.any()
                                     else 0.0)
        dt = float(np.median(np.diff(tc))) if tc.size > 1 else 0.0
        beyond = (u > limits[0] + 1e-9) | (w > limits[1] + 1e-9)
        over_s = max(over_s, float(beyond.sum()) * dt)
    if not seen:
        return dict.fromkeys(("u", "w", "u_last", "w_last", "over_s"), math.nan)
    return {**out, "over_s": over_s}


def hull_margin_m(Lp: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Signed distance [m] of every follower's (x, y) to the leaders' convex hull per tick
    (> 0 inside, < 0 outside): −max over the hull's edges of n·p + b (unit outward normals)."""
    from scipy.spatial import ConvexHull

    out = np.empty(H.shape[:2])
    for k in range(H.shape[0]):
        eq = ConvexHull(Lp[k, :, :2]).equations
        out[k] = -(H[k, :, :2] @ eq[:, :2].T + eq[:, 2]).max(axis=1)
    return out


def _outward(t: np.ndarray, Lp: np.ndarray, cen: np.ndarray, last: np.ndarray) -> float:
    """Mean over the last part of the centroid error against the leaders' acceleration (> 0:
    outward of the turn, the bias a smooth law leaves when the leaders accelerate)."""
    if t.size < 3:
        return math.nan
    acc = np.gradient(np.gradient(Lp.mean(axis=1), t, axis=0), t, axis=0)
    norm = np.linalg.norm(acc, axis=1)
    sel = last & (norm > 1e-6)
    if not sel.any():
        return math.nan
    return float(-(np.einsum("tk,tk->t", cen[sel], acc[sel]) / norm[sel]).mean())


def containment_metrics(data: RunData, leaders: Sequence[str], followers: Sequence[str],
                        D: np.ndarray, m: Metrics,
                        limits: tuple[float, float] = (math.inf, math.inf)) -> dict[str, float]:
    """The run's errors, hull membership, reach time, command smoothness and requests (see the
    module); ``limits``: the Pioneer's (|u|, |ω|) the requests are counted against."""
    t, H, Lp, Hd = tracks(data, leaders, followers, D)
    if t.size == 0:  # nothing recorded (a run that failed at its start)
        return dict.fromkeys(METRICS, math.nan)
    E = H - Hd
    err = np.linalg.norm(E, axis=2)
    t_from = t[-1] - m.last_fraction * (t[-1] - t[0])
    last = t >= t_from
    margin = hull_margin_m(Lp, H)
    worst = err.max(axis=1)
    above = np.flatnonzero(worst >= m.reach_tol_m)
    # never settled: the run's end (the check then fails on ``reached``)
    reached = above.size == 0 or above[-1] + 1 < len(t)
    reach = float(t[0]) if above.size == 0 else \
        float(t[above[-1] + 1]) if reached else float(t[-1])
    cen_vec = E.mean(axis=1)
    cen = np.linalg.norm(cen_vec, axis=1)
    n_last = int(last.sum())
    tv = _command_variation(data, followers, t_from)
    req = _requests(data, followers, t_from, limits)
    span = max(m.last_fraction * (t[-1] - t[0]), 1e-9)
    nf = len(followers)
    return {
        "final_error_max_m": float(err[-1].max()),
        "final_error_mean_m": float(err[-1].mean()),
        "steady_error_max_m": float(err[last].max()) if n_last else math.nan,
        "hull_fraction_last": float((margin[last] >= 0).mean()) if n_last else math.nan,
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
        "hull_margin_min_last_m": float(margin[last].min()) if n_last else math.nan,
        "centroid_outward_steady_m": _outward(t, Lp, cen_vec, last),
        "max_req_u_m_s": req["u"], "max_req_w_rad_s": req["w"],
        "max_req_u_last_m_s": req["u_last"], "max_req_w_last_rad_s": req["w_last"],
        "req_over_limit_s": req["over_s"],
    }


def _sigm_checks(name: str, met: Mapping[str, float], m: Metrics) -> list[Check]:
    """The smooth law: reach in time, inside the hull, small errors, centroid ~0."""
    return [
        Check(f"{name}: followers reach their places quickly",
              met["reached"] > 0 and met["reach_time_s"] <= m.reach_time_s,
              f"all within {m.reach_tol_m:g} m after {met['reach_time_s']:.1f} s "
              f"(≤ {m.reach_time_s:g} s)"),
        Check(f"{name}: followers inside the leaders' hull",
              met["hull_fraction_last"] >= 1.0 and met["hull_margin_min_last_m"] > 0,
              f"point-in-convex-hull over the last part: {100 * met['hull_fraction_last']:.1f}"
              f" % of (tick, follower) inside, least distance to an edge "
              f"{met['hull_margin_min_last_m']:.3f} m"),
        _error_ball(name, met, m),
        Check(f"{name}: centroid error ~0",
              met["centroid_error_steady_max_m"] < m.centroid_tol_m,
              f"{met['centroid_error_steady_max_m']:.4f} m over the last part "
              f"(< {m.centroid_tol_m:g} m), {met['centroid_outward_steady_m']:.4f} m of it "
              "outward of the leaders' turn (the sigm law's ball)"),
    ]


def _error_ball(name: str, met: Mapping[str, float], m: Metrics) -> Check:
    return Check(f"{name}: effector errors stay in a small ball",
                 met["steady_error_max_m"] < m.error_tol_m,
                 f"max error over the last part {met['steady_error_max_m']:.4f} m "
                 f"(< {m.error_tol_m:g} m), final {met['final_error_max_m']:.4f} m")


def _negative(name: str, met: Mapping[str, float], m: Metrics) -> Check:
    """The switching term removed: the errors must leave the ball (else the ball check proves
    nothing about the switching term)."""
    err = met["steady_error_max_m"]
    return Check(f"{name} (negative control, no switching term): errors leave the small ball",
                 not _error_ball(name, met, m).passed and math.isfinite(err),
                 f"max error over the last part {err:.4f} m (must be ≥ {m.error_tol_m:g} m), "
                 f"centroid {met['centroid_error_steady_max_m']:.4f} m")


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


def _limits(name: str, met: Mapping[str, float], max_u: float, max_w: float) -> Check:
    """The controller's requests (before any clamp) within the Pioneer limits over the last
    part; the whole run's numbers beside (the transient from the random starts)."""
    ok = met["max_req_u_last_m_s"] <= max_u + 1e-9 and met["max_req_w_last_rad_s"] <= max_w + 1e-9
    return Check(f"{name}: requested commands within the Pioneer 3-DX limits",
                 ok,
                 f"before any clamp, last part: max |u| {met['max_req_u_last_m_s']:.3f} m/s "
                 f"(≤ {max_u:g}), max |ω| {met['max_req_w_last_rad_s']:.3f} rad/s "
                 f"(≤ {max_w:g}); whole run: {met['max_req_u_m_s']:.3f} m/s, "
                 f"{met['max_req_w_rad_s']:.3f} rad/s, beyond a limit "
                 f"{met['req_over_limit_s']:.1f} s (clamped)")


def containment_checks(results: list[RunResult], kinds: Mapping[str, str], m: Metrics,
                       max_u_m_s: float, max_w_rad_s: float) -> list[Check]:
    """Per sigm run: the claims above and smoother than every sgn run; per negative control
    (switch none): out of the ball; per run: requests within the Pioneer 3-DX limits.
    ``kinds``: controller name → its switch (sigm, sgn or none)."""
    by = {r.spec.controller: r.metrics for r in results}
    out: list[Check] = []
    for name, met in by.items():
        if kinds.get(name) == "none":
            out.append(_negative(name, met, m))
        if kinds.get(name) != "sigm":
            continue
        out.extend(_sigm_checks(name, met, m))
        out.extend(_smoother(name, met, other, om, m) for other, om in by.items()
                   if kinds.get(other) == "sgn")
    out.extend(_limits(name, met, max_u_m_s, max_w_rad_s) for name, met in by.items())
    return out
