"""The Mamdani engine against scikit-fuzzy's reference membership functions and defuzzifiers."""

import numpy as np
import pytest
import skfuzzy as fuzz

from hil.control.mamdani import MF, MamdaniFIS, Rule, Variable

X = np.linspace(-3, 3, 601)


@pytest.mark.parametrize("mf, ref", [
    (MF("tri", (-1, 0, 2)), lambda x: fuzz.trimf(x, [-1, 0, 2])),
    (MF("trap", (-2, -1, 1, 2.5)), lambda x: fuzz.trapmf(x, [-2, -1, 1, 2.5])),
    (MF("trap", (-3, -3, -1, 0)), lambda x: fuzz.trapmf(x, [-3, -3, -1, 0])),
    (MF("gauss", (0.5, 0.7)), lambda x: fuzz.gaussmf(x, 0.5, 0.7)),
])
def test_membership_functions_match_the_reference(mf, ref):
    assert np.allclose(mf(X), ref(X))


def _system(defuzz: str) -> MamdaniFIS:
    err = Variable("e", -1, 1, {"N": MF("tri", (-1, -1, 0)), "Z": MF("tri", (-1, 0, 1)),
                                "P": MF("tri", (0, 1, 1))})
    rate = Variable("de", -1, 1, {"N": MF("trap", (-1, -1, -0.5, 0.2)),
                                  "P": MF("trap", (-0.2, 0.5, 1, 1))})
    out = Variable("u", -2, 2, {"NB": MF("tri", (-2, -2, -0.5)), "Z": MF("tri", (-1, 0, 1)),
                                "PB": MF("tri", (0.5, 2, 2))})
    rules = [Rule((("e", "N"), ("de", "N")), "PB"), Rule((("e", "Z"),), "Z"),
             Rule((("e", "P"), ("de", "P")), "NB"), Rule((("e", "N"), ("de", "P")), "Z")]
    return MamdaniFIS([err, rate], out, rules, defuzz=defuzz, resolution=2001)


def _reference(e: float, de: float, method: str) -> float:
    """The same system by hand with scikit-fuzzy: product AND, min implication, probor."""
    u = np.linspace(-2, 2, 2001)
    mu_e = {"N": fuzz.trimf(np.array([e]), [-1, -1, 0])[0],
            "Z": fuzz.trimf(np.array([e]), [-1, 0, 1])[0],
            "P": fuzz.trimf(np.array([e]), [0, 1, 1])[0]}
    mu_d = {"N": fuzz.trapmf(np.array([de]), [-1, -1, -0.5, 0.2])[0],
            "P": fuzz.trapmf(np.array([de]), [-0.2, 0.5, 1, 1])[0]}
    cons = {"NB": fuzz.trimf(u, [-2, -2, -0.5]), "Z": fuzz.trimf(u, [-1, 0, 1]),
            "PB": fuzz.trimf(u, [0.5, 2, 2])}
    strengths = [(mu_e["N"] * mu_d["N"], "PB"), (mu_e["Z"], "Z"), (mu_e["P"] * mu_d["P"], "NB"),
                 (mu_e["N"] * mu_d["P"], "Z")]
    agg = np.zeros_like(u)
    for w, c in strengths:
        imp = np.fmin(w, cons[c])
        agg = agg + imp - agg * imp
    return float(fuzz.defuzz(u, agg, method))


@pytest.mark.parametrize("method", ["centroid", "mom", "bisector"])
def test_inference_matches_the_reference(method):
    fis = _system(method)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (40, 2))
    ours = fis(e=pts[:, 0], de=pts[:, 1])
    ref = [_reference(e, d, method) for e, d in pts]
    assert np.allclose(ours, ref, atol=4e-3)  # one universe sample for mom and bisector


def test_no_rule_fired_gives_the_middle_and_inputs_are_clipped():
    out = Variable("u", 0, 10, {"A": MF("tri", (0, 1, 2))})
    x = Variable("x", 0, 1, {"L": MF("tri", (0, 0, 0.2))})
    fis = MamdaniFIS([x], out, [Rule((("x", "L"),), "A")])
    assert fis.evaluate(x=0.9) == 5.0
    assert fis.evaluate(x=-5.0) == pytest.approx(fis.evaluate(x=0.0))


@pytest.mark.parametrize("build, message", [
    (lambda: MF("bell", (1, 2)), "unknown membership"),
    (lambda: MF("tri", (2, 1, 3)), "must not decrease"),
    (lambda: Variable("v", 1, 1, {"A": MF("tri", (0, 1, 2))}), "empty"),
    (lambda: MamdaniFIS([Variable("x", 0, 1, {"L": MF("tri", (0, 0, 1))})],
                        Variable("u", 0, 1, {"A": MF("tri", (0, 0, 1))}),
                        [Rule((("x", "H"),), "A")]), "no set 'H'"),
])
def test_bad_definitions_are_named(build, message):
    with pytest.raises(ValueError, match=message):
        build()
