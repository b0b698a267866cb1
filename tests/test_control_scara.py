"""P3 controllers: PD sign, FLC eq. 10 equals its 4-rule fuzzy form, ANFC gain adaptation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.control.scara import (
    AdaptiveGain,
    FlcGains,
    PdGains,
    SineReference,
    anfc_init,
    anfc_step,
    errors,
    flc_step,
    pd_step,
)

FLC = FlcGains(k=(3.0, 1.5), a1=(10.0, 8.0), a2=(1.0, 0.5))
ADAPT = AdaptiveGain(gamma=(10.0, 5.0), lam=(0.1, 0.2), k_min=(3.0, 1.5), k_max=(9.0, 4.5))


def _fuzzy_rules(e: float, de: float, k: float, a1: float, a2: float) -> float:
    """The paper's 4-rule inference with Gaussian terms G(x, a) = exp(−(x − a)²), before eq. 10."""
    def g(x: float, a: float) -> float:
        return math.exp(-((x - a) ** 2))

    def part(x: float, a: float) -> float:
        return (g(x, a) * -k + g(x, -a) * k) / (g(x, a) + g(x, -a))

    return part(e, a1) + part(de, a2)


def test_reference_is_eq_1_with_its_derivatives():
    ref = SineReference()
    assert ref.amplitude_rad == pytest.approx(5 * math.pi / 18)
    t = 3.7
    qd, dqd, ddqd = ref.at(t)
    w = 2 * math.pi * 0.056
    assert qd == pytest.approx([ref.amplitude_rad * math.sin(w * t)] * 2)
    h = 1e-6
    assert dqd[0] == pytest.approx((ref.at(t + h)[0][0] - ref.at(t - h)[0][0]) / (2 * h))
    assert ddqd[0] == pytest.approx(-w * w * qd[0])
    assert ref.at(np.array([0.0, 1.0]))[0].shape == (2, 2)


def test_errors_follow_the_paper_sign():
    e, de = errors(np.array([0.2, -0.1]), np.array([0.0, 0.0]), np.zeros(2), np.array([0.1, 0]))
    assert list(e) == [0.2, -0.1] and list(de) == [-0.1, 0.0]


def test_pd_opposes_the_error():
    g = PdGains(kp=(20.0, 10.0), kd=(2.0, 1.0))
    u = pd_step(np.array([0.1, -0.1]), np.array([0.5, 0.0]), g)
    assert u == pytest.approx([-(2.0 + 1.0), 1.0])


@pytest.mark.parametrize("e, de", [(0.1, 0.2), (-0.3, 0.05), (0.02, -0.4), (0.0, 0.0),
                                   (1.5, 2.0)])
def test_flc_closed_form_equals_the_four_rule_inference(e, de):
    u = flc_step(np.array([e, e]), np.array([de, de]), FLC)
    for j in range(2):
        assert u[j] == pytest.approx(_fuzzy_rules(e, de, FLC.k[j], FLC.a1[j], FLC.a2[j]))


def test_flc_satisfies_the_lyapunov_rules_and_is_bounded_by_2k():
    # e, ė both positive → u negative; both negative → positive; large errors → |u| < 2k
    assert (flc_step(np.array([0.1, 0.1]), np.array([0.1, 0.1]), FLC) < 0).all()
    assert (flc_step(np.array([-0.1, -0.1]), np.array([-0.1, -0.1]), FLC) > 0).all()
    u = flc_step(np.array([50.0, -50.0]), np.array([50.0, -50.0]), FLC)
    assert np.abs(u) == pytest.approx(2 * np.array(FLC.k))
    # small signal: slope 2·k·a1 in e
    e = 1e-6
    assert flc_step(np.array([e, e]), np.zeros(2), FLC) / e == pytest.approx(
        [-2 * 3.0 * 10.0, -2 * 1.5 * 8.0], rel=1e-6)


def test_anfc_gain_grows_with_the_error_and_stays_bounded():
    st = anfc_init(FLC)
    assert list(st.k) == list(FLC.k)
    e, de = np.array([0.1, -0.2]), np.array([0.5, 0.0])
    u, u_fb, st2 = anfc_step(e, de, np.array([0.3, -0.2]), st, FLC, ADAPT, 0.01)
    assert u_fb == pytest.approx(flc_step(e, de, FLC))   # uses k before the update
    assert u == pytest.approx(u_fb + [0.3, -0.2])        # u = τ_FF + u_FB
    expected = np.array(FLC.k) + np.array(ADAPT.gamma) * (np.abs(e) + np.array(ADAPT.lam)
                                                          * np.abs(de)) * 0.01
    assert st2.k == pytest.approx(expected)
    assert list(st.k) == list(FLC.k)                     # pure: the input state is unchanged
    for _ in range(10_000):
        _, _, st2 = anfc_step(e, de, np.zeros(2), st2, FLC, ADAPT, 0.01)
    assert list(st2.k) == list(ADAPT.k_max)
    _, _, st3 = anfc_step(np.zeros(2), np.zeros(2), np.zeros(2), anfc_init(FLC), FLC, ADAPT, 1.0)
    assert list(st3.k) == list(FLC.k)                    # no error, no growth
