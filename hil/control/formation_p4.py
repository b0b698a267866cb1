"""Paper P4's fuzzy formation controller (thesis §4.1): DR, CR and Velocity Mamdani FIS acting on
the follower's down-range / cross-range errors in the leader's frame.

Pure: numpy + the Mamdani engine (hil.control.mamdani). Pieces:
- ``leader_frame_errors``: e_DR = DR_des − DR_act, e_CR = CR_des − CR_act (eqs. 11–12); DR along
  the leader's velocity, CR to its left (e_CR > 0: follower right of its place, turn left);
- ``error_sets``: seven triangles NH … PH from an error range by eqs. 17–29 (NZ half-width S =
  10 % of |desired|, NM/PM centres c_M · e(1|2), NH/PH centres c_H · e(1|2), outer feet ±100000);
- ``velocity_sets``, ``speed_sets``: the follower-velocity and leader-speed sets (only in the
  thesis' figures; our reconstruction, see ``Tuning``);
- the rule tables 12 (DR, 28 rules), 13 (CR, 7), 14 (Velocity, 49) and the elasticity variant
  (Table 23: rules 11, 18, 25 one set lower; NZ error sets without overlap);
- ``FormationFIS``: the three systems built for one follower, ``command`` → (V_x, V_y).

Thesis discrepancy (documented choice): the extracted Table 12 lists rules 11/18/25 as
NZ/PS/PM — the *elastic* outputs of Table 23 — while Table 22 ("original rules") and the text
("when e_DR was small the controller would generate V_FDR to match the leader velocity") give
PS/PM/PH. We use Table 22's outputs for the nominal controller and Table 23's for elasticity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hil.control.mamdani import MF, MamdaniFIS, Rule, Variable

Array = NDArray[np.float64]

SETS7 = ("NH", "NM", "NS", "NZ", "PS", "PM", "PH")
SPEED_SETS = ("NZ", "PS", "PM", "PH")
FAR = 100000.0  # the outer feet of eqs. 25 and 29

# Table 12 (DR FIS): (e_DR set, |V_L| set) → V_FDR set. Rules 11/18/25 per Table 22.
DR_RULES: tuple[tuple[str, str, str], ...] = (
    ("NH", "NZ", "NZ"), ("NM", "NZ", "NZ"), ("NS", "NZ", "NZ"), ("NZ", "NZ", "NZ"),
    ("PS", "NZ", "PS"), ("PM", "NZ", "PM"), ("PH", "NZ", "PH"),
    ("NH", "PS", "NZ"), ("NM", "PS", "NZ"), ("NS", "PS", "NZ"), ("NZ", "PS", "PS"),
    ("PS", "PS", "PM"), ("PM", "PS", "PH"), ("PH", "PS", "PH"),
    ("NH", "PM", "PS"), ("NM", "PM", "PS"), ("NS", "PM", "PS"), ("NZ", "PM", "PM"),
    ("PS", "PM", "PH"), ("PM", "PM", "PH"), ("PH", "PM", "PH"),
    ("NH", "PH", "PS"), ("NM", "PH", "PS"), ("NS", "PH", "PS"), ("NZ", "PH", "PH"),
    ("PS", "PH", "PH"), ("PM", "PH", "PH"), ("PH", "PH", "PH"),
)
# Table 23: the elasticity feature lowers rules 11, 18, 25 (1-based) by one set.
ELASTIC_DR_OUTPUTS = {11: "NZ", 18: "PS", 25: "PM"}

# Table 13 (CR FIS): e_CR set → V_FCR set (identity).
CR_RULES: tuple[tuple[str, str], ...] = tuple((s, s) for s in SETS7)

# Table 14 (Velocity FIS): for each V_FCR set (outer), the limited V_FCR per V_FDR set
# NH … PH (inner) — rule n = 7·i_CR + i_DR + 1.
_VEL_TABLE = {
    "NH": ("NZ", "NS", "NM", "NH", "NM", "NS", "NZ"),
    "NM": ("NZ", "NS", "NM", "NM", "NM", "NS", "NZ"),
    "NS": ("NZ", "NS", "NS", "NS", "NS", "NS", "NZ"),
    "NZ": ("NZ", "NZ", "NZ", "NZ", "NZ", "NZ", "NZ"),
    "PS": ("NZ", "PS", "PS", "PS", "PS", "PS", "NZ"),
    "PM": ("NZ", "PS", "PM", "PM", "PM", "PS", "NZ"),
    "PH": ("NZ", "PS", "PM", "PH", "PM", "PS", "NZ"),
}
VEL_RULES: tuple[tuple[str, str, str], ...] = tuple(
    (dr, cr, _VEL_TABLE[cr][i]) for cr in SETS7 for i, dr in enumerate(SETS7))


def dr_rules(elastic: bool = False) -> tuple[tuple[str, str, str], ...]:
    """Table 12 (nominal, Table 22's rows) or with Table 23's elastic rows."""
    if not elastic:
        return DR_RULES
    return tuple((e, v, ELASTIC_DR_OUTPUTS.get(i + 1, out))
                 for i, (e, v, out) in enumerate(DR_RULES))


# ---------------------------------------------------------------------------------------------
# fuzzy sets


def error_range(desired_m: float, position_range_m: tuple[float, float]) -> tuple[float, float]:
    """Eqs. 19–20: e⃗ = desired − [min max] of the possible positions, sorted."""
    a, b = desired_m - position_range_m[0], desired_m - position_range_m[1]
    return (min(a, b), max(a, b))


def error_sets(e_range: tuple[float, float], s_center: float, c_m: float = 2.0 / 3.0,
               c_h: float = 1.0, nz_half: float | None = None,
               s_foot: float = 0.0) -> dict[str, tuple[float, float, float]]:
    """Eqs. 17–29: triangles (a, b, c) NH … PH over ``e_range`` = (e(1) < 0, e(2) > 0).

    ``s_center`` = NS/PS centre (eq. 17: 0.1 |desired|); NM/NH centres c_M e(1), c_H e(1) (and
    the positive ones from e(2)). Elasticity: ``nz_half`` < s_center narrows NZ and
    ``s_foot`` > 0 moves the NS/PS inner feet off 0, leaving regions without overlap.
    """
    lo, hi = e_range
    if not (lo < 0 < hi):
        raise ValueError(f"error range {e_range} must contain 0 strictly inside")
    if not 0 < s_center:
        raise ValueError("the NS/PS centre must be > 0")
    nh, nm = c_h * abs(lo), c_m * abs(lo)
    ph, pm = c_h * hi, c_m * hi
    if not (s_center < nm < nh and s_center < pm < ph):
        raise ValueError(f"centres must grow outward: S {s_center:g}, M {-nm:g}/{pm:g}, "
                         f"H {-nh:g}/{ph:g}")
    z = s_center if nz_half is None else nz_half
    return {
        "NH": (-FAR, -nh, -nm),                 # eq. 25
        "NM": (-nh, -nm, -s_center),            # eq. 26
        "NS": (-nm, -s_center, -s_foot),
        "NZ": (-z, 0.0, z),                     # eq. 18
        "PS": (s_foot, s_center, pm),           # eq. 27
        "PM": (s_center, pm, ph),               # eq. 28
        "PH": (pm, ph, FAR),                    # eq. 29
    }


def velocity_sets(v_min: float, v_max: float, s_center: float, c_m: float = 2.0 / 3.0,
                  symmetric_ends: bool = True) -> dict[str, tuple[float, float, float]]:
    """Follower-velocity sets on [V_min, V_max] by the same construction (our reconstruction).

    ``symmetric_ends``: NH/PH are symmetric triangles centred at V_min/V_max (outer foot
    mirrored beyond the universe, which is widened to it) so that a fully fired PH
    defuzzifies to V_max; with False the outer foot is ±100000 as eqs. 25/29 and the
    centroid of a fully fired PH stays at V_M + 2/3 (V_max − V_M) < V_max.
    """
    sets = error_sets((v_min, v_max), s_center, c_m, 1.0)
    if symmetric_ends:
        nm, pm = sets["NM"][1], sets["PM"][1]
        sets["NH"] = (v_min - (nm - v_min), v_min, nm)
        sets["PH"] = (pm, v_max, v_max + (v_max - pm))
    return sets


def speed_sets(v_max: float, s_center: float, c_m: float = 2.0 / 3.0) \
        -> dict[str, tuple[float, float, float]]:
    """Leader-speed sets NZ PS PM PH on [0, V_max] (centres 0, S, c_M V_max, V_max)."""
    m = c_m * v_max
    if not (0 < s_center < m < v_max):
        raise ValueError(f"speed set centres must grow: S {s_center:g}, M {m:g}, H {v_max:g}")
    return {"NZ": (-s_center, 0.0, s_center), "PS": (0.0, s_center, m),
            "PM": (s_center, m, v_max), "PH": (m, v_max, FAR)}


def _variable(name: str, lo: float, hi: float,
              sets: dict[str, tuple[float, float, float]]) -> Variable:
    return Variable(name, lo, hi, {k: MF("tri", v) for k, v in sets.items()})


# ---------------------------------------------------------------------------------------------
# the controller


@dataclass(frozen=True)
class Tuning:
    """Table 11 for one follower (desired DR/CR, position ranges, scaling, speed limits).

    ``e_dr_range_m`` / ``e_cr_range_m``: the error universes; None → eq. 19 from the position
    ranges. ``v_s_center_m_s``: the NS/PS centre of the velocity and speed sets (not given; we
    use 10 % of V_max as eq. 17 does for positions). ``elastic_nz_fraction``: with
    ``elastic`` the NZ error sets shrink to this fraction of S and NS/PS start there (no
    overlap), and DR rules 11/18/25 drop one set (Table 23).
    """

    dr_des_m: float = -100.0
    cr_des_m: float = 50.0
    dr_range_m: tuple[float, float] = (-1000.0, -10.0)
    cr_range_m: tuple[float, float] = (-1000.0, 1000.0)
    e_dr_range_m: tuple[float, float] | None = None
    e_cr_range_m: tuple[float, float] | None = None
    nz_fraction: float = 0.1
    c_m: float = 2.0 / 3.0
    c_h: float = 1.0
    v_min_m_s: float = -5.0
    v_max_m_s: float = 5.0
    v_s_center_m_s: float | None = None
    symmetric_velocity_ends: bool = True
    elastic: bool = False
    elastic_nz_fraction: float = 0.5
    resolution: int = 501

    def dr_sets(self) -> dict[str, tuple[float, float, float]]:
        rng = self.e_dr_range_m or error_range(self.dr_des_m, self.dr_range_m)
        return self._esets(rng, self.nz_fraction * abs(self.dr_des_m))

    def cr_sets(self) -> dict[str, tuple[float, float, float]]:
        rng = self.e_cr_range_m or error_range(self.cr_des_m, self.cr_range_m)
        return self._esets(rng, self.nz_fraction * abs(self.cr_des_m))

    def _esets(self, rng: tuple[float, float], s: float) -> dict[str, tuple[float, float, float]]:
        if self.elastic:
            z = self.elastic_nz_fraction * s
            return error_sets(rng, s, self.c_m, self.c_h, nz_half=z, s_foot=z)
        return error_sets(rng, s, self.c_m, self.c_h)

    def v_s(self) -> float:
        return 0.1 * self.v_max_m_s if self.v_s_center_m_s is None else self.v_s_center_m_s


class FormationFIS:
    """The DR, CR and Velocity FIS of one follower, built from its ``Tuning``."""

    def __init__(self, tuning: Tuning, settings: dict[str, str] | None = None) -> None:
        t = tuning
        if not t.v_min_m_s < 0 < t.v_max_m_s:
            raise ValueError("need V_min < 0 < V_max")
        self.tuning = t
        kw = {"and_op": "prod", "implication": "min", "aggregation": "probor",
              "defuzz": "centroid"}
        kw.update(settings or {})
        dr = t.dr_sets()
        cr = t.cr_sets()
        e_dr = _variable("e_dr", min(v[1] for v in dr.values()), max(v[1] for v in dr.values()),
                         dr)
        e_cr = _variable("e_cr", min(v[1] for v in cr.values()), max(v[1] for v in cr.values()),
                         cr)
        vs = velocity_sets(t.v_min_m_s, t.v_max_m_s, t.v_s(), t.c_m, t.symmetric_velocity_ends)
        # the output universe covers the end sets (symmetric ends reach beyond V_min/V_max)
        v_lo = min(t.v_min_m_s, vs["NH"][0])
        v_hi = max(t.v_max_m_s, vs["PH"][2])
        speed = _variable("v_leader", 0.0, t.v_max_m_s, speed_sets(t.v_max_m_s, t.v_s(), t.c_m))
        v_fdr_out = _variable("v_fdr", v_lo, v_hi, vs)
        v_fcr_out = _variable("v_fcr", v_lo, v_hi, vs)
        v_fdr_in = _variable("v_fdr", t.v_min_m_s, t.v_max_m_s, vs)
        v_fcr_in = _variable("v_fcr", t.v_min_m_s, t.v_max_m_s, vs)
        v_lim = _variable("v_fcr_lim", v_lo, v_hi, vs)
        res = t.resolution
        self.dr_fis: MamdaniFIS = MamdaniFIS(
            [e_dr, speed], v_fdr_out,
            [Rule((("e_dr", e), ("v_leader", v)), o) for e, v, o in dr_rules(t.elastic)],
            resolution=res, **kw)
        self.cr_fis: MamdaniFIS = MamdaniFIS([e_cr], v_fcr_out,
                                 [Rule((("e_cr", e),), o) for e, o in CR_RULES],
                                 resolution=res, **kw)
        self.vel_fis: MamdaniFIS = MamdaniFIS(
            [v_fdr_in, v_fcr_in], v_lim,
            [Rule((("v_fdr", d), ("v_fcr", c)), o) for d, c, o in VEL_RULES],
            resolution=res, **kw)

    def clip(self, v: float) -> float:
        return min(self.tuning.v_max_m_s, max(self.tuning.v_min_m_s, v))

    def components(self, e_dr_m: float, e_cr_m: float, leader_speed_m_s: float) \
            -> tuple[float, float, float]:
        """(V_FDR, V_FCR from the CR FIS, V_FCR limited by the Velocity FIS) [m/s]."""
        v_fdr = self.clip(self.dr_fis.evaluate(e_dr=e_dr_m, v_leader=leader_speed_m_s))
        v_fcr = self.clip(self.cr_fis.evaluate(e_cr=e_cr_m))
        v_lim = self.clip(self.vel_fis.evaluate(v_fdr=v_fdr, v_fcr=v_fcr))
        return v_fdr, v_fcr, v_lim


def leader_frame(leader_vx_m_s: float, leader_vy_m_s: float,
                 fallback_heading_rad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors DR (along the leader's velocity) and CR (to its left)."""
    if math.hypot(leader_vx_m_s, leader_vy_m_s) > 1e-9:
        psi = math.atan2(leader_vy_m_s, leader_vx_m_s)
    else:
        psi = fallback_heading_rad
    u = np.array([math.cos(psi), math.sin(psi)])
    return u, np.array([-u[1], u[0]])


def leader_frame_errors(follower_xy_m: tuple[float, float], leader_xy_m: tuple[float, float],
                        leader_v_m_s: tuple[float, float], dr_des_m: float, cr_des_m: float,
                        fallback_heading_rad: float = 0.0) -> tuple[float, float, float, float]:
    """(e_DR, e_CR, DR_act, CR_act) [m] of eqs. 11–12 in the leader's frame."""
    u, n = leader_frame(leader_v_m_s[0], leader_v_m_s[1], fallback_heading_rad)
    rel = np.asarray(follower_xy_m, dtype=float) - np.asarray(leader_xy_m, dtype=float)
    dr, cr = float(rel @ u), float(rel @ n)
    return dr_des_m - dr, cr_des_m - cr, dr, cr


@dataclass(frozen=True)
class FormationCommand:
    vx_m_s: float
    vy_m_s: float
    e_dr_m: float
    e_cr_m: float
    v_fdr_m_s: float
    v_fcr_m_s: float
    v_fcr_limited_m_s: float
    guard_scale: float


def formation_command(fis: FormationFIS, follower_xy_m: tuple[float, float],
                      leader_xy_m: tuple[float, float], leader_v_m_s: tuple[float, float],
                      fallback_heading_rad: float = 0.0, guard: bool = True,
                      velocity_fis: bool = True) -> FormationCommand:
    """The follower's commanded velocity V_F = V_FDR û_DR + V_FCR,lim û_CR (table frame).

    ``guard``: if the Velocity FIS still leaves |V_F| > V_max (it trims V_FCR fuzzily), the CR
    part is scaled down to meet V_max exactly — our safety net, reported as ``guard_scale`` < 1.
    ``velocity_fis`` False bypasses the Velocity FIS (V_FCR,lim = V_FCR: a negative control).
    """
    t = fis.tuning
    e_dr, e_cr, _, _ = leader_frame_errors(follower_xy_m, leader_xy_m, leader_v_m_s,
                                           t.dr_des_m, t.cr_des_m, fallback_heading_rad)
    v_l = math.hypot(*leader_v_m_s)
    v_fdr, v_fcr, v_lim = fis.components(e_dr, e_cr, v_l)
    if not velocity_fis:
        v_lim = v_fcr
    scale = 1.0
    vmax = t.v_max_m_s
    if guard and math.hypot(v_fdr, v_lim) > vmax:
        room = math.sqrt(max(vmax**2 - v_fdr**2, 0.0))
        scale = room / abs(v_lim) if abs(v_lim) > 0 else 1.0
    u, n = leader_frame(leader_v_m_s[0], leader_v_m_s[1], fallback_heading_rad)
    v = v_fdr * u + scale * v_lim * n
    return FormationCommand(float(v[0]), float(v[1]), e_dr, e_cr, v_fdr, v_fcr, v_lim, scale)
