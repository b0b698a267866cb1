"""P4 formation pieces: the vehicle model, its device, the FIS sets of eqs. 17-29, the rule tables,
the Velocity FIS speed limit and leader-frame errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.base import DeviceURL
from drivers.factory import open_device
from drivers.sim_vehicle import SimVehicle
from hil.control.formation_p4 import (
    DR_RULES,
    VEL_RULES,
    FormationFIS,
    Tuning,
    dr_rules,
    error_range,
    error_sets,
    formation_command,
    leader_frame_errors,
    speed_sets,
    velocity_sets,
)
from sim_backends.vehicle import Vehicle

TABLE11 = Tuning(e_dr_range_m=(-90.0, 1100.0), v_min_m_s=-5.0, v_max_m_s=5.0,
                 v_s_center_m_s=5.0 / 3.0, resolution=201)


# vehicle ----------------------------------------------------------------------------------------
def test_vehicle_turns_on_the_minimum_radius_circle():
    v = Vehicle(0.0, 0.0, 10.0, 0.0, r_limit_m=20.0, k_m_s_per_deg=0.05)
    v.set_command(0.0, 10.0)        # 90° to the left at the same speed
    for _ in range(6):
        v.step(0.5)
        # turned at most γ = V dt / r_limit per step, staying on the circle about (0, 20)
        assert abs(v.last_turn_rad) == pytest.approx(10.0 * 0.5 / 20.0)
        assert math.hypot(v.x_m, v.y_m - 20.0) == pytest.approx(20.0, rel=1e-9)
    for _ in range(4):
        v.step(0.5)
    assert v.heading_rad == pytest.approx(math.pi / 2)
    assert v.x_m == pytest.approx(20.0)   # left the circle at its top-right quarter point
    assert v.speed_m_s == pytest.approx(10.0)


def test_vehicle_speed_changes_by_k_per_degree_and_ramps_on_heading():
    k = 0.05
    v = Vehicle(0.0, 0.0, 4.0, 0.0, r_limit_m=20.0, k_m_s_per_deg=k)
    v.set_command(0.0, -8.0)         # turn right and speed up
    v.step(1.0)
    gamma = 4.0 * 1.0 / 20.0
    assert v.last_turn_rad == pytest.approx(-gamma)
    assert v.speed_m_s == pytest.approx(4.0 + k * math.degrees(gamma))
    # on heading: no more turning, speed ramps by k·(degrees it could turn) until the command
    for _ in range(200):
        v.step(1.0)
    assert v.heading_rad == pytest.approx(-math.pi / 2)
    assert v.speed_m_s == pytest.approx(8.0)
    u = Vehicle(0.0, 0.0, 5.0, 0.0, k_m_s_per_deg=k)
    u.set_command(3.0, 0.0)          # slower, same heading: ramps down, never overshoots
    speeds = []
    for _ in range(20):
        u.step(1.0)
        speeds.append(u.speed_m_s)
    assert all(b <= a for a, b in zip(speeds, speeds[1:], strict=False))
    assert speeds[-1] == pytest.approx(3.0)
    assert speeds[0] == pytest.approx(5.0 - k * math.degrees(5.0 / 20.0))


def test_vehicle_is_deterministic():
    def path():
        v = Vehicle(1.0, 2.0, 3.0, 0.5)
        out = []
        for i in range(50):
            v.set_command(5 * math.cos(0.1 * i), 5 * math.sin(0.3 * i))
            v.step(0.5)
            out.append((v.x_m, v.y_m, v.heading_rad, v.speed_m_s))
        return out
    assert path() == path()


def test_sim_vehicle_device():
    plant = Vehicle(0.0, 0.0, 1.0, 0.0)
    dev = open_device("vehicle+sim://?max_speed_m_s=6", name="F1", plant=plant)
    assert isinstance(dev, SimVehicle) and dev.kind == "vehicle"
    applied = dev.apply({"vx_cmd_m_s": 6.0, "vy_cmd_m_s": 8.0, "e_dr_m": 3.0})
    assert math.hypot(applied["vx_cmd_m_s"], applied["vy_cmd_m_s"]) == pytest.approx(6.0)
    assert [e.kind for e in dev.drain_events()] == ["clamp"]
    r = dev.read()
    assert set(r) >= {"x_m", "y_m", "vx_m_s", "vy_m_s", "heading_rad"}
    with pytest.raises(ValueError, match="non-finite"):
        dev.apply({"vx_cmd_m_s": math.nan})
    with pytest.raises(ValueError, match="Vehicle plant"):
        SimVehicle.from_url(DeviceURL.parse("vehicle+sim://"), name="x", plant=None)
    dev.stop()
    assert (plant.cmd_vx_m_s, plant.cmd_vy_m_s) == (0.0, 0.0)


# fuzzy sets (eqs. 17-29) ------------------------------------------------------------------------
def test_error_sets_by_eqs_17_to_29_match_table11_by_hand():
    # CR: CR_des 50, range [-1000, 1000] → e_CR = [-950, 1050] (Table 11), S = 5 m
    rng = error_range(50.0, (-1000.0, 1000.0))
    assert rng == (-950.0, 1050.0)
    s = error_sets(rng, 5.0, 2.0 / 3.0, 1.0)
    assert s["NZ"] == (-5.0, 0.0, 5.0)
    assert s["NS"] == pytest.approx((-950 * 2 / 3, -5.0, 0.0))
    assert s["PS"] == pytest.approx((0.0, 5.0, 700.0))
    assert s["PM"] == pytest.approx((5.0, 700.0, 1050.0))
    assert s["NM"] == pytest.approx((-950.0, -950 * 2 / 3, -5.0))
    assert s["NH"] == pytest.approx((-100000.0, -950.0, -950 * 2 / 3))
    assert s["PH"] == pytest.approx((700.0, 1050.0, 100000.0))
    # DR: Table 11's printed e_DR [-90, 1100], S = 10 m
    d = TABLE11.dr_sets()
    assert d["NZ"] == (-10.0, 0.0, 10.0)
    assert d["NM"] == pytest.approx((-90.0, -60.0, -10.0))
    assert d["PM"] == pytest.approx((10.0, 1100 * 2 / 3, 1100.0))
    # eq. 19 itself from the DR range gives [-90, 900]
    assert error_range(-100.0, (-1000.0, -10.0)) == (-90.0, 900.0)
    with pytest.raises(ValueError, match="grow outward"):
        error_sets((-10.0, 1000.0), 10.0)


def test_velocity_and_speed_sets():
    v = velocity_sets(-5.0, 5.0, 5.0 / 3.0)
    assert v["PS"] == pytest.approx((0.0, 5 / 3, 10 / 3))
    assert v["PH"] == pytest.approx((10 / 3, 5.0, 20 / 3))   # symmetric about V_max
    assert velocity_sets(-5.0, 5.0, 5 / 3, symmetric_ends=False)["PH"][2] == 100000.0
    sp = speed_sets(10.0, 10 / 3)
    assert sp["PM"] == pytest.approx((10 / 3, 20 / 3, 10.0))


def test_elastic_sets_leave_regions_without_overlap():
    el = Tuning(e_dr_range_m=(-90.0, 1100.0), elastic=True, elastic_nz_fraction=0.5)
    d = el.dr_sets()
    assert d["NZ"] == (-5.0, 0.0, 5.0) and d["PS"][0] == 5.0 and d["NS"][2] == -5.0
    rules = dr_rules(elastic=True)
    assert [rules[i - 1][2] for i in (11, 18, 25)] == ["NZ", "PS", "PM"]
    assert [DR_RULES[i - 1][2] for i in (11, 18, 25)] == ["PS", "PM", "PH"]
    assert sum(a != b for a, b in zip(rules, DR_RULES, strict=True)) == 3


# rules ------------------------------------------------------------------------------------------
def test_rule_tables_sizes_and_samples():
    assert len(DR_RULES) == 28 and len(VEL_RULES) == 49
    assert DR_RULES[0] == ("NH", "NZ", "NZ") and DR_RULES[27] == ("PH", "PH", "PH")
    assert VEL_RULES[0] == ("NH", "NH", "NZ")      # eq. 32
    assert VEL_RULES[3] == ("NZ", "NH", "NH")
    assert VEL_RULES[45] == ("NZ", "PH", "PH") and VEL_RULES[48] == ("PH", "PH", "NZ")


def test_rule_outputs_at_set_centres():
    f = FormationFIS(TABLE11)
    # on position with the leader at a set centre, V_FDR matches the leader speed (Table 22)
    for v_l in (5 / 3, 10 / 3, 5.0):
        v_fdr, _, _ = f.components(0.0, 0.0, v_l)
        assert v_fdr == pytest.approx(v_l, abs=0.06)
    # far behind (e_DR PH) → fastest; far ahead with a stopped leader → no DR speed
    assert f.components(1100.0, 0.0, 5.0)[0] == pytest.approx(5.0, abs=1e-6)
    assert f.components(-90.0, 0.0, 0.0)[0] == pytest.approx(0.0, abs=1e-6)
    # CR FIS is odd and monotone (Table 13: identity on the sets)
    ecr = np.linspace(-900, 900, 37)
    out = f.cr_fis(e_cr=ecr)
    assert np.all(np.diff(out) >= -1e-9)
    assert f.cr_fis.evaluate(e_cr=5.0) == pytest.approx(5 / 3, abs=0.05)
    # Velocity FIS: full DR speed leaves no CR part; no DR speed keeps it
    assert f.vel_fis.evaluate(v_fdr=5.0, v_fcr=5.0) == pytest.approx(0.0, abs=1e-6)
    assert f.vel_fis.evaluate(v_fdr=0.0, v_fcr=5.0) == pytest.approx(5.0, abs=0.05)


@pytest.mark.parametrize("vmax", [5.0, 10.0])
def test_velocity_fis_keeps_the_speed_within_vmax(vmax):
    tun = Tuning(e_dr_range_m=(-90.0, 1100.0), v_min_m_s=-vmax, v_max_m_s=vmax,
                 v_s_center_m_s=vmax / 3, resolution=201)
    f = FormationFIS(tun)
    g = np.linspace(-vmax, vmax, 41)
    D, C = np.meshgrid(g, g)
    lim = f.vel_fis(v_fdr=D.ravel(), v_fcr=C.ravel())
    speed = np.hypot(D.ravel(), lim)
    # the fuzzy trim alone (no guard) keeps |V_F| within V_max where V_FDR >= 0 (the DR FIS
    # never outputs a negative DR speed) …
    pos = D.ravel() >= 0
    assert speed[pos].max() <= vmax * 1.03
    # … and the command with the guard never exceeds V_max anywhere
    rng = np.random.default_rng(3)
    for _ in range(200):
        fx, fy = rng.uniform(-1500, 1500, 2)
        lv = rng.uniform(-vmax, vmax, 2) / math.sqrt(2)
        c = formation_command(f, (fx, fy), (0.0, 0.0), (float(lv[0]), float(lv[1])))
        assert math.hypot(c.vx_m_s, c.vy_m_s) <= vmax * (1 + 1e-9)


# leader frame -----------------------------------------------------------------------------------
def test_leader_frame_errors_and_invariance():
    # leader at the origin heading +y; a follower 100 m behind, 50 m to its left is in place
    e_dr, e_cr, dr, cr = leader_frame_errors((-50.0, -100.0), (0.0, 0.0), (0.0, 3.0),
                                             -100.0, 50.0)
    assert (dr, cr) == pytest.approx((-100.0, 50.0)) and (e_dr, e_cr) == pytest.approx((0, 0))
    # behind and to the right → positive errors (go faster, turn left)
    e_dr, e_cr, _, _ = leader_frame_errors((10.0, -200.0), (0.0, 0.0), (0.0, 3.0), -100.0, 50.0)
    assert e_dr == pytest.approx(100.0) and e_cr == pytest.approx(60.0)
    f = FormationFIS(TABLE11)
    a = formation_command(f, (-300.0, 80.0), (10.0, 20.0), (1.0, 2.0))
    th = 2.1   # the same scene rotated and translated: the same command, rotated
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    p = R @ np.array([-300.0, 80.0]) + 7.0
    q = R @ np.array([10.0, 20.0]) + 7.0
    v = R @ np.array([1.0, 2.0])
    b = formation_command(f, tuple(p), tuple(q), tuple(v))
    assert (b.e_dr_m, b.e_cr_m) == pytest.approx((a.e_dr_m, a.e_cr_m))
    assert np.allclose(R @ np.array([a.vx_m_s, a.vy_m_s]), [b.vx_m_s, b.vy_m_s], atol=1e-9)


def test_shared_membership_fis_gives_the_engines_numbers():
    """formation_p4 evaluates each input's sets once per call; the results equal the engine's."""
    from hil.control.mamdani import MamdaniFIS

    f = FormationFIS(TABLE11)
    rng = np.random.default_rng(7)
    for fis in (f.dr_fis, f.cr_fis, f.vel_fis):
        ref = MamdaniFIS(list(fis.inputs.values()), fis.output, fis.rules,
                         resolution=len(fis.universe))
        kw = {}
        for name, var in fis.inputs.items():
            corners = [p for mf in var.sets.values() for p in mf.params]
            kw[name] = np.concatenate([rng.uniform(var.lo - 10, var.hi + 10, 300),
                                       np.resize(corners, 300)])
        assert np.array_equal(ref.firing(**kw), fis.firing(**kw))
        assert np.array_equal(ref(**kw), fis(**kw))
