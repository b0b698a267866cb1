"""P5's pure pieces: Laplacian weights vs the paper's table, rejected edge sets, the containment
law (sigm vs sgn), the manipulator kinematics/Jacobian and the dynamic compensation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.control.containment_p5 import (
    ArmGeometry,
    ContainmentParams,
    DynamicParams,
    KinematicParams,
    containment_accel_m_s2,
    dynamic_compensation,
    dynamic_compensation_request,
    effector_m,
    jacobian,
    kinematic_control,
    sigm,
    solve_containment_weights,
    switch,
    total_variation,
)
from sim_backends.mobile_manipulator import ManipulatorGeometry, MobileManipulator, VirtualLeader
from sim_backends.mobile_manipulator import effector_m as plant_effector_m

S = 3 / math.sqrt(2)
POS = {"L1": (-S, S), "L2": (-S, -S), "L3": (S, -S), "L4": (S, S),
       "F1": (0.0, 1.75), "F2": (-1.5, 1.0), "F3": (-1.0, -1.25), "F4": (1.0, -1.25),
       "F5": (1.5, 1.0), "F6": (-0.5, 0.5), "F7": (0.5, 0.5), "F8": (0.0, -0.5)}
NAMES = tuple(POS)
LEADERS = NAMES[:4]
EDGES = [("L1", "F1"), ("L4", "F1"), ("L1", "F2"), ("L2", "F3"), ("L3", "F4"), ("L4", "F5"),
         ("F1", "F8"), ("F2", "F3"), ("F2", "F6"), ("F3", "F4"), ("F3", "F6"), ("F3", "F8"),
         ("F4", "F5"), ("F4", "F7"), ("F4", "F8"), ("F5", "F7"), ("F6", "F7")]
# papers.md §P5: the follower rows (columns L1..L4, F1..F8), minus signs restored
PAPER_ROWS = np.array([
    [-0.57, 0, 0, -0.57, 1.33, 0, 0, 0, 0, 0, 0, -0.19],
    [-0.59, 0, 0, 0, 0, 1.07, -0.24, 0, 0, -0.25, 0, 0],
    [0, -1, 0, 0, 0, -0.24, 2.05, -0.46, 0, -0.07, 0, -0.28],
    [0, 0, -1, 0, 0, 0, -0.46, 2.05, -0.24, 0, -0.07, -0.28],
    [0, 0, 0, -0.59, 0, 0, 0, -0.24, 1.07, 0, -0.25, 0],
    [0, 0, 0, 0, 0, -0.25, -0.07, 0, 0, 0.6, -0.28, 0],
    [0, 0, 0, 0, 0, 0, 0, -0.07, -0.25, -0.28, 0.6, 0],
    [0, 0, 0, 0, -0.19, 0, -0.28, -0.28, 0, 0, 0, 0.75]])
PINS = {("L2", "F3"): 1.0, ("L1", "F1"): 0.57}


def test_paper_laplacian_reproduced_within_rounding():
    w = solve_containment_weights(NAMES, LEADERS, POS, EDGES, PINS)
    L = w.laplacian
    assert np.all(L[:4] == 0)                       # leaders only transmit
    assert np.abs(L[4:] - PAPER_ROWS).max() < 0.02  # every entry within rounding
    P = np.array([POS[n] for n in NAMES])
    assert np.abs(L @ P).max() < 1e-9               # exact: L·[x, y] = 0
    assert w.free_dims == 0 and w.residual_m < 1e-9
    assert np.allclose(L.sum(axis=1), 0)
    # the paper's own rounded table fails L·P = 0 only by its rounding
    assert np.abs(PAPER_ROWS @ P).max() < 0.012


def test_one_pin_leaves_a_null_space_and_gives_the_min_norm_member():
    w = solve_containment_weights(NAMES, LEADERS, POS, EDGES, {("L2", "F3"): 1.0})
    assert w.free_dims == 1
    assert np.abs(w.laplacian[4:] @ np.array([POS[n] for n in NAMES])).max() < 1e-9
    assert all(v > 0 for v in w.weights.values())
    # symmetric layout → symmetric weights, and the one pin fixes L3->F4 too
    assert w.weights[("L3", "F4")] == pytest.approx(1.0)
    assert w.weights[("L1", "F1")] == pytest.approx(w.weights[("L4", "F1")])
    # not the paper's member of the family: that is why the YAML pins a second weight
    assert abs(w.weights[("L1", "F1")] - 0.57) > 0.1


def test_follower_unreachable_from_every_leader_is_rejected():
    edges = [e for e in EDGES if e not in (("F6", "F7"), ("F2", "F6"), ("F3", "F6"))]
    with pytest.raises(ValueError, match="F6 have no path from any leader"):
        solve_containment_weights(NAMES, LEADERS, POS, edges, PINS)


def test_edge_set_without_positive_solution_is_rejected():
    # F1 hears only L1 and F8: it cannot sit at (0, 1.75) as a positive mix of those
    edges = [e for e in EDGES if e != ("L4", "F1")]
    with pytest.raises(ValueError, match="no positive edge weights"):
        solve_containment_weights(NAMES, LEADERS, POS, edges, {("L2", "F3"): 1.0})


def test_bad_edges_and_pins_are_rejected():
    with pytest.raises(ValueError, match="leaders only transmit"):
        solve_containment_weights(NAMES, LEADERS, POS, EDGES + [("F1", "L1")], PINS)
    with pytest.raises(ValueError, match="given twice"):
        solve_containment_weights(NAMES, LEADERS, POS, EDGES + [("F8", "F1")], PINS)
    with pytest.raises(ValueError, match="not an edge"):
        solve_containment_weights(NAMES, LEADERS, POS, EDGES, {("L1", "F8"): 1.0})
    with pytest.raises(ValueError, match="pin at least one"):
        solve_containment_weights(NAMES, LEADERS, POS, EDGES, {})


def test_sigm_and_sgn():
    x = np.array([-1.0, -0.01, 0.0, 0.01, 1.0])
    s = sigm(x, 0.05)
    assert np.all(np.abs(s) < 1) and s[2] == 0 and np.all(np.diff(s) > 0)
    assert s[-1] == pytest.approx(1 / 1.05)
    assert np.array_equal(switch(x, "sgn", 0.05), np.sign(x))
    assert np.allclose(sigm(x, 1e-9), np.sign(x), atol=1e-6)   # ε → 0 gives sgn
    assert np.array_equal(switch(x, "none", 0.05), np.zeros(5))  # the negative control


def test_containment_law_terms():
    p = ContainmentParams(alpha_s=2.0, beta_m_s2=0.3, gamma_1_s=0.5, eps=0.1, kind="sigm")
    r, v = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.2, 0.0])
    rn = np.array([[0.0, 0.0, 0.0], [2.0, 2.0, 0.0]])
    vn = np.zeros((2, 3))
    a = np.array([1.0, 0.5])
    dr = 1.0 * (r - rn[0]) + 0.5 * (r - rn[1])
    dv = 1.5 * v
    want = -(dr + 2.0 * dv) - 0.3 * sigm(0.5 * dr + dv, 0.1)
    assert np.allclose(containment_accel_m_s2(r, v, rn, vn, a, p), want)
    sgn = ContainmentParams(alpha_s=2.0, beta_m_s2=0.3, gamma_1_s=0.5, eps=0.1, kind="sgn")
    want_sgn = -(dr + 2.0 * dv) - 0.3 * np.sign(0.5 * dr + dv)
    assert np.allclose(containment_accel_m_s2(r, v, rn, vn, a, sgn), want_sgn)
    # at consensus the law is zero (sgn(0) = 0 and sigm(0) = 0)
    assert np.allclose(containment_accel_m_s2(r, v, [r], [v], [1.0], sgn), 0)


def test_double_integrators_converge_inside_the_hull_sigm_smoother_than_sgn():
    """Eq. 6 on ideal double integrators, paper graph, static leaders: sgn chatters, sigm not."""
    w = solve_containment_weights(NAMES, LEADERS, POS, EDGES, PINS)
    fol = [n for n in NAMES if n not in LEADERS]
    target = np.array([POS[f] for f in fol])
    tvs = {}
    for kind in ("sigm", "sgn"):
        p = ContainmentParams(1.0, 0.2, 1.0, 0.05, kind)  # type: ignore[arg-type]
        r = {n: np.array(POS[n], dtype=float) for n in LEADERS}
        r.update({f: np.array([4.0 - k, -3.0 + 0.5 * k]) for k, f in enumerate(fol)})
        v = {n: np.zeros(2) for n in NAMES}
        us = []
        for _ in range(600):
            acc = {}
            for f in fol:
                nb = w.neighbours(f)
                a = [w.A[NAMES.index(f), NAMES.index(n)] for n in nb]
                acc[f] = containment_accel_m_s2(r[f], v[f], [r[n] for n in nb],
                                                [v[n] for n in nb], a, p)
            for f in fol:
                v[f] = v[f] + 0.1 * acc[f]
                r[f] = r[f] + 0.1 * v[f]
            us.append(np.concatenate([acc[f] for f in fol]))
        err = np.abs(np.array([r[f] for f in fol]) - target).max()
        assert err < 0.05, (kind, err)
        tvs[kind] = sum(total_variation(c) for c in np.array(us)[300:].T)
    assert tvs["sigm"] < 0.01 * tvs["sgn"], tvs


def test_effector_matches_plant_and_jacobian_matches_finite_differences():
    g = ArmGeometry()
    pg = ManipulatorGeometry()
    rng = np.random.default_rng(5)
    for _ in range(20):
        x, y, psi = rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi)
        q = rng.uniform(-1.5, 1.5, 3)
        h = effector_m(x, y, psi, q, g)
        assert np.allclose(h, plant_effector_m(x, y, psi, q, pg))
        J = jacobian(psi, q, g)
        assert J.shape == (3, 5)
        # columns: u moves the wheel centroid along ψ; ω turns ψ; q̇ the joints
        eps = 1e-6
        num = np.zeros((3, 5))
        num[:, 0] = (effector_m(x + eps * math.cos(psi), y + eps * math.sin(psi), psi, q, g)
                     - effector_m(x - eps * math.cos(psi), y - eps * math.sin(psi), psi, q, g)) \
            / (2 * eps)
        num[:, 1] = (effector_m(x, y, psi + eps, q, g) - effector_m(x, y, psi - eps, q, g)) \
            / (2 * eps)
        for j in range(3):
            dq = np.zeros(3)
            dq[j] = eps
            num[:, 2 + j] = (effector_m(x, y, psi, q + dq, g) - effector_m(x, y, psi, q - dq, g)) \
                / (2 * eps)
        assert np.allclose(J, num, atol=1e-7)


def test_kinematic_control_realises_the_velocity_and_plant_agrees():
    g = ArmGeometry()
    kp = KinematicParams(posture_gain_1_s=0.7, damping=0.0)
    psi, q = 0.4, np.array([0.2, 0.3, -1.2])
    hdot = np.array([0.3, -0.1, 0.02])
    cmd = kinematic_control(psi, q, hdot, g, kp)
    assert np.allclose(jacobian(psi, q, g) @ cmd, hdot, atol=1e-9)  # posture term in null space
    # the plant's effector velocity for the same command is the same ḣ (u, ω reached)
    plant = MobileManipulator(x_m=1.0, y_m=2.0, psi_rad=psi, q_rad=tuple(q))
    plant.s[3], plant.s[4] = cmd[0], cmd[1]
    plant.set_command(cmd[0], cmd[1], cmd[2:])
    tr = plant.truth()
    assert np.allclose([tr["hvx_m_s"], tr["hvy_m_s"], tr["hvz_m_s"]], hdot, atol=1e-9)


def test_dynamic_compensation_tracks_the_reference_and_respects_limits():
    dp = DynamicParams(k_u=2.0, k_w=2.0, eps=0.5)
    plant = MobileManipulator()
    vc = np.array([0.5, 0.8])
    for _ in range(100):
        tr = plant.truth()
        ref = dynamic_compensation(vc, np.zeros(2), (tr["u_m_s"], tr["w_rad_s"]), dp)
        plant.set_command(ref[0], ref[1], (0, 0, 0))
        plant.step(0.1)
    tr = plant.truth()
    assert tr["u_m_s"] == pytest.approx(0.5, abs=1e-3)
    assert tr["w_rad_s"] == pytest.approx(0.8, abs=1e-3)
    big = dynamic_compensation((5.0, -20.0), (50.0, -50.0), (0.0, 0.0), dp)
    assert big[0] == pytest.approx(1.2) and big[1] == pytest.approx(-5.24)
    # the request before the clamp (what the limit check reads) is what eq. 15 asked
    req = dynamic_compensation_request((5.0, -20.0), (50.0, -50.0), (0.0, 0.0), dp)
    assert req[0] == pytest.approx(0.2604 * (50 + 2 * 5 / 5.5)) and req[1] < -5.24
    small = dynamic_compensation_request(vc, (0.1, 0.0), (0.4, 0.7), dp)
    assert np.array_equal(dynamic_compensation(vc, (0.1, 0.0), (0.4, 0.7), dp), small)
    # the identified model alone: a constant command settles to u = u_ref/θ4 (ω = 0)
    p2 = MobileManipulator()
    p2.set_command(0.5, 0.0, (0, 0, 0))
    for _ in range(50):
        p2.step(0.1)
    assert p2.truth()["u_m_s"] == pytest.approx(0.5 / 0.9965, rel=1e-4)


def test_plant_is_deterministic_and_virtual_leader_is_exact():
    def run():
        p = MobileManipulator(x_m=0.5, psi_rad=0.3, q_rad=(0.1, 0.3, -1.0))
        for k in range(30):
            p.set_command(0.4 + 0.01 * k, 0.5, (0.1, -0.2, 0.05))
            p.step(0.1)
        return p.truth()
    assert run() == run()

    def ref(t):
        return ((4 * math.cos(0.08 * t), 4 * math.sin(0.08 * t), 0.3),
                (-0.32 * math.sin(0.08 * t), 0.32 * math.cos(0.08 * t), 0.0))
    vl = VirtualLeader(ref, (1.0, -1.0, 0.0))
    for _ in range(25):
        vl.step(0.1)
    tr = vl.truth()
    assert tr["hx_m"] == pytest.approx(4 * math.cos(0.2) + 1.0)
    assert tr["hvy_m_s"] == pytest.approx(0.32 * math.cos(0.2))


def _circle_centroid_bias(kind: str, eps: float, beta: float = 0.2) -> tuple[float, float]:
    """Eq. 6 on ideal double integrators (no arm, no platform), the paper's graph, leaders on
    the experiment's circle (4 m, 0.08 rad/s), 10 Hz: the largest centroid error over 30-60 s
    and its mean component outward of the turn [m]."""
    w = solve_containment_weights(NAMES, LEADERS, POS, EDGES, PINS)
    fol = [n for n in NAMES if n not in LEADERS]
    p = ContainmentParams(1.0, beta, 1.0, eps, kind)  # type: ignore[arg-type]
    D = -np.linalg.solve(w.laplacian[4:, 4:], w.laplacian[4:, :4])
    r = {f: np.array([4.0 + math.cos(k), math.sin(k)]) for k, f in enumerate(fol)}
    v = {f: np.zeros(2) for f in fol}
    cen, out = [], []
    for k in range(601):
        t = 0.1 * k
        c, s = math.cos(0.08 * t), math.sin(0.08 * t)
        for n in LEADERS:
            r[n] = 4 * np.array([c, s]) + POS[n]
            v[n] = 0.32 * np.array([-s, c])
        if t >= 30:
            e = np.array([r[f] for f in fol]) - D @ np.array([r[n] for n in LEADERS])
            cen.append(np.linalg.norm(e.mean(axis=0)))
            out.append(e.mean(axis=0) @ np.array([c, s]))
        acc = {}
        for f in fol:
            nb = w.neighbours(f)
            a = [w.A[NAMES.index(f), NAMES.index(n)] for n in nb]
            acc[f] = containment_accel_m_s2(r[f], v[f], [r[n] for n in nb], [v[n] for n in nb],
                                            a, p)
        for f in fol:
            r[f] = r[f] + 0.1 * v[f] + 0.005 * acc[f]
            v[f] = v[f] + 0.1 * acc[f]
    return float(max(cen)), float(np.mean(out))


def test_the_centroid_bias_is_the_sigm_laws_own_ball():
    """The experiment's 1.69 cm centroid error (outward of the leaders' turn) is the smooth
    law's: ideal double integrators give it too. It shrinks with ε (the paper's "ball whose
    size shrinks with ε") and is five times larger without the switching term."""
    cen, out = _circle_centroid_bias("sigm", 0.05)
    assert cen == pytest.approx(0.0169, abs=3e-4) and out == pytest.approx(cen, rel=0.03)
    assert _circle_centroid_bias("sigm", 0.02)[0] == pytest.approx(0.0085, abs=3e-4)
    assert _circle_centroid_bias("none", 0.05)[0] > 0.08
    assert _circle_centroid_bias("sigm", 0.05, beta=0.15)[0] > 0.018  # fails the tolerance
