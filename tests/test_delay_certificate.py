"""hil/control/delay_certificate.py on systems with a known answer, and P2's stacking."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.control.consensus_p2 import AgentGains, NeighbourGains, network_matrices
from hil.control.delay_certificate import (
    lifted_matrix,
    lk_lmi_feasible,
    max_stable_delay,
    sampled_matrices,
    spectral_radius,
)


@pytest.mark.parametrize("d", [0, 1, 3, 10])
def test_discrete_scalar_delay_bound(d):
    # x[k+1] = x[k] − α x[k−d] is stable iff 0 < α < 2 sin(π / (2(2d+1)))
    alpha = 2 * math.sin(math.pi / (2 * (2 * d + 1)))
    assert spectral_radius(1.0, -0.999 * alpha, d) < 1 < spectral_radius(1.0, -1.001 * alpha, d)


def test_lifted_matrix_shape_and_no_delay():
    assert lifted_matrix(np.eye(2), np.eye(2), 3).shape == (8, 8)
    np.testing.assert_allclose(lifted_matrix([[0.5]], [[0.2]], 0), [[0.7]])
    with pytest.raises(ValueError):
        lifted_matrix(1.0, 1.0, -1)


def test_sampled_continuous_scalar_delay_tends_to_pi_over_2():
    # ẋ = −a x(t − τ) (a = 1) is stable iff aτ < π/2; sampled finely the radius crosses 1 there
    T = 0.01
    D0, D1 = sampled_matrices(0.0, -1.0, 0.0, T)
    np.testing.assert_allclose([D0[0, 0], D1[0, 0]], [1.0, -T])
    assert spectral_radius(D0, D1, 150) < 1 < spectral_radius(D0, D1, 160)
    assert max_stable_delay(D0, D1, T, 1.6, step=10) == pytest.approx(1.57, abs=0.011)
    assert math.isinf(max_stable_delay(D0, D1, T, 1.0, step=10))
    assert max_stable_delay(1.1, 0.0, 0.1, 1.0) == -1.0          # unstable without delay


def test_sampled_matrices_zoh_of_the_plant():
    # own plant ẋ = −x sampled exactly: Φ = e^{−T}; a controller part −2 x on top via Γ
    D0, D1 = sampled_matrices(-3.0, 0.0, -1.0, 0.1)
    assert D0[0, 0] == pytest.approx(math.exp(-0.1) - 2 * (1 - math.exp(-0.1)))
    assert D1[0, 0] == 0


def test_jensen_lmi_on_the_scalar_delay_system():
    # sound: never feasible past π/2; conservative: Jensen's bound reaches aτ = √2 only
    assert lk_lmi_feasible(0.0, -1.0, 1.0)
    assert lk_lmi_feasible(0.0, -1.0, 1.40)
    assert not lk_lmi_feasible(0.0, -1.0, 1.43)
    assert not lk_lmi_feasible(0.0, -1.0, 1.6)
    assert not lk_lmi_feasible(0.5, 0.0, 0.1)                    # unstable without delay


def test_network_matrices_relative_and_absolute():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    Aij, Kij = np.array([[0.1, 0.0], [0.1, -0.1]]), np.array([-0.5, -0.2])
    B = np.array([0.0, 1.0])
    g = {r: AgentGains(np.array([-1.0, -2.0]), B, (NeighbourGains(o, Aij, Kij),))
         for r, o in (("R1", "R2"), ("R2", "R1"))}
    C = Aij + np.outer(B, Kij)
    A0, A1, Ap = network_matrices({"R1": A, "R2": A}, g, "relative")
    np.testing.assert_allclose(A0[:2, :2], A + np.outer(B, [-1.0, -2.0]) + C)
    np.testing.assert_allclose(A1[:2, 2:], -C)
    np.testing.assert_allclose(Ap[2:, 2:], A)
    A0, A1, _ = network_matrices({"R1": A, "R2": A}, g, "absolute")
    np.testing.assert_allclose(A1[2:, :2], C)
    np.testing.assert_allclose(A0[:2, 2:], 0)
