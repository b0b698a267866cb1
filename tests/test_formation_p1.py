"""P1 controllers: head-point kinematics, errors, the coupled solve (eq. 35), ANFFC adaptation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hil.control import formation_p1 as fp
from hil.control.fuzzy import centroid_output
from sim_backends.diffdrive import EPUCK_GEOMETRY, P1_GEOMETRY, DiffDrive

A_FF = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
B = np.array([1.0, 0.0, 1.0])
Z0 = np.array([[0.0, 1.1], [0.0, 0.8], [0.0, 0.3]])      # initial head points F1..F3
P = np.array([[-0.2, 0.2], [-0.4, 0.0], [-0.2, -0.2]])
ZL, PL = np.array([0.0, 0.6]), np.array([0.0, 0.0])


# kinematics ------------------------------------------------------------------------------------
@pytest.mark.parametrize("theta", [0.0, 0.7, -2.0, math.pi])
def test_wheel_speeds_invert_t(theta):
    g = P1_GEOMETRY
    wl, wr = fp.wheel_speeds_rad_s(0.05, -0.03, theta, g.wheel_radius_m, g.half_axle_m,
                                   g.head_offset_m)
    T = fp.head_jacobian(theta, g.wheel_radius_m, g.half_axle_m, g.head_offset_m)
    np.testing.assert_allclose(T @ [wl, wr], [0.05, -0.03], atol=1e-12)
    assert np.linalg.det(T) == pytest.approx(g.wheel_radius_m**2 * 0.5 * g.head_offset_m
                                             / g.half_axle_m)


def test_head_point_moves_with_commanded_velocity_on_the_plant():
    g = EPUCK_GEOMETRY
    plant = DiffDrive.from_head_point(g, 0.0, 0.5, theta_rad=0.4)
    xh0 = np.array(plant.head_point())
    wl, wr = fp.wheel_speeds_rad_s(0.03, 0.05, plant.theta_rad, g.wheel_radius_m,
                                   g.half_axle_m, g.head_offset_m)
    plant.set_wheel_speeds(wl, wr)
    plant.step(1e-4)
    np.testing.assert_allclose((np.array(plant.head_point()) - xh0) / 1e-4, [0.03, 0.05],
                               atol=1e-4)
    assert fp.head_point_m(plant.x_m, plant.y_m, plant.theta_rad, g.head_offset_m) == \
        pytest.approx(plant.head_point())


def test_saturation_modes():
    lim = 2 * math.pi
    wl, wr, sat = fp.saturate_wheels(9.0, 3.0, lim, "scale")
    assert sat and max(abs(wl), abs(wr)) == pytest.approx(lim) and wl / wr == pytest.approx(3.0)
    wl, wr, sat = fp.saturate_wheels(9.0, 3.0, lim, "clip")
    assert sat and (wl, wr) == (pytest.approx(lim), 3.0)
    assert fp.saturate_wheels(1.0, -2.0, lim, "scale") == (1.0, -2.0, False)
    assert fp.saturate_wheels(9.0, 3.0, lim, "none") == (9.0, 3.0, True)
    assert fp.saturate_wheels(9.0, 3.0, math.inf, "scale") == (9.0, 3.0, False)


# errors ----------------------------------------------------------------------------------------
def test_initial_errors_of_the_paper_case():
    E = fp.formation_errors_m(Z0, P, A_FF, B, ZL, PL)
    np.testing.assert_allclose(E, [[0.0, 0.4], [0.2, -0.1], [0.2, -0.1]], atol=1e-12)
    e1 = fp.formation_error_m(Z0[0], P[0], [(1.0, Z0[1], P[1])], 1.0, ZL, PL)
    np.testing.assert_allclose(e1, E[0])
    e2 = fp.formation_error_m(Z0[1], P[1], [(1.0, Z0[0], P[0])])
    np.testing.assert_allclose(e2, E[1])
    with pytest.raises(ValueError):
        fp.formation_error_m(Z0[0], P[0], [], 1.0)


def test_errors_vanish_in_formation_and_batch():
    Zf = P + np.array([0.3, -0.1])
    np.testing.assert_allclose(fp.formation_errors_m(Zf, P, A_FF, B, PL + [0.3, -0.1], PL), 0,
                               atol=1e-12)
    batch = fp.formation_errors_m(np.stack([Z0, Zf]), P, A_FF, B,
                                  np.stack([ZL, PL + [0.3, -0.1]]), PL)
    assert batch.shape == (2, 3, 2)
    np.testing.assert_allclose(batch[0], fp.formation_errors_m(Z0, P, A_FF, B, ZL, PL))


# coupled solve -------------------------------------------------------------------------------
def test_solve_matches_direct_kronecker_solve_and_eq21_rows():
    rng = np.random.default_rng(3)
    R = rng.normal(size=(3, 2))
    c1 = 3.0
    U = fp.solve_coupled_m_s(A_FF, B, c1, R)
    Lb = np.diag(A_FF.sum(1) + B) - A_FF
    big = np.kron(c1 * Lb, np.eye(2))
    np.testing.assert_allclose(U.reshape(-1), np.linalg.solve(big, R.reshape(-1)))
    # eq. 21 identity: each row is u_i = [c1(b_i+Σa_ij)]⁻¹[R_i + c1 Σ a_ij u_j]
    for i in range(3):
        nb = [j for j in range(3) if A_FF[i, j] > 0]
        u_i = fp.local_command_m_s(R[i], c1, A_FF[i, nb], B[i], U[nb])
        np.testing.assert_allclose(u_i, U[i], atol=1e-12)


def test_singular_system_is_reported():
    with pytest.raises(ValueError, match="singular"):
        fp.solve_coupled_m_s(A_FF, np.zeros(3), 3.0, np.ones((3, 2)))
    with pytest.raises(ValueError, match="no neighbours"):
        fp.local_command_m_s([0.1, 0.1], 3.0, np.zeros(0), 0.0, np.zeros((0, 2)))


def test_eq35_commands_give_the_designed_sliding_dynamics():
    """With ż = u (no δ), U from eq. 35 makes c1 ė + c2 e = û_NFC + u_c for every follower."""
    params = fp.ANFFCParams(robust="boundary", boundary_width=0.05, E0=0.02)
    states = [fp.ANFFCState.initial(params) for _ in range(3)]
    u_leader = np.array([0.1, 0.04])
    E = fp.formation_errors_m(Z0, P, A_FF, B, ZL, PL)
    locals_ = [fp.anffc_local(states[i], E[i], B[i], u_leader, params, 0.1) for i in range(3)]
    U = fp.solve_coupled_m_s(A_FF, B, params.c1, np.array([lc.bracket_m_s for lc in locals_]))
    Lb = np.diag(A_FF.sum(1) + B) - A_FF
    e_dot = Lb @ U - B[:, None] * u_leader          # ė = (L̄+B)U − b u_n
    for i, lc in enumerate(locals_):
        np.testing.assert_allclose(params.c1 * e_dot[i] + params.c2 * E[i],
                                   lc.u_nfc_m_s + lc.u_c_m_s, atol=1e-12)


# ANFFC adaptation ----------------------------------------------------------------------------
def test_adaptation_moves_estimates_to_reduce_s():
    params = fp.ANFFCParams()
    st = fp.ANFFCState.initial(params)
    e = np.array([0.2, -0.2])                        # S_x > 0, S_y < 0
    lc = fp.anffc_local(st, e, 1.0, np.zeros(2), params, 0.1)
    assert lc.S[0] > 0 > lc.S[1]
    nxt = lc.next_state
    dtheta = nxt.theta_hat - st.theta_hat
    assert np.all(dtheta[0] < 0) and np.all(dtheta[1] > 0)
    # every estimate's update lowers û where S > 0 and raises it where S < 0
    u_old = centroid_output(lc.S, st.C_hat, st.sigma_hat, st.theta_hat)
    for C, sig, th in ((nxt.C_hat, st.sigma_hat, st.theta_hat),
                       (st.C_hat, nxt.sigma_hat, st.theta_hat),
                       (st.C_hat, st.sigma_hat, nxt.theta_hat)):
        u_new = centroid_output(lc.S, C, sig, th)
        assert u_new[0] < u_old[0] and u_new[1] > u_old[1]
    # Ê grows with |S|, exactly r1|S|dt
    np.testing.assert_allclose(nxt.E_hat - st.E_hat, params.r1 * np.abs(lc.S) * 0.1)
    np.testing.assert_allclose(nxt.integral_m_s, e * 0.1)
    assert lc.S == pytest.approx(params.c1 * e + params.c2 * e * 0.1)
    # the state is not mutated
    np.testing.assert_array_equal(st.theta_hat[0], params.theta0)


def test_adaptive_loop_drives_s_to_zero():
    """Closed scalar loop Ṡ = û(S) + u_c + ε with a constant unknown ε: S → small."""
    params = fp.ANFFCParams(robust="boundary", boundary_width=0.02, r1=0.5)
    st = fp.ANFFCState.initial(params)
    x, dt, eps = np.array([0.3, -0.3]), 0.01, np.array([0.05, -0.05])
    S_hist = []
    for _ in range(3000):
        # e itself is the state of ė = (û + u_c + ε − c2 e)/c1, so that Ṡ = û + u_c + ε
        lc = fp.anffc_local(st, x, 0.0, np.zeros(2), params, dt)
        x = x + dt * (lc.u_nfc_m_s + lc.u_c_m_s + eps - params.c2 * x) / params.c1
        st = lc.next_state
        S_hist.append(lc.S)
    assert np.all(np.abs(S_hist[-1]) < 0.05 * np.abs(S_hist[0]))
    assert np.all(st.E_hat > 0)


def test_sigma_floor():
    params = fp.ANFFCParams(r3=1e6, sigma_min=0.1)
    lc = fp.anffc_local(fp.ANFFCState.initial(params), np.array([0.3, 0.1]), 1.0, np.zeros(2),
                        params, 0.1)
    assert np.all(lc.next_state.sigma_hat >= 0.1)


def test_robust_term_sgn_and_boundary_layer():
    S = np.array([-1.0, -0.01, 0.0, 0.02, 0.5])
    E = np.full(5, 0.2)
    np.testing.assert_allclose(fp.robust_term(S, E, "sgn"), -0.2 * np.sign(S))
    bl = fp.robust_term(S, E, "boundary", 0.05)
    np.testing.assert_allclose(bl, [0.2, 0.04, 0.0, -0.08, -0.2])
    with pytest.raises(ValueError):
        fp.robust_term(S, E, "tanh")  # type: ignore[arg-type]
    # the option reaches the control law
    st = fp.ANFFCState.initial(fp.ANFFCParams(E0=0.1))
    e = np.array([0.001, 0.0])
    u_sgn = fp.anffc_local(st, e, 1.0, np.zeros(2), fp.ANFFCParams(E0=0.1), 0.1).u_c_m_s
    u_bl = fp.anffc_local(st, e, 1.0, np.zeros(2),
                          fp.ANFFCParams(E0=0.1, robust="boundary", boundary_width=0.05),
                          0.1).u_c_m_s
    assert u_sgn[0] == pytest.approx(-0.1) and -0.1 < u_bl[0] < 0


# CA and NFC --------------------------------------------------------------------------------------
def test_ca_and_nfc_laws():
    e = np.array([0.1, -0.2])
    np.testing.assert_allclose(fp.ca_velocity_m_s(e, fp.CAParams(k_1_s=2.0)), [-0.2, 0.4])
    p = fp.NFCParams()
    u, S, st = fp.nfc_step(fp.IntegralState.zero(), e, p, 0.1, degree=2.0)
    np.testing.assert_allclose(S, 3 * e + 2 * 0.1 * e)
    ref = centroid_output(S, p.centres, p.sigmas, p.theta) / (3.0 * 2.0)
    np.testing.assert_allclose(u, ref)
    assert u[0] < 0 < u[1]                     # opposes the error
    u2, _, _ = fp.nfc_step(fp.IntegralState.zero(), e, fp.NFCParams(normalise=False), 0.1)
    np.testing.assert_allclose(u2, ref * 6.0)
    np.testing.assert_allclose(st.integral_m_s, e * 0.1)


# leader-velocity expressions (hil.control.expr) ---------------------------------------------------
def test_expressions_evaluate_the_whitelist():
    from hil.control.expr import compile_expression

    assert compile_expression("0.08*cos(0.2*t)")(t=0.0) == pytest.approx(0.08)
    assert compile_expression("0.08*cos(0.2*t)")(t=5.0) == pytest.approx(0.08 * math.cos(1.0))
    assert compile_expression(0.1)(t=3.0) == 0.1
    e = compile_expression("-sqrt(abs(t - 4)) + 2**2 / exp(0) + sin(pi/2) - tan(0) + +1")
    assert e(t=0.0) == pytest.approx(-2.0 + 4.0 + 1.0 + 1.0)


@pytest.mark.parametrize("text, msg", [
    ("__import__('os').system('true')", "only calls of"),
    ("t.__class__", "Attribute is not allowed"),
    ("x + 1", "unknown name 'x'"),
    ("[1, 2]", "List is not allowed"),
    ("t if t else 1", "IfExp is not allowed"),
    ("2 % 3", "Mod is not allowed"),
    ("sin(1, 2)", "exactly one argument"),
    ("'abc'", "only numbers"),
    ("0.1 +", "cannot parse"),
    ("", "empty"),
    (True, "boolean"),
])
def test_expressions_reject_everything_else(text, msg):
    from hil.control.expr import compile_expression

    with pytest.raises(ValueError, match=msg):
        compile_expression(text)


def test_expression_runtime_errors_are_value_errors():
    from hil.control.expr import compile_expression

    with pytest.raises(ValueError, match="failed"):
        compile_expression("1/(t-1)")(t=1.0)
    with pytest.raises(ValueError, match="failed|not finite"):
        compile_expression("exp(t)")(t=1e6)
    with pytest.raises(ValueError, match="needs t"):
        compile_expression("t")()


# the report's tables: readings of ITSE/ITAE and the baselines' gain map ---------------------
def _results(values: dict[tuple[str, str], tuple[float, float]], literal_scale=None):
    """Runs whose metrics give ITSE/ITAE ``values`` (the other readings derived from them)."""
    from hil.studies.base import RunResult, RunSpec

    out = []
    for (case, ctrl), (itse, itae) in values.items():
        lit = (literal_scale or {}).get((case, ctrl), 1.0)
        out.append(RunResult(RunSpec(case, ctrl), {
            "ITSE": itse, "ITAE": itae, "ITSE_sum": itse * 10, "ITAE_sum": itae * 10,
            "ITSE_literal": itse * lit, "ITAE_literal": itae * lit}, {}))
    return out


ORDERED = {(c, k): v for c in ("C1", "C2") for k, v in
           (("CA", (1.4, 18.0)), ("NFC", (0.6, 12.0)), ("ANFFC", (0.1, 2.0)))}


def _paper():
    from hil.experiment import load_experiment

    exp = load_experiment(Path(__file__).resolve().parent.parent / "experiments"
                          / "p1_formation.yaml")
    return exp.study.config.paper


def test_reading_metrics_sum_and_literal():
    from hil.studies.p1_formation.scoring import reading_metrics

    t = np.array([0.0, 0.1, 0.2])
    E = np.zeros((3, 3, 2))
    E[:, 0, 0], E[:, 1, 0] = 0.1, -0.1       # they cancel in the Σe-inside reading
    m = reading_metrics(t, E, "trapezoid")
    assert m["ITSE_sum"] == pytest.approx(np.sum(t * 0.02))
    assert m["ITAE_sum"] == pytest.approx(np.sum(t * 0.2))
    assert m["ITSE_literal"] == 0.0 and m["ITAE_literal"] == 0.0


def test_reading_check_shows_table2_beside_every_reading():
    from hil.studies.p1_formation.readings import READINGS, reading_check

    check = reading_check(_results(ORDERED), ["C1", "C2"], _paper())
    assert check is not None and check.passed
    table = check.as_dict()["table"]
    assert len(table["columns"]) == 3 + len(READINGS)
    first = table["rows"][0]
    assert first[:3] == ["C1", "CA", "47.4 / 256.7"]
    assert first[3].startswith("1.4 / 18 (×0.03 / ×0.07)")
    assert first[5].startswith("1.4e+04 / 1.8e+03")            # cm: × 1e4, × 1e2
    assert table["rows"][-2][3:] == ["holds"] * len(READINGS)


def test_reading_check_fails_when_the_sum_inside_reverses_the_ordering():
    """Negative control: the Σe-inside reading alone puts NFC below the ANFFC in C2."""
    from hil.studies.p1_formation.readings import reading_check

    check = reading_check(_results(ORDERED, {("C2", "NFC"): 0.1}), ["C1", "C2"], _paper())
    assert check is not None and not check.passed
    assert check.as_dict()["table"]["rows"][-2][-1] == "fails: C2 ITSE, C2 ITAE"
    assert reading_check(_results({k: v for k, v in ORDERED.items() if k[1] != "NFC"}),
                         ["C1", "C2"], _paper()) is None


def _gain_map(ca_k1_c1_itse: float):
    from hil.studies.p1_formation.gains import CA_K, NFC_VARIANTS, GainMap

    values = {}
    for c in ("C1", "C2"):
        values[(c, "ANFFC")] = (0.1, 2.0)
        for n in NFC_VARIANTS:
            values[(c, f"NFC {n}")] = (0.6, 12.0)
        for k in CA_K:
            values[(c, f"CA k{k:g}")] = (1.4 / k, 36.0 / k)
    values[("C1", "CA k1")] = (ca_k1_c1_itse, 18.0)
    return GainMap(["C1", "C2"], values, 1.0, "s1", 0.0, "p1")


def test_gain_map_check_and_table():
    from hil.report import format_checks
    from hil.studies.p1_formation.gains import gain_map_check

    check = gain_map_check(_gain_map(1.4), _results(ORDERED))
    assert check.passed, check.detail
    d = check.as_dict()
    # CA k 3: CA ITSE 0.47 < NFC 0.6, ITAE 12 = NFC: the ordering fails on both indices
    assert d["table"]["rows"][1][2] == "holds (ours)"
    assert d["table"]["rows"][3][1] == "fails: all"
    assert d["table"]["figure"] == "p1_gain_map.png"
    assert "holds in 12 of 16" in check.detail
    text = format_checks({"checks": [d]})
    assert "CA k [1/s]" in text and "holds (ours)" in text


def test_gain_map_check_fails_when_the_map_disagrees_with_the_runs():
    """Negative control: the map's CA at k = 1 below the NFC in C1 ITSE while the runs hold."""
    from hil.studies.p1_formation.gains import gain_map_check

    check = gain_map_check(_gain_map(0.5), _results(ORDERED))
    assert not check.passed and "C1 ITSE map fails, runs hold" in check.detail
    off = _gain_map(1.4)
    off.ours_k = 1.5
    assert not gain_map_check(off, _results(ORDERED)).passed
