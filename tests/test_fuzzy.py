"""Gaussian sets, the normalised firing vector ξ(S) and its Jacobians G, H (P1, eqs. 15-18)."""

from __future__ import annotations

import numpy as np
import pytest

from hil.control.fuzzy import (
    centroid_output,
    firing,
    firing_gradients,
    gaussian_mf,
    output_gradients,
)

C_PAPER = np.array([-1.0, -0.67, -0.33, 0.33, 0.67, 1.0])
SIG_PAPER = np.full(6, 0.5)
THETA_PAPER = np.array([1.0, 0.67, 0.33, -0.33, -0.67, -1.0])  # NB → PB … PB → NB


def test_gaussian_membership_values():
    mu = gaussian_mf(0.33, C_PAPER, SIG_PAPER)
    assert mu.shape == (6,)
    assert mu[3] == pytest.approx(1.0)
    # one sigma away from a centre: exp(-1/2)
    assert gaussian_mf(0.33 + 0.5, C_PAPER, SIG_PAPER)[3] == pytest.approx(np.exp(-0.5))
    assert np.all((mu > 0) & (mu <= 1))


def test_firing_is_normalised_and_broadcasts():
    s = np.linspace(-2, 2, 41)
    xi = firing(s, C_PAPER, SIG_PAPER)
    assert xi.shape == (41, 6)
    np.testing.assert_allclose(xi.sum(axis=-1), 1.0)
    assert np.all(xi >= 0)
    mu = gaussian_mf(s, C_PAPER, SIG_PAPER)
    np.testing.assert_allclose(xi, mu / mu.sum(axis=-1, keepdims=True))
    # batch of different parameter sets per row
    cs = np.stack([C_PAPER, 2 * C_PAPER])
    xi2 = firing(np.array([0.1, 0.1]), cs, 0.5)
    assert xi2.shape == (2, 6)
    np.testing.assert_allclose(xi2[0], firing(0.1, C_PAPER, 0.5))


def test_firing_stays_finite_far_from_every_centre():
    # every μ underflows to 0 at S = 60; the softmax form still gives the nearest set
    assert gaussian_mf(60.0, C_PAPER, SIG_PAPER).sum() == 0.0
    xi = firing(60.0, C_PAPER, SIG_PAPER)
    assert np.all(np.isfinite(xi))
    np.testing.assert_allclose(xi, np.eye(6)[5], atol=1e-30)
    assert centroid_output(-60.0, C_PAPER, SIG_PAPER, THETA_PAPER) == pytest.approx(1.0)


def test_rule_table_gives_negative_feedback():
    s = np.linspace(-1.5, 1.5, 61)
    u = centroid_output(s, C_PAPER, SIG_PAPER, THETA_PAPER)
    assert centroid_output(0.0, C_PAPER, SIG_PAPER, THETA_PAPER) == pytest.approx(0.0, abs=1e-12)
    assert np.all(np.diff(u) < 0)                 # output decreases with S
    np.testing.assert_allclose(u, -u[::-1], atol=1e-12)   # odd symmetry
    assert np.all(np.abs(u) <= 1.0)


def test_invalid_width_raises():
    with pytest.raises(ValueError, match="sigma"):
        firing(0.0, C_PAPER, np.array([0.5, 0.5, 0.0, 0.5, 0.5, 0.5]))


@pytest.mark.parametrize("n", [3, 6, 9])
def test_g_and_h_match_finite_differences(n):
    rng = np.random.default_rng(n)
    c = np.sort(rng.uniform(-1, 1, n))
    sig = rng.uniform(0.3, 0.8, n)
    h = 1e-6
    for s in (-1.3, -0.2, 0.0, 0.45, 1.1):
        xi, G, H = firing_gradients(s, c, sig)
        assert G.shape == H.shape == (n, n)
        np.testing.assert_allclose(xi, firing(s, c, sig))
        G_fd = np.zeros((n, n))
        H_fd = np.zeros((n, n))
        for m in range(n):
            dc = np.zeros(n)
            dc[m] = h
            G_fd[:, m] = (firing(s, c + dc, sig) - firing(s, c - dc, sig)) / (2 * h)
            H_fd[:, m] = (firing(s, c, sig + dc) - firing(s, c, sig - dc)) / (2 * h)
        np.testing.assert_allclose(G, G_fd, atol=1e-8)
        np.testing.assert_allclose(H, H_fd, atol=1e-8)
        # ξ sums to one, so every column of G and H sums to zero
        np.testing.assert_allclose(G.sum(axis=0), 0, atol=1e-12)
        np.testing.assert_allclose(H.sum(axis=0), 0, atol=1e-12)


def test_batched_gradients_match_single():
    s = np.array([-0.4, 0.7])
    cs = np.stack([C_PAPER, C_PAPER * 0.9])
    sg = np.stack([SIG_PAPER, SIG_PAPER * 1.2])
    xi, G, H = firing_gradients(s, cs, sg)
    assert G.shape == (2, 6, 6)
    for a in range(2):
        xa, Ga, Ha = firing_gradients(s[a], cs[a], sg[a])
        np.testing.assert_allclose(xi[a], xa)
        np.testing.assert_allclose(G[a], Ga)
        np.testing.assert_allclose(H[a], Ha)


def test_output_gradients_are_g_transpose_theta():
    s = 0.27
    u, du_dc, du_ds, xi = output_gradients(s, C_PAPER, SIG_PAPER, THETA_PAPER)
    _, G, H = firing_gradients(s, C_PAPER, SIG_PAPER)
    np.testing.assert_allclose(du_dc, G.T @ THETA_PAPER)
    np.testing.assert_allclose(du_ds, H.T @ THETA_PAPER)
    assert u == pytest.approx(THETA_PAPER @ xi)
    h = 1e-6
    for m in range(6):
        dc = np.zeros(6)
        dc[m] = h
        fd = (centroid_output(s, C_PAPER + dc, SIG_PAPER, THETA_PAPER)
              - centroid_output(s, C_PAPER - dc, SIG_PAPER, THETA_PAPER)) / (2 * h)
        assert du_dc[m] == pytest.approx(fd, abs=1e-8)
