"""The SCARA plant: RK4 sub-steps match a tight reference solver, physics sanity, limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sim_backends.scara import ScaraParams, ScaraPlant


def _reference(plant: ScaraPlant, x0: np.ndarray, t_end: float) -> np.ndarray:
    def f(_t: float, x: np.ndarray) -> np.ndarray:
        q, dq = x[:2], x[2:]
        ddq = np.linalg.solve(plant.mass_matrix(q), plant.tau_nm - plant.bias_nm(q, dq))
        return np.concatenate([dq, ddq])

    return solve_ivp(f, (0, t_end), x0, rtol=1e-11, atol=1e-12, method="DOP853").y[:, -1]


def test_substepped_rk4_matches_a_tight_reference_solution():
    plant = ScaraPlant(q1_rad=0.2, q2_rad=-0.3, dq1_rad_s=1.0, dq2_rad_s=-0.5)
    plant.set_torques(1.0, -0.4)
    x0 = plant.x.copy()
    for _ in range(200):           # 1 s at a 5 ms control period
        plant.step(0.005)
    assert np.abs(plant.x - _reference(plant, x0, 1.0)).max() < 1e-8
    assert plant.t_s == pytest.approx(1.0)


def test_truth_names_the_joint_state_with_units():
    plant = ScaraPlant(q1_rad=0.1, q2_rad=-0.2)
    truth = plant.truth()
    assert {"q1_rad", "q2_rad", "dq1_rad_s", "dq2_rad_s"} <= set(truth)
    assert truth["q1_rad"] == pytest.approx(0.1) and truth["q2_rad"] == pytest.approx(-0.2)


def test_without_friction_or_torque_kinetic_energy_is_conserved():
    p = ScaraParams(fv1_nm_s_rad=0, fv2_nm_s_rad=0, fc1_nm=0, fc2_nm=0)
    plant = ScaraPlant(p, dq1_rad_s=1.5, dq2_rad_s=-2.0)

    def energy() -> float:
        q, dq = plant.x[:2], plant.x[2:]
        return 0.5 * float(dq @ plant.mass_matrix(q) @ dq)

    e0 = energy()
    for _ in range(100):
        plant.step(0.005)
    assert abs(plant.x[1]) > 0.3          # the arm really moved and the coupling acted
    assert energy() == pytest.approx(e0, rel=1e-7)


def test_mass_matrix_is_symmetric_positive_definite_over_the_range():
    plant = ScaraPlant()
    for q2 in np.linspace(-math.radians(135), math.radians(135), 7):
        m = plant.mass_matrix(np.array([0.0, q2]))
        assert m[0, 1] == m[1, 0]
        assert np.all(np.linalg.eigvalsh(m) > 0)


def test_inverse_dynamics_torque_produces_the_requested_acceleration():
    plant = ScaraPlant(q1_rad=0.3, q2_rad=0.8, dq1_rad_s=0.4, dq2_rad_s=-0.2)
    q, dq, ddq = plant.x[:2].copy(), plant.x[2:].copy(), np.array([0.5, -1.0])
    plant.set_torques(*plant.inverse_dynamics_nm(q, dq, ddq))
    dt = 1e-4
    plant.step(dt)
    assert (plant.x[2:] - dq) / dt == pytest.approx(ddq, rel=2e-2, abs=2e-2)


def test_friction_brings_a_free_arm_to_rest():
    plant = ScaraPlant(dq1_rad_s=1.0, dq2_rad_s=1.0)
    for _ in range(400):
        plant.step(0.005)
    assert np.abs(plant.x[2:]).max() < 0.02


def test_actuator_saturation():
    plant = ScaraPlant()
    assert plant.set_torques(100.0, -100.0) == (plant.params.tau_max1_nm, -plant.params.tau_max2_nm)
    assert plant.set_torque(1, 3.0) == 3.0


def test_mechanical_end_stop_beyond_the_joint_range():
    plant = ScaraPlant(q1_rad=math.radians(130))
    plant.set_torques(10.0, 0.0)
    for _ in range(400):
        plant.step(0.005)
    stop = plant.params.q_limit_rad + plant.params.stop_margin_rad
    assert plant.x[0] == pytest.approx(stop)
    assert plant.stop_hits > 0


def test_unknown_parameter_override_is_named():
    with pytest.raises(KeyError, match="bogus_kg"):
        ScaraParams.from_options({"bogus_kg": 1.0})
    assert ScaraParams.from_options({"fc1_nm": 0.9}).fc1_nm == 0.9
