"""P2's control law, repulsion, linear-agent plant and simulated driver."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim_linear import SimLinearAgent
from hil.control.consensus_p2 import (
    AgentGains,
    NeighbourGains,
    RepulsionParams,
    closed_loop_matrices,
    consensus_input,
    coupled_state,
    interconnection,
    min_pairwise_distance_m,
    repulsion,
)
from sim_backends.linear_agent import LinearAgent, MovingReference

A_IJ = np.array([[0.1, 0.0], [0.1, -0.1]])
K_II = np.array([-0.4235, -1.2535])
K_IJ = np.array([-0.5483, -0.2136])


def gains(n: int = 2, B=(0.0, 1.0)) -> AgentGains:
    return AgentGains(K_II, np.array(B, dtype=float),
                      tuple(NeighbourGains(f"R{k}", A_IJ, K_IJ) for k in range(2, 2 + n)))


# control law -------------------------------------------------------------------------------------
def test_coupled_state_relative_and_absolute():
    xi, xj = np.array([0.3, -0.1]), np.array([0.1, 0.2])
    np.testing.assert_allclose(coupled_state(xi, xj, "relative"), [0.2, -0.3])
    np.testing.assert_allclose(coupled_state(xi, xj, "absolute"), [0.1, 0.2])


def test_consensus_input_by_hand():
    xi = np.array([0.3, -0.1])
    xj = [np.array([0.1, 0.2]), np.array([-0.2, 0.0])]
    u = consensus_input(xi, xj, gains())
    expect = (K_II @ xi + K_IJ @ (xi - xj[0]) + K_IJ @ (xi - xj[1]))
    assert u == pytest.approx(expect)
    u_abs = consensus_input(xi, xj, gains(), "absolute")
    assert u_abs == pytest.approx(K_II @ xi + K_IJ @ xj[0] + K_IJ @ xj[1])


def test_consensus_input_is_navigation_only_when_neighbours_agree():
    # the relative term vanishes when every neighbour's (delayed) state equals our own
    xi = np.array([0.5, 0.2])
    assert consensus_input(xi, [xi, xi], gains()) == pytest.approx(float(K_II @ xi))
    np.testing.assert_allclose(interconnection(xi, [xi, xi], gains()), [0.0, 0.0])


def test_consensus_input_needs_one_state_per_neighbour():
    with pytest.raises(ValueError, match="1 neighbour states for 2"):
        consensus_input(np.zeros(2), [np.zeros(2)], gains())


def test_interconnection_by_hand():
    xi = np.array([0.3, -0.1])
    xj = [np.array([0.1, 0.2])]
    w = interconnection(xi, xj, gains(1))
    np.testing.assert_allclose(w, A_IJ @ (xi - xj[0]))


def test_closed_loop_matrices_relative_form():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    g = gains(3)
    M_ii, M_ij = closed_loop_matrices(A, g)
    C = A_IJ + np.outer(g.B, K_IJ)
    np.testing.assert_allclose(M_ii, A + np.outer(g.B, K_II) + 3 * C)
    assert set(M_ij) == {"R2", "R3", "R4"}
    np.testing.assert_allclose(M_ij["R2"], -C)
    # the law and the matrices agree
    xi, xj = np.array([0.2, -0.3]), [np.array([0.1, 0.0])] * 3
    xdot = A @ xi + g.B * consensus_input(xi, xj, g) + interconnection(xi, xj, g)
    np.testing.assert_allclose(xdot, M_ii @ xi + sum(M_ij[n] @ x for n, x in
                                                       zip(M_ij, xj, strict=True)))


def test_published_b_diverges():
    """The 3-robot data as printed (B = [0, 1]ᵀ): A_ii + B K_ii is not Hurwitz; B = [1, 0]ᵀ is."""
    A = np.array([[0.2, 0.1], [0.1, -0.3]])
    for K in ([-0.3244, -1.2224], [-3.5431, -4.4995]):
        printed = np.linalg.eigvals(A + np.outer([0.0, 1.0], K))
        ours = np.linalg.eigvals(A + np.outer([1.0, 0.0], K))
        assert max(printed.real) > 0.1
        assert max(ours.real) < -0.2


# repulsion --------------------------------------------------------------------------------------
def test_repulsion_zero_beyond_influence_and_pushes_away():
    p = RepulsionParams(L=0.1, influence_m=0.15)
    np.testing.assert_allclose(repulsion([0, 0], [[0.15, 0.0], [0.0, -0.3]], p), [0.0, 0.0])
    u = repulsion([0.0, 0.0], [[0.1, 0.0]], p)
    assert u[0] < 0 and u[1] == 0.0
    assert u[0] == pytest.approx(-0.1 * (1 / 0.1 - 1 / 0.15))
    # per axis: a neighbour on the diagonal pushes equally on x and y
    d = repulsion([0.0, 0.0], [[0.05, 0.05]], p)
    assert d[0] == pytest.approx(d[1]) and d[0] < 0


def test_repulsion_grows_as_robots_close_in_and_scales_with_l():
    p = RepulsionParams(L=0.1, influence_m=0.15)
    mags = [np.linalg.norm(repulsion([0, 0], [[r, 0.0]], p)) for r in (0.14, 0.1, 0.05, 0.01)]
    assert all(a < b for a, b in zip(mags, mags[1:], strict=False))
    twice = repulsion([0, 0], [[0.05, 0.0]], RepulsionParams(L=0.2, influence_m=0.15))
    np.testing.assert_allclose(twice, 2 * repulsion([0, 0], [[0.05, 0.0]], p))


def test_repulsion_sums_neighbours():
    p = RepulsionParams(L=0.1, influence_m=0.15)
    both = repulsion([0, 0], [[0.1, 0.0], [-0.1, 0.0]], p)
    np.testing.assert_allclose(both, [0.0, 0.0], atol=1e-12)


def test_min_pairwise_distance():
    assert min_pairwise_distance_m([[0, 0], [0.3, 0.4], [1, 1]]) == pytest.approx(0.5)


# plant ------------------------------------------------------------------------------------------
def ref() -> MovingReference:
    return MovingReference(0.0, 0.0, 0.05, 0.05)


def test_double_integrator_step_is_exact():
    plant = LinearAgent([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0], ref(), 0.3, -0.2, (0.1, 0.0))
    plant.set_input(0, 0.5)
    plant.set_input(1, -1.0, (0.2, 0.0))
    dt = 0.1
    plant.step(dt)
    # x: e1 = 0.3 + 0.1 dt + 0.5 u dt², e2 = 0.1 + u dt
    assert plant.state[0, 0] == pytest.approx(0.3 + 0.1 * dt + 0.5 * 0.5 * dt**2)
    assert plant.state[0, 1] == pytest.approx(0.1 + 0.5 * dt)
    # y with w1 = 0.2 m/s added to the offset rate
    assert plant.state[1, 0] == pytest.approx(-0.2 + 0.2 * dt - 0.5 * dt**2)
    truth = plant.truth()
    assert truth["x_m"] == pytest.approx(0.05 * dt + plant.state[0, 0])
    assert truth["y_m"] == pytest.approx(0.05 * dt + plant.state[1, 0])
    assert truth["ex2_m_s"] == pytest.approx(plant.state[0, 1])


def test_general_plant_matches_fine_euler():
    A = np.array([[0.2, 0.1], [0.1, -0.3]])
    plant = LinearAgent(A, [1.0, 0.0], ref(), 0.1, 0.2)
    plant.set_input(0, 0.3, (0.01, -0.02))
    plant.step(0.5)
    x = np.array([0.1, 0.0])
    for _ in range(50000):
        x = x + 1e-5 * (A @ x + np.array([0.3 + 0.01, -0.02]))
    np.testing.assert_allclose(plant.state[0], x, rtol=1e-4, atol=1e-6)


def test_start_position_is_reference_plus_offset():
    plant = LinearAgent(np.zeros((2, 2)), [0.0, 1.0], MovingReference(0.2, 0.4, 0, 0), 0.0, 0.6)
    t = plant.truth()
    assert (t["x_m"], t["y_m"]) == pytest.approx((0.0, 0.6))
    assert (t["ex_m"], t["ey_m"]) == pytest.approx((-0.2, 0.2))


# driver -----------------------------------------------------------------------------------------
def test_driver_applies_commands_and_clamps():
    plant = LinearAgent([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0], ref(), 0.0, 0.0)
    dev = SimLinearAgent("R1", plant, max_u=1.0).open()
    assert dev.kind == "linear"
    applied = dev.apply({"ux": 3.0, "uy": -0.5, "wx_m_s": 0.1, "wy_m_s2": 0.2})
    assert applied == {"ux": 1.0, "uy": -0.5}
    np.testing.assert_allclose(plant.u, [1.0, -0.5])
    np.testing.assert_allclose(plant.w, [[0.1, 0.0], [0.0, 0.2]])
    events = dev.drain_events()
    assert [e.kind for e in events] == ["clamp"]
    dev.apply({"ux": 5.0})
    assert dev.drain_events() == []          # reported once
    assert dev.read()["ex_m"] == plant.truth()["ex_m"]
    dev.close()                              # stop() zeroes the inputs
    np.testing.assert_allclose(plant.u, [0.0, 0.0])
    np.testing.assert_allclose(plant.w, np.zeros((2, 2)))


def test_driver_rejects_bad_input_and_wrong_plant():
    plant = LinearAgent(np.zeros((2, 2)), [0.0, 1.0], ref(), 0.0, 0.0)
    dev = SimLinearAgent("R1", plant)
    with pytest.raises(ValueError, match="non-finite"):
        dev.apply({"ux": math.nan})
    from drivers.factory import open_device
    with pytest.raises(ValueError, match="needs a LinearAgent plant"):
        open_device("linear+sim://", name="R1", plant=object())
    with pytest.raises(ValueError, match="max_u must be > 0"):
        open_device("linear+sim://?max_u=0", name="R1", plant=plant)
    assert isinstance(open_device("linear+sim://?max_u=2", name="R1", plant=plant),
                      SimLinearAgent)
